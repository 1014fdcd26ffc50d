"""Hostile field values into each personality's face: no handler fails, the physics runs on."""

from __future__ import annotations

import math
import random
from typing import Any

import pytest

from rotorlink.dialect import mavlink, new_codec
from sitl_sim.mavlink import HomePosition
from sitl_sim.personality.select import build_face
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.mavlink.test_vehicle_fuzz import NASTY_FLOATS
from tests.sitl_sim.mavlink.test_vehicle_fuzz import _message as generic_message

#: Each test flies the personality's vehicle in-process for many simulated seconds:
#: slow (``make test`` runs them, ``make check`` skips them).
pytestmark = pytest.mark.slow

COMMANDS = [
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
]


def _float(rng: random.Random) -> float:
    return rng.choice(NASTY_FLOATS) if rng.random() < 0.6 else rng.uniform(-1e4, 1e4)


def _message(rng: random.Random) -> Any:
    kind = rng.randrange(4)
    if kind == 0:
        return mavlink.MAVLink_set_position_target_local_ned_message(
            rng.randrange(2**32),
            1,
            rng.choice([1, 0]),
            rng.choice([1, 7, 8, 9, 0, 6, 255]),
            rng.randrange(2**16),
            *[_float(rng) for _ in range(11)],
        )
    if kind == 1:
        main, sub = rng.choice([(1, 4), (1, 5), (1, 6), (1, 9), (4, 3), (6, 0), (4, 2), (3, 0)])
        return mavlink.MAVLink_command_long_message(
            1, 1, rng.choice(COMMANDS), 0, rng.choice([1.0, _float(rng)]), main, sub,
            *[_float(rng) for _ in range(4)],
        )  # fmt: skip
    if kind == 2:
        name = rng.choice([b"SERVO_BLH_TRATE", b"SIM_ESC_RATE", b"COM_OF_LOSS_T", b"GUID_TIMEOUT"])
        return mavlink.MAVLink_param_set_message(1, 1, name, _float(rng), 9)
    return generic_message(rng)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_hostile_field_values_never_break_a_personality(autopilot: str) -> None:
    rng = random.Random(36)
    sim = SimVehicle(seed=2, noise="realistic")
    core = build_face(autopilot, sim, n_links=1, home=HomePosition())
    enc = new_codec(255, 190)
    for i in range(1500):
        core.receive(0, _message(rng).pack(enc))
        enc.seq = (enc.seq + 1) % 256
        if i % 25 == 0:
            core.advance_to(core.time_s + 0.05)
            core.drain()
    assert core.counters(0).rx_errors == 0
    t0 = core.time_s
    core.advance_to(t0 + 1.0)
    assert core.time_s >= t0 + 1.0
    assert all(math.isfinite(x) for x in sim.position_ned_m)
