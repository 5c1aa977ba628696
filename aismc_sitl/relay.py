"""The relay: a MAVLink process between two endpoints that applies a link's impairments in wall time.

Contract
--------
Side ``a`` is the vehicle side, side ``b`` the companion side, each any pymavlink connection string
(an :class:`~mavlink_bridge.endpoint.Endpoint`). Every valid frame received on ``a`` goes through the
``down`` direction of the :class:`~mavlink_bridge.link.LinkSpec` to ``b``; every frame from ``b`` goes
through ``up`` to ``a``. A frame is forwarded as it arrived (``msg.get_msgbuf()``: the original
sender's sequence number, ids, CRC and signature are kept), so the receiver's seq-based loss detection
sees what the link dropped. Frames delivered at the same instant to one side are written in one
datagram (at most :data:`DATAGRAM_MAX_BYTES`). Garbage (bad CRC, unknown message ids, truncated
frames) is counted on the receiving side's endpoint and never forwarded; a message id is known when
it is in ``dialect`` (``common`` by default: ``ardupilotmega`` or ``all`` to pass an autopilot's own
messages). On a ``udpin`` side
pymavlink writes to every peer it has heard from; a frame due there before any peer was heard is
counted ``no_peer`` and dropped.

Time is ``time.monotonic()`` from the moment both endpoints are open (outages' ``t_start_s`` count from
there). The loop sleeps in ``select()`` on both sockets for at most ``min(next due - now, 10 ms)``, so
a frame leaves well under a millisecond after its due time on an idle machine; the summary reports how
late each dispatch was (``dispatch_late_s``). Each direction has its own random stream: seeds
``sitl.runner.derived_seeds(seed)[2]`` (up) and ``[3]`` (down), the streams the flight model's
lockstep link emulation uses for the same seed.

The relay sends nothing of its own unless ``heartbeat`` is set: then a HEARTBEAT (MAV_TYPE_GENERIC,
component 240 = MAV_COMP_ID_UDP_BRIDGE) once a wall second on both sides, unimpaired. (A flight model
waiting for a peer takes that heartbeat for one: for debugging only.)

How a run ends (:class:`RelayExit`): ``duration_s`` elapsed (exit 0), SIGTERM (0), SIGINT (130); the
summary is written also after an unexpected error (exit 1).
Bad input (URL, port in use, unknown preset, bad link file) raises :class:`RelayError` or
:class:`~mavlink_bridge.endpoint.EndpointError` before anything is forwarded (exit 2).

Files in ``out_dir``: ``relay_summary.json``, written also when the run is stopped by a signal: per
direction the link's counters (offered, delivered, lost by kind, duplicated, reordered, in flight;
also per message type), ``latency_s`` (the delays the link scheduled, from
:meth:`~mavlink_bridge.link.LinkDirection.delays_s`), ``measured_latency_s`` (socket read to socket
write, as the relay achieved them) and ``dispatch_late_s``, each as n/mean/median/p95/p99/max, and the
link's configured-against-observed summary; per side the endpoint and garbage counters. And
``relay.tlog``: every forwarded frame with the wall time it was written (``mavlogdump.py`` format).
"""

from __future__ import annotations

import argparse
import enum
import importlib
import json
import math
import os
import select
import signal
import struct
import sys
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from pymavlink import mavutil

from controller.numbers import is_integer, is_real
from mavlink_bridge.endpoint import Endpoint, EndpointError, warn_if_exposed
from mavlink_bridge.events import emit
from mavlink_bridge.link import LINK_STREAMS, LinkDirection, direction_summary
from mavlink_bridge.link_spec import PRESETS, DirectionSpec, LinkSpec, link_to_dict
import aismc_sitl.exits as exits
from .signals import StopSignals, die_with_parent
from mavlink_bridge.signing import add_key_argument, enable, load_key
from sitl.catalog import is_path_text, resolve_scenario
from sitl.errors import ScenarioError
from sitl.runner import derived_seeds
from sitl.scenario import SCENARIO_KEYS, link_from_mapping, load_yaml

__all__ = [
    "RelayOptions",
    "RelayResult",
    "RelayExit",
    "RelayError",
    "EXIT_CODES",
    "EXIT_BAD_INPUT",
    "RELAY_COMPONENT",
    "DATAGRAM_MAX_BYTES",
    "SUMMARY_NAME",
    "TLOG_NAME",
    "load_link",
    "run_relay",
    "add_parser",
    "main",
]

SUMMARY_NAME = "relay_summary.json"
TLOG_NAME = "relay.tlog"
RELAY_COMPONENT = 240  # MAV_COMP_ID_UDP_BRIDGE
DATAGRAM_MAX_BYTES = 1400  # frames due together are joined into datagrams up to this size (below a 1500 MTU)

_PROG = "aismc-sitl relay"
_MAX_READS_PER_WAKE = 64  # datagrams read from one socket before the due frames are forwarded again
_MAX_WAIT_S = 0.010  # longest single select(): signals, heartbeats and --duration are handled promptly
_TICK_PERIOD_S = 1.0  # wall seconds between --verbose lines and tlog flushes
_HEARTBEAT_PERIOD_S = 1.0
_ML = mavutil.mavlink
_TLOG_STAMP = struct.Struct(">Q")


class RelayExit(enum.Enum):
    """How a relay run ended; the value is a sentence for people."""

    DURATION = "completed: the requested duration elapsed"
    TERMINATED = "stopped by SIGTERM"
    INTERRUPTED = "stopped by SIGINT"
    CRASHED = "failed: unexpected error in the relay (see its stderr)"

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self]


EXIT_CODES = {RelayExit.DURATION: exits.OK, RelayExit.TERMINATED: exits.OK, RelayExit.INTERRUPTED: exits.SIGINT,
              RelayExit.CRASHED: exits.FAILED}
EXIT_BAD_INPUT = exits.BAD_INPUT


class RelayError(ValueError):
    """Bad relay input (link preset or file, options); the message names the value and what was expected."""


@dataclass(frozen=True)
class RelayOptions:
    """The two sides, the run's seed and length, and what to write. Times are wall seconds."""

    a_url: str  # vehicle side: frames from here go through the ``down`` direction
    b_url: str  # companion side: frames from here go through ``up``
    seed: int = 0  # the directions' streams are sitl.runner.derived_seeds(seed)[2] (up), [3] (down)
    duration_s: float | None = None  # stop after this long (None: until SIGTERM/SIGINT)
    out_dir: Path | None = None  # relay_summary.json and relay.tlog
    write_tlog: bool = True  # relay.tlog of the forwarded frames (with out_dir only)
    heartbeat: bool = False  # announce ourselves on both sides at 1 Hz (debugging)
    system_id: int = 1  # of our HEARTBEAT: the vehicle's system, as a UDP bridge on board
    component_id: int = RELAY_COMPONENT
    verbose: bool = False  # per-second statistics on stderr
    dialect: str = "common"  # pymavlink MAVLink 2 dialect that frames are validated against
    signing_key: bytes | None = field(default=None, repr=False)  # refuse unauthentic frames, sign our own

    def __post_init__(self) -> None:
        if not isinstance(self.dialect, str) or not self.dialect.isidentifier():
            raise ValueError(f"RelayOptions.dialect must be a pymavlink dialect name (common, ardupilotmega, all), got {self.dialect!r}")
        for name in ("a_url", "b_url"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise ValueError(f"RelayOptions.{name} must be a connection string, got {value!r}")
        if not is_integer(self.seed, 0):
            raise ValueError(f"RelayOptions.seed must be an integer >= 0, got {self.seed!r}")
        d = self.duration_s
        if d is not None and not is_real(d, gt=0.0):
            raise ValueError(f"RelayOptions.duration_s must be a finite number > 0 or None, got {d!r}")
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if not is_integer(value, 1, 255):
                raise ValueError(f"RelayOptions.{name} must be an integer 1..255, got {value!r}")
        if self.out_dir is not None and not isinstance(self.out_dir, Path):
            object.__setattr__(self, "out_dir", Path(self.out_dir))


@dataclass
class RelayResult:
    """A finished relay run: how it ended and the summary written to ``out_dir`` (also without one)."""

    exit: RelayExit
    message: str
    summary: dict[str, Any]
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return self.exit.exit_code


# --------------------------------------------------------------------------------------------------
# The link: a preset name or a YAML link section


def load_link(value: str | os.PathLike[str]) -> LinkSpec:
    """A link preset name (a key of :data:`~mavlink_bridge.link.PRESETS`) or a YAML file -> LinkSpec.

    The file holds a link section exactly as a scenario's ``link:`` (``{preset: NAME, both: {...}, up:
    {...}, down: {...}}``, DirectionSpec field names), either at its top level or under a ``link:`` key
    (so a scenario file can be given; only its ``link`` section is read). It is validated and merged by
    the scenario loader, so the rules and the messages are the scenario's. A built-in scenario's name
    (``link/latency-20ms``) stands for its file. Raises :class:`RelayError` naming the value, the file
    and the key.
    """
    text = os.fspath(value)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.is_file() and not is_path_text(text):
        try:
            path = resolve_scenario(text)
        except ScenarioError:
            pass  # the message below names the value
    if not path.is_file():
        what = " (it is a directory)" if path.is_dir() else ""
        raise RelayError(f"--link {text!r}: neither a link preset ({', '.join(PRESETS)}) nor a YAML file{what}")
    try:
        data = load_yaml(path)
    except ScenarioError as exc:
        raise RelayError(str(exc)) from None
    nested = isinstance(data, Mapping) and "link" in data
    if isinstance(data, Mapping) and not nested and any(k in SCENARIO_KEYS for k in data):
        raise RelayError(f"{text}: a scenario file with no link section; give a link section "
                         "({preset, both, up, down}) at the top level or under 'link:'")
    section = data["link"] if nested else data
    try:
        return link_from_mapping(section, text, path="link" if nested else "")
    except ScenarioError as exc:
        raise RelayError(str(exc)) from None


# --------------------------------------------------------------------------------------------------
# The run




def _quantiles(values: Sequence[float]) -> dict[str, Any]:
    """n, mean, median, p95, p99, max of ``values`` (s); None each when empty."""
    n = len(values)
    if n == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "p99": None, "max": None}
    v = np.asarray(values, dtype=float)
    med, p95, p99 = np.quantile(v, (0.5, 0.95, 0.99))
    return {"n": n, "mean": float(v.mean()), "median": float(med), "p95": float(p95), "p99": float(p99), "max": float(v.max())}


class _Frame(bytes):
    """A received frame's bytes, carrying the relay time ``t_s`` it arrived (the link stores data opaquely)."""

    t_s: float


LINK_RECORD_FOLD = 1 << 14  # messages of per-message link record kept before folding it (LinkDirection.fold_record)


class _Path:
    """One direction of the relay: the frames from ``src`` through ``link`` to ``dst``."""

    def __init__(self, name: str, src_name: str, dst_name: str, src: Endpoint, dst: Endpoint,
                 spec: DirectionSpec, seed: int):
        self.name = name
        self.src_name = src_name
        self.dst_name = dst_name
        self.src = src
        self.dst = dst
        self.spec = spec
        self.seed = seed
        self.link = LinkDirection(spec, seed, stream=LINK_STREAMS[name])
        self.received = 0  # valid frames read from src (= offered to the link)
        self.written = 0  # frames handed to dst's socket
        self.datagrams = 0
        self.bytes = 0
        self.no_peer = 0  # due on a udpin side that has heard no peer yet: dropped
        self.write_errors = 0
        self.measured_s = array("d")  # per written frame: relay time written - relay time it arrived
        self.late_s = array("d")  # per dispatch: how long after the earliest frame's due time it left
        self.types: set[str] = set()
        self.window = (0, 0, 0, 0)  # --verbose: received, written, len(measured_s), len(late_s) a second ago

    def submit(self, t_s: float, msg: Any) -> None:
        frame = _Frame(msg.get_msgbuf())
        frame.t_s = t_s
        mtype = msg.get_type()
        self.types.add(mtype)
        self.link.submit(t_s, frame, mtype)
        self.received += 1

    def has_peer(self) -> bool:
        return self.dst.has_peer()

    def forward(self, t0: float, tlog: Any) -> None:
        """Write every frame due now to ``dst``, joined into datagrams of at most DATAGRAM_MAX_BYTES."""
        link = self.link
        due = link.next_due_s()
        if due is None:
            return
        t_s = time.monotonic() - t0
        if due > t_s:
            return
        frames = link.pop_due(t_s)
        if not frames:
            return
        self.late_s.append(t_s - due)
        if not self.has_peer():
            self.no_peer += len(frames)
            return
        write = self.dst.conn.write
        chunk: list[bytes] = []
        size = 0
        for buf in frames:
            if chunk and size + len(buf) > DATAGRAM_MAX_BYTES:
                self._write(write, chunk, t0)
                chunk, size = [], 0
            chunk.append(buf)
            size += len(buf)
        self._write(write, chunk, t0)
        if tlog is not None:
            stamp = _TLOG_STAMP.pack(int(time.time() * 1e6))
            tlog.write(b"".join([stamp + buf for buf in frames]))

    def _write(self, write: Callable[[bytes], Any], chunk: list[bytes], t0: float) -> None:
        data = b"".join(chunk)
        try:
            write(data)
        except OSError:  # TCP peer gone (pymavlink swallows UDP send errors)
            self.write_errors += len(chunk)
            return
        t_s = time.monotonic() - t0
        measured = self.measured_s
        for buf in chunk:
            measured.append(t_s - buf.t_s)  # type: ignore[attr-defined]
        self.written += len(chunk)
        self.datagrams += 1
        self.bytes += len(data)

    def summary(self) -> dict[str, Any]:
        link = self.link
        stats = link.stats
        by_type = stats.pop("by_type")
        return {
            "from": self.src_name,
            "to": self.dst_name,
            "seed": self.seed,
            "received": self.received,
            **stats,  # the link's counters: offered, delivered, lost (+ by kind), duplicated, reordered, in_flight
            "written": self.written,
            "datagrams": self.datagrams,
            "bytes": self.bytes,
            "no_peer": self.no_peer,
            "write_errors": self.write_errors,
            "latency_s": _quantiles(link.sorted_delays_s()),
            "measured_latency_s": _quantiles(self.measured_s),
            "dispatch_late_s": _quantiles(self.late_s),
            "by_type": by_type,
            "configured_vs_observed": {
                "all": direction_summary(link, self.spec, None),
                **{t: direction_summary(link, self.spec, t) for t in sorted(self.types)},
            },
        }

    def verbose_line(self) -> str:
        r0, w0, m0, l0 = self.window
        m = _quantiles(self.measured_s[m0:])
        late = _quantiles(self.late_s[l0:])
        stats = self.link.stats
        lat = (f"latency med {m['median'] * 1e3:.2f} p99 {m['p99'] * 1e3:.2f} max {m['max'] * 1e3:.2f} ms"
               if m["n"] else "latency -")
        late_txt = f"late max {late['max'] * 1e3:.3f} ms" if late["n"] else "late -"
        self.window = (self.received, self.written, len(self.measured_s), len(self.late_s))
        return (f"{self.name} {self.src_name}->{self.dst_name}: in {self.received - r0} out {self.written - w0} "
                f"(total lost {stats['lost']} dup {stats['duplicated']} no-peer {self.no_peer}) {lat} {late_txt}")


def _dialect(name: str) -> Any:
    """The pymavlink MAVLink 2 dialect module ``name``; RelayError if there is none."""
    try:
        return importlib.import_module(f"pymavlink.dialects.v20.{name}")
    except ImportError:
        raise RelayError(f"dialect {name!r}: pymavlink has no MAVLink 2 dialect of that name "
                         "(e.g. common, ardupilotmega, all)") from None


def _open(url: str, o: RelayOptions, dialect: Any) -> Endpoint:
    """An opened Endpoint whose parser speaks ``dialect`` (the Endpoint itself opens ``common``)."""
    ep = Endpoint(url, o.system_id, o.component_id, signing_key=o.signing_key).start()
    if o.dialect != "common":
        conn = ep.conn
        conn.mav = dialect.MAVLink(conn, srcSystem=o.system_id, srcComponent=o.component_id)
        conn.mav.robust_parsing = True
        if o.signing_key is not None:
            ep.guard = enable(conn.mav, o.signing_key)
    return ep


class _Relay:
    """One run: the two endpoints, the two directions and the loop."""

    def __init__(self, link: LinkSpec, options: RelayOptions):

        self.link = link
        self.options = options
        seeds = derived_seeds(options.seed)
        self.seed_up, self.seed_down = int(seeds[2]), int(seeds[3])
        self.wall0 = time.monotonic()
        self.t0: float | None = None
        self.heartbeats_sent = 0
        self.a: Endpoint | None = None
        self.b: Endpoint | None = None
        self.paths: list[_Path] = []

    def open(self) -> None:
        o = self.options
        dialect = _dialect(o.dialect)
        self.a = _open(o.a_url, o, dialect)
        try:
            self.b = _open(o.b_url, o, dialect)
        except BaseException:
            self.a.stop()
            self.a = None
            raise
        self.paths = [
            _Path("down", "a", "b", self.a, self.b, self.link.down, self.seed_down),
            _Path("up", "b", "a", self.b, self.a, self.link.up, self.seed_up),
        ]

    def close(self) -> None:
        for ep in (self.a, self.b):
            if ep is not None:
                ep.stop()

    def ready_event(self) -> dict[str, Any]:
        o = self.options
        return {
            "event": "ready",
            "a": o.a_url,
            "b": o.b_url,
            "link": link_to_dict(self.link),
            "seed": o.seed,
            "pid": os.getpid(),
        }

    def tick(self) -> None:
        """Once a wall second: fold a long per-message link record into its totals (a relay that runs for
        hours keeps a bounded record); with ``verbose``, one line of statistics per direction."""
        for path in self.paths:
            if path.link.recorded >= LINK_RECORD_FOLD:
                path.link.fold_record()
        if not self.options.verbose:
            return
        garbage = " ".join(f"{name} {ep.stats.get('bad_data', 0)}" for name, ep in (("a", self.a), ("b", self.b))
                           if ep is not None)
        _log(" | ".join(p.verbose_line() for p in self.paths) + f" | garbage {garbage}")

    def loop(self, stop: StopSignals, ready: Callable[[dict[str, Any]], None] | None, tlog: Any) -> RelayExit:
        o = self.options
        a, b = self.a, self.b
        assert a is not None and b is not None
        down, up = self.paths
        by_fd = {a.fileno(): (a, down), b.fileno(): (b, up)}
        fds = list(by_fd)
        if stop.fd is not None:
            fds.append(stop.fd)
        heartbeat = a.mav.heartbeat_encode(_ML.MAV_TYPE_GENERIC, _ML.MAV_AUTOPILOT_INVALID, 0, 0, _ML.MAV_STATE_ACTIVE)
        mono = time.monotonic
        sel = select.select
        paths = self.paths

        t0 = self.t0 = mono()
        if ready is not None:
            ready(self.ready_event())
        end = math.inf if o.duration_s is None else t0 + o.duration_s
        next_tick = t0 + _TICK_PERIOD_S
        next_heartbeat = t0 if o.heartbeat else math.inf
        while True:
            now = mono()
            if stop.received is not None:
                return RelayExit.INTERRUPTED if stop.received == signal.SIGINT else RelayExit.TERMINATED
            if now >= end:
                return RelayExit.DURATION
            if now >= next_heartbeat:
                for ep in (a, b):
                    ep.send(heartbeat)
                self.heartbeats_sent += 1
                next_heartbeat += _HEARTBEAT_PERIOD_S
                if next_heartbeat <= now:
                    next_heartbeat = now + _HEARTBEAT_PERIOD_S
            if now >= next_tick:
                self.tick()
                if tlog is not None:
                    tlog.flush()
                next_tick = now + _TICK_PERIOD_S
            wake = min(end, next_tick, next_heartbeat, now + _MAX_WAIT_S)
            for p in paths:
                p.forward(t0, tlog)
                due = p.link.next_due_s()
                if due is not None and t0 + due < wake:
                    wake = t0 + due
            timeout = wake - mono()
            readable, _, _ = sel(fds, [], [], timeout if timeout > 0.0 else 0.0)
            if not readable:
                continue
            for fd in readable:
                entry = by_fd.get(fd)
                if entry is None:
                    stop.drain()
                    continue
                ep, path = entry
                # One datagram at a time, each stamped just before it is read: a datagram that arrives
                # while earlier ones are handled is never stamped before its arrival (that would deliver
                # it early). At most _MAX_READS_PER_WAKE per wake, so a flood cannot starve the forwarding.
                for i in range(_MAX_READS_PER_WAKE):
                    if i and not ep.wait(0.0):
                        break
                    t_s = mono() - t0  # arrival: stamped before reading
                    for msg in ep.poll(i == 0, max_datagrams=1):
                        path.submit(t_s, msg)

    def summary(self, exit_: RelayExit, message: str) -> dict[str, Any]:
        o = self.options
        now = time.monotonic()
        sides = {}
        for name, ep in (("a", self.a), ("b", self.b)):
            stats = dict(ep.stats) if ep is not None else {}
            garbage = {k.split(":", 1)[1]: v for k, v in stats.items() if k.startswith("bad_data:")}
            sides[name] = {"url": getattr(o, f"{name}_url"), "garbage": stats.get("bad_data", 0),
                           "garbage_by_reason": garbage, "endpoint": stats,
                           "signing": ep.signing_summary() if ep is not None else {"enabled": False}}
        return {
            "exit": exit_.name.lower(),
            "exit_code": exit_.exit_code,
            "message": message or exit_.value,
            "a": o.a_url,
            "b": o.b_url,
            "seed": o.seed,
            "link": link_to_dict(self.link),
            "directions": {p.name: p.summary() for p in self.paths},
            "sides": sides,
            "heartbeats_sent": self.heartbeats_sent,
            "timing": {
                "run_time_s": None if self.t0 is None else now - self.t0,
                "wall_time_s": now - self.wall0,
            },
        }


def _log(message: str) -> None:
    print(f"{_PROG}: {message}", file=sys.stderr, flush=True)


def run_relay(
    link: LinkSpec,
    options: RelayOptions,
    ready: Callable[[dict[str, Any]], None] | None = None,
) -> RelayResult:
    """Relay MAVLink between ``options.a_url`` (vehicle side) and ``options.b_url`` through ``link``.

    Opens both endpoints, calls ``ready(event)`` once (``{"event": "ready", "a", "b", "link", "seed",
    "pid"}``), then forwards until ``options.duration_s`` has passed or SIGTERM/SIGINT arrives (see the
    module docstring). With ``options.out_dir`` the summary and the tlog are written there.

    Raises
    ------
    EndpointError
        Bad connection string, or a port in use (exit code 2).
    RelayError
        ``options.dialect`` is not a pymavlink dialect (exit code 2).
    OSError
        ``options.out_dir`` cannot be created (exit code 2).
    """
    if not isinstance(link, LinkSpec):
        raise TypeError(f"link must be a LinkSpec, got {type(link).__name__}")
    out_dir = options.out_dir
    files: dict[str, Path] = {}
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        files["summary"] = out_dir / SUMMARY_NAME
        if options.write_tlog:
            files["tlog"] = out_dir / TLOG_NAME
    relay = _Relay(link, options)
    relay.open()
    exit_, message = RelayExit.CRASHED, ""
    tlog = None
    try:
        if "tlog" in files:
            tlog = open(files["tlog"], "wb")
        with StopSignals() as stop:
            try:
                exit_ = relay.loop(stop, ready, tlog)
            except KeyboardInterrupt:  # no handler of ours (not the main thread)
                exit_ = RelayExit.INTERRUPTED
    finally:
        summary = relay.summary(exit_, message)
        relay.close()
        if tlog is not None:
            tlog.close()
        if out_dir is not None:
            summary["files"] = {k: p.name for k, p in files.items() if k != "tlog" or tlog is not None}
            tmp = files["summary"].with_suffix(".json.tmp")
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            os.replace(tmp, files["summary"])
    return RelayResult(exit_, summary["message"], summary, out_dir, files)


# --------------------------------------------------------------------------------------------------
# Command line


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--a", required=True, metavar="URL", dest="a_url",
                   help="vehicle side, a pymavlink connection string (udpin:HOST:PORT where the vehicle sends, "
                        "udpout:HOST:PORT to a vehicle that listens, tcp:, tcpin:); frames from it go through 'down'")
    p.add_argument("--b", required=True, metavar="URL", dest="b_url",
                   help="companion side, a connection string; frames from it go through 'up'")
    p.add_argument("--link", required=True, metavar="PRESET_OR_FILE",
                   help=f"a link preset ({', '.join(sorted(PRESETS))}) or a YAML file with a link section "
                        "{preset, both, up, down} (at its top level or under 'link:')")
    p.add_argument("--seed", type=int, default=0, help="seed of the link's random streams (as a scenario's seed)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall seconds (None: run until SIGTERM/SIGINT)")
    p.add_argument("--out", metavar="DIR", help=f"write {SUMMARY_NAME} and {TLOG_NAME} here")
    p.add_argument("--no-tlog", action="store_true", help=f"with --out: do not write {TLOG_NAME}")
    p.add_argument("--heartbeat", action="store_true",
                   help=f"send our own HEARTBEAT (MAV_TYPE_GENERIC, component {RELAY_COMPONENT}) on both sides at 1 Hz "
                        "(debugging; a flight model waiting for a peer takes it for one)")
    p.add_argument("--sysid", type=int, default=1, help="system id of our HEARTBEAT")
    p.add_argument("--dialect", default="common",
                   help="pymavlink MAVLink 2 dialect the frames are checked against (common, ardupilotmega, all, ...): "
                        "a frame of a message outside it is counted as garbage (unknown_id) and not forwarded")
    p.add_argument("--verbose", action="store_true", help="per-direction statistics on stderr once a second")
    add_key_argument(p, "forward only frames signed with this key (they keep their signatures, end to end), "
                        "sign our own HEARTBEAT")


def add_parser(subparsers: Any) -> None:
    """Register ``relay`` on the ``aismc-sitl`` subparsers; its ``func`` returns the exit code."""
    p = subparsers.add_parser(
        "relay", help="relay MAVLink between two endpoints through an impaired link (latency, jitter, loss, ...)",
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_arguments(p)
    p.set_defaults(func=cmd_relay)


def cmd_relay(args: argparse.Namespace) -> int:
    """``aismc-sitl relay``; the exit code. Stdout carries JSON lines only: ``{"event": "ready", ...}`` once
    both endpoints are open and ``{"event": "exit", ...}`` at the end."""
    die_with_parent()

    def fail(message: str) -> int:
        print(f"{_PROG}: error: {message}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT

    try:
        link = load_link(args.link)
        options = RelayOptions(
            a_url=args.a_url, b_url=args.b_url, seed=args.seed, duration_s=args.duration,
            out_dir=Path(args.out) if args.out else None, write_tlog=not args.no_tlog,
            heartbeat=args.heartbeat, system_id=args.sysid, verbose=args.verbose, dialect=args.dialect,
            signing_key=load_key(args.signing_key_file),
        )
        for url in (options.a_url, options.b_url):
            warn_if_exposed(_PROG, url, options.signing_key is not None)
    except (RelayError, ValueError, TypeError) as exc:  # SigningError too
        return fail(str(exc))

    def ready(event: dict[str, Any]) -> None:
        emit(event)

    try:
        result = run_relay(link, options, ready)
    except (RelayError, EndpointError, OSError) as exc:
        return fail(str(exc))
    emit({"event": "exit", "exit": result.exit.name.lower(), "exit_code": result.exit_code,
          "message": result.message})
    return result.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aismc_sitl.relay --a URL --b URL --link PRESET_OR_FILE ...``: the subcommand on its own."""
    parser = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _add_arguments(parser)
    try:
        return cmd_relay(parser.parse_args(argv))
    except KeyboardInterrupt:  # before run_relay installed its handlers
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
