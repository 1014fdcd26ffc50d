"""An in-memory stand-in for :class:`sitl_sim.vehicle.SimVehicle` for the MAVLink core's unit
tests: deterministic, records every call, no physics. The integration tests use the real one."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from rotorlink.dialect import MODE_DIAG_HOVER, MODE_LAND, MODE_POSHOLD


@dataclass(frozen=True)
class Outcome:
    accepted: bool
    reason: str = ""
    temporary: bool = False


@dataclass(frozen=True)
class Event:
    severity: int
    text: str


@dataclass(frozen=True)
class Esc:
    time_s: float
    rpm: tuple[float, float, float, float]
    voltage_v: tuple[float, float, float, float]
    current_a: tuple[float, float, float, float]
    temperature_c: tuple[float, float, float, float]


@dataclass
class FakeVehicle:
    """Arms, climbs instantly, accepts DIAG_HOVER only when airborne; counts calls."""

    ticks: int = 0
    armed: bool = False
    mode: int = MODE_POSHOLD
    altitude_m: float = 0.0
    offsets: list[tuple[float, ...]] = field(default_factory=list)
    companion_beats: int = 0
    calls: list[str] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    esc_draws: int = 0
    params: dict[str, float] = field(
        default_factory=lambda: {
            **{f"SIM_M{m}_KT": 1.0 for m in range(1, 5)},
            **{f"SIM_M{m}_FRIC": 0.0 for m in range(1, 5)},
            "DIAG_MAX_AMP": 0.08,
            "DIAG_TIMEOUT": 0.3,
        }
    )

    physics_dt_s: float = 0.001

    @property
    def time_s(self) -> float:
        return self.ticks * self.physics_dt_s

    @property
    def landed_state(self) -> int:
        return 2 if self.altitude_m > 0 else 1

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return (0.0, 0.0, -self.altitude_m)

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_rad: tuple[float, float, float] = (0.01, -0.02, 0.5)
    body_rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    battery_voltage_v: float = 16.2
    battery_current_a: float = 12.5
    battery_remaining: float = 0.9

    def advance(self, duration_s: float) -> None:
        steps = round(duration_s / self.physics_dt_s)
        assert steps >= 1 and math.isclose(steps * self.physics_dt_s, duration_s)
        self.ticks += steps

    def esc_sample(self) -> Esc:
        self.esc_draws += 1
        return Esc(
            self.time_s,
            (5000.0, 5001.0, 5002.0, 5003.0),
            (16.0,) * 4,
            (3.0,) * 4,
            (40.0, 41.0, 42.0, 43.0),
        )

    def baro_sample(self) -> tuple[float, float]:
        return (101325.0, 15.0)

    def actuator_outputs(self) -> tuple[float, float, float, float]:
        return (0.5, 0.5, 0.5, 0.5)

    def arm(self, arm: bool, force: bool = False) -> Outcome:
        self.calls.append(f"arm:{arm}")
        self.armed = arm
        return Outcome(True)

    def takeoff(self, altitude_m: float) -> Outcome:
        self.calls.append(f"takeoff:{altitude_m}")
        if not self.armed:
            return Outcome(False, "not armed", temporary=True)
        self.altitude_m = 2.5 if math.isnan(altitude_m) else altitude_m
        return Outcome(True)

    def land(self) -> Outcome:
        self.calls.append("land")
        self.mode = MODE_LAND
        return Outcome(True)

    def set_mode(self, custom_mode: int) -> Outcome:
        self.calls.append(f"mode:{custom_mode}")
        if custom_mode == MODE_DIAG_HOVER and self.altitude_m <= 0:
            return Outcome(False, "DIAG_HOVER refused: not airborne", temporary=True)
        if custom_mode not in (MODE_LAND, MODE_POSHOLD, MODE_DIAG_HOVER):
            return Outcome(False, f"unknown mode {custom_mode}")
        self.mode = custom_mode
        self.events.append(Event(6, f"mode {custom_mode}"))
        return Outcome(True)

    def submit_offsets(self, offsets: Sequence[float]) -> None:
        self.offsets.append(tuple(offsets))

    def companion_heartbeat(self) -> None:
        self.companion_beats += 1

    def param_names(self) -> list[str]:
        return list(self.params)

    def get_param(self, name: str) -> float:
        return self.params[name]

    def set_param(self, name: str, value: float) -> float:
        if name not in self.params:
            raise KeyError(name)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"out of range: {value}")
        self.params[name] = value
        return value

    def pop_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out
