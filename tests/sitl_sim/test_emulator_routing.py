"""Routing through the running emulator, over real UDP: a ground station and a companion on
two links address each other as they would through a real autopilot."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from harness.mavclient import MavClient
from rotorlink.dialect import COMPANION_COMPONENT_ID, MAV_CMD_USER_1, mavlink
from tests.sitl_sim.conftest import STARTUP_S, Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def test_ground_station_and_companion_reach_each_other(
    start_emulator: Callable[..., Emulator],
) -> None:
    gcs = MavClient((255, 190))
    companion = MavClient((1, COMPANION_COMPONENT_ID))
    emu = start_emulator("--speedup", "2", outs=[gcs.port, companion.port])
    emu.clients += [gcs, companion]
    for client in (gcs, companion):
        client.wait_for(
            "HEARTBEAT", STARTUP_S, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
    # Both announce themselves, so the emulator learns where each one lives.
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
    gcs.send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )
    )
    gcs.wait_for("HEARTBEAT", 5, lambda m: m.get_srcComponent() == COMPANION_COMPONENT_ID)
    companion.wait_for("HEARTBEAT", 5, lambda m: m.get_srcSystem() == 255)

    # Ground station -> companion: a command for component 191 is forwarded, not acted on.
    mark_gcs = len(gcs.log)
    gcs.send(
        mavlink.MAVLink_command_long_message(
            1, COMPANION_COMPONENT_ID, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0
        )
    )
    cmd = companion.wait_for("COMMAND_LONG", 5, lambda m: m.command == MAV_CMD_USER_1)
    assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (255, 190)
    # Companion -> ground station: its ACK (targeted) and a report (broadcast).
    companion.send(
        mavlink.MAVLink_command_ack_message(
            MAV_CMD_USER_1, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190
        )
    )
    companion.send(
        mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"RH: session started")
    )
    ack = gcs.wait_for("COMMAND_ACK", 5, lambda m: m.command == MAV_CMD_USER_1, since=mark_gcs)
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, COMPANION_COMPONENT_ID)
    gcs.wait_for("STATUSTEXT", 5, lambda m: m.text == "RH: session started", since=mark_gcs)
    gcs.pump(0.5)
    acks = [m for m in gcs.log[mark_gcs:] if m.get_type() == "COMMAND_ACK"]
    # the vehicle did not answer it
    assert all(m.get_srcComponent() == COMPANION_COMPONENT_ID for m in acks)
    assert emu.stop() == 0
