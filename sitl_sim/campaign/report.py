"""results.json and report.md of a campaign (pure: data in, text out)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from companion.diagnosis import PlanRefusal
from sitl_sim.campaign.runner import RECORD_RATE_HZ, CampaignResult, Outcome

__all__ = ["render_report", "results_dict", "summary_stats"]


def summary_stats(values: Iterable[float | None]) -> dict[str, float | None]:
    """``{"median", "mean", "std", "n"}`` of the finite values (None when empty)."""
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"median": None, "mean": None, "std": None, "n": 0}
    return {
        "median": float(np.median(x)),
        "mean": float(np.mean(x)),
        "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
        "n": int(x.size),
    }


def _counts(outs: Sequence[Outcome]) -> dict[str, int]:
    out = {"healthy": 0, "localized": 0, "global": 0, "inconclusive": 0}
    for o in outs:
        out[o.verdict] = out.get(o.verdict, 0) + 1
    return out


def _rotor_sets(outs: Sequence[Outcome]) -> dict[str, int]:
    out: dict[str, int] = {}
    for o in outs:
        if o.verdict == "localized":
            key = ",".join(str(r) for r in o.rotors)
            out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _fault_types(outs: Sequence[Outcome]) -> dict[str, int]:
    out: dict[str, int] = {}
    for o in outs:
        for hint in o.fault_type.values():
            out[hint] = out.get(hint, 0) + 1
    return out


def _reasons(result: CampaignResult) -> dict[str, int]:
    """Inconclusive reasons over the whole campaign, commonest first."""
    out: dict[str, int] = {}
    for outs in result.outcomes.values():
        for o in outs:
            if o.verdict == "inconclusive" and o.reason:
                out[o.reason] = out.get(o.reason, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def results_dict(result: CampaignResult) -> dict[str, Any]:
    """The campaign as the results.json object (strict JSON values)."""
    scenarios = []
    for sc in result.spec.scenarios:
        outs = result.outcomes[sc.name]
        n = max(len(outs), 1)
        detected = sum(o.verdict in ("localized", "global") for o in outs)
        scenarios.append(
            {
                "name": sc.name,
                "expect": sc.expect.to_dict(),
                "correct_fraction": sum(o.correct for o in outs) / n,
                "correct_fraction_lockin_only": sum(o.correct_lockin_only for o in outs) / n,
                "detection_rate": detected / n,
                "verdict_counts": _counts(outs),
                "rotor_sets": _rotor_sets(outs),
                "fault_type_hints": _fault_types(outs),
                "s12": summary_stats(o.s12 for o in outs),
                "s34": summary_stats(o.s34 for o in outs),
                "cm": summary_stats(o.cm for o in outs),
                "s12_dev": summary_stats(o.ds12 for o in outs),
                "s34_dev": summary_stats(o.ds34 for o in outs),
                "steady_cm": summary_stats(o.steady_cm for o in outs),
                "speed_cm": summary_stats(o.speed_cm for o in outs),
                "steady_isolation_dev": [
                    summary_stats(o.steady_iso[m] if m < len(o.steady_iso) else None for o in outs)
                    for m in range(result.config.n_rotors)
                ],
                "isolation_dev": [
                    summary_stats(o.iso[m] if m < len(o.iso) else None for o in outs)
                    for m in range(result.config.n_rotors)
                ],
                "windows_used": summary_stats(float(o.windows_used) for o in outs),
            }
        )
    model = result.spec.telemetry_model
    return {
        "noise": result.spec.noise,
        "telemetry": result.spec.telemetry,
        # Per-ESC refresh rate [Hz] in effect (the record's for every-sample presets).
        "esc_rate_hz": RECORD_RATE_HZ if model.esc_rate_hz is None else model.esc_rate_hz,
        "timestamps": model.timestamps,
        "esc_mode": result.spec.esc_mode,
        "telemetry_model": model.describe(),
        "excitation": _plan_dict(result),
        "realizations": result.realizations,
        "seed": result.seed,
        "wall_s": result.wall_s,
        "duration_s": result.spec.duration_s,
        "calibration_sessions": result.calibration_sessions,
        "band_sigma": result.config.band_sigma,
        "timings_s": dict(result.timings_s),
        "jobs": result.jobs,
        "loss": result.loss,
        "healthy_spread": {k: v for k, v in result.spread.items() if math.isfinite(v)},
        "baseline_failures": {str(r): why for r, why in sorted(result.baseline_failures.items())},
        "reasons": _reasons(result),
        "scenarios": scenarios,
    }


def _plan_dict(result: CampaignResult) -> dict[str, Any]:
    """The planned excitation (frequency, window, the rate that set it), or the refusal."""
    plan = result.plan
    if isinstance(plan, PlanRefusal):
        return {"refused": plan.reason}
    if plan is None:
        return {"frequency_hz": result.config.excitation_freq_hz}
    return {
        "frequency_hz": plan.frequency_hz,
        "window_s": plan.window_s,
        "samples_per_period": plan.samples_per_period,
        "esc_rate_hz": plan.slowest_rate_hz,
        "max_gap_s": plan.max_gap_s,
    }


def _plan_text(exc: dict[str, Any]) -> str:
    if "refused" in exc:
        return f"none planned ({exc['refused']}): no vehicle flew"
    f = exc.get("frequency_hz")
    if not isinstance(f, float):
        return "-"
    text = f"{f:.3g} Hz"
    if isinstance(exc.get("window_s"), float):
        text += f", {exc['window_s']:.2g} s lock-in windows"
        text += f" (planned for {exc['esc_rate_hz']:.3g} Hz per ESC, as the service's gate does)"
    return text


def _fmt(x: float | None, digits: int = 4, signed: bool = True) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"


def _shift(stats: dict[str, Any], base: dict[str, Any]) -> str:
    m, b, s = stats.get("median"), base.get("median"), base.get("std")
    if m is None or b is None or not s:
        return "-"
    return f"{(m - b) / s:+.1f}"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.2f} %"


def render_report(results: dict[str, Any]) -> str:
    """report.md: the campaign table with shift/std against the baseline."""
    sc = results["scenarios"]
    base = sc[0]
    lines = [
        "# Monte Carlo campaign",
        "",
        f"- noise preset: **{results['noise']}**, session length {results['duration_s']:g} s,"
        f" {results['realizations']} realisations per scenario, seed {results['seed']},"
        f" ESC message loss {100 * results.get('loss', 0.0):.0f} %",
        f"- ESC telemetry: **{results.get('telemetry', 'ideal')}**,"
        f" {results.get('esc_rate_hz', 200.0):g} Hz per ESC,"
        f" {'timestamped' if results.get('timestamps', True) else 'arrival times (no timestamps)'},"
        f" {results.get('esc_mode', 'speed')} ESCs (docs/TELEMETRY.md)",
        f"- excitation: {_plan_text(results.get('excitation', {}))}",
        f"- each realisation is one vehicle (manufacturing spread seeded by its index), judged"
        f" against its own baseline from {results['calibration_sessions']} healthy noise draws;"
        f" healthy spreads pooled over the fleet; bands = {results['band_sigma']:g} x spread",
        f"- wall time {results['wall_s']:.1f} s with {results.get('jobs', 1)} worker(s)"
        + "".join(
            f", {k.removesuffix('_s')} {v:.1f} s"
            + ("" if k.startswith("decision") else " (summed over workers)")
            for k, v in results.get("timings_s", {}).items()
        ),
        "",
        "## Verdicts",
        "",
        "'correct' = verdict and rotors right with the full decision; 'lock-in only' = the"
        " paper's method alone (pairwise and isolation lock-in scores, CM), same data.",
        "",
        "| # | scenario | expected | correct | lock-in only | healthy | localised | global |"
        " inconclusive | localised rotor sets | fault-type hints |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, s in enumerate(sc, 1):
        e = s["expect"]
        exp = e["verdict"] + (f" {e['rotors']}" if "rotors" in e else "")
        vc = s["verdict_counts"]
        sets = ", ".join(f"[{r}] x{n}" for r, n in list(s["rotor_sets"].items())[:3]) or "-"
        hints = ", ".join(f"{h} x{n}" for h, n in s["fault_type_hints"].items()) or "-"
        lines.append(
            f"| {k} | {s['name']} | {exp} | {100 * s['correct_fraction']:.0f} % |"
            f" {100 * s['correct_fraction_lockin_only']:.0f} % | {vc.get('healthy', 0)} |"
            f" {vc.get('localized', 0)} | {vc.get('global', 0)} |"
            f" {vc.get('inconclusive', 0)} | {sets} | {hints} |"
        )
    lines += [
        "",
        "## Scores against each vehicle's baseline",
        "",
        "Deviation of the session medians from the vehicle's healthy centre; median +- std over"
        " realisations, and the shift of the median over the baseline scenario's std"
        " (the paper's separability measure).",
        "",
        "| scenario | ds12 | shift/std | ds34 | shift/std | dCM (lock-in) | shift/std |"
        " dCM steady (P/w^3) | shift/std | speed level | shift/std |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in sc:
        row = [s["name"]]
        for key, pct in (
            ("s12_dev", False),
            ("s34_dev", False),
            ("cm", True),
            ("steady_cm", True),
            ("speed_cm", True),
        ):
            st = s[key]
            if pct:
                val = f"{_pct(st['median'])} +- {_pct(st['std'])[1:]}" if st["n"] else "-"
            else:
                val = f"{_fmt(st['median'])} +- {_fmt(st['std'], signed=False)}" if st["n"] else "-"
            row += [val, _shift(st, base[key])]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## Steady-state isolation (ln P/w^3 against the other rotors, vs baseline)",
        "",
        "| scenario | rotor 1 | rotor 2 | rotor 3 | rotor 4 |",
        "|---|---|---|---|---|",
    ]
    for s in sc:
        cells = [
            f"{_fmt(st['median'])} +- {_fmt(st['std'], signed=False)}" if st["n"] else "-"
            for st in s["steady_isolation_dev"]
        ]
        lines.append(f"| {s['name']} | " + " | ".join(cells) + " |")
    failures = results.get("baseline_failures", {})
    reasons = results.get("reasons", {})
    if failures or reasons:
        lines += ["", "## Inconclusive sessions", ""]
        if failures:
            lines.append(
                f"- {len(failures)} of {results['realizations']} vehicle(s) got no baseline;"
                f" e.g. vehicle {next(iter(failures))}: {next(iter(failures.values()))}"
            )
        lines += [f"- {n} x {why}" for why, n in list(reasons.items())[:5]]
    spread = results.get("healthy_spread", {})
    if spread:
        lines += [
            "",
            "## Healthy between-session spread (pooled over vehicles)",
            "",
            "| statistic | std |",
            "|---|---|",
        ]
        lines += [f"| {k} | {v:.5f} |" for k, v in sorted(spread.items())]
    lines.append("")
    return "\n".join(lines)
