"""Wall and CPU time of the paper campaign (17 scenarios x N realisations), against a reference.

Usage::

    python benchmarks/bench_campaign.py [--realizations 100] [--noise paper] [--jobs 2]
        [--reference REV | --reference none] [--rounds 1] [--no-figures]

Each run is the command a user types, ``quad-sitl campaign --out DIR --noise paper
--seed 1`` (figures included unless ``--no-figures``), in a fresh subprocess: for
this tree and for a reference commit (default :data:`REFERENCE_REV`, the last
commit before the analysis was made to scale), extracted with ``git archive``
and run with ``PYTHONPATH`` set to it, alternately, so the machine's load weighs
on both alike. A warm-up run of each tree first fills its numba cache (the goal
is stated for a warm cache).

Printed per tree (best of ``--rounds``): the command's wall time, its CPU time
(the process and its workers), the CPU split by stage (physics, noise and the
telemetry model, features, decision, figures; from ``results.json``'s
``timings_s`` where the tree records CPU there, else its wall-clock
``physics_s`` / ``analysis_s``), the ratios this / reference, whether the two
``results.json`` agree in every field but the timings, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
# The harness from this repository, after the tree under test (PYTHONPATH).
sys.path.append(str(ROOT))

from harness.reference import reference_tree, run_measurement  # noqa: E402

#: The last commit before the analysis was made to scale (physics already compiled).
REFERENCE_REV = "5d32430"
#: results.json fields that are timings (not compared).
TIMING_KEYS = frozenset({"wall_s", "timings_s"})
GOAL_S = 10.0
#: The trees a campaign runs from.
SOURCES = ("sitl_sim", "companion", "rotorlink")


def measure(out: Path, argv: list[str]) -> dict[str, Any]:
    """Run the campaign command in this process (the tree on ``sys.path``) and time it."""
    import sitl_sim.campaign.figures as figures
    from sitl_sim.cli import main as cli_main

    fig_cpu = [0.0, 0.0]
    write = figures.write_figures

    def children_cpu() -> float:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        return ru.ru_utime + ru.ru_stime

    def timed(result: Any, out_dir: Path, **kwargs: Any) -> list[Path]:
        c0, w0, k0 = time.process_time(), time.perf_counter(), children_cpu()
        try:
            paths: list[Path] = write(result, out_dir, **kwargs)
            return paths
        finally:  # this process and the figure workers it forked, if any
            fig_cpu[0] += time.process_time() - c0 + children_cpu() - k0
            fig_cpu[1] += time.perf_counter() - w0

    figures.write_figures = timed  # cli.run imports it from the module when it runs
    c0, w0 = time.process_time(), time.perf_counter()
    rc = cli_main(["campaign", "--out", str(out), "--seed", "1", *argv])
    wall = time.perf_counter() - w0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    data = json.loads((out / "results.json").read_text())
    return {
        "rc": rc,
        "wall_s": wall,
        "cpu_s": time.process_time() - c0 + children.ru_utime + children.ru_stime,
        "figures_cpu_s": fig_cpu[0],
        "figures_wall_s": fig_cpu[1],
        "campaign_wall_s": data["wall_s"],
        "timings_s": data.get("timings_s", {}),
    }


def _run(tree: Path, out: Path, argv: list[str]) -> dict[str, Any]:
    t0 = time.perf_counter()
    got = run_measurement(tree, Path(__file__).resolve(), ["--measure-only", str(out), *argv])
    got["command_wall_s"] = time.perf_counter() - t0  # interpreter start-up included
    return got


def _strip(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _strip(v) for k, v in data.items() if k not in TIMING_KEYS}
    if isinstance(data, list):
        return [_strip(v) for v in data]
    return data


def same_results(a: Path, b: Path) -> bool:
    """Whether two results.json agree in every field except the timings."""
    return bool(_strip(json.loads(a.read_text())) == _strip(json.loads(b.read_text())))


def split(got: dict[str, Any]) -> dict[str, float]:
    """CPU (or, for a tree that records none, wall) seconds by stage."""
    t = got["timings_s"]
    if "features_cpu_s" in t:
        out = {
            "physics": t["physics_cpu_s"],
            "noise+telemetry": t["noise_cpu_s"],
            "features": t["features_cpu_s"],
            "decision": t["decision_cpu_s"],
        }
    else:  # the reference records wall time per chunk only (noise and features together)
        out = {"physics (wall)": t["physics_s"], "analysis (wall)": t["analysis_s"]}
    out["figures"] = got["figures_cpu_s"]
    out["figures (wall)"] = got["figures_wall_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realizations", type=int, default=100)
    ap.add_argument("--noise", default="paper", choices=("none", "paper", "realistic"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--reference", default=REFERENCE_REV, help="git revision, or 'none'")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--measure-only", type=Path, help=argparse.SUPPRESS)
    args, rest = ap.parse_known_args(argv)
    campaign_argv = [
        "--noise",
        args.noise,
        "--realizations",
        str(args.realizations),
        "--jobs",
        str(args.jobs),
        *(["--no-figures"] if args.no_figures else []),
    ]
    if args.measure_only is not None:
        print(json.dumps(measure(args.measure_only, [*rest, *campaign_argv])))
        return 0
    load_before = os.getloadavg()
    best: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp, reference_tree(args.reference, SOURCES) as ref:
        trees: dict[str, Path] = {"this": ROOT}
        if ref is not None:
            trees["reference"] = ref
        outs = {label: Path(tmp) / f"out-{label}" for label in trees}
        warm = [*campaign_argv[:2], "--realizations", "1", "--jobs", "1", "--no-figures"]
        for label, tree in trees.items():  # fill each tree's numba cache
            _run(tree, Path(tmp) / f"warm-{label}", warm)
        for _ in range(args.rounds):
            for label, tree in trees.items():
                got = _run(tree, outs[label], campaign_argv)
                if label not in best or got["wall_s"] < best[label]["wall_s"]:
                    best[label] = got
        same = (
            same_results(outs["this"] / "results.json", outs["reference"] / "results.json")
            if "reference" in trees
            else None
        )
    load_after = os.getloadavg()
    print(
        f"campaign: 17 scenarios x {args.realizations} realisations ({args.noise} noise),"
        f" {args.jobs} worker(s), figures {'off' if args.no_figures else 'on'};"
        f" best of {args.rounds}"
    )
    for label, got in best.items():
        print(
            f"  {label:9s} wall {got['wall_s']:6.1f} s (command incl. start-up"
            f" {got['command_wall_s']:.1f} s, run_campaign {got['campaign_wall_s']:.1f} s),"
            f" CPU {got['cpu_s']:6.1f} s"
        )
        print("            split: " + ", ".join(f"{k} {v:.1f} s" for k, v in split(got).items()))
    if "reference" in best:
        this, ref_got = best["this"], best["reference"]
        print(
            f"  ratio reference / this: wall {ref_got['wall_s'] / this['wall_s']:.2f}x,"
            f" CPU {ref_got['cpu_s'] / this['cpu_s']:.2f}x"
        )
        print(f"  results.json identical to the reference (timings aside): {same}")
    print(f"  goal: wall <= {GOAL_S:g} s -> {best['this']['wall_s'] / GOAL_S:.2f} of it")
    print(
        "load average: before "
        + " ".join(f"{x:.2f}" for x in load_before)
        + ", after "
        + " ".join(f"{x:.2f}" for x in load_after)
    )
    return 0 if same is not False else 1


if __name__ == "__main__":
    sys.exit(main())
