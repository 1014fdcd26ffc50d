"""Cost of the streaming lock-in per ESC sample, against two batch references.

Data: a synthetic 20 s hover session at 200 Hz (4 rotors x 3 channels: speed,
current, power), realistic-preset noise, 0 % loss (the spectral reference needs
uniform samples). Three estimators of the 5 Hz response amplitude per 2 s window
(10 periods, half-overlapping windows):

1. streaming: ``companion.diagnosis.SessionAccumulator`` fed sample by sample,
   plus its final solve (what the service runs);
2. ``scipy.signal.welch`` per window and channel (Hann, one 2 s segment, the
   5 Hz bin; amplitude = sqrt(2 * PSD * ENBW));
3. a least-squares sine fit per window and channel:
   ``scipy.optimize.curve_fit`` of ``A sin(2 pi f t + phi) + c`` with the
   frequency free (the IEEE 1057 four-parameter fit).

Printed: amplitude RMS error of each against the truth, and the cost per ESC
sample (all 12 channels), as ratios against the streaming lock-in measured in
the same process. Welch's Hann window costs it variance (~1.5x), so it is also
timed on 1.5x longer segments (3 s) that give it the same accuracy.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import curve_fit
from scipy.signal import welch

from companion.diagnosis import DiagnosisConfig, SessionAccumulator

FS_HZ = 200.0
F_E = 5.0
DURATION_S = 20.0
PATTERN = np.array([1.0, 1.0, -1.0, -1.0])
TRUE_AMP_I = 0.6


def _session(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    n = int(DURATION_S * FS_HZ)
    t = 100.0 + np.arange(n) / FS_HZ
    s = np.sin(2 * np.pi * F_E * t)[:, None] * PATTERN
    rpm = 4500 + 150 * s + rng.normal(0, 20, (n, 4))
    cur = 2.6 + TRUE_AMP_I * s + rng.normal(0, 0.25, (n, 4))
    vol = 15.1 + rng.normal(0, 0.05, (n, 4))
    cmd = 0.5 + 0.012 * s
    return t, rpm, vol, cur, cmd


def bench_streaming(sessions: list[tuple[np.ndarray, ...]]) -> tuple[float, float]:
    cfg = DiagnosisConfig()
    errs: list[float] = []
    n_samples = 0
    t0 = time.perf_counter()
    for t, rpm, vol, cur, cmd in sessions:
        acc = SessionAccumulator(cfg)
        for k in range(t.size):
            acc.add_actuator(t[k], cmd[k])
            acc.add_esc(t[k], rpm[k], vol[k], cur[k])
        f = acc.features()
        errs.extend((np.asarray(f.amp_current_a) - TRUE_AMP_I).ravel())
        n_samples += t.size
    dt = time.perf_counter() - t0
    return dt / n_samples, float(np.sqrt(np.mean(np.square(errs))))


def _windows(t: np.ndarray, seg_s: float) -> list[slice]:
    step = int(1.0 * FS_HZ)
    n = int(seg_s * FS_HZ)
    return [slice(a, a + n) for a in range(0, t.size - n + 1, step)]


def bench_welch(sessions: list[tuple[np.ndarray, ...]], seg_s: float) -> tuple[float, float]:
    errs: list[float] = []
    n_samples = 0
    t0 = time.perf_counter()
    for t, rpm, vol, cur, _ in sessions:
        chans = np.concatenate([rpm, cur, vol * cur], axis=1)  # 12 channels
        n = int(seg_s * FS_HZ)
        for sl in _windows(t, seg_s):
            f, pxx = welch(chans[sl], fs=FS_HZ, window="hann", nperseg=n, axis=0, detrend="linear")
            k = int(np.argmin(np.abs(f - F_E)))
            enbw = 1.5 * FS_HZ / n
            amp = np.sqrt(2 * pxx[k] * enbw)
            errs.extend(amp[4:8] - TRUE_AMP_I)
        n_samples += t.size
    dt = time.perf_counter() - t0
    return dt / n_samples, float(np.sqrt(np.mean(np.square(errs))))


def _sine(t: np.ndarray, a: float, f: float, phi: float, c: float) -> np.ndarray:
    out: np.ndarray = a * np.sin(2 * np.pi * f * t + phi) + c
    return out


def bench_curve_fit(sessions: list[tuple[np.ndarray, ...]]) -> tuple[float, float]:
    errs: list[float] = []
    n_samples = 0
    t0 = time.perf_counter()
    for t, rpm, vol, cur, _ in sessions:
        chans = np.concatenate([rpm, cur, vol * cur], axis=1)
        for sl in _windows(t, 2.0):
            tw = t[sl] - t[sl][0]
            for c in range(chans.shape[1]):
                x = chans[sl, c]
                p0 = (np.std(x) * 1.4, F_E, 0.0, float(np.mean(x)))
                p, _ = curve_fit(_sine, tw, x, p0=p0, maxfev=2000)
                if 4 <= c < 8:
                    errs.append(abs(p[0]) - TRUE_AMP_I)
        n_samples += t.size
    dt = time.perf_counter() - t0
    return dt / n_samples, float(np.sqrt(np.mean(np.square(errs))))


def main() -> None:
    rng = np.random.default_rng(7)
    sessions = [_session(rng) for _ in range(3)]
    stream_s, stream_err = bench_streaming(sessions)
    welch2_s, welch2_err = bench_welch(sessions, 2.0)
    welch3_s, welch3_err = bench_welch(sessions, 3.0)
    fit_s, fit_err = bench_curve_fit(sessions[:1])
    print("5 Hz current-amplitude estimate, 4 rotors x 3 channels, 200 Hz, realistic noise")
    print(f"{'estimator':42s} {'us/sample':>10s} {'ratio':>7s} {'amp RMS err [A]':>16s}")
    rows = [
        ("streaming lock-in (SessionAccumulator)", stream_s, stream_err),
        ("scipy.signal.welch, 2 s Hann segments", welch2_s, welch2_err),
        ("scipy.signal.welch, 3 s (same accuracy)", welch3_s, welch3_err),
        ("curve_fit 4-parameter sine fit, 2 s", fit_s, fit_err),
    ]
    for name, cost, err in rows:
        print(f"{name:42s} {cost * 1e6:10.1f} {cost / stream_s:7.2f} {err:16.4f}")
    print(f"Cramer-Rao floor of the amplitude: {0.25 * np.sqrt(2 / (2.0 * FS_HZ)):.4f} A")


if __name__ == "__main__":
    main()
