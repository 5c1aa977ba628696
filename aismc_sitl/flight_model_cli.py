"""``aismc-sitl sim``: the command line of the flight-model process (:mod:`aismc_sitl.flight_model`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from mavlink_bridge.endpoint import EndpointError, warn_if_exposed
from mavlink_bridge.events import emit
from mavlink_bridge.signing import add_key_argument, load_key
from sitl.errors import ScenarioError
from sitl.runner import load_spec, resolve_spec
from sitl.scenario import parse_override
from sitl.spec import CLOCK_MODES
from sitl.core import STALE_POLICIES

from .flight_model import EXIT_BAD_INPUT, EXIT_NO_PEER, EXIT_SIGINT, NoPeerError, ServerOptions, serve
from .signals import die_with_parent

__all__ = ["add_parser", "cmd_sim", "main"]


def _add_arguments(p: argparse.ArgumentParser) -> None:
    d = ServerOptions(url="")
    p.add_argument("scenario", nargs="?", help="scenario YAML file (required unless --resolved-spec is given)")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="pymavlink connection string: udpin:, udpout:, tcp: or tcpin: followed by HOST:PORT")
    p.add_argument("--clock", choices=CLOCK_MODES, default=None, help="pacing; default: the scenario's clock")
    p.add_argument("--speedup", type=float, default=d.speedup, help="realtime: sim seconds per wall second")
    p.add_argument("--sysid", type=int, default=d.system_id, help="our MAVLink system id")
    p.add_argument("--compid", type=int, default=d.component_id, help="our MAVLink component id (1 = autopilot)")
    p.add_argument("--attitude-rate", type=float, default=None, metavar="HZ",
                   help="ATTITUDE rate = simulation step rate; default: the scenario's control_rate_hz")
    p.add_argument("--group", type=int, default=d.rotor_group, help="SET_ACTUATOR_CONTROL_TARGET.group_mlx accepted")
    p.add_argument("--lockstep-timeout", type=float, default=d.lockstep_timeout_s, metavar="S",
                   help="lockstep: wall time to wait for the command answering a sample")
    p.add_argument("--stale-policy", choices=STALE_POLICIES, default=d.stale_policy,
                   help="what the rotors do without a fresh command")
    p.add_argument("--stale-timeout", type=float, default=d.stale_timeout_s, metavar="S",
                   help="sim time without a fresh command before the stale policy acts")
    p.add_argument("--max-command-age", type=float, default=d.max_command_age_s, metavar="S",
                   help="refuse a command answering a sample older than this (sim s; inf: no limit)")
    p.add_argument("--hover-decay", type=float, default=d.hover_decay_s, metavar="S",
                   help="stale policy hover: time constant of the decay to hover speed")
    p.add_argument("--wait-peer", type=float, default=d.wait_peer_s, metavar="S",
                   help="wall time to wait for a peer HEARTBEAT before step 0 (realtime/freerun: 0 = start at once)")
    p.add_argument("--out", metavar="DIR",
                   help="write vehicle.csv, vehicle_summary.json, events.jsonl and telemetry.tlog here")
    p.add_argument("--cpu", type=int, default=None, metavar="N", help="pin this process to CPU N (Linux)")
    p.add_argument("--controller", help="NAME or NAME:PRESET, recorded with the run; default: the scenario's")
    p.add_argument("--seed", type=int, help="replace the scenario's seed")
    p.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override a scenario field before validation, e.g. --set duration_s=5 (YAML value); repeatable")
    p.add_argument("--allow", action="append", metavar="SYS:COMP", type=_sys_comp,
                   help="accept rotor commands only from this MAVLink system:component (repeatable); "
                        "default: only from the first MAV_TYPE_ONBOARD_CONTROLLER heard (never a ground station)")
    add_key_argument(p, "sign everything sent, refuse unsigned, wrongly signed and replayed frames")
    p.add_argument("--resolved-spec", metavar="FILE", help=argparse.SUPPRESS)


def _sys_comp(text: str) -> tuple[int, int]:
    """``SYS:COMP`` -> (system id, component id), each 0..255."""
    parts = text.split(":")
    try:
        pair = (int(parts[0]), int(parts[1])) if len(parts) == 2 else None
    except ValueError:
        pair = None
    if pair is None or not all(0 <= v <= 255 for v in pair):
        raise argparse.ArgumentTypeError(f"{text!r}: expected SYSTEM:COMPONENT, two integers 0..255 (e.g. 1:191)")
    return pair


def add_parser(subparsers: Any) -> None:
    """Register ``sim`` on the ``aismc-sitl`` subparsers."""
    p = subparsers.add_parser(
        "sim", help="run the flight model as a MAVLink vehicle (like PX4/ArduPilot SITL)",
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_arguments(p)
    p.set_defaults(func=cmd_sim)


def _error(message: str, code: int) -> int:
    print(f"aismc-sitl sim: error: {message}", file=sys.stderr, flush=True)
    return code


def cmd_sim(args: argparse.Namespace) -> int:
    """``aismc-sitl sim``; the exit code. Stdout carries JSON lines only, one object each:
    ``{"event": "ready", "peer": ...}`` once, ``{"event": "progress", "t_s": .., "steps": ..}`` about once a
    wall second, and ``{"event": "end", "status": .., "steps": .., "exit_code": ..}`` at the end."""
    die_with_parent()
    try:
        if args.resolved_spec:
            if args.scenario or args.set:
                raise ValueError("--resolved-spec replaces SCENARIO and --set; give one or the other")
            scenario: Any = load_spec(args.resolved_spec)
            overrides = None
        elif args.scenario:
            scenario = args.scenario
            overrides = dict(parse_override(item) for item in args.set or ())
        else:
            raise ValueError("SCENARIO is required (or --resolved-spec FILE)")
        spec = resolve_spec(scenario, args.controller, args.seed, overrides)
        options = ServerOptions(
            url=args.connect, clock=args.clock, speedup=args.speedup, system_id=args.sysid,
            component_id=args.compid, attitude_rate_hz=args.attitude_rate, rotor_group=args.group,
            lockstep_timeout_s=args.lockstep_timeout, stale_policy=args.stale_policy,
            stale_timeout_s=args.stale_timeout, max_command_age_s=args.max_command_age, hover_decay_s=args.hover_decay, wait_peer_s=args.wait_peer,
            out_dir=Path(args.out) if args.out else None, cpu=args.cpu,
            allow=tuple(args.allow) if args.allow else None, signing_key=load_key(args.signing_key_file),
        )
        warn_if_exposed("aismc-sitl sim", options.url, options.signing_key is not None)
        if (options.clock or spec.clock) == "realtime" and not spec.link.is_ideal:
            print("aismc-sitl sim: warning: the scenario's link is not emulated in realtime; run "
                  "'aismc-sitl relay' between the flight model and the companion", file=sys.stderr, flush=True)
        result = serve(
            spec, options,
            ready=emit,
            progress=lambda t_s, n: emit({"event": "progress", "t_s": t_s, "steps": n}),
        )
    except NoPeerError as exc:
        return _error(str(exc), EXIT_NO_PEER)
    except (ScenarioError, EndpointError, ValueError, TypeError, FileNotFoundError, OSError) as exc:  # SigningError too
        return _error(str(exc), EXIT_BAD_INPUT)
    end = {"event": "end", "status": result.summary["status"], "message": result.message,
           "steps": result.summary["steps"], "exit_code": result.exit_code}
    emit(end)
    return result.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aismc_sitl.flight_model ARGS`` = ``aismc-sitl sim ARGS``."""
    parser = argparse.ArgumentParser(
        prog="aismc-sitl sim", description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_sim(args)
    except KeyboardInterrupt:  # before serve() installed its handlers
        return EXIT_SIGINT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
