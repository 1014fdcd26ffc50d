"""Typed vehicle telemetry as the companion sees it: the seam between the MAVLink
adapter (which builds these from messages) and the pure session / diagnosis core
(which consumes them).

Every report carries ``received_s``: the companion's monotonic clock at receipt
(a fake clock in tests). Reports that the vehicle timestamps also carry
``time_s``: vehicle boot time in seconds, which is what the lock-in uses, so a
jittery radio link or an emulator at ``--speedup 10`` changes nothing.
Per-rotor tuples are indexed by rotor (index 0 = rotor 1); a missing value is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ActuatorReport",
    "AirDataReport",
    "AttitudeReport",
    "CommandAckReport",
    "EscInfoReport",
    "EscReport",
    "ExtendedStateReport",
    "GlobalPositionReport",
    "HeartbeatReport",
    "PositionReport",
    "StatusTextReport",
    "TelemetryReport",
]


@dataclass(frozen=True, slots=True)
class EscReport:
    """Per-rotor ESC telemetry (ESC_STATUS, or ArduPilot's ESC_TELEMETRY_1_TO_4)."""

    received_s: float
    time_s: float
    rpm: tuple[float, ...]
    voltage_v: tuple[float, ...]
    current_a: tuple[float, ...]
    source: str = "ESC_STATUS"
    sample_count: tuple[int, ...] = ()
    """Per-ESC packet counters where the message has them (ESC_TELEMETRY ``count``):
    a counter that moved marks a fresh sample even when every value repeats."""


@dataclass(frozen=True, slots=True)
class ActuatorReport:
    """Normalised motor commands actually applied (0..1), excitation included.

    From ACTUATOR_OUTPUT_STATUS, or ArduPilot's SERVO_OUTPUT_RAW mapped to 0..1.
    """

    received_s: float
    time_s: float
    command: tuple[float, ...]
    source: str = "ACTUATOR_OUTPUT_STATUS"


@dataclass(frozen=True, slots=True)
class EscInfoReport:
    """ESC temperatures [degC] and failure flags (ESC_INFO)."""

    received_s: float
    time_s: float
    temperature_c: tuple[float, ...]
    failure_flags: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class AirDataReport:
    """The barometer (SCALED_PRESSURE): static pressure [Pa] and air temperature [degC].

    ``temperature_c`` is NaN when the vehicle sends none (0 cdegC with a zero
    pressure, or a non-finite value).
    """

    received_s: float
    time_s: float
    pressure_pa: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class AttitudeReport:
    """ATTITUDE: Euler angles [rad] and body rates [rad/s]."""

    received_s: float
    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float


@dataclass(frozen=True, slots=True)
class PositionReport:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s], z down."""

    received_s: float
    time_s: float
    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float


@dataclass(frozen=True, slots=True)
class GlobalPositionReport:
    """GLOBAL_POSITION_INT's altitudes [m]: AMSL and above home (the air-density fallback)."""

    received_s: float
    time_s: float
    altitude_amsl_m: float
    relative_altitude_m: float


@dataclass(frozen=True, slots=True)
class HeartbeatReport:
    """The vehicle's HEARTBEAT (autopilot component only)."""

    received_s: float
    armed: bool
    custom_mode: int
    system_status: int
    base_mode: int = 0


@dataclass(frozen=True, slots=True)
class ExtendedStateReport:
    """EXTENDED_SYS_STATE: MAV_LANDED_STATE (1 on ground, 2 in air, 3 takeoff, 4 landing)."""

    received_s: float
    landed_state: int


@dataclass(frozen=True, slots=True)
class CommandAckReport:
    """COMMAND_ACK addressed to us."""

    received_s: float
    command: int
    result: int


@dataclass(frozen=True, slots=True)
class StatusTextReport:
    """A STATUSTEXT from the vehicle (reassembled if chunked)."""

    received_s: float
    severity: int
    text: str


TelemetryReport = (
    EscReport
    | ActuatorReport
    | EscInfoReport
    | AirDataReport
    | AttitudeReport
    | PositionReport
    | GlobalPositionReport
    | HeartbeatReport
    | ExtendedStateReport
    | CommandAckReport
    | StatusTextReport
)
