"""The flight controller of the one model: a PX4-like cascade and its mixer.

The cascade runs at fixed rates (multiples of the physics step):
position P (50 Hz) -> velocity PI (50 Hz) -> thrust vector -> attitude P (250 Hz)
-> rate PID (500 Hz) -> mixer. The mixer allocates [roll, pitch, yaw, thrust]
with the inverse of the 4x4 allocation matrix, or, with yaw released
(DIAG_HOVER), [roll, pitch, thrust] with the pseudo-inverse of its 3x4 part;
both from :func:`sitl_sim.control.mixer.allocation`. Commands are thrusts turned
into normalised commands with the nominal thrust curve (the autopilot does not
know about faults): ``w = sqrt(f / kT)``, then ``u = w / w_max`` for a speed ESC,
or for a duty ESC the duty that holds ``w`` on the nominal motor at the nominal
hover bus voltage, ``u = (Ke w + R20 (kQ w^2 + b0 w) / Ke) / V_h`` (battery sag
and winding heating are left to the altitude loop, as an autopilot without
voltage compensation does). The excitation offset is added after that.

The functions read and write the controller's part of
:class:`sitl_sim.physics.core.CoreState` (integrators, setpoints, the Euler
attitude, ``u_cmd``) with the gains of :class:`sitl_sim.physics.core.Derived`,
written once in element-wise arithmetic like the plant (floats on the live path,
``(N,)`` arrays on the batch path, :mod:`sitl_sim.physics.ops`);
:func:`sitl_sim.physics.core.step` calls them every ``position_every``,
``attitude_every`` and ``rate_every`` physics steps.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sitl_sim.params import GRAVITY_M_S2
from sitl_sim.physics.ops import Ops

if TYPE_CHECKING:
    from sitl_sim.physics.core import CoreInputs, CoreState, Derived

__all__ = ["attitude_loop", "mix", "position_loop", "rate_loop_and_mixer"]

Num = Any  # float, or np.ndarray of shape (N,)


def position_loop(s: CoreState, inp: CoreInputs, d: Derived, ops: Ops) -> None:
    """Position P -> velocity PI -> thrust vector -> roll/pitch setpoints and thrust."""
    dt = d.dt_s * d.position_every
    vsx = d.pos_kp_xy * (inp.x_sp_m - s.px)
    vsy = d.pos_kp_xy * (inp.y_sp_m - s.py)
    vn = ops.sqrt(vsx * vsx + vsy * vsy)
    scale = ops.minimum(1.0, d.vmax_xy / ops.maximum(vn, 1e-9))
    vsx = vsx * scale
    vsy = vsy * scale
    vsz = ops.clip(d.pos_kp_z * (inp.z_sp_m - s.pz), -d.vmax_up, d.vmax_down)
    evx = vsx - s.vx
    evy = vsy - s.vy
    evz = vsz - s.vz
    fly = inp.flying
    # Integrators bounded (anti-windup) and held at zero on the ground.
    s.int_vx = ops.clip(s.int_vx + evx * dt, -2.0, 2.0) * fly
    s.int_vy = ops.clip(s.int_vy + evy * dt, -2.0, 2.0) * fly
    s.int_vz = ops.clip(s.int_vz + evz * dt, -2.0, 2.0) * fly
    ax = d.vel_kp_xy * evx + d.vel_ki_xy * s.int_vx
    ay = d.vel_kp_xy * evy + d.vel_ki_xy * s.int_vy
    az = d.vel_kp_z * evz + d.vel_ki_z * s.int_vz
    # Specific force demanded from the rotors (NED): f = a - g; keep it pointing up
    # with at least 30 % of gravity so the attitude stays defined.
    fx = ax
    fy = ay
    fz = ops.minimum(az - GRAVITY_M_S2, -0.3 * GRAVITY_M_S2)
    cy = ops.cos(s.att_yaw)
    sy = ops.sin(s.att_yaw)
    f_fwd = cy * fx + sy * fy
    f_right = -sy * fx + cy * fy
    s.pitch_sp = ops.clip(ops.atan2(-f_fwd, -fz), -d.max_tilt, d.max_tilt) * fly
    s.roll_sp = (
        ops.clip(ops.atan2(f_right, ops.sqrt(f_fwd * f_fwd + fz * fz)), -d.max_tilt, d.max_tilt)
        * fly
    )
    s.thrust_sp = d.mass_kg * ops.sqrt(fx * fx + fy * fy + fz * fz)


def attitude_loop(s: CoreState, inp: CoreInputs, d: Derived, ops: Ops) -> None:
    """Euler attitude from the quaternion, P control to body-rate setpoints."""
    qw, qx, qy, qz = s.qw, s.qx, s.qy, s.qz
    roll = ops.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = ops.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0)
    pitch = ops.atan2(sp, ops.sqrt(1.0 - sp * sp))
    yaw = ops.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    s.att_roll = roll
    s.att_pitch = pitch
    s.att_yaw = yaw
    ey = inp.yaw_sp_rad - yaw
    ey = ops.atan2(ops.sin(ey), ops.cos(ey))
    s.rate_sp_p = ops.clip(d.att_kp[0] * (s.roll_sp - roll), -3.0, 3.0)
    s.rate_sp_q = ops.clip(d.att_kp[1] * (s.pitch_sp - pitch), -3.0, 3.0)
    # The feed-forward is 0 unless a personality commands a yaw rate (x + 0.0 == x:
    # the generic vehicle and the batch are unchanged to the bit).
    s.rate_sp_r = ops.clip(d.att_kp[2] * ey + inp.yaw_rate_ff_rad_s, -1.5, 1.5)


def rate_loop_and_mixer(s: CoreState, inp: CoreInputs, d: Derived, ops: Ops) -> None:
    """Rate PID -> torques -> allocation -> normalised motor commands."""
    dt = d.dt_s * d.rate_every
    fly = inp.flying
    keep_yaw = 1.0 - inp.yaw_release
    ep = s.rate_sp_p - s.p
    eq = s.rate_sp_q - s.q
    er = s.rate_sp_r - s.r
    s.int_p = ops.clip(s.int_p + ep * dt, -0.5, 0.5) * fly
    s.int_q = ops.clip(s.int_q + eq * dt, -0.5, 0.5) * fly
    s.int_r = ops.clip(s.int_r + er * dt, -0.5, 0.5) * (fly * keep_yaw)
    # Derivative on the measurement (no setpoint kick).
    dp = (s.prev_p - s.p) / dt
    dq = (s.prev_q - s.q) / dt
    s.prev_p = s.p
    s.prev_q = s.q
    s.prev_r = s.r
    tx = d.ixx * (d.rate_kp[0] * ep + d.rate_ki[0] * s.int_p + d.rate_kd[0] * dp) * fly
    ty = d.iyy * (d.rate_kp[1] * eq + d.rate_ki[1] * s.int_q + d.rate_kd[1] * dq) * fly
    tz = d.izz * (d.rate_kp[2] * er + d.rate_ki[2] * s.int_r) * (fly * keep_yaw)
    thrust = s.thrust_sp * fly
    rel = inp.yaw_release
    if ops.stacked:
        s.u_cmd = mix(d.alloc_cols, tx, ty, tz, thrust, rel, fly, d, ops)
    else:
        for i in range(d.n):
            s.u_cmd[i] = mix(d.alloc_rows[i], tx, ty, tz, thrust, rel, fly, d, ops)


def mix(
    coef: tuple[Num, ...],
    tx: Num,
    ty: Num,
    tz: Num,
    thrust: Num,
    rel: Num,
    fly: Num,
    d: Derived,
    ops: Ops,
) -> Num:
    """Allocate torques and thrust to one rotor (scalar coefficients) or all ((n, 1) columns).

    ``coef`` = the rotor's row of the full allocation (roll, pitch, yaw, thrust)
    followed by its row of the yaw-released one (roll, pitch, thrust).
    """
    a0, a1, a2, a3, b0, b1, b2 = coef
    f_full = a0 * tx + a1 * ty + a2 * tz + a3 * thrust
    f_red = b0 * tx + b1 * ty + b2 * thrust
    f = f_full + rel * (f_red - f_full)
    # The autopilot's thrust curve is the nominal one: it knows nothing of faults.
    if d.esc_duty:
        w = ops.sqrt(ops.maximum(f, 0.0) * (1.0 / d.kt_nom))
        c1, c2 = d.duty_curve
        u = w * (c1 + c2 * w)
    else:
        u = ops.sqrt(ops.maximum(f, 0.0) * (1.0 / d.kt_nom)) * (1.0 / d.w_max)
    return ops.clip(u, d.idle, 1.0) * fly + d.idle * (1.0 - fly)
