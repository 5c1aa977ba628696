"""The batched controllers and mixer are pinned to the scalar ones, law by law and in the closed loop.

Step for step: every controller of :data:`sitl.batch.controllers.BATCHED` with every preset of its gains
file is fed the same measurements as the scalar controller (several vehicles at once, irregular sample
times with repeats and gaps, vehicles skipping samples, requests large enough to saturate the mixer) and
the torques and squared rotor speeds must agree to 1e-9 (relative) at every step.

Closed loop: the batched engine against :func:`sitl.runner.run_inprocess` over the three paper
scenarios (one batch of three vehicles per controller). Smooth laws (AISMC ``robust``, PID, SMC with a
boundary layer, super-twisting, PX4) must follow the same trajectory to 1e-9 rad at every step. The sign-switching laws (AISMC ``paper`` and ``printed``,
SMC) amplify rounding differences (numpy's and libm's sine differ in the last bit), so they are held to
their metrics: same outcome, same number of steps, RMS and max errors within 1e-6 relative + 1e-9 rad.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.authority import vehicle_info
from controller.mixer import Mixer
from controller.reference import AttitudeSignal, SmoothStep, Sine
from controller.registry import gains_from_mapping, make_controller
from controller.types import AXES, Attitude
from sitl.batch import run_batch
from sitl.batch.controllers import BATCHED
from sitl.batch.mixer import BatchMixer
from sitl.runner import resolve_spec, run_inprocess

ROOT = Path(__file__).resolve().parents[1]
GAINS_DIR = ROOT / "scenarios" / "gains"
PAPER = sorted((ROOT / "scenarios" / "paper").glob("*.yaml"))
SIGN_SWITCHING = {"aismc", "aismc:printed", "smc"}


def _presets() -> list[tuple[str, str]]:
    out = []
    for name in BATCHED:
        with (GAINS_DIR / f"{name}.yaml").open() as f:
            out += [(name, preset) for preset in yaml.safe_load(f)["presets"]]
    return out


def _label(name: str, preset: str) -> str:
    return name if preset == "paper" else f"{name}:{preset}"


PRESETS = _presets()


def _scaled(gains, factor: float):
    """``gains`` with every number (and every number of a tuple) multiplied by ``factor``."""
    changes = {}
    for f in dataclasses.fields(gains):
        value = getattr(gains, f.name)
        if isinstance(value, float):
            changes[f.name] = value * factor
        elif isinstance(value, tuple) and all(isinstance(x, float) for x in value):
            changes[f.name] = tuple(x * factor for x in value)
    return dataclasses.replace(gains, **changes)
INERTIA = (0.1065, 0.1105, 0.140)
SIGNAL = AttitudeSignal(SmoothStep(t_s=0.2, amplitude_rad=0.3), Sine(amplitude_rad=0.2, frequency_hz=0.7),
                        SmoothStep(t_s=0.5, amplitude_rad=3.0))


def test_every_scalar_controller_with_a_gains_file_is_batched() -> None:
    """The registry covers every controller that has a gains file (a new one must be added to BATCHED)."""
    names = {p.stem for p in GAINS_DIR.glob("*.yaml")}
    assert names <= set(BATCHED), f"no batched implementation for {sorted(names - set(BATCHED))}"


@pytest.mark.parametrize("name,preset", PRESETS, ids=[_label(*p) for p in PRESETS])
def test_batched_law_equals_scalar_law_step_for_step(name: str, preset: str, paper_vehicle) -> None:
    with (GAINS_DIR / f"{name}.yaml").open() as f:
        gains = gains_from_mapping(name, yaml.safe_load(f)["presets"][preset])
    n, steps = 4, 400
    rng = np.random.default_rng(7)
    v = paper_vehicle
    mixer = Mixer(v.arm_length_m, v.thrust_coeff_n_per_rpm2, v.drag_coeff_nm_per_rpm2, v.rotor_min_rpm, v.rotor_max_rpm)
    info = vehicle_info(mixer, v.hover_thrust_n, 0.001, 0.005, 0.01)  # what the controller may know
    # every vehicle its own gains (each number scaled by 1 + 5 % i): per-vehicle parameters must stay apart
    per_vehicle = [_scaled(gains, 1.0 + 0.05 * i) for i in range(n)]
    scalars = [make_controller(name, g, INERTIA, vehicle=info) for g in per_vehicle]

    class _Spec:  # the two fields BatchMixer reads
        vehicle = v

    batch = BATCHED[name]([make_controller(name, g, INERTIA, vehicle=info) for g in per_vehicle],
                          np.array([INERTIA] * n).T)
    bmixer = BatchMixer([_Spec()] * n)
    # Per vehicle: sample times with jitter, a repeat (dt = 0) and a gap longer than max_dt_s.
    t = np.cumsum(rng.uniform(0.005, 0.015, size=(steps, n)), axis=0)
    t[150] = t[149]  # repeated sample
    t[250:] += 0.3  # samples lost
    meas = rng.normal(0.0, 0.15, size=(steps, 6, n)).cumsum(axis=0) * 0.05
    active = rng.uniform(size=(steps, n)) > 0.2
    saturated_steps = 0
    for k in range(steps):
        ref_k = [SIGNAL.eval(float(t[k, i])) for i in range(n)]
        ref = np.array([[tuple(ax) for ax in r] for r in ref_k]).transpose(2, 1, 0)  # (4, 3, n)
        torque = batch.update(t[k], active[k], meas[k], ref)
        rpm, applied, sat = bmixer.mix(np.where(active[k][None, :], torque, 0.0))
        valid = batch.clock.t_prev == t[k]
        updated = active[k] & valid
        batch.applied(applied, sat, updated)
        for i in range(n):
            if not active[k, i]:
                continue
            ctrl = scalars[i]
            tq = ctrl.update(float(t[k, i]), Attitude(*meas[k, :, i]), ref_k[i])
            if k == 150:
                continue  # the repeat: the scalar returns its last torque; the batch leaves the state alone
            out = mixer.mix(tq, v.hover_thrust_n)
            ctrl.applied(out.applied, out.saturated)
            saturated_steps += any(out.saturated)
            np.testing.assert_allclose(torque[:, i], tuple(tq), rtol=1e-9, atol=1e-12, err_msg=f"step {k} vehicle {i}")
            # squared speeds (what the mixer computes; a rotor at 0 rpm may come out at 1e-9 rpm^2 either way)
            np.testing.assert_allclose(rpm[:, i] ** 2, np.square(out.rotor_rpm), rtol=1e-9,
                                       atol=1e-12 * v.rotor_max_rpm**2, err_msg=f"step {k} vehicle {i}")
            assert tuple(sat[:, i]) == out.saturated, f"step {k} vehicle {i}"
    assert saturated_steps > 0, "the test must exercise the mixer's saturation and the anti-windup"


@pytest.fixture(scope="module")
def closed_loops() -> dict[str, tuple[list, object]]:
    out = {}
    for name, preset in PRESETS:
        label = _label(name, preset)
        specs = [resolve_spec(p, label, None, None) for p in PAPER]
        out[label] = ([run_inprocess(s) for s in specs], run_batch(specs, series=True))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("label", [_label(*p) for p in PRESETS])
def test_batched_closed_loop_equals_inprocess_on_the_paper_scenarios(label: str, closed_loops) -> None:
    scalars, batch = closed_loops[label]
    for i, r in enumerate(scalars):
        s = batch.summary_of(i)
        assert s["status"] == r.status.name.lower()
        assert s["steps"] == len(r.data["t"])
        if label in SIGN_SWITCHING:
            for axis in AXES:
                for metric in ("rms_error", "max_abs_error"):
                    assert s["axes"][axis][metric] == pytest.approx(r.summary["axes"][axis][metric], rel=1e-6, abs=1e-9)
        else:
            series = batch.series_of(i)
            for col in ("roll", "pitch", "yaw"):
                np.testing.assert_allclose(series[col], r.data[col], rtol=0, atol=1e-9, err_msg=f"{PAPER[i].name} {col}")
            for axis in AXES:
                m, ref = s["axes"][axis], r.summary["axes"][axis]
                for metric in ("rms_u", "rms_error", "max_abs_error"):
                    assert m[metric] == pytest.approx(ref[metric], rel=1e-9, abs=1e-12)
                for metric in ("rms_hf", "tv_per_s"):
                    assert m["chattering"][metric] == pytest.approx(ref["chattering"][metric], rel=1e-6, abs=1e-12)
            assert s["saturated_fraction"] == pytest.approx(r.summary["saturated_fraction"])
