"""The camera follows the robot: each open view keeps the physical tip and its target in the part of the view
that the control panel leaves free.

When either leaves that box (``box``: the middle of the view's height and its width left of the panel), the
view's camera is translated (not turned, not zoomed) so that the target (where the tip is going) is at the box's centre again; the
operator's orbit and zoom are kept.  A view is left alone while its operator drags one of its handles (moving the
camera under a drag would move the drag) and while its camera is moving by the operator's hand (a camera report in
the last ``QUIET_S`` that this module did not cause).  Each move is absolute (the target put at the box's centre),
from the camera the view last reported, and a view is not moved again until it reports the move applied (or
``SETTLE_S`` passes): the page reports its camera some time after it moves, and stepping from a stale report
overshoots.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import viser.transforms as vtf

HALF_HEIGHT = 0.5  # the box spans this share of the view's half height above and below the centre
LEFT = -0.55  # its left edge (view coordinates: -1 the view's left edge, +1 its right edge)
PANEL_PX = 440  # px: viser's control panel ("large"), with its margin, floats over the view's right side
QUIET_S = 0.6  # s: a camera the operator moved this recently is left alone
SETTLE_S = 1.0  # s: the longest wait for a view to report a move applied
APPLIED_TOL = 1e-4  # m: a reported look-at this close to the one sent means the move is applied


def view_coords(position, wxyz, fov: float, width: int, height: int, p) -> tuple[float, float] | None:
    """Where the world point ``p`` [m] is in a view, as (x, y) with 0 at the centre and ±1 at the edges (x to the
    right, y down); None when it is behind the camera.  ``position`` [m], ``wxyz``: the camera's pose in the world
    (OpenCV convention, as viser reports it); ``fov`` [rad]: vertical field of view; ``width``, ``height`` [px]."""
    pc = vtf.SO3(np.asarray(wxyz, dtype=np.float64)).as_matrix().T @ (np.asarray(p) - np.asarray(position))
    if pc[2] <= 1e-9:
        return None
    f = (height / 2) / np.tan(fov / 2)
    return float(f * pc[0] / pc[2] / (width / 2)), float(f * pc[1] / pc[2] / (height / 2))


def box(width: int) -> tuple[float, float, float]:
    """(left, right, half height) of the part of a view ``width`` px wide that the robot is kept in, in view
    coordinates: right of it is the control panel when the view is wide enough to float one."""
    right = 1.0 - 2.0 * PANEL_PX / width if width > 2.5 * PANEL_PX else 0.55
    return LEFT, min(0.55, right), HALF_HEIGHT


def outside(coords, width: int) -> bool:
    """True when view coordinates (view_coords) are behind the camera or outside :func:`box`."""
    if coords is None:
        return True
    left, right, half = box(width)
    return not (left <= coords[0] <= right and abs(coords[1]) <= half)


def recentre(position, wxyz, fov: float, width: int, height: int, p) -> np.ndarray:
    """The camera translation [m] (world frame) that puts the world point ``p`` at the centre of :func:`box`,
    at the same depth: the view's orientation, and so its orbit, are kept."""
    R = vtf.SO3(np.asarray(wxyz, dtype=np.float64)).as_matrix()
    pc = R.T @ (np.asarray(p, dtype=np.float64) - np.asarray(position, dtype=np.float64))
    left, right, _ = box(width)
    f = (height / 2) / np.tan(fov / 2)
    want = np.array([(left + right) / 2 * (width / 2) / f * pc[2], 0.0, pc[2]])
    return R @ (pc - want)


class CameraFollow:
    """Keeps the robot in every open view of ``server``; ``dragging(client_id)`` says whether that view's operator
    is dragging a handle.  ``on`` switches it (the Control tab's "Follow the robot")."""

    def __init__(self, server, dragging: Callable[[int], bool]):
        self.server = server
        self.dragging = dragging
        self.on = True
        self.moves = 0  # camera moves sent, for tests and the bench
        self._lock = threading.Lock()
        self._reported: dict[int, float] = {}  # client id → when its camera was last reported (monotonic s)
        self._sent: dict[int, tuple[float, np.ndarray]] = {}  # client id → (when, look-at sent) not yet applied
        server.on_client_connect(self._attach)
        server.on_client_disconnect(self._forget)

    def _attach(self, client) -> None:
        @client.camera.on_update
        def _(camera) -> None:
            with self._lock:
                self._reported[client.client_id] = time.monotonic()
                sent = self._sent.get(client.client_id)
                if sent is not None and np.linalg.norm(np.asarray(camera.look_at) - sent[1]) < APPLIED_TOL:
                    del self._sent[client.client_id]  # our move, applied: not the operator's hand

    def _forget(self, client) -> None:
        with self._lock:
            self._reported.pop(client.client_id, None)
            self._sent.pop(client.client_id, None)

    def update(self, tip, target) -> None:
        """Move each view that needs it (called by the render thread a few times a second)."""
        if not self.on:
            return
        now = time.monotonic()
        for client in list(self.server.get_clients().values()):
            cid = client.client_id
            with self._lock:
                sent = self._sent.get(cid)
                if sent is not None and now - sent[0] < SETTLE_S:
                    continue  # our last move is not reported applied yet
                self._sent.pop(cid, None)
                reported = self._reported.get(cid)
            if reported is None or (sent is None and now - reported < QUIET_S) or self.dragging(cid):
                continue  # no camera yet, the operator is moving it, or a drag is in progress
            cam = client.camera
            try:
                pose = (cam.position, cam.wxyz, cam.fov, cam.image_width, cam.image_height)
                look = np.asarray(cam.look_at, dtype=np.float64)
            except AssertionError:  # the view has not reported a camera yet
                continue
            if pose[3] <= 0 or pose[4] <= 0:
                continue
            if not (outside(view_coords(*pose, tip), pose[3]) or outside(view_coords(*pose, target), pose[3])):
                continue
            delta = recentre(*pose, target)  # where the tip is going
            with self._lock:
                self._sent[cid] = (now, look + delta)
            with client.atomic():  # viser moves the look-at with the position: a translation of the camera
                cam.position = np.asarray(cam.position, dtype=np.float64) + delta
            self.moves += 1
