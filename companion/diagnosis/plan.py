"""Excitation planning from the measured telemetry rates (pure; the session gate calls it).

Real ESC telemetry is much slower than the emulator's 250 Hz stream
(ArduPilot's ESC_TELEMETRY_1_TO_4 arrives at about 10 Hz per ESC), and the
lock-in needs a few samples in every excitation period. :func:`plan_excitation`
turns the per-ESC rates measured before a session into the excitation
frequency and window that the slowest ESC can support inside an allowed
frequency band, or a refusal that says why none can.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from companion.diagnosis.config import DiagnosisConfig

__all__ = [
    "ExcitationPlan",
    "PlanRefusal",
    "plan_excitation",
    "plan_for_session",
    "samples_needed",
]

#: Count fluctuation margin, in standard deviations of a Poisson count.
_COUNT_SIGMAS = 3.0


def samples_needed(
    samples_per_period: float, window_periods: int, count_sigmas: float = _COUNT_SIGMAS
) -> float:
    """Expected samples per window for the validity minimum to hold with margin.

    A window is valid with ``ceil(samples_per_period * window_periods)``
    samples; the count of a lossy, jittered stream fluctuates, and is at most
    Poisson (a regular stream fluctuates far less). Solving
    ``n - 3 sqrt(n) >= n_min`` gives ``n = ((3 + sqrt(9 + 4 n_min)) / 2)^2``:
    76 expected samples for the 50 of 5 per period over 10 periods.
    ``count_sigmas`` 0 asks for the bare minimum on average.
    """
    n_min = max(math.ceil(samples_per_period * window_periods), 8)
    k = count_sigmas
    return float(((k + math.sqrt(k * k + 4.0 * n_min)) / 2.0) ** 2)


@dataclass(frozen=True)
class ExcitationPlan:
    """An excitation the measured telemetry supports.

    Attributes
    ----------
    frequency_hz
        Excitation frequency ``f_e`` [Hz]: the highest in the allowed band
        that the slowest ESC supports (or ``preferred_hz`` if lower).
    window_periods, window_s
        Lock-in window in periods and in seconds.
    samples_per_period
        Expected samples per period at the slowest ESC.
    slowest_rate_hz, slowest_esc
        The measured rate that limits the plan [Hz] and its ESC (1-based).
    max_gap_s
        Telemetry-gap limit for the windows [s] (see :func:`plan_excitation`).
    """

    frequency_hz: float
    window_periods: int
    window_s: float
    samples_per_period: float
    slowest_rate_hz: float
    slowest_esc: int
    max_gap_s: float

    def apply(self, config: DiagnosisConfig) -> DiagnosisConfig:
        """``config`` with this plan's frequency, window and gap limit."""
        return replace(
            config,
            excitation_freq_hz=self.frequency_hz,
            window_periods=self.window_periods,
            max_gap_s=self.max_gap_s,
        )


@dataclass(frozen=True)
class PlanRefusal:
    """No excitation in the allowed band is supported: why, and the numbers."""

    reason: str
    slowest_rate_hz: float = math.nan
    needed_rate_hz: float = math.nan


def plan_excitation(
    rates_hz: Sequence[float],
    f_min_hz: float,
    f_max_hz: float,
    samples_per_period: float = 5.0,
    *,
    window_periods: int = 10,
    preferred_hz: float | None = None,
    max_lost_in_a_row: int = 2,
    count_sigmas: float = _COUNT_SIGMAS,
) -> ExcitationPlan | PlanRefusal:
    """Excitation frequency and window for the measured per-ESC sample rates.

    Parameters
    ----------
    rates_hz
        Measured sample rate of each ESC [Hz] (e.g. messages received over
        the last seconds / that time); NaN, zero or negative: the ESC is silent.
    f_min_hz, f_max_hz
        Allowed excitation band [Hz] (the vehicle's: above the attitude loop's
        bandwidth, below the ESC speed loop's).
    samples_per_period
        Validity minimum of the lock-in windows (``DiagnosisConfig.min_samples_per_period``).
    window_periods
        Periods per lock-in window (``DiagnosisConfig.window_periods``).
    preferred_hz
        Frequency to use if the telemetry supports it (default: the highest
        supported in the band).
    max_lost_in_a_row
        Consecutive lost messages of the slowest ESC that a window should
        survive (sets the gap limit, see Notes).
    count_sigmas
        Margin on the window's sample count, in Poisson standard deviations
        (see Notes); 0 accepts a rate that gives the minimum on average.

    Returns
    -------
    ExcitationPlan or PlanRefusal

    Raises
    ------
    ValueError
        For a band that is empty or not positive, or non-positive
        ``samples_per_period`` / ``window_periods`` (caller errors).

    Notes
    -----
    *Frequency.* A window of ``N`` periods at ``f`` lasts ``N / f`` and the
    slowest ESC (rate ``r``) delivers ``n = r N / f`` samples on average; the
    window needs ``samples_per_period * N`` of them. The count of a lossy,
    jittered stream fluctuates (at most as a Poisson count), so the plan asks
    for ``n - 3 sqrt(n) >= samples_per_period * N`` (:func:`samples_needed`),
    i.e. ``f <= r N / n``: 6.6 samples per period on average for 5 per
    period over 10 periods. The highest such frequency in the band is taken:
    the shortest windows (most windows per session) and the furthest from the
    vehicle's attitude dynamics.

    *Gap limit.* The least-squares lock-in is unbiased for any sampling of
    full column rank; holes only raise its variance, which the fit's standard
    error and the SNR gates see. The limit is therefore a coverage rule, not
    an accuracy one: a quarter period as by default
    (``DiagnosisConfig.max_gap_s``), but at least the hole that
    ``max_lost_in_a_row`` lost messages leave at the slowest ESC
    (``(max_lost_in_a_row + 1.5)`` mean intervals: the lost ones, the
    interval itself and half an interval of jitter), and at most half a
    period so that every half-cycle keeps a sample. With 10 % random loss a
    window of ``n`` samples holds a run of 3 lost with probability about
    ``n 0.1^3``, 8 % for the 85 samples of a 10 Hz, 8.5 s window.

    References
    ----------
    .. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing:
       Estimation Theory*, Prentice Hall, 1993, section 8.6 (least squares on
       arbitrary sample times).
    """
    if not (math.isfinite(f_min_hz) and math.isfinite(f_max_hz) and 0 < f_min_hz <= f_max_hz):
        raise ValueError(f"excitation band [{f_min_hz}, {f_max_hz}] Hz: need 0 < f_min <= f_max")
    if not samples_per_period > 0 or window_periods < 1 or max_lost_in_a_row < 0:
        raise ValueError(
            "samples_per_period must be > 0, window_periods >= 1, max_lost_in_a_row >= 0"
        )
    if not rates_hz:
        return PlanRefusal("no ESC telemetry rates measured")
    for esc, r in enumerate(rates_hz, 1):
        if not (math.isfinite(r) and r > 0):
            return PlanRefusal(f"ESC {esc} sends no telemetry", slowest_rate_hz=0.0)
    rate, esc = min((float(r), k) for k, r in enumerate(rates_hz, 1))
    n_window = samples_needed(samples_per_period, window_periods, count_sigmas)
    f_cap = rate * window_periods / n_window
    needed = f_min_hz * n_window / window_periods
    if f_cap < f_min_hz:
        return PlanRefusal(
            f"ESC {esc} telemetry at {rate:.3g} Hz: too slow for a {f_min_hz:g} Hz excitation"
            f" (needs >= {needed:.3g} Hz for {samples_per_period:g} samples per period)",
            slowest_rate_hz=rate,
            needed_rate_hz=needed,
        )
    f = min(f_max_hz, f_cap)
    if preferred_hz is not None and f_min_hz <= preferred_hz < f:
        f = float(preferred_hz)
    period = 1.0 / f
    hole_s = (max_lost_in_a_row + 1.5) / rate
    gap = max(0.25 * period, min(hole_s, 0.5 * period))
    return ExcitationPlan(
        frequency_hz=f,
        window_periods=window_periods,
        window_s=window_periods * period,
        samples_per_period=rate * period,
        slowest_rate_hz=rate,
        slowest_esc=esc,
        max_gap_s=gap,
    )


def plan_for_session(
    rates_hz: Sequence[float],
    band_hz: tuple[float, float],
    config: DiagnosisConfig,
    *,
    preferred_hz: float,
    measure_s: float,
) -> ExcitationPlan | PlanRefusal:
    """:func:`plan_excitation` under ``config``'s validity rules, for a ``measure_s`` session.

    The live session's gate (``companion.session.CoreDiagnosis.plan``) and the
    campaign both plan with this, so that both excite at the same frequency
    for the same telemetry.

    Parameters
    ----------
    rates_hz
        Measured (or, in the campaign, modelled) per-ESC sample rates [Hz].
    band_hz
        Allowed excitation band ``(f_min, f_max)`` [Hz]; equal ends pin it,
        and then the rates need only give ``min_samples_per_period`` per
        period on average (no count margin): 16.4 Hz for 3.28 Hz.
    config
        Diagnosis configuration: samples per period, window length and step,
        the minimum number of windows.
    preferred_hz
        Frequency to use if the telemetry supports it.
    measure_s
        Measuring interval of the session [s]: a plan whose windows do not
        fit ``config.min_windows`` times into it is refused, with the length
        it would need.

    Returns
    -------
    ExcitationPlan or PlanRefusal

    Examples
    --------
    >>> plan = plan_for_session([25.0] * 4, (2.0, 5.0), DiagnosisConfig(),
    ...                         preferred_hz=5.0, measure_s=20.0)
    >>> round(plan.frequency_hz, 2), round(plan.window_s, 2)
    (3.28, 3.05)
    >>> plan_for_session([10.0] * 4, (2.0, 5.0), DiagnosisConfig(),
    ...                  preferred_hz=5.0, measure_s=20.0).reason[:44]
    'ESC 1 telemetry at 10 Hz: too slow for a 2 H'
    """
    # A pinned frequency (a baseline's, a calibration's) was planned with the
    # count margin from rates like today's; a rate a few % lower must not refuse
    # it, so it only needs the validity minimum on average (a window short of
    # samples is rejected, with its reason, by the lock-in).
    pinned = band_hz[0] == band_hz[1]
    plan = plan_excitation(
        rates_hz,
        band_hz[0],
        band_hz[1],
        config.min_samples_per_period,
        window_periods=config.window_periods,
        preferred_hz=preferred_hz,
        count_sigmas=0.0 if pinned else _COUNT_SIGMAS,
    )
    if isinstance(plan, PlanRefusal):
        return plan
    step_s = config.window_step_periods / plan.frequency_hz
    spare_s = measure_s - plan.window_s
    fit = 0 if spare_s < 0 else 1 + int(spare_s / step_s + 1e-9)
    if fit < config.min_windows:
        need_s = plan.window_s + (config.min_windows - 1) * step_s
        return PlanRefusal(
            f"ESC {plan.slowest_esc} telemetry at {plan.slowest_rate_hz:.3g} Hz allows"
            f" at most a {plan.frequency_hz:.3g} Hz excitation, whose {config.min_windows}"
            f" lock-in windows need {need_s:.0f} s of measurement (measure_s is"
            f" {measure_s:g} s)",
            slowest_rate_hz=plan.slowest_rate_hz,
        )
    return plan
