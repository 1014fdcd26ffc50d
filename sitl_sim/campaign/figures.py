"""The campaign's figures, of the paper's kinds (matplotlib Agg, Figure objects).

No pyplot: each figure is a :class:`matplotlib.figure.Figure` rendered by the
Agg canvas, so the campaign runs headless and leaves no global state behind.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from sitl_sim.campaign.runner import CampaignResult

__all__ = ["write_figures"]

_COLOURS = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39",
    "#7b4173", "#3182bd", "#e6550d",
]  # fmt: skip


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def _signal_chain(result: CampaignResult, path: Path) -> Path | None:
    chain = result.chain
    if chain is None or chain.features.windows_used == 0:
        return None
    f = chain.features
    fig = Figure(figsize=(9, 8), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(3, 1)
    t0 = float(chain.t_s[0])
    sel = chain.t_s < t0 + 2.0
    ax1.plot(chain.t_s[sel] - t0, chain.rpm[sel, 0], lw=0.8, label="rotor 1 speed [rpm]")
    ax1b = ax1.twinx()
    ax1b.plot(chain.t_s[sel] - t0, chain.current_a[sel, 0], lw=0.8, color="C1", label="current")
    ax1.set_xlabel("time since recording start [s]")
    ax1.set_ylabel("speed [rpm]")
    ax1b.set_ylabel("DC current [A]", color="C1")
    ax1.set_title(f"baseline, vehicle 0: raw ESC telemetry ({result.spec.noise} noise)")
    tw = np.asarray(f.window_start_s) - t0 + 0.5 * result.config.window_s
    a_w = np.asarray(f.amp_speed_rpm)
    a_i = np.asarray(f.amp_current_a)
    for m in range(f.n_rotors):
        ax2.plot(tw, a_i[:, m] / a_w[:, m] * 1e3, marker="o", ms=3, label=f"S_I rotor {m + 1}")
    ax2.set_ylabel("S_I = A_I / A_w [mA/rpm]")
    ax2.set_title("lock-in output per window")
    ax2.legend(ncol=4, fontsize=8)
    s = f.pair_scores()
    for p, name in enumerate(f.pair_names):
        ax3.plot(tw, s[:, p], marker="o", ms=3, label=name)
        ax3.axhline(float(np.median(s[:, p])), color=f"C{p}", ls="--", lw=0.8)
    ax3.set_xlabel("window centre [s]")
    ax3.set_ylabel("pairwise score")
    ax3.set_title("pairwise scores over time (dashed: session median)")
    ax3.legend()
    return _save(fig, path)


def _plane(result: CampaignResult, path: Path) -> Path:
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.subplots()
    for k, (name, outs) in enumerate(result.outcomes.items()):
        x = [o.ds12 for o in outs]
        y = [o.ds34 for o in outs]
        ax.scatter(x, y, s=8, alpha=0.6, color=_COLOURS[k % len(_COLOURS)], label=name)
    # The decision's band: pooled spread widened for a centre from n sessions.
    k = result.config.band_sigma * np.sqrt(1.0 + 1.2533**2 / result.calibration_sessions)
    b12 = k * result.spread.get("s12", np.nan)
    b34 = k * result.spread.get("s34", np.nan)
    b12 = max(b12, result.config.pair_floor) if np.isfinite(b12) else result.config.pair_floor
    b34 = max(b34, result.config.pair_floor) if np.isfinite(b34) else result.config.pair_floor
    ax.add_patch(Rectangle((-b12, -b34), 2 * b12, 2 * b34, fill=False, ls="--", color="k"))
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("s12 - vehicle baseline  (+: rotor 1, -: rotor 2)")
    ax.set_ylabel("s34 - vehicle baseline  (+: rotor 3, -: rotor 4)")
    ax.set_title("classification plane: Monte Carlo clouds (box: healthy band)")
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    return _save(fig, path)


def _pair_clouds(result: CampaignResult, path: Path) -> Path:
    names = list(result.outcomes)
    fig = Figure(figsize=(11, 0.35 * len(names) + 2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    rng = np.random.default_rng(0)
    for ax, attr, title in ((axes[0], "ds12", "pair (1,2)"), (axes[1], "ds34", "pair (3,4)")):
        for k, name in enumerate(names):
            v = np.array([getattr(o, attr) for o in result.outcomes[name]], dtype=float)
            ax.scatter(
                v,
                k + rng.uniform(-0.25, 0.25, v.size),
                s=5,
                alpha=0.5,
                color=_COLOURS[k % len(_COLOURS)],
            )
        ax.axvline(0, color="k", lw=0.5)
        ax.set_title(f"Monte Carlo cloud, {title}")
        ax.set_xlabel("score - vehicle baseline")
    axes[0].set_yticks(range(len(names)), names)
    axes[0].invert_yaxis()
    return _save(fig, path)


def _median_scores(result: CampaignResult, path: Path) -> Path:
    names = list(result.outcomes)
    m12 = [float(np.median([o.ds12 for o in result.outcomes[n]])) for n in names]
    m34 = [float(np.median([o.ds34 for o in result.outcomes[n]])) for n in names]
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(names))
    ax.bar(x - 0.2, m12, 0.4, label="s12")
    ax.bar(x + 0.2, m34, 0.4, label="s34")
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("median score - vehicle baseline")
    ax.set_title("median pairwise scores per scenario")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend()
    return _save(fig, path)


def _common_mode(result: CampaignResult, path: Path) -> Path:
    names = list(result.outcomes)
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, attr, title in (
        (axes[0], "cm", "lock-in CM indicator: median A_w vs baseline"),
        (axes[1], "steady_cm", "steady-state indicator: median P/w^3 vs baseline"),
    ):
        data = [
            [
                100 * float(getattr(o, attr))
                for o in result.outcomes[n]
                if getattr(o, attr) is not None
            ]
            for n in names
        ]
        ax.boxplot([d if d else [np.nan] for d in data], showfliers=True)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel("deviation [%]")
        ax.set_title(title)
    axes[1].set_xticks(range(1, len(names) + 1), names, rotation=60, ha="right", fontsize=8)
    return _save(fig, path)


#: Every figure: its file name and what draws it, in the order written.
_FIGURES: tuple[tuple[str, Callable[[CampaignResult, Path], Path | None]], ...] = (
    ("signal_chain.png", _signal_chain),
    ("classification_plane.png", _plane),
    ("pair_clouds.png", _pair_clouds),
    ("median_scores.png", _median_scores),
    ("common_mode.png", _common_mode),
)

#: The result the forked figure workers draw from (inherited, never pickled).
_FORKED: list[tuple[CampaignResult, Path]] = []


def _draw_forked(k: int) -> Path | None:
    result, out_dir = _FORKED[0]
    name, draw = _FIGURES[k]
    return draw(result, out_dir / name)


def write_figures(result: CampaignResult, out_dir: Path, *, jobs: int = 1) -> list[Path]:
    """Write every figure into ``out_dir``; return the paths written.

    With ``jobs`` > 1 (and the ``fork`` start method) the figures are drawn by
    that many forked processes, which inherit the result instead of receiving
    a copy; each figure is the same Agg rendering either way.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    import multiprocessing as mp

    if jobs > 1 and "fork" in mp.get_all_start_methods():
        from concurrent.futures import ProcessPoolExecutor

        _FORKED[:] = [(result, out_dir)]
        try:
            with ProcessPoolExecutor(
                min(jobs, len(_FIGURES)), mp_context=mp.get_context("fork")
            ) as pool:
                paths = list(pool.map(_draw_forked, range(len(_FIGURES))))
        finally:
            _FORKED.clear()
    else:
        paths = [draw(result, out_dir / name) for name, draw in _FIGURES]
    return [p for p in paths if p is not None]
