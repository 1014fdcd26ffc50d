"""Lock-in extraction on non-uniform, lossy, timestamped samples.

One estimator, two ways to feed it. For every window ``k`` (vehicle time
``[k * step, k * step + T)``, ``T = N / f_e``) and every rotor, the samples of
each channel are fitted by least squares to

    x(t) = X sin(w_e tau) + Y cos(w_e tau) + c_0 + c_1 (tau / T) [+ c_2 (tau / T)^2]

with ``tau = t - t_centre`` and each sample's own vehicle timestamp. The fit
only needs the normal equations ``G = sum phi phi^T``, ``b = sum phi x`` and
``sum x^2``, which can be accumulated one sample at a time
(:meth:`WindowSums.add_esc`, what the companion does per MAVLink message) or
all at once with matrix products, for many sessions on one time grid
(:func:`accumulate_batch`, what the campaign does); :func:`solve_windows`
then turns either into amplitudes, phases and validity, vectorised over
sessions, windows and rotors.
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
Cramer-Rao bound ``var(A) = 2 sigma^2 / n`` (docs/METHOD.md, "Lock-in estimator").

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

*Arrival-time stamps.* Telemetry without sender timestamps (ArduPilot's
ESC_TELEMETRY_1_TO_4) is stamped on arrival: a sample taken at ``t`` carries
the time ``t + d + e``, ``d`` the mean latency, ``e`` a zero-mean jitter. The
fit itself stays unbiased on the irregular times; what the stamps do to the
data is ``E[sin(w (t - e))] = exp(-w^2 var(e) / 2) sin(w t)`` for Gaussian
``e``, an attenuation of the amplitude by the jitter's characteristic
function (``E[cos(w e)]``), plus noise of
variance ``A^2 w^2 var(e) / 2``. Measured against ground truth (irregular
10-50 Hz sampling, 3 ms std jitter, 5 Hz, 2000 windows): mean amplitude
0.9961 +- 0.0003 of the truth against the predicted 0.9956 (-0.44 %); ratio
of two channels sharing the stamps 1.0007 +- 0.0003 of the truth. No
estimator can undo it without knowing ``var(e)``, and none needs to here:
speed and current of one ESC travel in one message and share its stamp, so
every sensitivity ratio and score is free of it; the CM is compared per unit
of the applied excitation, whose stream is stamped the same way, and against
a baseline recorded over the same link. ``d`` shifts every phase equally and
cancels against the reference. The attenuation grows as ``f_e^2``: at 20 ms
jitter it is 18 % at 5 Hz but 1.3 % at the 1.3 Hz that 10 Hz telemetry
supports (:func:`companion.diagnosis.plan.plan_excitation`).

*Channels that carry no response* (a faked constant current, a stuck rpm,
a response smaller than the quantisation step) are refused by
:func:`channel_status` from the raw samples' range and step and the fit's own
residual and standard error, not by an amplitude threshold.

References
----------
.. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation
   Theory*, Prentice Hall, 1993, sections 3.10 and 8.6 (sinusoidal parameter
   estimation, CRB).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from companion.diagnosis.config import DiagnosisConfig

__all__ = [
    "CHANNELS",
    "CHANNEL_BELOW_STEP",
    "CHANNEL_CONSTANT",
    "CHANNEL_NO_RESPONSE",
    "CHANNEL_OK",
    "WINDOW_PAST_DATA",
    "LockinFit",
    "WindowBatch",
    "WindowEstimates",
    "WindowSums",
    "accumulate_batch",
    "channel_status",
    "lockin_fit",
    "reference_signal",
    "solve_windows",
    "stack_windows",
    "window_indices",
]

FloatArray = npt.NDArray[np.float64]

#: Differences between consecutive samples smaller than this fraction of the
#: values are floating-point rounding (e.g. of a unit conversion), not a step.
_STEP_RTOL = 1e-9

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
    x_min, x_max, x_step
        Per rotor and channel (R, C): smallest and largest value, and the
        smallest non-zero difference between consecutive valid samples (an
        upper bound of the quantisation step; ``inf`` while none was seen).
        See :func:`channel_status`.
    last_x
        (R, C) value of each rotor's last sample (to join blocks).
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
    x_min: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    x_max: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    x_step: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    last_x: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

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
            x_min=np.full((r, c), np.inf),
            x_max=np.full((r, c), -np.inf),
            x_step=np.full((r, c), np.inf),
            last_x=np.full((r, c), np.nan),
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
        vv = valid[:, None]
        self.x_min = np.where(vv, np.minimum(self.x_min, xz), self.x_min)
        self.x_max = np.where(vv, np.maximum(self.x_max, xz), self.x_max)
        with np.errstate(invalid="ignore"):
            d = np.abs(xz - self.last_x)
            tol = _STEP_RTOL * np.maximum(np.abs(xz), np.abs(self.last_x))
            step = np.where(vv & (d > tol), d, np.inf)
        self.x_step = np.minimum(self.x_step, step)
        self.last_x = np.where(vv, xz, self.last_x)

    def add_esc_block(
        self,
        t_s: FloatArray,
        x: FloatArray,
        valid: npt.NDArray[np.bool_],
        config: DiagnosisConfig,
    ) -> None:
        """Accumulate a time-ordered block of samples that all lie in this window.

        Same sums as calling :meth:`add_esc` per sample, computed with the
        batch path's matrix products (what the streaming accumulator uses).
        """
        if t_s.size == 0:
            return
        xz = np.where(valid[:, :, None], x, 0.0)[None]
        g, b, q, n, first, last, gap, lo, hi, step, x_first, x_last = _esc_block(
            t_s, xz, valid.astype(float)[None], valid[None], self._centre_s, config
        )
        self.gram += g[0]
        self.xty += b[0]
        self.xtx += q[0]
        self.count += n[0].astype(np.int64)
        with np.errstate(invalid="ignore"):
            joint = np.where(
                np.isfinite(self.last_s) & np.isfinite(first[0]), first[0] - self.last_s, 0.0
            )
        self.max_gap_s = np.maximum(self.max_gap_s, np.maximum(gap[0], joint))
        self.first_s = np.minimum(self.first_s, first[0])
        self.last_s = np.maximum(self.last_s, last[0])
        self.x_min = np.minimum(self.x_min, lo[0])
        self.x_max = np.maximum(self.x_max, hi[0])
        with np.errstate(invalid="ignore"):
            d = np.abs(x_first[0] - self.last_x)
            tol = _STEP_RTOL * np.maximum(np.abs(x_first[0]), np.abs(self.last_x))
            joint = np.where(d > tol, d, np.inf)
        self.x_step = np.minimum(self.x_step, np.minimum(step[0], joint))
        self.last_x = np.where(np.isfinite(x_last[0]), x_last[0], self.last_x)

    def add_reference_block(self, t_s: FloatArray, r: FloatArray, config: DiagnosisConfig) -> None:
        """Accumulate a time-ordered block of reference samples inside this window."""
        if t_s.size == 0:
            return
        ones = np.ones((1, t_s.size), dtype=bool)
        g, b, q, n, first, last, gap = _ref_block(
            t_s, r[None], ones.astype(float), ones, self._centre_s, config
        )
        self.ref_gram += g[0]
        self.ref_xty += b[0]
        self.ref_xtx += float(q[0])
        if math.isfinite(self.ref_last_s):
            self.ref_max_gap_s = max(self.ref_max_gap_s, float(first[0]) - self.ref_last_s)
        self.ref_max_gap_s = max(self.ref_max_gap_s, float(gap[0]))
        self.ref_count += int(n[0])
        self.ref_first_s = min(self.ref_first_s, float(first[0]))
        self.ref_last_s = max(self.ref_last_s, float(last[0]))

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


@dataclass(frozen=True)
class WindowBatch:
    """The sums of W windows for V sessions, stacked (what :func:`solve_windows` takes).

    Shapes: ``index``/``start_s`` (W,); ``gram`` (V, W, R, P, P); ``xty``
    (V, W, R, P, C); ``xtx`` (V, W, R, C); ``count``, ``first_s``, ``last_s``,
    ``max_gap_s`` (V, W, R); ``ref_gram`` (V, W, P, P); ``ref_xty`` (V, W, P);
    ``ref_xtx``, ``ref_count``, ``ref_first_s``, ``ref_last_s``,
    ``ref_max_gap_s`` (V, W); ``x_min``, ``x_max``, ``x_step`` (V, W, R, C)
    (see :class:`WindowSums`).
    """

    index: npt.NDArray[np.int64]
    start_s: FloatArray
    gram: FloatArray
    xty: FloatArray
    xtx: FloatArray
    count: npt.NDArray[np.int64]
    first_s: FloatArray
    last_s: FloatArray
    max_gap_s: FloatArray
    ref_gram: FloatArray
    ref_xty: FloatArray
    ref_xtx: FloatArray
    ref_count: npt.NDArray[np.int64]
    ref_first_s: FloatArray
    ref_last_s: FloatArray
    ref_max_gap_s: FloatArray
    x_min: FloatArray
    x_max: FloatArray
    x_step: FloatArray


def stack_windows(windows: Sequence[WindowSums], config: DiagnosisConfig) -> WindowBatch:
    """One session's streaming windows as a :class:`WindowBatch` (V = 1)."""
    ws = sorted(windows, key=lambda w: w.index)
    if not ws:
        e = np.zeros(0)
        return accumulate_batch(
            e,
            np.zeros((1, 0, config.n_rotors, len(CHANNELS))),
            np.zeros((1, 0, config.n_rotors), dtype=bool),
            e,
            np.zeros((1, 0)),
            np.zeros((1, 0), dtype=bool),
            config,
        )

    def st(name: str) -> FloatArray:
        return np.stack([np.asarray(getattr(w, name), dtype=float) for w in ws])[None]

    return WindowBatch(
        index=np.array([w.index for w in ws], dtype=np.int64),
        start_s=np.array([w.start_s for w in ws], dtype=float),
        gram=st("gram"),
        xty=st("xty"),
        xtx=st("xtx"),
        count=st("count").astype(np.int64),
        first_s=st("first_s"),
        last_s=st("last_s"),
        max_gap_s=st("max_gap_s"),
        ref_gram=st("ref_gram"),
        ref_xty=st("ref_xty"),
        ref_xtx=st("ref_xtx"),
        ref_count=st("ref_count").astype(np.int64),
        ref_first_s=st("ref_first_s"),
        ref_last_s=st("ref_last_s"),
        ref_max_gap_s=st("ref_max_gap_s"),
        x_min=st("x_min"),
        x_max=st("x_max"),
        x_step=st("x_step"),
    )


def _levels_and_steps(
    xz: FloatArray, vw: npt.NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per (V, R, C): min, max, smallest non-zero consecutive difference, first and last value.

    ``xz`` (V, n, R, C) values (anything where invalid), ``vw`` (V, n, R) mask.
    Consecutive means consecutive *valid* samples of that rotor.
    """
    v_n, n, r_n, c_n = xz.shape
    if n and vw.all():
        return _levels_and_steps_all_valid(xz)
    m = vw[..., None]
    lo = np.where(m, xz, np.inf).min(axis=1) if n else np.full((v_n, r_n, c_n), np.inf)
    hi = np.where(m, xz, -np.inf).max(axis=1) if n else np.full((v_n, r_n, c_n), -np.inf)
    if n == 0:
        nan = np.full((v_n, r_n, c_n), np.nan)
        return lo, hi, np.full((v_n, r_n, c_n), np.inf), nan, nan
    idx = np.arange(n).reshape(1, n, 1)
    prev = np.maximum.accumulate(np.where(vw, idx, -1), axis=1)
    before = np.concatenate([np.full((v_n, 1, r_n), -1), prev[:, :-1]], axis=1)
    x_prev = np.take_along_axis(xz, np.maximum(before, 0)[..., None], axis=1)
    with np.errstate(invalid="ignore"):
        d = np.abs(xz - x_prev)
        tol = _STEP_RTOL * np.maximum(np.abs(xz), np.abs(x_prev))
        use = m & (before >= 0)[..., None] & (d > tol)
    step = np.where(use, d, np.inf).min(axis=1)
    any_valid = np.asarray(vw.any(axis=1), dtype=bool)
    first_i = np.argmax(vw, axis=1)
    last_i = np.maximum(prev[:, -1], 0)
    x_first = np.take_along_axis(xz, first_i[:, None, :, None], axis=1)[:, 0]
    x_last = np.take_along_axis(xz, last_i[:, None, :, None], axis=1)[:, 0]
    x_first = np.where(any_valid[..., None], x_first, np.nan)
    x_last = np.where(any_valid[..., None], x_last, np.nan)
    return lo, hi, step, x_first, x_last


def _levels_and_steps_all_valid(
    xz: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_levels_and_steps` when every sample is valid (the campaign's common case).

    Consecutive valid samples are then consecutive samples: the same values,
    without the masks and the gather of each sample's predecessor.
    """
    v_n, n, r_n, c_n = xz.shape
    lo = xz.min(axis=1)
    hi = xz.max(axis=1)
    if n > 1:
        cur, prev = xz[:, 1:], xz[:, :-1]
        with np.errstate(invalid="ignore"):
            d = np.abs(cur - prev)
            mag = np.abs(xz)
            tol = _STEP_RTOL * np.maximum(mag[:, 1:], mag[:, :-1])
            step = np.where(d > tol, d, np.inf).min(axis=1)
    else:
        step = np.full((v_n, r_n, c_n), np.inf)
    return lo, hi, step, xz[:, 0].copy(), xz[:, -1].copy()


def _span_and_gaps(
    t_s: FloatArray, mask: npt.NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """First and last valid time and largest hole, along axis 1 of ``mask`` (V, n, ...)."""
    if t_s.size and mask.all():
        # Nothing lost (the campaign's common case): the span and the holes
        # are those of the time grid itself.
        rest = mask.shape[:1] + mask.shape[2:]
        grid_gap = float(np.max(np.diff(t_s))) if t_s.size > 1 else 0.0
        return np.full(rest, t_s[0]), np.full(rest, t_s[-1]), np.full(rest, grid_gap)
    shape = (1, t_s.size) + (1,) * (mask.ndim - 2)
    tt = t_s.reshape(shape)
    first = np.where(mask, tt, np.inf).min(axis=1)
    prev = np.maximum.accumulate(np.where(mask, tt, -np.inf), axis=1)
    last = prev[:, -1]
    # Hole before each valid sample = its time minus the last valid time before it.
    before = np.concatenate([np.full_like(prev[:, :1], -np.inf), prev[:, :-1]], axis=1)
    with np.errstate(invalid="ignore"):
        gap = np.where(mask & np.isfinite(before), tt - before, 0.0)
    return first, last, gap.max(axis=1) if gap.shape[1] else np.zeros_like(first)


def _esc_block(
    tw: FloatArray,
    xz: FloatArray,
    mf: FloatArray,
    vw: npt.NDArray[np.bool_],
    centre_s: float,
    config: DiagnosisConfig,
) -> tuple[FloatArray, ...]:
    """Sums of one block of ESC samples (all inside one window) for V sessions.

    ``tw`` (n,), ``xz`` (V, n, R, C) values zeroed where invalid, ``mf`` /
    ``vw`` (V, n, R) the mask as float / bool. Returns gram (V, R, P, P),
    xty (V, R, P, C), xtx (V, R, C), count, first, last, max gap (V, R),
    then min, max, step, first and last value (V, R, C) (:func:`_levels_and_steps`).
    """
    sums = _esc_sums(tw, xz, mf, vw, centre_s, config)
    return (*sums, *_levels_and_steps(xz, vw))


def _esc_sums(
    tw: FloatArray,
    xz: FloatArray,
    mf: FloatArray,
    vw: npt.NDArray[np.bool_],
    centre_s: float,
    config: DiagnosisConfig,
    xsq: FloatArray | None = None,
) -> tuple[FloatArray, ...]:
    """The first seven results of :func:`_esc_block` (the sums, counts and spans).

    ``xsq``: ``xz * xz`` when the caller has it (the same products).
    """
    v_n, n, r_n, c_n = xz.shape
    p_n = _n_regressors(config)
    phi = _regressors(tw - centre_s, config)
    # sum_n m phi_i phi_j, for every session and rotor, as one matmul.
    pp = (phi[:, :, None] * phi[:, None, :]).reshape(n, p_n * p_n)
    gram = (np.swapaxes(mf, 1, 2) @ pp).reshape(v_n, r_n, p_n, p_n)
    xr = xz.reshape(v_n, n, r_n * c_n)
    xty = (phi.T @ xr).reshape(v_n, p_n, r_n, c_n).transpose(0, 2, 1, 3)
    sq = xr * xr if xsq is None else xsq.reshape(v_n, n, r_n * c_n)
    xtx = np.sum(sq, axis=1).reshape(v_n, r_n, c_n)
    first, last, gaps = _span_and_gaps(tw, vw)
    return (gram, xty, xtx, vw.sum(axis=1), first, last, gaps)


def _window_levels_all_valid(
    xz: FloatArray, ranges: Sequence[tuple[int, int]]
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """Min, max and step (:func:`_levels_and_steps`) of ``xz[:, i0:i1]`` for every range.

    For a session whose samples are all valid, from reductions over the
    segments between consecutive range ends, computed once: the windows
    overlap by half, so each sample is reduced once instead of twice. A
    minimum over a union of segments is the minimum over its samples, and each
    consecutive difference is the one the window would compute, so the values
    are the same.
    """
    v_n, k_n, r_n, c_n = xz.shape
    cuts = np.unique(np.array([i for r in ranges for i in r if i < k_n], dtype=np.intp))
    seg_lo = np.minimum.reduceat(xz, cuts, axis=1)
    seg_hi = np.maximum.reduceat(xz, cuts, axis=1)
    # diff[:, i]: the step between samples i and i + 1 (inf where below rounding, and
    # after the last sample).
    diff = np.empty((v_n, k_n, r_n, c_n))
    diff[:, -1] = np.inf
    if k_n > 1:
        d = diff[:, :-1]
        with np.errstate(invalid="ignore"):
            np.subtract(xz[:, 1:], xz[:, :-1], out=d)
            np.abs(d, out=d)
            mag = np.abs(xz)
            tol = np.maximum(mag[:, 1:], mag[:, :-1], out=mag[:, 1:])
            tol *= _STEP_RTOL
            d[~(d > tol)] = np.inf
    # Steps inside each segment: its pairs less the one across its end.
    joints = cuts[1:] - 1
    across = diff[:, joints].copy()
    diff[:, joints] = np.inf
    seg_step = np.minimum.reduceat(diff, cuts, axis=1)
    diff[:, joints] = across
    pos = {int(c): j for j, c in enumerate(cuts)}
    out: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    for i0, i1 in ranges:
        ja, jb = pos[i0], pos.get(i1, cuts.size)
        step = seg_step[:, ja:jb].min(axis=1)
        if jb - ja > 1:  # the pairs across the segments' joints inside the range
            step = np.minimum(step, diff[:, cuts[ja + 1 : jb] - 1].min(axis=1))
        out.append((seg_lo[:, ja:jb].min(axis=1), seg_hi[:, ja:jb].max(axis=1), step))
    return out


def _ref_block(
    ta: FloatArray,
    rz: FloatArray,
    rm: FloatArray,
    va: npt.NDArray[np.bool_],
    centre_s: float,
    config: DiagnosisConfig,
) -> tuple[FloatArray, ...]:
    """Sums of one block of reference samples for V sessions (shapes as above, no R, C)."""
    p_n = _n_regressors(config)
    phi = _regressors(ta - centre_s, config)
    pp = (phi[:, :, None] * phi[:, None, :]).reshape(ta.size, p_n * p_n)
    first, last, gaps = _span_and_gaps(ta, va)
    return (
        (rm @ pp).reshape(-1, p_n, p_n),
        rz @ phi,
        np.sum(rz * rz, axis=1),
        va.sum(axis=1),
        first,
        last,
        gaps,
    )


def accumulate_batch(
    t_s: FloatArray,
    x: FloatArray,
    valid: npt.NDArray[np.bool_],
    act_t_s: FloatArray,
    reference: FloatArray,
    ref_valid: npt.NDArray[np.bool_],
    config: DiagnosisConfig,
) -> WindowBatch:
    """Normal-equation sums of every window touched by the data, for V sessions at once.

    Sessions share one time grid per stream (the campaign's batch records
    do; a single session trivially does) and differ in values and masks.

    Parameters
    ----------
    t_s
        (K,) ESC sample times, vehicle time [s], ascending, finite.
    x
        (V, K, R, C) channel values (see :data:`CHANNELS`); entries where
        ``valid`` is false are ignored.
    valid
        (V, K, R) rotor-sample mask (all channels finite).
    act_t_s
        (L,) actuator sample times, ascending, finite.
    reference, ref_valid
        (V, L) projected reference values and their mask.

    Returns
    -------
    WindowBatch
        Identical (to rounding) to what feeding each session's samples one by
        one through :meth:`WindowSums.add_esc` / :meth:`WindowSums.add_reference`
        and :func:`stack_windows` gives.
    """
    v_n, _, r_n, c_n = x.shape
    p_n = _n_regressors(config)
    spans = [t for t in (t_s[:1], t_s[-1:], act_t_s[:1], act_t_s[-1:]) if t.size]
    ks: list[int] = []
    if spans:
        t_lo = float(min(float(t[0]) for t in spans))
        t_hi = float(max(float(t[0]) for t in spans))
        k_lo = window_indices(t_lo, config).start
        k_hi = window_indices(t_hi, config).stop
        for k in range(k_lo, k_hi):
            lo, hi = k * config.step_s, k * config.step_s + config.window_s
            i0, i1 = np.searchsorted(t_s, [lo, hi])
            j0, j1 = np.searchsorted(act_t_s, [lo, hi])
            if i1 > i0 or j1 > j0:
                ks.append(k)
    w_n = len(ks)
    all_valid = bool(valid.all())
    # Nothing to zero when every sample is valid (x itself, not a copy of it).
    xz = x if all_valid else np.where(valid[..., None], x, 0.0)
    mf = valid.astype(float)
    rz = np.where(ref_valid, reference, 0.0)
    rm = ref_valid.astype(float)
    gram = np.zeros((v_n, w_n, r_n, p_n, p_n))
    xty = np.zeros((v_n, w_n, r_n, p_n, c_n))
    xtx = np.zeros((v_n, w_n, r_n, c_n))
    count = np.zeros((v_n, w_n, r_n), dtype=np.int64)
    first = np.full((v_n, w_n, r_n), np.inf)
    last = np.full((v_n, w_n, r_n), -np.inf)
    gaps = np.zeros((v_n, w_n, r_n))
    x_lo = np.full((v_n, w_n, r_n, c_n), np.inf)
    x_hi = np.full((v_n, w_n, r_n, c_n), -np.inf)
    x_step = np.full((v_n, w_n, r_n, c_n), np.inf)
    r_gram = np.zeros((v_n, w_n, p_n, p_n))
    r_xty = np.zeros((v_n, w_n, p_n))
    r_xtx = np.zeros((v_n, w_n))
    r_count = np.zeros((v_n, w_n), dtype=np.int64)
    r_first = np.full((v_n, w_n), np.inf)
    r_last = np.full((v_n, w_n), -np.inf)
    r_gaps = np.zeros((v_n, w_n))
    starts = np.array([k * config.step_s for k in ks], dtype=float)
    esc_ranges = [
        (int(i0), int(i1))
        for i0, i1 in (np.searchsorted(t_s, [lo, lo + config.window_s]) for lo in starts)
    ]
    # Every sample valid (the campaign's common case): the levels and steps from
    # per-segment reductions shared by overlapping windows, the squares once.
    shared = all_valid and t_s.size > 0
    covered = [r for r in esc_ranges if r[1] > r[0]]
    levels = iter(_window_levels_all_valid(xz, covered) if shared and covered else ())
    xsq = xz * xz if shared else None
    for w in range(w_n):
        lo = starts[w]
        centre = lo + 0.5 * config.window_s
        i0, i1 = esc_ranges[w]
        if i1 > i0 and shared:
            (
                gram[:, w],
                xty[:, w],
                xtx[:, w],
                count[:, w],
                first[:, w],
                last[:, w],
                gaps[:, w],
            ) = _esc_sums(
                t_s[i0:i1],
                xz[:, i0:i1],
                mf[:, i0:i1],
                valid[:, i0:i1],
                centre,
                config,
                None if xsq is None else xsq[:, i0:i1],
            )
            x_lo[:, w], x_hi[:, w], x_step[:, w] = next(levels)
        elif i1 > i0:
            (
                gram[:, w],
                xty[:, w],
                xtx[:, w],
                count[:, w],
                first[:, w],
                last[:, w],
                gaps[:, w],
                x_lo[:, w],
                x_hi[:, w],
                x_step[:, w],
                _,
                _,
            ) = _esc_block(t_s[i0:i1], xz[:, i0:i1], mf[:, i0:i1], valid[:, i0:i1], centre, config)
        j0, j1 = np.searchsorted(act_t_s, [lo, lo + config.window_s])
        if j1 > j0:
            (
                r_gram[:, w],
                r_xty[:, w],
                r_xtx[:, w],
                r_count[:, w],
                r_first[:, w],
                r_last[:, w],
                r_gaps[:, w],
            ) = _ref_block(
                act_t_s[j0:j1], rz[:, j0:j1], rm[:, j0:j1], ref_valid[:, j0:j1], centre, config
            )
    return WindowBatch(
        index=np.array(ks, dtype=np.int64),
        start_s=starts,
        gram=gram,
        xty=xty,
        xtx=xtx,
        count=count,
        first_s=first,
        last_s=last,
        max_gap_s=gaps,
        ref_gram=r_gram,
        ref_xty=r_xty,
        ref_xtx=r_xtx,
        ref_count=r_count,
        ref_first_s=r_first,
        ref_last_s=r_last,
        ref_max_gap_s=r_gaps,
        x_min=x_lo,
        x_max=x_hi,
        x_step=x_step,
    )


@dataclass(frozen=True)
class WindowEstimates:
    """Lock-in output of W windows of V sessions.

    Attributes
    ----------
    index, start_s
        (W,) window grid indices and start times (vehicle time).
    amplitude
        (V, W, R, C) response amplitude at ``f_e`` per rotor and channel, in
        the channel's unit (rpm, A, W, V).
    phase_rad
        (V, W, R, C) response phase relative to the rotor's own excitation
        (reference phase plus pi for rotors with a negative pattern entry),
        wrapped to (-pi, pi].
    mean
        (V, W, R, C) fitted offset at the window centre (the steady level).
    trend
        (V, W, R, C) fitted change across the window (0 if ``trend_order = 0``).
    snr
        (V, W, R, C) amplitude over its standard error.
    ref_amplitude, ref_snr
        (V, W) the reference's amplitude (normalised command) and SNR.
    valid
        (V, W) whether the window may enter the session statistics.
    reasons
        ``reasons[v][w]``: why not, if not (``None`` when valid).
    channel_code, response_snr
        (V, W, R, C) :func:`channel_status` of every channel (speed at
        ``min_snr``, the others at ``min_response_snr``) and its effective SNR.
    level_min, step
        (V, W, R, C) the raw samples' smallest value and quantisation step
        bound (for the refusal messages).
    count, first_s, last_s
        (V, W, R) samples per rotor and their time span (measured rates).
    """

    index: npt.NDArray[np.int64]
    start_s: FloatArray
    amplitude: FloatArray
    phase_rad: FloatArray
    mean: FloatArray
    trend: FloatArray
    snr: FloatArray
    ref_amplitude: FloatArray
    ref_snr: FloatArray
    valid: npt.NDArray[np.bool_]
    reasons: tuple[tuple[str | None, ...], ...]
    channel_code: npt.NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, np.int8))
    response_snr: FloatArray = field(default_factory=lambda: np.zeros(0))
    level_min: FloatArray = field(default_factory=lambda: np.zeros(0))
    step: FloatArray = field(default_factory=lambda: np.zeros(0))
    count: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    first_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    last_s: FloatArray = field(default_factory=lambda: np.zeros(0))


def _fit(
    gram: FloatArray, xty: FloatArray, xtx: FloatArray, n: npt.NDArray[np.int64]
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_], FloatArray]:
    """Solve a batch of least-squares fits from their sums.

    Parameters
    ----------
    gram, xty, xtx, n
        (B, P, P), (B, P, C), (B, C), (B,): the sums of B independent fits.

    Returns
    -------
    beta, se, ok, sigma
        Coefficients (B, P, C), the amplitude standard error (B, C),
        whether each fit was solvable (enough samples, well conditioned),
        and the residual standard deviation (B, C); entries of unsolvable
        fits are NaN.
    """
    b, p, _ = gram.shape
    finite = np.all(np.isfinite(gram.reshape(b, p * p)), axis=1) & (n > p)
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
    sigma = np.where(ok[:, None], np.sqrt(var), np.nan)
    return beta, se, ok, sigma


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

    Examples
    --------
    A 30 rpm response at 5 Hz on 400 randomly timed samples of a 2 s window:

    >>> import numpy as np
    >>> from companion.diagnosis import DiagnosisConfig
    >>> t = np.sort(np.random.default_rng(0).uniform(0.0, 2.0, 400))
    >>> x = 4500 + 30 * np.sin(2 * np.pi * 5.0 * (t - 1.0) + 0.5)
    >>> fit = lockin_fit(t, x, DiagnosisConfig(), centre_s=1.0)
    >>> round(fit.amplitude, 6), round(fit.phase_rad, 6), round(fit.offset, 6), fit.n
    (30.0, 0.5, 4500.0, 400)
    """
    t = np.asarray(t_s, dtype=float)
    xv = np.asarray(x, dtype=float)
    phi = _regressors(t - centre_s, config)
    beta3, se2, ok, _ = _fit(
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


#: Why a window at an end of the session is not used: it reaches past the data.
WINDOW_PAST_DATA = "window reaches past the session's data (end of the measuring interval)"

#: :func:`channel_status` codes.
CHANNEL_OK, CHANNEL_CONSTANT, CHANNEL_BELOW_STEP, CHANNEL_NO_RESPONSE = range(4)

#: Worst-case amplitude error of an undithered quantiser, in steps: the
#: error ``e`` of each sample is within ``+-q/2``, and its projection on a
#: unit sinusoid, ``(2/n) sum e sin``, is at most ``(2/n)(q/2) sum |sin| = (2/pi) q``.
_UNDITHERED_ERROR_STEPS = 2.0 / math.pi


def channel_status(
    amplitude: FloatArray,
    amplitude_se: FloatArray,
    residual_std: FloatArray,
    x_min: FloatArray,
    x_max: FloatArray,
    x_step: FloatArray,
    min_snr: float,
) -> tuple[npt.NDArray[np.int8], FloatArray]:
    """Whether a channel's window carries a response, decided from its own samples.

    Parameters
    ----------
    amplitude, amplitude_se, residual_std
        The lock-in fit's amplitude ``A``, its standard error and the residual
        standard deviation ``s`` (any common shape).
    x_min, x_max, x_step
        The raw samples' smallest and largest value and the smallest non-zero
        difference between consecutive samples (an upper bound of the
        quantisation step ``q``; ``inf`` when the values never changed).
    min_snr
        Detection threshold on ``A / se_eff``.

    Returns
    -------
    code, snr
        :data:`CHANNEL_OK`, :data:`CHANNEL_CONSTANT` (every sample equal:
        a stuck or faked sensor), :data:`CHANNEL_BELOW_STEP` (the quantiser
        is not dithered by noise and the response is within the worst-case
        quantisation error) or :data:`CHANNEL_NO_RESPONSE` (the response does
        not rise above its noise); and the effective SNR ``A / se_eff``.

    Notes
    -----
    Three tests, none with a tuned constant:

    1. *Constant.* ``max == min`` exactly. A channel that never changes in a
       window has no response, whatever the fit says: on exactly constant
       data the fit's amplitude and its residual are floating-point rounding
       (about ``1e-16`` of the level), so their ratio is meaningless. This
       is ArduPilot SITL's ESC current (0.8 A on every motor) and a stuck
       sensor.
    2. *Quantisation.* A quantiser is transparent, i.e. its error is additive,
       uniform (variance ``q^2 / 12``) and independent of the signal, when the
       input is dithered: for Gaussian noise of std ``sigma`` the deviations
       from that model fall as ``exp(-2 pi^2 sigma^2 / q^2)`` [2]_, 0.7 % at
       ``sigma = q / 2`` and negligible above. The fit's residual ``s``
       contains the noise and the quantisation error, so ``s >= q / 2`` is
       taken as dithered: the quantisation error is then part of the noise
       and already inside ``se``. Below it the error is deterministic and
       bounded by ``(2/pi) q`` in amplitude (:data:`_UNDITHERED_ERROR_STEPS`),
       which is added in quadrature to ``se``: a 0.02 A response on a 1 A
       quantiser cannot pass, while a 280 rpm response on 19 rpm steps
       (ArduPilot SITL's rpm) does.
    3. *Detection.* ``A / se_eff >= min_snr``. With no response ``X, Y`` are
       zero-mean Gaussian with standard error ``se`` each, so ``A / se`` is
       Rayleigh distributed and exceeds ``k`` with probability
       ``exp(-k^2 / 2)`` [1]_ (1.1 % for ``k = 3``).

    References
    ----------
    .. [1] S. M. Kay, *Fundamentals of Statistical Signal Processing:
       Detection Theory*, Prentice Hall, 1998, section 7.6 (sinusoid of
       unknown amplitude and phase: the Rayleigh/Rician statistic).
    .. [2] B. Widrow and I. Kollar, *Quantization Noise*, Cambridge University
       Press, 2008, chapters 4-5 and 11 (quantising theorems; Gaussian input).
    """
    amp = np.asarray(amplitude, dtype=float)
    with np.errstate(invalid="ignore"):
        constant = ~(np.asarray(x_max) > np.asarray(x_min))
        step = np.asarray(x_step, dtype=float)
        dithered = ~np.isfinite(step) | (np.asarray(residual_std) >= 0.5 * step)
        se_q = np.where(dithered, 0.0, _UNDITHERED_ERROR_STEPS * step)
        se_eff = np.hypot(np.asarray(amplitude_se, dtype=float), se_q)
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = np.where(se_eff > 0, amp / se_eff, np.where(amp > 0, np.inf, 0.0))
    detected = snr >= min_snr
    code = np.full(amp.shape, CHANNEL_OK, dtype=np.int8)
    code[~detected & dithered] = CHANNEL_NO_RESPONSE
    code[~detected & ~dithered] = CHANNEL_BELOW_STEP
    code[constant] = CHANNEL_CONSTANT
    return code, np.where(constant, 0.0, snr)


def _rotor_messages(config: DiagnosisConfig) -> tuple[str, ...]:
    """Rotor checks of a window, in priority order (fixed text: reasons are counted)."""
    spp = config.min_samples_per_period
    return (
        f"too few samples per excitation period (needs {spp:g} per period,"
        f" {spp * config.excitation_freq_hz:g} Hz at {config.excitation_freq_hz:g} Hz)",
        "telemetry gap",
        "singular fit",
        "rotor stopped or speed invalid",
        "rpm stuck (constant in the window)",
        "rpm quantised coarser than its response (below one step)",
        "speed response below SNR limit",
        "not steady (speed trend)",
    )


def solve_windows(batch: WindowBatch, config: DiagnosisConfig) -> WindowEstimates:
    """Amplitudes, phases and validity of every window of every session."""
    v_n, w_n, r_n, p_n, c_n = batch.xty.shape
    gap_limit = config.max_gap_s
    end_s = batch.start_s + config.window_s
    start_b = batch.start_s[None, :]
    end_b = end_s[None, :]

    # Reference first: without the applied excitation there is nothing to lock on.
    beta_r, se_r, ok_r, _ = _fit(
        batch.ref_gram.reshape(-1, p_n, p_n),
        batch.ref_xty.reshape(-1, p_n, 1),
        batch.ref_xtx.reshape(-1, 1),
        batch.ref_count.reshape(-1),
    )
    beta_r = beta_r.reshape(v_n, w_n, p_n)
    ref_amp = np.hypot(beta_r[..., 0], beta_r[..., 1])
    ref_phase = np.arctan2(beta_r[..., 1], beta_r[..., 0])
    se0 = se_r.reshape(v_n, w_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref_snr = np.where(se0 > 0, ref_amp / se0, np.inf)
    # The windows overlap by half, so the two at each end of the measuring interval
    # reach past the session's data: they were never covered, and the first check
    # they fail must say so, not report a hole in the reference (which is what it
    # said, and read as lost SERVO_OUTPUT_RAW on ArduPilot).
    if w_n:
        with np.errstate(invalid="ignore"):
            span_lo = np.minimum(batch.ref_first_s.min(axis=1), batch.first_s.min(axis=(1, 2)))
            span_hi = np.maximum(batch.ref_last_s.max(axis=1), batch.last_s.max(axis=(1, 2)))
        edge = (start_b < span_lo[:, None] - gap_limit) | (end_b > span_hi[:, None] + gap_limit)
    else:
        edge = np.zeros((v_n, 0), dtype=bool)
    ref_checks = (
        (WINDOW_PAST_DATA, edge),
        ("no actuator reference", batch.ref_count == 0),
        (
            "actuator reference has gaps",
            (batch.ref_first_s - start_b > gap_limit)
            | (end_b - batch.ref_last_s > gap_limit)
            | (batch.ref_max_gap_s > gap_limit),
        ),
        ("actuator reference unusable", ~ok_r.reshape(v_n, w_n)),
        (
            "excitation not applied (reference amplitude too small)",
            ~(ref_amp >= config.min_reference_amplitude),
        ),
        ("excitation not coherent at f_e (reference SNR too low)", ~(ref_snr >= config.min_snr)),
    )

    beta, se, ok, sigma = _fit(
        batch.gram.reshape(-1, p_n, p_n),
        batch.xty.reshape(-1, p_n, c_n),
        batch.xtx.reshape(-1, c_n),
        batch.count.reshape(-1),
    )
    beta = beta.reshape(v_n, w_n, r_n, p_n, c_n)
    se = se.reshape(v_n, w_n, r_n, c_n)
    ok = ok.reshape(v_n, w_n, r_n)
    amp = np.hypot(beta[..., 0, :], beta[..., 1, :])
    pattern = np.asarray(config.excitation_pattern, dtype=float)
    own = np.where(pattern >= 0, 0.0, math.pi)[None, None, :, None]
    phase = _wrap(np.arctan2(beta[..., 1, :], beta[..., 0, :]) - ref_phase[..., None, None] - own)
    mean = beta[..., 2, :]
    trend = beta[..., 3, :] if config.trend_order >= 1 else np.zeros_like(mean)
    sigma = sigma.reshape(v_n, w_n, r_n, c_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = np.where(se > 0, amp / se, np.inf)
    # Speed: the denominator of every score, held to the accuracy gate
    # (min_snr); current and power: refused per channel, not per window, at
    # the detection threshold (features_from_windows decides per session).
    code_w, snr_w = channel_status(
        amp[..., SPEED],
        se[..., SPEED],
        sigma[..., SPEED],
        batch.x_min[..., SPEED],
        batch.x_max[..., SPEED],
        batch.x_step[..., SPEED],
        config.min_snr,
    )
    code, response_snr = channel_status(
        amp, se, sigma, batch.x_min, batch.x_max, batch.x_step, config.min_response_snr
    )
    code[..., SPEED] = code_w
    response_snr[..., SPEED] = snr_w
    sb = start_b[..., None]
    eb = end_b[..., None]
    rotor_fail = (
        batch.count < config.min_samples_per_window,
        (batch.first_s - sb > gap_limit)
        | (eb - batch.last_s > gap_limit)
        | (batch.max_gap_s > gap_limit),
        ~ok,
        ~(mean[..., SPEED] >= config.min_speed_rpm),
        code_w == CHANNEL_CONSTANT,
        code_w == CHANNEL_BELOW_STEP,
        ~(snr_w >= config.min_snr),
        ~(np.abs(trend[..., SPEED]) <= config.max_trend_frac * mean[..., SPEED]),
    )
    bad_ref = np.zeros((v_n, w_n), dtype=bool)
    for _, fail in ref_checks:
        bad_ref |= fail
    bad_rotor = np.zeros((v_n, w_n, r_n), dtype=bool)
    for fail in rotor_fail:
        bad_rotor |= fail
    valid = ~bad_ref & ~np.any(bad_rotor, axis=-1)
    messages = _rotor_messages(config)
    reasons: list[tuple[str | None, ...]] = []
    for v in range(v_n):
        row: list[str | None] = []
        for w in range(w_n):
            if valid[v, w]:
                row.append(None)
                continue
            msg = next((m for m, fail in ref_checks if fail[v, w]), None)
            if msg is None:
                for m, fail in zip(messages, rotor_fail, strict=True):
                    hit = np.flatnonzero(fail[v, w])
                    if hit.size:
                        msg = f"rotor {int(hit[0]) + 1}: {m}"
                        break
            row.append(msg)
        reasons.append(tuple(row))
    return WindowEstimates(
        index=batch.index,
        start_s=batch.start_s,
        amplitude=amp,
        phase_rad=phase,
        mean=mean,
        trend=trend,
        snr=snr,
        ref_amplitude=ref_amp,
        ref_snr=ref_snr,
        valid=valid,
        reasons=tuple(reasons),
        channel_code=code,
        response_snr=response_snr,
        level_min=batch.x_min,
        step=batch.x_step,
        count=batch.count,
        first_s=batch.first_s,
        last_s=batch.last_s,
    )
