"""Realtime loop quality at 100 Hz and 1 kHz, on a quiet machine and with one core kept busy.

One ``run_scenario(quick.yaml, transport="mavlink", clock="realtime")`` per rate and load: the flight model
and the companion as two processes on UDP loopback, paced to the wall clock. Per run:

* ``period error``: ``|interval - period|`` between consecutive ATTITUDE releases, from the wall-clock
  stamps of the flight model's ``telemetry.tlog`` (it stamps each frame when it sends it), p50 and p99;
* ``command age``: the ``cmd_age_s`` column of ``timeseries.csv`` (sim time of the step minus the sim time
  of the sample the command in effect answers; one period when every sample is answered in time), p50/p99;
* ``answered``: the companion's answered samples (``attitude_processed``) over the steps;
* ``overruns``: steps released more than a period late (the flight model's own count).

``--load busy`` starts ``python3 -c "while True: pass"`` for the run's length and stops it by its pid
afterwards: one of the two cores busy, as on a shared box. These figures are what the tests no longer
assert (tests/test_mavlink_server.py, tests/test_soak.py assert what realtime mode promises instead).

    .venv/bin/python benchmarks/bench_realtime.py [--rates 100 1000] [--load quiet busy] [--duration 5] [--json FILE]

This is a benchmark, not a test: nothing under ``tests/`` imports it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import: the v2.0 dialect

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from aismc_sitl import run_scenario  # noqa: E402
from sitl.runner import read_timeseries  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"


def attitude_stamps(tlog: Path) -> np.ndarray:
    """Wall-clock send stamps (s) of every ATTITUDE in a realtime flight model's tlog."""
    conn = mavutil.mavlink_connection(str(tlog))
    stamps = []
    try:
        while (msg := conn.recv_match(type="ATTITUDE")) is not None:
            stamps.append(msg._timestamp)
    finally:
        conn.close()
    return np.array(stamps)


def one_run(rate_hz: float, duration_s: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        result = run_scenario(QUICK, transport="mavlink", clock="realtime", out_dir=out,
                              overrides={"control_rate_hz": rate_hz, "physics_dt_s": 1.0 / rate_hz,
                                         "duration_s": duration_s})
        vsum = json.loads((out / "vehicle_summary.json").read_text())
        csum = json.loads((out / "companion_summary.json").read_text())
        stamps = attitude_stamps(out / "telemetry.tlog")
        age = read_timeseries(out / "timeseries.csv")["cmd_age_s"]
    age = age[np.isfinite(age)]
    error = np.abs(np.diff(stamps) - 1.0 / rate_hz)
    steps = vsum["steps"]
    return {
        "rate_hz": rate_hz, "status": result.status.name.lower(), "steps": steps,
        "period_error_p50_s": float(np.percentile(error, 50)), "period_error_p99_s": float(np.percentile(error, 99)),
        "cmd_age_p50_s": float(np.percentile(age, 50)), "cmd_age_p99_s": float(np.percentile(age, 99)),
        "answered": csum["link"]["attitude_processed"], "answered_fraction": csum["link"]["attitude_processed"] / steps,
        "overruns": vsum["realtime"]["overruns"], "load_average": os.getloadavg(),
    }


def run_loaded(load: str, rate_hz: float, duration_s: float) -> dict[str, Any]:
    """One run; with ``load == "busy"`` next to a busy loop started here and stopped by its pid."""
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if load == "busy" else None
    try:
        row = one_run(rate_hz, duration_s)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    row["load"] = load
    return row


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0], help="ATTITUDE (step) rates, Hz")
    p.add_argument("--load", nargs="+", choices=["quiet", "busy"], default=["quiet", "busy"],
                   help="quiet: nothing added; busy: one core kept busy by a second process")
    p.add_argument("--duration", type=float, default=5.0, help="simulated (= wall) seconds per run")
    p.add_argument("--json", type=Path, help="write every figure here")
    a = p.parse_args(argv)
    rows = []
    print(f"{'load':6} {'rate':>6} {'period err p50/p99 ms':>22} {'cmd age p50/p99 ms':>19} {'answered':>9} "
          f"{'overruns':>8}  load avg")
    for load in a.load:
        for rate in a.rates:
            r = run_loaded(load, rate, a.duration)
            rows.append(r)
            print(f"{load:6} {rate:6g} {r['period_error_p50_s'] * 1e3:10.3f} / {r['period_error_p99_s'] * 1e3:7.3f} "
                  f"{r['cmd_age_p50_s'] * 1e3:9.1f} / {r['cmd_age_p99_s'] * 1e3:6.1f} "
                  f"{r['answered_fraction'] * 100:8.1f}% {r['overruns']:8d}  {r['load_average'][0]:.2f}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
