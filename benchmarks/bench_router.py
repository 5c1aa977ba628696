"""The loop through MAVProxy (the router layout) against the direct loop: commands accepted, command age,
tracking error and wall time, in lockstep and realtime. Needs the ``clients`` extra.

    .venv/bin/python benchmarks/bench_router.py                       # scenario 1 (30 s), both clocks
    .venv/bin/python benchmarks/bench_router.py --scenario scenarios/examples/quick.yaml --clocks lockstep

Layouts (loopback UDP, every process its own, no ``--allow``):

* direct: ``sim --connect udpin:A`` <- ``companion --connect udpout:A``;
* router: ``sim --connect udpout:A`` -> ``mavproxy.py --master udpin:A --out udpout:B`` -> ``companion
  --connect udpin:B``; the flight model starts first (the order that used to lose every command).

The figures come from the processes' own logs, merged as the launcher merges them
(:func:`aismc_sitl.launcher.merge_logs`): the tracking error is the RMS of the attitude minus the scenario's
reference over the whole run, per axis, in rad.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(scenario: Path, clock: str, layout: str, out: Path) -> dict:
    from aismc_sitl.launcher import merge_logs
    from sitl.runner import resolve_spec

    out.mkdir(parents=True)
    a, b = _port(), _port()
    procs = []
    t0 = time.monotonic()
    if layout == "router":
        procs.append(subprocess.Popen([sys.executable, str(BIN / "mavproxy.py"), f"--master=udpin:127.0.0.1:{a}",
                                       f"--out=udpout:127.0.0.1:{b}", f"--state-basedir={out}", "--nowait",
                                       "--non-interactive"], cwd=out, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        sim_url, comp_url = f"udpout:127.0.0.1:{a}", f"udpin:127.0.0.1:{b}"
    else:
        sim_url, comp_url = f"udpin:127.0.0.1:{a}", f"udpout:127.0.0.1:{a}"
    sim = subprocess.Popen([sys.executable, "-m", "aismc_sitl.flight_model_cli", str(scenario), "--connect", sim_url,
                            "--clock", clock, "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=open(out / "sim.err", "w"))
    comp = subprocess.Popen([sys.executable, "-m", "aismc_sitl.companion", str(scenario), "--connect", comp_url,
                             "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=open(out / "companion.err", "w"))
    sim.wait()
    comp.wait()
    wall = time.monotonic() - t0
    for p in procs:
        p.terminate()
        p.wait()
    result = merge_logs(resolve_spec(str(scenario), None, None, None), out)
    v = json.loads((out / "vehicle_summary.json").read_text())
    c = v["commands"]
    return {
        "clock": clock, "layout": layout, "status": v["status"], "steps": v["steps"],
        "accepted": c["accepted"], "refused": c["refused_total"], "timeouts": v["lockstep"]["timeouts"],
        "cmd_age_median_s": c["cmd_age_s"]["median"], "cmd_age_p95_s": c["cmd_age_s"]["p95"],
        "cmd_age_max_s": c["cmd_age_s"]["max"],
        "rms_error_rad": {ax: result.summary["axes"][ax]["rms_error"] for ax in ("roll", "pitch", "yaw")},
        "passed": result.summary.get("passed"), "wall_s": wall,
        "vehicle_csv_sha256": hashlib.sha256((out / "vehicle.csv").read_bytes()).hexdigest(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", type=Path, default=REPO / "scenarios" / "paper" / "scenario1-nominal.yaml")
    p.add_argument("--clocks", nargs="+", default=["lockstep", "realtime"])
    p.add_argument("--json", type=Path, help="write every figure here")
    args = p.parse_args(argv)
    if not (BIN / "mavproxy.py").exists():
        print("MAVProxy is not installed: pip install -e '.[clients]'")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for clock in args.clocks:
            for layout in ("direct", "router"):
                rows.append(_run(args.scenario, clock, layout, Path(tmp) / f"{clock}-{layout}"))
    print(f"{'clock':9} {'layout':7} {'status':11} {'accepted':>13} {'refused':>7} {'age med/p95/max (ms)':>21} "
          f"{'rms roll/pitch/yaw (mrad)':>26} {'wall s':>7}")
    for r in rows:
        age = "/".join(f"{1e3 * r[k]:.0f}" for k in ("cmd_age_median_s", "cmd_age_p95_s", "cmd_age_max_s"))
        rms = "/".join(f"{1e3 * r['rms_error_rad'][ax]:.3f}" for ax in ("roll", "pitch", "yaw"))
        print(f"{r['clock']:9} {r['layout']:7} {r['status']:11} {r['accepted']:>6}/{r['steps']:<6} {r['refused']:>7} "
              f"{age:>21} {rms:>26} {r['wall_s']:>7.1f}")
    for clock in args.clocks:
        same = {r["vehicle_csv_sha256"] for r in rows if r["clock"] == clock}
        if clock == "lockstep":
            print(f"lockstep: vehicle.csv of the router run {'is' if len(same) == 1 else 'is NOT'} byte for byte the direct run's")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
