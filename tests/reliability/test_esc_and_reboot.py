"""ESC telemetry dropout and vehicle reboots, against the real service (issue 6).

- One ESC's telemetry stops mid-session: the session ends inconclusive (or
  aborted) naming that ESC, the vehicle is back in POSHOLD; it returns: the
  next session completes.
- The vehicle reboots (emulator killed and restarted on the same ports) during
  a session and between sessions while ``rotor-health run`` keeps running: the
  session is not left exciting the new vehicle, the service reconnects,
  re-requests its streams (the next session needs 200 Hz ESC telemetry) and
  completes a session.
"""

from __future__ import annotations

import subprocess

import pytest

from harness.flight import RelayFlight, ServiceProc
from harness.rewrite import EscDropout, MsgTap
from rotorlink.dialect import MODE_DIAG_HOVER, MODE_POSHOLD, mavlink
from tests.reliability.test_link_quality import diagnose_through_bad_radio

SET_ACTUATOR_CONTROL_TARGET = 139

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def _diag_hover_since(flight: RelayFlight, since: int) -> int | None:
    for i, m in enumerate(flight.gcs.log[since:], start=since):
        if (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and m.custom_mode == MODE_DIAG_HOVER
        ):
            return i
    return None


def test_esc_dropout_mid_session_is_inconclusive_naming_it_then_recovers(
    flight: RelayFlight, short_session: tuple[str, ...]
) -> None:
    drop = EscDropout(2)
    flight.relay.up_transform = drop
    mark = len(flight.gcs.log)

    def during(_proc: subprocess.Popen[bytes]) -> bool:
        start = _diag_hover_since(flight, mark)
        if start is None or flight.gcs.wall[-1] - flight.gcs.wall[start] < 2.0:
            return False
        drop.active = True  # 2 s wall into the excitation: mid-session
        return True

    run = flight.diagnose_with(during, *short_session)
    rep = run.report
    assert drop.rewritten > 0
    assert run.rc == 3
    assert rep["verdict"] in ("inconclusive", "aborted"), rep
    assert "ESC 2" in (rep.get("reason") or ""), rep
    assert flight.vehicle_mode() == MODE_POSHOLD  # no offsets left running

    # It returns: the next session works, and (doubling as the link-quality test's
    # healthy case) through the bad radio, with the full session length.
    drop.active = False
    again = diagnose_through_bad_radio(flight)
    assert again["verdict"] == "healthy", again
    assert again["rotors"] == []


def test_reboot_during_and_between_sessions_service_recovers(
    flight: RelayFlight, short_session: tuple[str, ...]
) -> None:
    svc = ServiceProc(flight, *short_session, name="service-reboot")
    tap = MsgTap()
    flight.relay.down_transform = tap
    try:
        assert svc.trigger() == 0
        mark = len(flight.gcs.log)
        flight.gcs.wait_for(
            "HEARTBEAT",
            60.0,
            lambda m: (
                m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.custom_mode == MODE_DIAG_HOVER
            ),
        )
        flight.gcs.pump(2.0)
        # Reboot mid-session: power cut, new process, back in the air.
        flight.restart_emulator()
        after = len(flight.gcs.log)
        v = svc.wait_verdict(30.0, since=mark)
        assert v.verdict in (3, 4), v  # inconclusive / aborted, never a verdict on half a vehicle
        flight.gcs.pump(3.0)
        # The new vehicle was never put into DIAG_HOVER by the old session, and no offsets
        # reached it (grace: one 50 Hz period in flight when it first spoke).
        assert _diag_hover_since(flight, after) is None
        assert flight.vehicle_mode() == MODE_POSHOLD
        assert tap.count(SET_ACTUATOR_CONTROL_TARGET, 0.0, flight.booted_at) > 0  # it was exciting
        assert tap.count(SET_ACTUATOR_CONTROL_TARGET, flight.booted_at + 0.1) == 0

        # Between sessions (the aborted one is over): reboot again; a full session on
        # the rebooted vehicle needs the reconnect and the 200 Hz streams re-requested.
        flight.restart_emulator()
        assert svc.trigger() == 0
        second_boot = flight.booted_at
        v2 = svc.wait_verdict(90.0)
        gap_s = tap.longest_gap_s(SET_ACTUATOR_CONTROL_TARGET, second_boot)
        assert v2.verdict == 0, (
            f"{v2}; offsets' longest gap entering the relay {gap_s:.3f} s; "
            f"{flight.link_report()}; service log:\n{svc.log()[-2500:]}"
        )
        assert svc.proc.poll() is None
    finally:
        rc = svc.stop()
    assert rc == 0
    log = svc.log()
    assert "Traceback" not in log, log[-3000:]
