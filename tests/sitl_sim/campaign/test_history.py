"""The history campaign: fault schedule, the summary's rates, and one small real run."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sitl_sim.campaign.history import (
    HistoryPlan,
    ScenarioHistory,
    fault_scale,
    run_history_campaign,
)
from sitl_sim.campaign.scenarios import paper_scenarios


def test_fault_schedule_steps_or_ramps_from_the_onset() -> None:
    step = HistoryPlan(sessions=10, onset_session=4)
    assert [fault_scale(step, k) for k in range(6)] == [0, 0, 0, 0, 1, 1]
    ramp = HistoryPlan(sessions=10, onset_session=4, ramp_sessions=4)
    assert [fault_scale(ramp, k) for k in range(3, 9)] == [0, 0.25, 0.5, 0.75, 1, 1]
    with pytest.raises(ValueError):
        HistoryPlan(sessions=10, onset_session=11)


def test_summary_counts_detections_delays_and_false_alarms_per_monitored_session() -> None:
    plan = HistoryPlan(sessions=40, onset_session=20, within_sessions=5)
    # Vehicles: alarm 2 sessions after the onset, 4 after, 7 after (too late),
    # none, and one false alarm at session 10 (monitored 10 sessions before it).
    faulty = ScenarioHistory("kt5-all", False, (22, 24, 27, -1, 10), ("hover speed",) * 5)
    s = faulty.summary(plan)
    assert s["detected_fraction"] == pytest.approx(2 / 5)
    assert s["median_delay_sessions"] == pytest.approx(3.0)
    assert s["detected_ever_fraction"] == pytest.approx(3 / 5)
    assert s["false_alarms"] == 1
    assert s["false_alarms_per_session"] == pytest.approx(1 / (20 * 4 + 10))
    healthy = ScenarioHistory("baseline", True, (-1, -1, 30), ("", "", "P/w^3"))
    h = healthy.summary(plan)
    assert h["false_alarms_per_session"] == pytest.approx(1 / (40 + 40 + 30))
    assert "detected_fraction" not in h and h["indicators"] == {"P/w^3": 1}


@pytest.mark.slow
def test_a_small_history_campaign_runs_the_service_history_test() -> None:
    spec = dataclasses.replace(paper_scenarios(), noise="paper", duration_s=8.0)
    scen = [s for s in spec.scenarios if s.name in ("baseline", "kt5-all")]
    plan = HistoryPlan(sessions=4, onset_session=2, soc_min=0.9)
    out = run_history_campaign(spec, plan, 2, seed=3, scenarios=scen, settle_s=2.0)
    names = [s["name"] for s in out["scenarios"]]
    assert names == ["baseline", "kt5-all"]
    for s in out["scenarios"]:
        assert s["vehicles"] == 2
        # Four sessions are too few for the self-starting model to monitor anything:
        # no alarm can be raised, so none is (never a guess).
        assert s["false_alarms"] == 0
    kt = out["scenarios"][1]
    assert kt["detected_fraction"] == 0.0 and math.isnan(kt["median_delay_sessions"])
    assert out["plan"]["sessions"] == 4 and out["esc_mode"] == "speed"
