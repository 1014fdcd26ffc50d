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
:func:`companion.diagnosis.decide`: the service's code, not a copy. Before that
it goes through the campaign's ESC telemetry model
(:func:`sitl_sim.esc_telemetry.esc_telemetry`; docs/TELEMETRY.md): what a
receiver of per-ESC, round-robin, quantised, possibly untimestamped telemetry
gets, one sample per refreshed ESC and NaN for the stale ones, as the live
companion feeds it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis import (
    Baseline,
    BaselineError,
    DiagnosisConfig,
    DiagnosisResult,
    ExcitationPlan,
    PlanRefusal,
    SessionFeatures,
    analyse_sessions,
    decide,
    plan_for_session,
    session_statistics,
)
from companion.diagnosis.baseline import within_session_se
from sitl_sim.batch import BatchRecord, BatchSpec, run_hover_batch
from sitl_sim.campaign.scenarios import CampaignSpec
from sitl_sim.esc_telemetry import EscTelemetryModel, esc_telemetry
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

#: Rate of the batch record the telemetry model samples from [Hz] (BatchSpec's default).
RECORD_RATE_HZ = 200.0
#: The physics' share of a batch's work, for the progress report (about a third:
#: 1,700 vehicles x 23 s flown in 6-7 CPU seconds, analysed in 13).
PHYSICS_SHARE = 0.35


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
    jobs: int = 1
    loss: float = 0.0
    #: realisation -> why its vehicle got no baseline (its sessions are inconclusive)
    baseline_failures: dict[int, str] = field(default_factory=dict)
    #: The excitation planned for the telemetry (as the live gate plans it), or why
    #: none could be: then no vehicle flew and every session is inconclusive with it.
    plan: ExcitationPlan | PlanRefusal | None = None


def _make_baseline(
    sessions: Sequence[SessionFeatures], config: DiagnosisConfig, spread: dict[str, float]
) -> Baseline | str:
    """The vehicle's baseline, or the reason it could not be made (never raises)."""
    try:
        return Baseline.from_sessions(sessions, config, pooled_spread=spread)
    except BaselineError as exc:
        # Name what made the healthy sessions unusable (the commonest reason).
        why = next(
            (r.reason for r in (decide(f, None, config) for f in sessions) if r.reason), None
        )
        return f"baseline could not be made: {exc}" + (f" ({why})" if why else "")


def _no_baseline(features: SessionFeatures, why: str, config: DiagnosisConfig) -> DiagnosisResult:
    """Inconclusive for want of a baseline, with the session's own problem if it has one."""
    own = decide(features, None, config)
    reason = why
    if own.reason and own.reason not in why:
        reason += f"; this session: {own.reason}"
    return DiagnosisResult.inconclusive(reason, windows_used=own.windows_used)


def _subset(record: BatchRecord, idx: Sequence[int] | NDArray[np.int64]) -> BatchRecord:
    ii = np.asarray(idx)
    extra: dict[str, Any] = {}
    charge = getattr(record, "charge_as", None)
    if charge is not None:  # a record that keeps the core's charge integral
        extra["charge_as"] = charge[ii]
    return replace(
        record,
        omega_rad_s=record.omega_rad_s[ii],
        current_a=record.current_a[ii],
        voltage_v=record.voltage_v[ii],
        command=record.command[ii],
        temperature_c=record.temperature_c[ii],
        **extra,
    )


@dataclass(frozen=True)
class _Received:
    """ESC messages as the companion would feed them, plus the (exact) actuator stream.

    ``t_s`` is (M,) when shared by all vehicles (timestamped refreshes, or the
    record itself), (V, M) when each vehicle has its own arrival times;
    ``rpm``, ``voltage_v``, ``current_a`` (V, M, n), NaN for a stale or lost ESC.
    ``held_rpm``, ``held_current_a`` (V, M, n): the wire values with the stale
    ESCs held (what a plot of the stream shows; the signal-chain figure).
    """

    t_s: NDArray[np.float64]
    rpm: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    current_a: NDArray[np.float64]
    held_rpm: NDArray[np.float64]
    held_current_a: NDArray[np.float64]
    act_t_s: NDArray[np.float64]
    command: NDArray[np.float64]
    temperature_c: NDArray[np.float64]


def _receive(
    noisy: BatchRecord, clean: BatchRecord, model: EscTelemetryModel, rng: np.random.Generator
) -> _Received:
    """What the receiver gets of ``noisy`` through ``model`` (the record itself for ``ideal``).

    The noise preset goes on the recorded signals first and the telemetry model
    samples them: the presets describe reported values (the paper applied its
    'MED' noise post hoc to the recorded signals; ``realistic`` is what ESC
    telemetry shows), so the noise at a refresh rides on the ESC's mean current
    (computed from the clean record: the ESC averages its own shunt signal) and
    the wire format's rounding comes last, as on a real link. This is the live
    path's order too (:class:`sitl_sim.personality.esc.EscRoundRobin`).
    """
    if model.is_identity:
        rpm = noisy.rpm
        return _Received(
            noisy.t_s,
            rpm,
            noisy.voltage_v,
            noisy.current_a,
            rpm,
            noisy.current_a,
            noisy.t_s,
            noisy.command,
            noisy.temperature_c,
        )
    tel = esc_telemetry(noisy, model, rng, clean=clean)
    t, rpm, volt, cur = tel.received()
    return _Received(
        t,
        rpm,
        volt,
        cur,
        tel.rpm,
        tel.current_a,
        noisy.t_s,
        noisy.command,
        noisy.temperature_c,
    )


#: Sessions per call of the analysis: 25 sessions' telemetry (3.2 MB per channel at
#: 20 s) stays in the cache through the lock-in's passes; 100 did not (features
#: 4.1-5.6 ms per session against 2.6-2.7 at 25, the same bits).
SUB_BATCH_SESSIONS = 25


def _features_all(
    rx: _Received, config: DiagnosisConfig, sub_batch: int = SUB_BATCH_SESSIONS
) -> list[SessionFeatures]:
    """Features of every vehicle of ``rx``, ``sub_batch`` sessions per call."""
    out: list[SessionFeatures] = []
    n_veh = rx.rpm.shape[0]
    if rx.t_s.ndim == 2:
        # Arrival times differ per vehicle: one session at a time (as fast per session).
        for v in range(n_veh):
            s = slice(v, v + 1)
            out.extend(
                analyse_sessions(
                    rx.t_s[v],
                    rx.rpm[s],
                    rx.voltage_v[s],
                    rx.current_a[s],
                    rx.act_t_s,
                    rx.command[s],
                    config,
                    temperature_c=rx.temperature_c[s],
                )
            )
        return out
    for a in range(0, n_veh, sub_batch):
        b = min(a + sub_batch, n_veh)
        out.extend(
            analyse_sessions(
                rx.t_s,
                rx.rpm[a:b],
                rx.voltage_v[a:b],
                rx.current_a[a:b],
                rx.act_t_s,
                rx.command[a:b],
                config,
                temperature_c=rx.temperature_c[a:b],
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


@dataclass(frozen=True)
class _ChunkTask:
    """One batch of vehicles: what a worker flies and analyses."""

    index: int
    jobs: tuple[tuple[int, int], ...]
    kt_scale: NDArray[np.float64]
    friction_nms_rad: NDArray[np.float64]
    seeds: NDArray[np.int64]
    duration_s: float
    settle_s: float
    noise: str
    seed: int
    calibration_sessions: int  # > 0 only for the chunk holding the baseline scenario
    loss: float
    n_realizations: int
    config: DiagnosisConfig
    params: VehicleParams
    telemetry: EscTelemetryModel = field(default_factory=EscTelemetryModel)
    esc_mode: str = "speed"


@dataclass
class _ChunkOut:
    index: int
    features: list[SessionFeatures]
    calibration: list[list[SessionFeatures]] | None
    chain: SignalChain | None
    physics_s: float
    analysis_s: float
    #: CPU seconds of this worker by stage: physics, noise and telemetry model, features.
    cpu_s: dict[str, float] = field(default_factory=dict)


def _drop_samples(rx: _Received, loss: float, rng: np.random.Generator) -> _Received:
    """Radio-link loss: each vehicle loses a random ``loss`` fraction of its ESC messages.

    A lost ESC_STATUS message loses all rotors' values at once (NaN); the
    actuator stream is kept (its loss only thins the reference, which is
    fitted on hundreds of samples per window).
    """
    if loss <= 0.0:
        return rx
    lost = rng.random(rx.rpm.shape[:2]) < loss
    nan = np.where(lost[..., None], np.nan, 1.0)
    return replace(
        rx,
        rpm=rx.rpm * nan,
        current_a=rx.current_a * nan,
        voltage_v=rx.voltage_v * nan,
    )


@dataclass(frozen=True)
class _Flown:
    """One batch's noise-free record and what flying it cost."""

    clean: BatchRecord
    physics_s: float
    physics_cpu_s: float


def _fly(task: _ChunkTask, progress: Callable[[float], None] | None = None) -> _Flown:
    """Fly one batch (the noise-free record of every vehicle of the task), over the
    compiler's threads."""
    bspec = BatchSpec(
        kt_scale=task.kt_scale,
        friction_nms_rad=task.friction_nms_rad,
        seeds=task.seeds,
        duration_s=task.duration_s,
        settle_s=task.settle_s,
        excitation_freq_hz=task.config.excitation_freq_hz,
        sample_rate_hz=RECORD_RATE_HZ,
        esc_mode=task.esc_mode,
    )
    t0 = time.perf_counter()
    c0 = time.process_time()  # every thread of the process
    clean = run_hover_batch(bspec, task.params, progress=progress)
    return _Flown(clean, time.perf_counter() - t0, time.process_time() - c0)


def _analyse(task: _ChunkTask, flown: _Flown) -> _ChunkOut:
    """Noise, the telemetry model and the analysis of every vehicle of a flown batch
    (and the calibration sessions of the one holding the baseline scenario)."""
    clean = flown.clean
    cpu = {"physics": flown.physics_cpu_s, "noise": 0.0, "features": 0.0}

    def lap(stage: str, since: float) -> float:
        now = time.process_time()
        cpu[stage] += now - since
        return now

    t0 = time.perf_counter()
    c0 = time.process_time()
    model = task.telemetry
    noisy = apply_noise(clean, task.noise, np.random.default_rng([task.seed, task.index, 1]))
    # The telemetry model's own stream (arrival jitter), so ``ideal`` draws exactly
    # what it drew before the model existed.
    rx = _receive(noisy, clean, model, np.random.default_rng([task.seed, task.index, 3]))
    rx = _drop_samples(rx, task.loss, np.random.default_rng([task.seed, task.index, 2]))
    c0 = lap("noise", c0)
    calibration: list[list[SessionFeatures]] | None = None
    if task.calibration_sessions:
        base_idx = [k for k, (s, _) in enumerate(task.jobs) if s == 0]
        healthy = _subset(clean, base_idx)
        calibration = [[] for _ in base_idx]
        for c in range(task.calibration_sessions):
            rng = np.random.default_rng([task.seed, 999, c])
            noisy_c = apply_noise(healthy, task.noise, rng)
            rx_c = _receive(noisy_c, healthy, model, np.random.default_rng([task.seed, 999, c, 3]))
            draw = _drop_samples(rx_c, task.loss, rng)
            c0 = lap("noise", c0)
            for r, f in enumerate(_features_all(draw, task.config)):
                calibration[r].append(f)
            c0 = lap("features", c0)
    features = _features_all(rx, task.config)
    # The per-session statistics the decision compares, computed here in the worker
    # (each features object memoises them and they travel with it).
    for f in features + [f for sessions in calibration or () for f in sessions]:
        session_statistics(f)
        within_session_se(f, task.config)
    lap("features", c0)
    chain = None
    if task.jobs and task.jobs[0] == (0, 0):
        held_lost = np.isnan(rx.rpm[0]).all(axis=-1, keepdims=True)  # lost messages stay NaN
        chain = SignalChain(
            t_s=(rx.t_s[0] if rx.t_s.ndim == 2 else rx.t_s).copy(),
            rpm=np.where(held_lost, np.nan, rx.held_rpm[0]),
            current_a=np.where(held_lost, np.nan, rx.held_current_a[0]),
            features=features[0],
        )
    return _ChunkOut(
        task.index,
        features,
        calibration,
        chain,
        flown.physics_s,
        time.perf_counter() - t0,
        cpu,
    )


#: The batches flown before the analysis workers fork (inherited, never pickled).
_FLOWN: list[_Flown] = []


def _analyse_forked(task: _ChunkTask) -> _ChunkOut:
    """:func:`_analyse` in a forked worker, of the batch the parent flew."""
    return _analyse(task, _FLOWN[task.index])


def _split(
    jobs: list[tuple[int, int]], first_min: int, first_extra: int, workers: int, cap: int
) -> list[list[tuple[int, int]]]:
    """Batches of vehicles for ``workers`` processes with equal analysis work.

    The first batch also analyses ``first_extra`` calibration sessions, so it
    gets that many fewer vehicles (but at least ``first_min``: the whole
    baseline scenario). The analysis is per session; the physics needs no
    balancing here (:func:`run_campaign` flies every batch over all cores first).
    """
    if workers <= 1:
        sizes = [max(first_min, min(cap, len(jobs)))]
    else:
        per = math.ceil((len(jobs) + first_extra) / workers)
        sizes = [max(first_min, min(cap, per - first_extra))]
        rest = len(jobs) - sizes[0]
        if rest > 0:
            sizes.append(min(cap, math.ceil(rest / (workers - 1))))
    chunks: list[list[tuple[int, int]]] = []
    i = 0
    while i < len(jobs):
        size = sizes[min(len(chunks), len(sizes) - 1)]
        chunks.append(jobs[i : i + size])
        i += size
    return chunks


def run_campaign(
    spec: CampaignSpec,
    realizations: int,
    seed: int = 1,
    config: DiagnosisConfig | None = None,
    *,
    params: VehicleParams = DEFAULT_PARAMS,
    calibration_sessions: int = 4,
    loss: float = 0.0,
    jobs: int = 1,
    max_batch_vehicles: int = 2000,
    settle_s: float = 3.0,
    progress: Progress | None = None,
    min_excitation_freq_hz: float = 2.0,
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
    loss
        Fraction of ESC messages lost on the radio link, per vehicle at
        random (0: every sample arrives).
    jobs
        Worker processes for the analysis; the vehicles are split into at
        least this many batches (the physics runs first, in this process, over
        the compiler's threads). The noise draws are seeded per batch, so the
        same ``seed`` and ``jobs`` reproduce a campaign exactly.
    max_batch_vehicles
        Largest number of vehicles flown in one batch (memory bound:
        ~0.65 kB per vehicle and recorded second).
    settle_s
        Hover settle time before recording.
    progress
        Called with a stage name and the overall fraction done.
    min_excitation_freq_hz
        Lowest excitation frequency the plan may choose [Hz] (the service's
        ``[session] min_excitation_freq_hz``): the excitation is planned from the
        per-ESC rate the telemetry model and the loss leave, with the live
        gate's rule (:func:`planned_excitation`).
    """
    t_start = time.perf_counter()
    # The diagnosis is told the ESCs' control mode, as an operator declares it
    # ([diagnosis] esc_mode): with open-loop ESCs the speed-response scores
    # stand in for a refused current channel.
    cfg = replace(config or DiagnosisConfig(), esc_mode=spec.esc_mode)
    cfg_lockin = replace(cfg, use_steady_state=False)
    n_rot = params.n_rotors
    scenarios = list(spec.scenarios)
    n_s, n_r = len(scenarios), int(realizations)
    if n_r < 1:
        raise ValueError("realizations must be >= 1")
    if not 0.0 <= loss < 1.0:
        raise ValueError("loss must be in [0, 1)")
    if calibration_sessions < 2:
        raise ValueError("calibration_sessions must be >= 2")
    telemetry = spec.telemetry_model
    plan = planned_excitation(spec, cfg, loss=loss, min_excitation_freq_hz=min_excitation_freq_hz)
    if isinstance(plan, PlanRefusal):
        return _refused_campaign(spec, n_r, seed, cfg, plan, calibration_sessions, jobs, loss)
    cfg, cfg_lockin = plan.apply(cfg), plan.apply(cfg_lockin)
    vehicle_seeds = np.array([seed * 100_003 + r for r in range(n_r)], dtype=np.int64)
    # Flat list of (scenario index, realisation) in scenario-major order; the
    # first batch must hold the whole baseline scenario (it calibrates).
    all_jobs = [(s, r) for s in range(n_s) for r in range(n_r)]
    chunks = _split(all_jobs, n_r, n_r * calibration_sessions, max(jobs, 1), max_batch_vehicles)
    tasks = []
    for c_idx, chunk in enumerate(chunks):
        kt = np.ones((len(chunk), n_rot))
        fr = np.zeros((len(chunk), n_rot))
        for k, (s, _) in enumerate(chunk):
            kt[k], fr[k] = scenarios[s].fault_arrays(n_rot, params)
        tasks.append(
            _ChunkTask(
                index=c_idx,
                jobs=tuple(chunk),
                kt_scale=kt,
                friction_nms_rad=fr,
                seeds=vehicle_seeds[[r for _, r in chunk]],
                duration_s=spec.duration_s,
                settle_s=settle_s,
                noise=spec.noise,
                seed=seed,
                calibration_sessions=calibration_sessions if c_idx == 0 else 0,
                loss=loss,
                n_realizations=n_r,
                config=cfg,
                params=params,
                telemetry=telemetry,
                esc_mode=spec.esc_mode,
            )
        )
    total = float(len(all_jobs))
    done = [0.0]

    def report(stage: str, units: float) -> None:
        done[0] += units
        if progress is not None:
            progress(stage, min(done[0] / total, 1.0))

    def fly(task: _ChunkTask) -> _Flown:
        seen = [0.0]
        n_task = PHYSICS_SHARE * len(task.jobs)

        def physics_progress(frac: float) -> None:
            report("physics", (frac - seen[0]) * n_task)
            seen[0] = frac

        flown = _fly(task, physics_progress)
        report("physics", (1.0 - seen[0]) * n_task)
        return flown

    def analysed(task: _ChunkTask, out: _ChunkOut) -> _ChunkOut:
        report("diagnosis", (1.0 - PHYSICS_SHARE) * len(task.jobs))
        return out

    results: list[_ChunkOut] = []
    if jobs <= 1 or len(tasks) == 1:
        for task in tasks:
            results.append(analysed(task, _analyse(task, fly(task))))
    else:
        # Every batch is flown here first, over the compiler's threads (one per core:
        # the vehicles are shared out evenly, whatever the batches' sizes), then the
        # workers analyse the batches, inheriting the records through the fork. A
        # worker flying its own batch had the physics of a batch's size: the batches
        # are sized for equal analysis, so the one without the calibration sessions
        # (650 against 1,050 vehicles at 17 x 100) left a core idle for seconds.
        # The records are the same bits either way (a vehicle's trajectory does not
        # depend on the batch it flies in, threaded or not). The workers run no
        # compiled parallel code (numba's OpenMP layer is not safe to use after a fork).
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        _FLOWN[:] = [fly(task) for task in tasks]
        try:
            ctx = mp.get_context("fork")
            with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
                futures = {pool.submit(_analyse_forked, task): task for task in tasks}
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        results.append(analysed(futures[fut], fut.result()))
        finally:
            _FLOWN.clear()
    results.sort(key=lambda o: o.index)

    c_decision = time.process_time()
    cal = results[0].calibration
    if cal is None:  # pragma: no cover - chunk 0 always calibrates
        raise RuntimeError("no calibration sessions")
    stats = [[session_statistics(f) for f in sessions] for sessions in cal]
    spread = pooled_spread(stats)
    made = [_make_baseline(sessions, cfg, spread) for sessions in cal]
    failures = {r: b for r, b in enumerate(made) if isinstance(b, str)}

    outcomes: dict[str, list[Outcome]] = {sc.name: [] for sc in scenarios}
    for task, out in zip(tasks, results, strict=True):
        for (s, r), feats in zip(task.jobs, out.features, strict=True):
            sc = scenarios[s]
            base_or_why = made[r]
            if isinstance(base_or_why, str):
                result = _no_baseline(feats, base_or_why, cfg)
                lockin_only = result
                centre: dict[str, float] = {}
            else:
                result = decide(feats, base_or_why, cfg)
                # The paper's method alone (lock-in scores and CM), for comparison.
                lockin_only = decide(feats, base_or_why, cfg_lockin)
                centre = dict(base_or_why.centre)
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
                    ds12=float(st.get("s12", math.nan) - centre.get("s12", math.nan)),
                    ds34=float(st.get("s34", math.nan) - centre.get("s34", math.nan)),
                    cm=_opt(result.cm),
                    steady_cm=_opt(steady) if isinstance(steady, float) else None,
                    speed_cm=_opt(speed) if isinstance(speed, float) else None,
                    iso=tuple(_opt(x) for x in d.get("isolation_deviation", [])),
                    steady_iso=tuple(_opt(x) for x in d.get("steady_isolation_deviation", [])),
                    fault_type=dict(d.get("fault_type", {})),
                    reason=result.reason,
                )
            )
    decision_cpu_s = time.process_time() - c_decision
    return CampaignResult(
        spec=spec,
        realizations=n_r,
        seed=seed,
        config=cfg,
        outcomes=outcomes,
        spread=spread,
        calibration_sessions=calibration_sessions,
        wall_s=time.perf_counter() - t_start,
        chain=results[0].chain,
        jobs=max(jobs, 1),
        loss=loss,
        baseline_failures=failures,
        plan=plan,
        timings_s={
            "physics_s": sum(o.physics_s for o in results),
            "analysis_s": sum(o.analysis_s for o in results),
            # CPU seconds summed over the workers (the decision: this process).
            **{
                f"{stage}_cpu_s": sum(o.cpu_s.get(stage, 0.0) for o in results)
                for stage in ("physics", "noise", "features")
            },
            "decision_cpu_s": decision_cpu_s,
        },
    )


def esc_rate_received_hz(spec: CampaignSpec, loss: float = 0.0) -> float:
    """Fresh samples per ESC per second the receiver gets [Hz] (model rate x (1 - loss))."""
    model = spec.telemetry_model
    rate = RECORD_RATE_HZ if model.esc_rate_hz is None else float(model.esc_rate_hz)
    return rate * (1.0 - loss)


def planned_excitation(
    spec: CampaignSpec,
    config: DiagnosisConfig,
    *,
    loss: float = 0.0,
    min_excitation_freq_hz: float = 2.0,
) -> ExcitationPlan | PlanRefusal:
    """The excitation the live gate would plan for this campaign's telemetry.

    The gate measures each ESC's rate of fresh samples and calls
    :func:`companion.diagnosis.plan_for_session`; here the rate is the
    telemetry model's, thinned by the link loss.
    """
    f_cfg = config.excitation_freq_hz
    rate = esc_rate_received_hz(spec, loss)
    return plan_for_session(
        [rate] * config.n_rotors,
        (min(min_excitation_freq_hz, f_cfg), f_cfg),
        config,
        preferred_hz=f_cfg,
        measure_s=spec.duration_s,
    )


def _refused_campaign(
    spec: CampaignSpec,
    n_r: int,
    seed: int,
    cfg: DiagnosisConfig,
    refusal: PlanRefusal,
    calibration_sessions: int,
    jobs: int,
    loss: float,
) -> CampaignResult:
    """Every session inconclusive with the plan's refusal, as the live gate ends it."""
    outcomes: dict[str, list[Outcome]] = {}
    result = DiagnosisResult.inconclusive(refusal.reason)
    nan = math.nan
    for sc in spec.scenarios:
        outcomes[sc.name] = [
            Outcome(
                scenario=sc.name,
                realization=r,
                verdict=result.verdict.label,
                rotors=(),
                correct=sc.expect.matches(result),
                correct_lockin_only=sc.expect.matches(result),
                windows_used=0,
                s12=nan,
                s34=nan,
                ds12=nan,
                ds34=nan,
                cm=None,
                steady_cm=None,
                speed_cm=None,
                iso=(),
                steady_iso=(),
                fault_type={},
                reason=refusal.reason,
            )
            for r in range(n_r)
        ]
    return CampaignResult(
        spec=spec,
        realizations=n_r,
        seed=seed,
        config=cfg,
        outcomes=outcomes,
        spread={},
        calibration_sessions=calibration_sessions,
        jobs=max(jobs, 1),
        loss=loss,
        plan=refusal,
    )
