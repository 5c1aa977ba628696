"""The ``aismc-sitl`` command: a thin argparse layer over the Python API.

Exit codes: 0 success; 1 a run diverged or failed its criteria (``run``) or a child process failed;
2 bad input (scenario, gains, arguments), with one message naming what was wrong; 130 after SIGINT
(Ctrl-C) and 143 after SIGTERM, once the children are stopped and the logs written.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from mavlink_bridge.signing import SigningError
from sitl.catalog import entries, init_set
from sitl.errors import ScenarioError
from sitl.scenario import parse_override

import aismc_sitl.exits as exits
from .api import run_scenario
from .companion_cli import add_parser as add_companion
from .compare import DEFAULT_CONTROLLERS, compare, format_details, format_table_ii
from .flight_model_cli import add_parser as add_sim
from .launcher import ChildFailed, recover
from .plots import have_matplotlib
from .relay import add_parser as add_relay
from .sweep_cli import add_parser as add_sweep
from .montecarlo_cli import add_parser as add_montecarlo

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = exits.OK, exits.FAILED, exits.BAD_INPUT


class Progress:
    """A one-line progress display on a terminal (nothing when stderr is not a terminal).

    Not tqdm: these 20 lines are the whole need (a fraction, a bar, the time left), and tqdm would be a
    runtime dependency of the package for them; the sweep's and Monte Carlo's display
    (:class:`aismc_sitl.sweep_cli.SweepProgress`) must also write plain periodic lines to a log, which
    tqdm writes as carriage-return updates."""

    def __init__(self, label: str, stream=None, min_interval_s: float = 0.2):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self._t0 = time.monotonic()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if fraction < 1.0 and now - self._last < self.min_interval_s:
            return
        self._last = now
        width = 30
        filled = int(width * fraction)
        elapsed = now - self._t0
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else 0.0
        self.stream.write(f"\r{self.label[:40]:40} [{'#' * filled}{'.' * (width - filled)}] {100 * fraction:5.1f}%  eta {eta:5.1f} s")
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


def _progress_factory(enabled: bool) -> Callable[[str, str], Callable[[float], None] | None]:
    def make(scenario: str, controller: str) -> Callable[[float], None] | None:
        return Progress(f"{scenario} / {controller}") if enabled else None

    return make


def _parse_overrides(items: Sequence[str] | None) -> dict:

    out = {}
    for item in items or ():
        key, value = parse_override(item)
        out[key] = value
    return out


def _add_transport(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--transport", choices=("inprocess", "mavlink"), default=default,
                   help="inprocess: one process; mavlink: flight model and companion as separate processes over MAVLink")
    g = p.add_argument_group("MAVLink loop (--transport mavlink)")
    g.add_argument("--clock", choices=("lockstep", "realtime", "freerun"), help="clock mode; default: the scenario's")
    g.add_argument("--speedup", type=float, default=1.0, help="realtime pacing factor")
    g.add_argument("--pin-cpu", choices=("auto", "yes", "no"), default="auto",
                   help="put both processes on one CPU (auto: in lockstep on Linux)")
    g.add_argument("--stale-policy", choices=("hold", "hover", "cut"), default="hover",
                   help="what the flight model does when rotor commands stop coming")
    g.add_argument("--verbose", action="store_true", help="the companion prints per-second loop statistics")
    g.add_argument("--signing", action="store_true",
                   help="MAVLink 2 signing between the processes with a fresh random key for the run")
    g.add_argument("--signing-key-file", metavar="FILE",
                   help="MAVLink 2 signing with this key (64 hex digits or a passphrase; implies --signing)")


def _transport_options(args: argparse.Namespace) -> dict:
    if args.transport != "mavlink":
        return {}
    return {
        "clock": args.clock,
        "speedup": args.speedup,
        "pin_cpu": {"auto": None, "yes": True, "no": False}[args.pin_cpu],
        "stale_policy": args.stale_policy,
        "verbose": args.verbose,
        "signing": args.signing,
        "signing_key_file": args.signing_key_file,
    }


def cmd_run(args: argparse.Namespace) -> int:

    out = Path(args.out) if args.out else Path("runs") / Path(args.scenario).stem
    result = run_scenario(
        args.scenario,
        controller=args.controller,
        seed=args.seed,
        overrides=_parse_overrides(args.set),
        out_dir=out,
        transport=args.transport,
        progress=None if args.quiet else Progress(Path(args.scenario).stem),
        **_transport_options(args),
    )
    s = result.summary
    if not args.quiet:
        print(f"{s['scenario']} / {s['controller']}: {s['message']}")
        for axis, a in s["axes"].items():
            print(f"  {axis:5}  rms_error {a['rms_error']:.5f} rad  max {a['max_abs_error']:.5f} rad  "
                  f"rms_u {a['rms_u']:.4f} N m  chattering {a['chattering']['rms_hf']:.5f} N m")
        print(f"  verdict: {s['verdict'].upper()}: {s['verdict_reason']}")
        print(f"  wrote {out / 'timeseries.csv'} and {out / 'summary.json'}")
    if args.json:
        print(json.dumps(s, indent=2))
    return EXIT_OK if (not result.diverged and s["passed"]) else EXIT_FAILED


def cmd_compare(args: argparse.Namespace) -> int:

    out = Path(args.out)
    results = compare(
        args.scenarios,
        controllers=args.controllers,
        out_dir=out,
        transport=args.transport,
        plots=not args.no_plots,
        on_run=_progress_factory(not args.quiet),
        overrides=_parse_overrides(args.set),
        **_transport_options(args),
    )
    print(format_table_ii(results))
    print()
    print(format_details(results))
    print()
    print(f"wrote {out}/compare.csv, {out}/compare.json and one folder per run")
    if not args.no_plots:
        if have_matplotlib():
            print(f"plots: {out}/<scenario>/attitude.png, controls.png, estimates.png")
        else:
            print("plots skipped: install the plot extra (pip install 'aismc-sitl[plot]') for PNG figures")
    return EXIT_OK


def cmd_scenarios(args: argparse.Namespace) -> int:
    listed = entries()
    width = max(len(e.name) for e in listed) + 4
    for e in listed:
        indent = "  " if "/" in e.name else ""
        print(f"{indent}{e.name:{width - len(indent)}}{e.description}".rstrip())
    return EXIT_OK


def cmd_init(args: argparse.Namespace) -> int:
    written = init_set(args.dir, args.sets or None, force=args.force)
    print(f"wrote {len(written)} files under {args.dir}; run them from there, e.g.:")
    first = next(p for p in written if p.parent.name not in ("vehicles", "gains"))
    print(f"  aismc-sitl run {first}")
    return EXIT_OK


def cmd_merge(args: argparse.Namespace) -> int:

    try:
        result = recover(args.out_dir, wait_s=args.wait)
    except RuntimeError as exc:
        print(f"aismc-sitl: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    s = result.summary
    print(f"{s['scenario']} / {s['controller']}: {s['status']}: {s['message']}")
    print(f"  {len(result.data['t'])} steps; failure: {s.get('failure')}")
    print(f"  verdict: {s['verdict'].upper()}: {s['verdict_reason']}")
    print(f"  wrote {Path(args.out_dir) / 'timeseries.csv'} and {Path(args.out_dir) / 'summary.json'}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(prog="aismc-sitl", description=__doc__.splitlines()[0], formatter_class=fmt)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run one scenario", formatter_class=fmt)
    p.add_argument("scenario", help="scenario YAML file or built-in name (see `aismc-sitl scenarios`)")
    p.add_argument("--controller", help="NAME or NAME:PRESET (aismc, aismc:robust, pid, px4, px4:scaled, smc, smc_bl, stsmc); default: the scenario's")
    p.add_argument("--out", help="output folder (default: runs/<scenario file stem>)")
    p.add_argument("--seed", type=int, help="replace the scenario's seed")
    p.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override a scenario field before validation, e.g. --set duration_s=5 (YAML value); repeatable")
    _add_transport(p, "inprocess")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress and no summary lines")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("compare", help="run scenarios with several controllers and print a Table II-like comparison",
                       formatter_class=fmt)
    p.add_argument("scenarios", help="scenario YAML file, a directory of them, or a built-in set or scenario name")
    p.add_argument("--controllers", nargs="+", default=list(DEFAULT_CONTROLLERS), help="NAME or NAME:PRESET each")
    p.add_argument("--out", default="runs/compare", help="output folder")
    p.add_argument("--set", action="append", metavar="PATH=VALUE",
                   help="override a field of every scenario before validation, e.g. --set duration_s=2; repeatable")
    _add_transport(p, "mavlink")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("scenarios", formatter_class=fmt,
                       help="list the built-in scenario sets and scenarios (usable by name from any folder)")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("init", formatter_class=fmt,
                       help="copy built-in scenario sets, with their vehicle and gains files, into a folder to edit")
    p.add_argument("dir", metavar="DIR", help="folder to write into (created if missing)")
    p.add_argument("sets", metavar="SET", nargs="*", help="built-in sets to copy (default: all)")
    p.add_argument("--force", action="store_true", help="overwrite files that exist")
    p.set_defaults(func=cmd_init)

    p = sub.add_parser("merge", formatter_class=fmt,
                       help="merge a MAVLink run's logs into timeseries.csv and summary.json (its launcher died first)")
    p.add_argument("out_dir", metavar="OUT_DIR", help="the run's output folder")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="wall seconds to wait for children of the run still running")
    p.set_defaults(func=cmd_merge)


    add_sim(sub)
    add_companion(sub)
    add_relay(sub)
    add_sweep(sub)
    add_montecarlo(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"aismc-sitl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (FileNotFoundError, SigningError) as exc:
        print(f"aismc-sitl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ChildFailed as exc:
        print(f"aismc-sitl: error: {exc}", file=sys.stderr)
        if exc.result is not None and exc.result.out_dir is not None:
            print(f"aismc-sitl: the logs up to the failure are in {exc.result.out_dir}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt as exc:  # launcher.RunStopped names SIGINT or SIGTERM; a plain one is Ctrl-C
        signum = getattr(exc, "signum", signal.SIGINT)
        how = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        print(f"aismc-sitl: {how}", file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
