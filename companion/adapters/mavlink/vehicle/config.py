"""The vehicle proxy's configuration."""

from __future__ import annotations

from dataclasses import dataclass

from companion.errors import ConfigError
from rotorlink.stacks import STACKS

__all__ = ["VehicleConfig"]


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """How the proxy talks to the vehicle. Rates in Hz, times in seconds."""

    target_system: int | None = None
    """The vehicle's system id; None: adopt the first autopilot heartbeat's."""
    rotor_count: int = 4
    fast_rate_hz: float = 200.0
    """ESC_STATUS and ACTUATOR_OUTPUT_STATUS (>= 100 Hz for the lock-in)."""
    slow_rate_hz: float = 20.0
    """ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE."""
    esc_info_rate_hz: float = 5.0
    air_data_rate_hz: float = 2.0
    """SCALED_PRESSURE (pressure and air temperature)."""
    heartbeat_period_s: float = 1.0
    vehicle_timeout_s: float = 3.0
    """No vehicle heartbeat for this long: disconnected (and a reboot on return)."""
    stream_silence_s: float = 1.0
    """A requested stream silent for this long (or 3 periods) is requested again."""
    stream_retry_max_s: float = 30.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    subscriber_queue: int = 4096
    request_streams: bool = True
    autopilot: str = "auto"
    """``auto`` (from HEARTBEAT.autopilot), ``generic``, ``ardupilot`` or ``px4``."""
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    """Motor PWM range that maps SERVO_OUTPUT_RAW (and PX4's ACTUATOR_OUTPUT_STATUS,
    which carries PWM on real PX4) to 0..1; the service reads the vehicle's own
    (ArduPilot MOT_PWM_MIN / MOT_PWM_MAX, PX4 PWM_MAIN_MINn / PWM_MAIN_MAXn)."""

    def __post_init__(self) -> None:
        if self.autopilot != "auto" and self.autopilot not in STACKS:
            raise ConfigError(
                f"autopilot must be auto or one of {', '.join(STACKS)}, got {self.autopilot!r}"
            )
        if not 0 <= self.pwm_min_us < self.pwm_max_us:
            raise ConfigError(
                f"pwm range must satisfy 0 <= min < max, got {self.pwm_min_us}..{self.pwm_max_us}"
            )
        if not 1 <= self.rotor_count <= 8:
            raise ConfigError(f"rotor_count must be 1..8, got {self.rotor_count}")
        for name in ("fast_rate_hz", "slow_rate_hz", "esc_info_rate_hz", "air_data_rate_hz"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        for name in (
            "heartbeat_period_s",
            "vehicle_timeout_s",
            "stream_silence_s",
            "stream_retry_max_s",
            "command_timeout_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        if self.command_retries < 0 or self.subscriber_queue < 1:
            raise ConfigError("command_retries must be >= 0 and subscriber_queue >= 1")
