"""The companion: the controller side of the MAVLink loop, run the way an onboard computer runs it.

Contract
--------
In: the vehicle's HEARTBEAT and ATTITUDE (``time_boot_ms`` = simulated time of the sample), and
optionally SET_ATTITUDE_TARGET addressed to this component (a live attitude setpoint). Out: one
SET_ACTUATOR_CONTROL_TARGET per processed ATTITUDE, with ``time_usec`` = that sample's time, and our own
HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) once per wall second, from the start: a ``udpin`` vehicle learns
our address from it. Until the vehicle has been heard it goes out ten times a second instead, so a first
heartbeat sent before the vehicle's socket was open (lost) costs at most 0.1 s of start-up (the first
intervals are 5, 10, 20, ... ms), not a second. Units and field layouts are those of :mod:`mavlink_bridge.wire`.

What it computes is what :func:`sitl.runner.run_inprocess` computes for the same measurement: the
same :class:`~controller.stack.ControlStack` (:func:`sitl.runner.build_control_stack`), stepped at
``t = time_boot_ms / 1000`` with the decoded float32 values. The controller's time comes only from the
messages; the wall clock paces heartbeats, timeouts, statistics and log flushing, never the maths.

Sample policy, per poll of the link (everything arrived since the last one):

* a message whose MAVLink ``seq`` repeats one already seen from its (system, component) is a
  duplicate and dropped; a gap in ``seq`` counts the missing messages as lost (a late message that
  fills a gap is counted as reordered instead). An ATTITUDE is the exception: it is judged by its
  ``time_boot_ms`` alone (below), since after a gap of 128 or more messages (a long outage) ``seq``
  cannot tell a repeat from a new message;
* an ATTITUDE whose ``time_boot_ms`` equals the newest processed one is a duplicate, an older one is
  stale; both are dropped;
* of several fresh ATTITUDE in one poll only the newest is answered (the others are counted skipped);
* an ATTITUDE with a NaN or infinite angle or rate is refused (``attitude_non_finite``): nothing is
  computed from it and nothing is sent for it.

Reference: the scenario's signal, until a SET_ATTITUDE_TARGET addressed to us switches to live mode
for good (or ``live_reference`` starts in it). In live mode the setpoint (quaternion ``q`` w, x, y, z,
NED to FRD) is smoothed by an :class:`~controller.reference.AttitudeCommandFilter` started at rest at
the current reference, evaluated at each sample time.

How a run ends (:class:`CompanionExit`, exit codes of :data:`EXIT_CODES`): the vehicle's HEARTBEAT
with ``system_status`` MAV_STATE_POWEROFF (0), SIGTERM (0), SIGINT (130), a non-finite controller
command or an arithmetic error in the controller (1; nothing is sent for it), the vehicle silent for ``vehicle_timeout_s`` after it was heard
(4). Before the vehicle is heard, :class:`HeartbeatTimeout` (3) or
:class:`~mavlink_bridge.endpoint.EndpointError` (2, bad URL or port in use) is raised.

Ground stations (:mod:`mavlink_bridge.client_side`, issue 13): the controller's gains are parameters of
our component (``AISMC_K_R``, ...); a PARAM_SET changes the running controller at the next sample boundary,
is said on stderr and recorded (``gains``, ``param_events`` in the summary). The controller's internals
go out as DEBUG_FLOAT_ARRAY or NAMED_VALUE_FLOAT at ``--internals-rate`` Hz of sample time. Behind MAVProxy
these reach us, and our replies the ground station, through the flight model's routing.

Files in ``out_dir``: ``companion.csv`` (one row per processed sample, flushed about once a wall
second), ``companion_summary.json`` (link statistics, the gains record and how the run ended) and
``companion.tlog``, stamped in the vehicle's clock like ``telemetry.tlog`` (:mod:`mavlink_bridge.tlog_clock`).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import select
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from pymavlink import mavutil

from controller.numbers import is_integer, is_real
from controller.reference import AttitudeCommandFilter
from controller.stack import ControlStack

from mavlink_bridge.client_side import CompanionClients  # issue 13: parameters (gains), commands, internals, tlog clock
from mavlink_bridge.sequence import DUPLICATE as _DUPLICATE
from mavlink_bridge.sequence import NEW as _NEW
from mavlink_bridge.sequence import SeqTracker
from mavlink_bridge.endpoint import Endpoint, profile_from_env
from mavlink_bridge.wire import COMPANION_COMPONENT, DEFAULT_ROTOR_GROUP, attitude_from_fields, euler_from_quaternion_wxyz, rpm_to_controls, s_to_usec
import aismc_sitl.exits as exits
from .signals import StopSignals
from sitl.runner import build_control_stack
from sitl.spec import ScenarioSpec

__all__ = [
    "CompanionOptions",
    "CompanionResult",
    "CompanionExit",
    "CompanionError",
    "HeartbeatTimeout",
    "LinkStats",
    "EXIT_CODES",
    "CSV_NAME",
    "SUMMARY_NAME",
    "TLOG_NAME",
    "run_companion",
]

CSV_NAME = "companion.csv"
SUMMARY_NAME = "companion_summary.json"
TLOG_NAME = "companion.tlog"

_PROG = "aismc-sitl companion"
_HEARTBEAT_PERIOD_S = 1.0
_HELLO_PERIOD_S = 0.1  # heartbeat period until the vehicle's HEARTBEAT has been heard ...
_HELLO_FIRST_S = 0.005  # ... after a first interval this short, doubled at each hello (a vehicle started
# together with us is usually listening within a few ms; no need to wait a whole period for it)
_TICK_PERIOD_S = 1.0  # wall seconds between CSV flushes and --verbose lines
_ML = mavutil.mavlink
_POWEROFF = _ML.MAV_STATE_POWEROFF
_ATTITUDE_IGNORE = _ML.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_MSG_HEARTBEAT = _ML.MAVLINK_MSG_ID_HEARTBEAT
_MSG_ATTITUDE = _ML.MAVLINK_MSG_ID_ATTITUDE
_MSG_SET_ATTITUDE_TARGET = _ML.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_CLIENT_IDS = CompanionClients.MESSAGE_IDS  # issue 13: what mavlink_bridge.client_side answers


class CompanionExit(enum.Enum):
    """How a companion run ended; the value is a sentence for people."""

    POWEROFF = "completed: the vehicle reported MAV_STATE_POWEROFF"
    TERMINATED = "stopped by SIGTERM"
    INTERRUPTED = "stopped by SIGINT"
    CONTROLLER_FAULT = "failed: the controller returned a non-finite command; nothing was sent for that sample"
    VEHICLE_LOST = "failed: the vehicle went silent"
    NO_HEARTBEAT = "failed: no HEARTBEAT from the vehicle"
    CRASHED = "failed: unexpected error in the companion (see its stderr)"

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self]


EXIT_CODES = {
    CompanionExit.POWEROFF: exits.OK,
    CompanionExit.TERMINATED: exits.OK,
    CompanionExit.INTERRUPTED: exits.SIGINT,
    CompanionExit.CONTROLLER_FAULT: exits.FAILED,
    CompanionExit.VEHICLE_LOST: exits.PEER_LOST,
    CompanionExit.NO_HEARTBEAT: exits.NO_PEER,
    CompanionExit.CRASHED: exits.FAILED,
}
EXIT_BAD_INPUT = exits.BAD_INPUT


class CompanionError(RuntimeError):
    """The companion could not run; ``exit_code`` is what the command line returns for it."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


class HeartbeatTimeout(CompanionError):
    """No HEARTBEAT from the vehicle within ``heartbeat_timeout_s``; the message names URL and ids."""

    def __init__(self, message: str):
        super().__init__(message, EXIT_CODES[CompanionExit.NO_HEARTBEAT])


def _check_int(name: str, value: object, low: int, high: int) -> None:
    if not is_integer(value, low, high):
        raise ValueError(f"CompanionOptions.{name} must be an integer {low}..{high}, got {value!r}")


def _check_positive(name: str, value: object) -> None:
    if not is_real(value, gt=0.0):
        raise ValueError(f"CompanionOptions.{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class CompanionOptions:
    """Where to connect, who we are, and how long to wait. Times are wall seconds."""

    url: str  # any pymavlink connection string (udpout:HOST:PORT, udpin:..., tcp:..., tcpin:...)
    system_id: int = 1  # the vehicle's own system, as an onboard computer is
    component_id: int = COMPANION_COMPONENT  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 1  # the vehicle whose ATTITUDE we answer
    target_component: int = 1
    rotor_group: int = DEFAULT_ROTOR_GROUP  # SET_ACTUATOR_CONTROL_TARGET.group_mlx
    heartbeat_timeout_s: float = 10.0  # no vehicle HEARTBEAT by then: HeartbeatTimeout
    vehicle_timeout_s: float = 5.0  # vehicle silent this long after it was heard: VEHICLE_LOST
    exit_on_poweroff: bool = True  # the vehicle's MAV_STATE_POWEROFF heartbeat ends the run cleanly
    command_filter_bandwidth_rad_s: float = 4.0  # smoothing of live SET_ATTITUDE_TARGET setpoints
    live_reference: bool = False  # start in live mode: the reference is only SET_ATTITUDE_TARGET
    internals: str = "array"  # issue 13: controller internals as DEBUG_FLOAT_ARRAY ("array") or NAMED_VALUE_FLOAT
    internals_rate_hz: float = 0.0  # ... at this rate of sample time (0: off)
    verbose: bool = False  # per-second loop statistics on stderr
    out_dir: Path | None = None  # companion.csv, companion_summary.json, companion.tlog
    cpu: int | None = None  # pin this process to one CPU at start (Linux)
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (never logged)

    def __post_init__(self) -> None:
        if not isinstance(self.url, str) or not self.url:
            raise ValueError(f"CompanionOptions.url must be a connection string, got {self.url!r}")
        for name in ("system_id", "component_id", "target_system", "target_component"):
            _check_int(name, getattr(self, name), 1, 255)
        _check_int("rotor_group", self.rotor_group, 0, 255)
        for name in ("heartbeat_timeout_s", "vehicle_timeout_s", "command_filter_bandwidth_rad_s"):
            _check_positive(name, getattr(self, name))
        if self.cpu is not None:
            _check_int("cpu", self.cpu, 0, 4095)
        CompanionClients.check_options(self.internals, self.internals_rate_hz)  # issue 13
        if self.out_dir is not None and not isinstance(self.out_dir, Path):
            object.__setattr__(self, "out_dir", Path(self.out_dir))


class LinkStats:
    """Counters of one run (what ``companion_summary.json`` reports under ``link``)."""

    __slots__ = (
        "attitude_received", "attitude_processed", "duplicates", "stale_dropped", "skipped_not_newest",
        "commands_sent", "heartbeats_sent", "vehicle_heartbeats", "setpoints_received", "setpoints_ignored",
        "setpoints_rejected", "lost_by_seq", "reordered", "attitude_non_finite",
    )

    attitude_received: int
    attitude_processed: int
    duplicates: int
    stale_dropped: int
    skipped_not_newest: int
    commands_sent: int
    heartbeats_sent: int
    vehicle_heartbeats: int
    setpoints_received: int
    setpoints_ignored: int
    setpoints_rejected: int
    lost_by_seq: int
    reordered: int
    attitude_non_finite: int

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}



# The argparse defaults are the options' own (one definition of each default).
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(CompanionOptions)}

@dataclass
class CompanionResult:
    """A finished companion run: how it ended, its counters, and the summary written to ``out_dir``."""

    exit: CompanionExit
    message: str
    stats: LinkStats
    summary: dict[str, Any]
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return self.exit.exit_code


def _telemetry_values(controller: Any) -> Callable[[], tuple]:
    """The controller's ``telemetry_values()`` (the values of ``telemetry()`` without the dict), or the dict's values."""
    fast = getattr(controller, "telemetry_values", None)
    if fast is not None:
        return fast
    return lambda: tuple(controller.telemetry().values())


def _log(message: str) -> None:
    print(f"{_PROG}: {message}", file=sys.stderr, flush=True)


def _pin_cpu(cpu: int) -> None:
    if not hasattr(os, "sched_setaffinity"):
        _log(f"--cpu {cpu} ignored: this platform has no sched_setaffinity")
        return
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        raise CompanionError(f"cannot pin the companion to CPU {cpu}: {exc.strerror or exc}", EXIT_BAD_INPUT) from None


def _heartbeat_info(msg: Any) -> dict[str, int]:
    return {
        "system_id": msg.get_srcSystem(),
        "component_id": msg.get_srcComponent(),
        "type": msg.type,
        "autopilot": msg.autopilot,
        "base_mode": msg.base_mode,
        "custom_mode": msg.custom_mode,
        "system_status": msg.system_status,
        "mavlink_version": msg.mavlink_version,
    }


class _Companion:
    """One run: the loop and its state. Rare events are methods; the per-sample path is inline in ``loop``."""

    def __init__(self, spec: ScenarioSpec, options: CompanionOptions, stack: ControlStack):
        self.spec = spec
        self.options = options
        self.stack = stack
        self.signal_eval = stack.reference  # the scenario's reference, t_s -> AttitudeReference
        self.stats = LinkStats()
        self.trackers: dict[tuple[int, int], SeqTracker] = {}
        self.vehicle: dict[str, int] | None = None  # the vehicle's latest HEARTBEAT
        self.other_heartbeats: set[tuple[int, int]] = set()
        self.heard = False
        self.poweroff = False
        self.filter: AttitudeCommandFilter | None = None  # set in live mode
        self.setpoint = (0.0, 0.0, 0.0)  # live setpoint (roll, pitch, yaw), rad
        self.switched_at_s: float | None = None
        self.switched_by: str | None = None
        self.newest_ms = -1  # time_boot_ms of the newest processed sample
        self.first_ms: int | None = None
        self.compute_sum_s = 0.0
        self.compute_max_s = 0.0
        self.wall0 = time.monotonic()
        self.cpu0 = time.process_time()
        self.csv: TextIO | None = None
        # companion.csv rows not yet written, each already formatted (by row_format, right after the
        # sample's command went out): the once-a-second flush is then a plain write, not a stall of the loop
        self.rows: list[str] = []
        self.row_format = ""
        self.tel_keys = tuple(stack.telemetry())
        # --verbose: the counters at the start of the current wall second, and its longest compute time
        self._window = (self.wall0, 0, 0, 0, 0.0)  # wall, processed, lost, duplicates, compute sum
        self._window_max = 0.0
        if options.live_reference:
            self._enter_live(None, "--live-reference")
        self.clients = CompanionClients(spec, options, stack.controller, self.tel_keys, _log)  # issue 13

    # -- reference ---------------------------------------------------------------------------------
    @property
    def reference_mode(self) -> str:
        return "scenario" if self.filter is None else "live"

    def _enter_live(self, t_s: float | None, by: str) -> None:
        """Start the command filter at rest at the current reference (the scenario's at the newest sample)."""
        ref = self.signal_eval(0.0 if t_s is None else t_s)
        start = (ref.roll.angle, ref.pitch.angle, ref.yaw.angle)
        self.filter = AttitudeCommandFilter(self.options.command_filter_bandwidth_rad_s, start)
        self.setpoint = start
        self.switched_at_s = t_s
        self.switched_by = by

    def _on_setpoint(self, msg: Any, src: tuple[int, int]) -> None:
        o = self.options
        if msg.target_system != o.system_id or msg.target_component != o.component_id:
            return
        st = self.stats
        st.setpoints_received += 1
        if msg.type_mask & _ATTITUDE_IGNORE:
            st.setpoints_ignored += 1
            return
        try:
            sp = euler_from_quaternion_wxyz(*msg.q)
        except ValueError as exc:
            st.setpoints_rejected += 1
            if st.setpoints_rejected == 1:
                _log(f"SET_ATTITUDE_TARGET from {src[0]}/{src[1]} ignored: {exc}")
            return
        if self.filter is None:
            t_s = None if self.first_ms is None else self.newest_ms / 1000.0
            self._enter_live(t_s, f"SET_ATTITUDE_TARGET from {src[0]}/{src[1]}")
            at = "before the first sample" if t_s is None else f"after the sample at t={t_s:.3f} s"
            _log(f"reference: live from SET_ATTITUDE_TARGET ({src[0]}/{src[1]}) {at}, "
                 f"setpoint roll {sp[0]:+.4f} pitch {sp[1]:+.4f} yaw {sp[2]:+.4f} rad")
        self.setpoint = sp

    # -- vehicle -----------------------------------------------------------------------------------
    def _on_heartbeat(self, msg: Any) -> None:
        self.stats.vehicle_heartbeats += 1
        self.vehicle = _heartbeat_info(msg)
        self.heard = True
        if msg.system_status == _POWEROFF and self.options.exit_on_poweroff:
            self.poweroff = True

    def ready_event(self) -> dict[str, Any]:
        o = self.options
        return {
            "event": "ready",
            "url": o.url,
            "vehicle": self.vehicle,
            "companion": {"system_id": o.system_id, "component_id": o.component_id, "pid": os.getpid()},
            "reference": self.reference_mode,
            "controller": self.spec.controller.label,
        }

    # -- logs --------------------------------------------------------------------------------------
    def open_csv(self, out_dir: Path) -> None:
        self.csv = open(out_dir / CSV_NAME, "w", encoding="ascii")
        columns = (
            ("t", "roll_ref", "pitch_ref", "yaw_ref", "u_roll", "u_pitch", "u_yaw", "sat_roll", "sat_pitch", "sat_yaw")
            + self.tel_keys
            + ("w_cmd1", "w_cmd2", "w_cmd3", "w_cmd4")
        )
        self.csv.write(",".join(columns) + "\n")
        self.csv.flush()
        self.row_format = ",".join(["%r"] * len(columns)) + "\n"  # what ",".join(map(repr, row)) writes

    def flush_rows(self) -> None:
        """Append the buffered rows (all floats, flags as 0.0/1.0, by ``repr``, as :func:`sitl.runner.write_timeseries` does)."""
        if self.csv is None:
            return
        if self.rows:
            self.csv.write("".join(self.rows))
            self.rows.clear()
        self.csv.flush()

    def tick(self, now: float, endpoint: Endpoint) -> None:
        """Once a wall second: flush the logs and, with ``verbose``, print the loop statistics."""
        self.flush_rows()
        endpoint.flush_tlog()
        if not self.options.verbose:
            return
        st = self.stats
        lost = self._lost()
        w0, n0, lost0, dup0, sum0 = self._window
        n = st.attitude_processed - n0
        span = max(now - w0, 1e-9)
        mean_us = (self.compute_sum_s - sum0) / n * 1e6 if n else 0.0
        _log(f"{n / span:8.1f} samples/s  lost {lost - lost0}  duplicates {st.duplicates - dup0}  "
             f"compute mean {mean_us:.1f} us max {self._window_max * 1e6:.1f} us  reference {self.reference_mode}")
        self._window = (now, st.attitude_processed, lost, st.duplicates, self.compute_sum_s)
        self._window_max = 0.0

    def _lost(self) -> int:
        o = self.options
        tr = self.trackers.get((o.target_system, o.target_component))
        return 0 if tr is None else tr.lost

    def summary(self, exit: CompanionExit, message: str, endpoint: Endpoint | None) -> dict[str, Any]:
        o = self.options
        st = self.stats
        vehicle_key = (o.target_system, o.target_component)
        tr = self.trackers.get(vehicle_key)
        st.lost_by_seq = 0 if tr is None else tr.lost
        st.reordered = 0 if tr is None else tr.reordered
        n = st.attitude_processed
        return {
            "exit": exit.name.lower(),
            "exit_code": exit.exit_code,
            "message": message or exit.value,
            "url": o.url,
            "system_id": o.system_id,
            "component_id": o.component_id,
            "target_system": o.target_system,
            "target_component": o.target_component,
            "rotor_group": o.rotor_group,
            "scenario": self.spec.name,
            "source": self.spec.source,
            "controller": self.spec.controller.label,
            "vehicle": self.vehicle,
            "reference": {
                "mode": self.reference_mode,
                "initial_mode": "live" if o.live_reference else "scenario",
                "switched_at_s": self.switched_at_s,
                "switched_by": self.switched_by,
                "setpoint_rad": list(self.setpoint) if self.filter is not None else None,
                "command_filter_bandwidth_rad_s": o.command_filter_bandwidth_rad_s,
            },
            "link": st.as_dict(),
            **self.clients.summary(),  # issue 13: gains (the run's gains record), clients, internals, events
            "sources": {f"{k[0]}/{k[1]}": t.as_dict() for k, t in sorted(self.trackers.items())},
            "other_heartbeats": sorted(f"{k[0]}/{k[1]}" for k in self.other_heartbeats),
            "endpoint": dict(endpoint.stats) if endpoint is not None else {},
            "signing": endpoint.signing_summary() if endpoint is not None else {"enabled": False},
            "timing": {
                "first_sample_s": None if self.first_ms is None else self.first_ms / 1000.0,
                "last_sample_s": None if self.first_ms is None else self.newest_ms / 1000.0,
                "compute_mean_s": self.compute_sum_s / n if n else None,
                "compute_max_s": self.compute_max_s if n else None,
                "wall_time_s": time.monotonic() - self.wall0,
                "cpu_time_s": time.process_time() - self.cpu0,
            },
        }

    # -- the loop ----------------------------------------------------------------------------------
    def loop(self, ep: Endpoint, stop: StopSignals, ready: Callable[[dict[str, Any]], None] | None) -> tuple[CompanionExit, str]:
        o = self.options
        st = self.stats
        mav = ep.mav
        vehicle_key = (o.target_system, o.target_component)
        own_key = (o.system_id, o.component_id)
        heartbeat = mav.heartbeat_encode(_ML.MAV_TYPE_ONBOARD_CONTROLLER, _ML.MAV_AUTOPILOT_INVALID, 0, 0, _ML.MAV_STATE_ACTIVE)
        # One command message, refilled and re-packed per sample (pack reads its fields each time).
        cmd = mav.set_actuator_control_target_encode(0, o.rotor_group, o.target_system, o.target_component, [0.0] * 8)
        v = self.spec.vehicle
        rpm_min, rpm_max = v.rotor_min_rpm, v.rotor_max_rpm

        fd = ep.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        if stop.fd is not None:
            poller.register(stop.fd, select.POLLIN)
        wait = poller.poll
        receive = ep.poll
        send = ep.send
        step = self.stack.step
        telemetry_values = _telemetry_values(self.stack.controller)
        trackers = self.trackers
        rows_append = self.rows.append if self.csv is not None else None
        row_format = self.row_format
        mono = time.monotonic
        perf = time.perf_counter
        isfinite = math.isfinite
        clients = self.clients  # issue 13: parameter sets pending, internals schedule, the tlog's vehicle clock
        pending_sets = clients.pending_sets
        internals = clients.internals
        vclock = clients.clock

        now = mono()
        heard_deadline = now + o.heartbeat_timeout_s
        vehicle_timeout = o.vehicle_timeout_s
        next_heartbeat = now
        hello = _HELLO_FIRST_S / 2.0
        next_tick = now + _TICK_PERIOD_S
        last_rx = now
        ready_done = False
        pending = None  # newest fresh ATTITUDE received before the vehicle's HEARTBEAT
        newest_ms = self.newest_ms
        while True:
            now = mono()
            if now >= next_heartbeat:
                send(heartbeat)
                st.heartbeats_sent += 1
                if self.heard:
                    period = _HEARTBEAT_PERIOD_S
                else:
                    period = hello = min(_HELLO_PERIOD_S, hello * 2.0)
                next_heartbeat += period
                if next_heartbeat <= now:
                    next_heartbeat = now + period
            if now >= next_tick:
                self.tick(now, ep)
                next_tick = now + _TICK_PERIOD_S
            if stop.received is not None:
                if stop.received == signal.SIGINT:
                    return CompanionExit.INTERRUPTED, ""
                return CompanionExit.TERMINATED, ""
            if ready_done:
                deadline = last_rx + vehicle_timeout
                if now >= deadline:
                    last = "no sample" if self.first_ms is None else f"the last sample at t={newest_ms / 1000.0:.3f} s"
                    return CompanionExit.VEHICLE_LOST, (
                        f"{o.url}: the vehicle ({vehicle_key[0]}/{vehicle_key[1]}) sent nothing for "
                        f"{now - last_rx:.1f} s (limit {vehicle_timeout:g} s); {last} was answered"
                    )
            else:
                deadline = heard_deadline
                if now >= deadline:
                    raise HeartbeatTimeout(self._no_heartbeat_message())
            timeout = min(next_heartbeat, next_tick, deadline) - now
            if not wait(int(timeout * 1000.0) + 1):
                continue
            if stop.received is not None:
                stop.drain()
            msgs = receive(True)  # the socket (or the signal pipe) is readable
            if not msgs:
                continue
            now = mono()

            best = pending
            for msg in msgs:
                h = msg._header  # srcSystem, srcComponent, seq, msgId: get_*() minus a call each
                key = (h.srcSystem, h.srcComponent)
                if key == own_key:
                    continue
                mid = h.msgId
                seq = h.seq
                tr = trackers.get(key)
                if tr is None:
                    trackers[key] = SeqTracker(seq, now)
                    status = _NEW
                elif (seq - tr.last) & 255 == 1 and now == tr.t:  # in order, same poll: check(), inline
                    tr.received += 1
                    tr.seen[seq] = 1
                    tr.last = seq
                    status = _NEW
                else:
                    status = tr.check(seq, now)
                if key == vehicle_key:
                    last_rx = now
                    if mid == _MSG_ATTITUDE:
                        # Judged by time_boot_ms, not by seq: after a gap of 128 or more messages (a
                        # link outage) a sequence number cannot tell a repeat from a new sample, and a
                        # true repeat carries its original's time: never newer than the newest processed
                        # sample or than this poll's best.
                        st.attitude_received += 1
                        if not isfinite(msg.roll + msg.pitch + msg.yaw + msg.rollspeed + msg.pitchspeed + msg.yawspeed):
                            st.attitude_non_finite += 1  # refused: nothing is computed from it, nothing sent
                            continue
                        tms = msg.time_boot_ms
                        if tms <= newest_ms:
                            if tms == newest_ms or status == _DUPLICATE:
                                st.duplicates += 1
                            else:
                                st.stale_dropped += 1
                        elif best is None:
                            best = msg
                        elif tms > best.time_boot_ms:
                            st.skipped_not_newest += 1
                            best = msg
                        elif tms == best.time_boot_ms or status == _DUPLICATE:
                            st.duplicates += 1
                        else:
                            st.skipped_not_newest += 1
                        continue
                    if status == _DUPLICATE:
                        continue
                    if mid == _MSG_HEARTBEAT:
                        self._on_heartbeat(msg)
                        continue
                elif status == _DUPLICATE:
                    continue
                elif mid == _MSG_HEARTBEAT:
                    self.other_heartbeats.add(key)
                    continue
                if mid == _MSG_SET_ATTITUDE_TARGET:
                    self._on_setpoint(msg, key)
                elif mid in _CLIENT_IDS:  # issue 13: parameters, commands, the vehicle's SYSTEM_TIME
                    clients.on_message(msg, key == vehicle_key, ep)

            if not ready_done and self.heard:
                ready_done = True
                last_rx = now
                # issue 13: our HEARTBEAT before our first command, so that a vehicle choosing its commander
                # by HEARTBEAT (behind a router our earlier hellos may have gone nowhere) knows us by then
                send(heartbeat)
                st.heartbeats_sent += 1
                next_heartbeat = now + _HEARTBEAT_PERIOD_S
                if ready is not None:
                    ready(self.ready_event())
            if best is not None:
                if not ready_done:
                    pending = best
                    continue
                pending = None
                tms = best.time_boot_ms
                vclock.sample_us = tms * 1000  # issue 13: the tlog's time base is the vehicle's clock
                if pending_sets:  # issue 13: parameter sets (gains) take effect at this sample boundary
                    clients.commit(tms / 1000.0, ep)
                t0 = perf()
                t, meas = attitude_from_fields(
                    tms, best.roll, best.pitch, best.yaw, best.rollspeed, best.pitchspeed, best.yawspeed
                )
                filt = self.filter
                try:
                    if filt is None:
                        out = step(t, meas)
                    else:
                        sp = self.setpoint
                        out = step(t, meas, filt.update(t, sp[0], sp[1], sp[2]))
                except (ArithmeticError, ValueError) as exc:  # FloatingPointError, or a math domain error
                    return CompanionExit.CONTROLLER_FAULT, (
                        f"{type(exc).__name__}: {exc} at t={t:.6f} s; stopped sending rotor commands")
                ref, tq, _applied, sat, rpm = out  # a ControlOutput
                controls = rpm_to_controls(rpm, rpm_min, rpm_max)
                if not isfinite(controls[0] + controls[1] + controls[2] + controls[3]):
                    return CompanionExit.CONTROLLER_FAULT, (
                        f"non-finite rotor command {rpm} rpm at t={t:.6f} s; stopped sending rotor commands"
                    )
                cmd.time_usec = s_to_usec(t)
                cmd.controls = controls
                dt = perf() - t0  # the computation; the send and the log row come after it
                send(cmd)  # first: the vehicle (another core, or this one at once) goes on meanwhile
                st.commands_sent += 1
                st.attitude_processed += 1
                if self.first_ms is None:
                    self.first_ms = tms
                self.newest_ms = newest_ms = tms
                if rows_append is not None:
                    rows_append(row_format % (t, ref[0][0], ref[1][0], ref[2][0], tq[0], tq[1], tq[2],
                                              sat[0] * 1.0, sat[1] * 1.0, sat[2] * 1.0, *telemetry_values(), *rpm))
                if t >= internals.next_t:  # issue 13: controller internals at the user's rate
                    clients.send_internals(t, telemetry_values(), tq, ep)
                self.compute_sum_s += dt
                if dt > self.compute_max_s:
                    self.compute_max_s = dt
                if dt > self._window_max:
                    self._window_max = dt
            if self.poweroff:
                if stop.received is not None:  # both at once: the signal is why this process stops
                    return (CompanionExit.INTERRUPTED if stop.received == signal.SIGINT else CompanionExit.TERMINATED), ""
                return CompanionExit.POWEROFF, ""

    def _no_heartbeat_message(self) -> str:
        o = self.options
        heard = ""
        if self.other_heartbeats:
            ids = ", ".join(f"{s}/{c}" for s, c in sorted(self.other_heartbeats))
            heard = f" (heard HEARTBEAT only from system/component {ids}; check --target-system/--target-component)"
        elif not self.trackers:
            heard = " (nothing at all was received; is the flight model running and sending to this address?)"
        return (
            f"{o.url}: no HEARTBEAT from the vehicle (system {o.target_system}, component {o.target_component}) "
            f"within {o.heartbeat_timeout_s:g} s{heard}"
        )


def run_companion(
    spec: ScenarioSpec,
    options: CompanionOptions,
    ready: Callable[[dict[str, Any]], None] | None = None,
) -> CompanionResult:
    """Run the controller of ``spec`` (a :class:`~sitl.spec.ScenarioSpec`) against a MAVLink vehicle.

    Opens ``options.url``, sends HEARTBEAT (10 Hz until the vehicle is heard, then 1 Hz), waits for the
    vehicle's HEARTBEAT, then calls
    ``ready(event)`` once (``event`` is ``{"event": "ready", "url", "vehicle": {system_id, component_id,
    type, autopilot, base_mode, custom_mode, system_status, mavlink_version}, "companion": {...},
    "reference", "controller"}``) and answers ATTITUDE until the run ends (see the module docstring).
    With ``options.out_dir`` the logs are written there, also when the run fails.

    Raises
    ------
    EndpointError
        Bad connection string, or the port is in use (exit code 2).
    HeartbeatTimeout
        No vehicle HEARTBEAT within ``options.heartbeat_timeout_s`` (exit code 3).
    CompanionError
        ``options.cpu`` cannot be used (exit code 2).
    """

    if options.cpu is not None:
        _pin_cpu(options.cpu)
    out_dir = options.out_dir
    files: dict[str, Path] = {}
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        files = {"csv": out_dir / CSV_NAME, "summary": out_dir / SUMMARY_NAME, "tlog": out_dir / TLOG_NAME}
    comp = _Companion(spec, options, build_control_stack(spec))
    ep = Endpoint(options.url, options.system_id, options.component_id, tlog_path=files.get("tlog"),
                  clock_us=comp.clients.clock,  # issue 13: the vehicle's clock, as telemetry.tlog
                  bookkeeping=False,  # LinkStats and the seq trackers are the companion's own counters
                  signing_key=options.signing_key)
    ep.start()
    exit_, message = CompanionExit.CRASHED, ""
    try:
        with StopSignals() as stop:
            if out_dir is not None:
                comp.open_csv(out_dir)
            try:
                with profile_from_env("companion"):
                    exit_, message = comp.loop(ep, stop, ready)
            except HeartbeatTimeout as exc:
                exit_, message = CompanionExit.NO_HEARTBEAT, str(exc)
                raise
            except KeyboardInterrupt:  # no handler of ours (not the main thread)
                exit_, message = CompanionExit.INTERRUPTED, ""
    finally:
        summary = comp.summary(exit_, message, ep)
        comp.flush_rows()
        if comp.csv is not None:
            comp.csv.close()
        ep.stop()
        if out_dir is not None:
            summary["files"] = {k: p.name for k, p in files.items()}
            files["summary"].write_text(json.dumps(summary, indent=2) + "\n")
    return CompanionResult(exit_, summary["message"], comp.stats, summary, out_dir, files)
