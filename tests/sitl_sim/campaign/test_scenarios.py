"""Scenario files: the paper's 17 and the TOML format of docs/INTERFACES.md."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from companion.diagnosis import DiagnosisResult, Verdict
from sitl_sim.campaign.scenarios import ScenarioError, load_scenarios, parse_scenarios
from sitl_sim.params import friction_for_fraction

EXAMPLE = """
noise = "paper"          # or "realistic", "none"
duration_s = 20          # diagnostic excitation time per realisation
[[scenario]]
name = "kt7-M3"
faults = [{ rotor = 3, kt = 0.93 }]            # rotor = 1..4 or "all"
expect = { verdict = "localized", rotors = [3] }
[[scenario]]
name = "fric-M2"
faults = [{ rotor = 2, friction_frac = 0.04 }]  # or friction = <N m s/rad>
expect = { verdict = "localized", rotors = [2] }
"""


def test_paper_has_the_seventeen_scenarios() -> None:
    spec = load_scenarios("paper")
    names = [s.name for s in spec.scenarios]
    assert len(names) == 17
    assert names[0] == "baseline"
    assert {"fric-M1+M2", "kt5-M1+M3", "fric-all", "kt5-all", "fric+kt10-M4"} <= set(names)
    assert spec.noise == "paper" and spec.duration_s == 20
    kt, fr = next(s for s in spec.scenarios if s.name == "fric+kt10-M3").fault_arrays(4)
    assert list(kt) == [1.0, 1.0, 0.9, 1.0]
    assert fr[2] == pytest.approx(friction_for_fraction(0.05)) and fr[0] == 0.0
    kt_all, _ = next(s for s in spec.scenarios if s.name == "kt5-all").fault_arrays(4)
    assert list(kt_all) == [0.95] * 4


def test_issue_example_parses_and_gets_a_baseline(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(EXAMPLE)
    spec = load_scenarios(path)
    assert [s.name for s in spec.scenarios] == ["baseline", "kt7-M3", "fric-M2"]
    assert spec.scenarios[0].is_healthy
    kt7 = spec.scenarios[1]
    assert kt7.expect.verdict is Verdict.LOCALIZED and kt7.expect.rotors == (3,)
    hit = DiagnosisResult(Verdict.LOCALIZED, rotors=(3,))
    assert kt7.expect.matches(hit)
    assert not kt7.expect.matches(DiagnosisResult(Verdict.LOCALIZED, rotors=(3, 4)))
    assert not kt7.expect.matches(DiagnosisResult(Verdict.HEALTHY))


def test_baseline_moves_first() -> None:
    data = tomllib.loads(
        EXAMPLE + '[[scenario]]\nname = "baseline"\nexpect = { verdict = "healthy" }\n'
    )
    assert parse_scenarios(data).scenarios[0].name == "baseline"


@pytest.mark.parametrize(
    ("bad", "needle"),
    [
        ('faults = [{ rotor = 5, kt = 0.9 }]\nexpect = { verdict = "localized" }', "rotor"),
        ('faults = [{ rotor = 1, kt = 0.9 }]\nexpect = { verdict = "broken" }', "verdict"),
        ("faults = [{ rotor = 1, kt = 0.9 }]", "expect"),
        ('faults = [{ rotor = 1, kt = "x" }]\nexpect = { verdict = "healthy" }', "kt"),
        ('faults = [{ rotor = 1, torque = 1 }]\nexpect = { verdict = "healthy" }', "unknown"),
    ],
)
def test_malformed_scenarios_are_named(bad: str, needle: str) -> None:
    text = f'[[scenario]]\nname = "x"\n{bad}\n'
    with pytest.raises(ScenarioError, match=needle):
        parse_scenarios(tomllib.loads(text))


def test_unreadable_file_is_a_scenario_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError):
        load_scenarios(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("noise = [")
    with pytest.raises(ScenarioError):
        load_scenarios(bad)
    with pytest.raises(ScenarioError, match="noise"):
        parse_scenarios({"noise": "loud", "scenario": [{"name": "a"}]})


TELEMETRY_HEAD = """
noise = "realistic"
duration_s = 8
telemetry = "blheli32"
esc_rate_hz = 25
timestamps = true
esc_mode = "duty"
[[scenario]]
name = "kt10-M3"
faults = [{ rotor = 3, kt = 0.90 }]
expect = { verdict = "localized", rotors = [3] }
"""


def test_telemetry_keys_are_read_and_override_the_preset() -> None:
    spec = parse_scenarios(tomllib.loads(TELEMETRY_HEAD))
    assert (spec.telemetry, spec.esc_rate_hz, spec.timestamps, spec.esc_mode) == (
        "blheli32",
        25.0,
        True,
        "duty",
    )
    model = spec.telemetry_model
    assert model.esc_rate_hz == 25.0 and model.timestamps  # explicit keys win
    assert model.current_quantum_a == 0.01  # the rest is the preset's


def test_telemetry_keys_default_to_todays_campaign() -> None:
    spec = parse_scenarios(tomllib.loads(EXAMPLE))
    assert (spec.telemetry, spec.esc_rate_hz, spec.timestamps, spec.esc_mode) == (
        "ideal",
        None,
        None,
        "speed",
    )
    assert spec.telemetry_model.is_identity
    blh = parse_scenarios(tomllib.loads('telemetry = "blheli32"\n' + EXAMPLE)).telemetry_model
    assert (blh.esc_rate_hz, blh.timestamps) == (10.0, False)  # the preset's own


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ('telemetry = "dshot"', "telemetry must be one of ideal, dronecan, blheli32, edt"),
        ("telemetry = 3", "telemetry must be one of"),
        ('esc_rate_hz = "fast"', "esc_rate_hz must be a number"),
        ("esc_rate_hz = 0", "esc_rate_hz = 0 outside [0.1, 200.0]"),
        ("esc_rate_hz = 500", "outside [0.1, 200.0]"),
        ('timestamps = "no"', "timestamps must be true or false"),
        ('esc_mode = "foc"', "esc_mode must be one of speed, duty"),
        ("esc_rate = 25", "unknown key(s) ['esc_rate']"),
    ],
)
def test_bad_telemetry_keys_are_rejected_with_a_message(line: str, message: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenarios(tomllib.loads(line + "\n" + EXAMPLE))
    assert message in str(err.value)


HISTORY = """
noise = "realistic"
[history]
sessions = 30
onset_session = 12
ramp_sessions = 3
temperature_c_std = 5
payload_kg_std = 0.05
[[scenario]]
name = "baseline-payload"
payload_step_kg = 0.127
expect = { verdict = "healthy" }
[[scenario]]
name = "fric5-all"
faults = [{ rotor = "all", friction_frac = 0.05 }]
expect = { verdict = "global", within_sessions = 4 }
"""


def test_a_history_table_makes_a_history_campaign() -> None:
    spec = parse_scenarios(tomllib.loads(HISTORY))
    h = spec.history
    assert h is not None
    assert (h.sessions, h.onset_session, h.ramp_sessions) == (30, 12, 3)
    assert h.temperature_c_std == 5 and h.payload_kg_std == 0.05
    assert h.baro_alt_m_std == 300.0  # the default spread when not given
    names = [s.name for s in spec.scenarios]
    assert names == ["baseline", "baseline-payload", "fric5-all"]
    assert spec.scenarios[1].payload_step_kg == 0.127
    fric = spec.scenarios[2]
    assert fric.expect.verdict is Verdict.GLOBAL and fric.expect.within_sessions == 4
    assert fric.expect.to_dict() == {"verdict": "global", "within_sessions": 4}
    assert load_scenarios("paper").history is None


def test_the_bundled_history_set() -> None:
    spec = load_scenarios("history")
    assert spec.history is not None and spec.noise == "realistic"
    assert (spec.history.sessions, spec.history.onset_session) == (40, 20)
    assert spec.history.temperature_c_std == 8 and spec.history.baro_alt_m_std == 300
    by_name = {s.name: s for s in spec.scenarios}
    assert set(by_name) == {"baseline", "baseline-payload", "fric5-all", "kt5-all"}
    assert by_name["baseline-payload"].payload_step_kg == pytest.approx(0.127)
    assert by_name["kt5-all"].expect.within_sessions == 5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[history]\nonset_session = 3", "missing sessions"),
        ("[history]\nsessions = 10\nonset_session = 11", "onset_session"),
        ("[history]\nsessions = 10\nwind = 3", "unknown key"),
        ("[history]\nsessions = 10.5", "whole number"),
        ("[history]\nsessions = 10\ntemperature_c_std = -1", "outside"),
        ("history = 3", "must be a table"),
    ],
)
def test_bad_history_tables_are_named(text: str, message: str) -> None:
    data = tomllib.loads(text + '\n[[scenario]]\nname = "a"\nexpect = { verdict = "healthy" }\n')
    with pytest.raises(ScenarioError, match=message):
        parse_scenarios(data)


@pytest.mark.parametrize(
    ("scenario", "message"),
    [
        ('payload_step_kg = 0.1\nexpect = { verdict = "healthy" }', "needs a \\[history\\]"),
        ('expect = { verdict = "healthy", within_sessions = 3 }', "with verdict 'global'"),
        ('expect = { verdict = "localized", soon = 3 }', "unknown expect key"),
        ('colour = "red"\nexpect = { verdict = "healthy" }', "unknown key"),
    ],
)
def test_history_keys_outside_a_history_campaign_are_refused(scenario: str, message: str) -> None:
    data = tomllib.loads(f'[[scenario]]\nname = "a"\n{scenario}\n')
    with pytest.raises(ScenarioError, match=message):
        parse_scenarios(data)
