"""The session's configuration: gate, abort limits, offboard excitation, timing.

Frozen dataclasses, validated on construction (:class:`~companion.errors.ConfigError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.errors import ConfigError
from companion.excitation import ExcitationConfig

__all__ = [
    "AbortLimits",
    "GateConfig",
    "OffboardConfig",
    "SessionConfig",
]


# ----------------------------------------------------------------------------- configuration


def _check_positive(problems: list[str], **values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0):
            problems.append(f"{name} must be > 0 (got {v})")


@dataclass(frozen=True)
class GateConfig:
    """When the vehicle counts as "in steady hover" (the session's gate).

    Attributes
    ----------
    steady_time_s
        The motion limits must have held for this long [vehicle s].
    max_tilt_rad
        Largest tilt (angle between body z and vertical) in steady hover.
        5 deg: a hovering quad in light wind sits well inside it.
    max_horizontal_speed_m_s, max_vertical_speed_m_s
        Velocity limits (LOCAL_POSITION_NED).
    max_altitude_change_m
        Largest altitude excursion within the steady interval.
    heartbeat_timeout_s
        No vehicle HEARTBEAT for this long [local s] while its other reports
        keep arriving = the heartbeat is lost (3 missed 1 Hz beats, the usual
        MAVLink convention).
    esc_timeout_s
        No valid sample from an ESC for this long [local s] while the
        vehicle's other reports keep arriving = that ESC's telemetry is lost
        (at >= 100 Hz, 0.5 s is 50 lost messages).
    telemetry_timeout_s
        Same for ATTITUDE and LOCAL_POSITION_NED [local s], without which
        excursions cannot be watched; and no report of any kind for this long,
        up to the service's last read of its socket, = "vehicle link lost".
        Each stream is judged against newer reports, not the clock, so the
        companion's own stalls (a starved event loop) blame no stream.
    """

    steady_time_s: float = 5.0
    max_tilt_rad: float = math.radians(5.0)
    max_horizontal_speed_m_s: float = 0.5
    max_vertical_speed_m_s: float = 0.3
    max_altitude_change_m: float = 0.5
    heartbeat_timeout_s: float = 3.0
    esc_timeout_s: float = 0.5
    telemetry_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        problems: list[str] = []
        if not (math.isfinite(self.steady_time_s) and self.steady_time_s >= 0):
            problems.append(f"steady_time_s must be >= 0 (got {self.steady_time_s})")
        _check_positive(
            problems,
            max_tilt_rad=self.max_tilt_rad,
            max_horizontal_speed_m_s=self.max_horizontal_speed_m_s,
            max_vertical_speed_m_s=self.max_vertical_speed_m_s,
            max_altitude_change_m=self.max_altitude_change_m,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
            esc_timeout_s=self.esc_timeout_s,
            telemetry_timeout_s=self.telemetry_timeout_s,
        )
        if problems:
            raise ConfigError("invalid gate config: " + "; ".join(problems))


@dataclass(frozen=True)
class AbortLimits:
    """Excursions that abort a running session.

    The excitation is in the mixer's null space, so in DIAG_HOVER the vehicle
    should hold attitude and position as in POSHOLD; these limits are well
    above what steady hover shows (the gate's) and well below trouble.
    """

    max_tilt_rad: float = math.radians(15.0)
    max_horizontal_excursion_m: float = 2.0
    max_vertical_excursion_m: float = 1.0

    def __post_init__(self) -> None:
        problems: list[str] = []
        _check_positive(
            problems,
            max_tilt_rad=self.max_tilt_rad,
            max_horizontal_excursion_m=self.max_horizontal_excursion_m,
            max_vertical_excursion_m=self.max_vertical_excursion_m,
        )
        if problems:
            raise ConfigError("invalid abort limits: " + "; ".join(problems))


@dataclass(frozen=True)
class OffboardConfig:
    """The excitation through a stack's offboard mode (ardupilot, px4).

    Attributes
    ----------
    max_yaw_rate_rad_s
        The companion's own cap on the yaw-rate amplitude [rad/s]; the
        stack's limits may lower it (:func:`companion.offboard.plan_yaw_rate`).
    initial_yaw_rate_rad_s
        First yaw-rate amplitude of the amplitude loop [rad/s]: small, so the
        loop approaches the target from below.
    prestream_s
        Hold-point setpoints stream this long [vehicle s] before the mode
        request: PX4 accepts OFFBOARD only while setpoints already arrive
        (its offboard-signal check), and ArduCopter ignores them outside GUIDED.
    settle_s
        Time at full ramp for the amplitude loop before measuring [vehicle s].
    max_yaw_excursion_rad
        Abort when the heading leaves the hold heading by more [rad].
    rate_probe_s
        After this long [local s] with the vehicle otherwise ready, ESC
        telemetry that is missing or too slow ends the session as
        inconclusive at once instead of waiting for the gate timeout.
    """

    max_yaw_rate_rad_s: float = math.radians(30.0)
    initial_yaw_rate_rad_s: float = math.radians(3.0)
    prestream_s: float = 1.5
    settle_s: float = 4.0
    max_yaw_excursion_rad: float = math.radians(20.0)
    rate_probe_s: float = 5.0

    def __post_init__(self) -> None:
        problems: list[str] = []
        _check_positive(
            problems,
            max_yaw_rate_rad_s=self.max_yaw_rate_rad_s,
            initial_yaw_rate_rad_s=self.initial_yaw_rate_rad_s,
            prestream_s=self.prestream_s,
            max_yaw_excursion_rad=self.max_yaw_excursion_rad,
            rate_probe_s=self.rate_probe_s,
        )
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            problems.append(f"settle_s must be >= 0 (got {self.settle_s})")
        if self.prestream_s < 1.0:
            problems.append("prestream_s must be >= 1 s (PX4 needs setpoints before OFFBOARD)")
        if problems:
            raise ConfigError("invalid offboard config: " + "; ".join(problems))


@dataclass(frozen=True)
class SessionConfig:
    """Session timing and limits.

    Attributes
    ----------
    n_rotors
        ESC channels watched and fed.
    excitation
        Frequency, amplitude, ramps and pattern of the offsets.
    measure_s
        Measuring interval [vehicle s].
    measure_align_s
        The measuring interval starts on a multiple of this [vehicle s]
        (the diagnosis' window grid step, 1 s by default) so that no window
        is cut by the start; 0 disables alignment. The excitation runs at
        full amplitude between the end of the ramp-in and that start.
    gate
        Steady-hover gate and loss timeouts.
    limits
        Abort limits.
    gate_timeout_s
        Longest wait for the gate [local s] (``diagnose --timeout``).
    mode_request_timeout_s
        Longest wait for a mode request's outcome [local s]; the adapter's
        own retries normally answer well before.
    mode_confirm_timeout_s
        After DIAG_HOVER is accepted, a HEARTBEAT must show it within this
        [local s] (heartbeats are 1 Hz).
    mode_confirm_grace_s
        A POSHOLD heartbeat received this soon after the acceptance [local s]
        is taken as sent before the switch, not as a mode change.
    restore_timeout_s
        Longest wait for POSHOLD to be confirmed when leaving [local s].
    offset_rate_hz
        Target rate of SendOffsets (generic) or SendSetpoint (offboard stacks)
        [per vehicle s]; both protocols need >= 50.
    offboard
        The excitation through an offboard mode (ardupilot, px4 stacks).
    min_excitation_freq_hz
        Lowest excitation frequency [Hz] the gate may plan when the measured
        ESC telemetry is too slow for ``excitation.frequency_hz`` (the band is
        ``[min_excitation_freq_hz, excitation.frequency_hz]``; equal: never lower).
        2 Hz: the yaw swing of the null-space excitation grows as 1/f^2
        (6x that of 5 Hz) and below it approaches the attitude loops' band.
    """

    n_rotors: int = 4
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    measure_s: float = 20.0
    measure_align_s: float = 1.0
    gate: GateConfig = field(default_factory=GateConfig)
    limits: AbortLimits = field(default_factory=AbortLimits)
    gate_timeout_s: float = 300.0
    mode_request_timeout_s: float = 10.0
    mode_confirm_timeout_s: float = 3.0
    mode_confirm_grace_s: float = 0.5
    restore_timeout_s: float = 5.0
    offset_rate_hz: float = 60.0
    offboard: OffboardConfig = field(default_factory=OffboardConfig)
    min_excitation_freq_hz: float = 2.0

    def __post_init__(self) -> None:
        problems: list[str] = []
        f_min = self.min_excitation_freq_hz
        if not (math.isfinite(f_min) and 0.0 < f_min <= self.excitation.frequency_hz):
            problems.append(
                f"min_excitation_freq_hz must be in (0, {self.excitation.frequency_hz:g}] Hz"
                f" (the excitation frequency), got {f_min}"
            )
        if self.n_rotors < 2:
            problems.append("n_rotors must be >= 2")
        if len(self.excitation.pattern) != self.n_rotors:
            problems.append(
                f"excitation pattern has {len(self.excitation.pattern)} entries,"
                f" n_rotors is {self.n_rotors}"
            )
        _check_positive(
            problems,
            measure_s=self.measure_s,
            gate_timeout_s=self.gate_timeout_s,
            mode_request_timeout_s=self.mode_request_timeout_s,
            mode_confirm_timeout_s=self.mode_confirm_timeout_s,
            restore_timeout_s=self.restore_timeout_s,
        )
        if not (math.isfinite(self.measure_align_s) and self.measure_align_s >= 0):
            problems.append("measure_align_s must be >= 0")
        if not (math.isfinite(self.mode_confirm_grace_s) and self.mode_confirm_grace_s >= 0):
            problems.append("mode_confirm_grace_s must be >= 0")
        if not (math.isfinite(self.offset_rate_hz) and self.offset_rate_hz >= 50.0):
            problems.append(f"offset_rate_hz must be >= 50, got {self.offset_rate_hz}")
        if problems:
            raise ConfigError("invalid session config: " + "; ".join(problems))
