"""The Maps tab: S and σ_C over the relative tip angles at the robot's exposed lengths (Fig. 5), computed in the
work pool (app/live/view/heatmaps.py) with the robot and its trail on them; the θ_2 curves for two tubes, a chosen
pair for more than three; and the workspace view (app/live/view/workspace.py)."""

from __future__ import annotations

import collections

import numpy as np
import viser

from app.live.view.heatmaps import FIG_PX, Heatmaps, axis_angles
from app.live.view.workspace import WorkspaceView
from ctr_core import presets
from ctr_core.maps import wrap

HEATMAP_HZ = 4.0  # the maps are requested and redrawn this often


class MapsTab:
    def __init__(self, g, session, heatmaps: Heatmaps, notify, replay: bool, scene=None):
        self.heatmaps = heatmaps
        self._trail = collections.deque(maxlen=int(2 * HEATMAP_HZ * 4))
        self._trail_pair = None
        self._drawn = None  # what the map images show now (map, trail): redrawn only when it changes
        self._n = None  # the tube count the tab is laid out for
        g.add_markdown(
            "S and σ_C over the relative tip angles θ_2 (up) and θ_3 (right) at the current r (Fig. 5). "
            "Red line: the stability boundary (S = 0); white dashed: S = S*; red dot: the robot; white: its trail."
        )
        blank = np.full((FIG_PX[1], FIG_PX[0], 3), 255, np.uint8)
        self.dd_pair = g.add_dropdown(
            "Map pair", ("θ_2 × θ_3",), hint="the two relative angles on the axes; the others held at the robot's"
        )
        z = np.zeros(1, np.float32)
        deg_axis = (viser.uplot.Axis(label="θ_2 (deg)"), viser.uplot.Axis())
        marker = viser.uplot.Series(
            label="robot", stroke="red", width=0, auto=False, points={"show": True, "size": 9, "fill": "red"}
        )
        self.plot_curve_s = g.add_uplot(
            (z, z, z),
            (viser.uplot.Series(label="θ_2 (deg)"), viser.uplot.Series(label="S", stroke="green", width=2), marker),
            title="S over θ_2 (two tubes)",
            aspect=2.0,
            axes=deg_axis,
            visible=False,
        )
        self.plot_curve_c = g.add_uplot(
            (z, z, z),
            (
                viser.uplot.Series(label="θ_2 (deg)"),
                viser.uplot.Series(label="σ_C (mm/N)", stroke="purple", width=2),
                marker,
            ),
            title="σ_C over θ_2 (mm/N, log; stable part)",
            aspect=2.0,
            axes=deg_axis,
            scales={"y": viser.uplot.Scale(distr=3, log=10)},
            visible=False,
        )
        self.img_s = g.add_image(blank, label="S (truncated to 0…1)", format="jpeg")
        self.img_c = g.add_image(blank, label="σ_C (log scale, stable region)", format="jpeg")
        self.md_maps = g.add_markdown("computing…")
        self.workspace = None if replay else WorkspaceView(g, session, notify, scene)

    def new_robot(self) -> None:
        self._trail.clear()

    @staticmethod
    def _pairs(n: int) -> list[str]:
        return [f"θ_{j} × θ_{k}" for j in range(2, n + 1) for k in range(j + 1, n + 1)]

    def _layout(self, n: int) -> None:
        """Show what a robot of n tubes has: the θ_2 curve (2 tubes), the map (3), the map of a chosen pair (more)."""
        self._n = n
        self._trail.clear()
        self.dd_pair.options = tuple(self._pairs(n)) if n > 3 else ("θ_2 × θ_3",)
        self.dd_pair.value = self.dd_pair.options[0]
        self.dd_pair.visible = n > 3
        for h in (self.plot_curve_s, self.plot_curve_c):
            h.visible = n == 2
        for h in (self.img_s, self.img_c):
            h.visible = n >= 3

    def draw(self, snap) -> None:
        n = snap.n
        if n != self._n:
            self._layout(n)
        if n == 2:
            pair = (2,)
        else:
            j, k = (int(t.split("_")[1]) for t in self.dd_pair.value.split(" × ")) if n > 3 else (2, 3)
            pair = (j, k)
        q = snap.q_physical
        self.heatmaps.request(presets.get(snap.preset), q[n:], snap.threshold, pair, wrap(q[1:n] - q[0]))
        th = axis_angles(q, pair)
        if self._trail and len(self._trail[-1]) != len(th) or self._trail_pair != pair:
            self._trail.clear()
            self._trail_pair = pair
        self._trail.append(th)
        m = self.heatmaps.map
        if m is None or m.pair != pair or len(m.r) != n:
            return  # the map of this robot and pair is on its way
        key = (self.heatmaps.version, len(self._trail), tuple(np.round(np.degrees(th), 1)))
        if key == self._drawn:  # nothing new to draw: no image to encode and send
            return
        self._drawn = key
        if len(pair) == 1:
            self._curves(m, th)
        else:
            imgs = self.heatmaps.images(q, list(self._trail))
            if imgs is None:
                return
            self.img_s.image, self.img_c.image = imgs
        where = np.round(np.degrees(th), 0).tolist()
        held = [f"θ_{k} = {np.degrees(wrap(q[k - 1] - q[0])):.0f}°" for k in range(2, n + 1) if k not in pair]
        self.md_maps.content = (
            f"map at r = {np.round(m.r * 1e3, 1).tolist()} mm · {m.stable.mean() * 100:.0f} % stable · robot at "
            f"{', '.join(f'θ_{k}' for k in pair)} = {where}°" + (f" · held: {', '.join(held)}" if held else "")
        )

    def _curves(self, m, th) -> None:
        """Two tubes: S and σ_C over θ_2, the robot marked."""
        deg = np.degrees(m.theta2).astype(np.float32)
        mark = np.full(len(deg), np.nan, np.float32)
        mark[int(np.argmin(np.abs(m.theta2 - th[0])))] = 1.0
        S = m.stability[:, 0]
        sig = np.where(m.stable[:, 0], m.sigma_c[:, 0] * 1e3, np.nan)
        self.plot_curve_s.data = (deg, S.astype(np.float32), mark * np.float32(np.nanmax(S)))
        ok = np.isfinite(sig)
        self.plot_curve_c.data = (deg[ok], sig[ok].astype(np.float32), (mark * np.float32(np.nanmax(sig)))[ok])
