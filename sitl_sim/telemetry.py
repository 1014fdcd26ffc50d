"""What the ESCs would report: noise presets and the slow common-mode drift.

METHOD.md sections 7-8 define three presets:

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
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

if TYPE_CHECKING:
    from sitl_sim.batch import BatchRecord

__all__ = [
    "NOISE_PRESETS",
    "PAPER_LIVE_WINDOW_S",
    "PAPER_NOISE_FRAC",
    "DriftSpec",
    "LiveEscNoise",
    "RealisticNoise",
    "apply_noise",
    "drift_series",
]

NOISE_PRESETS = ("none", "paper", "realistic")

#: The paper's 'MED' white-noise level, as a fraction of each signal's std.
PAPER_NOISE_FRAC = 0.02
#: Trailing window over which a live vehicle measures a signal's std for ``paper``.
PAPER_LIVE_WINDOW_S = 2.0


@dataclass(frozen=True)
class DriftSpec:
    """Slow multiplicative drift common to all rotors (METHOD.md section 7)."""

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
    """White noise of real ESC telemetry (METHOD.md section 8)."""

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
    """Unit-std drift processes along the last axis of ``shape`` (stationary from the start)."""
    alpha = math.exp(-2.0 * math.pi * cutoff_hz / fs_hz)
    e = rng.standard_normal(shape)
    gain = math.sqrt(1.0 - alpha * alpha)
    # Start in the stationary distribution: d[0] ~ N(0, 1).
    zi = alpha * e[..., :1]
    out = lfilter([gain], [1.0, -alpha], e[..., 1:], axis=-1, zi=zi)[0]
    return np.concatenate([e[..., :1], out], axis=-1)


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
    rpm = record.omega_rad_s * (60.0 / (2.0 * math.pi))
    cur = record.current_a
    volt = record.voltage_v
    shape = rpm.shape
    if preset == "paper":
        # 2 % of each signal's own std, per vehicle and rotor, over the record.
        rpm_n = rpm * fw + PAPER_NOISE_FRAC * rpm.std(axis=1, keepdims=True) * rng.standard_normal(
            shape
        )
        cur_n = cur * fi + PAPER_NOISE_FRAC * cur.std(axis=1, keepdims=True) * rng.standard_normal(
            shape
        )
        volt_n = volt * fv + PAPER_NOISE_FRAC * volt.std(
            axis=1, keepdims=True
        ) * rng.standard_normal(shape)
    else:
        rpm_n = rpm * fw + realistic.rpm_std * rng.standard_normal(shape)
        rpm_n = np.round(rpm_n / realistic.rpm_quantum) * realistic.rpm_quantum
        cur_n = cur * fi + realistic.current_std_a * rng.standard_normal(shape)
        volt_n = volt * fv + realistic.voltage_std_v * rng.standard_normal(shape)
    return replace(
        record,
        omega_rad_s=rpm_n * (2.0 * math.pi / 60.0),
        current_a=cur_n,
        voltage_v=volt_n,
    )


class LiveEscNoise:
    """Noise and drift for a live vehicle, one ESC report at a time.

    Parameters
    ----------
    preset
        ``none``, ``paper`` or ``realistic``.
    n_rotors
        Number of ESCs.
    rng
        The vehicle's seeded generator (reproducible telemetry).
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
        self._d = rng.standard_normal(3)  # stationary start
        self._t_last: float | None = None
        # Exponentially weighted mean and variance per channel x rotor (paper preset).
        self._mean = np.zeros((3, n_rotors))
        self._var = np.zeros((3, n_rotors))
        self._primed = False

    def _advance_drift(self, t_s: float) -> None:
        if self._t_last is not None:
            dt = max(0.0, t_s - self._t_last)
            alpha = math.exp(-2.0 * math.pi * self._drift.cutoff_hz * dt)
            self._d = alpha * self._d + math.sqrt(1.0 - alpha * alpha) * self._rng.standard_normal(
                3
            )
        self._t_last = t_s

    def apply(
        self,
        t_s: float,
        rpm: NDArray[np.float64],
        voltage_v: NDArray[np.float64],
        current_a: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Noisy (rpm, voltage, current) for a report at vehicle time ``t_s``."""
        if self.preset == "none":
            return rpm, voltage_v, current_a
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._advance_drift(t_s)
        dr = self._drift
        fw = 1.0 + dr.speed_frac * self._d[0]
        fi = 1.0 + dr.current_frac * self._d[1]
        fv = 1.0 + dr.voltage_frac * self._d[2]
        n = self._n
        if self.preset == "realistic":
            r = self._real
            rpm_n = rpm * fw + r.rpm_std * self._rng.standard_normal(n)
            rpm_n = np.round(rpm_n / r.rpm_quantum) * r.rpm_quantum
            cur_n = current_a * fi + r.current_std_a * self._rng.standard_normal(n)
            volt_n = voltage_v * fv + r.voltage_std_v * self._rng.standard_normal(n)
            return rpm_n, volt_n, cur_n
        x = np.stack([rpm, current_a, voltage_v])
        if not self._primed:
            self._mean = x.copy()
            self._primed = True
        else:
            k = 1.0 - math.exp(-dt / PAPER_LIVE_WINDOW_S) if dt > 0 else 0.0
            delta = x - self._mean
            self._mean = self._mean + k * delta
            self._var = (1.0 - k) * (self._var + k * delta * delta)
        sd = np.sqrt(self._var) * PAPER_NOISE_FRAC
        noise = sd * self._rng.standard_normal((3, n))
        return rpm * fw + noise[0], voltage_v * fv + noise[2], current_a * fi + noise[1]
