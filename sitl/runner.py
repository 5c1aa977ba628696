"""Build a run from a :class:`~sitl.spec.ScenarioSpec` and execute it in one process.

``run_inprocess`` is the in-process transport of :func:`aismc_sitl.run_scenario`. The loop is sampled in
simulated time: at every control instant ``t_k = k / control_rate_hz`` the sensor measures the plant,
the control stack computes rotor speeds, and the plant integrates to ``t_{k+1}`` with them held. The
step is :class:`sitl.step_core.StepCore`, the flight-model process's too: the control stack is its
command source (over an ideal link answering each sample at once, over an emulated one behind the
companion's sample policy) and :class:`~sitl.step_core.SimClock` its clock.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from pymavlink.dialects.v20 import common

from controller.authority import vehicle_info
from controller.mixer import Mixer
from controller.reference import AttitudeSignal, Constant, Sum
from controller.registry import make_controller
from controller.stack import ControlStack
from controller.types import AXES
from mavlink_bridge.link import LINK_STREAMS, LinkDirection, direction_summary
from mavlink_bridge.wire import (
    attitude_fields,
    ms_to_s,
    quaternion_wxyz,
    s_to_usec,
    sim_time_ms,
    wire_attitude,
    wire_controls,
    wire_rotor_rpm,
)

from .core import CommandPolicy, ExitStatus, StaleState
from .step_core import SimClock, StepCore, StopRun
from .disturbances import DisturbanceModel
from .metrics import summarize
from .verdict import judge
from .plant import Plant
from .scenario import controller_spec, load_scenario
from .sensors import Sensor
from .spec import ScenarioSpec

__all__ = [
    "ExitStatus",
    "RunResult",
    "build_plant",
    "build_sensor",
    "build_control_stack",
    "derived_seeds",
    "resolve_spec",
    "save_spec",
    "load_spec",
    "VEHICLE_COLUMNS",
    "CONTROL_COLUMNS",
    "LINK_COLUMNS",
    "run_inprocess",
    "fill_for_metrics",
    "reference_at",
]

# Columns the vehicle side logs at each control instant (true state, rotor speeds in effect).
VEHICLE_COLUMNS = ("t", "roll", "pitch", "yaw", "p", "q", "r", "w1", "w2", "w3", "w4")
# Columns the controller side logs per control step, before the controller's telemetry keys.
CONTROL_COLUMNS = ("roll_ref", "pitch_ref", "yaw_ref", "u_roll", "u_pitch", "u_yaw", "sat_roll", "sat_pitch", "sat_yaw")
# Columns every run ends with: sensor-to-actuator delay of the command in effect (sim s), its StaleState
# code, and whether the link delivered the step's ATTITUDE to the controller (1) or lost it (0).
LINK_COLUMNS = ("cmd_age_s", "stale_state", "delivered")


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
    mixer = Mixer(v.arm_length_m, v.thrust_coeff_n_per_rpm2, v.drag_coeff_nm_per_rpm2, v.rotor_min_rpm, v.rotor_max_rpm)
    noise = spec.sensor_noise
    info = vehicle_info(mixer, v.hover_thrust_n, noise.angle_std_rad, noise.rate_std_rad_s, spec.control_period_s)
    controller = make_controller(spec.controller.name, spec.controller.gains, v.inertia, vehicle=info)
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
    """The scenario with ``controller`` (``NAME[:PRESET]``), ``seed`` and ``overrides`` applied.

    ``controller`` replaces the scenario's controller section (its gains were the scenario controller's);
    gain overrides (``controller.gains.KEY``) apply on top of the chosen preset, and the spec records the
    complete gains used."""
    if isinstance(scenario, ScenarioSpec):
        spec = scenario
        if overrides:
            raise ValueError("overrides apply to a scenario file; pass a path, or change the ScenarioSpec")
        if controller is not None:
            name, _, preset = controller.partition(":")
            spec = _replace(spec, controller=controller_spec(name, preset or "paper", gains_dir=spec.gains_dir))
    else:
        if controller is not None:
            name, _, preset = controller.partition(":")
            overrides = {"controller": {"name": name, "preset": preset or "paper"}, **(overrides or {})}
        spec = load_scenario(scenario, overrides)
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


def run_inprocess(
    spec: ScenarioSpec,
    progress: Callable[[float], None] | None = None,
    wire_rounding: bool = False,
    policy: CommandPolicy | None = None,
) -> RunResult:
    """The whole loop in this process, sim-timed; see the module docstring.

    ``wire_rounding`` passes the measurement and the rotor command through exactly the conversions of the
    MAVLink path (time in whole ms, float32 fields, normalised controls), so that the result equals a
    lockstep MAVLink run bit for bit. A scenario whose link is not ideal runs through
    :func:`run_linked` (always with the wire rounding): the link in simulated time, ``policy`` (the
    stale policy and the command-age limit) and the companion's newest-sample rule, exactly as the
    lockstep flight model and the companion run it.
    """
    if spec.clock != "lockstep":
        raise ValueError(f"clock: {spec.clock!r} paces the MAVLink loop by the wall clock; in process the loop "
                         "runs in simulated time (lockstep): use transport 'mavlink', or clock lockstep")
    if not spec.link.is_ideal:
        return run_linked(spec, policy or CommandPolicy(), progress)
    wall0 = time.perf_counter()
    # An ideal link in lockstep: every command answers its own step's sample (age 0, fresh) and every
    # ATTITUDE is delivered; the policy is checked, and plays no part.
    core = _core(spec, policy or CommandPolicy())
    source = _IdealStack(spec, core, wire_rounding)
    core.run(source, SimClock(core.n_steps, progress))
    if progress is not None:
        progress(1.0)
    data = source.data()
    wall = time.perf_counter() - wall0
    summary = build_summary(spec, data, core.status, core.message, source.controller, wall_time_s=wall,
                            transport="inprocess" + ("+wire" if wire_rounding else ""))
    return RunResult(spec, source.logged + LINK_COLUMNS, data, summary, core.status, core.message)


def _core(spec: ScenarioSpec, policy: CommandPolicy, down: LinkDirection | None = None,
          up: LinkDirection | None = None) -> StepCore:
    """The step core of an in-process run of ``spec`` (its plant, sensor, rate, duration, limits)."""
    rate = spec.control_rate_hz
    v = spec.vehicle
    return StepCore(build_plant(spec), build_sensor(spec), policy, rate, int(round(spec.duration_s * rate)),
                    spec.divergence_limit_rad, v.hover_rpm, v.rotor_min_rpm, v.rotor_max_rpm, down, up)


class _IdealStack:
    """The command source of :func:`run_inprocess` over an ideal link: the control stack answers each
    step's own sample at once (:meth:`~sitl.step_core.StepCore.take_now`); with ``wire_rounding`` the
    measurement and the command pass the MAVLink path's conversions (float32 fields, ms time,
    normalised controls). Nothing reaches ``deliver`` or ``arrived``: there is no link to carry it."""

    def __init__(self, spec: ScenarioSpec, core: StepCore, wire_rounding: bool):
        stack = build_control_stack(spec)
        self.core = core
        self.controller = stack.controller
        self.step = stack.step
        self.telemetry_values = _telemetry_values(stack.controller)
        self.logged = VEHICLE_COLUMNS + CONTROL_COLUMNS + tuple(stack.telemetry())
        self.take_now = core.take_now
        self.rpm_lo, self.rpm_hi = core.rpm_lo, core.rpm_hi
        self.publish = self._publish_wire if wire_rounding else self._publish_exact
        self.log: list[float] = []  # one flat list of numbers, row after row
        self.log_extend = self.log.extend
        self.out: Any = None  # the ControlOutput of this step

    def _publish_exact(self, k: int, t: float, meas: Any) -> float:
        try:
            self.out = out = self.step(t, meas)
        except FloatingPointError as exc:
            raise StopRun(ExitStatus.CONTROLLER_FAULT, str(exc)) from None
        self.take_now(t, out.rotor_rpm)
        return 1.0

    def _publish_wire(self, k: int, t: float, meas: Any) -> float:
        try:
            self.out = out = self.step(*wire_attitude(t, meas))
            rpm = wire_rotor_rpm(out.rotor_rpm, self.rpm_lo, self.rpm_hi)
        except FloatingPointError as exc:
            raise StopRun(ExitStatus.CONTROLLER_FAULT, str(exc)) from None
        self.take_now(t, rpm)
        return 1.0

    def deliver(self, k: int, t: float, due: list[Any]) -> None:
        raise AssertionError("an ideal link delivers nothing later: the sample is answered in publish")

    def arrived(self, payload: Any) -> None:
        raise AssertionError("an ideal link carries no command: it is taken in publish")

    def row(self, t: float, x: Any, rpm_now: Sequence[float], age_s: float, state: StaleState, delivered: float) -> None:
        """The vehicle's and the controller's columns; the link columns are the same every step (age 0,
        fresh, delivered) and are added by :meth:`data`."""
        ref, tq, _applied, sat, _rpm = self.out
        self.log_extend([t, *x, *rpm_now, ref.roll.angle, ref.pitch.angle, ref.yaw.angle, *tq, *sat,
                         *self.telemetry_values()])

    def data(self) -> dict[str, np.ndarray]:
        """The logged columns and the link columns, after checking that every row was fresh."""
        data = columns_from_flat(self.logged, self.log)
        n = len(data["t"])
        fresh = self.core.hold.state_steps[StaleState.FRESH]
        if fresh != n:  # an ideal link's every command answers its own step: nothing else is possible
            raise AssertionError(f"{n - fresh} of {n} steps over an ideal link were not fresh")
        data.update(cmd_age_s=np.zeros(n), stale_state=np.full(n, float(StaleState.FRESH)), delivered=np.ones(n))
        return data


def _plain_gains(gains: Mapping[str, Any]) -> dict[str, Any]:
    """The complete gains of the run as JSON data (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in gains.items()}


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
    controller: Any = None,
    **extra: Any,
) -> dict[str, Any]:
    """``summary.json`` content: identification of the run, the metrics and how it ended. ``controller``:
    the run's controller, if this process has it (its derived values are recorded; else one is built)."""
    completed = status is ExitStatus.COMPLETED
    metrics = {**summarize(data, not completed), **judge(spec, data, completed)}
    n = len(data["t"])
    sim_time = n * spec.control_period_s
    summary: dict[str, Any] = {
        "scenario": spec.name,
        "source": spec.source,
        "controller": spec.controller.label,
        "gains": _plain_gains(spec.controller.gains),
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
    # "gains" has 'auto' where the controller derives a value from the vehicle and the sensor: record it.
    if controller is None:
        controller = build_control_stack(spec).controller
    derived = getattr(controller, "derived", None)
    if derived:
        summary["controller_derived"] = derived
    final = {k: float(v[-1]) for k, v in data.items() if k.startswith("theta") and n}
    if final:
        summary["final_estimates"] = final
    wall = extra.pop("wall_time_s", None)
    if wall:
        summary["wall_time_s"] = wall
        summary["realtime_factor"] = sim_time / wall
    summary.update(extra)
    return summary


# --------------------------------------------------------------------------------------------------
# The loop with a link: what the lockstep flight model and the companion do, in one process

_UP_TYPE = "SET_ACTUATOR_CONTROL_TARGET"
_CMD_FRAME_BYTES = 55  # its MAVLink 2 frame, unsigned: 10 header + 43 payload (no trailing zero) + 2 CRC


class _Frames:
    """Wire sizes (bytes) of the flight model's messages, for a link with a serial line: the frames
    themselves are packed by pymavlink exactly as the flight model packs them (MAVLink 2 trims a
    payload's trailing zero bytes, so a size depends on the values). Without a serial line the size
    plays no part and nothing is packed."""

    def __init__(self, needed: bool):
        self.needed = needed
        if needed:
            self.mav = common.MAVLink(None, srcSystem=1, srcComponent=1)

    def size(self, encode: Callable[[Any], Any]) -> int:
        return len(encode(self.mav).pack(self.mav)) if self.needed else 0


def run_linked(
    spec: ScenarioSpec, policy: CommandPolicy, progress: Callable[[float], None] | None = None
) -> RunResult:
    """The loop with the scenario's link emulated in simulated time, in this process.

    Per step, as :mod:`aismc_sitl.flight_model` (lockstep) and :mod:`aismc_sitl.companion` do it: the
    flight model's messages of the step (ATTITUDE, ATTITUDE_QUATERNION; HEARTBEAT and SYSTEM_TIME once a
    simulated second; a STATUSTEXT before step 0) are offered to the ``down`` direction in that order
    (seeded ``derived_seeds(seed)[3]``, so the random draws are the flight model's); of what is due, the
    newest ATTITUDE newer than every one delivered before is answered by the control stack (through the
    float32 wire fields); the answer is offered to ``up`` (``[2]``) at the step's time; every command
    due is validated (controls in [0, 1], the command-age limit of ``policy``) and the newest accepted
    one drives the rotors under the stale policy (:class:`~sitl.core.CommandHold`). The result equals
    a lockstep MAVLink run of the same scenario and seed bit for bit, logs in the same columns
    (the controller columns of each step from the sample its command answered, NaN before the first).
    """
    wall0 = time.perf_counter()
    link = spec.link
    seeds = derived_seeds(spec.seed)
    down = LinkDirection(link.down, int(seeds[3]), stream=LINK_STREAMS["down"])
    up = LinkDirection(link.up, int(seeds[2]), stream=LINK_STREAMS["up"])
    core = _core(spec, policy, down, up)
    source = _LinkedStack(spec, core)
    core.run(source, SimClock(core.n_steps, progress))
    if progress is not None:
        progress(1.0)
    data = columns_from_flat(source.columns, source.log)
    wall = time.perf_counter() - wall0
    summary = build_summary(spec, fill_for_metrics(data), core.status, core.message, source.stack.controller,
                            wall_time_s=wall, transport="inprocess+link")
    summary["link"] = {
        "mode": "sim_time",
        "down": direction_summary(down, link.down, "ATTITUDE"),
        "up": direction_summary(up, link.up, _UP_TYPE),
        "commands": {"accepted": core.accepted, "refused": source.refused, "answered": source.answered_count},
        "stale_time_s": {s.name.lower(): core.hold.state_steps[s] * core.period_s for s in StaleState},
    }
    return RunResult(spec, source.columns, data, summary, core.status, core.message)


class _LinkedStack:
    """The command source of :func:`run_linked`: the flight model's messages offered to the link, and the
    control stack behind the companion's sample policy (the newest ATTITUDE delivered, if newer than every
    one before; duplicates and older samples dropped) answering through it (:class:`~sitl.step_core.StepCore`)."""

    def __init__(self, spec: ScenarioSpec, core: StepCore):
        self.core = core
        self.stack = stack = build_control_stack(spec)
        self.step, self.reference = stack.step, stack.reference
        self.telemetry_values = _telemetry_values(stack.controller)
        tel_keys = tuple(stack.telemetry())
        self.nan_ctrl = (math.nan,) * (len(CONTROL_COLUMNS) - 3 + len(tel_keys))  # but the reference
        self.columns = VEHICLE_COLUMNS + CONTROL_COLUMNS + tel_keys + LINK_COLUMNS
        link = spec.link
        self.frames = _Frames(link.down.baud is not None or link.up.baud is not None)
        self.steps_per_s = max(1, int(round(spec.control_rate_hz)))
        self.epoch_us = int(time.time() * 1e6)  # SYSTEM_TIME's Unix time plays no part but in its frame size
        self.rpm_lo, self.rpm_hi = core.rpm_lo, core.rpm_hi
        self.submit_down, self.submit_up = core.down.submit, core.up.submit  # type: ignore[union-attr]
        self.log: list[float] = []  # one flat list of numbers, row after row
        self.answered: dict[int, tuple[float, ...]] = {}  # sample -> its controller columns but the reference
        self.answered_count = 0
        self.refused = {"out_of_range": 0, "non_finite": 0, "too_old": 0}
        self.newest_delivered = -1
        self.ref_k: Any = None
        # The flight model's first message through the link: its start STATUSTEXT, offered at t = 0.
        text = f"aismc-sitl: {spec.name[:20]} lockstep {spec.control_rate_hz:g} Hz"[:50].encode("ascii", "replace")
        self.submit_down(0.0, None, "STATUSTEXT", self.frames.size(lambda m: m.statustext_encode(6, text)))

    def publish(self, k: int, t: float, meas: Any) -> float:
        frames = self.frames
        submit = self.submit_down
        t_w, m_w = wire_attitude(t, meas)
        if frames.needed:  # the fields exactly as the flight model packs them
            ms = sim_time_ms(t)
            fields = attitude_fields(t, meas)
            qw = quaternion_wxyz(fields[1], fields[2], fields[3])
            a_size = frames.size(lambda m: m.attitude_encode(*fields))
            q_size = frames.size(lambda m: m.attitude_quaternion_encode(ms, *qw, *fields[4:]))
        else:
            a_size = q_size = 0
        self.ref_k = ref_k = self.reference(t_w)  # the reference at the sample's time: logged now, used when answered
        delivered = 0.0 if submit(t, (k, t_w, m_w, ref_k), "ATTITUDE", a_size) is None else 1.0
        submit(t, None, "ATTITUDE_QUATERNION", q_size)
        if k % self.steps_per_s == 0:
            submit(t, None, "HEARTBEAT", frames.size(lambda m: m.heartbeat_encode(2, 0, 129, 0, 4)))
            submit(t, None, "SYSTEM_TIME", frames.size(
                lambda m: m.system_time_encode(self.epoch_us + int(round(t * 1e6)), sim_time_ms(t))))
        return delivered

    def deliver(self, k: int, t: float, due: list[Any]) -> None:
        """The companion answers the newest ATTITUDE delivered now if it is newer than every one before."""
        want = None
        for payload in due:
            if payload is not None and payload[0] > self.newest_delivered:
                self.newest_delivered = payload[0]
                want = payload
        if want is None:
            return
        j, tj, mj, ref_j = want
        try:
            out = self.step(tj, mj, ref_j)
        except (ArithmeticError, ValueError) as exc:
            raise StopRun(ExitStatus.CONTROLLER_FAULT, f"{type(exc).__name__}: {exc} at t={tj:.6f} s") from None
        ref, tq, _applied, sat, rpm_cmd = out
        controls = wire_controls(rpm_cmd, self.rpm_lo, self.rpm_hi)
        if not math.isfinite(controls[0] + controls[1] + controls[2] + controls[3]):
            raise StopRun(ExitStatus.CONTROLLER_FAULT, f"non-finite rotor command {rpm_cmd} rpm at t={tj:.6f} s")
        self.answered[j] = (*tq, *sat, *self.telemetry_values())  # the reference is logged per step (row)
        self.answered_count += 1
        self.submit_up(t, (s_to_usec(tj), controls), _UP_TYPE, _CMD_FRAME_BYTES)

    def arrived(self, payload: tuple[int, Sequence[float]]) -> None:
        refusal = self.core.accept(payload[0], payload[1], False)
        if refusal is not None:
            self.refused[refusal[0]] += 1

    def row(self, t: float, x: Any, rpm_now: Sequence[float], age_s: float, state: StaleState, delivered: float) -> None:
        """The vehicle's columns, the reference of this step's sample, and the controller's columns of the
        sample the command in effect answered (NaN before the first)."""
        ref_k = self.ref_k
        ctrl = self.answered.get(self.core.cmd_sample, self.nan_ctrl)
        self.log.extend([t, *x, *rpm_now, ref_k.roll.angle, ref_k.pitch.angle, ref_k.yaw.angle, *ctrl, age_s,
                         float(state), delivered])


def reference_at(spec: ScenarioSpec, t_s: np.ndarray) -> np.ndarray:
    """The scenario's reference angles (roll, pitch, yaw; rad) at each time, evaluated at the whole ms the
    ATTITUDE carries (the companion's sample time), as the companion's control stack evaluates them."""
    signal_eval = reference_signal(spec).eval
    out = np.empty((len(t_s), 3))
    for i, t in enumerate(t_s.tolist()):
        ref = signal_eval(ms_to_s(sim_time_ms(t)))
        out[i] = (ref.roll.angle, ref.pitch.angle, ref.yaw.angle)
    return out


def fill_for_metrics(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Forward-fill NaN controller columns (the command in effect is the last one applied; 0 before any)."""
    out = dict(data)
    for c in CONTROL_COLUMNS:
        col = out.get(c)
        if col is None or not np.isnan(col).any():
            continue
        mask = np.isnan(col)
        idx = np.where(~mask, np.arange(len(col)), 0)
        np.maximum.accumulate(idx, out=idx)
        col = col[idx]
        col[np.isnan(col)] = 0.0
        out[c] = col
    return out
