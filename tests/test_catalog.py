"""The built-in data (sitl.catalog): what is listed, how a name is told from a path, ``init``, and that
nothing is read relative to the source tree."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from sitl import catalog
from aismc_sitl.cli import main
from aismc_sitl.compare import compare
from sitl.errors import ScenarioError
from sitl.runner import resolve_spec
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
MINIMAL = "name: mine\nduration_s: 0.2\ncontroller: {name: pid}\n"


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working folder: names resolve as a user's would there."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _names() -> list[str]:
    return [e.name for e in catalog.entries() if "/" in e.name]


# --------------------------------------------------------------------------------------------------
# What is built in


def test_every_committed_scenario_is_listed_by_name():
    committed = {f"{p.parent.name}/{p.stem}" for p in (REPO / "scenarios").glob("*/*.yaml")
                 if p.parent.name not in ("vehicles", "gains")}
    assert set(_names()) == committed
    assert {"paper", "examples", "link"} <= set(catalog.scenario_sets())
    assert catalog.vehicle_names() == sorted(p.stem for p in (REPO / "scenarios" / "vehicles").glob("*.yaml"))


def test_every_builtin_loads_by_name_from_an_empty_folder(in_tmp):
    for name in _names():
        spec = load_scenario(name)
        assert spec.source == name
        assert catalog.builtin_root() in catalog.resolve_scenario(name).parents


def test_listing_gives_each_scenario_its_description(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(catalog.entries())
    nominal = next(line for line in lines if line.split()[0] == "paper/scenario1-nominal")
    data = yaml.safe_load((REPO / "scenarios/paper/scenario1-nominal.yaml").read_text())
    assert nominal.startswith("  ") and nominal.rstrip().endswith(data["description"])
    assert any(line.split() == ["paper", "3", "scenarios"] for line in lines)


# --------------------------------------------------------------------------------------------------
# Names and paths


@pytest.mark.parametrize("text", ["a.yaml", "a.YML", "./a", "../a", "/a", "~/a", ".", "..", "sub/a.yaml"])
def test_path_forms(text):
    assert catalog.is_path_text(text)


@pytest.mark.parametrize("text", ["paper", "paper/scenario1-nominal", "paper-quad", "builtin:paper", "builtin:x.yaml"])
def test_name_forms(text):
    assert not catalog.is_path_text(text)


def test_builtin_set_and_scenario_by_name(in_tmp):
    assert catalog.resolve_scenario("paper") == catalog.builtin_root() / "paper"
    assert catalog.resolve_scenario("builtin:paper/scenario1-nominal").name == "scenario1-nominal.yaml"


def test_an_existing_local_path_is_a_path(in_tmp):
    (in_tmp / "mine").mkdir()
    assert catalog.resolve_scenario("mine") == Path("mine")
    assert catalog.resolve_scenario(Path("paper")) == Path("paper")  # a Path is never a name


def test_local_folder_and_builtin_of_one_name_is_an_error_naming_both(in_tmp):
    (in_tmp / "paper").mkdir()
    with pytest.raises(ScenarioError, match=r"^paper: both the folder paper and the built-in .* write ./paper .* builtin:paper"):
        catalog.resolve_scenario("paper")
    assert catalog.resolve_scenario("./paper").resolve() == in_tmp / "paper"
    assert catalog.resolve_scenario("builtin:paper") == catalog.builtin_root() / "paper"


def test_a_local_copy_with_yaml_suffix_makes_the_bare_name_ambiguous(in_tmp):
    """After ``init`` and ``cd``, ``run paper/scenario1-nominal`` must not silently run the built-in."""
    (in_tmp / "paper").mkdir()
    (in_tmp / "paper" / "scenario1-nominal.yaml").write_text(MINIMAL)
    with pytest.raises(ScenarioError, match="write paper/scenario1-nominal.yaml for the local one"):
        load_scenario("paper/scenario1-nominal")
    assert load_scenario("paper/scenario1-nominal.yaml").name == "mine"


def test_neither_a_file_nor_a_name_lists_close_matches(in_tmp):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper/scenario1-nominl")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("paper/scenario1-nominl: neither a file nor a built-in scenario")
    assert "paper/scenario1-nominal" in message


def test_a_missing_yaml_path_names_the_builtin_it_resembles(in_tmp):
    with pytest.raises(ScenarioError, match=r"^paper/scenario1-nominal.yaml: no such file or folder .*paper/scenario1-nominal"):
        load_scenario("paper/scenario1-nominal.yaml")


def test_unknown_builtin_prefix_name(in_tmp):
    with pytest.raises(ScenarioError, match=r"^builtin:nope: no built-in scenario or set of that name"):
        catalog.resolve_scenario("builtin:nope")


def test_run_of_a_set_is_a_one_line_error(in_tmp, capsys):
    assert main(["run", "paper"]) == 2
    assert "paper: is a directory, expected a YAML file" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# A user's scenario naming built-in data, with its own paths relative to itself


def test_user_scenario_names_a_builtin_vehicle(tmp_path):
    (tmp_path / "s.yaml").write_text(MINIMAL + "vehicle: paper-quad\n")
    builtin = load_scenario(str(tmp_path / "s.yaml")).vehicle
    assert builtin == load_scenario("paper/scenario1-nominal").vehicle


def test_user_scenario_keeps_its_relative_vehicle_path(tmp_path, in_tmp):
    src = yaml.safe_load(catalog.default_vehicle_path().read_text())
    src["mass"]["value"] = 3.0
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "heavy.yaml").write_text(yaml.safe_dump(src))
    (tmp_path / "s.yaml").write_text(MINIMAL + "vehicle: v/heavy.yaml\n")
    assert load_scenario(str(tmp_path / "s.yaml")).vehicle.mass_kg == 3.0


def test_local_vehicle_file_shadowing_a_builtin_name_is_an_error(tmp_path):
    shutil.copy(catalog.default_vehicle_path(), tmp_path / "paper-quad.yaml")
    (tmp_path / "s.yaml").write_text(MINIMAL + "vehicle: paper-quad\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: vehicle: vehicle 'paper-quad': both the file .* builtin:paper-quad"):
        load_scenario(str(tmp_path / "s.yaml"))


def test_unknown_vehicle_name_lists_the_builtin_ones(tmp_path):
    (tmp_path / "s.yaml").write_text(MINIMAL + "vehicle: paper-qaud\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: vehicle: vehicle 'paper-qaud': neither a file .*paper-quad"):
        load_scenario(str(tmp_path / "s.yaml"))


def test_missing_gains_dir_names_the_field(tmp_path):
    (tmp_path / "s.yaml").write_text(MINIMAL + "gains_dir: nowhere\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: gains_dir: gains folder .*nowhere not found"):
        load_scenario(str(tmp_path / "s.yaml"))


# --------------------------------------------------------------------------------------------------
# init


def test_init_copies_a_set_that_runs_from_its_folder(tmp_path, in_tmp):
    written = catalog.init_set(tmp_path / "mine", ["paper"])
    assert {p.relative_to(tmp_path / "mine").parts[0] for p in written} == {"paper", "vehicles", "gains"}
    copies = sorted((tmp_path / "mine" / "paper").glob("*.yaml"))
    assert len(copies) == 3
    for p in copies:
        spec, builtin = load_scenario(str(p)), load_scenario(f"paper/{p.stem}")
        assert spec.gains_dir == str((tmp_path / "mine" / "gains").resolve())
        assert dataclasses.replace(spec, source=builtin.source, gains_dir=None) == builtin  # the same scenario


def test_init_copy_reads_its_own_gains_also_with_controller(tmp_path):
    catalog.init_set(tmp_path / "mine", ["paper"])
    gains = tmp_path / "mine" / "gains" / "pid.yaml"
    data = yaml.safe_load(gains.read_text())
    data["presets"]["paper"]["kp"] = [0.07, 0.07, 3.5]
    gains.write_text(yaml.safe_dump(data))
    copied = str(tmp_path / "mine" / "paper" / "scenario1-nominal.yaml")  # its own controller is aismc
    assert tuple(resolve_spec(copied, "pid", None, None).controller.gains["kp"]) == (0.07, 0.07, 3.5)
    assert tuple(resolve_spec("paper/scenario1-nominal", "pid", None, None).controller.gains["kp"]) == (0.05, 0.05, 3.0)


def test_init_refuses_to_overwrite_and_writes_nothing(tmp_path, capsys):
    target = tmp_path / "mine" / "paper" / "scenario1-nominal.yaml"
    target.parent.mkdir(parents=True)
    target.write_text("mine\n")
    assert main(["init", str(tmp_path / "mine"), "paper"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "would overwrite" in err and "--force" in err
    assert target.read_text() == "mine\n"
    assert sorted(p.name for p in (tmp_path / "mine").rglob("*") if p.is_file()) == ["scenario1-nominal.yaml"]
    assert main(["init", str(tmp_path / "mine"), "paper", "--force"]) == 0
    assert target.read_text() != "mine\n"


def test_init_unknown_set(tmp_path, capsys):
    assert main(["init", str(tmp_path / "x"), "papr"]) == 2
    assert "papr: no built-in scenario set of that name (close built-in names: paper)" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------------------------------
# compare --set, and nothing read from the source tree


def test_compare_applies_overrides_to_every_scenario(in_tmp):
    results = compare("paper", controllers=["pid"], transport="inprocess", overrides={"duration_s": 0.3})
    assert [r.spec.duration_s for r in results] == [0.3, 0.3, 0.3]


def test_compare_override_of_an_unknown_field_is_an_error(in_tmp):
    with pytest.raises(ScenarioError, match="nope"):
        compare("paper", controllers=["pid"], transport="inprocess", overrides={"nope": 1})


AUDIT = textwrap.dedent("""
    import json, sys
    watched = tuple(sys.argv[1:])  # the clone's package and data folders
    opened = []
    sys.addaudithook(lambda event, args: event == "open" and isinstance(args[0], str)
                     and args[0].startswith(watched) and opened.append(args[0]))
    import sitl, sitl.catalog as catalog
    from sitl.scenario import load_scenario, controller_spec
    names = [e.name for e in catalog.entries() if "/" in e.name]
    for name in names:
        load_scenario(name)
    from controller.registry import CONTROLLER_NAMES
    for ctrl in CONTROLLER_NAMES:
        controller_spec(ctrl)
    from aismc_sitl.compare import scenario_files
    assert len(scenario_files("paper")) == 3
    print(json.dumps({"sitl": sitl.__file__, "loaded": len(names), "opened": opened}))
""")


def test_nothing_is_read_relative_to_the_source_tree(tmp_path):
    """The packages laid out as a wheel installs them (scenarios/ as sitl/builtin), imported from there
    with the clone off sys.path: every built-in loads by name and no file of the clone is opened."""
    site = tmp_path / "site"
    for pkg in ("aismc_sitl", "sitl", "controller", "mavlink_bridge"):
        shutil.copytree(REPO / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "scenarios", site / "sitl" / "builtin", ignore=shutil.ignore_patterns("__pycache__"))
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    watched = [str(REPO / d) + os.sep for d in ("aismc_sitl", "sitl", "controller", "mavlink_bridge", "scenarios")]
    proc = subprocess.run([sys.executable, "-c", AUDIT, *watched], cwd=work, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert Path(report["sitl"]).parent == site / "sitl"
    assert report["loaded"] == len(_names())
    assert report["opened"] == []


def test_an_unusable_path_is_a_one_line_error(in_tmp):
    with pytest.raises(ScenarioError, match="cannot use this path"):
        load_scenario("x" * 5000)


def test_cli_compare_of_a_builtin_name_with_set(in_tmp, capsys):
    args = ["compare", "examples/quick", "--controllers", "pid", "--transport", "inprocess", "--no-plots", "--quiet",
            "--set", "duration_s=0.25", "--out", "cmp"]
    assert main(args) == 0
    summary = json.loads((in_tmp / "cmp" / "quick" / "pid" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["duration_s"] == 0.25
    assert main(args[:-4] + ["--set", "duratio_s=1"]) == 2
    assert "duratio_s" in capsys.readouterr().err
