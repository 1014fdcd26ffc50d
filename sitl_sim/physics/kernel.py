"""The plant of the one model and its step, written once for the compiler and the interpreter.

Plain scalar arithmetic on the flat vectors of :mod:`sitl_sim.physics.layout`:
numba compiles it (nopython, cached on disk, so a process starts warm after the
first), and without numba (or with ``ROTOR_HEALTH_JIT=0``) the same source runs in
CPython on lists of floats. One vehicle is one call of :func:`step_kernel` (the
live emulator); a batch is :func:`step_batch`, or :func:`hover_batch` for the
campaign's excited hover: a parallel loop over vehicles calling the same step. A
test runs the compiled and the interpreted step on the same inputs and compares.

The arithmetic keeps the order of the model as first written with one variable
per quantity (plant here, the cascade in :mod:`sitl_sim.control.cascade`; the
equations are in :mod:`sitl_sim.physics.core`). No fast-math: compiled and
interpreted runs agree to rounding (in practice to the bit; both call the
platform's libm for sin, cos and atan2).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sitl_sim.control.cascade import attitude_loop, position_loop, rate_loop_and_mixer
from sitl_sim.physics.layout import (
    AMBIENT,
    ARMED,
    C_ATT_EVERY,
    C_B0,
    C_CAPACITY,
    C_CELLS,
    C_DT,
    C_DT_IXX,
    C_DT_IYY,
    C_DT_IZZ,
    C_DT_J,
    C_ESC_DUTY,
    C_ESC_KI_DT,
    C_ESC_KP,
    C_ESC_KSW,
    C_ESC_Q_W,
    C_ESC_R,
    C_G,
    C_IXX_M_IZZ,
    C_IYY_M_IXX,
    C_IZZ_M_IYY,
    C_KE,
    C_KQ,
    C_KT_NOM,
    C_LIN,
    C_MASS,
    C_N,
    C_OCV0,
    C_OCV1,
    C_OCV2,
    C_OCV3,
    C_POS_EVERY,
    C_QUAD,
    C_R20,
    C_R_INT,
    C_R_TH,
    C_RATE_EVERY,
    C_ROT_X,
    C_ROT_Y,
    C_ROT_Z,
    C_SLOW_EVERY,
    C_T_AMB,
    C_TEMPCO,
    C_TH,
    C_W_MAX,
    COMPILED,
    DENSITY,
    ESC_ON,
    F_B,
    F_ESC_INT,
    F_I_DC,
    F_I_PH,
    F_INV_RW,
    F_KT,
    F_Q_DC,
    F_TEMP,
    F_U,
    F_U_CMD,
    F_U_INT,
    F_W,
    FLYING,
    G_NEG_SJ,
    G_NEG_Y,
    G_SPIN,
    G_X,
    I_FRIC,
    I_KT,
    I_OFF,
    NG,
    NS,
    NU,
    PAYLOAD,
    PX,
    PY,
    PZ,
    QW,
    QX,
    QY,
    QZ,
    SOC,
    STEP_COUNT,
    T_S,
    V_BUS,
    VX,
    VY,
    VZ,
    X_SP,
    Y_SP,
    Z_SP,
    P,
    Q,
    R,
    clip,
    ijit,
    jit,
    pjit,
    prange,
)

__all__ = [
    "electrical_kernel",
    "hover_batch",
    "rotor_step",
    "steady_now",
    "step_batch",
    "step_kernel",
    "warm_up",
]


@ijit
def _dc_input(x: Any, c: Any, n: int, i: int) -> float:
    """ESC ``i``'s DC input current [A] at the state ``x``.

    ``I_dc = ((Ke w + R i) i + P_q + R_esc i^2 + k_sw V |i|) / V``.
    """
    v = x[V_BUS]
    i_ph = x[NS + F_I_PH * n + i]
    r_w = c[C_R20] * (1.0 + c[C_TEMPCO] * (x[NS + F_TEMP * n + i] - 20.0))
    p_in = (c[C_KE] * x[NS + F_W * n + i] + (r_w + c[C_ESC_R]) * i_ph) * i_ph
    p_in = p_in + x[ESC_ON] * c[C_ESC_Q_W] + c[C_ESC_KSW] * v * abs(i_ph)
    return p_in * (1.0 / v)  # type: ignore[no-any-return]


@ijit
def _electrical(x: Any, c: Any, n: int, out: Any, out0: int) -> None:
    """DC input currents into ``out[out0 : out0 + n]`` (:func:`_dc_input` per ESC)."""
    for i in range(n):
        out[out0 + i] = _dc_input(x, c, n, i)


@ijit
def _slow_update(x: Any, u: Any, c: Any, n: int, dt: float) -> None:
    """Battery, bus voltage, temperatures and per-rotor coefficients (every 5 ms).

    These states have time constants of seconds to minutes (charge, heat) or are
    driven by them (winding resistance); at 200 Hz the bus voltage still resolves
    the 5 Hz excitation, and the step costs a third less. Telemetry recomputes the
    DC currents exactly when it samples (:func:`electrical_kernel`).
    """
    x[ESC_ON] = u[ARMED]
    # The currents of this instant, stored as the ESCs' DC input.
    _electrical(x, c, n, x, NS + F_I_DC * n)
    i_total = 0.0 * x[V_BUS]
    t_amb = c[C_T_AMB] + u[AMBIENT]
    rho_ratio = u[DENSITY]
    r20 = c[C_R20]
    tempco = c[C_TEMPCO]
    for i in range(n):
        i_ph = x[NS + F_I_PH * n + i]
        temp = x[NS + F_TEMP * n + i]
        r_w = r20 * (1.0 + tempco * (temp - 20.0))
        p_loss = (r_w + c[C_ESC_R]) * i_ph * i_ph + x[ESC_ON] * c[C_ESC_Q_W]
        p_loss = p_loss + c[C_ESC_KSW] * x[V_BUS] * abs(i_ph)
        temp_new = temp + (p_loss - (temp - t_amb) / c[C_R_TH]) * (dt / c[C_TH])
        x[NS + F_TEMP * n + i] = temp_new
        x[NS + F_INV_RW * n + i] = 1.0 / (r20 * (1.0 + tempco * (temp_new - 20.0)))
        x[NS + F_KT * n + i] = c[C_KT_NOM] * u[NU + I_KT * n + i] * rho_ratio
        x[NS + F_B * n + i] = c[C_B0] + u[NU + I_FRIC * n + i]
        i_total = i_total + x[NS + F_I_DC * n + i]
    soc = x[SOC] - i_total * (dt / c[C_CAPACITY])
    x[SOC] = soc
    x[V_BUS] = c[C_CELLS] * (
        c[C_OCV0] + soc * (c[C_OCV1] + soc * (c[C_OCV2] + soc * c[C_OCV3]))
    ) - c[C_R_INT] * (i_total)


@ijit
def rotor_step(
    w: float,
    u_cmd: float,
    offset: float,
    integ: float,
    inv_rw: float,
    kt: float,
    b: float,
    armed: float,
    fly: float,
    v: float,
    kp: float,
    ki_dt: float,
    ke: float,
    kq: float,
    w_max: float,
    dt_j: float,
    open_loop: bool,
) -> tuple[float, float, float, float, float, float]:
    """One physics step of motor + ESC for one rotor.

    ``open_loop``: a duty ESC (the command is the duty cycle), else a speed ESC
    (PI on the duty with back-EMF feed-forward, gains ``kp``, ``ki_dt``).

    Returns the new speed [rad/s], ESC integrator, applied command, phase current
    [A], and the rotor's thrust [N] and yaw reaction torque [N m] (without the
    spin sign: the caller applies it), the last two at the speed it started with.
    """
    cmd = clip(u_cmd + offset * fly, 0.0, 1.0) * armed
    if open_loop:
        duty = cmd
        # The speed loop's integrator at this duty and speed (bumpless switch back).
        integ_new = clip(duty - w * (ke / v), -0.5, 0.5) * armed
    else:
        w_ref = cmd * w_max
        e = w_ref - w
        duty = clip(w_ref * (ke / v) + kp * e + integ, 0.0, 1.0)
        # Integrator clamping (anti-windup) and reset while disarmed.
        integ_new = clip(integ + ki_dt * e, -0.5, 0.5) * armed
    # A disarmed ESC leaves the phases floating: no current.
    i_ph = (duty * v - ke * w) * inv_rw * armed
    tau_em = ke * i_ph
    t_fric = b * w
    w_new = w + (tau_em - kq * w * w - t_fric) * dt_j
    return (w_new if w_new > 0.0 else 0.0), integ_new, cmd, i_ph, kt * w * w, tau_em - t_fric


# --------------------------------------------------------------------- step
@jit
def step_kernel(x: Any, u: Any, c: Any, g: Any, n_steps: int) -> None:
    """Advance one vehicle's state ``x`` by ``n_steps`` physics steps, in place.

    The inputs ``u`` are held for the span (the live vehicle changes them between
    calls); see :func:`_advance` for the parameters and the method.
    """
    _advance(x, u, c, g, n_steps, None, None, None, 0, 0, 0)


@jit
def _advance(
    x: Any,
    u: Any,
    c: Any,
    g: Any,
    n_steps: int,
    exc: Any,
    pattern: Any,
    rec: Any,
    to_sample: int,
    every: int,
    sample: int,
) -> None:
    """Advance one vehicle's state ``x`` by ``n_steps`` physics steps, in place.

    Parameters
    ----------
    x
        State vector (``state_size(n)`` floats), changed in place.
    u
        Input vector (``input_size(n)`` floats), read only (but the offsets with ``exc``).
    c, g
        Constants and the per-rotor table of :class:`~sitl_sim.physics.core.Derived`.
    n_steps
        Whole steps of ``c[C_DT]`` seconds.
    exc, pattern
        With ``exc`` (``n_steps`` values, or None), the ``s``-th step of the span
        starts by setting the offsets to ``exc[s] * pattern`` (the campaign's
        excitation, one table for every vehicle); None: ``u``'s offsets are held.
    rec, to_sample, every, sample
        With ``rec`` (``(7, n_samples, n)``, or None), the telemetry after the
        ``to_sample``-th step of the span and then after every ``every``-th goes
        to ``rec[:, sample]``, ``rec[:, sample + 1]``, ... (:func:`_sample`); the
        sampling runs in the step loop, as the excitation does, so a whole slice
        of the campaign's hover is one call (a call per sample cost a fifth of
        the batch's time in loop set-up).

    Notes
    -----
    Semi-implicit Euler: the rotor speeds and body rates first, then attitude and
    position with the new values; the slow states every ``slow_every`` steps and
    the controller's loops at their own periods, all before the plant step that
    starts at their instant. See :mod:`sitl_sim.physics.core` for the model.
    """
    n = int(c[C_N])
    dt = c[C_DT]
    grav = c[C_G]
    slow_every = int(c[C_SLOW_EVERY])
    pos_every = int(c[C_POS_EVERY])
    att_every = int(c[C_ATT_EVERY])
    rate_every = int(c[C_RATE_EVERY])
    kp = c[C_ESC_KP]
    ki_dt = c[C_ESC_KI_DT]
    ke = c[C_KE]
    # Rotor drag torque scales with the air density, as the thrust does (kt).
    kq = c[C_KQ] * u[DENSITY]
    w_max = c[C_W_MAX]
    dt_j = c[C_DT_J]
    open_loop = c[C_ESC_DUTY] > 0.5
    inv_m_dt = dt / (c[C_MASS] + u[PAYLOAD])
    iw = NS + F_W * n
    iint = NS + F_ESC_INT * n
    iph = NS + F_I_PH * n
    irw = NS + F_INV_RW * n
    ikt = NS + F_KT * n
    ib = NS + F_B * n
    iu = NS + F_U * n
    iuc = NS + F_U_CMD * n
    iq = NS + F_Q_DC * n
    iui = NS + F_U_INT * n
    itemp = NS + F_TEMP * n
    ioff = NU + I_OFF * n
    r20 = c[C_R20]
    tempco = c[C_TEMPCO]
    esc_r = c[C_ESC_R]
    esc_q_w = c[C_ESC_Q_W]
    ksw = c[C_ESC_KSW]
    k = int(x[STEP_COUNT])
    # Each loop's phase, counted rather than taken modulo at every step (an
    # integer division per loop and step was a third of the step's cost).
    ph_slow = k % slow_every
    ph_pos = k % pos_every
    ph_att = k % att_every
    ph_rate = k % rate_every
    for s in range(n_steps):
        # ``is None`` on an argument: numba compiles only the branch the call takes.
        if exc is not None:
            e = exc[s]
            for i in range(n):
                u[ioff + i] = e * pattern[i]
        if ph_slow == 0:
            _slow_update(x, u, c, n, dt * slow_every)
        if ph_pos == 0:
            position_loop(x, u, c)
        if ph_att == 0:
            attitude_loop(x, u, c)
        if ph_rate == 0:
            rate_loop_and_mixer(x, u, c, g, n)
        ph_slow = 0 if ph_slow + 1 == slow_every else ph_slow + 1
        ph_pos = 0 if ph_pos + 1 == pos_every else ph_pos + 1
        ph_att = 0 if ph_att + 1 == att_every else ph_att + 1
        ph_rate = 0 if ph_rate + 1 == rate_every else ph_rate + 1

        armed = u[ARMED]
        fly = u[FLYING]
        v = x[V_BUS]
        # The DC input current's step constants (bus voltage, ESC on, winding
        # temperature change only in the slow update).
        esc_q = x[ESC_ON] * esc_q_w
        ksw_v = ksw * v
        inv_v = 1.0 / v
        thrust_total = 0.0
        tau_x = 0.0
        tau_y = 0.0
        tau_z = 0.0
        h_z = 0.0
        for i in range(n):
            w = x[iw + i]
            w_new, integ, cmd, i_ph, f, t_yaw = rotor_step(
                w,
                x[iuc + i],
                u[ioff + i],
                x[iint + i],
                x[irw + i],
                x[ikt + i],
                x[ib + i],
                armed,
                fly,
                v,
                kp,
                ki_dt,
                ke,
                kq,
                w_max,
                dt_j,
                open_loop,
            )
            x[iw + i] = w_new
            x[iint + i] = integ
            x[iu + i] = cmd
            x[iph + i] = i_ph
            # The ESC's charge and the applied command integrated at every step
            # (the rectangle of each step's end value, what a telemetry sample
            # there reads), so that a report can carry its interval's mean
            # exactly: integrated every 5 ms with the slow states, the charge
            # itself would alias the current's step-to-step content.
            # _dc_input's expression, term for term (the same bits), on the
            # hoisted constants: calling it per rotor and step cost the batch
            # 44 % of its throughput (bench_physics, 15,007 -> 8,368 vehicle-s/s).
            r_w = r20 * (1.0 + tempco * (x[itemp + i] - 20.0))
            p_in = (ke * w_new + (r_w + esc_r) * i_ph) * i_ph
            p_in = p_in + esc_q + ksw_v * abs(i_ph)
            x[iq + i] = x[iq + i] + p_in * inv_v * dt
            x[iui + i] = x[iui + i] + cmd * dt
            o = i * NG
            thrust_total = thrust_total + f
            tau_x = tau_x + g[o + G_NEG_Y] * f
            tau_y = tau_y + g[o + G_X] * f
            tau_z = tau_z + g[o + G_SPIN] * t_yaw
            h_z = h_z + g[o + G_NEG_SJ] * w

        # Rotational dynamics (body frame), then attitude with the new rates.
        p = x[P]
        q = x[Q]
        r = x[R]
        p = p + (tau_x - q * r * c[C_IZZ_M_IYY] - q * h_z - c[C_ROT_X] * p) * c[C_DT_IXX]
        q = q + (tau_y - r * p * c[C_IXX_M_IZZ] + p * h_z - c[C_ROT_Y] * q) * c[C_DT_IYY]
        r = r + (tau_z - p * q * c[C_IYY_M_IXX] - c[C_ROT_Z] * r) * c[C_DT_IZZ]
        qw = x[QW]
        qx = x[QX]
        qy = x[QY]
        qz = x[QZ]
        hdt = 0.5 * dt
        nqw = qw - hdt * (qx * p + qy * q + qz * r)
        nqx = qx + hdt * (qw * p + qy * r - qz * q)
        nqy = qy + hdt * (qw * q - qx * r + qz * p)
        nqz = qz + hdt * (qw * r + qx * q - qy * p)

        # Translational dynamics (NED).
        vx = x[VX]
        vy = x[VY]
        vz = x[VZ]
        drag = c[C_LIN] + c[C_QUAD] * math.sqrt(vx * vx + vy * vy + vz * vz)
        # Third column of R(q): the body z axis in the world frame.
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vx = vx - (r13 * thrust_total + drag * vx) * inv_m_dt
        vy = vy - (r23 * thrust_total + drag * vy) * inv_m_dt
        vz = vz + grav * dt - (r33 * thrust_total + drag * vz) * inv_m_dt
        px = x[PX] + vx * dt
        py = x[PY] + vy * dt
        pz = x[PZ] + vz * dt

        # Ground contact (unilateral): no sinking, no sliding, no tipping.
        if pz >= 0.0:
            pz = pz * 0.0
            vz = vz if vz < 0.0 else 0.0
            vx = vx * 0.0
            vy = vy * 0.0
            p = p * 0.0
            q = q * 0.0
            r = r * 0.0
            nqx = nqx * 0.0
            nqy = nqy * 0.0
        norm = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        x[QW] = nqw * norm
        x[QX] = nqx * norm
        x[QY] = nqy * norm
        x[QZ] = nqz * norm
        x[P] = p
        x[Q] = q
        x[R] = r
        x[VX] = vx
        x[VY] = vy
        x[VZ] = vz
        x[PX] = px
        x[PY] = py
        x[PZ] = pz
        k += 1
        x[STEP_COUNT] = float(k)
        x[T_S] = k * dt
        if rec is not None:
            to_sample -= 1
            if to_sample == 0 and sample < rec.shape[1]:
                _sample(x, c, n, rec, sample)
                sample += 1
                to_sample = every


@jit
def steady_now(
    x: Any,
    u: Any,
    speed_max_m_s: float,
    tilt_max_rad: float,
    rate_max_rad_s: float,
    pos_err_max_m: float,
) -> bool:
    """Holding position, level and calm at this instant (the live vehicle's steady-hover test).

    Speed under ``speed_max_m_s``, roll and pitch (from the quaternion) under
    ``tilt_max_rad``, roll/pitch rate under ``rate_max_rad_s`` and the distance to
    the position setpoint under ``pos_err_max_m``.
    """
    vx = x[VX]
    vy = x[VY]
    vz = x[VZ]
    qw = x[QW]
    qx = x[QX]
    qy = x[QY]
    qz = x[QZ]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0)
    pitch = math.asin(sp)
    rate = math.sqrt(x[P] * x[P] + x[Q] * x[Q])
    dx = x[PX] - u[X_SP]
    dy = x[PY] - u[Y_SP]
    dz = x[PZ] - u[Z_SP]
    perr = math.sqrt(dx * dx + dy * dy + dz * dz)
    return (
        speed < speed_max_m_s
        and abs(roll) < tilt_max_rad
        and abs(pitch) < tilt_max_rad
        and rate < rate_max_rad_s
        and perr < pos_err_max_m
    )


@jit
def electrical_kernel(x: Any, c: Any, out: Any) -> None:
    """Each ESC's DC input current [A] at the state ``x``, into ``out`` (``n`` floats)."""
    _electrical(x, c, int(c[C_N]), out, 0)


@pjit
def _step_batch_compiled(xs: Any, us: Any, c: Any, g: Any, n_steps: int) -> None:
    for j in prange(xs.shape[0]):
        step_kernel(xs[j], us[j], c, g, n_steps)


@jit
def _sample(x: Any, c: Any, n: int, rec: Any, j: int) -> None:
    """The telemetry of state ``x`` into ``rec[:, j]``: speed [rad/s] (field 0), bus
    voltage [V] (2), temperature [degC] (4), charge since boot [A s] (5) and applied
    command's integral since boot [s] (6) of every rotor. Fields 1 and 3 are the
    caller's: each sample interval's mean current and command, from the last two
    (``sitl_sim.batch``); a point sample there would only be overwritten."""
    for i in range(n):
        rec[5, j, i] = x[NS + F_Q_DC * n + i]
        rec[6, j, i] = x[NS + F_U_INT * n + i]
        rec[0, j, i] = x[NS + F_W * n + i]
        rec[2, j, i] = x[V_BUS]
        rec[4, j, i] = x[NS + F_TEMP * n + i]


@jit
def _excitation_table(c: Any, amp: float, w_e: float, k0: int, k1: int) -> Any:
    """``amp sin(w_e t_s)`` at the start of steps ``k0 .. k1 - 1`` (``t_s = k dt``).

    The same for every vehicle of a batch: computed once per slice rather than
    once per vehicle and step (a sine per step was a sixth of the step's cost),
    with the step's own time arithmetic (``k * dt``, as ``x[T_S]`` holds it), so
    the offsets are bit for bit those of the live vehicle's time base.
    """
    dt = c[C_DT]
    out = np.empty(k1 - k0)
    for k in range(k0, k1):
        out[k - k0] = amp * math.sin(w_e * (k * dt))
    return out


@jit
def _hover_one(
    x: Any,
    u: Any,
    c: Any,
    g: Any,
    pattern: Any,
    exc: Any,
    k0: int,
    k1: int,
    settle_steps: int,
    every: int,
    rec: Any,
) -> None:
    """Steps ``k0 .. k1 - 1`` of the campaign's excited hover for one vehicle.

    The offset of the step ``k`` is ``exc[k - k0] pattern`` (:func:`_excitation_table`).
    After ``settle_steps``, every ``every`` steps a sample goes to
    ``rec[field, sample, rotor]`` (:func:`_sample`): sample ``j`` is the state
    after step ``settle_steps + (j + 1) every``.
    """
    if k0 < settle_steps + every:
        m_next = settle_steps + every
    else:
        m_next = settle_steps + ((k0 - settle_steps) // every + 1) * every
    j = (m_next - settle_steps) // every - 1
    _advance(x, u, c, g, k1 - k0, exc, pattern, rec, m_next - k0, every, j)


def _hover_batch_loop(parallel: bool) -> Any:
    """The hover batch's loop over vehicles: numba's threads (``prange``), or one after the other.

    One source for both (the serial one is what a campaign's worker process,
    one per core, runs), compiled by the decorator the flag picks.
    """
    loop = prange if parallel else range

    def hover_vehicles(
        xs: Any,
        us: Any,
        c: Any,
        g: Any,
        pattern: Any,
        amp: float,
        w_e: float,
        k0: int,
        k1: int,
        settle_steps: int,
        every: int,
        rec: Any,
    ) -> None:
        exc = _excitation_table(c, amp, w_e, k0, k1)
        for j in loop(xs.shape[0]):
            _hover_one(xs[j], us[j], c, g, pattern, exc, k0, k1, settle_steps, every, rec[:, j])

    hover_vehicles.__name__ = hover_vehicles.__qualname__ = (
        "hover_vehicles_parallel" if parallel else "hover_vehicles_serial"
    )
    return (pjit if parallel else jit)(hover_vehicles)


_hover_batch_compiled = _hover_batch_loop(parallel=True)
_hover_batch_serial = _hover_batch_loop(parallel=False)


def step_batch(xs: Any, us: Any, c: Any, g: Any, n_steps: int) -> None:
    """:func:`step_kernel` on every row of ``xs`` (``(N, NX)``) with ``us`` (``(N, NU)``).

    Compiled: a parallel loop over vehicles (numba's thread pool). Interpreted:
    one vehicle at a time on lists of floats.
    """
    if COMPILED:
        _step_batch_compiled(xs, us, c, g, n_steps)
        return
    cl, gl = c.tolist(), g.tolist()
    for j in range(xs.shape[0]):
        row = xs[j].tolist()
        step_kernel(row, us[j].tolist(), cl, gl, n_steps)
        xs[j] = row


def hover_batch(
    xs: Any,
    us: Any,
    c: Any,
    g: Any,
    pattern: Any,
    amp: float,
    w_e: float,
    k0: int,
    k1: int,
    settle_steps: int,
    every: int,
    rec: Any,
    *,
    parallel: bool = True,
) -> None:
    """Steps ``k0 .. k1 - 1`` of the excited hover of every vehicle (see :func:`_hover_one`).

    ``rec`` is ``(7, N, n_samples, n)`` (one contiguous block per field); ``us``
    rows are changed (the offsets).
    ``parallel``: over numba's threads (else one vehicle after the other).
    """
    if COMPILED:
        run = _hover_batch_compiled if parallel else _hover_batch_serial
        run(xs, us, c, g, pattern, amp, w_e, k0, k1, settle_steps, every, rec)
        return
    cl, gl, pl = c.tolist(), g.tolist(), [float(v) for v in pattern]
    exc = _excitation_table(cl, amp, w_e, k0, k1).tolist()
    for j in range(xs.shape[0]):
        row, urow = xs[j].tolist(), us[j].tolist()
        _hover_one(row, urow, cl, gl, pl, exc, k0, k1, settle_steps, every, rec[:, j])
        xs[j] = row
        us[j] = urow


def warm_up(batch: bool = True) -> None:
    """Compile (or load from the cache) every entry point of the model now.

    A process that starts other processes (the test suite, a campaign) calls it
    first, so they find the cache filled instead of compiling side by side.
    """
    from sitl_sim.params import DEFAULT_PARAMS
    from sitl_sim.physics.core import derive, initial_state
    from sitl_sim.physics.layout import input_size

    d = derive(DEFAULT_PARAMS)
    n = d.n
    x = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.5).values
    u = np.zeros(input_size(n))
    step_kernel(x, u, d.consts, d.rotor_table, 1)
    electrical_kernel(x, d.consts, np.empty(n))
    steady_now(x, u, 0.25, 0.1, 0.3, 0.5)
    if batch:
        xs = np.ascontiguousarray(x[None, :])
        us = np.ascontiguousarray(u[None, :])
        step_batch(xs, us, d.consts, d.rotor_table, 1)
        rec = np.empty((7, 1, 1, n))
        for parallel in (True, False):
            hover_batch(
                xs,
                us,
                d.consts,
                d.rotor_table,
                np.zeros(n),
                0.0,
                1.0,
                0,
                1,
                0,
                1,
                rec,
                parallel=parallel,
            )
