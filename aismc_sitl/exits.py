"""Exit codes of every ``aismc-sitl`` command and process, defined once.

0: the run did what was asked (it completed and, for ``run``, its verdict passed; a process stopped by
SIGTERM from its launcher also ends cleanly). 1: it failed (diverged, failed its verdict, a controller
fault, a child process failed). 2: bad input, with one line naming what was wrong. 3: no MAVLink peer
came; 4: the peer went silent mid-run. 128 + the signal: stopped by SIGINT (130) or SIGTERM (143) with every log written.
"""

from __future__ import annotations

import signal

__all__ = ["OK", "FAILED", "BAD_INPUT", "NO_PEER", "PEER_LOST", "SIGINT", "SIGTERM", "for_signal"]

OK = 0
FAILED = 1
BAD_INPUT = 2
NO_PEER = 3
PEER_LOST = 4
SIGINT = 128 + int(signal.SIGINT)  # 130
SIGTERM = 128 + int(signal.SIGTERM)  # 143


def for_signal(signum: int) -> int:
    """The exit code of a command stopped by ``signum``: 128 + its number, the shell's convention."""
    return 128 + int(signum)
