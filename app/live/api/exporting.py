"""The log's exports made off the server's heap: each one is formatted in a process of its own and streamed back.

An export reads the whole session back and renders it in pieces of megabytes (app/live/control/formats.py).
Made in the server, those pieces were freed into its heap between the small, long-lived allocations of its
threads, and stayed there as holes that neither the next export nor ``malloc_trim`` filled: with two tabs
open and a moving robot, the server's anonymous memory stayed flat without exports (+2.3 MB in 4 minutes) and
grew 4 MB a minute with a CSV export every 10 s, the free space inside glibc's heaps growing with it (7.8 →
22.4 MB).  Now the server only syncs the log (the control process writes what it buffers) and relays bytes:
the export runs in a child forked from a fork server (started at the first export, having imported the
formats and nothing else: a child starts in milliseconds), which exits when the export is done and takes
every byte it allocated with it.

The child sends each piece through a pipe (the pipe's buffer is the only backpressure needed: a slow
download makes the child wait), then an empty piece and the outcome: None, or the error's text.
"""

from __future__ import annotations

import multiprocessing
import threading

from app.live.control.log import FrozenLog, LogReading

PRELOAD = ["app.live.control.formats"]  # what the fork server imports once (pyarrow with it)
_lock = threading.Lock()
_ctx = None


class ExportFailed(RuntimeError):
    """The export process reported an error (its text), or ended without finishing."""


def _context():
    global _ctx
    with _lock:
        if _ctx is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(PRELOAD)
            _ctx = ctx
    return _ctx


def _make(what: str, log: LogReading):
    """The export ``what`` of ``log``: bytes, or an iterator of them (runs in the child)."""
    from app.live.control import formats

    if what == "csv":
        return formats.iter_csv(log)
    if what == "json":
        return formats.iter_json(log)
    if what == "parquet":
        return formats.parquet_bytes(log)
    if what == "mcap":
        from app.live.foxglove import mcapfile  # the 3D robot's frames: the kernels load in the child

        return mcapfile.mcap_bytes(log)
    raise ValueError(f"no export {what!r}")


def _child(conn, what: str, path: str, n: int, current: int, size) -> None:
    try:
        body = _make(what, FrozenLog(path, n, current, size))
        for piece in [body] if isinstance(body, bytes) else body:
            if piece:
                conn.send_bytes(piece)
        conn.send_bytes(b"")
        conn.send(None)
    except BaseException as exc:  # the server reports it: a 500 before the first byte, a cut download after
        try:
            conn.send_bytes(b"")
            conn.send(f"{type(exc).__name__}: {exc}")
        except OSError:
            pass  # the server went away
    finally:
        conn.close()


def export(what: str, log: LogReading):
    """Make the export ``what`` ("csv", "json", "parquet", "mcap") of ``log`` in a process of its own; returns an
    iterator of its bytes.  The log is synced here (what the control process buffers is written first), and the
    first piece is awaited here: an export that fails before it raises :class:`ExportFailed` now, not in the
    middle of a response.  Closing the iterator early (a download cut short) kills the child."""
    current, size = log._sync()
    ctx = _context()
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_child, args=(send, what, str(log.path), log.n, current, size), name=f"ctr-export-{what}", daemon=True
    )
    proc.start()
    send.close()

    def finish() -> None:
        recv.close()
        if proc.is_alive():
            proc.kill()
        proc.join(5.0)

    def read() -> bytes:
        try:
            piece = recv.recv_bytes()
        except (EOFError, OSError):
            raise ExportFailed(f"the {what} export process ended early (exit code {proc.exitcode})") from None
        if not piece:
            err = recv.recv()
            if err:
                raise ExportFailed(f"the {what} export failed: {err}")
        return piece

    try:
        first = read()
    except BaseException:
        finish()
        raise

    def pieces():
        try:
            piece = first
            while piece:
                yield piece
                piece = read()
        finally:
            finish()

    return pieces()
