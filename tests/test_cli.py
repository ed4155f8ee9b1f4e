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
    assert header == logschema.csv_names(3) and header[:4] == ["time", "target_x", "target_y", "target_z"]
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
