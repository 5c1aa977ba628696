"""The flight model: the true quadrotor, its scenarios, and the loops that run it.

Contract: a scenario (YAML, loaded once into :class:`~sitl.spec.ScenarioSpec`) describes the vehicle,
the reference, disturbances, uncertainty, faults and sensor noise. :func:`~sitl.runner.run_inprocess`
runs it in simulated time with a controller from :mod:`controller` and returns a
:class:`~sitl.runner.RunResult` (time series and summary, written as ``timeseries.csv`` and
``summary.json``). No sockets and no processes here: those are :mod:`aismc_sitl`'s, which sits above.

Modules: ``vehicle`` (Table I parameters), ``dynamics`` (eq. (1), RK4), ``plant`` (rotors, faults, lag,
disturbance), ``disturbances``, ``sensors``, ``spec`` / ``scenario`` (typed scenario and its loader),
``runner`` (the in-process loop and the builders), ``metrics``.
"""

from .errors import ScenarioError
from .runner import ExitStatus, RunResult
from .scenario import load_scenario

__all__ = ["load_scenario", "RunResult", "ExitStatus", "ScenarioError"]
