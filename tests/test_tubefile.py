"""Tube sets as files (ctr_core/tubefile.py): the shipped presets are files and give the same numbers as before,
a file round-trips, every bad file gets one line naming the tube and the field, and 2- to 6-tube robots run
through `simulate`, the live Session and `PUT /api/robot`."""

import json
import subprocess
import sys

import httpx
import numpy as np
import pytest
from conftest import run_steps

from app.live.control.session import Session
from ctr_core import presets, solve, tubefile
from ctr_core.simulate import home, simulate
from ctr_core.trajectories import Regulation
from ctr_core.tubefile import TubeFileError

GOOD = {
    "outer_diameter_mm": 1.1,
    "inner_diameter_mm": 1.0,
    "length_mm": 150,
    "straight_length_mm": 100,
    "curvature_per_m": 30,
    "youngs_modulus_gpa": 50,
    "poisson_ratio": 0.33,
    "r_min_mm": 1,
    "r_max_mm": 40,
}


def robot(n: int, name: str | None = None) -> dict:
    """n nested tubes, innermost first (0.6 mm OD, 0.3 mm steps), shorter and more curved outward."""
    tubes = []
    for i in range(n):
        od = 0.6 + 0.3 * i
        tubes.append(
            {
                "outer_diameter_mm": od,
                "inner_diameter_mm": (0.6 + 0.3 * (i - 1) + 0.05) if i else 0.4,
                "length_mm": 200 - 25 * i,
                "straight_length_mm": 130 - 18 * i,
                "curvature_per_m": 12 + 2 * i,
                "r_min_mm": 1,
                "r_max_mm": 30,
            }
        )
    return {"name": name or f"{n} tubes", "tube": tubes}


def test_the_shipped_presets_are_tube_files():
    for name in ("table3", "table3-stiffness", "table4"):
        ts, lim = tubefile.load(presets.FOLDER / f"{name}.toml")
        assert ts.tubes == presets.get(name).tubes and lim == presets.limits(name)
    t3 = presets.get("table3")
    assert t3.tubes[0].outer_diameter == 1.1e-3 and t3.tubes[2].curvature == 30.0 and t3.tubes[1].youngs_modulus == 50e9
    assert presets.limits("table4").r_min == (0.01, 0.001, 0.001) and presets.limits("table4").r_max == (0.1,) * 3


def test_a_file_round_trips_in_toml_and_json(tmp_path):
    ts, lim = tubefile.from_dict(robot(4))
    again = tubefile.parse(tubefile.dumps(ts, lim), "toml")
    np.testing.assert_allclose(again[0].params, ts.params, rtol=1e-14)
    assert again[0].name == "4 tubes" and again[1] == lim
    p = tmp_path / "r.json"
    p.write_text(json.dumps(tubefile.to_dict(ts, lim)))
    np.testing.assert_allclose(tubefile.load(p)[0].params, ts.params, rtol=1e-14)
    d = robot(2)
    for t in d["tube"]:
        t.pop("youngs_modulus_gpa", None)
    assert tubefile.from_dict(d)[0].tubes[0].youngs_modulus == 50e9  # the paper's E by default


def _bad(mutate) -> str:
    d = robot(3)
    mutate(d)
    with pytest.raises(TubeFileError) as e:
        tubefile.from_dict(d, "lab.toml")
    assert "\n" not in str(e.value) and str(e.value).startswith("lab.toml")
    return str(e.value)


@pytest.mark.parametrize(
    "case, mutate, says",
    [
        ("missing field", lambda d: d["tube"][1].pop("length_mm"), "tube 2: length_mm is missing"),
        (
            "text for a number",
            lambda d: d["tube"][0].update(curvature_per_m="30"),
            "tube 1: curvature_per_m must be a number",
        ),
        ("boolean", lambda d: d["tube"][2].update(r_max_mm=True), "tube 3: r_max_mm must be a number"),
        ("NaN", lambda d: d["tube"][0].update(length_mm=float("nan")), "tube 1: length_mm must be finite"),
        (
            "out of range",
            lambda d: d["tube"][1].update(curvature_per_m=1e6),
            "tube 2: curvature_per_m = 1e+06 is outside",
        ),
        (
            "unknown field",
            lambda d: d["tube"][0].update(curvature=30),
            "tube 1: unknown field 'curvature' (did you mean curvature_per_m?)",
        ),
        ("ID ≥ OD", lambda d: d["tube"][0].update(inner_diameter_mm=0.7), "tube 1: inner_diameter_mm must be smaller"),
        (
            "straight > length",
            lambda d: d["tube"][2].update(straight_length_mm=400),
            "tube 3: straight_length_mm must not exceed",
        ),
        ("r_min ≥ r_max", lambda d: d["tube"][1].update(r_min_mm=30), "tube 2: r_min_mm must be smaller than r_max_mm"),
        ("r_max > length", lambda d: d["tube"][2].update(r_max_mm=160), "tube 3: r_max_mm (160) exceeds"),
        ("do not nest", lambda d: d["tube"][1].update(inner_diameter_mm=0.5, outer_diameter_mm=0.55), "do not nest"),
        ("one tube", lambda d: d.update(tube=d["tube"][:1]), "1 tube(s); a robot has 2 to 6"),
        ("seven tubes", lambda d: d.update(tube=robot(7)["tube"]), "7 tube(s); a robot has 2 to 6"),
        ("no name", lambda d: d.pop("name"), "'name' must be a text"),
        ("unknown top-level", lambda d: d.update(tubes=[]), "unknown top-level key(s) ['tubes']"),
        ("tube not a list", lambda d: d.update(tube={"a": 1}), "'tube' must be a list"),
    ],
)
def test_every_bad_file_gets_one_line_naming_the_tube_and_field(case, mutate, says):
    assert says in _bad(mutate), case


def test_bad_text_and_files(tmp_path):
    with pytest.raises(TubeFileError, match="not valid TOML"):
        tubefile.parse("name = ", "toml", "x.toml")
    with pytest.raises(TubeFileError, match="not valid JSON"):
        tubefile.parse("{", "json", "x.json")
    for fmt, deep in (("json", "[" * 25_000 + "]" * 25_000), ("toml", "a = " + "[" * 25_000 + "]" * 25_000)):
        with pytest.raises(TubeFileError, match="nested too deeply"):  # under 64 kB; was a RecursionError (500)
            tubefile.parse(deep, fmt)
    with pytest.raises(TubeFileError, match="larger than 64 kB"):
        tubefile.parse("#" * 70_000, "toml")
    with pytest.raises(TubeFileError, match="ends in .toml or .json"):
        tubefile.load(tmp_path / "r.yaml")
    with pytest.raises(TubeFileError, match="cannot be read"):
        tubefile.load(tmp_path / "missing.toml")
    ts, lim = tubefile.from_dict(robot(3, "table3"))
    with pytest.raises(ValueError, match="taken by a shipped preset"):
        presets.register(ts, lim)


def test_a_robot_is_adopted_by_what_it_is_and_a_name_is_only_a_label():
    """The shipped table3 file, unedited, is table3; edited, it is a new robot under a label made from the name (the
    Tubes tab's Apply of the pre-filled robot used to be refused with "name 'table3' taken"); the same edit again
    is that same label, another edit another label."""
    shipped = (presets.FOLDER / "table3.toml").read_text()
    ts, lim = tubefile.parse(shipped, "toml")
    assert presets.adopt(ts, lim) == "table3"
    edited = shipped.replace("curvature_per_m = 30.0", "curvature_per_m = 25.0", 1)
    assert edited != shipped
    ts2, lim2 = tubefile.parse(edited, "toml")
    name = presets.adopt(ts2, lim2)
    assert name == "table3 (edited)" and tuple(presets.get(name)) == tuple(ts2)
    assert presets.get("table3").tubes[0].curvature == 30.0  # the shipped preset is untouched
    assert presets.adopt(*tubefile.parse(edited, "toml")) == name
    again = shipped.replace("curvature_per_m = 30.0", "curvature_per_m = 20.0", 1)
    assert presets.adopt(*tubefile.parse(again, "toml")) == "table3 (edited 2)"


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_two_to_six_tubes_run_closed_loop_and_live(tmp_path, n):
    path = tmp_path / f"robot{n}.json"
    path.write_text(json.dumps(robot(n)))
    ts, lim = presets.get(str(path)), presets.limits(str(path))
    assert ts.n == n and presets.get(str(path)) is ts
    dq = np.r_[np.linspace(0.3, -0.2, n), np.full(n, 2e-3)]  # a goal the robot can reach: a nearby pose's tip
    goal = solve(ts, home(n, lim) + dq, jacobian=False, compliance=False).tip_position
    res = simulate(ts, Regulation(tuple(goal), 2.0), stability_aware=True, limits=lim)
    assert not res.snaps and np.linalg.norm(res.log["tip_model"][-1] - goal) < 1e-4
    s = Session(str(path), tmp_path / "sessions")
    try:
        assert s.snapshot().preset == f"{n} tubes" and s.snapshot().n == n
        s.set_target(goal)
        run_steps(s, 400)
        snap = s.snapshot()
        assert snap.failures == 0 and snap.error_physical < 1e-4
        t = s.log.table()
        assert t.num_rows == 400 and f"q_model_psi{n}" in t.column_names and f"q_model_r{n}" in t.column_names
    finally:
        s.stop()


def test_cli_takes_a_tube_file_and_refuses_a_bad_one_in_one_line(tmp_path):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    ts, lim = tubefile.from_dict(robot(4))
    good.write_text(tubefile.dumps(ts, lim))
    bad.write_text(tubefile.dumps(ts, lim).replace("curvature_per_m", "curvature", 1))
    cmd = [sys.executable, "-m", "app.cli"]
    p = subprocess.run(cmd + ["demo", "--tubes", str(good)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "4 tubes" in p.stdout, p.stderr
    p = subprocess.run(
        cmd + ["simulate", "--tubes", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "tube 1: unknown field 'curvature'" in p.stderr


def test_put_robot_switches_the_live_robot(app):
    api = app.api_url
    d = robot(4, "lab robot A")
    r = httpx.put(api + "api/robot", json=d)
    assert r.status_code == 200, r.text
    assert r.json()["preset"] == "lab robot A" and app.session.snapshot().n == 4
    got = httpx.get(api + "api/robot").json()
    assert got["name"] == "lab robot A" and got["tube"][3]["curvature_per_m"] == pytest.approx(18.0)
    toml = tubefile.dumps(*tubefile.from_dict(robot(3, "lab robot B")))
    r = httpx.put(api + "api/robot", content=toml, headers={"content-type": "application/toml"})
    assert r.status_code == 200 and app.session.snapshot().preset == "lab robot B"
    before = app.session.snapshot().preset
    bad = dict(d, tube=[{**GOOD, "inner_diameter_mm": 2.0}] * 2)
    r = httpx.put(api + "api/robot", json=bad)
    assert r.status_code == 422 and "tube 1: inner_diameter_mm must be smaller" in r.json()["detail"]
    assert app.session.snapshot().preset == before
    refused = [e for e in app.session.log.events() if e["kind"] == "refused"]
    assert refused and refused[-1]["what"] == "PUT /api/robot"
    httpx.put(api + "api/preset", json={"preset": "table3"}).raise_for_status()


def test_a_robot_the_model_cannot_solve_at_home_is_refused_and_changes_nothing(sess):
    """6 tubes of curvature 1e4 /m: inside every documented range, but the model gives no finite tip at home.
    Applying it is refused with the reason; the robot being driven, the log and the state stay as they were."""
    from app.live.api.state import state_json

    run = run_steps
    d = robot(6, "curly")
    for t in d["tube"]:
        t["curvature_per_m"] = 1e4
    run(sess, 2)
    rows = sess.log.rows
    with pytest.raises(ValueError, match="cannot be solved at home"):
        sess.apply_robot(json.dumps(d), "json")
    assert "curly" not in presets.names()
    run(sess, 2)
    snap = sess.snapshot()
    assert snap.preset == "table3" and np.isfinite(snap.error_model) and np.isfinite(snap.stability)
    assert sess.log.rows == rows + 2 and state_json(sess)["preset"] == "table3"
    assert any(e["kind"] == "refused" and "cannot be solved at home" in e["reason"] for e in sess.log.events())
