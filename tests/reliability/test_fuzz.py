"""Fuzzed MAVLink into the companion mid-session and into the emulator in flight (issue 6).

The fuzz enters through the relay, from the socket each endpoint already trusts
as its peer (a corrupting radio, not a second sender). Short versions here
(5,000 frames each); ``benchmarks/bench_fuzz.py`` sends 100,000 each.
"""

from __future__ import annotations

import subprocess
from typing import Any

import pytest

from harness.flight import RelayFlight
from harness.fuzz import KINDS, MavFuzzer
from rotorlink.dialect import MODE_DIAG_HOVER, MODE_POSHOLD, mavlink

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

N_FRAMES = 5_000
BATCH = 50  # per ~0.1 s: about 500 fuzz frames/s next to ~600 genuine ones


def _in_diag_hover(flight: RelayFlight, since: int) -> bool:
    return any(
        m.get_type() == "HEARTBEAT"
        and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        and m.custom_mode == MODE_DIAG_HOVER
        for m in flight.gcs.log[since:]
    )


def test_fuzz_into_the_companion_mid_session_never_makes_a_fault(
    flight: RelayFlight, short_session: tuple[str, ...]
) -> None:
    fuzz = MavFuzzer(20261213, "companion")
    frames = list(fuzz.frames(N_FRAMES))
    assert set(fuzz.counts) == set(KINDS)
    mark = len(flight.gcs.log)
    sent = 0

    def during(_proc: subprocess.Popen[bytes]) -> bool:
        nonlocal sent
        if not _in_diag_hover(flight, mark):
            return False
        for data in frames[sent : sent + BATCH]:
            flight.relay.inject_to_companion(data)
        sent = min(sent + BATCH, len(frames))
        return sent >= len(frames)

    run = flight.diagnose_with(during, *short_session)
    rep: dict[str, Any] = run.report
    assert sent > 0, "the session never reached DIAG_HOVER"
    # Never a false fault: healthy, or honestly inconclusive / aborted.
    assert rep["verdict"] in ("healthy", "inconclusive", "aborted"), (rep, run.stderr[-2000:])
    assert "Traceback" not in run.stderr
    assert "Unhandled" not in run.stderr and "exception" not in run.stderr.lower(), run.stderr[
        -3000:
    ]
    assert flight.alive()
    assert flight.vehicle_mode() == MODE_POSHOLD


def test_fuzz_into_the_emulator_keeps_it_flying(flight: RelayFlight) -> None:
    fuzz = MavFuzzer(7, "vehicle")
    frames = list(fuzz.frames(N_FRAMES))
    log_before = flight.log_path.read_text(errors="replace")
    for start in range(0, len(frames), BATCH):
        for data in frames[start : start + BATCH]:
            flight.relay.inject_to_vehicle(data)
        flight.gcs.pump(0.02)
    flight.gcs.pump(1.0)
    assert flight.alive()
    assert flight.vehicle_mode() == MODE_POSHOLD
    pos = flight.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=len(flight.gcs.log))
    assert pos.z == pytest.approx(-5.0, abs=0.5)
    new_log = flight.log_path.read_text(errors="replace")[len(log_before) :]
    assert "Traceback" not in new_log
    # And it still answers.
    assert flight.gcs.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
