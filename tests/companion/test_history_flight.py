"""The history test in flight: friction on every rotor, found across sessions (issue 12).

The real emulator (``quad-sitl run --speedup``), the real ``rotor-health run``
service as a process, real UDP through the harness relay, a real MQTT broker.
The vehicle is calibrated (two sessions, as the other flight tests do), then
flown over many short sessions triggered from the ground station, ONE session
per flight: before each, the emulator is restarted under the running service
(a battery swap and a reboot, as ``benchmarks/bench_soak.py`` does; the
service must detect the reboot and ask for its streams again), given a fresh
battery charge ``SIM_BATT_SOC`` ~ U(0.75, 1) and the day's weather
(``SIM_TEMP_C`` ~ N(15, 1), ``SIM_BARO_ALT_M`` ~ N(200, 30)) from a seeded
generator, and takes off with cold motors. That is what the history test is
designed for (docs/DIAGNOSIS.md, "Changes that hit every rotor: the history
test": sessions days apart, each on its own battery): flown back to back in one
flight instead, the ESC temperature climbs and the battery sags with the
session order, collinear with a step, and the fitted voltage and temperature
slopes explain the step away.

Healthy flights first (:data:`HEALTHY`, the history test monitoring the last
ones: its MQTT ``history`` says ``in_control``), then friction of 5 % of the
hover torque on all four rotors (``SIM_M<n>_FRIC``, set again after every
reboot: a restart resets the parameters) until a session is reported as a
global change: NAMED_VALUE_FLOAT ``RH_VERDICT`` 2, a NOTICE STATUSTEXT ``RH:
global change: ...`` and the MQTT ``verdict: "global"`` with its ``history``.

The emulator runs ``--noise paper`` (white noise), not ``realistic``: the
realistic preset's slow telemetry drift has a 100 s correlation time, so
sessions flown a minute apart share it, unlike real sessions days apart, and
the history test assumes independent sessions (its recursive residuals are
N(0, 1) only then).
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from companion.adapters.history import HistoryStore
from companion.environment_model import INDICATORS, HistoryConfig, standardised_residuals
from companion.reports import SEVERITY_NOTICE
from harness.flight import RelayFlight, ServiceProc, Verdicts, run_companion
from harness.mqtt_tap import MqttTap
from rotorlink.dialect import COMPANION_COMPONENT_ID
from sitl_sim.params import friction_for_fraction
from tests.conftest import MqttBroker

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(2400)]

#: Short sessions (10 s of excitation instead of 20), for the baseline and the service
#: alike: the baseline's spreads are then those of the sessions it judges.
SESSION_TOML = "[session]\nmeasure_s = 20.0\n"
REPORT = "fleet/sys1/rotor_health"
#: Healthy service sessions (flights) before the fault: the history test monitors from
#: the 7th session of its history, the baseline's two included, so the last 4 of these
#: are monitored, and the reference holds 10 sessions when the fault comes.
HEALTHY = 8
#: Monitored healthy sessions (history ``in_control``) required before the fault.
MONITORED_HEALTHY = 2
#: Sessions with friction on all rotors at most before the test gives up. Measured
#: on this emulator: the alarm (by P/w^3) came after 4, 4, 6, 5, 5 and (with the
#: interval-mean reports) 5 faulty flights; the flight-to-flight scatter of the live
#: AC/DC ratio (0.6 % with mean reports, 0.9-1.7 % with point samples, against
#: 0.36-0.5 % in the batch histories) keeps that indicator from catching it first.
MAX_FAULTY = 10
#: Wall seconds one session may take on a loaded machine (about 10 s when idle).
SESSION_TIMEOUT_S = 240.0
#: Wall seconds for the service to notice a reboot (its log says so).
REBOOT_DETECT_S = 60.0
FRICTION = friction_for_fraction(0.05)
#: Seeds the flights' battery charge and weather.
WEATHER_SEED = 12
LOG_REBOOT = "vehicle reboot detected"


@dataclass
class Flown:
    """One service session as the ground station and the broker saw it."""

    gcs: Verdicts
    report: dict[str, Any]
    statustexts: list[Any]
    flight: dict[str, float] = field(default_factory=dict)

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
        air = " ".join(f"{k.removeprefix('SIM_')} {v:g}" for k, v in self.flight.items())
        return (
            f"RH_VERDICT {self.gcs.verdict} verdict {self.report['verdict']} "
            f"(session {self.report['session_verdict']}), history {h.get('status')} "
            f"[{cusum}] ({air}) | {self.gcs.text!r}"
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


def _session_quality(state_dir: Path) -> str:
    """Every stored session's measurement quality, oldest first (diagnostics): windows
    used of the total, rejected windows by reason, the excitation frequency analysed,
    the slowest ESC rate, the validity notes and the excitation record. A session that
    stands out in the indicators' z traces is explained (or not) here."""
    with HistoryStore(state_dir) as store:
        records = list(reversed(store.sessions("sys1")))
    lines = ["  id verdict       windows  f_exc_hz  esc_hz_min  V_bus  T_esc  rejected / notes"]
    for r in records:
        f = r.features or {}
        rates = [x for x in f.get("esc_rate_hz") or () if isinstance(x, (int, float))]
        lines.append(
            f"{r.id:4d} {r.verdict.name.lower():12s} "
            f"{r.windows_used:3d}/{f.get('windows_total', 0):<3d} "
            f"{f.get('excitation_freq_hz') or math.nan:9.3f} {min(rates, default=math.nan):10.1f} "
            f"{r.bus_voltage_v:6.2f} {r.temperature_c:6.2f}  "
            f"{f.get('invalid_reasons') or {}} {list(f.get('notes') or ())} "
            f"{list(f.get('channel_reasons') or ())} {r.reason or ''} {dict(r.excitation)}"
        )
    return "\n".join(lines)


def _warnings(log: str) -> str:
    """The service log's warnings and errors (diagnostics: stalls, late samples)."""
    keep = [ln for ln in log.splitlines() if " WARNING " in ln or " ERROR " in ln]
    return "\n".join(keep[-60:])


def _reports(tap: MqttTap) -> list[dict[str, Any]]:
    out = [json.loads(p) for p in tap.of(REPORT)]
    return [r for r in out if isinstance(r, dict) and r.get("started")]


def _new_flight(
    flight: RelayFlight, svc: ServiceProc | None, rng: random.Random, *, faulty: bool
) -> dict[str, float]:
    """A fresh battery and the day's weather, then take off; with ``svc``, the vehicle is
    rebooted under the service first and the service must notice before the session.

    The parameters go in on the ground, after the (re)boot: a restart resets them all,
    the friction included. Values are rounded to what a float32 PARAM_VALUE echoes.
    """
    reboots = svc.log().count(LOG_REBOOT) if svc is not None else 0
    if svc is not None:
        flight.restart_emulator(fly=False)
    params = {
        "SIM_BATT_SOC": round(rng.uniform(0.75, 1.0), 3),
        "SIM_TEMP_C": round(min(18.0, max(12.0, rng.gauss(15.0, 1.0))), 1),
        "SIM_BARO_ALT_M": float(round(min(300.0, max(100.0, rng.gauss(200.0, 30.0))))),
    }
    if faulty:
        params.update({f"SIM_M{m}_FRIC": FRICTION for m in range(1, 5)})
    for name, value in params.items():
        flight.set_param(name, value)
    flight.take_off()
    if svc is not None:
        # As the soak rides a battery swap: the service's link sees the new vehicle's
        # clock start again and re-requests its streams; wait for its word on that.
        end = time.monotonic() + REBOOT_DETECT_S
        while svc.log().count(LOG_REBOOT) <= reboots:
            assert time.monotonic() < end, f"reboot not detected:\n{svc.log()[-3000:]}"
            assert svc.proc.poll() is None, svc.log()[-3000:]
            flight.gcs.pump(0.5)
    # Climb to the take-off altitude and settle before the session.
    end = time.monotonic() + 60.0
    while True:
        pos = flight.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=len(flight.gcs.log))
        if -pos.z > 4.5 and abs(pos.vz) < 0.2:
            break
        assert time.monotonic() < end, f"no hover at 5 m: z {pos.z:.2f} vz {pos.vz:.2f}"
    # A random wait: the emulator's noise is seeded (the same vehicle every boot), and
    # each session must see its own draws of it, not those of the same seconds after boot.
    flight.gcs.pump(rng.uniform(0.5, 3.0))
    return {k: v for k, v in params.items() if not k.endswith("_FRIC")}


def _fly_one(svc: ServiceProc, tap: MqttTap, conditions: dict[str, float]) -> Flown:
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
    return Flown(verdict, report, texts, conditions)


def test_friction_on_all_rotors_over_many_sessions_is_a_global_change(
    tmp_path: Path, mqtt_broker: MqttBroker
) -> None:
    t0 = time.monotonic()
    cfg = tmp_path / "session.toml"
    cfg.write_text(SESSION_TOML)
    rng = random.Random(WEATHER_SEED)
    flight = RelayFlight(tmp_path, seed=3, noise="paper")
    healthy: list[Flown] = []
    faulty: list[Flown] = []
    try:
        flight.start_emulator()
        _new_flight(flight, None, rng, faulty=False)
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
                # The service must know the vehicle before the first reboot, or that
                # reboot is only its first sight of one.
                end = time.monotonic() + REBOOT_DETECT_S
                while "rotor_health.service: vehicle detected" not in svc.log():
                    assert time.monotonic() < end, svc.log()[-3000:]
                    flight.gcs.pump(0.5)
                while len(healthy) < HEALTHY:
                    conditions = _new_flight(flight, svc, rng, faulty=False)
                    healthy.append(_fly_one(svc, tap, conditions))
                    print(f"healthy {len(healthy)}: {healthy[-1].line()}", flush=True)
                    if healthy[-1].history.get("status") == "global_change":
                        break
                while len(faulty) < MAX_FAULTY and healthy[-1].report["verdict"] != "global":
                    conditions = _new_flight(flight, svc, rng, faulty=True)
                    faulty.append(_fly_one(svc, tap, conditions))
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
    quality = _session_quality(flight.state_dir)
    print(table)
    print(quality)
    seen = "\n".join(
        [f"healthy {k + 1}: {f.line()}" for k, f in enumerate(healthy)]
        + [f"faulty {k + 1}: {f.line()}" for k, f in enumerate(faulty)]
        + [table, quality, "service warnings:", _warnings(log)]
    )

    # Healthy: no global change, and the history test did monitor them.
    assert all(f.gcs.verdict != 2 for f in healthy), seen
    assert all(f.report["verdict"] != "global" for f in healthy), seen
    assert all(f.history.get("status") != "global_change" for f in healthy), seen
    monitored = sum(f.history.get("status") == "in_control" for f in healthy)
    assert monitored >= MONITORED_HEALTHY, seen

    # Friction on all rotors: a global change within MAX_FAULTY sessions.
    assert faulty and faulty[-1].report["verdict"] == "global", (
        f"no global change after {len(faulty)} sessions with friction on all rotors:\n"
        f"{seen}\n{faulty[-1].history.get('explanation') if faulty else ''}"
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
    # same way; only its range is asserted.
    assert 1 <= hist["sessions_to_detect"] <= len(healthy) + len(faulty), hist
    assert alarm.gcs.severity == SEVERITY_NOTICE
    assert alarm.gcs.text.startswith("RH: global change: "), alarm.gcs.text
    assert any(
        m.severity == SEVERITY_NOTICE and m.text.startswith("RH: global change: ")
        for m in alarm.statustexts
    )
    assert "Traceback" not in log
