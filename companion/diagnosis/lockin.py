"""Lock-in extraction on non-uniform, lossy, timestamped samples.

One estimator, two ways to feed it. For every window ``k`` (vehicle time
``[k * step, k * step + T)``, ``T = N / f_e``) and every rotor, the samples of
each channel are fitted by least squares to

    x(t) = X sin(w_e tau) + Y cos(w_e tau) + c_0 + c_1 (tau / T) [+ c_2 (tau / T)^2]

with ``tau = t - t_centre`` and each sample's own vehicle timestamp. The fit
only needs the normal equations ``G = sum phi phi^T``, ``b = sum phi x`` and
``sum x^2``, which can be accumulated one sample at a time
(:meth:`WindowSums.add_esc`, what the companion does per MAVLink message) or
all at once with matrix products (:func:`accumulate_batch`, what the campaign
does); :func:`solve_window` then turns either into amplitudes and phases.
Tests check that both paths give the same numbers.

Notes
-----
*Why least squares and not the textbook product-and-integrate lock-in.* The
classic ``X = (2/T) int x sin`` equals the least-squares solution only when the
sin and cos columns are orthogonal to each other and to the offset, which holds
for uniform sampling over whole periods. Telemetry over a radio link is
jittered and loses packets; the products then leak the offset into ``X, Y``
(a bias of order ``c_0 * (missing fraction) / sqrt(n)``, huge because the mean
speed is ~50 times the response amplitude). The least-squares fit is unbiased
for any sampling pattern of full column rank and, for white noise, reaches the
Cramer-Rao bound ``var(A) = 2 sigma^2 / n`` (METHOD.md section 2).

*Why a fitted trend and not the paper's moving average.* A moving average over
K periods is a filter defined on a uniform grid; on lossy non-uniform samples
it must be re-gridded first, and its edges eat K/2 periods at each end of a
session. A trend column ``tau / T`` in the same fit removes any linear drift
within the window exactly (a linear trend is orthogonal to nothing, so the
fit, not a filter, decides what belongs to it), costs one degree of freedom
instead of ``K`` periods of data, and leaves slower-than-window changes
(battery sag, thermal drift, the controllers' integrators) with no effect on
``X, Y``. Curvature within a 2 s window from effects slower than ~0.1 Hz is
below the noise; ``trend_order = 2`` is available when it is not.

*Reference phase.* The applied actuator commands (ACTUATOR_OUTPUT_STATUS) are
projected onto the null-space pattern ``n``: ``r = max|n| n.u / (n.n)``, which
for ``u = u0 + a sin(w_e t) n / max|n|`` is ``a sin(w_e t)`` plus a constant.
``r`` is fitted in the same window with the same regressors; every response
phase is reported relative to it (and to the rotor's own excitation sign), so
the companion's clock never enters and a constant telemetry latency cancels.

References
----------
.. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation
   Theory*, Prentice Hall, 1993, sections 3.10 and 8.6 (sinusoidal parameter
   estimation, CRB).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from companion.diagnosis.config import DiagnosisConfig

__all__ = [
    "CHANNELS",
    "LockinFit",
    "WindowEstimate",
    "WindowSums",
    "accumulate_batch",
    "lockin_fit",
    "reference_signal",
    "solve_window",
    "window_indices",
]

FloatArray = npt.NDArray[np.float64]

#: Channels fitted per rotor, in this order (index into the last axis).
CHANNELS: tuple[str, ...] = ("speed_rpm", "current_a", "power_w", "voltage_v")
SPEED, CURRENT, POWER, VOLTAGE = range(4)


def _n_regressors(config: DiagnosisConfig) -> int:
    return 3 + config.trend_order


def _regressors(tau_s: FloatArray, config: DiagnosisConfig) -> FloatArray:
    """Design matrix rows ``[sin, cos, 1, tau/T, (tau/T)^2][: 3 + trend_order]``."""
    w = 2.0 * math.pi * config.excitation_freq_hz
    u = tau_s / config.window_s
    cols = [np.sin(w * tau_s), np.cos(w * tau_s), np.ones_like(tau_s)]
    for p in range(1, config.trend_order + 1):
        cols.append(u**p)
    return np.asarray(np.stack(cols, axis=-1), dtype=float)


def window_indices(time_s: float, config: DiagnosisConfig) -> range:
    """Grid indices ``k`` of the windows ``[k*step, k*step + T)`` that contain ``time_s``."""
    step = config.step_s
    k_max = math.floor(time_s / step)
    k_min = math.floor((time_s - config.window_s) / step) + 1
    return range(k_min, k_max + 1)


def reference_signal(command: FloatArray, config: DiagnosisConfig) -> FloatArray:
    """Project applied commands ``(..., n_rotors)`` on the excitation pattern.

    Returns ``max|n| * n.u / (n.n)``: the excitation amplitude in normalised
    command units (plus the hover level, which the fit's offset absorbs).
    """
    n = np.asarray(config.excitation_pattern, dtype=float)
    scale = float(np.max(np.abs(n)) / np.dot(n, n))
    out: FloatArray = np.asarray(command, dtype=float) @ n * scale
    return out


@dataclass
class WindowSums:
    """Normal-equation sums of one window, for every rotor and for the reference.

    Attributes
    ----------
    index
        Grid index ``k``; the window spans ``[k*step, k*step + T)``.
    gram, xty, xtx, count
        Per rotor: ``sum phi phi^T`` (R, P, P), ``sum phi x`` (R, P, C),
        ``sum x^2`` (R, C) and the number of samples (R,).
    first_s, last_s, max_gap_s
        Per rotor: first and last sample time and the largest hole between
        consecutive samples seen so far.
    ref_*
        The same for the reference signal (projected actuator commands).
    """

    index: int
    start_s: float
    end_s: float
    gram: FloatArray
    xty: FloatArray
    xtx: FloatArray
    count: npt.NDArray[np.int64]
    first_s: FloatArray
    last_s: FloatArray
    max_gap_s: FloatArray
    ref_gram: FloatArray
    ref_xty: FloatArray
    ref_xtx: float = 0.0
    ref_count: int = 0
    ref_first_s: float = math.inf
    ref_last_s: float = -math.inf
    ref_max_gap_s: float = 0.0
    _centre_s: float = field(default=0.0, repr=False)

    @classmethod
    def empty(cls, index: int, config: DiagnosisConfig) -> WindowSums:
        """A window with no samples yet."""
        r, p, c = config.n_rotors, _n_regressors(config), len(CHANNELS)
        start = index * config.step_s
        return cls(
            index=index,
            start_s=start,
            end_s=start + config.window_s,
            gram=np.zeros((r, p, p)),
            xty=np.zeros((r, p, c)),
            xtx=np.zeros((r, c)),
            count=np.zeros(r, dtype=np.int64),
            first_s=np.full(r, math.inf),
            last_s=np.full(r, -math.inf),
            max_gap_s=np.zeros(r),
            ref_gram=np.zeros((p, p)),
            ref_xty=np.zeros(p),
            _centre_s=start + 0.5 * config.window_s,
        )

    @property
    def centre_s(self) -> float:
        """Middle of the window [s vehicle time]; regressors are centred on it."""
        return self._centre_s

    def add_esc(
        self, time_s: float, x: FloatArray, valid: npt.NDArray[np.bool_], config: DiagnosisConfig
    ) -> None:
        """Accumulate one ESC sample: ``x`` (R, C) channel values, ``valid`` (R,) rotor mask."""
        phi = _regressors(np.array([time_s - self._centre_s]), config)[0]
        m = valid.astype(float)
        xz = np.where(valid[:, None], x, 0.0)
        self.gram += m[:, None, None] * np.outer(phi, phi)[None, :, :]
        self.xty += phi[None, :, None] * xz[:, None, :]
        self.xtx += xz * xz
        self.count += valid
        seen = valid & np.isfinite(self.last_s)
        gap = np.where(seen, time_s - self.last_s, 0.0)
        self.max_gap_s = np.maximum(self.max_gap_s, gap)
        self.first_s = np.where(valid, np.minimum(self.first_s, time_s), self.first_s)
        self.last_s = np.where(valid, np.maximum(self.last_s, time_s), self.last_s)

    def add_reference(self, time_s: float, r: float, config: DiagnosisConfig) -> None:
        """Accumulate one projected actuator sample."""
        phi = _regressors(np.array([time_s - self._centre_s]), config)[0]
        self.ref_gram += np.outer(phi, phi)
        self.ref_xty += phi * r
        self.ref_xtx += r * r
        self.ref_count += 1
        if math.isfinite(self.ref_last_s):
            self.ref_max_gap_s = max(self.ref_max_gap_s, time_s - self.ref_last_s)
        self.ref_first_s = min(self.ref_first_s, time_s)
        self.ref_last_s = max(self.ref_last_s, time_s)


def _max_gaps(t_s: FloatArray, mask: npt.NDArray[np.bool_]) -> FloatArray:
    """Largest hole between consecutive valid samples, per column of ``mask``."""
    out = np.zeros(mask.shape[1])
    for r in range(mask.shape[1]):
        tr = t_s[mask[:, r]]
        if tr.size >= 2:
            out[r] = float(np.max(np.diff(tr)))
    return out


def accumulate_batch(
    t_s: FloatArray,
    x: FloatArray,
    valid: npt.NDArray[np.bool_],
    act_t_s: FloatArray,
    reference: FloatArray,
    config: DiagnosisConfig,
) -> dict[int, WindowSums]:
    """Normal-equation sums of every window touched by the data, in one pass.

    Parameters
    ----------
    t_s
        (K,) ESC sample times, vehicle time [s], ascending.
    x
        (K, R, C) channel values (see :data:`CHANNELS`); entries of invalid
        rotors are ignored.
    valid
        (K, R) rotor-sample mask (all channels finite).
    act_t_s, reference
        (L,) actuator sample times (ascending) and projected reference values,
        finite.

    Returns
    -------
    dict
        Window index -> :class:`WindowSums`, identical (to rounding) to what
        feeding the same samples one by one through
        :meth:`WindowSums.add_esc` / :meth:`WindowSums.add_reference` gives.
    """
    starts = [t for t in (t_s[:1], act_t_s[:1]) if t.size]
    ends = [t for t in (t_s[-1:], act_t_s[-1:]) if t.size]
    if not starts:
        return {}
    t_lo = float(min(s[0] for s in starts))
    t_hi = float(max(e[0] for e in ends))
    out: dict[int, WindowSums] = {}
    k_lo = window_indices(t_lo, config).start
    k_hi = window_indices(t_hi, config).stop
    xz = np.where(valid[:, :, None], x, 0.0)
    mf = valid.astype(float)
    for k in range(k_lo, k_hi):
        ws = WindowSums.empty(k, config)
        i0, i1 = np.searchsorted(t_s, [ws.start_s, ws.end_s], side="left")
        j0, j1 = np.searchsorted(act_t_s, [ws.start_s, ws.end_s], side="left")
        if i1 <= i0 and j1 <= j0:
            continue
        if i1 > i0:
            tw = t_s[i0:i1]
            phi = _regressors(tw - ws.centre_s, config)
            m = mf[i0:i1]
            xw = xz[i0:i1]
            n_w = tw.size
            ws.gram = np.swapaxes(m.T[:, :, None] * phi[None], 1, 2) @ phi
            r_n, c_n = xw.shape[1], xw.shape[2]
            ws.xty = (phi.T @ xw.reshape(n_w, r_n * c_n)).reshape(-1, r_n, c_n).transpose(1, 0, 2)
            ws.xtx = np.einsum("nrc,nrc->rc", xw, xw)
            vw = valid[i0:i1]
            ws.count = vw.sum(axis=0).astype(np.int64)
            any_v = ws.count > 0
            big = np.where(vw, tw[:, None], math.inf)
            small = np.where(vw, tw[:, None], -math.inf)
            ws.first_s = np.where(any_v, big.min(axis=0), math.inf)
            ws.last_s = np.where(any_v, small.max(axis=0), -math.inf)
            ws.max_gap_s = _max_gaps(tw, vw)
        if j1 > j0:
            ta = act_t_s[j0:j1]
            ra = reference[j0:j1]
            phi_a = _regressors(ta - ws.centre_s, config)
            ws.ref_gram = phi_a.T @ phi_a
            ws.ref_xty = phi_a.T @ ra
            ws.ref_xtx = float(ra @ ra)
            ws.ref_count = int(ta.size)
            ws.ref_first_s = float(ta[0])
            ws.ref_last_s = float(ta[-1])
            ws.ref_max_gap_s = float(np.max(np.diff(ta))) if ta.size >= 2 else 0.0
        out[k] = ws
    return out


@dataclass(frozen=True)
class WindowEstimate:
    """Lock-in output of one window.

    Attributes
    ----------
    amplitude
        (R, C) response amplitude at ``f_e`` per rotor and channel, in the
        channel's unit (rpm, A, W, V).
    phase_rad
        (R, C) response phase relative to the rotor's own excitation
        (reference phase plus pi for rotors with a negative pattern entry),
        wrapped to (-pi, pi].
    mean
        (R, C) fitted offset at the window centre (the steady-state level).
    trend
        (R, C) fitted change across the window (zero if ``trend_order = 0``).
    snr
        (R, C) amplitude over its standard error.
    ref_amplitude, ref_snr
        The reference's amplitude (normalised command) and SNR.
    valid
        Whether the window may enter the session statistics.
    reason
        Why not, if not.
    """

    index: int
    start_s: float
    amplitude: FloatArray
    phase_rad: FloatArray
    mean: FloatArray
    trend: FloatArray
    snr: FloatArray
    ref_amplitude: float
    ref_snr: float
    valid: bool
    reason: str | None


def _fit(
    gram: FloatArray, xty: FloatArray, xtx: FloatArray, n: npt.NDArray[np.int64]
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Solve a batch of least-squares fits from their sums.

    Parameters
    ----------
    gram, xty, xtx, n
        (B, P, P), (B, P, C), (B, C), (B,): the sums of B independent fits.

    Returns
    -------
    beta, se, ok
        Coefficients (B, P, C), the amplitude standard error (B, C), and
        whether each fit was solvable (enough samples, well conditioned);
        entries of unsolvable fits are NaN.
    """
    b, p, _ = gram.shape
    finite = np.all(np.isfinite(gram.reshape(b, -1)), axis=1) & (n > p)
    safe = np.where(finite[:, None, None], gram, np.eye(p)[None])
    # The columns are O(1) by construction; a huge condition number means the
    # samples do not pin the sinusoid (too few, or all at one phase).
    eig = np.linalg.eigvalsh(safe)
    ok = finite & (eig[:, 0] > 1e-8 * np.maximum(eig[:, -1], 1e-300))
    safe = np.where(ok[:, None, None], safe, np.eye(p)[None])
    ginv = np.linalg.inv(safe)
    beta = ginv @ xty
    rss = np.maximum(xtx - np.einsum("bpc,bpc->bc", beta, xty), 0.0)
    dof = np.maximum(n - p, 1).astype(float)
    var = rss / dof[:, None]
    amp = np.hypot(beta[:, 0], beta[:, 1])
    # Standard error of the amplitude: the radial component of cov(X, Y).
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(amp > 0, beta[:, 0] / amp, 1.0)
        uy = np.where(amp > 0, beta[:, 1] / amp, 0.0)
    g00, g01, g11 = ginv[:, 0, 0, None], ginv[:, 0, 1, None], ginv[:, 1, 1, None]
    radial = g00 * ux * ux + 2 * g01 * ux * uy + g11 * uy * uy
    se = np.sqrt(var * radial)
    beta = np.where(ok[:, None, None], beta, np.nan)
    se = np.where(ok[:, None], se, np.nan)
    return beta, se, ok


@dataclass(frozen=True)
class LockinFit:
    """One channel's lock-in fit: amplitude, phase (vs sample-time zero at
    ``centre_s``), standard error of the amplitude, offset and trend."""

    amplitude: float
    phase_rad: float
    amplitude_se: float
    offset: float
    trend: float
    n: int


def lockin_fit(
    t_s: npt.ArrayLike, x: npt.ArrayLike, config: DiagnosisConfig, centre_s: float
) -> LockinFit:
    """Fit one channel of one window (the estimator of :func:`solve_window`).

    ``x ~ A sin(w_e (t - centre_s) + phi) + trend``; samples may be non-uniform.
    Raises ``numpy.linalg.LinAlgError`` when the samples cannot support the fit.
    """
    t = np.asarray(t_s, dtype=float)
    xv = np.asarray(x, dtype=float)
    phi = _regressors(t - centre_s, config)
    beta3, se2, ok = _fit(
        (phi.T @ phi)[None],
        (phi.T @ xv)[None, :, None],
        np.array([[xv @ xv]]),
        np.array([t.size], dtype=np.int64),
    )
    if not ok[0]:
        raise np.linalg.LinAlgError("samples cannot support the fit")
    beta, se = beta3[0], se2[0]
    return LockinFit(
        amplitude=float(np.hypot(beta[0, 0], beta[1, 0])),
        phase_rad=float(np.arctan2(beta[1, 0], beta[0, 0])),
        amplitude_se=float(se[0]),
        offset=float(beta[2, 0]),
        trend=float(beta[3, 0]) if config.trend_order >= 1 else 0.0,
        n=int(t.size),
    )


def _wrap(phase_rad: FloatArray) -> FloatArray:
    return np.asarray(np.angle(np.exp(1j * phase_rad)), dtype=float)


def solve_window(ws: WindowSums, config: DiagnosisConfig) -> WindowEstimate:
    """Amplitudes, phases and validity of one window from its sums."""
    r_n, c_n = config.n_rotors, len(CHANNELS)
    nan_rc = np.full((r_n, c_n), np.nan)
    amp, phase, mean, trend, snr = (nan_rc.copy() for _ in range(5))
    reason: str | None = None
    gap_limit = config.max_gap_s

    # Reference first: without the applied excitation there is nothing to lock on.
    ref_amp = math.nan
    ref_snr = math.nan
    ref_phase = math.nan
    if ws.ref_count == 0:
        reason = "no actuator reference"
    elif (
        ws.ref_first_s - ws.start_s > gap_limit
        or ws.end_s - ws.ref_last_s > gap_limit
        or ws.ref_max_gap_s > gap_limit
    ):
        reason = "actuator reference has gaps"
    else:
        beta_r, se_r, ok_r = _fit(
            ws.ref_gram[None],
            ws.ref_xty[None, :, None],
            np.array([[ws.ref_xtx]]),
            np.array([ws.ref_count], dtype=np.int64),
        )
        if not ok_r[0]:
            reason = "actuator reference unusable"
        else:
            ref_amp = float(np.hypot(beta_r[0, 0, 0], beta_r[0, 1, 0]))
            ref_phase = float(np.arctan2(beta_r[0, 1, 0], beta_r[0, 0, 0]))
            se0 = float(se_r[0, 0])
            ref_snr = ref_amp / se0 if se0 > 0 else math.inf
            if ref_amp < config.min_reference_amplitude:
                reason = "excitation not applied (reference amplitude too small)"
            elif ref_snr < config.min_snr:
                reason = "excitation not coherent at f_e (reference SNR too low)"

    pattern = np.asarray(config.excitation_pattern, dtype=float)
    beta_all, se_all, ok_all = _fit(ws.gram, ws.xty, ws.xtx, ws.count)
    for r in range(r_n):
        label = f"rotor {r + 1}"
        n = int(ws.count[r])
        if n < config.min_samples_per_window:
            reason = reason or f"{label}: too few valid samples ({n})"
            continue
        if (
            ws.first_s[r] - ws.start_s > gap_limit
            or ws.end_s - ws.last_s[r] > gap_limit
            or ws.max_gap_s[r] > gap_limit
        ):
            reason = reason or f"{label}: telemetry gap"
            continue
        if not ok_all[r]:
            reason = reason or f"{label}: singular fit"
            continue
        beta, se = beta_all[r], se_all[r]
        amp[r] = np.hypot(beta[0], beta[1])
        own = 0.0 if pattern[r] >= 0 else math.pi
        phase[r] = _wrap(np.arctan2(beta[1], beta[0]) - ref_phase - own)
        mean[r] = beta[2]
        trend[r] = beta[3] if config.trend_order >= 1 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            snr[r] = np.where(se > 0, amp[r] / se, np.inf)
        if not mean[r, SPEED] >= config.min_speed_rpm:
            reason = reason or f"{label}: rotor stopped or speed invalid"
        elif not snr[r, SPEED] >= config.min_snr:
            reason = reason or f"{label}: speed response below SNR limit"
        elif not (amp[r, CURRENT] > 0 and amp[r, POWER] > 0):
            reason = reason or f"{label}: no current response"
        elif not abs(trend[r, SPEED]) <= config.max_trend_frac * mean[r, SPEED]:
            reason = reason or f"{label}: not steady (speed trend)"
    return WindowEstimate(
        index=ws.index,
        start_s=ws.start_s,
        amplitude=amp,
        phase_rad=phase,
        mean=mean,
        trend=trend,
        snr=snr,
        ref_amplitude=ref_amp,
        ref_snr=ref_snr,
        valid=reason is None,
        reason=reason,
    )
