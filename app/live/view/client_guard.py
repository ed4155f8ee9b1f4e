"""Every message a viewer client sends passes here before viser dispatches it: the one place where the viewer
treats its clients as untrusted.

viser applies whatever a websocket client sends: a GUI update may set any property of a control (``update_cb``,
``sync_cb``: the server-side callbacks, for every client), a gizmo update may carry NaN or arrive without a drag,
and the handshake takes any Origin.  The guard:

- refuses the websocket handshake of a page from another origin (and, with a token, one without the token
  cookie) — :meth:`app.live.api.access.Access.websocket_refusal`; the connection is closed (code 1008) before any
  state is sent, and nothing it sends is dispatched;
- passes only the messages a normal page sends: a GUI update of a control's ``value`` alone, of the control's
  type, finite and within its range (a refused value is never clamped into range: the client is sent the value in
  force again); gizmo drag start / update / end
  of our gizmo, with finite coordinates within ``POSITION_LIMIT`` [m] and updates only inside a drag that client
  started; the camera pose (finite); render responses; a file upload to one of our upload buttons, at most
  ``UPLOAD_LIMIT`` bytes, whose parts come from the client that started it and add up to what it announced;
- drops everything else and counts it (``refused``, by message type and reason).

It wraps two viser internals (``WebsockServer._handle_incoming_message`` and the connect callbacks) in
:meth:`ClientGuard.install`; tests/test_hardening.py attacks each of them over a raw websocket.
"""

from __future__ import annotations

import collections
import math

import viser
from viser import _messages as M

from app.live.api.access import Access

POSITION_LIMIT = 10.0  # m: no gizmo or camera coordinate a page sends is anywhere near this
UPLOAD_LIMIT = 64 * 2**20  # bytes: the largest file a page may upload (a scene mesh)


def _finite(values, n: int | None = None, limit: float | None = None) -> bool:
    try:
        vals = list(values)
    except TypeError:
        return False
    if n is not None and len(vals) != n:
        return False
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        if limit is not None and abs(v) > limit:
            return False
    return True


def _number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


class ClientGuard:
    """Validates what viewer clients send (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, access: Access, gizmos: set[str], uploads: set[str] = frozenset()):
        self.server = server
        self.access = access
        self.gizmos = set(gizmos)
        self.uploads = set(uploads)  # uuids of the upload buttons
        self.clickables: set[str] = set()  # scene nodes that take clicks (the workspace's half-plane)
        self._transfers: dict[str, list] = {}  # transfer uuid → [client id, bytes announced, bytes so far, parts]
        self.refused: collections.Counter = collections.Counter()  # (message type, reason) → count
        self.rejected_clients: set[int] = set()
        self.restored = 0  # refused values answered with the value in force
        self._dragging: set[tuple[int, str]] = set()
        self._ws = server._websock_server
        self._dispatch_inner = None
        # on_refused(client_id, label, reason, value): a GUI value was refused (the viewer says so and records it)
        self.on_refused = None

    def install(self) -> ClientGuard:
        ws = self._ws
        self._dispatch_inner = ws._handle_incoming_message
        ws._handle_incoming_message = self._dispatch
        ws._client_connect_cb.insert(0, self._on_connect)
        ws._client_disconnect_cb.append(self._on_disconnect)
        return self

    # ------------------------------------------------------------------ handshake
    async def _on_connect(self, conn) -> None:
        cid = conn.client_id
        inner = conn._handle_incoming_message  # the connection's own handlers (its camera): same rules

        async def own(client_id, message) -> None:
            why = "client refused at the handshake" if client_id in self.rejected_clients else None
            if why is None and isinstance(message, M.ViewerCameraMessage):
                why = self._camera(message)
            if why is None:
                await inner(client_id, message)

        conn._handle_incoming_message = own
        live = self._ws._live_connections.get(cid)
        if live is None:
            return
        headers = {k.lower(): v for k, v in live.request.headers.raw_items()}
        why = self.access.websocket_refusal(headers)
        if why is not None:
            self.rejected_clients.add(cid)
            self.refused[("handshake", why)] += 1
            await live.close(1008, f"ctr-teleop: connection refused: {why}"[:120])

    def dragging(self, client_id: int) -> bool:
        """Whether the view ``client_id`` is dragging one of the gizmos (between its drag start and end)."""
        return any(d[0] == client_id for d in list(self._dragging))

    async def _on_disconnect(self, conn) -> None:
        cid = conn.client_id
        self._dragging = {d for d in self._dragging if d[0] != cid}
        self._transfers = {k: v for k, v in self._transfers.items() if v[0] != cid}

    # ------------------------------------------------------------------ messages
    async def _dispatch(self, client_id, message) -> None:
        why = self.check(client_id, message)
        if why is not None:
            self.refused[(type(message).__name__, why)] += 1
            if isinstance(message, M.GuiUpdateMessage):
                self._restore(client_id, message.uuid)
                handle = self.server.gui._gui_input_handle_from_uuid.get(message.uuid)
                if self.on_refused is not None and handle is not None:
                    value = message.updates.get("value") if isinstance(message.updates, dict) else None
                    try:
                        self.on_refused(client_id, getattr(handle, "label", "?"), why, value)
                    except Exception:  # a report must never break the dispatch
                        pass
            return
        await self._dispatch_inner(client_id, message)

    def _restore(self, client_id, uuid: str) -> None:
        """Show the refused client the value in force again (its field would keep what was typed)."""
        handle = self.server.gui._gui_input_handle_from_uuid.get(uuid)
        client = self.server._connected_clients.get(client_id)
        if handle is None or client is None or isinstance(handle, viser.GuiButtonHandle):
            return
        value = handle.value
        client._websock_connection.queue_message(
            M.GuiUpdateMessage(uuid, {"value": list(value) if isinstance(value, tuple) else value})
        )
        self.restored += 1

    def check(self, client_id, message) -> str | None:
        """Why ``message`` from ``client_id`` must be dropped (None: pass it on)."""
        if client_id in self.rejected_clients:
            return "client refused at the handshake"
        if isinstance(message, M.GuiUpdateMessage):
            return self._gui_update(message)
        if isinstance(message, M.TransformControlsDragStartMessage):
            if message.name not in self.gizmos:
                return "unknown gizmo"
            self._dragging.add((client_id, message.name))
            return None
        if isinstance(message, M.TransformControlsDragEndMessage):
            if (client_id, message.name) not in self._dragging:
                return "drag end without a drag"
            self._dragging.discard((client_id, message.name))
            return None
        if isinstance(message, M.TransformControlsUpdateMessage):
            if (client_id, message.name) not in self._dragging:
                return "gizmo update outside a drag"
            if not _finite(message.position, 3, POSITION_LIMIT) or not _finite(message.wxyz, 4, 2.0):
                return "gizmo pose not finite or out of range"
            return None
        if isinstance(message, M.ViewerCameraMessage):
            return self._camera(message)
        if isinstance(message, M.SceneNodeClickMessage):
            if message.name not in self.clickables:
                return "click on a node that takes none"
            if not (_finite(message.ray_origin, 3, POSITION_LIMIT) and _finite(message.ray_direction, 3, 2.0)):
                return "click ray not finite or out of range"
            if not _finite(message.screen_pos, 2, 2.0) or message.instance_index is not None:
                return "malformed click"
            return None
        if isinstance(message, M.GetRenderResponseMessage):
            return None
        if isinstance(message, M.FileTransferStartUpload):
            return self._upload_start(client_id, message)
        if isinstance(message, M.FileTransferPart):
            return self._upload_part(client_id, message)
        return "not a message this page sends"

    def _upload_start(self, client_id, m) -> str | None:
        if m.source_component_uuid not in self.uploads:
            return "not an upload button"
        if not (isinstance(m.size_bytes, int) and isinstance(m.part_count, int)) or m.size_bytes < 0:
            return "malformed upload"
        if m.size_bytes > UPLOAD_LIMIT:
            return f"file larger than {UPLOAD_LIMIT // 2**20} MB"
        if not 0 <= m.part_count <= m.size_bytes // 1 + 1 or len(self._transfers) >= 8:
            return "malformed upload, or too many at once"
        if m.part_count > 0:  # an empty file has no parts: viser finishes it at once, nothing to follow
            self._transfers[m.transfer_uuid] = [client_id, m.size_bytes, 0, m.part_count]
        return None

    def _upload_part(self, client_id, m) -> str | None:
        t = self._transfers.get(m.transfer_uuid)
        if t is None or t[0] != client_id or m.source_component_uuid not in self.uploads:
            return "upload part without its upload"
        if not isinstance(m.content, bytes | bytearray) or not isinstance(m.part_index, int):
            return "malformed upload part"
        t[2] += len(m.content)
        if t[2] > t[1] or not 0 <= m.part_index < t[3]:
            self._transfers.pop(m.transfer_uuid, None)
            return "upload larger than announced"
        if t[2] == t[1]:
            self._transfers.pop(m.transfer_uuid, None)
        return None

    @staticmethod
    def _camera(message) -> str | None:
        ok = (
            _finite(message.wxyz, 4, 2.0)
            and _finite(message.position, 3, 1e3)
            and _finite(message.look_at, 3, 1e3)
            and _finite(message.up_direction, 3, 2.0)
            and _finite((message.fov, message.near, message.far, message.image_height, message.image_width))
        )
        return None if ok else "camera pose not finite"

    def _gui_update(self, message) -> str | None:
        handle = self.server.gui._gui_input_handle_from_uuid.get(message.uuid)
        if handle is None:
            return "unknown control"
        if not isinstance(message.updates, dict) or set(message.updates) != {"value"}:
            return "only a control's value may be updated"
        v = message.updates["value"]
        if isinstance(handle, viser.GuiButtonHandle | viser.GuiCheckboxHandle):
            return None if isinstance(v, bool) else "not a boolean"
        if isinstance(handle, viser.GuiDropdownHandle):
            return None if isinstance(v, str) and v in handle.options else "not one of the options"
        if isinstance(handle, viser.GuiNumberHandle | viser.GuiSliderHandle):
            if not _number(v):
                return "not a finite number"
            lo, hi = handle.min, handle.max
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                return f"outside [{lo}, {hi}]"
            return None
        if isinstance(handle, viser.GuiVector3Handle):
            return None if _finite(v, 3, 1e6) else "not 3 finite numbers"
        if isinstance(handle, viser.GuiTextHandle):
            return None if isinstance(v, str) and len(v) <= 10_000 else "not a short text"
        return "not an input this page has"
