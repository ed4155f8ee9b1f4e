"""The 3D view's compile panel while the kernels compile (app/live/control/kernels.py)."""

from __future__ import annotations

import threading

from app.live.control.kernels import Kernels


class StartPanel:
    """The compile panel in the 3D view until the loop runs (a progress bar and what compiles)."""

    def __init__(self, server, kernels: Kernels):
        self.kernels = kernels
        g = server.gui
        self.title = g.add_markdown("**ctr-teleop** is starting")
        self.bar = g.add_progress_bar(0.0, animated=True)
        self.text = g.add_markdown(self._text())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ctr-start-panel", daemon=True)
        self._thread.start()

    def _text(self) -> str:
        p = self.kernels.progress()
        return f"{self.kernels.status}. {p['elapsed_s']:.0f} s so far (2 to 4 minutes on a 2-core machine)."

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            p = self.kernels.progress()
            self.bar.value = 100.0 * p["done"] / max(1, p["total"])
            self.text.content = self._text()

    def remove(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for h in (self.title, self.bar, self.text):
            h.remove()
