"""Config loading: defaults, the shipped example, one-line errors, CLI overrides."""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import pytest

from companion import config as config_mod
from companion.config import (
    Config,
    MqttConfig,
    apply_overrides,
    load_config,
    parse_config,
    parse_mqtt_url,
)
from companion.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "config.example.toml"


def test_defaults_when_default_file_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(config_mod, "DEFAULT_CONFIG_PATH", tmp_path / "absent.toml")
    cfg = load_config(None)
    assert cfg == Config()
    assert cfg.mavlink.connect == "udpin:0.0.0.0:14540"
    assert cfg.mavlink.sysid is None
    assert cfg.trigger.auto is False
    assert cfg.state.dir == Path("/var/lib/rotor-health")
    assert not cfg.mqtt.enabled


def test_missing_explicit_file_is_an_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=r"nope\.toml: config file not found"):
        load_config(missing)


def test_shipped_example_parses_and_turns_auto_trigger_on() -> None:
    cfg = load_config(EXAMPLE)
    assert cfg.trigger.auto is True
    assert cfg.session.excitation_freq_hz == 5.0
    assert cfg.session.amplitude == pytest.approx(0.013)
    # Every key the example sets explicitly equals the code default, except the
    # trigger: the example documents the defaults rather than inventing others.
    assert cfg.session == Config().session
    assert cfg.mavlink == Config().mavlink
    assert cfg.diagnosis_kwargs()["window_periods"] == 10


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("[session]\nmeasure_s = -3\n", r"cfg\.toml: \[session\] measure_s: must be > 0"),
        ("[session]\nmeasure_s = 'long'\n", r"\[session\] measure_s: must be a number"),
        ("[trigger]\nauto = 1\n", r"\[trigger\] auto: must be true or false"),
        ("[mavlink]\nsysid = 300\n", r"\[mavlink\] sysid: must be between 1 and 255"),
        ("[mavlink]\nsysid = 1.5\n", r"\[mavlink\] sysid: must be an integer"),
        ("[mavlink]\nconnect = 'http:1.2.3.4:80'\n", r"\[mavlink\] connect: .*scheme must be"),
        ("[mavlink]\nconnect = 'udpin:0.0.0.0:99999'\n", r"\[mavlink\] connect: .*HOST:PORT"),
        ("[mavlink]\nfast_rate_hz = 50\n", r"\[mavlink\] fast_rate_hz: must be between 100"),
        ("[mavlink]\nbogus = 1\n", r"\[mavlink\] bogus: unknown key"),
        ("[mavlnk]\nconnect = 'x'\n", r"unknown section \[mavlnk\]"),
        ("[mqtt]\nurl = 'http://h:1'\n", r"\[mqtt\] url: must be mqtt://"),
        ("[mqtt]\nvehicle = 'a/b'\n", r"\[mqtt\] vehicle: must be a non-empty MQTT topic level"),
        ("[mqtt]\nbackoff_max_s = 0.1\n", r"\[mqtt\] backoff_max_s: must be >= backoff_initial_s"),
        ("[session]\nramp_s = 10\n", r"\[session\] ramp_s: ramp-in plus ramp-out"),
        ("[log]\nlevel = 'loud'\n", r"\[log\] level: must be one of"),
        ("[diagnosis]\nexcitation_freq_hz = 7\n", r"\[diagnosis\] excitation_freq_hz: set it in"),
        ("[session\n", r"cfg\.toml: not valid TOML"),
        ("session = 3\n", r"\[session\]: must be a table"),
    ],
)
def test_errors_are_one_line_and_name_file_and_key(tmp_path: Path, text: str, pattern: str) -> None:
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))


def test_relative_paths_are_relative_to_the_file(tmp_path: Path) -> None:
    path = tmp_path / "etc" / "cfg.toml"
    path.parent.mkdir()
    path.write_text("[mavlink]\nsigning_key = 'key.bin'\n[state]\ndir = 'state'\n")
    cfg = load_config(path)
    assert cfg.mavlink.signing_key == path.parent.resolve() / "key.bin"
    assert cfg.state.dir == path.parent.resolve() / "state"


def test_overrides_win_over_the_file_and_none_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "cfg.toml"
    path.write_text("[mavlink]\nconnect = 'udpin:0.0.0.0:14540'\n[trigger]\nauto = true\n")
    cfg = apply_overrides(
        load_config(path),
        {
            "mavlink.connect": "tcp:127.0.0.1:5760",
            "state.dir": str(tmp_path / "st"),
            "mqtt.url": "mqtt://u:p%40ss@broker:1884",
            "trigger.auto": None,
            "log.level": "debug",
        },
    )
    assert cfg.mavlink.connect == "tcp:127.0.0.1:5760"
    assert cfg.state.dir == tmp_path / "st"
    assert cfg.trigger.auto is True
    assert cfg.log.level == "debug"
    ep = cfg.mqtt.endpoint
    assert ep is not None
    assert (ep.host, ep.port, ep.username, ep.password, ep.tls) == (
        "broker",
        1884,
        "u",
        "p@ss",
        False,
    )


def test_bad_override_names_the_command_line() -> None:
    with pytest.raises(ConfigError, match=r"command line: \[mavlink\] connect"):
        apply_overrides(Config(), {"mavlink.connect": "bogus"})
    with pytest.raises(ConfigError, match="unknown section"):
        apply_overrides(Config(), {"nosuch.key": 1})
    with pytest.raises(ConfigError, match=r"\[state\] bogus: unknown key"):
        apply_overrides(Config(), {"state.bogus": 1})


def test_vehicle_name_default_and_configured() -> None:
    assert Config().vehicle_name(7) == "sys7"
    cfg = parse_config("[mqtt]\nvehicle = 'quad-07'\n")
    assert cfg.vehicle_name(7) == "quad-07"


def test_mqtt_url_forms() -> None:
    assert parse_mqtt_url("mqtt://h").port == 1883
    assert parse_mqtt_url("mqtts://h").port == 8883
    assert parse_mqtt_url("mqtts://h").tls
    with pytest.raises(ValueError, match="no host"):
        parse_mqtt_url("mqtt://:1883")
    with pytest.raises(ValueError, match="invalid port"):
        parse_mqtt_url("mqtt://h:notaport")


def test_diagnosis_passthrough_builds_with_a_factory() -> None:
    cfg = parse_config("[diagnosis]\nwindow_periods = 12\npairs = [[1, 2], [3, 4]]\n", "f.toml")

    def factory(
        *, excitation_freq_hz: float, window_periods: int, pairs: object
    ) -> dict[str, object]:
        return {"f": excitation_freq_hz, "n": window_periods, "pairs": pairs}

    built = cfg.build_diagnosis_config(factory)
    assert built == {"f": 5.0, "n": 12, "pairs": ((1, 2), (3, 4))}

    bad = parse_config("[diagnosis]\nno_such_knob = 1\n", "f.toml")
    with pytest.raises(ConfigError, match=r"f\.toml: \[diagnosis\] .*no_such_knob"):
        bad.build_diagnosis_config(factory)


def test_vehicle_config_builds_the_mavlink_type() -> None:
    vehicle_mod = pytest.importorskip("companion.adapters.mavlink.vehicle")
    cfg = parse_config("[mavlink]\nsysid = 7\nfast_rate_hz = 250\n")
    vc = cfg.build_vehicle_config()
    assert isinstance(vc, vehicle_mod.VehicleConfig)
    assert vc.target_system == 7 and vc.fast_rate_hz == 250.0
    assert load_config(EXAMPLE).build_vehicle_config().target_system is None


def test_session_and_trigger_configs_build_the_core_types() -> None:
    session_mod = pytest.importorskip("companion.session")
    trigger_mod = pytest.importorskip("companion.trigger")
    cfg = parse_config(
        "[session]\namplitude = 0.02\ngate_max_tilt_deg = 4.0\nabort_max_tilt_deg = 12.0\n"
        "measure_s = 18.0\n[trigger]\nauto = true\nsteady_hover_s = 12.0\n"
    )
    core = cfg.build_session_config()
    assert isinstance(core, session_mod.SessionConfig)
    assert core.excitation.amplitude == pytest.approx(0.02)
    assert core.excitation.frequency_hz == cfg.session.excitation_freq_hz
    assert core.measure_s == pytest.approx(18.0)
    assert core.gate.max_tilt_rad == pytest.approx(math.radians(4.0))
    assert core.limits.max_tilt_rad == pytest.approx(math.radians(12.0))
    assert core.offset_rate_hz >= 50.0
    trig = cfg.build_trigger_config()
    assert isinstance(trig, trigger_mod.AutoTriggerConfig)
    assert trig.enabled and trig.steady_hover_s == pytest.approx(12.0)
    # The shipped example builds too.
    load_config(EXAMPLE).build_session_config()
    assert load_config(EXAMPLE).build_trigger_config().enabled


def test_diagnosis_passthrough_against_the_real_core() -> None:
    diag = pytest.importorskip("companion.diagnosis.config")
    cfg = load_config(EXAMPLE)
    dc = cfg.build_diagnosis_config(diag.DiagnosisConfig)
    assert dc.window_periods == 10
    assert dc.excitation_freq_hz == cfg.session.excitation_freq_hz
    with pytest.raises(ConfigError, match=r"\[diagnosis\]"):
        parse_config("[diagnosis]\nwindow_periods = 0\n").build_diagnosis_config(
            diag.DiagnosisConfig
        )
    assert dc.esc_mode == "speed"
    duty = parse_config('[diagnosis]\nesc_mode = "duty"\n').build_diagnosis_config(
        diag.DiagnosisConfig
    )
    assert duty.esc_mode == "duty"
    with pytest.raises(ConfigError, match=r"\[diagnosis\] .*esc_mode must be one of speed, duty"):
        parse_config('[diagnosis]\nesc_mode = "foc"\n').build_diagnosis_config(diag.DiagnosisConfig)


def test_vehicle_mass_reaches_the_history_test() -> None:
    assert load_config(EXAMPLE).build_history_config().vehicle_mass_kg == pytest.approx(1.27)
    cfg = parse_config("[vehicle]\nmass_kg = 2.5\npayload_kg = 0.4\n")
    assert cfg.build_history_config().vehicle_mass_kg == 2.5
    with pytest.raises(ConfigError, match=r"\[vehicle\] mass_kg: must be between 0.05 and 500"):
        parse_config("[vehicle]\nmass_kg = 0\n")


def test_vehicle_section_picks_the_stack_and_the_offboard_limits() -> None:
    cfg = parse_config(
        '[vehicle]\nautopilot = "ardupilot"\nmax_yaw_rate_deg_s = 12.0\n'
        "abort_max_yaw_deg = 10.0\nprestream_s = 2.0\nsettle_s = 3.0\n"
    )
    assert cfg.build_vehicle_config().autopilot == "ardupilot"
    off = cfg.build_session_config().offboard
    assert off.max_yaw_rate_rad_s == pytest.approx(math.radians(12.0))
    assert off.max_yaw_excursion_rad == pytest.approx(math.radians(10.0))
    assert (off.prestream_s, off.settle_s) == (2.0, 3.0)
    assert parse_config("").build_vehicle_config().autopilot == "auto"


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('[vehicle]\nautopilot = "betaflight"\n', r"\[vehicle\] autopilot: must be one of auto"),
        ("[vehicle]\nprestream_s = 0.5\n", r"\[vehicle\] prestream_s: must be between 1"),
    ],
)
def test_vehicle_section_errors_name_the_key(text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        parse_config(text)


def test_autopilot_flag_overrides_the_file() -> None:
    cfg = apply_overrides(
        parse_config('[vehicle]\nautopilot = "px4"\n'), {"vehicle.autopilot": "generic"}
    )
    assert cfg.vehicle.autopilot == "generic"


def test_an_empty_file_builds_exactly_the_cores_defaults() -> None:
    # One vocabulary of defaults: a key left out of the TOML means the core's own
    # default, never a second number written in this layer (offset_rate_hz was
    # 60 here and 100 in the core; the excitation amplitude 0.013 and 0.03).
    from companion.adapters.mavlink.vehicle import VehicleConfig
    from companion.diagnosis.config import DiagnosisConfig
    from companion.environment_model import HistoryConfig
    from companion.session import SessionConfig
    from companion.trigger import AutoTriggerConfig

    cfg = parse_config("")
    assert cfg.build_session_config() == SessionConfig()
    assert cfg.build_trigger_config() == AutoTriggerConfig()
    assert cfg.build_vehicle_config() == VehicleConfig()
    assert cfg.build_history_config() == HistoryConfig()
    assert cfg.build_diagnosis_config(DiagnosisConfig) == DiagnosisConfig()
    assert cfg.mqtt == MqttConfig()  # [mqtt] is itself the reporter's config
    # Every key that feeds a core field takes its default from there: no
    # number for it is written in companion/config.py.
    for section, cls in config_mod._SECTIONS.items():
        for f in dataclasses.fields(cls):
            if "core" in f.metadata:
                assert isinstance(f.default, config_mod._CoreDefault), (section, f.name)
                assert not isinstance(
                    getattr(getattr(cfg, section), f.name), config_mod._CoreDefault
                )


# The [section] keys and the core dataclass fields they feed (``core`` in the
# field's metadata, "module:Class.field"). A key is its core field's name; a
# nested config's field may carry its prefix in the flat [session] table, and
# angles are degrees here where the cores hold radians.
_PREFIX = {"GateConfig": "gate_", "AbortLimits": "abort_"}

# Keys whose name is not their core field's, and why.
_NAME_EXCEPTIONS = {
    ("mavlink", "sysid"): "one id, two roles: VehicleConfig.target_system and the link's"
    " source system (the companion shares the vehicle's system id)",
    ("trigger", "auto"): "AutoTriggerConfig.enabled: the class name says auto; in [trigger]"
    " 'enabled' would read as if the ground-station trigger could be switched off",
    ("vehicle", "abort_max_yaw_deg"): "contract key (docs/INTERFACES.md); the core's"
    " OffboardConfig.max_yaw_excursion_rad is in radians",
}

# Keys that feed no core dataclass field (so there is no core default to take).
_NO_CORE_FIELD = {
    ("mavlink", "connect"): "open_link's URL argument",
    ("mavlink", "signing_key"): "a key file, loaded into open_link's signing_key bytes",
    ("mavlink", "rx_batch_s"): "open_link's keyword of the same name; its default 0 (every"
    " datagram at once) is the link's own, 0.01 s the service's choice",
    ("vehicle", "payload_kg"): "declared per session (diagnose --payload-kg) and recorded with it",
    ("vehicle", "mass_kg"): "contract key (docs/INTERFACES.md); HistoryConfig.vehicle_mass_kg"
    " when set, that core's own default when unset",
    ("state", "dir"): "the HistoryStore's directory",
    ("log", "level"): "setup_logging's argument",
}

# Sections that are themselves the core's config.
_SECTION_IS_CORE = {"mqtt": "MqttReporter takes MqttConfig as it is"}


def _split(ref: str) -> tuple[str, str]:
    cls_name, _, leaf = ref.partition(":")[2].partition(".")
    return cls_name, leaf


def test_every_toml_key_is_its_core_fields_name() -> None:
    every = set()
    for section, cls in config_mod._SECTIONS.items():
        for f in dataclasses.fields(cls):
            key = (section, f.name)
            every.add(key)
            ref = f.metadata.get("core")
            if section in _SECTION_IS_CORE or key in _NO_CORE_FIELD:
                assert ref is None, key
                continue
            assert ref is not None, f"[{section}] {f.name} names no core field: add it, or say why"
            cls_name, leaf = _split(ref)
            names = {leaf, _PREFIX.get(cls_name, "") + leaf}
            names |= {n.replace("_rad", "_deg") for n in names}
            if key in _NAME_EXCEPTIONS:
                assert f.name not in names, f"stale exception {key}"
            else:
                assert f.name in names, f"[{section}] {f.name} feeds {ref}"
    assert set(_NAME_EXCEPTIONS) | set(_NO_CORE_FIELD) <= every
    # The renamed keys' new names exist, the old ones are gone.
    for section, renames in config_mod.DEPRECATED_KEYS.items():
        names = {f.name for f in dataclasses.fields(config_mod._SECTIONS[section])}
        assert set(renames.values()) <= names and not set(renames) & names


def _changed(value: object) -> object:
    if value is None:
        return 7
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return round(value * 1.1, 6)
    return "px4"  # [vehicle] autopilot, the only string that feeds a core


def test_each_key_reaches_the_core_field_it_names() -> None:
    from companion.diagnosis.config import DiagnosisConfig

    defaults = Config()
    for section, cls in config_mod._SECTIONS.items():
        for f in dataclasses.fields(cls):
            ref = f.metadata.get("core")
            if ref is None:
                continue
            value = _changed(getattr(getattr(defaults, section), f.name))
            cfg = apply_overrides(defaults, {f"{section}.{f.name}": value})
            session = cfg.build_session_config()
            cores = {
                "VehicleConfig": cfg.build_vehicle_config(),
                "SessionConfig": session,
                "GateConfig": session.gate,
                "AbortLimits": session.limits,
                "OffboardConfig": session.offboard,
                "ExcitationConfig": session.excitation,
                "DiagnosisConfig": cfg.build_diagnosis_config(DiagnosisConfig),
                "AutoTriggerConfig": cfg.build_trigger_config(),
            }
            cls_name, leaf = _split(ref)
            got = getattr(cores[cls_name], leaf)
            want = math.radians(value) if leaf.endswith(("_rad", "_rad_s")) else value  # type: ignore[arg-type]
            assert got == pytest.approx(want), (section, f.name, ref)


@pytest.mark.parametrize(
    ("section", "old", "new"),
    [
        (s, old, new)
        for s, renames in config_mod.DEPRECATED_KEYS.items()
        for old, new in renames.items()
    ],
)
def test_a_renamed_key_still_works_and_warns(
    section: str, old: str, new: str, caplog: pytest.LogCaptureFixture
) -> None:
    value = _changed(getattr(getattr(Config(), section), new))
    with caplog.at_level(logging.WARNING, logger="companion.config"):
        cfg = parse_config(f"[{section}]\n{old} = {value}\n", "old.toml")
    assert getattr(getattr(cfg, section), new) == value
    assert f"old.toml: [{section}] {old} is deprecated, use {new}" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="companion.config"):
        over = apply_overrides(Config(), {f"{section}.{old}": value})
    assert getattr(getattr(over, section), new) == value
    assert f"[{section}] {old} is deprecated, use {new}" in caplog.text
    with pytest.raises(ConfigError, match=rf"\[{section}\] {old}: renamed {new}, which is set too"):
        parse_config(f"[{section}]\n{old} = {value}\n{new} = {value}\n")


def test_the_old_session_length_key_builds_the_same_session() -> None:
    old = parse_config("[session]\nduration_s = 12.0\nsteady_for_s = 2.0\n")
    new = parse_config("[session]\nmeasure_s = 12.0\ngate_steady_time_s = 2.0\n")
    assert old.build_session_config() == new.build_session_config()
    assert old.build_session_config().measure_s == 12.0


def test_the_shipped_example_uses_no_renamed_key(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="companion.config"):
        load_config(EXAMPLE)
    assert "deprecated" not in caplog.text


def test_an_unknown_key_is_still_refused_naming_the_known_ones() -> None:
    with pytest.raises(
        ConfigError, match=r"\[session\] duration: unknown key \(known: .*measure_s"
    ):
        parse_config("[session]\nduration = 20\n")
    with pytest.raises(ConfigError, match=r"\[trigger\] enabled: unknown key"):
        parse_config("[trigger]\nenabled = true\n")
    with pytest.raises(ConfigError, match=r"command line: \[session\] steady_for: unknown key"):
        apply_overrides(Config(), {"session.steady_for": 2.0})
