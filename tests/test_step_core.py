"""The one sim-time step core (sitl.step_core): its command checks and its step order, without a transport.

The transports built on it are pinned equal bit for bit by tests/test_transport_equality.py; these
tests fix what the core itself decides: which command it accepts, which step a source may end, and
that a step with no command flies the stale policy's WAITING state at hover speed.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from mavlink_bridge.wire import s_to_usec, wire_controls, wire_rotor_rpm
from sitl.core import CommandPolicy, ExitStatus, StaleState
from sitl.runner import build_plant, build_sensor, resolve_spec
from sitl.step_core import SimClock, StepCore, StopRun

QUICK = Path(__file__).resolve().parents[1] / "scenarios" / "examples" / "quick.yaml"
SPEC = resolve_spec(QUICK, None, None, None)
HOVER = (SPEC.vehicle.hover_rpm,) * 4


def _core(policy: CommandPolicy | None = None, steps: int | None = None) -> StepCore:
    spec = SPEC
    v = spec.vehicle
    n = steps if steps is not None else int(round(spec.duration_s * spec.control_rate_hz))
    return StepCore(build_plant(spec), build_sensor(spec), policy or CommandPolicy(), spec.control_rate_hz, n,
                    spec.divergence_limit_rad, v.hover_rpm, v.rotor_min_rpm, v.rotor_max_rpm)


class _Source:
    """Answers every sample at once with the given rotor speeds (or none); optionally stops at a step."""

    def __init__(self, core: StepCore, rpm: tuple[float, ...] | None, stop_at: int = -1):
        self.core, self.rpm, self.stop_at = core, rpm, stop_at
        self.rows: list[tuple[float, float, StaleState]] = []

    def publish(self, k: int, t: float, meas: object) -> float:
        if k == self.stop_at:
            raise StopRun(ExitStatus.CONTROLLER_FAULT, f"stopped at step {k}")
        if self.rpm is not None:
            controls = wire_controls(self.rpm, self.core.rpm_lo, self.core.rpm_hi)
            assert self.core.accept(s_to_usec(t), controls, True) is None
        return 1.0

    def deliver(self, k: int, t: float, due: list) -> None:
        raise AssertionError("no link: nothing is delivered through it")

    def arrived(self, payload: object) -> None:
        raise AssertionError("no link: nothing arrives through it")

    def row(self, t: float, x: object, rpm_now: object, age_s: float, state: StaleState, delivered: float) -> None:
        self.rows.append((t, age_s, state))


def test_a_command_answering_each_step_is_fresh_and_of_age_zero() -> None:
    core = _core(steps=50)
    source = _Source(core, HOVER)
    core.run(source, SimClock(core.n_steps))
    assert core.status is ExitStatus.COMPLETED and core.steps_done == 50 == len(source.rows)
    assert all(state is StaleState.FRESH and age == 0.0 for _, age, state in source.rows)
    assert core.accepted == core.applied == 50


def test_a_command_taken_at_once_is_the_same_as_one_accepted_for_its_own_step() -> None:
    """take_now (in process, ideal link: rpm, no wire) and accept(current=True) decide alike."""
    a, b = _core(steps=30), _core(steps=30)
    rpm = wire_rotor_rpm(HOVER, a.rpm_lo, a.rpm_hi)  # what accept makes of the controls _Source sends

    class _Now(_Source):
        def publish(self, k: int, t: float, meas: object) -> float:
            self.core.take_now(t, rpm)
            return 1.0

    src_a, src_b = _Source(a, HOVER), _Now(b, None)
    a.run(src_a, SimClock(a.n_steps))
    b.run(src_b, SimClock(b.n_steps))
    assert src_a.rows == src_b.rows and a.plant.state == b.plant.state
    assert b.accepted == b.applied == 30 and b.hold.state_steps[StaleState.FRESH] == 30
    assert b.cmd_sample == b.answer_sample == 29 and b.cmd_sample_t == b.cmd_time_s == 29 * b.period_s


def test_a_clock_phase_that_is_none_is_skipped_and_progress_is_reported() -> None:
    seen: list[float] = []
    core = _core(steps=200)
    clock = SimClock(core.n_steps, seen.append)
    assert clock.obtain is None and SimClock(10).end_step is None  # nothing to wait for, nothing to report
    core.run(_Source(core, HOVER), clock)
    assert core.steps_done == 200 and seen == [k / 200 for k in range(0, 200, 2)]


def test_without_a_command_every_step_waits_at_hover_speed() -> None:
    core = _core(steps=20)
    source = _Source(core, None)
    core.run(source, SimClock(core.n_steps))
    assert [state for _, _, state in source.rows] == [StaleState.WAITING] * 20
    assert all(math.isnan(age) for _, age, _ in source.rows)  # no command: no age
    assert core.plant.rotor_rpm == HOVER


def test_a_source_that_stops_the_run_gets_no_row_for_that_step() -> None:
    core = _core(steps=20)
    source = _Source(core, None, stop_at=7)
    core.run(source, SimClock(core.n_steps))
    assert core.status is ExitStatus.CONTROLLER_FAULT and core.message == "stopped at step 7"
    assert len(source.rows) == core.steps_done == 7


@pytest.mark.parametrize(("controls", "reason"), [((0.5, 0.5, 1.5, 0.5), "out_of_range"),
                                                   ((0.5, math.nan, 0.5, 0.5), "non_finite")])
def test_controls_outside_the_unit_range_are_refused_by_reason(controls: tuple, reason: str) -> None:
    core = _core()
    refusal = core.accept(0, controls, True)
    assert refusal is not None and refusal[0] == reason
    assert core.accepted == 0 and not core.cmd_new


def test_the_command_age_limit_refuses_an_old_answer_but_counts_it_as_an_answer() -> None:
    core = _core(CommandPolicy(max_command_age_s=0.05))
    period = core.period_s
    core.k = int(round(0.2 / period))  # step at t = 0.2 s; the answer is to the sample of t = 0.1 s
    refusal = core.accept(s_to_usec(0.1), (0.5,) * 4, False)
    assert refusal is not None and refusal[0] == "too_old" and "max_command_age_s 0.05" in refusal[1]
    assert core.answer_sample == int(round(0.1 / period)) and core.accepted == 0
    core.set_policy(CommandPolicy(max_command_age_s=0.5))  # a live change at a step boundary
    assert core.accept(s_to_usec(0.1), (0.5,) * 4, False) is None
    assert core.cmd_sample == int(round(0.1 / period)) and core.cmd_new
