"""The launcher's child processes (aismc_sitl/children.py): fork and exec start the same loop; none outlives the launcher."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from aismc_sitl import run_scenario
from aismc_sitl.children import fork_is_safe, resolve_spawn

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "scenarios" / "examples" / "quick.yaml"
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork children and PR_SET_PDEATHSIG: Linux")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0): it is dead for our purpose.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return True


@linux_only
def test_fork_and_exec_children_give_the_same_run_bit_for_bit(tmp_path):
    runs = {}
    for spawn in ("fork", "exec"):
        out = tmp_path / spawn
        r = run_scenario(QUICK, controller="aismc:robust", transport="mavlink", out_dir=out, spawn=spawn,
                         overrides={"duration_s": 1.0, "link.both.latency_s": 0.01, "link.both.loss.kind": "bernoulli",
                                    "link.both.loss.rate": 0.1})
        assert r.summary["spawn"] == spawn
        procs = json.loads((out / "processes.json").read_text())
        assert {c["name"] for c in procs["children"]} == {"flight model", "companion"}
        assert all(c["spawn"] == spawn for c in procs["children"])
        runs[spawn] = (out / "timeseries.csv").read_bytes()
    assert runs["fork"] == runs["exec"]


def test_spawn_modes_are_checked():
    with pytest.raises(ValueError, match="spawn: expected one of auto, fork, exec"):
        resolve_spawn("vfork")
    assert resolve_spawn("exec") == "exec"
    assert resolve_spawn("auto") == ("fork" if fork_is_safe() else "exec")


@linux_only
def test_fork_is_refused_from_a_launcher_with_threads():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        with pytest.raises(ValueError, match="single-threaded"):
            resolve_spawn("fork")
        assert resolve_spawn("auto") == "exec"
    finally:
        stop.set()
        t.join()


@linux_only
@pytest.mark.parametrize("spawn", ["fork", "exec"])
def test_no_child_outlives_a_killed_launcher(tmp_path, spawn):
    """SIGKILL the launcher mid-run: its children get SIGTERM (PR_SET_PDEATHSIG), stop cleanly and leave
    their logs complete to the last line."""
    out = tmp_path / "run"
    code = (f"from aismc_sitl import run_scenario; run_scenario({str(QUICK)!r}, transport='mavlink', clock='realtime', "
            f"out_dir={str(out)!r}, spawn={spawn!r})")
    launcher = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    rows = 0
    while rows < 60 and time.monotonic() < deadline and launcher.poll() is None:
        time.sleep(0.1)
        csv = out / "vehicle.csv"
        rows = len(csv.read_text().splitlines()) if csv.exists() else 0
    assert rows >= 60, launcher.stderr.read() if launcher.poll() is not None else "the loop never got going"
    pids = [c["pid"] for c in json.loads((out / "processes.json").read_text())["children"]]
    assert all(_alive(p) for p in pids)
    launcher.kill()
    launcher.wait(10)
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids), "a child outlived the launcher"
    # Each child handled the SIGTERM as a stop: its summary says so, its CSV ends on a whole line.
    vsum = json.loads((out / "vehicle_summary.json").read_text())
    assert vsum["status"] == "stopped"
    text = (out / "vehicle.csv").read_text()
    assert text.endswith("\n")
    assert json.loads((out / "companion_summary.json").read_text())["exit"] == "terminated"


_DISPOSITION = r"""
import json, os, signal, sys
from aismc_sitl.children import ForkedProcess
signal.signal(signal.SIGINT, signal.SIG_IGN if sys.argv[1] == "ignored" else signal.default_int_handler)
def main(argv):
    h = signal.getsignal(signal.SIGINT)
    print(json.dumps({"sigint": "ignored" if h is signal.SIG_IGN else "default" if h is signal.default_int_handler else repr(h)}))
    return 0
p = ForkedProcess(["probe"], main, 2, dict(os.environ))
print(p.stdout.read().decode().strip())
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork")
@pytest.mark.parametrize("launcher", ["ignored", "default"])
def test_a_forked_child_keeps_sigint_as_an_execd_one_would(launcher):
    """An ignored SIGINT stays ignored in a forked child (a background launcher's children do not die of a
    group SIGINT their launcher ignores); a handled one is back at Python's default."""
    out = subprocess.run([sys.executable, "-c", _DISPOSITION, launcher], capture_output=True, text=True, timeout=60,
                         cwd=ROOT, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"sigint": launcher}
