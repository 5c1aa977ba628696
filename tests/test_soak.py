"""Load and soak: the two children of a MAVLink run over a long lockstep run, and the companion at 1 kHz.

Soak. Scenario 1 (``aismc:robust``) in lockstep with 10 % Bernoulli loss each way, the flight model's link
emulated in simulated time. A thread of the test samples, by the pids the launcher reports, each child's
resident memory (``VmRSS`` of ``/proc/<pid>/status``) and its open file descriptors (``/proc/<pid>/fd``)
four times a wall second. *Start* is the first sample a few wall seconds into the run (imports, sockets and
first allocations done); *end* is the last sample taken before the flight model's last progress report
from inside its step loop (so neither the final summary nor the companion's exit is measured). Asserted:
each child's RSS grows by less than 20 MiB from start to end and its descriptor count moves by at most 2,
and the run completed with about the loss asked for. Without the fix this guards, the flight model kept
every logged row (24 floats a step, 69 MB per simulated hour at 100 Hz) and the link's per-message
record (24 bytes a message, ~25 MB an hour) in memory: +90 MB over the hour. The hour is deselected by
default (``soak`` marker; ``pytest -m soak`` runs it, about 2 minutes); the default run has the same
assertions over 5 simulated minutes (about 10 s). The figures are printed (``-s`` shows them).

1 kHz. Scenario quick in realtime at ``control_rate_hz=1000`` (the flight model's ATTITUDE rate is its
step rate) for 5 s. Asserted is what realtime mode promises, whatever the machine's load: all 5000 steps
run and every sample is accounted for by the companion (received and answered, or skipped because a
newer one came in the same read, or counted lost by sequence number); every command that reached the
vehicle was taken; none answers a sample not yet sent. How many are answered and how old the command in
effect is depends on how soon both processes get a CPU: those figures (answered fraction, command age and
release lateness p50/p99, quiet and with a core busy) are in benchmarks/bench_realtime.py and its README.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from aismc_sitl import ExitStatus, run_scenario
from sitl.runner import read_timeseries

REPO = Path(__file__).resolve().parents[1]
S1 = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
LOSS = {"link.both.loss.kind": "bernoulli", "link.both.loss.rate": 0.1}
CHILDREN = ("flight model", "companion")
MIB = 1024 * 1024

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc/<pid>/status and fd")]


def rss_bytes(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024  # kB
    raise LookupError(f"no VmRSS for pid {pid}")


def open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


class Sampler:
    """RSS and fd count of each child every ``period_s`` from ``on_started`` on, and the progress reports.

    The thread starts in ``on_started``, after the launcher made its children (a launcher with a second
    thread would not fork them: :func:`aismc_sitl.children.fork_is_safe`)."""

    def __init__(self, period_s: float = 0.25):
        self.period_s = period_s
        self.samples: dict[str, list[tuple[float, int, int]]] = {name: [] for name in CHILDREN}
        self.reports: list[tuple[float, float]] = []  # (monotonic, fraction of the run simulated)
        self.t0: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def on_started(self, pids: dict[str, int]) -> None:
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, args=({n: pids[n] for n in CHILDREN},), daemon=True)
        self._thread.start()

    def progress(self, fraction: float) -> None:
        self.reports.append((time.monotonic(), fraction))

    def _run(self, pids: dict[str, int]) -> None:
        while not self._stop.is_set():
            for name, pid in pids.items():
                try:
                    self.samples[name].append((time.monotonic(), rss_bytes(pid), open_fds(pid)))
                except (OSError, LookupError):  # the child has ended
                    pass
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def start_and_end(self, name: str, warmup_s: float) -> tuple[tuple[float, int, int], tuple[float, int, int], float]:
        """The start and end samples of ``name`` (see the module docstring) and the fraction of the run
        simulated at the end sample's report."""
        in_loop = [r for r in self.reports if r[1] < 1.0]
        assert self.t0 is not None and in_loop, "no progress report from inside the step loop"
        last_t, last_fraction = in_loop[-1]
        series = self.samples[name]
        start = next(s for s in series if s[0] >= self.t0 + warmup_s)
        end = [s for s in series if s[0] <= last_t][-1]
        return start, end, last_fraction


@pytest.mark.parametrize(
    ("duration_s", "warmup_s"),
    [pytest.param(300.0, 2.0, id="5min"), pytest.param(3600.0, 5.0, id="1h", marks=pytest.mark.soak)],
)
def test_soak_memory_and_descriptors_stay_flat(tmp_path, capsys, duration_s, warmup_s):
    sampler = Sampler()
    wall0 = time.perf_counter()
    try:
        result = run_scenario(S1, controller="aismc:robust", transport="mavlink", clock="lockstep",
                              overrides={"duration_s": duration_s, **LOSS}, out_dir=tmp_path,
                              on_started=sampler.on_started, progress=sampler.progress)
    finally:
        sampler.stop()
    wall = time.perf_counter() - wall0
    assert result.status is ExitStatus.COMPLETED
    vsum = json.loads((tmp_path / "vehicle_summary.json").read_text())
    assert vsum["steps"] == round(duration_s * 100)
    observed = {d: vsum["link"][d]["observed"] for d in ("down", "up")}
    for d in ("down", "up"):
        assert 0.08 < observed[d]["loss_rate"] < 0.12, (d, observed[d])

    lines = [f"\nsoak {duration_s:g} s sim, lockstep, 10 % loss each way: wall {wall:.1f} s (step loop "
             f"{vsum['loop_wall_s']:.1f} s, {vsum['loop_steps_per_s']:.0f} steps/s); loss down "
             f"{observed['down']['loss_rate']:.4f} ({observed['down']['lost']}/{observed['down']['offered']}), up "
             f"{observed['up']['loss_rate']:.4f} ({observed['up']['lost']}/{observed['up']['offered']})"]
    checks = []
    for name in CHILDREN:
        (t_a, rss_a, fd_a), (t_b, rss_b, fd_b), fraction = sampler.start_and_end(name, warmup_s)
        # Progress is reported once a wall second: the end sample is at most two reports before the loop ended.
        least = 1.0 - 2.0 / vsum["loop_wall_s"]
        assert fraction >= least, f"{name}: the last in-loop sample is at {fraction:.0%} of the run (< {least:.0%})"
        peak = max(s[1] for s in sampler.samples[name])
        lines.append(f"  {name}: RSS {rss_a / MIB:.1f} -> {rss_b / MIB:.1f} MiB ({(rss_b - rss_a) / MIB:+.1f}; "
                     f"peak {peak / MIB:.1f}), fds {fd_a} -> {fd_b}, samples at {t_a - sampler.t0:.1f} s and "
                     f"{t_b - sampler.t0:.1f} s of wall time ({fraction:.0%} simulated)")
        checks.append((name, rss_b - rss_a, fd_b - fd_a))
    with capsys.disabled():
        print("\n".join(lines))
    for name, growth, fd_change in checks:
        assert growth < 20 * MIB, f"{name}: RSS grew by {growth / MIB:.1f} MiB"
        assert abs(fd_change) <= 2, f"{name}: open fds changed by {fd_change}"


def test_companion_at_1khz_in_realtime_accounts_for_every_sample(tmp_path, capsys):
    rate = 1000
    result = run_scenario(QUICK, transport="mavlink", clock="realtime", out_dir=tmp_path,
                          overrides={"control_rate_hz": rate, "physics_dt_s": 1.0 / rate, "duration_s": 5.0})
    assert result.status is ExitStatus.COMPLETED
    vsum = json.loads((tmp_path / "vehicle_summary.json").read_text())
    csum = json.loads((tmp_path / "companion_summary.json").read_text())
    steps = vsum["steps"]
    assert steps == 5000 and vsum["attitude_rate_hz"] == rate
    link = csum["link"]
    answered = link["attitude_processed"]
    age = read_timeseries(tmp_path / "timeseries.csv")["cmd_age_s"]
    age = age[np.isfinite(age)]
    p99_age = float(np.percentile(age, 99))
    rt = vsum["realtime"]
    with capsys.disabled():
        print(f"\n1 kHz realtime, 5 s: companion answered {answered}/{steps} ATTITUDE (skipped as not newest "
              f"{link['skipped_not_newest']}, lost {link['lost_by_seq']}), compute mean "
              f"{csum['timing']['compute_mean_s'] * 1e6:.0f} us max {csum['timing']['compute_max_s'] * 1e6:.0f} us; "
              f"cmd_age p50 {np.percentile(age, 50) * 1e3:.1f} ms p99 {p99_age * 1e3:.1f} ms max {age.max() * 1e3:.1f} ms; "
              f"vehicle lateness p50 {rt['lateness_p50_s'] * 1e3:.2f} ms p99 {rt['lateness_p99_s'] * 1e3:.2f} ms "
              f"max {rt['lateness_max_s'] * 1e3:.1f} ms, overruns {rt['overruns']}")
    # Every sample is accounted for: answered, skipped for a newer one beside it, dropped as old or
    # duplicate, or lost by sequence number (the rest, if any, was in the companion's last read at POWEROFF).
    accounted = answered + link["skipped_not_newest"] + link["stale_dropped"] + link["duplicates"]
    assert 0 <= link["attitude_received"] - accounted <= 1, link
    assert link["attitude_received"] + link["lost_by_seq"] == steps, link
    assert answered >= 1
    # Every command that reached the vehicle was taken; commands sent after its final step are not read
    # (realtime: it does not wait for them), so it received at most what was sent.
    commands = vsum["commands"]
    assert commands["refused_total"] == 0 and commands["accepted"] == commands["received"], commands
    assert 1 <= commands["accepted"] <= link["commands_sent"] == answered, (commands, link)
    assert age.min() >= 0.0  # no command answers a sample the vehicle has not sent yet
    # Late releases were counted (as many as the machine caused), never a crash.
    assert 0 <= rt["overruns"] < steps

