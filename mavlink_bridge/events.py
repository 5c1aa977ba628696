"""JSON event lines on stdout: how a loop process tells its launcher it is ready, how far it is, how it ended.

One object per line, flushed at once. The launcher may be gone (killed, or its pipe closed): then the line
is dropped and stdout goes to ``os.devnull``, so that a vanished reader never turns into an error of the
process that is still flying and logging.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any, Mapping

__all__ = ["emit"]


def emit(event: Mapping[str, Any]) -> bool:
    """Print ``event`` as one JSON line; False if nobody reads stdout any more."""
    try:
        print(json.dumps(event), flush=True)
        return True
    except (BrokenPipeError, ValueError):  # ValueError: stdout already closed
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass
        return False
