"""The viewer page: viser's own client with ``static/viewer-extras.js`` added (input commit rules, keyboard
teleoperation).

viser serves one self-contained ``index.html`` from its package folder.  :func:`serving_extras` makes a copy with
our script (and its settings: the API address, the key step) placed first in ``<head>``, so its listeners run
before the client's, and has the viser server built inside it serve that copy: it replaces the
``http_server_root`` viser passes to its ``WebsockServer`` (one viser internal, like app/live/view/client_guard.py).
tests/test_browser.py checks the behaviour in real chromium.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import http
import json
import os
import shutil
import tempfile
import threading
from pathlib import Path

import viser
import viser.infra

STATIC = Path(__file__).resolve().parents[3] / "static"
SCRIPT = STATIC / "viewer-extras.js"
_lock = threading.Lock()
_made: set[Path] = set()  # the folders this process made


def _remove_made() -> None:
    for d in _made:
        shutil.rmtree(d, ignore_errors=True)


def client_dir(settings: dict) -> Path:
    """A folder holding viser's index.html with our script and ``settings`` (JSON) injected."""
    src = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
    html = src.read_text(encoding="utf-8")
    script = SCRIPT.read_text(encoding="utf-8")
    conf = json.dumps(settings).replace("</", "<\\/")
    inject = f"<script>window.__CTR_TELEOP__ = {conf};</script><script>{script}</script>"
    head = html.find("<head>")
    if head < 0:
        raise RuntimeError("viser's client page has no <head>: cannot add the viewer extras")
    page = html[: head + 6] + inject + html[head + 6 :]
    key = hashlib.sha256(page.encode()).hexdigest()[:16]
    # this process's own folder (no other process removes it under us), removed when the process ends
    out = Path(tempfile.gettempdir()) / f"ctr-teleop-client-{os.getpid()}-{key}"
    if not (out / "index.html").exists():
        out.mkdir(parents=True, exist_ok=True)
        with _lock:
            if not _made:
                atexit.register(_remove_made)
            _made.add(out)
        tmp = out / f"index.html.{threading.get_ident()}"
        tmp.write_text(page, encoding="utf-8")
        tmp.replace(out / "index.html")
    return out


@contextlib.contextmanager
def serving_extras(settings: dict):
    """Within this block, a ``viser.ViserServer`` made serves the page of :func:`client_dir`."""
    root = client_dir(settings)
    with _lock:
        real = viser.infra.WebsockServer

        class WithExtras(real):
            def __init__(self, *args, **kwargs):
                kwargs["http_server_root"] = root
                super().__init__(*args, **kwargs)

        viser.infra.WebsockServer = WithExtras
        try:
            yield root
        finally:
            viser.infra.WebsockServer = real


# ---------------------------------------------------------------------------------------------- the page's Host
_page_access: dict[int, object] = {}  # port → the Access of the viewer serving its page there


def check_page_hosts(port: int, access) -> None:
    """Refuse GETs of the viewer's page on ``port`` whose Host header this server does not serve (DNS
    rebinding), as the API does (``Access.page_refusal``).  viser serves the page from a closure it hands to
    ``websockets.asyncio.server.serve`` as ``process_request`` (one more viser internal, checked by
    tests/test_house.py); :func:`_install` wraps that call once per process, for the ports registered here.
    The websocket's own handshake keeps its checks (client_guard.py)."""
    _install()
    _page_access[int(port)] = access


def _install() -> None:
    import websockets.asyncio.server as wss

    with _lock:
        real = wss.serve
        if getattr(real, "ctr_teleop_hosts", False):
            return

        def serve(handler, host=None, port=None, **kwargs):
            access = _page_access.get(port)
            inner = kwargs.get("process_request")
            if access is not None and inner is not None:
                kwargs["process_request"] = _checked(inner, access)
            return real(handler, host, port, **kwargs)

        serve.ctr_teleop_hosts = True
        wss.serve = serve


def _checked(inner, access):
    def process_request(connection, request):
        if request.headers.get("Upgrade", "").lower() != "websocket":  # the page and its files
            why = access.page_refusal(request.headers.get("Host", ""))
            if why is not None:
                return connection.respond(http.HTTPStatus.BAD_REQUEST, why + "\n")
        return inner(connection, request)

    return process_request
