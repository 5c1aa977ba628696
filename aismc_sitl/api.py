"""The Python API: ``run_scenario`` runs one scenario in process or through the MAVLink loop.

It is the function behind ``aismc-sitl run``; the CLI and scripts call it the same way.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping

from sitl.core import CommandPolicy
from sitl.runner import RunResult, resolve_spec, run_inprocess
from sitl.spec import ScenarioSpec

from .launcher import run_mavlink

__all__ = ["run_scenario"]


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
    processes talking MAVLink; options are passed on to the launcher). In process the options may be
    the command policy's (:class:`sitl.core.CommandPolicy`: stale policy, stale timeout, command-age
    limit, hover decay), which act on a scenario with a link; anything else is an error naming it.
    """
    spec = resolve_spec(scenario, controller, seed, overrides)
    if transport == "inprocess":
        policy_fields = {f.name for f in dataclasses.fields(CommandPolicy)}
        other = sorted(set(transport_options) - policy_fields)
        if other:
            raise TypeError(f"{other[0]}: not an option of the in-process transport (it takes the command policy: "
                            f"{', '.join(sorted(policy_fields))}); use transport='mavlink'")
        policy = CommandPolicy(**transport_options) if transport_options else None
        result = run_inprocess(spec, progress, policy=policy)
    elif transport == "mavlink":
        return run_mavlink(spec, out_dir=out_dir, progress=progress, **transport_options)  # writes out_dir itself
    else:
        raise ValueError(f"unknown transport {transport!r}; expected 'inprocess' or 'mavlink'")
    if out_dir is not None:
        result.write(out_dir)
    return result
