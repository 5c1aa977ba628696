"""Who may command the vehicle's rotors, decided from the HEARTBEATs heard (no sockets, no clock).

Contract: the flight model feeds every peer HEARTBEAT to :meth:`CommanderPolicy.heard` and asks
:meth:`CommanderPolicy.allows` for every rotor command; :meth:`CommanderPolicy.refusal_line` says which
refusals to tell a person about (once per source, for the first :data:`MAX_SOURCES_TOLD` sources).

Rules (what a PX4 or ArduPilot user expects of an offboard link):

* ``allow`` given (``--allow SYS:COMP``, repeatable): exactly those (system, component) pairs command.
* otherwise the first peer whose HEARTBEAT says ``MAV_TYPE_ONBOARD_CONTROLLER`` becomes the one
  commander, for the rest of the run. A ground station (``MAV_TYPE_GCS``, e.g. MAVProxy 255:230 or
  QGroundControl 255:190) or a router (``MAV_TYPE_GENERIC``) never becomes one by being heard first, so a
  flight model started before its companion behind MAVProxy still waits for the companion.
* :attr:`CommanderPolicy.present`: a commander's HEARTBEAT has been heard. Lockstep starts only then.
"""

from __future__ import annotations

from typing import Iterable

__all__ = ["CommanderPolicy", "MAV_TYPE_GCS", "MAV_TYPE_ONBOARD_CONTROLLER", "MAX_SOURCES_TOLD"]

# Sources whose first refusal is said on stderr; past that one line says the rest are only counted (a
# flood of forged ids must not fill a pipe nobody reads until the end, nor a terminal).
MAX_SOURCES_TOLD = 8

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18


class CommanderPolicy:
    """The commanders of one run. ``allow``: the allow-list, or None for the first onboard controller."""

    __slots__ = ("allow", "commanders", "present", "heard_ids", "_told")

    def __init__(self, allow: Iterable[tuple[int, int]] | None = None):
        self.allow = None if allow is None else frozenset(allow)
        self.commanders: frozenset[tuple[int, int]] = self.allow or frozenset()
        self.present = False  # a commander's HEARTBEAT has been heard
        self.heard_ids: dict[tuple[int, int], int] = {}  # every source whose HEARTBEAT was heard -> its MAV_TYPE
        self._told: set[tuple[int, int]] = set()

    @property
    def source(self) -> str:
        """How the commanders were chosen (``commanders_from`` in the flight model's summary)."""
        return "allow-list" if self.allow is not None else "first onboard controller heartbeat"

    def heard(self, system: int, component: int, mav_type: int) -> bool:
        """Note a HEARTBEAT from ``system``/``component``; True if that made a commander present."""
        key = (system, component)
        self.heard_ids.setdefault(key, mav_type)
        if self.present:
            return False
        if self.allow is None and mav_type == MAV_TYPE_ONBOARD_CONTROLLER:
            self.commanders = frozenset({key})
        if key in self.commanders:
            self.present = True
            return True
        return False

    def allows(self, system: int, component: int) -> bool:
        return (system, component) in self.commanders

    def waiting_for(self) -> str:
        """Who the flight model waits for, and whom it heard instead, for a person."""
        want = (", ".join(f"{s}:{c}" for s, c in sorted(self.allow)) if self.allow is not None
                else "the first MAV_TYPE_ONBOARD_CONTROLLER (the companion)")
        heard = ", ".join(f"{s}:{c} (MAV_TYPE {t}{', a ground station' if t == MAV_TYPE_GCS else ''})"
                          for (s, c), t in sorted(self.heard_ids.items()))
        return f"waiting for a commander: {want}; heard {heard or 'no HEARTBEAT'}"

    def refusal_line(self, system: int, component: int, reason: str, detail: str) -> str | None:
        """The stderr line for the first refused command of this source; None after that (and for every
        source after the first :data:`MAX_SOURCES_TOLD`, which one last line announces)."""
        key = (system, component)
        if key in self._told or len(self._told) > MAX_SOURCES_TOLD:
            return None
        self._told.add(key)
        if len(self._told) > MAX_SOURCES_TOLD:
            return (f"refusing rotor commands from more than {MAX_SOURCES_TOLD} sources; the others are counted by "
                    f"reason in the summary, not said here")
        mav_type = self.heard_ids.get(key)
        kind = "" if mav_type is None else f", MAV_TYPE {mav_type}"
        return (f"refusing rotor commands from {system}:{component}{kind}: {reason} ({detail}); "
                f"commanders: {', '.join(f'{s}:{c}' for s, c in sorted(self.commanders)) or 'none yet'} "
                f"({self.source}); said once per source")
