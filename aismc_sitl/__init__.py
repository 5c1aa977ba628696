"""The processes and tools of aismc-sitl, above the packages they use.

Contract: this layer runs loops. The flight-model process (:mod:`.flight_model`, ``aismc-sitl sim``),
the companion (:mod:`.companion`), the wall-time relay (:mod:`.relay`), the launcher that starts them
(:mod:`.launcher`, :mod:`.children`), sweeps (:mod:`.sweep`), the paper comparison (:mod:`.compare`,
:mod:`.plots`) and the command line (:mod:`.cli`). It imports :mod:`sitl` (model, scenarios, the
sim-time core), :mod:`mavlink_bridge` (endpoint, wire, link model) and :mod:`controller` (the maths);
nothing below imports it.

``run_scenario`` is the entry point for scripts: a scenario in, a :class:`~sitl.runner.RunResult` out.
"""

from sitl.errors import ScenarioError
from sitl.runner import ExitStatus, RunResult
from sitl.scenario import load_scenario

from .api import run_scenario

__all__ = ["run_scenario", "load_scenario", "RunResult", "ExitStatus", "ScenarioError"]
