"""Link configuration: what a scenario's ``link:`` section loads into, and the named presets.

:class:`DirectionSpec` (one direction) and :class:`LinkSpec` (``up`` = companion -> vehicle, ``down`` =
vehicle -> companion) are frozen dataclasses validated in ``__post_init__`` (a bad value raises
``ValueError`` whose message starts with the field's name). :data:`PRESETS` holds named links;
docs/link-models.md gives each model's exact definition and where the preset numbers come from. The
running model that applies a spec to messages is :mod:`mavlink_bridge.link`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from statistics import NormalDist
from typing import Any, Mapping

from controller.numbers import is_real

from .frozen import FrozenDict

__all__ = [
    "JITTER_KINDS",
    "LOSS_KINDS",
    "BITS_PER_BYTE",
    "JitterSpec",
    "LossSpec",
    "Outage",
    "DirectionSpec",
    "LinkSpec",
    "PRESETS",
    "link_preset",
    "link_to_dict",
]

JITTER_KINDS = ("none", "uniform", "truncated_normal", "pareto")
LOSS_KINDS = ("none", "bernoulli", "gilbert_elliott")
BITS_PER_BYTE = 10  # 8N1 serial framing: start bit, 8 data bits, stop bit
_US_PER_S = 1_000_000
_STD_NORMAL = NormalDist()
_MIN_PARETO_SHAPE = 0.1  # below this, random.paretovariate can overflow a float


# --------------------------------------------------------------------------------------------------
# Validation helpers: every message starts with the field name (sitl.scenario blames the key it names)


def _real(name: str, value: Any, *, ge: float | None = None, gt: float | None = None, lt: float | None = None,
          le: float | None = None) -> float:
    if not is_real(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if ge is not None and not value >= ge:
        raise ValueError(f"{name} must be >= {ge:g}, got {value!r}")
    if gt is not None and not value > gt:
        raise ValueError(f"{name} must be > {gt:g}, got {value!r}")
    if lt is not None and not value < lt:
        raise ValueError(f"{name} must be < {lt:g}, got {value!r}")
    if le is not None and not value <= le:
        raise ValueError(f"{name} must be <= {le:g}, got {value!r}")
    return float(value)


def _kind(name: str, value: Any, kinds: tuple[str, ...], what: str) -> None:
    if value not in kinds:
        raise ValueError(f"{name} must be one of {list(kinds)} ({what}), got {value!r}")


def _only_params_of_kind(spec: Any, kind: str, used: tuple[str, ...], defaults: Mapping[str, float],
                         what: str) -> None:
    """Refuse a parameter set away from its default that the chosen ``kind`` does not use."""
    for name, default in defaults.items():
        if name not in used and getattr(spec, name) != default:
            params = ", ".join(used) if used else "none"
            raise ValueError(
                f"{name} is not a parameter of {what} kind {kind!r} (its parameters: {params}); "
                f"set the kind, or leave {name} at {default:g}"
            )


def _us(t_s: float) -> int:
    return round(t_s * _US_PER_S)


# --------------------------------------------------------------------------------------------------
# Specs


_JITTER_DEFAULTS = {"width_s": 0.0, "mean_s": 0.0, "std_s": 0.0, "scale_s": 0.0, "shape": 3.0}
_JITTER_PARAMS = {
    "none": (),
    "uniform": ("width_s",),
    "truncated_normal": ("mean_s", "std_s"),
    "pareto": ("scale_s", "shape"),
}


@dataclass(frozen=True)
class JitterSpec:
    """Extra delay added to ``latency_s`` for each message, always >= 0, drawn independently per message.

    ``kind``:

    - ``none``: no extra delay.
    - ``uniform``: extra ~ U(0, ``width_s``).
    - ``truncated_normal``: extra ~ N(``mean_s``, ``std_s``) truncated to [0, inf) (drawn by inverting the
      truncated CDF with one uniform: exact, one draw). ``std_s`` must be > 0.
    - ``pareto``: heavy tail (Lomax, i.e. Pareto II): extra = ``scale_s`` * (X - 1) with X ~
      Pareto(``shape``) (``random.paretovariate``), so P(extra > x) = (1 + x / scale_s) ** -shape.
      Its mean, scale_s / (shape - 1), is infinite for shape <= 1. ``shape`` >= 0.1.

    A parameter the kind does not use must stay at its default (a typo'd kind is an error, not a silent
    no-op).
    """

    kind: str = "none"
    width_s: float = 0.0
    mean_s: float = 0.0
    std_s: float = 0.0
    scale_s: float = 0.0
    shape: float = 3.0

    def __post_init__(self) -> None:
        _kind("kind", self.kind, JITTER_KINDS, "jitter kind")
        _real("width_s", self.width_s, ge=0.0)
        _real("mean_s", self.mean_s)
        _real("std_s", self.std_s, ge=0.0)
        _real("scale_s", self.scale_s, ge=0.0)
        _real("shape", self.shape, ge=_MIN_PARETO_SHAPE)
        _only_params_of_kind(self, self.kind, _JITTER_PARAMS[self.kind], _JITTER_DEFAULTS, "jitter")
        if self.kind == "truncated_normal" and self.std_s == 0.0:
            raise ValueError("std_s must be > 0 for jitter kind 'truncated_normal' (a constant delay is latency_s)")

    @property
    def is_none(self) -> bool:
        """True when no extra delay is ever added (also ``uniform`` of width 0 and ``pareto`` of scale 0)."""
        return (
            self.kind == "none"
            or (self.kind == "uniform" and self.width_s == 0.0)
            or (self.kind == "pareto" and self.scale_s == 0.0)
        )

    @property
    def expected_extra_s(self) -> float:
        """Mean of the extra delay, s (``math.inf`` for ``pareto`` with shape <= 1)."""
        if self.is_none:
            return 0.0
        if self.kind == "uniform":
            return self.width_s / 2.0
        if self.kind == "truncated_normal":
            alpha = -self.mean_s / self.std_s
            tail = _upper_tail(alpha)
            if tail == 0.0:
                return 0.0
            return self.mean_s + self.std_s * _STD_NORMAL.pdf(alpha) / tail
        return math.inf if self.shape <= 1.0 else self.scale_s / (self.shape - 1.0)

    def quantile_s(self, q: float) -> float:
        """The ``q``-quantile (0 <= q < 1) of the extra delay, s."""
        if self.is_none:
            return 0.0
        if self.kind == "uniform":
            return self.width_s * q
        if self.kind == "truncated_normal":
            return _truncnorm_from_uniform(self.mean_s, self.std_s, q)
        return self.scale_s * ((1.0 - q) ** (-1.0 / self.shape) - 1.0)


def _lower_cdf(x: float) -> float:
    """Phi(x), accurate in the lower tail."""
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def _upper_tail(x: float) -> float:
    """1 - Phi(x), accurate in the upper tail."""
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def _truncnorm_from_uniform(mean: float, std: float, u: float) -> float:
    """N(mean, std) truncated to [0, inf) at uniform ``u`` in [0, 1): the inverse truncated CDF."""
    alpha = -mean / std  # the lower bound 0 in standard units
    if alpha <= 0.0:
        p0 = _lower_cdf(alpha)  # <= 0.5: accurate
        p = p0 + u * (1.0 - p0)
        if p <= 0.0:
            p = math.ulp(0.0)
        elif p >= 1.0:
            p = math.nextafter(1.0, 0.0)
        z = _STD_NORMAL.inv_cdf(p)
    else:
        # Mean below zero: sample the upper tail as the mirror of a lower tail, where floats are accurate.
        q = _upper_tail(alpha)
        if q == 0.0:
            return 0.0
        p = q * (1.0 - u)  # in (0, q]
        if p <= 0.0:
            p = math.ulp(0.0)
        z = -_STD_NORMAL.inv_cdf(p)
    return max(0.0, mean + std * z)


_LOSS_DEFAULTS = {"rate": 0.0, "mean_burst": 1.0}
_LOSS_PARAMS = {"none": (), "bernoulli": ("rate",), "gilbert_elliott": ("rate", "mean_burst")}


@dataclass(frozen=True)
class LossSpec:
    """Random loss of messages (after the serial line, before the delay).

    ``kind``:

    - ``none``: nothing is lost.
    - ``bernoulli``: each message is lost independently with probability ``rate``.
    - ``gilbert_elliott``: a two-state Markov chain, stepped once per offered message of the channel.
      In Bad every message is lost, in Good none. P(B->G) = 1 / ``mean_burst`` and
      P(G->B) = ``rate`` / (1 - ``rate``) * P(B->G), so the stationary loss rate is ``rate`` and loss
      bursts are geometric with mean ``mean_burst`` messages. The first message's state is drawn from the
      stationary distribution (Bad with probability ``rate``). Needs P(G->B) <= 1, i.e.
      ``rate <= mean_burst / (1 + mean_burst)``.

    ``rate`` is in [0, 1), ``mean_burst`` >= 1 (and is a parameter of ``gilbert_elliott`` only).
    """

    kind: str = "none"
    rate: float = 0.0
    mean_burst: float = 1.0

    def __post_init__(self) -> None:
        _kind("kind", self.kind, LOSS_KINDS, "loss kind")
        _real("rate", self.rate, ge=0.0, lt=1.0)
        _real("mean_burst", self.mean_burst, ge=1.0)
        _only_params_of_kind(self, self.kind, _LOSS_PARAMS[self.kind], _LOSS_DEFAULTS, "loss")
        if self.kind == "gilbert_elliott" and self.p_good_to_bad > 1.0:
            limit = self.mean_burst / (1.0 + self.mean_burst)
            raise ValueError(
                f"rate {self.rate:g} is too high for mean_burst {self.mean_burst:g}: "
                f"P(G->B) = rate / (1 - rate) / mean_burst must be <= 1, so rate <= {limit:.6g}"
            )

    @property
    def is_none(self) -> bool:
        """True when nothing is ever lost."""
        return self.kind == "none" or self.rate == 0.0

    @property
    def p_bad_to_good(self) -> float:
        """Gilbert-Elliott P(B->G) per message (1 for the other kinds)."""
        return 1.0 / self.mean_burst

    @property
    def p_good_to_bad(self) -> float:
        """Gilbert-Elliott P(G->B) per message."""
        return self.rate / (1.0 - self.rate) * self.p_bad_to_good


@dataclass(frozen=True)
class Outage:
    """The link is down: messages offered at ``t_start_s <= t < t_end_s`` are lost (s, caller's clock)."""

    t_start_s: float
    t_end_s: float

    def __post_init__(self) -> None:
        _real("t_start_s", self.t_start_s)
        _real("t_end_s", self.t_end_s)
        if not self.t_end_s > self.t_start_s:
            raise ValueError(f"t_end_s ({self.t_end_s!r}) must be > t_start_s ({self.t_start_s!r})")


@dataclass(frozen=True)
class DirectionSpec:
    """Impairments of one direction of a link; the default is ideal (no impairment at all).

    Parameters
    ----------
    latency_s : float
        Fixed one-way delay, s (>= 0).
    jitter : JitterSpec
        Extra delay per message, >= 0.
    loss : LossSpec
        Random loss.
    duplicate_p : float
        Probability in [0, 1] that a delivered message is delivered twice (the copy has its own jitter).
    reorder_p : float
        Probability in [0, 1] that a message is held back a further ``reorder_delay_s`` (> 0 when
        ``reorder_p > 0``), so that later messages overtake it.
    reorder_delay_s : float
        See ``reorder_p``, s.
    baud : float or None
        Serial line model (8N1: ``10 * len(bytes) / baud`` s per message, FIFO, shared by every message
        type of the direction); None for no serial line.
    queue_limit : int
        Messages allowed to wait for the serial line; one offered beyond that is dropped (>= 0).
    outages : tuple of Outage
        Windows in which the link is down.
    per_message : mapping of str to DirectionSpec
        MAVLink message name (``"ATTITUDE_QUATERNION"``) -> the complete spec used for that type instead
        of this one (its own loss chain and in-order clock, same random stream). The serial line is the
        direction's: an entry's ``baud`` and ``queue_limit`` must equal this spec's, and an entry has no
        ``per_message`` of its own. :meth:`with_message` builds an entry from this spec. Stored as a
        :class:`~mavlink_bridge.frozen.FrozenDict` (a plain dict is converted).
    in_order : bool
        FIFO delivery per channel: jitter delays a message but never lets a later one overtake it (only
        ``reorder_p`` does). False is netem's behaviour: independent delays, so large jitter reorders.
    """

    latency_s: float = 0.0
    jitter: JitterSpec = JitterSpec()
    loss: LossSpec = LossSpec()
    duplicate_p: float = 0.0
    reorder_p: float = 0.0
    reorder_delay_s: float = 0.0
    baud: float | None = None
    queue_limit: int = 64
    outages: tuple[Outage, ...] = ()
    per_message: Mapping[str, DirectionSpec] = field(default_factory=FrozenDict)
    in_order: bool = False

    def __post_init__(self) -> None:
        _real("latency_s", self.latency_s, ge=0.0)
        if not isinstance(self.jitter, JitterSpec):
            raise ValueError(f"jitter must be a JitterSpec, got {self.jitter!r}")
        if not isinstance(self.loss, LossSpec):
            raise ValueError(f"loss must be a LossSpec, got {self.loss!r}")
        _real("duplicate_p", self.duplicate_p, ge=0.0, le=1.0)
        _real("reorder_p", self.reorder_p, ge=0.0, le=1.0)
        _real("reorder_delay_s", self.reorder_delay_s, ge=0.0)
        if self.reorder_p > 0.0 and self.reorder_delay_s == 0.0:
            raise ValueError("reorder_delay_s must be > 0 when reorder_p > 0 (a hold of 0 s reorders nothing)")
        if self.baud is not None:
            _real("baud", self.baud, gt=0.0)
        if isinstance(self.queue_limit, bool) or not isinstance(self.queue_limit, int) or self.queue_limit < 0:
            raise ValueError(f"queue_limit must be an integer >= 0, got {self.queue_limit!r}")
        if not isinstance(self.in_order, bool):
            raise ValueError(f"in_order must be true or false, got {self.in_order!r}")
        if self.in_order and not math.isfinite(self.jitter.expected_extra_s):
            raise ValueError(
                f"in_order cannot be combined with pareto jitter of shape {self.jitter.shape:g} <= 1: with an "
                "infinite mean the in-order (running-maximum) delay grows without bound; use shape > 1, or "
                "in_order false"
            )
        if not isinstance(self.outages, tuple):
            if not isinstance(self.outages, (list, tuple)):
                raise ValueError(f"outages must be a sequence of Outage, got {self.outages!r}")
            object.__setattr__(self, "outages", tuple(self.outages))
        for i, outage in enumerate(self.outages):
            if not isinstance(outage, Outage):
                raise ValueError(f"outages[{i}] must be an Outage, got {outage!r}")
        if not isinstance(self.per_message, Mapping):
            raise ValueError(
                f"per_message must be a mapping of message name to DirectionSpec, got {self.per_message!r}"
            )
        for name, sub in self.per_message.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"per_message keys must be MAVLink message names, got {name!r}")
            if not isinstance(sub, DirectionSpec):
                raise ValueError(f"per_message[{name!r}] must be a DirectionSpec, got {sub!r}")
            if sub.per_message:
                raise ValueError(f"per_message[{name!r}] has a per_message of its own; entries cannot nest")
            if sub.baud != self.baud or sub.queue_limit != self.queue_limit:
                raise ValueError(
                    f"per_message[{name!r}] has baud {sub.baud!r} and queue_limit {sub.queue_limit!r}, but the "
                    f"serial line belongs to the whole direction (baud {self.baud!r}, queue_limit "
                    f"{self.queue_limit!r}); build the entry with DirectionSpec.with_message"
                )
        if not isinstance(self.per_message, FrozenDict):
            object.__setattr__(self, "per_message", FrozenDict(self.per_message))

    @property
    def is_ideal(self) -> bool:
        """No impairment at all: every message is delivered once, at the time it was offered."""
        return (
            self.latency_s == 0.0
            and self.jitter.is_none
            and self.loss.is_none
            and self.duplicate_p == 0.0
            and self.reorder_p == 0.0
            and self.baud is None
            and not self.outages
            and all(sub.is_ideal for sub in self.per_message.values())
        )

    def for_message(self, msg_type: str) -> DirectionSpec:
        """The spec that applies to messages of ``msg_type`` (its ``per_message`` entry, or this spec)."""
        return self.per_message.get(msg_type, self)

    def with_message(self, msg_type: str, **changes: Any) -> DirectionSpec:
        """This spec plus a ``per_message`` entry for ``msg_type``: this spec with ``changes`` applied.

        ``DirectionSpec(latency_s=0.02).with_message("ATTITUDE", loss=LossSpec("bernoulli", 0.5))`` loses
        half the ATTITUDE messages and delays every message by 20 ms.
        """
        entry = replace(self.for_message(msg_type), per_message=FrozenDict(), **changes)
        return replace(self, per_message=FrozenDict({**self.per_message, msg_type: entry}))


@dataclass(frozen=True)
class LinkSpec:
    """Both directions of the companion <-> vehicle link.

    ``up`` is companion -> vehicle (rotor commands, SET_ACTUATOR_CONTROL_TARGET), ``down`` is vehicle ->
    companion (ATTITUDE, ATTITUDE_QUATERNION, HEARTBEAT, ...). ``preset`` records the :data:`PRESETS`
    entry the spec started from (a label only; the directions are what apply).
    """

    up: DirectionSpec = DirectionSpec()
    down: DirectionSpec = DirectionSpec()
    preset: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.up, DirectionSpec):
            raise ValueError(f"up must be a DirectionSpec, got {self.up!r}")
        if not isinstance(self.down, DirectionSpec):
            raise ValueError(f"down must be a DirectionSpec, got {self.down!r}")
        if self.preset is not None and (not isinstance(self.preset, str) or not self.preset):
            raise ValueError(f"preset must be a preset name or None, got {self.preset!r}")

    @property
    def is_ideal(self) -> bool:
        return self.up.is_ideal and self.down.is_ideal


# --------------------------------------------------------------------------------------------------
# Presets. Numbers and sources: docs/link-models.md (which says which are typical values, not measurements).


def _presets() -> dict[str, LinkSpec]:
    # USB-serial adapter at 921600 baud, its latency timer set to 1 ms; USB full-speed 1 ms frames.
    usb = DirectionSpec(
        latency_s=0.001, jitter=JitterSpec("uniform", width_s=0.001), baud=921600.0, queue_limit=64, in_order=True
    )
    # SiK radio (ArduPilot/SiK defaults): 57600 baud UART, 64 kbit/s air rate, TDM windows ~0.1 s,
    # 2048-byte buffer; small, bursty loss.
    sik = DirectionSpec(
        latency_s=0.020,
        jitter=JitterSpec("uniform", width_s=0.100),
        loss=LossSpec("gilbert_elliott", rate=0.01, mean_burst=2.0),
        baud=57600.0,
        queue_limit=45,
        in_order=True,
    )
    # 802.11: one-way latency fitted to the WiFi-hop round-trip percentiles of Sui et al. (MobiSys 2016).
    # Not in_order: an i.i.d. tail this heavy (infinite mean) would make a FIFO delay grow without bound.
    wifi = DirectionSpec(
        latency_s=0.00025,
        jitter=JitterSpec("pareto", scale_s=0.00067, shape=0.9),
        loss=LossSpec("gilbert_elliott", rate=0.01, mean_burst=3.0),
    )
    # LTE: vehicle is the UE. Companion -> vehicle rides the LTE downlink, vehicle -> companion the
    # uplink (which waits for a scheduling request and grant, hence the longer fixed part).
    lte_jitter = JitterSpec("truncated_normal", mean_s=0.004, std_s=0.004)
    lte_loss = LossSpec("bernoulli", rate=0.001)
    lte_up = DirectionSpec(latency_s=0.015, jitter=lte_jitter, loss=lte_loss, in_order=True)
    lte_down = DirectionSpec(latency_s=0.025, jitter=lte_jitter, loss=lte_loss, in_order=True)
    return {
        "ideal": LinkSpec(preset="ideal"),
        "usb-serial-921600": LinkSpec(up=usb, down=usb, preset="usb-serial-921600"),
        "telemetry-radio-57600": LinkSpec(up=sik, down=sik, preset="telemetry-radio-57600"),
        "wifi": LinkSpec(up=wifi, down=wifi, preset="wifi"),
        "cellular-lte": LinkSpec(up=lte_up, down=lte_down, preset="cellular-lte"),
    }


#: Named links, by name. Read-only (a :class:`FrozenDict`); see docs/link-models.md.
PRESETS: Mapping[str, LinkSpec] = FrozenDict(_presets())


def link_preset(name: str) -> LinkSpec:
    """The preset ``name`` of :data:`PRESETS`; ``ValueError`` naming the known ones otherwise."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown link preset {name!r}; expected one of {sorted(PRESETS)}") from None


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def link_to_dict(link: LinkSpec | DirectionSpec) -> dict[str, Any]:
    """A LinkSpec or DirectionSpec as plain JSON data: field names as keys, as in a link section (values finite)."""
    return _plain(link)
