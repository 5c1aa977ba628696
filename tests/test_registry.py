"""Tests for controller.registry: every committed preset builds, bad mappings raise ValueError naming
the key, scalars broadcast, and make_controller returns an AttitudeController."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from controller.aismc import AISMC, AISMCGains
from controller.authority import vehicle_info
from controller.mixer import Mixer
from controller.pid import PID, PIDGains
from controller.px4 import PX4, PX4Gains
from controller.registry import CONTROLLER_NAMES, gains_from_mapping, make_controller
from controller.smc import SMC, SMCGains
from controller.smc_bl import SMCBL, SMCBLGains
from controller.stsmc import STSMC, STSMCGains
from controller.types import Attitude, AttitudeController, AttitudeReference, AxisReference, Torque

GAINS_DIR = Path(__file__).resolve().parents[1] / "scenarios" / "gains"
INERTIA_KG_M2 = (0.1065, 0.1105, 0.140)
CLASSES = {"aismc": (AISMC, AISMCGains), "pid": (PID, PIDGains), "smc": (SMC, SMCGains),
           "px4": (PX4, PX4Gains), "smc_bl": (SMCBL, SMCBLGains), "stsmc": (STSMC, STSMCGains)}
# The paper's vehicle at hover with a clean sensor at 100 Hz: what make_controller's ``vehicle`` carries.
VEHICLE = vehicle_info(Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0), 1.590 * 9.81, 0.0, 0.0, 0.01)


def _presets(name: str) -> dict:
    with (GAINS_DIR / f"{name}.yaml").open() as f:
        return yaml.safe_load(f)["presets"]


PRESETS = {name: _presets(name) for name in CONTROLLER_NAMES}
ALL_PRESETS = [(name, preset) for name in CONTROLLER_NAMES for preset in PRESETS[name]]
ALL_KEYS = [(name, key) for name in CONTROLLER_NAMES for key in PRESETS[name][next(iter(PRESETS[name]))]]


def _first(name: str) -> dict:
    """A copy of the first preset of controller ``name``."""
    return dict(next(iter(PRESETS[name].values())))


def test_every_controller_has_a_gains_file():
    """The registry's names are exactly the gains files' names, and each file has a ``paper`` preset."""
    assert set(CONTROLLER_NAMES) == {p.stem for p in GAINS_DIR.glob("*.yaml")} == set(CLASSES)
    assert all("paper" in PRESETS[name] for name in CONTROLLER_NAMES)


@pytest.mark.parametrize("name, preset", ALL_PRESETS, ids=[f"{n}-{p}" for n, p in ALL_PRESETS])
def test_every_preset_builds(name, preset):
    """Each preset gives its gains dataclass with the file's values (lists become tuples of floats),
    and make_controller builds the controller class from the mapping and from the dataclass."""
    mapping = PRESETS[name][preset]
    ctrl_cls, gains_cls = CLASSES[name]
    gains = gains_from_mapping(name, mapping)
    assert isinstance(gains, gains_cls)
    for key, value in mapping.items():
        got = getattr(gains, key)
        if isinstance(value, list):
            assert isinstance(got, tuple) and got == tuple(float(v) for v in value), key
        else:
            assert got == value, key
    for source in (mapping, gains):
        ctrl = make_controller(name, source, INERTIA_KG_M2, vehicle=VEHICLE)
        assert type(ctrl) is ctrl_cls and ctrl.gains == gains


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_unknown_key_raises_naming_it(name):
    mapping = _first(name)
    mapping["kp_typo"] = 1.0
    with pytest.raises(ValueError, match=r"^kp_typo: unknown"):
        gains_from_mapping(name, mapping)


@pytest.mark.parametrize("name, key", ALL_KEYS, ids=[f"{n}-{k}" for n, k in ALL_KEYS])
def test_missing_key_raises_naming_it(name, key):
    mapping = _first(name)
    del mapping[key]
    with pytest.raises(ValueError, match=rf"^{key}: missing"):
        gains_from_mapping(name, mapping)


BAD_VALUES = [
    ("aismc", "lambda1", [5.0, 5.0]),
    ("aismc", "theta_init", [1e-4, 1e-4, 1e-4]),
    ("aismc", "gamma", [1e-4] * 6),
    ("aismc", "c", [100.0, "fast", 100.0]),
    ("aismc", "K", [True, 1.0, 1.0]),
    ("aismc", "max_dt_s", "0.1"),
    ("aismc", "leakage", [0.0]),
    ("aismc", "switching", 1),
    ("aismc", "switching", "tanh"),  # checked by AISMCGains itself; the message still names the key
    ("pid", "kp", [0.05, 0.05, 3.0, 1.0]),
    ("pid", "kd", -0.5),
    ("pid", "max_dt_s", None),
    ("smc", "C", [0.2, 2.0]),
    ("smc", "K1", {"roll": 0.001}),
]


@pytest.mark.parametrize("name, key, value", BAD_VALUES, ids=[f"{n}-{k}-{v!r}" for n, k, v in BAD_VALUES])
def test_bad_value_raises_naming_the_key(name, key, value):
    mapping = _first(name)
    mapping[key] = value
    with pytest.raises(ValueError, match=rf"^{key}:"):
        gains_from_mapping(name, mapping)


@pytest.mark.parametrize("name, key, width", [("aismc", "lambda1", 3), ("aismc", "theta_init", 5),
                                              ("aismc", "gamma", 5), ("pid", "kp", 3), ("smc", "K1", 3)])
def test_scalar_is_broadcast(name, key, width):
    """One number for a per-axis (or 5-long) vector gives that number on every entry, as a float."""
    mapping = _first(name)
    mapping[key] = 2  # an int, to check the conversion too
    value = getattr(gains_from_mapping(name, mapping), key)
    assert value == (2.0,) * width and all(type(v) is float for v in value)


def test_unknown_controller_raises():
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'"):
        gains_from_mapping("lqr", {})
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'"):
        make_controller("lqr", {}, INERTIA_KG_M2)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_make_controller_satisfies_protocol(name):
    """The controller is an AttitudeController (runtime_checkable), is named after its registry key,
    and answers update/applied/telemetry/reset with the documented types."""
    ctrl = make_controller(name, _first(name), INERTIA_KG_M2, vehicle=VEHICLE)
    assert isinstance(ctrl, AttitudeController)
    assert ctrl.name == name
    zero = AxisReference(0.0, 0.0, 0.0, 0.0)
    u = ctrl.update(0.0, Attitude(0.1, 0.0, 0.0, 0.0, 0.0, 0.0), AttitudeReference(zero, zero, zero))
    assert isinstance(u, Torque)
    ctrl.applied(u, (False, False, False))
    tel = ctrl.telemetry()
    assert tel and all(isinstance(k, str) and isinstance(v, float) for k, v in tel.items())
    ctrl.reset()


def test_protocol_rejects_an_incomplete_controller():
    """The runtime check is not vacuous: an object without ``applied`` is not an AttitudeController."""

    class NoApplied:
        name = "x"

        def reset(self): ...

        def update(self, t_s, meas, ref): ...

        def telemetry(self): ...

    assert not isinstance(NoApplied(), AttitudeController)


def test_gains_dataclasses_are_frozen():
    gains = gains_from_mapping("pid", _first("pid"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        gains.kp = (1.0, 1.0, 1.0)  # type: ignore[misc]


@pytest.mark.parametrize("name", ["aismc", "pid", "smc", "px4", "smc_bl", "stsmc"])
def test_telemetry_values_are_the_telemetry_dict_in_key_order(name):
    """The runner logs telemetry_values(); everyone else reads telemetry(): they must agree at every step."""
    import math as _m

    from controller.types import Attitude, AttitudeReference, AxisReference

    ctrl = make_controller(name, PRESETS[name]["paper"], INERTIA_KG_M2, vehicle=VEHICLE)
    for k in range(20):
        t = 0.01 * k
        ref = AttitudeReference(*(AxisReference(0.1 * _m.sin(t + i), 0.0, 0.0, 0.0) for i in range(3)))
        ctrl.update(t, Attitude(0.01 * k, -0.005 * k, 0.002 * k, 0.1, -0.1, 0.05), ref)
        assert tuple(ctrl.telemetry_values()) == tuple(ctrl.telemetry().values())


def test_auto_gains_need_the_vehicle_and_explicit_numbers_win():
    """``'auto'`` AISMC fields without ``vehicle`` is an error naming the field; with it they are derived
    and recorded in ``derived``; a field given as numbers is used as given and not recorded as derived."""
    robust = PRESETS["aismc"]["robust"]
    with pytest.raises(ValueError, match=r"^theta_init: 'auto' needs the vehicle"):
        make_controller("aismc", robust, INERTIA_KG_M2)
    auto = make_controller("aismc", robust, INERTIA_KG_M2, vehicle=VEHICLE)
    assert "boundary_layer" in auto.derived and auto.axis_params[0].boundary_layer == auto.derived["boundary_layer"][0]
    given = make_controller("aismc", {**robust, "boundary_layer": [0.7, 0.8, 0.9]}, INERTIA_KG_M2, vehicle=VEHICLE)
    assert [p.boundary_layer for p in given.axis_params] == [0.7, 0.8, 0.9]
    assert "boundary_layer" not in given.derived and "theta_max" in given.derived


def test_auto_is_refused_where_a_field_cannot_be_derived():
    with pytest.raises(ValueError, match=r"^lambda1: expected a number or a list of 3 numbers"):
        gains_from_mapping("aismc", {**PRESETS["aismc"]["robust"], "lambda1": "auto"})
    with pytest.raises(ValueError, match=r"^theta_min and theta_max: both 'auto' or neither"):
        gains_from_mapping("aismc", {**PRESETS["aismc"]["robust"], "theta_max": [1.0] * 5})


def test_px4_needs_the_vehicle():
    with pytest.raises(ValueError, match=r"^px4: needs the vehicle's torque per unit of PX4's normalised torque"):
        make_controller("px4", PRESETS["px4"]["paper"], INERTIA_KG_M2)
