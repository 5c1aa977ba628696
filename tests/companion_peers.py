"""Peers for the companion's tests: a bare pymavlink vehicle, the oracle of its commands, sample attitudes.

The vehicle is plain pymavlink (no project code on its side); project code appears only in the oracle, on
the checking side: the command of each answered sample must equal, bit for bit, what
``sitl.runner.build_control_stack(spec).step`` gives for the same decoded sample sequence.
"""

from __future__ import annotations

import math

from pymavlink import mavutil

from controller.types import Attitude
from mavlink_bridge.wire import f32, rpm_to_controls
from sitl.runner import build_control_stack

ML = mavutil.mavlink
TIMEOUT_S = 10.0  # bound of every single wait (the companion's start-up included)


class Vehicle:
    """Stand-in flight model: plain pymavlink, system 1 component 1, listening on ``udpin``."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
        )
        self.mav = self.conn.mav
        self.commands: list = []

    def close(self) -> None:
        self.conn.close()

    def recv(self, mtype: str, timeout: float = TIMEOUT_S):
        msg = self.conn.recv_match(type=mtype, blocking=True, timeout=timeout)
        assert msg is not None, f"no {mtype} within {timeout} s"
        if mtype == "SET_ACTUATOR_CONTROL_TARGET":
            self.commands.append(msg)
        return msg

    def heartbeat(self, status: int = ML.MAV_STATE_ACTIVE) -> None:
        self.mav.heartbeat_send(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_GENERIC, 0, 0, status)

    def attitude(self, ms: int, att: tuple[float, ...]) -> None:
        self.mav.attitude_send(ms, *att)

    def packed_attitude(self, ms: int, att: tuple[float, ...]) -> bytes:
        """One ATTITUDE frame with the next sequence number, not sent."""
        buf = self.mav.attitude_encode(ms, *att).pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def drain_commands(self, timeout: float = 0.3) -> list:
        out = []
        while (msg := self.conn.recv_match(type="SET_ACTUATOR_CONTROL_TARGET", blocking=True, timeout=timeout)):
            out.append(msg)
        return out


class Oracle:
    """The control stack of ``spec``, stepped with the decoded samples the companion should process."""

    def __init__(self, spec):
        self.stack = build_control_stack(spec)
        self.vmin, self.vmax = spec.vehicle.rotor_min_rpm, spec.vehicle.rotor_max_rpm
        self.outputs = []

    def step(self, ms: int, att: tuple[float, ...], reference=None) -> list[float]:
        out = self.stack.step(ms / 1000.0, Attitude(*(f32(v) for v in att)), reference)
        self.outputs.append(out)
        return [f32(c) for c in rpm_to_controls(out.rotor_rpm, self.vmin, self.vmax)]


def sample(k: int) -> tuple[float, ...]:
    """A varied, finite attitude (rad, rad/s) for sample ``k``."""
    return (0.05 * math.sin(0.1 * k), -0.04 * math.cos(0.07 * k), 0.3 + 0.01 * k, 0.2 * math.sin(0.3 * k), -0.1, 0.05)
