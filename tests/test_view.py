"""What the view computes for drawing, checked against the model: plot decimation and units, the S cue, the
rotation stripes (against the backbone's own curvature), the compliance ellipsoid (against C_f's singular
values), the map images' axes; and the keyboard's nudge path through the API and the served viewer page."""

import httpx
import numpy as np
import pytest
from conftest import run_steps

from app.live.control.snapshot import EMPTY
from app.live.view.drawing import CUE_DANGER, CUE_NEAR, CUE_OK, cue_colour, ellipsoid_vertices, rotation_marks
from app.live.view.heatmaps import _pixel, _render, sigma_range
from app.live.view.plots import PlotHistory, decimate, length_unit
from ctr_core import presets
from ctr_core.kinematics import WANT_BACKBONE, WANT_COMPLIANCE, kernel
from ctr_core.maps import relative_angle_map

TABLE3 = presets.get("table3")


def test_decimation_keeps_every_peak_and_dip():
    t = np.arange(100_000) * 0.01
    y = np.sin(t)
    y[31_337] = 50.0  # a spike of one sample (a snap)
    y[77_777] = -40.0
    d = decimate(np.column_stack([t, y]), 1000)
    assert len(d) <= 1000 and d[:, 1].max() == 50.0 and d[:, 1].min() == -40.0
    assert np.all(np.diff(d[:, 0]) >= 0) and d[0, 0] == 0.0 and d[-1, 0] == t[-1]


@pytest.mark.parametrize("n, max_points", [(1001, 1000), (12_345, 500), (99_999, 1000), (50_000, 7)])
def test_decimation_is_each_buckets_extremes_in_their_order(n, max_points):
    """Against the definition, one bucket at a time: its first and last times, and per column the rows of its
    finite minimum and maximum (the first of equal ones; a column with none gives the bucket's first row)."""
    rng = np.random.default_rng(n)
    d = np.column_stack([np.arange(n) * 0.005, rng.normal(size=(n, 3))])
    d[rng.integers(0, n, n // 10), 1] = np.nan
    d[: n // 3, 2] = np.nan  # a column without one finite value in many buckets
    d[rng.integers(0, n, n // 50), 3] = np.inf
    got = decimate(d, max_points)
    size = -(-n // (max_points // 2))
    assert len(got) <= max_points and got.shape == (2 * len(range(0, n, size)), 4)
    for k, s in enumerate(range(0, n, size)):
        seg = d[s : s + size]
        assert got[2 * k, 0] == seg[0, 0] and got[2 * k + 1, 0] == seg[-1, 0]
        for c in range(1, 4):
            v = seg[:, c]
            ok = np.isfinite(v)
            lo = int(np.argmin(np.where(ok, v, np.inf)))
            hi = int(np.argmax(np.where(ok, v, -np.inf)))
            np.testing.assert_array_equal(got[2 * k : 2 * k + 2, c], (v[min(lo, hi)], v[max(lo, hi)]))


def test_history_windows_and_snap_markers():
    h = PlotHistory(capacity=8)
    for k in range(3000):  # grows past its first capacity
        h.add(k * 0.1, 1.0, 0.5, 1e-6, 2e-6, 0.03)
    assert not h.add(10.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # time did not move on (paused): nothing new
    h.add_snap("a", 299.0, -0.1, 3e-3, 1.0)
    h.add_snap("a", 299.0, -0.1, 3e-3, 1.0)  # the same snap again: one marker
    v = h.view(10.0)
    assert v["t"][0] >= 299.9 - 10.0 - 1e-9 and v["t"][-1] == pytest.approx(299.9)
    assert np.count_nonzero(np.isfinite(v["snap_S"])) == 1 and np.nanmax(v["snap_e"]) == 3e-3
    assert len(h.view(None)["t"]) <= 500 and h.view(None)["t"][0] == 0.0


@pytest.mark.parametrize("m, unit", [(2e-2, "mm"), (4e-4, "µm"), (3e-9, "nm"), (float("nan"), "mm")])
def test_error_unit_never_leaves_every_tick_at_zero(m, unit):
    label, k = length_unit(m)
    assert label == unit and (not np.isfinite(m) or m * k >= 1.0)


def test_cue_colours():
    assert cue_colour(5.0, 0.0) == CUE_OK
    assert cue_colour(0.5, 0.0) == CUE_NEAR  # near 0
    assert cue_colour(2.4, 2.0) == CUE_NEAR  # near S*
    assert cue_colour(1.5, 2.0) == CUE_DANGER  # below S*
    assert cue_colour(-0.1, -1.0) == CUE_DANGER and cue_colour(float("nan"), 0.0) == CUE_DANGER


def _solve(q):
    return kernel(TABLE3.params, np.asarray(q, float), 2e-3, 0.0, WANT_BACKBONE | WANT_COMPLIANCE, EMPTY, 1e-6)


@pytest.mark.parametrize("q", [[0, 0, 0, 0.02, 0.02, 0.02], [0.3, 1.2, -0.7, 0.025, 0.02, 0.015]])
def test_rotation_stripe_of_the_innermost_tube_lies_on_its_inner_side(q):
    """Beyond the other tubes only tube 1 bends the backbone, so the stripe's side must be the direction the
    backbone curves toward, whatever ψ_1.  There the backbone is a circular arc (no torsion at a free tip), and
    at a node with equal steps on both sides central differences give that direction exactly."""
    sol = _solve(q)
    p, s, R = sol.node_p, sol.node_s, sol.node_R
    ends = np.array([0.15 + sol.beta[0], 0.10 + sol.beta[1], 0.05 + sol.beta[2]])
    radii = np.array([t.outer_diameter / 2 for t in TABLE3.tubes])
    segs, cols = rotation_marks(p, s, R, np.asarray(q[:3], float), ends, radii)
    assert segs.shape[1:] == (2, 3) and cols.shape == segs.shape and len(segs) >= 3
    curv = np.zeros_like(p)
    curv[1:-1] = p[2:] - 2 * p[1:-1] + p[:-2]  # toward the centre of a circular arc through three even nodes
    inner = segs[: int(np.argmax(np.linalg.norm(segs[1:, 0] - segs[:-1, 1], axis=1) > 1e-9)) + 1]  # tube 1's stripe
    checked = 0
    for point in np.r_[inner[:, 0], inner[-1:, 1]]:
        k = int(np.argmin(np.linalg.norm(p - point, axis=1)))
        even = 0 < k < len(s) - 1 and abs((s[k + 1] - s[k]) - (s[k] - s[k - 1])) < 1e-12
        if even and abs(np.linalg.norm(p[k] - point) - 1.15 * radii[0]) < 1e-4:  # beside this node
            side = (point - p[k]) / np.linalg.norm(point - p[k])
            np.testing.assert_allclose(side, curv[k] / np.linalg.norm(curv[k]), atol=2e-3)
            checked += 1
    assert checked >= 1


def test_compliance_ellipsoid_is_the_deflection_under_the_chosen_force():
    sol = _solve([0.3, 1.2, -0.7, 0.025, 0.02, 0.015])
    Cf = sol.C[:3, :3]
    v = ellipsoid_vertices(sol.tip_position, Cf, 0.5) - sol.tip_position
    radius = np.linalg.norm(v, axis=1)
    sv = np.linalg.svd(Cf, compute_uv=False)
    assert radius.max() == pytest.approx(0.5 * sv[0], rel=0.05) and radius.max() <= 0.5 * sv[0] * (1 + 1e-6)
    assert radius.min() >= 0.5 * sv[-1] * (1 - 1e-6) and sv[0] == pytest.approx(sol.sigma_c)


def test_map_images_have_their_axes_where_the_dots_go():
    m = relative_angle_map(TABLE3, np.array([0.02, 0.02, 0.02]), resolution=24, compliance=True)
    a, b, box = _render(m, 2.0, sigma_range(m))
    left, top, right, bottom = box
    assert a.shape == b.shape and 0 < left < right < a.shape[1] and 0 < top < bottom < a.shape[0]
    row, col = _pixel((0.0, 0.0), box)
    assert abs(row - (top + bottom) / 2) <= 1 and abs(col - (left + right) / 2) <= 1
    assert _pixel((np.pi, -np.pi), box) == (top, left) and _pixel((-np.pi, np.pi), box) == (bottom, right)
    # the stability boundary (S = 0) is drawn in red inside the axes, and the S* contour in white
    inside = a[top : bottom + 1, left : right + 1].astype(int)
    assert (np.abs(inside - (230, 30, 30)).sum(axis=2) == 0).sum() > 50
    assert (inside.sum(axis=2) == 765).sum() > 20
    lo, hi = sigma_range(m)
    assert lo < np.nanmedian(np.where(m.stable, m.sigma_c, np.nan)) * 1e3 < hi


# ---------------------------------------------------------------------- keyboard path (API + served page)
def test_nudges_add_up_in_the_control_thread(app):
    api = app.api_url
    httpx.post(api + "api/target", json={"x": 0.0, "y": -30.0, "z": 45.0}).raise_for_status()
    for d in ({"dx_mm": 1.0}, {"dx_mm": 1.0}, {"dz_mm": -2.5}, {"dy_mm": 0.2}):
        httpx.post(api + "api/target/nudge", json=d).raise_for_status()
    np.testing.assert_allclose(app.session.snapshot().target, np.array([2.0, -29.8, 42.5]) * 1e-3, atol=1e-12)
    assert httpx.post(api + "api/target/nudge", json={"dx_mm": 60.0}).status_code == 422  # at most 50 mm a press
    assert httpx.post(api + "api/target/nudge", json={"dx_mm": "1"}).status_code == 422


def test_the_viewer_page_may_send_nudges_and_no_other_site_may(app):
    api = app.api_url + "api/target/nudge"
    viewer = f"http://127.0.0.1:{app.port}"
    pre = {"Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "content-type"}
    r = httpx.options(api, headers={"Origin": viewer, **pre})
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == viewer
    r = httpx.options(api, headers={"Origin": "http://evil.example", **pre})
    assert "access-control-allow-origin" not in r.headers
    assert httpx.post(api, json={"dx_mm": 1.0}, headers={"Origin": viewer}).status_code == 200
    assert httpx.post(api, json={"dx_mm": 1.0}, headers={"Origin": "http://evil.example"}).status_code == 403


def test_the_served_viewer_page_carries_the_extras(app):
    page = httpx.get(f"http://127.0.0.1:{app.port}/").text
    head = page[: page.index("</head>")] if "</head>" in page else page[:5000]
    assert "window.__CTR_TELEOP__" in head and f'"api_port": {app.api_port}' in head
    assert "api/target/nudge" in head
    assert page.index("__CTR_TELEOP__") < page.index("<script data-p")  # before viser's client: its listeners first


def test_the_readout_shows_the_numbers_the_api_answers(sess):
    """One reading of the state: the 3D view's readout is drawn from the API's state dict, so the two agree to the
    digit; a value that is not finite (σ_C at a snap) is a dash in the view and null in the API."""
    from app.live.api.state import state_dict, state_json
    from app.live.view.tabs.control import readout_html

    run_steps(sess, 20)
    st = state_dict(sess)
    text = readout_html(st)
    assert "tip: " + ", ".join(f"{v:.3f}" for v in state_json(sess)["tip_mm"]) + " mm" in text
    assert f"σ_C = {st['sigma_c_mm_per_n']:.1f} mm/N" in text and f"t = {st['time_s']:.2f} s" in text
    assert f"physical S = {st['physical_stability']:.3f}" in text
    gone = {**st, "sigma_c_mm_per_n": None, "physical_stability": None}
    assert "σ_C = — mm/N" in readout_html(gone) and "physical S = —" in readout_html(gone)
    held = {**st, "reachable": False, "out_of_reach_mm": 3.19, "held_by": "the stability barrier (S = 0.114, S* = 0)"}
    assert "it may be reachable another way" in readout_html(held)
    retreat = {**held, "way_out": "held: planning a stable way out through home (S > 0.05)"}
    text = readout_html(retreat)
    assert "<b>way out of the trap</b>: held: planning a stable way out" in text and "another way" not in text


def test_at_home_the_gizmo_is_turned_so_its_arrows_clear_the_tubes(sess):
    """Seen from the framing camera at home, an unturned gizmo's x/y arrows point along the inner tube behind the
    tip; the chosen half turn points every arrow away from it."""
    from app.live.view.drawing import GIZMO_TURNS, gizmo_turn_scores
    from app.live.view.scene import RobotScene

    snap = sess.snapshot()
    pos, look = RobotScene.framing(snap)
    b = snap.backbone_physical
    scores = gizmo_turn_scores(b[-1] - b[-2], np.subtract(look, pos))
    v = np.subtract(look, pos) / np.linalg.norm(np.subtract(look, pos))
    behind = -(b[-1] - b[-2])
    behind = behind - behind.dot(v) * v
    behind /= np.linalg.norm(behind)

    def along(turn, k):  # how far arrow k of a turn points along the tubes on the screen
        a = GIZMO_TURNS[turn][0][k] * np.eye(3)[k]
        return float(np.dot(a - a.dot(v) * v, behind))

    assert max(along(0, 0), along(0, 1)) > 0.5  # unturned: the x or y arrow lies along the tubes
    best = int(np.argmax(scores))
    assert best != 0 and scores[best] > scores[0] + 1.0, scores
    assert along(best, 0) < 0.05 and along(best, 1) < 0.05, [along(best, k) for k in range(3)]
    signs = np.asarray(GIZMO_TURNS[best][0])
    w, x, y, z = GIZMO_TURNS[best][1]  # its quaternion turns each axis to its sign
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R, np.diag(signs), atol=1e-12)


def test_every_character_the_app_draws_has_a_glyph():
    """No tofu boxes: each non-ASCII character in the live app's text (app/, static/*.js) is in matplotlib's
    font (the maps and figures) and, where fontconfig is there (the browser tests' machine), in a font the
    browser can fall back to."""
    import re
    import shutil
    import subprocess
    from pathlib import Path

    from matplotlib import font_manager, ft2font

    root = Path(__file__).resolve().parents[1]
    files = [*(root / "app").rglob("*.py"), *(root / "static").glob("*.js"), root / "static" / "index.html"]
    chars = sorted({c for p in files for c in re.findall(r"[^\x00-\x7F]", p.read_text(encoding="utf-8"))})
    assert len(chars) > 20  # σ, θ, ψ, →, ·, …
    font = ft2font.FT2Font(font_manager.findfont("DejaVu Sans"))
    assert [c for c in chars if font.get_char_index(ord(c)) == 0] == []
    if shutil.which("fc-list"):
        lacking = [
            c
            for c in chars
            if not subprocess.run(["fc-list", f":charset={ord(c):x}"], capture_output=True, text=True).stdout.strip()
        ]
        assert lacking == [], [hex(ord(c)) for c in lacking]


def test_the_camera_follow_puts_the_point_at_the_centre_of_the_free_box():
    """follow.recentre translates the camera (orientation kept) so that the point lands at the centre of the part
    of the view left of the control panel, at the same depth; outside() tells what leaves that part."""
    import viser.transforms as vtf

    from app.live.view.follow import box, outside, recentre, view_coords

    rng = np.random.default_rng(3)
    for width, height in ((1280, 800), (700, 900)):
        left, right, half = box(width)
        assert -1 < left < right <= 0.55 and 0 < half < 1
        if width > 1100:
            assert right < 1 - 2 * 400 / width  # never under the panel
        for _ in range(20):
            wxyz = vtf.SO3.sample_uniform(rng).wxyz
            pos = rng.normal(size=3) * 0.05
            R = vtf.SO3(wxyz).as_matrix()
            p = pos + R @ np.array([*rng.uniform(-0.02, 0.02, 2), 0.08])  # in front of the camera
            fov = 0.9
            d = recentre(pos, wxyz, fov, width, height, p)
            x, y = view_coords(pos + d, wxyz, fov, width, height, p)
            assert abs(x - (left + right) / 2) < 1e-9 and abs(y) < 1e-9
            assert not outside((x, y), width)
            depth = lambda c: (R.T @ (p - c))[2]  # noqa: E731
            assert abs(depth(pos + d) - depth(pos)) < 1e-12  # not zoomed
    assert outside(None, 1280) and outside((0.0, 0.6), 1280) and outside((0.5, 0.0), 1280)
    assert not outside((-0.5, 0.45), 1280)
