"""The excitation on a real autopilot: a yaw-rate setpoint in its offboard mode.

ArduCopter and PX4 have no DIAG_HOVER mode and take no per-motor offsets. Both
hold position in an offboard mode (ArduCopter GUIDED, PX4 OFFBOARD) that takes
SET_POSITION_TARGET_LOCAL_NED with a yaw rate. A sinusoidal yaw-rate setpoint
makes the stack's own yaw-rate loop command a sinusoidal yaw torque, and on a
quad X a pure yaw torque is the mixer's null-space direction [1, 1, -1, -1] of
roll, pitch and thrust: the same excitation DIAG_HOVER makes, produced by the
vehicle's controller while it keeps position and altitude. The lock-in takes
its reference from the applied outputs, so it does not care who made it.

Pure helpers (no I/O): the yaw-rate cap a stack's parameters allow
(:func:`plan_yaw_rate`), the null-space amplitude measured in the applied
outputs (:class:`NullSpaceAmplitude`) and the closed loop that brings it to
the target (:func:`next_yaw_rate_amplitude`).

Notes
-----
Where the caps come from:

- ArduCopter shapes a GUIDED yaw-rate target with the yaw acceleration limit
  ``ATC_ACCEL_Y_MAX`` [cdeg/s^2] (``AC_AttitudeControl::input_thrust_vector_rate_heading``
  calls ``input_shaping_ang_vel`` with ``get_accel_yaw_max_radss()``) and
  bounds it by ``ATC_RATE_Y_MAX`` [deg/s] (0 disables either). A sinusoid
  ``a sin(2 pi f t)`` needs an acceleration of ``2 pi f a``, so the clean
  amplitude is at most ``ATC_ACCEL_Y_MAX / (2 pi f)``: 27000 cdeg/s^2 at 5 Hz
  is 8.6 deg/s. Above it the shaper clips the acceleration and distorts the
  sinusoid (measured on ArduCopter 4.7 SITL: clean 0.0075 per motor at 8 deg/s,
  85 % of the variance at 5 Hz at 30 deg/s).
- PX4 bounds the multicopter yaw rate by ``MC_YAWRATE_MAX`` [deg/s]
  (mc_att_control), and uses the offboard yaw rate as a feed-forward with the
  heading held.
- The companion never changes these parameters; it reports which one bounds
  the excitation it could reach.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rotorlink.stacks import Stack

__all__ = [
    "ARDUPILOT_PARAMS",
    "PX4_PARAMS",
    "NullSpaceAmplitude",
    "YawRatePlan",
    "next_yaw_rate_amplitude",
    "plan_yaw_rate",
    "yaw_error_rad",
]

#: Stack parameters read before an offboard session (absent ones are skipped).
ARDUPILOT_PARAMS = ("ATC_ACCEL_Y_MAX", "ATC_RATE_Y_MAX", "MOT_PWM_MIN", "MOT_PWM_MAX")
PX4_PARAMS = ("MC_YAWRATE_MAX", "PWM_MAIN_MIN1", "PWM_MAIN_MAX1")


@dataclass(frozen=True)
class YawRatePlan:
    """The yaw-rate amplitude a session may command.

    Attributes
    ----------
    cap_rad_s
        Largest yaw-rate amplitude [rad/s]: the configured limit or the
        stack's, whichever is lower.
    bound_by
        What sets the cap, for the report and the user ("ATC_ACCEL_Y_MAX =
        27000 cdeg/s^2 at 5 Hz", or "configured max_yaw_rate_deg_s").
    """

    cap_rad_s: float
    bound_by: str


def plan_yaw_rate(
    stack: Stack,
    params: Mapping[str, float],
    frequency_hz: float,
    configured_max_rad_s: float,
) -> YawRatePlan:
    """The yaw-rate cap for an excitation at ``frequency_hz`` on ``stack``.

    Parameters
    ----------
    stack
        The vehicle's stack (generic has no yaw-rate path: the configured cap).
    params
        Parameter values read from the vehicle; missing names are ignored.
    frequency_hz
        Excitation frequency [Hz].
    configured_max_rad_s
        The companion's own limit [rad/s] (``[vehicle] max_yaw_rate_deg_s``).

    Examples
    --------
    >>> from rotorlink.stacks import ARDUPILOT
    >>> p = plan_yaw_rate(ARDUPILOT, {"ATC_ACCEL_Y_MAX": 27000.0}, 5.0, math.radians(30))
    >>> round(math.degrees(p.cap_rad_s), 1), p.bound_by.split()[0]
    (8.6, 'ATC_ACCEL_Y_MAX')
    """
    cap = configured_max_rad_s
    bound = f"configured max_yaw_rate_deg_s = {math.degrees(configured_max_rad_s):g} deg/s"
    candidates: list[tuple[float, str]] = []
    if stack.name == "ardupilot":
        accel_cdeg = params.get("ATC_ACCEL_Y_MAX")
        if accel_cdeg is not None and math.isfinite(accel_cdeg) and accel_cdeg > 0:
            accel_rad = math.radians(accel_cdeg / 100.0)
            candidates.append(
                (
                    accel_rad / (2.0 * math.pi * frequency_hz),
                    f"ATC_ACCEL_Y_MAX = {accel_cdeg:g} cdeg/s^2 at {frequency_hz:g} Hz",
                )
            )
        rate_deg = params.get("ATC_RATE_Y_MAX")
        if rate_deg is not None and math.isfinite(rate_deg) and rate_deg > 0:
            candidates.append((math.radians(rate_deg), f"ATC_RATE_Y_MAX = {rate_deg:g} deg/s"))
    elif stack.name == "px4":
        rate_deg = params.get("MC_YAWRATE_MAX")
        if rate_deg is not None and math.isfinite(rate_deg) and rate_deg > 0:
            candidates.append((math.radians(rate_deg), f"MC_YAWRATE_MAX = {rate_deg:g} deg/s"))
    for value, why in candidates:
        if value < cap:
            cap, bound = value, why
    return YawRatePlan(cap_rad_s=cap, bound_by=bound)


class NullSpaceAmplitude:
    """Amplitude of the excitation in the applied outputs, per motor [command units].

    Projects each applied-command sample on the excitation pattern ``n``
    (``c = n . u / n . n``, so a pure ``a n sin`` gives ``a``) and fits
    ``c(t) = A sin(w t) + B cos(w t) + C + D t`` by least squares over the
    latest ``window_s`` of vehicle time; the amplitude is ``hypot(A, B)``.

    Parameters
    ----------
    pattern
        The excitation pattern (e.g. (1, 1, -1, -1)).
    frequency_hz
        Excitation frequency [Hz].
    window_s
        Fit window [vehicle s]; whole periods are best (1 s at 5 Hz).

    Notes
    -----
    Same estimator as the diagnosis' lock-in (least squares on sin, cos, 1, t
    over non-uniform samples), applied to one projected channel; it tolerates
    irregular sample times and drops NaN samples.

    References
    ----------
    .. [1] Meade, M. L., "Lock-in amplifiers: principles and applications",
       Peter Peregrinus, 1983.
    """

    def __init__(self, pattern: Sequence[float], frequency_hz: float, window_s: float = 1.0):
        p = np.asarray(pattern, dtype=float)
        norm2 = float(p @ p)
        if norm2 <= 0:
            raise ValueError("pattern must not be zero")
        self._p = p / norm2
        #: The same weights as Python floats: the per-sample projection is a 4-term
        #: dot product, which numpy's array set-up made ten times dearer (250 Hz).
        self._p_list: tuple[float, ...] = tuple(float(w) for w in self._p)
        self._w = 2.0 * math.pi * frequency_hz
        self._window_s = window_s
        self._t: deque[float] = deque()
        self._c: deque[float] = deque()

    def add(self, time_s: float, command: Sequence[float]) -> None:
        """One applied-command sample at vehicle time ``time_s``."""
        weights = self._p_list
        if len(command) < len(weights) or not math.isfinite(time_s):
            return
        c = sum(map(operator.mul, weights, map(float, command)), 0.0)
        if not math.isfinite(c):
            return
        self._t.append(time_s)
        self._c.append(c)
        while self._t and self._t[0] < time_s - self._window_s:
            self._t.popleft()
            self._c.popleft()

    def reset(self) -> None:
        """Forget every sample."""
        self._t.clear()
        self._c.clear()

    def amplitude(self) -> float:
        """Fitted amplitude over the window; NaN with fewer than 8 samples."""
        if len(self._t) < 8:
            return math.nan
        t = np.fromiter(self._t, dtype=float)
        c = np.fromiter(self._c, dtype=float)
        t0 = t - t[-1]
        x = np.column_stack((np.sin(self._w * t0), np.cos(self._w * t0), np.ones_like(t0), t0))
        coef, *_ = np.linalg.lstsq(x, c, rcond=None)
        return float(math.hypot(coef[0], coef[1]))


def next_yaw_rate_amplitude(
    current_rad_s: float,
    measured: float,
    target: float,
    cap_rad_s: float,
    *,
    gain: float = 0.7,
    max_step: float = 3.0,
) -> float:
    """One step of the amplitude loop: the yaw-rate amplitude for the next interval.

    The motors' null-space response is close to linear in the yaw-rate
    amplitude below saturation, so a damped multiplicative step
    ``a * (target / measured) ** gain`` converges in a few steps; each step is
    at most ``max_step``-fold, and the result never exceeds ``cap_rad_s``.
    A measurement that is missing or zero (nothing seen yet) raises the
    amplitude by the largest step.

    Examples
    --------
    >>> round(next_yaw_rate_amplitude(0.1, 0.005, 0.01, 1.0, gain=1.0), 3)
    0.2
    >>> next_yaw_rate_amplitude(0.1, 0.005, 0.01, 0.15, gain=1.0)
    0.15
    """
    if not (math.isfinite(measured) and measured > 0):
        ratio = max_step
    else:
        ratio = (target / measured) ** gain
    ratio = min(max_step, max(1.0 / max_step, ratio))
    return min(cap_rad_s, max(0.0, current_rad_s * ratio))


def yaw_error_rad(yaw_rad: float, reference_rad: float) -> float:
    """``yaw - reference`` wrapped to (-pi, pi] [rad]."""
    d = (yaw_rad - reference_rad + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if d == -math.pi else d
