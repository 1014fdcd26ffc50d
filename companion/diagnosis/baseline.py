"""A vehicle's healthy reference: centres and spreads of every decision statistic.

Built from healthy :class:`SessionFeatures` of the same vehicle
(:meth:`Baseline.from_sessions`), saved and loaded as JSON, or a documented
default without a vehicle reference (:meth:`Baseline.default`).

Statistics (one value per session; names are the keys of ``centre``/``spread``):

=================  ============================================================
``s12``, ``s34``   session medians of the pairwise scores
``iso_m``          session median of rotor m's lock-in isolation score
``ss_iso_m``       rotor m's steady-state isolation ``ln(P/w^3)`` vs the others
``speed_iso_m``    rotor m's ``ln w`` vs the others (fault-type hint only)
``w12``, ``w34``   speed-response pair scores ``ln(A_w,i / A_w,j)`` (open-loop
                   ESCs whose current channel is refused)
``w_iso_m``        rotor m's ``ln A_w`` vs the others (same)
``ln_cm``          ``ln CM - ln A_u`` (CM = median over rotors of ``A_w`` [rpm],
                   A_u = the applied excitation amplitude; see below)
``steady_cm``      median over rotors of ``ln(P/w^3)``
``speed_cm``       median over rotors of ``ln w`` (hover speed level; reported only)
``ln_v``           ``ln`` of the mean bus voltage
=================  ============================================================

CM is compared per unit of applied excitation: ``A_w / A_u`` is the ESC speed
loop's gain at f_e, a property of the propulsion, whereas ``A_w`` alone also
moves with whatever amplitude the vehicle actually applied (a session whose
offsets arrived late, were clipped, or faded for a moment would otherwise read
as a "global change"). With a constant amplitude, as in the campaign, the
ratio CM / CM_baseline is the paper's.

The centre of each statistic is its median over the healthy sessions (robust
to one bad calibration flight); its spread is the between-session standard
deviation, which is what a new healthy session scatters by (noise, drift and
session-to-session environment alike), bounded below by the within-session
standard error when there are too few sessions to estimate it, and widened by
``sqrt(1 + (pi/2) / n)`` because the centre itself comes from n sessions.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.diagnosis.config import DiagnosisConfig
from companion.diagnosis.features import SessionFeatures
from companion.errors import BaselineError

__all__ = ["Baseline", "session_statistics", "within_session_se"]

_FORMAT = "rotor-health-baseline"
_VERSION = 2  # 2: ln_cm is per unit of applied excitation

# Median of n samples has ~1.25x the standard error of their mean (Gaussian).
_MEDIAN_EFFICIENCY = 1.2533
#: Within-session standard error factor of a session median (see within_session_se).
_SE_FACTOR = 1.5
#: Fewest healthy sessions from which a between-session spread is estimated.
_MIN_BETWEEN = 3
#: ... for the common-mode statistics, whose between-session scatter is the slow
#: drift (temperature, voltage, the emulated common-mode drift) rather than noise:
#: a std of three values is too often a fraction of the true one, and a band made
#: from it would call ordinary drift a "global change". Below this the common
#: mode is reported, not decided on (unless a fleet-pooled spread is given).
_MIN_BETWEEN_COMMON = 5
_COMMON_KEYS = frozenset({"ln_cm", "steady_cm", "speed_cm"})


def session_statistics(features: SessionFeatures) -> dict[str, float]:
    """The per-session values that the baseline and the decision compare.

    Computed once per features object (they are immutable) and returned as a
    new dict each call.
    """
    return dict(features._memoised("session_statistics", lambda: _statistics(features)))


def _statistics(features: SessionFeatures) -> dict[str, float]:
    stats: dict[str, float] = dict(features.pair_medians())
    iso = features.isolation_medians()
    ss = features.steady_isolation()
    sp = features.speed_isolation()
    for m in range(features.n_rotors):
        stats[f"iso_{m + 1}"] = float(iso[m])
        stats[f"ss_iso_{m + 1}"] = float(ss[m])
        stats[f"speed_iso_{m + 1}"] = float(sp[m])
    stats.update(features.speed_response_medians())
    cm = features.cm_rpm
    a_u = features.ref_amplitude
    stats["ln_cm"] = (
        math.log(cm) - math.log(a_u) if cm > 0 and math.isfinite(a_u) and a_u > 0 else math.nan
    )
    stats["steady_cm"] = features.steady_cm
    with np.errstate(divide="ignore", invalid="ignore"):
        ln_w = np.log(np.asarray(features.mean_speed_rpm, dtype=float))
    stats["speed_cm"] = float(np.median(ln_w)) if ln_w.size else math.nan
    v = features.mean_bus_voltage_v
    stats["ln_v"] = math.log(v) if v > 0 else math.nan
    return stats


def within_session_se(features: SessionFeatures, config: DiagnosisConfig) -> dict[str, float]:
    """Standard error of a session median from its own window-to-window scatter."""
    n = features.windows_used
    if n < 2:
        return {}
    # Session median of n correlated (overlapping) windows: its scatter across
    # healthy sessions is 1.5 std_w / sqrt(n) for half-overlapping windows
    # (measured on 200 noise draws of one emulated vehicle, paper and
    # realistic presets, every ratio statistic: 1.37-1.66); scaled as the
    # square root of the overlap for other steps.
    overlap = config.window_periods / config.window_step_periods
    k = _SE_FACTOR * math.sqrt(overlap / 2.0) / math.sqrt(n)
    stds = features._memoised("window_stds", lambda: _window_stds(features))
    return {name: std * k for name, std in stds.items()}


def _column_stds(columns: Sequence[np.ndarray]) -> list[float]:
    """``np.std(c[:, j], ddof=1)`` of every column ``j`` of every ``(windows, k)`` array ``c``.

    One reduction along the rows of the transposed (contiguous) stack: each row
    is summed as a column alone would be, so the values are the same.
    """
    rows = np.ascontiguousarray(np.concatenate(columns, axis=1).T)
    stds: list[float] = np.std(rows, axis=1, ddof=1).tolist()
    return stds


def _window_stds(features: SessionFeatures) -> dict[str, float]:
    """Window-to-window standard deviation of every statistic that has one."""
    r_n = features.n_rotors
    names = [
        *features.pair_names,
        *(f"iso_{m + 1}" for m in range(r_n)),
        *features.speed_response_names,
        *(f"w_iso_{m + 1}" for m in range(r_n)),
    ]
    stds = _column_stds(
        [
            features.pair_scores(),
            features.isolation_scores(),
            features.speed_response_pair_scores(),
            features.speed_response_isolation_scores(),
        ]
    )
    out: dict[str, float] = dict(zip(names, stds, strict=True))
    ss, sp = features.window_steady_isolation()
    if ss.shape[0] >= 2:
        ss_std = _column_stds([ss, sp])
        for m in range(r_n):
            out[f"ss_iso_{m + 1}"] = ss_std[m]
            out[f"speed_iso_{m + 1}"] = ss_std[r_n + m]
    # No within-session figure for the common-mode statistics: their healthy
    # scatter is set by drift and environment between sessions, which a single
    # session cannot show; they need _MIN_BETWEEN_COMMON healthy sessions (else unused).
    return out


def _voltage_exponent(y: np.ndarray, ln_v: np.ndarray) -> float:
    """Least-squares slope of ``y`` on ``ln V``, kept only if it explains the scatter.

    A slope is accepted when the voltage varies measurably (> 0.2 %) across at
    least 5 sessions and the compensated scatter is at least 10 % smaller than
    the raw one; otherwise compensation would only add the voltage noise.
    """
    ok = np.isfinite(y) & np.isfinite(ln_v)
    y, x = y[ok], ln_v[ok]
    if y.size < 5 or float(np.std(x)) < 0.002:
        return 0.0
    xc = x - x.mean()
    slope = float(np.dot(xc, y - y.mean()) / np.dot(xc, xc))
    raw = float(np.std(y, ddof=1))
    comp = float(np.std(y - slope * x, ddof=2))
    return slope if comp < 0.9 * raw else 0.0


@dataclass(frozen=True)
class Baseline:
    """Healthy centres and spreads of one vehicle's decision statistics.

    Attributes
    ----------
    n_rotors, pairs
        Layout the baseline was made for; :func:`decide` refuses a mismatch.
    centre, spread
        Statistic name -> healthy centre / healthy standard deviation. A
        statistic absent from ``centre`` is not used by the decision.
    n_sessions
        Healthy sessions behind the numbers (0 for the default).
    cm_voltage_exponent, steady_voltage_exponent
        Slopes of ``ln CM`` and ``steady_cm`` on ``ln V`` across the healthy
        sessions, used to remove what the bus voltage explains (0: none).
    source
        ``"sessions"`` or ``"default"``.
    excitation_freq_hz
        Excitation frequency of the healthy sessions [Hz]; :func:`decide`
        refuses a session at another frequency (the responses, and so the
        statistics, depend on it), and the session gate plans at it. None:
        any (the default baseline, or one stored before frequencies were planned).
    """

    n_rotors: int
    pairs: tuple[tuple[int, int], ...]
    centre: Mapping[str, float]
    spread: Mapping[str, float]
    n_sessions: int
    cm_voltage_exponent: float = 0.0
    steady_voltage_exponent: float = 0.0
    source: str = "sessions"
    extra: Mapping[str, Any] = field(default_factory=dict)
    excitation_freq_hz: float | None = None

    @property
    def has_cm_reference(self) -> bool:
        """Whether a vehicle CM reference exists (no: the default baseline)."""
        return math.isfinite(self.centre.get("ln_cm", math.nan))

    @property
    def cm_rpm(self) -> float | None:
        """Reference CM [rpm], if any."""
        return math.exp(self.centre["ln_cm"]) if self.has_cm_reference else None

    @classmethod
    def from_sessions(
        cls,
        sessions: Sequence[SessionFeatures],
        config: DiagnosisConfig,
        *,
        pooled_spread: Mapping[str, float] | None = None,
    ) -> Baseline:
        """Calibrate from healthy sessions of one vehicle.

        Parameters
        ----------
        sessions
            Healthy sessions; those with fewer than ``config.min_windows``
            valid windows are skipped.
        config
            Diagnosis configuration (layout and validity limits).
        pooled_spread
            Optional healthy spreads measured over a fleet of the same type
            (e.g. by the campaign); where given they replace this vehicle's
            own between-session estimate, which is poor from few sessions.

        Raises
        ------
        BaselineError
            If no usable session is given, the layouts disagree, or the
            sessions were excited at different frequencies.

        Examples
        --------
        Five healthy sessions of one vehicle (here the same noise-free one):

        >>> import numpy as np
        >>> from companion.diagnosis import Baseline, DiagnosisConfig, analyse_session
        >>> cfg = DiagnosisConfig()  # 5 Hz excitation, windows of 10 periods
        >>> t = np.arange(0.0, 6.0, 1 / 250)  # 6 s of ESC samples at 250 Hz
        >>> u = 0.5 + 0.02 * np.outer(np.sin(2 * np.pi * 5.0 * t), cfg.excitation_pattern)
        >>> rpm, volt = 4500 + 2000 * (u - 0.5), np.full_like(u, 15.8)
        >>> f = analyse_session(t, rpm, volt, 5 + 20 * (u - 0.5), t, u, cfg)
        >>> baseline = Baseline.from_sessions([f] * 5, cfg)
        >>> baseline.n_sessions, baseline.centre["s12"]
        (5, 0.0)
        >>> Baseline.from_json(baseline.to_json()).n_sessions
        5
        """
        usable = [s for s in sessions if s.windows_used >= config.min_windows]
        if not usable:
            raise BaselineError("no healthy session with enough valid windows")
        for s in usable:
            if s.n_rotors != config.n_rotors or tuple(s.pairs) != tuple(config.pairs):
                raise BaselineError("session layout differs from the configuration")
        freqs = sorted({round(s.excitation_freq_hz, 6) for s in usable})
        if len(freqs) > 1:
            raise BaselineError(
                "healthy sessions at different excitation frequencies"
                f" ({', '.join(f'{f:g}' for f in freqs)} Hz): calibrate at one"
            )
        stats = [session_statistics(s) for s in usable]
        keys = list(stats[0])
        table = {k: np.array([st.get(k, math.nan) for st in stats]) for k in keys}
        ln_v = table["ln_v"]
        cm_exp = _voltage_exponent(table["ln_cm"], ln_v)
        ss_exp = _voltage_exponent(table["steady_cm"], ln_v)
        if cm_exp:
            table["ln_cm"] = table["ln_cm"] - cm_exp * (ln_v - np.nanmedian(ln_v))
        if ss_exp:
            table["steady_cm"] = table["steady_cm"] - ss_exp * (ln_v - np.nanmedian(ln_v))
        within: dict[str, list[float]] = {}
        for s in usable:
            for k, v in within_session_se(s, config).items():
                within.setdefault(k, []).append(v)
        centre: dict[str, float] = {}
        spread: dict[str, float] = {}
        for k, col in table.items():
            finite = col[np.isfinite(col)]
            if finite.size == 0:
                continue
            centre[k] = float(np.median(finite))
            need = _MIN_BETWEEN_COMMON if k in _COMMON_KEYS else _MIN_BETWEEN
            between = float(np.std(finite, ddof=1)) if finite.size >= need else math.nan
            w = float(np.median(within[k])) if within.get(k) else math.nan
            candidates = [x for x in (between, w) if math.isfinite(x)]
            spread[k] = max(candidates) if candidates else math.nan
        if pooled_spread:
            for k, v in pooled_spread.items():
                if k in centre and math.isfinite(v):
                    spread[k] = float(v)
        # A new session is compared with a centre that is itself a median of n
        # noisy sessions: the spread of the difference is sigma sqrt(1 + c / n),
        # c = pi / 2 for a median (the prediction-interval form of the band).
        inflate = math.sqrt(1.0 + _MEDIAN_EFFICIENCY**2 / len(usable))
        spread = {k: v * inflate for k, v in spread.items()}
        return cls(
            n_rotors=config.n_rotors,
            pairs=tuple(config.pairs),
            centre=centre,
            spread=spread,
            n_sessions=len(usable),
            cm_voltage_exponent=cm_exp,
            steady_voltage_exponent=ss_exp,
            excitation_freq_hz=float(usable[0].excitation_freq_hz),
        )

    @classmethod
    def default(cls, config: DiagnosisConfig) -> Baseline:
        """A baseline for a vehicle never calibrated: no CM, no steady-state reference.

        Pairwise and isolation scores are centred on 0 (a perfectly matched
        vehicle) with ``config.default_pair_spread`` /
        ``config.default_isolation_spread`` as healthy spread; these are the
        scatter of raw scores over a fleet of healthy emulated vehicles at
        realistic ESC-telemetry noise (docs/DIAGNOSIS.md), so the bands are
        wide: only a gross fault is named without a calibration.
        The common-mode and steady-state statistics need the vehicle's own
        reference and are left out, so the result's ``cm`` is ``None``.

        Examples
        --------
        >>> from companion.diagnosis import Baseline, DiagnosisConfig
        >>> baseline = Baseline.default(DiagnosisConfig())
        >>> baseline.source, baseline.n_sessions, sorted(baseline.centre)[:2]
        ('default', 0, ['iso_1', 'iso_2'])
        """
        centre: dict[str, float] = {}
        spread: dict[str, float] = {}
        for i, j in config.pairs:
            centre[f"s{i}{j}"] = 0.0
            spread[f"s{i}{j}"] = config.default_pair_spread
        for m in range(config.n_rotors):
            centre[f"iso_{m + 1}"] = 0.0
            spread[f"iso_{m + 1}"] = config.default_isolation_spread
        return cls(
            n_rotors=config.n_rotors,
            pairs=tuple(config.pairs),
            centre=centre,
            spread=spread,
            n_sessions=0,
            source="default",
        )

    def to_json(self) -> str:
        """Strict JSON text (NaN stored as null)."""

        def clean(d: Mapping[str, float]) -> dict[str, float | None]:
            return {k: (v if math.isfinite(v) else None) for k, v in d.items()}

        return json.dumps(
            {
                "format": _FORMAT,
                "version": _VERSION,
                "n_rotors": self.n_rotors,
                "pairs": [list(p) for p in self.pairs],
                "centre": clean(self.centre),
                "spread": clean(self.spread),
                "n_sessions": self.n_sessions,
                "cm_voltage_exponent": self.cm_voltage_exponent,
                "steady_voltage_exponent": self.steady_voltage_exponent,
                "source": self.source,
                "extra": dict(self.extra),
                "excitation_freq_hz": self.excitation_freq_hz,
            },
            sort_keys=True,
            allow_nan=False,
        )

    @classmethod
    def from_json(cls, text: str) -> Baseline:
        """Inverse of :meth:`to_json`.

        Raises
        ------
        BaselineError
            If the text is not a baseline of a known version.
        """
        try:
            data = json.loads(text)
            if data.get("format") != _FORMAT or int(data.get("version", -1)) != _VERSION:
                raise BaselineError("not a rotor-health baseline of a known version")

            def restore(d: Mapping[str, Any]) -> dict[str, float]:
                return {str(k): (math.nan if v is None else float(v)) for k, v in d.items()}

            return cls(
                n_rotors=int(data["n_rotors"]),
                pairs=tuple((int(p[0]), int(p[1])) for p in data["pairs"]),
                centre=restore(data["centre"]),
                spread=restore(data["spread"]),
                n_sessions=int(data["n_sessions"]),
                cm_voltage_exponent=float(data.get("cm_voltage_exponent", 0.0)),
                steady_voltage_exponent=float(data.get("steady_voltage_exponent", 0.0)),
                source=str(data.get("source", "sessions")),
                extra=dict(data.get("extra", {})),
                excitation_freq_hz=(
                    None
                    if data.get("excitation_freq_hz") is None
                    else float(data["excitation_freq_hz"])
                ),
            )
        except BaselineError:
            raise
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
            raise BaselineError(f"unreadable baseline: {exc}") from exc
