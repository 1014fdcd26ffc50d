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


#: ArduPilot SITL's ESC telemetry model: rpm from the PWM command, no noise.
SITL_RPM_PER_US = 18.75
SITL_PWM_OFFSET_US = 1150.0


def sitl_speed_factors(weak_rotor: int | None, kt: float = 0.9) -> FloatArray:
    """Hover speeds (over the nominal) of a yaw-controlled quad-X with one weak rotor.

    Roll, pitch, yaw and thrust balance with rotor ``weak_rotor``'s thrust
    coefficient scaled by ``kt`` (torque coefficient unchanged): roll and
    pitch force ``T1 = T2`` and ``T3 = T4``; yaw forces
    ``w1^2 + w2^2 = w3^2 + w4^2``. For rotor 3 at ``kt = 0.9``: speeds
    ``1.013, 1.013, 1.040, 0.986``; only the weak rotor's speed isolation rises.
    """
    f = np.ones(4)
    if weak_rotor is None:
        return f
    m = weak_rotor - 1
    partner = {0: 1, 1: 0, 2: 3, 3: 2}[m]
    others = [k for k in range(4) if k not in (m, partner)]
    # w_m^2 = x; partner: kt x; the other pair: (1 + kt) x / 2 each; thrust sum = 4.
    x = 4.0 / (kt + kt + (1.0 + kt))
    f[m] = np.sqrt(x)
    f[partner] = np.sqrt(kt * x)
    f[others] = np.sqrt((1.0 + kt) * x / 2.0)
    return f


def make_sitl_session(
    rng: np.random.Generator,
    *,
    weak_rotor: int | None = None,
    duration_s: float = 20.0,
    rate_hz: float = 50.0,
    freq_hz: float = 5.0,
    exc_us: float = 15.0,
    hover_rpm: float = 6000.0,
    current_a: float = 0.8,
) -> SynthSession:
    """A session as ArduCopter SITL reports it: rpm = 18.75 (pwm - 1150), current 0.8 A.

    The PWM command (integer microseconds) is the hover level of each rotor
    (:func:`sitl_speed_factors`), the null-space excitation of ``exc_us``
    and a slow attitude-controller wobble per rotor; rpm is the exact,
    noise-free function of it, the current is constant, the voltage sags
    slowly. ESC samples at ``rate_hz`` with +-2 ms jitter; the actuator
    stream is the same PWM (normalised ``(pwm - 1000) / 1000``) at 50 Hz.
    """
    t0 = 12.1
    we = 2 * np.pi * freq_hz
    base_us = SITL_PWM_OFFSET_US + hover_rpm * sitl_speed_factors(weak_rotor) / SITL_RPM_PER_US
    wob_f = rng.uniform(0.2, 0.5, 4)
    wob_p = rng.uniform(0, 2 * np.pi, 4)

    def pwm(t: FloatArray) -> FloatArray:
        wobble = 2.0 * np.sin(2 * np.pi * wob_f * t[:, None] + wob_p)
        exc = exc_us * np.sin(we * t[:, None]) * PATTERN
        return np.asarray(np.round(base_us + exc + wobble), dtype=float)

    n = int(duration_s * rate_hz)
    t = t0 + np.arange(n) / rate_hz + rng.uniform(-0.002, 0.002, n)
    rpm = SITL_RPM_PER_US * (pwm(t) - SITL_PWM_OFFSET_US)
    cur = np.full((n, 4), current_a)
    vol = np.repeat((12.6 - 0.01 * (t - t0))[:, None], 4, axis=1)
    ta = t0 - 0.5 + np.arange(int((duration_s + 1.0) * 50)) / 50.0
    cmd = (pwm(ta) - 1000.0) / 1000.0
    return SynthSession(t, rpm, vol, cur, ta, cmd, np.ones(n, dtype=bool))
