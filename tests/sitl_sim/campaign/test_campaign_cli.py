"""``quad-sitl campaign`` end to end on a tiny scenario file (real batch physics)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl_sim.cli import main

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
    # 87.5 % of the ESC messages lost (~25 Hz per ESC): no window is valid, so
    # no baseline can be made; the campaign says so and writes its results.
    (tmp_path / "s.toml").write_text(SCENARIOS.replace("duration_s = 6", "duration_s = 5"))
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "1"]
    argv += ["--loss", "0.875", "--jobs", "1", "--no-figures", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "got no baseline" in capsys.readouterr().out
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["baseline_failures"]["0"].startswith("baseline could not be made: ")
    for s in res["scenarios"]:
        assert s["verdict_counts"]["inconclusive"] == 1
    assert all(why.startswith("baseline could not be made: ") for why in res["reasons"])
    assert "## Inconclusive sessions" in (tmp_path / "report.md").read_text()


ROUND_ROBIN = """
noise = "realistic"
duration_s = 6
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


@pytest.mark.slow
def test_campaign_at_10_hz_is_inconclusive_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "s.toml").write_text(ROUND_ROBIN.replace("duration_s = 6", "duration_s = 5"))
    argv = ["campaign", "--scenarios", str(tmp_path / "s.toml"), "--realizations", "1"]
    argv += ["--esc-rate", "10", "--timestamps", "--jobs", "1", "--no-figures"]
    argv += ["--out", str(tmp_path)]
    assert main(argv) == 0
    assert "got no baseline" in capsys.readouterr().out
    res = json.loads((tmp_path / "results.json").read_text())
    assert (res["esc_rate_hz"], res["timestamps"]) == (10.0, True)  # the CLI overrides
    why = res["baseline_failures"]["0"]
    assert why.startswith("baseline could not be made: ")
    assert "too slow for a 5 Hz excitation" in why
    for s in res["scenarios"]:
        assert s["verdict_counts"]["inconclusive"] == 1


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
