"""The live Foxglove bridge (``serve --foxglove-port PORT``): the robot in the Foxglove app's 3D panel, and its
publish tool as a teleoperation input.

Foxglove's own SDK (``foxglove-sdk``) runs the WebSocket server (Foxglove's ws-protocol); three parts here:

- **The gate** (:class:`Gate`): the port the user connects to.  It reads the WebSocket handshake, applies the same
  rules as the viewer's and the API's ports (app/live/api/access.py: the Host header, the Origin, the token beyond
  loopback; the Foxglove web app's origin is accepted besides our own) and then relays the bytes both ways to the
  SDK's server, which listens on a random loopback port of its own.  The SDK's server gives Python no view of
  the handshake, hence the gate.
- **The publisher** (:class:`Bridge`): a thread of the server process that reads the Session's published
  Snapshot at the 3D view's rate (never the control loop's thread) and logs ``/robot``, ``/tf``,
  ``/joint_states``, ``/stability``, ``/compliance`` (messages.py) and each new line of the session's
  ``events.jsonl`` on ``/events``.  Channels without a subscriber cost nothing: their messages are not built.
- **Client publish** (:class:`_Listener`): a client that advertises ``/target`` (JSON, ``foxglove.Point3`` in metres,
  base frame) and publishes on it sets the operator target through ``Session.set_target``, validated exactly as
  ``POST /api/target``; a refusal is recorded in the events log and told to the client as a status message.
"""

from __future__ import annotations

import json
import socket
import socketserver
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import foxglove
import numpy as np
from foxglove import Context
from foxglove.websocket import Capability, ServerListener, StatusLevel

from app.live.api.access import Access
from app.live.foxglove import messages as fm

RATE_HZ = 30.0  # the 3D view's rate (viewer.RENDER_HZ)
TARGET_TOPIC = "/target"
HANDSHAKE_TIMEOUT_S = 10.0
HANDSHAKE_LIMIT = 16 << 10  # bytes of request head


class _Listener(ServerListener):
    """The SDK server's callbacks (on its own threads): subscriptions counted per topic, ``/target`` publishing."""

    def __init__(self, bridge: Bridge):
        self.bridge = bridge
        self.advertised: dict[tuple[int, int], tuple[str, str]] = {}  # (client, channel id) → (topic, encoding)

    def on_subscribe(self, client, channel) -> None:
        self.bridge._subscribed(channel.topic, +1)

    def on_unsubscribe(self, client, channel) -> None:
        self.bridge._subscribed(channel.topic, -1)

    def on_client_advertise(self, client, channel) -> None:
        self.advertised[(client.id, channel.id)] = (channel.topic, channel.encoding)
        if channel.topic != TARGET_TOPIC:
            self.bridge._refuse(f"foxglove {channel.topic}", f"only {TARGET_TOPIC} is accepted from clients")

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self.advertised.pop((client.id, client_channel_id), None)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        topic, encoding = self.advertised.get((client.id, client_channel_id), ("?", "?"))
        if topic == TARGET_TOPIC:
            self.bridge._target(encoding, data)


def parse_point3(encoding: str, data: bytes) -> np.ndarray:
    """A ``foxglove.Point3`` in JSON → (3,) [m]; ValueError says what is wrong."""
    if encoding != "json":
        raise ValueError(f"{TARGET_TOPIC} takes JSON (foxglove.Point3 in metres), not {encoding!r}")
    try:
        msg = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # RecursionError: JSON nested too deep
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(msg, dict) or not all(k in msg for k in "xyz"):
        raise ValueError(f'{TARGET_TOPIC} takes {{"x": .., "y": .., "z": ..}} in metres (foxglove.Point3)')
    try:
        p = np.array([float(msg[k]) for k in "xyz"])
    except (TypeError, ValueError):
        raise ValueError("x, y and z must be numbers (metres)") from None
    if not np.all(np.isfinite(p)):
        raise ValueError("x, y and z must be finite")
    return p


class Bridge:
    """The Foxglove bridge of one App: the gate on ``host:port``, the SDK server behind it, the publisher.

    ``session``: returns the live Session (None while the kernels compile); ``ellipsoid_force``: the 3D view's
    compliance-ellipsoid force [N] (0: not drawn)."""

    def __init__(
        self,
        session: Callable,
        host: str,
        port: int,
        access: Access,
        ellipsoid_force: Callable[[], float] = lambda: 0.0,
        rate_hz: float = RATE_HZ,
    ):
        self._session = session
        self._ellipsoid_force = ellipsoid_force
        self.rate_hz = rate_hz
        self.ctx = Context()
        self.ch = fm.Channels(self.ctx)
        self._subs: dict[str, int] = {}
        self._lock = threading.Lock()
        self._resend_scene = False
        self._scene = None
        self._events_log: str | None = None
        self._events_path: Path | None = None
        self._events_offset = 0
        self._events_rest = b""
        self._last_step = None
        self._robot_key = None
        self.published = 0  # frames published (tests, the bench)
        self.targets = 0  # targets applied from clients
        self.errors = 0
        self._printed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.server = None
        self.gate = Gate(host, port, access)

    @property
    def port(self) -> int:
        return self.gate.port

    def start(self) -> Bridge:
        server = foxglove.start_server(
            name="ctr-teleop",
            host="127.0.0.1",
            port=0,
            capabilities=[Capability.ClientPublish],
            supported_encodings=["json"],
            server_listener=_Listener(self),
            context=self.ctx,
        )
        try:
            self.gate.start(server.port)
        except OSError:
            server.stop()
            raise
        self.server = server
        self._thread = threading.Thread(target=self._run, name="ctr-foxglove", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.gate.stop()
        if self.server is not None:
            self.server.stop()

    # ------------------------------------------------------------------ the listener's side
    def _subscribed(self, topic: str, d: int) -> None:
        with self._lock:
            self._subs[topic] = max(self._subs.get(topic, 0) + d, 0)
            if topic == "/robot" and d > 0:
                self._resend_scene = True  # the scene mesh goes to each new subscriber

    def _wants(self, topic: str) -> bool:
        return self._subs.get(topic, 0) > 0

    def _refuse(self, what: str, reason: str, **values) -> None:
        s = self._session()
        if s is not None:
            s.refused(what, reason, **values)
        if self.server is not None:
            self.server.publish_status(f"{what}: {reason}", StatusLevel.Warning)

    def _target(self, encoding: str, data: bytes) -> None:
        s = self._session()
        if s is None:
            if self.server is not None:
                self.server.publish_status("the robot is not running yet (kernels compiling)", StatusLevel.Warning)
            return
        try:
            p = parse_point3(encoding, data)
        except ValueError as exc:
            self._refuse(f"foxglove {TARGET_TOPIC}", str(exc), data=data[:200].decode("utf-8", "replace"))
            return
        try:
            s.set_target(p, wait=False)  # validated as POST /api/target; a refusal is recorded by the Session
        except ValueError as exc:
            if self.server is not None:
                self.server.publish_status(f"{TARGET_TOPIC} refused: {exc}", StatusLevel.Warning)
            return
        self.targets += 1

    # ------------------------------------------------------------------ the publisher
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if next_t > now and self._stop.wait(next_t - now):
                break
            next_t = max(next_t + period, time.monotonic())
            try:
                self.publish_once()
            except Exception:  # the bridge must not die with the server running: count, print once
                self.errors += 1
                if not self._printed:
                    self._printed = True
                    traceback.print_exc()

    def publish_once(self) -> None:
        """One frame: every subscribed channel from the latest Snapshot, and the events recorded since the last."""
        s = self._session()
        if s is None:
            return
        snap = s.snapshot()
        self._events(snap)
        scene = getattr(getattr(s, "clearance", None), "scene", None)
        with self._lock:
            resend, self._resend_scene = self._resend_scene, False
        if self._wants("/robot") and (resend or scene is not self._scene):
            self.ch.robot.log(fm.scene_entity(scene, snap.time_s))
        self._scene = scene
        if (snap.step, snap.time_s) == self._last_step and not resend:
            return  # paused: nothing new
        self._last_step = (snap.step, snap.time_s)
        if self._wants("/robot"):
            force = self._ellipsoid_force()
            key = fm.drawn(snap, force)
            if resend or not fm.same(self._robot_key, key):  # an unchanged robot is not sent again (entities persist)
                self.ch.robot.log(fm.scene_update(snap, force))
                self._robot_key = key
        self.ch.log_state(snap, self._wants)
        self.published += 1

    def _events(self, snap) -> None:
        """``/events``: the lines appended to the session's events.jsonl since the last frame."""
        if snap.log_path != self._events_log:  # the first frame: from the end (events as they happen); a new log
            first = self._events_log is None  # (a preset change that starts one): from its first line
            self._events_log = snap.log_path
            self._events_path, self._events_rest = Path(snap.log_path) / "events.jsonl", b""
            self._events_offset = _size(self._events_path) if first else 0
            if first:
                return
        if _size(self._events_path) <= self._events_offset:
            return
        try:
            with open(self._events_path, "rb") as f:
                f.seek(self._events_offset)
                chunk = f.read(1 << 20)
        except OSError:
            return
        self._events_offset += len(chunk)
        data = self._events_rest + chunk
        *lines, self._events_rest = data.split(b"\n")
        if self._wants("/events"):
            for line in lines:
                if line.strip():
                    self.ch.events.log(line)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


# ---------------------------------------------------------------------------------------------- the gate
class Gate:
    """The bridge's public port: checks each WebSocket handshake (Access.foxglove_refusal), then relays the
    connection to the SDK's server on ``127.0.0.1:inner``: two threads per connection copying bytes with blocking
    calls that release the interpreter lock (a Foxglove client or two, not thousands)."""

    def __init__(self, host: str, port: int, access: Access):
        self.host, self.port, self.access = host, port, access
        self.inner = 0
        self.refused = 0
        self.relayed = 0
        self._server: socketserver.ThreadingTCPServer | None = None
        self._thread: threading.Thread | None = None
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()

    def start(self, inner: int) -> None:
        self.inner = inner
        gate = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                gate._handle(self.request)

        try:
            self._server = _Server((self.host, self.port), Handler)
        except OSError as exc:
            raise OSError(f"the Foxglove port {self.port} on {self.host} cannot be opened: {exc}") from None
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.2}, name="ctr-foxglove-gate", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        if self._server is None:
            return
        self._server.shutdown()
        self._server.server_close()
        with self._lock:
            for sock in list(self._open):
                _close(sock)

    def _handle(self, conn: socket.socket) -> None:
        conn.settimeout(HANDSHAKE_TIMEOUT_S)
        head = b""
        try:
            while b"\r\n\r\n" not in head:
                data = conn.recv(4096)
                if not data:
                    return
                head += data
                if len(head) > HANDSHAKE_LIMIT:
                    _answer(conn, 431, "request head too large")
                    return
        except OSError:
            return
        text = head.split(b"\r\n\r\n", 1)[0].decode("latin-1")
        lines = text.split("\r\n")
        parts = lines[0].split(" ")
        headers = {}
        for line in lines[1:]:
            k, sep, v = line.partition(":")
            if sep:
                headers[k.strip().lower()] = v.strip()
        query = urlsplit(parts[1]).query if len(parts) > 1 else ""
        refusal = self.access.foxglove_refusal(headers, query)
        if refusal is not None:
            self.refused += 1
            _answer(conn, *refusal)
            return
        try:
            up = socket.create_connection(("127.0.0.1", self.inner), timeout=5.0)
        except OSError:
            _answer(conn, 503, "the Foxglove server is not running")
            return
        conn.settimeout(None)
        up.settimeout(None)
        with self._lock:
            self._open.update((conn, up))
        self.relayed += 1
        try:
            up.sendall(head)
            back = threading.Thread(target=_copy, args=(up, conn), name="ctr-foxglove-relay", daemon=True)
            back.start()
            _copy(conn, up)
            back.join()
        except OSError:
            pass
        finally:
            with self._lock:
                self._open.difference_update((conn, up))
            _close(up)


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


def _copy(src: socket.socket, dst: socket.socket) -> None:
    """Bytes from src to dst until either closes; then both directions end."""
    try:
        while data := src.recv(1 << 16):
            dst.sendall(data)
    except OSError:
        pass
    for sock in (src, dst):
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


def _close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    sock.close()


def _answer(conn: socket.socket, status: int, reason: str) -> None:
    body = (reason + "\n").encode()
    phrase = {400: "Bad Request", 401: "Unauthorized", 403: "Forbidden", 431: "Request Header Fields Too Large"}
    try:
        conn.sendall(
            f"HTTP/1.1 {status} {phrase.get(status, 'Service Unavailable')}\r\nContent-Type: text/plain; "
            f"charset=utf-8\r\nContent-Length: {len(body)}\r\nConnection: close\r\n\r\n".encode()
            + body
        )
    except OSError:
        pass
