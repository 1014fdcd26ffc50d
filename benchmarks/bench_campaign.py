"""Wall time of the paper campaign (17 scenarios x N realisations), and its reference.

Usage: ``python benchmarks/bench_campaign.py [N] [noise] [jobs]`` (default 100,
paper, 1 worker process).

Reference, measured in the same process: one vehicle flown alone through the
batch engine for the same session (the cost a naive per-realisation loop would
pay per vehicle). Printed: campaign wall and CPU time, the physics/analysis
split, the naive estimate ``vehicles x reference`` and the ratio between them,
and the ratio against the project's 120 s target for the whole campaign. CPU
time is printed because the machine is shared: wall time depends on the load.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.campaign.runner import run_campaign
from sitl_sim.campaign.scenarios import paper_scenarios

BAR_S = 120.0


def main() -> None:
    n_real = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    noise = sys.argv[2] if len(sys.argv) > 2 else "paper"
    jobs = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    spec = replace(paper_scenarios(), noise=noise)
    t0 = time.perf_counter()
    run_hover_batch(
        BatchSpec(
            kt_scale=np.ones((1, 4)),
            friction_nms_rad=np.zeros((1, 4)),
            seeds=np.zeros(1, dtype=np.int64),
            duration_s=spec.duration_s,
        )
    )
    ref_s = time.perf_counter() - t0
    c0, w0 = time.process_time(), time.perf_counter()
    res = run_campaign(spec, n_real, seed=1, jobs=jobs)
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0  # this process only (workers not included)
    n_veh = len(spec.scenarios) * n_real
    print(
        f"campaign: {len(spec.scenarios)} scenarios x {n_real} realisations ({noise} noise),"
        f" {jobs} worker(s)"
    )
    print(
        f"  wall {wall:.1f} s, CPU {cpu:.1f} s; "
        + ", ".join(f"{k} {v:.1f} s" for k, v in res.timings_s.items())
    )
    print(f"  reference: one vehicle alone {ref_s:.2f} s -> naive {n_veh * ref_s:.0f} s")
    print(f"  ratio naive / campaign wall: {n_veh * ref_s / wall:.1f}")
    print(f"  ratio campaign wall / {BAR_S:.0f} s bar: {wall / BAR_S:.2f}")


if __name__ == "__main__":
    main()
