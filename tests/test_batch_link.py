"""The batched link in simulated time against the in-process loop with a link, vehicle for vehicle.

The oracle is :func:`sitl.runner.run_linked` (the lockstep flight model's loop in one process, equal bit
for bit to a lockstep MAVLink run), unchanged: its two :class:`~mavlink_bridge.link.LinkDirection` draw
from :mod:`mavlink_bridge.counter_rng` in the batch's layout, so the oracle and the batch see the same
fates. Trajectories must agree to 1e-9 rad and the metrics to
1e-9 relative over every link scenario the batch supports, for a smooth and a sign-switching law.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import sitl.runner
from sitl.batch import UnsupportedLink, run_batch
from sitl.core import CommandPolicy
from sitl.runner import resolve_spec, run_linked

ROOT = Path(__file__).resolve().parents[1]
LINK_DIR = ROOT / "scenarios" / "link"
SUPPORTED = ["bursts-gilbert", "latency-20ms", "latency-80ms", "loss-10pct", "loss-30pct", "outage-0.5s",
             "preset-wifi", "preset-cellular-lte"]
SERIAL = ["preset-telemetry-radio-57600", "preset-usb-serial-921600"]


@pytest.fixture
def counter_linked():
    """run_linked as it is: its LinkDirection draws from the counter generator in the batch's layout."""

    def run(spec, policy=CommandPolicy()):
        return run_linked(spec, policy)

    return run


def _specs(names, controller="aismc:robust"):
    return [resolve_spec(LINK_DIR / f"{name}.yaml", controller, None, None) for name in names]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["aismc:robust", "smc"])
def test_batched_link_equals_run_linked_on_every_supported_link_scenario(controller: str, counter_linked) -> None:
    specs = _specs(SUPPORTED, controller)
    batch = run_batch(specs, series=True)
    for i, spec in enumerate(specs):
        ref = counter_linked(spec)
        s = batch.series_of(i)
        data = sitl.runner.fill_for_metrics(ref.data)  # the controller columns before the first command: 0
        assert len(s["t"]) == len(data["t"]), SUPPORTED[i]
        for col in ("roll", "pitch", "yaw", "w1", "roll_ref", "u_roll", "u_yaw", "sat_roll"):
            np.testing.assert_allclose(s[col], data[col], rtol=0, atol=1e-9, err_msg=f"{SUPPORTED[i]} {col}")
        summary = batch.summary_of(i)
        for axis in ("roll", "pitch", "yaw"):
            for metric in ("rms_error", "max_abs_error", "rms_u"):
                assert summary["axes"][axis][metric] == pytest.approx(ref.summary["axes"][axis][metric], rel=1e-9, abs=1e-12)
        stale = ref.summary["link"]["stale_time_s"]
        for state, value in stale.items():
            assert batch.link[f"{state}_s"][i] == pytest.approx(value), (SUPPORTED[i], state)
        assert batch.link["too_old"][i] == ref.summary["link"]["commands"]["refused"]["too_old"]


@pytest.mark.parametrize("policy", ["hold", "hover", "cut"])
def test_stale_policy_and_command_age_limit_follow_run_linked(policy: str, counter_linked) -> None:
    """A 0.5 s outage makes commands stale; 80 ms each way with a 0.12 s age limit refuses every answer."""
    options = CommandPolicy(stale_policy=policy, max_command_age_s=0.12, stale_timeout_s=0.05)
    specs = [dataclasses.replace(s, duration_s=12.0) for s in _specs(["outage-0.5s", "latency-80ms"])]
    batch = run_batch(specs, policy=options, series=True)
    for i, spec in enumerate(specs):
        ref = counter_linked(spec, options)
        s = batch.series_of(i)
        assert len(s["t"]) == len(ref.data["t"])
        np.testing.assert_allclose(s["roll"], ref.data["roll"], rtol=0, atol=1e-9)
        assert batch.link[f"{policy}_s"][i] == pytest.approx(ref.summary["link"]["stale_time_s"][policy])
    assert batch.link[f"{policy}_s"][0] > 0.3  # the outage did make the commands stale
    assert batch.link["too_old"][1] > 0 and batch.link["fresh_s"][1] == 0.0  # every answer was too old


@pytest.mark.slow
def test_an_ideal_link_is_the_plain_in_process_loop() -> None:
    spec = _specs(["preset-ideal"])[0]
    lossy = _specs(["loss-10pct"])[0]
    batch = run_batch([spec, lossy], series=True)  # one vehicle with a link puts the batch on the link path
    ref = sitl.runner.run_inprocess(spec)
    np.testing.assert_array_equal(batch.series_of(0)["roll"], ref.data["roll"])


@pytest.mark.parametrize("name", SERIAL)
def test_a_serial_line_is_an_error_naming_the_field(name: str) -> None:
    with pytest.raises(UnsupportedLink, match=r"link\.(down|up)\.baud: .*scalar engine"):
        run_batch(_specs([name]))


def test_duplicates_and_reordering_are_errors_naming_the_field() -> None:
    spec = _specs(["latency-20ms"])[0]
    for field, value in (("duplicate_p", 0.1), ("reorder_p", 0.1)):
        extra = {"reorder_delay_s": 0.01} if field == "reorder_p" else {}
        link = dataclasses.replace(spec.link, up=dataclasses.replace(spec.link.up, **{field: value}, **extra))
        with pytest.raises(UnsupportedLink, match=rf"link\.up\.{field}"):
            run_batch([dataclasses.replace(spec, link=link)])
