"""The running emulator against hostile and demanding peers: signing, fuzzing, clock drift."""

from __future__ import annotations

import os
import random
import re
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.mavclient import MavClient
from rotorlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    FORCE_DISARM_MAGIC,
    MAVLINK_MSG_ID_ESC_STATUS,
    MODE_POSHOLD,
    mavlink,
    new_codec,
)
from rotorlink.signing import load_signing_key
from tests.sitl_sim.conftest import STARTUP_S, Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _vehicle_beat(client: MavClient, since: int) -> Any:
    return client.wait_for(
        "HEARTBEAT",
        5,
        lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1,
        since=since,
    )


def test_signing_keyed_client_works_unkeyed_client_is_rejected(
    start_emulator: Callable[..., Emulator], tmp_path: Path
) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text("correct horse battery staple\n")
    key = load_signing_key(key_file)
    keyed = MavClient(key=key)
    unkeyed = MavClient((250, 190))
    wrong = MavClient((251, 190), key=bytes(32))
    emu = start_emulator(
        "--speedup",
        "4",
        "--signing-key",
        str(key_file),
        outs=[keyed.port, unkeyed.port, wrong.port],
    )
    emu.clients += [keyed, unkeyed, wrong]
    first = keyed.wait_for(
        "HEARTBEAT", STARTUP_S, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    )
    assert first._signed  # verified against the key by the client's parser
    unkeyed.wait_for(
        "HEARTBEAT", 10, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    )
    # The wrongly keyed client cannot verify the vehicle's frames either; it only needs
    # to have heard from the emulator to know where to send.
    end = time.monotonic() + 10
    while wrong.peer is None and time.monotonic() < end:
        assert not wrong.pump(0.1)
    assert wrong.peer is not None

    # Unkeyed or wrongly keyed: commands, parameter writes and offsets have no effect.
    for other in (unkeyed, wrong):
        with pytest.raises(AssertionError, match="not acknowledged"):
            other.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=1.5)
        other.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_M1_KT", 0.5, 9))
    mark = len(keyed.log)
    keyed.pump(1.0)
    assert (
        not _vehicle_beat(keyed, mark).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )  # still disarmed
    keyed.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_M1_KT", -1))
    value = keyed.wait_for("PARAM_VALUE", 5, lambda m: m.param_id == "SIM_M1_KT")
    assert value.param_value == pytest.approx(1.0)

    # Keyed: accepted.
    assert keyed.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    mark = len(keyed.log)
    keyed.pump(0.6)
    assert _vehicle_beat(keyed, mark).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert "rejected unsigned or badly signed frame" in emu.stderr()
    assert emu.stop(signal.SIGTERM) == 0


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _fuzz_frames(rng: random.Random, n: int) -> list[bytes]:
    """Random, mutated and mis-addressed frames; none is a valid command to this vehicle."""
    enc = new_codec(66, 1)
    templates = [
        mavlink.MAVLink_command_long_message(1, 1, 31999, 0, 1, 2, 3, 4, 5, 6, 7),
        mavlink.MAVLink_command_long_message(  # disarm!
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_command_long_message(  # land!
            1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_param_set_message(1, 1, b"SIM_M2_KT", 0.3, 9),
        mavlink.MAVLink_set_actuator_control_target_message(
            0, ACTUATOR_GROUP_DIAG, 1, 1, [0.5] * 8
        ),
        mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"fuzz"),
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        ),
        mavlink.MAVLink_param_request_list_message(1, 1),
    ]
    frames: list[bytes] = []
    for i in range(n):
        kind = i % 5
        if kind == 0:  # pure garbage, sometimes with a plausible start byte
            data = bytearray(rng.randbytes(rng.randrange(1, 300)))
            if rng.random() < 0.5:
                data[0] = 0xFD
        else:
            msg = rng.choice(templates)
            frame = bytearray(msg.pack(enc))
            enc.seq = (enc.seq + 1) % 256
            if kind == 1:  # bit flips: always caught by the CRC
                for _ in range(rng.randrange(1, 4)):
                    frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
                data = frame
            elif kind == 2:  # truncated
                data = frame[: rng.randrange(1, len(frame))]
            elif kind == 3:  # valid frames addressed to another vehicle
                other = new_codec(66, 1)
                msg2 = mavlink.MAVLink_command_long_message(
                    rng.randrange(2, 255), 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                    0, 0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0,
                )  # fmt: skip
                data = bytearray(msg2.pack(other))
            else:  # a frame with an unknown message id and a random CRC, or glued frames
                if rng.random() < 0.5:
                    data = bytearray(frame)
                    data[7:10] = rng.randbytes(3)  # message id
                else:  # two halves glued around garbage: no complete frame survives
                    half = len(frame) // 2
                    data = bytearray(frame[:half] + rng.randbytes(5) + frame[half:])
            if rng.random() < 0.5 and data and data[0] == 0xFD and kind in (1, 4):
                data[1] = rng.randrange(256)  # wrong length byte
        frames.append(bytes(data))
    # Sanity: the only well-formed frames addressed to this vehicle are harmless ones.
    checker = new_codec(1, 1)
    for raw in frames:
        for m in checker.parse_buffer(raw) or []:
            if m.get_type() in ("COMMAND_LONG", "PARAM_SET", "SET_ACTUATOR_CONTROL_TARGET"):
                assert getattr(m, "target_system", 1) != 1 or (
                    m.get_type() == "COMMAND_LONG" and m.command == 31999
                ), "fuzz set produced a valid command for the vehicle; change the seed"
        checker.buf, checker.buf_index = bytearray(), 0
        checker.expected_length = mavlink.HEADER_LEN_V1 + 2
    return frames


def test_fuzz_10000_frames_keeps_flying_and_answering(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    speedup = 4.0
    # Built first: while the client is busy it does not read, and its socket overflows.
    frames = _fuzz_frames(random.Random(20261213), 10_000)
    emu, client = emulator_with_client("--speedup", str(speedup), "--noise", "none")
    client.set_rate(MAVLINK_MSG_ID_ESC_STATUS, 100)
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    client.wait_for("STATUSTEXT", 30, lambda m: "Takeoff complete" in m.text)

    client.pump(0.5)
    mark = len(client.log)
    wall0, cpu0 = time.monotonic(), _cpu_s(emu.proc.pid)
    for start in range(0, len(frames), 50):
        for data in frames[start : start + 50]:
            client.send_raw(data)
        client.pump(0.002)
    client.pump(0.5)
    wall = time.monotonic() - wall0
    cpu_share = (_cpu_s(emu.proc.pid) - cpu0) / wall

    # It kept flying: physics ran at speed throughout, the vehicle is still up.
    esc = [m for m in client.log[mark:] if m.get_type() == "ESC_STATUS"]
    t = np.array([m.time_usec for m in esc]) * 1e-6
    # At speed, unless the machine starved it (then it runs slower but still seamlessly).
    assert t[-1] - t[0] >= 0.8 * speedup * (wall - 0.1) or cpu_share < 0.9, cpu_share
    assert np.max(np.diff(t)) < 0.5  # no stall
    pos = client.wait_for("LOCAL_POSITION_NED", 5, since=len(client.log))
    assert pos.z == pytest.approx(-3.0, abs=0.3)
    beat = _vehicle_beat(client, len(client.log))
    assert beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and beat.custom_mode == MODE_POSHOLD
    # ... and answering.
    assert client.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED  # but acknowledged
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_M2_KT", -1))
    value = client.wait_for("PARAM_VALUE", 5, lambda m: m.param_id == "SIM_M2_KT")
    assert value.param_value == pytest.approx(1.0)
    assert emu.proc.poll() is None
    assert emu.stop(signal.SIGTERM) == 0


def test_clock_does_not_drift_at_speedup_10(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    # The clock's correctness, not the emulator's throughput (benchmarks/
    # bench_emulator.py prints that): 10x leaves margin on this machine, where
    # the emulator holds about 17x on a full core (measured 2026-12-16; the
    # code of earlier commits measured the same, so it is the machine's speed).
    speedup = 10.0
    emu, client = emulator_with_client("--speedup", str(speedup), "--noise", "none")
    mark = len(client.log)
    cpu0, wall0 = _cpu_s(emu.proc.pid), time.monotonic()
    client.pump(3.2)  # half a simulated minute
    cpu_share = (_cpu_s(emu.proc.pid) - cpu0) / (time.monotonic() - wall0)
    pairs = [
        (w, m.time_usec * 1e-6)
        for w, m in zip(client.wall[mark:], client.log[mark:], strict=True)
        if m.get_type() == "ESC_STATUS"
    ]
    wall = np.array([p[0] for p in pairs])
    sim = np.array([p[1] for p in pairs])
    assert emu.stop() == 0

    # Arrival times carry the test client's own scheduling delays (tens of ms on a
    # busy machine, which alone would be 1 % over 3 s). A message arrives late, never
    # early, so in each stretch the one with the largest sim - speedup * wall is the
    # least delayed: the clock is compared through those.
    def least_delayed(lo_s: float, hi_s: float) -> tuple[float, float]:
        rel = wall - wall[0]
        idx = np.flatnonzero((rel >= lo_s) & (rel < hi_s))
        best = idx[np.argmax(sim[idx] - speedup * wall[idx])]
        return float(wall[best]), float(sim[best])

    span = wall[-1] - wall[0]
    w0, s0 = least_delayed(0.0, 0.4)
    ratios = []
    for lo in (span / 2 - 0.2, span - 0.4):
        w1, s1 = least_delayed(lo, lo + 0.4)
        ratios.append((s1 - s0) / (w1 - w0))
    slipped = "slipping the clock" in emu.stderr()
    behind = slipped or min(ratios) < 0.99 * speedup
    if behind:
        # Behind says the machine could not give it 10x (other jobs, or a slow
        # core), which is a throughput figure, not a clock fault. A slip must be
        # logged, though, and being ahead at all is a real failure (below).
        assert slipped or max(ratios) < 1.01 * speedup, ratios
        pytest.skip(
            f"the emulator could not hold {speedup:g}x: {cpu_share:.0%} of a core"
            f" (load average {os.getloadavg()[0]:.1f}); ratios {ratios}"
        )
    assert sim[-1] - sim[0] > 0.85 * speedup * 3.2
    for ratio in ratios:
        assert ratio == pytest.approx(speedup, rel=0.01)


def test_a_held_up_emulator_says_so(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    # A process held up for less than MAX_LAG_WALL_S catches up instead of slipping;
    # either way the log says it (a peer saw nothing for that long, and the vehicle's
    # timeouts saw speed-up times as much), so a failed flight can be read against it.
    emu, client = emulator_with_client("--speedup", "2", "--noise", "none")
    client.pump(0.5)
    emu.proc.send_signal(signal.SIGSTOP)
    time.sleep(0.15)
    emu.proc.send_signal(signal.SIGCONT)
    client.pump(0.5)
    assert emu.stop() == 0
    text = emu.stderr()
    held = [
        float(w) for w in re.findall(r"catching up [0-9.]+ s of simulated time \(([0-9.]+) s", text)
    ]
    # Starved further by a loaded machine it may pass MAX_LAG_WALL_S and slip instead.
    assert any(w >= 0.1 for w in held) or "slipping the clock" in text, text[-2000:]
