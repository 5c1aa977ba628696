"""The architecture contract: the package layers import downward only (import-linter, pyproject.toml)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports() -> list[str]:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("import-linter is not installed: it is part of the test extra (pip install -e '.[test]')")
    return [exe, "--config", str(ROOT / "pyproject.toml")]


def test_the_layers_contract_is_kept() -> None:
    proc = subprocess.run(_lint_imports(), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout


def test_the_contract_catches_an_import_upward(tmp_path: Path) -> None:
    """A copy of the tree with one upward import (controller -> sitl) must break the contract."""
    for pkg in ("aismc_sitl", "sitl", "mavlink_bridge", "controller"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    bad = tmp_path / "controller" / "upward.py"
    bad.write_text("def f():\n    from sitl import runner  # upward\n    return runner\n")
    proc = subprocess.run(_lint_imports(), cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(tmp_path), "PATH": ""})
    assert proc.returncode != 0
    assert "BROKEN" in proc.stdout and "controller.upward" in proc.stdout
