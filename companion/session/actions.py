"""Session states, the actions the session returns, and its report.

See :mod:`companion.session` for what each action asks of the service.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.diagnosis import DiagnosisResult
from rotorlink.dialect import MODE_DIAG_HOVER, MODE_LAND, MODE_NAMES, MODE_POSHOLD, mavlink

__all__ = [
    "CUSTOM_MODE_DIAG_HOVER",
    "CUSTOM_MODE_LAND",
    "CUSTOM_MODE_POSHOLD",
    "MAV_LANDED_STATE_IN_AIR",
    "Action",
    "ModeOutcome",
    "ModeRequestStatus",
    "Report",
    "RequestMode",
    "SendOffsets",
    "SendSetpoint",
    "SessionMetadata",
    "SessionState",
    "StateChanged",
    "StopOffsets",
    "TriggerSource",
    "mode_name",
]


# The generic stack's mode numbers, by their names in rotorlink.dialect.
CUSTOM_MODE_POSHOLD = MODE_POSHOLD
CUSTOM_MODE_LAND = MODE_LAND
CUSTOM_MODE_DIAG_HOVER = MODE_DIAG_HOVER
MAV_LANDED_STATE_IN_AIR: int = mavlink.MAV_LANDED_STATE_IN_AIR
#: Gain of the companion's slow heading hold in an offboard session [1/s].
HEADING_GAIN_1_S = 0.5

_MODE_NAMES = MODE_NAMES
_LANDED_NAMES = {0: "landed state unknown", 1: "on ground", 3: "taking off", 4: "landing"}


def mode_name(custom_mode: int | None) -> str:
    """Readable name of a custom mode of docs/INTERFACES.md (``"mode 7"`` if unknown)."""
    if custom_mode is None:
        return "unknown mode"
    return _MODE_NAMES.get(custom_mode, f"mode {custom_mode}")


# ----------------------------------------------------------------------------- states, actions


class SessionState(enum.Enum):
    """Session states; the value is the word used in logs and MQTT events."""

    IDLE = "idle"
    WAITING_FOR_HOVER = "waiting_for_hover"
    REQUESTING_MODE = "requesting_mode"
    RAMP_IN = "ramp_in"
    MEASURING = "measuring"
    RAMP_OUT = "ramp_out"
    RESTORING = "restoring"
    FINISHED = "finished"
    ABORTING = "aborting"
    ABORTED = "aborted"

    @property
    def active(self) -> bool:
        """True while a session runs (not IDLE, FINISHED or ABORTED)."""
        return self not in _INACTIVE


_INACTIVE = frozenset({SessionState.IDLE, SessionState.FINISHED, SessionState.ABORTED})
_EXCITING = frozenset({SessionState.RAMP_IN, SessionState.MEASURING, SessionState.RAMP_OUT})
_IN_DIAG = _EXCITING | {SessionState.REQUESTING_MODE}


class TriggerSource(enum.Enum):
    """Who started a session."""

    AUTO = "auto"
    GROUND_STATION = "ground_station"
    CLI = "cli"


class ModeRequestStatus(enum.Enum):
    """How a mode request ended, as the MAVLink adapter saw it.

    ACCEPTED is MAV_RESULT_ACCEPTED; DENIED is any other final MAV_RESULT
    (DENIED, TEMPORARILY_REJECTED, FAILED, UNSUPPORTED); NO_ANSWER is no ACK
    after the adapter's retries.
    """

    ACCEPTED = "accepted"
    DENIED = "denied"
    NO_ANSWER = "no_answer"


@dataclass(frozen=True, slots=True)
class ModeOutcome:
    """Fed back by the adapter after executing a :class:`RequestMode`.

    ``reason`` is the vehicle's explanation for a refusal (its STATUSTEXT),
    if it gave one. ``temporary`` marks a DENIED that was MAV_RESULT_TEMPORARILY_REJECTED
    ("retrying later should work": PX4's OFFBOARD while it sees no recent setpoint).
    """

    custom_mode: int
    status: ModeRequestStatus
    reason: str | None = None
    temporary: bool = False


@dataclass(frozen=True, slots=True)
class RequestMode:
    """Ask the vehicle for a custom mode (MAV_CMD_DO_SET_MODE, with retries)."""

    custom_mode: int


@dataclass(frozen=True, slots=True)
class SendOffsets:
    """Send one SET_ACTUATOR_CONTROL_TARGET with these per-rotor offsets."""

    offsets: tuple[float, ...]
    time_s: float


@dataclass(frozen=True, slots=True)
class SendSetpoint:
    """Send one SET_POSITION_TARGET_LOCAL_NED: hold point [m, NED] and yaw rate [rad/s].

    Offboard stacks (ArduCopter GUIDED, PX4 OFFBOARD) only: position used,
    velocity, acceleration and yaw angle ignored, yaw rate used (type_mask 1528).
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rate_rad_s: float
    time_s: float


@dataclass(frozen=True, slots=True)
class StopOffsets:
    """Stop streaming offsets (always preceded by zero offsets)."""


@dataclass(frozen=True, slots=True)
class StateChanged:
    """A visible transition: log it, publish it as a session event."""

    old: SessionState
    new: SessionState
    reason: str | None = None


@dataclass(frozen=True)
class SessionMetadata:
    """What history and reports need besides the verdict.

    Local times are the companion's monotonic clock as fed to the session
    (convert to UTC at the adapter); vehicle times are vehicle boot time.
    Means are NaN when no sample was seen.
    """

    trigger: TriggerSource
    started_local_s: float
    finished_local_s: float
    started_vehicle_s: float | None
    finished_vehicle_s: float | None
    excitation_start_vehicle_s: float | None
    measure_start_vehicle_s: float | None
    measure_end_vehicle_s: float | None
    bus_voltage_mean_v: float
    temperature_mean_c: tuple[float, ...]
    esc_samples: int
    actuator_samples: int
    offsets_sent: int
    restore_confirmed: bool | None
    final_state: SessionState
    autopilot: str = "generic"
    excitation_amplitude: float = math.nan
    """Per-motor null-space amplitude measured in the applied outputs while
    measuring (offboard stacks; NaN on generic, where the offsets are exact)."""
    yaw_rate_amplitude_rad_s: float = math.nan
    """The yaw-rate amplitude commanded (offboard stacks)."""
    excitation_bound_by: str = ""
    """What capped the excitation below its target, if anything."""
    esc_rate_hz: tuple[float, ...] = ()
    """Per-ESC rate of fresh samples measured before the session [Hz]."""
    excitation_frequency_hz: float = math.nan
    """Excitation frequency the session ran at (planned from ``esc_rate_hz``) [Hz]."""
    max_excursion_m: float = math.nan
    """Largest horizontal distance from the hold point while exciting [m]."""
    max_altitude_excursion_m: float = math.nan
    """Largest altitude change from the hold point while exciting [m]."""
    max_yaw_excursion_rad: float = math.nan
    """Largest heading change from the hold heading while exciting [rad]."""
    esc_time_jitter_s: float = math.nan
    """Timing noise of ESC samples stamped on arrival (ArduPilot's ESC_TELEMETRY
    has no timestamp) [s]: robust spread of their intervals about the median
    interval, divided by sqrt(2) (each interval carries two stamps' errors)."""
    air_pressure_mean_pa: float = math.nan
    """Mean static pressure of the barometer (SCALED_PRESSURE) over the session [Pa]."""
    air_temperature_mean_c: float = math.nan
    """Mean air temperature of the barometer over the session [degC]."""
    air_density_mean_kg_m3: float = math.nan
    """Air density of the session [kg/m^3]: ``session_air_density_kg_m3`` of
    :mod:`companion.environment` on the barometer means, else on the mean altitude."""
    air_density_source: str = ""
    """Where :attr:`air_density_mean_kg_m3` came from: ``baro``, ``baro_isa_temperature``,
    ``altitude`` (no barometer: the standard atmosphere at the mean GLOBAL_POSITION_INT
    altitude), or empty (neither heard)."""
    offsets_skipped: int = 0
    """Sends of the offset grid skipped because the companion's own loop stalled longer
    than the catch-up window (each stall is logged with its interval)."""


@dataclass(frozen=True)
class Report:
    """A session ended: its result, metadata and (if measured) its features."""

    result: DiagnosisResult
    metadata: SessionMetadata
    features: object | None = None


Action = RequestMode | SendOffsets | SendSetpoint | StopOffsets | StateChanged | Report
