"""Tests for the ``link`` scenario section: it loads, presets merge with overrides, bad values are named.

Merge order: the preset (default: ideal), then ``both``, then ``up`` / ``down``; ``jitter`` and ``loss``
merge key by key unless an overlay gives a new ``kind``; ``per_message`` entries start from their finished
direction. Every error names the field path (``link.down.loss.rate``) like every other section.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from mavlink_bridge.link import LINK_STREAMS, LinkDirection

from mavlink_bridge.link_spec import PRESETS, DirectionSpec, JitterSpec, LinkSpec, LossSpec, Outage
from sitl.errors import ScenarioError
from sitl.scenario import FrozenDict, link_from_mapping, load_scenario, scenario_from_mapping

MINIMAL: dict[str, Any] = {"name": "t", "controller": {"name": "pid"}}
LINK_FILES = sorted((Path(__file__).resolve().parents[1] / "scenarios" / "link").glob("*.yaml"))

# The example of the section's documentation.
EXAMPLE = """
name: t
controller: {name: pid}
link:
  preset: wifi
  both: {latency_s: 0.02}
  up:   {latency_s: 0.03, jitter: {kind: uniform, width_s: 0.005}, loss: {kind: bernoulli, rate: 0.1}}
  down:
    loss: {kind: gilbert_elliott, rate: 0.05, mean_burst: 4}
    outages: [{t_start_s: 10.0, t_end_s: 10.5}]
    per_message: {ATTITUDE_QUATERNION: {loss: {kind: bernoulli, rate: 0.5}}}
"""


def build(link: Any, overrides: dict[str, Any] | None = None) -> LinkSpec:
    data = dict(MINIMAL) if link is None else {**MINIMAL, "link": link}
    return scenario_from_mapping(data, "s.yaml", Path("."), overrides).link


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return path


def error(link: Any, overrides: dict[str, Any] | None = None) -> str:
    with pytest.raises(ScenarioError) as info:
        build(link, overrides)
    return str(info.value)


def assert_frozen(value: Any, where: str = "spec") -> None:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            assert_frozen(getattr(value, f.name), f"{where}.{f.name}")
    elif isinstance(value, dict):
        assert isinstance(value, FrozenDict), f"{where} is a {type(value).__name__}"
        for k, v in value.items():
            assert_frozen(v, f"{where}[{k!r}]")
    elif isinstance(value, (list, set)):
        raise AssertionError(f"{where} is a {type(value).__name__}")
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            assert_frozen(v, f"{where}[{i}]")


# --------------------------------------------------------------------------------------------------
# Loading


def test_no_link_section_is_the_ideal_link() -> None:
    assert build(None) == LinkSpec() and build(None).is_ideal
    assert build({}) == LinkSpec()


def test_the_documented_example_loads(tmp_path: Path) -> None:
    spec = load_scenario(write(tmp_path, EXAMPLE))
    wifi = PRESETS["wifi"]
    link = spec.link
    assert link.preset == "wifi"
    # up: its own latency wins over both's; a new jitter kind replaces the preset's model.
    assert link.up.latency_s == 0.03
    assert link.up.jitter == JitterSpec("uniform", width_s=0.005)
    assert link.up.loss == LossSpec("bernoulli", rate=0.1)
    # down: both's latency, the preset's jitter, its own loss and outage.
    assert link.down.latency_s == 0.02
    assert link.down.jitter == wifi.down.jitter
    assert link.down.loss == LossSpec("gilbert_elliott", rate=0.05, mean_burst=4.0)
    assert link.down.outages == (Outage(10.0, 10.5),)
    # per_message: the finished down direction with its own loss.
    entry = link.down.per_message["ATTITUDE_QUATERNION"]
    assert entry == dataclasses.replace(link.down, per_message=FrozenDict(), loss=LossSpec("bernoulli", rate=0.5))
    assert link.down.for_message("ATTITUDE") is link.down
    assert_frozen(spec)
    hash(spec)
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert copy.deepcopy(spec) == spec
    json.dumps(dataclasses.asdict(spec))
    LinkDirection(link.down, 3, stream=LINK_STREAMS["down"]).submit(0.0, b"x", "ATTITUDE_QUATERNION")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_preset_alone_is_the_preset(name: str) -> None:
    assert build({"preset": name}) == PRESETS[name]


@pytest.mark.parametrize("path", LINK_FILES, ids=[p.stem for p in LINK_FILES])
def test_committed_link_scenarios_load(path: Path) -> None:
    spec = load_scenario(path)
    assert spec.controller.label == "aismc:robust" and spec.duration_s == 30.0
    assert path.read_text().startswith("# "), "each file opens with a one-line comment saying what it tests"
    assert_frozen(spec)
    hash(spec)
    assert spec.link.is_ideal == (path.stem == "preset-ideal")
    if path.stem.startswith("preset-"):
        assert spec.link == PRESETS[path.stem.removeprefix("preset-")]


def test_committed_link_scenarios_cover_the_brief() -> None:
    stems = {p.stem for p in LINK_FILES}
    assert {"latency-20ms", "latency-80ms", "loss-10pct", "loss-30pct", "bursts-gilbert", "outage-0.5s"} <= stems
    assert {f"preset-{name}" for name in PRESETS} <= stems
    outage = load_scenario(next(p for p in LINK_FILES if p.stem == "outage-0.5s")).link
    assert outage.up.outages == outage.down.outages == (Outage(10.0, 10.5),)


# --------------------------------------------------------------------------------------------------
# Merge rules


def test_both_applies_to_each_direction_and_up_down_win() -> None:
    link = build({"both": {"latency_s": 0.02, "duplicate_p": 0.1}, "down": {"latency_s": 0.05}})
    assert (link.up.latency_s, link.down.latency_s) == (0.02, 0.05)
    assert link.up.duplicate_p == link.down.duplicate_p == 0.1


def test_jitter_and_loss_merge_key_by_key_without_a_kind() -> None:
    link = build({"preset": "telemetry-radio-57600", "down": {"loss": {"rate": 0.05}, "jitter": {"width_s": 0.03}}})
    radio = PRESETS["telemetry-radio-57600"].down
    assert link.down.loss == dataclasses.replace(radio.loss, rate=0.05)  # mean_burst kept
    assert link.down.jitter == JitterSpec("uniform", width_s=0.03)
    assert link.down.baud == 57600.0 and link.up == PRESETS["telemetry-radio-57600"].up


def test_baud_null_removes_a_presets_serial_line() -> None:
    link = build({"preset": "usb-serial-921600", "up": {"baud": None}})
    assert link.up.baud is None and link.down.baud == 921600.0


def test_per_message_in_both_reaches_both_directions() -> None:
    link = build({"both": {"latency_s": 0.01, "per_message": {"ATTITUDE": {"latency_s": 0.1}}}})
    for direction in (link.up, link.down):
        assert direction.per_message["ATTITUDE"] == DirectionSpec(latency_s=0.1)


# --------------------------------------------------------------------------------------------------
# Overrides (--set)


def test_overrides_on_a_scenario_without_link(scenarios_dir: Path) -> None:
    spec = load_scenario(scenarios_dir / "paper/scenario1-nominal.yaml", {"link.both.latency_s": 0.02})
    assert spec.link.up.latency_s == spec.link.down.latency_s == 0.02
    spec = load_scenario(
        scenarios_dir / "paper/scenario1-nominal.yaml",
        {"link.down.loss": {"kind": "bernoulli", "rate": 0.1}, "link.down.per_message.ATTITUDE.latency_s": 0.03},
    )
    assert spec.link.down.loss == LossSpec("bernoulli", rate=0.1)
    assert spec.link.down.per_message["ATTITUDE"].latency_s == 0.03
    assert spec.link.up.is_ideal


def test_override_of_a_files_link(tmp_path: Path) -> None:
    spec = load_scenario(write(tmp_path, EXAMPLE), {"link.down.loss.rate": 0.1, "link.preset": "cellular-lte"})
    assert spec.link.down.loss == LossSpec("gilbert_elliott", rate=0.1, mean_burst=4.0)
    assert spec.link.preset == "cellular-lte"
    assert spec.link.down.jitter == PRESETS["cellular-lte"].down.jitter


def test_override_error_says_it_came_from_the_override(scenarios_dir: Path) -> None:
    problem = "link.down.loss.rate: rate is not a parameter of loss kind 'none'"
    with pytest.raises(ScenarioError, match=re.escape(problem)):
        load_scenario(scenarios_dir / "paper/scenario1-nominal.yaml", {"link.down.loss.rate": 0.1})
    with pytest.raises(ScenarioError, match=r"link\.up\.latency_s: expected a number >= 0, got -1 \(set by override"):
        load_scenario(scenarios_dir / "paper/scenario1-nominal.yaml", {"link.up.latency_s": -1})
    with pytest.raises(ScenarioError, match=r"link\.up\.latency: override of an unknown key"):
        load_scenario(scenarios_dir / "paper/scenario1-nominal.yaml", {"link.up.latency": 1})


# --------------------------------------------------------------------------------------------------
# Bad values name their path

BAD = [
    ({"preset": "wfi"}, "link.preset", "unknown link preset 'wfi'"),
    ({"uplink": {}}, "link.uplink", "unknown key"),
    ({"up": {"latency_s": -0.01}}, "link.up.latency_s", "expected a number >= 0"),
    ({"both": {"latency_s": "20ms"}}, "link.both.latency_s", "expected a number >= 0"),
    ({"up": {"jitter": {"kind": "gaussian"}}}, "link.up.jitter.kind", "unknown jitter kind 'gaussian'"),
    ({"up": {"jitter": {"kind": "uniform", "width": 0.1}}}, "link.up.jitter.width", "unknown key"),
    ({"up": {"jitter": {"kind": "uniform", "std_s": 0.1}}}, "link.up.jitter.std_s", "not a parameter of jitter kind"),
    ({"up": {"jitter": {"kind": "truncated_normal", "mean_s": 0.01}}}, "link.up.jitter.std_s", "must be > 0"),
    ({"down": {"loss": {"kind": "bernoulli", "rate": 1.0}}}, "link.down.loss.rate", r"in \[0, 1\)"),
    ({"down": {"loss": {"kind": "gilbert_elliott", "rate": 0.1, "mean_burst": 0.5}}}, "link.down.loss.mean_burst",
     "expected a number >= 1"),
    ({"down": {"loss": {"kind": "gilbert_elliott", "rate": 0.9, "mean_burst": 2}}}, "link.down.loss.rate",
     "too high for mean_burst"),
    ({"both": {"loss": {"kind": "gilbert_elliott", "rate": 0.1, "mean_burst": 1}}, "down": {"loss": {"rate": 0.7}}},
     "link.down.loss.rate", "too high for mean_burst"),
    ({"down": {"outages": [{"t_start_s": 10.5, "t_end_s": 10.0}]}}, "link.down.outages[0].t_end_s",
     "must be > t_start_s"),
    ({"down": {"outages": [{"t_start_s": 10.5}]}}, "link.down.outages[0].t_end_s", "missing"),
    ({"up": {"baud": 0}}, "link.up.baud", "expected a number > 0"),
    ({"up": {"queue_limit": -1}}, "link.up.queue_limit", "expected an integer >= 0"),
    ({"up": {"duplicate_p": 2}}, "link.up.duplicate_p", r"in \[0, 1\]"),
    ({"up": {"reorder_p": 0.1}}, "link.up.reorder_delay_s", "must be > 0 when reorder_p > 0"),
    ({"up": {"in_order": "yes"}}, "link.up.in_order", "expected true or false"),
    ({"both": {"in_order": True, "jitter": {"kind": "pareto", "scale_s": 0.001, "shape": 0.9}}}, "link.both.in_order",
     "cannot be combined with pareto"),
    ({"down": {"per_message": {"ATTITUDE_QUATERNOIN": {}}}}, "link.down.per_message.ATTITUDE_QUATERNOIN",
     "did you mean ATTITUDE_QUATERNION"),
    ({"down": {"per_message": {"ATTITUDE": {"baud": 9600}}}}, "link.down.per_message.ATTITUDE.baud",
     "the serial line belongs to the whole direction: set baud on link.down"),
    ({"down": {"per_message": {"ATTITUDE": {"loss": {"kind": "bernoulli", "rate": 2}}}}},
     "link.down.per_message.ATTITUDE.loss.rate", r"in \[0, 1\)"),
    ({"down": {"per_message": ["ATTITUDE"]}}, "link.down.per_message", "expected a mapping of MAVLink message names"),
    ("wifi", "link", "expected a mapping with keys"),
]


@pytest.mark.parametrize(("link", "path", "problem"), BAD, ids=[b[1] + f"-{i}" for i, b in enumerate(BAD)])
def test_bad_values_name_the_field_path(link: Any, path: str, problem: str) -> None:
    message = error(link)
    assert re.match(rf"s\.yaml: {re.escape(path)}: .*{problem}", message), message


def test_error_in_a_file_names_the_file_and_path(tmp_path: Path) -> None:
    path = write(tmp_path, yaml.safe_dump({**MINIMAL, "link": {"down": {"loss": {"kind": "bernoulli", "rate": -1}}}}))
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(path))}: link\.down\.loss\.rate: expected a number in"):
        load_scenario(path)


def test_link_from_mapping_builds_a_section_alone() -> None:
    section = {"preset": "wifi", "down": {"latency_s": 0.01}}
    assert link_from_mapping(section, "l.yaml") == build(section)
    with pytest.raises(ScenarioError, match=r"^l\.yaml: up\.latency_s: expected a number >= 0"):
        link_from_mapping({"up": {"latency_s": -1}}, "l.yaml", path="")
