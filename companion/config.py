"""The service configuration: TOML file -> frozen dataclasses, validated.

Public API (what :mod:`companion.cli` and :mod:`companion.service` call)::

    DEFAULT_CONFIG_PATH = Path("/etc/rotor-health/config.toml")
    load_config(path: Path | str | None = None) -> Config
        # None: the default path; missing default file -> all defaults.
        # An explicitly given file that is missing is a ConfigError.
    parse_config(text: str, source: str = "<string>") -> Config
    apply_overrides(cfg: Config, overrides: Mapping[str, Any], source="command line")
        -> Config
        # dotted keys, e.g. {"mavlink.connect": "udpin:0.0.0.0:14540",
        # "state.dir": "/tmp/x", "mqtt.url": "mqtt://h:1883", "trigger.auto": True,
        # "log.level": "debug"}; None values are skipped (flag not given).
    cfg.vehicle_name(sysid: int) -> str              # [mqtt] vehicle or "sys<sysid>"
    cfg.diagnosis_kwargs() -> dict[str, Any]         # keyword arguments for
        # companion.diagnosis.DiagnosisConfig (the [diagnosis] table plus
        # excitation_freq_hz from [session])
    cfg.build_diagnosis_config(factory: Callable[..., T]) -> T
        # factory(**diagnosis_kwargs()), unknown/bad keys -> ConfigError
    cfg.build_session_config() -> companion.session.SessionConfig
        # [session] mapped onto the session core's GateConfig / AbortLimits /
        # ExcitationConfig (degrees -> radians)
    cfg.build_trigger_config() -> companion.trigger.AutoTriggerConfig
    cfg.build_vehicle_config() -> companion.adapters.mavlink.vehicle.VehicleConfig
    cfg.build_history_config() -> companion.environment_model.HistoryConfig
        # [vehicle] mass_kg for the history test's payload covariate
    parse_mqtt_url(url: str) -> MqttEndpoint         # host, port, username, password, tls

Sections (see deploy/config.example.toml for a commented file):
:class:`MavlinkConfig` ``[mavlink]``, :class:`MqttConfig` ``[mqtt]``,
:class:`SessionSection` ``[session]``, :class:`TriggerConfig` ``[trigger]``,
:class:`StateConfig` ``[state]``, :class:`LogConfig` ``[log]`` and the
free-form ``[diagnosis]`` pass-through (:class:`DiagnosisSection`).

Every error is a :class:`companion.errors.ConfigError` with one line naming
the file, the key and what is wrong, e.g.
``/etc/rotor-health/config.toml: [session] measure_s: must be > 0, got -3``.
Unknown sections and keys are errors too (a typo must not silently fall back
to a default on a flying vehicle); ``[diagnosis]`` keys are checked by the
diagnosis core's own config when built. A renamed key (:data:`DEPRECATED_KEYS`)
still works under its old name, with a warning naming the new one.

Relative paths in the file (``signing_key``, ``state.dir``) are taken relative
to the file's directory; on the command line, relative to the working directory.
"""

from __future__ import annotations

import importlib
import logging
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, Union, cast
from urllib.parse import unquote, urlsplit

from companion.errors import ConfigError

if TYPE_CHECKING:
    from companion.adapters.mavlink.vehicle import VehicleConfig as VehicleCoreConfig
    from companion.environment_model import HistoryConfig as HistoryCoreConfig
    from companion.session import SessionConfig as SessionCoreConfig
    from companion.trigger import AutoTriggerConfig as AutoTriggerCoreConfig

__all__ = [
    "DEFAULT_CONFIG_PATH",
    "DEPRECATED_KEYS",
    "Config",
    "DiagnosisSection",
    "LogConfig",
    "MavlinkConfig",
    "MqttConfig",
    "MqttEndpoint",
    "SessionSection",
    "StateConfig",
    "TriggerConfig",
    "VehicleSection",
    "apply_overrides",
    "load_config",
    "parse_config",
    "parse_mqtt_url",
]

DEFAULT_CONFIG_PATH = Path("/etc/rotor-health/config.toml")

#: Renamed keys, per section: old name -> new name. An old name still works and
#: logs a warning naming the new one. The new names are the core dataclass
#: fields' (issue 13, item 7: one vocabulary from the TOML file to the cores).
DEPRECATED_KEYS: dict[str, dict[str, str]] = {
    "session": {
        "duration_s": "measure_s",
        "steady_for_s": "gate_steady_time_s",
        "gate_max_velocity_m_s": "gate_max_horizontal_speed_m_s",
        "gate_max_vertical_velocity_m_s": "gate_max_vertical_speed_m_s",
        "gate_max_altitude_error_m": "gate_max_altitude_change_m",
        "abort_max_excursion_m": "abort_max_horizontal_excursion_m",
    },
}

log = logging.getLogger(__name__)

T = TypeVar("T")

# Validators return None when the value is fine, else what is wrong.
Check = Callable[[Any], str | None]


def _positive(v: Any) -> str | None:
    return None if v > 0 and math.isfinite(v) else f"must be > 0, got {v!r}"


def _non_negative(v: Any) -> str | None:
    return None if v >= 0 and math.isfinite(v) else f"must be >= 0, got {v!r}"


def _between(lo: float, hi: float) -> Check:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"must be between {lo:g} and {hi:g}, got {v!r}"

    return check


def _at_least(lo: float) -> Check:
    def check(v: Any) -> str | None:
        return None if v >= lo else f"must be >= {lo:g}, got {v!r}"

    return check


def _optional(check: Check) -> Check:
    def wrapped(v: Any) -> str | None:
        return None if v is None else check(v)

    return wrapped


def _connect_url(v: Any) -> str | None:
    # The MAVLink layer's own parser is the one truth about --connect syntax.
    from companion.adapters.mavlink.link import parse_connect_url

    try:
        parse_connect_url(str(v))
    except ConfigError as exc:
        return str(exc)
    return None


def _mqtt_url(v: Any) -> str | None:
    if v is None:
        return None
    try:
        parse_mqtt_url(v)
    except ValueError as exc:
        return str(exc)
    return None


def _topic_part(v: Any) -> str | None:
    if v is None:
        return None
    s = str(v)
    if not s or any(c in s for c in "+#/\0") or s != s.strip():
        return f"must be a non-empty MQTT topic level without '/', '+', '#', got {v!r}"
    return None


def _topic_prefix(v: Any) -> str | None:
    s = str(v)
    if not s or any(c in s for c in "+#\0") or s.startswith("/") or s.endswith("/"):
        return f"must be a topic prefix without wildcards or outer '/', got {v!r}"
    return None


def _autopilot(v: Any) -> str | None:
    ok = ("auto", "generic", "ardupilot", "px4")
    return None if v in ok else f"must be one of {', '.join(ok)}, got {v!r}"


def _log_level(v: Any) -> str | None:
    ok = ("debug", "info", "warning", "error", "critical")
    return None if str(v).lower() in ok else f"must be one of {', '.join(ok)}, got {v!r}"


def _opt(default: Any, check: Check | None = None, doc: str = "") -> Any:
    return field(default=default, metadata={"check": check, "doc": doc})


def _deg(rad: float) -> float:
    """A core default in radians as the degrees people write (5.0, not 5.000000000000001)."""
    return round(math.degrees(rad), 9)


@dataclass(frozen=True)
class _CoreDefault:
    """Placeholder default: the default of the core dataclass field ``ref``.

    ``ref`` is ``"module:Class.field"``. Read when a section is first built, so
    that importing this module does not import the cores (numpy, the dialect).
    """

    ref: str
    convert: Callable[[Any], Any] | None = None

    def value(self) -> Any:
        module, _, path = self.ref.partition(":")
        cls_name, _, name = path.partition(".")
        core = getattr(importlib.import_module(module), cls_name)
        default = core.__dataclass_fields__[name].default
        return default if self.convert is None else self.convert(default)


def _core(ref: str, check: Check | None = None, convert: Callable[[Any], Any] | None = None) -> Any:
    """A key that feeds the core field ``ref`` and takes its default from there.

    The default is written once, in the core; ``convert`` maps it to this
    layer's unit (:func:`_deg`).
    """
    return field(default=_CoreDefault(ref, convert), metadata={"check": check, "core": ref})


class _Section:
    """Base of the section dataclasses: resolves the :class:`_CoreDefault` placeholders."""

    def __post_init__(self) -> None:
        for f in fields(cast(Any, self)):
            value = getattr(self, f.name)
            if isinstance(value, _CoreDefault):
                object.__setattr__(self, f.name, value.value())


_VEHICLE = "companion.adapters.mavlink.vehicle.config:VehicleConfig"
_SESSION = "companion.session.config:SessionConfig"
_GATE = "companion.session.config:GateConfig"
_ABORT = "companion.session.config:AbortLimits"
_OFFBOARD = "companion.session.config:OffboardConfig"
_EXCITATION = "companion.excitation:ExcitationConfig"
_DIAGNOSIS = "companion.diagnosis.config:DiagnosisConfig"
_TRIGGER = "companion.trigger:AutoTriggerConfig"


@dataclass(frozen=True)
class MqttEndpoint:
    """A parsed ``mqtt://[user:pass@]host[:port]`` (``mqtts://`` for TLS)."""

    host: str
    port: int
    username: str | None = None
    password: str | None = None
    tls: bool = False


def parse_mqtt_url(url: str) -> MqttEndpoint:
    """Parse an MQTT broker URL; ValueError with the reason when malformed."""
    parts = urlsplit(str(url))
    if parts.scheme not in ("mqtt", "mqtts"):
        raise ValueError(f"must be mqtt://[user:pass@]host:port (or mqtts://), got {url!r}")
    if not parts.hostname:
        raise ValueError(f"has no host, got {url!r}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"must not carry a path or query, got {url!r}")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"has an invalid port, got {url!r}") from None
    tls = parts.scheme == "mqtts"
    return MqttEndpoint(
        host=parts.hostname,
        port=port if port is not None else (8883 if tls else 1883),
        username=unquote(parts.username) if parts.username is not None else None,
        password=unquote(parts.password) if parts.password is not None else None,
        tls=tls,
    )


@dataclass(frozen=True)
class MavlinkConfig(_Section):
    """``[mavlink]``: the link to the autopilot.

    Telemetry rates are what the companion requests with
    MAV_CMD_SET_MESSAGE_INTERVAL: ``fast_rate_hz`` for ESC_STATUS and
    ACTUATOR_OUTPUT_STATUS (>= 100 Hz, i.e. >= 20 samples per 5 Hz excitation
    period, 4x the diagnosis' minimum), ``slow_rate_hz`` for ATTITUDE,
    LOCAL_POSITION_NED and EXTENDED_SYS_STATE. Defaults are the MAVLink
    layer's (``companion.adapters.mavlink.vehicle.VehicleConfig``). ``rx_batch_s``: on UDP
    links, read the socket at most this often while telemetry flows [s] (one
    wake-up per batch instead of per datagram; 0 reads every datagram at once).
    ``sysid`` is the vehicle's system id, which the companion shares (the
    proxy's ``target_system`` and the link's source system).
    """

    connect: str = _opt("udpin:0.0.0.0:14540", _connect_url)
    sysid: int | None = _core(f"{_VEHICLE}.target_system", _optional(_between(1, 255)))
    signing_key: Path | None = field(default=None)
    fast_rate_hz: float = _core(f"{_VEHICLE}.fast_rate_hz", _between(100, 1000))
    slow_rate_hz: float = _core(f"{_VEHICLE}.slow_rate_hz", _between(1, 500))
    esc_info_rate_hz: float = _core(f"{_VEHICLE}.esc_info_rate_hz", _between(0.1, 50))
    # The link's own default is 0 (every datagram at once); the service batches.
    rx_batch_s: float = _opt(0.01, _between(0, 0.05))
    command_timeout_s: float = _core(f"{_VEHICLE}.command_timeout_s", _positive)
    command_retries: int = _core(f"{_VEHICLE}.command_retries", _between(0, 20))
    vehicle_timeout_s: float = _core(f"{_VEHICLE}.vehicle_timeout_s", _positive)


@dataclass(frozen=True)
class MqttConfig:
    """``[mqtt]``: optional fleet reporting (disabled while ``url`` is unset)."""

    url: str | None = _opt(None, _mqtt_url)
    vehicle: str | None = _opt(None, _topic_part)
    topic_prefix: str = _opt("fleet", _topic_prefix)
    client_id: str | None = _opt(None)
    keepalive_s: int = _opt(30, _between(5, 3600))
    backoff_initial_s: float = _opt(0.5, _positive)
    backoff_max_s: float = _opt(30.0, _positive)
    outbox_size: int = _opt(200, _between(1, 100_000))

    @property
    def enabled(self) -> bool:
        """True when a broker URL is configured."""
        return self.url is not None

    @property
    def endpoint(self) -> MqttEndpoint | None:
        """The parsed :attr:`url`, or None when reporting is off."""
        return parse_mqtt_url(self.url) if self.url is not None else None


@dataclass(frozen=True)
class SessionSection(_Section):
    """``[session]``: the excitation, the gate before it and the abort limits.

    ``amplitude`` is the peak per-rotor offset in normalised motor-command
    units (0..1). The default 0.013 is 3 % of the default vehicle's hover
    command (about 0.43): docs/METHOD.md "Reference estimate" sizes the faults of interest
    observable at that level, it stays far below the vehicle's DIAG_MAX_AMP
    (0.08) and the motors' saturation, and, projected on the yaw null space, it
    costs only a small yaw wobble. ``excitation_freq_hz`` 5 Hz sits above the
    vehicle's motion bandwidth and well inside the ESC speed loop's. When the
    ESC telemetry measured before a session is too slow for it, the session
    plans a lower frequency, down to ``min_excitation_freq_hz`` (2 Hz; equal
    to ``excitation_freq_hz``: never); a calibrated vehicle keeps its baseline's.
    ``measure_s`` is the measured part of a session, ramps excluded.

    Every default is the session core's (:mod:`companion.session`: see
    ``SessionConfig``, ``GateConfig`` and ``AbortLimits`` there for their
    reasons; the excitation's in :class:`companion.excitation.ExcitationConfig`).
    The keys are the core fields' names, the gate's with ``gate_`` and the
    abort limits' with ``abort_`` in front where the flat table needs it;
    angles are in degrees here because people write degrees.
    """

    amplitude: float = _core(f"{_EXCITATION}.amplitude", _between(1e-4, 0.2))
    excitation_freq_hz: float = _core(f"{_DIAGNOSIS}.excitation_freq_hz", _between(0.5, 50))
    min_excitation_freq_hz: float = _core(f"{_SESSION}.min_excitation_freq_hz", _between(0.5, 50))
    measure_s: float = _core(f"{_SESSION}.measure_s", _positive)
    ramp_s: float = _core(f"{_EXCITATION}.ramp_s", _non_negative)
    offset_rate_hz: float = _core(f"{_SESSION}.offset_rate_hz", _between(50, 500))
    gate_timeout_s: float = _core(f"{_SESSION}.gate_timeout_s", _positive)
    gate_max_horizontal_speed_m_s: float = _core(f"{_GATE}.max_horizontal_speed_m_s", _positive)
    gate_max_vertical_speed_m_s: float = _core(f"{_GATE}.max_vertical_speed_m_s", _positive)
    gate_max_tilt_deg: float = _core(f"{_GATE}.max_tilt_rad", _between(0.1, 45), _deg)
    gate_max_altitude_change_m: float = _core(f"{_GATE}.max_altitude_change_m", _positive)
    gate_steady_time_s: float = _core(f"{_GATE}.steady_time_s", _non_negative)
    abort_max_tilt_deg: float = _core(f"{_ABORT}.max_tilt_rad", _between(1, 60), _deg)
    abort_max_horizontal_excursion_m: float = _core(
        f"{_ABORT}.max_horizontal_excursion_m", _positive
    )
    abort_max_vertical_excursion_m: float = _core(f"{_ABORT}.max_vertical_excursion_m", _positive)
    heartbeat_timeout_s: float = _core(f"{_GATE}.heartbeat_timeout_s", _positive)
    esc_timeout_s: float = _core(f"{_GATE}.esc_timeout_s", _positive)
    telemetry_timeout_s: float = _core(f"{_GATE}.telemetry_timeout_s", _positive)


@dataclass(frozen=True)
class VehicleSection(_Section):
    """``[vehicle]``: which autopilot stack, and the excitation on real stacks.

    ``autopilot`` ``auto`` takes the stack from HEARTBEAT.autopilot (3 ArduPilot,
    12 PX4, anything else the bundled emulator's generic protocol). On ArduPilot
    and PX4 the excitation is a sinusoidal yaw-rate setpoint in GUIDED / OFFBOARD:
    ``max_yaw_rate_deg_s`` caps its amplitude (the stack's own limits may lower
    it further; the report says which one bound it), ``abort_max_yaw_deg``
    aborts a session whose heading strays that far, ``prestream_s`` is how long
    hold-point setpoints stream before the mode request (PX4 accepts OFFBOARD
    only while setpoints arrive), ``settle_s`` the time the amplitude loop gets
    before measuring. The defaults are :class:`companion.session.OffboardConfig`'s.
    ``payload_kg`` is the payload the vehicle carries on top of its usual
    take-off mass [kg], recorded with every session (the history's
    ``payload_kg``; ``rotor-health diagnose --payload-kg`` overrides it per
    session): the hover levels move with the mass as they do with a fault.
    ``mass_kg`` is the take-off mass without that payload [kg], which the
    history test needs to turn a declared payload into its expected hover-speed
    shift (``ln(1 + payload / mass)``); unset, it is the bundled emulator's
    1.27 kg, so set it for a real vehicle that ever flies with a payload.
    """

    autopilot: str = _core(f"{_VEHICLE}.autopilot", _autopilot)
    max_yaw_rate_deg_s: float = _core(f"{_OFFBOARD}.max_yaw_rate_rad_s", _between(0.5, 360), _deg)
    abort_max_yaw_deg: float = _core(f"{_OFFBOARD}.max_yaw_excursion_rad", _between(1, 180), _deg)
    prestream_s: float = _core(f"{_OFFBOARD}.prestream_s", _between(1, 30))
    settle_s: float = _core(f"{_OFFBOARD}.settle_s", _between(0, 60))
    payload_kg: float = _opt(0.0, _between(0, 100))
    mass_kg: float | None = _opt(None, _optional(_between(0.05, 500)))


@dataclass(frozen=True)
class TriggerConfig(_Section):
    """``[trigger]``: when a session starts by itself.

    ``auto`` is off in code (a session moves the motors: nobody gets one
    without asking) and on in the shipped example config. ``steady_hover_s``
    is longer than the gate's own ``gate_steady_time_s`` so that a session never
    starts on the first calm seconds after a manoeuvre; ``retry_interval_s``
    spaces attempts that ended inconclusive or aborted. Defaults:
    :class:`companion.trigger.AutoTriggerConfig`'s (``auto`` is its ``enabled``).
    """

    auto: bool = _core(f"{_TRIGGER}.enabled")
    steady_hover_s: float = _core(f"{_TRIGGER}.steady_hover_s", _non_negative)
    min_interval_s: float = _core(f"{_TRIGGER}.min_interval_s", _non_negative)
    retry_interval_s: float = _core(f"{_TRIGGER}.retry_interval_s", _non_negative)


@dataclass(frozen=True)
class StateConfig:
    """``[state]``: where history and baseline live (systemd's StateDirectory)."""

    dir: Path = field(default=Path("/var/lib/rotor-health"))


@dataclass(frozen=True)
class LogConfig:
    """``[log]``: log level of the service."""

    level: str = _opt("info", _log_level)


@dataclass(frozen=True)
class DiagnosisSection:
    """``[diagnosis]``: keyword arguments passed through to ``DiagnosisConfig``.

    Lists become tuples (``pairs = [[1, 2], [3, 4]]``). The keys are checked
    by the diagnosis core when :meth:`Config.build_diagnosis_config` runs.
    """

    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Config:
    """The whole configuration; ``source`` names where it came from (for errors)."""

    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)
    session: SessionSection = field(default_factory=SessionSection)
    vehicle: VehicleSection = field(default_factory=VehicleSection)
    trigger: TriggerConfig = field(default_factory=TriggerConfig)
    state: StateConfig = field(default_factory=StateConfig)
    log: LogConfig = field(default_factory=LogConfig)
    diagnosis: DiagnosisSection = field(default_factory=DiagnosisSection)
    source: str = "defaults"

    def vehicle_name(self, sysid: int) -> str:
        """The MQTT ``<vehicle>``: the configured name, else ``sys<sysid>``."""
        return self.mqtt.vehicle if self.mqtt.vehicle is not None else f"sys{sysid}"

    def diagnosis_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``DiagnosisConfig``: ``[diagnosis]`` + the excitation frequency."""
        kwargs = dict(self.diagnosis.options)
        kwargs["excitation_freq_hz"] = self.session.excitation_freq_hz
        return kwargs

    def build_vehicle_config(self) -> VehicleCoreConfig:
        """The MAVLink proxy's config (``companion.adapters.mavlink.vehicle.VehicleConfig``)."""
        from companion.adapters.mavlink.vehicle import VehicleConfig

        m = self.mavlink
        try:
            return VehicleConfig(
                target_system=m.sysid,
                fast_rate_hz=m.fast_rate_hz,
                slow_rate_hz=m.slow_rate_hz,
                esc_info_rate_hz=m.esc_info_rate_hz,
                vehicle_timeout_s=m.vehicle_timeout_s,
                command_timeout_s=m.command_timeout_s,
                command_retries=m.command_retries,
                autopilot=self.vehicle.autopilot,
            )
        except ConfigError as exc:
            raise ConfigError(f"{self.source}: [mavlink] {exc}") from exc

    def build_history_config(self) -> HistoryCoreConfig:
        """The history test's config (``companion.environment_model.HistoryConfig``)."""
        from companion.environment_model import HistoryConfig

        if self.vehicle.mass_kg is None:
            return HistoryConfig()
        return HistoryConfig(vehicle_mass_kg=self.vehicle.mass_kg)

    def build_session_config(self) -> SessionCoreConfig:
        """The session core's config (``companion.session.SessionConfig``) from ``[session]``."""
        # Imported here: importing this module must not pull numpy in.
        from companion.excitation import ExcitationConfig
        from companion.session import AbortLimits, GateConfig, OffboardConfig
        from companion.session import SessionConfig as CoreSessionConfig

        s = self.session
        v = self.vehicle
        try:
            offboard = OffboardConfig(
                max_yaw_rate_rad_s=math.radians(v.max_yaw_rate_deg_s),
                max_yaw_excursion_rad=math.radians(v.abort_max_yaw_deg),
                prestream_s=v.prestream_s,
                settle_s=v.settle_s,
            )
        except ConfigError as exc:
            raise ConfigError(f"{self.source}: [vehicle] {exc}") from exc
        try:
            return CoreSessionConfig(
                excitation=ExcitationConfig(
                    frequency_hz=s.excitation_freq_hz, amplitude=s.amplitude, ramp_s=s.ramp_s
                ),
                measure_s=s.measure_s,
                gate=GateConfig(
                    steady_time_s=s.gate_steady_time_s,
                    max_tilt_rad=math.radians(s.gate_max_tilt_deg),
                    max_horizontal_speed_m_s=s.gate_max_horizontal_speed_m_s,
                    max_vertical_speed_m_s=s.gate_max_vertical_speed_m_s,
                    max_altitude_change_m=s.gate_max_altitude_change_m,
                    heartbeat_timeout_s=s.heartbeat_timeout_s,
                    esc_timeout_s=s.esc_timeout_s,
                    telemetry_timeout_s=s.telemetry_timeout_s,
                ),
                limits=AbortLimits(
                    max_tilt_rad=math.radians(s.abort_max_tilt_deg),
                    max_horizontal_excursion_m=s.abort_max_horizontal_excursion_m,
                    max_vertical_excursion_m=s.abort_max_vertical_excursion_m,
                ),
                gate_timeout_s=s.gate_timeout_s,
                offset_rate_hz=s.offset_rate_hz,
                offboard=offboard,
                min_excitation_freq_hz=min(s.min_excitation_freq_hz, s.excitation_freq_hz),
            )
        except ConfigError as exc:
            raise ConfigError(f"{self.source}: [session] {exc}") from exc

    def build_trigger_config(self) -> AutoTriggerCoreConfig:
        """The automatic policy (``companion.trigger.AutoTriggerConfig``) from ``[trigger]``."""
        from companion.trigger import AutoTriggerConfig

        t = self.trigger
        try:
            return AutoTriggerConfig(
                enabled=t.auto,
                steady_hover_s=t.steady_hover_s,
                min_interval_s=t.min_interval_s,
                retry_interval_s=t.retry_interval_s,
            )
        except ConfigError as exc:
            raise ConfigError(f"{self.source}: [trigger] {exc}") from exc

    def build_diagnosis_config(self, factory: Callable[..., T]) -> T:
        """``factory(**diagnosis_kwargs())`` with errors as one-line ConfigError."""
        try:
            return factory(**self.diagnosis_kwargs())
        except ConfigError as exc:
            raise ConfigError(f"{self.source}: [diagnosis] {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{self.source}: [diagnosis] {exc}") from exc


_SECTIONS: dict[str, type] = {
    "mavlink": MavlinkConfig,
    "mqtt": MqttConfig,
    "session": SessionSection,
    "vehicle": VehicleSection,
    "trigger": TriggerConfig,
    "state": StateConfig,
    "log": LogConfig,
}


def _fail(source: str, section: str, key: str | None, what: str) -> ConfigError:
    where = f"[{section}] {key}" if key else f"[{section}]"
    return ConfigError(f"{source}: {where}: {what}")


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(
    value: Any, typ: Any, *, source: str, section: str, key: str, base_dir: Path | None
) -> Any:
    """Check ``value`` against the annotation ``typ`` (TOML gives us the JSON-ish types)."""
    origin = typing.get_origin(typ)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], source=source, section=section, key=key, base_dir=base_dir)
    if typ is bool:
        if not isinstance(value, bool):
            raise _fail(source, section, key, f"must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(source, section, key, f"must be an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(source, section, key, f"must be a number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise _fail(source, section, key, f"must be a string, got {value!r}")
        return value
    if typ is Path:
        if isinstance(value, Path):
            return value
        if not isinstance(value, str) or not value:
            raise _fail(source, section, key, f"must be a path string, got {value!r}")
        p = Path(value).expanduser()
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        return p
    raise AssertionError(f"unsupported config type {typ!r}")  # pragma: no cover


def _renamed(table: Mapping[str, Any], *, source: str, section: str) -> dict[str, Any]:
    """``table`` with deprecated keys under their new names, each with a warning."""
    renames = DEPRECATED_KEYS.get(section, {})
    out: dict[str, Any] = {}
    for key, value in table.items():
        new = renames.get(key)
        if new is None:
            out[key] = value
            continue
        if new in table:
            raise _fail(source, section, key, f"renamed {new}, which is set too: remove {key}")
        log.warning("%s: [%s] %s is deprecated, use %s", source, section, key, new)
        out[new] = value
    return out


def _build_section(
    cls: type[T], table: Mapping[str, Any], *, source: str, section: str, base_dir: Path | None
) -> T:
    table = _renamed(table, source=source, section=section)
    hints = _field_types(cls)
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    values: dict[str, Any] = {}
    for key, raw in table.items():
        f = known.get(key)
        if f is None:
            raise _fail(source, section, key, f"unknown key (known: {', '.join(sorted(known))})")
        value = _coerce(raw, hints[key], source=source, section=section, key=key, base_dir=base_dir)
        check: Check | None = f.metadata.get("check")
        if check is not None:
            problem = check(value)
            if problem is not None:
                raise _fail(source, section, key, problem)
        values[key] = value
    return cls(**values)


def _cross_checks(cfg: Config) -> None:
    m = cfg.mqtt
    if m.backoff_max_s < m.backoff_initial_s:
        raise _fail(
            cfg.source,
            "mqtt",
            "backoff_max_s",
            f"must be >= backoff_initial_s ({m.backoff_initial_s:g}), got {m.backoff_max_s:g}",
        )
    s = cfg.session
    if 2 * s.ramp_s >= s.measure_s:
        raise _fail(
            cfg.source,
            "session",
            "ramp_s",
            f"ramp-in plus ramp-out (2 x {s.ramp_s:g} s) must be shorter than measure_s "
            f"({s.measure_s:g} s)",
        )
    if s.abort_max_tilt_deg <= s.gate_max_tilt_deg:
        raise _fail(
            cfg.source,
            "session",
            "abort_max_tilt_deg",
            f"must exceed gate_max_tilt_deg ({s.gate_max_tilt_deg:g}), "
            f"got {s.abort_max_tilt_deg:g}",
        )
    if "excitation_freq_hz" in cfg.diagnosis.options:
        raise _fail(
            cfg.source,
            "diagnosis",
            "excitation_freq_hz",
            "set it in [session] (the excitation and its analysis must agree)",
        )


def _tuplify(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def _from_mapping(data: Mapping[str, Any], source: str, base_dir: Path | None) -> Config:
    sections: dict[str, Any] = {}
    for name, table in data.items():
        if name == "diagnosis":
            if not isinstance(table, dict):
                raise _fail(source, name, None, "must be a table")
            sections["diagnosis"] = DiagnosisSection(
                options={k: _tuplify(v) for k, v in table.items()}
            )
            continue
        cls = _SECTIONS.get(name)
        if cls is None:
            known = ", ".join(sorted([*_SECTIONS, "diagnosis"]))
            raise ConfigError(f"{source}: unknown section [{name}] (known: {known})")
        if not isinstance(table, dict):
            raise _fail(source, name, None, "must be a table")
        sections[name] = _build_section(cls, table, source=source, section=name, base_dir=base_dir)
    cfg = Config(**sections, source=source)
    _cross_checks(cfg)
    return cfg


def parse_config(text: str, source: str = "<string>", base_dir: Path | None = None) -> Config:
    """Parse TOML text into a validated :class:`Config`.

    Parameters
    ----------
    text
        The TOML document.
    source
        What to call it in error messages (the file name).
    base_dir
        Directory that relative paths are taken from (None: leave them relative).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    return _from_mapping(data, source, base_dir)


def load_config(path: Path | str | None = None) -> Config:
    """Load the configuration file.

    Parameters
    ----------
    path
        The file; None means :data:`DEFAULT_CONFIG_PATH`, which may be absent
        (then every value is its default). An explicitly named file must exist.

    Raises
    ------
    ConfigError
        Missing explicit file, unreadable file, bad TOML, or a bad value.
    """
    explicit = path is not None
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        if not explicit:
            return Config()
        raise ConfigError(f"{p}: config file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config file: {exc}") from exc
    return parse_config(text, source=str(p), base_dir=p.resolve().parent)


def apply_overrides(
    cfg: Config, overrides: Mapping[str, Any], source: str = "command line"
) -> Config:
    """Return ``cfg`` with dotted-key overrides applied and validated.

    Parameters
    ----------
    cfg
        The configuration loaded from the file.
    overrides
        ``{"section.key": value}``; values that are None are skipped, so a
        CLI can pass every flag unconditionally. Strings for Path fields are
        taken relative to the working directory.
    source
        What to call the overrides in error messages.

    Raises
    ------
    ConfigError
        Unknown key or invalid value, naming ``source`` and the key.
    """
    per_section: dict[str, dict[str, Any]] = {}
    for dotted, value in overrides.items():
        if value is None:
            continue
        section, _, key = dotted.partition(".")
        if not key:
            raise ConfigError(f"{source}: override {dotted!r} must be 'section.key'")
        per_section.setdefault(section, {})[key] = value
    if not per_section:
        return cfg
    changes: dict[str, Any] = {}
    for section, table in per_section.items():
        if section == "diagnosis":
            opts = dict(cfg.diagnosis.options)
            opts.update({k: _tuplify(v) for k, v in table.items()})
            changes["diagnosis"] = DiagnosisSection(options=opts)
            continue
        cls = _SECTIONS.get(section)
        if cls is None:
            raise ConfigError(f"{source}: unknown section {section!r} in override")
        current = getattr(cfg, section)
        # Re-validate the merged table so cross-field rules see the final values.
        merged = {f.name: getattr(current, f.name) for f in fields(current)}
        merged.update(_renamed(table, source=source, section=section))
        merged = {k: v for k, v in merged.items() if v is not None}
        changes[section] = _build_section(
            cls, merged, source=source, section=section, base_dir=Path.cwd()
        )
    new = replace(cfg, **changes)
    _cross_checks(new)
    return new
