"""The history campaign's outputs: ``results.json``, ``report.md`` and ``history.png``.

File writing lives here, apart from :mod:`sitl_sim.campaign.history` (pure). The
figure is a matplotlib :class:`~matplotlib.figure.Figure` on the Agg canvas, no
pyplot state.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["render_history_report", "write_history_outputs"]


def _pct(x: Any) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def render_history_report(data: dict[str, Any]) -> str:
    """The Markdown report of :func:`sitl_sim.campaign.history.run_history_campaign`."""
    plan = data["plan"]
    lines = [
        "# History campaign",
        "",
        f"{data['realizations']} vehicles x {plan['sessions']} sessions per scenario,"
        f" {data['duration_s']:g} s sessions, noise {data['noise']}, telemetry"
        f" {data['telemetry']['name']},"
        f" {data['esc_mode']} ESCs, seed {data['seed']}; faults from session"
        f" {plan['onset_session']} (0-based), ramp {plan['ramp_sessions']} session(s);"
        f" air temperature N({plan['temperature_c_mean']:g}, {plan['temperature_c_std']:g} K),"
        f" pressure altitude N({plan['baro_alt_m_mean']:g}, {plan['baro_alt_m_std']:g} m);"
        f" {data['wall_s']:.0f} s wall.",
        "",
        "| scenario | expect | detected within K | median delay | flagged ever |"
        " false alarms | per 1,000 sessions | alarming indicators |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in data["scenarios"]:
        exp = s["expect"]
        within = s.get("within_sessions")
        expect = exp["verdict"] + (f" within {within}" if "detected_fraction" in s else "")
        if s.get("payload_step_kg"):
            expect += f" (+{s['payload_step_kg']:g} kg declared)"
        delay = s.get("median_delay_sessions")
        fa = s["false_alarms_per_session"]
        fa_text = "" if fa is None or math.isnan(fa) else f"{1000 * fa:.2f}"
        inds = ", ".join(f"{k} ({v})" for k, v in sorted(s["indicators"].items()))
        lines.append(
            f"| {s['name']} | {expect} | {_pct(s.get('detected_fraction'))} |"
            f" {'' if delay is None or math.isnan(delay) else f'{delay:g}'} |"
            f" {_pct(s.get('detected_ever_fraction'))} | {s['false_alarms']} |"
            f" {fa_text} | {inds} |"
        )
    lines += [
        "",
        "Delays count sessions from the onset to the alarm (0: flagged in the first faulty"
        " session). False alarms are first alarms before the onset (over the whole history"
        " for a healthy scenario), per session monitored before it.",
        "",
    ]
    return "\n".join(lines)


def _figure(data: dict[str, Any], path: Path) -> Path | None:
    traces = [t for t in data.get("traces", ()) if t["indicators"]]
    if not traces:
        return None
    labels = list(traces[0]["indicators"])
    scenarios = list(dict.fromkeys(t["scenario"] for t in traces))
    fig = Figure(figsize=(3.2 * len(scenarios), 2.2 * len(labels)), layout="constrained")
    axes = fig.subplots(len(labels), len(scenarios), squeeze=False, sharex=True)
    onset = data["plan"]["onset_session"]
    for c, name in enumerate(scenarios):
        healthy = (
            next(s for s in data["scenarios"] if s["name"] == name).get("detected_fraction") is None
        )
        for r, label in enumerate(labels):
            ax = axes[r][c]
            for j, t in enumerate(tr for tr in traces if tr["scenario"] == name):
                ind = t["indicators"][label]
                pts = [
                    (k, y)
                    for k, y in zip(ind["session"], ind["residual_pct"], strict=True)
                    if y is not None
                ]
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    ax.plot(xs, ys, marker="o", ms=2, lw=0.8, color=f"C{j}")
                if t["alarm_session"] is not None and t["indicator"] == label:
                    ax.axvline(t["alarm_session"], color=f"C{j}", ls=":", lw=1.2)
            if not healthy:
                ax.axvline(onset, color="k", ls="--", lw=0.8)
            ax.axhline(0.0, color="0.6", lw=0.5)
            if r == 0:
                ax.set_title(name, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{label}\nresidual [%]", fontsize=8)
            if r == len(labels) - 1:
                ax.set_xlabel("session")
    fig.suptitle(
        "history test: residual of each indicator beyond the environment model"
        " (dashed: onset; dotted: alarm, in the vehicle's colour)",
        fontsize=9,
    )
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100)
    return path


def _json_ready(x: Any) -> Any:
    """NaN becomes None (JSON has no NaN), recursively."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_ready(v) for v in x]
    return x


def write_history_outputs(data: dict[str, Any], out: Path, *, figure: bool = True) -> list[Path]:
    """Write ``results.json``, ``report.md`` and (unless ``figure`` is False) ``history.png``."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.json", out / "report.md"]
    files[0].write_text(json.dumps(_json_ready(data), indent=2, allow_nan=False) + "\n")
    files[1].write_text(render_history_report(data))
    if figure:
        fig = _figure(data, out / "history.png")
        if fig is not None:
            files.append(fig)
    return files
