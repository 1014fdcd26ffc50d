"""Physics engine speed: the live single-vehicle path and the batch path.

Prints simulated seconds per wall second for
  1. one SimVehicle hovering at 1 kHz physics (bar >= 30, goal >= 100),
  2. the batch engine over N vehicles (default 1,000 x 30 s; bar >= 2,000, goal >= 50,000
     aggregate vehicle-seconds per wall second),
  3. the same batch work done by looping the scalar path (measured on a few vehicles and
     scaled), as the reference of the ratio.

    python benchmarks/bench_physics.py [--vehicles 1000] [--seconds 30]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.params import DEFAULT_PARAMS
from sitl_sim.physics.core import CoreInputs, derive, initial_state, step
from sitl_sim.physics.ops import SCALAR_OPS
from sitl_sim.vehicle import SimVehicle


def live_factor(sim_s: float) -> float:
    v = SimVehicle(noise="realistic", seed=1)
    v.arm(True)
    v.takeoff(5.0)
    v.advance(5.0)
    t0 = time.perf_counter()
    v.advance(sim_s)
    return sim_s / (time.perf_counter() - t0)


def scalar_loop_factor(n_veh: int, sim_s: float) -> float:
    """Aggregate factor of running the batch's work one vehicle at a time (scalar path)."""
    d = derive(DEFAULT_PARAMS)
    steps = round(sim_s / d.dt_s)
    t0 = time.perf_counter()
    for j in range(n_veh):
        s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
        inp = CoreInputs(
            armed=1.0,
            flying=1.0,
            x_sp_m=0.0,
            y_sp_m=0.0,
            z_sp_m=-5.0,
            yaw_sp_rad=0.0,
            yaw_release=1.0,
            offsets=[0.0] * 4,
            kt_scale=[1.0 + 0.001 * j] * 4,
            friction_nms_rad=[0.0] * 4,
        )
        for _ in range(steps):
            e = 0.013 * np.sin(31.41592653589793 * s.t_s)
            inp.offsets = [e, e, -e, -e]
            step(s, inp, d, SCALAR_OPS, 1)
    return n_veh * sim_s / (time.perf_counter() - t0)


def batch_factor(n_veh: int, sim_s: float) -> float:
    spec = BatchSpec(
        kt_scale=np.ones((n_veh, 4)),
        friction_nms_rad=np.zeros((n_veh, 4)),
        seeds=np.arange(n_veh),
        duration_s=sim_s - 1.0,
        settle_s=1.0,
    )
    t0 = time.perf_counter()
    run_hover_batch(spec)
    return n_veh * sim_s / (time.perf_counter() - t0)


def _batch_part(args: tuple[int, int, float]) -> float:
    start, n_veh, sim_s = args
    spec = BatchSpec(
        kt_scale=np.ones((n_veh, 4)),
        friction_nms_rad=np.zeros((n_veh, 4)),
        seeds=np.arange(start, start + n_veh),
        duration_s=sim_s - 1.0,
        settle_s=1.0,
    )
    run_hover_batch(spec)
    return float(n_veh)


def batch_factor_parallel(n_veh: int, sim_s: float, jobs: int) -> float:
    """The same batch split over ``jobs`` worker processes (one per core), as the campaign does."""
    from concurrent.futures import ProcessPoolExecutor

    per = -(-n_veh // jobs)
    parts = [(k * per, min(per, n_veh - k * per), sim_s) for k in range(jobs) if k * per < n_veh]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        done = sum(ex.map(_batch_part, parts))
    return done * sim_s / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    live = live_factor(20.0)
    print(f"live single vehicle (1 kHz physics): {live:8.1f} x real time   (bar 30, goal 100)")
    ref = scalar_loop_factor(3, 5.0)
    print(f"scalar path looped over vehicles:    {ref:8.1f} vehicle-s per wall s (reference)")
    agg = batch_factor(args.vehicles, args.seconds)
    print(
        f"batch {args.vehicles} vehicles x {args.seconds:g} s:        {agg:8.1f} vehicle-s/wall-s"
        f"   (bar 2000, goal 50000)"
    )
    print(f"batch / looped scalar ratio:         {agg / ref:8.1f} x")
    jobs = os.cpu_count() or 1
    if jobs > 1:
        par = batch_factor_parallel(args.vehicles, args.seconds, jobs)
        print(f"batch over {jobs} processes:             {par:8.1f} vehicle-s per wall s")


if __name__ == "__main__":
    main()
