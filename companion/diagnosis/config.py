"""Configuration of the diagnosis core: excitation, windows, validity limits, bands.

Every limit here is documented with the physical reason for its default, so
that a field engineer can tell which one to move and why. Nothing in this
module is tuned to make a particular test or campaign pass: the decision
bands proper are calibrated from healthy sessions (:class:`Baseline`), these
are only the absolute floors and the validity gates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError

__all__ = ["ESC_MODES", "DiagnosisConfig", "null_space_pattern", "quad_x_mixer"]

#: ESC control modes: closed-loop speed, open-loop duty (DiagnosisConfig.esc_mode).
ESC_MODES: tuple[str, ...] = ("speed", "duty")


def quad_x_mixer(arm_m: float = 1.0) -> np.ndarray:
    """Controlled-output matrix ``M`` (3 x 4) of a quad-X with yaw released.

    Rows are roll torque, pitch torque and total thrust per unit rotor thrust;
    columns are the rotors in the MAVLink autopilot order (1 front-right CCW,
    2 rear-left CCW, 3 front-left CW, 4 rear-right CW). docs/METHOD.md, "Null-space excitation".

    Examples
    --------
    >>> from companion.diagnosis import quad_x_mixer
    >>> quad_x_mixer().shape
    (3, 4)
    """
    return np.array(
        [
            [-arm_m, +arm_m, +arm_m, -arm_m],
            [+arm_m, -arm_m, +arm_m, -arm_m],
            [1.0, 1.0, 1.0, 1.0],
        ]
    )


def null_space_pattern(
    rows: npt.ArrayLike,
    preferred: npt.ArrayLike | None = None,
    rtol: float = 1e-9,
    decimals: int | None = 12,
) -> tuple[float, ...]:
    """Per-rotor excitation pattern in the null space of the controlled rows.

    The one implementation: the service's excitation (``companion.excitation``
    re-exports it), the diagnosis default (:func:`quad_x_mixer`) and the
    emulator's batch bench (``sitl_sim.batch.excitation_pattern``) all call it.

    Parameters
    ----------
    rows
        The controlled outputs' rows of the allocation matrix, shape (k, n)
        (roll, pitch, thrust for a yaw-released multirotor), e.g.
        :func:`quad_x_mixer`.
    preferred
        For layouts whose null space has more than one dimension (hexa, octo),
        the pattern is the projection of this vector onto the null space; by
        default the first null-space basis vector is used.
    rtol
        Singular values below ``rtol * max(singular value)`` count as zero.
    decimals
        Round the pattern to this many decimals (default 12, which removes the
        SVD's ~1e-16 residue so that the pattern is exactly reproducible);
        ``None`` keeps the SVD's floats.

    Returns
    -------
    tuple of float
        ``n / max|n|``, sign fixed so that its first non-zero entry is positive.

    Raises
    ------
    ConfigError
        If the rows leave no null space, or ``preferred`` is orthogonal to it.

    Notes
    -----
    With ``M = U S V^T`` the right singular vectors whose singular values are
    zero span the null space of ``M``; computing it numerically keeps the
    pattern right for any layout and motor order (docs/METHOD.md, "Null-space
    excitation"). For the quad-X in docs/INTERFACES.md order the result is
    ``[+1, +1, -1, -1]``: the rotors of one spin direction up, the other down.

    Examples
    --------
    >>> from companion.diagnosis import null_space_pattern, quad_x_mixer
    >>> null_space_pattern(quad_x_mixer())
    (1.0, 1.0, -1.0, -1.0)

    A hexa-X has a three-dimensional null space; ask for the alternating spins:

    >>> import numpy as np
    >>> ang = np.radians(30.0 + 60.0 * np.arange(6))
    >>> rows = np.vstack([np.sin(ang), np.cos(ang), np.ones(6)])
    >>> null_space_pattern(rows, preferred=[1, -1, 1, -1, 1, -1])
    (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)
    """
    m = np.asarray(rows, dtype=float)
    if m.ndim != 2 or m.shape[1] < 2:
        raise ConfigError(f"allocation rows must be a (k, n) matrix, got shape {m.shape}")
    _, s, vt = np.linalg.svd(m)
    tol = rtol * (float(s.max()) if s.size else 1.0)
    rank = int(np.sum(s > tol))
    basis = vt[rank:]
    if basis.shape[0] == 0:
        raise ConfigError("the allocation rows leave no null space to excite")
    if preferred is None:
        v: npt.NDArray[np.float64] = basis[0]
    else:
        p = np.asarray(preferred, dtype=float)
        if p.shape != (m.shape[1],):
            raise ConfigError(f"preferred pattern must have {m.shape[1]} entries")
        v = basis.T @ (basis @ p)
    peak = float(np.max(np.abs(v)))
    if peak <= tol:
        raise ConfigError("preferred pattern is orthogonal to the null space")
    v = v / peak
    if decimals is not None:
        v = np.round(v, decimals)
    # First entry that is not zero (after rounding, or not the SVD's residue).
    first = next(x for x in v if abs(x) > 5e-13)
    if first < 0:
        v = -v
    return tuple(float(x) + 0.0 for x in v)


def _default_pattern() -> tuple[float, ...]:
    return null_space_pattern(quad_x_mixer())


@dataclass(frozen=True)
class DiagnosisConfig:
    """Everything the diagnosis core needs besides the data and the baseline.

    Attributes
    ----------
    excitation_freq_hz
        Null-space excitation frequency ``f_e`` [Hz].
    window_periods
        ``N``: whole excitation periods per lock-in window (``N >= 10``, i.e.
        2 s at 5 Hz, docs/METHOD.md, "Lock-in estimator").
    window_step_periods
        Start-to-start distance of consecutive windows in periods; ``5`` with
        ``N = 10`` gives half-overlapping windows. Windows sit on a fixed
        grid of vehicle time (``k * step``), so a streaming and a batch
        analysis of the same samples see exactly the same windows.
    n_rotors
        Number of rotors (ESC channels).
    pairs
        1-based rotor pairs for the pairwise scores: the diagonal pairs,
        rotors of equal spin direction (docs/METHOD.md, "Sensitivities and pair scores").
    excitation_pattern
        Null-space pattern ``n`` (scaled to ``max|n| = 1``) onto which the
        applied actuator commands are projected to obtain the reference.
        Default: SVD of the quad-X mixer, ``(+1, +1, -1, -1)``.
    trend_order
        Degree of the polynomial trend fitted jointly with the sinusoid in
        each window (``1``: ``[sin, cos, 1, t]``). See
        :mod:`companion.diagnosis.lockin` for why a fitted trend replaces the
        paper's moving average.
    min_samples_per_period
        Fewer valid samples than this per excitation period (per rotor, per
        window) make the window invalid. 5 per period is far above Nyquist
        for a known frequency, and 40 % of a 250 Hz stream's nominal
        density at 5 Hz, so heavy but survivable loss still passes. Slower
        telemetry (ArduPilot's ESC_TELEMETRY at ~10 Hz) makes every window
        invalid and the session inconclusive with the measured rate in the
        reason; :func:`companion.diagnosis.plan.plan_excitation` gives the
        frequency such telemetry supports.
    max_gap_s
        Largest allowed hole between consecutive samples of one rotor
        (including the window edges) [s]. Default: a quarter period; a longer
        hole makes the fit rely on few cycles' phases and biases its trend.
    min_reference_amplitude
        Smallest excitation amplitude (normalised command, after projection
        on the pattern) accepted as "excitation applied". The companion sends
        a few percent of hover command; ten times less means it is off.
    min_snr
        Smallest amplitude-to-standard-error ratio of the speed response and
        of the reference in a window. 10 gives a ~10 % amplitude error at worst
        and keeps the log-ratios well away from their noise-driven bias.
    min_response_snr
        Detection threshold of the current and power responses (amplitude
        over its standard error, quantisation included; see
        :func:`companion.diagnosis.lockin.channel_status`). Without a
        response ``A / se`` is Rayleigh distributed and exceeds 3 with
        probability ``exp(-4.5) = 1.1 %`` per window; a channel is refused
        for the session when it fails in at least half of the valid windows,
        which a dead channel (noise only) passes rarely: measured 4 of 6000
        channels with 3 valid windows (7e-4; half-overlapping windows are
        correlated, so more than the independent ``3 p^2 = 4e-4``), 0 of
        1200 with 18. Healthy channels sit far above it: per-window current
        SNR >= 48 at the ``realistic`` preset (20 emulated vehicles). It is
        a detection test (does the channel respond at all?), not an accuracy
        gate: a responding channel's window-to-window scatter enters the
        bands through the within-session standard error.
    min_speed_rpm
        A rotor slower than this is considered stopped (zero rpm is a stopped
        motor or a dead telemetry channel, not a hover).
    max_trend_frac
        Largest change of a rotor's mean speed across one window, as a
        fraction of the mean: the vehicle is not in steady hover beyond it.
    max_speed_spread_frac
        Largest deviation of a window's mean rotor speeds from the session
        median, as a fraction: manoeuvres or gusts between windows.
    min_windows
        Fewer valid windows than this make the session inconclusive.
    band_sigma
        Band half-width in units of the healthy spread (the baseline's
        between-session standard deviation of each statistic).
    pair_floor, isolation_floor, cm_floor, steady_floor
        Absolute floors of the bands (a healthy spread estimated as
        near-zero from a quiet calibration must not make the band zero):
        pairwise and isolation scores in natural-log units, CM and the
        steady-state indicator as fractions. The lock-in isolation floor
        (0.006) sits above the cross-talk of a single-rotor thrust loss into
        the other diagonal pair's isolation scores, measured noise-free over
        20 emulated vehicles at up to 0.004 (the thrust redistribution moves
        their operating points); with noise the healthy spread sets the band.
    speed_floor
        Absolute floor of the mean-speed isolation band (fraction): 0.5 %
        covers the session-to-session trim changes of a real hover (wind
        direction, battery position) that a windless simulation cannot
        show; a 5 % thrust loss moves its rotor by ~2.5 %.
    use_steady_state
        Let the steady-state feature (``ln P/w^3`` per rotor and its median)
        take part in the decision, not only be reported.
    esc_mode
        How the ESCs control their motors: ``"speed"`` (a closed speed loop:
        DroneCAN/FOC ESCs, the emulator's default) or ``"duty"`` (open loop,
        the command sets the duty cycle: BLHeli_32, AM32 and BLHeli_S as
        shipped). With ``"duty"`` the speed response per unit command is the
        motor's own and carries the rotor's load, so the speed-response scores
        (``w12``, ``w_iso_m``) are judged wherever a refused current channel
        leaves a pair or rotor without its current/power score. They are not
        judged next to a valid current channel: it carries the same faults
        3-10 times more strongly (kT x 0.9: ``S_I`` +4.9 % against a speed
        response -0.44 %; friction 5 %: +0.9 % against -0.27 %), so a weaker
        statistic would only add false alarms. With ``"speed"`` the loop holds
        the gain and the scores are reported, never judged.
    default_pair_spread, default_isolation_spread
        Healthy spreads used by :meth:`Baseline.default` when no healthy
        session of this vehicle exists: the std of the raw session-median
        pair score over 100 healthy emulated vehicles (+-1 % thrust
        manufacturing spread) at the ``realistic`` preset, 20 s sessions,
        measured by the campaign (0.012; docs/DIAGNOSIS.md).
    """

    excitation_freq_hz: float = 5.0
    window_periods: int = 10
    window_step_periods: int = 5
    n_rotors: int = 4
    pairs: tuple[tuple[int, int], ...] = ((1, 2), (3, 4))
    excitation_pattern: tuple[float, ...] = field(default_factory=_default_pattern)
    trend_order: int = 1
    min_samples_per_period: float = 5.0
    max_gap_s: float = 0.05
    min_reference_amplitude: float = 0.002
    min_snr: float = 10.0
    min_response_snr: float = 3.0
    min_speed_rpm: float = 300.0
    max_trend_frac: float = 0.05
    max_speed_spread_frac: float = 0.10
    min_windows: int = 3
    band_sigma: float = 4.5
    pair_floor: float = 0.003
    isolation_floor: float = 0.006
    cm_floor: float = 0.005
    steady_floor: float = 0.003
    speed_floor: float = 0.005
    use_steady_state: bool = True
    default_pair_spread: float = 0.012
    default_isolation_spread: float = 0.012
    esc_mode: str = "speed"

    def __post_init__(self) -> None:
        problems: list[str] = []
        if self.esc_mode not in ESC_MODES:
            modes = ", ".join(ESC_MODES)
            problems.append(f"esc_mode must be one of {modes}, got {self.esc_mode!r}")
        if not (math.isfinite(self.excitation_freq_hz) and self.excitation_freq_hz > 0):
            problems.append("excitation_freq_hz must be > 0")
        if self.window_periods < 1:
            problems.append("window_periods must be >= 1")
        if self.window_step_periods < 1:
            problems.append("window_step_periods must be >= 1")
        if self.n_rotors < 2:
            problems.append("n_rotors must be >= 2")
        if len(self.excitation_pattern) != self.n_rotors:
            problems.append(
                f"excitation_pattern has {len(self.excitation_pattern)} entries,"
                f" n_rotors is {self.n_rotors}"
            )
        elif not any(abs(v) > 0 for v in self.excitation_pattern):
            problems.append("excitation_pattern is all zero")
        for pair in self.pairs:
            if len(pair) != 2 or pair[0] == pair[1]:
                problems.append(f"pair {pair!r} must name two different rotors")
            elif not all(1 <= r <= self.n_rotors for r in pair):
                problems.append(f"pair {pair!r} names a rotor outside 1..{self.n_rotors}")
        if self.trend_order not in (0, 1, 2):
            problems.append("trend_order must be 0, 1 or 2")
        if self.min_windows < 1:
            problems.append("min_windows must be >= 1")
        if self.band_sigma <= 0:
            problems.append("band_sigma must be > 0")
        if problems:
            raise ConfigError("invalid DiagnosisConfig: " + "; ".join(problems))

    @property
    def period_s(self) -> float:
        """Excitation period [s]."""
        return 1.0 / self.excitation_freq_hz

    @property
    def window_s(self) -> float:
        """Lock-in window length ``T = N / f_e`` [s]."""
        return self.window_periods / self.excitation_freq_hz

    @property
    def step_s(self) -> float:
        """Start-to-start distance of consecutive windows [s]."""
        return self.window_step_periods / self.excitation_freq_hz

    @property
    def min_samples_per_window(self) -> int:
        """Fewest valid samples of one rotor that a window may hold."""
        return max(math.ceil(self.min_samples_per_period * self.window_periods), 8)

    @property
    def pair_names(self) -> tuple[str, ...]:
        """Score names of :attr:`pairs`: ``("s12", "s34")`` by default."""
        return tuple(f"s{i}{j}" for i, j in self.pairs)
