"""Replay in real headless Chromium: a recorded live session, replayed from its folder, shows at each time the
page names the tip the log recorded then.  Its own module: the browser of tests/test_browser.py is closed first
(Playwright's sync API allows one at a time per thread)."""

import os
import time

import httpx
import numpy as np
import pytest
from browser import browser_page, chromium_available, open_viewer, wait_until

from app.live.server import App

if not chromium_available():
    if os.environ.get("CTR_REQUIRE_BROWSER"):
        raise RuntimeError("CTR_REQUIRE_BROWSER is set but /usr/bin/chromium is missing")
    pytest.skip("Debian chromium is not installed", allow_module_level=True)


def _readout_t_tip(page):
    """(t, tip mm) as the page's readout shows them."""
    import re

    text = page.get_by_text("tip:").first.inner_text()  # the readout (one element, a line each)
    t = float(re.search(r"t = ([0-9.]+) s", text).group(1))
    tip = [float(v) for v in re.search(r"tip: (-?[0-9.]+), (-?[0-9.]+), (-?[0-9.]+) mm", text).groups()]
    return t, np.array(tip)


@pytest.mark.slow
def test_replay_shows_the_recorded_tip_at_the_recorded_time(tmp_path):
    """Record a live session, replay its folder: while it plays, scrubbed to the end and back to the start, the
    page shows at each time it names the tip the log recorded at that time (to the readout's 0.001 mm)."""
    from app.live.replay.serve import ReplayApp

    rec = App(port=0, api_port=0, sessions_dir=tmp_path / "sessions").start()
    try:
        for p in ([5e-3, -20e-3, 50e-3], [-8e-3, -15e-3, 52e-3], [0.0, -25e-3, 48e-3]):
            rec.session.set_target(p)
            time.sleep(0.7)
        folder = rec.session.log.path
    finally:
        rec.stop()
    table = rec.session.log.table()
    t_log = table.column("time").to_numpy()
    tips = np.column_stack([table.column(f"tip_physical_{a}").to_numpy() for a in "xyz"]) * 1e3

    def recorded_at(t):
        return tips[int(np.searchsorted(t_log, t + 1e-9, side="right") - 1)]

    app = ReplayApp(folder, port=0, api_port=0).start()
    try:
        with browser_page(f"http://127.0.0.1:{app.port}/?hideViserLogo") as cm:
            _, page = cm
            open_viewer(app, cm)
            assert wait_until(lambda: page.get_by_text("tip:").count() >= 1)
            # a replay shows no live controls (every command would be refused) and no loop statistics
            readout = page.get_by_text("tip:").first.inner_text()
            assert "recorded step" in readout and "nan" not in readout and "Hz" not in readout, readout
            assert page.get_by_label("Stability-aware").count() == 0 and page.get_by_label("Preset").count() == 0
            assert page.get_by_label("Compliance ellipsoid").count() == 1  # the view's own options stay
            with httpx.Client(
                base_url=app.api_url, timeout=10.0
            ) as c:  # slow: under load it must not end while sampled
                assert c.put("/api/replay", json={"speed": 0.5}).status_code == 200
            page.get_by_role("button", name="Play the replay").click()
            seen = []
            for _ in range(4):
                time.sleep(0.4)
                seen.append(_readout_t_tip(page))
            page.get_by_role("button", name="Pause the replay").click()
            with httpx.Client(base_url=app.api_url, timeout=10.0) as c:
                assert c.put("/api/replay", json={"time_s": float(t_log[-1])}).status_code == 200
                assert wait_until(lambda: _readout_t_tip(page)[0] == round(float(t_log[-1]), 2))
                seen.append(_readout_t_tip(page))
                assert c.put("/api/replay", json={"speed": 3.0}).status_code == 422
                r = c.post("/api/target", json={"x": 1.0, "y": 0.0, "z": 50.0})  # a live command: read-only, in JSON
                assert r.status_code == 405 and "read-only" in r.json()["detail"] and r.json()["replay"] is True
            row = page.get_by_text("Time (s)").first.locator("xpath=../../..")
            box = row.locator("input.mantine-NumberInput-input")  # the timeline's number box: typed, then Enter
            # the page's box has the end time first: typed before it arrived, the text would be replaced by it
            assert wait_until(lambda: abs(float(box.input_value() or "nan") - float(t_log[-1])) < 1e-3)
            box.fill("1.2")
            box.press("Enter")
            ok = wait_until(lambda: _readout_t_tip(page)[0] == 1.2)
            assert ok, (_readout_t_tip(page), box.input_value(), [e for e in app.viewer.events if e[1] == "Time (s)"])
            seen.append(_readout_t_tip(page))
        times = [t for t, _ in seen]
        assert len(set(times)) >= 4 and max(times[:4]) > 0.0  # it played
        for t, tip in seen:
            # the readout rounds t to 0.01 s: the recorded tip of some step within that 0.01 s matches to 0.001 mm
            cands = [recorded_at(t + d) for d in np.arange(-0.005, 0.0051, 0.005)]
            assert min(np.abs(c - tip).max() for c in cands) <= 0.0015, (t, tip)
    finally:
        app.stop()
