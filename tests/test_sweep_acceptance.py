"""Issue acceptance: the latency x loss x controller sweep runs locally through real SITL loops.

latency {0, 10, 20, 40, 80} ms x loss {0, 5, 20} % x the three controllers = 45 points, each its own
two-process MAVLink loop in lockstep (short runs here; docs/link-robustness.md has the 30 s version).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from sitl.runner import read_timeseries
from aismc_sitl.sweep import SweepSpec, run_sweep

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
LATENCIES_S = (0.0, 0.01, 0.02, 0.04, 0.08)
LOSSES = (0.0, 0.05, 0.2)
CONTROLLERS = ("aismc", "pid", "smc")


def test_latency_loss_controller_sweep_writes_table_and_heatmaps(tmp_path):
    spec = SweepSpec(
        scenario=str(REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"),
        axes=(("link.both.latency_s", LATENCIES_S), ("link.both.loss.rate", LOSSES)),
        controllers=CONTROLLERS,
        transport="mavlink",
        duration_s=1.5,
    )
    result = run_sweep(spec, tmp_path, workers=2)
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 45
    assert {r["status"] for r in rows} <= {"completed", "diverged"}, [r["reason"] for r in rows if r["reason"]]
    seen = {(float(r["link.both.latency_s"]), float(r["link.both.loss.rate"]), r["controller"]) for r in rows}
    assert len(seen) == 45
    for c in CONTROLLERS:
        for kind in ("error", "diverged"):
            png = tmp_path / f"heatmap_{kind}_{c}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The link acted: with 40 ms each way the applied commands are 80 ms old.
    lagged = [r for r in rows if float(r["link.both.latency_s"]) == 0.04 and float(r["link.both.loss.rate"]) == 0.0]
    assert len(lagged) == 3
    for row in lagged:
        ages = read_timeseries(Path(row["out_dir"]) / "timeseries.csv")["cmd_age_s"]
        assert np.nanmax(ages) == 0.08, row["controller"]
    assert len(result.rows) == 45
