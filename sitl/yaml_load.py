"""Reading YAML for the scenario loader: safe, strict (duplicate keys refused) and bounded.

:func:`load_yaml` refuses a document past :data:`YAML_LIMITS` (size, aliases, expanded nodes: an alias
bomb is refused before it is expanded) and reports every failure as a one-line
:class:`~sitl.errors.ScenarioError` naming the file, the line and the column.
"""


from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml


from .errors import ScenarioError, clipped


# --------------------------------------------------------------------------------------------------
# YAML


_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's C parser when PyYAML has it


class _StrictLoader(_SafeLoader):  # type: ignore[misc, valid-type]
    """Safe loader that rejects duplicate keys and reads ``1e-3`` as a float (YAML 1.1 wants ``1.0e-3``).

    A node PyYAML's constructors fail on with a plain exception (``!!float abc``: ValueError, ``!!bool x``:
    KeyError, a bad ``!!timestamp``: AttributeError, ``!!map [1]``: TypeError, an int of more digits than
    ``int()`` converts: ValueError) is a ConstructorError at that node, like every other YAML error.
    """

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, IndexError, OverflowError) as exc:
            value = node.value if isinstance(node, yaml.ScalarNode) else type(node).__name__
            shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {shown} as {node.tag} ({type(exc).__name__})", node.start_mark
            ) from None

    def get_single_node(self) -> yaml.Node | None:
        """The document's node graph, refused past :data:`YAML_LIMITS` before anything is constructed."""
        node = super().get_single_node()
        if node is not None:
            _check_expansion(node)
        return node


#: What the loader will expand. The committed files have at most 200 nodes; a "billion laughs" document
#: (nested anchors, 9^9 leaves in a few hundred bytes) would take minutes and gigabytes to walk, copy or
#: print. At 10,000 nodes, freezing and copying the document stays within a few tens of milliseconds.
YAML_LIMITS = {"bytes": 1 << 20, "aliases": 500, "nodes": 10_000}


class _PastLimits(yaml.constructor.ConstructorError):
    """Well-formed YAML the loader refuses to expand (:data:`YAML_LIMITS`)."""


def _check_expansion(root: yaml.Node) -> None:
    """Raise a ConstructorError at the first node whose aliases take the document past :data:`YAML_LIMITS`.

    The composed graph shares aliased nodes, so its expanded size is counted once per distinct node
    (post-order, iterative: no recursion limit); an alias that refers to its own ancestor expands forever.
    """
    size: dict[int, int] = {}
    aliases = 0
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    open_ids: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            open_ids.discard(key)
            kids = node.value if isinstance(node, yaml.SequenceNode) else (
                [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
            total = 1 + sum(size[id(k)] for k in kids)
            if total > YAML_LIMITS["nodes"]:
                raise _PastLimits(
                    None, None, f"the aliases expand this to more than {YAML_LIMITS['nodes']:,} nodes (an alias "
                    "bomb?); write the values out", node.start_mark)
            size[key] = total
            continue
        if key in size or key in open_ids:
            aliases += 1
            if key in open_ids:
                raise _PastLimits(
                    None, None, "an alias refers to a node that contains it (endless expansion)", node.start_mark)
            if aliases > YAML_LIMITS["aliases"]:
                raise _PastLimits(
                    None, None, f"more than {YAML_LIMITS['aliases']} aliases; write the values out", node.start_mark)
            continue
        open_ids.add(key)
        stack.append((node, True))
        if isinstance(node, yaml.SequenceNode):
            stack.extend((n, False) for n in reversed(node.value))
        elif isinstance(node, yaml.MappingNode):
            stack.extend((n, False) for pair in reversed(node.value) for n in reversed(pair))


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:  # unhashable key: construct_mapping reports it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found duplicate key {clipped(key)}", key_node.start_mark
            )
    return loader.construct_mapping(node, deep=True)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789")
)


def _display(path: Path) -> str:
    """``path`` as messages show it: relative to the working directory when it is below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _line_column(text: str, position: int) -> tuple[int, int]:
    """1-based (line, column) of character ``position`` of ``text``, counting YAML's line breaks."""
    breaks = list(re.finditer(r"\r\n|[\r\n\x85\u2028\u2029]", text[:position]))
    return len(breaks) + 1, position - (breaks[-1].end() if breaks else 0) + 1


def load_yaml(path: str | os.PathLike[str], source: str | None = None) -> Any:
    """Parse one YAML file, turning every OS or syntax error into a :class:`ScenarioError`.

    ``source`` is the name used in messages (default: the path as given). Malformed YAML is reported
    with its 1-based line and column; duplicate keys are malformed too.
    """
    name = os.fspath(path) if source is None else source
    try:
        with open(path, "rb") as file:
            raw = file.read(YAML_LIMITS["bytes"] + 1)  # never more than the limit into memory
        if len(raw) > YAML_LIMITS["bytes"]:
            raise ScenarioError(name, "", f"file too large: more than {YAML_LIMITS['bytes']:,} bytes")
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(name, "", "file not found") from None
    except IsADirectoryError:
        raise ScenarioError(name, "", "is a directory, expected a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(name, "", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(name, "", f"cannot read the file: {exc.strerror or exc}") from None
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        if isinstance(exc, yaml.reader.ReaderError):  # no mark, a character position; str(exc) spans lines
            line, column = _line_column(text, exc.position)
            where = f" at line {line}, column {column}"
            char = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
            problem = f"unacceptable character {char}: {exc.reason}"
        kind = "YAML refused" if isinstance(exc, _PastLimits) else "malformed YAML"
        raise ScenarioError(name, "", f"{kind}{where}: {problem}") from None


def parse_yaml_value(text: str) -> Any:
    """``text`` parsed as one YAML value by the strict safe loader (a ``--set`` value); ``yaml.YAMLError``
    for malformed YAML."""
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
