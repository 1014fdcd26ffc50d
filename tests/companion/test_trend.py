"""The trend classifier on synthetic histories of each class.

Each class is generated many times with independent noise; the classifier must
get the large majority right (it is a statistical test: a fixed alpha means
some misses are expected, and a test that demanded 100 % would be tuned to seeds).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.trend import TrendConfig, TrendKind, TrendPoint, assess_trend

DAY_S = 86400.0
N_SEEDS = 40
#: Per-session CM noise (docs/METHOD.md, "Reference estimate": drift spread ~1.5 %; use a bit less).
NOISE = 0.008


def _history(
    rng: np.random.Generator,
    n: int,
    cm_of: Callable[[int, float, float], float],
    voltage: Callable[[int], float] | None = None,
) -> list[TrendPoint]:
    pts = []
    for k in range(n):
        v = voltage(k) if voltage else float(rng.uniform(14.8, 16.8))
        t = float(rng.uniform(5.0, 35.0))
        cm = cm_of(k, v, t) + float(rng.normal(0.0, NOISE))
        pts.append(TrendPoint(time_s=1.7e9 + k * DAY_S, cm=cm, bus_voltage_v=v, temperature_c=t))
    # History order must not matter.
    rng.shuffle(pts)  # type: ignore[arg-type]
    return pts


def _share(kind: TrendKind, make: Callable[[np.random.Generator], list[TrendPoint]]) -> float:
    hits = 0
    for seed in range(N_SEEDS):
        if assess_trend(make(np.random.default_rng(seed))).kind is kind:
            hits += 1
    return hits / N_SEEDS


def test_too_few_sessions_is_insufficient() -> None:
    pts = [TrendPoint(time_s=float(k), cm=0.01 * k) for k in range(5)]
    a = assess_trend(pts)
    assert a.kind is TrendKind.INSUFFICIENT
    assert a.n_sessions == 5
    assert "6" in a.explanation


def test_sessions_without_baseline_do_not_count() -> None:
    pts = [TrendPoint(time_s=float(k), cm=math.nan) for k in range(20)]
    assert assess_trend(pts).kind is TrendKind.INSUFFICIENT


def test_stable_history() -> None:
    share = _share(TrendKind.STABLE, lambda rng: _history(rng, 12, lambda k, v, t: 0.0))
    assert share >= 0.85


def test_environment_history_voltage_driven() -> None:
    # CM follows bus voltage (speed response scales with the available voltage),
    # up and down across sessions: reversible, no persistent component.
    share = _share(
        TrendKind.ENVIRONMENT,
        lambda rng: _history(rng, 12, lambda k, v, t: 0.03 * (v - 15.8)),
    )
    assert share >= 0.85


def test_environment_history_temperature_driven() -> None:
    share = _share(
        TrendKind.ENVIRONMENT,
        lambda rng: _history(rng, 12, lambda k, v, t: -0.0015 * (t - 20.0)),
    )
    assert share >= 0.85


def test_degradation_history() -> None:
    # 0.5 % per session, 5.5 % over the history: persistent and monotonic.
    share = _share(TrendKind.DEGRADATION, lambda rng: _history(rng, 12, lambda k, v, t: -0.005 * k))
    assert share >= 0.85


def test_degradation_under_environmental_variation() -> None:
    share = _share(
        TrendKind.DEGRADATION,
        lambda rng: _history(rng, 14, lambda k, v, t: 0.03 * (v - 15.8) - 0.005 * k),
    )
    assert share >= 0.85


def test_degradation_explanation_and_figures() -> None:
    rng = np.random.default_rng(123)
    a = assess_trend(_history(rng, 12, lambda k, v, t: -0.006 * k))
    assert a.kind is TrendKind.DEGRADATION
    assert a.slope_per_session < 0
    assert a.trend_p < 0.05
    assert "fell" in a.explanation
    d = a.to_dict()
    assert d["kind"] == "degradation"
    assert set(d["covariates"]) == {"bus_voltage_v", "temperature_c"}


def test_confounded_covariate_is_flagged() -> None:
    # Voltage falls session after session and CM follows it exactly: the fit
    # attributes it to voltage, but the explanation must admit the ambiguity.
    rng = np.random.default_rng(7)
    pts = _history(rng, 12, lambda k, v, t: 0.03 * (v - 15.8), voltage=lambda k: 16.8 - 0.15 * k)
    a = assess_trend(pts)
    assert a.kind is TrendKind.ENVIRONMENT
    assert "not ruled out" in a.explanation


def test_no_covariates_still_detects_a_trend() -> None:
    rng = np.random.default_rng(3)
    pts = [
        TrendPoint(time_s=float(k), cm=-0.006 * k + float(rng.normal(0, NOISE))) for k in range(12)
    ]
    a = assess_trend(pts)
    assert a.kind is TrendKind.DEGRADATION
    assert a.covariates == ()
    assert math.isnan(a.environment_r2)


@pytest.mark.parametrize("min_change", [0.2])
def test_small_persistent_change_below_min_change_is_not_degradation(min_change: float) -> None:
    rng = np.random.default_rng(11)
    pts = _history(rng, 12, lambda k, v, t: -0.005 * k)
    a = assess_trend(pts, TrendConfig(min_change=min_change))
    assert a.kind is not TrendKind.DEGRADATION
