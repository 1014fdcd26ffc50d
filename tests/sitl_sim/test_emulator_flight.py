"""A pymavlink companion flies the real emulator over a real UDP socket.

One flight (speedup 2, about 12 s of wall time) checks, in order: heartbeats at 1 Hz,
DIAG_HOVER refused on the ground, arm, takeoff to 5 m, POSHOLD, 250 Hz ESC_STATUS in
simulated time, DIAG_HOVER accepted, 5 Hz null-space offsets visible in
ACTUATOR_OUTPUT_STATUS and in every rotor's rpm (lock-in), excitation gone within
DIAG_TIMEOUT + 0.1 s of the last offset and POSHOLD within 1.1 s, and a thrust fault set
by PARAM_SET in flight raising rotor 3's rpm.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from harness.mavclient import MavClient
from rotorlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    COMPANION_COMPONENT_ID,
    MAVLINK_MSG_ID_ESC_STATUS,
    MODE_DIAG_HOVER,
    MODE_POSHOLD,
    mavlink,
)
from tests.sitl_sim.conftest import Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: On a loaded machine the emulator may not keep this pace (it slips its clock, logged);
#: the test does not need it to (see vehicle_now).
SPEEDUP = 2.0
F_EXC_HZ = 5.0
AMP = 0.03  # excitation amplitude, normalised command units (well under DIAG_MAX_AMP)
#: Offset rate in vehicle time [Hz]: twice the 50 Hz that docs/INTERFACES.md asks for,
#: a bounded stream like the companion's 60 Hz (the test used to send ~400 datagrams
#: per wall second, as fast as it could, which a starved emulator could not read).
OFFSET_RATE_HZ = 100.0
NULL = np.array([1.0, 1.0, -1.0, -1.0])  # quad-X null space of roll, pitch, thrust


def lockin(t_s: np.ndarray, x: np.ndarray, f_hz: float) -> tuple[float, float]:
    """Amplitude and phase of the ``f_hz`` component: least squares on [sin, cos, 1, t]."""
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t_s), np.cos(w * t_s), np.ones_like(t_s), t_s - t_s[0]])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(math.hypot(coef[0], coef[1])), float(math.atan2(coef[1], coef[0]))


def series(log: Sequence[Any], type_: str, field: str) -> tuple[np.ndarray, np.ndarray]:
    msgs = [m for m in log if m.get_type() == type_]
    t = np.array([m.time_usec * 1e-6 for m in msgs])
    x = np.array([getattr(m, field)[:4] for m in msgs], dtype=float)
    return t, x


def window(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    keep = (t >= t0) & (t < t1)
    return t[keep], x[keep]


def latest_time_s(client: MavClient) -> float:
    for msg in reversed(client.log):
        if msg.get_type() in ("ESC_STATUS", "ACTUATOR_OUTPUT_STATUS"):
            return float(msg.time_usec) * 1e-6
    raise AssertionError("no timestamped telemetry yet")


def drain(client: MavClient) -> None:
    """Take every datagram already queued on the client's socket, without waiting."""
    client.sock.setblocking(False)
    try:
        while True:
            try:
                data, addr = client.sock.recvfrom(65536)
            except BlockingIOError:
                return
            client.peer = addr
            now = time.monotonic()
            for msg in client.mav.parse_buffer(data) or []:
                if msg.get_msgId() >= 0:
                    client.log.append(msg)
                    client.wall.append(now)
    finally:
        client.sock.setblocking(True)


def vehicle_now(client: MavClient) -> float:
    """The vehicle's simulated time now, as best the client can tell: the newest telemetry.

    The client first reads all that is queued, so a client that was held up catches
    up at once. It does not extrapolate with its own clock: on a loaded machine the
    emulator itself falls behind its pacing and slips (logged), and an extrapolation
    ``t_msg + speedup * (wall_now - wall_arrival)`` then runs ahead of the vehicle by
    up to a whole excitation period. The newest message stops advancing when the
    vehicle stops, and resumes with it.
    """
    drain(client)
    return latest_time_s(client)


def offset_message(t_s: float) -> Any:
    """SET_ACTUATOR_CONTROL_TARGET with the excitation offsets for vehicle time ``t_s``."""
    u = AMP * math.sin(2 * math.pi * F_EXC_HZ * t_s) * NULL
    return mavlink.MAVLink_set_actuator_control_target_message(
        0, ACTUATOR_GROUP_DIAG, 1, 1, [*u.tolist(), 0, 0, 0, 0]
    )


def pack(client: MavClient, msg: Any) -> bytes:
    """One frame from the client's codec (sequence number advanced), not sent."""
    frame: bytes = msg.pack(client.mav)
    client.mav.seq = (client.mav.seq + 1) % 256
    return frame


def bracket(client: MavClient, reply: Any) -> tuple[float, float]:
    """Vehicle times of the timestamped telemetry just before and just after ``reply``.

    The vehicle sends its messages in the order it makes them, and one UDP socket on
    loopback keeps that order, so whatever the vehicle did when it made ``reply`` lies
    between the two.
    """
    i = next(k for k, m in enumerate(client.log) if m is reply)
    stamped = ("ESC_STATUS", "ACTUATOR_OUTPUT_STATUS")
    before = next(m for m in reversed(client.log[:i]) if m.get_type() in stamped)
    end = time.monotonic() + 5
    while not any(m.get_type() in stamped for m in client.log[i:]):
        assert time.monotonic() < end, "no telemetry after the reply"
        client.pump(0.01)
    after = next(m for m in client.log[i:] if m.get_type() in stamped)
    return before.time_usec * 1e-6, after.time_usec * 1e-6


def clean_stretch(
    sent_at: Sequence[float], t_from: float, t_to: float
) -> tuple[tuple[float, float], int]:
    """The longest stretch of offsets sent without a gap of 3 send periods, within
    ``[t_from, t_to]`` (vehicle time), and the number of such gaps.

    A starved client leaves gaps in which the vehicle fades the offsets out
    (DIAG_TIMEOUT), as it must; the excitation is judged where the client kept sending.
    """
    sends = np.asarray(sent_at, dtype=float)
    if sends.size < 2:
        return (t_from, t_from), 0
    cuts = np.flatnonzero(np.diff(sends) > 3.0 / OFFSET_RATE_HZ)
    starts = np.maximum(sends[np.concatenate([[0], cuts + 1])], t_from)
    ends = np.minimum(sends[np.concatenate([cuts, [sends.size - 1]])], t_to)
    best = int(np.argmax(ends - starts))
    return (float(starts[best]), float(ends[best])), int(cuts.size)


def stretch_s(sent_at: Sequence[float], t_from: float, t_to: float) -> float:
    """Length of :func:`clean_stretch` [s of vehicle time]."""
    (a_s, b_s), _ = clean_stretch(sent_at, t_from, t_to)
    return b_s - a_s


def fly_until(client: MavClient, cond: Callable[[], bool], timeout_s: float) -> None:
    """Pump (sending the companion heartbeat) until ``cond()``; fail after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        client.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )
        client.pump(0.1)
        if cond():
            return
    raise AssertionError("condition not reached in time")


def test_flight_diag_hover_and_faults(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    emu, client = emulator_with_client("--speedup", str(SPEEDUP), "--noise", "realistic")
    # The test client is the companion: system 1, component 191.
    client.mav.srcSystem, client.mav.srcComponent = 1, COMPANION_COMPONENT_ID

    # --- on the ground
    mark = len(client.log)
    # DIAG_HOVER refused on the ground
    assert client.command(
        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_DIAG_HOVER
    ) in (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
        mavlink.MAV_RESULT_DENIED,
    )
    client.wait_for("STATUSTEXT", 5, lambda m: "DIAG_HOVER refused" in m.text, since=mark)

    client.set_rate(MAVLINK_MSG_ID_ESC_STATUS, 250)
    # ACTUATOR_OUTPUT_STATUS at 100 Hz: less parsing for a loaded test box
    client.set_rate(mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 100)

    # --- arm, take off to 5 m, settle in POSHOLD
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    # a retried copy is ACKed too
    assert (
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        == mavlink.MAV_RESULT_ACCEPTED
    )

    def steady_at_5m() -> bool:
        pos = [m for m in client.log[-400:] if m.get_type() == "LOCAL_POSITION_NED"]
        return bool(pos) and abs(pos[-1].z + 5.0) < 0.2 and abs(pos[-1].vz) < 0.1

    fly_until(client, steady_at_5m, 30)
    fly_until(client, lambda: latest_time_s(client) > 0, 5)
    beat = client.wait_for(
        "HEARTBEAT", 5, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    )
    assert (
        beat.custom_mode == MODE_POSHOLD and beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )  # POSHOLD, armed
    assert (beat.type, beat.autopilot) == (2, 0)

    # heartbeats at 1 Hz in simulated time (counted against ESC_STATUS timestamps)
    t_esc, _ = series(client.log, "ESC_STATUS", "rpm")
    first = next(i for i, m in enumerate(client.log) if m.get_type() == "ESC_STATUS")
    beats = [
        m
        for m in client.log[first:]
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    ]
    assert abs(len(beats) - (t_esc[-1] - t_esc[0])) <= 1.0

    # requested 250 Hz ESC_STATUS at 250 Hz +- 5 % in simulated time, nothing lost
    t_hover, _ = window(t_esc, t_esc, t_esc[-1] - 3.0, t_esc[-1] + 1)
    rate_hz = (len(t_hover) - 1) / (t_hover[-1] - t_hover[0])
    assert rate_hz == pytest.approx(250.0, rel=0.05)
    assert np.all(np.diff(t_hover) > 0)

    # --- DIAG_HOVER accepted in steady POSHOLD (retry while the steady timer runs)
    end = time.monotonic() + 10
    while (
        result := client.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_DIAG_HOVER
        )
    ) != mavlink.MAV_RESULT_ACCEPTED and time.monotonic() < end:
        client.pump(0.2)
    assert result == mavlink.MAV_RESULT_ACCEPTED

    # --- stream 5 Hz null-space offsets for 4 simulated seconds at OFFSET_RATE_HZ,
    # phased on the vehicle's clock as the client best knows it (see vehicle_now); sent
    # only as vehicle time advances, so a stalled emulator gets no stale backlog.
    t_diag0 = latest_time_s(client)
    mark_diag = len(client.log)
    last_hb = 0.0
    next_offset_s = t_diag0
    sent_at: list[float] = []  # vehicle time of each offset, as the client knew it
    # 4 s at least; a client starved by a loaded machine keeps going (up to 12 s) until
    # it has sent one clean stretch of 1.5 s to judge the amplitude on (see below).
    while (t_now := vehicle_now(client)) < t_diag0 + 4.0 or (
        t_now < t_diag0 + 12.0 and stretch_s(sent_at, t_diag0 + 1.0, t_now) < 1.5
    ):
        if t_now >= next_offset_s:
            client.send(offset_message(t_now))
            sent_at.append(t_now)
            next_offset_s = max(next_offset_s + 1.0 / OFFSET_RATE_HZ, t_now)
        if time.monotonic() - last_hb > 0.2:
            client.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
            last_hb = time.monotonic()
        client.pump(0.0025)
    # The last offset goes in one datagram with a PARAM_REQUEST_READ: the vehicle takes
    # both at the same simulated instant, so the telemetry just before the PARAM_VALUE
    # reply in the (ordered) stream dates the last offset on the vehicle's own clock.
    # The client's latest telemetry is no such date: under load it lags the vehicle, or
    # already shows time after the vehicle took the offset.
    # A datagram can be lost on a loaded machine (a full socket buffer): then the next
    # attempt, with another parameter, is the last offset and its reply dates it.
    mark = len(client.log)
    for name in ("DIAG_TIMEOUT", "DIAG_MAX_AMP", "SIM_M1_KT", "SIM_M2_KT"):
        since = len(client.log)
        client.send_raw(
            pack(client, offset_message(vehicle_now(client)))
            + pack(client, mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        )
        with contextlib.suppress(AssertionError):
            # the lambda runs within this iteration only
            reply = client.wait_for("PARAM_VALUE", 0.1, lambda m: m.param_id == name, since)  # noqa: B023
            break
    else:
        raise AssertionError("the vehicle never answered the last offset's PARAM_REQUEST_READ")
    t_last_offset, t_after_offset = bracket(client, reply)
    # heartbeats at 50 Hz to time the mode change
    heartbeat = mavlink.MAVLINK_MSG_ID_HEARTBEAT
    assert (
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, heartbeat, 1e6 / 50)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    fly_until(
        client,
        lambda: any(
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and m.custom_mode == MODE_POSHOLD
            for m in client.log[mark:]
        ),
        5,
    )
    # Since the offsets began: a starved client may have let the vehicle give up early,
    # which the excitation checks below would then catch.
    client.wait_for("STATUSTEXT", 2, lambda m: "back to POSHOLD" in m.text, since=mark_diag)

    # offsets show up in ACTUATOR_OUTPUT_STATUS: 5 Hz, amplitude AMP, null-space pattern
    t_act, u_act = series(client.log, "ACTUATOR_OUTPUT_STATUS", "actuator")
    # The amplitude is judged where this client kept sending: a starved client leaves
    # gaps in which the vehicle fades the offsets out (DIAG_TIMEOUT), which is the
    # vehicle doing its job, not a lost excitation. The longest stretch without a gap
    # of more than 3 send periods is used; under 1 s (5 periods) is no measurement.
    (a_s, b_s), cuts = clean_stretch(sent_at, t_diag0 + 1.0, t_last_offset - 0.2)
    if b_s - a_s < 1.0:
        pytest.skip(
            f"the client was starved: {cuts} send gap(s) in 12 s, longest clean stretch "
            f"{b_s - a_s:.2f} s of vehicle time"
        )
    tw, uw = window(t_act, u_act, a_s, b_s)
    amp_phase = [lockin(tw, uw[:, m], F_EXC_HZ) for m in range(4)]
    for amp, _ in amp_phase:
        # Not more than sent (the vehicle clips at DIAG_MAX_AMP), and all of it where the
        # offsets kept coming.
        assert 0.85 * AMP < amp < 1.1 * AMP, (amp_phase, cuts, a_s, b_s)
    ph = [p for _, p in amp_phase]

    def same(a: float, b: float) -> bool:
        return abs(math.remainder(a - b, 2 * math.pi)) < 0.5

    assert same(ph[0], ph[1]) and same(ph[2], ph[3]) and same(ph[0], ph[2] + math.pi)

    # ... and as a 5 Hz component in every rotor's rpm, well above the noise at 5 Hz before
    t_rpm, rpm = series(client.log, "ESC_STATUS", "rpm")
    te, re_ = window(t_rpm, rpm, t_diag0 + 1.0, t_last_offset - 0.2)
    tq, rq = window(t_rpm, rpm, t_diag0 - 3.0, t_diag0)
    for m in range(4):
        excited, _ = lockin(te, re_[:, m], F_EXC_HZ)
        quiet, _ = lockin(tq, rq[:, m], F_EXC_HZ)
        assert excited > 10 * quiet, (m + 1, excited, quiet)

    # offsets stopped: excitation gone within DIAG_TIMEOUT + 0.1 s (null-space component),
    # looked at until the vehicle leaves DIAG_HOVER (1 s after the last offset; then the
    # yaw loop takes the null space back and moves it by itself)
    diag_timeout_s = 0.3
    tg, ug = window(t_act, u_act, t_after_offset + diag_timeout_s + 0.1, t_last_offset + 1.0)
    assert len(tg) > 50
    null_part = ug @ NULL / 4.0
    assert np.max(np.abs(null_part - np.median(null_part))) < 0.2 * AMP
    # ... and POSHOLD within 1.1 s: first POSHOLD heartbeat vs the telemetry time before it
    t_mode = None
    t_seen = t_last_offset
    for msg in client.log[mark:]:
        if msg.get_type() in ("ESC_STATUS", "ACTUATOR_OUTPUT_STATUS"):
            t_seen = msg.time_usec * 1e-6
        elif (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and msg.custom_mode == MODE_POSHOLD
        ):
            t_mode = t_seen
            break
    assert t_mode is not None and t_mode - t_last_offset <= 1.1
    fly_until(client, lambda: latest_time_s(client) > t_mode + 3.0, 10)

    # --- PARAM_SET SIM_M3_KT=0.9 in flight raises rotor 3's rpm. Set once the vehicle has
    # settled in POSHOLD: the yaw loop takes the null space back from the excitation over
    # the first second or so, which moves rotors 1-2 against 3-4 by up to 1 %, and a
    # "before" window on that transient made rotor 1's change look as large as rotor 3's
    # (measured, in fresh-clone CI runs under load: +3.46 % against +2.97 %; in steady
    # hover the physics gives +1.35 % on rotors 1-2, +4.0 % on rotor 3). The client first reads
    # what queued up while it computed (a reply that meets a full socket buffer is
    # lost), retries as a ground station does (PARAM_SET is idempotent), and dates the
    # change by the telemetry around the PARAM_VALUE reply, on the vehicle's clock.
    for _ in range(3):
        drain(client)
        since = len(client.log)
        client.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_M3_KT", 0.9, 9))
        with contextlib.suppress(AssertionError):
            value = client.wait_for(
                "PARAM_VALUE", 5 / 3, lambda m: m.param_id == "SIM_M3_KT", since
            )
            break
    else:
        raise AssertionError("PARAM_SET SIM_M3_KT never answered")
    assert value.param_value == pytest.approx(0.9)
    t_before, _ = bracket(client, value)
    fly_until(client, lambda: latest_time_s(client) > t_before + 3.0, 10)
    t_rpm, rpm = series(client.log, "ESC_STATUS", "rpm")
    _, before = window(t_rpm, rpm, t_before - 1.5, t_before)
    _, after = window(t_rpm, rpm, t_before + 1.5, t_before + 3.0)
    change = after.mean(axis=0) / before.mean(axis=0) - 1.0
    assert change[2] > 0.01, change
    assert change[2] > np.max(np.abs(change[[0, 1, 3]])), change

    # --- land, and a clean stop on SIGINT
    assert client.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert emu.stop() == 0
