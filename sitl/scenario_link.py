"""The ``link`` section of a scenario: a preset, then ``both``, then ``up`` / ``down``, merged key by key.

Builds a :class:`mavlink_bridge.link_spec.LinkSpec`; :func:`sitl.scenario.link_from_mapping` validates
a section on its own (the relay's link file).
"""


from __future__ import annotations

import dataclasses
import difflib
import functools
from typing import Any, Callable, Mapping, Sequence


from mavlink_bridge.link_spec import (
    JITTER_KINDS,
    LOSS_KINDS,
    PRESETS,
    DirectionSpec,
    JitterSpec,
    LinkSpec,
    LossSpec,
    Outage,
)

from .schema import (
    Boolean,
    FreeMapping,
    Integer,
    ListOf,
    Node,
    Nullable,
    Number,
    Record,
    Text,
    _Context,
    _blame,
    _got,
    _join,
    _without_key,
)
from .errors import ScenarioError


# --------------------------------------------------------------------------------------------------
# The link section: preset, then `both`, then `up` / `down`, merged key by key


def _given(**values: Any) -> dict[str, Any]:
    """Factory of an overlay record: the validated keys that were given, nothing else."""
    return values


_JITTER_OVERLAY = Record(
    _given,
    {
        "kind": Text(JITTER_KINDS, what="jitter kind"),
        "width_s": Number(ge=0.0),
        "mean_s": Number(),
        "std_s": Number(ge=0.0),
        "scale_s": Number(ge=0.0),
        "shape": Number(ge=0.1),
    },
    required=(),
)
_LOSS_OVERLAY = Record(
    _given,
    {"kind": Text(LOSS_KINDS, what="loss kind"), "rate": Number(ge=0.0, lt=1.0), "mean_burst": Number(ge=1.0)},
    required=(),
)
# Keys a per_message entry may set: everything but the serial line (baud, queue_limit), which is the
# direction's, and per_message itself.
_MESSAGE_KEYS: dict[str, Node] = {
    "latency_s": Number(ge=0.0),
    "jitter": _JITTER_OVERLAY,
    "loss": _LOSS_OVERLAY,
    "duplicate_p": Number(ge=0.0, le=1.0),
    "reorder_p": Number(ge=0.0, le=1.0),
    "reorder_delay_s": Number(ge=0.0),
    "outages": ListOf(Record(Outage, {"t_start_s": Number(ge=0.0), "t_end_s": Number(ge=0.0)})),
    "in_order": Boolean(),
}
_KINDED: dict[str, type] = {"jitter": JitterSpec, "loss": LossSpec}  # a new `kind` replaces the whole model


@functools.cache
def _mavlink_message_names() -> frozenset[str]:
    """Message names of pymavlink's MAVLink 2 ``common`` dialect (the one our endpoints speak)."""
    from pymavlink.dialects.v20 import common  # imported lazily: only per_message needs it

    return frozenset(cls.msgname for cls in common.mavlink_map.values())


class _MessageMap(FreeMapping):
    """``per_message``: MAVLink message name -> overlay of that type's spec (names checked)."""

    def __init__(self, item: Node) -> None:
        self.item = item

    def build(self, value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise ScenarioError(
                ctx.source, path, f"expected a mapping of MAVLink message names to link settings, got {_got(value)}"
            )
        names = _mavlink_message_names()
        built: dict[str, Any] = {}
        for name, overlay in value.items():
            sub = _join(path, name)
            if not isinstance(name, str) or name not in names:
                close = difflib.get_close_matches(str(name).upper(), names, n=1)
                hint = f"; did you mean {close[0]}?" if close else ""
                raise ScenarioError(
                    ctx.source, sub, f"unknown MAVLink message name {name!r} (common dialect, e.g. ATTITUDE){hint}"
                )
            if isinstance(overlay, Mapping):
                for key in ("baud", "queue_limit"):
                    if key in overlay:
                        raise ScenarioError(
                            ctx.source,
                            _join(sub, key),
                            f"the serial line belongs to the whole direction: set {key} on {path.rsplit('.', 1)[0]}, "
                            "not per message",
                        )
            built[name] = self.item.build(overlay, sub, ctx)
        return built

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.item if isinstance(key, str) else None

    def expected_children(self, raw: Any) -> str:
        return "expected a MAVLink message name, e.g. ATTITUDE_QUATERNION"


_MESSAGE_OVERLAY = Record(_given, _MESSAGE_KEYS, required=())
_DIRECTION_OVERLAY = Record(
    _given,
    {
        **_MESSAGE_KEYS,
        "baud": Nullable(Number(gt=0.0)),
        "queue_limit": Integer(ge=0),
        "per_message": _MessageMap(_MESSAGE_OVERLAY),
    },
    required=(),
)


def _construct(factory: Callable[..., Any], kwargs: dict[str, Any], origins: Mapping[str, str], fallback: str,
               ctx: _Context) -> Any:
    """``factory(**kwargs)``; a ``ValueError`` is reported at the path that set the key it names."""
    try:
        return factory(**kwargs)
    except (ValueError, TypeError) as exc:
        key = _blame(str(exc), kwargs)
        if key is None:
            raise ScenarioError(ctx.source, fallback, str(exc)) from None
        where = origins.get(key) or _join(fallback, key)
        raise ScenarioError(ctx.source, where, _without_key(str(exc), key)) from None


def _overlay_direction(
    base: DirectionSpec,
    layers: Sequence[tuple[str, Mapping[str, Any] | None]],
    path: str,
    ctx: _Context,
    origins: Mapping[str, str] | None = None,
) -> DirectionSpec:
    """``base`` with the overlays of ``layers`` (``(path of the overlay, keys given)``, in order) on top.

    Plain keys replace. ``jitter`` and ``loss`` merge key by key into the current model, except that an
    overlay giving ``kind`` starts a fresh model of that kind. ``outages`` replaces the whole list.
    ``per_message`` entries are built last, each from the finished direction plus its own overlays.
    Errors from the spec classes are reported at the overlay key that set the value they name.
    """
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(DirectionSpec) if f.name != "per_message"}
    nested = {key: dataclasses.asdict(getattr(base, key)) for key in _KINDED}
    where: dict[str, str] = dict(origins or {})  # "latency_s", "jitter.width_s" -> path that set it
    model_path = {key: _join(path, key) for key in _KINDED}  # where a model's missing key is reported
    messages: dict[str, list[tuple[str, Mapping[str, Any]]]] = {}
    for layer_path, overlay in layers:
        for key, value in (overlay or {}).items():
            key_path = _join(layer_path, key)
            if key in _KINDED:
                if "kind" in value:
                    nested[key] = dataclasses.asdict(_KINDED[key]())
                    where = {k: v for k, v in where.items() if not k.startswith(f"{key}.")}
                model_path[key] = key_path
                for sub, sub_value in value.items():
                    nested[key][sub] = sub_value
                    where[f"{key}.{sub}"] = _join(key_path, sub)
            elif key == "per_message":
                for name, entry in value.items():
                    messages.setdefault(name, []).append((_join(key_path, name), entry))
            else:
                values[key] = value
                where[key] = key_path
    for key, factory in _KINDED.items():
        inner = {k.split(".", 1)[1]: v for k, v in where.items() if k.startswith(f"{key}.")}
        values[key] = _construct(factory, nested[key], inner, model_path[key], ctx)
    direction = _construct(DirectionSpec, values, where, path, ctx)
    if not messages and not base.per_message:
        return direction
    entries = dict(base.per_message)
    for name, entry_layers in messages.items():
        entry_base = dataclasses.replace(
            entries.get(name, direction), baud=direction.baud, queue_limit=direction.queue_limit
        )
        entry_path = _join(_join(path, "per_message"), name)
        entries[name] = _overlay_direction(entry_base, entry_layers, entry_path, ctx, where)
    return _construct(DirectionSpec, {**values, "per_message": entries}, where, path, ctx)


class _LinkNode(Record):
    """``link``: an optional ``preset`` (:data:`mavlink_bridge.link.PRESETS`, default ideal), then the
    ``both`` overlay (applied to up and to down), then the ``up`` / ``down`` overlays, so a key in ``up``
    wins over the same key in ``both``. Each overlay holds any :class:`DirectionSpec` keys."""

    def __init__(self) -> None:
        super().__init__(
            LinkSpec,
            {
                "preset": Text(tuple(PRESETS), what="link preset"),
                "both": _DIRECTION_OVERLAY,
                "up": _DIRECTION_OVERLAY,
                "down": _DIRECTION_OVERLAY,
            },
        )

    def build(self, value: Any, path: str, ctx: _Context) -> LinkSpec:
        given = self.build_fields(value, path, ctx)
        preset = given.get("preset")
        base = PRESETS[preset] if preset is not None else LinkSpec()
        both = (_join(path, "both"), given.get("both"))
        up, down = (
            _overlay_direction(
                getattr(base, name), [both, (_join(path, name), given.get(name))], _join(path, name), ctx
            )
            for name in ("up", "down")
        )
        return LinkSpec(up=up, down=down, preset=preset)
