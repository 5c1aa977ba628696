"""What the companion offers ground stations besides its loop: live tuning, commands, internals, tlog clock.

* Parameters of our component (191 by default): the controller's gains (:mod:`.tuning`, e.g.
  ``AISMC_K_R``) and ``CMP_INTERNALS_HZ``, the rate of the internals stream. A PARAM_SET takes effect at
  the next sample boundary (before that sample's command is computed), is said on stderr, kept as an
  event and shows in the gains record (``companion_summary.json``: ``gains``, ``param_events``).
* Commands (:mod:`.commands`): SET_MESSAGE_INTERVAL for the internals message sets its rate; the rest is
  answered UNSUPPORTED (or DENIED for REQUEST_MESSAGE: we build no message on request).
* Controller internals (:mod:`.internals`) at ``--internals-rate`` Hz of sample time.
* The tlog clock (:mod:`.tlog_clock`): the vehicle's SYSTEM_TIME sets its epoch.

Behind MAVProxy the messages for us arrive through the flight model's routing (:mod:`.routing`), and
our replies reach the ground station the same way.
"""

from __future__ import annotations

import argparse
from typing import Any, Callable, Sequence

from controller.numbers import is_real
from pymavlink.dialects.v20 import common as _ml  # the dialect every Endpoint speaks (MAVLink 2, common)
from .internals import MODES, InternalsStream
from .params import Param
from .services import ComponentServices
from .tlog_clock import VehicleTimeClock
from .tuning import GainTuner


__all__ = ["CompanionClients", "INTERNALS_RATE_PARAM"]

INTERNALS_RATE_PARAM = "CMP_INTERNALS_HZ"
_MSG_SYSTEM_TIME = _ml.MAVLINK_MSG_ID_SYSTEM_TIME


class CompanionClients:
    """The companion's client services for one run (see the module docstring)."""

    MESSAGE_IDS = frozenset({
        _ml.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, _ml.MAVLINK_MSG_ID_PARAM_REQUEST_READ, _ml.MAVLINK_MSG_ID_PARAM_SET,
        _ml.MAVLINK_MSG_ID_COMMAND_LONG, _ml.MAVLINK_MSG_ID_COMMAND_INT, _MSG_SYSTEM_TIME,
        _ml.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    })

    def __init__(self, spec: Any, options: Any, controller: Any, telemetry_keys: Sequence[str],
                 log: Callable[[str], None]):
        self.log = log
        self.clock = VehicleTimeClock()
        self.internals = InternalsStream(spec.controller.name, telemetry_keys, options.internals,
                                         options.internals_rate_hz)
        self.tuner = GainTuner(controller)
        params = self.tuner.params() + [Param(INTERNALS_RATE_PARAM, self.internals.rate_hz, self._set_rate,
                                              "Hz of sample time, 0 = off")]
        self.services = ComponentServices(options.system_id, options.component_id, params, messages={},
                                          set_interval=self.internals.set_interval_us)
        self.pending_sets = self.services.params.pending  # the list itself: the loop tests it per sample
        self.events: list[dict[str, Any]] = []
        self._t_s: float | None = None

    @staticmethod
    def check_options(internals: str, rate_hz: float) -> None:
        if internals not in MODES:
            raise ValueError(f"CompanionOptions.internals must be one of {', '.join(MODES)}, got {internals!r}")
        if not is_real(rate_hz, ge=0.0):
            raise ValueError(f"CompanionOptions.internals_rate_hz must be a finite number >= 0, got {rate_hz!r}")

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--internals", choices=MODES, default="array",
                       help="controller internals (sigma, s, Theta estimates, torque) as one DEBUG_FLOAT_ARRAY "
                            "or one NAMED_VALUE_FLOAT per value")
        p.add_argument("--internals-rate", type=float, default=0.0, metavar="HZ",
                       help=f"send the internals at this rate of sample time (0: off; parameter {INTERNALS_RATE_PARAM})")

    def _set_rate(self, value: float) -> float:
        self.internals.set_rate(value, self._t_s)
        return value

    def on_message(self, msg: Any, from_vehicle: bool, ep: Any) -> None:
        """A received message of :attr:`MESSAGE_IDS`: answer it (replies sent on ``ep``)."""
        if msg.get_msgId() == _MSG_SYSTEM_TIME:
            if from_vehicle:
                self.clock.system_time(msg.time_unix_usec, msg.time_boot_ms)
            return
        for reply in self.services.handle(msg).replies:
            ep.send(reply)
        table = self.services.params  # a SET_MESSAGE_INTERVAL may have changed the rate: the parameter follows
        table.params[-1].value = self.internals.rate_hz

    def commit(self, t_s: float, ep: Any) -> None:
        """The sample boundary at ``t_s``: apply the queued parameter sets, answer, log each."""
        self._t_s = t_s
        replies, changes = self.services.commit()
        for reply in replies:
            ep.send(reply)
        for c in changes:
            event = {"t_s": t_s, "event": "param_set", **c.as_dict()}
            self.events.append(event)
            verdict = "" if c.error is None else f" refused ({c.error}); still {c.new:g}"
            self.log(f"param set {c.name} = {c.requested:g} by {c.by[0]}:{c.by[1]} at the sample t={t_s:.3f} s"
                     f"{verdict if verdict else f' (was {c.old:g})'}")

    def send_internals(self, t_s: float, telemetry: Sequence[float], torque: Sequence[float], ep: Any) -> None:
        msgs = self.internals.messages(t_s, (*telemetry, *torque))
        if len(msgs) == 1:
            ep.send(msgs[0])
        else:
            ep.send_many(msgs)

    def summary(self) -> dict[str, Any]:
        return {
            "gains": self.tuner.record([e for e in self.events if e["accepted"]]),
            "param_events": self.events,
            "clients": self.services.summary(),
            "internals": self.internals.summary(),
        }
