"""Stop on SIGTERM/SIGINT without losing data: a flag plus a wakeup descriptor for select().

Shared by the processes of the loop (flight model, companion, relay) and the launcher: their loops
block in ``select`` on their sockets, and ``fd`` becomes readable when a signal arrives, so they finish
the current step, write their logs and exit. :func:`die_with_parent` makes a launcher's child get SIGTERM when the launcher dies.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import socket
import sys
import threading
from typing import Any, Callable

__all__ = ["StopSignals", "die_with_parent", "prctl", "PARENT_PID_ENV"]

PARENT_PID_ENV = "AISMC_SITL_PARENT_PID"  # set by the launcher for its children
PR_SET_PDEATHSIG = 1  # linux/prctl.h
PR_SET_NAME = 15


def prctl(option: int, arg: Any) -> bool:
    """Linux ``prctl(option, arg)``; False where there is none or it fails."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(option, arg, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent() -> bool:
    """If the launcher started this process (``$AISMC_SITL_PARENT_PID``), have it get SIGTERM when the
    launcher dies, even by SIGKILL, so that no child is left behind; True if that is armed.

    Linux only (``prctl(PR_SET_PDEATHSIG)``); elsewhere False. If the launcher is already gone when this
    runs, SIGTERM is sent at once."""
    want = os.environ.get(PARENT_PID_ENV)
    if not want or not prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM)):
        return False
    if str(os.getppid()) != want:  # the launcher died before the prctl: nobody will send it
        os.kill(os.getpid(), signal.SIGTERM)
    return True


class StopSignals:
    """SIGTERM and SIGINT set ``received``: a request to stop, acted on by the loop that owns it.

    ``wakeup``: also wake the loop's ``select``/``poll`` (``signal.set_wakeup_fd``; ``fd`` is the
    descriptor to watch). ``over_defaults_only``: take a signal only where its handler is still the
    default (SIGINT's ``KeyboardInterrupt``, SIGTERM's immediate death), so a caller with handlers of its
    own, such as a sweep worker, keeps them. ``on_signal(signum)`` is called for the first signal (from the
    handler: keep it short, e.g. note an event). Only the main thread can own signal handlers; elsewhere
    this does nothing (and SIGINT stays a ``KeyboardInterrupt``). The one stop mechanism of the processes
    (flight model, companion, relay) and of the launcher.
    """

    def __init__(self, *, wakeup: bool = True, over_defaults_only: bool = False,
                 on_signal: Callable[[int], None] | None = None) -> None:
        self.received: int | None = None
        self.fd: int | None = None
        self._wakeup = wakeup
        self._over_defaults_only = over_defaults_only
        self._on_signal = on_signal
        self._old: dict[int, Any] = {}
        self._old_fd = -1
        self._pair: tuple[socket.socket, socket.socket] | None = None

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum, default in ((signal.SIGTERM, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            if not self._over_defaults_only or signal.getsignal(signum) is default:
                self._old[signum] = signal.signal(signum, self._handle)
        if self._wakeup:
            r, w = socket.socketpair()
            r.setblocking(False)
            w.setblocking(False)
            self._pair = (r, w)
            self._old_fd = signal.set_wakeup_fd(w.fileno())
            self.fd = r.fileno()
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is None:
            self.received = signum
            if self._on_signal is not None:
                self._on_signal(signum)

    def drain(self) -> None:
        if self._pair is not None:
            try:
                self._pair[0].recv(256)
            except BlockingIOError:
                pass

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._old.items():
            signal.signal(signum, handler)
        self._old.clear()
        if self._pair is None:
            return
        signal.set_wakeup_fd(self._old_fd)
        for s in self._pair:
            s.close()
        self._pair = None
