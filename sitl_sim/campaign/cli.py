"""``quad-sitl campaign``: the batch Monte Carlo campaign (no MAVLink).

Writes ``results.json``, ``report.md`` and the figures into ``--out DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.diagnosis import DiagnosisConfig
from sitl_sim.campaign.scenarios import (
    ESC_RATE_RANGE_HZ,
    CampaignSpec,
    ScenarioError,
    load_scenarios,
)
from sitl_sim.esc_telemetry import TELEMETRY_PRESETS
from sitl_sim.params import ESC_MODES

__all__ = ["configure_parser", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the campaign's options to ``parser``."""
    parser.add_argument(
        "--scenarios",
        default="paper",
        metavar="paper|history|FILE",
        help="the 17 scenarios of docs/METHOD.md, the history set (faults on every rotor over"
        " 40-session histories), or a TOML scenario file (default paper)",
    )
    parser.add_argument(
        "--realizations",
        type=int,
        default=100,
        metavar="N",
        help="Monte Carlo realisations (vehicles) per scenario (default 100)",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    parser.add_argument(
        "--noise",
        choices=("none", "paper", "realistic"),
        default=None,
        help="override the noise preset of the scenario file",
    )
    parser.add_argument(
        "--duration-s", type=float, default=None, help="override the session length [s]"
    )
    parser.add_argument(
        "--telemetry",
        choices=tuple(TELEMETRY_PRESETS),
        default=None,
        help="override the ESC telemetry preset of the scenario file (docs/TELEMETRY.md)",
    )
    parser.add_argument(
        "--esc-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="override the refresh rate of each ESC [Hz] (round robin per the preset)",
    )
    stamps = parser.add_mutually_exclusive_group()
    stamps.add_argument(
        "--no-timestamps",
        dest="timestamps",
        action="store_const",
        const=False,
        default=None,
        help="the receiver gets arrival times only (ESC_TELEMETRY_1_TO_4)",
    )
    stamps.add_argument(
        "--timestamps",
        dest="timestamps",
        action="store_const",
        const=True,
        help="the receiver gets each refresh instant (ESC_STATUS, DroneCAN)",
    )
    parser.add_argument(
        "--esc-mode",
        choices=ESC_MODES,
        default=None,
        help="override the ESCs' control mode: closed-loop speed or open-loop duty",
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of spread, noise and drift")
    parser.add_argument(
        "--calibration-sessions",
        type=int,
        default=4,
        metavar="N",
        help="healthy noise draws per vehicle that make its baseline (default 4)",
    )
    parser.add_argument(
        "--loss",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="fraction of ESC messages lost on the radio link (default 0)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help="worker processes (default: min(2, CPUs))",
    )
    parser.add_argument(
        "--min-excitation-freq",
        type=float,
        default=2.0,
        metavar="HZ",
        help="lowest excitation frequency planned for slow ESC telemetry (default 2, as the"
        " service's [session] min_excitation_freq_hz)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--detection-limits",
        action="store_true",
        help="instead of scenarios: the detection-limit grid (speed and duty ESCs x 200, 50,"
        " 25, 10 Hz per ESC x 20 and 60 s, realistic noise); writes limits.json, limits.md"
        " and limits.png (docs/DIAGNOSIS.md, 'Detection limits at real telemetry rates')",
    )
    parser.add_argument(
        "--limits-grid",
        choices=("full", "reduced", "short"),
        default="full",
        help="with --detection-limits: the full grid, without the 60 s sessions at 200"
        " and 50 Hz (reduced), or 20 s sessions only (short) (default full)",
    )


#: Options the detection-limit grid sets itself (dest, default).
_LIMITS_FIXED = (
    ("scenarios", "paper"),
    ("noise", None),
    ("duration_s", None),
    ("telemetry", None),
    ("esc_rate", None),
    ("timestamps", None),
    ("esc_mode", None),
    ("loss", 0.0),
    ("min_excitation_freq", 2.0),
)


def _run_limits(args: argparse.Namespace) -> int:
    """``--detection-limits``: fly the grid, write limits.json, limits.md, limits.png."""
    from sitl_sim.campaign.limits import (
        detection_grid,
        run_detection_limits,
        write_detection_limits,
    )

    given = [
        "--" + dest.replace("_", "-")
        for dest, default in _LIMITS_FIXED
        if getattr(args, dest) != default
    ]
    if given:
        print(
            f"quad-sitl campaign: --detection-limits sets its own scenarios, noise, telemetry,"
            f" session lengths, ESC modes and band; drop {', '.join(given)}",
            file=sys.stderr,
        )
        return 2
    if args.realizations < 1 or args.calibration_sessions < 2:
        print(
            "quad-sitl campaign: --realizations >= 1 and --calibration-sessions >= 2",
            file=sys.stderr,
        )
        return 2
    skip = ((200.0, 60.0), (50.0, 60.0)) if args.limits_grid == "reduced" else ()
    durations = (20.0,) if args.limits_grid == "short" else (20.0, 60.0)
    grid = detection_grid(durations_s=durations, skip=skip)
    args.out.mkdir(parents=True, exist_ok=True)
    partial = args.out / "limits.partial.jsonl"
    partial.write_text("")

    def progress(msg: str, summary: dict[str, Any]) -> None:
        print(msg, file=sys.stderr, flush=True)
        with partial.open("a") as fh:  # kept if the run is cut short
            fh.write(json.dumps(summary, allow_nan=False) + "\n")

    data = run_detection_limits(
        grid,
        args.realizations,
        seed=args.seed,
        jobs=max(1, args.jobs),
        calibration_sessions=args.calibration_sessions,
        progress=progress,
    )
    partial.unlink()
    data["grid"] = args.limits_grid
    files = write_detection_limits(data, args.out, figure=not args.no_figures)
    print(
        f"{len(grid)} grid points x {args.realizations} realisations, {data['wall_s']:.0f} s wall"
        f" with {data['jobs']} worker(s); wrote {', '.join(str(f) for f in files)}"
    )
    return 0


def _run_history(spec: CampaignSpec, args: argparse.Namespace) -> int:
    """A scenario file with ``[history]``: fly the histories, write the outputs."""
    from tqdm import tqdm

    from sitl_sim.campaign.history import run_history_campaign
    from sitl_sim.campaign.history_report import write_history_outputs

    if args.loss:
        print(
            "quad-sitl campaign: a history campaign has no --loss (sessions are analysed whole)",
            file=sys.stderr,
        )
        return 2
    assert spec.history is not None
    bar = tqdm(total=spec.history.sessions, desc="history", unit="session", disable=None)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    try:
        data = run_history_campaign(
            spec,
            spec.history,
            args.realizations,
            seed=args.seed,
            config=DiagnosisConfig(),
            progress=progress,
        )
    except ValueError as exc:  # the telemetry supports no excitation at all
        print(f"quad-sitl campaign: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    files = write_history_outputs(data, args.out, figure=not args.no_figures)
    print(
        f"{len(spec.scenarios)} scenarios x {args.realizations} vehicles x"
        f" {spec.history.sessions} sessions, noise {spec.noise}, {data['wall_s']:.0f} s wall"
    )
    for s in data["scenarios"]:
        if "detected_fraction" in s:
            what = f"detected within {s['within_sessions']} {100 * s['detected_fraction']:5.1f} %"
        else:
            what = f"false alarms {s['false_alarms']}"
        print(f"  {s['name']:<18} {what}")
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the campaign; 0 on success, 2 on bad arguments or scenario files."""
    if args.detection_limits:
        return _run_limits(args)
    from sitl_sim.campaign.figures import write_figures
    from sitl_sim.campaign.report import render_report, results_dict
    from sitl_sim.campaign.runner import run_campaign

    try:
        spec = load_scenarios(args.scenarios)
    except ScenarioError as exc:
        print(f"quad-sitl campaign: {exc}", file=sys.stderr)
        return 2
    if args.noise is not None:
        spec = replace(spec, noise=args.noise)
    if args.duration_s is not None:
        if not 4.0 <= args.duration_s <= 3600.0:
            print("quad-sitl campaign: --duration-s must be in [4, 3600]", file=sys.stderr)
            return 2
        spec = replace(spec, duration_s=args.duration_s)
    if not 0.0 <= args.loss < 1.0:
        print("quad-sitl campaign: --loss must be in [0, 1)", file=sys.stderr)
        return 2
    if args.telemetry is not None:
        spec = replace(spec, telemetry=args.telemetry)
    if args.esc_rate is not None:
        lo, hi = ESC_RATE_RANGE_HZ
        if not lo <= args.esc_rate <= hi:
            print(f"quad-sitl campaign: --esc-rate must be in [{lo:g}, {hi:g}]", file=sys.stderr)
            return 2
        spec = replace(spec, esc_rate_hz=args.esc_rate)
    if args.timestamps is not None:
        spec = replace(spec, timestamps=args.timestamps)
    if args.esc_mode is not None:
        spec = replace(spec, esc_mode=args.esc_mode)
    if args.realizations < 1 or args.calibration_sessions < 2:
        print(
            "quad-sitl campaign: --realizations >= 1 and --calibration-sessions >= 2",
            file=sys.stderr,
        )
        return 2
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"quad-sitl campaign: cannot create {out}: {exc.strerror}", file=sys.stderr)
        return 2
    if spec.history is not None:
        return _run_history(spec, args)

    from tqdm import tqdm

    bar = tqdm(
        total=1000,
        desc="campaign",
        unit="‰",
        disable=None,  # None: shown on a terminal only
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}",
    )
    shown = [0]

    def progress(stage: str, fraction: float) -> None:
        target = int(fraction * 1000)
        if target > shown[0]:
            bar.update(target - shown[0])
            shown[0] = target
        bar.set_description_str(f"campaign [{stage:<9}]", refresh=False)

    try:
        result = run_campaign(
            spec,
            args.realizations,
            seed=args.seed,
            config=DiagnosisConfig(),
            calibration_sessions=args.calibration_sessions,
            loss=args.loss,
            jobs=max(1, args.jobs),
            progress=progress,
            min_excitation_freq_hz=args.min_excitation_freq,
        )
    finally:
        bar.close()
    results = results_dict(result)
    (out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    (out / "report.md").write_text(render_report(results))
    figures = [] if args.no_figures else write_figures(result, out, jobs=result.jobs)
    print(
        f"{len(spec.scenarios)} scenarios x {result.realizations} realisations,"
        f" noise {spec.noise}, telemetry {results['telemetry']}"
        f" ({results['esc_rate_hz']:g} Hz per ESC,"
        f" {'timestamped' if results['timestamps'] else 'no timestamps'}),"
        f" {results['esc_mode']} ESCs, {result.wall_s:.1f} s wall with {result.jobs} worker(s)"
    )
    planned = results["excitation"]
    if "refused" in planned:
        print(f"  no excitation planned: {planned['refused']}")
    else:
        print(f"  excitation planned at {planned['frequency_hz']:.3g} Hz")
    width = max(len(s["name"]) for s in results["scenarios"])
    for s in results["scenarios"]:
        print(
            f"  {s['name']:<{width}}  correct {100 * s['correct_fraction']:5.1f} %"
            f"  detected {100 * s['detection_rate']:5.1f} %"
        )
    if result.baseline_failures:
        first = next(iter(result.baseline_failures.values()))
        print(
            f"  {len(result.baseline_failures)} of {result.realizations} vehicle(s) got no"
            f" baseline (their sessions are inconclusive), e.g.: {first}"
        )
    print(f"wrote {out / 'results.json'}, {out / 'report.md'} and {len(figures)} figure(s)")
    return 0
