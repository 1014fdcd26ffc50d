"""Synthetic ESC sessions with known ground truth, for the diagnosis tests."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

PATTERN = np.array([1.0, 1.0, -1.0, -1.0])
FloatArray = npt.NDArray[np.float64]


@dataclass
class SynthSession:
    """Telemetry arrays of one synthetic session (the analyse_session inputs)."""

    t_s: FloatArray
    rpm: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    act_t_s: FloatArray
    command: FloatArray
    kept: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def arrays(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        return (self.t_s, self.rpm, self.voltage_v, self.current_a, self.act_t_s, self.command)


def make_session(
    rng: np.random.Generator,
    *,
    duration_s: float = 20.0,
    t0_s: float = 37.3,
    rate_hz: float = 200.0,
    loss: float = 0.2,
    jitter_s: float = 0.002,
    freq_hz: float = 5.0,
    exc_amp: float = 0.015,
    speed_rpm: FloatArray | None = None,
    amp_speed_rpm: FloatArray | None = None,
    amp_current_a: FloatArray | None = None,
    mean_current_a: FloatArray | None = None,
    phase_speed_rad: float = -0.4,
    phase_current_rad: float = -0.2,
    rpm_noise: float = 20.0,
    current_noise: float = 0.25,
    voltage_noise: float = 0.05,
    gain: FloatArray | None = None,
) -> SynthSession:
    """A hover session whose true amplitudes and phases are known.

    Per rotor ``m``: ``rpm = w_m + n_m A_w,m sin(w_e t + phi_w)`` (and likewise
    for current), ``n`` the null-space pattern; the actuator stream carries
    ``0.5 + exc_amp n sin(w_e t)`` on an independent uniform 100 Hz grid.
    ``gain(t)`` (callable-free: an array over the ESC grid) multiplies speed
    and current of every rotor alike (a common-mode drift).
    """
    n = int(duration_s * rate_hz)
    t = t0_s + np.arange(n) / rate_hz + rng.uniform(-jitter_s, jitter_s, n)
    kept = rng.random(n) >= loss
    w0 = np.full(4, 6000.0) if speed_rpm is None else np.asarray(speed_rpm, float)
    aw = np.full(4, 150.0) if amp_speed_rpm is None else np.asarray(amp_speed_rpm, float)
    ai = np.full(4, 0.6) if amp_current_a is None else np.asarray(amp_current_a, float)
    i0 = np.full(4, 8.0) if mean_current_a is None else np.asarray(mean_current_a, float)
    we = 2 * np.pi * freq_hz
    s_w = np.sin(we * t[:, None] + phase_speed_rad) * PATTERN
    s_i = np.sin(we * t[:, None] + phase_current_rad) * PATTERN
    rpm = w0 + aw * s_w + rng.normal(0, rpm_noise, (n, 4))
    cur = i0 + ai * s_i + rng.normal(0, current_noise, (n, 4))
    vol = 15.2 + rng.normal(0, voltage_noise, (n, 4))
    if gain is not None:
        g = np.asarray(gain, float)[:, None]
        rpm, cur = rpm * g, cur * g
    ta = t0_s - 0.5 + np.arange(int((duration_s + 1.0) * 100)) / 100.0
    cmd = 0.5 + exc_amp * np.sin(we * ta[:, None]) * PATTERN
    return SynthSession(t[kept], rpm[kept], vol[kept], cur[kept], ta, cmd, kept)
