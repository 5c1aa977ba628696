"""The built-in data: scenario sets, vehicle files and gains presets shipped inside the package.

Contract
--------
The repository's top-level ``scenarios/`` folder installs as the package ``sitl.builtin`` (see
``pyproject.toml``) and is read here, and only here, with :mod:`importlib.resources`: nothing resolves a
path relative to the source tree, so a wheel installed anywhere finds its data. Layout:
``<set>/<scenario>.yaml`` for the scenario sets (``paper``, ``examples``, ``link``), ``vehicles/<name>.yaml``
and ``gains/<controller>.yaml``.

Names and paths
---------------
Wherever a scenario (or, inside a scenario file, a vehicle file) is expected, the text is read so:

1. ``builtin:NAME`` is always a built-in name.
2. Text that ends in ``.yaml`` / ``.yml``, starts with ``/``, ``./``, ``../`` or ``~``, or is ``.`` or
   ``..``, is always a path (relative to the working folder; a vehicle path relative to its scenario's
   folder).
3. Other text (``paper``, ``paper/scenario1-nominal``, ``paper-quad``) is a path if that file or folder
   exists, a built-in name if there is one, and an error naming both when both exist, or when the
   text plus ``.yaml`` exists (the copy ``aismc-sitl init`` wrote, say): write ``./paper`` or
   ``paper/scenario1-nominal.yaml`` for the local one, ``builtin:paper`` for the built-in. Text that is
   neither is an error listing close built-in names.

Errors are :class:`sitl.errors.ScenarioError` with one line naming the text. No sockets, no processes.
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Iterable

import yaml

from .errors import ScenarioError

__all__ = [
    "BUILTIN_PACKAGE",
    "BUILTIN_PREFIX",
    "DEFAULT_VEHICLE",
    "Entry",
    "builtin_root",
    "gains_dir",
    "default_vehicle_path",
    "scenario_sets",
    "vehicle_names",
    "entries",
    "is_path_text",
    "resolve_scenario",
    "resolve_vehicle",
    "init_set",
]

BUILTIN_PACKAGE = "sitl.builtin"
BUILTIN_PREFIX = "builtin:"
#: The vehicle of a scenario that names none (the paper's Table I quadrotor).
DEFAULT_VEHICLE = "paper-quad"
_DATA_FOLDERS = ("vehicles", "gains")  # folders of the data package that hold no scenarios
_YAML_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True)
class Entry:
    """One built-in scenario set (``paper``) or scenario (``paper/scenario1-nominal``)."""

    name: str
    path: Path
    description: str


def builtin_root() -> Path:
    """The folder of the installed ``sitl.builtin`` data package.

    Raises :class:`ScenarioError` when the package is not on the file system (a zipped install), since
    scenario files name their vehicle by a relative path.
    """
    try:
        root = resources.files(BUILTIN_PACKAGE)
    except ModuleNotFoundError:  # a clone put on sys.path by hand: scenarios/ is not mapped to sitl.builtin
        raise ScenarioError(
            BUILTIN_PACKAGE, "", "the built-in data is not installed; install the package (in a clone: pip install -e .)"
        ) from None
    if not isinstance(root, Path):
        raise ScenarioError(BUILTIN_PACKAGE, "", f"the built-in data must be installed as files, found {root!r}")
    return root


def gains_dir() -> Path:
    """The folder of the built-in gains files, ``<controller>.yaml`` each."""
    return builtin_root() / "gains"


def default_vehicle_path() -> Path:
    """The built-in vehicle file a scenario gets when it names none (:data:`DEFAULT_VEHICLE`)."""
    return builtin_root() / "vehicles" / f"{DEFAULT_VEHICLE}.yaml"


def scenario_sets() -> dict[str, list[str]]:
    """``{set: [scenario, ...]}`` of the built-in scenarios, sorted, names without ``.yaml``."""
    root = builtin_root()
    sets = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in _DATA_FOLDERS):
        names = sorted(p.stem for p in folder.glob("*.yaml"))
        if names:
            sets[folder.name] = names
    return sets


def vehicle_names() -> list[str]:
    """The built-in vehicle files' names (``paper-quad``), for ``vehicle: NAME`` in a scenario."""
    return sorted(p.stem for p in (builtin_root() / "vehicles").glob("*.yaml"))


def _description(path: Path) -> str:
    """The ``description`` of a built-in YAML file, "" when it has none (our own files: plain safe_load)."""
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    return str(data.get("description", "")) if isinstance(data, dict) else ""


def entries() -> list[Entry]:
    """Every built-in set, then its scenarios, in listing order (``aismc-sitl scenarios``)."""
    sets = scenario_sets()
    return [Entry(name, path, f"{len(sets[name])} scenarios" if name in sets else _description(path))
            for name, path in _scenario_names().items()]


def _scenario_names() -> dict[str, Path]:
    """``{name: file or folder}`` of every built-in set and scenario, each set before its scenarios."""
    root = builtin_root()
    names: dict[str, Path] = {}
    for set_name, scenarios in scenario_sets().items():
        names[set_name] = root / set_name
        names.update({f"{set_name}/{n}": root / set_name / f"{n}.yaml" for n in scenarios})
    return names


def is_path_text(text: str) -> bool:
    """True when ``text`` is a path by its form alone (rule 2 of the module docstring)."""
    if text.startswith(BUILTIN_PREFIX):
        return False
    seps = ("/", os.sep) if os.altsep is None else ("/", os.sep, os.altsep)
    return (
        text.lower().endswith(_YAML_SUFFIXES)
        or text in (".", "..")
        or text.startswith(("~", *seps, *(f".{s}" for s in seps), *(f"..{s}" for s in seps)))
        or os.path.isabs(text)
    )


def _close(text: str, names: Iterable[str]) -> str:
    names = list(names)
    stem = text[len(BUILTIN_PREFIX):] if text.startswith(BUILTIN_PREFIX) else text
    for suffix in _YAML_SUFFIXES:
        stem = stem[: -len(suffix)] if stem.lower().endswith(suffix) else stem
    stem = stem[2:] if stem.startswith("./") else stem
    close = difflib.get_close_matches(stem, names, n=3, cutoff=0.5)
    tail = stem.rsplit("/", 1)[-1]
    close += [n for n in names if len(tail) >= 3 and tail in n and n not in close][: 3 - len(close)]
    return f"close built-in names: {', '.join(close)}" if close else ""


def _resolve(text: str, base_dir: Path, builtins: dict[str, Path], what: str, listing: str) -> Path:
    """The file or folder ``text`` stands for, by the rules of the module docstring."""
    try:
        return _lookup(text, base_dir, builtins, what, listing)
    except OSError as exc:  # e.g. ENAMETOOLONG, which Path.exists does not swallow
        raise ScenarioError(text[:80], "", f"cannot use this path: {exc.strerror or exc}") from None


def _lookup(text: str, base_dir: Path, builtins: dict[str, Path], what: str, listing: str) -> Path:
    if text.startswith(BUILTIN_PREFIX):
        name = text[len(BUILTIN_PREFIX):]
        if name in builtins:
            return builtins[name]
        hint = _close(name, builtins) or f"see {listing}"
        raise ScenarioError(text, "", f"no built-in {what} of that name ({hint})")
    local = Path(os.path.expanduser(text))
    local = local if local.is_absolute() else base_dir / local
    if is_path_text(text):
        if local.exists():
            return local
        hint = _close(text, builtins)
        raise ScenarioError(text, "", f"no such file or folder{f' ({hint})' if hint else ''}")
    exists = local.exists()
    twin = local.with_name(local.name + ".yaml")
    if text in builtins and (exists or twin.exists()):
        mine, spell = (local, f"./{text}") if exists else (twin, f"{text}.yaml")
        raise ScenarioError(
            text, "", f"both the {'folder' if mine.is_dir() else 'file'} {mine} and the built-in {what} {text!r}; "
            f"write {spell} for the local one or {BUILTIN_PREFIX}{text} for the built-in"
        )
    if exists:
        return local
    if text in builtins:
        return builtins[text]
    hint = _close(text, builtins) or f"see {listing}"
    raise ScenarioError(text, "", f"neither a file nor a built-in {what} ({hint})")


def resolve_scenario(text: str | os.PathLike[str], base_dir: str | os.PathLike[str] = ".") -> Path:
    """The scenario file or folder of scenarios ``text`` names: a path, a built-in scenario or a set.

    A :class:`pathlib.Path` (or other non-``str`` path) is always a path and returned as given.
    """
    if not isinstance(text, str):
        return Path(text)
    return _resolve(text, Path(base_dir), _scenario_names(), "scenario or set", "`aismc-sitl scenarios`")


def resolve_vehicle(text: str, base_dir: str | os.PathLike[str]) -> Path:
    """The vehicle file ``text`` names, from a scenario in ``base_dir``: a path there, or a built-in name."""
    root = builtin_root() / "vehicles"
    builtins = {name: root / f"{name}.yaml" for name in vehicle_names()}
    return _resolve(text, Path(base_dir), builtins, "vehicle", f"the built-in vehicles {', '.join(builtins)}")


def init_set(dest: str | os.PathLike[str], sets: Iterable[str] | None = None, force: bool = False) -> list[Path]:
    """Copy built-in scenario sets (default: all) into ``dest`` so that the copy runs from there.

    Writes ``dest/<set>/*.yaml``, ``dest/vehicles/`` and ``dest/gains/`` with the same layout as the
    built-in data, so the scenarios' relative vehicle paths hold, and adds ``gains_dir: ../gains`` to
    each copied scenario that has no ``gains_dir`` so that it reads the copied gains (also with
    ``--controller``). Refuses (:class:`ScenarioError`, nothing written) when a file to write exists,
    unless ``force``. Returns the files written.
    """
    root, dest = builtin_root(), Path(dest)
    known = scenario_sets()
    chosen = list(known) if sets is None else list(sets)
    for name in chosen:
        if name not in known:
            hint = _close(name, known) or f"the built-in sets are {', '.join(known)}"
            raise ScenarioError(name, "", f"no built-in scenario set of that name ({hint})")
    plan: list[tuple[Path, Path, bool]] = []  # (source, target, is a scenario)
    for name in chosen:
        plan += [(root / name / f"{n}.yaml", dest / name / f"{n}.yaml", True) for n in known[name]]
    for folder in _DATA_FOLDERS:
        plan += [(p, dest / folder / p.name, False) for p in sorted((root / folder).glob("*.yaml"))]
    existing = [t for _, t, _ in plan if t.exists()]
    if existing and not force:
        shown = ", ".join(str(t) for t in existing[:3]) + (f" and {len(existing) - 3} more" if len(existing) > 3 else "")
        raise ScenarioError(str(dest), "", f"would overwrite {shown}; use --force to overwrite")
    for source, target, is_scenario in plan:
        target.parent.mkdir(parents=True, exist_ok=True)
        text = source.read_text(encoding="utf-8")
        if is_scenario and not _has_key(text, "gains_dir"):
            text = text.rstrip("\n") + "\n\n# Added by aismc-sitl init: the gains presets copied beside this set.\ngains_dir: ../gains\n"
        target.write_text(text, encoding="utf-8")
    return [t for _, t, _ in plan]


def _has_key(text: str, key: str) -> bool:
    data = yaml.safe_load(text)
    return isinstance(data, dict) and key in data
