"""ArduCopter's yaw-rate input path, as a pure function of its inputs.

A yaw-rate setpoint reaches ArduCopter's rate loop through
``AC_AttitudeControl::input_thrust_vector_rate_heading``
(libraries/AC_AttitudeControl/AC_AttitudeControl.cpp):

1. the commanded heading rate is constrained to ``get_slew_yaw_max_rads()``
   (the smaller of ATC_RATE_Y_MAX, when positive, and ATC_SLEW_YAW),
2. ``_ang_vel_target.z = input_shaping_ang_vel(_ang_vel_target.z, heading_rate,
   get_accel_yaw_max_radss(), _dt, _rate_y_tc)``: a first-order approach with
   time constant ``_rate_y_tc`` (the rate error over the time constant, no more
   than the error per step), then the change per step limited to
   ATC_ACCEL_Y_MAX * dt (ATC_ACCEL_Y_MAX <= 0 disables the limit),
3. ``ang_vel_limit`` bounds the result again by the slew limit,
4. ``attitude_controller_run_quat`` rotates the attitude target by the shaped
   rate every step and feeds the shaped rate forward to the rate controller.

``_rate_y_tc`` is set by Copter::set_mode to ``g2.command_model_pilot.get_rate_tc()``,
PILOT_Y_RATE_TC, whose default is 0 (ArduCopter/Parameters.cpp, ``ParametersG2``
constructor: ``command_model_pilot(PILOT_Y_RATE_DEFAULT, PILOT_Y_EXPO_DEFAULT, 0.0f)``):
by default only the acceleration limit shapes a guided yaw rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["YawShapingParams", "input_shaping_ang_vel", "slew_yaw_max_rad_s"]


@dataclass(frozen=True)
class YawShapingParams:
    """ArduCopter's yaw input-shaping parameters (AC_AttitudeControl.cpp var_info).

    Attributes
    ----------
    accel_y_max_cdeg_s2
        ATC_ACCEL_Y_MAX [cdeg/s^2], default 27000 (AC_ATTITUDE_CONTROL_ACCEL_Y_MAX_DEFAULT_CDSS);
        0 disables the acceleration limit.
    rate_y_max_deg_s
        ATC_RATE_Y_MAX [deg/s], default 0 (disabled).
    slew_yaw_cdeg_s
        ATC_SLEW_YAW [cdeg/s], default 6000 (AC_ATTITUDE_CONTROL_SLEW_YAW_DEFAULT_CDS).
    rate_y_tc_s
        ``_rate_y_tc`` [s]: PILOT_Y_RATE_TC, default 0.
    """

    accel_y_max_cdeg_s2: float = 27000.0
    rate_y_max_deg_s: float = 0.0
    slew_yaw_cdeg_s: float = 6000.0
    rate_y_tc_s: float = 0.0


def slew_yaw_max_rad_s(p: YawShapingParams) -> float:
    """``AC_AttitudeControl::get_slew_yaw_max_rads``: min(ATC_RATE_Y_MAX if > 0, ATC_SLEW_YAW)."""
    slew = math.radians(p.slew_yaw_cdeg_s * 0.01)
    if p.rate_y_max_deg_s <= 0.0:
        return slew
    return min(math.radians(p.rate_y_max_deg_s), slew)


def input_shaping_ang_vel(
    target_rad_s: float, desired_rad_s: float, accel_max_rad_s2: float, dt_s: float, tc_s: float
) -> float:
    """One step of ``AC_AttitudeControl::input_shaping_ang_vel``.

    Parameters
    ----------
    target_rad_s
        The shaped rate of the previous step [rad/s].
    desired_rad_s
        The commanded rate [rad/s].
    accel_max_rad_s2
        Acceleration limit [rad/s^2]; <= 0 disables it.
    dt_s
        Step [s].
    tc_s
        Input time constant [s]; <= 0 disables the first-order approach.

    Returns
    -------
    float
        The new shaped rate [rad/s].
    """
    if tc_s > 0.0:
        # sqrt_controller(error, 1 / MAX(input_tc, 0.01), 0, dt): linear with the
        # overshoot guard (no more than error / dt).
        error = desired_rad_s - target_rad_s
        accel = error / max(tc_s, 0.01)
        if dt_s > 0.0:
            lim = abs(error) / dt_s
            accel = max(-lim, min(lim, accel))
        desired_rad_s = target_rad_s + accel * dt_s
    if accel_max_rad_s2 > 0.0:
        delta = accel_max_rad_s2 * dt_s
        return max(target_rad_s - delta, min(target_rad_s + delta, desired_rad_s))
    return desired_rad_s
