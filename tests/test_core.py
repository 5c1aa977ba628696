"""The sim-time step semantics shared by every transport (sitl/core.py)."""

from __future__ import annotations

import math

import pytest

from mavlink_bridge.wire import answer_usec, sample_of
from sitl.core import CommandHold, CommandPolicy, StaleState, too_old, within_limits

RATE = 100.0
HOVER, MIN = 4000.0, 0.0


def _hold(policy: str, timeout_s: float = 0.05, decay_s: float = 0.5) -> CommandHold:
    return CommandHold(CommandPolicy(policy, timeout_s, 0.5, decay_s), RATE, HOVER, MIN)


def test_waiting_until_the_first_command_then_fresh_for_the_timeout_then_the_policy() -> None:
    h = _hold("hold")
    assert h.select(0, 0.0) == (HOVER,) * 4 and h.state is StaleState.WAITING
    cmd = (5000.0, 5100.0, 5200.0, 5300.0)
    h.arrived(1, cmd)
    states = []
    for k in range(1, 10):
        rpm = h.select(k, k / RATE)
        states.append(h.state)
        assert rpm == cmd  # hold: the last command, fresh or stale
    # fresh for floor(0.05 s * 100 Hz) = 5 steps after the arrival step, then the policy
    assert states == [StaleState.FRESH] * 6 + [StaleState.HOLD] * 3
    assert h.state_steps[StaleState.WAITING] == 1 and h.state_steps[StaleState.FRESH] == 6


def test_cut_goes_to_the_minimum_and_a_fresh_command_recovers_at_once() -> None:
    h = _hold("cut")
    h.arrived(0, (6000.0,) * 4)
    for k in range(0, 7):
        h.select(k, k / RATE)
    assert h.state is StaleState.CUT and h.select(7, 0.07) == (MIN,) * 4
    h.arrived(8, (5500.0,) * 4)
    assert h.select(8, 0.08) == (5500.0,) * 4 and h.state is StaleState.FRESH


def test_hover_decays_from_the_last_command_with_its_time_constant() -> None:
    h = _hold("hover", timeout_s=0.0, decay_s=0.5)
    h.arrived(0, (6000.0,) * 4)
    h.select(0, 0.0)  # fresh
    first = h.select(1, 0.01)  # stale since t = 0.01 s: no decay yet
    later = h.select(51, 0.51)  # 0.5 s later: one time constant
    assert h.state is StaleState.HOVER
    assert first == (6000.0,) * 4
    assert later[0] == pytest.approx(HOVER + 2000.0 * math.exp(-1.0))


def test_too_old_is_past_the_limit_only() -> None:
    assert not too_old(0.5, 0.0, 0.5)
    assert too_old(0.51, 0.0, 0.5)
    assert not too_old(100.0, 0.0, math.inf)


@pytest.mark.parametrize("state, inside", [
    ((0.1, -0.1, 3.0, 1.0, 2.0, 3.0), True),
    ((1.6, 0.0, 0.0, 0.0, 0.0, 0.0), False),
    ((0.0, math.nan, 0.0, 0.0, 0.0, 0.0), False),
    ((0.0, 0.0, math.inf, 0.0, 0.0, 0.0), False),
    ((0.0, 0.0, 1e308, 1e308, 0.0, 0.0), True),  # an overflowing sum of finite states is not divergence
])
def test_within_limits(state: tuple[float, ...], inside: bool) -> None:
    assert within_limits(*state, 1.5) is inside


@pytest.mark.parametrize("field, value", [
    ("stale_policy", "drift"), ("max_command_age_s", 0.0), ("max_command_age_s", math.nan),
    ("stale_timeout_s", -1.0), ("hover_decay_s", math.inf),
])
def test_a_bad_policy_names_its_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"^{field}:"):
        CommandPolicy(**{field: value}).check()


@pytest.mark.parametrize("rate", [100.0, 250.0, 333.0, 1000.0])
def test_every_sample_is_found_from_its_answer_and_nothing_else_is(rate: float) -> None:
    period = 1.0 / rate
    for j in range(0, 400):
        usec = answer_usec(j * period)
        assert sample_of(usec, 399, rate) == j
        assert sample_of(usec, j - 1, rate) == -1  # not sent yet
    assert sample_of(answer_usec(0.5 * period) + 1, 399, rate) == -1


def test_set_policy_takes_effect_at_the_next_step_and_keeps_the_command_in_effect() -> None:
    hold = CommandHold(CommandPolicy("hold", 0.1, 0.5, 0.5), 100.0, 4000.0, 0.0)
    cmd = (5000.0,) * 4
    hold.arrived(0, cmd)
    assert [hold.select(k, k / 100) for k in range(5)] == [cmd] * 5 and hold.state is StaleState.FRESH
    hold.set_policy(CommandPolicy("cut", 0.02, 0.5, 0.5), 100.0)  # a ground station's PARAM_SETs, at step 5
    assert hold.select(5, 0.05) == (0.0,) * 4 and hold.state is StaleState.CUT  # 5 steps > 2: stale now
    hold.arrived(6, cmd)
    assert hold.select(6, 0.06) == cmd and hold.state is StaleState.FRESH
    assert hold.state_steps[StaleState.FRESH] == 6 and hold.state_steps[StaleState.CUT] == 1


@pytest.mark.parametrize("policy", ["hold", "hover", "cut"])
def test_take_is_arrived_then_select(policy: str) -> None:
    """The one-call path of the step loops leaves the hold exactly as arrived + select would, stale or not."""
    a, b = _hold(policy, timeout_s=0.02), _hold(policy, timeout_s=0.02)
    arrivals = {0: (5000.0,) * 4, 1: (5100.0,) * 4, 9: (5200.0,) * 4, 10: (5300.0,) * 4}
    for k in range(15):
        t = k / RATE
        cmd = arrivals.get(k)
        if cmd is None:
            assert a.select(k, t) == b.select(k, t)
        else:
            a.arrived(k, cmd)
            assert a.select(k, t) == b.take(k, cmd) == cmd
        assert a.state is b.state and a.arrival_k == b.arrival_k and a.state_steps == b.state_steps
    assert b.state_steps[StaleState.FRESH] < 15  # it went stale in between
