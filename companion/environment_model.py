"""Changes that hit every rotor: an environment model and a CUSUM across sessions.

A fault on every rotor (worn propellers, bearings drying out together) leaves
the pair scores alone and moves the steady-state levels as much as air density,
payload and battery do (docs/METHOD.md, "Environment"). This module predicts
each session's levels from the environment it flew in, fitted on the vehicle's
own earlier healthy sessions with the coefficients the physics fixes, and runs a
two-sided CUSUM on the standardised residuals across sessions. It is the one
place that decides "global change" over the history; :mod:`companion.trend`
stays as the description of the lock-in common mode (environment, degradation,
stable) in the report's text.

Public API (pure: no I/O, no clocks; :mod:`companion.adapters.history` builds the sessions)::

    HistorySession(time_s, ln_speed=nan, ln_p_w3=nan, ln_cm=nan, ln_current_ac_dc=nan,
                   air_density_kg_m3=nan, payload_kg=nan, bus_voltage_v=nan,
                   temperature_c=nan)
    HistorySession.from_features(time_s, features: Mapping | None, *, air_density_kg_m3,
                                 payload_kg, bus_voltage_v, temperature_c) -> HistorySession
    HistoryConfig(false_alarms_per_session=5e-4, k_sigma=0.5, vehicle_mass_kg=1.27, ...)
        .threshold_h -> float                  # from Siegmund's ARL approximation
    INDICATORS: tuple[IndicatorModel, ...]     # ln_speed, ln_p_w3, ln_cm, ln_current_ac_dc
    assess_history(sessions: Sequence[HistorySession], config=None) -> HistoryAssessment
    HistoryAssessment(status: HistoryStatus, explanation, n_sessions, indicator, change,
                      sessions_to_detect, ...).flagged / .to_dict()
    HistoryStatus: INSUFFICIENT ("insufficient_history"), IN_CONTROL ("in_control"),
                   GLOBAL_CHANGE ("global_change")
    standardised_residuals(sessions, model, config) -> IndicatorTrace   # per indicator
    cusum(z: ndarray, k, h) -> CusumRun        # vectorised over leading axes
    siegmund_arl(k, h, shift=0.0) -> float     # one-sided ARL
    threshold_for_arl(arl, k) -> float

Notes
-----
Model. Per indicator ``y`` (``ln`` of the rotors' mean hover speed, the median
over rotors of ``ln(P / w^3)`` (``steady_cm``), ``ln`` of the lock-in common mode
``cm_rpm``, the current AC/DC ratio), on the covariates ``x = [ln(rho / rho0), ln(1 + m_p / m0),
ln(V_bus), T_esc]`` (rho0 = 1.225 kg/m^3, ``m_p`` the declared payload, ``m0``
:attr:`HistoryConfig.vehicle_mass_kg`)::

    y = a + x_fixed . beta_fixed + x_free . beta_free + e,   e ~ N(0, sigma^2)

The physics fixes (docs/METHOD.md, "Environment"):

- hover speed: ``w_h = sqrt(m g / (n kT rho / rho0))``, so -1/2 on ``ln rho``
  and +1/2 on ``ln(1 + m_p / m0)`` at fixed kT;
- ``P / w^3``: shaft power ``Q w`` with ``Q = kQ (rho / rho0) w^2``, so +1 on
  ``ln rho`` and 0 on the mass (the loss share the mass moves, +0.3 % at +10 %
  payload, is neglected);
- lock-in CM: nothing fixed but 0 on the mass (a payload change is rarely in a
  healthy history, so its slope could not be fitted);
- current AC/DC ratio (median over rotors of ``ln(A_I / I)``, each rotor's
  lock-in current amplitude over its own mean current): nothing fixed. The
  hover torque ``(kQ / kT) m g / n`` does not depend on the air, and the
  ratio's density slope is small (+0.045 on the emulator); the payload moves
  it by several per cent (mean current as the mass, the drag share of the
  amplitude as its square root), so its payload slope is fitted and, until it
  is, a session is not monitored across a payload change
  (:attr:`HistoryConfig.no_extrapolation`). A ratio within one telemetry
  channel: the slow multiplicative drift of an ESC's current sense cancels,
  where the levels (hover speed, ``P / w^3``) carry the speed, current and
  voltage senses' drifts whole (0.8 % and 2.8 % session-to-session on the
  emulator's realistic preset, against 0.36 % for this ratio). Friction
  raises ``I`` more than ``A_I`` (it adds ``b w`` to the torque but only ``b``
  to its slope ``dQ/dw``); a thrust loss raises the hover speed and with it
  ``I`` more than the inertia-dominated ``A_I``. An additive current-sense
  offset would not cancel (it moves the ratio by ``-offset / I``).

Everything else (voltage and temperature slopes, the lock-in CM's density slope)
is fitted by ordinary least squares, and only once the reference holds at least
``min_fit_sessions`` sessions and the covariate is known in all of them and
varies (``min_spread``); before that the model is physics only (an intercept).
A session whose fixed covariate is unknown (no density) is skipped for that
indicator; an undeclared payload counts as none: payload is declared, never
guessed.

Standardisation (a self-starting scheme, Hawkins 1987, on recursive residuals,
Brown, Durbin and Evans 1975). Session ``t`` is predicted from a reference of
earlier sessions, the first ``r(t) = max(min_reference, t - reference_lag)``
usable ones (by default ``reference_lag = 0``: all earlier ones). With the OLS
fit ``b``, ``s^2 = RSS / (n - p)`` and leverage ``q = x' (X'X)^-1 x``::

    t = (y - x'b) / (s sqrt(1 + q)) ~ Student t(n - p),   z = Phi^-1(F_t(t))

so that ``z`` is N(0, 1) under the model whatever the reference size, and the
``z`` of successive sessions are independent (recursive residuals): the CUSUM's
in-control run length is that of i.i.d. N(0, 1) data, with no phase of
parameter estimation that would inflate it. Holding the newest sessions out
(``reference_lag > 0``) keeps a change from leaking into its own reference
but shares one reference between neighbouring sessions, and the shared error
adds up in the CUSUM: on the synthetic histories of the tests, lag 4 raised
the false alarms to 2.6 per 1,000 sessions (0.25 with lag 0), so it is off.
A change that enters the reference inflates ``s`` and blunts the later
residuals; the CUSUM has to catch it in the first few sessions, which it
does for the sizes that matter (docs/DIAGNOSIS.md, "Changes that hit every
rotor: the history test").

CUSUM (Page 1954), per indicator, two-sided, from zero::

    S+_t = max(0, S+_{t-1} + z_t - k),   S-_t = max(0, S-_{t-1} - z_t - k)

alarm when either exceeds ``h``. The first alarm over the history latches
(global change until a new baseline restarts the history). Its onset is the
session ``j`` of the run since the side's last zero that maximises
``(sum_{j..alarm} z)^2 / (alarm - j + 1)`` (the likelihood-ratio estimate of
the change point of a normal mean within the run; the run's start alone,
Page's estimate, takes in the chance excursions before a change), its
size the mean residual of the sessions since then against the model fitted on
the sessions before it (``exp(mean) - 1``, a fraction of the level), the delay
the sessions from onset to alarm.

Threshold from Siegmund's approximation of the one-sided ARL for N(mu, 1) data
(Siegmund 1985, eq. for the CUSUM with ``b = h + 1.166``)::

    ARL(mu) = (exp(-2 D b) + 2 D b - 1) / (2 D^2),   D = mu - k

(``ARL = b^2`` at ``D = 0``). A two-sided scheme alarms at rate ``2 / ARL(0)``
per session, and four indicators at four times that; the default stated
rate, 0.5 false alarms per 1,000 sessions over all indicators and sides, gives
a one-sided ``ARL(0) = 16,000`` and, with ``k = 0.5``, ``h = 7.82``. The rate is
the stationary per-session rate; a history that starts at zero alarms a little
less often in its first sessions.

References
----------
E. S. Page, "Continuous inspection schemes", Biometrika 41 (1954) 100-115.
D. Siegmund, "Sequential Analysis: Tests and Confidence Intervals", Springer (1985),
ch. X (CUSUM ARL approximation with the 0.583 * 2 overshoot correction).
D. M. Hawkins, "Self-starting CUSUM charts for location and scale",
J. Royal Statistical Society D (The Statistician) 36 (1987) 299-316.
R. L. Brown, J. Durbin, J. M. Evans, "Techniques for testing the constancy of
regression relationships over time", J. Royal Statistical Society B 37 (1975) 149-192.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, stats

__all__ = [
    "COVARIATES",
    "INDICATORS",
    "RHO0_KG_M3",
    "CusumRun",
    "HistoryAssessment",
    "HistoryConfig",
    "HistorySession",
    "HistoryStatus",
    "IndicatorModel",
    "IndicatorState",
    "IndicatorTrace",
    "assess_history",
    "cusum",
    "siegmund_arl",
    "standardised_residuals",
    "threshold_for_arl",
]

#: ISA sea-level density, the reference of kT and kQ [kg/m^3].
RHO0_KG_M3 = 1.225

#: Covariate names, in the order of :attr:`IndicatorModel.fixed`.
COVARIATES = ("ln_density", "ln_mass", "ln_voltage", "temperature_c")

#: Siegmund's overshoot correction, 2 x 0.583 (Siegmund 1985).
_OVERSHOOT = 1.166


class HistoryStatus(enum.StrEnum):
    """What the history test says."""

    INSUFFICIENT = "insufficient_history"
    IN_CONTROL = "in_control"
    GLOBAL_CHANGE = "global_change"


@dataclass(frozen=True, slots=True)
class HistorySession:
    """One past session as the history test sees it (NaN where unknown).

    Attributes
    ----------
    time_s
        Session end, seconds since the Unix epoch (only the order matters).
    ln_speed
        ``ln`` of the mean over rotors of the steady-state speed [ln rpm].
    ln_p_w3
        Median over rotors of ``ln(P / w^3)`` (the features' ``steady_cm``).
    ln_cm
        ``ln`` of the lock-in common mode (the features' ``cm_rpm``) per unit
        of the applied excitation (``ref_amplitude``).
    ln_current_ac_dc
        Median over rotors of ``ln(A_I / I)``: each rotor's lock-in current
        amplitude over its own mean current (module Notes: a ratio within one
        channel, so a slow calibration drift of the ESC's current sense
        cancels), per unit of the applied excitation.
    air_density_kg_m3
        Mean air density of the session [kg/m^3].
    payload_kg
        Declared payload [kg] (NaN: none declared, taken as 0).
    bus_voltage_v
        Mean ESC bus voltage [V].
    temperature_c
        Mean ESC temperature [degC].
    """

    time_s: float
    ln_speed: float = math.nan
    ln_p_w3: float = math.nan
    ln_cm: float = math.nan
    ln_current_ac_dc: float = math.nan
    air_density_kg_m3: float = math.nan
    payload_kg: float = math.nan
    bus_voltage_v: float = math.nan
    temperature_c: float = math.nan

    @classmethod
    def from_features(
        cls,
        time_s: float,
        features: Mapping[str, Any] | None,
        *,
        air_density_kg_m3: float = math.nan,
        payload_kg: float = math.nan,
        bus_voltage_v: float = math.nan,
        temperature_c: float = math.nan,
    ) -> HistorySession:
        """Build from ``SessionFeatures.to_dict()`` (missing or null values are NaN)."""
        feats = features or {}
        summary = feats.get("summary") or {}
        speeds = [_num(v) for v in feats.get("mean_speed_rpm") or ()]
        good = [v for v in speeds if math.isfinite(v) and v > 0.0]
        ln_speed = math.log(sum(good) / len(good)) if good else math.nan
        cm = _num(summary.get("cm_rpm"))
        # The lock-in responses scale with the excitation the vehicle applied,
        # which an offboard session's amplitude loop sets anew each time (and a
        # stalled offset stream lowers): they are compared per unit of it.
        ref = _num(feats.get("ref_amplitude"))
        ln_ref = math.log(ref) if math.isfinite(ref) and ref > 0.0 else math.nan
        return cls(
            time_s=float(time_s),
            ln_speed=ln_speed,
            ln_p_w3=_num(summary.get("steady_cm")),
            ln_cm=math.log(cm) - ln_ref if math.isfinite(cm) and cm > 0.0 else math.nan,
            ln_current_ac_dc=_current_ac_dc(feats) - ln_ref,
            air_density_kg_m3=_num(air_density_kg_m3),
            payload_kg=_num(payload_kg),
            bus_voltage_v=_num(bus_voltage_v),
            temperature_c=_num(temperature_c),
        )


def _current_ac_dc(feats: Mapping[str, Any]) -> float:
    """Median over the rotors with a valid current channel of ``ln(A_I / I)``.

    ``A_I`` is the rotor's median lock-in current amplitude over the session's
    windows, ``I`` its mean current. NaN when no rotor has both.
    """
    amps = feats.get("amp_current_a") or ()
    means = [_num(v) for v in feats.get("mean_current_a") or ()]
    valid = list(feats.get("current_valid") or ())
    out: list[float] = []
    for r, mean_a in enumerate(means):
        if r < len(valid) and not valid[r]:
            continue
        col = [_num(w[r]) for w in amps if isinstance(w, list | tuple) and len(w) > r]
        good = sorted(a for a in col if math.isfinite(a) and a > 0.0)
        if good and math.isfinite(mean_a) and mean_a > 0.0:
            out.append(math.log(float(np.median(good)) / mean_a))
    return float(np.median(out)) if out else math.nan


def _num(x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return math.nan
    return float(x) if math.isfinite(x) else math.nan


@dataclass(frozen=True, slots=True)
class IndicatorModel:
    """One indicator: its values and the coefficients the physics fixes.

    ``fixed`` maps covariate names (:data:`COVARIATES`) to fixed coefficients;
    the others are free (fitted once the reference allows it).
    """

    name: str
    label: str
    fixed: Mapping[str, float]


#: The four indicators (module Notes for the physics).
INDICATORS: tuple[IndicatorModel, ...] = (
    IndicatorModel("ln_speed", "hover speed", {"ln_density": -0.5, "ln_mass": 0.5}),
    IndicatorModel("ln_p_w3", "P/w^3", {"ln_density": 1.0, "ln_mass": 0.0}),
    IndicatorModel("ln_cm", "lock-in CM", {"ln_mass": 0.0}),
    IndicatorModel("ln_current_ac_dc", "current AC/DC", {}),
)


def siegmund_arl(k: float, h: float, shift: float = 0.0) -> float:
    """Siegmund's approximation of a one-sided CUSUM's average run length.

    Parameters
    ----------
    k, h
        Reference value and decision threshold, in units of sigma.
    shift
        The mean of the standardised observations (0: in control).

    Returns
    -------
    float
        ``(exp(-2 D b) + 2 D b - 1) / (2 D^2)``, ``D = shift - k``,
        ``b = h + 1.166`` (``b^2`` when ``D = 0``).

    References
    ----------
    D. Siegmund, "Sequential Analysis", Springer (1985).
    """
    d = shift - k
    b = h + _OVERSHOOT
    if abs(d) < 1e-9:
        return b * b
    return (math.exp(-2.0 * d * b) + 2.0 * d * b - 1.0) / (2.0 * d * d)


def threshold_for_arl(arl: float, k: float) -> float:
    """The ``h`` at which :func:`siegmund_arl` ``(k, h)`` equals ``arl`` (in control)."""
    if arl <= 1.0:
        raise ValueError(f"ARL must exceed 1 session, got {arl}")
    return float(optimize.brentq(lambda h: siegmund_arl(k, h) - arl, 0.0, 100.0))


@dataclass(frozen=True, slots=True)
class HistoryConfig:
    """Parameters of :func:`assess_history` (module Notes for their reasons).

    Attributes
    ----------
    false_alarms_per_session
        Stated in-control alarm rate over all indicators and both sides.
    k_sigma
        CUSUM reference value [sigma]: tuned to a shift of 2 k = 1 sigma.
    vehicle_mass_kg
        Take-off mass without payload, ``m0`` (default: the emulator's vehicle).
    min_reference
        Sessions in the reference before the first is monitored.
    reference_lag
        Newest sessions held out of the reference.
    min_fit_sessions
        Reference sessions before any free slope is fitted.
    min_spread
        Smallest spread (max - min) of a free covariate over the reference.
    no_extrapolation
        Free covariates an indicator is not predicted across unless their
        slope is fitted: while it is not, a session is monitored for that
        indicator only if the covariate spans less than ``min_spread`` over the
        reference and the session together (it still enters the reference).
        The declared payload: a new payload moves the current AC/DC ratio by
        several per cent, which a model without the slope would call a change
        (or, with the payload mixed into its reference, blur).
    indicators
        The indicators and their fixed physics.
    """

    false_alarms_per_session: float = 5e-4
    k_sigma: float = 0.5
    vehicle_mass_kg: float = 1.27
    min_reference: int = 6
    reference_lag: int = 0
    min_fit_sessions: int = 12
    min_spread: Mapping[str, float] = field(
        default_factory=lambda: {
            "ln_density": 0.005,
            "ln_mass": 0.01,
            "ln_voltage": 0.01,
            "temperature_c": 2.0,
        }
    )
    no_extrapolation: tuple[str, ...] = ("ln_mass",)
    indicators: tuple[IndicatorModel, ...] = INDICATORS

    @property
    def one_sided_arl(self) -> float:
        """In-control ARL of each side of each indicator [sessions]."""
        return 2.0 * len(self.indicators) / self.false_alarms_per_session

    @property
    def threshold_h(self) -> float:
        """The decision threshold ``h`` [sigma] for the stated rate."""
        return threshold_for_arl(self.one_sided_arl, self.k_sigma)


@dataclass(frozen=True, slots=True)
class CusumRun:
    """A two-sided CUSUM over the last axis (arrays over the leading axes).

    Attributes
    ----------
    upper, lower
        ``S+`` and ``S-`` after every observation, shape of ``z``.
    alarm
        Index of the first observation with ``max(S+, S-) > h``; -1 if none.
    """

    upper: NDArray[np.float64]
    lower: NDArray[np.float64]
    alarm: NDArray[np.int64]


def cusum(z: NDArray[np.float64] | Sequence[float], k: float, h: float) -> CusumRun:
    """Page's two-sided CUSUM of standardised observations ``z`` (NaN: skipped).

    Parameters
    ----------
    z
        Observations along the last axis (e.g. ``[vehicle, session]``).
    k, h
        Reference value and threshold [sigma].

    Returns
    -------
    CusumRun
        Both statistics after every observation and the first alarm index.
    """
    arr = np.asarray(z, dtype=float)
    up = np.zeros(arr.shape)
    lo = np.zeros(arr.shape)
    sp = np.zeros(arr.shape[:-1])
    sm = np.zeros(arr.shape[:-1])
    alarm = np.full(arr.shape[:-1], -1, dtype=np.int64)
    for i in range(arr.shape[-1]):
        zi = arr[..., i]
        ok = np.isfinite(zi)
        zi = np.where(ok, zi, 0.0)
        sp = np.where(ok, np.maximum(0.0, sp + zi - k), sp)
        sm = np.where(ok, np.maximum(0.0, sm - zi - k), sm)
        up[..., i] = sp
        lo[..., i] = sm
        alarm = np.where((alarm < 0) & (np.maximum(sp, sm) > h), i, alarm)
    return CusumRun(upper=up, lower=lo, alarm=alarm)


@dataclass(frozen=True, slots=True)
class IndicatorTrace:
    """One indicator over the history (arrays over the usable sessions).

    Attributes
    ----------
    name
        The indicator (:attr:`IndicatorModel.name`).
    index
        Positions in the input (time-ordered) of the sessions it used.
    z
        Standardised residuals (NaN where not monitored yet).
    residual
        Raw residuals ``y - prediction`` [ln units] (NaN where not monitored).
    sigma
        The reference's residual spread ``s`` at each session (NaN: none).
    free
        Free covariates of the last fit.
    y
        The indicator less its fixed physics, per used session.
    x_free
        ``[session, covariate]`` values of :attr:`free_names`.
    free_names
        The covariates the physics leaves free (fitted when allowed).
    """

    name: str
    index: tuple[int, ...]
    z: NDArray[np.float64]
    residual: NDArray[np.float64]
    sigma: NDArray[np.float64]
    free: tuple[str, ...]
    y: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    x_free: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    free_names: tuple[str, ...] = ()

    def shift_since(self, onset: int, end: int) -> float:
        """Mean residual of sessions ``onset..end`` against a model of those before.

        The fit uses the covariates of the last fit when ``onset`` sessions
        leave 3 residual degrees of freedom, else the intercept only.
        """
        cols = [self.free_names.index(c) for c in self.free]
        if onset - 1 - len(cols) < 3:
            cols = []
        ref = self.x_free[:onset][:, cols]
        centre = ref.mean(axis=0)
        X = np.column_stack([np.ones(onset), ref - centre])
        coef, *_ = np.linalg.lstsq(X, self.y[:onset], rcond=None)
        new = np.column_stack(
            [np.ones(end - onset + 1), self.x_free[onset : end + 1][:, cols] - centre]
        )
        return float(np.mean(self.y[onset : end + 1] - new @ coef))


def _covariates(s: HistorySession, m0: float) -> dict[str, float]:
    rho = s.air_density_kg_m3
    payload = s.payload_kg if math.isfinite(s.payload_kg) else 0.0
    v = s.bus_voltage_v
    return {
        "ln_density": math.log(rho / RHO0_KG_M3) if math.isfinite(rho) and rho > 0 else math.nan,
        "ln_mass": math.log1p(payload / m0),
        "ln_voltage": math.log(v) if math.isfinite(v) and v > 0 else math.nan,
        "temperature_c": s.temperature_c,
    }


def _beyond_reference(
    ref_x: NDArray[np.float64],
    x_t: NDArray[np.float64],
    sel: NDArray[np.bool_],
    free_names: Sequence[str],
    config: HistoryConfig,
) -> bool:
    """Whether an unfitted covariate of ``no_extrapolation`` varies (NaN: unknown, ignored)."""
    for j, c in enumerate(free_names):
        if sel[j] or c not in config.no_extrapolation:
            continue
        col = np.append(ref_x[:, j], x_t[j])
        col = col[np.isfinite(col)]
        if col.size and np.ptp(col) >= config.min_spread.get(c, 0.0):
            return True
    return False


def standardised_residuals(
    sessions: Sequence[HistorySession], model: IndicatorModel, config: HistoryConfig
) -> IndicatorTrace:
    """The self-starting standardised residuals of one indicator (module Notes).

    Parameters
    ----------
    sessions
        The history, oldest first.
    model
        Which indicator and its fixed physics.
    config
        Reference sizes and spreads.

    Returns
    -------
    IndicatorTrace
        ``z`` N(0, 1) under the model, for the sessions after the first
        ``min_reference`` usable ones.
    """
    rows: list[tuple[int, float, dict[str, float]]] = []
    for i, s in enumerate(sessions):
        y = float(getattr(s, model.name))
        x = _covariates(s, config.vehicle_mass_kg)
        if not math.isfinite(y) or any(not math.isfinite(x[c]) for c in model.fixed):
            continue
        offset = sum(coef * x[c] for c, coef in model.fixed.items())
        rows.append((i, y - offset, x))
    n = len(rows)
    z = np.full(n, np.nan)
    resid = np.full(n, np.nan)
    sigma = np.full(n, np.nan)
    tstat = np.full(n, np.nan)
    dofs = np.ones(n)
    free_names = [c for c in COVARIATES if c not in model.fixed]
    ys = np.asarray([v for _, v, _ in rows], dtype=float)
    xs = np.asarray([[x[c] for c in free_names] for _, _, x in rows], dtype=float).reshape(
        n, len(free_names)
    )
    spreads = np.asarray([config.min_spread.get(c, 0.0) for c in free_names])
    used: tuple[str, ...] = ()
    for t in range(config.min_reference, n):
        r = max(config.min_reference, t - config.reference_lag)
        sel = np.zeros(len(free_names), dtype=bool)
        if r >= config.min_fit_sessions and free_names:
            ref_x = xs[:r]
            known = np.all(np.isfinite(ref_x), axis=0) & np.isfinite(xs[t])
            span = np.where(known, np.ptp(np.where(known, ref_x, 0.0), axis=0), 0.0)
            sel = known & (span >= spreads)
            # Keep at least 3 residual degrees of freedom.
            sel &= np.cumsum(sel) <= max(0, r - 4)
        used = tuple(c for c, on in zip(free_names, sel, strict=True) if on)
        if _beyond_reference(xs[:r], xs[t], sel, free_names, config):
            continue
        ref_free = xs[:r][:, sel]
        centre = ref_free.mean(axis=0)
        X = np.column_stack([np.ones(r), ref_free - centre])
        y_ref = ys[:r]
        coef, *_ = np.linalg.lstsq(X, y_ref, rcond=None)
        dof = r - X.shape[1]
        rss = float(np.sum((y_ref - X @ coef) ** 2))
        s_hat = math.sqrt(rss / dof) if dof > 0 else math.nan
        x_new = np.concatenate([[1.0], xs[t][sel] - centre])
        lev = float(x_new @ np.linalg.solve(X.T @ X, x_new)) if dof > 0 else math.nan
        e = float(ys[t] - x_new @ coef)
        resid[t] = e
        sigma[t] = s_hat
        scale = s_hat * math.sqrt(1.0 + lev)
        if math.isfinite(scale) and scale > 1e-12:
            tstat[t] = e / scale
            dofs[t] = dof
    ok = np.isfinite(tstat)
    # Phi^-1(F_t(t)), on the tail that keeps precision.
    upper = np.asarray(stats.norm.isf(stats.t.sf(np.abs(tstat[ok]), dofs[ok])), dtype=float)
    z[ok] = np.clip(np.sign(tstat[ok]) * upper, -10.0, 10.0)
    return IndicatorTrace(
        name=model.name,
        index=tuple(i for i, _, _ in rows),
        z=z,
        residual=resid,
        sigma=sigma,
        free=used,
        y=ys,
        x_free=xs,
        free_names=tuple(free_names),
    )


@dataclass(frozen=True, slots=True)
class IndicatorState:
    """One indicator's CUSUM at the end of the history (or at its alarm).

    Attributes
    ----------
    name, label
        Indicator key and human label.
    n_monitored
        Sessions with a standardised residual.
    upper, lower
        ``S+`` and ``S-`` at the end (or the alarm) [sigma].
    sigma
        Residual spread of the last reference [ln units] (NaN: none yet).
    free
        Free covariates the last fit used.
    alarm
        Whether this indicator alarmed.
    """

    name: str
    label: str
    n_monitored: int
    upper: float
    lower: float
    sigma: float
    free: tuple[str, ...]
    alarm: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (NaN becomes None)."""
        return {
            "name": self.name,
            "label": self.label,
            "n_monitored": self.n_monitored,
            "upper": _none(self.upper),
            "lower": _none(self.lower),
            "sigma": _none(self.sigma),
            "free": list(self.free),
            "alarm": self.alarm,
        }


def _none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True, slots=True)
class HistoryAssessment:
    """The history test's verdict and the figures behind it.

    Attributes
    ----------
    status
        See :class:`HistoryStatus`.
    explanation
        One line for humans (STATUSTEXT, MQTT, ``rotor-health history``).
    n_sessions
        Sessions in the history.
    indicator
        The alarming indicator's label (``"hover speed"``), "" when none.
    change
        Its size: mean residual since onset against the model of the sessions
        before it, as a fraction of the level (NaN: none).
    sessions_to_detect
        Sessions from onset to alarm, both counted (0: none).
    onset_time_s, alarm_time_s
        Session times of the onset and the alarm (NaN: none).
    threshold_h, k_sigma, false_alarms_per_session
        The CUSUM's parameters.
    indicators
        Every indicator's state.
    """

    status: HistoryStatus
    explanation: str
    n_sessions: int = 0
    indicator: str = ""
    change: float = math.nan
    sessions_to_detect: int = 0
    onset_time_s: float = math.nan
    alarm_time_s: float = math.nan
    threshold_h: float = math.nan
    k_sigma: float = math.nan
    false_alarms_per_session: float = math.nan
    indicators: tuple[IndicatorState, ...] = ()

    @property
    def flagged(self) -> bool:
        """True for a global change."""
        return self.status is HistoryStatus.GLOBAL_CHANGE

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (NaN becomes None)."""
        return {
            "status": self.status.value,
            "explanation": self.explanation,
            "n_sessions": self.n_sessions,
            "indicator": self.indicator or None,
            "change": _none(self.change),
            "sessions_to_detect": self.sessions_to_detect,
            "onset_time_s": _none(self.onset_time_s),
            "alarm_time_s": _none(self.alarm_time_s),
            "threshold_h": _none(self.threshold_h),
            "k_sigma": _none(self.k_sigma),
            "false_alarms_per_session": _none(self.false_alarms_per_session),
            "indicators": [s.to_dict() for s in self.indicators],
        }


def assess_history(
    sessions: Sequence[HistorySession], config: HistoryConfig | None = None
) -> HistoryAssessment:
    """Run the environment model and the CUSUM over a vehicle's history.

    Parameters
    ----------
    sessions
        The vehicle's healthy (or single-session global) sessions since its
        baseline's first session, in any order.
    config
        Parameters; defaults to :class:`HistoryConfig`.

    Returns
    -------
    HistoryAssessment
        GLOBAL_CHANGE at the first alarm of any indicator (latched), else
        IN_CONTROL once some indicator is monitored, else INSUFFICIENT.
    """
    cfg = HistoryConfig() if config is None else config
    ordered = sorted(sessions, key=lambda s: s.time_s)
    n = len(ordered)
    h = cfg.threshold_h
    k = cfg.k_sigma
    base = HistoryAssessment(
        status=HistoryStatus.IN_CONTROL,
        explanation="",
        n_sessions=n,
        threshold_h=h,
        k_sigma=k,
        false_alarms_per_session=cfg.false_alarms_per_session,
    )
    traces = [standardised_residuals(ordered, m, cfg) for m in cfg.indicators]
    runs = [cusum(tr.z, k, h) for tr in traces]
    # The first alarm in session order; ties go to the larger excess over h.
    best: tuple[int, float, int] | None = None
    for j, (tr, run) in enumerate(zip(traces, runs, strict=True)):
        a = int(run.alarm)
        if a < 0:
            continue
        pos = tr.index[a]
        excess = max(float(run.upper[a]), float(run.lower[a])) / h
        if best is None or (pos, -excess) < (best[0], -best[1]):
            best = (pos, excess, j)
    states = []
    for j, (m, tr, run) in enumerate(zip(cfg.indicators, traces, runs, strict=True)):
        monitored = int(np.sum(np.isfinite(tr.z)))
        end = int(run.alarm) if best is not None and j == best[2] else len(tr.z) - 1
        if best is not None and j != best[2]:
            # The others as they stood at the alarm.
            end = sum(1 for i in tr.index if i <= best[0]) - 1
        sig = tr.sigma[: end + 1] if end >= 0 else np.array([])
        finite = sig[np.isfinite(sig)]
        states.append(
            IndicatorState(
                name=m.name,
                label=m.label,
                n_monitored=monitored,
                upper=float(run.upper[end]) if end >= 0 else 0.0,
                lower=float(run.lower[end]) if end >= 0 else 0.0,
                sigma=float(finite[-1]) if finite.size else math.nan,
                free=tr.free,
                alarm=best is not None and j == best[2],
            )
        )
    base = _with(base, indicators=tuple(states))
    if best is None:
        monitored = max((s.n_monitored for s in states), default=0)
        if monitored == 0:
            need = cfg.min_reference + 1
            return _with(
                base,
                status=HistoryStatus.INSUFFICIENT,
                explanation=(
                    f"{n} session(s) in the history; the history test needs {need} "
                    "with the steady levels and the air density"
                ),
            )
        worst = max(states, key=lambda s: max(s.upper, s.lower))
        return _with(
            base,
            explanation=(
                f"no global change over {n} sessions (CUSUM at most "
                f"{max(worst.upper, worst.lower):.1f} of h={h:.2f}, {worst.label})"
            ),
        )
    pos, _, j = best
    tr, run, m = traces[j], runs[j], cfg.indicators[j]
    a = int(run.alarm)
    upper_side = bool(run.upper[a] > h)
    side = run.upper if upper_side else run.lower
    zero = np.flatnonzero(side[: a + 1] <= 0.0)
    first_monitored = int(np.flatnonzero(np.isfinite(tr.z))[0])
    start = max(int(zero[-1]) + 1 if zero.size else first_monitored, first_monitored)
    # The change point within the CUSUM's run: the likelihood-ratio estimate
    # argmax_j (sum_{j..a} z)^2 / (a - j + 1) over the sessions of the run.
    signed = np.nan_to_num(tr.z[start : a + 1]) * (1.0 if upper_side else -1.0)
    tail = np.cumsum(signed[::-1])[::-1]
    score = np.where(tail > 0, tail**2 / np.arange(len(tail), 0, -1), -1.0)
    onset = start + int(np.argmax(score))
    change = math.expm1(tr.shift_since(onset, a))
    delay = a - onset + 1
    return _with(
        base,
        status=HistoryStatus.GLOBAL_CHANGE,
        indicator=m.label,
        change=change,
        sessions_to_detect=delay,
        onset_time_s=ordered[tr.index[onset]].time_s,
        alarm_time_s=ordered[pos].time_s,
        explanation=(
            f"global change: {m.label} {change * 100:+.1f} % beyond the environment model, "
            f"flagged after {delay} session(s) (CUSUM, h={h:.2f}, "
            f"{cfg.false_alarms_per_session * 1000:g} false alarms per 1,000 sessions)"
        ),
    )


def _with(a: HistoryAssessment, **changes: Any) -> HistoryAssessment:
    return replace(a, **changes)
