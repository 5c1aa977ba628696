"""Build a run from a :class:`~sitl.spec.ScenarioSpec` and execute it in one process.

``run_scenario`` is the entry point of the Python API and of ``aismc-sitl run``. The loop is sampled in
simulated time: at every control instant ``t_k = k / control_rate_hz`` the sensor measures the plant,
the control stack computes rotor speeds, and the plant integrates to ``t_{k+1}`` with them held.
"""

from __future__ import annotations

import enum
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from controller.mixer import Mixer
from controller.reference import AttitudeSignal, Constant, Sum
from controller.registry import make_controller
from controller.stack import ControlStack
from controller.types import AXES
from mavlink_bridge.wire import wire_attitude, wire_rotor_rpm

from .disturbances import DisturbanceModel
from .metrics import summarize
from .plant import Plant
from .scenario import controller_spec, load_scenario
from .sensors import Sensor
from .spec import ScenarioSpec

__all__ = [
    "ExitStatus",
    "RunResult",
    "run_scenario",
    "build_plant",
    "build_sensor",
    "build_control_stack",
    "derived_seeds",
    "resolve_spec",
    "save_spec",
    "load_spec",
    "VEHICLE_COLUMNS",
    "CONTROL_COLUMNS",
]

# Columns the vehicle side logs at each control instant (true state, rotor speeds in effect).
VEHICLE_COLUMNS = ("t", "roll", "pitch", "yaw", "p", "q", "r", "w1", "w2", "w3", "w4")
# Columns the controller side logs per control step, before the controller's telemetry keys.
CONTROL_COLUMNS = ("roll_ref", "pitch_ref", "yaw_ref", "u_roll", "u_pitch", "u_yaw", "sat_roll", "sat_pitch", "sat_yaw")


class ExitStatus(enum.Enum):
    """How a run ended; the value is a sentence for people."""

    COMPLETED = "completed: ran to the end of the scenario"
    DIVERGED = "diverged: |roll| or |pitch| passed the divergence limit, or the state became non-finite"
    CONTROLLER_FAULT = "stopped: the controller returned a non-finite torque"
    STOPPED = "stopped: the run ended early (interrupted, or a process of the MAVLink loop failed)"
    UNCOMMANDED = "uncommanded: the flight model accepted no rotor command (every one refused, or none sent)"


def derived_seeds(seed: int) -> tuple[int, ...]:
    """Independent seeds for the run's random streams (disturbance, sensor, link up, link down)."""
    return tuple(int(s) for s in np.random.SeedSequence(seed).generate_state(4))


def build_plant(spec: ScenarioSpec) -> Plant:
    """The true vehicle of the scenario: nominal parameters scaled by the uncertainty, faults, disturbance."""
    u = spec.uncertainty
    true_vehicle = spec.vehicle.scaled(u.inertia_scale, u.thrust_coeff_scale, u.drag_coeff_scale)
    disturbance = DisturbanceModel(spec.disturbance, derived_seeds(spec.seed)[0], spec.duration_s)
    return Plant(true_vehicle, disturbance, spec.faults, spec.physics_dt_s)


def build_sensor(spec: ScenarioSpec) -> Sensor:
    return Sensor(spec.sensor_noise, derived_seeds(spec.seed)[1])


def reference_signal(spec: ScenarioSpec) -> AttitudeSignal:
    """The scenario's reference: per axis the sum of its terms (zero when none are given)."""

    def axis(terms: Sequence[Any]) -> Any:
        if not terms:
            return Constant(0.0)
        return terms[0] if len(terms) == 1 else Sum(tuple(terms))

    r = spec.reference
    return AttitudeSignal(axis(r.roll), axis(r.pitch), axis(r.yaw))


def build_control_stack(spec: ScenarioSpec, reference: Callable | None = None) -> ControlStack:
    """Controller (nominal inertia) + mixer (nominal b, d, l) + the scenario's reference."""
    v = spec.vehicle
    controller = make_controller(spec.controller.name, spec.controller.gains, v.inertia)
    mixer = Mixer(v.arm_length_m, v.thrust_coeff_n_per_rpm2, v.drag_coeff_nm_per_rpm2, v.rotor_min_rpm, v.rotor_max_rpm)
    return ControlStack(controller, mixer, reference or reference_signal(spec).eval, v.hover_thrust_n)


@dataclass
class RunResult:
    """A finished run: the scenario, the time series (named columns), the summary and how it ended."""

    spec: ScenarioSpec
    columns: tuple[str, ...]
    data: dict[str, np.ndarray]
    summary: dict[str, Any]
    status: ExitStatus
    message: str = ""
    out_dir: Path | None = None
    extra_files: dict[str, Path] = field(default_factory=dict)

    @property
    def diverged(self) -> bool:
        return self.status is not ExitStatus.COMPLETED

    @property
    def t_s(self) -> np.ndarray:
        return self.data["t"]

    def write(self, out_dir: str | Path) -> Path:
        """Write ``timeseries.csv`` and ``summary.json`` into ``out_dir`` (created)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_timeseries(out / "timeseries.csv", self.columns, self.data)
        (out / "summary.json").write_text(json.dumps(self.summary, indent=2, sort_keys=False) + "\n")
        self.out_dir = out
        return out


def write_timeseries(path: Path, columns: Sequence[str], data: Mapping[str, np.ndarray]) -> None:
    """CSV with a header row; floats as Python's shortest round-trip repr, so files compare bit for bit."""
    cols = [data[c] for c in columns]
    with open(path, "w", encoding="ascii") as fh:
        fh.write(",".join(columns) + "\n")
        lists = [c.tolist() for c in cols]
        fh.write("".join([",".join(map(repr, row)) + "\n" for row in zip(*lists)]))


def read_timeseries(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``timeseries.csv`` back into named float arrays."""
    with open(path, encoding="ascii") as fh:
        header = fh.readline().strip().split(",")
    arr = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: arr[:, i] for i, name in enumerate(header)}


def resolve_spec(
    scenario: str | Path | ScenarioSpec,
    controller: str | None,
    seed: int | None,
    overrides: Mapping[str, Any] | None,
) -> ScenarioSpec:
    if isinstance(scenario, ScenarioSpec):
        spec = scenario
        if overrides:
            raise ValueError("overrides apply to a scenario file; pass a path, or change the ScenarioSpec")
    else:
        spec = load_scenario(scenario, overrides)
    if controller is not None:
        name, _, preset = controller.partition(":")
        spec = _replace(spec, controller=controller_spec(name, preset or "paper"))
    if seed is not None:
        spec = _replace(spec, seed=int(seed))
    return spec


def _replace(spec: ScenarioSpec, **changes: Any) -> ScenarioSpec:
    from dataclasses import replace

    return replace(spec, **changes)


def save_spec(spec: ScenarioSpec, path: str | Path) -> None:
    """Hand a resolved scenario to a child process of ours (pickle: trusted, same code on both sides)."""
    import pickle

    Path(path).write_bytes(pickle.dumps(spec, protocol=pickle.HIGHEST_PROTOCOL))


def load_spec(path: str | Path) -> ScenarioSpec:
    import pickle

    spec = pickle.loads(Path(path).read_bytes())
    if not isinstance(spec, ScenarioSpec):
        raise TypeError(f"{path}: not a resolved scenario")
    return spec


def run_scenario(
    scenario: str | Path | ScenarioSpec,
    *,
    controller: str | None = None,
    seed: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    out_dir: str | Path | None = None,
    transport: str = "inprocess",
    progress: Callable[[float], None] | None = None,
    **transport_options: Any,
) -> RunResult:
    """Run one scenario and return its :class:`RunResult` (also written to ``out_dir`` if given).

    ``controller`` is ``NAME`` or ``NAME:PRESET`` (e.g. ``aismc:robust``) and replaces the scenario's;
    ``seed`` replaces its seed; ``overrides`` are dotted YAML paths applied before validation.
    ``transport`` is ``inprocess`` (this process) or ``mavlink`` (flight model and companion as separate
    processes talking MAVLink; options are passed on to the launcher).
    """
    spec = resolve_spec(scenario, controller, seed, overrides)
    if transport == "inprocess":
        if transport_options:
            raise TypeError(f"unexpected options for the in-process transport: {sorted(transport_options)}")
        result = run_inprocess(spec, progress)
    elif transport == "mavlink":
        from .launcher import run_mavlink  # imported lazily: only this transport needs processes

        return run_mavlink(spec, out_dir=out_dir, progress=progress, **transport_options)  # writes out_dir itself
    else:
        raise ValueError(f"unknown transport {transport!r}; expected 'inprocess' or 'mavlink'")
    if out_dir is not None:
        result.write(out_dir)
    return result


def run_inprocess(
    spec: ScenarioSpec, progress: Callable[[float], None] | None = None, wire_rounding: bool = False
) -> RunResult:
    """The whole loop in this process, sim-timed; see the module docstring.

    ``wire_rounding`` passes the measurement and the rotor command through exactly the conversions of the
    MAVLink path (time in whole ms, float32 fields, normalised controls), so that the result equals a
    lockstep MAVLink run bit for bit.
    """
    wall0 = time.perf_counter()
    plant = build_plant(spec)
    sensor = build_sensor(spec)
    stack = build_control_stack(spec)
    period = spec.control_period_s
    n_steps = int(round(spec.duration_s * spec.control_rate_hz))
    limit = spec.divergence_limit_rad
    tel_keys = tuple(stack.telemetry())
    telemetry_values = _telemetry_values(stack.controller)
    columns = VEHICLE_COLUMNS + CONTROL_COLUMNS + tel_keys
    # The log is one flat list of numbers, row after row (extend is cheaper than a tuple per row, and numpy
    # converts a flat list faster); columns_from_flat cuts it into the named columns at the end.
    log: list[float] = []
    log_row = log.extend
    status = ExitStatus.COMPLETED
    message = ""
    tick = max(1, n_steps // 100)
    step = stack.step
    measure = sensor.measure
    advance = plant.advance
    rpm_lo, rpm_hi = spec.vehicle.rotor_min_rpm, spec.vehicle.rotor_max_rpm
    isfinite = math.isfinite
    x = plant.state
    for k in range(n_steps):
        t = k * period
        rpm = plant.rotor_rpm
        try:
            if wire_rounding:
                out = step(*wire_attitude(t, measure(x)))
                cmd = wire_rotor_rpm(out.rotor_rpm, rpm_lo, rpm_hi)
            else:
                out = step(t, measure(x))
                cmd = out.rotor_rpm
        except FloatingPointError as exc:
            status, message = ExitStatus.CONTROLLER_FAULT, str(exc)
            break
        ref, tq, _applied, sat, _rpm_cmd = out  # a ControlOutput
        log_row([t, *x, *rpm, ref.roll.angle, ref.pitch.angle, ref.yaw.angle, *tq, *sat, *telemetry_values()])
        advance(period, cmd)
        x = plant.state
        roll, pitch, yaw, p, q, r = x
        # |roll| < limit and |pitch| < limit (a NaN or infinite roll or pitch fails the comparison), and the
        # rest finite: a finite sum means finite terms; a non-finite sum may be an overflow, so then each
        # is checked.
        if not (-limit < roll < limit and -limit < pitch < limit
                and (isfinite(yaw + p + q + r)
                     or (isfinite(yaw) and isfinite(p) and isfinite(q) and isfinite(r)))):
            status = ExitStatus.DIVERGED
            message = f"diverged at t={t + period:.3f} s: roll={x.roll:.3f} rad, pitch={x.pitch:.3f} rad"
            break
        if progress is not None and k % tick == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    data = columns_from_flat(columns, log)
    wall = time.perf_counter() - wall0
    summary = build_summary(
        spec, data, status, message, wall_time_s=wall, transport="inprocess" + ("+wire" if wire_rounding else "")
    )
    return RunResult(spec, columns, data, summary, status, message)


def _telemetry_values(controller: Any) -> Callable[[], tuple[float, ...]]:
    """The controller's ``telemetry_values`` fast path, or the values of its ``telemetry()`` dict."""
    fast = getattr(controller, "telemetry_values", None)
    if fast is not None:
        return fast
    return lambda: tuple(controller.telemetry().values())


def columns_from_rows(columns: Sequence[str], rows: Sequence[Sequence[float]]) -> dict[str, np.ndarray]:
    arr = np.array(rows, dtype=float).reshape(len(rows), len(columns))
    return {c: arr[:, i] for i, c in enumerate(columns)}


def columns_from_flat(columns: Sequence[str], values: Sequence[float]) -> dict[str, np.ndarray]:
    """:func:`columns_from_rows` for the rows laid end to end in one flat sequence."""
    width = len(columns)
    if len(values) % width:
        raise ValueError(f"{len(values)} logged values do not make whole rows of {width} columns")
    arr = np.array(values, dtype=float).reshape(len(values) // width, width)
    return {c: arr[:, i] for i, c in enumerate(columns)}


def build_summary(
    spec: ScenarioSpec,
    data: Mapping[str, np.ndarray],
    status: ExitStatus,
    message: str,
    **extra: Any,
) -> dict[str, Any]:
    """``summary.json`` content: identification of the run, the metrics and how it ended."""
    metrics = summarize(data, status is not ExitStatus.COMPLETED, spec.criteria)
    n = len(data["t"])
    sim_time = n * spec.control_period_s
    summary: dict[str, Any] = {
        "scenario": spec.name,
        "source": spec.source,
        "controller": spec.controller.label,
        "seed": spec.seed,
        "duration_s": spec.duration_s,
        "simulated_s": sim_time,
        "control_rate_hz": spec.control_rate_hz,
        "physics_dt_s": spec.physics_dt_s,
        "status": status.name.lower(),
        "message": message or status.value,
        **metrics,
        "saturated_fraction": {
            axis: float(np.mean(data[f"sat_{axis}"])) if n else 0.0 for axis in AXES
        },
    }
    final = {k: float(v[-1]) for k, v in data.items() if k.startswith("theta") and n}
    if final:
        summary["final_estimates"] = final
    wall = extra.pop("wall_time_s", None)
    if wall:
        summary["wall_time_s"] = wall
        summary["realtime_factor"] = sim_time / wall
    summary.update(extra)
    return summary
