"""Campaign runner pieces (all but the last without physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.batch import BatchRecord
from sitl_sim.campaign.runner import _drop_samples, _receive, _split, pooled_spread
from sitl_sim.esc_telemetry import TELEMETRY_PRESETS


@pytest.mark.parametrize("workers", [1, 2, 3, 5])
def test_batches_cover_every_vehicle_once_and_start_with_the_baseline(workers: int) -> None:
    jobs = [(s, r) for s in range(17) for r in range(100)]
    chunks = _split(jobs, 100, 400, workers, 2000)
    assert [j for c in chunks for j in c] == jobs
    assert all(s == 0 for s, _ in chunks[0][:100])
    assert len(chunks) <= max(workers, 1) + 1
    if workers == 2:
        # Equal analysis work: the calibrating batch flies fewer vehicles.
        assert len(chunks[0]) + 400 == pytest.approx(len(chunks[1]), abs=1)


def test_memory_cap_splits_further() -> None:
    jobs = [(s, r) for s in range(17) for r in range(100)]
    chunks = _split(jobs, 100, 400, 1, 500)
    assert max(len(c) for c in chunks) == 500
    assert [j for c in chunks for j in c] == jobs


def test_pooled_spread_is_the_within_vehicle_std() -> None:
    per_vehicle = [
        [{"a": 1.0}, {"a": 3.0}],  # deviations -1, +1
        [{"a": 10.0}, {"a": 12.0}, {"a": 14.0}],  # -2, 0, +2
    ]
    # sum of squares 2 + 8 = 10 over 1 + 2 degrees of freedom
    assert pooled_spread(per_vehicle)["a"] == pytest.approx(math.sqrt(10 / 3))


def test_unusable_calibration_is_a_reason_not_a_traceback() -> None:
    import numpy as np

    from companion.diagnosis import DiagnosisConfig, Verdict, analyse_session
    from sitl_sim.campaign.runner import _make_baseline, _no_baseline
    from tests.companion.diagnosis._synth import make_session

    cfg = DiagnosisConfig()
    # 6 Hz ESC telemetry: no window can be valid at a 5 Hz excitation.
    slow = [
        analyse_session(*make_session(np.random.default_rng(k), rate_hz=6.0).arrays(), cfg)
        for k in range(3)
    ]
    made = _make_baseline(slow, cfg, {})
    assert isinstance(made, str)
    assert made.startswith("baseline could not be made: no healthy session with enough valid")
    assert "telemetry at" in made and "too slow for a 5 Hz excitation" in made
    r = _no_baseline(slow[0], made, cfg)
    assert r.verdict is Verdict.INCONCLUSIVE and r.reason == made
    good = analyse_session(*make_session(np.random.default_rng(9)).arrays(), cfg)
    r = _no_baseline(good, made, cfg)
    assert r.verdict is Verdict.INCONCLUSIVE and r.reason == made and r.windows_used > 0


def _record(n_veh: int = 3, n_samp: int = 800, fs: float = 200.0) -> BatchRecord:
    t = 3.0 + np.arange(1, n_samp + 1) / fs
    s = np.sin(2 * np.pi * 5 * t)[None, :, None] * np.array([1.0, 1.0, -1.0, -1.0])
    ones = np.ones((n_veh, 1, 4))
    return BatchRecord(
        t_s=t,
        omega_rad_s=(474.0 + 15.0 * s) * ones,
        current_a=(2.6 + 0.9 * s) * ones,
        voltage_v=np.full((n_veh, n_samp, 4), 15.1),
        command=(0.41 + 0.012 * s) * ones,
        temperature_c=np.full((n_veh, n_samp, 4), 30.0),
    )


def test_ideal_telemetry_hands_the_record_through() -> None:
    rec = _record()
    rx = _receive(rec, rec, TELEMETRY_PRESETS["ideal"], np.random.default_rng(0))
    assert rx.t_s is rec.t_s and rx.current_a is rec.current_a
    assert np.array_equal(rx.rpm, rec.rpm)


def test_round_robin_telemetry_gives_one_fresh_esc_per_message() -> None:
    rec = _record()
    model = TELEMETRY_PRESETS["blheli32"].with_overrides(esc_rate_hz=25.0)
    rx = _receive(rec, rec, model, np.random.default_rng(0))
    assert rx.t_s.shape == (3, 400)  # per-vehicle arrival times, 100 messages per second
    assert np.all(np.isfinite(rx.rpm).sum(axis=-1) == 1)
    assert np.all(np.isfinite(rx.held_rpm))
    lost = _drop_samples(rx, 0.5, np.random.default_rng(1))
    frac = np.mean(np.isnan(lost.rpm).all(axis=-1))
    assert frac == pytest.approx(0.5, abs=0.05)


def test_workers_analyse_the_batches_the_parent_flew_as_one_process_would() -> None:
    # Two scenarios x two vehicles, two calibration sessions: one worker with a
    # two-vehicle cap and two workers make the same two batches (so the same noise
    # draws), flown and analysed in this process, or flown here over threads and
    # analysed by forked workers. Every outcome must agree to the bit.
    from dataclasses import replace

    from sitl_sim.campaign.runner import run_campaign
    from sitl_sim.campaign.scenarios import paper_scenarios

    paper = paper_scenarios(4)
    spec = replace(paper, duration_s=6.0, scenarios=(paper.scenarios[0], paper.scenarios[5]))
    one, two = (
        run_campaign(
            spec, 2, seed=3, jobs=jobs, calibration_sessions=2, max_batch_vehicles=2, settle_s=1.0
        )
        for jobs in (1, 2)
    )
    assert one.outcomes == two.outcomes
    assert one.spread == two.spread
    # Real flights: the faulty vehicles are found.
    assert {o.verdict for o in two.outcomes[paper.scenarios[5].name]} == {"localized"}
