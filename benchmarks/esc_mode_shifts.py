"""Noise-free lock-in responses of a single faulty rotor, speed ESCs against duty ESCs.

What docs/DIAGNOSIS.md, "Open-loop (duty) ESCs", quotes. One batch per ESC mode
(:class:`sitl_sim.batch.BatchSpec` ``esc_mode``), three vehicles each: healthy,
kT x 0.9 on rotor 3, friction 5 % of the hover torque on rotor 2; no
manufacturing spread, noise preset ``none``, 3 s settle, 20 s recorded, the
batch's default excitation (3 % of the mode's hover command, 5 Hz). The record
goes through :func:`companion.diagnosis.analyse_sessions` as the campaign's
``_features_all`` does; printed per rotor are the medians over the windows of the
speed response per unit command ``A_w / A_u`` [rpm], the DC-current response per
unit command ``A_I / A_u`` [A] (``A_u``: the rotor's own applied 5 Hz command
amplitude, a least-squares fit over the record: the controller adds a little to
the excitation of a faulty vehicle), the relative sensitivity ``S_I = A_I / A_w``
[mA/rpm], the steady speed and current, the session's pair scores s12 and s34,
CM, the lock-in, ``ln(P/w^3)`` and ``ln w`` isolations (yaw trim removed), the
speed-response scores ``w12``, ``w34`` and ``w_iso_m``, and each faulty
vehicle's shifts against the healthy one.

    .venv/bin/python benchmarks/esc_mode_shifts.py    (about 20 s)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis import DiagnosisConfig, SessionFeatures, analyse_sessions
from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.params import friction_for_fraction

CASES = ("healthy", "kt x0.9 on 3", "friction 5% on 2")


def _command_amplitudes(t: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per rotor, the 5 Hz amplitude of the applied command ``u`` (K, n), fitted with drift."""
    w = 2.0 * np.pi * 5.0 * t
    basis = np.column_stack([np.sin(w), np.cos(w), np.ones_like(t), t - t[0]])
    coef, *_ = np.linalg.lstsq(basis, u, rcond=None)
    return np.asarray(np.hypot(coef[0], coef[1]), dtype=float)


def fly(
    esc_mode: str, duration_s: float = 20.0
) -> tuple[list[SessionFeatures], list[NDArray[np.float64]]]:
    """Features of the vehicles of :data:`CASES` with ``esc_mode`` ESCs (noise-free), and
    each vehicle's per-rotor command amplitudes."""
    kt = np.ones((3, 4))
    fr = np.zeros((3, 4))
    kt[1, 2] = 0.9
    fr[2, 1] = friction_for_fraction(0.05)
    spec = BatchSpec(
        kt_scale=kt,
        friction_nms_rad=fr,
        seeds=np.zeros(3, dtype=np.int64),
        duration_s=duration_s,
        settle_s=3.0,
        manufacturing_spread=False,
        esc_mode=esc_mode,
    )
    rec = run_hover_batch(spec)
    amps = [_command_amplitudes(rec.t_s, rec.command[v]) for v in range(len(CASES))]
    feats = analyse_sessions(
        rec.t_s,
        rec.rpm,
        rec.voltage_v,
        rec.current_a,
        rec.t_s,
        rec.command,
        DiagnosisConfig(),
        temperature_c=rec.temperature_c,
    )
    return feats, amps


def responses(f: SessionFeatures, a_u: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Per-rotor medians over the windows: ``w_per_u`` [rpm], ``i_per_u`` [A], ``s_i`` [A/rpm]."""
    a_w = np.median(np.asarray(f.amp_speed_rpm), axis=0)
    a_i = np.median(np.asarray(f.amp_current_a), axis=0)
    return {
        "w_per_u": a_w / a_u,
        "i_per_u": a_i / a_u,
        "s_i": a_i / a_w,
        "w_mean": np.asarray(f.mean_speed_rpm, dtype=float),
        "i_mean": np.asarray(f.mean_current_a, dtype=float),
    }


def main() -> None:
    """Print the table."""
    for mode in ("speed", "duty"):
        feats, amps = fly(mode)
        base = responses(feats[0], amps[0])
        print(f"\n== {mode} ESCs (A_u = {feats[0].ref_amplitude:.4f}) ==")
        for name, f, a_u in zip(CASES, feats, amps, strict=True):
            r = responses(f, a_u)
            print(f"{name}: s12 {f.s12:+.4f}  s34 {f.s34:+.4f}  CM {f.cm_rpm:.1f} rpm")
            iso = " ".join(f"{x:+.4f}" for x in f.isolation_medians())
            ss = " ".join(f"{x:+.4f}" for x in f.steady_isolation())
            sp = " ".join(f"{x:+.4f}" for x in f.speed_isolation())
            print(f"  iso {iso}   ln(P/w^3) iso {ss}   ln w iso {sp}")
            wr = f.speed_response_medians()
            w_pairs = " ".join(f"{k} {wr[k]:+.4f}" for k in f.speed_response_names)
            w_iso = " ".join(f"{wr[f'w_iso_{m + 1}']:+.4f}" for m in range(f.n_rotors))
            print(f"  speed response: {w_pairs}   w_iso {w_iso}")
            for key, unit, scale in (
                ("w_per_u", "rpm/u", 1.0),
                ("i_per_u", "A/u", 1.0),
                ("s_i", "mA/rpm", 1e3),
                ("w_mean", "rpm", 1.0),
                ("i_mean", "A", 1.0),
            ):
                vals = " ".join(f"{x * scale:9.3f}" for x in r[key])
                line = f"  {key:8s} [{unit:6s}] {vals}"
                if name != CASES[0]:
                    shift = 100.0 * (r[key] / base[key] - 1.0)
                    line += "   shift % " + " ".join(f"{x:+7.2f}" for x in shift)
                print(line)


if __name__ == "__main__":
    main()
