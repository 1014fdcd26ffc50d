"""The history test in flight: friction on every rotor, found across sessions (issue 12).

The real emulator (``quad-sitl run --speedup``), the real ``rotor-health run``
service as a process, real UDP through the harness relay, a real MQTT broker.
The vehicle is calibrated (two sessions, as the other flight tests do), then
flown over many short sessions triggered from the ground station one after
another: healthy ones until the history test monitors (its MQTT ``history``
says ``in_control``), then friction of 5 % of the hover torque on all four
rotors (``SIM_M<n>_FRIC``) until a session is reported as a global change:
NAMED_VALUE_FLOAT ``RH_VERDICT`` 2, a NOTICE STATUSTEXT ``RH: global change:
...`` and the MQTT ``verdict: "global"`` with its ``history``.

The emulator runs ``--noise paper`` (white noise), not ``realistic``: the
realistic preset's slow telemetry drift has a 100 s correlation time, so
sessions flown back to back a minute apart share it, unlike real sessions
days apart, and the history test assumes independent sessions (its
recursive residuals are N(0, 1) only then; docs/DIAGNOSIS.md, "Changes that
hit every rotor: the history test").
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from companion.environment_model import INDICATORS, HistoryConfig, standardised_residuals
from companion.history import HistoryStore
from companion.mavlink.dialect import COMPANION_COMPONENT_ID
from companion.reports import SEVERITY_NOTICE
from sitl_sim.params import friction_for_fraction
from tests.conftest import MqttBroker
from tests.harness.flight import RelayFlight, ServiceProc, Verdicts, run_companion
from tests.harness.mqtt_tap import MqttTap

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(2400)]

#: Simulated seconds per wall second: what the other flight tests use on a loaded
#: 2-core machine (tests/reliability/conftest.py says why not 3).
SPEEDUP = 2.0
#: Short sessions (10 s of excitation instead of 20), for the baseline and the service
#: alike: the baseline's spreads are then those of the sessions it judges.
SESSION_TOML = "[session]\nduration_s = 20.0\n"
REPORT = "fleet/sys1/rotor_health"
#: Healthy sessions flown by the service at most (the history test monitors from the
#: 7th session of the history, the baseline's two included).
MAX_HEALTHY = 14
#: Monitored healthy sessions (history ``in_control``) before the fault.
MONITORED_HEALTHY = 2
#: Sessions with friction on all rotors at most before the test gives up.
MAX_FAULTY = 6
#: Wall seconds one session may take on a loaded machine (about 10 s when idle).
SESSION_TIMEOUT_S = 240.0
FRICTION = friction_for_fraction(0.05)
VERDICT_NAMES = {0: "healthy", 1: "localized", 2: "global", 3: "inconclusive", 4: "aborted"}


@dataclass
class Flown:
    """One service session as the ground station and the broker saw it."""

    gcs: Verdicts
    report: dict[str, Any]
    statustexts: list[Any]

    @property
    def history(self) -> dict[str, Any]:
        h = self.report.get("history")
        return h if isinstance(h, dict) else {}

    def line(self) -> str:
        h = self.history
        cusum = ", ".join(
            f"{s.get('label')} {max(s.get('upper', 0.0), s.get('lower', 0.0)):.1f}"
            for s in h.get("indicators", ())
        )
        return (
            f"RH_VERDICT {self.gcs.verdict} verdict {self.report['verdict']} "
            f"(session {self.report['session_verdict']}), history {h.get('status')} "
            f"[{cusum}] | {self.gcs.text!r}"
        )


def _indicators(state_dir: Path) -> str:
    """The history test's sessions as the store holds them, one line each (diagnostics)."""
    with HistoryStore(state_dir) as store:
        sessions = store.history_sessions("sys1")
    lines = ["  #  speed_rpm  ln(P/w^3)  ln(CM)  ln(AC/DC)  V_bus  T_esc"]
    for k, s in enumerate(sessions):
        lines.append(
            f"{k:3d} {math.exp(s.ln_speed):9.1f} {s.ln_p_w3:+10.4f} {s.ln_cm:+7.4f} "
            f"{s.ln_current_ac_dc:+10.4f} {s.bus_voltage_v:6.2f} {s.temperature_c:6.2f}"
        )
    cfg = HistoryConfig()
    for model in INDICATORS:
        trace = standardised_residuals(sessions, model, cfg)
        z = " ".join(f"{v:+.2f}" for v in trace.z)
        sigma = " ".join(f"{v:.4f}" for v in trace.sigma)
        lines.append(f"{model.label}: free {trace.free}\n  z {z}\n  sigma {sigma}")
    return "\n".join(lines)


def _reports(tap: MqttTap) -> list[dict[str, Any]]:
    out = [json.loads(p) for p in tap.of(REPORT)]
    return [r for r in out if isinstance(r, dict) and r.get("started")]


def _fly_one(svc: ServiceProc, tap: MqttTap) -> Flown:
    """Trigger one session; its GCS verdict and its MQTT report."""
    gcs = svc.flight.gcs
    seen = {r.get("session_id") for r in _reports(tap)}
    mark = len(gcs.log)
    assert svc.trigger(60.0) == 0, svc.log()[-3000:]
    verdict = svc.wait_verdict(SESSION_TIMEOUT_S, since=mark)
    tap.wait_for(
        lambda: any(r.get("session_id") not in seen for r in _reports(tap)),
        60.0,
        "the session's MQTT report",
    )
    (report,) = [r for r in _reports(tap) if r.get("session_id") not in seen]
    texts = [
        m
        for m in gcs.log[mark:]
        if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == COMPANION_COMPONENT_ID
    ]
    # The ground station's log holds every telemetry message of the flight: keep only
    # this session's tail (each session takes its own mark).
    del gcs.log[:mark]
    del gcs.wall[:mark]
    return Flown(verdict, report, texts)


def test_friction_on_all_rotors_over_many_sessions_is_a_global_change(
    tmp_path: Path, mqtt_broker: MqttBroker
) -> None:
    t0 = time.monotonic()
    cfg = tmp_path / "session.toml"
    cfg.write_text(SESSION_TOML)
    flight = RelayFlight(tmp_path, speedup=SPEEDUP, seed=3, noise="paper")
    try:
        flight.start_emulator()
        flight.take_off()
        cal = run_companion(
            flight.gcs,
            "calibrate", "--connect", flight.connect_url(), "--config", str(cfg),
            "--state-dir", str(flight.state_dir), "--sessions", "2", "--json",
            "--timeout", "60",
            timeout_s=600.0,
        )  # fmt: skip
        assert cal.rc == 0, cal.stderr[-3000:]
        with MqttTap(mqtt_broker.host, mqtt_broker.port, "fleet/#") as tap:
            svc = ServiceProc(flight, "--config", str(cfg), "--mqtt", mqtt_broker.url)
            try:
                healthy: list[Flown] = []
                while len(healthy) < MAX_HEALTHY:
                    healthy.append(_fly_one(svc, tap))
                    print(f"healthy {len(healthy)}: {healthy[-1].line()}", flush=True)
                    statuses = [f.history.get("status") for f in healthy]
                    if "global_change" in statuses or statuses.count("in_control") >= (
                        MONITORED_HEALTHY
                    ):
                        break
                for m in range(1, 5):
                    flight.set_param(f"SIM_M{m}_FRIC", FRICTION)
                faulty: list[Flown] = []
                while len(faulty) < MAX_FAULTY:
                    faulty.append(_fly_one(svc, tap))
                    print(f"faulty {len(faulty)}: {faulty[-1].line()}", flush=True)
                    if faulty[-1].report["verdict"] == "global":
                        break
            finally:
                assert svc.stop() == 0
        log = svc.log()
    finally:
        flight.close()
    wall_s = time.monotonic() - t0
    table = _indicators(flight.state_dir)
    print(table)
    seen = "\n".join(
        [f"healthy {k + 1}: {f.line()}" for k, f in enumerate(healthy)]
        + [f"faulty {k + 1}: {f.line()}" for k, f in enumerate(faulty)]
    )

    # Healthy: no global change, and the history test did monitor them.
    assert all(f.gcs.verdict != 2 for f in healthy), seen
    assert all(f.report["verdict"] != "global" for f in healthy), seen
    assert all(f.history.get("status") != "global_change" for f in healthy), seen
    assert sum(f.history.get("status") == "in_control" for f in healthy) >= MONITORED_HEALTHY

    # Friction on all rotors: a global change within MAX_FAULTY sessions.
    assert faulty[-1].report["verdict"] == "global", (
        f"no global change after {len(faulty)} sessions with friction on all rotors:\n"
        f"{seen}\n{table}\n{faulty[-1].history.get('explanation')}"
    )

    # The all-rotor friction is never blamed on a rotor, session by session.
    singles = [f.report["session_verdict"] for f in faulty]
    print("single-session verdicts under friction on all rotors:", singles)
    assert "localized" not in singles, seen
    assert all(f.gcs.verdict != 1 for f in faulty), seen

    alarm = faulty[-1]
    hist = alarm.history
    print(
        f"global change after {len(faulty)} faulty session(s) ({len(healthy)} healthy before): "
        f"indicator {hist.get('indicator')!r}, change {hist.get('change'):+.4f}, "
        f"sessions_to_detect {hist.get('sessions_to_detect')}, wall {wall_s:.0f} s"
    )
    print(f"  {hist.get('explanation')}")
    assert alarm.gcs.verdict == 2  # RH_VERDICT NAMED_VALUE_FLOAT at the ground station
    assert alarm.report["verdict"] == "global" and alarm.report["verdict_code"] == 2
    assert alarm.report["session_verdict"] == "healthy"
    assert alarm.report["rotors"] == []
    assert hist["status"] == "global_change"
    assert hist["indicator"] in {"hover speed", "P/w^3", "lock-in CM", "current AC/DC"}
    assert isinstance(hist["change"], float)
    # Friction's sign per indicator (docs/DIAGNOSIS.md): the lock-in current amplitude
    # over the mean current falls (the mean current carries the friction torque), and
    # the steady power over w^3 rises. The other two are not asserted.
    if hist["indicator"] == "current AC/DC":
        assert hist["change"] < 0.0, hist
    if hist["indicator"] == "P/w^3":
        assert hist["change"] > 0.0, hist
    # sessions_to_detect counts from the CUSUM's estimated change point, which may sit a
    # session or two before the fault when the last healthy sessions happened to lean the
    # same way (seen: 6 for 4 faulty sessions); only its range is asserted.
    assert 1 <= hist["sessions_to_detect"] <= len(healthy) + len(faulty), hist
    assert alarm.gcs.severity == SEVERITY_NOTICE
    assert alarm.gcs.text.startswith("RH: global change: "), alarm.gcs.text
    assert any(
        m.severity == SEVERITY_NOTICE and m.text.startswith("RH: global change: ")
        for m in alarm.statustexts
    )
    assert "Traceback" not in log
