"""The detection-limit report: the limit rule, the grid, and a tiny end-to-end run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.diagnosis import DiagnosisConfig, ExcitationPlan, PlanRefusal
from sitl_sim.campaign.limits import (
    FRICTION_LADDER_FRAC,
    KT_LADDER,
    NOT_REACHED,
    PFA_TOO_HIGH,
    GridPoint,
    detection_grid,
    detection_limit,
    limit_spec,
    misses_above,
    render_limits,
    run_detection_limits,
    with_limits,
    write_detection_limits,
)
from sitl_sim.campaign.runner import planned_excitation
from sitl_sim.cli import main

SIZES = [1.0, 2.0, 3.0, 5.0]


def test_limit_is_first_size_at_or_above_95_percent() -> None:
    assert detection_limit(SIZES, [0.2, 0.94, 0.96, 1.0], pfa=0.0) == 3.0


def test_larger_sizes_that_miss_again_are_reported() -> None:
    frac = [0.5, 0.96, 0.90, 0.97]
    assert detection_limit(SIZES, frac, pfa=0.0) == 2.0
    assert misses_above(SIZES, frac, 2.0) == [(3.0, 0.90)]
    assert misses_above(SIZES, frac, NOT_REACHED) == []


def test_with_limits_recomputes_from_the_fractions() -> None:
    point = {
        "pfa": 0.0,
        "kt_loss_pct": {"sizes": SIZES, "correct_fraction": [0.2, 0.94, 0.96, 1.0]},
        "friction_pct": {"sizes": SIZES, "correct_fraction": [0.96, 1.0, 1.0, 0.1]},
    }
    (p,) = with_limits({"points": [point]})["points"]
    assert p["kt_limit_pct"] == 3.0 and p["kt_misses_above"] == []
    assert p["friction_limit_pct"] == 1.0 and p["friction_misses_above"] == [[5.0, 0.1]]
    (q,) = with_limits({"points": [{**point, "pfa": 0.02}]})["points"]
    assert q["kt_limit_pct"] == q["friction_limit_pct"] == PFA_TOO_HIGH


def test_limit_at_exactly_95_percent_and_1_percent_pfa() -> None:
    assert detection_limit(SIZES, [0.95, 0.95, 1.0, 1.0], pfa=0.01) == 1.0


def test_pfa_above_1_percent_gives_pfa_too_high() -> None:
    assert detection_limit(SIZES, [1.0, 1.0, 1.0, 1.0], pfa=0.02) == PFA_TOO_HIGH


def test_no_size_reaching_gives_not_reached() -> None:
    assert detection_limit(SIZES, [0.1, 0.5, 0.8, 0.94], pfa=0.0) == NOT_REACHED


def test_limit_refuses_bad_ladders() -> None:
    with pytest.raises(ValueError, match="length"):
        detection_limit(SIZES, [1.0], pfa=0.0)
    with pytest.raises(ValueError, match="increase"):
        detection_limit([2.0, 1.0], [1.0, 1.0], pfa=0.0)


def test_grid_keys_rates_durations() -> None:
    grid = detection_grid()
    assert len(grid) == 16
    assert {p.esc_mode for p in grid} == {"speed", "duty"}
    assert sorted({p.esc_rate_hz for p in grid}) == [10.0, 25.0, 50.0, 200.0]
    assert {p.duration_s for p in grid} == {20.0, 60.0}
    assert len({p.key for p in grid}) == 16
    assert grid[0].key == "speed-200Hz-20s"
    by_rate = {p.esc_rate_hz: p for p in grid}
    # 200 Hz is the record itself; the slower rates go through DroneCAN's model.
    assert by_rate[200.0].telemetry == "ideal"
    assert by_rate[50.0].telemetry == "dronecan"
    # Only 10 Hz needs the widened band (the default 2-5 Hz band refuses it).
    assert by_rate[10.0].min_excitation_freq_hz == 1.0
    assert by_rate[25.0].min_excitation_freq_hz == 2.0


def test_reduced_grid_skips_long_fast_sessions() -> None:
    grid = detection_grid(skip=((200.0, 60.0), (50.0, 60.0)))
    assert len(grid) == 12
    assert not any(p.duration_s == 60.0 and p.esc_rate_hz >= 50.0 for p in grid)


def test_short_grid_is_20_s_sessions_only() -> None:
    grid = detection_grid(durations_s=(20.0,))
    assert len(grid) == 8 and {p.duration_s for p in grid} == {20.0}


def test_grid_refuses_rates_above_the_record() -> None:
    with pytest.raises(ValueError, match="250"):
        detection_grid(rates_hz=(250.0,))


def test_limit_spec_ladders() -> None:
    spec = limit_spec(GridPoint("duty", 25.0, 60.0))
    assert spec.noise == "realistic"
    assert spec.telemetry == "dronecan" and spec.esc_rate_hz == 25.0 and spec.timestamps
    assert spec.esc_mode == "duty" and spec.duration_s == 60.0
    assert spec.baseline.is_healthy
    assert len(spec.scenarios) == 1 + len(KT_LADDER) + len(FRICTION_LADDER_FRAC)
    kt, fr = spec.scenarios[1].fault_arrays(4)
    assert list(kt) == [1.0, 1.0, KT_LADDER[0], 1.0] and not fr.any()
    kt, fr = spec.scenarios[-1].fault_arrays(4)
    assert fr[1] > 0 and fr[[0, 2, 3]].sum() == 0 and (kt == 1.0).all()
    ideal = limit_spec(GridPoint("speed", 200.0, 20.0))
    assert ideal.telemetry == "ideal" and ideal.esc_rate_hz is None


def test_cli_refuses_scenario_flags_with_detection_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["campaign", "--detection-limits", "--out", str(tmp_path), "--noise", "paper"])
    assert code == 2
    assert "--noise" in capsys.readouterr().err


def test_10_hz_is_refused_by_the_default_band_and_planned_in_the_wide_one() -> None:
    cfg = DiagnosisConfig()
    spec = limit_spec(GridPoint("speed", 10.0, 20.0))
    assert isinstance(planned_excitation(spec, cfg), PlanRefusal)
    plan = planned_excitation(spec, cfg, min_excitation_freq_hz=1.0)
    assert isinstance(plan, ExcitationPlan)
    assert plan.frequency_hz == pytest.approx(10 * 10 / 76, rel=0.02)


@pytest.mark.slow
def test_tiny_end_to_end(tmp_path: Path) -> None:
    grid = (GridPoint("speed", 50.0, 6.0),)
    data = run_detection_limits(grid, realizations=2, seed=3)
    files = write_detection_limits(data, tmp_path)
    assert [f.name for f in files] == ["limits.json", "limits.md", "limits.png"]
    js = json.loads((tmp_path / "limits.json").read_text())
    (p,) = js["points"]
    assert p["key"] == "speed-50Hz-6s"
    assert p["plan"]["frequency_hz"] == pytest.approx(5.0)
    assert p["default_band_plan"] == p["plan"]
    assert len(p["kt_loss_pct"]["correct_fraction"]) == len(KT_LADDER)
    assert set(p) >= {"pfa", "kt_limit_pct", "friction_limit_pct"}
    assert "speed" in (tmp_path / "limits.md").read_text()
    assert render_limits(js).startswith("# Detection limits")
    assert (tmp_path / "limits.png").stat().st_size > 10_000
