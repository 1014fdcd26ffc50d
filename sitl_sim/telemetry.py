"""What the ESCs would report: noise presets and the slow common-mode drift.

docs/METHOD.md, "Noise presets", defines three presets:

``none``
    Exact telemetry.
``paper``
    The paper's 'MED' level: additive white noise whose std is 2 % of each
    signal's own std, plus the common-mode drift. The batch campaign applies it
    post hoc to the recorded signals, as the paper did. A live vehicle cannot
    know a signal's std in advance; it uses the std measured over the trailing
    :data:`PAPER_LIVE_WINDOW_S` of the same vehicle's true signal (an
    exponentially weighted estimate: the "short reference hover").
``realistic``
    What ESC telemetry looks like: rpm rounded to whole rpm with white noise of
    20 rpm, current noise 0.25 A, voltage noise 0.05 V, plus the drift.

The drift is multiplicative and common to all rotors (one process per channel:
speed, current, voltage):

    d[k] = alpha d[k-1] + (1 - alpha) e[k],  alpha = exp(-2 pi f_c / f_s)

normalised to unit stationary std and scaled to :class:`DriftSpec`'s fractions.
Normalising the recursion gives ``d[k] = alpha d[k-1] + sqrt(1 - alpha^2) e[k]``,
the exact discretisation of an Ornstein-Uhlenbeck process, which is what lets the
live path advance it over uneven sample intervals.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from sitl_sim.physics.layout import COMPILED, jit

if TYPE_CHECKING:
    from sitl_sim.batch import BatchRecord

__all__ = [
    "DRAW_BLOCK_REPORTS",
    "NOISE_PRESETS",
    "PAPER_LIVE_WINDOW_S",
    "PAPER_NOISE_FRAC",
    "DriftSpec",
    "LiveEscNoise",
    "RealisticNoise",
    "apply_noise",
    "drift_series",
    "time_std",
    "warm_up_noise",
]

NOISE_PRESETS = ("none", "paper", "realistic")

#: The paper's 'MED' white-noise level, as a fraction of each signal's std.
PAPER_NOISE_FRAC = 0.02
#: Trailing window over which a live vehicle measures a signal's std for ``paper``.
PAPER_LIVE_WINDOW_S = 2.0
#: Reports whose noise :class:`LiveEscNoise` draws from the generator at once (about
#: a second of 250 Hz telemetry; 15 values each for four rotors).
DRAW_BLOCK_REPORTS = 256


@dataclass(frozen=True)
class DriftSpec:
    """Slow multiplicative drift common to all rotors (docs/METHOD.md, "Test campaign")."""

    #: Corner frequency [Hz]: a 100 s correlation time, quasi-static over a 2 s window.
    cutoff_hz: float = 0.01
    #: Stationary std of the bus-voltage factor (about 2 %).
    voltage_frac: float = 0.02
    #: ... of the speed factor (1-1.5 %).
    speed_frac: float = 0.01
    #: ... of the current factor (1-1.5 %).
    current_frac: float = 0.015


@dataclass(frozen=True)
class RealisticNoise:
    """White noise of real ESC telemetry (docs/METHOD.md, "Noise presets")."""

    rpm_std: float = 20.0
    rpm_quantum: float = 1.0
    current_std_a: float = 0.25
    voltage_std_v: float = 0.05


def _check_preset(preset: str) -> None:
    if preset not in NOISE_PRESETS:
        raise ValueError(
            f"unknown noise preset {preset!r}; choose one of {', '.join(NOISE_PRESETS)}"
        )


def drift_series(
    shape: tuple[int, ...], fs_hz: float, rng: np.random.Generator, cutoff_hz: float
) -> NDArray[np.float64]:
    """Unit-std drift processes along the last axis of ``shape`` (stationary from the start).

    Notes
    -----
    The recursion ``d[k] = g e[k] + alpha d[k-1]`` runs over time with every
    process at once (one vector operation per sample): the same arithmetic, in
    the same order, as ``scipy.signal.lfilter([g], [1, -alpha], ...)`` (direct
    form II transposed), so the draws are bit-identical to the filter's, without
    importing scipy.signal (over a second of CPU in every campaign worker).
    """
    alpha = math.exp(-2.0 * math.pi * cutoff_hz / fs_hz)
    e = rng.standard_normal(shape)
    gain = math.sqrt(1.0 - alpha * alpha)
    if e.size == 0:
        return e
    if COMPILED:
        rows = e.reshape(-1, shape[-1])
        d = np.empty(rows.shape)
        _ou_rows(rows, gain, alpha, d)
        return d.reshape(shape)
    return _ou_rows_numpy(e, gain, alpha)


@jit
def _ou_rows(e: NDArray[np.float64], gain: float, alpha: float, out: NDArray[np.float64]) -> None:
    """The drift recursion along each row of ``e`` (innovations) into ``out``, compiled.

    ``out[j, k] = e[j, k] gain + out[j, k-1] alpha`` with ``out[j, 0] = e[j, 0]``: the
    two roundings of :func:`_ou_rows_numpy` in the same order (numba contracts no
    multiply-add without fastmath), so the series are the same bits.
    """
    for j in range(e.shape[0]):
        prev = e[j, 0]
        out[j, 0] = prev
        for k in range(1, e.shape[1]):
            prev = e[j, k] * gain + prev * alpha
            out[j, k] = prev


def _ou_rows_numpy(e: NDArray[np.float64], gain: float, alpha: float) -> NDArray[np.float64]:
    """The drift recursion along the last axis of ``e``, one vector operation per sample."""
    shape = e.shape
    lanes = e.reshape(-1, shape[-1]).T  # (time, processes) view
    x = np.multiply(lanes, gain, order="C")  # time-major rows: each step reads one contiguous row
    out = np.empty(x.shape)
    out[0] = lanes[0]  # start in the stationary distribution: d[0] ~ N(0, 1)
    for k in range(1, x.shape[0]):
        np.multiply(out[k - 1], alpha, out=out[k])
        np.add(x[k], out[k], out=out[k])
    return np.ascontiguousarray(out.T).reshape(shape)


def time_std(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x.std(axis=1, keepdims=True)`` of a (vehicles, samples, rotors) record block.

    Compiled, it is one pass for the mean and one for the squares, with numpy's
    sums in numpy's order (a reduction over a middle axis adds the rows one after
    the other), so the same bits in a tenth of the time: numpy's strided reduction
    and its full-size temporaries were a third of the paper preset's noise.
    """
    if not COMPILED or x.ndim != 3:
        std: NDArray[np.float64] = x.std(axis=1, keepdims=True)
        return std
    out = np.empty((x.shape[0], 1, x.shape[2]))
    _time_std_into(np.ascontiguousarray(x), out)
    return out


@jit
def _time_std_into(x: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """:func:`time_std` compiled: per vehicle, the mean over samples, then the squares."""
    n_t = x.shape[1]
    n_r = x.shape[2]
    acc = np.empty(n_r)
    for v in range(x.shape[0]):
        acc[:] = x[v, 0, :]
        for t in range(1, n_t):
            for r in range(n_r):
                acc[r] += x[v, t, r]
        for r in range(n_r):
            acc[r] = acc[r] / n_t
        for r in range(n_r):
            dev = x[v, 0, r] - acc[r]
            out[v, 0, r] = dev * dev
        for t in range(1, n_t):
            for r in range(n_r):
                dev = x[v, t, r] - acc[r]
                out[v, 0, r] += dev * dev
        for r in range(n_r):
            out[v, 0, r] = math.sqrt(out[v, 0, r] / n_t)


def warm_up_noise() -> None:
    """Compile (or load from the cache) the noise's compiled parts now (see ``warm_up``)."""
    time_std(np.zeros((1, 2, 1)))
    drift_series((1, 2), 200.0, np.random.default_rng(0), 0.01)


def apply_noise(
    record: BatchRecord,
    preset: str,
    rng: np.random.Generator,
    drift: DriftSpec | None = None,
    realistic: RealisticNoise | None = None,
) -> BatchRecord:
    """Apply a noise preset to a noise-free batch record, post hoc, per vehicle.

    Speed noise is applied in rpm (what ESC telemetry carries) and converted
    back. Each vehicle gets its own drift realisation; the drift is common to
    its rotors. Commands (ACTUATOR_OUTPUT_STATUS) are exact: the autopilot knows
    what it applied.
    """
    _check_preset(preset)
    if preset == "none":
        return record
    drift = drift or DriftSpec()
    realistic = realistic or RealisticNoise()
    n_veh, n_samp, _ = record.omega_rad_s.shape
    fs = 1.0 / float(np.median(np.diff(record.t_s))) if n_samp > 1 else 1.0
    d = drift_series((3, n_veh, n_samp), fs, rng, drift.cutoff_hz)
    fw = (1.0 + drift.speed_frac * d[0])[:, :, None]
    fi = (1.0 + drift.current_frac * d[1])[:, :, None]
    fv = (1.0 + drift.voltage_frac * d[2])[:, :, None]
    to_rpm = 60.0 / (2.0 * math.pi)
    if preset == "paper":
        # 2 % of each signal's own std, per vehicle and rotor, over the record.
        def scale(x: NDArray[np.float64]) -> NDArray[np.float64] | float:
            return PAPER_NOISE_FRAC * time_std(x)

        rpm_n = _noisy(record.omega_rad_s, fw, scale, rng, unit=to_rpm)
        cur_n = _noisy(record.current_a, fi, scale, rng)
        volt_n = _noisy(record.voltage_v, fv, scale, rng)
    else:
        q = realistic.rpm_quantum

        def quantise(x: NDArray[np.float64]) -> None:  # round(rpm / q) * q, in place
            np.divide(x, q, out=x)
            np.round(x, out=x)
            x *= q

        rpm_n = _noisy(
            record.omega_rad_s,
            fw,
            lambda _: realistic.rpm_std,
            rng,
            unit=to_rpm,
            then=quantise,
        )
        cur_n = _noisy(record.current_a, fi, lambda _: realistic.current_std_a, rng)
        volt_n = _noisy(record.voltage_v, fv, lambda _: realistic.voltage_std_v, rng)
    rpm_n *= 2.0 * math.pi / 60.0  # back to rad/s
    return replace(record, omega_rad_s=rpm_n, current_a=cur_n, voltage_v=volt_n)


#: Vehicles per block of the noise arithmetic: a block's signal and draws (3.2 MB
#: each at 20 s) stay in the cache; whole-record temporaries (130 MB per channel
#: for a 1,000-vehicle batch) made every pass a trip to memory.
NOISE_BLOCK_VEHICLES = 25


def _noisy(
    x: NDArray[np.float64],
    factor: NDArray[np.float64],
    scale: Callable[[NDArray[np.float64]], NDArray[np.float64] | float],
    rng: np.random.Generator,
    *,
    unit: float | None = None,
    then: Callable[[NDArray[np.float64]], None] | None = None,
) -> NDArray[np.float64]:
    """``y * factor + scale(y) * z`` with ``y = x * unit`` (or ``x``), ``z`` fresh standard normals.

    In blocks of :data:`NOISE_BLOCK_VEHICLES` vehicles (the first axis), with
    ``then`` applied to each block's result in place. The draws are bit for bit
    those of one ``rng.standard_normal(x.shape)``: the generator fills an array
    one value after the other, so consecutive blocks along the first (C-order)
    axis continue one stream. ``scale`` is given a block's ``y`` and reduces over
    the time axis only, so it sees what it would on the whole record.
    """
    out = np.empty(x.shape)
    for a in range(0, x.shape[0], NOISE_BLOCK_VEHICLES):
        blk = slice(a, a + NOISE_BLOCK_VEHICLES)
        y = x[blk] if unit is None else x[blk] * unit
        z = rng.standard_normal(y.shape)
        z *= scale(y)
        o = out[blk]
        np.multiply(y, factor[blk], out=o)
        o += z
        if then is not None:
            then(o)
    return out


class LiveEscNoise:
    """Noise and drift for a live vehicle, one ESC report at a time.

    Parameters
    ----------
    preset
        ``none``, ``paper`` or ``realistic``.
    n_rotors
        Number of ESCs.
    rng
        The vehicle's seeded generator (reproducible telemetry). From here on this
        object is its only user: it draws ahead (see Notes).

    Notes
    -----
    Each report takes ``3 + 3 n_rotors`` standard normal values (3 drift
    innovations, then one white value per channel and rotor). They are drawn from
    ``rng`` :data:`DRAW_BLOCK_REPORTS` reports at a time: a NumPy ``Generator``
    fills an array element by element from one stream (its ziggurat keeps no
    cached value between calls), so one draw of ``k m`` values is the same values,
    in the same order, as ``k`` draws of ``m``, and the telemetry is bit-identical
    to drawing per report (tests/sitl_sim/test_telemetry.py holds it to that).
    One draw per report cost more in the call than in the arithmetic: it was a
    quarter of the live emulator's noise model.
    """

    def __init__(
        self,
        preset: str,
        n_rotors: int,
        rng: np.random.Generator,
        drift: DriftSpec | None = None,
        realistic: RealisticNoise | None = None,
    ) -> None:
        _check_preset(preset)
        self.preset = preset
        self._n = n_rotors
        self._rng = rng
        self._drift = drift or DriftSpec()
        self._real = realistic or RealisticNoise()
        self._d = tuple(rng.standard_normal(3).tolist())  # stationary start
        self._t_last: float | None = None
        # Exponentially weighted mean and variance per channel x rotor (paper preset).
        self._mean = np.zeros((3, n_rotors))
        self._var = np.zeros((3, n_rotors))
        self._primed = False
        # Draws of the reports ahead: _draws[_next:] are the next reports' values.
        self._per_report = 3 + 3 * n_rotors
        self._draws: list[float] = []
        self._next = 0
        # ``realistic`` multiplies each white value by its channel's std: done on the
        # whole block at once (the same products, one IEEE multiplication each).
        real = self._real
        self._white_std = (
            np.repeat([real.rpm_std, real.current_std_a, real.voltage_std_v], n_rotors)
            if preset == "realistic"
            else None
        )
        # The drift's decay over the last interval (live reports come at a steady
        # rate, so the same interval's exp and sqrt are taken once).
        self._alpha_dt_s = math.nan
        self._alpha = 1.0
        self._gain = 0.0

    def apply(
        self,
        t_s: float,
        rpm: NDArray[np.float64],
        voltage_v: NDArray[np.float64],
        current_a: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Noisy (rpm, voltage, current) for a report at vehicle time ``t_s``."""
        r, v, c = self.apply_floats(t_s, list(rpm), list(voltage_v), list(current_a))
        return np.array(r), np.array(v), np.array(c)

    def apply_floats(
        self, t_s: float, rpm: list[float], voltage_v: list[float], current_a: list[float]
    ) -> tuple[list[float], list[float], list[float]]:
        """:meth:`apply` on plain lists (the live emulator's path: four values per call
        cost more in numpy overhead than in arithmetic)."""
        if self.preset == "none":
            return rpm, voltage_v, current_a
        n = self._n
        # This report's 3 drift innovations, then the white values of speed, current
        # and voltage per rotor: z[p : p + 3 + 3 n].
        m = self._per_report
        p = self._next
        z = self._draws
        if p + m > len(z):
            block = self._rng.standard_normal((DRAW_BLOCK_REPORTS, m))
            if self._white_std is not None:
                block[:, 3:] *= self._white_std
            z = self._draws = block.ravel().tolist()
            p = 0
        self._next = p + m
        t_last = self._t_last
        self._t_last = t_s
        dt = 0.0
        if t_last is None:
            d0, d1, d2 = self._d
        else:
            dt = t_s - t_last
            dt = dt if dt > 0.0 else 0.0  # max(0.0, dt), NaN included
            if dt != self._alpha_dt_s:
                self._alpha_dt_s = dt
                self._alpha = math.exp(-2.0 * math.pi * self._drift.cutoff_hz * dt)
                self._gain = math.sqrt(1.0 - self._alpha * self._alpha)
            alpha, g = self._alpha, self._gain
            d0, d1, d2 = self._d
            d0 = alpha * d0 + g * z[p]
            d1 = alpha * d1 + g * z[p + 1]
            d2 = alpha * d2 + g * z[p + 2]
            self._d = (d0, d1, d2)
        dr = self._drift
        fw = 1.0 + dr.speed_frac * d0
        fi = 1.0 + dr.current_frac * d1
        fv = 1.0 + dr.voltage_frac * d2
        w = p + 3  # speed's white values; current's at w + n, voltage's at w + 2 n
        if self._white_std is not None:  # realistic: z[w:] already times its std
            quantum = self._real.rpm_quantum
            # One loop, not three comprehensions: once per ESC_STATUS, and each
            # comprehension cost more in its own call than in its four values.
            rpm_n: list[float] = []
            cur_n: list[float] = []
            volt_n: list[float] = []
            w_i = w + n
            w_v = w_i + n
            for i in range(n):
                rpm_n.append(round((rpm[i] * fw + z[w + i]) / quantum) * quantum)
                cur_n.append(current_a[i] * fi + z[w_i + i])
                volt_n.append(voltage_v[i] * fv + z[w_v + i])
            return rpm_n, volt_n, cur_n
        x = np.array([rpm, current_a, voltage_v], dtype=float)
        if not self._primed:
            self._mean = x.copy()
            self._primed = True
        else:
            k = 1.0 - math.exp(-dt / PAPER_LIVE_WINDOW_S) if dt > 0 else 0.0
            delta = x - self._mean
            self._mean = self._mean + k * delta
            self._var = (1.0 - k) * (self._var + k * delta * delta)
        sd = (np.sqrt(self._var) * PAPER_NOISE_FRAC).tolist()
        rpm_n = [rpm[i] * fw + sd[0][i] * z[w + i] for i in range(n)]
        cur_n = [current_a[i] * fi + sd[1][i] * z[w + n + i] for i in range(n)]
        volt_n = [voltage_v[i] * fv + sd[2][i] * z[w + 2 * n + i] for i in range(n)]
        return rpm_n, volt_n, cur_n
