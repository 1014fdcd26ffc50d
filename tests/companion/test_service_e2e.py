"""End to end: the real emulator, the real ``rotor-health`` CLI, real UDP, a real broker.

One emulator flies for the whole module (module-scoped fixture): a pymavlink
ground station arms it, takes it off and injects faults through the parameter
protocol; ``rotor-health calibrate`` and ``rotor-health diagnose`` run as
subprocesses exactly as an operator would run them.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from harness.flight import FLIGHT_SPEEDUP, companion_cmd, run_companion, set_param
from harness.mavclient import REPO, MavClient, free_udp_port
from rotorlink.dialect import COMPANION_COMPONENT_ID, MODE_DIAG_HOVER, MODE_POSHOLD, mavlink
from sitl_sim.params import friction_for_fraction

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

SPEEDUP = FLIGHT_SPEEDUP
#: These tests prove the plumbing end to end (real UDP, real CLI, real routing) with
#: verdicts that come out of the model. Detection rates at the ``realistic`` preset
#: are measured by the Monte Carlo campaign (sitl_sim.campaign), not asserted here:
#: at 20 s sessions a single run there is a draw, and a test must not be a draw.
NOISE = "paper"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


@dataclass
class Flight:
    proc: subprocess.Popen[bytes]
    gcs: MavClient
    comp_port: int
    state_dir: Path
    log_path: Path

    def set_param(self, name: str, value: float) -> None:
        set_param(self.gcs, name, value)


def _run_companion(flight: Flight, *args: str, timeout_s: float = 150.0) -> tuple[int, str, str]:
    """Run the CLI while the ground station keeps listening; return (rc, stdout, stderr)."""
    run = run_companion(flight.gcs, *args, timeout_s=timeout_s)
    return run.rc, run.stdout, run.stderr


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    tmp = tmp_path_factory.mktemp("e2e")
    gcs = MavClient()
    comp_port = free_udp_port()
    log_path = tmp / "emulator.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable, "-m", "sitl_sim", "run",
                "--out", f"udp:127.0.0.1:{gcs.port}",
                "--out", f"udp:127.0.0.1:{comp_port}",
                "--speedup", str(SPEEDUP), "--seed", "3", "--noise", NOISE,
            ],
            cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=log,
        )  # fmt: skip
    try:
        gcs.wait_for(
            "HEARTBEAT", 20.0, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert (
            gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
            == mavlink.MAV_RESULT_ACCEPTED
        )
        gcs.wait_for("EXTENDED_SYS_STATE", 30.0, lambda m: m.landed_state == 2)
        f = Flight(proc, gcs, comp_port, tmp / "state", log_path)
        rc, _out, err = _run_companion(
            f, "calibrate", "--connect", f"udpin:127.0.0.1:{comp_port}",
            "--state-dir", str(f.state_dir), "--sessions", "2", "--json",
        )  # fmt: skip
        assert rc == 0, err[-2000:]
        yield f
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        gcs.close()


def _diagnose(flight: Flight, *extra: str) -> tuple[int, dict[str, Any], str]:
    rc, out, err = _run_companion(
        flight, "diagnose", "--connect", f"udpin:127.0.0.1:{flight.comp_port}",
        "--state-dir", str(flight.state_dir), "--json", "--timeout", "60", *extra,
    )  # fmt: skip
    assert out.strip(), f"no report (rc {rc}):\n{err[-3000:]}"
    return rc, json.loads(out.strip().splitlines()[-1]), err


def test_healthy_vehicle_is_healthy_and_the_ground_station_sees_it(flight: Flight) -> None:
    mark = len(flight.gcs.log)
    rc, rep, err = _diagnose(flight)
    assert rep["verdict"] == "healthy", (rep, err[-2000:])
    assert rc == 0
    assert rep["rotors"] == []
    assert rep["windows_used"] >= 10
    # The emulator's barometer (SCALED_PRESSURE, 15 degC at 1013.25 hPa) reached the report.
    env = rep["environment"]
    assert env["density_source"] == "baro" and env["payload_kg"] == 0.0
    assert env["air_density_kg_m3"] == pytest.approx(1.225, rel=5e-3)
    flight.gcs.pump(1.0)
    texts = [
        m for m in flight.gcs.log[mark:]
        if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == COMPANION_COMPONENT_ID
    ]  # fmt: skip
    assert any(m.text.startswith("RH: ") and m.severity == mavlink.MAV_SEVERITY_INFO for m in texts)
    verdicts = [
        m.value for m in flight.gcs.log[mark:]
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "RH_VERDICT"
    ]  # fmt: skip
    assert verdicts and verdicts[-1] == 0.0


def test_thrust_loss_on_rotor_3_is_localised(flight: Flight) -> None:
    flight.set_param("SIM_M3_KT", 0.9)
    try:
        rc, rep, err = _diagnose(flight)
    finally:
        flight.set_param("SIM_M3_KT", 1.0)
    assert rep["verdict"] == "localized", (rep, err[-2000:])
    assert rep["rotors"] == [3]
    assert rc == 0
    assert rep["s34"] > 0.0


def test_friction_on_rotor_2_is_localised(flight: Flight) -> None:
    flight.set_param("SIM_M2_FRIC", friction_for_fraction(0.05))
    try:
        rc, rep, err = _diagnose(flight)
    finally:
        flight.set_param("SIM_M2_FRIC", 0.0)
    assert rep["verdict"] == "localized", (rep, err[-2000:])
    assert rep["rotors"] == [2]
    assert rc == 0


def test_thrust_loss_on_all_rotors_is_never_a_localised_fault(flight: Flight) -> None:
    # The campaign (docs/DIAGNOSIS.md) measured kT x 0.95 on all rotors as not
    # observable in one session in this model (the speed loop holds the speed
    # response; only the hover-speed level moves, as a payload would move it).
    # What must hold end to end: no rotor is blamed, and the report says so.
    for m in range(1, 5):
        flight.set_param(f"SIM_M{m}_KT", 0.95)
    try:
        rc, rep, err = _diagnose(flight)
    finally:
        for m in range(1, 5):
            flight.set_param(f"SIM_M{m}_KT", 1.0)
    assert rep["verdict"] in ("healthy", "global"), (rep, err[-2000:])
    assert rep["rotors"] == [] or rep["verdict"] == "global"
    assert rc == 0
    assert rep["details"]["speed_cm"] is not None


def test_sigterm_mid_session_restores_poshold(flight: Flight) -> None:
    proc = subprocess.Popen(
        companion_cmd(
            "diagnose", "--connect", f"udpin:127.0.0.1:{flight.comp_port}",
            "--state-dir", str(flight.state_dir), "--timeout", "60",
        ),
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        flight.gcs.wait_for(
            "HEARTBEAT",
            60.0,
            lambda m: (
                m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.custom_mode == MODE_DIAG_HOVER
            ),
        )
        flight.gcs.pump(2.0)  # into the measurement
        proc.send_signal(signal.SIGTERM)
        mark = len(flight.gcs.log)
        t0 = time.monotonic()
        flight.gcs.wait_for(
            "HEARTBEAT",
            5.0,
            lambda m: (
                m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.custom_mode == MODE_POSHOLD
            ),
            since=mark,
        )
        back_s = time.monotonic() - t0
        rc = proc.wait(15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # POSHOLD is requested by the companion before it exits, well before the
    # vehicle's own 1 s fallback (1 s simulated = 0.25 s wall here) would matter.
    assert back_s < 3.0
    assert rc == 3
    err = proc.stderr.read().decode() if proc.stderr else ""  # type: ignore[union-attr]
    assert "Traceback" not in err


def test_diag_refused_on_the_ground_is_inconclusive_with_the_reason(tmp_path: Path) -> None:
    gcs = MavClient()
    comp_port = free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", "run", "--out", f"udp:127.0.0.1:{gcs.port}",
         "--out", f"udp:127.0.0.1:{comp_port}", "--speedup", "2", "--seed", "1"],
        cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        gcs.wait_for(
            "HEARTBEAT", 20.0, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        f = Flight(proc, gcs, comp_port, tmp_path / "state", tmp_path / "x.log")
        rc, rep, err = _diagnose(f, "--no-gate")
        assert rc == 3, err[-2000:]
        assert rep["verdict"] == "inconclusive"
        assert "not armed" in (rep.get("reason") or ""), rep
        # And with the gate (the default), it says why it never asked.
        rc2, out2, _ = _run_companion(
            f, "diagnose", "--connect", f"udpin:127.0.0.1:{comp_port}",
            "--state-dir", str(tmp_path / "state"), "--json", "--timeout", "3",
        )  # fmt: skip
        rep2 = json.loads(out2.strip().splitlines()[-1])
        assert rc2 == 3 and rep2["verdict"] == "inconclusive"
        assert "not armed" in (rep2.get("reason") or ""), rep2
    finally:
        proc.kill()
        proc.wait()
        gcs.close()


def test_bad_config_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[session]\nmeasure_s = -3\n")
    r = subprocess.run(
        companion_cmd("diagnose", "--config", str(bad)),
        cwd=REPO,
        env=ENV,
        capture_output=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "measure_s" in lines[0], r.stderr


def test_no_vehicle_is_a_connection_error(tmp_path: Path) -> None:
    port = free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))  # the port is taken: the link cannot open
    try:
        r = subprocess.run(
            companion_cmd(
                "diagnose", "--connect", f"udpin:127.0.0.1:{port}", "--state-dir", str(tmp_path)
            ),
            cwd=REPO, env=ENV, capture_output=True, timeout=60,
        )  # fmt: skip
    finally:
        sock.close()
    assert r.returncode == 2
    assert "Traceback" not in r.stderr.decode()


def test_mqtt_report_arrives_although_the_broker_dies_mid_flight(
    flight: Flight, mqtt_broker: Any
) -> None:
    from harness.mqtt_tap import mqtt_subscribed

    EVENTS = "fleet/sys1/event"

    async def scenario() -> tuple[int, list[bytes], list[bytes], list[bytes]]:
        async with mqtt_subscribed(
            mqtt_broker.host, mqtt_broker.port, "fleet/#", timeout_s=90.0
        ) as sub:
            proc = await asyncio.create_subprocess_exec(
                *companion_cmd(
                    "diagnose", "--connect", f"udpin:127.0.0.1:{flight.comp_port}",
                    "--state-dir", str(flight.state_dir), "--timeout", "60",
                    "--mqtt", mqtt_broker.url, "--json",
                ),
                cwd=REPO, env=ENV, stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )  # fmt: skip
            comm = asyncio.ensure_future(proc.communicate())
            await sub.wait_for(lambda: b"online" in sub.of("fleet/sys1/status"), "online")
            await sub.wait_for(
                lambda: any(json.loads(p)["event"] == "session_start" for p in sub.of(EVENTS)),
                "the session_start event",
            )
            mqtt_broker.stop()  # SIGKILL, mid-session
            await asyncio.sleep(3.0)
            mqtt_broker.start()
            await comm
            await sub.wait_for(lambda: bool(sub.of("fleet/sys1/rotor_health")), "the report")
            await sub.wait_for(lambda: sub.of("fleet/sys1/status")[-1:] == [b"offline"], "offline")
            return (
                proc.returncode or 0,
                sub.of("fleet/sys1/rotor_health"),
                sub.of(EVENTS),
                sub.of("fleet/sys1/status"),
            )

    rc, reports, events, status = asyncio.run(scenario())
    assert rc in (0, 3)
    rep = json.loads(reports[-1])
    assert rep["verdict"] in ("healthy", "localized", "global", "inconclusive")
    assert rep["vehicle"] == "sys1" and rep["started"] and rep["finished"]
    kinds = [json.loads(e)["event"] for e in events]
    assert kinds[0] == "session_start" and "state" in kinds and kinds[-1] == "session_finish"
    assert status[0] == b"online" and status[-1] == b"offline"
