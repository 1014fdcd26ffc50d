"""What the ArduCopter and PX4 personalities share: a stack's mode logic around
one :class:`sitl_sim.vehicle.SimVehicle`.

:class:`AutopilotVehicle` is a :class:`sitl_sim.mavlink.VehicleLike`:
the MAVLink face drives it as it drives the generic vehicle. It steers the
simulated vehicle only through the guidance setters (position target, heading
target, yaw-rate feed-forward) and its arm / takeoff / land primitives, and it
speaks for itself: the generic vehicle's STATUSTEXTs are dropped.

Its :meth:`AutopilotVehicle.advance` runs a guidance step every
:data:`GUIDANCE_DT_S` (the stack's mode supervision and yaw-rate input path),
then the physics for that step. Pure: simulated time only.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from rotorlink.dialect import mavlink
from sitl_sim.vehicle import (
    LANDED_IN_AIR,
    LANDED_ON_GROUND,
    EscSample,
    SimVehicle,
    VehicleEvent,
)

__all__ = [
    "COARSE_GUIDANCE_DT_S",
    "FRAME_BODY_NED",
    "FRAME_BODY_OFFSET_NED",
    "FRAME_LOCAL_NED",
    "FRAME_LOCAL_OFFSET_NED",
    "GUIDANCE_DT_S",
    "MASK_ACC",
    "MASK_FORCE",
    "MASK_POS",
    "MASK_VEL",
    "MASK_YAW",
    "MASK_YAW_RATE",
    "REACHED_M",
    "SEV_CRITICAL",
    "SEV_INFO",
    "SEV_NOTICE",
    "SEV_WARNING",
    "AutopilotVehicle",
    "Outcome",
    "ParamSpec",
    "PositionTarget",
    "RtlPhase",
]

#: Guidance period [s]: the rate loop's 2 ms (ArduCopter's main loop runs at
#: SCHED_LOOP_RATE 400 Hz, PX4's multicopter rate loop at the gyro rate; the
#: physics step is 1 ms, so 2 ms is the nearest whole multiple of it).
GUIDANCE_DT_S = 0.002

#: Guidance period while no yaw rate is commanded (mode supervision only) [s].
COARSE_GUIDANCE_DT_S = 0.01

#: A position target within this of the vehicle counts as reached [m].
REACHED_M = 0.3

#: STATUSTEXT severities (common.xml MAV_SEVERITY).
SEV_CRITICAL: Final[int] = mavlink.MAV_SEVERITY_CRITICAL
SEV_WARNING: Final[int] = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE: Final[int] = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO: Final[int] = mavlink.MAV_SEVERITY_INFO


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a personality.

    Attributes
    ----------
    name
        MAVLink parameter id (the stack's own name).
    default
        Default value, in ``unit``.
    lo, hi
        Accepted range.
    unit
        Unit of the value, as the stack documents it.
    source
        Where the name and default come from (upstream file).
    """

    name: str
    default: float
    lo: float
    hi: float
    unit: str
    source: str


@dataclass(frozen=True)
class Outcome:
    """Answer to a command, with the MAV_RESULT the stack gives when it refuses.

    ``mav_result`` (None: the face's default mapping) is what the stack returns,
    e.g. ArduPilot's MAV_RESULT_FAILED for a refused mode change or arming.
    """

    accepted: bool
    reason: str = ""
    temporary: bool = False
    mav_result: int | None = None


@dataclass(frozen=True)
class PositionTarget:
    """A decoded SET_POSITION_TARGET_LOCAL_NED (NaN = ignored by the type mask).

    Attributes
    ----------
    time_s
        Arrival (simulated) [s].
    north_m, east_m, down_m
        Position target in the stack's local NED frame [m].
    yaw_rad, yaw_rate_rad_s
        Heading [rad] and heading rate [rad/s] targets.
    """

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float
    yaw_rate_rad_s: float


class RtlPhase(enum.Enum):
    """Where a return-to-launch is."""

    CLIMB = "climb"
    RETURN = "return"
    LOITER = "loiter"
    LAND = "land"


# SET_POSITION_TARGET type_mask bits (common.xml POSITION_TARGET_TYPEMASK).
MASK_POS: Final[int] = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
MASK_VEL: Final[int] = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
MASK_ACC: Final[int] = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
MASK_FORCE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
MASK_YAW: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
MASK_YAW_RATE: Final[int] = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# SET_POSITION_TARGET_LOCAL_NED coordinate frames (common.xml MAV_FRAME).
FRAME_LOCAL_NED: Final[int] = mavlink.MAV_FRAME_LOCAL_NED
FRAME_LOCAL_OFFSET_NED: Final[int] = mavlink.MAV_FRAME_LOCAL_OFFSET_NED
FRAME_BODY_NED: Final[int] = mavlink.MAV_FRAME_BODY_NED
FRAME_BODY_OFFSET_NED: Final[int] = mavlink.MAV_FRAME_BODY_OFFSET_NED


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class AutopilotVehicle:
    """A stack's mode logic around one simulated vehicle (base of the personalities).

    Parameters
    ----------
    sim
        The simulated vehicle (only this object steers it).
    specs
        The personality's own parameters; ``SIM_*`` and ``DIAG_*`` stay the
        simulated vehicle's (they exist in every personality).
    esc_rate_hz
        Default of SIM_ESC_RATE for this personality [Hz].
    initial_mode
        custom_mode at boot.
    """

    def __init__(
        self,
        sim: SimVehicle,
        specs: Sequence[ParamSpec],
        *,
        esc_rate_hz: float,
        initial_mode: int,
    ) -> None:
        self.sim = sim
        sim.set_param("SIM_ESC_RATE", esc_rate_hz)
        self._specs = {p.name: p for p in specs}
        self._values = {p.name: float(p.default) for p in specs}
        self._mode = initial_mode
        self._events: list[VehicleEvent] = []
        self._yaw_rate_cmd_rad_s = 0.0  # the commanded (unshaped) yaw rate
        self._yaw_rate_rad_s = 0.0  # the shaped rate in force
        self._heading_rad = sim.attitude_rad[2]
        self._rtl: RtlPhase | None = None
        self._rtl_alt_m = 0.0
        self._rtl_loiter_until_s = 0.0
        self._armed_on_ground_s: float | None = None
        self._was_armed = False

    # ------------------------------------------------------------ VehicleLike
    @property
    def time_s(self) -> float:
        """Simulated seconds since boot."""
        return self.sim.time_s

    @property
    def physics_dt_s(self) -> float:
        """Physics step [s]."""
        return self.sim.physics_dt_s

    @property
    def armed(self) -> bool:
        """Motors armed."""
        return self.sim.armed

    @property
    def mode(self) -> int:
        """HEARTBEAT.custom_mode in the stack's numbering."""
        return self._mode

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE."""
        return self.sim.landed_state

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        """Position from home, NED [m]."""
        return self.sim.position_ned_m

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        """Velocity NED [m/s]."""
        return self.sim.velocity_ned_m_s

    @property
    def attitude_rad(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [rad]."""
        return self.sim.attitude_rad

    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]:
        """Body rates [rad/s]."""
        return self.sim.body_rates_rad_s

    @property
    def battery_voltage_v(self) -> float:
        """Bus voltage [V]."""
        return self.sim.battery_voltage_v

    @property
    def battery_current_a(self) -> float:
        """Battery current [A]."""
        return self.sim.battery_current_a

    @property
    def battery_remaining(self) -> float:
        """State of charge (0..1)."""
        return self.sim.battery_remaining

    def baro_sample(self) -> tuple[float, float]:
        """(static pressure [Pa], air temperature [degC]) as the barometer reads them."""
        return self.sim.baro_sample()

    @property
    def home_amsl_m(self) -> float:
        """Home altitude AMSL [m]."""
        return self.sim.home_lat_lon_alt[2]

    @property
    def flying(self) -> bool:
        """Armed and off the ground (taking off, in the air or landing)."""
        return self.sim.armed and self.sim.landed_state != LANDED_ON_GROUND

    def esc_sample(self) -> EscSample:
        """ESC telemetry now (noise applied)."""
        return self.sim.esc_sample()

    def esc_current_average(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(charge [A s], current now [A]) per ESC, noise-free (see SimVehicle)."""
        return self.sim.esc_current_average()

    def actuator_outputs(self) -> tuple[float, ...]:
        """Normalised motor commands (0..1) applied now."""
        return self.sim.actuator_outputs()

    def submit_offsets(self, offsets: Sequence[float]) -> None:
        """SET_ACTUATOR_CONTROL_TARGET offsets: not part of these stacks' protocols (ignored)."""

    def companion_heartbeat(self) -> None:
        """Companion heartbeats carry no safety role here."""

    def param_names(self) -> list[str]:
        """The simulated vehicle's parameters, then the personality's own."""
        return [*self.sim.param_names(), *self._specs]

    def get_param(self, name: str) -> float:
        """Value of ``name`` (KeyError if unknown)."""
        if name in self._values:
            return self._values[name]
        return self.sim.get_param(name)

    def set_param(self, name: str, value: float) -> float:
        """Set a parameter within its range; returns the value in force."""
        spec = self._specs.get(name)
        if spec is None:
            return self.sim.set_param(name, value)
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}: value must be finite")
        if not spec.lo <= v <= spec.hi:
            raise ValueError(f"{name}: {v} outside [{spec.lo}, {spec.hi}]")
        self._values[name] = v
        return v

    def pop_events(self) -> list[VehicleEvent]:
        """STATUSTEXTs to say, oldest first."""
        ev, self._events = self._events, []
        return ev

    # ----------------------------------------------------------------- time
    def advance(self, duration_s: float) -> None:
        """Run guidance and physics for ``duration_s`` (whole physics steps)."""
        if not duration_s > 0.0:
            return
        dt = self.sim.physics_dt_s
        steps = int(duration_s / dt + 1e-9)
        fine = max(1, round(GUIDANCE_DT_S / dt))
        coarse = max(1, round(COARSE_GUIDANCE_DT_S / dt))
        while steps > 0:
            # The yaw-rate path needs the fine step; mode supervision alone does not.
            shaping = self._yaw_rate_rad_s != 0.0 or self._yaw_rate_active()
            k = min(fine if shaping else coarse, steps)
            self._guide(k * dt)
            self.sim.advance(k * dt)
            self.sim.pop_events()  # the generic vehicle's texts are not this stack's
            steps -= k
        self._supervise_common()

    def _guide(self, dt_s: float) -> None:
        """One guidance step: the stack's supervision, then the yaw path."""
        self._supervise(dt_s)
        self._update_rtl()
        desired = self._yaw_rate_cmd_rad_s if self._yaw_rate_active() else 0.0
        self._yaw_rate_rad_s = self._shape_yaw_rate(self._yaw_rate_rad_s, desired, dt_s)
        if self._yaw_rate_rad_s != 0.0 or self._yaw_rate_active():
            # The attitude target turns with the shaped rate (ArduCopter:
            # attitude_controller_run_quat rotates _attitude_target by
            # _ang_vel_target * dt; PX4 integrates the yaw setpoint likewise),
            # and the rate is fed forward to the rate loop.
            self._heading_rad = _wrap(self._heading_rad + self._yaw_rate_rad_s * dt_s)
            self.sim.set_heading_target(self._heading_rad, self._yaw_rate_rad_s)

    # ------------------------------------------------ the stack's commands
    def arm(self, arm: bool, force: bool = False) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM (override)."""
        raise NotImplementedError

    def takeoff(self, altitude_m: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF with its param7 as the stack reads it (override)."""
        raise NotImplementedError

    def land(self) -> Outcome:
        """MAV_CMD_NAV_LAND (override)."""
        raise NotImplementedError

    def return_to_launch(self) -> Outcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH (override)."""
        raise NotImplementedError

    def set_mode(self, custom_mode: int) -> Outcome:
        """MAV_CMD_DO_SET_MODE / SET_MODE, custom_mode in the stack's numbering (override)."""
        raise NotImplementedError

    def submit_position_target(
        self,
        type_mask: int,
        frame: int,
        xyz: tuple[float, float, float],
        yaw_rad: float,
        yaw_rate_rad_s: float,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED as the stack takes it (override)."""
        raise NotImplementedError

    # ------------------------------------------------------- for subclasses
    def _say(self, severity: int, text: str) -> None:
        self._events.append(VehicleEvent(severity, text))
        if len(self._events) > 100:
            del self._events[:-100]

    def _supervise(self, dt_s: float) -> None:
        """Stack-specific checks every guidance step (override)."""

    def _yaw_rate_active(self) -> bool:
        """Whether the commanded yaw rate is in force now (override)."""
        return False

    def _shape_yaw_rate(self, shaped_rad_s: float, desired_rad_s: float, dt_s: float) -> float:
        """The stack's yaw-rate input path (override): the rate in force after this step."""
        return desired_rad_s

    def _preflight_disarm_s(self) -> float:
        """Disarm when armed on the ground this long without taking off [s] (<= 0: never)."""
        return 0.0

    def _on_landed(self) -> None:
        """The simulated vehicle landed and disarmed (override)."""

    def _hold(self, *, keep_heading: bool = True) -> None:
        """Hold position (and heading) here; yaw-rate commands end."""
        self._yaw_rate_cmd_rad_s = 0.0
        self._rtl = None
        if self.flying:
            self.sim.hold_position()
        if keep_heading:
            self._set_heading(self.sim.attitude_rad[2])

    def _set_heading(self, yaw_rad: float) -> None:
        self._heading_rad = _wrap(yaw_rad)
        self.sim.set_heading_target(self._heading_rad, self._yaw_rate_rad_s)

    def _arm(self, arm: bool, force: bool) -> Outcome:
        out = self.sim.arm(arm, force)
        self.sim.pop_events()
        self._was_armed = self.sim.armed
        if out.accepted and arm:
            self._armed_on_ground_s = self.time_s
            self._heading_rad = self.sim.attitude_rad[2]
            self.sim.set_heading_target(self._heading_rad)
        return Outcome(out.accepted, out.reason, out.temporary)

    def _takeoff(self, altitude_above_home_m: float) -> Outcome:
        out = self.sim.takeoff(altitude_above_home_m)
        self.sim.pop_events()
        self._armed_on_ground_s = None
        return Outcome(out.accepted, out.reason, out.temporary)

    def _start_land(self) -> None:
        self._rtl = None
        self._yaw_rate_cmd_rad_s = 0.0
        if self.flying:
            self.sim.land()
            self.sim.pop_events()

    def _fly_to(self, north_m: float, east_m: float, down_m: float) -> None:
        """Steer to a position (NED from home [m]) when flying; never below the ground."""
        if self.flying:
            self.sim.set_position_target(north_m, east_m, min(down_m, 0.0))

    def _start_rtl(self, return_alt_m: float, loiter_s: float) -> None:
        """Climb to ``return_alt_m`` above home, fly home, loiter ``loiter_s``, land."""
        self._yaw_rate_cmd_rad_s = 0.0
        if not self.flying:
            self._rtl = None
            return
        north, east, down = self.sim.position_ned_m
        self._rtl_alt_m = max(return_alt_m, -down)
        self._rtl_loiter_s = loiter_s
        self._rtl = RtlPhase.CLIMB
        self.sim.hold_position()
        self.sim.set_position_target(north, east, -self._rtl_alt_m)
        self._set_heading(self.sim.attitude_rad[2])

    def _update_rtl(self) -> None:
        phase = self._rtl
        if phase is None:
            return
        north, east, down = self.sim.position_ned_m
        tn, te, td = self.sim.position_target_ned_m
        err = math.sqrt((north - tn) ** 2 + (east - te) ** 2 + (down - td) ** 2)
        if phase is RtlPhase.CLIMB and err < REACHED_M:
            self._rtl = RtlPhase.RETURN
            self.sim.set_position_target(0.0, 0.0, -self._rtl_alt_m)
        elif phase is RtlPhase.RETURN and err < REACHED_M:
            self._rtl = RtlPhase.LOITER
            self._rtl_loiter_until_s = self.time_s + self._rtl_loiter_s
        elif phase is RtlPhase.LOITER and self.time_s >= self._rtl_loiter_until_s:
            self._rtl = RtlPhase.LAND
            self.sim.land()
            self.sim.pop_events()

    def _supervise_common(self) -> None:
        # Landed and disarmed by the simulated vehicle (LAND, RTL): the stack's epilogue.
        if self._was_armed and not self.sim.armed:
            self._rtl = None
            self._on_landed()
        self._was_armed = self.sim.armed
        # Armed on the ground and never took off: disarm after the stack's delay.
        delay = self._preflight_disarm_s()
        if self.sim.armed and self.sim.landed_state == LANDED_ON_GROUND:
            since = self._armed_on_ground_s
            if since is not None and delay > 0.0 and self.time_s - since >= delay:
                self.sim.arm(False)
                self.sim.pop_events()
                self._was_armed = False
                self._armed_on_ground_s = None
                self._say(SEV_INFO, "Disarming: not flying")
        elif self.sim.landed_state == LANDED_IN_AIR:
            self._armed_on_ground_s = None

    # ---------------------------------------------------- setpoint decoding
    def _decode_local_ned(
        self, type_mask: int, frame: int, xyz: tuple[float, float, float], yaw: float, rate: float
    ) -> PositionTarget | None:
        """Position, yaw and yaw-rate targets of a SET_POSITION_TARGET_LOCAL_NED, NaN where
        the mask ignores them; None for a frame the stacks do not take."""
        if frame not in (
            FRAME_LOCAL_NED,
            FRAME_LOCAL_OFFSET_NED,
            FRAME_BODY_NED,
            FRAME_BODY_OFFSET_NED,
        ):
            return None
        n, e, d = (math.nan, math.nan, math.nan)
        if not type_mask & MASK_POS:
            n, e, d = xyz
            if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
                psi = self.sim.attitude_rad[2]
                n, e = n * math.cos(psi) - e * math.sin(psi), n * math.sin(psi) + e * math.cos(psi)
            if frame != FRAME_LOCAL_NED:
                pn, pe, pd = self.sim.position_ned_m
                n, e, d = n + pn, e + pe, d + pd
        yaw_t = math.nan if type_mask & MASK_YAW else yaw
        rate_t = math.nan if type_mask & MASK_YAW_RATE else rate
        return PositionTarget(self.time_s, n, e, d, yaw_t, rate_t)
