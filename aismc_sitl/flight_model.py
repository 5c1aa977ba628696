"""The flight-model process: the plant and sensor of a scenario behind a MAVLink endpoint, like PX4 SITL.

Contract: ``serve(spec, options)`` publishes the measured attitude every step (HEARTBEAT, ATTITUDE,
ATTITUDE_QUATERNION, SYSTEM_TIME, SYS_STATUS; MAVLink 2, common dialect, conversions in
:mod:`mavlink_bridge.wire`) and applies the SET_ACTUATOR_CONTROL_TARGET rotor commands of its commander
until the scenario's duration has been simulated, answering the microservices clients ask for
(:mod:`aismc_sitl.vehicle_services`). The step is :class:`sitl.step_core.StepCore`, the same as the
in-process loop's (:func:`sitl.runner.run_linked`), with this server as its command source and a clock
of :mod:`aismc_sitl.sim_clocks` (``lockstep``, ``realtime``, ``freerun``) pacing it. ``aismc-sitl sim`` is its command line (:mod:`aismc_sitl.flight_model_cli`).

The full reference (message fields, step order, clock modes, the link in simulated time, the stale
policy, files, exit codes) is ``docs/flight-model.md``.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controller.numbers import is_integer, is_real
from mavlink_bridge.endpoint import Endpoint, profile_from_env
from mavlink_bridge.link import LINK_STREAMS, LinkDirection
from mavlink_bridge.vehicle_status import heartbeat_modes
import aismc_sitl.exits as exits
from .flight_logs import (
    AGE_COL, SERVER_COLUMNS, UP_TYPE, CsvColumns, Logs, TlogClock, lateness_stats, link_summary, quantiles, send_frames,
)
from .signals import StopSignals
from .sim_clocks import MAX_WAIT_SLICE_S, POLL_BURST, Freerun, Lockstep, Realtime
from .vehicle_services import VehicleServices
from mavlink_bridge.wire import (
    AUTOPILOT_COMPONENT,
    DEFAULT_ROTOR_GROUP,
    attitude_fields,
    quaternion_wxyz,
    sample_of,
    sim_time_ms,
)

from sitl.runner import ExitStatus, build_plant, build_sensor, derived_seeds
from sitl.core import STALE_POLICIES, CommandPolicy, StaleState
from sitl.step_core import StepCore
from sitl.spec import CLOCK_MODES, ScenarioSpec

__all__ = [
    "ServerOptions",
    "ServerResult",
    "ServerError",
    "NoPeerError",
    "StaleState",
    "STALE_POLICIES",
    "SERVER_COLUMNS",
    "REFUSAL_REASONS",
    "LINK_MODES",
    "MAX_ATTITUDE_RATE_HZ",
    "EXIT_OK",
    "EXIT_DIVERGED",
    "EXIT_BAD_INPUT",
    "EXIT_NO_PEER",
    "EXIT_SIGINT",
    "serve",
]

REFUSAL_REASONS = ("not_allowed", "wrong_target", "wrong_group", "non_finite", "out_of_range", "too_old")
# How the flight model treats the scenario's link (vehicle_summary.json ``link.mode``):
# ``sim_time``: emulated in simulated time (lockstep, freerun; an ideal link is a zero-cost pass-through);
# ``none``: not emulated (realtime: the wall-time relay between the processes does it, or nothing does).
LINK_MODES = ("sim_time", "none")
# time_boot_ms has a 1 ms resolution: above 1 kHz two samples could carry the same time stamp, and a
# command's time_usec could no longer say which one it answers.
MAX_ATTITUDE_RATE_HZ = 1000.0

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_NO_PEER, EXIT_SIGINT = exits.OK, exits.FAILED, exits.BAD_INPUT, exits.NO_PEER, exits.SIGINT

# MAVLink common-dialect constants (values from the MAVLink spec; spelled out to keep the hot loop free
# of module look-ups).
_MAV_TYPE_QUADROTOR = 2
_MAV_AUTOPILOT_GENERIC = 0
_MAV_STATE_STANDBY = 3
_MAV_STATE_ACTIVE = 4
_MAV_STATE_POWEROFF = 7
_MAV_SEVERITY_INFO = 6
_MSG_HEARTBEAT = 0
_MSG_SET_ACTUATOR_CONTROL_TARGET = 139
_STATUSTEXT_LEN = 50

# Wall time between flushes of vehicle.csv and events.jsonl: often, so that each is short (formatting a row
# takes about 13 us; a realtime loop at 1 kHz must not stall for a whole second's rows at once) ...
_FLUSH_INTERVAL_S = 0.02
_SUMMARY_INTERVAL_S = 1.0  # ... and between the running summary's rewrites, tlog flushes and progress calls
_LINK_RECORD_FOLD = 1 << 14  # emulated link: at a flush, fold a direction's per-message record this long
_HEARTBEAT_INTERVAL_S = 1.0


class ServerError(RuntimeError):
    """The server cannot run; the message says why."""


class NoPeerError(ServerError):
    """No peer HEARTBEAT arrived within ``wait_peer_s``."""


@dataclass(frozen=True)
class ServerOptions:
    """How :func:`serve` talks and paces; see the module docstring for the semantics.

    ``url`` is a pymavlink connection string (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``). ``None``
    for ``clock`` or ``attitude_rate_hz`` means the scenario's ``clock`` / ``control_rate_hz``.
    """

    url: str
    clock: str | None = None
    speedup: float = 1.0
    system_id: int = 1
    component_id: int = AUTOPILOT_COMPONENT
    attitude_rate_hz: float | None = None
    rotor_group: int = DEFAULT_ROTOR_GROUP
    lockstep_timeout_s: float = 1.0
    stale_policy: str = CommandPolicy.stale_policy
    stale_timeout_s: float = CommandPolicy.stale_timeout_s
    max_command_age_s: float = CommandPolicy.max_command_age_s  # sim s; refuse older answers (math.inf: no limit)
    hover_decay_s: float = CommandPolicy.hover_decay_s
    wait_peer_s: float = 10.0
    out_dir: Path | None = None
    cpu: int | None = None
    # commanders (system, component); None: the first MAV_TYPE_ONBOARD_CONTROLLER heard (mavlink_bridge.commander)
    allow: tuple[tuple[int, int], ...] | None = None
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing; never logged

    @property
    def policy(self) -> CommandPolicy:
        """The command policy these options give (:class:`sitl.core.CommandPolicy`)."""
        return CommandPolicy(self.stale_policy, self.stale_timeout_s, self.max_command_age_s, self.hover_decay_s)

@dataclass
class ServerResult:
    """A finished served run: the logged columns, the summary, the events and how it ended.

    ``data`` maps each of ``columns`` to its values per step. With ``out_dir`` it is read back from
    ``vehicle.csv`` when first used (the server does not keep the rows it has written), so the file must
    still be there then; without ``out_dir`` it is the rows kept in memory.
    """

    status: ExitStatus
    message: str
    summary: dict[str, Any]
    columns: tuple[str, ...]
    data: Mapping[str, np.ndarray]
    events: list[dict[str, Any]]
    peer: dict[str, int] | None = None
    signal: int | None = None
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if self.status is ExitStatus.DIVERGED or self.status is ExitStatus.UNCOMMANDED:
            return EXIT_DIVERGED
        if self.status is ExitStatus.STOPPED and self.signal == signal.SIGINT:
            return EXIT_SIGINT
        return EXIT_OK


def _check_options(spec: ScenarioSpec, o: ServerOptions) -> tuple[str, float]:
    """Validate ``o`` against ``spec``; returns (clock mode, attitude rate Hz). ValueError naming the option."""
    clock = o.clock or spec.clock
    if clock not in CLOCK_MODES:
        raise ValueError(f"clock: expected one of {', '.join(CLOCK_MODES)}, got {clock!r}")
    rate = float(o.attitude_rate_hz if o.attitude_rate_hz is not None else spec.control_rate_hz)
    if not (math.isfinite(rate) and 0.0 < rate <= MAX_ATTITUDE_RATE_HZ):
        raise ValueError(
            f"attitude_rate_hz: expected a rate in (0, {MAX_ATTITUDE_RATE_HZ:g}] Hz (ATTITUDE.time_boot_ms has "
            f"1 ms resolution), got {rate!r}"
        )
    o.policy.check()
    for name in ("speedup", "lockstep_timeout_s"):
        v = getattr(o, name)
        if not is_real(v, gt=0.0):
            raise ValueError(f"{name}: expected a finite positive number, got {v!r}")
    for name in ("wait_peer_s",):
        v = getattr(o, name)
        if not is_real(v, ge=0.0):
            raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")
    if clock == "lockstep" and o.wait_peer_s <= 0.0:
        raise ValueError("wait_peer_s: lockstep needs a peer before step 0; give a positive wait (s)")
    for name, lo, hi in (("system_id", 1, 255), ("component_id", 0, 255), ("rotor_group", 0, 255)):
        v = getattr(o, name)
        if not is_integer(v, lo, hi):
            raise ValueError(f"{name}: expected an integer {lo}..{hi}, got {v!r}")
    if o.cpu is not None and not is_integer(o.cpu, 0):
        raise ValueError(f"cpu: expected a CPU index >= 0, got {o.cpu!r}")
    for entry in o.allow or ():
        if (not isinstance(entry, tuple) or len(entry) != 2
                or not all(is_integer(v, 0, 255) for v in entry)):
            raise ValueError(f"allow: expected (system id, component id) pairs of integers 0..255, got {entry!r}")
    return clock, rate


# What the emulated link carries (it stores data opaquely; the wire size is passed to ``submit``):
# down, a tuple ``(frame, sample, usec)``: the MAVLink frame, and for an ATTITUDE frame the step index of
# its sample and its answer key (``time_boot_ms * 1000``), -1 and -1 for every other message; up, the
# received SET_ACTUATOR_CONTROL_TARGET message itself (sized by its frame, ``get_msgbuf()``).


class _Server:
    """One served run. ``run()`` is the loop; the rest is bookkeeping kept off the per-step path."""

    def __init__(self, spec: ScenarioSpec, options: ServerOptions):
        self.spec = spec
        self.o = options
        self.clock, self.rate_hz = _check_options(spec, options)
        self.period_s = 1.0 / self.rate_hz
        self.n_steps = int(round(spec.duration_s * self.rate_hz))
        v = spec.vehicle
        self.rpm_lo, self.rpm_hi, self.hover_rpm = v.rotor_min_rpm, v.rotor_max_rpm, v.hover_rpm
        self.system_id, self.component_id, self.rotor_group = options.system_id, options.component_id, options.rotor_group
        self.plant = build_plant(spec)
        self.sensor = build_sensor(spec)
        self.logs = Logs(Path(options.out_dir) if options.out_dir is not None else None, len(SERVER_COLUMNS))
        self.tlog_clock = TlogClock()
        self.endpoint = Endpoint(  # our own counters: no pymavlink per-message bookkeeping
            options.url, options.system_id, options.component_id, self.logs.tlog_path, self.tlog_clock,
            bookkeeping=False, signing_key=options.signing_key,
        )
        # issue 13: who commands, the settings a GCS may change, the client services (aismc_sitl.vehicle_services)
        self.vs = VehicleServices(
            self.endpoint, self.logs, options.system_id, options.component_id, self.rate_hz, options.policy,
            options.lockstep_timeout_s, options.allow,
            lambda: (self._motors_fresh, self.endpoint.stats.get("bad_data", 0), sum(self.refused.values())),
        )
        self.commander, self.live = self.vs.commander, self.vs.live
        self._src = (0, 0)  # the sender of the command being validated
        self._motors_fresh = False  # a fresh command is in effect (SYS_STATUS motor-output health)
        # The logged rows not yet written to vehicle.csv (every row without out_dir), and the finite cmd_age_s
        # of those written, in step order (8 bytes a step instead of a whole row of 24 floats).
        self.rows = array("d")
        self.ages = array("d")
        self._next_summary = 0.0  # wall time of the next running summary (_flush)
        quantiles(np.zeros(1))  # numpy's first percentile costs ~25 ms (lazy set-up): not in the step loop
        # The scenario's link, emulated in sim time (lockstep, freerun) unless ideal (pass-through).
        link = spec.link
        self.link_mode = "none" if self.clock == "realtime" else "sim_time"
        seeds = derived_seeds(spec.seed)
        self.seed_up, self.seed_down = int(seeds[2]), int(seeds[3])
        emulate = self.link_mode == "sim_time" and not link.is_ideal
        self.down: LinkDirection | None = LinkDirection(link.down, self.seed_down, stream=LINK_STREAMS["down"]) if emulate else None
        self.up: LinkDirection | None = LinkDirection(link.up, self.seed_up, stream=LINK_STREAMS["up"]) if emulate else None
        self.newest_delivered = -1  # emulated link: newest sample whose ATTITUDE reached the socket
        self.rx_new = False  # emulated link: a command reached the socket since the last step
        self.rx_usec = -1  # ... and the last one's time_usec (its sample is looked up only when free-running)
        self.unsolicited = 0  # emulated link: commands that reached the socket while none was awaited
        # Link and command bookkeeping (mutated by _handle).
        self.peer: dict[str, int] | None = None
        self.peer_heartbeats = 0
        self.other_messages: dict[str, int] = {}
        self.cmd_received = 0
        self.refused = dict.fromkeys(REFUSAL_REASONS, 0)
        self.matched = False  # lockstep: the command answering ``self.want_usec`` has arrived
        self.want = -1  # the ms of the sample the peer was sent this step, to be answered (-1: none)
        self.want_usec = -1
        # The step itself, with the command's validation and the stale policy (sitl.step_core).
        self.core = StepCore(self.plant, self.sensor, options.policy, self.rate_hz, self.n_steps,
                             spec.divergence_limit_rad, self.hover_rpm, self.rpm_lo, self.rpm_hi, self.down, self.up)
        self.hold = self.core.hold  # the stale policy
        # Outcome.
        self.status = ExitStatus.COMPLETED
        self.message = ""
        self.signal: int | None = None
        self.lockstep_timeouts = 0
        self.lockstep_resumes = 0
        self.free_steps = 0
        self.overruns = 0
        self.lateness_s = array("d")  # realtime: how late each step after the first was released, s
        self.wall_start = 0.0
        self.cpu_start = 0.0
        self.progress: Callable[[float, int], object] | None = None
        self.wall_run_start: float | None = None
        self.loop_wall_s: float | None = None  # wall time of the step loop alone (no start-up, no final flush)
        self.loop_cpu_s: float | None = None  # this process's CPU time in it
        self.epoch_s = 0.0
        self._hb_wall_next = 0.0

    @property
    def steps_done(self) -> int:
        return self.core.steps_done

    @property
    def step_k(self) -> int:
        return self.core.k

    # -- messages -----------------------------------------------------------------------------------
    def _handle(self, msgs: list[Any]) -> None:
        """Apply the bookkeeping for every received message (commands validated, never applied here).

        With an emulated link a SET_ACTUATOR_CONTROL_TARGET goes to the up direction instead
        (:meth:`_arrive`); it is validated when the link delivers it (:meth:`_accept_command`)."""
        for m in msgs:
            mid = m._header.msgId  # = get_msgId(), minus a call; never ``m.id``: STATUSTEXT has a field "id"
            if mid == _MSG_SET_ACTUATOR_CONTROL_TARGET:
                if self.up is not None:
                    self._arrive(m)
                else:  # the answer to the current sample: what _sample_of would say, without the search
                    self._accept_command(m, m.time_usec == self.want_usec)
            elif mid == _MSG_HEARTBEAT:
                self.peer_heartbeats += 1
                # issue 13: a GCS never becomes the commander by being heard first (mavlink_bridge.commander);
                # ``peer`` is the commander once heard, else the first peer
                src = (m.get_srcSystem(), m.get_srcComponent())
                if self.vs.heard(*src, m.type) or self.peer is None:
                    self.peer = {"system": src[0], "component": src[1], "type": m.type}
            else:
                name = m.get_type()
                self.other_messages[name] = self.other_messages.get(name, 0) + 1
                self.vs.serve(m)  # issue 13: parameters, commands, routing (aismc_sitl.vehicle_services)

    def _accept_command(self, m: Any, current: bool) -> None:
        """Validate a SET_ACTUATOR_CONTROL_TARGET as it reaches the vehicle; if valid it becomes the newest
        command (applied by the step loop). ``current``: it answers the sample being waited for (lockstep)."""
        self.cmd_received += 1
        h = m._header
        self._src = (h.srcSystem, h.srcComponent)  # issue 13: named in the first refusal's stderr line
        if (h.srcSystem, h.srcComponent) not in self.commander.commanders:
            self._refuse("not_allowed", f"from {h.srcSystem}/{h.srcComponent}, not a commander "
                                        f"({', '.join(f'{a}/{b}' for a, b in sorted(self.commander.commanders)) or 'none yet'})")
            return
        comp = m.target_component
        if m.target_system != self.system_id or (comp != self.component_id and comp != 0):
            self._refuse("wrong_target", f"target {m.target_system}/{m.target_component}")
            return
        if m.group_mlx != self.rotor_group:
            self._refuse("wrong_group", f"group_mlx {m.group_mlx}")
            return
        refusal = self.core.accept(m.time_usec, m.controls, current)  # controls, command-age limit
        if refusal is not None:
            self._refuse(*refusal)
        elif current:
            self.matched = True

    def _arrive(self, m: Any) -> None:
        """Emulated link: a SET_ACTUATOR_CONTROL_TARGET reached the socket at the current step's sim time.

        If it is addressed to us (target, group) and its ``time_usec`` names the sample being waited for,
        the lockstep wait ends (what the link then does to it is the link's business; its controls are
        checked on delivery). It is offered to the up direction at the step's sim time and
        validated and applied only when the link delivers it (in the step loop)."""
        usec = m.time_usec
        comp = m.target_component
        h = m._header
        if m.target_system != self.system_id or (comp != self.component_id and comp != 0) or (
                m.group_mlx != self.rotor_group) or (h.srcSystem, h.srcComponent) not in self.commander.commanders:
            pass  # not for us, or not from a commander: refused on delivery, never ends the wait
        elif usec == self.want_usec:
            self.matched = True
        elif self.clock == "lockstep":
            self.unsolicited += 1
            if self.unsolicited == 1:
                self.logs.event(self.step_k * self.period_s, "unsolicited_answer",
                                {"time_usec": usec, "waiting_for_usec": self.want_usec, "first": True})
        self.rx_new = True
        self.rx_usec = usec  # which sample it answers matters only to a free-running loop, which looks it up
        self.up.submit(self.step_k * self.period_s, m, UP_TYPE, len(m.get_msgbuf()))  # type: ignore[union-attr]

    def _sample_of(self, usec: int) -> int:
        """Index of the sample sent so far whose ATTITUDE a ``time_usec`` answers; -1 if none."""
        return sample_of(usec, self.step_k, self.rate_hz)

    def _refuse(self, reason: str, detail: str) -> None:
        self.refused[reason] += 1
        if self.refused[reason] == 1:
            self.logs.event(self.step_k * self.period_s, "refused", {"reason": reason, "detail": detail, "first": True})
        line = self.commander.refusal_line(*self._src, reason, detail)  # issue 13: once per source, on stderr
        if line is not None:
            print(f"aismc-sitl sim: {line}", file=sys.stderr, flush=True)

    # -- sending ------------------------------------------------------------------------------------
    def _send(self, msg: Any, t_s: float | None) -> None:
        """Send ``msg`` now, or with an emulated link and a sim time ``t_s`` offer it to the down direction."""
        if t_s is None or self.down is None:
            self.endpoint.send(msg)
        else:
            self._offer(t_s, msg, -1, -1)

    def _offer(self, t_s: float, msg: Any, sample: int, usec: int) -> float | None:
        """Frame ``msg`` now (it takes the next sequence number, as if sent) and offer it to the down
        direction at sim time ``t_s``; the link's fate for it (delivery time s, or None if lost)."""
        buf = self.endpoint.frame(msg)
        return self.down.submit(t_s, (buf, sample, usec), msg.get_type(), len(buf))  # type: ignore[union-attr]

    def _heartbeat(self, status: int, t_s: float | None = None) -> None:
        base, custom = heartbeat_modes(status == _MAV_STATE_ACTIVE)  # issue 13: no custom-mode flag with mode 0
        ep = self.endpoint
        self._send(ep.mav.heartbeat_encode(_MAV_TYPE_QUADROTOR, _MAV_AUTOPILOT_GENERIC, base, custom, status), t_s)
        self._hb_wall_next = time.monotonic() + _HEARTBEAT_INTERVAL_S

    def _statustext(self, text: str, t_s: float | None = None) -> None:
        ep = self.endpoint
        self._send(ep.mav.statustext_encode(_MAV_SEVERITY_INFO, text[:_STATUSTEXT_LEN].encode("ascii", "replace")), t_s)

    def _system_time(self, t_s: float) -> None:
        unix_s = time.time() if self.clock == "realtime" else self.epoch_s + t_s
        ep = self.endpoint
        self._send(ep.mav.system_time_encode(int(round(unix_s * 1e6)), sim_time_ms(t_s)), t_s)
        # issue 13: SYS_STATUS at 1 Hz of sim time, with SYSTEM_TIME; not through the emulated link (not part
        # of the loop: the link's draws, hence the in-process twin of the run, stay those of the loop's messages)
        self.endpoint.send(self.vs.sys_status())

    # -- phases -------------------------------------------------------------------------------------
    def _wait_peer(self) -> None:
        """Heartbeat (STANDBY) at 1 Hz wall until a peer HEARTBEAT arrives (lockstep: a commander's; issue 13,
        a ground station's never starts lockstep); NoPeerError after wait_peer_s."""
        ep = self.endpoint
        deadline = time.monotonic() + self.o.wait_peer_s
        self._heartbeat(_MAV_STATE_STANDBY)
        lockstep = self.clock == "lockstep"
        while not (self.commander.present if lockstep else self.peer is not None):
            if self.signal is not None:
                return
            now = time.monotonic()
            if now >= deadline:
                heard = f"; {self.commander.waiting_for()}" if lockstep else ""
                raise NoPeerError(
                    f"{self.o.url}: no HEARTBEAT from a {'commander' if lockstep else 'peer'} within "
                    f"{self.o.wait_peer_s:g} s ({self.clock} needs the companion or client running; start it, "
                    f"or raise --wait-peer){heard}"
                )
            if now >= self._hb_wall_next:
                self._heartbeat(_MAV_STATE_STANDBY)
            if ep.wait(min(deadline, self._hb_wall_next, now + MAX_WAIT_SLICE_S) - now):  # a signal: soon
                self._handle(ep.poll(True, POLL_BURST))

    def run(self, ready: Callable[[dict], object] | None,
            progress: Callable[[float, int], object] | None = None) -> ServerResult:
        o = self.o
        self.wall_start = time.monotonic()
        self.cpu_start = time.process_time()
        self.progress = progress
        if o.cpu is not None:
            if not hasattr(os, "sched_setaffinity"):
                raise ValueError("cpu: CPU pinning needs Linux (os.sched_setaffinity)")
            os.sched_setaffinity(0, {o.cpu})
        if self.logs.out_dir is not None:
            self.logs.out_dir.mkdir(parents=True, exist_ok=True)  # the tlog goes there
        self.endpoint.start()  # EndpointError: bad URL, port in use; nothing written yet but the tlog
        self.logs.open()
        self.logs.event(0.0, "start", {
            "url": o.url, "clock": self.clock, "attitude_rate_hz": self.rate_hz, "steps": self.n_steps,
            "stale_policy": o.stale_policy, "scenario": self.spec.name, "link": self.link_mode,
            "link_emulated": self.down is not None,
        })
        if self.link_mode == "none" and not self.spec.link.is_ideal:
            self.logs.event(0.0, "link_not_emulated", self._link_summary(False)["note"])
        with StopSignals(wakeup=False, on_signal=self._on_signal):  # the current step ends, the logs close
            try:
                waiting = self.clock == "lockstep" or o.wait_peer_s > 0.0
                if waiting:
                    try:
                        self._wait_peer()
                    except NoPeerError as exc:
                        self.logs.event(0.0, "no_peer", str(exc))
                        self._finish(None, no_peer=str(exc))
                        raise
                    if self.peer is not None:
                        self.logs.event(0.0, "peer", self.peer)
                        self._heartbeat(_MAV_STATE_STANDBY)  # the peer's first heartbeat from us, before step 0
                info = {
                    "event": "ready", "peer": self.peer, "url": o.url, "clock": self.clock,
                    "attitude_rate_hz": self.rate_hz, "steps": self.n_steps,
                    "system": o.system_id, "component": o.component_id,
                }
                if ready is not None and self.signal is None:
                    ready(info)
                if self.signal is None:
                    self._loop()
                status = self.status
                if status is ExitStatus.COMPLETED and self.signal is not None and self.steps_done < self.n_steps:
                    status = ExitStatus.STOPPED
                if status is ExitStatus.COMPLETED and self.core.accepted == 0:  # issue 13: nobody commanded it
                    status = ExitStatus.UNCOMMANDED
                    self.message = self._uncommanded_message()
                return self._finish(status)
            except NoPeerError:
                raise
            except BaseException as exc:
                self.message = f"error: {type(exc).__name__}: {exc}"
                self._finish(None, error=self.message)
                raise
            finally:
                self.endpoint.stop()
                self.logs.close()

    def _uncommanded_message(self) -> str:
        refused = ", ".join(f"{k} {v}" for k, v in self.refused.items() if v)
        who = ", ".join(f"{s}:{c}" for s, c in sorted(self.commander.commanders)) or "none"
        return (f"uncommanded: none of the {self.cmd_received} rotor commands received was accepted"
                f"{f' (refused: {refused})' if refused else ''}; commanders {who} ({self.commander.source})")

    def _on_signal(self, signum: int) -> None:
        if self.signal is None:
            self.signal = signum
            self.logs.event(self.step_k * self.period_s, "signal", signal.Signals(signum).name)

    def _loop(self) -> None:
        """The step loop: :class:`sitl.step_core.StepCore` with this server as its command source (the
        publish, deliver, arrived and row methods below) and the clock mode's strategy (:mod:`.sim_clocks`)."""
        o = self.o
        ep = self.endpoint
        mav = ep.mav
        realtime = self.clock == "realtime"
        tclock = self.tlog_clock
        tclock.wall = realtime
        # Messages sent every step: built once, fields rewritten per step (pack() reads the attributes).
        self._att = att = mav.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._quat = quat = mav.attitude_quaternion_encode(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._sample = [att, quat]  # ATTITUDE first: a reader that acts on it has the quaternion already
        self._types = att.get_type(), quat.get_type()
        self._steps_per_s = max(1, int(round(self.rate_hz)))
        self._meas = (0.0,) * 6
        self._ms = 0
        self.epoch_s = time.time()
        if not realtime:  # issue 13: the start STATUSTEXT is stamped at step 0's time, not 0 (tlog time runs forward)
            tclock.us = int(self.epoch_s * 1e6)
        self.wall_run_start = t0 = time.monotonic()
        cpu0 = time.process_time()
        clock: Freerun
        if self.clock == "lockstep":
            clock = Lockstep(self, _FLUSH_INTERVAL_S, o.lockstep_timeout_s)
        elif realtime:
            clock = Realtime(self, _FLUSH_INTERVAL_S, t0, self.period_s / o.speedup)
        else:
            clock = Freerun(self, _FLUSH_INTERVAL_S)
        self._statustext(f"aismc-sitl: {self.spec.name[:20]} {self.clock} {self.rate_hz:g} Hz", 0.0)
        self.core.run(self, clock)
        self.status, self.message = self.core.status, self.core.message
        self.loop_wall_s = time.monotonic() - t0
        self.loop_cpu_s = time.process_time() - cpu0
        if not realtime:
            tclock.us = int((self.epoch_s + self.steps_done * self.period_s) * 1e6)

    # -- the command source of the step core ----------------------------------------------------------
    def publish(self, k: int, t: float, meas: Any) -> float:
        """Sample ``k``: to the peer at once, or offered to the emulated link's down direction at sim time
        ``t`` (framed now); 1.0 if its ATTITUDE will reach the socket, 0.0 if the link loses it."""
        if self.vs.params.pending:  # issue 13: a GCS's parameter sets, applied at this step boundary
            self.core.set_policy(self.vs.commit(t))
        realtime = self.clock == "realtime"
        if not realtime:
            self.tlog_clock.us = int((self.epoch_s + t) * 1e6)
        ms, roll, pitch, yaw, p, q, r = attitude_fields(t, meas)
        self._ms = ms
        self._meas = (roll, pitch, yaw, p, q, r)
        att, quat = self._att, self._quat
        att.time_boot_ms = ms
        att.roll, att.pitch, att.yaw, att.rollspeed, att.pitchspeed, att.yawspeed = roll, pitch, yaw, p, q, r
        quat.time_boot_ms = ms
        quat.q1, quat.q2, quat.q3, quat.q4 = quaternion_wxyz(roll, pitch, yaw)
        quat.rollspeed, quat.pitchspeed, quat.yawspeed = p, q, r
        down = self.down
        if down is None:
            self.want = ms
            self.endpoint.send_many(self._sample)  # one datagram: the peer wakes once per sample, not once per message
            if k % self._steps_per_s == 0:
                self._heartbeat(_MAV_STATE_ACTIVE)
                self._system_time(t)
            elif time.monotonic() >= self._hb_wall_next:
                self._heartbeat(_MAV_STATE_ACTIVE)
            return 1.0
        # Offer this step's messages to the link at sim time t; the core releases what is due (deliver).
        frame = self.endpoint.frame
        abuf = frame(att)
        qbuf = frame(quat)
        att_type, quat_type = self._types
        delivered = 0.0 if down.submit(t, (abuf, k, ms * 1000), att_type, len(abuf)) is None else 1.0
        down.submit(t, (qbuf, -1, -1), quat_type, len(qbuf))  # only the ATTITUDE decides what the peer answers
        if k % self._steps_per_s == 0:
            self._heartbeat(_MAV_STATE_ACTIVE, t)
            self._system_time(t)
        elif time.monotonic() >= self._hb_wall_next:
            self._heartbeat(_MAV_STATE_ACTIVE)  # wall-time keep-alive: bypasses the link (see docs)
        self.want = -1
        self.rx_new = False
        return delivered

    def deliver(self, k: int, t: float, due: list[Any]) -> None:
        """Emulated link: what the down direction has due at ``t``, written in one datagram. The peer answers
        the newest ATTITUDE in it if it is newer than every one delivered before (its rule), so that is the
        sample to wait for."""
        newest = self.newest_delivered
        bufs = []
        for buf, sample, usec in due:
            bufs.append(buf)
            if sample > newest:
                newest = sample
                self.want = usec // 1000
        self.newest_delivered = newest
        send_frames(self.endpoint, bufs)

    def arrived(self, m: Any) -> None:
        """Emulated link: a command the up direction delivers now. One that answers this step's own sample
        (only when the link delayed neither) is ``current``: its sample is this step's without the search."""
        self._accept_command(m, m.time_usec == self._ms * 1000)

    def row(self, t: float, x: Any, rpm_now: Any, age_s: float, state: StaleState, delivered: float) -> None:
        self.rows.extend((t, *x, *rpm_now, self.core.cmd_time_s, age_s, float(state), delivered, *self._meas))

    def diverged(self, t_end: float, x: Any) -> None:
        self.logs.event(t_end, "diverged", {"roll": x.roll, "pitch": x.pitch})

    def transition(self, t: float, old: StaleState, new: StaleState, arrival_k: int) -> None:
        """The step core's stale state changed: an event, and SYS_STATUS's motor-output health."""
        self._motors_fresh = new is StaleState.FRESH
        if new is StaleState.FRESH:
            self.logs.event(t, "fresh", {"from": old.name.lower(), "first": old is StaleState.WAITING})
        else:
            age = t - arrival_k * self.period_s
            self.logs.event(t, "stale", {"policy": new.name.lower(), "since_command_s": age})

    # -- output -------------------------------------------------------------------------------------
    def _summary(self, status: str, message: str) -> dict[str, Any]:
        wall = time.monotonic() - (self.wall_run_start or self.wall_start)
        sim = self.steps_done * self.period_s
        stats = dict(self.endpoint.stats)
        bad_by_reason = {k.split(":", 1)[1]: v for k, v in stats.items() if k.startswith("bad_data:")}
        errors = {k: v for k, v in stats.items() if k.startswith(("send_error", "recv_error"))}
        ages = np.array(self.rows[AGE_COL :: len(SERVER_COLUMNS)])  # not yet written (all without out_dir)
        ages = ages[np.isfinite(ages)]
        if self.ages:  # those written before them: every step's, in order (no copy when all are written)
            ages = np.concatenate((np.frombuffer(self.ages), ages)) if ages.size else np.frombuffer(self.ages)
        age_stats = quantiles(ages)
        del ages  # may be a view of self.ages: released before the array grows again
        return {
            "status": status,
            "message": message,
            "scenario": self.spec.name,
            "source": self.spec.source,
            "seed": self.spec.seed,
            "url": self.o.url,
            "clock": self.clock,
            "speedup": self.o.speedup,
            "attitude_rate_hz": self.rate_hz,
            "system_id": self.o.system_id,
            "component_id": self.o.component_id,
            "rotor_group": self.o.rotor_group,
            "stale_policy": self.o.stale_policy,
            "steps": self.steps_done,
            "steps_planned": self.n_steps,
            "simulated_s": sim,
            "peer": self.peer,
            "peer_heartbeats": self.peer_heartbeats,
            "commands": {
                "received": self.cmd_received,
                "accepted": self.core.accepted,
                "applied": self.core.applied,
                "refused": dict(self.refused),
                "refused_total": sum(self.refused.values()),
                "cmd_age_s": age_stats,  # over the steps with a command in effect
            },
            "other_messages": dict(self.other_messages),
            "lockstep": {
                "timeouts": self.lockstep_timeouts,
                "resumes": self.lockstep_resumes,
                "free_steps": self.free_steps,
            },
            "realtime": lateness_stats(self.lateness_s, self.overruns),
            "stale_time_s": {s.name.lower(): self.hold.state_steps[s] * self.period_s for s in StaleState},
            "stale_state_codes": {s.name.lower(): int(s) for s in StaleState},
            "link": self._link_summary(status != "running"),
            "endpoint": {
                "sent": stats.get("sent", 0),
                "received": stats.get("received", 0),
                "bad_data": stats.get("bad_data", 0),
                "bad_data_by_reason": bad_by_reason,
                "errors": errors,
            },
            **self.vs.summary(),  # issue 13: commanders, who was heard, the clients' parameters and commands
            "signing": self.endpoint.signing_summary(),
            "signal": signal.Signals(self.signal).name if self.signal is not None else None,
            "wall_time_s": wall,
            "cpu_time_s": time.process_time() - self.cpu_start,
            "realtime_factor": sim / wall if wall > 0 else None,
            # The step loop alone: from step 0 to the end of the last step (no peer wait, no final flush).
            "loop_wall_s": self.loop_wall_s,
            "loop_steps_per_s": self.steps_done / self.loop_wall_s if self.loop_wall_s else None,
            "loop_cpu_s": self.loop_cpu_s,
            "events": len(self.logs.events),
        }

    def _link_summary(self, final: bool) -> dict[str, Any]:
        """The scenario's link as configured and observed (:func:`.flight_logs.link_summary`)."""
        unsolicited = self.unsolicited if self.clock == "lockstep" and self.down is not None else None
        return link_summary(self.spec.link, self.link_mode, self.down, self.up, (self.seed_up, self.seed_down),
                            unsolicited, (self.steps_done, self.cmd_received), final)

    def _flush(self, running: bool) -> None:
        self.logs.flush_rows(self.rows, self.ages)
        if running:  # the rows at every call, the rest about once a second
            now = time.monotonic()
            if now < self._next_summary:
                return
            self._next_summary = now + _SUMMARY_INTERVAL_S
        for direction in (self.down, self.up):  # a long run's link record, folded: the final summary is the same
            if direction is not None and direction.recorded >= _LINK_RECORD_FOLD:
                direction.fold_record()
        self.endpoint.flush_tlog()
        if running:
            self.logs.write_summary(self._summary("running", "the run is in progress"))
        if self.progress is not None:
            self.progress(self.steps_done * self.period_s, self.steps_done)

    def _finish(
        self, status: ExitStatus | None, no_peer: str | None = None, error: str | None = None
    ) -> ServerResult:
        """End-of-run messages, final heartbeats, files; the result (``status`` None: failed run)."""
        t_end = self.steps_done * self.period_s
        if status is not None:
            self.status = status
            if not self.message:
                self.message = status.value
                if status is ExitStatus.STOPPED and self.signal is not None:
                    self.message = f"stopped by {signal.Signals(self.signal).name} after {self.steps_done} steps"
            label = status.name.lower()
        else:
            label = "no_peer" if no_peer is not None else "error"
            self.message = no_peer or error or ""
        if self.endpoint.conn is not None:
            try:
                self._statustext(f"aismc-sitl: {label}, {self.steps_done} steps")
                for _ in range(3):
                    self._heartbeat(_MAV_STATE_POWEROFF)
            except OSError:
                pass
        self.logs.event(t_end, "end", {"status": label, "steps": self.steps_done, "message": self.message})
        self._flush(running=False)
        summary = self._summary(label, self.message)
        self.logs.write_summary(summary)
        if self.logs.out_dir is not None:  # the rows are in vehicle.csv only: read back when first asked for
            data: Mapping[str, np.ndarray] = CsvColumns(self.logs.files["vehicle_csv"], SERVER_COLUMNS)
        else:
            n = len(self.rows) // len(SERVER_COLUMNS)
            arr = np.frombuffer(self.rows, dtype=float).reshape(n, len(SERVER_COLUMNS)).copy()
            data = {c: arr[:, i] for i, c in enumerate(SERVER_COLUMNS)}
        return ServerResult(
            self.status, self.message, summary, SERVER_COLUMNS, data, self.logs.events, self.peer, self.signal,
            self.logs.out_dir, dict(self.logs.files),
        )


def serve(
    spec: ScenarioSpec,
    options: ServerOptions,
    ready: Callable[[dict], object] | None = None,
    progress: Callable[[float, int], object] | None = None,
) -> ServerResult:
    """Run the flight model of ``spec`` behind a MAVLink endpoint until the scenario ends.

    ``ready(info)`` is called once the peer heartbeat has been seen (at start when not waiting), with
    ``info = {"event": "ready", "peer": {"system", "component", "type"} or None, ...}``.
    ``progress(t_s, steps)`` is called about once a wall second (when the logs are flushed) and at the end.

    Raises
    ------
    ValueError
        An option is invalid (the message names it).
    EndpointError
        The URL is malformed, the port is in use or cannot be opened.
    NoPeerError
        No peer HEARTBEAT within ``options.wait_peer_s`` (lockstep always waits).
    """
    with profile_from_env("sim"):
        return _Server(spec, options).run(ready, progress)
