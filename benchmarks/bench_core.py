"""Per-step cost of the in-process loop: this tree against another commit, and with a link against none.

Two ratios measured in one run, interleaved so that a change of machine load hits both sides alike:

* ``tree``: the in-process loop of a scenario (default: paper scenario 1, AISMC, 30 s at 100 Hz) in this
  tree against the same loop in a checkout of another commit (``--old DIR``, a ``git worktree`` of it),
  each in a fresh interpreter with that tree first on ``sys.path``; the best wall time per step of
  ``--repeats`` runs each (issue: per-step cost within 5 %).
* ``link``: in this tree, the same scenario with a link emulated in simulated time (20 ms each way,
  10 % loss) against no link (issue: at most 15 % more per step).
* ``mavlink``: the lockstep MAVLink loop of the same scenario (flight model and companion, UDP loopback)
  in each tree: the flight model's step loop alone (``loop_wall_s`` of ``vehicle_summary.json``) per step.

    git worktree add /tmp/old-tree <commit>
    .venv/bin/python benchmarks/bench_core.py --old /tmp/old-tree [--repeats 7]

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
run_inprocess(spec)  # warm-up: imports, caches
t0, c0 = time.perf_counter(), time.process_time()
res = run_inprocess(spec)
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


def _one(tree: Path, controller: str, overrides: dict | None) -> tuple[float, float]:
    """Wall and CPU seconds per step of one run in a fresh interpreter with ``tree`` first on the path: in
    process, or (``overrides`` None) the MAVLink loop's flight-model step loop (wall only: CPU is NaN). On a
    shared machine the CPU time is the steadier of the two (it leaves out the waits for a core)."""
    if overrides is None:
        code = _MAVLINK.format(tree=str(tree), scenario=str(SCENARIO), controller=controller)
    else:
        code = _SNIPPET.format(tree=str(tree), scenario=str(SCENARIO), controller=controller, overrides=overrides)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tree)
    d = json.loads(out.stdout.strip().splitlines()[-1])
    return d["wall_s"] / d["steps"], d.get("cpu_s", float("nan")) / d["steps"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, help="a checkout of the commit to compare against (git worktree)")
    p.add_argument("--controller", default="aismc")
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args(argv)
    link = {"link.both.latency_s": 0.02, "link.both.loss": {"kind": "bernoulli", "rate": 0.1}}
    cases: dict[str, tuple[Path, dict | None]] = {"new": (REPO, {}), "new+link": (REPO, link), "new mavlink": (REPO, None)}
    if args.old is not None:
        cases["old"] = (args.old.resolve(), {})
        cases["old mavlink"] = (args.old.resolve(), None)
    best = {name: float("inf") for name in cases}
    cpu = {name: float("inf") for name in cases}
    for _ in range(args.repeats):
        for name, (tree, overrides) in cases.items():
            w, c = _one(tree, args.controller, overrides)
            best[name] = min(best[name], w)
            if c == c:  # not NaN
                cpu[name] = min(cpu[name], c)
    for name, v in best.items():
        c = f", {cpu[name] * 1e6:8.2f} CPU" if cpu[name] < float("inf") else ""  # MAVLink: wall only
        print(f"{name:12s} {v * 1e6:8.2f} us/step wall{c} (best of {args.repeats})")
    if "old" in best:
        print(f"new / old        {best['new'] / best['old']:.3f} wall, {cpu['new'] / cpu['old']:.3f} CPU   (in process)")
        print(f"new / old        {best['new mavlink'] / best['old mavlink']:.3f} wall   (MAVLink flight-model loop)")
    print(f"link / no link   {best['new+link'] / best['new']:.3f} wall, {cpu['new+link'] / cpu['new']:.3f} CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
