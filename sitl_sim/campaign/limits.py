"""Detection limits at real telemetry rates (issue 11).

For every point of a grid (ESC mode x per-ESC telemetry rate x session length)
a campaign flies the healthy baseline and two single-rotor fault ladders:
thrust-coefficient loss on rotor 3 and added viscous friction on rotor 2 (as a
fraction of the hover torque). The detection limit of a ladder is the smallest
fault size diagnosed correctly (verdict localized, right rotor) in at least
``pd_min`` of the realisations (larger sizes that fall below it again are
listed beside it), provided the healthy baseline's false-alarm fraction (verdict
localized or global) is at most ``pfa_max``. No threshold is tuned here: the
diagnosis runs with :class:`companion.diagnosis.DiagnosisConfig` defaults and
the excitation is planned from the per-ESC rate as the live gate plans it.

The pure core is :func:`detection_grid`, :func:`limit_spec`,
:func:`detection_limit`, :func:`summarise_point` and :func:`render_limits`;
:func:`run_detection_limits` flies the grid and :func:`write_detection_limits`
writes ``limits.json``, ``limits.md`` and ``limits.png``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.diagnosis import DiagnosisConfig, ExcitationPlan, PlanRefusal
from companion.diagnosis.result import Verdict
from sitl_sim.campaign.runner import (
    RECORD_RATE_HZ,
    CampaignResult,
    planned_excitation,
    run_campaign,
)
from sitl_sim.campaign.scenarios import CampaignSpec, Expectation, Fault, Scenario

__all__ = [
    "DEFAULT_MIN_EXCITATION_HZ",
    "FRICTION_LADDER_FRAC",
    "KT_LADDER",
    "NOT_REACHED",
    "PFA_TOO_HIGH",
    "GridPoint",
    "detection_grid",
    "detection_limit",
    "limit_spec",
    "misses_above",
    "render_limits",
    "run_detection_limits",
    "summarise_point",
    "with_limits",
    "write_detection_limits",
    "write_figure",
]

#: Thrust-coefficient scales of rotor 3, smallest loss first.
KT_LADDER: tuple[float, ...] = (0.99, 0.98, 0.97, 0.95, 0.93, 0.90, 0.85)
#: Added friction on rotor 2 as a fraction of the hover torque, smallest first.
FRICTION_LADDER_FRAC: tuple[float, ...] = (0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.20)
#: Rotors of the two ladders (1-based).
KT_ROTOR = 3
FRICTION_ROTOR = 2
#: The default band's lower end [Hz] (the service's ``min_excitation_freq_hz``).
DEFAULT_MIN_EXCITATION_HZ = 2.0
#: Lower band end used where the default band refuses the rate [Hz].
WIDE_MIN_EXCITATION_HZ = 1.0
#: Limit labels when no size qualifies.
NOT_REACHED = "not reached"
PFA_TOO_HIGH = "Pfa too high"
NOISE = "realistic"

#: progress(message, the point's summary) after every finished grid point
Progress = Callable[[str, dict[str, Any]], None]


@dataclass(frozen=True)
class GridPoint:
    """One grid point: ESC control mode, per-ESC telemetry rate, session length.

    ``esc_rate_hz`` equal to the record rate (200 Hz) means the ``ideal``
    preset (every recorded sample); lower rates use the ``dronecan`` preset
    (timestamped, staggered per ESC, cA/cV rounding) with the rate overridden.
    ``min_excitation_freq_hz`` is the band's lower end the plan may use.
    """

    esc_mode: str
    esc_rate_hz: float
    duration_s: float
    min_excitation_freq_hz: float = DEFAULT_MIN_EXCITATION_HZ

    @property
    def telemetry(self) -> str:
        """The telemetry preset of this point."""
        return "ideal" if self.esc_rate_hz >= RECORD_RATE_HZ else "dronecan"

    @property
    def key(self) -> str:
        """``"speed-50Hz-20s"``."""
        return f"{self.esc_mode}-{self.esc_rate_hz:g}Hz-{self.duration_s:g}s"


def detection_grid(
    esc_modes: Sequence[str] = ("speed", "duty"),
    rates_hz: Sequence[float] = (RECORD_RATE_HZ, 50.0, 25.0, 10.0),
    durations_s: Sequence[float] = (20.0, 60.0),
    *,
    skip: Sequence[tuple[float, float]] = (),
) -> tuple[GridPoint, ...]:
    """The grid, mode-major, fastest rate first.

    Parameters
    ----------
    esc_modes, rates_hz, durations_s
        The axes. A rate above the record's (200 Hz) cannot be modelled and
        is refused.
    skip
        ``(rate_hz, duration_s)`` pairs left out (a reduced grid).

    Returns
    -------
    tuple of GridPoint
        Rates the default 2-5 Hz band refuses get the 1 Hz lower band end.

    Raises
    ------
    ValueError
        For a rate outside (0, 200] Hz.
    """
    cfg = DiagnosisConfig()
    out: list[GridPoint] = []
    for mode in esc_modes:
        for rate in rates_hz:
            if not 0.0 < rate <= RECORD_RATE_HZ:
                raise ValueError(f"rate {rate:g} Hz outside (0, {RECORD_RATE_HZ:g}] Hz")
            for dur in durations_s:
                if (float(rate), float(dur)) in {(float(a), float(b)) for a, b in skip}:
                    continue
                point = GridPoint(mode, float(rate), float(dur))
                plan = planned_excitation(limit_spec(point), cfg)
                if isinstance(plan, PlanRefusal):
                    point = GridPoint(mode, float(rate), float(dur), WIDE_MIN_EXCITATION_HZ)
                out.append(point)
    return tuple(out)


def _kt_name(kt: float) -> str:
    return f"kt-{100 * (1 - kt):g}%-M{KT_ROTOR}"


def _fric_name(frac: float) -> str:
    return f"fric-{100 * frac:g}%-M{FRICTION_ROTOR}"


def limit_spec(point: GridPoint) -> CampaignSpec:
    """The campaign of one grid point: baseline, then the kT ladder, then friction."""
    loc = Verdict.LOCALIZED
    scenarios = [Scenario("baseline", (), Expectation(Verdict.HEALTHY))]
    scenarios += [
        Scenario(_kt_name(kt), (Fault((KT_ROTOR,), kt=kt),), Expectation(loc, (KT_ROTOR,)))
        for kt in KT_LADDER
    ]
    scenarios += [
        Scenario(
            _fric_name(fr),
            (Fault((FRICTION_ROTOR,), friction_frac=fr),),
            Expectation(loc, (FRICTION_ROTOR,)),
        )
        for fr in FRICTION_LADDER_FRAC
    ]
    telemetry = "ideal" if point.telemetry == "ideal" else "dronecan"
    return CampaignSpec(
        noise=NOISE,
        duration_s=point.duration_s,
        scenarios=tuple(scenarios),
        telemetry=telemetry,
        esc_rate_hz=None if telemetry == "ideal" else point.esc_rate_hz,
        timestamps=True,
        esc_mode=point.esc_mode,
    )


def detection_limit(
    sizes: Sequence[float],
    correct_fraction: Sequence[float],
    pfa: float,
    *,
    pd_min: float = 0.95,
    pfa_max: float = 0.01,
) -> float | str:
    """The smallest size diagnosed correctly in at least ``pd_min`` of the realisations.

    Parameters
    ----------
    sizes
        Fault sizes, increasing.
    correct_fraction
        Fraction of realisations diagnosed correctly at each size.
    pfa
        False-alarm fraction of the healthy baseline.
    pd_min, pfa_max
        Required detection rate and largest admissible false-alarm fraction.

    Returns
    -------
    float or str
        The size, :data:`PFA_TOO_HIGH` or :data:`NOT_REACHED`. Larger sizes
        that fall below ``pd_min`` again are reported by :func:`misses_above`.

    Examples
    --------
    >>> detection_limit([1, 2, 3], [0.5, 0.94, 0.96], 0.0)
    3
    >>> detection_limit([1, 2, 3], [0.5, 0.94, 0.96], 0.02)
    'Pfa too high'
    """
    _check_ladder(sizes, correct_fraction)
    if not pfa <= pfa_max:
        return PFA_TOO_HIGH
    return next(
        (s for s, f in zip(sizes, correct_fraction, strict=True) if f >= pd_min), NOT_REACHED
    )


def misses_above(
    sizes: Sequence[float],
    correct_fraction: Sequence[float],
    limit: float | str,
    *,
    pd_min: float = 0.95,
) -> list[tuple[float, float]]:
    """``(size, fraction)`` of the sizes above a numeric ``limit`` correct in < ``pd_min``.

    Examples
    --------
    >>> misses_above([1, 2, 3], [0.96, 1.0, 0.13], 1)
    [(3, 0.13)]
    """
    _check_ladder(sizes, correct_fraction)
    if isinstance(limit, str):
        return []
    return [
        (s, f) for s, f in zip(sizes, correct_fraction, strict=True) if s > limit and f < pd_min
    ]


def _check_ladder(sizes: Sequence[float], correct_fraction: Sequence[float]) -> None:
    if len(sizes) != len(correct_fraction):
        raise ValueError("sizes and correct_fraction differ in length")
    if list(sizes) != sorted(sizes):
        raise ValueError("sizes must increase")


def with_limits(
    data: Mapping[str, Any], *, pd_min: float = 0.95, pfa_max: float = 0.01
) -> dict[str, Any]:
    """``data`` (``limits.json``) with every point's limits computed from its fractions.

    A pure function of the stored ``pfa`` and correct fractions: the same
    rule :func:`run_detection_limits` applies.
    """
    points = []
    for p in data["points"]:
        q = dict(p)
        for ladder, name in (("kt_loss_pct", "kt"), ("friction_pct", "friction")):
            sizes, frac = p[ladder]["sizes"], p[ladder]["correct_fraction"]
            lim = detection_limit(sizes, frac, p["pfa"], pd_min=pd_min, pfa_max=pfa_max)
            q[f"{name}_limit_pct"] = lim
            q[f"{name}_misses_above"] = [
                list(m) for m in misses_above(sizes, frac, lim, pd_min=pd_min)
            ]
        points.append(q)
    return {**data, "pd_min": pd_min, "pfa_max": pfa_max, "points": points}


def _plan_dict(plan: ExcitationPlan | PlanRefusal | None) -> dict[str, Any]:
    if isinstance(plan, ExcitationPlan):
        return {
            "frequency_hz": plan.frequency_hz,
            "window_s": plan.window_s,
            "samples_per_period": plan.samples_per_period,
        }
    if isinstance(plan, PlanRefusal):
        return {"refused": plan.reason}
    return {}


def summarise_point(point: GridPoint, result: CampaignResult) -> dict[str, Any]:
    """Everything ``limits.json`` keeps of one grid point's campaign.

    Sizes are in percent: kT loss ``100 (1 - kT)`` and friction torque at the
    healthy hover speed in percent of the hover torque.
    """
    cfg = DiagnosisConfig()
    base = result.outcomes["baseline"]
    n = len(base)
    alarms = sum(o.verdict in ("localized", "global") for o in base)
    inconclusive = sum(o.verdict == "inconclusive" for o in base)
    pfa = alarms / n

    def ladder(names: Sequence[str]) -> tuple[list[float], list[float], list[float]]:
        frac = [sum(o.correct for o in result.outcomes[nm]) / n for nm in names]
        windows = [round(sum(o.windows_used for o in result.outcomes[nm]) / n, 2) for nm in names]
        return frac, [round(f, 4) for f in frac], windows

    def verdicts(names: Sequence[str]) -> list[dict[str, int]]:
        out = []
        for nm in names:
            counts: dict[str, int] = {}
            for o in result.outcomes[nm]:
                label = o.verdict + (f" {list(o.rotors)}" if o.rotors else "")
                counts[label] = counts.get(label, 0) + 1
            out.append(dict(sorted(counts.items())))
        return out

    kt_sizes = [round(100 * (1 - kt), 6) for kt in KT_LADDER]
    fr_sizes = [round(100 * fr, 6) for fr in FRICTION_LADDER_FRAC]
    kt_frac, kt_round, kt_win = ladder([_kt_name(kt) for kt in KT_LADDER])
    fr_frac, fr_round, fr_win = ladder([_fric_name(fr) for fr in FRICTION_LADDER_FRAC])
    spec = limit_spec(point)
    default_plan = planned_excitation(spec, cfg, min_excitation_freq_hz=DEFAULT_MIN_EXCITATION_HZ)
    baseline_windows = sum(o.windows_used for o in base) / n
    return {
        "key": point.key,
        "esc_mode": point.esc_mode,
        "esc_rate_hz": point.esc_rate_hz,
        "duration_s": point.duration_s,
        "telemetry": spec.telemetry,
        "timestamps": True,
        "min_excitation_freq_hz": point.min_excitation_freq_hz,
        "plan": _plan_dict(result.plan),
        "default_band_plan": _plan_dict(default_plan),
        "realizations": n,
        "pfa": pfa,
        "baseline_inconclusive_fraction": inconclusive / n,
        "baseline_windows_used_mean": round(baseline_windows, 2),
        "baseline_reasons": sorted({o.reason for o in base if o.reason}),
        "kt_loss_pct": {
            "sizes": kt_sizes,
            "correct_fraction": kt_round,
            "windows_mean": kt_win,
            "verdicts": verdicts([_kt_name(kt) for kt in KT_LADDER]),
        },
        "friction_pct": {
            "sizes": fr_sizes,
            "correct_fraction": fr_round,
            "windows_mean": fr_win,
            "verdicts": verdicts([_fric_name(fr) for fr in FRICTION_LADDER_FRAC]),
        },
        "kt_limit_pct": detection_limit(kt_sizes, kt_frac, pfa),
        "friction_limit_pct": detection_limit(fr_sizes, fr_frac, pfa),
        "wall_s": round(result.wall_s, 1),
        "timings_s": {k: round(v, 1) for k, v in result.timings_s.items()},
    }


def _run_point(
    point: GridPoint, realizations: int, seed: int, calibration_sessions: int
) -> dict[str, Any]:
    result = run_campaign(
        limit_spec(point),
        realizations,
        seed=seed,
        calibration_sessions=calibration_sessions,
        jobs=1,
        min_excitation_freq_hz=point.min_excitation_freq_hz,
    )
    return summarise_point(point, result)


def _cost(point: GridPoint) -> float:
    """Relative cost for scheduling (longest first): recorded seconds, more at high rates."""
    return (point.duration_s + 3.0) * (1.0 + point.esc_rate_hz / 100.0)


def run_detection_limits(
    grid: Sequence[GridPoint],
    realizations: int = 100,
    seed: int = 1,
    *,
    jobs: int = 1,
    calibration_sessions: int = 4,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly every grid point and summarise it (the content of ``limits.json``).

    Each point is one :func:`~sitl_sim.campaign.runner.run_campaign` with one
    worker (one physics batch); with ``jobs > 1`` the points run in parallel
    processes, longest first. Results depend on ``seed`` only (not ``jobs``).
    """
    t0 = time.perf_counter()
    done: dict[str, dict[str, Any]] = {}

    def note(summary: dict[str, Any]) -> None:
        done[summary["key"]] = summary
        if progress is not None:
            progress(
                f"[{len(done)}/{len(grid)}] {summary['key']}: Pfa {summary['pfa']:.3f},"
                f" kT limit {summary['kt_limit_pct']}, friction limit"
                f" {summary['friction_limit_pct']} ({summary['wall_s']:.0f} s)",
                summary,
            )

    order = sorted(grid, key=_cost, reverse=True)
    if jobs <= 1 or len(grid) == 1:
        for point in order:
            note(_run_point(point, realizations, seed, calibration_sessions))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = mp.get_context("fork")
        with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
            futures = [
                pool.submit(_run_point, p, realizations, seed, calibration_sessions) for p in order
            ]
            for fut in as_completed(futures):
                note(fut.result())
    return with_limits(
        {
            "realizations": realizations,
            "seed": seed,
            "calibration_sessions": calibration_sessions,
            "noise": NOISE,
            "pd_min": 0.95,
            "pfa_max": 0.01,
            "kt_rotor": KT_ROTOR,
            "friction_rotor": FRICTION_ROTOR,
            "jobs": jobs,
            "wall_s": round(time.perf_counter() - t0, 1),
            "points": [done[p.key] for p in grid],
        }
    )


def _fmt_limit(limit: float | str, unit: str, misses: Sequence[Sequence[float]] = ()) -> str:
    if not isinstance(limit, int | float):
        return str(limit)
    out = f"{limit:g} {unit}"
    if misses:
        out += " (but " + ", ".join(f"{s:g} {unit}: {100 * f:.0f} %" for s, f in misses) + ")"
    return out


def _fmt_plan(plan: Mapping[str, Any]) -> str:
    if "refused" in plan:
        return "refused"
    return f"{plan['frequency_hz']:.2g} Hz"


def render_limits(data: Mapping[str, Any]) -> str:
    """``limits.md``: one row per grid point."""
    lines = [
        "# Detection limits at real telemetry rates",
        "",
        f"{data['realizations']} realisations per scenario, seed {data['seed']},"
        f" {data['noise']} noise, {data['calibration_sessions']} calibration draws per vehicle;"
        f" single-rotor kT loss on rotor {data['kt_rotor']}, friction on rotor"
        f" {data['friction_rotor']} (% of hover torque). Limit = smallest size correct"
        f" (localized, right rotor) in >= {100 * data['pd_min']:g} % of realisations, with"
        f" the baseline's false alarms (localized or global) <= {100 * data['pfa_max']:g} %;"
        " larger sizes below that again are named in brackets.",
        "",
        "| ESC | rate per ESC | telemetry | session | excitation (band) | default 2-5 Hz band"
        " | Pfa | baseline inconclusive | kT loss limit | friction limit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in data["points"]:
        band = f"{p['min_excitation_freq_hz']:g}-5 Hz"
        lines.append(
            f"| {p['esc_mode']} | {p['esc_rate_hz']:g} Hz | {p['telemetry']} |"
            f" {p['duration_s']:g} s | {_fmt_plan(p['plan'])} ({band}) |"
            f" {_fmt_plan(p['default_band_plan'])} | {100 * p['pfa']:.0f} % |"
            f" {100 * p['baseline_inconclusive_fraction']:.0f} % |"
            f" {_fmt_limit(p['kt_limit_pct'], '%', p.get('kt_misses_above', ()))} |"
            f" {_fmt_limit(p['friction_limit_pct'], '%', p.get('friction_misses_above', ()))} |"
        )
    lines += ["", "Correct fraction per size (%):", ""]
    for name, key in (("kT loss", "kt_loss_pct"), ("friction", "friction_pct")):
        sizes = data["points"][0][key]["sizes"] if data["points"] else []
        lines.append(f"| {name} | " + " | ".join(f"{s:g} %" for s in sizes) + " |")
        lines.append("|---|" + "---|" * len(sizes))
        for p in data["points"]:
            fr = p[key]["correct_fraction"]
            lines.append(f"| {p['key']} | " + " | ".join(f"{100 * f:.0f}" for f in fr) + " |")
        lines.append("")
    return "\n".join(lines)


def write_figure(data: Mapping[str, Any], path: Path) -> Path:
    """Detection rate against fault size: a panel per fault type, a line per grid point.

    Colour = rate per ESC; line style = ESC mode and session length.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rates = sorted({p["esc_rate_hz"] for p in data["points"]}, reverse=True)
    colour = {r: f"C{k}" for k, r in enumerate(rates)}
    style = {("speed", 20.0): "-", ("speed", 60.0): "--", ("duty", 20.0): ":", ("duty", 60.0): "-."}
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    panels = (
        ("kt_loss_pct", "kT loss on rotor 3 [%]"),
        ("friction_pct", "friction on rotor 2 [% of hover torque]"),
    )
    for ax, (key, xlabel) in zip(axes, panels, strict=True):
        for p in data["points"]:
            ls = style.get((p["esc_mode"], p["duration_s"]), "-")
            ax.plot(
                p[key]["sizes"],
                [100 * f for f in p[key]["correct_fraction"]],
                color=colour[p["esc_rate_hz"]],
                ls=ls,
                marker="o",
                ms=3,
                lw=1.2,
                label=f"{p['esc_rate_hz']:g} Hz, {p['esc_mode']}, {p['duration_s']:g} s",
            )
        ax.axhline(100 * data["pd_min"], color="k", lw=0.7, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", lw=0.3)
    axes[0].set_ylabel("correct diagnoses [%]")
    axes[0].set_title("thrust-coefficient loss")
    axes[1].set_title("added friction")
    axes[0].legend(fontsize=7, loc="lower right")  # the kT panel's corner is free
    fig.suptitle(
        f"Detection rate vs fault size ({data['realizations']} realisations, {data['noise']} noise)"
    )
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)
    return path


def write_detection_limits(
    data: Mapping[str, Any], out: Path, *, figure: bool = True
) -> list[Path]:
    """Write ``limits.json``, ``limits.md`` and (``figure``) ``limits.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    js = out / "limits.json"
    js.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    md = out / "limits.md"
    md.write_text(render_limits(data) + "\n")
    return [js, md] + ([write_figure(data, out / "limits.png")] if figure else [])
