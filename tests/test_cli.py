"""The ``aismc-sitl`` command as a user runs it: a real subprocess, its exit code, stdout and stderr."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"


def cli(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "aismc_sitl.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=cwd or REPO
    )


def test_run_writes_timeseries_and_summary(tmp_path):
    out = tmp_path / "run"
    proc = cli("run", str(QUICK), "--out", str(out), "--controller", "pid")
    assert proc.returncode == 0, proc.stderr
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in "t roll pitch yaw p q r roll_ref pitch_ref yaw_ref u_roll u_pitch u_yaw w1 w2 w3 w4".split():
        assert col in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "pid" and summary["status"] == "completed"
    assert set(summary["axes"]) == {"roll", "pitch", "yaw"}
    assert {"rms_u", "rms_error", "max_abs_error", "chattering"} <= set(summary["axes"]["roll"])


def test_run_diverging_controller_exits_1(tmp_path):
    proc = cli("run", str(REPO / "scenarios/paper/scenario1-nominal.yaml"), "--controller", "aismc:printed",
               "--out", str(tmp_path / "r"), "--quiet")
    assert proc.returncode == 1
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["status"] == "diverged"


def test_run_that_completes_but_fails_a_criterion_exits_1_and_says_which_and_when(tmp_path):
    proc = cli("run", str(QUICK), "--controller", "pid", "--out", str(tmp_path / "r"),
               "--set", "criteria.default.peak_error_rad=0.001")
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["verdict"] == "failed" and summary["passed"] is False
    line = next(ln for ln in proc.stdout.splitlines() if "verdict:" in ln)
    assert line.strip().startswith("verdict: FAILED: default.peak_error.") and "broken at t=" in line, line


def test_compare_prints_table_ii_and_writes_csv(tmp_path):
    proc = cli("compare", str(QUICK), "--controllers", "aismc", "pid", "smc", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "Table II" in proc.stdout
    for name in ("aismc", "pid", "smc"):
        assert f"\n{name} " in proc.stdout
    rows = (tmp_path / "compare.csv").read_text().splitlines()
    assert len(rows) == 4


BAD_INPUTS = {
    "unknown key": ("name: x\nduration_sec: 5\n", "duration_sec"),
    "wrong type": ("name: x\nduration_s: five\n", "duration_s"),
    "negative dt": ("name: x\nphysics_dt_s: -0.01\n", "physics_dt_s"),
    "zero dt": ("name: x\nphysics_dt_s: 0\n", "physics_dt_s"),
    "fault on rotor 5": ("name: x\nfaults:\n  - {type: stuck, rotor: 5, t_s: 1.0, speed_rpm: 4000}\n", r"faults[0].rotor"),
    "malformed yaml": ("name: x\nduration_s: [1, 2\n", "YAML"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_scenario_gives_one_clear_error_and_exit_2(tmp_path, case):
    text, field = BAD_INPUTS[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    proc = cli("run", str(path), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "bad.yaml" in lines[0] and field in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists(), "nothing may run on bad input"


def test_missing_scenario_file_exit_2(tmp_path):
    proc = cli("run", str(tmp_path / "nope.yaml"))
    assert proc.returncode == 2
    assert "nope.yaml" in proc.stderr and "Traceback" not in proc.stderr


def test_unknown_controller_exit_2(tmp_path):
    proc = cli("run", str(QUICK), "--controller", "lqr", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "lqr" in proc.stderr and "Traceback" not in proc.stderr


def test_set_override_applies(tmp_path):
    proc = cli("run", str(QUICK), "--set", "duration_s=1.0", "--out", str(tmp_path / "o"), "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["duration_s"] == 1.0
    assert len((tmp_path / "o" / "timeseries.csv").read_text().splitlines()) == 1 + 100
