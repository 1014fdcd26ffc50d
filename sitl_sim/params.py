"""Vehicle and propulsion parameters of the default quadrotor.

Every value carries its unit in its name and its source or reasoning in the
comment beside it. The anchor is the MathWorks Simscape quadcopter reference
model the paper used (1.27 kg, 10-inch propellers, thrust and torque
coefficients from its kt = 0.1072, kp = 0.0628 at rho = 1.225 kg/m^3); what that
model leaves open (motor constants, inertias, ESC and battery details) is chosen
to be consistent with a 10-inch-prop, 1.3 kg, 4S quad and is argued below.

All dataclasses are frozen: a vehicle's parameters never change under it. Faults
are not parameters; they are separate per-rotor inputs of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

__all__ = [
    "DEFAULT_ENVIRONMENT",
    "DEFAULT_PARAMS",
    "ESC_MODES",
    "ISA_SEA_LEVEL_PRESSURE_PA",
    "ISA_SEA_LEVEL_TEMPERATURE_C",
    "REFERENCE_DENSITY_KG_M3",
    "THRUST_DEMAND_RANGE",
    "AirframeParams",
    "BatteryParams",
    "ControlParams",
    "Environment",
    "HoverEquilibrium",
    "PropulsionParams",
    "VehicleParams",
    "air_density_kg_m3",
    "friction_for_fraction",
    "hover_equilibrium",
    "isa_pressure_pa",
]

GRAVITY_M_S2 = 9.80665

#: ESC control modes (:attr:`PropulsionParams.esc_mode`); index = the emulator's SIM_ESC_MODE.
ESC_MODES = ("speed", "duty")

#: ISA sea-level pressure [Pa]. Source: ICAO Doc 7488 (Manual of the ICAO Standard
#: Atmosphere), ISO 2533:1975.
ISA_SEA_LEVEL_PRESSURE_PA = 101325.0
#: ISA sea-level temperature [degC] (288.15 K). Source: ICAO Doc 7488.
ISA_SEA_LEVEL_TEMPERATURE_C = 15.0
#: ISA troposphere pressure-altitude law ``p = p0 (1 - k h)^n``: k = L / T0 =
#: 0.0065 K/m / 288.15 K = 2.25577e-5 1/m and n = g M / (R* L) = 5.25588.
#: Source: ICAO Doc 7488; the same constants as the NOAA / NWS "pressure altitude"
#: formula and ArduPilot's AP_Baro (get_altitude_difference).
_ISA_K_PER_M = 2.25577e-5
_ISA_EXPONENT = 5.25588
#: Specific gas constant of dry air [J/(kg K)] = R* / M = 8.31446 / 0.0289644.
#: Source: ICAO Doc 7488 (287.05287); 287.05 is the value in common use.
DRY_AIR_GAS_CONSTANT_J_KG_K = 287.05
_KELVIN = 273.15


def isa_pressure_pa(pressure_altitude_m: Any) -> Any:
    """Static pressure [Pa] at a pressure altitude [m] in the ISA troposphere.

    ``p = 101325 (1 - 2.25577e-5 h)^5.25588`` (ICAO Doc 7488; valid to 11 km).
    Element-wise: a float or an array.
    """
    return ISA_SEA_LEVEL_PRESSURE_PA * (1.0 - _ISA_K_PER_M * pressure_altitude_m) ** _ISA_EXPONENT


def air_density_kg_m3(pressure_pa: Any, temperature_c: Any) -> Any:
    """Density of dry air [kg/m^3] from the ideal-gas law, ``rho = p / (R T)``.

    ``R`` = 287.05 J/(kg K), ``T`` in kelvin. Element-wise: floats or arrays.
    The ISA sea level (101325 Pa, 15 degC) gives 1.2250 kg/m^3.
    """
    return pressure_pa / (DRY_AIR_GAS_CONSTANT_J_KG_K * (temperature_c + _KELVIN))


#: Density at which the propulsion's kT and kQ hold [kg/m^3]: the ISA sea level,
#: computed with the same formula (1.22501; the Simscape model's rho = 1.225) so
#: that the default environment's density ratio is exactly 1.0.
REFERENCE_DENSITY_KG_M3: float = air_density_kg_m3(
    ISA_SEA_LEVEL_PRESSURE_PA, ISA_SEA_LEVEL_TEMPERATURE_C
)


@dataclass(frozen=True)
class Environment:
    """What one flight's air and load are (the emulator's SIM_TEMP_C, SIM_BARO_ALT_M,
    SIM_PAYLOAD_KG; the batch's per-vehicle arrays).

    Thrust and rotor drag torque scale with the density ratio ``rho / rho0``
    (blade-element / momentum theory: both coefficients are proportional to the
    density at a given speed); the payload adds to the mass (a point mass at
    the centre of mass: the inertia is unchanged). The thermal model's ambient
    follows the air: ``VehicleParams.ambient_temperature_c`` is the motors' ambient
    at the ISA default, shifted by ``temperature_c - 15``.
    """

    #: Outside air temperature [degC]. Default: ISA sea level.
    temperature_c: float = ISA_SEA_LEVEL_TEMPERATURE_C
    #: Pressure altitude of the flight [m] (the altitude of the static pressure in
    #: the ISA: weather and elevation in one number). Default: 0 (1013.25 hPa).
    baro_alt_m: float = 0.0
    #: Payload carried on top of the airframe's mass [kg]. Default: none.
    payload_kg: float = 0.0

    @property
    def pressure_pa(self) -> float:
        """Static pressure [Pa] (ISA law at :attr:`baro_alt_m`)."""
        return float(isa_pressure_pa(self.baro_alt_m))

    @property
    def density_kg_m3(self) -> float:
        """Air density [kg/m^3]."""
        return float(air_density_kg_m3(self.pressure_pa, self.temperature_c))

    @property
    def density_ratio(self) -> float:
        """``rho / rho0`` with rho0 = :data:`REFERENCE_DENSITY_KG_M3` (1.0 by default)."""
        return self.density_kg_m3 / REFERENCE_DENSITY_KG_M3

    @property
    def ambient_offset_k(self) -> float:
        """Air temperature over the ISA default [K]: the shift of the thermal ambient."""
        return self.temperature_c - ISA_SEA_LEVEL_TEMPERATURE_C


DEFAULT_ENVIRONMENT = Environment()

#: Range of the thrust the autopilot's nominal thrust curve must be trimmed by,
#: ``(m / m0) / (rho / rho0)`` (:meth:`VehicleParams.thrust_demand`): the altitude
#: loop's integrator is clipped to +-2 m/s at Ki = 2 1/s^2 (ControlParams), +-0.41 g;
#: 0.65 .. 1.35 keeps a margin for manoeuvres. Outside it the vehicle could not
#: hold altitude, so the emulator refuses such an environment.
THRUST_DEMAND_RANGE = (0.65, 1.35)


@dataclass(frozen=True)
class AirframeParams:
    """Rigid body of the airframe (quad-X)."""

    #: Take-off mass [kg]. Source: Simscape quadcopter reference model.
    mass_kg: float = 1.27
    #: Distance from the centre of mass to each rotor axis [m]. A 450 mm-class frame
    #: (motor-to-motor diagonal 0.45 m) fits 10-inch props with clearance.
    arm_length_m: float = 0.225
    #: Principal moments of inertia about body x, y, z [kg m^2]. Point masses of
    #: 4 x 0.15 kg (motor + prop + arm share) at 0.225 m give 0.0152 about x/y and
    #: 0.030 about z; the central body adds little. Rounded.
    inertia_kg_m2: tuple[float, float, float] = (0.0150, 0.0150, 0.0270)
    #: Linear translational drag [N s/m]: a few tenths is what rotor-induced drag
    #: ("H-force") gives a quad this size at low speed.
    drag_linear_n_s_m: float = 0.25
    #: Quadratic translational drag [N s^2/m^2]: 0.5 rho Cd A with Cd A ~ 0.08 m^2.
    drag_quadratic_n_s2_m2: float = 0.05
    #: Rotational aerodynamic damping about x, y, z [N m s/rad]. Small for roll and
    #: pitch (the rate loop dominates). About yaw it is what bounds the drift while
    #: yaw control is released in DIAG_HOVER; 0.01 keeps a 0.5 mN m imbalance at
    #: 0.05 rad/s, of the order seen on real quads with yaw released.
    rotational_damping_nm_s_rad: tuple[float, float, float] = (0.002, 0.002, 0.010)


@dataclass(frozen=True)
class PropulsionParams:
    """One motor-propeller unit and its ESC (all four are nominally identical)."""

    #: Thrust coefficient [N/(rad/s)^2]: kt * rho * D^4 / (4 pi^2) of the Simscape
    #: model (kt = 0.1072, D = 0.254 m, rho = 1.225) = 1.385e-5.
    k_thrust_n_per_rad2_s2: float = 1.385e-5
    #: Drag-torque coefficient [N m/(rad/s)^2]: kp * rho * D^5 / (8 pi^3) of the
    #: Simscape model (kp = 0.0628) = 3.28e-7.
    k_torque_nm_per_rad2_s2: float = 3.28e-7
    #: Motor velocity constant [rpm/V]. 700 Kv is the usual match for 10-inch props
    #: on 4S (hover near 45 % of full speed).
    kv_rpm_per_v: float = 700.0
    #: Phase winding resistance at 20 degC [ohm]: typical of a 700 Kv 28xx motor.
    winding_resistance_ohm: float = 0.10
    #: Temperature coefficient of copper resistance [1/K].
    copper_tempco_per_k: float = 0.00393
    #: Rotor + propeller inertia about the spin axis [kg m^2]: a 10 g 10-inch prop
    #: (~4e-5 as a thin rod of its length) plus the motor bell (~1e-5).
    rotor_inertia_kg_m2: float = 5.0e-5
    #: Intrinsic viscous loss of a healthy motor (bearings, eddy currents) [N m s/rad]:
    #: 0.47 mN m at hover speed, about 0.6 % of the hover torque.
    intrinsic_friction_nm_s_rad: float = 1.0e-6
    #: ESC speed reference at full command (normalised command 1.0) [rad/s]:
    #: about Kv x 15.7 V (no-load full speed at a fresh 4S pack) = 1150 rad/s.
    max_speed_rad_s: float = 1150.0
    #: Lowest command while armed (idle spin) [normalised].
    idle_command: float = 0.08
    #: Closed-loop time constant of the ESC speed loop [s]: about 20 ms, as the
    #: issue's reference and fast ESC firmware (closed-loop BLHeli_32 / AM32) give.
    speed_loop_time_constant_s: float = 0.020
    #: ESC quiescent power (gate drivers, MCU) [W].
    esc_quiescent_w: float = 0.15
    #: ESC conduction resistance (two MOSFETs in series per phase path) [ohm].
    esc_resistance_ohm: float = 0.010
    #: ESC switching-loss coefficient: P_sw = k * V_bus * |I_phase| [dimensionless];
    #: 0.005 gives ~0.4 W at hover, a typical 97-98 % ESC efficiency overall.
    esc_switching_coeff: float = 0.005
    #: Lumped thermal capacity of ESC + motor windings [J/K].
    thermal_capacity_j_per_k: float = 60.0
    #: Thermal resistance to ambient in the prop wash [K/W]: ~15 K rise at hover.
    thermal_resistance_k_per_w: float = 4.0
    #: Manufacturing spread of the thrust coefficient (uniform +- this fraction).
    kt_spread_frac: float = 0.01
    #: ESC control mode. ``"speed"``: the ESC closes a PI speed loop on the duty
    #: cycle and the normalised command is a speed reference (x max_speed_rad_s),
    #: as closed-loop BLHeli_32 / AM32, FOC and many DroneCAN ESCs do. ``"duty"``:
    #: open loop, the command is the duty cycle and the speed follows from bus
    #: voltage, back-EMF and load, the default of BLHeli_32, AM32 and BLHeli_S
    #: (docs/METHOD.md, "ESC control"). The autopilot's thrust curve follows the
    #: mode (sitl_sim.physics.core, the mixer).
    esc_mode: str = "speed"

    def __post_init__(self) -> None:
        if self.esc_mode not in ESC_MODES:
            raise ValueError(f"esc_mode must be one of {ESC_MODES}, got {self.esc_mode!r}")

    @property
    def ke_v_s_rad(self) -> float:
        """Back-EMF constant [V s/rad] = torque constant [N m/A] (SI, ideal BLDC)."""
        return 60.0 / (2.0 * math.pi * self.kv_rpm_per_v)


@dataclass(frozen=True)
class BatteryParams:
    """A 4S LiPo pack."""

    #: Cells in series: 4S, the reference pack (14-15 V under load).
    cells: int = 4
    #: Capacity [Ah]: a 5 Ah pack gives ~25 min hover for this vehicle.
    capacity_ah: float = 5.0
    #: Pack internal resistance [ohm] of the reference 4S pack (0.02 ohm).
    internal_resistance_ohm: float = 0.02
    #: Open-circuit cell voltage as a cubic in state of charge s (0..1):
    #: V = c0 + c1 s + c2 s^2 + c3 s^3 [V]; 3.40 V empty, 3.80 V at half, 4.20 V
    #: full, monotonic, a smooth stand-in for a LiPo discharge curve.
    ocv_coeffs_v: tuple[float, float, float, float] = (3.40, 1.10, -0.90, 0.60)
    #: State of charge at boot [0..1]: 15.3 V open circuit, ~15.1 V in hover.
    initial_soc: float = 0.55

    def ocv_v(self, soc: float) -> float:
        """Pack open-circuit voltage [V] at state of charge ``soc``."""
        c0, c1, c2, c3 = self.ocv_coeffs_v
        return self.cells * (c0 + soc * (c1 + soc * (c2 + soc * c3)))


@dataclass(frozen=True)
class ControlParams:
    """Cascaded flight controller, PX4-like structure and loop rates."""

    #: Rate loop period [s] (500 Hz, as PX4's default gyro-driven loop on F4/F7).
    rate_dt_s: float = 0.002
    #: Attitude loop period [s] (250 Hz).
    attitude_dt_s: float = 0.004
    #: Position / velocity loop period [s] (50 Hz, PX4's local position rate).
    position_dt_s: float = 0.020
    #: Rate loop gains per axis (roll, pitch, yaw): angular acceleration command
    #: [rad/s^2] per rate error [rad/s], per integrated error, and per rate change.
    rate_kp: tuple[float, float, float] = (25.0, 25.0, 10.0)
    rate_ki: tuple[float, float, float] = (40.0, 40.0, 5.0)
    rate_kd: tuple[float, float, float] = (0.4, 0.4, 0.0)
    #: Attitude P gains [1/s] (rate setpoint per angle error).
    attitude_kp: tuple[float, float, float] = (6.0, 6.0, 3.0)
    #: Largest tilt the position controller may ask for [rad].
    max_tilt_rad: float = 0.6
    #: Horizontal / vertical position P gains [1/s].
    position_kp_xy: float = 0.9
    position_kp_z: float = 1.0
    #: Velocity PI gains [1/s, 1/s^2].
    velocity_kp_xy: float = 2.0
    velocity_ki_xy: float = 0.4
    velocity_kp_z: float = 4.0
    velocity_ki_z: float = 2.0
    #: Velocity limits [m/s].
    max_speed_xy_m_s: float = 3.0
    max_climb_m_s: float = 1.5
    max_descent_m_s: float = 1.0
    #: Default takeoff altitude when the command does not give one [m].
    default_takeoff_alt_m: float = 2.5


@dataclass(frozen=True)
class VehicleParams:
    """Everything that defines one simulated quadrotor."""

    airframe: AirframeParams = field(default_factory=AirframeParams)
    propulsion: PropulsionParams = field(default_factory=PropulsionParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    control: ControlParams = field(default_factory=ControlParams)
    #: Ambient temperature [degC].
    ambient_temperature_c: float = 20.0
    #: Physics integration step [s]; see sitl_sim.physics.model for the choice.
    physics_dt_s: float = 0.001
    #: Rotor positions in the body frame (x forward, y right) [m], docs/INTERFACES.md order:
    #: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right. Filled from
    #: ``airframe.arm_length_m`` when left empty.
    rotor_xy_m: tuple[tuple[float, float], ...] = ()
    #: Spin direction per rotor seen from above: +1 counter-clockwise, -1 clockwise
    #: (docs/INTERFACES.md: 1 and 2 CCW, 3 and 4 CW).
    rotor_spin: tuple[int, ...] = (1, 1, -1, -1)

    def __post_init__(self) -> None:
        if not self.rotor_xy_m:
            d = self.airframe.arm_length_m * math.sqrt(0.5)
            object.__setattr__(self, "rotor_xy_m", ((d, d), (-d, -d), (d, -d), (-d, d)))
        if len(self.rotor_xy_m) != len(self.rotor_spin):
            raise ValueError("rotor_xy_m and rotor_spin must list the same rotors")

    @property
    def n_rotors(self) -> int:
        """Number of rotors."""
        return len(self.rotor_spin)

    def hover_thrust_per_rotor_n(self, env: Environment | None = None) -> float:
        """Thrust each rotor carries in hover [N] (nominal symmetric vehicle, ``env``'s payload)."""
        payload = 0.0 if env is None else env.payload_kg
        return (self.airframe.mass_kg + payload) * GRAVITY_M_S2 / self.n_rotors

    def hover_omega_rad_s(self, env: Environment | None = None) -> float:
        """Rotor speed in hover [rad/s] (nominal vehicle, in ``env``: default the ISA default).

        ``w_h = sqrt(m g / (n kT rho / rho0))``.
        """
        ratio = 1.0 if env is None else env.density_ratio
        kt = self.propulsion.k_thrust_n_per_rad2_s2 * ratio
        return math.sqrt(self.hover_thrust_per_rotor_n(env) / kt)

    def hover_torque_nm(self, env: Environment | None = None) -> float:
        """Aerodynamic drag torque of one rotor in hover [N m] (in ``env``)."""
        ratio = 1.0 if env is None else env.density_ratio
        kq = self.propulsion.k_torque_nm_per_rad2_s2 * ratio
        return kq * self.hover_omega_rad_s(env) ** 2

    def thrust_demand(self, env: Environment) -> float:
        """Hover thrust needed over the nominal thrust curve's: ``(m / m0) / (rho / rho0)``."""
        return ((self.airframe.mass_kg + env.payload_kg) / self.airframe.mass_kg) / (
            env.density_ratio
        )

    def check_environment(self, env: Environment) -> None:
        """Raise ValueError if the altitude loop cannot trim ``env`` (THRUST_DEMAND_RANGE)."""
        lo, hi = THRUST_DEMAND_RANGE
        demand = self.thrust_demand(env)
        if not lo <= demand <= hi:
            raise ValueError(
                f"environment needs {demand:.2f} x the nominal hover thrust "
                f"(density {env.density_kg_m3:.3f} kg/m^3, payload {env.payload_kg:.2f} kg); "
                f"the altitude loop trims {lo}..{hi}"
            )

    def hover_command(self) -> float:
        """Normalised motor command in hover (nominal vehicle, fresh battery at ambient).

        Speed ESC: speed reference / full-scale speed. Duty ESC: the duty cycle,
        ``(Ke w_h + R i_h) / V_bus`` (:func:`hover_equilibrium`).
        """
        if self.propulsion.esc_mode == "duty":
            return hover_equilibrium(self).duty
        return self.hover_omega_rad_s() / self.propulsion.max_speed_rad_s

    def with_esc_mode(self, esc_mode: str) -> VehicleParams:
        """The same vehicle with its ESCs in ``esc_mode`` (``"speed"`` or ``"duty"``)."""
        if esc_mode == self.propulsion.esc_mode:
            return self
        return replace(self, propulsion=replace(self.propulsion, esc_mode=esc_mode))


DEFAULT_PARAMS = VehicleParams()


def friction_for_fraction(frac: float, params: VehicleParams = DEFAULT_PARAMS) -> float:
    """Viscous friction b [N m s/rad] whose torque at hover speed is ``frac`` of the hover torque.

    The "friction" fault of docs/METHOD.md is ``friction_for_fraction(0.05)``.
    """
    return frac * params.hover_torque_nm() / params.hover_omega_rad_s()


@dataclass(frozen=True)
class HoverEquilibrium:
    """Analytic steady hover of a symmetric vehicle (no spread, no faults, ambient temperature)."""

    omega_rad_s: float
    rpm: float
    phase_current_a: float
    esc_current_a: float
    bus_voltage_v: float
    duty: float
    electrical_power_w: float
    shaft_power_w: float


def hover_equilibrium(
    params: VehicleParams = DEFAULT_PARAMS,
    soc: float | None = None,
    temperature_c: float | None = None,
    env: Environment | None = None,
) -> HoverEquilibrium:
    """Solve the steady hover of the nominal vehicle in closed form.

    Thrust balance gives the speed; torque balance the phase current; the ESC's
    loss model and the battery's internal resistance the DC current and bus
    voltage (a quadratic in the bus voltage, solved exactly).

    Parameters
    ----------
    params
        The vehicle.
    soc
        Battery state of charge [0..1]; default ``params.battery.initial_soc``.
    temperature_c
        Winding temperature [degC]; default the ambient (``params`` shifted by
        the environment's air temperature).
    env
        Air and payload (:class:`Environment`); default the ISA default, no payload.
    """
    pp = params.propulsion
    bp = params.battery
    env = DEFAULT_ENVIRONMENT if env is None else env
    soc = bp.initial_soc if soc is None else soc
    t_amb = params.ambient_temperature_c + env.ambient_offset_k
    t_c = t_amb if temperature_c is None else temperature_c
    omega = params.hover_omega_rad_s(env)
    ke = pp.ke_v_s_rad
    kq = pp.k_torque_nm_per_rad2_s2 * env.density_ratio
    torque = kq * omega**2 + pp.intrinsic_friction_nm_s_rad * omega
    i_ph = torque / ke
    r_w = pp.winding_resistance_ohm * (1.0 + pp.copper_tempco_per_k * (t_c - 20.0))
    p_phase = (ke * omega + r_w * i_ph) * i_ph
    n = params.n_rotors
    # Per ESC: V * I_dc = p_phase + q + r_esc i^2 + k_sw V |i|  ->  I_dc = A / V + k_sw |i|.
    a_w = p_phase + pp.esc_quiescent_w + pp.esc_resistance_ohm * i_ph**2
    b_a = pp.esc_switching_coeff * abs(i_ph)
    # Bus: V = Voc - R (n A / V + n b)  ->  V^2 - (Voc - R n b) V + R n A = 0.
    voc = bp.ocv_v(soc)
    r = bp.internal_resistance_ohm
    c = voc - r * n * b_a
    v = 0.5 * (c + math.sqrt(c * c - 4.0 * r * n * a_w))
    i_dc = a_w / v + b_a
    duty = (ke * omega + r_w * i_ph) / v
    return HoverEquilibrium(
        omega_rad_s=omega,
        rpm=omega * 60.0 / (2.0 * math.pi),
        phase_current_a=i_ph,
        esc_current_a=i_dc,
        bus_voltage_v=v,
        duty=duty,
        electrical_power_w=v * i_dc,
        shaft_power_w=torque * omega,
    )
