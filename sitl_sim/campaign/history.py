"""Histories of many sessions per vehicle: the history test on the batch physics.

Each vehicle of a scenario flies ``sessions`` sessions in the one physics model
(:func:`sitl_sim.batch.run_hover_batch`), each in its own air (temperature and
pressure altitude drawn per session), with its own declared payload and battery
charge, through the campaign's noise preset and telemetry model, and is
analysed as the service analyses a session (:func:`companion.diagnosis.analyse_sessions`
by way of the campaign runner). The session features then go through the
service's history test (:func:`companion.environment_model.assess_history`)
exactly as the service's history would feed it, one vehicle at a time.

A scenario's faults start at ``onset_session`` (0-based) and grow linearly over
``ramp_sessions`` sessions (0: a step). What is measured per scenario:

* ``detected_fraction``: vehicles whose first alarm comes at or after the onset
  and within ``within_sessions`` sessions of it;
* ``median_delay_sessions``: median of (alarm session - onset) over those;
* ``false_alarms_per_session``: first alarms before the onset, per session
  monitored before it (for a healthy scenario, over the whole history).

Pure: no files, no clocks beyond the timing it reports.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from companion.diagnosis import DiagnosisConfig, PlanRefusal, SessionFeatures
from companion.environment_model import (
    HistoryAssessment,
    HistoryConfig,
    HistorySession,
    assess_history,
    cusum,
    standardised_residuals,
)
from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.campaign.runner import (
    RECORD_RATE_HZ,
    _features_all,
    _receive,
    planned_excitation,
)
from sitl_sim.campaign.scenarios import CampaignSpec, HistoryPlan, Scenario
from sitl_sim.params import DEFAULT_PARAMS, VehicleParams, air_density_kg_m3, isa_pressure_pa
from sitl_sim.telemetry import apply_noise

__all__ = ["HistoryPlan", "ScenarioHistory", "fault_scale", "run_history_campaign"]

#: Sessions a day apart (only their order matters to the test).
DAY_S = 86_400.0


def fault_scale(plan: HistoryPlan, session: int) -> float:
    """How much of the scenario's fault session ``session`` carries (0..1)."""
    if session < plan.onset_session:
        return 0.0
    if plan.ramp_sessions == 0:
        return 1.0
    return min(1.0, (session - plan.onset_session + 1) / plan.ramp_sessions)


@dataclass(frozen=True)
class ScenarioHistory:
    """One scenario's histories: per vehicle, the first alarm's session (or -1)."""

    name: str
    healthy: bool
    alarm_session: tuple[int, ...]
    indicator: tuple[str, ...]

    def summary(self, plan: HistoryPlan, within_sessions: int | None = None) -> dict[str, Any]:
        """``detected_fraction``, ``median_delay_sessions``, ``false_alarms_per_session``.

        ``within_sessions`` (default ``plan.within_sessions``): how soon after the
        onset an alarm counts as a detection.
        """
        within = plan.within_sessions if within_sessions is None else within_sessions
        n = len(self.alarm_session)
        onset = plan.sessions if self.healthy else plan.onset_session
        early = [a for a in self.alarm_session if 0 <= a < onset]
        # Sessions monitored before the onset (each vehicle until its first alarm).
        exposure = sum(a if 0 <= a < onset else onset for a in self.alarm_session)
        out: dict[str, Any] = {
            "name": self.name,
            "vehicles": n,
            "false_alarms": len(early),
            "false_alarms_per_session": len(early) / exposure if exposure else math.nan,
        }
        if not self.healthy:
            delays = [a - onset for a in self.alarm_session if a >= onset and a - onset < within]
            out["within_sessions"] = within
            out["detected_fraction"] = len(delays) / n if n else math.nan
            out["median_delay_sessions"] = float(np.median(delays)) if delays else math.nan
            late = [a - onset for a in self.alarm_session if a >= onset]
            out["detected_ever_fraction"] = len(late) / n if n else math.nan
        counts: dict[str, int] = {}
        for ind in self.indicator:
            if ind:
                counts[ind] = counts.get(ind, 0) + 1
        out["indicators"] = counts
        return out


def run_history_campaign(
    spec: CampaignSpec,
    plan: HistoryPlan,
    realizations: int,
    seed: int = 1,
    *,
    params: VehicleParams = DEFAULT_PARAMS,
    config: DiagnosisConfig | None = None,
    history_config: HistoryConfig | None = None,
    settle_s: float = 3.0,
    scenarios: Sequence[Scenario] | None = None,
    progress: Callable[[int, int], None] | None = None,
    trace_vehicles: int = 3,
) -> dict[str, Any]:
    """Fly ``realizations`` histories per scenario and run the history test on each.

    Every session of every vehicle of every scenario is one vehicle of one
    batch (one batch per session index), so the whole campaign makes
    ``plan.sessions`` calls of the batch physics. The vehicles' manufacturing
    spread is drawn once per vehicle (the same seed every session); the noise,
    the air and the payload are drawn per session.

    Returns
    -------
    dict
        ``plan``, per scenario its :meth:`ScenarioHistory.summary`, and the
        pooled healthy residual spread the test saw (``residual_std``).
    """
    # The diagnosis is told the ESCs' control mode, as the campaign runner tells it,
    # and the excitation is the one the live gate would plan for this telemetry.
    cfg = replace(config or DiagnosisConfig(), esc_mode=spec.esc_mode)
    excitation = planned_excitation(spec, cfg)
    if isinstance(excitation, PlanRefusal):
        raise ValueError(f"no excitation for this telemetry: {excitation.reason}")
    cfg = excitation.apply(cfg)
    scen = list(scenarios if scenarios is not None else spec.scenarios)
    n_r = int(realizations)
    n_v = len(scen) * n_r
    n_rot = params.n_rotors
    kt_full = np.ones((n_v, n_rot))
    fr_full = np.zeros((n_v, n_rot))
    for s, sc in enumerate(scen):
        kt, fr = sc.fault_arrays(n_rot, params)
        kt_full[s * n_r : (s + 1) * n_r] = kt
        fr_full[s * n_r : (s + 1) * n_r] = fr
    seeds = np.array([seed * 100_003 + r for r in range(n_r)] * len(scen), dtype=np.int64)
    model = spec.telemetry_model
    # A declared payload step: from a session drawn once per vehicle (1..sessions-1) on.
    step_kg = np.repeat([sc.payload_step_kg for sc in scen], n_r)
    step_at = np.random.default_rng([seed, 44]).integers(1, plan.sessions, n_v)
    sessions: list[list[HistorySession]] = [[] for _ in range(n_v)]
    t0 = time.perf_counter()
    for k in range(plan.sessions):
        env = np.random.default_rng([seed, 41, k])
        # Normal draws truncated at 3 sigma: a hot day at a high field together
        # beyond that asks more thrust than the altitude loop can trim
        # (THRUST_DEMAND_RANGE), which no operator would fly a diagnosis in.
        z_t = np.clip(env.standard_normal(n_v), -3.0, 3.0)
        z_a = np.clip(env.standard_normal(n_v), -3.0, 3.0)
        temp = plan.temperature_c_mean + plan.temperature_c_std * z_t
        alt = plan.baro_alt_m_mean + plan.baro_alt_m_std * z_a
        payload = np.where(k >= step_at, step_kg, 0.0)
        if plan.payload_kg_max:
            payload = payload + env.uniform(0.0, plan.payload_kg_max, n_v)
        if plan.payload_kg_std:
            payload = payload + plan.payload_kg_std * np.abs(
                np.clip(env.standard_normal(n_v), -3.0, 3.0)
            )
        soc = env.uniform(plan.soc_min, 1.0, n_v)
        r = fault_scale(plan, k)
        bspec = BatchSpec(
            kt_scale=1.0 - (1.0 - kt_full) * r,
            friction_nms_rad=fr_full * r,
            seeds=seeds,
            duration_s=spec.duration_s,
            settle_s=settle_s,
            excitation_freq_hz=cfg.excitation_freq_hz,
            sample_rate_hz=RECORD_RATE_HZ,
            esc_mode=spec.esc_mode,
            temperature_c=temp,
            baro_alt_m=alt,
            payload_kg=payload,
            soc=soc,
        )
        clean = run_hover_batch(bspec, params)
        noisy = apply_noise(clean, spec.noise, np.random.default_rng([seed, 42, k]))
        rx = _receive(noisy, clean, model, np.random.default_rng([seed, 43, k]))
        feats: list[SessionFeatures] = _features_all(rx, cfg)
        # What the barometer tells the service (SCALED_PRESSURE): the physics' own air.
        rho = air_density_kg_m3(isa_pressure_pa(alt), temp)
        for v, f in enumerate(feats):
            sessions[v].append(
                HistorySession.from_features(
                    k * DAY_S,
                    f.to_dict(),
                    air_density_kg_m3=float(rho[v]),
                    payload_kg=float(payload[v]),
                    bus_voltage_v=f.mean_bus_voltage_v,
                    temperature_c=(
                        math.nan if f.mean_temperature_c is None else f.mean_temperature_c
                    ),
                )
            )
        if progress is not None:
            progress(k + 1, plan.sessions)
    flown_s = time.perf_counter() - t0
    results = []
    traces: list[dict[str, Any]] = []
    for s, sc in enumerate(scen):
        alarms: list[int] = []
        inds: list[str] = []
        for v in range(s * n_r, (s + 1) * n_r):
            test = assess_history(sessions[v], history_config)
            if v - s * n_r < trace_vehicles:
                traces.append(_trace(sc.name, v - s * n_r, sessions[v], test, history_config))
            if test.flagged and test.alarm_time_s is not None:
                alarms.append(round(test.alarm_time_s / DAY_S))
                inds.append(test.indicator or "")
            else:
                alarms.append(-1)
                inds.append("")
        results.append(ScenarioHistory(sc.name, sc.is_healthy, tuple(alarms), tuple(inds)))
    summaries = []
    for sc, res in zip(scen, results, strict=True):
        row = res.summary(plan, sc.expect.within_sessions)
        row["expect"] = sc.expect.to_dict()
        if sc.payload_step_kg:
            row["payload_step_kg"] = sc.payload_step_kg
        summaries.append(row)
    return {
        "plan": plan.__dict__,
        "realizations": n_r,
        "seed": seed,
        "noise": spec.noise,
        "duration_s": spec.duration_s,
        "telemetry": model.describe(),
        "esc_mode": spec.esc_mode,
        "excitation_freq_hz": cfg.excitation_freq_hz,
        "wall_s": round(time.perf_counter() - t0, 1),
        "flown_s": round(flown_s, 1),
        "scenarios": summaries,
        "traces": traces,
    }


def _trace(
    name: str,
    vehicle: int,
    sessions: Sequence[HistorySession],
    test: HistoryAssessment,
    config: HistoryConfig | None,
) -> dict[str, Any]:
    """One vehicle's indicators over its sessions, for the figure (JSON-ready)."""
    cfg = config or HistoryConfig()
    out: dict[str, Any] = {
        "scenario": name,
        "vehicle": vehicle,
        "alarm_session": round(test.alarm_time_s / DAY_S) if test.flagged else None,
        "onset_estimate_session": round(test.onset_time_s / DAY_S) if test.flagged else None,
        "indicator": test.indicator or None,
        "threshold_h": cfg.threshold_h,
        "indicators": {},
    }
    for m in cfg.indicators:
        tr = standardised_residuals(sessions, m, cfg)
        run = cusum(tr.z, cfg.k_sigma, cfg.threshold_h)
        out["indicators"][m.label] = {
            "session": [round(sessions[i].time_s / DAY_S) for i in tr.index],
            "residual_pct": [_pct(x) for x in tr.residual],
            "cusum": [float(max(u, lo)) for u, lo in zip(run.upper, run.lower, strict=True)],
        }
    return out


def _pct(x: float) -> float | None:
    return round(100.0 * float(x), 4) if math.isfinite(x) else None
