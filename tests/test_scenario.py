"""Tests for sitl.scenario: the paper scenarios load, overrides apply, and every bad input is named.

Each bad-input test writes a small YAML file into ``tmp_path`` and checks the one-line message
``<file>: <field path>: <what was expected>``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from controller.reference import SmoothStep
from sitl.errors import ScenarioError
from sitl.scenario import (
    SCENARIO_KEYS,
    FrozenDict,
    controller_spec,
    default_gains_dir,
    load_scenario,
    parse_override,
    scenario_from_mapping,
)
from sitl.spec import LossOfEffectiveness, ScenarioSpec, StuckRotor

PAPER_FILES = (
    "paper/scenario1-nominal.yaml",
    "paper/scenario2-disturbance-uncertainty.yaml",
    "paper/scenario3-actuator-fault.yaml",
)
EXAMPLE_FILES = ("examples/noisy-hover-300s.yaml", "examples/quick.yaml")

# The smallest valid scenario: the default vehicle and the PID's paper preset.
MINIMAL: dict[str, Any] = {"name": "t", "controller": {"name": "pid"}}


def write_yaml(tmp_path: Path, data: Any, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def message(file: str, path: str, problem: str) -> str:
    """Regex for ``<...file>: <path>: <...problem...>``."""
    return rf"{re.escape(file)}: {re.escape(path)}: .*{problem}"


def assert_frozen(value: Any, where: str = "spec") -> None:
    """No list or plain dict anywhere inside a loaded spec."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            assert_frozen(getattr(value, f.name), f"{where}.{f.name}")
    elif isinstance(value, dict):
        assert isinstance(value, FrozenDict), f"{where} is a {type(value).__name__}"
        for k, v in value.items():
            assert_frozen(v, f"{where}[{k!r}]")
    elif isinstance(value, (list, set)):
        raise AssertionError(f"{where} is a {type(value).__name__}")
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            assert_frozen(v, f"{where}[{i}]")


# --------------------------------------------------------------------------------------------------
# The committed scenarios


@pytest.mark.parametrize("rel", PAPER_FILES + EXAMPLE_FILES)
def test_committed_scenarios_load(scenarios_dir: Path, rel: str) -> None:
    spec = load_scenario(scenarios_dir / rel)
    assert isinstance(spec, ScenarioSpec)
    assert spec.source == str(scenarios_dir / rel)
    assert spec.controller.name == "aismc"
    assert spec.vehicle.mass_kg == 1.590
    assert spec.criteria.must_not_diverge
    assert_frozen(spec)
    hash(spec)
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert copy.deepcopy(spec) == spec
    json.dumps(dataclasses.asdict(spec))  # FrozenDict is still a dict for serialisers


@pytest.mark.parametrize("rel", PAPER_FILES)
def test_paper_scenarios_share_timing_controller_and_reference(scenarios_dir: Path, rel: str) -> None:
    spec = load_scenario(scenarios_dir / rel)
    first = load_scenario(scenarios_dir / PAPER_FILES[0])
    assert (spec.duration_s, spec.physics_dt_s, spec.control_rate_hz) == (30.0, 0.01, 100.0)
    assert spec.controller.label == "aismc"
    assert spec.reference == first.reference
    assert not spec.sensor_noise.enabled
    assert not spec.criteria.max_rms_error_rad and not spec.criteria.max_abs_error_rad


def test_paper_reference_levels(scenarios_dir: Path) -> None:
    """Smooth steps (a = 2 rad/s): the level just before each next step, to 1e-5 rad."""
    ref = load_scenario(scenarios_dir / PAPER_FILES[0]).reference
    for axis in (ref.roll, ref.pitch, ref.yaw):
        assert len(axis) == 3 and all(isinstance(t, SmoothStep) and t.bandwidth_rad_s == 2.0 for t in axis)
        assert sum(t.amplitude_rad for t in axis) == pytest.approx(0.0, abs=1e-12)

    def levels(terms: tuple[Any, ...], times: tuple[float, ...]) -> list[float]:
        return [sum(term.eval(t_s).angle for term in terms) for t_s in times]

    np.testing.assert_allclose(levels(ref.roll, (0.0, 11.9, 21.9, 30.0)), [0.0, 0.1, -0.1, 0.0], atol=1e-5)
    np.testing.assert_allclose(levels(ref.pitch, (0.0, 13.9, 23.9)), [0.0, -0.1, 0.1], atol=1e-5)
    np.testing.assert_allclose(levels(ref.yaw, (0.0, 15.9, 25.9)), [0.0, 0.5, 0.2], atol=1e-5)


def test_paper_scenario2_disturbance_and_uncertainty(scenarios_dir: Path) -> None:
    spec = load_scenario(scenarios_dir / PAPER_FILES[1])
    d = spec.disturbance
    assert d.roll == d.pitch == d.yaw
    assert (d.roll.constant_nm, d.roll.sine_amplitude_nm, d.roll.sine_frequency_rad_s) == (0.06, 0.005, 4.0)
    assert d.gusts is None
    u = spec.uncertainty
    assert (u.inertia_scale, u.thrust_coeff_scale, u.drag_coeff_scale) == (1.3, 0.7, 0.7)
    assert spec.faults == ()


def test_paper_scenario2_plant_has_another_control_effectiveness_than_the_model(scenarios_dir: Path) -> None:
    """The true plant's b l / J and d / J are 0.7 / 1.3 of what the controller's model has (scaling J, b
    and d together would leave them, and so the attitude dynamics, exactly nominal)."""
    from sitl.runner import build_plant

    spec = load_scenario(scenarios_dir / PAPER_FILES[1])
    true, model = build_plant(spec).vehicle, spec.vehicle
    for axis in range(2):
        ratio = (true.thrust_coeff_n_per_rpm2 * true.arm_length_m / true.inertia[axis]) / (
            model.thrust_coeff_n_per_rpm2 * model.arm_length_m / model.inertia[axis])
        assert ratio == pytest.approx(0.7 / 1.3)
    assert (true.drag_coeff_nm_per_rpm2 / true.inertia[2]) / (model.drag_coeff_nm_per_rpm2 / model.inertia[2]) == (
        pytest.approx(0.7 / 1.3))


NEW_SCENARIOS = sorted(
    str(p.relative_to(Path(__file__).resolve().parents[1] / "scenarios"))
    for folder in ("faults", "uncertainty", "long", "noise")
    for p in (Path(__file__).resolve().parents[1] / "scenarios" / folder).glob("*.yaml")
)


@pytest.mark.parametrize("rel", [*PAPER_FILES, *EXAMPLE_FILES, *NEW_SCENARIOS])
def test_every_scenario_states_criteria_beyond_the_default(scenarios_dir: Path, rel: str) -> None:
    spec = load_scenario(scenarios_dir / rel)
    assert spec.criteria.checks and spec.criteria.must_not_diverge and not spec.criteria.loosened_because


def test_new_scenarios_cover_rotors_sizes_times_and_forms(scenarios_dir: Path) -> None:
    faults = {(f.rotor, f.thrust_loss, f.t_s) for rel in NEW_SCENARIOS if rel.startswith("faults/rotor")
              for f in load_scenario(scenarios_dir / rel).faults}
    assert faults == {(r, x, t) for r in (2, 4) for x in (0.3, 0.6) for t in (5.0, 20.0)}
    weaker = load_scenario(scenarios_dir / "uncertainty/effectiveness-loss-40pct.yaml").faults
    assert sorted(f.rotor for f in weaker) == [1, 2, 3, 4] and {f.thrust_loss for f in weaker} == {0.4}
    forms = load_scenario(scenarios_dir / "faults/forms-ramp-clear-drag.yaml").faults
    assert forms == (
        LossOfEffectiveness(rotor=3, t_s=5.0, thrust_loss=0.5, ramp_s=2.0, end_s=15.0),
        LossOfEffectiveness(rotor=1, t_s=20.0, drag_loss=0.5),
    )
    assert forms[0].drag_loss == 0.0 and forms[1].thrust_loss == 0.0


def test_paper_scenario3_fault(scenarios_dir: Path) -> None:
    spec = load_scenario(scenarios_dir / PAPER_FILES[2])
    assert spec.faults == (LossOfEffectiveness(rotor=1, t_s=10.0, loss=0.1),)
    assert spec.disturbance.roll.constant_nm == 0.0 and spec.uncertainty.inertia_scale == 1.0


def test_examples(scenarios_dir: Path) -> None:
    noisy = load_scenario(scenarios_dir / EXAMPLE_FILES[0])
    assert noisy.duration_s == 300.0 and noisy.controller.label == "aismc:robust"
    assert (noisy.sensor_noise.angle_std_rad, noisy.sensor_noise.rate_std_rad_s) == (0.002, 0.01)
    assert load_scenario(scenarios_dir / EXAMPLE_FILES[1]).duration_s == 5.0


def test_controller_gains_are_the_preset(scenarios_dir: Path) -> None:
    spec = load_scenario(scenarios_dir / PAPER_FILES[0])
    with open(default_gains_dir() / "aismc.yaml") as f:
        preset = yaml.safe_load(f)["presets"]["paper"]
    assert dict(spec.controller.gains) == {k: tuple(v) if isinstance(v, list) else v for k, v in preset.items()}


# --------------------------------------------------------------------------------------------------
# Valid variations


def test_defaults_come_from_the_dataclass(tmp_path: Path) -> None:
    spec = load_scenario(write_yaml(tmp_path, MINIMAL))
    default = ScenarioSpec(name="t", vehicle=spec.vehicle, controller=spec.controller)
    for f in ("duration_s", "physics_dt_s", "control_rate_hz", "seed", "clock", "divergence_limit_rad"):
        assert getattr(spec, f) == getattr(default, f), f
    assert spec.vehicle.jx_kg_m2 == 0.1065  # the default vehicle file
    assert spec.controller.label == "pid"


def test_int_accepted_for_float_and_exponent_without_dot(tmp_path: Path) -> None:
    text = "name: t\ncontroller: {name: pid}\nduration_s: 5\nphysics_dt_s: 5e-3\n"
    spec = load_scenario(write_yaml(tmp_path, text))
    assert spec.duration_s == 5.0 and isinstance(spec.duration_s, float)
    assert spec.physics_dt_s == 0.005


def test_all_sections(tmp_path: Path) -> None:
    data = {
        **MINIMAL,
        "reference": {
            "roll": [{"type": "constant", "value_rad": 0}, {"type": "sine", "amplitude_rad": 0.1, "frequency_hz": 0.5}]
        },
        "disturbance": {
            "roll": {"constant_nm": 0.01, "steps": [{"t_s": 5, "torque_nm": 0.02}]},
            "gusts": {"rate_per_s": 1.0, "amplitude_std_nm": [0.01, 0.01, 0.0]},
        },
        "faults": [
            {"type": "loss_of_effectiveness", "rotor": 4, "t_s": 0, "loss": 1},
            {"type": "stuck", "rotor": 2, "t_s": 12.0, "speed_rpm": 4000},
        ],
        "sensor_noise": {"angle_bias_rad": [0.01, 0, 0]},
        "criteria": {"max_rms_error_rad": {"roll": 0.02}, "must_not_diverge": False,
                     "loosened_because": "this test only loads the section"},
    }
    spec = load_scenario(write_yaml(tmp_path, data, "ok.yaml"))
    assert spec.disturbance.roll.steps == ((5.0, 0.02),)
    assert spec.disturbance.pitch.constant_nm == 0.0
    assert spec.disturbance.gusts is not None and spec.disturbance.gusts.duration_s == 0.5  # dataclass default
    assert spec.faults[1] == StuckRotor(rotor=2, t_s=12.0, speed_rpm=4000.0)
    assert spec.sensor_noise.angle_bias_rad == (0.01, 0.0, 0.0)
    assert spec.criteria.max_rms_error_rad == {"roll": 0.02} and not spec.criteria.must_not_diverge
    assert len(spec.reference.roll) == 2 and spec.reference.yaw == ()
    assert_frozen(spec)


def test_inline_vehicle_and_relative_vehicle_path(tmp_path: Path, scenarios_dir: Path) -> None:
    with open(scenarios_dir / "vehicles" / "paper-quad.yaml") as f:
        vehicle = yaml.safe_load(f)
    vehicle["mass"]["value"] = 2.0
    spec = scenario_from_mapping({**MINIMAL, "vehicle": vehicle}, "inline", tmp_path)
    assert spec.vehicle.mass_kg == 2.0
    (tmp_path / "sub").mkdir()
    write_yaml(tmp_path, vehicle, "v.yaml")
    spec = load_scenario(write_yaml(tmp_path / "sub", {**MINIMAL, "vehicle": "../v.yaml"}, "s.yaml"))
    assert spec.vehicle.mass_kg == 2.0


# --------------------------------------------------------------------------------------------------
# Overrides


def test_overrides(scenarios_dir: Path) -> None:
    overrides = {"controller.name": "pid", "seed": 3, "duration_s": 5.0, "disturbance.roll.constant_nm": 0.1}
    spec = load_scenario(scenarios_dir / PAPER_FILES[0], overrides)
    assert spec.controller.name == "pid" and spec.controller.gains["kp"] == (0.05, 0.05, 3.0)
    assert (spec.seed, spec.duration_s) == (3, 5.0)
    assert spec.disturbance.roll.constant_nm == 0.1 and spec.disturbance.pitch.constant_nm == 0.0


@pytest.mark.parametrize("key", ["faults[0].loss", "faults.0.loss"])
def test_override_list_entry(scenarios_dir: Path, key: str) -> None:
    spec = load_scenario(scenarios_dir / PAPER_FILES[2], {key: 0.25})
    assert spec.faults[0].loss == 0.25


def test_override_gains_merge_over_preset(scenarios_dir: Path) -> None:
    spec = load_scenario(
        scenarios_dir / PAPER_FILES[0], {"controller.gains.K": [2, 2, 2], "controller.preset": "robust"}
    )
    assert spec.controller.gains["K"] == (2, 2, 2)
    assert spec.controller.gains["switching"] == "sat"  # the rest is the robust preset
    assert spec.controller.label == "aismc:robust"


def test_override_whole_section_and_input_untouched(tmp_path: Path) -> None:
    data = {**MINIMAL, "faults": [{"type": "stuck", "rotor": 1, "t_s": 1, "speed_rpm": 100}]}
    before = copy.deepcopy(data)
    spec = scenario_from_mapping(data, "m", tmp_path, {"faults": [], "uncertainty": {"inertia_scale": 2}})
    assert spec.faults == () and spec.uncertainty.inertia_scale == 2.0
    assert data == before


@pytest.mark.parametrize(
    ("key", "path", "problem"),
    [
        ("controller.nme", "controller.nme", r"unknown key.*\['gains', 'name', 'preset'\]"),
        ("bogus", "bogus", r"unknown key.*'duration_s'"),
        ("disturbance.rol.constant_nm", "disturbance.rol", r"unknown key.*'all_axes'"),
        ("seed.x", "seed.x", "single value"),
        ("faults[3].loss", "faults[3]", "out of range"),
        ("faults[0].los", "faults[0].los", r"'loss'"),
        ("reference.roll[0].bandwdith_rad_s", "reference.roll[0].bandwdith_rad_s", "bandwidth_rad_s"),
        ("vehicle.mass", "vehicle.mass", "file path"),
        ("faults[x]", "faults[x]", "malformed override path"),
    ],
)
def test_override_unknown_path(scenarios_dir: Path, key: str, path: str, problem: str) -> None:
    with pytest.raises(ScenarioError, match=message("scenario3-actuator-fault.yaml", path, problem)):
        load_scenario(scenarios_dir / PAPER_FILES[2], {key: 1})


def test_override_bad_value_says_so(scenarios_dir: Path) -> None:
    with pytest.raises(
        ScenarioError, match=message("scenario1-nominal.yaml", "seed", r"integer.*set by override seed=-1")
    ):
        load_scenario(scenarios_dir / PAPER_FILES[0], {"seed": -1})


def test_parse_override() -> None:
    assert parse_override("disturbance.roll.constant_nm=0.1") == ("disturbance.roll.constant_nm", 0.1)
    assert parse_override("controller.gains.K=[1, 2, 3]") == ("controller.gains.K", [1, 2, 3])
    assert parse_override("controller.name=pid") == ("controller.name", "pid")
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        parse_override("seed")


# --------------------------------------------------------------------------------------------------
# Bad input: one message naming the file, the field path and what was expected

FAULT = {"type": "loss_of_effectiveness", "rotor": 1, "t_s": 10.0, "loss": 0.1}
STEP = {"type": "smooth_step", "t_s": 2.0, "amplitude_rad": 0.1}

BAD_VALUES = [
    # unknown keys, at every level
    ("top-level key", {"nmae": "x"}, "nmae", r"unknown scenario key; expected one of \[.*'name'"),
    ("nested key", {"disturbance": {"roll": {"constnt_nm": 1}}}, "disturbance.roll.constnt_nm", "'constant_nm'"),
    ("fault loss twice", {"faults": [{**FAULT, "thrust_loss": 0.2}]}, "faults[0].loss",
     "give loss .* or thrust_loss/drag_loss, not both"),
    ("fault without a loss", {"faults": [{"type": "loss_of_effectiveness", "rotor": 1, "t_s": 1.0}]}, "faults[0]",
     r"no loss given: give loss \(thrust and drag alike\), or thrust_loss and/or drag_loss"),
    ("fault end before start", {"faults": [{**FAULT, "end_s": 0.5}]}, "faults[0].end_s", "expected a time after t_s"),
    ("fault ramp", {"faults": [{**FAULT, "ramp_s": -1}]}, "faults[0].ramp_s", ">= 0"),
    ("stuck end", {"faults": [{"type": "stuck", "rotor": 1, "t_s": 2.0, "speed_rpm": 100, "end_s": 1.0}]},
     "faults[0].end_s", "expected a time after t_s"),
    ("criteria check type", {"criteria": {"checks": [{"type": "wobble"}]}}, "criteria.checks[0].type",
     "unknown criterion type 'wobble'"),
    ("criteria check key", {"criteria": {"checks": [{"type": "tracking", "bound": 1}]}}, "criteria.checks[0].bound",
     "unknown key for type 'tracking'"),
    ("criteria axis", {"criteria": {"checks": [{"type": "tracking", "max_abs_error_rad": {"x": 1}}]}},
     "criteria.checks[0].max_abs_error_rad.x", "unknown axis"),
    ("criteria fraction", {"criteria": {"checks": [{"type": "saturation", "max_fraction": {"roll": 2}}]}},
     "criteria.checks[0].max_fraction.roll", r"in \[0, 1\]"),
    ("criteria range", {"criteria": {"checks": [{"type": "estimates", "controller": "aismc",
                                                 "ranges": {"theta0_roll": [2, 1]}}]}},
     "criteria.checks[0].ranges.theta0_roll", "expected lo <= hi"),
    ("criteria settling", {"criteria": {"checks": [{"type": "settling", "band_rad": {"roll": 0.1}}]}},
     "criteria.checks[0].within_s", "missing; required"),
    ("criteria default key", {"criteria": {"default": {"peak": 1}}}, "criteria.default.peak", "unknown key"),
    ("criteria window", {"criteria": {"checks": [{"type": "tracking", "window": {"skip_s": -1}}]}},
     "criteria.checks[0].window.skip_s", ">= 0"),
    (
        "fault key",
        {"faults": [{**FAULT, "rotr": 1}]},
        "faults[0].rotr",
        r"expected one of \['drag_loss', 'end_s', 'loss', 'ramp_s', 'rotor', 't_s', 'thrust_loss', 'type'\]",
    ),
    (
        "reference term key",
        {"reference": {"roll": [{**STEP, "bandwidth": 2}]}},
        "reference.roll[0].bandwidth",
        "'bandwidth_rad_s'",
    ),
    ("reference axis", {"reference": {"rol": []}}, "reference.rol", r"unknown axis.*'roll'"),
    ("criteria axis", {"criteria": {"max_rms_error_rad": {"rol": 0.1}}}, "criteria.max_rms_error_rad.rol", "'roll'"),
    ("uncertainty key", {"uncertainty": {"inertia": 1.3}}, "uncertainty.inertia", "'inertia_scale'"),
    ("sensor noise key", {"sensor_noise": {"angle_std": 0.1}}, "sensor_noise.angle_std", "'angle_std_rad'"),
    ("gusts key", {"disturbance": {"gusts": {"rate": 1}}}, "disturbance.gusts.rate", "'rate_per_s'"),
    ("controller key", {"controller": {"name": "pid", "gain": {}}}, "controller.gain", "'gains'"),
    # wrong types
    ("string for number", {"duration_s": "30"}, "duration_s", r"expected a number > 0, got '30'"),
    ("bool is not a number", {"duration_s": True}, "duration_s", "got True"),
    ("nan", {"duration_s": float("nan")}, "duration_s", "got nan"),
    ("bool is not an int", {"seed": True}, "seed", r"expected an integer >= 0, got True"),
    ("float is not an int", {"seed": 1.5}, "seed", "expected an integer"),
    ("negative seed", {"seed": -1}, "seed", "expected an integer >= 0"),
    ("name not a string", {"name": 5}, "name", "expected a non-empty string"),
    ("section not a mapping", {"uncertainty": [1.3]}, "uncertainty", "expected a mapping"),
    ("faults not a list", {"faults": FAULT}, "faults", "expected a list"),
    ("reference axis not a list", {"reference": {"roll": STEP}}, "reference.roll", "expected a list"),
    ("vector length", {"sensor_noise": {"angle_bias_rad": [0, 0]}}, "sensor_noise.angle_bias_rad", "3 numbers"),
    (
        "vector element",
        {"sensor_noise": {"rate_bias_rad_s": [0, 0, "x"]}},
        "sensor_noise.rate_bias_rad_s[2]",
        "got 'x'",
    ),
    ("criteria flag", {"criteria": {"must_not_diverge": "yes"}}, "criteria.must_not_diverge", "true or false"),
    (
        "reference field type",
        {"reference": {"yaw": [{**STEP, "amplitude_rad": "big"}]}},
        "reference.yaw[0].amplitude_rad",
        "number",
    ),
    # ranges
    ("zero duration", {"duration_s": 0}, "duration_s", "> 0"),
    ("negative duration", {"duration_s": -1.0}, "duration_s", "> 0"),
    ("zero physics dt", {"physics_dt_s": 0.0}, "physics_dt_s", "> 0"),
    ("negative physics dt", {"physics_dt_s": -0.01}, "physics_dt_s", "> 0"),
    ("zero control rate", {"control_rate_hz": 0}, "control_rate_hz", "> 0"),
    (
        "physics dt above control period",
        {"physics_dt_s": 0.02, "control_rate_hz": 100},
        "physics_dt_s",
        "control period",
    ),
    ("divergence limit", {"divergence_limit_rad": 0}, "divergence_limit_rad", "> 0"),
    ("clock", {"clock": "wallclock"}, "clock", r"unknown clock mode 'wallclock'; expected one of \['lockstep'"),
    ("uncertainty scale", {"uncertainty": {"inertia_scale": 0}}, "uncertainty.inertia_scale", "> 0"),
    ("noise std", {"sensor_noise": {"angle_std_rad": -0.1}}, "sensor_noise.angle_std_rad", ">= 0"),
    ("criteria bound", {"criteria": {"max_abs_error_rad": {"yaw": 0}}}, "criteria.max_abs_error_rad.yaw", "> 0"),
    # faults
    ("fault on rotor 5", {"faults": [{**FAULT, "rotor": 5}]}, "faults[0].rotor", "expected an integer 1..4, got 5"),
    ("fault on rotor 0", {"faults": [FAULT, {**FAULT, "rotor": 0}]}, "faults[1].rotor", "1..4, got 0"),
    ("fault rotor as string", {"faults": [{**FAULT, "rotor": "1"}]}, "faults[0].rotor", "got '1'"),
    ("loss above 1", {"faults": [{**FAULT, "loss": 1.5}]}, "faults[0].loss", r"in \[0, 1\], got 1.5"),
    ("negative fault time", {"faults": [{**FAULT, "t_s": -1}]}, "faults[0].t_s", ">= 0"),
    ("missing fault field", {"faults": [{"type": "stuck", "rotor": 1, "t_s": 1}]}, "faults[0].speed_rpm", "missing"),
    (
        "stuck speed above limit",
        {"faults": [{"type": "stuck", "rotor": 2, "t_s": 1, "speed_rpm": 9000}]},
        "faults[0].speed_rpm",
        r"rotor limits \[0, 8000\] rpm",
    ),
    (
        "unknown fault type",
        {"faults": [{**FAULT, "type": "broken"}]},
        "faults[0].type",
        r"unknown fault type 'broken'; expected one of \['loss_of_effectiveness', 'stuck'\]",
    ),
    ("missing fault type", {"faults": [{"rotor": 1}]}, "faults[0].type", "missing"),
    # reference
    (
        "unknown reference type",
        {"reference": {"roll": [STEP, {"type": "ramp"}]}},
        "reference.roll[1].type",
        r"unknown reference type 'ramp'.*'smooth_step'",
    ),
    (
        "bad reference value",
        {"reference": {"roll": [STEP, {**STEP, "bandwidth_rad_s": -2.0}]}},
        "reference.roll[1].bandwidth_rad_s",
        "> 0",
    ),
    (
        "missing reference field",
        {"reference": {"pitch": [{"type": "step", "amplitude_rad": 0.1}]}},
        "reference.pitch[0].t_s",
        "missing",
    ),
    # disturbance
    (
        "all_axes with an axis",
        {"disturbance": {"all_axes": {"constant_nm": 0.06}, "roll": {}}},
        "disturbance.all_axes",
        "cannot be combined with disturbance.roll",
    ),
    (
        "disturbance step field",
        {"disturbance": {"yaw": {"steps": [{"t_s": 5}]}}},
        "disturbance.yaw.steps[0].torque_nm",
        "missing",
    ),
    (
        "gust amplitudes",
        {"disturbance": {"gusts": {"amplitude_std_nm": [0.1, 0.1]}}},
        "disturbance.gusts.amplitude_std_nm",
        "3 numbers",
    ),
    # controller
    ("missing controller", {"controller": None}, "controller", "expected a mapping"),
    (
        "unknown controller",
        {"controller": {"name": "lqr"}},
        "controller.name",
        r"unknown controller 'lqr'; expected one of \['aismc', 'pid', 'smc', 'px4', 'smc_bl', 'stsmc'\]",
    ),
    ("controller without name", {"controller": {"preset": "paper"}}, "controller.name", "missing"),
    (
        "unknown preset",
        {"controller": {"name": "pid", "preset": "robust"}},
        "controller.preset",
        r"unknown preset 'robust' for pid; expected one of \['paper'\]",
    ),
    (
        "unknown gain",
        {"controller": {"name": "pid", "gains": {"Kp": 1}}},
        "controller.gains.Kp",
        r"unknown pid gain; expected one of \[.*'kp'",
    ),
    ("bad gain value", {"controller": {"name": "aismc", "gains": {"K": [1, 1]}}}, "controller.gains.K", "3 numbers"),
    ("gains not a mapping", {"controller": {"name": "smc", "gains": [1]}}, "controller.gains", "expected a mapping"),
    # vehicle
    ("missing vehicle file", {"vehicle": "nowhere.yaml"}, "vehicle", "nowhere.yaml not found"),
    ("vehicle wrong type", {"vehicle": 3}, "vehicle", "file path or a mapping"),
    ("inline vehicle", {"vehicle": {"mass": {"value": 1.0, "unit": "kg"}}}, "vehicle.inertia_x", "missing"),
]


@pytest.mark.parametrize(("data", "path", "problem"), [c[1:] for c in BAD_VALUES], ids=[c[0] for c in BAD_VALUES])
def test_bad_value(tmp_path: Path, data: dict[str, Any], path: str, problem: str) -> None:
    file = write_yaml(tmp_path, {**MINIMAL, **data})
    with pytest.raises(ScenarioError, match=message("bad.yaml", path, problem)) as info:
        load_scenario(file)
    assert "\n" not in str(info.value)
    assert info.value.path == path and info.value.source == str(file)


def test_missing_required_key(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=message("bad.yaml", "name", "missing; required")):
        load_scenario(write_yaml(tmp_path, {"controller": {"name": "pid"}}))
    with pytest.raises(ScenarioError, match=message("bad.yaml", "controller", "missing; required")):
        load_scenario(write_yaml(tmp_path, {"name": "t"}))


BAD_FILES = [
    ("malformed YAML", "name: t\ncontroller: {name: pid\n", r"bad\.yaml: malformed YAML at line 3, column 1: "),
    ("tab indentation", "name: t\n\tseed: 1\n", r"bad\.yaml: malformed YAML at line 2, column 1"),
    (
        "duplicate key",
        "name: t\nseed: 1\nseed: 2\n",
        r"bad\.yaml: malformed YAML at line 3, column 1: found duplicate key 'seed'",
    ),
    (
        "top level a list",
        "- name: t\n",
        r"bad\.yaml: expected a mapping of scenario keys .* at the top level, got a list of 1",
    ),
    (
        "top level a string",
        "just text\n",
        r"bad\.yaml: expected a mapping of scenario keys .* at the top level, got 'just text'",
    ),
    ("empty file", "", r"bad\.yaml: expected a mapping .* got an empty file"),
]


@pytest.mark.parametrize(("text", "pattern"), [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_file(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(write_yaml(tmp_path, text))


def test_missing_file_is_wrapped(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"nope\.yaml: file not found"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)


def test_error_in_vehicle_file_names_that_file(tmp_path: Path, scenarios_dir: Path) -> None:
    vehicle = (scenarios_dir / "vehicles" / "paper-quad.yaml").read_text().replace("unit: kg}", "unit: g}")
    write_yaml(tmp_path, vehicle, "heavy.yaml")
    with pytest.raises(ScenarioError, match=r"heavy\.yaml: mass\.unit: expected 'kg', got 'g'"):
        load_scenario(write_yaml(tmp_path, {**MINIMAL, "vehicle": "heavy.yaml"}))


def test_error_in_gains_file_names_that_file(tmp_path: Path) -> None:
    """A bad preset value is blamed on the gains file (a throwaway copy here), not on the scenario."""
    gains = yaml.safe_load((default_gains_dir() / "pid.yaml").read_text())
    gains["presets"]["paper"]["kd"] = [0.5, -1.0, 2.0]
    gains_dir = tmp_path / "gains"
    gains_dir.mkdir()
    write_yaml(gains_dir, gains, "pid.yaml")
    scenario = write_yaml(tmp_path, MINIMAL, "ok.yaml")
    with pytest.raises(ScenarioError, match=message("pid.yaml", "presets.paper.kd", "non-negative")):
        load_scenario(scenario, gains_dir=gains_dir)
    # The scenario's own override of the same knob is blamed on the scenario.
    with pytest.raises(ScenarioError, match=message("ok.yaml", "controller.gains.kd", "non-negative")):
        load_scenario(scenario, {"controller.gains.kd": [1, 1, -1]})
    with pytest.raises(
        ScenarioError, match=message("ok.yaml", "controller.name", r"gains file .*smc\.yaml.* not found")
    ):
        load_scenario(scenario, {"controller.name": "smc"}, gains_dir=gains_dir)


# --------------------------------------------------------------------------------------------------
# controller_spec (the CLI's --controller NAME[:PRESET])


def test_controller_spec() -> None:
    spec = controller_spec("aismc", "robust")
    assert spec.label == "aismc:robust" and spec.gains["switching"] == "sat"
    pid = controller_spec("pid", overrides={"kp": [1, 1, 1]})
    assert pid.gains["kp"] == (1, 1, 1) and pid.gains["kd"] == (0.5, 0.5, 2.0)
    assert controller_spec("smc") == load_scenario_controller("smc")


def load_scenario_controller(name: str) -> Any:
    return scenario_from_mapping({"name": "x", "controller": {"name": name}}, "m", Path(".")).controller


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("lqr",), r"--controller: name: unknown controller 'lqr'"),
        (("pid", "fast"), r"--controller: preset: unknown preset 'fast' for pid"),
        (("pid", "paper", {"k": 1}), r"--controller: gains\.k: unknown pid gain"),
    ],
)
def test_controller_spec_errors(args: tuple[Any, ...], pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        controller_spec(*args, source="--controller")


def test_frozen_dict_is_read_only() -> None:
    gains = controller_spec("pid").gains
    with pytest.raises(TypeError, match="read-only"):
        gains["kp"] = (0.0, 0.0, 0.0)  # type: ignore[index]
    assert yaml.safe_dump(gains)  # still dumps as a mapping


def test_schema_table_names_every_spec_field() -> None:
    """Each SCENARIO_KEYS entry is a ScenarioSpec field; every field but ``source`` has an entry."""
    fields = {f.name for f in dataclasses.fields(ScenarioSpec)}
    assert set(SCENARIO_KEYS) == fields - {"source"}


@pytest.mark.parametrize("override, problem", [
    ("duration_s=1e308", r"at most 1e\+09 physics steps"),
    ("physics_dt_s=1e-320", r"at most 1e\+09 physics steps"),
    ("control_rate_hz=1e-300", "at least one control period"),
    ("duration_s=0.001", "at least one control period"),
])
def test_runs_that_are_no_run_are_refused_before_they_start(scenarios_dir, override, problem):
    """Values each field accepts alone but that make no run together (found by tests/test_fuzz_scenario.py:
    they overflowed a step count, or gave a run of zero steps that failed afterwards)."""
    key, value = parse_override(override)
    with pytest.raises(ScenarioError, match=problem):
        load_scenario(scenarios_dir / "examples" / "quick.yaml", overrides={key: value})


def test_a_gains_file_key_that_is_not_a_string_is_named(tmp_path, scenarios_dir):
    """``0:`` in a gains preset (found by tests/test_fuzz_scenario.py: the blame search took len() of the key);
    the path shows it as the file has it, an integer key (``[0]``), as every other path does."""
    import shutil

    gains = tmp_path / "gains"
    shutil.copytree(scenarios_dir / "gains", gains)
    data = yaml.safe_load((gains / "aismc.yaml").read_text())
    data["presets"]["paper"][0] = 1
    (gains / "aismc.yaml").write_text(yaml.safe_dump(data))
    source = tmp_path / "s.yaml"
    source.write_text(f"name: t\nvehicle: {scenarios_dir / 'vehicles' / 'paper-quad.yaml'}\ncontroller: {{name: aismc}}\n")
    with pytest.raises(ScenarioError, match=r"presets\.paper\[0\]: unknown aismc gain"):
        load_scenario(source, gains_dir=gains)


# --------------------------------------------------------------------------------------------------
# What the loader will expand, and how long a message may get (the alias bombs are in test_fuzz_scenario.py)


def test_a_vehicle_path_that_is_a_directory_says_so(tmp_path: Path) -> None:
    (tmp_path / "vehicles").mkdir()
    with pytest.raises(ScenarioError, match=r"vehicle: vehicle file \S*vehicles is a directory, expected a YAML file"):
        load_scenario(write_yaml(tmp_path, {**MINIMAL, "vehicle": "vehicles"}))


@pytest.mark.parametrize("text, problem", [
    ("a: &a [*a]\n", r"YAML refused at line 1, column 4: an alias refers to a node that contains it"),
    ("x: &x 1\ny: [" + ", ".join(["*x"] * 501) + "]\n", r"YAML refused at line 1, column 4: more than 500 aliases"),
    ("name: t\ncontroller: {name: pid}\ndescription: '" + "x" * (1 << 20) + "'\n", r"file too large: more than 1,048,576 bytes"),
])
def test_documents_past_the_loader_limits_are_refused(tmp_path: Path, text: str, problem: str) -> None:
    source = write_yaml(tmp_path, text)
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(source))}: {problem}"):
        load_scenario(source)


def test_a_quoted_value_is_cut_to_a_readable_length(tmp_path: Path) -> None:
    """A 100,000-character value is shown by its first characters and its length, on one line."""
    source = write_yaml(tmp_path, {**MINIMAL, "seed": "7" * 50_000 + "x" * 50_000})
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    msg = str(info.value)
    assert info.value.path == "seed" and "(100,002 characters)" in msg and len(msg) < len(str(source)) + 200, msg
    with pytest.raises(ScenarioError) as info:
        load_scenario(write_yaml(tmp_path, MINIMAL), {"seed": "y" * 100_000})
    assert "set by override seed='yyy" in str(info.value) and len(str(info.value)) < len(str(source)) + 300


def test_a_key_with_a_line_break_is_named_on_one_line(tmp_path: Path) -> None:
    """Found by tests/test_fuzz_scenario.py (``{"\\n": null}``): the message escapes it instead of breaking."""
    source = write_yaml(tmp_path, {**MINIMAL, "a\nb\x00": None})
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    assert info.value.path == "a\nb\x00" and str(info.value).startswith(f"{source}: a\\nb\\x00: unknown scenario key")


def test_a_vehicle_file_without_the_optional_rotor_lag_has_ideal_rotors() -> None:
    """``motor_time_constant`` is optional (ideal rotors); found by the vehicle-file fuzzer, which deleted it."""
    import yaml

    from sitl.vehicle import vehicle_from_mapping

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "scenarios" / "vehicles" / "paper-quad.yaml").read_text())
    data.pop("motor_time_constant", None)
    data.pop("gravity", None)
    vehicle = vehicle_from_mapping(data, "paper-quad.yaml")
    assert vehicle.motor_time_constant_s is None and vehicle.gravity_m_s2 == 9.81
