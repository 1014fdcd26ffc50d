"""Drive a personality's sans-I/O face: no sockets, simulated time only."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rotorlink.dialect import mavlink
from sitl_sim.mavlink import HomePosition, MavlinkVehicle
from sitl_sim.personality.select import build_face
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.mavlink.test_vehicle import Peer, deliver

GCS = (255, 190)
F_EXC_HZ = 5.0
NULL = np.array([1.0, 1.0, -1.0, -1.0])
#: type_mask 1528: position and yaw rate used; velocity, acceleration, yaw ignored.
MASK_POS_YAW_RATE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)


class Rig:
    """One personality's face, one ground-station peer on link 0."""

    def __init__(self, autopilot: str, *, noise: str = "none", esc_rate_hz: float | None = None):
        self.sim = SimVehicle(noise=noise, seed=3)
        self.face: MavlinkVehicle = build_face(
            autopilot, self.sim, n_links=1, home=HomePosition(), esc_rate_hz=esc_rate_hz
        )
        self.gcs = Peer(self.face, 0, GCS)
        self.run(0.5)

    @property
    def t(self) -> float:
        return self.face.time_s

    def run(self, duration_s: float) -> None:
        self.face.advance_to(self.face.time_s + duration_s)
        deliver(self.face, self.gcs)

    def run_until(self, cond: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> float:
        end = self.t + timeout_s
        while self.t < end:
            self.run(step_s)
            if cond():
                return self.t
        raise AssertionError(f"condition not met within {timeout_s} s")

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        mark = len(self.gcs.received)
        self.gcs.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        deliver(self.face, self.gcs)
        acks = [
            m
            for m in self.gcs.received[mark:]
            if m.get_type() == "COMMAND_ACK" and m.command == cmd
        ]
        assert len(acks) == 1, acks
        return int(acks[0].result)

    def set_param(self, name: str, value: float) -> float:
        self.gcs.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
        deliver(self.face, self.gcs)
        (echo,) = [m for m in self.gcs.of_type("PARAM_VALUE") if m.param_id == name][-1:]
        return float(echo.param_value)

    def set_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL; the ACK's result."""
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def get_interval(self, msg_id: int) -> int:
        """MAV_CMD_GET_MESSAGE_INTERVAL; the ACK's result (the answer is a MESSAGE_INTERVAL)."""
        return self.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)

    def set_rate(self, msg_id: int, hz: float) -> None:
        assert self.set_interval(msg_id, 1e6 / hz) == mavlink.MAV_RESULT_ACCEPTED

    def heartbeat(self) -> Any:
        self.run(1.0)
        return self.gcs.of_type("HEARTBEAT")[-1]

    def setpoint(
        self,
        xyz: tuple[float, float, float],
        *,
        yaw_rate: float = 0.0,
        mask: int = MASK_POS_YAW_RATE,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
        yaw: float = 0.0,
    ) -> None:
        self.gcs.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                int(self.t * 1000), 1, 1, frame, mask, *xyz, 0, 0, 0, 0, 0, 0, yaw, yaw_rate
            )
        )

    def since(self, mark: int, type_: str) -> list[Any]:
        return [m for m in self.gcs.received[mark:] if m.get_type() == type_]

    def excite(
        self, amp_deg_s: float, duration_s: float, rate_hz: float = 50.0
    ) -> tuple[int, float, float]:
        """Stream position-hold + sinusoidal yaw-rate setpoints; return (log mark, t0, t1)."""
        hold = self.sim.position_ned_m
        mark = len(self.gcs.received)
        t0 = self.t
        dt = 1.0 / rate_hz
        while self.t < t0 + duration_s - 1e-9:
            w = math.radians(amp_deg_s) * math.sin(2 * math.pi * F_EXC_HZ * (self.t - t0))
            self.setpoint(hold, yaw_rate=w)
            self.run(dt)
        return mark, t0, self.t


def lockin(t: np.ndarray, x: np.ndarray, f_hz: float = F_EXC_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude and phase per column of the ``f_hz`` component (least squares, sin cos 1 t)."""
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t - t[0]])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return np.hypot(coef[0], coef[1]), np.arctan2(coef[1], coef[0])


def pattern_of(amp: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Signed per-motor amplitude relative to motor 1 (+ in phase, - in antiphase)."""
    sign = np.where(np.cos(phase - phase[0]) > 0, 1.0, -1.0)
    return np.asarray(sign * amp / amp[0], dtype=float)
