"""The Plots tab: S (with S*), the tip errors and σ_C over simulation time, snaps as dots; in a replay, a marker
at the replay time.  The history is the whole session (app/live/view/plots.py); a window selects what is sent."""

from __future__ import annotations

import numpy as np
import viser

from app.live.view.plots import WINDOWS, PlotHistory, length_unit
from app.live.view.tabs.common import PLOT_PADDING, snap_series


class PlotsTab:
    def __init__(self, g, session, replay: bool):
        self.session, self.replay = session, replay
        self.history = PlotHistory()  # the whole session, on simulation time (plots.py)
        self.dd_window = g.add_dropdown(
            "Window", tuple(WINDOWS), initial_value="whole session" if replay else "last 60 s"
        )
        self.cb_freeze = g.add_checkbox(
            "Freeze", False, hint="stop updating the plots, to zoom (drag across a plot; double-click: back)"
        )
        x = np.zeros(1)
        sc = {"x": viser.uplot.Scale(time=False, auto=True)}
        ax = (viser.uplot.Axis(label="simulation time t (s)"), viser.uplot.Axis())
        cursor = (snap_series("black", "replay time"),) if replay else ()
        xs = (x,) if replay else ()
        self.plot_s = g.add_uplot(
            (x, x, x, x, *xs),
            (
                viser.uplot.Series(label="t (s)"),
                viser.uplot.Series(label="S (physical)", stroke="green", width=2),
                viser.uplot.Series(label="S*", stroke="gray", width=1, dash=(6, 4)),
                snap_series("magenta"),
                *cursor,
            ),
            title="Stability S (dashed: S*; dots: snaps)",
            aspect=2.0,
            scales=sc,
            axes=ax,
            padding=PLOT_PADDING,
        )
        self.plot_e = g.add_uplot(
            (x, x, x, x, *xs),
            self._error_series("mm"),
            title="Tip error (mm)",
            aspect=2.0,
            scales=sc,
            axes=ax,
            padding=PLOT_PADDING,
        )
        self._error_unit = "mm"
        self.plot_c = g.add_uplot(
            (x, x, x, *xs),
            (
                viser.uplot.Series(label="t (s)"),
                viser.uplot.Series(label="σ_C (mm/N)", stroke="purple", width=2),
                snap_series("magenta"),
                *cursor,
            ),
            title="Compliance σ_C (mm/N, log scale)",  # no room for more: the tab is 365 px wide
            aspect=2.0,
            scales={**sc, "y": viser.uplot.Scale(distr=3, log=10)},
            axes=(ax[0], viser.uplot.Axis(ticks={"size": 4, "stroke": "#c8c8c8"})),  # short minor ticks
            padding=PLOT_PADDING,
        )
        self.md_plots = g.add_markdown("")

    def _error_series(self, unit: str):
        return (
            viser.uplot.Series(label="t (s)"),
            viser.uplot.Series(label=f"model ({unit})", stroke="blue", width=2),
            viser.uplot.Series(label=f"physical ({unit})", stroke="red", width=2),
            snap_series("magenta"),
        ) + ((snap_series("black", "replay time"),) if self.replay else ())

    def add(self, snap) -> None:
        """One Snapshot into the history (a live session; a replay's history is the whole recording at once)."""
        self.history.add(
            snap.time_s, snap.stability_physical, snap.threshold, snap.error_model, snap.error_physical, snap.sigma_c
        )
        for ev in snap.snaps:
            self.history.add_snap(
                (snap.preset, ev.time), ev.time, ev.stability_after, snap.error_physical, snap.sigma_c
            )

    def draw(self) -> None:
        if self.cb_freeze.value:
            return
        v = self.history.view(WINDOWS[self.dd_window.value])
        t = v["t"]
        if len(t) == 0:
            return
        unit, k = length_unit(float(np.nanmax(np.abs(np.r_[v["e_model"], v["e_physical"]]))))
        if unit != self._error_unit:
            self._error_unit = unit
            self.plot_e.series = self._error_series(unit)
            self.plot_e.title = f"Tip error ({unit})"
        f4 = np.float32  # display precision, half the bytes to every tab

        def cursor(values, ok):  # replay: a marker on the curve at the replay time (NaN elsewhere)
            if not self.replay:
                return ()
            out = np.full(len(values), np.nan)
            idx = np.flatnonzero(ok)
            if len(idx):
                j = idx[int(np.argmin(np.abs(t[idx] - self.session.time_now())))]
                out[j] = values[j]
            return (out,)

        ok = np.isfinite(v["S"]) & np.isfinite(v["e_model"]) & np.isfinite(v["e_physical"])
        self.plot_s.data = tuple(a[ok].astype(f4) for a in (t, v["S"], v["S*"], v["snap_S"], *cursor(v["S"], ok)))
        e_p = v["e_physical"] * k
        self.plot_e.data = tuple(
            a[ok].astype(f4) for a in (t, v["e_model"] * k, e_p, v["snap_e"] * k, *cursor(e_p, ok))
        )
        ok = np.isfinite(v["sigma_c"]) & (v["sigma_c"] > 0)  # a log scale: inf at a snap is left out
        sig = v["sigma_c"] * 1e3
        self.plot_c.data = tuple(a[ok].astype(f4) for a in (t, sig, v["snap_sigma"] * 1e3, *cursor(sig, ok)))
        span = f"{t[0]:.1f}–{t[-1]:.1f} s" if len(t) else "—"
        self.md_plots.content = (
            f"simulation time {span} · {self.history.n} samples kept (the whole session) · "
            f"{len(self.history.snaps)} snap(s)"
        )
