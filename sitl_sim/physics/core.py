"""The one model of the quadrotor: plant (rigid body, motors, ESCs, battery,
thermal) and the cascaded flight controller with its mixer.

Written once in element-wise arithmetic over per-quantity variables, so that
the same function integrates one vehicle with Python floats (the live
emulator) or N vehicles with ``(N,)`` numpy arrays (the Monte Carlo batch);
see :mod:`sitl_sim.physics.ops`.

Model
-----
Rigid body (NED world, FRD body, quaternion body->world):
    m dv/dt = R(q) [0, 0, -sum f_i] + [0, 0, m g] - c1 v - c2 |v| v
    I dW/dt = tau - W x (I W) - W x h_rotors - c_rot W
Roll and pitch torques come from the rotor positions, yaw torque is the
reaction of each motor's electromagnetic torque net of its bearing friction
(the friction is internal to the motor, so it does not reach the body):
``tau_z = sum s_i (tau_em,i - b_i w_i)``, s_i = +1 for a CCW rotor.

Motor + propeller, per rotor:
    J dw/dt = Kt i - s kQ w^2 - b w      thrust f = s kT w^2
where s = rho / rho0 is the air density over the density at which kT and kQ
hold (ISA sea level, :data:`sitl_sim.params.REFERENCE_DENSITY_KG_M3`), a
per-vehicle input (:class:`CoreInputs`, from :class:`sitl_sim.params.Environment`);
the mass is the airframe's plus the payload, also an input. The autopilot's
thrust curve and mass model stay nominal: the altitude loop's integrator takes
up what density and payload change, as a hover-thrust estimate does;
:func:`initial_state` starts it there.
    i = (d V_bus - Ke w) / R(T)           (quasi-static, see below)
with an ESC in one of two modes (``PropulsionParams.esc_mode``):

* ``speed`` (default): the normalised command u is a speed reference
  ``u w_max``; the ESC closes a PI speed loop on the duty cycle ``d`` (plus
  back-EMF feed-forward), saturating to [0, 1], its integrator clamped
  (anti-windup);
* ``duty`` (open loop, as BLHeli_32 / AM32 / BLHeli_S by default): ``d = u``;
  the speed follows from the bus voltage, the back-EMF and the load. The PI
  integrator is kept at the value the speed loop would hold at this duty and
  speed (``d - Ke w / V``), so a switch back to ``speed`` is bumpless.

The phase
current is quasi-static: the winding's L/R (~0.5 ms for a 28xx motor) is two
decades faster than the 5 Hz excitation and one below the 1 ms step, so the
electrical transient carries nothing the diagnosis can see; the rotor inertia,
which dominates the current response at 5 Hz, is modelled.

ESC DC input current (what ESC telemetry reports):
    I_dc = (P_phase + P_q + R_esc i^2 + k_sw V |i|) / V,  P_phase = (Ke w + R i) i
Battery: V_bus = OCV(soc) - R_int sum I_dc. The slow states (charge, bus
voltage, temperatures) are updated every 5 ms from the currents of that instant
(no algebraic loop; the bus has capacitance anyway), see :func:`_slow_update`.
Thermal, per rotor: C dT/dt = (R + R_esc) i^2 + P_q + P_sw - (T - T_amb)/R_th;
the winding resistance follows T (copper tempco): a slow, reversible,
environmental effect on the current.

Integration: fixed 1 ms step, semi-implicit (symplectic) Euler: velocities and
rates first, then positions and attitude with the new values; quaternion
renormalised every step. The fastest dynamics are the ESC speed loop (20 ms) and
the rate loop (~40 ms), 20-40 steps per time constant: first-order accuracy is
ample, and the method costs one derivative evaluation per step, which is what
lets the live path run far faster than real time.

Ground: a unilateral contact at z = 0 (NED): on contact the vehicle cannot sink,
horizontal motion and body rates stop and the attitude levels (yaw kept).

Controller: the PX4-like cascade (position, velocity, attitude, rate, mixer)
is :mod:`sitl_sim.control.cascade`; :func:`step` runs it at its fixed rates on
this state, in the same arithmetic, so both paths stay one model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from sitl_sim.control.cascade import attitude_loop, position_loop, rate_loop_and_mixer
from sitl_sim.control.mixer import Allocation, allocation
from sitl_sim.params import GRAVITY_M_S2, VehicleParams, hover_equilibrium
from sitl_sim.physics.ops import Ops

__all__ = [
    "CoreInputs",
    "CoreState",
    "Derived",
    "derive",
    "for_arrays",
    "initial_state",
    "step",
]

Num = Any  # float, or np.ndarray of shape (N,)


@dataclass(frozen=True)
class Derived:
    """Constants of one model instance, precomputed from :class:`VehicleParams` (floats only)."""

    n: int
    dt_s: float
    slow_every: int
    rate_every: int
    attitude_every: int
    position_every: int
    mass_kg: float
    ixx: float
    iyy: float
    izz: float
    dt_ixx: float
    dt_iyy: float
    dt_izz: float
    izz_m_iyy: float
    ixx_m_izz: float
    iyy_m_ixx: float
    c_lin: float
    c_quad: float
    c_rot: tuple[float, float, float]
    rotor_x: tuple[float, ...]
    rotor_y: tuple[float, ...]
    spin: tuple[float, ...]
    kt_nom: float
    kq: float
    ke: float
    r20: float
    tempco: float
    j_rotor: float
    b0: float
    w_max: float
    idle: float
    esc_kp: float
    esc_ki: float
    esc_q_w: float
    esc_r: float
    esc_ksw: float
    c_th: float
    r_th: float
    t_amb: float
    cells: float
    ocv: tuple[float, float, float, float]
    r_int: float
    capacity_as: float
    alloc: Allocation
    alloc_rows: tuple[tuple[float, ...], ...]
    alloc_cols: tuple[Any, ...]
    #: (Kp, Ki dt, Ke, kQ, w_max, dt / J) of the ESC + rotor step.
    rotor_consts: tuple[float, float, float, float, float, float]
    #: Open-loop (duty) ESCs: the command is the duty cycle (else a speed reference).
    esc_duty: bool
    #: The mixer's duty curve ``u = w (c1 + c2 w)`` of a duty ESC [s/rad, s^2/rad^2]:
    #: c1 = (Ke + R20 b0 / Ke) / V_h, c2 = R20 kQ / (Ke V_h), V_h the nominal hover bus voltage.
    duty_curve: tuple[float, float]
    #: Per rotor: -y, x, spin, -spin J (lists, scalar path) ...
    rotor_geom: tuple[tuple[float, ...], ...]
    #: ... and the same as (n, 1) columns (array path).
    rotor_cols: tuple[Any, ...]
    # control gains
    rate_kp: tuple[float, float, float]
    rate_ki: tuple[float, float, float]
    rate_kd: tuple[float, float, float]
    att_kp: tuple[float, float, float]
    max_tilt: float
    pos_kp_xy: float
    pos_kp_z: float
    vel_kp_xy: float
    vel_ki_xy: float
    vel_kp_z: float
    vel_ki_z: float
    vmax_xy: float
    vmax_up: float
    vmax_down: float


def derive(params: VehicleParams) -> Derived:
    """Precompute the model's constants (including the ESC PI design and the mixer)."""
    af, pp, bp, cp = params.airframe, params.propulsion, params.battery, params.control
    dt = params.physics_dt_s

    def every(period_s: float) -> int:
        k = round(period_s / dt)
        if k < 1 or abs(k * dt - period_s) > 1e-9:
            raise ValueError(f"loop period {period_s} s is not a multiple of the {dt} s step")
        return int(k)

    ke = pp.ke_v_s_rad
    hover = params.hover_omega_rad_s()
    v_nom = bp.ocv_v(bp.initial_soc)
    # ESC PI design: the plant from duty to speed is b / (s + a) near hover
    # (b = Kt V / (J R), a = Kt Ke / (J R) + (2 kQ w0 + b0) / J). A PI with its zero
    # on the plant pole, Kp = 1 / (b tau), Ki = a Kp, gives a first-order closed
    # loop with time constant tau.
    b = ke * v_nom / (pp.rotor_inertia_kg_m2 * pp.winding_resistance_ohm)
    a = (
        ke * ke / (pp.rotor_inertia_kg_m2 * pp.winding_resistance_ohm)
        + (2.0 * pp.k_torque_nm_per_rad2_s2 * hover + pp.intrinsic_friction_nm_s_rad)
        / pp.rotor_inertia_kg_m2
    )
    esc_kp = 1.0 / (b * pp.speed_loop_time_constant_s)
    alloc = allocation(params)
    geom = (
        tuple(-xy[1] for xy in params.rotor_xy_m),
        tuple(xy[0] for xy in params.rotor_xy_m),
        tuple(float(sp) for sp in params.rotor_spin),
        tuple(-float(sp) * pp.rotor_inertia_kg_m2 for sp in params.rotor_spin),
    )
    rows = tuple(tuple(f) + tuple(r) for f, r in zip(alloc.full, alloc.reduced, strict=True))
    # The autopilot's thrust curve for a duty ESC: calibrated on the nominal motor
    # at the nominal hover bus voltage (fresh battery, ambient temperature).
    v_h = hover_equilibrium(params).bus_voltage_v
    r20 = pp.winding_resistance_ohm
    duty_curve = (
        (ke + r20 * pp.intrinsic_friction_nm_s_rad / ke) / v_h,
        r20 * pp.k_torque_nm_per_rad2_s2 / (ke * v_h),
    )
    return Derived(
        n=params.n_rotors,
        dt_s=dt,
        slow_every=every(0.005),
        rate_every=every(cp.rate_dt_s),
        attitude_every=every(cp.attitude_dt_s),
        position_every=every(cp.position_dt_s),
        mass_kg=af.mass_kg,
        ixx=af.inertia_kg_m2[0],
        iyy=af.inertia_kg_m2[1],
        izz=af.inertia_kg_m2[2],
        dt_ixx=dt / af.inertia_kg_m2[0],
        dt_iyy=dt / af.inertia_kg_m2[1],
        dt_izz=dt / af.inertia_kg_m2[2],
        izz_m_iyy=af.inertia_kg_m2[2] - af.inertia_kg_m2[1],
        ixx_m_izz=af.inertia_kg_m2[0] - af.inertia_kg_m2[2],
        iyy_m_ixx=af.inertia_kg_m2[1] - af.inertia_kg_m2[0],
        c_lin=af.drag_linear_n_s_m,
        c_quad=af.drag_quadratic_n_s2_m2,
        c_rot=af.rotational_damping_nm_s_rad,
        rotor_x=tuple(xy[0] for xy in params.rotor_xy_m),
        rotor_y=tuple(xy[1] for xy in params.rotor_xy_m),
        spin=tuple(float(s) for s in params.rotor_spin),
        kt_nom=pp.k_thrust_n_per_rad2_s2,
        kq=pp.k_torque_nm_per_rad2_s2,
        ke=ke,
        r20=pp.winding_resistance_ohm,
        tempco=pp.copper_tempco_per_k,
        j_rotor=pp.rotor_inertia_kg_m2,
        b0=pp.intrinsic_friction_nm_s_rad,
        w_max=pp.max_speed_rad_s,
        idle=pp.idle_command,
        esc_kp=esc_kp,
        esc_ki=a * esc_kp,
        esc_q_w=pp.esc_quiescent_w,
        esc_r=pp.esc_resistance_ohm,
        esc_ksw=pp.esc_switching_coeff,
        c_th=pp.thermal_capacity_j_per_k,
        r_th=pp.thermal_resistance_k_per_w,
        t_amb=params.ambient_temperature_c,
        cells=float(bp.cells),
        ocv=bp.ocv_coeffs_v,
        r_int=bp.internal_resistance_ohm,
        capacity_as=bp.capacity_ah * 3600.0,
        alloc=alloc,
        alloc_rows=rows,
        alloc_cols=tuple(np.array([r[j] for r in rows]).reshape(-1, 1) for j in range(7)),
        rotor_consts=(
            esc_kp,
            a * esc_kp * dt,
            ke,
            pp.k_torque_nm_per_rad2_s2,
            pp.max_speed_rad_s,
            dt / pp.rotor_inertia_kg_m2,
        ),
        esc_duty=pp.esc_mode == "duty",
        duty_curve=duty_curve,
        rotor_geom=geom,
        rotor_cols=tuple(np.array(g, dtype=float).reshape(-1, 1) for g in geom),
        rate_kp=cp.rate_kp,
        rate_ki=cp.rate_ki,
        rate_kd=cp.rate_kd,
        att_kp=cp.attitude_kp,
        max_tilt=cp.max_tilt_rad,
        pos_kp_xy=cp.position_kp_xy,
        pos_kp_z=cp.position_kp_z,
        vel_kp_xy=cp.velocity_kp_xy,
        vel_ki_xy=cp.velocity_ki_xy,
        vel_kp_z=cp.velocity_kp_z,
        vel_ki_z=cp.velocity_ki_z,
        vmax_xy=cp.max_speed_xy_m_s,
        vmax_up=cp.max_climb_m_s,
        vmax_down=cp.max_descent_m_s,
    )


def for_arrays(d: Derived) -> Derived:
    """The same constants as 0-d numpy arrays, for the array back-end.

    numpy multiplies an array by a 0-d array about 25 % faster than by a Python
    float (no scalar conversion per call), and a physics step is hundreds of such
    calls; the values, and so the results, are identical.
    """

    def conv(v: Any) -> Any:
        if isinstance(v, float):
            return np.asarray(v)
        if isinstance(v, tuple) and v and all(isinstance(x, float) for x in v):
            return tuple(np.asarray(x) for x in v)
        return v

    changes = {
        f.name: conv(getattr(d, f.name))
        for f in fields(d)
        if f.name not in ("dt_s", "rotor_geom", "alloc_rows", "rotor_x", "rotor_y", "spin")
    }
    return replace(d, **changes)


class CoreState:
    """Mutable state of the model; each attribute is a float or an ``(N,)`` array.

    Per-rotor quantities are lists indexed by rotor (index 0 = rotor 1).
    """

    __slots__ = (
        "att_pitch",
        "att_roll",
        "att_yaw",
        "b",
        "esc_int",
        "esc_on",
        "i_dc",
        "i_ph",
        "int_p",
        "int_q",
        "int_r",
        "int_vx",
        "int_vy",
        "int_vz",
        "inv_rw",
        "kt",
        "p",
        "pitch_sp",
        "prev_p",
        "prev_q",
        "prev_r",
        "px",
        "py",
        "pz",
        "q",
        "q_dc_as",
        "qw",
        "qx",
        "qy",
        "qz",
        "r",
        "rate_sp_p",
        "rate_sp_q",
        "rate_sp_r",
        "roll_sp",
        "soc",
        "step_count",
        "t_s",
        "temp_c",
        "thrust_sp",
        "u",
        "u_cmd",
        "v_bus",
        "vx",
        "vy",
        "vz",
        "w",
    )

    px: Num
    py: Num
    pz: Num
    vx: Num
    vy: Num
    vz: Num
    qw: Num
    qx: Num
    qy: Num
    qz: Num
    p: Num
    q: Num
    r: Num
    w: list[Num]
    esc_int: list[Num]
    esc_on: Num
    i_ph: list[Num]
    i_dc: list[Num]
    q_dc_as: list[Num]
    """Each ESC's DC input charge since boot [A s], integrated with the slow states:
    an ESC that reports the mean current since its last report (current sensing
    averages; a point sample would alias the command's high-frequency content)
    reads it as a charge difference."""
    temp_c: list[Num]
    inv_rw: list[Num]
    kt: list[Num]
    b: list[Num]
    u: list[Num]
    u_cmd: list[Num]
    soc: Num
    v_bus: Num
    int_vx: Num
    int_vy: Num
    int_vz: Num
    int_p: Num
    int_q: Num
    int_r: Num
    prev_p: Num
    prev_q: Num
    prev_r: Num
    rate_sp_p: Num
    rate_sp_q: Num
    rate_sp_r: Num
    roll_sp: Num
    pitch_sp: Num
    thrust_sp: Num
    att_roll: Num
    att_pitch: Num
    att_yaw: Num
    step_count: int
    t_s: float

    def copy(self) -> CoreState:
        """A deep copy (arrays copied, lists new)."""
        out = CoreState.__new__(CoreState)
        for name in self.__slots__:
            v = getattr(self, name)
            if isinstance(v, list):
                v = [x.copy() if isinstance(x, np.ndarray) else x for x in v]
            elif isinstance(v, np.ndarray):
                v = v.copy()
            setattr(out, name, v)
        return out


_ROTOR_FIELDS = (
    "w",
    "esc_int",
    "i_ph",
    "i_dc",
    "q_dc_as",
    "temp_c",
    "inv_rw",
    "kt",
    "b",
    "u",
    "u_cmd",
)


class CoreInputs:
    """Per-vehicle inputs of a step; each attribute is a float or an ``(N,)`` array.

    Attributes
    ----------
    armed
        1.0 when the motors may spin, 0.0 stops them (ESC off).
    flying
        1.0 when the flight controller's outputs drive the motors; 0.0 holds them
        at idle and resets the integrators (armed on the ground).
    x_sp_m, y_sp_m, z_sp_m, yaw_sp_rad
        Position (NED) and heading setpoints.
    yaw_release
        1.0 in DIAG_HOVER: yaw is not controlled and not allocated.
    yaw_rate_ff_rad_s
        Yaw-rate feed-forward added to the attitude loop's body-z rate setpoint
        [rad/s] (default 0): how an autopilot personality makes the rate loop
        track a commanded yaw rate while the caller advances ``yaw_sp_rad`` with
        it, roll, pitch, thrust and position still held.
    offsets
        Per-rotor excitation offsets in normalised command units, already
        clipped and projected by the vehicle.
    kt_scale
        Per-rotor thrust-coefficient scale (fault x manufacturing spread).
    friction_nms_rad
        Per-rotor added viscous friction [N m s/rad] (fault).
    density_ratio
        Air density over the reference density, rho / rho0 (default 1.0, the
        ISA sea level): scales thrust and rotor drag torque.
    payload_kg
        Mass carried on top of the airframe [kg] (default 0).
    ambient_offset_k
        Air temperature over the ISA default [K] (default 0): shifts the
        thermal model's ambient.
    """

    __slots__ = (
        "ambient_offset_k",
        "armed",
        "density_ratio",
        "flying",
        "friction_nms_rad",
        "kt_scale",
        "offsets",
        "payload_kg",
        "x_sp_m",
        "y_sp_m",
        "yaw_rate_ff_rad_s",
        "yaw_release",
        "yaw_sp_rad",
        "z_sp_m",
    )

    def __init__(
        self,
        *,
        armed: Num,
        flying: Num,
        x_sp_m: Num,
        y_sp_m: Num,
        z_sp_m: Num,
        yaw_sp_rad: Num,
        yaw_release: Num,
        offsets: list[Num],
        kt_scale: list[Num],
        friction_nms_rad: list[Num],
        yaw_rate_ff_rad_s: Num = 0.0,
        density_ratio: Num = 1.0,
        payload_kg: Num = 0.0,
        ambient_offset_k: Num = 0.0,
    ) -> None:
        self.armed = armed
        self.flying = flying
        self.x_sp_m = x_sp_m
        self.y_sp_m = y_sp_m
        self.z_sp_m = z_sp_m
        self.yaw_sp_rad = yaw_sp_rad
        self.yaw_release = yaw_release
        self.offsets = offsets
        self.kt_scale = kt_scale
        self.friction_nms_rad = friction_nms_rad
        self.yaw_rate_ff_rad_s = yaw_rate_ff_rad_s
        self.density_ratio = density_ratio
        self.payload_kg = payload_kg
        self.ambient_offset_k = ambient_offset_k


def initial_state(
    d: Derived,
    *,
    zeros: Num,
    hover: bool,
    altitude_m: float = 0.0,
    yaw_rad: float = 0.0,
    soc: Num,
    density_ratio: Num = 1.0,
    payload_kg: Num = 0.0,
    ambient_offset_k: Num = 0.0,
) -> CoreState:
    """A state at rest on the ground (``hover=False``) or trimmed in hover.

    ``zeros`` is ``0.0`` for the scalar path or ``np.zeros(N)`` for a batch: it
    fixes the shape of every attribute. The hover trim is the analytic nominal
    equilibrium in the environment (``density_ratio``, ``payload_kg``,
    ``ambient_offset_k``, floats or ``(N,)`` arrays, as :class:`CoreInputs`):
    speeds, currents, ESC integrators, the commands (the speed reference of a
    speed ESC, the duty of a duty ESC) and the altitude loop's integrator at
    the value that makes the nominal thrust curve carry the real weight. The
    closed loop settles the residual (spread, faults; for a duty ESC the
    thrust curve's density mismatch) within a couple of seconds.
    """
    s = CoreState()
    z = zeros
    ops_array = isinstance(zeros, np.ndarray)
    sqrt = np.sqrt if ops_array else math.sqrt
    s.px = z + 0.0
    s.py = z + 0.0
    s.pz = z - altitude_m
    s.vx = z + 0.0
    s.vy = z + 0.0
    s.vz = z + 0.0
    s.qw = z + math.cos(0.5 * yaw_rad)
    s.qx = z + 0.0
    s.qy = z + 0.0
    s.qz = z + math.sin(0.5 * yaw_rad)
    s.p = z + 0.0
    s.q = z + 0.0
    s.r = z + 0.0
    s.soc = z + soc
    s.int_vx = z + 0.0
    s.int_vy = z + 0.0
    s.int_vz = z + 0.0
    s.int_p = z + 0.0
    s.int_q = z + 0.0
    s.int_r = z + 0.0
    s.prev_p = z + 0.0
    s.prev_q = z + 0.0
    s.prev_r = z + 0.0
    s.rate_sp_p = z + 0.0
    s.rate_sp_q = z + 0.0
    s.rate_sp_r = z + 0.0
    s.roll_sp = z + 0.0
    s.pitch_sp = z + 0.0
    s.att_roll = z + 0.0
    s.att_pitch = z + 0.0
    s.att_yaw = z + yaw_rad
    c0, c1, c2, c3 = d.ocv
    voc = d.cells * (c0 + soc * (c1 + soc * (c2 + soc * c3)))
    mass = d.mass_kg + payload_kg
    weight = mass * GRAVITY_M_S2
    t_amb = d.t_amb + ambient_offset_k
    if hover:
        w0 = sqrt(weight / d.n / (d.kt_nom * density_ratio))
        tau = (d.kq * density_ratio) * w0 * w0 + d.b0 * w0
        i_ph = tau / d.ke
        v = voc
        for _ in range(20):  # fixed point for the bus sag; converges in a few rounds
            p_ph = (d.ke * w0 + d.r20 * i_ph) * i_ph
            i_dc = (p_ph + d.esc_q_w + d.esc_r * i_ph * i_ph) / v + d.esc_ksw * abs(i_ph)
            v = voc - d.r_int * d.n * i_dc
        duty = (d.ke * w0 + d.r20 * i_ph) / v
        u0 = duty if d.esc_duty else w0 / d.w_max
        s.w = [z + w0 for _ in range(d.n)]
        s.esc_int = [z + (duty - d.ke * w0 / v) for _ in range(d.n)]
        s.i_ph = [z + i_ph for _ in range(d.n)]
        s.i_dc = [z + i_dc for _ in range(d.n)]
        s.esc_on = z + 1.0
        s.u = [z + u0 for _ in range(d.n)]
        s.u_cmd = [z + u0 for _ in range(d.n)]
        s.v_bus = z + v
        s.thrust_sp = z + weight
        # The altitude loop's integrator where the nominal thrust curve and mass
        # model command the real weight: m_c (g - Ki int_vz) = m g / (rho / rho0).
        # Exactly 0 in the default environment.
        trim = (GRAVITY_M_S2 / d.vel_ki_z) * (1.0 - (mass / d.mass_kg) / density_ratio)
        s.int_vz = z + (np.clip(trim, -2.0, 2.0) if ops_array else max(-2.0, min(2.0, trim)))
    else:
        s.w = [z + 0.0 for _ in range(d.n)]
        s.esc_int = [z + 0.0 for _ in range(d.n)]
        s.i_ph = [z + 0.0 for _ in range(d.n)]
        s.i_dc = [z + 0.0 for _ in range(d.n)]
        s.esc_on = z + 0.0
        s.u = [z + 0.0 for _ in range(d.n)]
        s.u_cmd = [z + 0.0 for _ in range(d.n)]
        s.v_bus = z + voc
        s.thrust_sp = z + 0.0
    s.temp_c = [z + t_amb for _ in range(d.n)]
    s.q_dc_as = [z + 0.0 for _ in range(d.n)]
    s.inv_rw = [z + 1.0 / (d.r20 * (1.0 + d.tempco * (t_amb - 20.0))) for _ in range(d.n)]
    s.kt = [z + d.kt_nom for _ in range(d.n)]
    s.b = [z + d.b0 for _ in range(d.n)]
    s.step_count = 0
    s.t_s = 0.0
    if isinstance(zeros, np.ndarray):
        # The array path keeps per-rotor quantities as (n, N) arrays.
        for name in _ROTOR_FIELDS:
            setattr(s, name, np.stack(getattr(s, name)))
    return s


def electrical(s: CoreState, d: Derived, ops: Ops) -> list[Num]:
    """Each ESC's DC input current [A] at the present state (what telemetry reports).

    ``I_dc = ((Ke w + R i) i + P_q + R_esc i^2 + k_sw V |i|) / V``.
    """
    v = s.v_bus
    inv_v = 1.0 / v
    out = []
    for i in range(d.n):
        i_ph = s.i_ph[i]
        r_w = d.r20 * (1.0 + d.tempco * (s.temp_c[i] - 20.0))
        p_in = (d.ke * s.w[i] + (r_w + d.esc_r) * i_ph) * i_ph
        p_in = p_in + s.esc_on * d.esc_q_w + d.esc_ksw * v * ops.abs(i_ph)
        out.append(p_in * inv_v)
    return out


def _slow_update(s: CoreState, inp: CoreInputs, d: Derived, ops: Ops, dt: float) -> None:
    """Battery, bus voltage, temperatures and per-rotor coefficients (every ``slow_every`` steps).

    These states have time constants of seconds to minutes (battery charge,
    thermal) or are driven by them (winding resistance); updating them at
    200 Hz resolves the 5 Hz excitation in the bus voltage and cuts the cost of
    a physics step by a third. The DC currents are recomputed exactly for
    telemetry by :func:`electrical` whenever a sample is taken.
    """
    s.esc_on = inp.armed
    i_dc = electrical(s, d, ops)
    i_total = 0.0 * s.v_bus
    t_amb = d.t_amb + inp.ambient_offset_k
    rho_ratio = inp.density_ratio
    for i in range(d.n):
        i_ph = s.i_ph[i]
        temp = s.temp_c[i]
        r_w = d.r20 * (1.0 + d.tempco * (temp - 20.0))
        p_loss = (r_w + d.esc_r) * i_ph * i_ph + s.esc_on * d.esc_q_w
        p_loss = p_loss + d.esc_ksw * s.v_bus * ops.abs(i_ph)
        s.temp_c[i] = temp + (p_loss - (temp - t_amb) / d.r_th) * (dt / d.c_th)
        s.inv_rw[i] = 1.0 / (d.r20 * (1.0 + d.tempco * (s.temp_c[i] - 20.0)))
        s.kt[i] = d.kt_nom * inp.kt_scale[i] * rho_ratio
        s.b[i] = d.b0 + inp.friction_nms_rad[i]
        i_total = i_total + i_dc[i]
        s.q_dc_as[i] = s.q_dc_as[i] + i_dc[i] * dt
    s.i_dc = i_dc
    c0, c1, c2, c3 = d.ocv
    soc = s.soc - i_total * (dt / d.capacity_as)
    s.soc = soc
    s.v_bus = d.cells * (c0 + soc * (c1 + soc * (c2 + soc * c3))) - d.r_int * i_total


def _rotor_block(
    w: Num,
    u_cmd: Num,
    off: Num,
    integ: Num,
    inv_rw: Num,
    kt: Num,
    b: Num,
    armed: Num,
    fly: Num,
    v: Num,
    neg_sj: Num,
    rc: tuple[Num, Num, Num, Num, Num, Num],
    open_loop: bool,
    ops: Ops,
) -> tuple[Num, Num, Num, Num, Num, Num, Num]:
    """One physics step of motor + ESC for one rotor (scalars) or all rotors ((n, N) arrays).

    ``open_loop``: a duty ESC (the command is the duty cycle), else a speed ESC.

    Returns the new speed, ESC integrator, applied command, phase current, and
    the rotor's thrust, yaw reaction torque and spin angular momentum (z, FRD,
    without the spin sign for the torque: the caller applies it).
    """
    kp, ki_dt, ke, kq, w_max, dt_j = rc
    u = ops.clip(u_cmd + off * fly, 0.0, 1.0) * armed
    if open_loop:
        duty = u
        # The speed loop's integrator at this duty and speed (bumpless switch back).
        integ = ops.clip(duty - w * (ke / v), -0.5, 0.5) * armed
    else:
        w_ref = u * w_max
        e = w_ref - w
        duty = ops.clip(w_ref * (ke / v) + kp * e + integ, 0.0, 1.0)
        # Integrator clamping (anti-windup) and reset while disarmed.
        integ = ops.clip(integ + ki_dt * e, -0.5, 0.5) * armed
    # A disarmed ESC leaves the phases floating: no current.
    i_ph = (duty * v - ke * w) * inv_rw * armed
    tau_em = ke * i_ph
    t_fric = b * w
    w_new = ops.maximum(w + (tau_em - kq * w * w - t_fric) * dt_j, 0.0)
    f = kt * w * w
    return w_new, integ, u, i_ph, f, tau_em - t_fric, neg_sj * w


def step(s: CoreState, inp: CoreInputs, d: Derived, ops: Ops, n_steps: int = 1) -> None:
    """Advance the model by ``n_steps`` physics steps of ``d.dt_s``, in place."""
    n = d.n
    dt = d.dt_s
    g = GRAVITY_M_S2
    rng_n = range(n)
    kp, ki_dt, ke, kq, w_max, dt_j = d.rotor_consts
    # Rotor drag torque scales with the air density, as the thrust does (s.kt).
    rc = (kp, ki_dt, ke, kq * inp.density_ratio, w_max, dt_j)
    open_loop = d.esc_duty
    neg_y, rx, spin, neg_sj = d.rotor_geom
    c_neg_y, c_rx, c_spin, c_neg_sj = d.rotor_cols
    inv_m_dt = dt / (d.mass_kg + inp.payload_kg)
    for _ in range(n_steps):
        k = s.step_count
        if k % d.slow_every == 0:
            _slow_update(s, inp, d, ops, dt * d.slow_every)
        if k % d.position_every == 0:
            position_loop(s, inp, d, ops)
        if k % d.attitude_every == 0:
            attitude_loop(s, inp, d, ops)
        if k % d.rate_every == 0:
            rate_loop_and_mixer(s, inp, d, ops)

        armed = inp.armed
        fly = inp.flying
        v = s.v_bus
        if ops.stacked:
            # Array path: all rotors at once on (n, N) arrays, constants as (n, 1).
            off = np.asarray(inp.offsets, dtype=float).reshape(-1, 1)
            if off.shape[0] != n:
                off = np.stack([np.broadcast_to(o, v.shape) for o in inp.offsets])
            w_new, integ, u, i_ph, f, t_yaw, hz = _rotor_block(
                s.w,
                s.u_cmd,
                off,
                s.esc_int,
                s.inv_rw,
                s.kt,
                s.b,
                armed,
                fly,
                v,
                c_neg_sj,
                rc,
                open_loop,
                ops,
            )
            s.w, s.esc_int, s.u, s.i_ph = w_new, integ, u, i_ph
            thrust_total = f.sum(axis=0)
            tau_x = (c_neg_y * f).sum(axis=0)
            tau_y = (c_rx * f).sum(axis=0)
            tau_z = (c_spin * t_yaw).sum(axis=0)
            h_z = hz.sum(axis=0)
        else:
            thrust_total = 0.0
            tau_x = 0.0
            tau_y = 0.0
            tau_z = 0.0
            h_z = 0.0
            for i in rng_n:
                w_new, integ, u, i_ph, f, t_yaw, hz = _rotor_block(
                    s.w[i],
                    s.u_cmd[i],
                    inp.offsets[i],
                    s.esc_int[i],
                    s.inv_rw[i],
                    s.kt[i],
                    s.b[i],
                    armed,
                    fly,
                    v,
                    neg_sj[i],
                    rc,
                    open_loop,
                    ops,
                )
                s.w[i] = w_new
                s.esc_int[i] = integ
                s.u[i] = u
                s.i_ph[i] = i_ph
                thrust_total = thrust_total + f
                tau_x = tau_x + neg_y[i] * f
                tau_y = tau_y + rx[i] * f
                tau_z = tau_z + spin[i] * t_yaw
                h_z = h_z + hz

        # Rotational dynamics (body frame), then attitude with the new rates.
        p, q, r = s.p, s.q, s.r
        p = p + (tau_x - q * r * d.izz_m_iyy - q * h_z - d.c_rot[0] * p) * d.dt_ixx
        q = q + (tau_y - r * p * d.ixx_m_izz + p * h_z - d.c_rot[1] * q) * d.dt_iyy
        r = r + (tau_z - p * q * d.iyy_m_ixx - d.c_rot[2] * r) * d.dt_izz
        qw, qx, qy, qz = s.qw, s.qx, s.qy, s.qz
        hdt = 0.5 * dt
        nqw = qw - hdt * (qx * p + qy * q + qz * r)
        nqx = qx + hdt * (qw * p + qy * r - qz * q)
        nqy = qy + hdt * (qw * q - qx * r + qz * p)
        nqz = qz + hdt * (qw * r + qx * q - qy * p)

        # Translational dynamics (NED).
        vx, vy, vz = s.vx, s.vy, s.vz
        drag = d.c_lin + d.c_quad * ops.sqrt(vx * vx + vy * vy + vz * vz)
        # Third column of R(q): the body z axis in the world frame.
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vx = vx - (r13 * thrust_total + drag * vx) * inv_m_dt
        vy = vy - (r23 * thrust_total + drag * vy) * inv_m_dt
        vz = vz + g * dt - (r33 * thrust_total + drag * vz) * inv_m_dt
        px = s.px + vx * dt
        py = s.py + vy * dt
        pz = s.pz + vz * dt

        # Ground contact (unilateral): no sinking, no sliding, no tipping.
        contact = pz >= 0.0
        if ops.any(contact):
            free = 1.0 - contact * 1.0
            pz = pz * free
            vz = ops.where(contact, ops.minimum(vz, 0.0), vz)
            vx = vx * free
            vy = vy * free
            p = p * free
            q = q * free
            r = r * free
            nqx = nqx * free
            nqy = nqy * free
        norm = 1.0 / ops.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        s.qw = nqw * norm
        s.qx = nqx * norm
        s.qy = nqy * norm
        s.qz = nqz * norm
        s.p, s.q, s.r = p, q, r
        s.vx, s.vy, s.vz = vx, vy, vz
        s.px, s.py, s.pz = px, py, pz
        s.step_count = k + 1
        s.t_s = (k + 1) * dt
