"""What a server checks before it starts anything: its ports and its sessions folder (the standard library only).

``ctr-teleop serve`` runs :func:`check_start` before it starts the control process and imports the server, so a
busy port or an unusable folder is one line within a fraction of a second, with nothing started (App runs it
again when it is made, for servers made in Python and for a port taken in between)."""

from __future__ import annotations

import socket

from app.live.control.sessions_dir import LogUnwritable, check_sessions_dir


class StartError(RuntimeError):
    """The server cannot start (a port in use, a sessions folder that cannot take logs); nothing was created."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (the OS picks it)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_free(host: str, port: int) -> bool:
    """Whether a server could listen on host:port now (as uvicorn and viser do, with SO_REUSEADDR)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            s.listen(1)
        except OSError:
            return False
    return True


def server_ports(port: int, api_port: int, foxglove_port: int | None = None) -> list[tuple[int, str, str]]:
    """The live server's ports as :func:`check_ports` takes them: (port, what it serves, the flag that sets it)."""
    ports = [(port, "3D view", "--port"), (api_port, "API", "--api-port")]
    if foxglove_port is not None:
        ports.append((foxglove_port, "Foxglove bridge", "--foxglove-port"))
    return ports


def check_ports(host: str, ports) -> None:
    """StartError unless every one of ``ports`` ((port, what, flag); port 0 = any free one) is distinct and free
    on ``host``."""
    given = [(p, what, flag) for p, what, flag in ports if p]
    if len({p for p, _, _ in given}) < len(given):
        raise StartError(f"the 3D view, the API and the Foxglove bridge need different ports ({given})")
    for p, what, flag in given:
        if not port_free(host, p):
            raise StartError(
                f"port {p} on {host} ({what}) is in use, by another ctr-teleop?  Choose another with {flag}"
            )


def check_start(host: str, ports, sessions_dir) -> None:
    """:func:`check_ports`, then that ``sessions_dir`` can take logs (in that order: a busy port creates no
    folder); StartError if not."""
    check_ports(host, ports)
    try:
        check_sessions_dir(sessions_dir)
    except LogUnwritable as exc:
        raise StartError(str(exc)) from None
