"""The house of app/live (docs/house.md): its rooms follow the control loop's boundary, no module imports itself
back through others, and no class or function outgrows a reader.  Read from the source (ast), every import
counted, those inside functions too."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIVE = ROOT / "app" / "live"
ROOMS = ("control", "view", "api", "replay", "foxglove")
MAX_CLASS, MAX_FUNCTION = 300, 80  # lines, docstrings included


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _imports(path: Path) -> set[str]:
    """The app.live modules ``path`` imports (``from app.live.x import y`` counts app.live.x.y when that is a
    module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return {m for m in out if m in MODULES}


FILES = sorted(LIVE.rglob("*.py"))
MODULES = {_module(p) for p in FILES}
GRAPH = {_module(p): _imports(p) - {_module(p)} for p in FILES}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[2] if len(parts) >= 3 and parts[2] in ROOMS else "top"


def test_every_module_of_app_live_lives_in_a_room():
    loose = sorted(m for m in MODULES if _room(m) == "top" and m not in ("app.live", "app.live.server"))
    assert loose == [], "only server.py (the App that joins the rooms) stays at the top"


def test_no_import_circle_in_app_live():
    """Depth-first search over every import: a back edge is a circle, reported with its path."""
    state, stack, circles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == "open":
                circles.append(" → ".join(stack[stack.index(n) :] + [n]))
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)
    assert circles == []


@pytest.mark.parametrize(
    "room, never",
    [
        ("control", {"view", "api", "replay", "foxglove", "top"}),  # the loop's side knows nothing of its clients
        ("replay", {"view", "api", "top"}),  # reading and session; only serve.py joins a viewer and an API
        ("foxglove", {"top"}),  # the bridge is joined to the app by server.py, never the other way
    ],
)
def test_arrows_follow_the_loop_boundary(room, never):
    wrong = sorted(
        f"{m} → {n}"
        for m, ns in GRAPH.items()
        if _room(m) == room and not (room == "replay" and m.endswith(".serve"))
        for n in ns
        if _room(n) in never
    )
    assert wrong == []


def test_no_class_or_function_outgrows_a_reader():
    big = []
    for p in FILES:
        for node in ast.walk(ast.parse(p.read_text())):
            size = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
            if isinstance(node, ast.ClassDef) and size > MAX_CLASS:
                big.append(f"class {_module(p)}.{node.name}: {size} lines")
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and size > MAX_FUNCTION:
                big.append(f"def {_module(p)}.{node.name}: {size} lines")
    assert big == []


def test_the_viser_internals_the_guard_relies_on_are_still_there():
    """app/live/view/client_guard.py and client_page.py wrap viser internals (viser is pinned <1.2 for them): a
    release that moves one fails here, naming it, before it can silently reopen the websocket."""
    import inspect

    import viser
    from viser.infra import WebsockClientConnection, WebsockMessageHandler, WebsockServer
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    missing = []
    if "http_server_root" not in inspect.signature(WebsockServer.__init__).parameters:
        missing.append("viser.infra.WebsockServer(http_server_root=)")
    source = inspect.getsource(WebsockServer._background_worker)
    if "websockets.asyncio.server.serve(" not in source or "process_request=" not in source:
        missing.append("WebsockServer._background_worker: websockets.asyncio.server.serve(process_request=)")
    for cls, name in ((WebsockMessageHandler, "_handle_incoming_message"), (WebsockClientConnection, "queue_message")):
        if not callable(getattr(cls, name, None)):
            missing.append(f"{cls.__name__}.{name}")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        ws = getattr(server, "_websock_server", None)
        if not isinstance(ws, WebsockServer):
            missing.append("ViserServer._websock_server")
        else:
            for name, kind in (
                ("_client_connect_cb", list),
                ("_client_disconnect_cb", list),
                ("_live_connections", dict),
            ):
                if not isinstance(getattr(ws, name, None), kind):
                    missing.append(f"WebsockServer.{name} ({kind.__name__})")
        if not isinstance(getattr(server, "_connected_clients", None), dict):
            missing.append("ViserServer._connected_clients")
        if not isinstance(getattr(server.gui, "_gui_input_handle_from_uuid", None), dict):
            missing.append("GuiApi._gui_input_handle_from_uuid")
        button = server.gui.add_button("probe")
        if not isinstance(getattr(getattr(button, "_impl", None), "uuid", None), str):
            missing.append("GuiButtonHandle._impl.uuid")
        if "_websock_connection" not in inspect.getsource(viser.ClientHandle):
            missing.append("ClientHandle._websock_connection")
        push = inspect.getsource(AsyncMessageBuffer.push)
        if "self.message_event.set()" not in push or "call_soon_threadsafe(self.message_event.set)" not in push:
            missing.append("AsyncMessageBuffer.push: message_event.set(), then call_soon_threadsafe (viser_events.py)")
    finally:
        server.stop()
    assert missing == [], f"viser internals moved: {missing}"


def test_viser_buffers_are_woken_only_in_their_event_loop():
    """app/live/view/viser_events.py: with viser's push (a set() from the pushing thread, then one scheduled in
    the loop), a set made by another thread between a waiter's look at the flag and its going to sleep leaves a
    plain asyncio.Event's waiter asleep for good (the client's view would never update again); a LoopEvent's
    waiter wakes.  The interleaving is made exactly: the loop's create_future, which wait() calls between the
    two, runs the other thread's push first."""
    import asyncio
    import threading

    from viser.infra._async_message_buffer import AsyncMessageBuffer

    from app.live.view import viser_events

    def asleep_for_good(make_event) -> bool:
        loop = asyncio.new_event_loop()
        try:
            ev = make_event(loop)
            real = loop.create_future

            def create_future():  # inside wait(): the flag was read (not set); the waiter is not registered yet
                loop.create_future = real

                def push():
                    ev.set()
                    loop.call_soon_threadsafe(ev.set)

                t = threading.Thread(target=push)
                t.start()
                t.join()
                return real()

            loop.create_future = create_future
            task = loop.create_task(ev.wait())
            loop.call_later(1.0, loop.stop)
            loop.run_forever()
            stuck = not task.done()
            task.cancel()
            loop.run_until_complete(asyncio.gather(task, return_exceptions=True))
            return stuck
        finally:
            loop.close()

    assert asleep_for_good(lambda loop: asyncio.Event())  # the premise: viser's buffers as they come
    assert not asleep_for_good(viser_events.LoopEvent)
    viser_events.install()
    buf = AsyncMessageBuffer(asyncio.new_event_loop(), persistent_messages=False)
    assert isinstance(buf.message_event, viser_events.LoopEvent) and isinstance(buf.flush_event, viser_events.LoopEvent)
    buf.event_loop.close()
