"""Bad input for the scenario loader (:func:`sitl.scenario.load_scenario`), found by hypothesis.

The contract under test (sitl/scenario.py, sitl/errors.py): whatever the bytes of a scenario file, the
loader either returns a :class:`~sitl.spec.ScenarioSpec` or raises :class:`~sitl.errors.ScenarioError`
whose message is ``<file>: <field path>: <what was expected>``, where ``<file>`` is the file at fault
(the scenario, or the vehicle or gains file it pulls in) and ``<field path>`` names a node of that
file's YAML (or a missing key of a mapping in it); a message with no field path is about the whole file:
malformed YAML with its line and column, bad UTF-8, a top level that is not a mapping. Never any other
exception, and never code run from a YAML tag (safe loader only).

Inputs:

* random documents: nested mappings / lists / scalars with schema keys, random keys, NaN, inf, huge and
  negative numbers; random YAML-token soup (tags, anchors, merge keys, flow and block syntax); raw bytes;
* mutations of every committed scenario (``scenarios/{paper,link,examples}/*.yaml``): deleted keys and
  list entries, wrong types, NaN / inf / huge / denormal / negative / zero numbers, numeric strings,
  unknown and renamed keys, then optionally truncated text or a value replaced by a YAML tag
  (``!!python/object/apply:os.system`` and friends, which must be refused without running anything);
* mutations of the vehicle and gains files a scenario reads, and random ``--set`` overrides;
* alias bombs ("billion laughs": nested anchors up to 12**12 leaves) in a gain, anywhere in the file, or
  as a ``--set`` value, with and without other overrides: refused at their line and column, in bounded
  CPU time. Every refusal is one line of readable length (quoted values are cut).

Budget: every hypothesis run is derandomized (same inputs on every run, CI reproducible), has no
deadline and no example database. Each test asserts how many inputs it tried (``MIN_TRIED``) and prints
it (``pytest -s``). Total: 2,180 inputs, ~15 s on an idle 2-core machine (~25 s when it is loaded).
"""

from __future__ import annotations

import ast
import copy
import math
import os
import re
import shutil
import time
from pathlib import Path
from typing import Any, Mapping

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl.errors import ScenarioError
from sitl.scenario import SCENARIO_KEYS, load_scenario, parse_override
from sitl.yaml_load import YAML_LIMITS, _StrictLoader
from sitl.spec import ScenarioSpec

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
REAL_FILES = sorted(
    p for sub in ("paper", "link", "examples") for p in (SCENARIOS / sub).glob("*.yaml")
)
VEHICLE_FILE = SCENARIOS / "vehicles" / "paper-quad.yaml"
GAINS_FILES = sorted((SCENARIOS / "gains").glob("*.yaml"))

#: Inputs each test must have tried (hypothesis stops early only if a strategy is exhausted).
MIN_TRIED = {
    "random_documents": 400,
    "token_soup": 300,
    "raw_bytes": 150,
    "scenario_mutations": 700,
    "vehicle_and_gains_mutations": 300,
    "overrides": 250,
    "alias_bombs": 80,
}

#: Longest ``problem`` part of a refusal: a quoted value is cut to a readable length (sitl.errors.clipped).
MAX_PROBLEM_CHARS = 400


def fuzz_settings(n: int) -> settings:
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,  # the same inputs on every run: CI is reproducible
        database=None,
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )


# --------------------------------------------------------------------------------------------------
# The oracle: what a refusal must look like


def _strict_load(text: str) -> Any:
    """The document as the project's loader parses it (``1e-3`` is a float there); raises YAMLError."""
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass (checked below)


def _render(key: Any, first: bool) -> str:
    """How sitl.scenario._join renders ``key`` after a path (``first``: at the start of the path)."""
    if isinstance(key, int) and not isinstance(key, bool):
        return f"[{key}]"
    key = "''" if key == "" else key
    return str(key) if first else f".{key}"


_MISSING_KEY = re.compile(r"\.?[A-Za-z_][A-Za-z0-9_]*")


def path_names_a_node(doc: Any, path: str, first: bool = True) -> bool:
    """True if ``path`` (as the loader renders it) names a node of ``doc``, or a missing schema-like key
    of a mapping in ``doc``. Keys may themselves contain dots or brackets: every split is tried."""
    if path == "":
        return True
    if isinstance(doc, Mapping):
        for key in doc:
            r = _render(key, first)
            if path.startswith(r):
                rest = path[len(r):]
                if (rest == "" or rest[0] in ".[") and path_names_a_node(doc[key], rest, False):
                    return True
        return _MISSING_KEY.fullmatch(path) is not None
    if isinstance(doc, (list, tuple)):
        m = re.match(r"\[(\d+)\]", path)
        return m is not None and int(m.group(1)) < len(doc) and path_names_a_node(doc[int(m.group(1))], path[m.end():], False)
    return False


_FILE_LEVEL = re.compile(
    r"(malformed|refused) YAML at line \d+, column \d+: |YAML refused at line \d+, column \d+: |not UTF-8 text|"
    r"expected a mapping|file not found|is a directory|file too large"
)


def doc_of(source: str, texts: Mapping[str, str]) -> tuple[bool, Any]:
    """(parsed, document) of the file named ``source`` in a message: ``texts`` if we wrote it, else disk."""
    if source in texts:
        text = texts[source]
    else:
        file = Path(source) if Path(source).is_absolute() else Path.cwd() / source
        assert file.is_file(), f"the message names {source!r}, which is not a file"
        text = file.read_text(encoding="utf-8", errors="replace")
    try:
        return True, _strict_load(text)
    except yaml.YAMLError:
        return False, None


def check_outcome(call, texts: Mapping[str, str]) -> str:
    """Run ``call()``; it must return a ScenarioSpec or raise a well-formed ScenarioError. Returns "ok"/"refused".

    ``texts``: source name -> text of the files this input wrote (the others are read from disk)."""
    try:
        spec = call()
    except ScenarioError as exc:
        return check_refusal(exc, texts)
    assert isinstance(spec, ScenarioSpec)
    hash(spec)  # frozen all the way down
    return "ok"


def _escaped(text: str) -> str:
    """How a message shows ``text``: every non-printable character (a key ``"\\n"``) escaped, so it stays one line."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def check_refusal(exc: ScenarioError, texts: Mapping[str, str]) -> str:
    """Assert ``exc`` names its file and a field of it (or is a file-level problem); returns "refused"."""
    msg = str(exc)
    where = f"{exc.source}: {exc.path}: " if exc.path else f"{exc.source}: "
    assert msg.startswith(_escaped(where)), msg
    assert "\n" not in msg and len(exc.problem) <= MAX_PROBLEM_CHARS, f"{len(msg)} characters: {msg[:300]!r}"
    assert exc.source, msg
    parsed, doc = doc_of(exc.source, texts)
    if not exc.path:
        assert _FILE_LEVEL.match(exc.problem), f"no field path and not a file-level problem: {msg}"
        if not parsed:
            assert exc.problem.startswith(("malformed YAML at line", "YAML refused at line")), msg
        return "refused"
    assert parsed, f"the file does not parse, but the message names a field: {msg}"
    assert path_names_a_node(doc, exc.path), f"{exc.path!r} names no node of {exc.source}: {msg}"
    return "refused"


# --------------------------------------------------------------------------------------------------
# Strategies

def _schema_keys() -> list[str]:
    """Every key the schema knows (top level and nested), so random documents reach deep validation."""
    from sitl.schema import Record, Tagged

    keys: set[str] = set()

    def walk(node: Any, depth: int = 0) -> None:
        if depth > 6:
            return
        if isinstance(node, Record):
            for k, sub in node.fields.items():
                keys.add(k)
                walk(sub, depth + 1)
        elif isinstance(node, Tagged):
            keys.add(node.tag)
            keys.update(node.variants)
            for v in node.variants.values():
                walk(v, depth + 1)
        for attr in ("item",):
            if hasattr(node, attr):
                walk(getattr(node, attr), depth + 1)

    for k, node in SCENARIO_KEYS.items():
        keys.add(k)
        walk(node)
    keys.update(["value", "unit", "presets", "mass", "gains", "name", "preset", "ATTITUDE", "smooth_step", "sine"])
    return sorted(keys)


SCHEMA_KEYS = _schema_keys()

BAD_NUMBERS = st.sampled_from([
    math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2e-308, 0.0, -0.0, -1.0, -1, 0,
    10**400, -(10**400), 2**63, 2**64 + 1, 1e-320, 1e16 + 1, 3.0, True, False,
])
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=-(10**500), max_value=10**500),
    st.floats(allow_nan=True, allow_infinity=True), BAD_NUMBERS,
    st.text(max_size=20), st.sampled_from(["", " ", "1.0", "1e-3", "nan", ".inf", "pid", "aismc", "paper",
                                           "lockstep", "ideal", "wifi", "../vehicles/paper-quad.yaml", "~", "yes"]),
)
KEYS = st.one_of(st.sampled_from(SCHEMA_KEYS), st.text(max_size=12), st.integers(-3, 3), st.booleans(), st.none())


def documents(max_leaves: int = 25) -> st.SearchStrategy[Any]:
    return st.recursive(
        SCALARS,
        lambda children: st.one_of(
            st.lists(children, max_size=4),
            st.dictionaries(KEYS, children, max_size=5),
        ),
        max_leaves=max_leaves,
    )


TOP_LEVEL = st.dictionaries(st.sampled_from(sorted(SCENARIO_KEYS)) | KEYS, documents(12), max_size=8)
# A valid skeleton plus random sections: the validation of each section is reached, not just "name missing".
SKELETON = st.builds(
    lambda sections, controller: {"name": "t", "controller": controller, **sections},
    st.dictionaries(st.sampled_from(sorted(set(SCENARIO_KEYS) - {"name", "controller"})), documents(12), max_size=4),
    st.sampled_from([{"name": "pid"}, {"name": "aismc", "preset": "robust"}, {"name": "smc"}])
    | st.fixed_dictionaries({"name": st.sampled_from(["pid", "aismc", "smc"]),
                             "gains": st.dictionaries(st.sampled_from(SCHEMA_KEYS) | st.sampled_from(
                                 ["kp", "ki", "kd", "K", "C", "K1", "K2", "integral_limit"]), SCALARS, max_size=3)}),
)

TAGS = [
    '!!python/object/apply:os.system ["touch {canary}"]',
    '!!python/object/apply:builtins.exec ["open(\'{canary}\', \'w\').close()"]',
    "!!python/name:os.system",
    "!!python/object:argparse.Namespace {{a: 1}}",
    "!!python/tuple [1, 2, 3]",
    "!!python/module:os",
    "!!binary aGVsbG8=",
    "!!set {{a, b}}",
    "!!timestamp 2001-12-14t21:59:43.10-05:00",
    "!!omap [{{a: 1}}, {{b: 2}}]",
    "!!float nan",
    "!!int 0x7fffffffffffffffffff",
    "!!str 1.0",
    "!custom {{x: 1}}",
    "!<tag:example.com,2000:app/foo> bar",
]
CANARY = "@CANARY@"
TOKENS = st.sampled_from([
    "{", "}", "[", "]", ": ", ":", ", ", "- ", "\n", "\n  ", "\n    ", "  ", "\t", "? ", "'", '"', "#", "---\n",
    "...\n", "%YAML 1.1\n", "%TAG ! tag:x,2000:\n", "&a ", "*a", "<<: ", "|\n  ", ">\n  ", "~", "null", "true",
    ".nan", ".inf", "-.inf", "1e-3", "1e400", "1" + "0" * 400, "-1", "0", "0x1F", "0o17", "1_000", "12:30:00",
    "\\x00", "\x00", "\x07", "\ufeff", "\u2028", "\x85", "é", *SCHEMA_KEYS[:40],
    *(t.format(canary=CANARY) for t in TAGS),  # the test puts its own canary path in place of CANARY
]) | st.text(max_size=6)


# --------------------------------------------------------------------------------------------------
# Files


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """A copy of scenarios/ (so relative vehicle paths resolve) to write mutated files into."""
    root = tmp_path_factory.mktemp("fuzz") / "scenarios"
    shutil.copytree(SCENARIOS, root)
    return root


def _dump(doc: Any) -> str:
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=100)


def _write(path: Path, text: str) -> str:
    path.write_text(text, encoding="utf-8")
    return str(path)


class Tally:
    """Inputs tried and outcomes, printed at the end of a test (``pytest -s`` shows it)."""

    def __init__(self, name: str):
        self.name = name
        self.counts = {"ok": 0, "refused": 0}

    def add(self, outcome: str) -> None:
        self.counts[outcome] += 1

    @property
    def tried(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        print(f"\n[fuzz] {self.name}: {self.tried} inputs {self.counts}")
        assert self.tried >= MIN_TRIED[self.name], (self.tried, MIN_TRIED[self.name])
        assert self.counts["refused"] > 0


# --------------------------------------------------------------------------------------------------
# Random documents


@pytest.mark.slow
def test_random_documents(tree: Path) -> None:
    """400 random YAML documents (random nesting, schema and random keys, hostile scalars)."""
    tally = Tally("random_documents")
    target = tree / "examples" / "fuzz-random.yaml"

    @fuzz_settings(MIN_TRIED["random_documents"])
    @given(doc=st.one_of(SKELETON, TOP_LEVEL, documents()), flow=st.booleans())
    def run(doc: Any, flow: bool) -> None:
        text = yaml.safe_dump(doc, default_flow_style=flow, allow_unicode=True)
        source = _write(target, text)
        tally.add(check_outcome(lambda: load_scenario(source), {source: text}))

    run()
    tally.close()


def test_yaml_token_soup(tree: Path) -> None:
    """300 texts of random YAML tokens: syntax errors, tags, anchors, merge keys, control characters."""
    tally = Tally("token_soup")
    target = tree / "examples" / "fuzz-soup.yaml"

    @fuzz_settings(MIN_TRIED["token_soup"])
    @given(prefix=st.sampled_from(["", "name: t\ncontroller: {name: pid}\n", "name: t\ncontroller:\n  "]),
           tokens=st.lists(TOKENS, max_size=30))
    def run(prefix: str, tokens: list[str]) -> None:
        text = (prefix + "".join(tokens)).replace(CANARY, str(canary))
        source = _write(target, text)
        tally.add(check_outcome(lambda: load_scenario(source), {source: text}))

    canary = tree / "canary-soup"  # a writable place: a tag that ran code would create it
    run()
    tally.close()
    assert not canary.exists(), "a YAML tag ran code"


def test_the_canary_catches_a_tag_that_runs_code(tmp_path: Path) -> None:
    """The canary check of the fuzz suites can fail: the payload of the tags, run as code (what an unsafe
    loader would do), creates the canary, and the project's loader refuses the tag without creating it."""
    canary = tmp_path / "canary"
    tag = TAGS[1].format(canary=canary)  # !!python/object/apply:builtins.exec ["open(canary, 'w').close()"]
    exec(yaml.safe_load(tag.split(" ", 1)[1])[0])  # noqa: S102 - our own payload, as an unsafe loader runs it
    assert canary.exists()
    canary.unlink()
    with pytest.raises(ScenarioError):
        load_scenario(_write(tmp_path / "s.yaml", f"name: t\ncontroller: {{name: pid}}\nseed: {TAGS[1].format(canary=canary)}\n"))
    assert not canary.exists()


def test_raw_bytes(tree: Path) -> None:
    """150 files of raw bytes (bad UTF-8, NUL, BOMs) and byte-level corruptions of a real scenario."""
    tally = Tally("raw_bytes")
    target = tree / "examples" / "fuzz-bytes.yaml"
    quick = (SCENARIOS / "examples" / "quick.yaml").read_bytes()

    @fuzz_settings(MIN_TRIED["raw_bytes"])
    @given(data=st.one_of(
        st.binary(max_size=200),
        st.tuples(st.integers(0, len(quick)), st.binary(min_size=1, max_size=4)).map(
            lambda t: quick[: t[0]] + t[1] + quick[t[0] + len(t[1]):]),
    ))
    def run(data: bytes) -> None:
        target.write_bytes(data)
        source = str(target)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = None
        texts = {} if text is None else {source: text}
        outcome = check_outcome(lambda: load_scenario(source), texts) if text is not None else None
        if text is None:  # not UTF-8: a file-level refusal naming the byte
            with pytest.raises(ScenarioError, match=r": not UTF-8 text \(.* at byte \d+\)$") as info:
                load_scenario(source)
            assert info.value.source == source and info.value.path == ""
            outcome = "refused"
        tally.add(outcome)

    run()
    tally.close()


# --------------------------------------------------------------------------------------------------
# Mutations of the committed files


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every node's key path in ``doc`` (the root included)."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _rendered(path: tuple) -> str:
    """A key path as an override names it: ``faults[0].loss``."""
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


TAG_MARKER = "zz-fuzz-tag-marker-zz"


@st.composite
def mutation(draw, doc: Any) -> tuple[Any, list[str]]:
    """``doc`` (a deep copy) with 1 to 3 random mutations; returns it and what was done (for the report)."""
    doc = copy.deepcopy(doc)
    done = []
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        node = _get(doc, path)
        parent = _get(doc, path[:-1]) if path else None
        op = draw(st.sampled_from(["delete", "replace", "bad_number", "numeric_string", "unknown_key",
                                   "rename", "wrap", "tag"]))
        if op == "delete" and path:
            del parent[path[-1]]
        elif op == "replace" and path:
            parent[path[-1]] = draw(documents(6))
        elif op == "bad_number" and path:
            parent[path[-1]] = draw(BAD_NUMBERS)
        elif op == "numeric_string" and path and isinstance(node, (int, float)) and not isinstance(node, bool):
            parent[path[-1]] = draw(st.sampled_from([repr(node), str(node) + " ", f"{node} rad", "", "NaN"]))
        elif op == "unknown_key" and isinstance(node, dict):
            node[draw(KEYS)] = draw(SCALARS)
        elif op == "rename" and path and isinstance(parent, dict):
            key = path[-1]
            new = draw(st.sampled_from([f"{key}_", str(key).upper(), str(key)[:-1] or "x", f" {key}"]))
            parent[new] = parent.pop(key)
        elif op == "wrap" and path:
            parent[path[-1]] = draw(st.sampled_from([[node], {"value": node}]))
        elif op == "tag" and path:
            parent[path[-1]] = TAG_MARKER
        else:
            continue
        done.append(f"{op} {'.'.join(map(str, path))}")
    return doc, done


def _finish_text(draw, doc: Any, canary: Path) -> str:
    """Dump ``doc``, put a YAML tag where the marker is, and maybe truncate the text."""
    text = _dump(doc)
    while TAG_MARKER in text:
        text = text.replace(TAG_MARKER, draw(st.sampled_from(TAGS)).format(canary=canary), 1)
    if draw(st.integers(0, 4)) == 0:
        text = text[: draw(st.integers(0, len(text)))]
    return text


REAL_DOCS = {p: yaml.safe_load(p.read_text()) for p in REAL_FILES}


@pytest.mark.slow
def test_mutated_scenarios(tree: Path) -> None:
    """700 mutations of the 16 committed scenario files (paper, link, examples)."""
    tally = Tally("scenario_mutations")
    canary = tree / "canary"

    @fuzz_settings(MIN_TRIED["scenario_mutations"])
    @given(st.data())
    def run(data) -> None:
        original = data.draw(st.sampled_from(REAL_FILES))
        doc, _ = data.draw(mutation(REAL_DOCS[original]))
        text = _finish_text(data.draw, doc, canary)
        source = _write(tree / original.parent.name / f"fuzz-{original.name}", text)
        tally.add(check_outcome(lambda: load_scenario(source), {source: text}))

    run()
    tally.close()
    assert not canary.exists(), "a YAML tag ran code"


@pytest.mark.slow
def test_mutated_vehicle_and_gains_files(tree: Path) -> None:
    """300 mutations of the vehicle file and of a gains file, read through a valid scenario."""
    tally = Tally("vehicle_and_gains_mutations")
    canary = tree / "canary-vg"
    vehicle_doc = yaml.safe_load(VEHICLE_FILE.read_text())
    gains_docs = {p.stem: yaml.safe_load(p.read_text()) for p in GAINS_FILES}
    gains_dir = tree / "gains-fuzz"
    gains_dir.mkdir(exist_ok=True)

    @fuzz_settings(MIN_TRIED["vehicle_and_gains_mutations"])
    @given(st.data())
    def run(data) -> None:
        for p in GAINS_FILES:
            shutil.copy(p, gains_dir / p.name)
        texts: dict[str, str] = {}
        controller = data.draw(st.sampled_from(sorted(gains_docs)))
        scenario = {"name": "t", "vehicle": "../vehicles/fuzz-quad.yaml", "controller": {"name": controller}}
        if data.draw(st.booleans()):
            doc, _ = data.draw(mutation(vehicle_doc))
            vtext = _finish_text(data.draw, doc, canary)
        else:
            vtext = VEHICLE_FILE.read_text()
            doc, _ = data.draw(mutation(gains_docs[controller]))
            gtext = _finish_text(data.draw, doc, canary)
            gfile = gains_dir / f"{controller}.yaml"
            texts[str(gfile)] = gtext
            gfile.write_text(gtext, encoding="utf-8")
        vfile = tree / "vehicles" / "fuzz-quad.yaml"
        vfile.write_text(vtext, encoding="utf-8")
        texts[str(vfile)] = vtext
        text = _dump(scenario)
        source = _write(tree / "examples" / "fuzz-vg.yaml", text)
        texts[source] = text
        # The loader names other files as they are shown (relative to the working directory when below it).
        for name, t in list(texts.items()):
            try:
                texts[str(Path(name).resolve().relative_to(Path.cwd().resolve()))] = t
            except ValueError:
                pass
        tally.add(check_outcome(lambda: load_scenario(source, gains_dir=gains_dir), texts))

    run()
    tally.close()
    assert not canary.exists(), "a YAML tag ran code"


def test_random_overrides() -> None:
    """250 random ``--set PATH=VALUE`` overrides on the committed scenarios: refused with the path named."""
    tally = Tally("overrides")
    segment = st.one_of(st.sampled_from(SCHEMA_KEYS), st.text(min_size=1, max_size=6), st.integers(0, 4).map(lambda i: f"[{i}]"))
    random_path = st.lists(segment, min_size=1, max_size=5).map(lambda parts: ".".join(parts).replace(".[", "["))
    existing = {p: sorted({_rendered(path) for path in _paths(REAL_DOCS[p]) if path}) for p in REAL_FILES}
    value_text = st.one_of(TOKENS, st.text(max_size=10), SCALARS.map(lambda v: yaml.safe_dump(v).removesuffix("\n...\n")))

    @fuzz_settings(MIN_TRIED["overrides"])
    @given(original=st.sampled_from(REAL_FILES), data=st.data(), value=value_text)
    def run(original: Path, data, value: str) -> None:
        path = data.draw(st.sampled_from(existing[original]) | random_path)
        try:
            key, parsed = parse_override(f"{path}={value}")
        except ScenarioError as exc:
            assert exc.source == "<override>" and str(exc).startswith(_escaped(f"<override>: {exc.path}: "))
            tally.add("refused")
            return
        try:
            spec = load_scenario(original, {key: parsed})
        except ScenarioError as exc:
            msg = str(exc)
            assert msg.startswith(_escaped(f"{exc.source}: {exc.path}: " if exc.path else f"{exc.source}: ")), msg
            assert exc.source == str(original) or Path(exc.source).is_file(), msg
            assert exc.path, msg  # the committed file is fine: every refusal is about a field
            tally.add("refused")
            return
        assert isinstance(spec, ScenarioSpec)
        hash(spec)
        tally.add("ok")

    run()
    tally.close()


# --------------------------------------------------------------------------------------------------
# Alias bombs ("billion laughs"): nested anchors that expand to fan**levels leaves


def bomb_lines(levels: int, fan: int, name: str = "b") -> list[str]:
    """``{name}0: &{name}0 lol`` then ``{name}k: &{name}k [*{name}k-1, ...]`` (``fan`` aliases), k = 1..levels."""
    lines = [f"{name}0: &{name}0 lol"]
    lines += [f"{name}{k}: &{name}{k} [" + ", ".join([f"*{name}{k - 1}"] * fan) + "]" for k in range(1, levels + 1)]
    return lines


def _indented(lines: list[str], indent: str) -> str:
    return "".join(f"{indent}{line}\n" for line in lines)


def _cpu_s(call) -> float:
    """Process CPU time of ``call()`` (whatever it raises): other processes' load does not count in it."""
    t0 = time.process_time()
    try:
        call()
    except ScenarioError:
        pass
    return time.process_time() - t0


def test_alias_bombs(tree: Path) -> None:
    """80 alias bombs of 3..12 levels, fan 3..12 (up to 12**12 leaves), as a gain value, as an unknown key
    anywhere, in a reference, or as a --set value, with or without other --set overrides (which copy the
    raw mapping): each is loaded or refused (a one-line message naming file, line and column) in bounded
    work, which here means at most 200x the CPU time of loading quick.yaml, measured in this test."""
    tally = Tally("alias_bombs")
    target = tree / "examples" / "fuzz-bomb.yaml"
    quick = tree / "examples" / "quick.yaml"
    baseline = sorted(_cpu_s(lambda: load_scenario(quick)) for _ in range(5))[2]
    worst: list[float] = [0.0]

    @fuzz_settings(MIN_TRIED["alias_bombs"])
    @given(levels=st.integers(3, 12), fan=st.integers(3, 12),
           where=st.sampled_from(["gain", "top", "reference", "set_value"]),
           other_sets=st.sampled_from([{}, {"duration_s": 1.0}, {"controller.name": "pid", "seed": 3}]))
    def run(levels: int, fan: int, where: str, other_sets: dict[str, Any]) -> None:
        lines = bomb_lines(levels, fan)
        overrides = dict(other_sets)
        text = "name: t\n"
        if where == "gain":
            text += "controller:\n  name: pid\n  gains:\n" + _indented(lines, "    ") + f"    kp: *b{levels}\n"
        elif where == "top":
            text += "controller: {name: pid}\n" + _indented(lines, "")
        elif where == "reference":
            text += "controller: {name: pid}\nreference:\n  roll:\n    - type: constant\n" + _indented(lines, "      ")
        else:
            text += "controller: {name: pid}\n"
            flow = "{" + ", ".join(lines) + "}"
            t0 = time.process_time()
            try:
                key, value = parse_override(f"controller.gains.kp={flow}")
            except ScenarioError as exc:
                worst[0] = max(worst[0], (time.process_time() - t0) / baseline)
                msg = str(exc)
                assert msg.startswith("<override>: controller.gains.kp: value "), msg[:300]
                assert "alias" in msg and "\n" not in msg and len(exc.problem) <= MAX_PROBLEM_CHARS, msg[:300]
                tally.add("refused")
                return
            assert fan ** levels <= 2 * YAML_LIMITS["nodes"], "a --set bomb past the node limit was parsed"
            overrides[key] = value
        source = _write(target, text)
        outcome: list[str] = []

        def load() -> None:
            try:
                load_scenario(source, overrides or None)
            except ScenarioError as exc:
                if where == "set_value":  # about the overridden field, which the file does not have
                    assert str(exc).startswith(f"{source}: controller.gains") and len(exc.problem) <= MAX_PROBLEM_CHARS
                    outcome.append("refused")
                    return
            outcome.append(check_outcome(lambda: load_scenario(source, overrides or None), {source: text}))

        cpu = _cpu_s(load)
        worst[0] = max(worst[0], cpu / baseline)
        if fan ** levels > 2 * YAML_LIMITS["nodes"]:
            assert outcome == ["refused"], "a bomb past the node limit was loaded"
        tally.add(outcome[0])

    run()
    print(f"[fuzz] alias bombs: worst {worst[0]:.1f}x the CPU time of loading quick.yaml ({baseline * 1e3:.2f} ms)")
    assert worst[0] <= 200, f"an alias bomb took {worst[0]:.0f}x the CPU time of loading quick.yaml"
    tally.close()


def test_the_billion_laughs_is_refused_at_its_line_and_column(tmp_path: Path) -> None:
    """The issue's input: 9 levels of 9 aliases (9**9 leaves) as a gain value, and anywhere with a --set."""
    as_gain = "name: t\ncontroller:\n  name: pid\n  gains:\n" + _indented(bomb_lines(9, 9), "    ") + "    kp: *b9\n"
    anywhere = "name: t\ncontroller: {name: pid}\n" + _indented(bomb_lines(9, 9), "")
    for text, overrides in ((as_gain, None), (anywhere, {"duration_s": 1.0})):
        source = _write(tmp_path / "bomb.yaml", text)
        with pytest.raises(ScenarioError) as info:
            load_scenario(source, overrides)
        msg = str(info.value)
        assert re.match(rf"{re.escape(source)}: YAML refused at line \d+, column \d+: ", msg), msg
        assert "alias" in msg and "\n" not in msg and len(msg) < len(source) + MAX_PROBLEM_CHARS, msg


# --------------------------------------------------------------------------------------------------
# Regression tests for what the fuzzers found


@pytest.mark.parametrize("text, path", [
    ("duration_s: 1" + "0" * 400, "duration_s"),  # Number: math.isfinite(int) overflowed
    ("disturbance: {roll: {constant_nm: -1" + "0" * 400 + "}}", "disturbance.roll.constant_nm"),
    ("controller: {name: pid, gains: {kp: 1" + "0" * 400 + "}}", "controller.gains.kp"),  # gains_from_mapping
    ("controller: {name: aismc, gains: {K: [1, 2, 1" + "0" * 400 + "]}}", "controller.gains.K"),
    ("vehicle: " + "a" * 5000, "vehicle"),  # Path.is_file() raised OSError: File name too long
])
def test_fuzz_regressions_are_scenario_errors(tmp_path: Path, text: str, path: str) -> None:
    text = ("name: t\ncontroller: {name: pid}\n" if not text.startswith("controller") else "name: t\n") + text + "\n"
    source = _write(tmp_path / "bad.yaml", text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    assert (info.value.source, info.value.path) == (source, path), str(info.value)


@pytest.mark.parametrize("value", [
    "!!float abc", "!!bool maybe", "!!timestamp 2001-13-45x", "!!map [1]",
    "1" + "0" * 4400,  # more digits than int() converts
])
def test_pyyaml_constructor_failures_are_located_yaml_errors(tmp_path: Path, value: str) -> None:
    """PyYAML's constructors raise plain exceptions on these (which one is PyYAML's business and changes
    between its releases): each is a ScenarioError naming the file, the line and column of the value,
    on one line of readable length."""
    source = _write(tmp_path / "bad.yaml", f"name: t\ncontroller: {{name: pid}}\nseed: {value}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    msg = str(info.value)
    assert msg.startswith(f"{source}: malformed YAML at line 3, column 7: "), msg
    assert "\n" not in msg and len(info.value.problem) <= MAX_PROBLEM_CHARS, msg


@pytest.mark.parametrize("text, path", [
    ("'': 1\n", "''"),
    ("reference: {'': []}\n", "reference.''"),
])
def test_an_empty_key_is_named(tmp_path: Path, text: str, path: str) -> None:
    source = _write(tmp_path / "bad.yaml", "name: t\ncontroller: {name: pid}\n" + text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    assert info.value.path == path, str(info.value)


def test_gains_file_paths_are_joined_like_the_scenario_paths(tmp_path: Path) -> None:
    gains = tmp_path / "gains"
    gains.mkdir()
    (gains / "pid.yaml").write_text("presets: {paper: {kp: 1}, '': 3}\n")
    source = _write(tmp_path / "s.yaml", "name: t\ncontroller: {name: pid}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(source, gains_dir=gains)
    assert info.value.path == "presets.''" and info.value.source.endswith("pid.yaml"), str(info.value)


@pytest.mark.parametrize("text, line, column", [
    ("name: t\nseed: 1\x00\n", 2, 8),
    ("name: \x07t\n", 1, 7),
    ("name: t\r\ndescription: a\ufffe\n", 2, 15),
])
def test_unacceptable_character_is_located(tmp_path: Path, text: str, line: int, column: int) -> None:
    """A reader error (a control character) is reported with its line and column, on one line."""
    source = _write(tmp_path / "bad.yaml", text)
    with pytest.raises(ScenarioError, match=rf"^{re.escape(source)}: malformed YAML at line {line}, column {column}: ") as info:
        load_scenario(source)
    assert "\n" not in str(info.value)


def test_huge_int_in_the_vehicle_is_a_scenario_error(tmp_path: Path) -> None:
    text = VEHICLE_FILE.read_text().replace("value: 1.590", "value: 1" + "0" * 400)
    assert "0" * 400 in text
    (tmp_path / "v.yaml").write_text(text)
    source = _write(tmp_path / "s.yaml", "name: t\nvehicle: v.yaml\ncontroller: {name: pid}\n")
    with pytest.raises(ScenarioError, match=r"mass\.value"):
        load_scenario(source)


def test_empty_vehicle_key_is_named(tmp_path: Path) -> None:
    source = _write(tmp_path / "s.yaml", "name: t\ncontroller: {name: pid}\nvehicle: {'': 1}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(source)
    assert info.value.path == "vehicle.''", str(info.value)


# --------------------------------------------------------------------------------------------------
# Safe loading only

UNSAFE_NAMES = {"unsafe_load", "unsafe_load_all", "full_load", "full_load_all", "Loader", "FullLoader",
                "UnsafeLoader", "CLoader", "CFullLoader", "CUnsafeLoader"}
SAFE_LOADERS = {"SafeLoader", "CSafeLoader", "BaseLoader", "CBaseLoader"}


def _python_files() -> list[Path]:
    skip = {".venv", "venv", ".git", "build", "node_modules", "__pycache__", ".hypothesis", ".pytest_cache"}
    files = []
    for folder, dirs, names in os.walk(REPO):
        dirs[:] = [d for d in dirs if d not in skip and not d.endswith(".egg-info")
                   and not (Path(folder) / d / "pyvenv.cfg").exists()]  # any virtualenv (CI's: .ci/venvs/...)
        files += [Path(folder) / n for n in names if n.endswith(".py")]
    return sorted(files)


def _loader_is_safe(module_path: Path, tree: ast.Module, name: str) -> bool:
    """``name`` (a class defined in that module, or imported into it from a package module) is a loader with
    no ``python/...`` constructors deriving from PyYAML's SafeLoader or CSafeLoader."""
    import importlib

    target = None
    if any(isinstance(n, ast.ClassDef) and n.name == name for n in tree.body):
        target = ".".join(module_path.relative_to(REPO).with_suffix("").parts), name
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    target = node.module, alias.name
    if target is None or target[0].startswith("tests"):
        return False
    try:
        loader = getattr(importlib.import_module(target[0]), target[1], None)
    except ImportError:
        return False
    if not isinstance(loader, type):
        return False
    tags = list(loader.yaml_constructors) + list(loader.yaml_multi_constructors)
    safe_bases = tuple(getattr(yaml, n) for n in ("SafeLoader", "CSafeLoader") if hasattr(yaml, n))
    return not any(t and "python/" in t for t in tags) and issubclass(loader, safe_bases)


def test_no_module_uses_an_unsafe_yaml_loader() -> None:
    """Every ``yaml.load``/``load_all`` passes a safe Loader; no unsafe_load, full_load, yaml.Loader, ...

    AST-based (a plain grep for ``yaml.load(`` without SafeLoader, made exact): comments and strings do
    not count, ``from yaml import load`` does."""
    problems = []
    for path in _python_files():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            where = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.ImportFrom) and node.module == "yaml":
                bad = [a.name for a in node.names if a.name in UNSAFE_NAMES | {"load", "load_all"}]
                if bad:
                    problems.append(f"{where}: from yaml import {', '.join(bad)}")
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "yaml":
                if node.attr in UNSAFE_NAMES:
                    problems.append(f"{where}: yaml.{node.attr}")
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "yaml"
                    and node.func.attr in ("load", "load_all")):
                continue
            loader = next((k.value for k in node.keywords if k.arg == "Loader"), None)
            if loader is None and len(node.args) > 1:
                loader = node.args[1]
            if loader is None:
                problems.append(f"{where}: yaml.{node.func.attr}() without a Loader")
            elif isinstance(loader, ast.Attribute) and isinstance(loader.value, ast.Name) and loader.value.id == "yaml":
                if loader.attr not in SAFE_LOADERS:
                    problems.append(f"{where}: yaml.{node.func.attr}(Loader=yaml.{loader.attr})")
            elif isinstance(loader, ast.Name):
                if not _loader_is_safe(path, tree, loader.id):
                    problems.append(f"{where}: yaml.{node.func.attr}(Loader={loader.id}), not a safe loader")
            else:
                problems.append(f"{where}: yaml.{node.func.attr}() with a Loader this test cannot check")
    assert not problems, "\n".join(problems)
    # and the project's loader refuses what an unsafe one would run
    with pytest.raises(yaml.YAMLError, match="could not determine a constructor"):
        _strict_load('a: !!python/object/apply:os.system ["true"]')
