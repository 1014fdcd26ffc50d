"""The batch engine with open-loop (duty) ESCs: steady hover, and the noise-free
lock-in shifts of one faulty rotor against speed ESCs (docs/DIAGNOSIS.md,
"Open-loop (duty) ESCs"; benchmarks/esc_mode_shifts.py prints the full table).

Expected from the model's equations (sitl_sim/physics/core.py):

* current per speed, ``S_I = A_I / A_w``: the rotor's mechanics alone,
  ``J dw/dt = Ke i - kQ w^2 - b w``, whatever drives it; so the pair scores are
  the same with either ESC;
* speed per command: a speed ESC's loop holds it (small residue: its PI is
  tuned at the nominal hover pole); a duty ESC's is the motor's own
  ``|dw/dd| = (Ke V / J R) / |j omega + a|``, ``a = Ke^2/(J R) + (2 kQ w + b)/J``,
  which anything raising ``a`` lowers: the friction itself, and the higher speed
  a thrust-loss rotor is driven to.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.batch import BatchRecord, BatchSpec, default_amplitude, run_hover_batch
from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction, hover_equilibrium
from sitl_sim.physics.core import derive

pytestmark = pytest.mark.slow


def _fit(t: np.ndarray, x: np.ndarray) -> float:
    a = np.column_stack([np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 5 * t), np.ones_like(t), t])
    c, *_ = np.linalg.lstsq(a, x, rcond=None)
    return float(np.hypot(c[0], c[1]))


@pytest.fixture(scope="module")
def records() -> dict[str, BatchRecord]:
    """Vehicles: healthy, kT x 0.9 on rotor 3, friction 5 % on rotor 2; per ESC mode."""
    kt = np.ones((3, 4))
    fr = np.zeros((3, 4))
    kt[1, 2] = 0.9
    fr[2, 1] = friction_for_fraction(0.05)
    out = {}
    for mode in ("speed", "duty"):
        spec = BatchSpec(
            kt_scale=kt,
            friction_nms_rad=fr,
            seeds=np.zeros(3, dtype=np.int64),
            duration_s=6.0,
            settle_s=3.0,
            manufacturing_spread=False,
            esc_mode=mode,
        )
        out[mode] = run_hover_batch(spec)
    return out


def _responses(rec: BatchRecord, v: int) -> dict[str, np.ndarray]:
    t = rec.t_s
    a_u = np.array([_fit(t, rec.command[v, :, i]) for i in range(4)])
    a_w = np.array([_fit(t, rec.omega_rad_s[v, :, i]) for i in range(4)])
    a_i = np.array([_fit(t, rec.current_a[v, :, i]) for i in range(4)])
    return {"w_per_u": a_w / a_u, "i_per_u": a_i / a_u, "s_i": a_i / a_w}


def test_spec_validates_the_mode_and_scales_the_default_amplitude() -> None:
    with pytest.raises(ValueError, match="esc_mode"):
        BatchSpec(np.ones((1, 4)), np.zeros((1, 4)), np.zeros(1, dtype=np.int64), esc_mode="x")
    spec = BatchSpec(np.ones((1, 4)), np.zeros((1, 4)), np.zeros(1, dtype=np.int64))
    assert spec.esc_mode == "speed"
    assert spec.excitation_amplitude == pytest.approx(0.03 * DEFAULT_PARAMS.hover_command())
    assert default_amplitude("duty") == pytest.approx(0.03 * 0.464, abs=1e-4)


def test_duty_vehicle_hovers_steadily_at_the_speed_vehicles_speed(
    records: dict[str, BatchRecord],
) -> None:
    w_h = hover_equilibrium(DEFAULT_PARAMS).omega_rad_s
    half = records["duty"].t_s.size // 2
    for mode, rec in records.items():
        w = rec.omega_rad_s[0]
        first, second = w[:half].mean(axis=0), w[half:].mean(axis=0)
        assert np.all(np.abs(second / first - 1) < 2e-4), mode
        assert np.all(np.abs(w.mean(axis=0) / w_h - 1) < 1e-3), mode
    ratio = records["duty"].omega_rad_s[0].mean(axis=0) / records["speed"].omega_rad_s[0].mean(
        axis=0
    )
    assert np.all(np.abs(ratio - 1) < 5e-4)
    # The duty vehicle's command is the duty.
    cmd = records["duty"].command[0].mean(axis=0)
    assert cmd == pytest.approx(
        [DEFAULT_PARAMS.with_esc_mode("duty").hover_command()] * 4, rel=5e-3
    )


def test_current_per_speed_is_the_same_with_either_esc(records: dict[str, BatchRecord]) -> None:
    """The pair scores' raw material: kT-10 on 3 raises ln(S3/S4) by ~0.064, friction
    on 2 lowers ln(S1/S2) by ~0.010, identically with speed and duty ESCs."""
    for mode, rec in records.items():
        s_kt = _responses(rec, 1)["s_i"]
        s_fr = _responses(rec, 2)["s_i"]
        assert math.log(s_kt[2] / s_kt[3]) == pytest.approx(0.064, abs=0.004), mode
        assert math.log(s_fr[0] / s_fr[1]) == pytest.approx(-0.010, abs=0.002), mode
    for v in (1, 2):
        sp, du = _responses(records["speed"], v)["s_i"], _responses(records["duty"], v)["s_i"]
        assert np.all(np.abs(np.log(du / sp)) < 2e-3)


def test_speed_per_command_shows_the_fault_more_with_a_duty_esc(
    records: dict[str, BatchRecord],
) -> None:
    shift = {
        mode: [_responses(rec, v)["w_per_u"] / _responses(rec, 0)["w_per_u"] - 1 for v in (1, 2)]
        for mode, rec in records.items()
    }
    kt_speed, fr_speed = shift["speed"]
    kt_duty, fr_duty = shift["duty"]
    # Friction on rotor 2, duty ESC: d ln|G| = -a da / (omega^2 + a^2), da = db / J.
    d = derive(DEFAULT_PARAMS)
    w_h = hover_equilibrium(DEFAULT_PARAMS).omega_rad_s
    a = d.ke**2 / (d.j_rotor * d.r20) + (2 * d.kq * w_h + d.b0) / d.j_rotor
    om = 2 * math.pi * 5.0
    predicted = -a * (friction_for_fraction(0.05) / d.j_rotor) / (om**2 + a**2)
    assert predicted == pytest.approx(-0.0024, abs=0.0002)
    assert fr_duty[1] == pytest.approx(predicted, abs=0.001)
    assert fr_duty[1] < 1.5 * fr_speed[1] < 0.0  # -0.27 % against -0.15 %
    # kT-10 on rotor 3 drives it ~4 % faster: a rises, the duty ESC's response falls.
    assert -0.007 < kt_duty[2] < -0.002
    assert kt_duty[2] < 1.5 * kt_speed[2] < 0.0  # -0.44 % against -0.22 %
    assert kt_duty[3] > 0.0  # its pair partner runs slower: a falls
    # Current per command: the thrust-loss rotor +4.5 %, the friction rotor +0.6..0.9 %.
    for mode, rec in records.items():
        kt_i = _responses(rec, 1)["i_per_u"] / _responses(rec, 0)["i_per_u"] - 1
        fr_i = _responses(rec, 2)["i_per_u"] / _responses(rec, 0)["i_per_u"] - 1
        assert 0.035 < kt_i[2] < 0.055, mode
        assert 0.004 < fr_i[1] < 0.011, mode
