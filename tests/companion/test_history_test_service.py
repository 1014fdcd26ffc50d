"""The history test end to end at the store / reports / service seam.

A vehicle's SQLite history gets 30 healthy sessions whose hover speed steps
up 2.5 % on all rotors at session 20 (the synthetic physics of
sitl_sim/campaign/synthetic_history.py); the next session, healthy on its own,
must come out of the service as a global change: RH_VERDICT 2 in
NAMED_VALUE_FLOAT, a NOTICE STATUSTEXT, ``verdict: "global"`` with the
history test in the MQTT payload, and the same in ``rotor-health history``.
"""

from __future__ import annotations

import asyncio
import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, cast

import numpy as np

from companion import session
from companion.adapters.history import HistoryStore, read_history
from companion.config import parse_config
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.environment_model import HistorySession, HistoryStatus
from companion.history_report import history_payload, render_history_text
from companion.reports import SEVERITY_NOTICE, SessionReport
from companion.service import RotorHealthService
from sitl_sim.campaign.synthetic_history import history

N_ROTORS = 4


def _features(s: HistorySession) -> dict[str, Any]:
    speed = math.exp(s.ln_speed)
    return {
        "version": 1,
        "mean_speed_rpm": [speed] * N_ROTORS,
        "summary": {"steady_cm": s.ln_p_w3, "cm_rpm": math.exp(s.ln_cm)},
        "ref_amplitude": 1.0,
    }


def _healthy() -> DiagnosisResult:
    return DiagnosisResult(Verdict.HEALTHY, s12=0.001, s34=-0.002, cm=0.001, windows_used=7)


def _stored(s: HistorySession, finished: datetime) -> SessionReport:
    return SessionReport(
        result=_healthy(),
        vehicle="sys1",
        started_utc=finished - timedelta(seconds=25),
        finished_utc=finished,
        baseline_present=True,
        bus_voltage_v=s.bus_voltage_v,
        esc_temperature_c=(s.temperature_c,) * N_ROTORS,
        features=_features(s),
        environment={
            "air_density_kg_m3": s.air_density_kg_m3,
            "air_pressure_pa": 98000.0,
            "air_temperature_c": s.temperature_c - 10.0,
            "density_source": "baro",
            "payload_kg": 0.0,
        },
    )


def _seed(state_dir: Path, *, step: float) -> tuple[list[HistorySession], datetime]:
    sessions = history(np.random.default_rng(11), 31, step_at=20, speed_step=step)
    t0 = datetime.now(UTC) - timedelta(days=40)
    with HistoryStore(state_dir) as store:
        for k, s in enumerate(sessions[:30]):
            store.record_session(_stored(s, t0 + timedelta(days=k)))
    return sessions, t0


class _Vehicle:
    def __init__(self) -> None:
        self.texts: list[tuple[int, str]] = []
        self.named: list[tuple[str, float]] = []

    def send_statustext(self, severity: int, text: str) -> int:
        self.texts.append((severity, text))
        return 1

    def send_named_float(self, name: str, value: float) -> bool:
        self.named.append((name, value))
        return True


class _Mqtt:
    def __init__(self) -> None:
        self.reports: list[dict[str, Any]] = []

    def publish_report(self, report: SessionReport) -> None:
        self.reports.append(json.loads(json.dumps(report.mqtt_payload(), allow_nan=False)))

    def publish_event(self, payload: Any) -> None:
        pass


def _metadata(s: HistorySession) -> session.SessionMetadata:
    return session.SessionMetadata(
        trigger=session.TriggerSource.AUTO,
        started_local_s=10.0,
        finished_local_s=35.0,
        started_vehicle_s=100.0,
        finished_vehicle_s=125.0,
        excitation_start_vehicle_s=101.0,
        measure_start_vehicle_s=103.0,
        measure_end_vehicle_s=123.0,
        bus_voltage_mean_v=s.bus_voltage_v,
        temperature_mean_c=(s.temperature_c,) * N_ROTORS,
        esc_samples=5000,
        actuator_samples=5000,
        offsets_sent=1250,
        restore_confirmed=True,
        final_state=session.SessionState.FINISHED,
        air_density_mean_kg_m3=s.air_density_kg_m3,
        air_density_source="baro",
    )


def _serve_one(tmp_path: Path, step: float) -> tuple[_Vehicle, _Mqtt, RotorHealthService]:
    sessions, _ = _seed(tmp_path, step=step)
    svc = RotorHealthService(parse_config(""))
    svc.vehicle_name = "sys1"
    vehicle, mqtt = _Vehicle(), _Mqtt()
    svc.vehicle = cast(Any, vehicle)
    svc.mqtt = cast(Any, mqtt)
    last = sessions[30]

    async def run() -> None:
        svc.history = await asyncio.to_thread(HistoryStore, tmp_path)
        try:
            rep = session.Report(
                result=_healthy(), metadata=_metadata(last), features=_features(last)
            )
            await svc._on_report(rep)
        finally:
            svc.history.close()

    asyncio.run(run())
    return vehicle, mqtt, svc


def test_a_step_on_all_rotors_reaches_named_value_float_statustext_and_mqtt(
    tmp_path: Path,
) -> None:
    vehicle, mqtt, svc = _serve_one(tmp_path, step=0.025)
    assert ("RH_VERDICT", 2.0) in vehicle.named
    severity, text = vehicle.texts[-1]
    assert severity == SEVERITY_NOTICE
    assert text.startswith("RH: global change: hover speed +")
    payload = mqtt.reports[-1]
    assert payload["verdict"] == "global" and payload["verdict_code"] == 2
    assert payload["session_verdict"] == "healthy"
    hist = payload["history"]
    assert hist["status"] == "global_change" and hist["indicator"] == "hover speed"
    assert 0.015 <= hist["change"] <= 0.035
    assert 1 <= hist["sessions_to_detect"] <= 5
    assert svc.latest is not None and svc.latest.verdict is Verdict.GLOBAL

    view = read_history(tmp_path)
    (veh,) = view.vehicles
    assert veh.history is not None and veh.history.status is HistoryStatus.GLOBAL_CHANGE
    assert "  history test: global_change: global change: hover speed +" in render_history_text(
        view
    )
    as_json = json.loads(json.dumps(history_payload(view), allow_nan=False))
    assert as_json["vehicles"][0]["history"]["indicator"] == "hover speed"
    assert all("history" not in s for s in as_json["vehicles"][0]["sessions"])
    # The stored verdict stays the session's own.
    assert {s["verdict"] for s in as_json["vehicles"][0]["sessions"]} == {"healthy"}


def test_a_steady_vehicle_stays_healthy(tmp_path: Path) -> None:
    vehicle, mqtt, _ = _serve_one(tmp_path, step=0.0)
    assert ("RH_VERDICT", 0.0) in vehicle.named
    assert mqtt.reports[-1]["verdict"] == "healthy"
    assert mqtt.reports[-1]["history"]["status"] == "in_control"


def test_a_localised_fault_stays_localised_under_a_global_change(tmp_path: Path) -> None:
    _, t0 = _seed(tmp_path, step=0.025)
    with HistoryStore(tmp_path) as store:
        test = store.history_test("sys1")
    assert test.flagged
    local = SessionReport(
        result=DiagnosisResult(Verdict.LOCALIZED, rotors=(3,), s12=0.2, s34=0.0, windows_used=7),
        vehicle="sys1",
        started_utc=t0,
        finished_utc=t0,
        history=test,
    )
    assert local.verdict is Verdict.LOCALIZED
    assert local.named_values()[0] == ("RH_VERDICT", 1.0)
    glob = SessionReport(
        result=DiagnosisResult(Verdict.GLOBAL, s12=0.0, s34=0.0, cm=0.05, windows_used=7),
        vehicle="sys1",
        started_utc=t0,
        finished_utc=t0,
        history=test,
    )
    assert "history: hover speed +" in glob.summary()
    assert "history   : global_change" in glob.render_text()
