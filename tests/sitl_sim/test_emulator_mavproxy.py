"""MAVProxy, a real ground station, sees the vehicle's and the companion's STATUSTEXT through
the emulator's routing (ground-station link <- emulator <- companion link)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from harness.mavclient import MavClient, free_udp_port
from rotorlink.dialect import COMPANION_COMPONENT_ID, mavlink
from tests.sitl_sim.conftest import STARTUP_S, Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _mavproxy() -> str:
    here = Path(sys.executable).with_name("mavproxy.py")
    found = str(here) if here.exists() else shutil.which("mavproxy.py")
    if found is None:
        pytest.skip(
            "MAVProxy not installed (pip install --no-deps mavproxy pyserial defusedxml pynmeagps)"
        )
    return found


def test_mavproxy_receives_vehicle_and_companion_statustext(
    start_emulator: Callable[..., Emulator], tmp_path: Path
) -> None:
    exe = _mavproxy()
    gcs_port = free_udp_port()
    mavproxy = subprocess.Popen(
        [
            sys.executable,
            exe,
            "--daemon",
            "--non-interactive",
            f"--master=udpin:127.0.0.1:{gcs_port}",
            "--target-system=1",
            "--target-component=0",
            "--nowait",
        ],
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    companion = MavClient((1, COMPANION_COMPONENT_ID))
    try:
        emu = start_emulator("--speedup", "2", outs=[gcs_port, companion.port])
        emu.clients.append(companion)
        companion.wait_for(
            "HEARTBEAT", STARTUP_S, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        # Give MAVProxy a moment to detect the vehicle, then speak as the companion.
        end = time.monotonic() + 3
        while time.monotonic() < end:
            companion.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
            companion.pump(0.3)
        companion.send(
            mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"RH: healthy (test)")
        )
        assert (
            companion.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            == mavlink.MAV_RESULT_ACCEPTED
        )  # the vehicle says "Armed"
        companion.pump(2.0)
        assert emu.stop() == 0
    finally:
        mavproxy.terminate()
        try:
            out = mavproxy.communicate(timeout=15)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            mavproxy.kill()
            out = mavproxy.communicate()[0].decode(errors="replace")
    assert "Detected vehicle 1:1" in out, out
    assert "RH: healthy (test)" in out, out
    assert "Armed" in out, out
