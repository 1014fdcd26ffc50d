"""The open-loop (duty) ESC mode of the one model: both back-ends agree, the duty
vehicle trims and holds hover, and the open-loop motor physics of a fault.

Fault physics (sitl_sim/physics/core.py): a kT fault scales the thrust
coefficient only (``f = kT w^2``); the drag torque ``kQ w^2`` is unchanged, so
the motor does not feel it. At a fixed command a kT fault therefore changes
neither speed nor current, with either ESC; the faulty rotor spins faster in
hover only because the flight controller commands more to it. Added friction b
loads the motor: a speed ESC holds the speed and the current rises by
``w db / Ke``; a duty ESC lets the speed fall by
``dw = -w db / (Ke^2 / R + 2 kQ w + b)`` (the back-EMF makes it stiff: -0.36 %
for 5 % friction) and the current rises by ``-Ke dw / R``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.hover import hover_inputs
from sitl_sim.control.cascade import mix
from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction, hover_equilibrium
from sitl_sim.physics.core import (
    CoreInputs,
    CoreState,
    Derived,
    derive,
    electrical,
    initial_state,
    step,
)
from sitl_sim.physics.kernel import rotor_step

DUTY = DEFAULT_PARAMS.with_esc_mode("duty")


def _inputs(kt: list[float], fr: list[float], release: float) -> CoreInputs:
    return hover_inputs(yaw_release=release, kt_scale=kt, friction_nms_rad=fr)


def _stack(states: list[CoreState]) -> CoreState:
    """Stack the states of several vehicles into one batch state."""
    return CoreState.stack(states)


def test_esc_mode_is_validated_and_duty_hover_command_is_the_duty() -> None:
    with pytest.raises(ValueError, match="esc_mode"):
        DEFAULT_PARAMS.with_esc_mode("torque")
    assert DEFAULT_PARAMS.with_esc_mode("speed") is DEFAULT_PARAMS
    assert DUTY.hover_command() == pytest.approx(hover_equilibrium(DUTY).duty, rel=1e-12)
    # (Ke w_h + R i_h) / V: 0.464, above the speed reference 0.412 (load and sag).
    assert DUTY.hover_command() == pytest.approx(0.464, abs=0.002)
    assert DEFAULT_PARAMS.hover_command() == pytest.approx(0.412, abs=0.002)
    assert derive(DUTY).esc_duty and not derive(DEFAULT_PARAMS).esc_duty


def test_duty_trim_is_the_mixers_hover_command() -> None:
    """The trimmed state's command is what the mixer asks for at hover thrust (no jump)."""
    d = derive(DUTY)
    s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
    weight = d.mass_kg * 9.80665
    u = mix(d.rotor_table, 0, 0.0, 0.0, 0.0, weight, 0.0, 1.0, d.consts)
    assert s.u[0] == pytest.approx(u, rel=1e-9)
    assert s.u[0] == pytest.approx(DUTY.hover_command(), rel=1e-9)
    eq = hover_equilibrium(DUTY)
    assert s.w[0] == pytest.approx(eq.omega_rad_s, rel=1e-12)
    assert s.v_bus == pytest.approx(eq.bus_voltage_v, rel=1e-9)


@pytest.mark.parametrize("mode", ["speed", "duty"])
def test_trimmed_hover_does_not_drop_at_start(mode: str) -> None:
    d = derive(DEFAULT_PARAMS.with_esc_mode(mode))
    s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
    w0 = s.w[0]
    inp = _inputs([1.0] * 4, [0.0] * 4, 0.0)
    worst = 0.0
    for _ in range(20):
        step(s, inp, d, 50)
        worst = max(worst, abs(s.pz + 5.0))
    # Two seconds: within a millimetre of the altitude, the speed within 0.1 %.
    assert worst < 1e-3
    assert all(w == pytest.approx(w0, rel=1e-3) for w in s.w)


def test_duty_mode_scalar_and_array_paths_agree() -> None:
    d = derive(DUTY)
    b = friction_for_fraction(0.05)
    cases = [
        ([1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], 1.0),
        ([1.0, 1.0, 0.9, 1.0], [0.0, 0.0, 0.0, 0.0], 1.0),
        ([1.01, 0.99, 1.0, 1.0], [0.0, b, 0.0, 0.0], 0.0),
    ]
    scalars = [initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55) for _ in cases]
    inputs = [_inputs(kt, fr, rel) for kt, fr, rel in cases]
    batch = _stack([s.copy() for s in scalars])
    binp = hover_inputs(
        yaw_release=np.array([c[2] for c in cases]),
        kt_scale=[np.array([c[0][i] for c in cases]) for i in range(4)],
        friction_nms_rad=[np.array([c[1][i] for c in cases]) for i in range(4)],
    )
    da = derive(DUTY)
    pattern = [1.0, 1.0, -1.0, -1.0]
    a = 0.014
    for _ in range(600):
        e = a * math.sin(2 * math.pi * 5.0 * scalars[0].t_s)
        for inp in inputs:
            inp.offsets = [e * p for p in pattern]
        binp.offsets = [e * p for p in pattern]
        for s, inp in zip(scalars, inputs, strict=True):
            step(s, inp, d, 1)
        step(batch, binp, da, 1)
    for j, s in enumerate(scalars):
        for name in ("px", "pz", "vz", "qw", "qz", "p", "r", "v_bus", "soc"):
            assert math.isclose(
                getattr(s, name), float(getattr(batch, name)[j]), rel_tol=1e-9, abs_tol=1e-12
            ), name
        for i in range(4):
            assert math.isclose(s.w[i], float(batch.w[i][j]), rel_tol=1e-12)
            assert math.isclose(s.u[i], float(batch.u[i][j]), rel_tol=1e-12)
            assert math.isclose(s.esc_int[i], float(batch.esc_int[i][j]), rel_tol=1e-12)
        cur_s = electrical(s, d)
        cur_b = electrical(batch, da)
        for i in range(4):
            assert math.isclose(cur_s[i], float(cur_b[i][j]), rel_tol=1e-9)
    # The applied command of an open-loop ESC is the duty: it carries the excitation.
    assert abs(scalars[1].w[2] - scalars[0].w[2]) > 5.0


def _settle_rotor(d: Derived, u: float, kt_scale: float, b_add: float) -> tuple[float, float]:
    """One rotor at a fixed command and bus voltage after 3 s: (speed, phase current)."""
    kp, ki_dt, ke, kq, w_max, dt_j = d.rotor_consts
    v = hover_equilibrium(DEFAULT_PARAMS).bus_voltage_v
    inv_rw = 1.0 / d.r20
    w, integ, i_ph = 470.0, 0.0, 0.0
    for _ in range(3000):
        w, integ, _, i_ph, _, _ = rotor_step(
            w,
            u,
            0.0,
            integ,
            inv_rw,
            d.kt_nom * kt_scale,
            d.b0 + b_add,
            1.0,
            1.0,
            v,
            kp,
            ki_dt,
            ke,
            kq,
            w_max,
            dt_j,
            d.esc_duty,
        )
    return w, i_ph


@pytest.mark.parametrize("mode", ["speed", "duty"])
def test_at_a_fixed_command_a_thrust_loss_changes_nothing_and_friction_loads(mode: str) -> None:
    p = DEFAULT_PARAMS.with_esc_mode(mode)
    d = derive(p)
    u = p.hover_command()
    db = friction_for_fraction(0.05)
    w0, i0 = _settle_rotor(d, u, 1.0, 0.0)
    w_kt, i_kt = _settle_rotor(d, u, 0.9, 0.0)
    w_b, i_b = _settle_rotor(d, u, 1.0, db)
    # kT is the thrust coefficient only: the motor does not feel it.
    assert (w_kt, i_kt) == (w0, i0)
    ke, r, kq = d.ke, d.r20, d.kq
    if mode == "speed":
        # The loop holds the speed; the current pays for the friction torque.
        assert w_b == pytest.approx(w0, rel=1e-6)
        assert i_b - i0 == pytest.approx(w0 * db / ke, rel=1e-3)
    else:
        # Open loop: the back-EMF stiffness sets the speed drop, the current follows.
        dw = -w0 * db / (ke * ke / r + 2.0 * kq * w0 + d.b0)
        assert w_b - w0 == pytest.approx(dw, rel=0.01)
        assert (w_b - w0) / w0 == pytest.approx(-0.0036, abs=0.0002)
        assert i_b - i0 == pytest.approx(-ke * (w_b - w0) / r, rel=1e-3)
