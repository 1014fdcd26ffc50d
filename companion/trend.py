"""The common-mode trend across sessions: environment, degradation, or stable.

docs/METHOD.md, "Environment or degradation": a single session cannot tell a
common-mode change caused by the environment (battery voltage, temperature, air
density: slow, reversible, correlated with those variables) from a global
degradation of the propulsion (persistent, usually monotonic across sessions).
The history can.

This module describes the lock-in common mode's course in words (the
report's "trend: ..."); it decides nothing. Whether the history shows a
change on every rotor, the "global change" with its indicator, size and
delay, is decided in one place, :func:`companion.environment_model.assess_history`
(the environment model and the CUSUM across sessions).

Public API (pure functions, no I/O; :mod:`companion.adapters.history` builds the points)::

    TrendPoint(time_s, cm, bus_voltage_v=nan, temperature_c=nan)
    TrendConfig(min_sessions=6, alpha=0.05, min_change=0.02, ...)
    assess_trend(points: Sequence[TrendPoint], config: TrendConfig = TrendConfig())
        -> TrendAssessment
    TrendAssessment(kind: TrendKind, explanation: str, n_sessions, ...)
        .to_dict() -> dict[str, Any]          # JSON-ready, used by reports.py
    TrendKind: INSUFFICIENT ("insufficient_history"), STABLE ("stable"),
               ENVIRONMENT ("environment"), DEGRADATION ("degradation")

Notes
-----
The procedure, on the sessions with a common-mode deviation ``cm`` (those
made with a baseline), ordered by time:

1. Environment model. Ordinary least squares of ``cm`` on an intercept plus
   each covariate (bus voltage, ESC temperature) that is known in every
   session and actually varies (spread above ``min_voltage_spread_v`` /
   ``min_temperature_spread_c``; a constant covariate explains nothing). The
   model's significance is the usual F-test against the intercept-only model.
2. Persistence. On the residual of that model (``cm`` itself when there are no
   usable covariates), Kendall's tau against session order tests for a
   monotonic trend, and the Theil-Sen slope (robust to a few outlying
   sessions) sizes it; the change over the history is slope x (n - 1).
3. Verdict. DEGRADATION when the residual trend is significant (p < alpha)
   and the change exceeds ``min_change``; else ENVIRONMENT when the
   environment model is significant and the variation it explains exceeds
   ``min_change``; else STABLE. Fewer than ``min_sessions`` usable sessions
   is INSUFFICIENT: six is the fewest sessions for which Kendall's two-sided
   test still reaches p < 0.05 with one session out of order (n = 6, one
   discordant pair: exact p = 0.017; n = 5: p = 0.083).

``min_change`` defaults to 0.02 (2 % of CM) because docs/METHOD.md, "Reference estimate", puts
the session-to-session spread from the common-mode drift alone near 1.5 %: a
smaller persistent change is within one session's noise and not actionable.

When the covariates themselves move monotonically across the history (a
battery wearing out, a season warming up), environment and degradation are
confounded; the assessment then says so in its explanation instead of
pretending to know.

References
----------
M. G. Kendall, "A new measure of rank correlation", Biometrika 30 (1938).
P. K. Sen, "Estimates of the regression coefficient based on Kendall's tau",
JASA 63 (1968).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["TrendAssessment", "TrendConfig", "TrendKind", "TrendPoint", "assess_trend"]


class TrendKind(enum.StrEnum):
    """What the common-mode history shows."""

    INSUFFICIENT = "insufficient_history"
    STABLE = "stable"
    ENVIRONMENT = "environment"
    DEGRADATION = "degradation"


@dataclass(frozen=True, slots=True)
class TrendPoint:
    """One past session as the trend sees it.

    Attributes
    ----------
    time_s
        Session end, seconds since the Unix epoch (only the order matters).
    cm
        Common-mode deviation from baseline, ``CM / CM_baseline - 1``.
    bus_voltage_v
        Mean ESC bus voltage during the session [V]; NaN if unknown.
    temperature_c
        Mean ESC temperature during the session [degC]; NaN if unknown.
    """

    time_s: float
    cm: float
    bus_voltage_v: float = math.nan
    temperature_c: float = math.nan


@dataclass(frozen=True, slots=True)
class TrendConfig:
    """Thresholds of :func:`assess_trend` (see the module Notes for their reasons)."""

    min_sessions: int = 6
    alpha: float = 0.05
    min_change: float = 0.02
    min_voltage_spread_v: float = 0.1
    min_temperature_spread_c: float = 1.0
    confounded_tau: float = 0.8


@dataclass(frozen=True, slots=True)
class TrendAssessment:
    """The trend verdict and the figures behind it.

    Attributes
    ----------
    kind
        The class (see :class:`TrendKind`).
    explanation
        One line for humans, e.g. in the STATUSTEXT or MQTT report.
    n_sessions
        Sessions with a common-mode value that entered the assessment.
    slope_per_session
        Theil-Sen slope of the environment-corrected CM per session (NaN if not computed).
    trend_p
        Two-sided p-value of Kendall's tau of the corrected CM against order.
    environment_r2
        Share of the CM variance explained by voltage/temperature (NaN without covariates).
    environment_p
        p-value of the environment model's F-test (NaN without covariates).
    covariates
        Names of the covariates the environment model used.
    """

    kind: TrendKind
    explanation: str
    n_sessions: int = 0
    slope_per_session: float = math.nan
    trend_p: float = math.nan
    environment_r2: float = math.nan
    environment_p: float = math.nan
    covariates: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (NaN becomes None)."""

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "kind": self.kind.value,
            "explanation": self.explanation,
            "n_sessions": self.n_sessions,
            "slope_per_session": num(self.slope_per_session),
            "trend_p": num(self.trend_p),
            "environment_r2": num(self.environment_r2),
            "environment_p": num(self.environment_p),
            "covariates": list(self.covariates),
        }


def _usable_covariates(
    points: Sequence[TrendPoint], config: TrendConfig
) -> list[tuple[str, np.ndarray]]:
    out: list[tuple[str, np.ndarray]] = []
    for name, values, min_spread in (
        ("bus_voltage_v", [p.bus_voltage_v for p in points], config.min_voltage_spread_v),
        ("temperature_c", [p.temperature_c for p in points], config.min_temperature_spread_c),
    ):
        arr = np.asarray(values, dtype=float)
        if np.all(np.isfinite(arr)) and float(np.ptp(arr)) >= min_spread:
            out.append((name, arr))
    return out


def _environment_fit(
    cm: np.ndarray, covariates: list[tuple[str, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """OLS of cm on [1, covariates]: (fitted, residual, R^2, F-test p)."""
    n = cm.size
    X = np.column_stack([np.ones(n)] + [c - c.mean() for _, c in covariates])
    k = X.shape[1] - 1
    # Residual degrees of freedom must stay positive for the F-test.
    if k == 0 or n - k - 1 < 1:
        fitted = np.full(n, cm.mean())
        return fitted, cm - fitted, math.nan, math.nan
    coef, *_ = np.linalg.lstsq(X, cm, rcond=None)
    fitted = X @ coef
    resid = cm - fitted
    ss_tot = float(np.sum((cm - cm.mean()) ** 2))
    ss_res = float(np.sum(resid**2))
    if ss_tot <= 0.0:
        return fitted, resid, math.nan, math.nan
    r2 = 1.0 - ss_res / ss_tot
    if ss_res <= 0.0:
        return fitted, resid, r2, 0.0
    f_stat = ((ss_tot - ss_res) / k) / (ss_res / (n - k - 1))
    p = float(stats.f.sf(f_stat, k, n - k - 1))
    return fitted, resid, r2, p


def assess_trend(
    points: Sequence[TrendPoint], config: TrendConfig | None = None
) -> TrendAssessment:
    """Classify a vehicle's common-mode history (see the module Notes).

    Parameters
    ----------
    points
        Past sessions, in any order; those with a non-finite ``cm`` are ignored.
    config
        Thresholds; defaults to :class:`TrendConfig`.

    Returns
    -------
    TrendAssessment
        The class with a one-line explanation and the statistics behind it.
    """
    cfg = TrendConfig() if config is None else config
    usable = sorted((p for p in points if math.isfinite(p.cm)), key=lambda p: p.time_s)
    n = len(usable)
    if n < cfg.min_sessions:
        return TrendAssessment(
            kind=TrendKind.INSUFFICIENT,
            explanation=(
                f"{n} session(s) with a baseline so far; "
                f"the trend needs at least {cfg.min_sessions}"
            ),
            n_sessions=n,
        )

    cm = np.asarray([p.cm for p in usable], dtype=float)
    order = np.arange(n, dtype=float)
    covariates = _usable_covariates(usable, cfg)
    fitted, resid, r2, env_p = _environment_fit(cm, covariates)
    names = tuple(name for name, _ in covariates)

    tau_res = stats.kendalltau(order, resid)
    trend_p = float(tau_res.pvalue) if math.isfinite(tau_res.pvalue) else 1.0
    slope = float(stats.theilslopes(resid, order).slope)
    change = slope * (n - 1)
    env_span = float(np.ptp(fitted))

    confounded = any(
        abs(float(stats.kendalltau(order, values).statistic)) >= cfg.confounded_tau
        for _, values in covariates
    )
    base = TrendAssessment(
        kind=TrendKind.STABLE,
        explanation="",
        n_sessions=n,
        slope_per_session=slope,
        trend_p=trend_p,
        environment_r2=r2,
        environment_p=env_p,
        covariates=names,
    )

    if trend_p < cfg.alpha and abs(change) >= cfg.min_change:
        corrected = " after correcting for " + " and ".join(names) if names else ""
        return replace(
            base,
            kind=TrendKind.DEGRADATION,
            explanation=(
                f"common mode {'fell' if change < 0 else 'rose'} {abs(change) * 100:.1f} % "
                f"steadily over {n} sessions{corrected} (Kendall p={trend_p:.3f}): "
                "persistent, likely propulsion degradation"
            ),
        )
    env_significant = math.isfinite(env_p) and env_p < cfg.alpha
    if env_significant and env_span >= cfg.min_change:
        caveat = (
            "; the covariates drifted monotonically too, so degradation is not ruled out"
            if confounded
            else ""
        )
        return replace(
            base,
            kind=TrendKind.ENVIRONMENT,
            explanation=(
                f"common-mode changes follow {' and '.join(names)} "
                f"(R2={r2:.2f}, p={env_p:.3f}) and leave no persistent trend "
                f"over {n} sessions: environment{caveat}"
            ),
        )
    spread = float(np.std(cm, ddof=1))
    return replace(
        base,
        explanation=(
            f"no persistent or environment-driven common-mode change over {n} sessions "
            f"(spread {spread * 100:.1f} %)"
        ),
    )
