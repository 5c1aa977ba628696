"""In process and through MAVLink, one scenario runs the same flight: bit for bit, for every link scenario.

The in-process loop (:func:`sitl.runner.run_inprocess`, with a link :func:`sitl.runner.run_linked`)
emulates the link in simulated time with the flight model's seeds and message sequence, the stale policy,
the command-age limit and the companion's newest-sample rule. A lockstep MAVLink run (two processes,
real UDP sockets) of the same scenario and seed must log exactly the same numbers in every column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aismc_sitl import run_scenario
from aismc_sitl.compare import DEFAULT_CONTROLLERS
from sitl.runner import resolve_spec, run_inprocess

ROOT = Path(__file__).resolve().parents[1]
LINK_SCENARIOS = sorted((ROOT / "scenarios" / "link").glob("*.yaml"))
CONTROLLERS = DEFAULT_CONTROLLERS  # every controller and preset that compare flies
DURATION_S = 2.0
# Outages start later than DURATION_S in their scenarios: moved into the short run, so they act.
OVERRIDES = {"outage-0.5s": {"link.both.outages": [{"t_start_s": 0.5, "t_end_s": 1.0}]}}


def _assert_same(a, b) -> None:
    assert a.columns == b.columns
    differ = [c for c in a.columns if not np.array_equal(a.data[c], b.data[c], equal_nan=True)]
    assert not differ, f"columns differ: {differ}"
    assert a.status is b.status


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("scenario", LINK_SCENARIOS, ids=lambda p: p.stem)
def test_inprocess_equals_the_lockstep_mavlink_run(scenario: Path, controller: str, tmp_path: Path) -> None:
    spec = resolve_spec(scenario, controller, None, {"duration_s": DURATION_S, **OVERRIDES.get(scenario.stem, {})})
    inproc = run_inprocess(spec, wire_rounding=True)
    mav = run_scenario(spec, transport="mavlink", out_dir=tmp_path)
    _assert_same(inproc, mav)
    if not spec.link.is_ideal:
        # The link acted: some step's command is older than its own sample, or some sample was lost.
        assert np.any(inproc.data["cmd_age_s"] > 0) or np.any(inproc.data["delivered"] == 0)


def test_a_latency_scenario_in_process_feels_its_latency() -> None:
    """The 80 ms scenario's commands are applied 2 x 80 ms after their sample, in process too."""
    res = run_scenario(ROOT / "scenarios/link/latency-80ms.yaml", overrides={"duration_s": 2.0})
    ages = res.data["cmd_age_s"][np.isfinite(res.data["cmd_age_s"])]
    assert ages.size and np.all(np.isclose(ages, 0.16))
    assert res.summary["link"]["mode"] == "sim_time"


def test_a_realtime_clock_is_refused_in_process() -> None:
    with pytest.raises(ValueError, match="^clock: 'realtime'"):
        run_scenario(ROOT / "scenarios/paper/scenario1-nominal.yaml", overrides={"clock": "realtime"})


@pytest.mark.parametrize("policy", ["hold", "cut"])
def test_the_stale_policy_acts_the_same_both_ways(policy: str, tmp_path: Path) -> None:
    """An outage long enough to go stale: in process and through MAVLink the same policy, the same flight."""
    over = {"duration_s": 2.0, "link.both.outages": [{"t_start_s": 0.5, "t_end_s": 1.0}]}
    spec = resolve_spec(ROOT / "scenarios/link/outage-0.5s.yaml", "pid", None, over)
    inproc = run_scenario(spec, stale_policy=policy, stale_timeout_s=0.05)
    mav = run_scenario(spec, transport="mavlink", out_dir=tmp_path, stale_policy=policy, stale_timeout_s=0.05)
    _assert_same(inproc, mav)
    code = {"hold": 1.0, "cut": 3.0}[policy]
    assert np.any(inproc.data["stale_state"] == code)


def test_an_option_the_in_process_loop_cannot_honour_is_named() -> None:
    with pytest.raises(TypeError, match="^speedup: not an option of the in-process transport"):
        run_scenario(ROOT / "scenarios/paper/scenario1-nominal.yaml", speedup=2.0)
