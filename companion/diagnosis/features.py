"""Session features: what one diagnostic session measured, and how it is computed.

:class:`SessionAccumulator` (streaming, one call per MAVLink message; the
service's option ``CoreDiagnosis(streaming=True)``) and :func:`analyse_session`
(arrays: the service's buffered session by default, the campaign, tests) feed
the same lock-in sums (:mod:`companion.diagnosis.lockin`) and finish through
the same :func:`features_from_windows`, so the service and the campaign run
one estimator.

Scores (docs/METHOD.md, "Sensitivities and pair scores" to "Common mode"), per valid window:

* relative sensitivities ``S_I = A_I / A_w`` and ``S_P = A_P / A_w``;
* pairwise score ``s_ij`` = the one of ``ln(S_I,i / S_I,j)``,
  ``ln(S_P,i / S_P,j)`` with the larger magnitude, sign kept (the paper's
  adaptive channel selection);
* per-rotor isolation ``iso_m`` = ``ln S_m - median_{k != m} ln S_k`` with the
  same adaptive selection, which names rotors that the two-pair plane cannot
  see (both rotors of one diagonal pair);
* ``CM`` = median over rotors of ``A_w``.

Steady-state features (beyond the paper), per session and rotor, from the
fitted window offsets: ``ln(P / w^3)`` (mean DC power over mean speed cubed),
its isolation against the other rotors, its median over rotors (a second
common-mode indicator), and the isolation of ``ln w`` (which a thrust loss
raises and friction does not: the basis of the fault-type hint).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from companion.diagnosis.config import DiagnosisConfig
from companion.diagnosis.lockin import (
    CHANNEL_BELOW_STEP,
    CHANNEL_CONSTANT,
    CHANNEL_OK,
    CHANNELS,
    CURRENT,
    POWER,
    SPEED,
    VOLTAGE,
    WINDOW_PAST_DATA,
    WindowEstimates,
    WindowSums,
    accumulate_batch,
    reference_signal,
    solve_windows,
    stack_windows,
    window_indices,
)
from companion.errors import DiagnosisError

__all__ = [
    "SessionAccumulator",
    "SessionFeatures",
    "adaptive_select",
    "analyse_session",
    "analyse_sessions",
    "channel_validity",
    "esc_rates_hz",
    "features_from_windows",
    "isolation",
]

FloatArray = npt.NDArray[np.float64]
_T = TypeVar("_T")

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0


def adaptive_select(a: FloatArray, b: FloatArray) -> FloatArray:
    """Element-wise the one of ``a``, ``b`` with the larger magnitude, sign kept.

    A NaN (a refused channel) never wins over a finite value.
    """
    with np.errstate(invalid="ignore"):
        pick_a = (np.abs(a) >= np.abs(b)) | np.isnan(b)
    return np.where(pick_a, a, b)


@functools.lru_cache(maxsize=16)
def _others(n: int) -> npt.NDArray[np.intp]:
    """(n, n - 1) indices of the other rotors of each rotor (read-only)."""
    others = np.array([[k for k in range(n) if k != m] for m in range(n)], dtype=np.intp)
    others.setflags(write=False)
    return others


def isolation(values: FloatArray) -> FloatArray:
    """``v_m - median_{k != m} v_k`` along the last axis (rotors)."""
    v = np.asarray(values, dtype=float)
    n = v.shape[-1]
    if n < 2:
        return np.full_like(v, np.nan)
    others = v[..., _others(n)]
    if n % 2 == 0:
        # An odd number of others: the median is the middle one, NaN if any is
        # NaN (sorted last), as np.median gives it, without its overhead.
        ranked = np.sort(others, axis=-1)
        med = np.where(np.isnan(ranked[..., -1]), np.nan, ranked[..., (n - 1) // 2])
    else:
        med = np.median(others, axis=-1)
    return np.asarray(v - med, dtype=float)


def _column_medians(a: FloatArray) -> list[float]:
    """Median of each column of ``(windows, k)`` ``a`` (NaN for no window).

    One ``np.median(a, axis=0)``: the same selection per column as a median
    of each column alone, so the same values.
    """
    if a.shape[0] == 0:
        return [math.nan] * a.shape[1]
    med: list[float] = np.median(a, axis=0).tolist()
    return med


def _frozen(a: FloatArray) -> FloatArray:
    """``a``, made read-only (a memoised value handed out only as a copy)."""
    a.setflags(write=False)
    return a


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, tuple | list):
        return [_nan_to_none(v) for v in value]
    return value


def _none_to_nan(value: Any) -> Any:
    if value is None:
        return math.nan
    if isinstance(value, list | tuple):
        return tuple(_none_to_nan(v) for v in value)
    return float(value)


def _tuple1(a: FloatArray) -> tuple[float, ...]:
    # tolist() gives the same Python floats as float() of each element, in one call.
    values: list[float] = np.asarray(a, dtype=float).ravel().tolist()
    return tuple(values)


def _tuple2(a: FloatArray) -> tuple[tuple[float, ...], ...]:
    rows: list[list[float]] = np.asarray(a, dtype=float).tolist()
    return tuple(map(tuple, rows))


@dataclass(frozen=True)
class SessionFeatures:
    """Everything the decision needs from one session (JSON via to_dict/from_dict).

    Stored are the primary lock-in and steady-state measurements; every
    score is derived from them by a property, so a stored session can be
    re-scored by a later version of the decision.

    Attributes
    ----------
    n_rotors, pairs, excitation_freq_hz
        The layout and excitation this session was analysed with.
    windows_total
        Windows inside the measuring interval (valid or not): the two at each
        end, which the half overlap makes reach past the session's data, are
        not counted.
    window_start_s
        Start time (vehicle time) of each valid window, ascending.
    amp_speed_rpm, amp_current_a, amp_power_w
        ``[window][rotor]`` lock-in amplitudes of the valid windows.
    phase_speed_rad, phase_current_rad
        Per rotor, the session's circular mean of the response phase relative
        to the rotor's own applied excitation.
    ref_amplitude
        Median applied excitation amplitude (normalised command units).
    mean_speed_rpm, mean_current_a, mean_power_w, mean_voltage_v
        Per rotor, steady-state levels (mean of the windows' fitted offsets).
    mean_temperature_c
        Mean ESC temperature over the session, if reported.
    invalid_reasons
        Count of invalid windows by reason.
    notes
        Validity notes in plain words.
    window_mean_speed_rpm, window_mean_power_w
        ``[window][rotor]`` fitted offsets of the valid windows (for the
        within-session scatter of the steady-state features).
    current_valid, power_valid
        Per rotor, whether the current / power channel carried a response in
        this session (empty: all did, as in features stored before these
        fields existed). A refused channel's amplitudes and steady-state
        levels are NaN, so no score is made from it; the reasons are in
        :attr:`channel_reasons`.
    channel_reasons
        Why each refused channel was refused, in plain words (e.g. ``"ESC 2
        current constant at 0.80 A: carries no response"``).
    esc_rate_hz
        Per rotor, the measured ESC sample rate (median over the windows
        that received its samples of ``(n - 1) / span``) [Hz]; NaN for a
        rotor that never reported.
    """

    n_rotors: int
    pairs: tuple[tuple[int, int], ...]
    excitation_freq_hz: float
    windows_total: int
    window_start_s: tuple[float, ...]
    amp_speed_rpm: tuple[tuple[float, ...], ...]
    amp_current_a: tuple[tuple[float, ...], ...]
    amp_power_w: tuple[tuple[float, ...], ...]
    phase_speed_rad: tuple[float, ...]
    phase_current_rad: tuple[float, ...]
    ref_amplitude: float
    mean_speed_rpm: tuple[float, ...]
    mean_current_a: tuple[float, ...]
    mean_power_w: tuple[float, ...]
    mean_voltage_v: tuple[float, ...]
    mean_temperature_c: float | None = None
    invalid_reasons: Mapping[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    window_mean_speed_rpm: tuple[tuple[float, ...], ...] = ()
    window_mean_power_w: tuple[tuple[float, ...], ...] = ()
    current_valid: tuple[bool, ...] = ()
    power_valid: tuple[bool, ...] = ()
    channel_reasons: tuple[str, ...] = ()
    esc_rate_hz: tuple[float, ...] = ()

    # ----- memo of derived values ----------------------------------------------------
    @functools.cached_property
    def _memo(self) -> dict[str, Any]:
        """Derived values computed so far (the fields are immutable, so each is computed once).

        ``functools.cached_property`` stores this dict in the instance's
        ``__dict__`` directly, which a frozen dataclass without slots allows; it
        is not a field (no part of equality, ``repr`` or :meth:`to_dict`).
        ``dataclasses.replace`` starts a new one; a pickle or copy keeps it
        (the same fields, so the same values: a process that computed them
        hands them on).
        """
        return {}

    def _memoised(self, key: str, compute: Callable[[], _T]) -> _T:
        """``compute()``, evaluated once per instance under ``key``.

        A memoised array is read-only; public methods hand out copies of it.
        """
        memo = self._memo
        if key not in memo:
            memo[key] = compute()
        value: _T = memo[key]
        return value

    # ----- channel validity ---------------------------------------------------------
    def channels_used(self) -> dict[str, tuple[int, ...]]:
        """1-based rotors whose ``speed`` / ``current`` / ``power`` channel entered the scores."""
        rotors = range(1, self.n_rotors + 1)
        speed = tuple(rotors) if self.windows_used else ()

        def ok(flags: tuple[bool, ...]) -> tuple[int, ...]:
            if not self.windows_used:
                return ()
            return tuple(r for r in rotors if not flags or flags[r - 1])

        return {"speed": speed, "current": ok(self.current_valid), "power": ok(self.power_valid)}

    # ----- derived: lock-in scores -------------------------------------------------
    @property
    def windows_used(self) -> int:
        """Number of valid windows."""
        return len(self.window_start_s)

    def _amps(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(A_w, A_I, A_P)`` as read-only ``(windows, rotors)`` arrays (memoised)."""

        def compute() -> tuple[FloatArray, FloatArray, FloatArray]:
            shape = (self.windows_used, self.n_rotors)
            return (
                _frozen(np.asarray(self.amp_speed_rpm, dtype=float).reshape(shape)),
                _frozen(np.asarray(self.amp_current_a, dtype=float).reshape(shape)),
                _frozen(np.asarray(self.amp_power_w, dtype=float).reshape(shape)),
            )

        return self._memoised("amps", compute)

    def _log_sensitivities(self) -> tuple[FloatArray, FloatArray]:
        def compute() -> tuple[FloatArray, FloatArray]:
            a_w, a_i, a_p = self._amps()
            with np.errstate(divide="ignore", invalid="ignore"):
                return _frozen(np.log(a_i / a_w)), _frozen(np.log(a_p / a_w))

        return self._memoised("log_sensitivities", compute)

    def log_sensitivities(self) -> tuple[FloatArray, FloatArray]:
        """``(ln S_I, ln S_P)``, each ``(windows, rotors)``."""
        ls_i, ls_p = self._log_sensitivities()
        return ls_i.copy(), ls_p.copy()

    def _pair_scores(self) -> FloatArray:
        def compute() -> FloatArray:
            ls_i, ls_p = self._log_sensitivities()
            cols = []
            for i, j in self.pairs:
                cols.append(
                    adaptive_select(
                        ls_i[:, i - 1] - ls_i[:, j - 1], ls_p[:, i - 1] - ls_p[:, j - 1]
                    )
                )
            return _frozen(np.stack(cols, axis=-1) if cols else np.zeros((self.windows_used, 0)))

        return self._memoised("pair_scores", compute)

    def pair_scores(self) -> FloatArray:
        """``(windows, pairs)`` adaptive pairwise scores ``s_ij`` per window."""
        return self._pair_scores().copy()

    def _isolation_scores(self) -> FloatArray:
        def compute() -> FloatArray:
            ls_i, ls_p = self._log_sensitivities()
            return _frozen(adaptive_select(isolation(ls_i), isolation(ls_p)))

        return self._memoised("isolation_scores", compute)

    def isolation_scores(self) -> FloatArray:
        """``(windows, rotors)`` adaptive per-rotor isolation scores per window."""
        return self._isolation_scores().copy()

    @property
    def pair_names(self) -> tuple[str, ...]:
        """``("s12", "s34")`` for the default pairs."""
        return tuple(f"s{i}{j}" for i, j in self.pairs)

    def pair_medians(self) -> dict[str, float]:
        """Time-median of each pairwise score over the valid windows."""

        def compute() -> dict[str, float]:
            med = _column_medians(self._pair_scores())
            return dict(zip(self.pair_names, med, strict=True))

        return dict(self._memoised("pair_medians", compute))

    def pair_spreads(self) -> dict[str, float]:
        """Standard deviation of each pairwise score over the valid windows."""
        s = self._pair_scores()
        return {
            name: float(np.std(s[:, p], ddof=1)) if s.shape[0] > 1 else math.nan
            for p, name in enumerate(self.pair_names)
        }

    @property
    def s12(self) -> float:
        """Median score of the first pair (``(1,2)`` by default)."""
        return next(iter(self.pair_medians().values()), math.nan)

    @property
    def s34(self) -> float:
        """Median score of the second pair (``(3,4)`` by default)."""
        vals = list(self.pair_medians().values())
        return vals[1] if len(vals) > 1 else math.nan

    def isolation_medians(self) -> FloatArray:
        """Per-rotor time-median of the isolation scores."""

        def compute() -> FloatArray:
            iso = self._isolation_scores()
            return _frozen(
                np.median(iso, axis=0) if iso.shape[0] else np.full(self.n_rotors, math.nan)
            )

        return self._memoised("isolation_medians", compute).copy()

    # ----- derived: speed response per unit command (open-loop ESCs) ---------------
    def speed_response_pair_scores(self) -> FloatArray:
        """``(windows, pairs)`` speed-response pair scores ``w_ij = ln(A_w,i / A_w,j)``.

        Notes
        -----
        The speed response per unit command of rotor ``m`` is ``A_w,m / A_u``,
        with ``A_u`` the window's applied excitation amplitude. Every rotor
        gets the same ``|A_u|`` (the excitation runs along the null-space
        pattern, whose entries are +-1), so a ratio between two rotors is the
        ratio of their speed amplitudes. With a closed-loop speed ESC the loop
        sets this gain and it is blind to the rotor; with an open-loop (duty)
        ESC it is the motor's own ``|dw/dd|``, which friction and the higher
        speed of a thrust-loss rotor lower (docs/DIAGNOSIS.md, "Open-loop
        (duty) ESCs"). These are the only lock-in scores left when a rotor's
        current channel is refused.
        """
        return self._speed_response_pair_scores().copy()

    def _ln_speed_amplitude(self) -> FloatArray:
        def compute() -> FloatArray:
            a_w, _, _ = self._amps()
            with np.errstate(divide="ignore", invalid="ignore"):
                return _frozen(np.log(a_w))

        return self._memoised("ln_speed_amplitude", compute)

    def _speed_response_pair_scores(self) -> FloatArray:
        def compute() -> FloatArray:
            ln_w = self._ln_speed_amplitude()
            cols = [ln_w[:, i - 1] - ln_w[:, j - 1] for i, j in self.pairs]
            return _frozen(np.stack(cols, axis=-1) if cols else np.zeros((self.windows_used, 0)))

        return self._memoised("speed_response_pair_scores", compute)

    def _speed_response_isolation_scores(self) -> FloatArray:
        def compute() -> FloatArray:
            with np.errstate(divide="ignore", invalid="ignore"):
                return _frozen(isolation(self._ln_speed_amplitude()))

        return self._memoised("speed_response_isolation_scores", compute)

    def speed_response_isolation_scores(self) -> FloatArray:
        """``(windows, rotors)`` ``ln A_w,m - median_{k != m} ln A_w,k`` per window."""
        return self._speed_response_isolation_scores().copy()

    @property
    def speed_response_names(self) -> tuple[str, ...]:
        """``("w12", "w34")`` for the default pairs."""
        return tuple(f"w{i}{j}" for i, j in self.pairs)

    def speed_response_medians(self) -> dict[str, float]:
        """Time-medians of the speed-response pair (``w12``) and isolation (``w_iso_m``) scores."""

        def compute() -> dict[str, float]:
            s = _column_medians(self._speed_response_pair_scores())
            iso = _column_medians(self._speed_response_isolation_scores())
            out = dict(zip(self.speed_response_names, s, strict=True))
            for m in range(self.n_rotors):
                out[f"w_iso_{m + 1}"] = iso[m]
            return out

        return dict(self._memoised("speed_response_medians", compute))

    def _cm_windows_rpm(self) -> FloatArray:
        def compute() -> FloatArray:
            a_w, _, _ = self._amps()
            return _frozen(np.median(a_w, axis=1) if a_w.shape[0] else np.zeros(0))

        return self._memoised("cm_windows_rpm", compute)

    def cm_windows_rpm(self) -> FloatArray:
        """Per-window common-mode indicator ``median_m A_w,m`` [rpm]."""
        return self._cm_windows_rpm().copy()

    @property
    def cm_rpm(self) -> float:
        """Session CM: time-median of the per-window ``median_m A_w,m`` [rpm]."""

        def compute() -> float:
            cm = self._cm_windows_rpm()
            return float(np.median(cm)) if cm.size else math.nan

        return self._memoised("cm_rpm", compute)

    # ----- derived: steady state ---------------------------------------------------
    def ln_power_per_speed3(self) -> FloatArray:
        """Per rotor ``ln(P / w^3)`` with ``P`` [W] and ``w`` [rad/s]."""
        p = np.asarray(self.mean_power_w, dtype=float)
        w = np.asarray(self.mean_speed_rpm, dtype=float) * _RPM_TO_RAD_S
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(np.log(p) - 3.0 * np.log(w), dtype=float)

    def steady_isolation(self) -> FloatArray:
        """Per rotor ``ln(P/w^3)`` against the median of the other rotors."""
        return isolation(self.ln_power_per_speed3())

    def spin_pattern(self) -> FloatArray | None:
        """Per rotor ``+1`` / ``-1`` by spin direction, when two pairs cover every rotor.

        The pairs are rotors of equal spin direction (docs/METHOD.md,
        "Sensitivities and pair scores"), so for a quad-X the first pair's
        rotors get ``+1`` and the second's ``-1``. None for another layout.
        """
        if len(self.pairs) != 2:
            return None
        out = np.zeros(self.n_rotors)
        for sign, pair in zip((1.0, -1.0), self.pairs, strict=True):
            for r in pair:
                out[r - 1] = sign
        return out if np.all(out != 0.0) else None

    def _without_yaw_trim(self, ln_w: FloatArray) -> FloatArray:
        """``ln w`` less its component along the spin pattern (the yaw trim).

        Notes
        -----
        The yaw torque is ``sum_m d_m kQ w_m^2`` (``d_m`` the spin direction),
        so the flight controller's yaw output moves ``ln w`` along ``d``. A
        thrust loss leaves that component alone to first order: the yaw balance
        ``w1^2 + w2^2 = w3^2 + w4^2`` holds however the thrust is shared, and
        kT x 0.9 on rotor 3 moves it by 2e-4 against a speed isolation of
        +0.026. A torque fault does move it: with open-loop ESCs, friction on
        rotor 2 slows that rotor at its duty and the yaw loop re-trims, which
        raises rotors 3 and 4 alike (+0.0018 in ``ln w`` per 5 % of hover
        torque). Left in, that trim reads as a thrust loss on the other pair's
        two rotors. Taking it out keeps the mean-speed isolation a thrust-share
        statistic.
        """
        d = self.spin_pattern()
        if d is None:
            return ln_w
        coef = (ln_w @ d) / float(d @ d)
        return np.asarray(ln_w - np.multiply.outer(coef, d), dtype=float)

    def speed_isolation(self) -> FloatArray:
        """Per rotor ``ln w`` (yaw trim removed) against the median of the other rotors."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ln_w = np.log(np.asarray(self.mean_speed_rpm, dtype=float))
        return isolation(self._without_yaw_trim(ln_w))

    def window_steady_isolation(self) -> tuple[FloatArray, FloatArray]:
        """Per window ``(ln P/w^3 isolation, ln w isolation)``, each (windows, rotors).

        The ``ln w`` isolation is taken as :meth:`speed_isolation` takes it (yaw trim removed).
        """
        w = np.asarray(self.window_mean_speed_rpm, dtype=float).reshape(-1, self.n_rotors)
        p = np.asarray(self.window_mean_power_w, dtype=float).reshape(-1, self.n_rotors)
        with np.errstate(divide="ignore", invalid="ignore"):
            ln_w = np.log(w * _RPM_TO_RAD_S)
            return isolation(np.log(p) - 3.0 * ln_w), isolation(self._without_yaw_trim(ln_w))

    @property
    def steady_cm(self) -> float:
        """Median over rotors of ``ln(P/w^3)`` (second common-mode indicator)."""
        v = self.ln_power_per_speed3()
        return float(np.median(v)) if v.size else math.nan

    @property
    def mean_bus_voltage_v(self) -> float:
        """Mean bus voltage over rotors and session [V]."""
        v = np.asarray(self.mean_voltage_v, dtype=float)
        v = v[np.isfinite(v)]
        return float(np.mean(v)) if v.size else math.nan

    # ----- serialisation -------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Derived statistics as plain JSON values (NaN -> None)."""
        return {
            "windows_used": self.windows_used,
            "windows_total": self.windows_total,
            "pair_medians": {k: _nan_to_none(v) for k, v in self.pair_medians().items()},
            "pair_spreads": {k: _nan_to_none(v) for k, v in self.pair_spreads().items()},
            "isolation_medians": _nan_to_none(_tuple1(self.isolation_medians())),
            "speed_response": {
                k: _nan_to_none(v) for k, v in self.speed_response_medians().items()
            },
            "cm_rpm": _nan_to_none(self.cm_rpm),
            "ln_p_w3": _nan_to_none(_tuple1(self.ln_power_per_speed3())),
            "steady_isolation": _nan_to_none(_tuple1(self.steady_isolation())),
            "speed_isolation": _nan_to_none(_tuple1(self.speed_isolation())),
            "steady_cm": _nan_to_none(self.steady_cm),
            "mean_bus_voltage_v": _nan_to_none(self.mean_bus_voltage_v),
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (strict JSON: NaN stored as null)."""
        return {
            "version": 1,
            "n_rotors": self.n_rotors,
            "pairs": [list(p) for p in self.pairs],
            "excitation_freq_hz": self.excitation_freq_hz,
            "windows_total": self.windows_total,
            "window_start_s": _nan_to_none(self.window_start_s),
            "amp_speed_rpm": _nan_to_none(self.amp_speed_rpm),
            "amp_current_a": _nan_to_none(self.amp_current_a),
            "amp_power_w": _nan_to_none(self.amp_power_w),
            "phase_speed_rad": _nan_to_none(self.phase_speed_rad),
            "phase_current_rad": _nan_to_none(self.phase_current_rad),
            "ref_amplitude": _nan_to_none(self.ref_amplitude),
            "mean_speed_rpm": _nan_to_none(self.mean_speed_rpm),
            "mean_current_a": _nan_to_none(self.mean_current_a),
            "mean_power_w": _nan_to_none(self.mean_power_w),
            "mean_voltage_v": _nan_to_none(self.mean_voltage_v),
            "mean_temperature_c": _nan_to_none(self.mean_temperature_c),
            "invalid_reasons": dict(self.invalid_reasons),
            "notes": list(self.notes),
            "window_mean_speed_rpm": _nan_to_none(self.window_mean_speed_rpm),
            "window_mean_power_w": _nan_to_none(self.window_mean_power_w),
            "current_valid": list(self.current_valid),
            "power_valid": list(self.power_valid),
            "channel_reasons": list(self.channel_reasons),
            "esc_rate_hz": _nan_to_none(self.esc_rate_hz),
            "summary": self.summary(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SessionFeatures:
        """Inverse of :meth:`to_dict` (the ``summary`` block is ignored).

        Raises
        ------
        DiagnosisError
            If a field is missing or malformed.
        """
        try:
            temp = data.get("mean_temperature_c")
            return cls(
                n_rotors=int(data["n_rotors"]),
                pairs=tuple((int(p[0]), int(p[1])) for p in data["pairs"]),
                excitation_freq_hz=float(data["excitation_freq_hz"]),
                windows_total=int(data["windows_total"]),
                window_start_s=_none_to_nan(data["window_start_s"]),
                amp_speed_rpm=_none_to_nan(data["amp_speed_rpm"]),
                amp_current_a=_none_to_nan(data["amp_current_a"]),
                amp_power_w=_none_to_nan(data["amp_power_w"]),
                phase_speed_rad=_none_to_nan(data["phase_speed_rad"]),
                phase_current_rad=_none_to_nan(data["phase_current_rad"]),
                ref_amplitude=_none_to_nan(data["ref_amplitude"]),
                mean_speed_rpm=_none_to_nan(data["mean_speed_rpm"]),
                mean_current_a=_none_to_nan(data["mean_current_a"]),
                mean_power_w=_none_to_nan(data["mean_power_w"]),
                mean_voltage_v=_none_to_nan(data["mean_voltage_v"]),
                mean_temperature_c=None if temp is None else float(temp),
                invalid_reasons={
                    str(k): int(v) for k, v in data.get("invalid_reasons", {}).items()
                },
                notes=tuple(str(n) for n in data.get("notes", ())),
                window_mean_speed_rpm=_none_to_nan(data.get("window_mean_speed_rpm", [])),
                window_mean_power_w=_none_to_nan(data.get("window_mean_power_w", [])),
                current_valid=tuple(bool(b) for b in data.get("current_valid", ())),
                power_valid=tuple(bool(b) for b in data.get("power_valid", ())),
                channel_reasons=tuple(str(r) for r in data.get("channel_reasons", ())),
                esc_rate_hz=_none_to_nan(data.get("esc_rate_hz", [])),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise DiagnosisError(f"malformed session features: {exc}") from exc


def _circular_mean(phase_rad: FloatArray) -> FloatArray:
    if phase_rad.shape[0] == 0:
        return np.full(phase_rad.shape[1:], math.nan)
    return np.asarray(np.angle(np.mean(np.exp(1j * phase_rad), axis=0)), dtype=float)


_UNITS = {CURRENT: ("current", "A"), POWER: ("power", "W")}


def _refusal(
    code: int,
    rotor: int,
    ch: int,
    level: float,
    step: float,
    amp: float,
    snr: float,
    config: DiagnosisConfig,
) -> str:
    name, unit = _UNITS[ch]
    if code == CHANNEL_CONSTANT:
        return f"ESC {rotor} {name} constant at {level:.2f} {unit}: carries no response"
    if code == CHANNEL_BELOW_STEP:
        return (
            f"ESC {rotor} {name} quantised to {step:.3g} {unit}: the {amp:.2g} {unit}"
            " response is below one step"
        )
    return (
        f"ESC {rotor} {name} response not above its noise (median SNR {snr:.1f},"
        f" needs {config.min_response_snr:g})"
    )


def channel_validity(
    estimates: WindowEstimates, config: DiagnosisConfig, session: int, keep: npt.NDArray[np.int64]
) -> tuple[tuple[bool, ...], tuple[bool, ...], tuple[str, ...]]:
    """Per rotor, whether current and power carry a response over the kept windows.

    A channel is refused for the session when it fails
    :func:`~companion.diagnosis.lockin.channel_status` in at least half of the
    valid windows (a vote, so that a responding channel is not lost to one
    unlucky window and a dead one cannot pass on a few flukes; see
    ``DiagnosisConfig.min_response_snr``). Power is ``V * I``: its per-rotor
    content is the current's, so it is refused with the current. The reason
    is the commonest failure, with its numbers.

    Returns
    -------
    current_valid, power_valid, reasons
    """
    r_n = config.n_rotors
    if not keep.size or estimates.channel_code.size == 0:
        return (True,) * r_n, (True,) * r_n, ()
    code = estimates.channel_code[session, keep]  # (W, R, C)
    snr = estimates.response_snr[session, keep]
    amp = estimates.amplitude[session, keep]
    level = estimates.level_min[session, keep]
    step = estimates.step[session, keep]
    valid: dict[int, list[bool]] = {CURRENT: [], POWER: []}
    reasons: list[str] = []
    for m in range(r_n):
        for ch in (CURRENT, POWER):
            c = code[:, m, ch]
            ok = int(np.sum(c == CHANNEL_OK)) * 2 > c.size
            if ch == POWER and not valid[CURRENT][m]:
                valid[ch].append(False)
                reasons.append(f"ESC {m + 1} power refused: it is V x I of the refused current")
                continue
            valid[ch].append(ok)
            if ok:
                continue
            bad = c[c != CHANNEL_OK]
            worst = int(np.bincount(bad).argmax())
            sel = c == worst
            reasons.append(
                _refusal(
                    worst,
                    m + 1,
                    ch,
                    float(np.median(level[sel, m, ch])),
                    float(np.median(step[sel, m, ch])),
                    float(np.median(amp[sel, m, ch])),
                    float(np.median(snr[sel, m, ch])),
                    config,
                )
            )
    return tuple(valid[CURRENT]), tuple(valid[POWER]), tuple(reasons)


def _speed_refusals(estimates: WindowEstimates, session: int) -> tuple[str, ...]:
    """ESCs whose rpm never changed within most of the windows that hold their samples.

    A stuck rpm invalidates its windows (speed is every score's denominator);
    this names it at the session level, with its value.
    """
    if estimates.channel_code.size == 0:
        return ()
    code = estimates.channel_code[session, :, :, SPEED]  # (W, R)
    seen = estimates.count[session] > 0
    out: list[str] = []
    for m in range(code.shape[1]):
        c = code[seen[:, m], m]
        if c.size and int(np.sum(c == CHANNEL_CONSTANT)) * 2 > c.size:
            level = float(np.median(estimates.level_min[session, seen[:, m], m, SPEED]))
            out.append(f"ESC {m + 1} rpm stuck at {level:.0f} rpm: carries no response")
    return tuple(out)


def esc_rates_hz(estimates: WindowEstimates, session: int = 0) -> FloatArray:
    """Per rotor, the median over windows of ``(n - 1) / (last - first)`` [Hz] (NaN: no data)."""
    if estimates.count.size == 0:
        return np.zeros(0)
    n = estimates.count[session].astype(float)  # (W, R)
    span = estimates.last_s[session] - estimates.first_s[session]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where((n >= 2) & (span > 0), (n - 1) / span, np.nan)
    if rate.shape[0] and np.isfinite(rate).all():
        # Every window measured every rotor: one median per column at once.
        all_rates: FloatArray = np.median(rate, axis=0)
        return all_rates
    out = np.full(rate.shape[1], np.nan)
    for m in range(rate.shape[1]):
        col = rate[:, m]
        col = col[np.isfinite(col)]
        if col.size:
            out[m] = float(np.median(col))
    return out


def _esc_rates_all(estimates: WindowEstimates) -> FloatArray | None:
    """(V, R) :func:`esc_rates_hz` of every session at once, when the windows that
    measured a rate are the same for every rotor of every session (the ones at the
    ends of the measuring interval often measure none): one median per lane over
    those windows, the same values; else None."""
    if estimates.count.size == 0 or estimates.count.shape[1] == 0:
        return None
    n = estimates.count.astype(float)  # (V, W, R)
    span = estimates.last_s - estimates.first_s
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where((n >= 2) & (span > 0), (n - 1) / span, np.nan)
    finite = np.isfinite(rate)
    windows = np.asarray(finite.all(axis=(0, 2)), dtype=bool)
    if not windows.any() or not np.array_equal(
        finite, np.broadcast_to(windows[None, :, None], finite.shape)
    ):
        return None
    rates: FloatArray = np.median(rate[:, windows], axis=1)
    return rates


def features_from_windows(
    estimates: WindowEstimates,
    config: DiagnosisConfig,
    session: int = 0,
    temperature_c: float | None = None,
    notes: Sequence[str] = (),
    *,
    esc_rate_hz: FloatArray | None = None,
) -> SessionFeatures:
    """Session features from solved windows (the common tail of both feeds).

    ``session`` picks one session of a multi-session :class:`WindowEstimates`.
    Adds the one validity check that needs the whole session: a window whose
    mean rotor speeds stray from the session median by more than
    ``max_speed_spread_frac`` was not flown in the same steady hover.
    ``esc_rate_hz``: this session's :func:`esc_rates_hz`, when the caller
    computed every session's at once (:func:`_esc_rates_all`).
    """
    v = session
    reasons: dict[str, int] = {}
    past_data = 0
    for why in estimates.reasons[v] if estimates.reasons else ():
        if why == WINDOW_PAST_DATA:
            # The half-overlapping windows at the ends of the measuring interval
            # were never covered: not a rejection, and not counted as a window.
            past_data += 1
        elif why is not None:
            reasons[why] = reasons.get(why, 0) + 1
    keep = np.flatnonzero(estimates.valid[v]) if estimates.valid.size else np.zeros(0, int)
    if keep.size:
        speeds = estimates.mean[v, keep, :, SPEED]
        med = np.median(speeds, axis=0)
        steady = np.all(np.abs(speeds - med) <= config.max_speed_spread_frac * med, axis=1)
        dropped = int(np.sum(~steady))
        if dropped:
            key = "not steady (speed level differs from session)"
            reasons[key] = reasons.get(key, 0) + dropped
        keep = keep[steady]
    r_n = config.n_rotors
    if keep.size:
        amp = estimates.amplitude[v, keep]
        mean = estimates.mean[v, keep]
        phase = estimates.phase_rad[v, keep]
        ref_amp = float(np.median(estimates.ref_amplitude[v, keep]))
    else:
        amp = np.zeros((0, r_n, len(CHANNELS)))
        mean = np.full((1, r_n, len(CHANNELS)), np.nan)
        phase = np.zeros((0, r_n, len(CHANNELS)))
        ref_amp = math.nan
    cur_ok, pow_ok, refused = channel_validity(estimates, config, v, keep)
    refused = _speed_refusals(estimates, v) + refused
    if keep.size:
        amp = amp.copy()
        mean = mean.copy()
        amp[:, ~np.asarray(cur_ok), CURRENT] = np.nan
        amp[:, ~np.asarray(pow_ok), POWER] = np.nan
        mean[:, ~np.asarray(pow_ok), POWER] = np.nan
    session_mean = np.mean(mean, axis=0)
    all_notes = list(notes)
    if not keep.size:
        all_notes.append("no valid lock-in window")
    for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1]):
        all_notes.append(f"{count} window(s) rejected: {reason}")
    all_notes.extend(refused)
    return SessionFeatures(
        n_rotors=r_n,
        pairs=tuple(config.pairs),
        excitation_freq_hz=config.excitation_freq_hz,
        windows_total=int(estimates.index.size) - past_data,
        window_start_s=_tuple1(estimates.start_s[keep]),
        amp_speed_rpm=_tuple2(amp[:, :, SPEED]),
        amp_current_a=_tuple2(amp[:, :, CURRENT]),
        amp_power_w=_tuple2(amp[:, :, POWER]),
        phase_speed_rad=_tuple1(_circular_mean(phase[:, :, SPEED])),
        phase_current_rad=_tuple1(_circular_mean(phase[:, :, CURRENT])),
        ref_amplitude=ref_amp,
        mean_speed_rpm=_tuple1(session_mean[:, SPEED]),
        mean_current_a=_tuple1(session_mean[:, CURRENT]),
        mean_power_w=_tuple1(session_mean[:, POWER]),
        mean_voltage_v=_tuple1(session_mean[:, VOLTAGE]),
        mean_temperature_c=temperature_c,
        invalid_reasons=reasons,
        notes=tuple(all_notes),
        window_mean_speed_rpm=_tuple2(mean[:, :, SPEED]) if keep.size else (),
        window_mean_power_w=_tuple2(mean[:, :, POWER]) if keep.size else (),
        current_valid=cur_ok,
        power_valid=pow_ok,
        channel_reasons=refused,
        esc_rate_hz=_tuple1(esc_rates_hz(estimates, v) if esc_rate_hz is None else esc_rate_hz),
    )


def _as_rotor_matrix(
    values: npt.ArrayLike, k: int, n_rotors: int, name: str, notes: list[str]
) -> FloatArray:
    """(K, R) float matrix; missing rotor columns padded with NaN (and noted)."""
    a = np.asarray(values, dtype=float)
    if a.ndim == 1 and k == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] != k:
        raise DiagnosisError(f"{name} must have shape (samples, rotors); got {a.shape}")
    if a.shape[1] < n_rotors:
        notes.append(f"{name}: only {a.shape[1]} of {n_rotors} rotors reported")
        a = np.concatenate([a, np.full((k, n_rotors - a.shape[1]), np.nan)], axis=1)
    return a[:, :n_rotors]


def analyse_session(
    t_s: npt.ArrayLike,
    rpm: npt.ArrayLike,
    voltage_v: npt.ArrayLike,
    current_a: npt.ArrayLike,
    act_t_s: npt.ArrayLike,
    command: npt.ArrayLike,
    config: DiagnosisConfig,
    temperature_c: npt.ArrayLike | None = None,
) -> SessionFeatures:
    """Batch form: session features from whole arrays (same estimator as streaming).

    Parameters
    ----------
    t_s
        (K,) ESC sample times, vehicle boot time [s]; any order, NaN allowed
        (such samples are dropped).
    rpm, voltage_v, current_a
        (K, R) per-rotor ESC telemetry; NaN/inf mark lost values. Fewer than
        ``n_rotors`` columns means the missing rotors never reported.
    act_t_s, command
        (L,) times and (L, R) applied normalised motor commands
        (ACTUATOR_OUTPUT_STATUS), excitation included.
    config
        Diagnosis configuration.
    temperature_c
        Optional ESC temperatures (any shape); their finite mean is reported.

    Raises
    ------
    DiagnosisError
        Only for arrays of inconsistent shape (a programming error); bad
        values never raise, they invalidate windows.

    Examples
    --------
    A matched vehicle, noise-free, commands reported at the ESC rate:

    >>> import numpy as np
    >>> from companion.diagnosis import DiagnosisConfig, analyse_session
    >>> cfg = DiagnosisConfig()  # 5 Hz excitation, windows of 10 periods
    >>> t = np.arange(0.0, 6.0, 1 / 250)  # 6 s of ESC samples at 250 Hz
    >>> u = 0.5 + 0.02 * np.outer(np.sin(2 * np.pi * 5.0 * t), cfg.excitation_pattern)
    >>> rpm, volt = 4500 + 2000 * (u - 0.5), np.full_like(u, 15.8)
    >>> f = analyse_session(t, rpm, volt, 5 + 20 * (u - 0.5), t, u, cfg)
    >>> f.windows_used, f.windows_total
    (5, 5)
    >>> f.s12, f.s34
    (0.0, 0.0)
    """
    notes: list[str] = []
    r_n = config.n_rotors
    t = np.asarray(t_s, dtype=float).ravel()
    k = t.size
    w = _as_rotor_matrix(rpm, k, r_n, "rpm", notes)
    v = _as_rotor_matrix(voltage_v, k, r_n, "voltage_v", notes)
    i = _as_rotor_matrix(current_a, k, r_n, "current_a", notes)
    ta = np.asarray(act_t_s, dtype=float).ravel()
    c = _as_rotor_matrix(command, ta.size, r_n, "command", notes)

    keep = np.isfinite(t)
    order = np.argsort(t[keep], kind="stable")
    t = t[keep][order]
    x = np.stack([w, i, v * i, v], axis=-1)[keep][order]
    valid = np.all(np.isfinite(x), axis=-1)

    keep_a = np.isfinite(ta) & np.all(np.isfinite(c), axis=1)
    order_a = np.argsort(ta[keep_a], kind="stable")
    ta = ta[keep_a][order_a]
    ref = reference_signal(c[keep_a][order_a], config)

    batch = accumulate_batch(
        t, x[None], valid[None], ta, ref[None], np.ones((1, ta.size), dtype=bool), config
    )
    estimates = solve_windows(batch, config)
    temp = None
    if temperature_c is not None:
        tc = np.asarray(temperature_c, dtype=float)
        tc = tc[np.isfinite(tc)]
        temp = float(np.mean(tc)) if tc.size else None
    return features_from_windows(estimates, config, 0, temp, notes)


def analyse_sessions(
    t_s: npt.ArrayLike,
    rpm: npt.ArrayLike,
    voltage_v: npt.ArrayLike,
    current_a: npt.ArrayLike,
    act_t_s: npt.ArrayLike,
    command: npt.ArrayLike,
    config: DiagnosisConfig,
    temperature_c: npt.ArrayLike | None = None,
) -> list[SessionFeatures]:
    """Many sessions on one shared time grid at once (the campaign's form).

    Same estimator as :func:`analyse_session`, vectorised over a leading
    session axis: ``t_s`` (K,) and ``act_t_s`` (L,) finite and ascending;
    ``rpm``, ``voltage_v``, ``current_a`` (V, K, R) and ``command`` (V, L, R),
    NaN allowed (a rotor-sample or actuator sample with NaN is ignored);
    ``temperature_c`` (V, ...) optional.

    Examples
    --------
    Two vehicles on one grid, the second with rotor 3 drawing 10 % more current:

    >>> import numpy as np
    >>> from companion.diagnosis import DiagnosisConfig, analyse_sessions
    >>> cfg = DiagnosisConfig()  # 5 Hz excitation, windows of 10 periods
    >>> t = np.arange(0.0, 6.0, 1 / 250)  # 6 s of ESC samples at 250 Hz
    >>> u = 0.5 + 0.02 * np.outer(np.sin(2 * np.pi * 5.0 * t), cfg.excitation_pattern)
    >>> rpm, volt = 4500 + 2000 * (u - 0.5), np.full_like(u, 15.8)
    >>> gain = np.array([[20.0, 20.0, 20.0, 20.0], [20.0, 20.0, 22.0, 20.0]])
    >>> amps = 5 + gain[:, None, :] * (u - 0.5)
    >>> fs = analyse_sessions(t, [rpm, rpm], [volt, volt], amps, t, [u, u], cfg)
    >>> [round(f.s34, 3) for f in fs]
    [0.0, 0.095]
    """
    t = np.asarray(t_s, dtype=float)
    ta = np.asarray(act_t_s, dtype=float)
    w = np.asarray(rpm, dtype=float)
    v = np.asarray(voltage_v, dtype=float)
    i = np.asarray(current_a, dtype=float)
    c = np.asarray(command, dtype=float)
    r_n = config.n_rotors
    if w.ndim != 3 or w.shape[2] != r_n or w.shape[1] != t.size or v.shape != w.shape:
        raise DiagnosisError(f"telemetry must have shape (sessions, {t.size}, {r_n})")
    if i.shape != w.shape or c.shape != (w.shape[0], ta.size, r_n):
        raise DiagnosisError("current/command shapes do not match the telemetry")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)):
        raise DiagnosisError("t_s must be finite and ascending")
    if not (np.all(np.isfinite(ta)) and np.all(np.diff(ta) >= 0)):
        raise DiagnosisError("act_t_s must be finite and ascending")
    x = np.stack([w, i, v * i, v], axis=-1)
    valid = np.all(np.isfinite(x), axis=-1)
    ref_valid = np.all(np.isfinite(c), axis=-1)
    ref = reference_signal(np.where(ref_valid[..., None], c, 0.0), config)
    batch = accumulate_batch(t, x, valid, ta, ref, ref_valid, config)
    estimates = solve_windows(batch, config)
    temps: list[float | None] = [None] * w.shape[0]
    if temperature_c is not None:
        tc = np.asarray(temperature_c, dtype=float).reshape(w.shape[0], -1)
        fin = np.isfinite(tc)
        for k in range(w.shape[0]):
            temps[k] = float(np.mean(tc[k][fin[k]])) if fin[k].any() else None
    rates = _esc_rates_all(estimates)
    return [
        features_from_windows(
            estimates, config, k, temps[k], esc_rate_hz=None if rates is None else rates[k]
        )
        for k in range(w.shape[0])
    ]


def _padded(values: Sequence[float], n: int) -> FloatArray:
    a = np.full(n, np.nan)
    try:
        src = np.asarray(values, dtype=float).ravel()[:n]
    except (TypeError, ValueError):
        return a
    a[: src.size] = src
    return a


def _rows(rows: list[Sequence[float]], n: int) -> FloatArray:
    """List of per-rotor sequences -> (len, n) float matrix, NaN-padded."""
    try:
        a = np.asarray(rows, dtype=float)
        if a.ndim == 2 and a.shape[1] == n:
            return a
    except (TypeError, ValueError):
        pass
    return np.stack([_padded(r, n) for r in rows]) if rows else np.zeros((0, n))


class SessionAccumulator:
    """Streaming form: feed samples as they arrive, ask for features at any time.

    A sample costs a list append; samples are folded into the windows'
    normal-equation sums one grid step at a time (when a sample of the next
    step arrives, or when :meth:`features` is called), with the batch path's
    matrix products, so the sums are the batch form's to rounding. Memory is
    one grid step of samples plus a few kB per window, not the session.

    Samples should arrive in vehicle-time order per stream; a reordered
    sample is still used, only the gap check may then differ slightly from
    the batch form's (which sorts the whole session).

    Examples
    --------
    One ESC_STATUS and one ACTUATOR_OUTPUT_STATUS per sample, 6 s at 100 Hz:

    >>> import math
    >>> from companion.diagnosis import DiagnosisConfig, SessionAccumulator
    >>> cfg = DiagnosisConfig()
    >>> acc = SessionAccumulator(cfg)
    >>> for k in range(600):
    ...     t = k / 100
    ...     e = 0.02 * math.sin(2 * math.pi * 5.0 * t)
    ...     u = [0.5 + e * n for n in cfg.excitation_pattern]
    ...     acc.add_actuator(t, u)
    ...     acc.add_esc(t, [4500 + 2000 * (x - 0.5) for x in u], [15.8] * 4,
    ...                 [5 + 20 * (x - 0.5) for x in u])
    >>> f = acc.features()
    >>> f.windows_used, round(f.s12, 6), round(f.s34, 6)
    (5, 0.0, 0.0)
    """

    def __init__(self, config: DiagnosisConfig) -> None:
        self._config = config
        self._clear()

    def _clear(self) -> None:
        self._windows: dict[int, WindowSums] = {}
        self._temp_sum = 0.0
        self._temp_n = 0
        self._notes: set[str] = set()
        self.esc_samples = 0
        self.actuator_samples = 0
        self._esc_block: int | None = None
        self._esc_t: list[float] = []
        self._esc_w: list[Sequence[float]] = []
        self._esc_v: list[Sequence[float]] = []
        self._esc_i: list[Sequence[float]] = []
        self._act_block: int | None = None
        self._act_t: list[float] = []
        self._act_c: list[Sequence[float]] = []

    @property
    def config(self) -> DiagnosisConfig:
        """The configuration this accumulator was built with."""
        return self._config

    def reset(self) -> None:
        """Forget every sample (a new session)."""
        self._clear()

    def _window(self, k: int) -> WindowSums:
        ws = self._windows.get(k)
        if ws is None:
            ws = WindowSums.empty(k, self._config)
            self._windows[k] = ws
        return ws

    def _windows_of(self, t: FloatArray) -> range:
        lo = window_indices(float(t[0]), self._config)
        hi = window_indices(float(t[-1]), self._config)
        return range(lo.start, hi.stop)

    def _flush_esc(self) -> None:
        if not self._esc_t:
            return
        n = self._config.n_rotors
        t = np.asarray(self._esc_t, dtype=float)
        w, v, i = _rows(self._esc_w, n), _rows(self._esc_v, n), _rows(self._esc_i, n)
        self._esc_t, self._esc_w, self._esc_v, self._esc_i = [], [], [], []
        order = np.argsort(t, kind="stable")
        t = t[order]
        x = np.stack([w, i, v * i, v], axis=-1)[order]
        valid = np.all(np.isfinite(x), axis=-1)
        for k in self._windows_of(t):
            ws = self._window(k)
            a, b = np.searchsorted(t, [ws.start_s, ws.end_s])
            ws.add_esc_block(t[a:b], x[a:b], valid[a:b], self._config)

    def _flush_act(self) -> None:
        if not self._act_t:
            return
        t = np.asarray(self._act_t, dtype=float)
        c = _rows(self._act_c, self._config.n_rotors)
        self._act_t, self._act_c = [], []
        ok = np.all(np.isfinite(c), axis=1)
        t, c = t[ok], c[ok]
        if t.size == 0:
            return
        order = np.argsort(t, kind="stable")
        t = t[order]
        r = reference_signal(c[order], self._config)
        for k in self._windows_of(t):
            ws = self._window(k)
            a, b = np.searchsorted(t, [ws.start_s, ws.end_s])
            ws.add_reference_block(t[a:b], r[a:b], self._config)

    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None:
        """One ESC_STATUS sample: vehicle time [s] and per-rotor values (NaN allowed)."""
        t = float(time_s)
        if not math.isfinite(t):
            return
        block = math.floor(t / self._config.step_s)
        if block != self._esc_block:
            self._flush_esc()
            self._esc_block = block
        self._esc_t.append(t)
        self._esc_w.append(rpm)
        self._esc_v.append(voltage_v)
        self._esc_i.append(current_a)
        self.esc_samples += 1

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None:
        """One ACTUATOR_OUTPUT_STATUS sample: applied normalised commands."""
        t = float(time_s)
        if not math.isfinite(t):
            return
        block = math.floor(t / self._config.step_s)
        if block != self._act_block:
            self._flush_act()
            self._act_block = block
        self._act_t.append(t)
        self._act_c.append(command)
        self.actuator_samples += 1

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None:
        """One ESC_INFO sample (information only: reported, not used in scores)."""
        del time_s  # temperatures only enter as a session mean
        tc = _padded(temperature_c, self._config.n_rotors)
        tc = tc[np.isfinite(tc)]
        self._temp_sum += float(np.sum(tc))
        self._temp_n += int(tc.size)

    def features(self) -> SessionFeatures:
        """Features of everything fed so far (incomplete windows are not valid)."""
        self._flush_esc()
        self._flush_act()
        estimates = solve_windows(
            stack_windows(list(self._windows.values()), self._config), self._config
        )
        temp = self._temp_sum / self._temp_n if self._temp_n else None
        return features_from_windows(estimates, self._config, 0, temp, sorted(self._notes))
