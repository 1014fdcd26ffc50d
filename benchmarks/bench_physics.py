"""Physics engine speed: the live single-vehicle path and the batch, against a reference.

Prints, for this tree and for a reference commit (default :data:`REFERENCE_REV`,
the last commit with the interpreted model: Python floats live, numpy arrays in
the batch), measured in the same run, alternately, so the machine's load
weighs on both alike:

1. ``live``: one SimVehicle hovering (1 kHz physics, the vehicle's 200 Hz
   supervisor included), simulated seconds per wall second (bar >= 1,000, goal
   3,000);
2. ``step``: the model's step alone on one vehicle, one call for the whole span;
3. ``batch``: the campaign's batch engine, N vehicles (default 1,000 x 30 s),
   vehicle-seconds per wall second (bar >= 20,000, goal 50,000);

then each figure's ratio to the reference, the compile time of a cold start
(a fresh cache directory: what the first run after an install or a change of
the model pays) and of a warm one (loading the cache), and the load average.

    python benchmarks/bench_physics.py [--vehicles 1000] [--seconds 30]
        [--reference REV | --reference none] [--rounds 2]

The reference tree is extracted with ``git archive`` into a temporary directory
and measured in a subprocess with the same code below (the model's API is the
same except for the step's ``ops`` argument, handled here).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import ROOT, reference_tree, tree_env

#: The last commit whose model ran interpreted (before the compiled kernel).
REFERENCE_REV = "477e611"


def live_factor(sim_s: float) -> float:
    """One SimVehicle in hover: simulated seconds per wall second."""
    from sitl_sim.vehicle import SimVehicle

    v = SimVehicle(noise="realistic", seed=1)
    v.arm(True)
    v.takeoff(5.0)
    v.advance(5.0)
    t0 = time.perf_counter()
    v.advance(sim_s)
    return sim_s / (time.perf_counter() - t0)


def step_factor(sim_s: float) -> float:
    """The model's step alone, one vehicle, one call: simulated seconds per wall second."""
    from sitl_sim.params import DEFAULT_PARAMS
    from sitl_sim.physics import core

    d = core.derive(DEFAULT_PARAMS)
    s = core.initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
    inp = core.CoreInputs(
        armed=1.0,
        flying=1.0,
        x_sp_m=0.0,
        y_sp_m=0.0,
        z_sp_m=-5.0,
        yaw_sp_rad=0.0,
        yaw_release=1.0,
        offsets=[0.0] * 4,
        kt_scale=[1.0] * 4,
        friction_nms_rad=[0.0] * 4,
    )
    n = round(sim_s / d.dt_s)
    try:  # the reference's interpreted model takes its arithmetic back-end
        from sitl_sim.physics.ops import SCALAR_OPS  # type: ignore[import-not-found, import-untyped, unused-ignore]

        args: tuple[object, ...] = (SCALAR_OPS, n)
    except ImportError:
        args = (n,)
    core.step(s, inp, d, *args[:-1], 1)  # type: ignore[arg-type, call-arg]
    t0 = time.perf_counter()
    core.step(s, inp, d, *args)  # type: ignore[arg-type, call-arg]
    return sim_s / (time.perf_counter() - t0)


def batch_factor(n_veh: int, sim_s: float) -> float:
    """The batch engine: vehicle-seconds per wall second."""
    from sitl_sim.batch import BatchSpec, run_hover_batch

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


def measure(n_veh: int, sim_s: float) -> dict[str, float]:
    """All three figures in this process (after a warm-up that compiles or loads)."""
    live_factor(0.5)
    batch_factor(4, 2.0)
    return {
        "live": live_factor(sim_s),
        "step": step_factor(sim_s),
        "batch": batch_factor(n_veh, sim_s),
    }


def _run(tree: Path, args: list[str], env: dict[str, str] | None = None) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), *args],
        cwd=tree,
        env=tree_env(tree, **(env or {})),
        check=True,
        capture_output=True,
        text=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def startup_times() -> dict[str, float]:
    """Seconds to the first step and first batch in a fresh process: cold cache, then warm."""
    code = (
        "import json, time; t0 = time.perf_counter();"
        "import bench_physics as b; b.live_factor(0.01); b.batch_factor(2, 1.5);"
        "print(json.dumps({'s': time.perf_counter() - t0}))"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {
            **os.environ,
            "NUMBA_CACHE_DIR": cache,
            "PYTHONPATH": f"{ROOT}:{ROOT / 'benchmarks'}",
        }
        times = {}
        for label in ("cold", "warm"):
            out = subprocess.run(
                [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
            )
            times[label] = float(json.loads(out.stdout.strip().splitlines()[-1])["s"])
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--reference", default=REFERENCE_REV, help="git revision, or 'none'")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--measure-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.measure_only:
        print(json.dumps(measure(args.vehicles, args.seconds)))
        return 0
    from sitl_sim.physics.layout import COMPILED

    figures = ["--measure-only", "--vehicles", str(args.vehicles), "--seconds", str(args.seconds)]
    best: dict[str, dict[str, float]] = {"this": {}, "reference": {}}
    with contextlib.ExitStack() as stack:
        ref_tree = None
        if args.reference != "none":
            ref_tree = stack.enter_context(reference_tree(args.reference, "sitl_sim", "companion"))
        for _ in range(args.rounds):
            for label, tree in (("this", ROOT), ("reference", ref_tree)):
                if tree is None:
                    continue
                got = _run(tree, figures)
                for k, v in got.items():
                    best[label][k] = max(best[label].get(k, 0.0), v)
    start = startup_times() if COMPILED else {}
    units = {"live": "x real time", "step": "x real time", "batch": "vehicle-s per s"}
    size = f"{args.vehicles} vehicles x {args.seconds:g} s"
    print(f"compiled: {COMPILED}; {size}; best of {args.rounds}")
    for k, unit in units.items():
        line = f"{k:6s} {best['this'][k]:12,.0f} {unit}"
        if best["reference"]:
            ref = best["reference"][k]
            line += f"   reference {ref:10,.0f}   ratio {best['this'][k] / ref:6.1f}x"
        print(line)
    if start:
        print(
            f"start (first step + first batch): cold cache {start['cold']:.1f} s, "
            f"warm cache {start['warm']:.1f} s"
        )
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
