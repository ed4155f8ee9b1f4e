"""The command line end to end (a real subprocess for `simulate`)."""

import json
import os
import subprocess
import sys

import pytest

from app.cli import main
from ctr_core import logschema
from ctr_core.logschema import read_csv


def test_simulate_end_to_end(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "app.cli",
        "simulate",
        "--preset",
        "table3",
        "--trajectory",
        "torus",
        "--controller",
        "unaware",
        "--duration",
        "0.6",
        "--out",
        str(out),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert p.returncode == 0, p.stderr
    assert "snap" in p.stdout
    meta, header, rows = read_csv((out / "log.csv").read_bytes())  # the session log's schema
    assert rows.shape[0] == 120  # one row per 5 ms step
    assert header == logschema.csv_names(3) and header[:5] == ["time", "wall_time", "target_x", "target_y", "target_z"]
    assert meta["units"]["q_model_psi1"] == "rad" and meta["units"]["q_model_r1"] == "m"
    assert meta["tubes"] == "table3" and meta["stability_aware"] is False
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "snaps",
        "min_stability",
        "mean_model_error_mm",
        "max_model_error_mm",
        "mean_physical_error_mm",
        "final_sigma_c_mm_per_n",
        "steps",
        "wall_time_s",
    ):
        assert key in s
    assert s["steps"] == 120 and s["snaps"] >= 1  # the unaware torus snaps at 0.37 s
    assert rows[:, header.index("snap")].sum() == s["snaps"]
    assert (out / "overview.png").stat().st_size > 10_000


def test_simulate_regulate_compliance(tmp_path, capsys):
    rc = main(
        [
            "simulate",
            "--preset",
            "table3-stiffness",
            "--trajectory",
            "regulate",
            "--point",
            "1,1,55",
            "--controller",
            "unaware",
            "--compliance",
            "max",
            "--duration",
            "0.3",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["config"]["compliance"] == "max" and s["steps"] == 60


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "--trajectory", "regulate", "--out", "x"], "--point"),
        (["simulate", "--preset", "nope", "--out", "x"], "unknown preset"),
    ],
)
def test_cli_errors_are_clear(argv, message, capsys, tmp_path):
    argv = [a if a != "x" else str(tmp_path) for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_cli_rejects_malformed_point(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--trajectory", "regulate", "--point", "1,nan,3", "--out", "x"])
    assert "point" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args,match",
    [
        (["--duration", "1e9"], "duration"),  # once an attempt to allocate 1.46 TiB
        (["--duration", "nan"], "duration"),
        (["--threshold", "1e308"], "threshold"),
        (["--major-radius", "inf"], "major_radius"),
    ],
)
def test_simulate_bad_numbers_are_one_line_errors(tmp_path, capsys, args, match):
    assert main(["simulate", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ctr-teleop: error:") and match in err[0]


def test_simulate_out_pointing_at_a_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        assert main(["simulate", "--duration", "0.05", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--out" in err[0]
    assert f.read_text() == "x"


def test_summary_json_is_strict_json(tmp_path):
    """A run with missing values (σ_C is NaN where a snap is in transit...) writes null, never NaN."""
    out = tmp_path / "run"
    assert main(["simulate", "--controller", "unaware", "--duration", "0.05", "--out", str(out)]) == 0
    text = (out / "summary.json").read_text()

    def no_constants(name):
        raise AssertionError(f"summary.json contains {name}, which is not JSON")

    json.loads(text, parse_constant=no_constants)


def test_strict_json_replaces_every_non_finite_number():
    import numpy as np

    from ctr_core.logschema import strict_json

    v = {"a": float("nan"), "b": [np.inf, np.float64(2.5), np.int64(3)], "c": {"d": -np.inf, "e": np.bool_(True)}}
    assert (
        json.dumps(strict_json(v), allow_nan=False) == '{"a": null, "b": [null, 2.5, 3], "c": {"d": null, "e": true}}'
    )
