"""Per-step cost of the in-process loop: this tree against another commit, and with a link against none.

Two ratios measured in one run, interleaved so that a change of machine load hits both sides alike:

* ``tree``: the in-process loop of a scenario (default: paper scenario 1, AISMC, 30 s at 100 Hz) in this
  tree against the same loop in a checkout of another commit (``--old DIR``, a ``git worktree`` of it),
  each in a fresh interpreter with that tree first on ``sys.path``; the best wall time per step of
  ``--repeats`` runs each (issue: per-step cost within 5 %).
* ``link``: in each tree, the same scenario with a link emulated in simulated time (20 ms each way,
  10 % loss) against no link (issue: at most 15 % more per step).
* ``--breakdown``: where the link's cost goes, in this tree: the ideal run with the wire rounding alone
  (``run_inprocess(wire_rounding=True)``), 10 % loss with no latency (almost the ideal flight: the cost
  is the link's machinery), and 20 ms with no loss.
* ``mavlink``: the lockstep MAVLink loop of the same scenario (flight model and companion, UDP loopback)
  in each tree: the flight model's step loop alone (``loop_wall_s`` of ``vehicle_summary.json``) per step.

    git worktree add /tmp/old-tree <commit>
    .venv/bin/python benchmarks/bench_core.py --old /tmp/old-tree [--repeats 7] [--no-mavlink]

This is a benchmark, not a test: nothing under ``tests/`` imports it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"

_SNIPPET = r"""
import json, sys, time
sys.path.insert(0, {tree!r})
from sitl.runner import resolve_spec, run_inprocess
spec = resolve_spec({scenario!r}, {controller!r}, None, {overrides!r})
kw = {{"wire_rounding": True}} if {wire!r} else {{}}
run_inprocess(spec, **kw)  # warm-up: imports, caches
t0, c0 = time.perf_counter(), time.process_time()
res = run_inprocess(spec, **kw)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({{"wall_s": wall, "cpu_s": cpu, "steps": len(res.data["t"])}}))
"""

_MAVLINK = r"""
import json, sys, tempfile
sys.path.insert(0, {tree!r})
try:
    from aismc_sitl import run_scenario
except ImportError:  # a tree from before the process layer
    from sitl import run_scenario
with tempfile.TemporaryDirectory() as d:
    res = run_scenario({scenario!r}, controller={controller!r}, transport="mavlink", out_dir=d)
    v = json.load(open(d + "/vehicle_summary.json"))
print(json.dumps({{"wall_s": v["loop_wall_s"], "steps": v["steps"]}}))
"""


def _one(tree: Path, controller: str, overrides: dict | None, wire: bool = False) -> tuple[float, float]:
    """Wall and CPU seconds per step of one run in a fresh interpreter with ``tree`` first on the path: in
    process, or (``overrides`` None) the MAVLink loop's flight-model step loop (wall only: CPU is NaN). On a
    shared machine the CPU time is the steadier of the two (it leaves out the waits for a core)."""
    if overrides is None:
        code = _MAVLINK.format(tree=str(tree), scenario=str(SCENARIO), controller=controller)
    else:
        code = _SNIPPET.format(tree=str(tree), scenario=str(SCENARIO), controller=controller, overrides=overrides,
                               wire=wire)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tree)
    d = json.loads(out.stdout.strip().splitlines()[-1])
    return d["wall_s"] / d["steps"], d.get("cpu_s", float("nan")) / d["steps"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, help="a checkout of the commit to compare against (git worktree)")
    p.add_argument("--controller", default="aismc")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--no-mavlink", action="store_true", help="in process only (skip the MAVLink loop)")
    p.add_argument("--breakdown", action="store_true", help="also: wire rounding alone, loss alone, latency alone")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    link = {"link.both.latency_s": 0.02, "link.both.loss": {"kind": "bernoulli", "rate": 0.1}}
    cases: dict[str, tuple[Path, dict | None] | tuple[Path, dict, bool]] = {"new": (REPO, {}), "new+link": (REPO, link)}
    if args.breakdown:
        cases["new+wire"] = (REPO, {}, True)
        cases["new+loss"] = (REPO, {"link.both.loss": {"kind": "bernoulli", "rate": 0.1}})
        cases["new+latency"] = (REPO, {"link.both.latency_s": 0.02})
    if not args.no_mavlink:
        cases["new mavlink"] = (REPO, None)
    if args.old is not None:
        cases["old"] = (args.old.resolve(), {})
        cases["old+link"] = (args.old.resolve(), link)
        if not args.no_mavlink:
            cases["old mavlink"] = (args.old.resolve(), None)
    best = {name: float("inf") for name in cases}
    cpu = {name: float("inf") for name in cases}
    for _ in range(args.repeats):
        for name, case in cases.items():
            w, c = _one(case[0], args.controller, case[1], *case[2:])
            best[name] = min(best[name], w)
            if c == c:  # not NaN
                cpu[name] = min(cpu[name], c)
    for name, v in best.items():
        c = f", {cpu[name] * 1e6:8.2f} CPU" if cpu[name] < float("inf") else ""  # MAVLink: wall only
        print(f"{name:12s} {v * 1e6:8.2f} us/step wall{c} (best of {args.repeats})")
    if "old" in best:
        print(f"new / old        {best['new'] / best['old']:.3f} wall, {cpu['new'] / cpu['old']:.3f} CPU   (in process)")
        print(f"new / old        {best['new+link'] / best['old+link']:.3f} wall, "
              f"{cpu['new+link'] / cpu['old+link']:.3f} CPU   (in process, with the link)")
        if "old mavlink" in best:
            print(f"new / old        {best['new mavlink'] / best['old mavlink']:.3f} wall   (MAVLink flight-model loop)")
        print(f"link / no link   {best['old+link'] / best['old']:.3f} wall, {cpu['old+link'] / cpu['old']:.3f} CPU   (old)")
    print(f"link / no link   {best['new+link'] / best['new']:.3f} wall, {cpu['new+link'] / cpu['new']:.3f} CPU"
          + ("   (new)" if "old" in best else ""))
    for name in ("new+wire", "new+loss", "new+latency"):
        if name in best:
            print(f"{name[4:]:7s}/ ideal   {cpu[name] / cpu['new']:.3f} CPU   (new)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
