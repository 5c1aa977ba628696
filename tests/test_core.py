"""The sim-time command semantics (sitl.core): here, a policy changed at a step boundary."""

from __future__ import annotations

from sitl.core import CommandHold, CommandPolicy, StaleState


def test_set_policy_takes_effect_at_the_next_step_and_keeps_the_command_in_effect():
    hold = CommandHold(CommandPolicy("hold", 0.1, 0.5, 0.5), 100.0, 4000.0, 0.0)
    cmd = (5000.0,) * 4
    hold.arrived(0, cmd)
    assert [hold.select(k, k / 100) for k in range(5)] == [cmd] * 5 and hold.state is StaleState.FRESH
    hold.set_policy(CommandPolicy("cut", 0.02, 0.5, 0.5), 100.0)  # a ground station's PARAM_SETs, at step 5
    assert hold.select(5, 0.05) == (0.0,) * 4 and hold.state is StaleState.CUT  # 5 steps > 2: stale now
    hold.arrived(6, cmd)
    assert hold.select(6, 0.06) == cmd and hold.state is StaleState.FRESH
    assert hold.state_steps[StaleState.FRESH] == 6 and hold.state_steps[StaleState.CUT] == 1
