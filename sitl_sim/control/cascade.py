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

The functions read and write the controller's part of the state vector
(integrators, setpoints, the Euler attitude, ``u_cmd``; layout in
:mod:`sitl_sim.physics.layout`) with the gains of the constants vector, in the
scalar arithmetic of the plant, compiled with it or interpreted with it;
:func:`sitl_sim.physics.kernel.step_kernel` calls them every ``position_every``,
``attitude_every`` and ``rate_every`` physics steps.
"""

from __future__ import annotations

import math
from typing import Any

from sitl_sim.physics.layout import (
    ATT_PITCH,
    ATT_ROLL,
    ATT_YAW,
    C_ATT_KP_X,
    C_ATT_KP_Y,
    C_ATT_KP_Z,
    C_DT,
    C_DUTY_C1,
    C_DUTY_C2,
    C_ESC_DUTY,
    C_G,
    C_IDLE,
    C_IXX,
    C_IYY,
    C_IZZ,
    C_KT_NOM,
    C_MASS,
    C_MAX_TILT,
    C_POS_EVERY,
    C_POS_KP_XY,
    C_POS_KP_Z,
    C_RATE_EVERY,
    C_RATE_KD_X,
    C_RATE_KD_Y,
    C_RATE_KI_X,
    C_RATE_KI_Y,
    C_RATE_KI_Z,
    C_RATE_KP_X,
    C_RATE_KP_Y,
    C_RATE_KP_Z,
    C_VEL_KI_XY,
    C_VEL_KI_Z,
    C_VEL_KP_XY,
    C_VEL_KP_Z,
    C_VMAX_DOWN,
    C_VMAX_UP,
    C_VMAX_XY,
    C_W_MAX,
    F_U_CMD,
    FLYING,
    G_A0,
    G_A1,
    G_A2,
    G_A3,
    G_R0,
    G_R1,
    G_R2,
    INT_P,
    INT_Q,
    INT_R,
    INT_VX,
    INT_VY,
    INT_VZ,
    NG,
    NS,
    PITCH_SP,
    PREV_P,
    PREV_Q,
    PREV_R,
    PX,
    PY,
    PZ,
    QW,
    QX,
    QY,
    QZ,
    RATE_SP_P,
    RATE_SP_Q,
    RATE_SP_R,
    ROLL_SP,
    THRUST_SP,
    VX,
    VY,
    VZ,
    X_SP,
    Y_SP,
    YAW_RATE_FF,
    YAW_RELEASE,
    YAW_SP,
    Z_SP,
    P,
    Q,
    R,
    clip,
    ijit,
)

__all__ = ["attitude_loop", "mix", "position_loop", "rate_loop_and_mixer"]


@ijit
def position_loop(x: Any, u: Any, c: Any) -> None:
    """Position P -> velocity PI -> thrust vector -> roll/pitch setpoints and thrust."""
    dt = c[C_DT] * c[C_POS_EVERY]
    g = c[C_G]
    vsx = c[C_POS_KP_XY] * (u[X_SP] - x[PX])
    vsy = c[C_POS_KP_XY] * (u[Y_SP] - x[PY])
    vn = math.sqrt(vsx * vsx + vsy * vsy)
    vn_floor = vn if vn > 1e-9 else 1e-9
    ratio = c[C_VMAX_XY] / vn_floor
    scale = 1.0 if ratio > 1.0 else ratio
    vsx = vsx * scale
    vsy = vsy * scale
    vsz = clip(c[C_POS_KP_Z] * (u[Z_SP] - x[PZ]), -c[C_VMAX_UP], c[C_VMAX_DOWN])
    evx = vsx - x[VX]
    evy = vsy - x[VY]
    evz = vsz - x[VZ]
    fly = u[FLYING]
    # Integrators bounded (anti-windup) and held at zero on the ground.
    x[INT_VX] = clip(x[INT_VX] + evx * dt, -2.0, 2.0) * fly
    x[INT_VY] = clip(x[INT_VY] + evy * dt, -2.0, 2.0) * fly
    x[INT_VZ] = clip(x[INT_VZ] + evz * dt, -2.0, 2.0) * fly
    ax = c[C_VEL_KP_XY] * evx + c[C_VEL_KI_XY] * x[INT_VX]
    ay = c[C_VEL_KP_XY] * evy + c[C_VEL_KI_XY] * x[INT_VY]
    az = c[C_VEL_KP_Z] * evz + c[C_VEL_KI_Z] * x[INT_VZ]
    # Specific force demanded from the rotors (NED): f = a - g, kept pointing up
    # with at least 30 % of gravity so the attitude stays defined.
    fx = ax
    fy = ay
    fz_raw = az - g
    fz_cap = -0.3 * g
    fz = fz_raw if fz_raw < fz_cap else fz_cap
    cy = math.cos(x[ATT_YAW])
    sy = math.sin(x[ATT_YAW])
    f_fwd = cy * fx + sy * fy
    f_right = -sy * fx + cy * fy
    tilt = c[C_MAX_TILT]
    x[PITCH_SP] = clip(math.atan2(-f_fwd, -fz), -tilt, tilt) * fly
    x[ROLL_SP] = clip(math.atan2(f_right, math.sqrt(f_fwd * f_fwd + fz * fz)), -tilt, tilt) * fly
    x[THRUST_SP] = c[C_MASS] * math.sqrt(fx * fx + fy * fy + fz * fz)


@ijit
def attitude_loop(x: Any, u: Any, c: Any) -> None:
    """Euler attitude from the quaternion, P control to body-rate setpoints."""
    qw = x[QW]
    qx = x[QX]
    qy = x[QY]
    qz = x[QZ]
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0)
    pitch = math.atan2(sp, math.sqrt(1.0 - sp * sp))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    x[ATT_ROLL] = roll
    x[ATT_PITCH] = pitch
    x[ATT_YAW] = yaw
    ey = u[YAW_SP] - yaw
    ey = math.atan2(math.sin(ey), math.cos(ey))
    x[RATE_SP_P] = clip(c[C_ATT_KP_X] * (x[ROLL_SP] - roll), -3.0, 3.0)
    x[RATE_SP_Q] = clip(c[C_ATT_KP_Y] * (x[PITCH_SP] - pitch), -3.0, 3.0)
    # The feed-forward is 0 unless a personality commands a yaw rate.
    x[RATE_SP_R] = clip(c[C_ATT_KP_Z] * ey + u[YAW_RATE_FF], -1.5, 1.5)


@ijit
def rate_loop_and_mixer(x: Any, u: Any, c: Any, g: Any, n: int) -> None:
    """Rate PID -> torques -> allocation -> normalised motor commands."""
    dt = c[C_DT] * c[C_RATE_EVERY]
    fly = u[FLYING]
    keep_yaw = 1.0 - u[YAW_RELEASE]
    p = x[P]
    q = x[Q]
    r = x[R]
    ep = x[RATE_SP_P] - p
    eq = x[RATE_SP_Q] - q
    er = x[RATE_SP_R] - r
    x[INT_P] = clip(x[INT_P] + ep * dt, -0.5, 0.5) * fly
    x[INT_Q] = clip(x[INT_Q] + eq * dt, -0.5, 0.5) * fly
    x[INT_R] = clip(x[INT_R] + er * dt, -0.5, 0.5) * (fly * keep_yaw)
    # Derivative on the measurement (no setpoint kick).
    dp = (x[PREV_P] - p) / dt
    dq = (x[PREV_Q] - q) / dt
    x[PREV_P] = p
    x[PREV_Q] = q
    x[PREV_R] = r
    tx = c[C_IXX] * (c[C_RATE_KP_X] * ep + c[C_RATE_KI_X] * x[INT_P] + c[C_RATE_KD_X] * dp) * fly
    ty = c[C_IYY] * (c[C_RATE_KP_Y] * eq + c[C_RATE_KI_Y] * x[INT_Q] + c[C_RATE_KD_Y] * dq) * fly
    tz = c[C_IZZ] * (c[C_RATE_KP_Z] * er + c[C_RATE_KI_Z] * x[INT_R]) * (fly * keep_yaw)
    thrust = x[THRUST_SP] * fly
    rel = u[YAW_RELEASE]
    for i in range(n):
        x[NS + F_U_CMD * n + i] = mix(g, i * NG, tx, ty, tz, thrust, rel, fly, c)


@ijit
def mix(
    g: Any,
    o: int,
    tx: float,
    ty: float,
    tz: float,
    thrust: float,
    rel: float,
    fly: float,
    c: Any,
) -> float:
    """Allocate torques [N m] and thrust [N] to one rotor: its normalised command.

    ``g[o:]`` is the rotor's row of the per-rotor table: the full allocation
    (roll, pitch, yaw, thrust) and the yaw-released one (roll, pitch, thrust),
    blended by ``rel`` (1 in DIAG_HOVER).
    """
    f_full = g[o + G_A0] * tx + g[o + G_A1] * ty + g[o + G_A2] * tz + g[o + G_A3] * thrust
    f_red = g[o + G_R0] * tx + g[o + G_R1] * ty + g[o + G_R2] * thrust
    f = f_full + rel * (f_red - f_full)
    # The autopilot's thrust curve is the nominal one: it knows nothing of faults.
    f_pos = f if f > 0.0 else 0.0
    if c[C_ESC_DUTY] > 0.5:
        w = math.sqrt(f_pos * (1.0 / c[C_KT_NOM]))
        cmd = w * (c[C_DUTY_C1] + c[C_DUTY_C2] * w)
    else:
        cmd = math.sqrt(f_pos * (1.0 / c[C_KT_NOM])) * (1.0 / c[C_W_MAX])
    idle = c[C_IDLE]
    return float(clip(cmd, idle, 1.0) * fly + idle * (1.0 - fly))
