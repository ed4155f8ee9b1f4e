"""The scene mesh of a live session and the robot's clearance to it, computed off the control thread.

A :class:`ClearanceMonitor` thread reads the newest Snapshot ``RATE_HZ`` times a second, computes the clearance
of the physical robot (its backbone as drawn, loaded or not) to the scene (app/obstacles.py), and keeps the
result in ``latest``.  A contact starting or ending is an event of the session log (``contact`` / ``contact_end``,
with the clearance and the points, SI); the log's ``clearance`` column holds the newest value the control thread
has seen (so it lags the step by up to 1/RATE_HZ).  Without a scene ``latest`` is None and the column NaN.
"""

from __future__ import annotations

import math
import threading
import time

from app.obstacles import Clearance, SceneMesh

RATE_HZ = 20.0


class ClearanceMonitor:
    def __init__(self, session, scene: SceneMesh | None = None):
        self.session = session
        self.scene: SceneMesh | None = None
        self.latest: Clearance | None = None
        self.latest_time_s = math.nan
        self.value_m = math.nan  # what the control thread logs (a float: one atomic read)
        self.contacts = 0  # contacts started so far
        self.version = 0  # bumped when the scene changes (the view redraws the mesh)
        self.seconds = 0.0  # the last query's wall time
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        if scene is not None:
            self.set_scene(scene)

    def set_scene(self, scene: SceneMesh | None) -> None:
        """Place a scene (None: remove it); recorded as a ``scene`` event.  A contact in progress ends with the
        scene it was with (a ``contact_end`` event, ``reason``: the scene was removed or replaced)."""
        with self._lock:
            old, ended = self.scene, self.latest
            self.scene = scene
            self.latest = None
            self.value_m = math.nan
            self.version += 1
        t = self.session.snapshot().time_s
        if ended is not None and ended.contact:
            self.session.log.event(
                "contact_end", t, scene=None if old is None else old.name,
                reason="the scene was removed" if scene is None else "the scene was replaced",
            )  # fmt: skip
        if scene is None:
            self.session.log.event("scene", t, scene=None)
        else:
            lo, hi = scene.mesh.bounds
            self.session.log.event(
                "scene", t, scene=scene.name, faces=len(scene.mesh.faces), watertight=scene.watertight,
                bounds_min_m=lo.tolist(), bounds_max_m=hi.tolist(),
            )  # fmt: skip
        self.update()

    def update(self) -> Clearance | None:
        """One query on the newest snapshot (the thread calls this; tests may too)."""
        with self._lock:
            scene = self.scene
        if scene is None:
            return None
        snap = self.session.snapshot()
        t0 = time.perf_counter()
        c = scene.clearance(snap.backbone_physical, snap.backbone_physical_s, snap.tube_ends, snap.outer_diameters)
        self.seconds = time.perf_counter() - t0
        was = self.latest is not None and self.latest.contact
        with self._lock:
            if scene is not self.scene:  # replaced meanwhile
                return None
            self.latest, self.latest_time_s, self.value_m = c, snap.time_s, c.clearance_m
        if c.contact != was:
            if c.contact:
                self.contacts += 1
            self.session.log.event(
                "contact" if c.contact else "contact_end", snap.time_s, clearance_m=c.clearance_m,
                robot_point_m=c.robot_point.tolist(), mesh_point_m=c.mesh_point.tolist(), s_m=c.s_m,
            )  # fmt: skip
        return c

    def state(self) -> dict:
        """For /api/state: clearance_mm (None without a scene), contact, the two points (mm)."""
        c = self.latest
        if self.scene is None or c is None:
            return {"clearance_mm": None, "contact": False, "scene": None if self.scene is None else self.scene.name}
        return {
            "clearance_mm": c.clearance_m * 1e3,
            "contact": c.contact,
            "scene": self.scene.name,
            "closest_robot_mm": (c.robot_point * 1e3).tolist(),
            "closest_scene_mm": (c.mesh_point * 1e3).tolist(),
            "at_s_mm": c.s_m * 1e3,
            "time_s": self.latest_time_s,
            "contacts": self.contacts,
        }

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="ctr-clearance", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(1.0 / RATE_HZ):
            try:
                self.update()
            except Exception as exc:  # a query problem must not stop the monitor; say it once
                if not getattr(self, "_said", False):
                    self._said = True
                    print(f"ctr-teleop: clearance query failed: {exc!r}")
