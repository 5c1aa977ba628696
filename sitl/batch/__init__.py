"""The batched engine: N vehicles stepped together in simulated time on numpy arrays.

Modules, bottom up: :mod:`.plant` (true dynamics, faults, disturbance), :mod:`.sensor`, :mod:`.controllers`
(one module per controller, pinned to the scalar laws), :mod:`.mixer`, :mod:`.link` (the lockstep link in
simulated time, stale policy), :mod:`.metrics` (accumulated per step), :mod:`.engine` (:func:`run_batch`).
Random draws come from :mod:`mavlink_bridge.counter_rng` (a pure function of seed, stream and counter).
"""

from .engine import STATUS_NAMES, BatchResult, run_batch
from .link import UnsupportedLink

__all__ = ["run_batch", "BatchResult", "STATUS_NAMES", "UnsupportedLink"]
