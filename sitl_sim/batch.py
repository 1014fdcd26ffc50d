"""The batch engine: the one model of :mod:`sitl_sim.physics.core` over N
vehicles at once, each with its own faults and seed (a parallel loop over
vehicles of the same compiled step the live emulator runs,
:func:`sitl_sim.physics.kernel.hover_batch`).

It flies every vehicle in yaw-released diagnostic hover (DIAG_HOVER) with the
null-space excitation applied from the start, lets the loops settle for
``settle_s``, then records noise-free ESC telemetry and the applied commands at
``sample_rate_hz`` for ``duration_s``: each sample's current and command are
their means over the interval since the previous sample (an ESC reports its
mean current since its previous report; the command is reported the same way,
see :meth:`sitl_sim.vehicle.SimVehicle.actuator_outputs_mean`), from the
charge and command integrals the step keeps at 1 kHz. Noise is applied
afterwards with :func:`sitl_sim.telemetry.apply_noise`, as the paper did.

The live emulator calls the same step for one vehicle; a test checks that both
give the same trajectories for the same inputs.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis.config import null_space_pattern
from sitl_sim.params import (
    DEFAULT_PARAMS,
    ESC_MODES,
    ISA_SEA_LEVEL_TEMPERATURE_C,
    REFERENCE_DENSITY_KG_M3,
    THRUST_DEMAND_RANGE,
    VehicleParams,
    air_density_kg_m3,
    isa_pressure_pa,
)
from sitl_sim.physics import kernel
from sitl_sim.physics.core import (
    CoreInputs,
    CoreState,
    Derived,
    derive,
    initial_state,
)

__all__ = [
    "BatchRecord",
    "BatchSpec",
    "default_amplitude",
    "excitation_pattern",
    "manufacturing_spread",
    "run_hover_batch",
]

#: Hover altitude of the batch vehicles [m] (well clear of the ground).
BATCH_ALTITUDE_M = 5.0


def default_amplitude(esc_mode: str = "speed") -> float:
    """3 % of the hover command (docs/METHOD.md, "Reference estimate") with ``esc_mode`` ESCs.

    0.0124 for speed ESCs (speed reference 0.412), 0.0139 for duty ESCs (duty 0.464).
    """
    return 0.03 * DEFAULT_PARAMS.with_esc_mode(esc_mode).hover_command()


@dataclass(frozen=True)
class BatchSpec:
    """What to fly: N vehicles' faults and seeds, and the excitation.

    Attributes
    ----------
    kt_scale
        (N, n_rotors) thrust-coefficient scale per vehicle and rotor.
    friction_nms_rad
        (N, n_rotors) added viscous friction [N m s/rad].
    seeds
        (N,) per-vehicle seed of the manufacturing spread.
    duration_s
        Recorded (excitation) time [s].
    settle_s
        Yaw-released hover settle time before recording [s].
    excitation_amplitude
        Offset amplitude in normalised command units (largest rotor); NaN (the
        default): :func:`default_amplitude` of ``esc_mode``, 3 % of the hover
        command.
    excitation_freq_hz
        Excitation frequency [Hz].
    sample_rate_hz
        Recorded telemetry rate [Hz]; must divide the physics rate.
    manufacturing_spread
        Draw each rotor's thrust coefficient within +- the params' spread.
    esc_mode
        ``"speed"`` (closed-loop speed ESC) or ``"duty"`` (open loop: the
        command is the duty cycle); it replaces the params' ``esc_mode``.
    temperature_c
        (N,) air temperature per vehicle [degC]; None (default): 15, the ISA
        sea level (:class:`sitl_sim.params.Environment`).
    baro_alt_m
        (N,) pressure altitude per vehicle [m]; None (default): 0.
    payload_kg
        (N,) payload per vehicle [kg]; None (default): 0.
    soc
        (N,) battery state of charge at the start [0..1]; None (default): the
        params' ``battery.initial_soc``.
    """

    kt_scale: NDArray[np.float64]
    friction_nms_rad: NDArray[np.float64]
    seeds: NDArray[np.int64]
    duration_s: float = 20.0
    settle_s: float = 3.0
    excitation_amplitude: float = math.nan
    excitation_freq_hz: float = 5.0
    sample_rate_hz: float = 200.0
    manufacturing_spread: bool = True
    esc_mode: str = "speed"
    temperature_c: NDArray[np.float64] | None = field(default=None)
    baro_alt_m: NDArray[np.float64] | None = field(default=None)
    payload_kg: NDArray[np.float64] | None = field(default=None)
    soc: NDArray[np.float64] | None = field(default=None)

    def __post_init__(self) -> None:
        if self.esc_mode not in ESC_MODES:
            raise ValueError(f"esc_mode must be one of {ESC_MODES}, got {self.esc_mode!r}")
        if math.isnan(self.excitation_amplitude):
            object.__setattr__(self, "excitation_amplitude", default_amplitude(self.esc_mode))
        n = self.n_vehicles
        for name in ("temperature_c", "baro_alt_m", "payload_kg", "soc"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {np.shape(value)}")
        if self.payload_kg is not None and np.any(np.asarray(self.payload_kg) < 0.0):
            raise ValueError("payload_kg must be >= 0")
        if self.soc is not None and not np.all(
            (np.asarray(self.soc) >= 0.0) & (np.asarray(self.soc) <= 1.0)
        ):
            raise ValueError("soc must be within 0..1")

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles N."""
        return int(np.asarray(self.kt_scale).shape[0])

    def environment_arrays(
        self, params: VehicleParams = DEFAULT_PARAMS
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(N,) arrays: density ratio rho / rho0, payload [kg], air over ISA 15 degC [K].

        Raises
        ------
        ValueError
            A vehicle needs a hover thrust the altitude loop cannot trim
            (:data:`sitl_sim.params.THRUST_DEMAND_RANGE`).
        """
        n = self.n_vehicles
        temp = _or_default(self.temperature_c, n, ISA_SEA_LEVEL_TEMPERATURE_C)
        alt = _or_default(self.baro_alt_m, n, 0.0)
        payload = _or_default(self.payload_kg, n, 0.0)
        ratio = air_density_kg_m3(isa_pressure_pa(alt), temp) / REFERENCE_DENSITY_KG_M3
        m0 = params.airframe.mass_kg
        demand = ((m0 + payload) / m0) / ratio
        lo, hi = THRUST_DEMAND_RANGE
        bad = np.flatnonzero((demand < lo) | (demand > hi))
        if bad.size:
            raise ValueError(
                f"vehicles {bad[:5].tolist()} need {demand[bad[0]]:.2f} x the nominal hover "
                f"thrust; the altitude loop trims {lo}..{hi}"
            )
        return ratio, payload, temp - ISA_SEA_LEVEL_TEMPERATURE_C


def _or_default(value: NDArray[np.float64] | None, n: int, default: float) -> NDArray[np.float64]:
    if value is None:
        return np.full(n, default)
    return np.asarray(value, dtype=float).reshape(n)


@dataclass(frozen=True)
class BatchRecord:
    """Noise-free telemetry of N vehicles over K samples (rotor order per docs/INTERFACES.md).

    ``current_a`` and ``command`` are each sample interval's means (the
    module's notes); ``charge_as`` (N, K, n) is each ESC's charge since boot at
    the samples [A s] (None in a record made without it), for a telemetry
    model's means over longer intervals.
    """

    t_s: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    current_a: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    command: NDArray[np.float64]
    temperature_c: NDArray[np.float64]
    charge_as: NDArray[np.float64] | None = None

    @property
    def rpm(self) -> NDArray[np.float64]:
        """Rotor speed [rpm], (N, K, n)."""
        return self.omega_rad_s * (60.0 / (2.0 * math.pi))


def excitation_pattern(d: Derived) -> NDArray[np.float64]:
    """The null-space direction scaled to max |n| = 1, first rotor positive.

    With a one-dimensional null space (quad-X) this is [+1, +1, -1, -1]; with a
    larger one the first basis vector is used. Computed by the diagnosis core's
    :func:`~companion.diagnosis.config.null_space_pattern` on the vehicle's
    roll, pitch and thrust rows, unrounded and at the mixer's tolerance (the
    bench's excitation stays bit for bit what it was).
    """
    rows = np.asarray(d.alloc.effectiveness, dtype=float)[[0, 1, 3], :]
    return np.asarray(null_space_pattern(rows, rtol=1e-10, decimals=None), dtype=float)


def manufacturing_spread(seed: int, n_rotors: int, spread_frac: float) -> NDArray[np.float64]:
    """Per-rotor thrust-coefficient factors of one vehicle (the same draw as SimVehicle's)."""
    rng = np.random.default_rng(seed)
    return 1.0 + rng.uniform(-spread_frac, spread_frac, n_rotors)


def run_hover_batch(
    spec: BatchSpec,
    params: VehicleParams = DEFAULT_PARAMS,
    progress: Callable[[float], None] | None = None,
    *,
    threads: bool = True,
) -> BatchRecord:
    """Fly N vehicles in excited, yaw-released hover and record their telemetry.

    ``threads``: spread the vehicles over the compiler's threads (one per core);
    a caller that already runs one process per core passes False.

    The ESCs run in ``spec.esc_mode`` whatever ``params.propulsion.esc_mode`` says.
    """
    params = params.with_esc_mode(spec.esc_mode)
    d = derive(params)
    n_veh = spec.n_vehicles
    n_rot = d.n
    kt = np.asarray(spec.kt_scale, dtype=float).reshape(n_veh, n_rot)
    fr = np.asarray(spec.friction_nms_rad, dtype=float).reshape(n_veh, n_rot)
    seeds = np.asarray(spec.seeds).reshape(n_veh)
    if spec.manufacturing_spread:
        spread = np.stack(
            [manufacturing_spread(int(s), n_rot, params.propulsion.kt_spread_frac) for s in seeds]
        )
    else:
        spread = np.ones((n_veh, n_rot))
    kt_eff = kt * spread
    zeros = np.zeros(n_veh)
    ratio, payload, offset_k = spec.environment_arrays(params)
    soc = params.battery.initial_soc if spec.soc is None else _or_default(spec.soc, n_veh, 0.0)
    state: CoreState = initial_state(
        d,
        zeros=zeros,
        hover=True,
        altitude_m=BATCH_ALTITUDE_M,
        soc=soc,
        density_ratio=ratio,
        payload_kg=payload,
        ambient_offset_k=offset_k,
    )
    pattern = excitation_pattern(d)
    inp = CoreInputs(
        armed=1.0,
        flying=1.0,
        x_sp_m=0.0,
        y_sp_m=0.0,
        z_sp_m=-BATCH_ALTITUDE_M,
        yaw_sp_rad=0.0,
        yaw_release=1.0,
        offsets=[0.0] * n_rot,
        kt_scale=[kt_eff[:, i].copy() for i in range(n_rot)],
        friction_nms_rad=[fr[:, i].copy() for i in range(n_rot)],
        density_ratio=ratio,
        payload_kg=payload,
        ambient_offset_k=offset_k,
    )
    every = round(1.0 / (spec.sample_rate_hz * d.dt_s))
    if every < 1 or abs(every * d.dt_s * spec.sample_rate_hz - 1.0) > 1e-9:
        raise ValueError("sample_rate_hz must divide the physics rate")
    settle_steps = round(spec.settle_s / d.dt_s)
    n_samples = round(spec.duration_s * spec.sample_rate_hz)
    total_steps = settle_steps + n_samples * every
    amp = spec.excitation_amplitude
    w_e = 2.0 * math.pi * spec.excitation_freq_hz
    xs = state.values
    us = inp.broadcast(n_veh).copy()
    pattern = np.asarray(pattern, dtype=float)
    rec = np.empty((7, n_veh, n_samples, n_rot))
    # In slices, so a long batch reports its progress; the state carries over.
    # One slice ends where the recording starts: the integrals there open the
    # first sample's interval.
    n_slices = 1 if progress is None else min(50, max(1, total_steps // 1000))
    bounds = np.linspace(0, total_steps, n_slices + 1).round().astype(int)
    bounds = np.unique(np.append(bounds, settle_steps))
    at_start = state.copy()
    for k0, k1 in itertools.pairwise(bounds):
        kernel.hover_batch(
            xs,
            us,
            d.consts,
            d.rotor_table,
            pattern,
            amp,
            w_e,
            int(k0),
            int(k1),
            settle_steps,
            every,
            rec,
            parallel=threads,
        )
        if int(k1) == settle_steps:
            at_start = state.copy()
        if progress is not None:
            progress(int(k1) / total_steps)
    # The sample instants: the same for every vehicle, the state's t_s after the step.
    t_rec = np.asarray((settle_steps + every * np.arange(1, n_samples + 1)) * d.dt_s, dtype=float)
    omega, cur, volt, cmd, temp, charge, u_int = rec
    span_s = every * d.dt_s
    # The point samples of current and command give way to the interval means,
    # in place: a 1,000 x 30 s record is 190 MB per field, and fresh arrays for
    # the means cost the batch a third of its throughput (bench_physics).
    _interval_means_into(cur, charge, np.asarray(at_start.q_dc_as).T, span_s)
    _interval_means_into(cmd, u_int, np.asarray(at_start.u_int_s).T, span_s)
    return BatchRecord(
        t_s=t_rec,
        omega_rad_s=omega,
        current_a=cur,
        voltage_v=volt,
        command=cmd,
        temperature_c=temp,
        charge_as=charge,
    )


def _interval_means_into(
    out: NDArray[np.float64],
    integral: NDArray[np.float64],
    start: NDArray[np.float64],
    span_s: float,
) -> None:
    """(N, K, n) means over each sample interval, from an integral at the samples, into ``out``.

    ``start`` (N, n) is the integral where the first interval opens.
    """
    np.subtract(integral[:, 1:], integral[:, :-1], out=out[:, 1:])
    np.subtract(integral[:, 0], start, out=out[:, 0])
    np.divide(out, span_s, out=out)
