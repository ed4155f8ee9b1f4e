"""What the tabs share: the callback wrapper that refuses with a notification, and the plot and colour helpers."""

from __future__ import annotations

import contextlib
import time

import viser

PLOT_PADDING = (12, 24, 0, 0)  # px: top, right, bottom, left (the top tick's label is not cut by the title)


class Callbacks:
    """Wraps each GUI callback: it records the input (``events``: (time, label, value), for tests and the
    bench), turns a refusal (ValueError, TimeoutError) into a red notification to the client who caused it, and
    ignores what the render thread itself sets while :meth:`syncing` (state changed elsewhere, shown here)."""

    def __init__(self, events, notify):
        self.events, self.notify = events, notify
        self.active = False

    def __call__(self, fn):
        def cb(event: viser.GuiEvent) -> None:
            if self.active and event.client is None:  # our own sync from the render thread, not a user
                return
            self.events.append(
                (time.perf_counter(), getattr(event.target, "label", "?"), getattr(event.target, "value", None))
            )
            try:
                fn(event)
            except (ValueError, TimeoutError) as exc:
                self.notify(event.client, "Refused", str(exc), "red")

        return cb

    @contextlib.contextmanager
    def syncing(self):
        self.active = True
        try:
            yield
        finally:
            self.active = False


def snap_series(fill: str, label: str = "snap"):
    """Markers only (NaN between them); left out of the autoscale, which NaN would break."""
    return viser.uplot.Series(
        label=label, stroke=fill, width=0, auto=False, points={"show": True, "size": 9, "fill": fill, "space": 0}
    )


def hex_colour(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)
