"""Short coverage-guided runs of tests/atheris_harness.py, when atheris is installed (skipped otherwise).

atheris is not a test dependency: CI skips this file. Locally, ``pip install atheris`` and this runs each
target for ``RUNS`` inputs (libFuzzer ``-runs``, fixed ``-seed``); for a long session run the harness
directly (see its docstring). A crash makes the harness exit non-zero and prints the input.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris")

HARNESS = Path(__file__).resolve().parent / "atheris_harness.py"
RUNS = {"scenario": 2000, "endpoint": 3000}


@pytest.mark.parametrize("target", sorted(RUNS))
def test_atheris_target_runs_clean(target, tmp_path):
    """2,000 (scenario) and 3,000 (endpoint) coverage-guided inputs, none raising anything but ScenarioError / counting wrong."""
    proc = subprocess.run(
        [sys.executable, str(HARNESS), target, f"-runs={RUNS[target]}", "-seed=1", "-max_len=4096",
         f"-artifact_prefix={tmp_path}/"],
        capture_output=True, text=True, timeout=180,
    )
    tail = "\n".join(proc.stderr.splitlines()[-25:])
    print(f"\n[fuzz] atheris {target}: {RUNS[target]} inputs, rc {proc.returncode}")
    assert proc.returncode == 0, tail
    assert f"Done {RUNS[target]} runs" in proc.stderr, tail
