"""The flight model's run-time settings as parameters (sitl.live_settings)."""

from __future__ import annotations

import math

import pytest

from sitl.core import CommandPolicy
from sitl.live_settings import LiveSettings


def settings():
    return LiveSettings("hover", 0.1, 0.5, 0.5, 100.0, 1.0)


def test_names_values_and_read_only_ones():
    params = {p.name: p for p in settings().params()}
    assert list(params) == ["SIM_STALE_POLICY", "SIM_STALE_TMO", "SIM_MAX_CMD_AGE", "SIM_HOVER_DECAY", "SIM_RATE_HZ",
                            "SIM_LOCKSTEP_TMO"]
    assert params["SIM_STALE_POLICY"].value == 1.0 and params["SIM_RATE_HZ"].apply is None


def test_sets_change_the_settings_and_bad_values_name_the_parameter():
    s = settings()
    changed = []
    params = {p.name: p for p in s.params(lambda: changed.append(1))}
    params["SIM_STALE_POLICY"].apply(2.0)
    params["SIM_STALE_TMO"].apply(0.25)
    params["SIM_MAX_CMD_AGE"].apply(math.inf)
    assert s.policy() == CommandPolicy("cut", 0.25, math.inf, 0.5) and len(changed) == 3
    for name, value in (("SIM_STALE_POLICY", 1.5), ("SIM_STALE_TMO", -1.0), ("SIM_MAX_CMD_AGE", 0.0),
                        ("SIM_HOVER_DECAY", math.nan)):
        with pytest.raises(ValueError, match=name):
            params[name].apply(value)
    assert len(changed) == 3
