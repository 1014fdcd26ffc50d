"""The companion's radio link dies mid-session: the session aborts, the vehicle holds.

Real emulator, real ``rotor-health diagnose``, the companion link through the
seeded relay of harness/ (cut on command); the ground-station link stays up
and watches the vehicle.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from harness.flight import RelayFlight
from rotorlink.dialect import MODE_DIAG_HOVER, mavlink

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _vehicle_time_after(gcs: Any, wall_s: float) -> float:
    """Vehicle boot time [s] of the first ATTITUDE the ground station got after ``wall_s``."""
    for msg, w in zip(gcs.log, gcs.wall, strict=True):
        if w >= wall_s and msg.get_type() == "ATTITUDE":
            return float(msg.time_boot_ms) / 1000.0
    raise AssertionError("no ATTITUDE after that instant")


def test_link_cut_mid_session_aborts_and_the_vehicle_is_back_in_poshold(tmp_path: Path) -> None:
    flight = RelayFlight(tmp_path, noise="paper")
    try:
        flight.start_emulator()
        flight.take_off()
        flight.gcs.set_rate(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        state: dict[str, float] = {}

        def during(_proc: Any) -> bool:
            if "diag_wall" not in state:
                for msg, w in zip(flight.gcs.log, flight.gcs.wall, strict=True):
                    if (
                        msg.get_type() == "HEARTBEAT"
                        and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                        and msg.custom_mode == MODE_DIAG_HOVER
                    ):
                        state["diag_wall"] = w
                        break
                return False
            if time.monotonic() - state["diag_wall"] < 2.0:
                return False  # let the excitation run a while
            flight.relay.cut()
            state["cut_wall"] = time.monotonic()
            return True

        run = flight.diagnose_with(during)
        assert "cut_wall" in state, run.stderr[-2000:]
        rep = run.report
        assert run.rc == 3
        assert rep["verdict"] == "aborted", rep
        assert "lost" in (rep.get("reason") or ""), rep
        # The vehicle left DIAG_HOVER by itself: 1 s of simulated time without offsets.
        back = [
            (m, w)
            for m, w in zip(flight.gcs.log, flight.gcs.wall, strict=True)
            if w >= state["cut_wall"]
            and m.get_type() == "STATUSTEXT"
            and "back to POSHOLD" in m.text
        ]
        assert back, "the vehicle never said it left DIAG_HOVER"
        t_cut = _vehicle_time_after(flight.gcs, state["cut_wall"])
        t_back = _vehicle_time_after(flight.gcs, back[0][1])
        # 1.1 s allowed; the two ATTITUDE stamps bracket it within one 20 ms period each.
        assert t_back - t_cut <= 1.1 + 0.05, (t_cut, t_back)
        assert flight.vehicle_mode() == 16
        assert "Traceback" not in run.stderr
    finally:
        flight.close()
