"""The launcher's child processes: started by ``exec`` (a new Python) or by ``fork`` (a copy of this one).

Each child runs one ``aismc-sitl`` subcommand (``sim``, ``companion``, ``relay``) in a process of its own,
talking MAVLink over real sockets; its stdout (JSON event lines) is a pipe the launcher reads, its stderr a
file beside the logs. The two ways to start one differ only in what the new process costs:

* ``exec``: ``python -m aismc_sitl.cli ...`` (:class:`subprocess.Popen`). Every child imports numpy, pymavlink and
  the project again: about 0.3 s of CPU before its first message, which is most of a short sweep point.
* ``fork``: ``os.fork()`` and the subcommand's ``main(argv)`` in the copy, which has every module already imported
  (the launcher imports them). Only on Linux, and only from a process with a
  single thread (forking a process with other threads can copy a lock that one of them holds). The child
  gets fresh standard streams, default SIGINT/SIGTERM handlers and the launcher's environment, and ends
  with ``os._exit`` so that nothing of the parent's (atexit handlers, temporary folders) runs twice.

``auto`` is ``fork`` where it is safe and ``exec`` elsewhere. Either way the child dies with the launcher:
:func:`aismc_sitl.signals.die_with_parent` (``PR_SET_PDEATHSIG`` on Linux) sends it SIGTERM, which it
handles like Ctrl-C (logs closed), when the launcher is killed.
"""

from __future__ import annotations

import gc
import io
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping

from .signals import PARENT_PID_ENV, PR_SET_NAME, prctl

__all__ = ["Child", "ForkedProcess", "SPAWN_MODES", "resolve_spawn", "fork_is_safe", "STDERR_TAIL_LINES", "Main"]

# A subcommand's ``main(argv) -> exit code``: what a forked child runs (the caller passes it: this module
# imports no process of its own, so that the launcher, which imports the processes, sits above it).
Main = Callable[[list[str]], Any]

STDERR_TAIL_LINES = 15
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
SPAWN_MODES = ("auto", "fork", "exec")


def fork_is_safe() -> bool:
    """Linux, ``os.fork`` present, and this process runs one thread only."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


def resolve_spawn(mode: str) -> str:
    """``auto`` -> ``fork`` or ``exec``; ``fork`` where it is not safe is an error naming why."""
    if mode not in SPAWN_MODES:
        raise ValueError(f"spawn: expected one of {', '.join(SPAWN_MODES)}, got {mode!r}")
    if mode == "auto":
        return "fork" if fork_is_safe() else "exec"
    if mode == "fork" and not fork_is_safe():
        raise ValueError(f"spawn: fork needs Linux and a single-threaded launcher (threads here: {threading.active_count()})")
    return mode


class ForkedProcess:
    """The part of :class:`subprocess.Popen` the launcher uses, for a child made by ``os.fork``."""

    def __init__(self, argv: list[str], main: Main, stderr_fd: int, env: Mapping[str, str]):
        r, w = os.pipe()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()  # what is buffered here must not be written twice
            except (OSError, ValueError):
                pass
        # SIGINT and SIGTERM are held from before the fork until the child has its own handlers: one sent to
        # the new child in between must not meet a handler copied from the launcher (which may just note
        # it, and the note dies with the copy): it waits, and then stops the child as in a fresh process.
        held = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        # The child starts with every object of ours frozen (out of the garbage collector's reach): a
        # collection in the child would otherwise write to, and so copy, most of the pages it shares.
        gc.freeze()
        try:
            pid = os.fork()
            if pid == 0:  # the child: never returns
                os.close(r)
                _child_main(argv, main, w, stderr_fd, env, held)
        finally:
            gc.unfreeze()  # here, in the launcher: its objects are collectable again
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
        os.close(w)
        self.pid = pid
        self.args = argv
        self.returncode: int | None = None
        self.stdout = open(r, "rb", buffering=0)

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """The exit code; :class:`subprocess.TimeoutExpired` if the child is still running after ``timeout``."""
        if self.returncode is not None:
            return self.returncode
        if timeout is None:
            _, status = os.waitpid(self.pid, 0)
            self.returncode = os.waitstatus_to_exitcode(status)
            return self.returncode
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.005)
        return self.returncode  # type: ignore[return-value]

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _child_main(argv: list[str], main: Main, stdout_fd: int, stderr_fd: int, env: Mapping[str, str],
                mask: Any = frozenset()) -> None:
    """In the forked child: standard streams, signals and environment of a fresh process, then the command.

    ``mask``: the signal mask to restore once the default handlers are in place (SIGINT and SIGTERM were
    held across the fork: :class:`ForkedProcess`)."""
    code = 1
    try:
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(stdout_fd, 1)
        os.dup2(stderr_fd, 2)
        for fd in (devnull, stdout_fd):
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), line_buffering=True, write_through=True)
        # As an exec'd child gets them: a handled signal back at its default, an ignored one left ignored
        # (a launcher started in the background by a shell without job control ignores SIGINT; a forked
        # child dying of a group's SIGINT that the launcher ignores would be reported as a crash).
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        if signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.set_wakeup_fd(-1)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a stop held since the fork is acted on now
        prctl(PR_SET_NAME, f"aismc-{argv[0]}".encode()[:15])  # what ps, top and pgrep show
        os.environ.clear()
        os.environ.update(env)
        result = main(argv[1:])
        code = result if isinstance(result, int) else 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # noqa: BLE001 - the child reports everything on its stderr and exits
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


class Child:
    """One child process: its stdout read line by line (JSON events), its stderr kept in a file.

    ``argv`` is the command line of an ``exec`` child (``python -m aismc_sitl.cli SUBCOMMAND ...``); a ``fork``
    child runs the same command in the copy: ``main(argv[4:])``, ``main`` being that subcommand's.
    """

    def __init__(self, name: str, argv: list[str], stderr_path: Path, env: Mapping[str, str], spawn: str = "exec",
                 main: Main | None = None):
        self.name = name
        self.argv = argv
        self.stderr_path = stderr_path
        self.spawn = spawn
        self._stderr = open(stderr_path, "w")
        env = {**env, PARENT_PID_ENV: str(os.getpid())}
        if spawn == "fork":
            if main is None:
                raise ValueError(f"{name}: a forked child needs its subcommand's main")
            self.proc: Any = ForkedProcess(argv[3:], main, self._stderr.fileno(), env)
        else:
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._stderr, env=dict(env), text=False
            )
        self.pid: int = self.proc.pid
        self._buf = b""
        self.events: list[dict[str, Any]] = []

    def read_events(self, timeout_s: float) -> list[dict[str, Any]]:
        """JSON lines the child printed within ``timeout_s`` (non-JSON lines are ignored)."""
        out = []
        fd = self.proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
        if ready:
            chunk = os.read(fd, 65536)
            self._buf += chunk
            *lines, self._buf = self._buf.split(b"\n")
            for line in lines:
                try:
                    event = json.loads(line)
                except ValueError:
                    continue
                if isinstance(event, dict):
                    out.append(event)
        self.events.extend(out)
        return out

    def poll(self) -> int | None:
        return self.proc.poll()

    def stderr_tail(self) -> str:
        self._stderr.flush()
        try:
            lines = self.stderr_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-STDERR_TAIL_LINES:])

    def describe_exit(self) -> str:
        code = self.proc.returncode
        if code is None:
            return f"{self.name} is still running"
        how = f"killed by signal {-code} ({signal.Signals(-code).name})" if code < 0 else f"exit status {code}"
        tail = self.stderr_tail()
        return f"{self.name} ({' '.join(self.argv[2:4])}) ended with {how}" + (f"; last stderr lines:\n{tail}" if tail else "")

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``; never leaves the process behind."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._stderr.close()
        if self.proc.stdout:
            self.proc.stdout.close()
