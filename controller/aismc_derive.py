"""Per-axis AISMC parameters, and the ``'auto'`` ones derived from the vehicle and the sensor.

Contract: :func:`axis_params` takes the AISMC gains, the nominal inertia (kg m^2) and, when any field is
``'auto'``, a :class:`~controller.authority.VehicleInfo`; it returns one :class:`AxisParams` per axis
and a record ``{field: per-axis values}`` of what it derived. A field given as numbers is used as given
(an explicit value always wins over the derivation). Pure maths.

Derivation (one axis; ``J`` its nominal inertia, ``tau`` its torque authority in N m, ``a = lambda1 + c``,
``dt`` the nominal control period, ``T = adaptation_time_s``). docs/aismc-derivation.md, section "Robust
preset: bounds derived from the vehicle", has the reasoning at length.

1. What the law can hold. Between samples ``u_dot = -a u + Theta0_hat beta - G sw(sigma)`` with
   ``G = K + Theta1_hat + Theta2_hat + a (Theta3_hat + Theta4_hat)``; with ``|sw| <= 1`` and ``beta = 0``
   in steady state, the torque the law can hold is ``G / a``. Theta3 bounds ``|f|`` and Theta4 ``|Delta_f|``
   (torques, N m); together the switching term never needs to ask for more than the rotors give, so each
   gets half the authority, ``Theta3,4 in [0, tau / 2]``; Theta1 and Theta2 bound torque *rates*: that
   share within ``T``, ``Theta1,2 in [0, tau / (2 T)]``. Theta0 estimates the inertia: ``[J / 2, 2 J]``,
   starting at ``J``. Then ``G_max / a = tau (1 + 1 / (a T)) + K / a >= tau``: any torque the vehicle can
   produce can be asked for (the hand-picked bounds gave ``G_max / a`` = 0.09 N m; an earlier derivation
   gave each ``tau``, ``G_max / a >= 2 tau``, which doubled the boundary layer of item 2 and halved the stiffness in it).
2. Sampled stability of the fast loop. With the model acceleration estimate, ``sigma = u / J + r`` (``r``
   the error terms), so inside the boundary layer the sampled ``u`` obeys
   ``u+ = (alpha - (1 - alpha) kappa) u + ...``, ``alpha = exp(-a dt)``, ``kappa = G / (a eps J)``:
   stable for ``kappa < (1 + alpha) / (1 - alpha)``. We keep half of that at ``G = G_max``:
   ``eps = G_max / (kappa_max a J)``, ``kappa_max = KAPPA_MARGIN (1 + alpha) / (1 - alpha)``. A growing
   gain can then never push the loop unstable (the ``paper`` preset's sign switching is ``eps -> 0``).
3. Noise as it reaches sigma. ``sigma = (u + f) / J - x_d'' + a e_dot + (lambda2 + c lambda1) e
   + c lambda2 int(e)`` (e measured minus reference). White angle noise of std ``s_a`` enters through
   ``(lambda2 + c lambda1) e`` (and a random walk through ``c lambda2 int(e)``, ``c lambda2 s_a sqrt(t dt)``,
   slow, left to the integral), white rate noise of std ``s_r`` through ``a e_dot`` (Euler rate ~ body rate
   near level); ``f / J`` and the kinematic coupling add terms of order ``|omega| s_r``, negligible near
   hover. So ``s_sigma = sqrt(((lambda2 + c lambda1) s_a)^2 + (a s_r)^2)``. The dead zone is
   ``DEAD_ZONE_SIGMAS * s_sigma`` (noise alone leaves it with probability 6e-5 per sample), and the
   boundary layer is at least ``2 *`` the dead zone. Zero noise in the scenario is taken as the floor
   ``NOISE_FLOOR_ANGLE_RAD``, ``NOISE_FLOOR_RATE_RAD_S`` (a good attitude estimate), so that a clean run
   still has a dead zone.
4. Adaptation speed. At ``|sigma| = eps`` each bound goes from 0 to its maximum in ``T``:
   ``gamma1,2 = (tau / (2 T)) / (eps T)``, ``gamma3,4 = (tau / 2) / (a eps T)`` (their law has the factor
   ``a``), ``gamma0 = J / (a eps^2 T)`` (``|beta| ~ a eps`` at the layer's edge).
5. Leakage, from where the estimates settle. Under a steady torque ``d`` inside the layer the law holds
   ``d = G sigma / (a eps)`` with ``sigma != 0`` (the integral of ``e`` in ``s`` carries it: ``e -> 0``,
   ``sigma -> c s``), so ``|sigma|`` stays above a noise-sized dead zone and only the leakage ``L`` stops
   the adaptation: ``Theta_i = gamma_i' |sigma| / L`` (``gamma_i'`` the rate of item 4). With
   ``x = |sigma| / eps`` that gives ``d = (K / a) x + tau (1 + 1 / (a T)) x^2 / (T L)`` and
   ``Theta3 = Theta4 = (tau / 2) x / (T L)``: the estimates settle where the leakage puts them, whatever
   the run's length, and the loop's stiffness in the layer is ``d / |sigma|``, i.e.
   ``x = d / (2 Theta3)``: the higher the estimates settle (relative to ``tau / 2``), the stiffer.
   ``L`` is the smallest leakage that keeps every survivable fault off the bound: the torque the largest
   holdable single-rotor loss needs, ``d_f`` (``VehicleInfo.fault_torque_nm``: 0.98 N m roll/pitch,
   0.118 N m yaw), settles exactly at ``Theta3 = Theta4 = tau / 2`` (``x = T L``):
   ``L = d_f / (T (tau (1 + 1 / (a T)) + K / a))``, 0.717 1/s on roll and pitch, 0.699 on yaw. A smaller
   fault settles at ``Theta3 ~ (tau / 2) sqrt(d / d_f)``. (The earlier fixed ``L = 0.1`` 1/s, with the
   bounds at ``tau``, put ``Theta3,4`` at 2.61 N m, 3 % under the bound, for a 30 % loss on rotor 2,
   d = 0.26 N m: the leakage-adaptation equilibrium, not a slow drift.)
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from .authority import VehicleInfo

__all__ = ["AUTO", "AUTO_FIELDS", "AxisParams", "axis_params", "KAPPA_MARGIN", "DEAD_ZONE_SIGMAS",
           "leakage_rate", "NOISE_FLOOR_ANGLE_RAD", "NOISE_FLOOR_RATE_RAD_S", "sigma_noise_std"]

AUTO = "auto"
AUTO_FIELDS = ("theta_init", "gamma", "boundary_layer", "adaptation_dead_zone", "theta_min", "theta_max", "leakage")
KAPPA_MARGIN = 0.5  # fraction of the sampled loop's stability limit used at the largest gain
DEAD_ZONE_SIGMAS = 16.0  # dead zone in standard deviations of the noise in sigma
LAYER_OVER_DEAD_ZONE = 2.0  # the boundary layer is at least this many dead zones wide
NOISE_FLOOR_ANGLE_RAD = 1e-4
NOISE_FLOOR_RATE_RAD_S = 1e-3
THETA_INIT_BOUNDS = 1e-4  # initial Theta_hat_1..4 (the paper's Theta = 0.0001)

Vec5 = tuple[float, float, float, float, float]


class AxisParams(NamedTuple):
    """The parameters of one axis that may be derived: eps (rad/s^2), dead zone (rad/s^2), gamma_0..4,
    initial Theta_hat_0..4, the projection bounds (None = unbounded) and the leakage rate (1/s)."""

    boundary_layer: float
    dead_zone: float
    gamma: Vec5
    theta_init: Vec5
    theta_min: Vec5 | None
    theta_max: Vec5 | None
    leakage: float


def sigma_noise_std(lambda1: float, lambda2: float, c: float, angle_std_rad: float, rate_std_rad_s: float) -> float:
    """Std of the white sensor noise as it reaches sigma, rad/s^2 (item 3 of the module docstring)."""
    a = lambda1 + c
    return math.hypot((lambda2 + c * lambda1) * angle_std_rad, a * rate_std_rad_s)


def leakage_rate(k: float, a: float, tau_nm: float, fault_torque_nm: float, t_adapt_s: float) -> float:
    """Leakage on Theta_hat_1..4, 1/s (item 5 of the module docstring): under the steady torque
    ``fault_torque_nm`` the adaptation-leakage equilibrium puts Theta3 = Theta4 at their bound ``tau_nm / 2``."""
    return fault_torque_nm / (t_adapt_s * (tau_nm * (1.0 + 1.0 / (a * t_adapt_s)) + k / a))


def _derive_axis(g: Any, i: int, inertia: float, info: VehicleInfo) -> dict[str, Any]:
    l1, l2, c, k = g.lambda1[i], g.lambda2[i], g.c[i], g.K[i]
    a = l1 + c
    tau = info.torque_authority_nm[i]
    t_adapt = g.adaptation_time_s
    s_a = max(info.angle_noise_std_rad, NOISE_FLOOR_ANGLE_RAD)
    s_r = max(info.rate_noise_std_rad_s, NOISE_FLOOR_RATE_RAD_S)
    dead_zone = DEAD_ZONE_SIGMAS * sigma_noise_std(l1, l2, c, s_a, s_r)
    share = 0.5 * tau  # each of Theta3, Theta4 (and Theta1, Theta2 over T): together the whole authority
    rate_bound = share / t_adapt
    theta_min = (0.5 * inertia, 0.0, 0.0, 0.0, 0.0)
    theta_max = (2.0 * inertia, rate_bound, rate_bound, share, share)
    g_max = k + theta_max[1] + theta_max[2] + a * (theta_max[3] + theta_max[4])
    alpha = math.exp(-a * info.control_period_s)
    kappa_max = KAPPA_MARGIN * (1.0 + alpha) / (1.0 - alpha)
    eps = max(g_max / (kappa_max * a * inertia), LAYER_OVER_DEAD_ZONE * dead_zone)
    gamma = (
        inertia / (a * eps * eps * t_adapt),
        rate_bound / (eps * t_adapt),
        rate_bound / (eps * t_adapt),
        share / (a * eps * t_adapt),
        share / (a * eps * t_adapt),
    )
    return {
        "leakage": leakage_rate(k, a, tau, info.fault_torque_nm[i], t_adapt),
        "boundary_layer": eps,
        "adaptation_dead_zone": dead_zone,
        "gamma": gamma,
        "theta_init": (inertia, THETA_INIT_BOUNDS, THETA_INIT_BOUNDS, THETA_INIT_BOUNDS, THETA_INIT_BOUNDS),
        "theta_min": theta_min,
        "theta_max": theta_max,
    }


def axis_params(
    gains: Any, inertia_kg_m2: tuple[float, float, float], vehicle: VehicleInfo | None
) -> tuple[tuple[AxisParams, AxisParams, AxisParams], dict[str, tuple[Any, Any, Any]]]:
    """Per-axis parameters of an :class:`~controller.aismc.AISMCGains`, deriving the ``'auto'`` fields.

    Returns the three :class:`AxisParams` and ``{field: (roll, pitch, yaw) values}`` for the derived
    fields. Raises ValueError naming the first ``'auto'`` field when ``vehicle`` is None.
    """
    auto = [name for name in AUTO_FIELDS if getattr(gains, name) == AUTO]
    if auto and vehicle is None:
        raise ValueError(
            f"{auto[0]}: 'auto' needs the vehicle's torque authority and sensor noise "
            "(make_controller(..., vehicle=VehicleInfo)); give numbers instead to build it without them"
        )
    derived_axes = [
        _derive_axis(gains, i, inertia_kg_m2[i], vehicle) if auto and vehicle is not None else {} for i in range(3)
    ]
    params = []
    for i in range(3):
        def pick(name: str, per_axis: bool) -> Any:
            value = getattr(gains, name)
            if value == AUTO:
                return derived_axes[i][name]
            return value[i] if per_axis else value

        params.append(AxisParams(
            boundary_layer=pick("boundary_layer", True),
            dead_zone=pick("adaptation_dead_zone", True),
            gamma=pick("gamma", False),
            theta_init=pick("theta_init", False),
            theta_min=pick("theta_min", False),
            theta_max=pick("theta_max", False),
            leakage=pick("leakage", False),
        ))
    record = {name: tuple(derived_axes[i][name] for i in range(3)) for name in auto}
    return (params[0], params[1], params[2]), record
