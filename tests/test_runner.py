"""The in-process loop: determinism, seeds, outputs that read back exactly, irregular control periods."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aismc_sitl import ExitStatus, run_scenario
from sitl.runner import read_timeseries, reference_signal, resolve_spec

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
NOISY = REPO / "scenarios" / "examples" / "noisy-hover-300s.yaml"


def test_same_seed_writes_identical_timeseries(tmp_path):
    over = {"duration_s": 5.0}
    run_scenario(NOISY, overrides=over, out_dir=tmp_path / "a")
    run_scenario(NOISY, overrides=over, out_dir=tmp_path / "b")
    assert (tmp_path / "a" / "timeseries.csv").read_bytes() == (tmp_path / "b" / "timeseries.csv").read_bytes()


def test_other_seed_changes_the_noisy_run():
    a = run_scenario(NOISY, overrides={"duration_s": 2.0})
    b = run_scenario(NOISY, overrides={"duration_s": 2.0}, seed=123)
    assert not np.array_equal(a.data["roll"], b.data["roll"])


def test_timeseries_csv_reads_back_bit_for_bit(tmp_path):
    result = run_scenario(QUICK, out_dir=tmp_path)
    back = read_timeseries(tmp_path / "timeseries.csv")
    assert list(back) == list(result.columns)
    for name in result.columns:
        np.testing.assert_array_equal(back[name], result.data[name])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == json.loads(json.dumps(result.summary))


def test_reference_in_timeseries_is_the_scenario_reference():
    result = run_scenario(QUICK)
    signal = reference_signal(result.spec)
    for k in (0, 57, len(result.t_s) - 1):
        t = result.t_s[k]
        assert result.data["roll_ref"][k] == signal.eval(t).roll.angle
        assert result.data["yaw_ref"][k] == signal.eval(t).yaw.angle


def test_control_rate_and_physics_substeps():
    """400 Hz control over 0.01 s physics: one sub-step per period; 50 Hz over 0.005 s: four."""
    for rate, dt in ((400.0, 0.0025), (50.0, 0.005)):
        result = run_scenario(QUICK, overrides={"control_rate_hz": rate, "physics_dt_s": dt, "duration_s": 2.0})
        assert result.status is ExitStatus.COMPLETED
        assert len(result.t_s) == int(2.0 * rate)
        np.testing.assert_allclose(np.diff(result.t_s), 1.0 / rate, rtol=1e-9)


def test_divergence_is_reported_and_data_up_to_it_kept():
    result = run_scenario(REPO / "scenarios/paper/scenario1-nominal.yaml", controller="aismc:printed")
    assert result.status is ExitStatus.DIVERGED
    assert result.summary["diverged"] is True and result.summary["status"] == "diverged"
    assert 0 < len(result.t_s) < 3000
    assert np.all(np.isfinite(result.data["roll"]))


def test_controller_override_replaces_the_whole_controller():
    spec = resolve_spec(QUICK, "pid", None, None)
    assert spec.controller.name == "pid" and "kp" in spec.controller.gains


def test_unknown_transport_is_refused():
    with pytest.raises(ValueError, match="transport"):
        run_scenario(QUICK, transport="carrier-pigeon")


def test_columns_from_flat_equals_columns_from_rows():
    from sitl.runner import columns_from_flat, columns_from_rows

    cols = ("a", "b", "c")
    rows = [(0.1 * i, -1.0 * i, 3.0) for i in range(7)]
    flat = [v for row in rows for v in row]
    a, b = columns_from_rows(cols, rows), columns_from_flat(cols, flat)
    for c in cols:
        np.testing.assert_array_equal(a[c], b[c])
    with pytest.raises(ValueError, match="whole rows"):
        columns_from_flat(cols, flat[:-1])


def test_gain_overrides_apply_on_top_of_the_chosen_preset_and_are_recorded(tmp_path):
    """``--controller aismc:robust --set controller.gains.K=5``: K is 5 in the run, and the summary says so."""
    res = run_scenario(REPO / "scenarios/paper/scenario1-nominal.yaml", controller="aismc:robust",
                       overrides={"controller.gains.K": 5.0, "duration_s": 0.5})
    assert res.spec.controller.label == "aismc:robust"
    assert res.spec.controller.gains["K"] == 5.0
    assert res.summary["gains"]["K"] == 5.0
    plain = run_scenario(REPO / "scenarios/paper/scenario1-nominal.yaml", controller="aismc:robust",
                         overrides={"duration_s": 0.5})
    assert plain.summary["gains"]["K"] != 5.0


@pytest.mark.parametrize("controller", ["aismc", "pid", "aismc:printed"])  # the last one diverges
def test_an_ideal_link_is_a_link_that_delays_nothing_the_loop_uses(controller):
    """One core, two command sources: the ideal-link run (wire rounding on) equals the run through the
    emulated link when only the HEARTBEAT is impaired, every column, the outcome and its message."""
    from dataclasses import replace

    from sitl.runner import run_inprocess

    spec = resolve_spec(QUICK, controller, None, None)
    link = replace(spec.link, down=spec.link.down.with_message("HEARTBEAT", latency_s=0.5))
    ideal = run_inprocess(spec, wire_rounding=True)
    linked = run_inprocess(replace(spec, link=link))
    assert linked.summary["transport"] == "inprocess+link" and ideal.summary["transport"] == "inprocess+wire"
    assert ideal.columns == linked.columns
    for c in ideal.columns:
        assert np.array_equal(ideal.data[c], linked.data[c]), c
    assert (ideal.status, ideal.message) == (linked.status, linked.message)
    assert np.all(ideal.data["stale_state"] == 0.0) and np.all(ideal.data["delivered"] == 1.0)
