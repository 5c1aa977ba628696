"""``aismc-sitl companion``: the command line of the companion process (:mod:`aismc_sitl.companion`)."""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path
from typing import Any, Sequence



from mavlink_bridge.client_side import CompanionClients  # issue 13: parameters (gains), commands, internals, tlog clock
from mavlink_bridge.endpoint import EndpointError, warn_if_exposed
from mavlink_bridge.events import emit
from mavlink_bridge.signing import add_key_argument, load_key
from .signals import die_with_parent
from sitl.errors import ScenarioError
from sitl.runner import load_spec, resolve_spec
from sitl.scenario import default_vehicle_path, parse_override, scenario_from_mapping
from sitl.spec import ScenarioSpec


from .companion import (
    CSV_NAME,
    SUMMARY_NAME,
    TLOG_NAME,
    _DEFAULTS,
    _PROG,
    EXIT_BAD_INPUT,
    CompanionError,
    CompanionOptions,
    run_companion,
)

__all__ = ["add_parser", "cmd_companion", "main", "spec_from_args"]


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?",
                   help="scenario YAML whose controller and reference to run; default: a zero reference and "
                        "the built-in vehicle paper-quad with the aismc controller")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="pymavlink connection string of the vehicle link, e.g. udpout:127.0.0.1:14560")
    p.add_argument("--controller", help="NAME or NAME:PRESET (aismc, aismc:robust, pid, px4, px4:scaled, smc, smc_bl, stsmc); default: the scenario's")
    p.add_argument("--seed", type=int, help="replace the scenario's seed")
    p.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override a scenario field before validation (YAML value); repeatable")
    p.add_argument("--resolved-spec", metavar="FILE",
                   help="internal (the launcher): a resolved scenario saved by sitl.runner.save_spec; "
                        "replaces SCENARIO, --controller, --seed and --set")
    p.add_argument("--sysid", type=int, default=_DEFAULTS["system_id"], help="our MAVLink system id (the vehicle's, as an onboard computer)")
    p.add_argument("--compid", type=int, default=_DEFAULTS["component_id"], help="our MAVLink component id")
    p.add_argument("--target-system", type=int, default=_DEFAULTS["target_system"], help="system id of the vehicle")
    p.add_argument("--target-component", type=int, default=_DEFAULTS["target_component"], help="component id of the vehicle")
    p.add_argument("--group", type=int, default=_DEFAULTS["rotor_group"], help="SET_ACTUATOR_CONTROL_TARGET.group_mlx")
    p.add_argument("--heartbeat-timeout", type=float, default=_DEFAULTS["heartbeat_timeout_s"], metavar="S",
                   help="wall seconds to wait for the vehicle's HEARTBEAT (exit 3 after)")
    p.add_argument("--vehicle-timeout", type=float, default=_DEFAULTS["vehicle_timeout_s"], metavar="S",
                   help="wall seconds of silence from the vehicle after which the run fails (exit 4)")
    p.add_argument("--live-reference", action="store_true",
                   help="start in live mode: the reference is only SET_ATTITUDE_TARGET")
    p.add_argument("--command-filter-bandwidth", type=float, default=_DEFAULTS["command_filter_bandwidth_rad_s"], metavar="RAD_S",
                   help="bandwidth of the filter that smooths live setpoints, rad/s")
    p.add_argument("--verbose", action="store_true", help="loop statistics on stderr once a second")
    CompanionClients.add_arguments(p)  # issue 13: --internals, --internals-rate
    p.add_argument("--out", metavar="DIR", help=f"write {CSV_NAME}, {SUMMARY_NAME} and {TLOG_NAME} here")
    p.add_argument("--cpu", type=int, help="pin the process to this CPU (Linux)")
    add_key_argument(p, "sign what we send, refuse unsigned, wrongly signed and replayed frames")


def add_parser(subparsers: Any) -> None:
    """Register ``companion`` on the ``aismc-sitl`` subparsers; its ``func`` returns the exit code."""
    p = subparsers.add_parser(
        "companion", help="run a controller as a MAVLink companion of a flight model",
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_arguments(p)
    p.set_defaults(func=cmd_companion)


def spec_from_args(args: argparse.Namespace) -> ScenarioSpec:
    """The :class:`~sitl.spec.ScenarioSpec` the arguments name (raises ScenarioError / ValueError)."""

    if args.resolved_spec:
        given = [name for name, val in (("SCENARIO", args.scenario), ("--controller", args.controller),
                                         ("--seed", args.seed), ("--set", args.set)) if val is not None]
        if given:
            raise ValueError(f"--resolved-spec replaces {', '.join(given)}; give one or the other")
        return load_spec(args.resolved_spec)
    overrides = dict(parse_override(item) for item in args.set or ())
    if args.scenario:
        return resolve_spec(args.scenario, args.controller, args.seed, overrides)
    data = {"name": "companion", "vehicle": str(default_vehicle_path()), "controller": {"name": "aismc", "preset": "paper"}}
    spec = scenario_from_mapping(data, "<companion default: zero reference>", Path.cwd(), overrides)
    return resolve_spec(spec, args.controller, args.seed, None)


def cmd_companion(args: argparse.Namespace) -> int:

    die_with_parent()

    def fail(code: int, message: str) -> int:
        print(f"{_PROG}: error: {message}", file=sys.stderr, flush=True)
        return code

    try:
        spec = spec_from_args(args)
        options = CompanionOptions(
            url=args.connect, system_id=args.sysid, component_id=args.compid, target_system=args.target_system,
            target_component=args.target_component, rotor_group=args.group,
            heartbeat_timeout_s=args.heartbeat_timeout, vehicle_timeout_s=args.vehicle_timeout,
            command_filter_bandwidth_rad_s=args.command_filter_bandwidth, live_reference=args.live_reference,
            verbose=args.verbose, out_dir=Path(args.out) if args.out else None, cpu=args.cpu,
            signing_key=load_key(args.signing_key_file),
            internals=args.internals, internals_rate_hz=args.internals_rate,  # issue 13
        )
        warn_if_exposed(_PROG, options.url, options.signing_key is not None)
    except (ScenarioError, ValueError, TypeError, OSError, EOFError, pickle.UnpicklingError) as exc:  # SigningError too
        return fail(EXIT_BAD_INPUT, str(exc))

    def ready(event: dict[str, Any]) -> None:
        emit(event)

    try:
        result = run_companion(spec, options, ready)
    except EndpointError as exc:
        return fail(EXIT_BAD_INPUT, str(exc))
    except CompanionError as exc:  # HeartbeatTimeout, --cpu
        return fail(exc.exit_code, str(exc))
    if result.exit_code not in (0, 130):
        fail(result.exit_code, result.message)
    emit({"event": "exit", "exit": result.exit.name.lower(), "exit_code": result.exit_code,
          "message": result.message})
    return result.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aismc_sitl.companion --connect URL [SCENARIO] ...``: the subcommand on its own."""
    parser = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _add_arguments(parser)
    return cmd_companion(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
