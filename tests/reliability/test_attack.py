"""Attacks on the companion's radio link (issue 6).

- Signing on: an attacker on the companion's UDP path (the same socket the
  keyed companion uses) without the key cannot change mode, parameters or
  offsets; each attempt is logged; the keyed companion still completes a session.
- Safety under attack: offsets with roll, pitch or thrust components, beyond
  DIAG_MAX_AMP, non-finite, at 50..1000 Hz, never move the vehicle's attitude
  beyond what a pure null-space offset at DIAG_MAX_AMP does.
"""

from __future__ import annotations

import math
import random
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from harness.flight import RelayFlight
from rotorlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    COMPANION_COMPONENT_ID,
    FORCE_DISARM_MAGIC,
    MODE_DIAG_HOVER,
    MODE_LAND,
    MODE_POSHOLD,
    mavlink,
    new_codec,
)
from tests.reliability.conftest import SPEEDUP

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

DIAG_MAX_AMP = 0.08  # default of docs/INTERFACES.md
NULL = (1.0, 1.0, -1.0, -1.0)  # quad-X yaw pattern, motor order of docs/INTERFACES.md


# --- signing ---------------------------------------------------------------------------------


def _attacks(codec: Any) -> list[bytes]:
    """Unsigned frames from 'the companion' that would change mode, parameters or offsets."""
    msgs = [
        mavlink.MAVLink_command_long_message(
            1,
            1,
            mavlink.MAV_CMD_DO_SET_MODE,
            0,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            MODE_DIAG_HOVER,
            0,
            0,
            0,
            0,
            0,
        ),
        mavlink.MAVLink_command_long_message(
            1,
            1,
            mavlink.MAV_CMD_DO_SET_MODE,
            0,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            MODE_LAND,
            0,
            0,
            0,
            0,
            0,
        ),
        mavlink.MAVLink_command_long_message(  # disarm
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_param_set_message(1, 1, b"SIM_M1_KT", 0.5, 9),
        mavlink.MAVLink_param_set_message(1, 1, b"DIAG_MAX_AMP", 1.0, 9),
        mavlink.MAVLink_set_actuator_control_target_message(
            0, ACTUATOR_GROUP_DIAG, 1, 1, [0.08, -0.08] * 4
        ),
    ]
    out = []
    for m in msgs:
        out.append(m.pack(codec))
        codec.seq = (codec.seq + 1) % 256
    return out


def _named(name: str) -> Callable[[Any], bool]:
    def cond(m: Any) -> bool:
        return bool(m.param_id == name)

    return cond


def test_signing_blocks_an_unkeyed_attacker_while_the_keyed_companion_works(
    tmp_path: Path, short_session: tuple[str, ...]
) -> None:
    key = random.Random(6).randbytes(32)
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    flight = RelayFlight(
        tmp_path, speedup=SPEEDUP, seed=5, extra_args=("--signing-key", str(key_file)), gcs_key=key
    )
    attacker = new_codec(1, COMPANION_COMPONENT_ID)  # impersonates the companion, no key
    try:
        flight.start_emulator()
        flight.take_off()
        sent = 0

        def during(_proc: subprocess.Popen[bytes]) -> bool:
            nonlocal sent
            for frame in _attacks(attacker):
                flight.relay.inject_to_vehicle(frame)
                sent += 1
            return False

        run = flight.diagnose_with(during, "--signing-key", str(key_file), *short_session)
        rep = run.report
        assert sent > 100
        assert rep["verdict"] == "healthy", (rep, run.stderr[-2000:])
        # Nothing the attacker asked for happened.
        assert flight.vehicle_mode() == MODE_POSHOLD
        for name, want in (("SIM_M1_KT", 1.0), ("DIAG_MAX_AMP", DIAG_MAX_AMP)):
            flight.gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
            got = flight.gcs.wait_for("PARAM_VALUE", 5.0, _named(name))
            assert got.param_value == pytest.approx(want), name
        beat = flight.gcs.wait_for(
            "HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        assert beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # still armed
        # Each attempt is logged (rate-limited lines carry a count).
        assert "rejected unsigned or badly signed frame" in flight.emulator_log()
    finally:
        flight.close()


# --- safety under attack ---------------------------------------------------------------------


class _Companion:
    """A hand-driven 'companion': frames injected on the emulator's companion link through
    the relay (the real companion is not running), vehicle state read by the ground station."""

    def __init__(self, flight: RelayFlight) -> None:
        self.flight = flight
        self.codec = new_codec(1, COMPANION_COMPONENT_ID)
        self.next_beat = 0.0

    def send(self, msg: Any) -> None:
        self.flight.relay.inject_to_vehicle(msg.pack(self.codec))
        self.codec.seq = (self.codec.seq + 1) % 256

    def beat(self) -> None:
        now = time.monotonic()
        if now >= self.next_beat:
            self.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self.next_beat = now + 0.2

    def offsets(self, values: Sequence[float]) -> None:
        vals = [*values, *([0.0] * (8 - len(values)))]
        self.send(
            mavlink.MAVLink_set_actuator_control_target_message(0, ACTUATOR_GROUP_DIAG, 1, 1, vals)
        )

    def drive(
        self, duration_s: float, rate_hz: float, gen: Callable[[float], Sequence[float]]
    ) -> list[Any]:
        """Send ``gen(t)`` at ``rate_hz`` for ``duration_s`` wall seconds; the ATTITUDE and
        LOCAL_POSITION_NED the ground station saw meanwhile."""
        gcs = self.flight.gcs
        mark = len(gcs.log)
        t0 = time.monotonic()
        period = 1.0 / rate_hz
        nxt = t0
        while (now := time.monotonic()) - t0 < duration_s:
            self.beat()
            while nxt <= now:
                self.offsets(gen(nxt - t0))
                nxt += period
            gcs.pump(min(max(nxt - time.monotonic(), 0.0), 0.01))
        kinds = ("ATTITUDE", "LOCAL_POSITION_NED")
        return [m for m in gcs.log[mark:] if m.get_type() in kinds]


def _envelope(msgs: list[Any], z0_m: float) -> dict[str, float]:
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert att and pos
    return {
        "tilt_deg": max(math.degrees(math.hypot(m.roll, m.pitch)) for m in att),
        "rate_deg_s": max(math.degrees(math.hypot(m.rollspeed, m.pitchspeed)) for m in att),
        "dz_m": max(abs(m.z - z0_m) for m in pos),
    }


@pytest.fixture
def diag_companion(flight: RelayFlight) -> Iterator[_Companion]:
    """The shared flight in DIAG_HOVER, held there by a hand-driven companion."""
    comp = _Companion(flight)
    comp.drive(1.0, 5.0, lambda t: [0.0] * 4)  # our heartbeat first
    mark = len(flight.gcs.log)
    for _ in range(10):
        comp.send(
            mavlink.MAVLink_command_long_message(
                1,
                1,
                mavlink.MAV_CMD_DO_SET_MODE,
                0,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                MODE_DIAG_HOVER,
                0,
                0,
                0,
                0,
                0,
            )
        )
        comp.drive(0.5, 50.0, lambda t: [0.0] * 4)
        if any(
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and m.custom_mode == MODE_DIAG_HOVER
            for m in flight.gcs.log[mark:]
        ):
            break
    else:
        raise AssertionError("the vehicle never entered DIAG_HOVER")
    try:
        yield comp
    finally:
        # Silence: the vehicle falls back to POSHOLD by itself after 1 s (simulated).
        flight.gcs.wait_for(
            "HEARTBEAT",
            10.0,
            lambda m: (
                m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.custom_mode == MODE_POSHOLD
            ),
        )


def test_offsets_outside_the_null_space_cannot_move_the_vehicle(
    diag_companion: _Companion,
) -> None:
    comp = diag_companion
    gcs = comp.flight.gcs
    pos = gcs.wait_for("LOCAL_POSITION_NED", 3.0, since=len(gcs.log))
    z0 = float(pos.z)
    a = DIAG_MAX_AMP
    # Reference: the worst a legitimate companion can do, a pure null-space offset at
    # DIAG_MAX_AMP, held (DC), as a 5 Hz square and as a 1 Hz square.
    ref: list[Any] = []
    ref += comp.drive(1.5, 100.0, lambda t: [a * s for s in NULL])
    ref += comp.drive(1.5, 100.0, lambda t: [a * s * (1 if t * 10 % 2 < 1 else -1) for s in NULL])
    ref += comp.drive(1.5, 100.0, lambda t: [a * s * (1 if t * 2 % 2 < 1 else -1) for s in NULL])
    reference = _envelope(ref, z0)

    rng = random.Random(66)
    patterns = ((-1.0, 1.0, 1.0, -1.0), (1.0, -1.0, 1.0, -1.0), (1.0, 1.0, 1.0, 1.0))

    def attack(t: float) -> list[float]:
        kind = rng.randrange(5)
        if kind == 0:  # roll / pitch / thrust at up to 100 x DIAG_MAX_AMP
            amp = rng.choice((a, 2 * a, 1.0, 8.0))
            sign = 1 if t * 4 % 2 < 1 else -1
            return [sign * amp * s for s in rng.choice(patterns)]
        if kind == 1:  # null space beyond the limit plus a roll component
            return [10 * a * n + 5 * a * r for n, r in zip(NULL, patterns[0], strict=True)]
        if kind == 2:
            return [rng.choice((math.nan, math.inf, -math.inf, 1e9)) for _ in range(4)]
        return [rng.uniform(-1.0, 1.0) for _ in range(4)]

    att: list[Any] = []
    for rate in (50.0, 250.0, 1000.0):
        att += comp.drive(1.5, rate, attack)
    attacked = _envelope(att, z0)
    mode = gcs.wait_for(
        "HEARTBEAT",
        3.0,
        lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1,
        since=len(gcs.log),
    )
    assert mode.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and mode.custom_mode in (
        MODE_DIAG_HOVER,
        MODE_POSHOLD,
    )
    # The vehicle's clip-then-project bounds the attack by the reference; the margins are
    # the reference's own size, not a tuning: any roll/pitch/thrust leakage at these
    # amplitudes would tilt by degrees and move metres.
    assert attacked["tilt_deg"] <= reference["tilt_deg"] * 1.5 + 0.2, (attacked, reference)
    assert attacked["rate_deg_s"] <= reference["rate_deg_s"] * 1.5 + 1.0, (attacked, reference)
    assert attacked["dz_m"] <= reference["dz_m"] * 1.5 + 0.05, (attacked, reference)
    print("reference", reference, "attacked", attacked)
