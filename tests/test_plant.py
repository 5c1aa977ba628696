"""sitl.plant: hover, faults, sub-steps, disturbances and rotor lag, against exact values and solve_ivp."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.mixer import Mixer
from controller.types import Attitude
from sitl.disturbances import DisturbanceModel
from sitl.dynamics import attitude_derivative, rk4_step_const
from sitl.plant import Plant, derivative
from sitl.spec import AxisDisturbance, DisturbanceSpec, GustSpec, LossOfEffectiveness, StuckRotor

TUMBLING = Attitude(0.1, -0.2, 0.3, 1.0, 0.5, -0.8)


def _hover(vehicle) -> tuple[float, float, float, float]:
    w = vehicle.hover_rpm
    return (w, w, w, w)


def _mixer(vehicle) -> Mixer:
    return Mixer(
        vehicle.arm_length_m,
        vehicle.thrust_coeff_n_per_rpm2,
        vehicle.drag_coeff_nm_per_rpm2,
        vehicle.rotor_min_rpm,
        vehicle.rotor_max_rpm,
    )


class _RecordingDisturbance:
    """Stands in for a DisturbanceModel: a fixed torque, remembering when it was sampled."""

    is_zero = False

    def __init__(self, torque_nm=(0.0, 0.0, 0.0)):
        self.torque_nm = torque_nm
        self.times: list[float] = []

    def torque(self, t_s: float):
        self.times.append(t_s)
        return self.torque_nm


@pytest.mark.parametrize("lag_s", [None, 0.03])
def test_hover_with_no_disturbance_stays_exactly_level(paper_vehicle, lag_s):
    vehicle = replace(paper_vehicle, motor_time_constant_s=lag_s)
    plant = Plant(vehicle, None, (), 0.01)
    for _ in range(1000):
        plant.advance(0.01, _hover(vehicle))
    assert plant.state == Attitude(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert plant.t_s == pytest.approx(10.0, abs=1e-9)
    assert tuple(plant.last_torque_nm) == (0.0, 0.0, 0.0)


def test_loss_of_effectiveness_on_rotor_1_gives_the_exact_torque_step(paper_vehicle):
    """10 % loss on rotor 1 (front-right) at hover: roll +dT l/sqrt2, pitch -dT l/sqrt2, yaw +d w^2 / 10,
    with dT = 0.1 m g / 4 the thrust it loses. About 0.067 N m on roll and pitch (scenario 3 of the paper)."""
    v = paper_vehicle
    plant = Plant(v, None, (LossOfEffectiveness(rotor=1, t_s=0.05, loss=0.1),), 0.01)
    torques = []
    for _ in range(10):
        plant.advance(0.01, _hover(v))
        torques.append(tuple(plant.last_torque_nm))
    lost_thrust_n = 0.1 * v.mass_kg * v.gravity_m_s2 / 4.0
    expected = (
        lost_thrust_n * v.arm_length_m / math.sqrt(2.0),
        -lost_thrust_n * v.arm_length_m / math.sqrt(2.0),
        0.1 * v.drag_coeff_nm_per_rpm2 * v.mass_kg * v.gravity_m_s2 / (4.0 * v.thrust_coeff_n_per_rpm2),
    )
    assert expected[0] == pytest.approx(0.067, abs=5e-4)
    for before in torques[:4]:  # sub-steps starting at 0 .. 0.04 s
        assert before == (0.0, 0.0, 0.0)
    for after in torques[6:]:  # sub-steps starting at 0.06 s and later
        np.testing.assert_allclose(after, expected, rtol=0, atol=1e-9)
    assert plant.state.roll > 0.0 and plant.state.pitch < 0.0  # right side down, nose down


@pytest.mark.parametrize("lag_s", [None, 0.03])
def test_stuck_rotor_ignores_its_command(paper_vehicle, lag_s):
    vehicle = replace(paper_vehicle, motor_time_constant_s=lag_s)
    plant = Plant(vehicle, None, (StuckRotor(rotor=3, t_s=0.0, speed_rpm=3000.0),), 0.01)
    w = vehicle.hover_rpm
    plant.advance(0.01, (w, w, 7000.0, w))
    assert plant.rotor_rpm[2] == 3000.0
    if lag_s is None:
        assert plant.rotor_rpm == (w, w, 3000.0, w)
        expected = _mixer(vehicle).forward((w, w, 3000.0, w))[:3]
        np.testing.assert_allclose(plant.last_torque_nm, expected, rtol=1e-12, atol=1e-15)


def test_commands_are_clipped_to_the_rotor_limits(paper_vehicle):
    plant = Plant(paper_vehicle, None, (), 0.01)
    plant.advance(0.01, (9000.0, -5.0, 4000.0, 8000.0))
    assert plant.rotor_rpm == (8000.0, 0.0, 4000.0, 8000.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_raises_naming_the_rotor(paper_vehicle, bad):
    plant = Plant(paper_vehicle, None, (), 0.01)
    with pytest.raises(ValueError, match="rotor 2 command"):
        plant.advance(0.01, (4000.0, bad, 4000.0, 4000.0))
    assert plant.t_s == 0.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(physics_dt_s=0.0), "physics_dt_s"),
        (dict(faults=(LossOfEffectiveness(rotor=5, t_s=1.0, loss=0.1),)), r"faults\[0\].rotor"),
        (dict(faults=(LossOfEffectiveness(rotor=1, t_s=1.0, loss=1.5),)), r"faults\[0\].loss"),
        (dict(faults=(StuckRotor(rotor=1, t_s=math.nan, speed_rpm=0.0),)), r"faults\[0\].t_s"),
    ],
)
def test_bad_construction_raises(paper_vehicle, kwargs, match):
    args = dict(vehicle=paper_vehicle, disturbance=None, faults=(), physics_dt_s=0.01) | kwargs
    with pytest.raises(ValueError, match=match):
        Plant(**args)


def test_negative_duration_raises(paper_vehicle):
    with pytest.raises(ValueError, match="duration_s"):
        Plant(paper_vehicle, None, (), 0.01).advance(-0.01, _hover(paper_vehicle))


@pytest.mark.parametrize(
    "duration_s, physics_dt_s, n",
    [(0.01, 0.002, 5), (0.01, 0.003, 4), (0.01, 0.01, 1), (0.03, 0.01, 3), (0.005, 0.01, 1)],
)
def test_sub_step_count_and_stage_times(paper_vehicle, duration_s, physics_dt_s, n):
    """n = ceil(duration / dt - 1e-9) equal sub-steps; the disturbance is sampled at t, t + h/2, t + h."""
    dist = _RecordingDisturbance()
    plant = Plant(paper_vehicle, dist, (), physics_dt_s)
    plant.advance(duration_s, _hover(paper_vehicle))
    h = duration_s / n
    expected = [t for i in range(n) for t in (i * h, i * h + 0.5 * h, i * h + h)]
    np.testing.assert_allclose(dist.times, expected, rtol=0, atol=1e-15)
    assert plant.t_s == duration_s


def test_one_long_advance_equals_five_short_ones(paper_vehicle):
    """advance(0.01) with physics_dt 0.002 is five RK4 steps of 0.002 s: bit-identical without disturbance."""
    cmd = (4500.0, 4300.0, 4450.0, 4350.0)
    long_plant = Plant(paper_vehicle, None, (), 0.002, initial=TUMBLING)
    short_plant = Plant(paper_vehicle, None, (), 0.002, initial=TUMBLING)
    long_plant.advance(0.01, cmd)
    for _ in range(5):
        short_plant.advance(0.002, cmd)
    assert long_plant.state == short_plant.state
    torque = _mixer(paper_vehicle).forward(cmd)[:3]
    x = tuple(TUMBLING)
    for _ in range(5):
        x = rk4_step_const(x, torque, paper_vehicle.inertia, 0.002)
    np.testing.assert_allclose(long_plant.state, x, rtol=1e-14, atol=1e-15)


def test_one_long_advance_equals_five_short_ones_with_lag_faults_and_disturbance(paper_vehicle):
    """Same with everything on; sub-step start times differ only by rounding, so to 1e-12."""
    vehicle = replace(paper_vehicle, motor_time_constant_s=0.03)
    spec = DisturbanceSpec(
        roll=AxisDisturbance(0.06, 0.005, 4.0), yaw=AxisDisturbance(sine_amplitude_nm=0.01, sine_frequency_rad_s=9.0)
    )
    faults = (LossOfEffectiveness(rotor=2, t_s=0.005, loss=0.2),)
    cmd = (4500.0, 4300.0, 4450.0, 4350.0)
    long_plant = Plant(vehicle, DisturbanceModel(spec, 0, 1.0), faults, 0.002, initial=TUMBLING)
    short_plant = Plant(vehicle, DisturbanceModel(spec, 0, 1.0), faults, 0.002, initial=TUMBLING)
    for _ in range(10):
        long_plant.advance(0.01, cmd)
        for _ in range(5):
            short_plant.advance(0.002, cmd)
    np.testing.assert_allclose(long_plant.state, short_plant.state, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(long_plant.rotor_rpm, short_plant.rotor_rpm, rtol=1e-12)


def test_sine_plus_constant_disturbance_matches_the_analytic_roll(paper_vehicle):
    """At hover, d_roll = c + A sin(w t) only: q = r = 0 stay zero, so p = (c t + A (1 - cos w t) / w) / Jx
    and phi = (c t^2 / 2 + A (t / w - sin(w t) / w^2)) / Jx. The paper's 0.06 + 0.005 sin(4 t), 2 s, to 1e-9."""
    c, a, w = 0.06, 0.005, 4.0
    spec = DisturbanceSpec(roll=AxisDisturbance(constant_nm=c, sine_amplitude_nm=a, sine_frequency_rad_s=w))
    plant = Plant(paper_vehicle, DisturbanceModel(spec, 0, 2.0), (), 0.01)
    jx = paper_vehicle.jx_kg_m2
    for k in range(1, 201):
        plant.advance(0.01, _hover(paper_vehicle))
        t = 0.01 * k
        s = plant.state
        assert s.roll == pytest.approx((c * t * t / 2 + a * (t / w - math.sin(w * t) / w**2)) / jx, abs=1e-9)
        assert s.p == pytest.approx((c * t + a * (1 - math.cos(w * t)) / w) / jx, abs=1e-9)
        assert (s.pitch, s.yaw, s.q, s.r) == (0.0, 0.0, 0.0, 0.0)
    t_last = 1.99  # last sub-step start
    assert plant.last_torque_nm.roll == pytest.approx(c + a * math.sin(w * t_last), abs=1e-12)


def _run_gusts(vehicle, seed: int) -> Attitude:
    spec = DisturbanceSpec(gusts=GustSpec(rate_per_s=2.0, duration_s=0.5, amplitude_std_nm=(0.02, 0.02, 0.01)))
    plant = Plant(vehicle, DisturbanceModel(spec, seed, 5.0), (), 0.01)
    for _ in range(500):
        plant.advance(0.01, _hover(vehicle))
    return plant.state


def test_gusts_are_reproducible_for_a_seed_and_differ_between_seeds(paper_vehicle):
    first = _run_gusts(paper_vehicle, seed=7)
    assert _run_gusts(paper_vehicle, seed=7) == first
    other = _run_gusts(paper_vehicle, seed=8)
    assert np.max(np.abs(np.subtract(first, other))) > 1e-3
    assert np.max(np.abs(first)) > 1e-3  # the gusts did move the vehicle


@pytest.mark.parametrize("physics_dt_s, atol", [(0.002, 1e-8), (0.01, 1e-6)])
def test_rotor_lag_matches_solve_ivp(paper_vehicle, physics_dt_s, atol):
    """1 s of changing commands with lag 30 ms, a sine disturbance and a fault at a period boundary.

    Oracle: the 10-state derivative (attitude + rotor speeds) integrated by DOP853 at rtol 1e-11 per
    0.01 s hold period. Attitude within ``atol`` (rad, rad/s; measured 3e-10 at 2 ms, 2e-7 at 10 ms);
    rotor speeds, solved exactly by the plant, within 1e-6 rpm.
    """
    vehicle = replace(paper_vehicle, motor_time_constant_s=0.03)
    spec = DisturbanceSpec(pitch=AxisDisturbance(0.01, 0.005, 4.0))
    dist = DisturbanceModel(spec, 0, 1.0)
    faults = (LossOfEffectiveness(rotor=4, t_s=0.5, loss=0.25),)
    plant = Plant(vehicle, dist, faults, physics_dt_s, initial=Attitude(0.05, -0.05, 0.1, 0.0, 0.2, -0.1))
    x = list(plant.state) + list(plant.rotor_rpm)
    hover = vehicle.hover_rpm
    for k in range(100):
        t0 = 0.01 * k
        cmd = tuple(hover + 300.0 * math.sin(7.0 * t0 + i) for i in range(4))
        plant.advance(0.01, cmd)
        sol = solve_ivp(
            lambda t, y: derivative(t, y, cmd, vehicle, dist, faults),
            (t0, t0 + 0.01),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-12,
        )
        assert sol.success
        x = sol.y[:, -1]
        np.testing.assert_allclose(plant.state, x[:6], rtol=0, atol=atol)
        np.testing.assert_allclose(plant.rotor_rpm, x[6:], rtol=0, atol=1e-6)
    assert abs(plant.state.roll - 0.05) > 1e-2  # the run did go somewhere


def test_derivative_without_lag_is_eq_1_with_mixer_torque(paper_vehicle):
    cmd = (4500.0, 4300.0, 4450.0, 4350.0)
    x = list(TUMBLING)
    d = derivative(0.0, x, cmd, paper_vehicle)
    assert len(d) == 6
    u = _mixer(paper_vehicle).forward(cmd)[:3]
    np.testing.assert_allclose(d, attitude_derivative(x, u, paper_vehicle.inertia), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    "initial",
    [
        Attitude(0.0, 0.0, 0.0, 1e200, 1e200, 1e200),  # overflow propagates as inf/NaN by itself
        Attitude(0.5, 0.0, 0.0, 0.0, 1.7e308, -1.7e308),  # an RK4 stage takes cos(inf): math raises
    ],
)
def test_numerical_breakdown_gives_a_non_finite_state_not_an_exception(paper_vehicle, initial):
    """A blown-up state is the runner's "diverged" outcome, so advance() must not raise on it."""
    plant = Plant(paper_vehicle, None, (), 0.01, initial=initial)
    plant.advance(0.01, _hover(paper_vehicle))
    assert not all(math.isfinite(v) for v in plant.state)
    assert plant.t_s == 0.01


def test_reset_restores_the_initial_condition(paper_vehicle):
    plant = Plant(paper_vehicle, None, (StuckRotor(rotor=1, t_s=0.0, speed_rpm=0.0),), 0.01, initial=TUMBLING)
    plant.advance(0.05, _hover(paper_vehicle))
    plant.reset(TUMBLING)
    assert (plant.state, plant.t_s, plant.rotor_rpm) == (TUMBLING, 0.0, _hover(paper_vehicle))
    plant.advance(0.01, _hover(paper_vehicle))
    assert plant.rotor_rpm[0] == 0.0  # the fault is re-applied after the reset


# Fault forms: any rotor, thrust and drag apart, a ramped onset, an end time.


def _torque_with(vehicle, faults, t_end_s=0.1, cmd=None):
    """Total torque of the last sub-step after advancing to ``t_end_s`` at hover commands."""
    plant = Plant(vehicle, None, faults, 0.01)
    for _ in range(int(round(t_end_s / 0.01))):
        plant.advance(0.01, cmd or _hover(vehicle))
    return np.array(plant.last_torque_nm)


@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_loss_on_any_rotor_gives_the_eq_2_torque_of_the_weaker_rotor(paper_vehicle, rotor):
    """Eq. (2): roll = s (q2 + q3 - q1 - q4), pitch = s (q1 + q3 - q2 - q4), yaw = d (q3 + q4 - q1 - q2); the
    rotor that loses 30 % drops 0.3 of its q from its term, so each rotor's signs show."""
    v = paper_vehicle
    q = v.hover_rpm**2
    s = v.thrust_coeff_n_per_rpm2 * v.arm_length_m / math.sqrt(2.0)
    signs = {1: (-1, 1, -1), 2: (1, -1, -1), 3: (1, 1, 1), 4: (-1, -1, 1)}[rotor]
    expected = -0.3 * q * np.array([signs[0] * s, signs[1] * s, signs[2] * v.drag_coeff_nm_per_rpm2])
    got = _torque_with(v, (LossOfEffectiveness(rotor=rotor, t_s=0.0, loss=0.3),))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


def test_thrust_loss_and_drag_loss_act_apart(paper_vehicle):
    v = paper_vehicle
    both = _torque_with(v, (LossOfEffectiveness(rotor=2, t_s=0.0, loss=0.4),))
    thrust = _torque_with(v, (LossOfEffectiveness(rotor=2, t_s=0.0, thrust_loss=0.4),))
    drag = _torque_with(v, (LossOfEffectiveness(rotor=2, t_s=0.0, drag_loss=0.4),))
    np.testing.assert_allclose(thrust, [both[0], both[1], 0.0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(drag, [0.0, 0.0, both[2]], rtol=1e-12, atol=1e-15)
    assert both[2] != 0.0 and both[0] != 0.0


def test_a_ramped_loss_grows_linearly_and_a_fault_with_an_end_clears(paper_vehicle):
    v = paper_vehicle
    full = _torque_with(v, (LossOfEffectiveness(rotor=3, t_s=0.0, loss=0.6),))
    ramp = LossOfEffectiveness(rotor=3, t_s=0.0, loss=0.6, ramp_s=0.2)
    # the last sub-step of a 0.1 s advance starts at 0.09 s: 0.09 / 0.2 of the loss
    np.testing.assert_allclose(_torque_with(v, (ramp,), 0.1), 0.45 * full, rtol=1e-9)
    np.testing.assert_allclose(_torque_with(v, (ramp,), 0.3), full, rtol=1e-12)
    clears = LossOfEffectiveness(rotor=3, t_s=0.0, loss=0.6, end_s=0.05)
    np.testing.assert_allclose(_torque_with(v, (clears,), 0.05), full, rtol=1e-12)  # last sub-step at 0.04 s
    np.testing.assert_allclose(_torque_with(v, (clears,), 0.1), 0.0, atol=1e-15)
    stuck = StuckRotor(rotor=4, t_s=0.0, speed_rpm=3000.0, end_s=0.05)
    np.testing.assert_allclose(_torque_with(v, (stuck,), 0.1), 0.0, atol=1e-15)


def test_ramped_and_cleared_faults_converge_to_solve_ivp(paper_vehicle):
    """The stepper holds the fault state of each sub-step's start, scipy follows the continuous ramp: the
    gap is first order in the sub-step (halves when it halves) and small at 1 ms."""
    v = paper_vehicle
    faults = (LossOfEffectiveness(rotor=2, t_s=0.1, thrust_loss=0.05, drag_loss=0.2, ramp_s=0.3, end_s=0.8),)
    cmd = _hover(v)
    sol = solve_ivp(lambda t, x: derivative(t, x, cmd, v, None, faults), (0.0, 1.0), [0.0] * 6,
                    rtol=1e-11, atol=1e-13, max_step=0.0005)
    gaps = []
    for dt in (0.002, 0.001):
        plant = Plant(v, None, faults, dt)
        for _ in range(100):
            plant.advance(0.01, cmd)
        gaps.append(np.max(np.abs(np.array(plant.state) - sol.y[:, -1])))
    assert 1.8 < gaps[0] / gaps[1] < 2.2, gaps
    assert gaps[1] < 1e-3 * np.max(np.abs(sol.y[:, -1])), gaps


@pytest.mark.parametrize(("kwargs", "problem"), [
    (dict(loss=0.1, thrust_loss=0.2), "give loss .* or thrust_loss/drag_loss, not both"),
    (dict(), "no loss given"),
    (dict(loss=0.1, end_s=1.0), "end_s: expected a time after t_s"),
    (dict(loss=0.1, ramp_s=-1.0), "ramp_s: expected a finite duration >= 0"),
])
def test_bad_loss_forms_are_named(kwargs, problem):
    with pytest.raises(ValueError, match=problem):
        LossOfEffectiveness(rotor=1, t_s=2.0, **kwargs)
