"""The rotor-health MAVLink 2 dialect: common.xml plus ESC_INFO (290) and ESC_STATUS (291).

Also carries ArduPilot's ESC_TELEMETRY_1_TO_4 (11030, as in ardupilotmega.xml) so the
companion understands a real ArduPilot's ESC telemetry.

``mavlink`` is the mavgen-generated module (``rotorlink/dialect_gen/rotorhealth.py``,
built from ``rotorhealth.xml`` by :mod:`rotorlink.gen_dialect`). Use it exactly
like ``pymavlink.dialects.v20.common``::

    from rotorlink.dialect import mavlink, new_codec

    mav = new_codec(source_system=1, source_component=1)
    frame = mav.esc_status_encode(0, time_usec, rpm, voltage, current).pack(mav)
    messages = mav.parse_buffer(frame)

The constants below are the names of docs/INTERFACES.md (modes, component ids, command ids) so
that no module hard-codes them twice.
"""

from __future__ import annotations

from typing import Any, Final

from rotorlink.dialect_gen import rotorhealth as mavlink

__all__ = [
    "ACTUATOR_GROUP_DIAG",
    "AUTOPILOT_COMPONENT_ID",
    "COMPANION_COMPONENT_ID",
    "ESC_INFO_CRC_EXTRA",
    "ESC_STATUS_CRC_EXTRA",
    "FORCE_DISARM_MAGIC",
    "MAVLINK_MSG_ID_ESC_INFO",
    "MAVLINK_MSG_ID_ESC_STATUS",
    "MAV_CMD_USER_1",
    "MODE_DIAG_HOVER",
    "MODE_LAND",
    "MODE_NAMES",
    "MODE_POSHOLD",
    "UNSIGNED_ALLOWED_IDS",
    "mavlink",
    "new_codec",
]

MAVLINK_MSG_ID_ESC_INFO: Final = 290
MAVLINK_MSG_ID_ESC_STATUS: Final = 291
#: Upstream common.xml's CRC_EXTRA for the two ESC messages (a wrong field order or
#: type here would silently break interoperation with PX4 / QGroundControl).
ESC_INFO_CRC_EXTRA: Final = 251
ESC_STATUS_CRC_EXTRA: Final = 10

AUTOPILOT_COMPONENT_ID: Final = 1  # MAV_COMP_ID_AUTOPILOT1
COMPANION_COMPONENT_ID: Final = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MAV_CMD_USER_1: Final = 31010  # ground station -> companion: param1 1 start, 0 cancel
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming / disarming (disarm in flight),
#: as in common.xml and as ArduPilot (AP_Arming) and PX4 (Commander) check it.
FORCE_DISARM_MAGIC: Final = 21196

#: HEARTBEAT.custom_mode values of the vehicle (docs/INTERFACES.md, "Modes").
MODE_POSHOLD: Final = 16
MODE_LAND: Final = 9
MODE_DIAG_HOVER: Final = 25
MODE_NAMES: Final[dict[int, str]] = {
    MODE_POSHOLD: "POSHOLD",
    MODE_LAND: "LAND",
    MODE_DIAG_HOVER: "DIAG_HOVER",
}

#: SET_ACTUATOR_CONTROL_TARGET.group_mlx carrying the excitation offsets.
ACTUATOR_GROUP_DIAG: Final = 3

#: Messages accepted unsigned on a signed link (as MAVLink's signing guidance
#: allows, so radios and a vehicle that has not been keyed yet stay visible).
UNSIGNED_ALLOWED_IDS: Final = frozenset({0, 109})  # HEARTBEAT, RADIO_STATUS


def new_codec(source_system: int, source_component: int, *, file: Any = None) -> Any:
    """A MAVLink 2 encoder/parser of this dialect that never raises on bad input.

    ``robust_parsing`` makes the parser skip garbage and CRC failures (returning
    ``MAVLink_bad_data`` objects) instead of raising, which is what a link needs.
    """
    mav = mavlink.MAVLink(file, srcSystem=source_system, srcComponent=source_component)
    mav.robust_parsing = True
    return mav
