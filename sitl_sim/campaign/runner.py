"""The Monte Carlo campaign: scenarios -> batch physics -> noise -> diagnosis.

Every realisation ``r`` is one vehicle, the same across scenarios (its
manufacturing spread is seeded by ``r``), so each scenario's realisation ``r``
is judged against vehicle ``r``'s own baseline, as the product does. That
baseline comes from ``calibration_sessions`` extra noise draws of the
``baseline`` scenario's flight of vehicle ``r`` (physics fixed, noise and drift
re-drawn, as the paper's Monte Carlo does); the baseline scenario's own test
realisation is an independent draw, so its false-alarm rate is honest. The
healthy spreads are pooled over the fleet of vehicles (one vehicle's few
calibration sessions would estimate its spread poorly), the centres are each
vehicle's own.

The telemetry goes through :func:`companion.diagnosis.analyse_sessions` and
:func:`companion.diagnosis.decide`: the service's code, not a copy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis import (
    Baseline,
    DiagnosisConfig,
    SessionFeatures,
    analyse_sessions,
    decide,
    session_statistics,
)
from sitl_sim.batch import BatchRecord, BatchSpec, run_hover_batch
from sitl_sim.campaign.scenarios import CampaignSpec, Scenario
from sitl_sim.params import DEFAULT_PARAMS, VehicleParams
from sitl_sim.telemetry import apply_noise

__all__ = [
    "CampaignResult",
    "Outcome",
    "SignalChain",
    "pooled_spread",
    "run_campaign",
]

#: progress(stage, fraction of the whole campaign in [0, 1])
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Outcome:
    """One realisation's result (one point of a Monte Carlo cloud)."""

    scenario: str
    realization: int
    verdict: str
    rotors: tuple[int, ...]
    correct: bool
    correct_lockin_only: bool
    windows_used: int
    s12: float
    s34: float
    ds12: float
    ds34: float
    cm: float | None
    steady_cm: float | None
    speed_cm: float | None
    iso: tuple[float | None, ...]
    steady_iso: tuple[float | None, ...]
    fault_type: dict[str, str]
    reason: str | None


@dataclass(frozen=True)
class SignalChain:
    """What the signal-chain figure shows (the baseline, vehicle 0)."""

    t_s: NDArray[np.float64]
    rpm: NDArray[np.float64]
    current_a: NDArray[np.float64]
    features: SessionFeatures


@dataclass
class CampaignResult:
    """Everything the report and the figures need."""

    spec: CampaignSpec
    realizations: int
    seed: int
    config: DiagnosisConfig
    outcomes: dict[str, list[Outcome]]
    spread: dict[str, float]
    calibration_sessions: int
    wall_s: float = 0.0
    chain: SignalChain | None = None
    timings_s: dict[str, float] = field(default_factory=dict)


def _subset(record: BatchRecord, idx: Sequence[int] | NDArray[np.int64]) -> BatchRecord:
    ii = np.asarray(idx)
    return replace(
        record,
        omega_rad_s=record.omega_rad_s[ii],
        current_a=record.current_a[ii],
        voltage_v=record.voltage_v[ii],
        command=record.command[ii],
        temperature_c=record.temperature_c[ii],
    )


def _features_all(
    record: BatchRecord, config: DiagnosisConfig, sub_batch: int = 100
) -> list[SessionFeatures]:
    """Features of every vehicle of ``record`` (sub-batched to bound memory)."""
    out: list[SessionFeatures] = []
    n_veh = record.omega_rad_s.shape[0]
    rpm = record.rpm
    for a in range(0, n_veh, sub_batch):
        b = min(a + sub_batch, n_veh)
        out.extend(
            analyse_sessions(
                record.t_s,
                rpm[a:b],
                record.voltage_v[a:b],
                record.current_a[a:b],
                record.t_s,
                record.command[a:b],
                config,
                temperature_c=record.temperature_c[a:b],
            )
        )
    return out


def pooled_spread(per_vehicle: Sequence[Sequence[dict[str, float]]]) -> dict[str, float]:
    """Within-vehicle between-session std of every statistic, pooled over vehicles.

    ``per_vehicle[r]`` holds the statistics of vehicle ``r``'s healthy sessions;
    the pooled variance is ``sum (x - mean_r)^2 / sum (n_r - 1)``.
    """
    keys = {k for sessions in per_vehicle for st in sessions for k in st}
    out: dict[str, float] = {}
    for k in sorted(keys):
        ss, dof = 0.0, 0
        for sessions in per_vehicle:
            x = np.array([st.get(k, math.nan) for st in sessions], dtype=float)
            x = x[np.isfinite(x)]
            if x.size >= 2:
                ss += float(np.sum((x - x.mean()) ** 2))
                dof += x.size - 1
        if dof:
            out[k] = math.sqrt(ss / dof)
    return out


def _opt(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def run_campaign(
    spec: CampaignSpec,
    realizations: int,
    seed: int = 1,
    config: DiagnosisConfig | None = None,
    *,
    params: VehicleParams = DEFAULT_PARAMS,
    calibration_sessions: int = 4,
    max_batch_vehicles: int = 2000,
    settle_s: float = 3.0,
    progress: Progress | None = None,
) -> CampaignResult:
    """Run every scenario ``realizations`` times and diagnose each one.

    Parameters
    ----------
    spec
        Scenarios (baseline first), noise preset, session length.
    realizations
        Monte Carlo realisations (= vehicles) per scenario.
    seed
        Seed of the manufacturing spread, noise and drift draws.
    config
        Diagnosis configuration (default :class:`DiagnosisConfig`).
    calibration_sessions
        Healthy noise draws per vehicle that make its baseline.
    max_batch_vehicles
        Largest number of vehicles flown in one batch (memory bound:
        ~0.65 kB per vehicle and recorded second).
    settle_s
        Hover settle time before recording.
    progress
        Called with a stage name and the overall fraction done.
    """
    t_start = time.perf_counter()
    cfg = config or DiagnosisConfig()
    cfg_lockin = replace(cfg, use_steady_state=False)
    n_rot = params.n_rotors
    scenarios = list(spec.scenarios)
    n_s, n_r = len(scenarios), int(realizations)
    if n_r < 1:
        raise ValueError("realizations must be >= 1")
    vehicle_seeds = np.array([seed * 100_003 + r for r in range(n_r)], dtype=np.int64)
    # Work units for the progress bar: physics (per vehicle) and analyses.
    n_analyses = n_s * n_r + n_r * calibration_sessions
    physics_units = float(n_s * n_r)
    total_units = physics_units + n_analyses
    done = 0.0

    def report(stage: str, units: float) -> None:
        nonlocal done
        done += units
        if progress is not None:
            progress(stage, min(done / total_units, 1.0))

    # Flat list of (scenario index, realisation) in scenario-major order.
    jobs = [(s, r) for s in range(n_s) for r in range(n_r)]
    chunks = [jobs[i : i + max_batch_vehicles] for i in range(0, len(jobs), max_batch_vehicles)]
    outcomes: dict[str, list[Outcome]] = {sc.name: [] for sc in scenarios}
    features_by_job: dict[tuple[int, int], SessionFeatures] = {}
    baselines: list[Baseline] = []
    spread: dict[str, float] = {}
    chain: SignalChain | None = None
    timings = {"physics_s": 0.0, "analysis_s": 0.0}

    for c_idx, chunk in enumerate(chunks):
        kt = np.ones((len(chunk), n_rot))
        fr = np.zeros((len(chunk), n_rot))
        for k, (s, _) in enumerate(chunk):
            kt[k], fr[k] = scenarios[s].fault_arrays(n_rot, params)
        bspec = BatchSpec(
            kt_scale=kt,
            friction_nms_rad=fr,
            seeds=vehicle_seeds[[r for _, r in chunk]],
            duration_s=spec.duration_s,
            settle_s=settle_s,
            excitation_freq_hz=cfg.excitation_freq_hz,
        )
        last = [0.0]

        def physics_progress(frac: float, n: int = len(chunk), seen: list[float] = last) -> None:
            report("physics", (frac - seen[0]) * n)
            seen[0] = frac

        t0 = time.perf_counter()
        clean = run_hover_batch(bspec, params, progress=physics_progress)
        timings["physics_s"] += time.perf_counter() - t0
        report("physics", (1.0 - last[0]) * len(chunk))
        t0 = time.perf_counter()
        noisy = apply_noise(clean, spec.noise, np.random.default_rng([seed, c_idx, 1]))

        if c_idx == 0:
            # Calibrate every vehicle on extra noise draws of its healthy flight.
            base_idx = [k for k, (s, _) in enumerate(chunk) if s == 0]
            if len(base_idx) != n_r:
                raise ValueError("max_batch_vehicles must hold at least one scenario")
            healthy = _subset(clean, base_idx)
            cal: list[list[SessionFeatures]] = [[] for _ in range(n_r)]
            for c in range(calibration_sessions):
                draw = apply_noise(healthy, spec.noise, np.random.default_rng([seed, 999, c]))
                for r, f in enumerate(_features_all(draw, cfg)):
                    cal[r].append(f)
                report("calibration", float(n_r))
            stats = [[session_statistics(f) for f in sessions] for sessions in cal]
            spread = pooled_spread(stats)
            baselines = [
                Baseline.from_sessions(sessions, cfg, pooled_spread=spread) for sessions in cal
            ]

        chunk_features = _features_all(noisy, cfg)
        for k, (s, r) in enumerate(chunk):
            feats = chunk_features[k]
            features_by_job[(s, r)] = feats
            if s == 0 and r == 0:
                chain = SignalChain(
                    t_s=noisy.t_s.copy(),
                    rpm=noisy.rpm[k, :, :].copy(),
                    current_a=noisy.current_a[k, :, :].copy(),
                    features=feats,
                )
            result = decide(feats, baselines[r], cfg)
            # The paper's method alone (lock-in scores and CM), for comparison.
            lockin_only = decide(feats, baselines[r], cfg_lockin)
            sc = scenarios[s]
            base = baselines[r]
            st = session_statistics(feats)
            d = result.details
            steady = d.get("steady_cm")
            speed = d.get("speed_cm")
            outcomes[sc.name].append(
                Outcome(
                    scenario=sc.name,
                    realization=r,
                    verdict=result.verdict.label,
                    rotors=tuple(result.rotors),
                    correct=sc.expect.matches(result),
                    correct_lockin_only=sc.expect.matches(lockin_only),
                    windows_used=result.windows_used,
                    s12=float(st.get("s12", math.nan)),
                    s34=float(st.get("s34", math.nan)),
                    ds12=float(st.get("s12", math.nan) - base.centre.get("s12", math.nan)),
                    ds34=float(st.get("s34", math.nan) - base.centre.get("s34", math.nan)),
                    cm=_opt(result.cm),
                    steady_cm=_opt(steady) if isinstance(steady, float) else None,
                    speed_cm=_opt(speed) if isinstance(speed, float) else None,
                    iso=tuple(_opt(x) for x in d.get("isolation_deviation", [])),
                    steady_iso=tuple(_opt(x) for x in d.get("steady_isolation_deviation", [])),
                    fault_type=dict(d.get("fault_type", {})),
                    reason=result.reason,
                )
            )
            report("diagnosis", 1.0)
        timings["analysis_s"] += time.perf_counter() - t0
        del clean, noisy

    return CampaignResult(
        spec=spec,
        realizations=n_r,
        seed=seed,
        config=cfg,
        outcomes=outcomes,
        spread=spread,
        calibration_sessions=calibration_sessions,
        wall_s=time.perf_counter() - t_start,
        chain=chain,
        timings_s=timings,
    )


def scenario_of(spec: CampaignSpec, name: str) -> Scenario:
    """The scenario called ``name``."""
    return next(s for s in spec.scenarios if s.name == name)
