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

from companion.diagnosis import DiagnosisConfig, SessionFeatures
from companion.environment_model import HistoryConfig, HistorySession, assess_history
from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.campaign.runner import RECORD_RATE_HZ, _features_all, _receive
from sitl_sim.campaign.scenarios import CampaignSpec, Scenario
from sitl_sim.params import DEFAULT_PARAMS, VehicleParams, air_density_kg_m3, isa_pressure_pa
from sitl_sim.telemetry import apply_noise

__all__ = ["HistoryPlan", "ScenarioHistory", "fault_scale", "run_history_campaign"]

#: Sessions a day apart (only their order matters to the test).
DAY_S = 86_400.0


@dataclass(frozen=True)
class HistoryPlan:
    """How the histories are drawn.

    Attributes
    ----------
    sessions
        Sessions per vehicle.
    onset_session
        First session (0-based) with the scenario's faults.
    ramp_sessions
        Sessions over which the faults grow to full size (0: a step).
    temperature_c_mean, temperature_c_std
        Air temperature per session [degC]: normal, truncated at 3 sigma.
    baro_alt_m_mean, baro_alt_m_std
        Pressure altitude per session [m]: normal, truncated at 3 sigma.
    payload_kg_max
        Declared payload per session [kg]: uniform on ``[0, payload_kg_max]``
        (declared, so the history test expects its hover-speed shift).
    soc_min
        Battery charge at the start of each session: uniform on ``[soc_min, 1]``.
    within_sessions
        A detection counts when it comes within this many sessions of the onset.
    """

    sessions: int = 40
    onset_session: int = 20
    ramp_sessions: int = 0
    temperature_c_mean: float = 15.0
    temperature_c_std: float = 8.0
    baro_alt_m_mean: float = 200.0
    baro_alt_m_std: float = 300.0
    payload_kg_max: float = 0.0
    soc_min: float = 0.7
    within_sessions: int = 5

    def __post_init__(self) -> None:
        if self.sessions < 2:
            raise ValueError("sessions must be >= 2")
        if not 0 <= self.onset_session <= self.sessions:
            raise ValueError("onset_session must be within 0..sessions")
        if self.ramp_sessions < 0 or self.within_sessions < 1:
            raise ValueError("ramp_sessions must be >= 0 and within_sessions >= 1")
        if not 0.0 <= self.soc_min <= 1.0 or self.payload_kg_max < 0.0:
            raise ValueError("soc_min must be in 0..1 and payload_kg_max >= 0")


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

    def summary(self, plan: HistoryPlan) -> dict[str, Any]:
        """``detected_fraction``, ``median_delay_sessions``, ``false_alarms_per_session``."""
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
            delays = [
                a - onset
                for a in self.alarm_session
                if a >= onset and a - onset < plan.within_sessions
            ]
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
    # The diagnosis is told the ESCs' control mode, as the campaign runner tells it.
    cfg = replace(config or DiagnosisConfig(), esc_mode=spec.esc_mode)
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
        payload = env.uniform(0.0, plan.payload_kg_max, n_v) if plan.payload_kg_max else None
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
                    payload_kg=0.0 if payload is None else float(payload[v]),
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
    for s, sc in enumerate(scen):
        alarms: list[int] = []
        inds: list[str] = []
        for v in range(s * n_r, (s + 1) * n_r):
            test = assess_history(sessions[v], history_config)
            if test.flagged and test.alarm_time_s is not None:
                alarms.append(round(test.alarm_time_s / DAY_S))
                inds.append(test.indicator or "")
            else:
                alarms.append(-1)
                inds.append("")
        results.append(ScenarioHistory(sc.name, sc.is_healthy, tuple(alarms), tuple(inds)))
    return {
        "plan": plan.__dict__,
        "realizations": n_r,
        "seed": seed,
        "noise": spec.noise,
        "duration_s": spec.duration_s,
        "telemetry": model.describe(),
        "esc_mode": spec.esc_mode,
        "wall_s": round(time.perf_counter() - t0, 1),
        "flown_s": round(flown_s, 1),
        "scenarios": [r.summary(plan) for r in results],
    }
