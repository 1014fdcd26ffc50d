"""One simulated quadrotor: the model of :mod:`sitl_sim.physics.core` on the
scalar back-end, plus what an autopilot adds around it: arming, takeoff and
landing, flight modes, the DIAG_HOVER excitation intake with its safety
envelope, fault parameters, and the ESC telemetry the noise preset makes.

Pure: no sockets, no wall clock. Time is simulated time, advanced by
:meth:`SimVehicle.advance`; the MAVLink face (:mod:`sitl_sim.mavlink`)
owns the pacing.

Safety envelope of DIAG_HOVER (docs/INTERFACES.md): offsets are accepted only in
DIAG_HOVER, each is clipped to DIAG_MAX_AMP, the vector is projected onto the
mixer's null space (so it cannot make roll, pitch or thrust torque), offsets are
faded to zero when none has arrived for DIAG_TIMEOUT s, and after 1 s with no
offsets or no companion heartbeat the vehicle returns to POSHOLD and says so.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final

import numpy as np

from sitl_sim.control.mixer import project_offsets
from sitl_sim.params import (
    DEFAULT_ENVIRONMENT,
    DEFAULT_PARAMS,
    ESC_MODES,
    Environment,
    VehicleParams,
    isa_pressure_pa,
)
from sitl_sim.physics.core import (
    STEP_INDEX,
    CoreInputs,
    CoreState,
    derive,
    electrical,
    initial_state,
    step,
)
from sitl_sim.physics.kernel import electrical_kernel, steady_now, step_kernel
from sitl_sim.physics.layout import (
    COMPILED,
    F_Q_DC,
    F_TEMP,
    F_U,
    F_U_INT,
    F_W,
    NS,
    PZ,
    T_S,
    V_BUS,
)
from sitl_sim.telemetry import LiveEscNoise

__all__ = [
    "BARO_PRESSURE_STD_PA",
    "BARO_TEMPERATURE_STD_C",
    "ENVIRONMENT_PARAMS",
    "GENERIC_ESC_RATE_HZ",
    "CommandOutcome",
    "EscSample",
    "FlightMode",
    "SimVehicle",
    "VehicleEvent",
]

_SEV_WARNING = 4
_SEV_NOTICE = 5
_SEV_INFO = 6

#: MAV_LANDED_STATE values.
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

#: Leave DIAG_HOVER after this long without offsets or companion heartbeat [s] (docs/INTERFACES.md).
DIAG_LINK_TIMEOUT_S = 1.0
#: Offsets fade to zero over this time once DIAG_TIMEOUT has passed [s].
OFFSET_FADE_S = 0.05
#: Steady-hover limits for DIAG_HOVER entry.
STEADY_SPEED_M_S = 0.25
STEADY_TILT_RAD = math.radians(5.0)
STEADY_RATE_RAD_S = 0.3
STEADY_POS_ERR_M = 0.5
STEADY_FOR_S = 1.0
#: Supervisor (mode logic) period [s]: the physics runs between its checks.
SUPERVISOR_DT_S = 0.005


class FlightMode(enum.IntEnum):
    """HEARTBEAT.custom_mode values (docs/INTERFACES.md)."""

    LAND = 9
    POSHOLD = 16
    DIAG_HOVER = 25


# The supervisor's modes as plain names: an enum member read through its class costs
# several times a global's, and the supervisor reads three every 5 ms of simulated time.
_LAND: Final = FlightMode.LAND
_DIAG_HOVER: Final = FlightMode.DIAG_HOVER


@dataclass(frozen=True)
class CommandOutcome:
    """Answer to a command: accepted, or refused with a reason for a STATUSTEXT."""

    accepted: bool
    reason: str = ""
    temporary: bool = False


@dataclass(frozen=True)
class VehicleEvent:
    """A message the vehicle wants to say (STATUSTEXT)."""

    severity: int
    text: str


@dataclass(frozen=True)
class EscSample:
    """What the ESCs report now (noise preset applied)."""

    time_s: float
    rpm: tuple[float, ...]
    voltage_v: tuple[float, ...]
    current_a: tuple[float, ...]
    temperature_c: tuple[float, ...]


_PARAM_LIMITS = {
    "KT": (0.2, 2.0),
    "FRIC": (0.0, 1e-3),
    "DIAG_MAX_AMP": (0.0, 0.2),
    "DIAG_TIMEOUT": (0.05, 5.0),
    "SIM_ESC_RATE": (0.0, 1000.0),
    "SIM_ESC_MODE": (0.0, float(len(ESC_MODES) - 1)),
    # The environment (docs/INTERFACES.md): air temperature [degC], pressure
    # altitude [m], payload [kg], battery state of charge at the next flight [0..1].
    # Combinations the altitude loop cannot trim are refused as well
    # (VehicleParams.check_environment).
    "SIM_TEMP_C": (-30.0, 50.0),
    "SIM_BARO_ALT_M": (-500.0, 4000.0),
    "SIM_PAYLOAD_KG": (0.0, 1.0),
    "SIM_BATT_SOC": (0.0, 1.0),
}

#: The environment's parameters and the :class:`Environment` field each sets.
ENVIRONMENT_PARAMS = {
    "SIM_TEMP_C": "temperature_c",
    "SIM_BARO_ALT_M": "baro_alt_m",
    "SIM_PAYLOAD_KG": "payload_kg",
}

#: Barometer noise (SCALED_PRESSURE) unless the noise preset is ``none``: white,
#: 1.2 Pa, the MS5611's resolution RMS at OSR 4096 (0.012 mbar, MS5611-01BA03
#: datasheet), the common autopilot baro; temperature 0.01 degC.
BARO_PRESSURE_STD_PA = 1.2
BARO_TEMPERATURE_STD_C = 0.01

#: SIM_ESC_RATE of the generic vehicle: 0 = every ESC refreshed at every sample.
GENERIC_ESC_RATE_HZ = 0.0

_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
# SimVehicle._esc reads the rotor fields w .. temp_c as one span of the state vector.
assert F_W < F_Q_DC < F_TEMP, "the rotor fields' order changed: see SimVehicle._esc"


class _IntervalMean:
    """The mean of a signal over each report's interval, from its integral at the reports.

    :meth:`mean` at a later time than the last report closes a new interval
    (from the last report to now); at the same time it returns the last one again.
    """

    __slots__ = ("_q0", "_q1", "_t0", "_t1")

    def __init__(self) -> None:
        self._t0: float | None = None
        self._q0: list[float] = []
        self._t1: float | None = None
        self._q1: list[float] = []

    def mean(self, t_s: float, integral: list[float]) -> list[float] | None:
        """Means over the interval that ends now, None for the first report."""
        # Twice per 250 Hz stream instant (ESC_STATUS, ACTUATOR_OUTPUT_STATUS): the
        # attributes read once, the means by index (zip(strict=True) cost half again).
        t1 = self._t1
        if t1 is None or t_s > t1:
            t0, q0 = t1, self._q1
            t1, q1 = t_s, integral
            self._t0, self._q0, self._t1, self._q1 = t0, q0, t1, q1
        else:
            t0, q0, q1 = self._t0, self._q0, self._q1
        if t0 is None or not t1 > t0:
            return None
        if len(q0) != len(q1):
            raise ValueError("integrals of different lengths")
        inv = 1.0 / (t1 - t0)
        return [(q1[i] - q0[i]) * inv for i in range(len(q1))]


class SimVehicle:
    """A live simulated quadrotor (one vehicle of the one model, :mod:`sitl_sim.physics.kernel`).

    Parameters
    ----------
    params
        Vehicle parameters (default: :data:`sitl_sim.params.DEFAULT_PARAMS`).
    noise
        ESC telemetry noise preset: ``none``, ``paper`` or ``realistic``.
    seed
        Seeds the manufacturing spread, noise and drift (reproducible runs).
    manufacturing_spread
        Draw each rotor's thrust coefficient within +- the params' spread.
    environment
        Air and payload at boot (default :data:`sitl_sim.params.DEFAULT_ENVIRONMENT`:
        15 degC, pressure altitude 0 m, no payload); the SIM_TEMP_C,
        SIM_BARO_ALT_M and SIM_PAYLOAD_KG parameters change it.

    Notes
    -----
    Parameters (docs/INTERFACES.md), all floats: ``SIM_M1_KT`` .. ``SIM_M4_KT``
    (thrust-coefficient scale, default 1.0), ``SIM_M1_FRIC`` .. ``SIM_M4_FRIC``
    (added viscous friction [N m s/rad], default 0), ``DIAG_MAX_AMP`` (largest
    accepted offset, default 0.08), ``DIAG_TIMEOUT`` (offset fade-out timeout
    [s], default 0.3) and ``SIM_ESC_RATE`` (per-ESC telemetry refresh rate [Hz],
    ESCs polled round-robin; 0 = refresh at every sample, the default, with
    :meth:`esc_report`'s mean currents; read by the MAVLink face) and
    ``SIM_ESC_MODE`` (0 = speed ESCs, closed speed loop; 1 = duty ESCs, open
    loop; default from ``params.propulsion.esc_mode``, 0 for the default
    vehicle). Fault parameters and SIM_ESC_MODE act at once, in flight
    (the mode switch is bumpless: the mixer's thrust curve follows the mode and
    the speed loop's integrator tracks the duty while open loop).

    The environment: ``SIM_TEMP_C`` (air temperature [degC], default 15, ISA),
    ``SIM_BARO_ALT_M`` (pressure altitude of home [m], default 0: 1013.25 hPa),
    ``SIM_PAYLOAD_KG`` (payload [kg], default 0) act at once (density scales
    thrust and rotor drag torque; the payload adds to the mass);
    ``SIM_BATT_SOC`` (state of charge [0..1], default
    ``params.battery.initial_soc``) puts in a pack of that charge at once (meant
    for the ground). SCALED_PRESSURE reports :meth:`baro_sample`.
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        *,
        noise: str = "realistic",
        seed: int | None = None,
        manufacturing_spread: bool = True,
        environment: Environment | None = None,
    ) -> None:
        self.params = params or DEFAULT_PARAMS
        env = DEFAULT_ENVIRONMENT if environment is None else environment
        self.params.check_environment(env)
        self._env = env
        self._d = derive(self.params)
        n = self.params.n_rotors
        rng = np.random.default_rng(seed)
        spread = self.params.propulsion.kt_spread_frac if manufacturing_spread else 0.0
        self._spread = [float(x) for x in 1.0 + rng.uniform(-spread, spread, n)]
        self._noise = LiveEscNoise(noise, n, rng)
        self._current_a = np.empty(n)  # esc_sample's buffer
        # The barometer's own generator: the ESC noise stream is the same as without it.
        self._baro_rng = (
            None
            if noise == "none"
            else np.random.default_rng(
                None if seed is None else np.random.SeedSequence(seed).spawn(1)[0]
            )
        )
        self._state: CoreState = initial_state(
            self._d,
            zeros=0.0,
            hover=False,
            soc=self.params.battery.initial_soc,
            density_ratio=env.density_ratio,
            payload_kg=env.payload_kg,
            ambient_offset_k=env.ambient_offset_k,
        )
        # The state vector itself (CoreState views it and never replaces it): the hot
        # reads (time, the step, the ESC sample) index it without the property.
        self._x = self._state.values
        self._n_rotors = n
        # Where CoreState's rotor fields w, temp_c and u start in that vector.
        self._w_at, self._temp_at, self._u_at = (NS + f * n for f in (F_W, F_TEMP, F_U))
        self._q_at, self._ui_at = NS + F_Q_DC * n, NS + F_U_INT * n
        # The reports' intervals (esc_report, reported_outputs).
        self._esc_interval = _IntervalMean()
        self._out_interval = _IntervalMean()
        self._inp = CoreInputs(
            armed=0.0,
            flying=0.0,
            x_sp_m=0.0,
            y_sp_m=0.0,
            z_sp_m=0.0,
            yaw_sp_rad=0.0,
            yaw_release=0.0,
            offsets=[0.0] * n,
            kt_scale=list(self._spread),
            friction_nms_rad=[0.0] * n,
        )
        # The input vector itself, as _x (CoreInputs never replaces it): read by the
        # step and the steady-hover test at every supervisor chunk.
        self._u = self._inp.values
        self._apply_environment()
        self._params: dict[str, float] = {}
        for i in range(n):
            self._params[f"SIM_M{i + 1}_KT"] = 1.0
            self._params[f"SIM_M{i + 1}_FRIC"] = 0.0
        self._params["DIAG_MAX_AMP"] = 0.08
        self._params["DIAG_TIMEOUT"] = 0.3
        self._params["SIM_ESC_RATE"] = GENERIC_ESC_RATE_HZ
        self._params["SIM_ESC_MODE"] = float(ESC_MODES.index(self.params.propulsion.esc_mode))
        self._params["SIM_TEMP_C"] = env.temperature_c
        self._params["SIM_BARO_ALT_M"] = env.baro_alt_m
        self._params["SIM_PAYLOAD_KG"] = env.payload_kg
        self._params["SIM_BATT_SOC"] = self.params.battery.initial_soc
        self._mode = FlightMode.POSHOLD
        self._armed = False
        self._landed_state = LANDED_ON_GROUND
        self._events: list[VehicleEvent] = []
        self._raw_offsets = np.zeros(n)
        self._last_offset_s = -math.inf
        self._last_companion_hb_s = -math.inf
        self._diag_entered_s = 0.0
        self._steady_since_s: float | None = None
        self._ground_since_s: float | None = None
        self._takeoff_alt_m = 0.0

    # ------------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Simulated seconds since boot."""
        return float(self._x[T_S])

    @property
    def esc_mode(self) -> str:
        """ESC control mode in force: ``"speed"`` or ``"duty"`` (parameter SIM_ESC_MODE)."""
        return self.params.propulsion.esc_mode

    @property
    def physics_dt_s(self) -> float:
        """Physics step [s]."""
        return self._d.dt_s

    def advance(self, duration_s: float) -> None:
        """Integrate the vehicle for ``duration_s`` simulated seconds (whole physics steps)."""
        if not duration_s > 0.0:
            return
        d = self._d
        dt = d.dt_s
        x, u, c, g = self._x, self._u, d.consts, d.rotor_table
        done = int(x[STEP_INDEX])  # (CoreState.step_count of one vehicle, without the property)
        target_steps = done + int(duration_s / dt + 1e-9)
        chunk = round(SUPERVISOR_DT_S / dt) or 1  # (max(1, ...) without the call)
        # The compiled step straight on the vectors; core.step when interpreted.
        while done < target_steps:
            k = target_steps - done
            if k > chunk:
                k = chunk
            if COMPILED:
                step_kernel(x, u, c, g, k)
            else:
                step(self._state, self._inp, self._d, k)
            done += k
            self._supervise()

    # ----------------------------------------------------------------- state
    @property
    def armed(self) -> bool:
        """Motors armed."""
        return self._armed

    @property
    def landed(self) -> bool:
        """On the ground."""
        return self._landed_state == LANDED_ON_GROUND

    @property
    def mode(self) -> FlightMode:
        """Current flight mode."""
        return self._mode

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 takeoff, 4 landing."""
        return self._landed_state

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        """Position from home, NED [m]."""
        s = self._state
        return (float(s.px), float(s.py), float(s.pz))

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        """Velocity, NED [m/s]."""
        s = self._state
        return (float(s.vx), float(s.vy), float(s.vz))

    @property
    def attitude_rad(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [rad] (computed from the quaternion now)."""
        s = self._state
        qw, qx, qy, qz = s.qw, s.qx, s.qy, s.qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        sp = max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx)))
        pitch = math.asin(sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return (roll, pitch, yaw)

    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]:
        """Body rates p, q, r [rad/s]."""
        s = self._state
        return (float(s.p), float(s.q), float(s.r))

    @property
    def battery_voltage_v(self) -> float:
        """Bus voltage [V]."""
        return float(self._state.v_bus)

    @property
    def battery_current_a(self) -> float:
        """Total battery current [A]."""
        return float(sum(electrical(self._state, self._d)))

    @property
    def battery_remaining(self) -> float:
        """State of charge (0..1)."""
        return max(0.0, min(1.0, float(self._state.soc)))

    @property
    def home_lat_lon_alt(self) -> tuple[float, float, float]:
        """Home position: latitude [deg], longitude [deg], altitude AMSL [m]."""
        return (47.397742, 8.545594, 488.0)

    @property
    def environment(self) -> Environment:
        """Air and payload in force (SIM_TEMP_C, SIM_BARO_ALT_M, SIM_PAYLOAD_KG)."""
        return self._env

    @property
    def air_pressure_pa(self) -> float:
        """True static pressure at the vehicle [Pa]: ISA at home's pressure altitude plus height.

        (The physics uses the density at home's pressure altitude: the few metres
        of a hover change it by < 0.1 %.)
        """
        return float(isa_pressure_pa(self._env.baro_alt_m - float(self._state.pz)))

    def baro_sample(self) -> tuple[float, float]:
        """(static pressure [Pa], air temperature [degC]) as the barometer reads them now.

        White noise of :data:`BARO_PRESSURE_STD_PA` and :data:`BARO_TEMPERATURE_STD_C`
        unless the noise preset is ``none`` (draws from the barometer's own generator).
        """
        p = self.air_pressure_pa
        t = self._env.temperature_c
        rng = self._baro_rng
        if rng is not None:
            e = rng.standard_normal(2)
            p += BARO_PRESSURE_STD_PA * float(e[0])
            t += BARO_TEMPERATURE_STD_C * float(e[1])
        return p, t

    @property
    def core_state(self) -> CoreState:
        """The model's state (read-only use: tests and diagnostics)."""
        return self._state

    def esc_sample(self) -> EscSample:
        """ESC telemetry now, with the noise preset applied (draws noise)."""
        return self._esc(False)

    def _esc(self, mean_current: bool) -> EscSample:
        """:meth:`esc_sample`, or with ``mean_current`` :meth:`esc_report`."""
        # CoreState's w, q_dc_as, temp_c, v_bus and t_s, read straight from the state
        # vector: the rotor fields from w to temp_c in one slice (one list instead of
        # three, at every ESC_STATUS instant), indexed from the start of w.
        x = self._x
        n = self._n_rotors
        w0 = self._w_at
        rotor = x[w0 : self._temp_at + n].tolist()
        k = _RPM_PER_RAD_S
        rpm = [rotor[i] * k for i in range(n)]
        volt = [float(x[V_BUS])] * n
        if COMPILED:  # electrical()'s kernel into a buffer of its own (one per ESC_STATUS)
            electrical_kernel(x, self._d.consts, self._current_a)
            cur = self._current_a.tolist()
        else:
            cur = electrical(self._state, self._d)
        t_s = float(x[T_S])
        rpm_n, volt_n, cur_n = self._noise.apply_floats(t_s, rpm, volt, cur)
        if mean_current:
            q0 = self._q_at - w0
            mean = self._esc_interval.mean(t_s, rotor[q0 : q0 + n])
            if mean is not None:
                # noisy point + (clean mean - clean point), the point being ``cur``
                cur_n = [cur_n[i] + (mean[i] - cur[i]) for i in range(n)]
        temp0 = self._temp_at - w0
        return EscSample(
            t_s, tuple(rpm_n), tuple(volt_n), tuple(cur_n), tuple(rotor[temp0 : temp0 + n])
        )

    def esc_current_average(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(charge since boot [A s], DC current now [A]) per ESC, noise-free.

        An ESC that reports its mean current since its previous report reads
        the charge difference; the noise of :meth:`esc_sample` rides on top.
        """
        s = self._state
        now = electrical(s, self._d)
        return tuple(float(q) for q in s.q_dc_as), tuple(float(i) for i in now)

    def esc_report(self) -> EscSample:
        """ESC telemetry when every ESC reports at every call (SIM_ESC_RATE 0).

        :meth:`esc_sample`, but the current is each ESC's mean since the
        previous report, as ESC firmware reports it: BLHeli_32 and AM32 average
        the shunt between telemetry frames (docs/TELEMETRY.md, step 2). The
        mean comes from the charge integral the step keeps at every 1 kHz step,
        the noise rides on top (``noisy point + (clean mean - clean point)``, the
        rule of :mod:`sitl_sim.esc_telemetry`); the first report is a point
        sample. A second call at the same instant repeats the interval. A point
        sample would alias the current's kicks at each offset step (the speed
        ESC's proportional gain acts at once) onto the excitation by the
        timing of the emulator's ticks against the stream's grid
        (docs/DIAGNOSIS.md, "In flight").
        """
        return self._esc(True)

    def reported_outputs(self) -> tuple[float, ...]:
        """Motor commands (0..1) as ACTUATOR_OUTPUT_STATUS reports them: each rotor's
        mean applied command since the previous report (the first: :meth:`actuator_outputs`).

        Why a mean and not the last output: the emulator applies the companion's
        offsets at its pacing ticks (a few ms of wall clock, stretched by load),
        an artefact of the emulator that a real flight controller (its mixer at
        a fixed loop rate) does not have, while the telemetry's 200 Hz grid is
        the vehicle's. The last output at each report would show the command's
        steps at a pattern of delays set by the ticks against that grid and
        alias them onto the excitation (measured: the current AC/DC ratio off by
        -1.2 % at ticks locked to 4 ms, with the ESCs' mean current;
        harness/acdc_alias.py). What the rotors got over the interval, the
        mean, is the same linear measurement as the ESCs' mean current, so the
        ratio of the two is the batch's at any tick timing. From the command
        integral the step keeps at every 1 kHz step; a second call at the same
        instant repeats the interval.
        """
        x = self._x
        n = self._n_rotors
        mean = self._out_interval.mean(float(x[T_S]), x[self._ui_at : self._ui_at + n].tolist())
        return self.actuator_outputs() if mean is None else tuple(mean)

    def applied_offsets(self) -> tuple[float, ...]:
        """Excitation offsets in force now (clipped, projected, faded), normalised."""
        return tuple(float(x) for x in self._inp.offsets)

    def actuator_outputs(self) -> tuple[float, ...]:
        """Normalised motor commands (0..1) actually applied, excitation included."""
        u0 = self._u_at
        return tuple(self._x[u0 : u0 + self._n_rotors].tolist())

    def is_steady_hover(self) -> bool:
        """Airborne, holding position, level and calm for at least STEADY_FOR_S."""
        return (
            self._steady_since_s is not None
            and self.time_s - self._steady_since_s >= STEADY_FOR_S - 1e-9
        )

    # -------------------------------------------------------------- commands
    def arm(self, arm: bool, force: bool = False) -> CommandOutcome:
        """Arm or disarm. Disarming in the air is refused unless forced."""
        if arm:
            if self._armed:
                return CommandOutcome(True)
            if not self.landed and not force:
                return CommandOutcome(False, "Arming refused: not on ground")
            self._armed = True
            self._inp.armed = 1.0
            self._inp.flying = 0.0
            self._say(_SEV_INFO, "Armed")
            return CommandOutcome(True)
        if not self._armed:
            return CommandOutcome(True)
        if not self.landed and not force:
            return CommandOutcome(False, "Disarm refused: vehicle in air")
        self._disarm()
        return CommandOutcome(True)

    def _disarm(self) -> None:
        self._armed = False
        self._inp.armed = 0.0
        self._inp.flying = 0.0
        self._set_offsets_zero()
        if self._mode is FlightMode.DIAG_HOVER:
            self._inp.yaw_release = 0.0
        self._mode = FlightMode.POSHOLD
        self._say(_SEV_INFO, "Disarmed")

    def takeoff(self, altitude_m: float) -> CommandOutcome:
        """Climb to ``altitude_m`` above home (NaN: the default), then hold in POSHOLD."""
        if not self._armed:
            return CommandOutcome(False, "Takeoff refused: not armed")
        alt = altitude_m
        if not math.isfinite(alt) or alt <= 0.0:
            alt = self.params.control.default_takeoff_alt_m
        alt = min(alt, 100.0)
        if self._landed_state in (LANDED_TAKEOFF, LANDED_IN_AIR) and math.isclose(
            alt, self._takeoff_alt_m
        ):
            return CommandOutcome(True)  # a retried copy
        s = self._state
        self._takeoff_alt_m = alt
        self._inp.x_sp_m = float(s.px)
        self._inp.y_sp_m = float(s.py)
        self._inp.z_sp_m = -alt
        self._inp.yaw_sp_rad = self.attitude_rad[2]
        self._inp.flying = 1.0
        self._leave_diag()
        self._mode = FlightMode.POSHOLD
        if self._landed_state != LANDED_IN_AIR:
            self._landed_state = LANDED_TAKEOFF
        self._say(_SEV_INFO, f"Takeoff to {alt:.1f} m")
        return CommandOutcome(True)

    def land(self) -> CommandOutcome:
        """Descend at the controller's descent limit and disarm on touchdown."""
        if self._mode is FlightMode.LAND:
            return CommandOutcome(True)
        if not self._armed or self.landed:
            return CommandOutcome(False, "Land refused: not flying")
        self._leave_diag()
        self._mode = FlightMode.LAND
        self._landed_state = LANDED_LANDING
        self._inp.x_sp_m = float(self._state.px)
        self._inp.y_sp_m = float(self._state.py)
        # A setpoint below the ground: the velocity limit sets the descent rate.
        self._inp.z_sp_m = 1.0
        self._say(_SEV_INFO, "Landing")
        return CommandOutcome(True)

    def set_mode(self, custom_mode: int) -> CommandOutcome:
        """Switch flight mode (MAV_CMD_DO_SET_MODE, custom mode)."""
        try:
            mode = FlightMode(int(custom_mode))
        except ValueError:
            return CommandOutcome(False, f"Mode {custom_mode} not supported")
        if mode is self._mode:
            return CommandOutcome(True)
        if mode is FlightMode.LAND:
            return self.land()
        if mode is FlightMode.POSHOLD:
            if self._mode is FlightMode.DIAG_HOVER:
                self._leave_diag()
                self._say(_SEV_INFO, "DIAG_HOVER ended, POSHOLD")
            elif self._mode is FlightMode.LAND and self._armed and not self.landed:
                self._hold_here()
                self._landed_state = LANDED_IN_AIR
            self._mode = FlightMode.POSHOLD
            return CommandOutcome(True)
        # DIAG_HOVER
        reason = self._diag_refusal()
        if reason:
            self._say(_SEV_WARNING, reason)
            temporary = self._armed and self._landed_state == LANDED_IN_AIR
            return CommandOutcome(False, reason, temporary=temporary)
        self._mode = FlightMode.DIAG_HOVER
        self._inp.yaw_release = 1.0
        self._diag_entered_s = self.time_s
        self._set_offsets_zero()
        self._say(_SEV_INFO, "DIAG_HOVER: yaw released")
        return CommandOutcome(True)

    def _diag_refusal(self) -> str:
        if not self._armed:
            return "DIAG_HOVER refused: not armed"
        if self._landed_state != LANDED_IN_AIR:
            return "DIAG_HOVER refused: not airborne"
        if self._mode is not FlightMode.POSHOLD:
            return "DIAG_HOVER refused: not in POSHOLD"
        if not self.is_steady_hover():
            return "DIAG_HOVER refused: hover not steady"
        return ""

    def submit_offsets(self, offsets: Sequence[float]) -> None:
        """Take raw excitation offsets (SET_ACTUATOR_CONTROL_TARGET controls[0..n-1]).

        Ignored outside DIAG_HOVER. Non-finite entries count as zero.
        """
        if self._mode is not FlightMode.DIAG_HOVER:
            return
        n = self.params.n_rotors
        raw = np.zeros(n)
        vals = [float(x) for x in list(offsets)[:n]]
        raw[: len(vals)] = vals
        self._raw_offsets = project_offsets(raw, self._d.alloc, self._params["DIAG_MAX_AMP"])
        self._last_offset_s = self.time_s
        # Offsets come only from the companion: they prove it alive as well as
        # its heartbeat does (see _supervise for why this matters).
        self._last_companion_hb_s = self.time_s
        self._apply_offsets(1.0)

    def companion_heartbeat(self) -> None:
        """Note a HEARTBEAT from the companion (component 191)."""
        self._last_companion_hb_s = self.time_s

    # -------------------------------------------------------------- guidance
    # What an autopilot personality (:mod:`sitl_sim.personality`) steers with:
    # the controller's setpoints, set directly, with no mode logic of their own.

    @property
    def position_target_ned_m(self) -> tuple[float, float, float]:
        """The position controller's setpoint, NED from home [m]."""
        inp = self._inp
        return (float(inp.x_sp_m), float(inp.y_sp_m), float(inp.z_sp_m))

    def set_position_target(self, north_m: float, east_m: float, down_m: float) -> None:
        """Steer the position controller to (north, east, down) from home [m]."""
        self._inp.x_sp_m = float(north_m)
        self._inp.y_sp_m = float(east_m)
        self._inp.z_sp_m = float(down_m)

    def set_heading_target(self, yaw_rad: float, yaw_rate_ff_rad_s: float = 0.0) -> None:
        """Heading setpoint [rad] and the yaw-rate feed-forward of the rate loop [rad/s]."""
        self._inp.yaw_sp_rad = math.atan2(math.sin(yaw_rad), math.cos(yaw_rad))
        self._inp.yaw_rate_ff_rad_s = float(yaw_rate_ff_rad_s)

    def hold_position(self) -> None:
        """Hold the present position (ends a landing in the air; POSHOLD underneath)."""
        if self._mode is FlightMode.LAND and self._armed and not self.landed:
            self._landed_state = LANDED_IN_AIR
        if self._mode is not FlightMode.POSHOLD:
            self._leave_diag()
            self._mode = FlightMode.POSHOLD
        self._hold_here()

    # ------------------------------------------------------------ parameters
    def param_names(self) -> list[str]:
        """Names of the vehicle's parameters, in a stable order."""
        return list(self._params)

    def get_param(self, name: str) -> float:
        """Value of parameter ``name`` (KeyError if unknown)."""
        return self._params[name]

    def set_param(self, name: str, value: float) -> float:
        """Set a parameter; fault parameters act immediately. Returns the value in force."""
        if name not in self._params:
            raise KeyError(name)
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}: value must be finite")
        key = name.rsplit("_", 1)[-1] if name.startswith("SIM_M") else name
        lo, hi = _PARAM_LIMITS[key]
        if not lo <= v <= hi:
            raise ValueError(f"{name}: {v} outside [{lo}, {hi}]")
        if name == "SIM_ESC_MODE":
            if v != round(v):
                raise ValueError(f"{name}: {v} is not 0 (speed) or 1 (duty)")
            self.params = self.params.with_esc_mode(ESC_MODES[round(v)])
            self._d = derive(self.params)
        field_name = ENVIRONMENT_PARAMS.get(name)
        if field_name is not None:
            env = replace(self._env, **{field_name: v})
            self.params.check_environment(env)
            self._env = env
            self._apply_environment()
        if name == "SIM_BATT_SOC":
            self._state.soc = v
        self._params[name] = v
        if name.startswith("SIM_M"):
            i = int(name[5:].split("_", 1)[0]) - 1
            if key == "KT":
                self._inp.kt_scale[i] = self._spread[i] * v
            else:
                self._inp.friction_nms_rad[i] = v
        return v

    def pop_events(self) -> list[VehicleEvent]:
        """STATUSTEXTs the vehicle wants to say, oldest first (and forget them)."""
        ev, self._events = self._events, []
        return ev

    # ------------------------------------------------------------- internals
    def _say(self, severity: int, text: str) -> None:
        self._events.append(VehicleEvent(severity, text))
        if len(self._events) > 100:
            del self._events[:-100]

    def _apply_environment(self) -> None:
        env = self._env
        self._inp.density_ratio = env.density_ratio
        self._inp.payload_kg = env.payload_kg
        self._inp.ambient_offset_k = env.ambient_offset_k

    def _hold_here(self) -> None:
        s = self._state
        self._inp.x_sp_m = float(s.px)
        self._inp.y_sp_m = float(s.py)
        self._inp.z_sp_m = float(s.pz)

    def _set_offsets_zero(self) -> None:
        self._raw_offsets = np.zeros(self.params.n_rotors)
        self._apply_offsets(0.0)

    def _apply_offsets(self, gain: float) -> None:
        for i, x in enumerate(self._raw_offsets):
            self._inp.offsets[i] = float(x) * gain

    def _leave_diag(self) -> None:
        if self._mode is FlightMode.DIAG_HOVER:
            self._mode = FlightMode.POSHOLD
        self._inp.yaw_release = 0.0
        # Hold the heading the vehicle drifted to, rather than snapping back.
        self._inp.yaw_sp_rad = self.attitude_rad[2]
        self._set_offsets_zero()

    def _supervise(self) -> None:
        x = self._x
        t = float(x[T_S])
        pz = float(x[PZ])
        # Steady-hover timer: armed, in the air, and steady at this instant.
        if (
            self._armed
            and self._landed_state == LANDED_IN_AIR
            and steady_now(
                x,
                self._u,
                STEADY_SPEED_M_S,
                STEADY_TILT_RAD,
                STEADY_RATE_RAD_S,
                STEADY_POS_ERR_M,
            )
        ):
            if self._steady_since_s is None:
                self._steady_since_s = t
        else:
            self._steady_since_s = None
        # Takeoff complete.
        if self._landed_state == LANDED_TAKEOFF and abs(pz - self._inp.z_sp_m) < 0.3:
            self._landed_state = LANDED_IN_AIR
            self._say(_SEV_INFO, "Takeoff complete, POSHOLD")
        # Touchdown and auto-disarm after landing.
        on_ground = pz >= -1e-6
        mode = self._mode
        if mode is _LAND and on_ground:
            if self._ground_since_s is None:
                self._ground_since_s = t
            elif t - self._ground_since_s >= 1.0:
                self._ground_since_s = None
                self._landed_state = LANDED_ON_GROUND
                self._inp.flying = 0.0
                self._mode = FlightMode.POSHOLD
                self._inp.z_sp_m = 0.0
                self._say(_SEV_INFO, "Landed")
                self._disarm()
        elif mode is not _LAND:
            self._ground_since_s = None
        # DIAG_HOVER envelope. The companion's liveness is its last message of
        # either kind: its 1 Hz heartbeat alone cannot carry a 1 s timeout (one
        # late packet would end every session, and at --speedup X heartbeats
        # arrive X simulated seconds apart), while its >= 50 Hz offsets can.
        if self._mode is _DIAG_HOVER:
            since_offset = t - max(self._last_offset_s, self._diag_entered_s)
            since_hb = t - max(self._last_companion_hb_s, self._diag_entered_s)
            timeout = self._params["DIAG_TIMEOUT"]
            if since_offset >= DIAG_LINK_TIMEOUT_S or since_hb >= DIAG_LINK_TIMEOUT_S:
                why = "no offsets" if since_offset >= DIAG_LINK_TIMEOUT_S else "no companion"
                self._leave_diag()
                self._say(_SEV_WARNING, f"DIAG_HOVER: {why} for 1 s, back to POSHOLD")
            elif since_offset > timeout:
                fade = max(0.0, 1.0 - (since_offset - timeout) / OFFSET_FADE_S)
                self._apply_offsets(fade)
