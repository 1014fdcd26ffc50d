"""``quad-sitl campaign`` end to end on a tiny scenario file (real batch physics)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from companion.diagnosis import DiagnosisConfig, ExcitationPlan, PlanRefusal
from companion.diagnosis.plan import samples_needed
from sitl_sim.campaign.runner import planned_excitation
from sitl_sim.campaign.scenarios import CampaignSpec, parse_scenarios
from sitl_sim.cli import main


def parse_campaign(text: str) -> CampaignSpec:
    return parse_scenarios(tomllib.loads(text))


SCENARIOS = """
noise = "paper"
duration_s = 6
[[scenario]]
name = "kt10-M3"
faults = [{ rotor = 3, kt = 0.90 }]
expect = { verdict = "localized", rotors = [3] }
[[scenario]]
name = "fric-M1+M2"
faults = [{ rotor = 1, friction_frac = 0.05 }, { rotor = 2, friction_frac = 0.05 }]
expect = { verdict = "localized", rotors = [1, 2] }
"""


@pytest.fixture(scope="module")
def campaign_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("campaign")
    (d / "s.toml").write_text(SCENARIOS)
    code = main(
        ["campaign", "--scenarios", str(d / "s.toml"), "--realizations", "3", "--out", str(d)]
    )
    assert code == 0
    return d


@pytest.mark.slow
def test_results_json_has_the_contract_shape(campaign_out: Path) -> None:
    res = json.loads((campaign_out / "results.json").read_text())
    assert res["noise"] == "paper" and res["realizations"] == 3
    assert res["wall_s"] > 0 and "seed" in res
    names = [s["name"] for s in res["scenarios"]]
    assert names == ["baseline", "kt10-M3", "fric-M1+M2"]
    for s in res["scenarios"]:
        assert set(s) >= {
            "name",
            "expect",
            "correct_fraction",
            "verdict_counts",
            "s12",
            "s34",
            "cm",
        }
        assert set(s["s12"]) >= {"median", "mean", "std"}
        assert sum(s["verdict_counts"].values()) == 3


@pytest.mark.slow
def test_campaign_finds_the_faults(campaign_out: Path) -> None:
    res = {
        s["name"]: s for s in json.loads((campaign_out / "results.json").read_text())["scenarios"]
    }
    assert res["baseline"]["verdict_counts"]["healthy"] == 3
    assert res["kt10-M3"]["correct_fraction"] == 1.0
    assert res["kt10-M3"]["s34_dev"]["median"] > 0.03
    # Same diagonal pair: both pair scores stay inside, isolation names the rotors.
    assert res["fric-M1+M2"]["correct_fraction"] == 1.0
    assert abs(res["fric-M1+M2"]["s12_dev"]["median"]) < 0.003


@pytest.mark.slow
def test_report_and_figures_written(campaign_out: Path) -> None:
    report = (campaign_out / "report.md").read_text()
    assert "| kt10-M3 |" in report and "shift/std" in report
    pngs = sorted(p.name for p in campaign_out.glob("*.png"))
    assert pngs == [
        "classification_plane.png",
        "common_mode.png",
        "median_scores.png",
        "pair_clouds.png",
        "signal_chain.png",
    ]
    assert all((campaign_out / p).stat().st_size > 10_000 for p in pngs)


def test_bad_scenario_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[scenario]]\nname = "x"\nfaults = [{ rotor = 9 }]\n')
    assert main(["campaign", "--scenarios", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "rotor" in capsys.readouterr().err


@pytest.mark.slow
def test_heavy_loss_reports_instead_of_crashing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 87.5 % of the ESC messages lost (25 Hz per ESC) allows a 3.3 Hz excitation,
    # whose three lock-in windows do not fit into 5 s sessions: the campaign says
    # so, as the service's gate would, and writes its results (it once stopped on
    # a BaselineError traceback here).
    (tmp_path / "s.toml").write_text(SCENARIOS.replace("duration_s = 6", "duration_s = 5"))
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "1"]
    argv += ["--loss", "0.875", "--jobs", "1", "--no-figures", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "no excitation planned: ESC 1 telemetry at 25 Hz" in capsys.readouterr().out
    res = json.loads((tmp_path / "results.json").read_text())
    why = res["excitation"]["refused"]
    assert "need 6 s of measurement (measure_s is 5 s)" in why, why
    for s in res["scenarios"]:
        assert s["verdict_counts"]["inconclusive"] == 1
        assert sum(s["verdict_counts"].values()) == 1
    assert all(w == why for w in res["reasons"])
    assert "## Inconclusive sessions" in (tmp_path / "report.md").read_text()


ROUND_ROBIN = """
noise = "realistic"
duration_s = 8
telemetry = "blheli32"
esc_rate_hz = 25
timestamps = false
esc_mode = "speed"
[[scenario]]
name = "kt10-M3"
faults = [{ rotor = 3, kt = 0.90 }]
expect = { verdict = "localized", rotors = [3] }
"""


@pytest.mark.slow
def test_round_robin_campaign_at_25_hz_completes_with_verdicts(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(ROUND_ROBIN)
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "2"]
    argv += ["--jobs", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    assert (res["telemetry"], res["esc_rate_hz"], res["timestamps"], res["esc_mode"]) == (
        "blheli32",
        25.0,
        False,
        "speed",
    )
    assert res["telemetry_model"]["current_quantum_a"] == 0.01
    assert not res["baseline_failures"]
    verdicts = [
        v for s in res["scenarios"] for v, n in s["verdict_counts"].items() for _ in range(n)
    ]
    assert len(verdicts) == 4
    assert {"healthy", "localized"} & set(verdicts)
    assert "25 Hz per ESC" in (tmp_path / "report.md").read_text()
    # The excitation is planned for 25 Hz as the service's gate plans it: 3.3 Hz.
    planned = res["excitation"]
    assert planned["frequency_hz"] == pytest.approx(25.0 * 10 / samples_needed(5.0, 10))
    assert planned["esc_rate_hz"] == 25.0
    assert "3.28 Hz" in (tmp_path / "report.md").read_text()


def test_campaign_at_10_hz_is_inconclusive_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 10 Hz per ESC is too slow for any excitation in the 2-5 Hz band: as on the
    # live vehicle, no session is flown and every one says why.
    (tmp_path / "s.toml").write_text(ROUND_ROBIN)
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "3"]
    argv += ["--esc-rate", "10", "--timestamps", "--jobs", "1", "--no-figures"]
    argv += ["--out", str(tmp_path)]
    assert main(argv) == 0
    assert "no excitation planned: ESC 1 telemetry at 10 Hz" in capsys.readouterr().out
    res = json.loads((tmp_path / "results.json").read_text())
    assert (res["esc_rate_hz"], res["timestamps"]) == (10.0, True)  # the CLI overrides
    why = res["excitation"]["refused"]
    assert "too slow for a 2 Hz excitation" in why
    for s in res["scenarios"]:
        assert s["verdict_counts"]["inconclusive"] == 3
        assert sum(s["verdict_counts"].values()) == 3
    assert list(res["reasons"]) == [why]


def test_a_lower_band_plans_10_hz_telemetry_for_long_enough_sessions() -> None:
    spec = parse_campaign(ROUND_ROBIN.replace("esc_rate_hz = 25", "esc_rate_hz = 10"))
    cfg = DiagnosisConfig()
    assert isinstance(planned_excitation(spec, cfg), PlanRefusal)
    short = planned_excitation(spec, cfg, min_excitation_freq_hz=1.0)
    assert isinstance(short, PlanRefusal) and "of measurement (measure_s is 8 s)" in short.reason
    long = parse_campaign(
        ROUND_ROBIN.replace("esc_rate_hz = 25", "esc_rate_hz = 10").replace(
            "duration_s = 8", "duration_s = 20"
        )
    )
    plan = planned_excitation(long, cfg, min_excitation_freq_hz=1.0)
    assert isinstance(plan, ExcitationPlan)
    assert plan.frequency_hz == pytest.approx(10.0 * 10 / samples_needed(5.0, 10))
    # Link loss thins the rate the plan sees.
    lossy = planned_excitation(parse_campaign(ROUND_ROBIN), cfg, loss=0.2)
    assert isinstance(lossy, ExcitationPlan)
    assert lossy.slowest_rate_hz == pytest.approx(20.0)


def test_bad_esc_rate_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "s.toml").write_text(ROUND_ROBIN)
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--esc-rate", "0"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "--esc-rate must be in" in capsys.readouterr().err
    (tmp_path / "b.toml").write_text(ROUND_ROBIN.replace("= false", '= "yes"'))
    assert main(["campaign", "--scenarios", str(tmp_path / "b.toml"), "--out", str(tmp_path)]) == 2
    assert "timestamps must be true or false" in capsys.readouterr().err


@pytest.mark.slow
def test_duty_esc_mode_reaches_the_physics(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(ROUND_ROBIN.replace('"speed"', '"duty"'))
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "1"]
    argv += ["--telemetry", "ideal", "--jobs", "1", "--no-figures", "--out", str(tmp_path)]
    assert main(argv) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    # ideal with the file's explicit 25 Hz / no-timestamp keys on top
    assert (res["telemetry"], res["esc_mode"], res["esc_rate_hz"]) == ("ideal", "duty", 25.0)
    assert sum(s["verdict_counts"]["inconclusive"] < 1 for s in res["scenarios"]) >= 1


@pytest.mark.slow
def test_a_history_scenario_file_runs_the_history_campaign(tmp_path: Path) -> None:
    scen = tmp_path / "h.toml"
    scen.write_text(
        'noise = "paper"\nduration_s = 8\n[history]\nsessions = 9\nonset_session = 7\n'
        '[[scenario]]\nname = "baseline"\nexpect = { verdict = "healthy" }\n'
        '[[scenario]]\nname = "kt5-all"\nfaults = [{ rotor = "all", kt = 0.95 }]\n'
        'expect = { verdict = "global", within_sessions = 2 }\n'
    )
    out = tmp_path / "out"
    argv = ["campaign", "--scenarios", str(scen), "--realizations", "2", "--out", str(out)]
    assert main(argv) == 0
    data = json.loads((out / "results.json").read_text())
    rows = {s["name"]: s for s in data["scenarios"]}
    assert set(rows) == {"baseline", "kt5-all"}
    assert rows["kt5-all"]["within_sessions"] == 2 and rows["kt5-all"]["vehicles"] == 2
    assert 0.0 <= rows["kt5-all"]["detected_fraction"] <= 1.0
    assert rows["baseline"]["false_alarms"] == 0 and "detected_fraction" not in rows["baseline"]
    # Traces of every indicator for the figure, up to the history's last session.
    trace = data["traces"][0]
    assert "current AC/DC" in trace["indicators"]
    assert max(trace["indicators"]["hover speed"]["session"]) == 8
    assert (out / "history.png").stat().st_size > 10_000
    assert "| kt5-all | global within 2 |" in (out / "report.md").read_text()
    assert main([*argv, "--loss", "0.1"]) == 2


def test_a_history_campaign_on_telemetry_too_slow_for_any_excitation_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["campaign", "--scenarios", "history", "--telemetry", "blheli32", "--esc-rate", "1"]
    assert main([*argv, "--realizations", "1", "--out", str(tmp_path)]) == 2
    assert "no excitation for this telemetry" in capsys.readouterr().err
