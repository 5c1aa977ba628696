"""The verdict table of docs/reproduction.md ("Verdicts: every controller on every shipped scenario") is
what the runs give: every cell is flown in process, as the table says, and must read the same, so the
published verdicts cannot drift from the code."""

import re
from pathlib import Path

import pytest

from aismc_sitl.api import run_scenario

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "reproduction.md"


def _table() -> tuple[list[str], list[tuple[str, list[str]]]]:
    text = DOC.read_text()
    section = text[text.index("## Verdicts: every controller on every shipped scenario"):]
    lines = [ln for ln in section.splitlines() if ln.startswith("|")]
    header = [c.strip().strip("`") for c in lines[0].strip("|").split("|")]
    rows = []
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if cells[0].startswith("**"):  # the totals row
            break
        rows.append((cells[0], cells[1:]))
    return header[1:], rows


CONTROLLERS, ROWS = _table()


def _cell(summary: dict) -> str:
    """What a cell says of a run: ``pass``, ``FAIL diverged``, or ``FAIL`` and the criterion broken first."""
    if summary["passed"]:
        return "pass"
    if summary["status"] == "diverged":
        return "FAIL diverged"
    return "FAIL " + summary["verdict_reason"].split(":", 1)[0].strip()


def test_the_table_covers_every_shipped_scenario_and_controller():
    from aismc_sitl.compare import DEFAULT_CONTROLLERS

    shipped = sorted(f"{p.parent.name}/{p.name}" for d in ("paper", "faults", "long", "noise", "uncertainty", "link",
                                                           "examples") for p in (REPO / "scenarios" / d).glob("*.yaml"))
    assert sorted(name for name, _ in ROWS) == shipped
    assert sorted(CONTROLLERS) == sorted(DEFAULT_CONTROLLERS)


@pytest.mark.slow
@pytest.mark.parametrize("name,cells", ROWS, ids=[name for name, _ in ROWS])
def test_every_cell_is_what_the_run_gives(name, cells):
    got = []
    for controller in CONTROLLERS:
        summary = run_scenario(REPO / "scenarios" / name, controller=controller, transport="inprocess").summary
        got.append(_cell(summary))
    want = [re.sub(r"\*\*|\(.*?\)", "", c).strip() for c in cells]  # bold and remarks are not the verdict
    assert dict(zip(CONTROLLERS, got)) == dict(zip(CONTROLLERS, want))
