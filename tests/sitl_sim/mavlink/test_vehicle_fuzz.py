"""Well-formed frames with hostile field values, straight into the core around the real
vehicle: no handler may fail (``rx_errors`` stays 0) and the physics keeps running."""

from __future__ import annotations

import math
import random
from typing import Any

from rotorlink.dialect import (
    COMPANION_COMPONENT_ID,
    FORCE_DISARM_MAGIC,
    mavlink,
    new_codec,
)
from sitl_sim.mavlink import MavlinkVehicle
from sitl_sim.vehicle import SimVehicle

#: Hostile floats, and the force-arm/disarm magic (a param2 that must still do no harm).
NASTY_FLOATS = [
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    1.0,
    -1.0,
    1e38,
    -1e38,
    float(FORCE_DISARM_MAGIC),
    0.5,
]
#: Every command the core handles, then unknown ids (31999, 0, 65535).
COMMANDS = [
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    31999,
    0,
    65535,
]


def _float(rng: random.Random) -> float:
    return rng.choice(NASTY_FLOATS) if rng.random() < 0.6 else rng.uniform(-1e4, 1e4)


def _message(rng: random.Random) -> Any:
    target = rng.choice([1, 1, 1, 0, 2])
    comp = rng.choice([1, 1, 0, COMPANION_COMPONENT_ID, 7])
    kind = rng.randrange(7)
    if kind == 0:
        return mavlink.MAVLink_command_long_message(
            target, comp, rng.choice(COMMANDS), rng.randrange(256), *[_float(rng) for _ in range(7)]
        )
    if kind == 1:
        return mavlink.MAVLink_command_int_message(
            target,
            comp,
            rng.randrange(20),
            rng.choice(COMMANDS),
            0,
            0,
            *[_float(rng) for _ in range(4)],
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            _float(rng),
        )
    if kind == 2:
        name = rng.choice(
            [b"SIM_M1_KT", b"SIM_M3_FRIC", b"DIAG_MAX_AMP", b"NOPE", b"", b"\xff\xfe"]
        )
        return mavlink.MAVLink_param_set_message(target, comp, name, _float(rng), rng.randrange(12))
    if kind == 3:
        return mavlink.MAVLink_param_request_read_message(
            target, comp, rng.choice([b"SIM_M2_KT", b"x" * 16, b""]), rng.randrange(-5, 40)
        )
    if kind == 4:
        return mavlink.MAVLink_set_actuator_control_target_message(
            rng.randrange(2**40), rng.randrange(6), target, comp, [_float(rng) for _ in range(8)]
        )
    if kind == 5:
        return mavlink.MAVLink_set_mode_message(target, rng.randrange(256), rng.randrange(2**32))
    return mavlink.MAVLink_timesync_message(rng.randrange(-(2**63), 2**63), rng.randrange(2**63))


def test_hostile_field_values_never_break_a_handler() -> None:
    rng = random.Random(291)
    vehicle = SimVehicle(seed=2, noise="realistic")
    core = MavlinkVehicle(vehicle, n_links=2)
    senders = [new_codec(255, 190), new_codec(1, COMPANION_COMPONENT_ID)]
    for i in range(3000):
        link = i % 2
        enc = senders[link]
        core.receive(link, _message(rng).pack(enc))
        enc.seq = (enc.seq + 1) % 256
        if i % 50 == 0:
            core.advance_to(core.time_s + 0.05)
            core.drain()
    for link in range(2):
        counters = core.counters(link)
        assert counters.rx_errors == 0
        assert counters.rx_messages == 1500
    t0 = core.time_s
    core.advance_to(t0 + 1.0)
    assert core.time_s >= t0 + 1.0
    assert all(math.isfinite(x) for x in vehicle.position_ned_m)
