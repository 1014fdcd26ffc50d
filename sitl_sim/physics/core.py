"""The one model of the quadrotor: plant (rigid body, motors, ESCs, battery,
thermal) and the cascaded flight controller with its mixer.

This module is the model's Python face: its constants (:class:`Derived`), its
state and inputs (:class:`CoreState`, :class:`CoreInputs`: named views on flat
float vectors), the hover trim (:func:`initial_state`) and the step
(:func:`step`), which runs :func:`sitl_sim.physics.kernel.step_kernel`, the one
implementation of the equations below, compiled by numba when it is installed
(one vehicle for the live emulator, a parallel loop over N vehicles for the
Monte Carlo batch) and interpreted otherwise.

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
Battery: V_bus = OCV(soc) - R_int sum I_dc. The slow states (state of charge, bus
voltage, temperatures) are updated every 5 ms from the currents of that instant
(no algebraic loop; the bus has capacitance anyway), see :func:`_slow_update`.
Each ESC's charge and each rotor's command integral are summed at every 1 ms
step (what the telemetry's interval means are taken from).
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
is :mod:`sitl_sim.control.cascade`; the step runs it at its fixed rates on this
state, in the same arithmetic and under the same compiler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_sim.control.mixer import Allocation, allocation
from sitl_sim.params import GRAVITY_M_S2, VehicleParams, hover_equilibrium
from sitl_sim.physics import kernel
from sitl_sim.physics.layout import (
    COMPILED,
    CONSTANTS,
    INPUT_ROTOR_FIELDS,
    INPUT_SCALARS,
    NS,
    NU,
    ROTOR_CONSTANTS,
    ROTOR_FIELDS,
    STATE_SCALARS,
    input_size,
    state_size,
)

__all__ = [
    "CoreInputs",
    "CoreState",
    "Derived",
    "derive",
    "electrical",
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
    #: (Kp, Ki dt, Ke, kQ, w_max, dt / J) of the ESC + rotor step.
    rotor_consts: tuple[float, float, float, float, float, float]
    #: Open-loop (duty) ESCs: the command is the duty cycle (else a speed reference).
    esc_duty: bool
    #: The mixer's duty curve ``u = w (c1 + c2 w)`` of a duty ESC [s/rad, s^2/rad^2]:
    #: c1 = (Ke + R20 b0 / Ke) / V_h, c2 = R20 kQ / (Ke V_h), V_h the nominal hover bus voltage.
    duty_curve: tuple[float, float]
    #: Per rotor: -y, x, spin, -spin J.
    rotor_geom: tuple[tuple[float, ...], ...]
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
    #: The scalar constants as the kernel reads them (:data:`~sitl_sim.physics.layout.CONSTANTS`).
    consts: NDArray[np.float64] = field(
        default_factory=lambda: np.empty(0), compare=False, repr=False
    )
    #: The per-rotor table, rotor-major (:data:`~sitl_sim.physics.layout.ROTOR_CONSTANTS`).
    rotor_table: NDArray[np.float64] = field(
        default_factory=lambda: np.empty(0), compare=False, repr=False
    )


def _kernel_constants(d: Derived) -> NDArray[np.float64]:
    special = {
        "n": float(d.n),
        "slow_every": float(d.slow_every),
        "rate_every": float(d.rate_every),
        "attitude_every": float(d.attitude_every),
        "position_every": float(d.position_every),
        "c_rot_x": d.c_rot[0],
        "c_rot_y": d.c_rot[1],
        "c_rot_z": d.c_rot[2],
        "esc_ki_dt": d.rotor_consts[1],
        "dt_j": d.rotor_consts[5],
        "ocv0": d.ocv[0],
        "ocv1": d.ocv[1],
        "ocv2": d.ocv[2],
        "ocv3": d.ocv[3],
        "esc_duty": 1.0 if d.esc_duty else 0.0,
        "duty_c1": d.duty_curve[0],
        "duty_c2": d.duty_curve[1],
        "gravity": GRAVITY_M_S2,
    }
    for axis, k in (("x", 0), ("y", 1), ("z", 2)):
        for gain in ("rate_kp", "rate_ki", "rate_kd", "att_kp"):
            special[f"{gain}_{axis}"] = getattr(d, gain)[k]
    return np.array(
        [float(special[name]) if name in special else float(getattr(d, name)) for name in CONSTANTS]
    )


def _kernel_rotor_table(d: Derived) -> NDArray[np.float64]:
    neg_y, rx, spin, neg_sj = d.rotor_geom
    rows = [(neg_y[i], rx[i], spin[i], neg_sj[i], *d.alloc_rows[i]) for i in range(d.n)]
    table = np.array(rows, dtype=float)
    assert table.shape == (d.n, len(ROTOR_CONSTANTS))
    return table.reshape(-1)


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
    d = Derived(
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
    return replace(d, consts=_kernel_constants(d), rotor_table=_kernel_rotor_table(d))


def _scalar_field(index: int, doc: str) -> property:
    # A float for one vehicle, a copy for a batch: a value read stays what it was.
    def get(self: Any) -> Any:
        v = self._v
        return float(v[index]) if v.ndim == 1 else v[:, index].copy()

    def set_(self: Any, value: Any) -> None:
        self._v[..., index] = value

    return property(get, set_, doc=doc)


def _rotor_field(block: int, base: int, doc: str) -> property:
    def get(self: Any) -> Any:
        n = self._n
        lo = base + block * n
        if self._v.ndim == 1:
            return self._v[lo : lo + n]
        return self._v[:, lo : lo + n].T

    def set_(self: Any, value: Any) -> None:
        n = self._n
        lo = base + block * n
        if self._v.ndim == 1:
            self._v[lo : lo + n] = value
        else:
            self._v[:, lo : lo + n] = np.asarray(value, dtype=float).T

    return property(get, set_, doc=doc)


class _FlatView:
    """Named views on a flat float vector (one vehicle) or its rows ``(N, size)``."""

    __slots__ = ("_n", "_v")

    def __init__(self, values: NDArray[np.float64], n_rotors: int) -> None:
        self._v = values
        self._n = n_rotors

    @property
    def values(self) -> NDArray[np.float64]:
        """The vector (or ``(N, size)`` rows) the kernel works on, not a copy."""
        return self._v

    @property
    def n_vehicles(self) -> int | None:
        """Rows of a batch, or None for one vehicle."""
        return None if self._v.ndim == 1 else int(self._v.shape[0])


class CoreState(_FlatView):
    """Mutable state of the model: named views on the kernel's state vector.

    Each scalar attribute (``px``, ``v_bus``, ...) reads as a float for one vehicle
    or an ``(N,)`` copy for a batch; each per-rotor attribute (``w``, ``temp_c``,
    ...) as an ``(n,)`` view, or ``(n, N)`` for a batch (index 0 = rotor 1): copy
    it to keep a value across a step. Assigning to an attribute, or to an
    element of a per-rotor view, writes the vector.
    ``q_dc_as`` is each ESC's DC input charge since boot [A s] and ``u_int_s``
    the integral of each rotor's applied command [s], both integrated at every
    physics step: an ESC that reports the mean current since its last report
    (current sensing averages; a point sample would alias the command's
    high-frequency content) reads it as a charge difference, and the actuator
    report its mean command likewise.
    """

    __slots__ = ()
    # The views, made below from the layout (here for the type checker).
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
    esc_on: Num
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
    w: Any
    esc_int: Any
    i_ph: Any
    i_dc: Any
    q_dc_as: Any
    u_int_s: Any
    temp_c: Any
    inv_rw: Any
    kt: Any
    b: Any
    u: Any
    u_cmd: Any

    @property
    def step_count(self) -> int:
        """Physics steps since the start."""
        return int(self._v[..., STEP_INDEX].flat[0])

    @property
    def t_s(self) -> float:
        """Simulated time [s] (``step_count dt``)."""
        return float(self._v[..., T_S_INDEX].flat[0])

    def copy(self) -> CoreState:
        """A deep copy."""
        return CoreState(self._v.copy(), self._n)

    @classmethod
    def stack(cls, states: list[CoreState]) -> CoreState:
        """One batch state from the states of several vehicles (copied)."""
        return cls(np.stack([s.values for s in states]), states[0]._n)

    def row(self, j: int) -> CoreState:
        """Vehicle ``j`` of a batch, as a view."""
        return CoreState(self._v[j], self._n)


STEP_INDEX = STATE_SCALARS.index("step_count")
T_S_INDEX = STATE_SCALARS.index("t_s")
for _i, _name in enumerate(STATE_SCALARS):
    if _name not in ("step_count", "t_s"):
        setattr(CoreState, _name, _scalar_field(_i, f"State ``{_name}``."))
for _k, _name in enumerate(ROTOR_FIELDS):
    setattr(CoreState, _name, _rotor_field(_k, NS, f"Per-rotor state ``{_name}``."))


class CoreInputs(_FlatView):
    """Per-vehicle inputs of a step: named views on the kernel's input vector.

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

    Each is a float (one vehicle, or the same for every vehicle of a batch) or
    an ``(N,)`` array (a batch); the per-rotor ones are sequences of ``n`` of
    those. The inputs are a batch when any value is an array.
    """

    __slots__ = ()
    # The views, made below from the layout (here for the type checker).
    armed: Num
    flying: Num
    x_sp_m: Num
    y_sp_m: Num
    z_sp_m: Num
    yaw_sp_rad: Num
    yaw_release: Num
    yaw_rate_ff_rad_s: Num
    density_ratio: Num
    payload_kg: Num
    ambient_offset_k: Num
    offsets: Any
    kt_scale: Any
    friction_nms_rad: Any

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
        offsets: Any,
        kt_scale: Any,
        friction_nms_rad: Any,
        yaw_rate_ff_rad_s: Num = 0.0,
        density_ratio: Num = 1.0,
        payload_kg: Num = 0.0,
        ambient_offset_k: Num = 0.0,
    ) -> None:
        scalars = {
            "armed": armed,
            "flying": flying,
            "x_sp_m": x_sp_m,
            "y_sp_m": y_sp_m,
            "z_sp_m": z_sp_m,
            "yaw_sp_rad": yaw_sp_rad,
            "yaw_release": yaw_release,
            "yaw_rate_ff_rad_s": yaw_rate_ff_rad_s,
            "density_ratio": density_ratio,
            "payload_kg": payload_kg,
            "ambient_offset_k": ambient_offset_k,
        }
        rotors = {"offsets": offsets, "kt_scale": kt_scale, "friction_nms_rad": friction_nms_rad}
        n = len(offsets)
        sizes = {np.size(v) for v in scalars.values()}
        sizes |= {np.size(x) for v in rotors.values() for x in v}
        n_veh = max(sizes)
        shape = (input_size(n),) if n_veh == 1 and not _any_array(scalars, rotors) else None
        values = np.zeros(shape if shape is not None else (n_veh, input_size(n)))
        super().__init__(values, n)
        for name, v in scalars.items():
            setattr(self, name, v)
        for name, seq in rotors.items():
            if len(seq) != n:
                raise ValueError(f"{name}: {len(seq)} values for {n} rotors")
            view = getattr(self, name)
            for i, x in enumerate(seq):
                view[i] = x

    def broadcast(self, n_vehicles: int) -> NDArray[np.float64]:
        """The input rows for ``n_vehicles`` vehicles (one vehicle's inputs repeated)."""
        if self._v.ndim == 2:
            if self._v.shape[0] != n_vehicles:
                raise ValueError(f"inputs for {self._v.shape[0]} vehicles, state for {n_vehicles}")
            return self._v
        return np.ascontiguousarray(np.broadcast_to(self._v, (n_vehicles, self._v.shape[0])))


def _any_array(*groups: dict[str, Any]) -> bool:
    for group in groups:
        for v in group.values():
            items = v if isinstance(v, list | tuple) else [v]
            if any(isinstance(x, np.ndarray) and x.ndim > 0 for x in items):
                return True
    return False


for _i, _name in enumerate(INPUT_SCALARS):
    setattr(CoreInputs, _name, _scalar_field(_i, f"Input ``{_name}``."))
for _k, _name in enumerate(INPUT_ROTOR_FIELDS):
    setattr(CoreInputs, _name, _rotor_field(_k, NU, f"Per-rotor input ``{_name}``."))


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

    ``zeros`` is ``0.0`` for one vehicle or ``np.zeros(N)`` for a batch of N.
    The hover trim is the analytic nominal equilibrium in the environment
    (``density_ratio``, ``payload_kg``, ``ambient_offset_k``, floats or ``(N,)``
    arrays, as :class:`CoreInputs`):
    speeds, currents, ESC integrators, the commands (the speed reference of a
    speed ESC, the duty of a duty ESC) and the altitude loop's integrator at
    the value that makes the nominal thrust curve carry the real weight. The
    closed loop settles the residual (spread, faults; for a duty ESC the
    thrust curve's density mismatch) within a couple of seconds.
    """
    z = zeros
    ops_array = isinstance(zeros, np.ndarray)
    shape = (len(zeros), state_size(d.n)) if ops_array else (state_size(d.n),)
    s = CoreState(np.zeros(shape), d.n)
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
    s.u_int_s = [z + 0.0 for _ in range(d.n)]
    s.inv_rw = [z + 1.0 / (d.r20 * (1.0 + d.tempco * (t_amb - 20.0))) for _ in range(d.n)]
    s.kt = [z + d.kt_nom for _ in range(d.n)]
    s.b = [z + d.b0 for _ in range(d.n)]
    return s


def electrical(s: CoreState, d: Derived) -> list[Num]:
    """Each ESC's DC input current [A] at the present state (what telemetry reports).

    ``I_dc = ((Ke w + R i) i + P_q + R_esc i^2 + k_sw V |i|) / V``: floats for one
    vehicle, ``(N,)`` arrays for a batch.
    """
    x = s.values
    if x.ndim == 1:
        out = np.empty(d.n)
        if COMPILED:
            kernel.electrical_kernel(x, d.consts, out)
            return out.tolist()  # type: ignore[no-any-return]
        cur = [0.0] * d.n
        kernel.electrical_kernel(x.tolist(), d.consts.tolist(), cur)
        return cur
    rows = np.empty((x.shape[0], d.n))
    for j in range(x.shape[0]):
        kernel.electrical_kernel(x[j], d.consts, rows[j])
    return list(rows.T)


def step(s: CoreState, inp: CoreInputs, d: Derived, n_steps: int = 1) -> None:
    """Advance the model by ``n_steps`` physics steps of ``d.dt_s``, in place.

    One vehicle, or every vehicle of a batch state (the inputs one vehicle's,
    shared, or a batch of the same size).
    """
    x = s.values
    if x.ndim == 1:
        if inp.values.ndim != 1:
            raise ValueError("batch inputs for a single-vehicle state")
        if COMPILED:
            kernel.step_kernel(x, inp.values, d.consts, d.rotor_table, n_steps)
        else:
            row = x.tolist()
            kernel.step_kernel(
                row, inp.values.tolist(), d.consts.tolist(), d.rotor_table.tolist(), n_steps
            )
            x[:] = row
        return
    kernel.step_batch(x, inp.broadcast(x.shape[0]), d.consts, d.rotor_table, n_steps)
