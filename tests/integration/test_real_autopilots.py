"""The companion against real autopilots: ArduCopter SITL and PX4 SITL (SIH).

Skipped when the SITL builds are absent (see :mod:`harness.real_sitl`).
ArduCopter's SITL fakes ESC current and voltage (constants) and derives rpm from
the motor command (with SIM_VIB_MOT_MAX set), and PX4's SIH publishes no ESC
telemetry at all: these tests check interfaces and flight behaviour, not fault
physics. A healthy vehicle may therefore be healthy or inconclusive with a
clear reason; a weak motor 3 may be named, or inconclusive; never another rotor.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.real_sitl import MavConn, arducopter_sitl, px4_sitl
from rotorlink.dialect import COMPANION_COMPONENT_ID, mavlink
from rotorlink.stacks import ArduCopterMode, Px4MainMode, Px4SubModeAuto, px4_custom_mode

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PATTERN = np.array([1.0, 1.0, -1.0, -1.0])


def _companion(
    gcs: MavConn, *args: str, timeout_s: float = 240.0
) -> tuple[int, dict[str, Any], str]:
    """Run ``rotor-health ARGS --json``; the ground station keeps reading meanwhile."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", *args, "--json"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    out: list[bytes] = []
    err: list[bytes] = []
    assert proc.stdout is not None and proc.stderr is not None
    so, se = proc.stdout, proc.stderr
    threads = [
        threading.Thread(target=lambda: out.append(so.read())),
        threading.Thread(target=lambda: err.append(se.read())),
    ]
    for t in threads:
        t.start()
    end = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < end:
        gcs.pump(0.1)
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    for t in threads:
        t.join()
    text = b"".join(out).decode()
    lines = [ln for ln in text.splitlines() if ln.startswith("{")]
    report = json.loads(lines[-1]) if lines else {}
    return int(proc.returncode), report, b"".join(err).decode()


def _null_space_amplitude(gcs: MavConn, since: int, f_hz: float = 5.0) -> tuple[float, float]:
    """(per-motor amplitude along [1,1,-1,-1], fraction of the 5 Hz motor motion on it)
    from the SERVO_OUTPUT_RAW the ground station saw since ``since``, fitted at
    ``f_hz`` over the stretch where the excitation ran (its strongest 6 s)."""
    msgs = [m for m in gcs.of("SERVO_OUTPUT_RAW", since) if m.port == 0]
    t = np.array([m.time_usec * 1e-6 for m in msgs])
    u = np.array(
        [[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] for m in msgs], dtype=float
    )
    u = (u - 1000.0) / 1000.0
    best = (0.0, 0.0)
    for start in np.arange(t[0], t[-1] - 6.0, 1.0):
        sel = (t >= start) & (t < start + 6.0)
        tt = t[sel]
        x = np.column_stack(
            (np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt), np.ones_like(tt), tt)
        )
        coef, *_ = np.linalg.lstsq(x, u[sel], rcond=None)
        amp = coef[:2].T  # (4, 2) sin/cos per motor
        along = (PATTERN @ amp) / 4.0  # the null-space component (per motor)
        total = float(np.sum(amp**2))
        share = 4.0 * float(along @ along) / total if total > 0 else 0.0
        a = float(np.hypot(*along))
        if a > best[0]:
            best = (a, share)
    return best


def test_companion_session_on_real_arducopter(tmp_path: Path) -> None:
    with arducopter_sitl(tmp_path / "ac", speedup=2.0) as ac:
        ac.gcs.set_param("SIM_VIB_MOT_MAX", 250)  # rpm in ESC telemetry (0 without it)
        ac.take_off(10.0)
        ac.hold()
        assert (
            ac.gcs.set_message_interval(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50.0)
            == mavlink.MAV_RESULT_ACCEPTED
        )  # to the GCS
        state = tmp_path / "state"
        outcomes: list[tuple[str, int, dict[str, Any]]] = []
        for label, engine_mul in (("healthy", None), ("weak motor 3", 0.949)):
            if engine_mul is not None:
                # SIM_ENGINE_FAIL is a motor bitmask; SIM_ENGINE_MUL scales its command.
                ac.gcs.set_param("SIM_ENGINE_MUL", engine_mul)
                ac.gcs.set_param("SIM_ENGINE_FAIL", 4)
                ac.gcs.pump(3.0)
            mark = len(ac.gcs.log)
            rc, rep, err = _companion(
                ac.gcs,
                "diagnose", "--connect", ac.companion_url, "--state-dir", str(state),
                "--timeout", "120",
            )  # fmt: skip
            assert rc in (0, 3), err[-3000:]
            outcomes.append((label, rc, rep))
            verdict = rep["verdict"]
            if label == "healthy":
                assert verdict in ("healthy", "inconclusive"), rep["text"]
            else:
                assert verdict in ("localized", "inconclusive"), rep["text"]
                if verdict == "localized":
                    assert rep["rotors"] == [3], rep["text"]
            if verdict == "inconclusive":
                assert rep["reason"], rep
            # The session ran: GUIDED then LOITER again, the excitation on [1, 1, -1, -1]
            # in the vehicle's own outputs, position and altitude held.
            modes = [
                int(m.custom_mode)
                for m in ac.gcs.of("HEARTBEAT", mark)
                if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            ]
            assert ArduCopterMode.GUIDED in modes, (modes, rep)
            assert ac.mode() == ArduCopterMode.LOITER
            amp, share = _null_space_amplitude(ac.gcs, mark)
            assert amp > 0.003, (amp, share)
            assert share > 0.8, (amp, share)
            exc = rep["excitation"]
            assert exc["max_excursion_m"] < 0.5 and exc["max_altitude_excursion_m"] < 0.3, exc
            # The report reached the ground-station link as STATUSTEXT.
            texts = [
                m.text
                for m in ac.gcs.of("STATUSTEXT", mark)
                if m.get_srcComponent() == COMPANION_COMPONENT_ID and m.text.startswith("RH: ")
            ]
            assert texts, "no RH: STATUSTEXT on the ground-station link"
        print(
            "real ArduCopter:",
            [(lbl, rc, r.get("text"), r.get("excitation")) for lbl, rc, r in outcomes],
        )


def test_companion_on_real_px4_refuses_without_esc_telemetry_and_runs_ungated(
    tmp_path: Path,
) -> None:
    loiter = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER)
    offboard = px4_custom_mode(Px4MainMode.OFFBOARD)
    with px4_sitl(tmp_path / "px4") as px:
        px.wait_ready()
        px.take_off(10.0)
        state = tmp_path / "state"
        # Gated: SIH publishes no ESC telemetry, so the companion refuses and asks for no mode.
        mark = len(px.gcs.log)
        rc, rep, err = _companion(
            px.gcs,
            "diagnose", "--connect", px.companion_url, "--state-dir", str(state),
            "--timeout", "60",
        )  # fmt: skip
        assert rc == 3, err[-3000:]
        assert rep["verdict"] == "inconclusive"
        assert "ESC telemetry" in rep["reason"], rep["reason"]
        modes = {
            int(m.custom_mode)
            for m in px.gcs.of("HEARTBEAT", mark)
            if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        }
        assert offboard not in modes
        # Ungated: the whole excitation runs in OFFBOARD and comes back to AUTO.LOITER,
        # inconclusive for lack of ESC data.
        mark = len(px.gcs.log)
        rc, rep, err = _companion(
            px.gcs,
            "diagnose", "--connect", px.companion_url, "--state-dir", str(state),
            "--timeout", "60", "--no-gate",
        )  # fmt: skip
        assert rc == 3, err[-3000:]
        assert rep["verdict"] == "inconclusive", rep
        modes_seen = [
            int(m.custom_mode)
            for m in px.gcs.of("HEARTBEAT", mark)
            if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        ]
        # On failure, say which way the session went (its reason and the companion's
        # log: mode requests, PX4's verdicts, stream stalls), not only the modes.
        assert offboard in modes_seen, (modes_seen, rep.get("reason"), err[-3000:])
        assert px.mode() == loiter
        exc = rep["excitation"]
        assert exc["amplitude"] > 0.003, exc
        print("real PX4:", rep.get("text"), exc)
