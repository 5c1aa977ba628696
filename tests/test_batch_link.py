"""The batched link in simulated time against the lockstep loop it mirrors, vehicle for vehicle.

The oracle (:func:`lockstep_oracle`) is the flight model's lockstep loop with an emulated link, written
out in one process with the scalar parts: :class:`~mavlink_bridge.link.LinkDirection` for both
directions (the real link model: quantisation to whole microseconds, in-order clocks, Gilbert-Elliott
chains, outages), the scalar plant, sensor and control stack, and the companion's newest-sample rule,
the command-age limit and the stale policy as ``_Server._loop`` applies them. The one change: the two
directions draw from :mod:`mavlink_bridge.counter_rng` in the batch's layout (:class:`CounterRandom`),
so that the oracle and the batch see the same fates. (When the one sim-time core lands it replaces the
oracle.) Trajectories must agree to 1e-9 rad over every link scenario the batch supports.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mavlink_bridge.counter_rng import STREAM_LINK_DOWN, STREAM_LINK_UP, uniform
from mavlink_bridge.link import LinkDirection
from sitl.batch import LinkOptions, UnsupportedLink, run_batch
from sitl.batch.link import LINK_WIDTH, STATE_CODES
from sitl.mavlink_server import ServerOptions
from sitl.runner import build_control_stack, build_plant, build_sensor, derived_seeds, resolve_spec

ROOT = Path(__file__).resolve().parents[1]
LINK_DIR = ROOT / "scenarios" / "link"
SUPPORTED = ["bursts-gilbert", "latency-20ms", "latency-80ms", "loss-10pct", "loss-30pct", "outage-0.5s",
             "preset-ideal", "preset-wifi", "preset-cellular-lte"]
SERIAL = ["preset-telemetry-radio-57600", "preset-usb-serial-921600"]


class CounterRandom:
    """A ``random.Random`` stand-in for one LinkDirection: the batch's counter draws, message by message."""

    def __init__(self, seed: int, stream: int, loss_active: bool):
        self.seed, self.stream, self.loss_active = seed, stream, loss_active
        self.ordinal = -1
        self.slot = 0

    def begin(self, ordinal: int) -> None:
        self.ordinal = ordinal
        self.slot = 0 if self.loss_active else 1

    def random(self) -> float:
        u = uniform(self.seed, self.stream, self.ordinal * LINK_WIDTH + self.slot)
        self.slot += 1
        return u

    def paretovariate(self, alpha: float) -> float:
        return (1.0 - self.random()) ** (-1.0 / alpha)


def _direction(spec, seed: int, stream: int) -> tuple[LinkDirection, CounterRandom]:
    d = LinkDirection(spec, seed)
    rng = CounterRandom(seed, stream, not spec.loss.is_none)
    d._rng = rng
    return d, rng


def lockstep_oracle(spec, options: LinkOptions) -> dict[str, np.ndarray]:
    """The lockstep loop with an emulated link, in one process (see the module docstring); true attitude per step."""
    plant, sensor, stack = build_plant(spec), build_sensor(spec), build_control_stack(spec)
    seeds = derived_seeds(spec.seed)
    down, drng = _direction(spec.link.down, seeds[3], STREAM_LINK_DOWN)
    up, urng = _direction(spec.link.up, seeds[2], STREAM_LINK_UP)
    T = spec.control_period_s
    n = int(round(spec.duration_s * spec.control_rate_hz))
    sps = max(1, int(round(spec.control_rate_hz)))
    hover = spec.vehicle.hover_rpm
    stale_limit = int(math.floor(options.stale_timeout_s / T + 1e-9))
    ordinal = [0, 0]

    def offer(direction, rng, which: int, t: float, data) -> None:
        rng.begin(ordinal[which])
        ordinal[which] += 1
        direction.submit(t, data, "X")

    offer(down, drng, 0, 0.0, None)  # STATUSTEXT
    newest, cmd, cmd_sample, arrival, state, stale_since = -1, None, -1, -1, "waiting", 0.0
    rows = {"roll": [], "pitch": [], "yaw": [], "state": []}
    x = plant.state
    for k in range(n):
        t = k * T
        meas = sensor.measure(x)
        offer(down, drng, 0, t, (k, meas))  # ATTITUDE
        offer(down, drng, 0, t, None)  # ATTITUDE_QUATERNION
        if k % sps == 0:
            offer(down, drng, 0, t, None)  # HEARTBEAT
            offer(down, drng, 0, t, None)  # SYSTEM_TIME
        best = None
        for data in down.pop_due(t):
            if data is not None and data[0] > newest and (best is None or data[0] > best[0]):
                best = data
        if best is not None:
            j, m = best
            newest = j
            out = stack.step(j * T, m)
            offer(up, urng, 1, t, (j, out.rotor_rpm))
        for j, rpm in up.pop_due(t):
            if j != k and k * T - j * T > options.max_command_age_s + 1e-9:
                continue  # too_old
            cmd, cmd_sample, arrival = rpm, j, k
        if arrival < 0:
            new_state, applied = "waiting", (hover,) * 4
        elif k - arrival <= stale_limit:
            new_state, applied = "fresh", cmd
        else:
            new_state = options.stale_policy
            if state == "fresh":
                stale_since = t
            if new_state == "hold":
                applied = cmd
            elif new_state == "cut":
                applied = (spec.vehicle.rotor_min_rpm,) * 4
            else:
                f = math.exp(-(t - stale_since) / options.hover_decay_s) if options.hover_decay_s > 0 else 0.0
                applied = tuple(hover + (c - hover) * f for c in cmd)
        state = new_state
        rows["roll"].append(x.roll)
        rows["pitch"].append(x.pitch)
        rows["yaw"].append(x.yaw)
        rows["state"].append(STATE_CODES[state])
        plant.advance(T, applied)
        x = plant.state
        if not (abs(x.roll) < spec.divergence_limit_rad and abs(x.pitch) < spec.divergence_limit_rad):
            break
    return {key: np.array(v) for key, v in rows.items()}


def _specs(names, controller="aismc:robust"):
    return [resolve_spec(LINK_DIR / f"{name}.yaml", controller, None, None) for name in names]


def test_link_options_defaults_are_the_flight_models() -> None:
    server = {f.name: f.default for f in dataclasses.fields(ServerOptions)}
    for f in dataclasses.fields(LinkOptions):
        assert f.default == server[f.name], f.name


@pytest.mark.parametrize("controller", ["aismc:robust", "pid"])
def test_batched_link_equals_the_lockstep_oracle_on_every_supported_link_scenario(controller: str) -> None:
    specs = _specs(SUPPORTED, controller)
    batch = run_batch(specs, series=True)
    for i, spec in enumerate(specs):
        ref = lockstep_oracle(spec, LinkOptions())
        s = batch.series_of(i)
        assert len(s["t"]) == len(ref["roll"]), SUPPORTED[i]
        for col in ("roll", "pitch", "yaw"):
            np.testing.assert_allclose(s[col], ref[col], rtol=0, atol=1e-9, err_msg=f"{SUPPORTED[i]} {col}")
        waiting = int(np.sum(ref["state"] == STATE_CODES["waiting"]))
        assert batch.link["waiting_s"][i] == pytest.approx(waiting * spec.control_period_s), SUPPORTED[i]


@pytest.mark.parametrize("policy", ["hold", "hover", "cut"])
def test_stale_policy_and_command_age_limit_follow_the_lockstep_loop(policy: str) -> None:
    """A 0.5 s outage makes commands stale; 80 ms each way with a 0.12 s age limit refuses every answer."""
    options = LinkOptions(stale_policy=policy, max_command_age_s=0.12, stale_timeout_s=0.05)
    specs = _specs(["outage-0.5s", "latency-80ms"])
    specs = [dataclasses.replace(s, duration_s=12.0) for s in specs]
    batch = run_batch(specs, link_options=options, series=True)
    for i, spec in enumerate(specs):
        ref = lockstep_oracle(spec, options)
        s = batch.series_of(i)
        n = min(len(s["t"]), len(ref["roll"]))
        assert len(s["t"]) == len(ref["roll"])
        np.testing.assert_allclose(s["roll"][:n], ref["roll"][:n], rtol=0, atol=1e-9)
        stale = int(np.sum(ref["state"] == STATE_CODES[policy]))
        assert batch.link[f"{policy}_s"][i] == pytest.approx(stale * spec.control_period_s)
    assert batch.link[f"{policy}_s"][0] > 0.3  # the outage did make the commands stale
    assert batch.link["too_old"][1] > 0 and batch.link["fresh_s"][1] == 0.0  # every answer was too old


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
