"""The generated dialect: reproducible from the XML, upstream-compatible, complete."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as pymavlink_common

from rotorlink import dialect
from rotorlink.dialect import mavlink, new_codec
from rotorlink.gen_dialect import (
    DEFAULT_OUTPUT,
    generate_source,
    installed_pymavlink_version,
    recorded_pymavlink_version,
)


def test_committed_module_matches_regeneration_from_xml() -> None:
    recorded = recorded_pymavlink_version()
    assert recorded is not None
    if recorded != installed_pymavlink_version():
        pytest.skip(
            f"module generated with pymavlink {recorded}, {installed_pymavlink_version()} installed"
        )
    assert generate_source() == Path(DEFAULT_OUTPUT).read_text(encoding="utf-8"), (
        "dialect_gen/rotorhealth.py is stale: run python -m rotorlink.gen_dialect"
    )


def test_esc_messages_have_upstream_ids_and_crc_extra() -> None:
    assert mavlink.mavlink_map[290].msgname == "ESC_INFO"
    assert mavlink.mavlink_map[291].msgname == "ESC_STATUS"
    assert mavlink.mavlink_map[290].crc_extra == 251 == dialect.ESC_INFO_CRC_EXTRA
    assert mavlink.mavlink_map[291].crc_extra == 10 == dialect.ESC_STATUS_CRC_EXTRA
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"


def test_ardupilot_esc_telemetry_matches_ardupilotmega() -> None:
    from pymavlink.dialects.v20 import ardupilotmega

    theirs = ardupilotmega.mavlink_map[11030]
    ours = mavlink.mavlink_map[11030]
    assert ours.msgname == theirs.msgname == "ESC_TELEMETRY_1_TO_4"
    assert ours.crc_extra == theirs.crc_extra == 144
    assert ours.fieldnames == theirs.fieldnames


def test_protocol_names_match_upstream_and_the_interface_document() -> None:
    """The names the modules and tests use instead of raw numbers carry the right values."""
    assert dialect.AUTOPILOT_COMPONENT_ID == pymavlink_common.MAV_COMP_ID_AUTOPILOT1
    assert dialect.COMPANION_COMPONENT_ID == pymavlink_common.MAV_COMP_ID_ONBOARD_COMPUTER
    assert dialect.MAV_CMD_USER_1 == pymavlink_common.MAV_CMD_USER_1
    arm = pymavlink_common.enums["MAV_CMD"][pymavlink_common.MAV_CMD_COMPONENT_ARM_DISARM]
    assert f"{dialect.FORCE_DISARM_MAGIC}: force arming/disarming" in arm.param[2]
    doc = (Path(__file__).resolve().parents[2] / "docs" / "INTERFACES.md").read_text()
    assert f"component {dialect.COMPANION_COMPONENT_ID}" in doc
    assert f"MAV_CMD_USER_1 ({dialect.MAV_CMD_USER_1})" in doc
    modes = [dialect.MODE_POSHOLD, dialect.MODE_LAND, dialect.MODE_DIAG_HOVER]
    assert list(dialect.MODE_NAMES) == modes
    for number, name in dialect.MODE_NAMES.items():  # the "Modes" table
        assert f"| {number} | {name} |" in doc, name


def test_bundled_pymavlink_common_still_lacks_them() -> None:
    # The reason this dialect exists; if pymavlink ever gains them the ids must agree.
    for msg_id in (290, 291):
        if msg_id in pymavlink_common.mavlink_map:
            assert (
                pymavlink_common.mavlink_map[msg_id].crc_extra
                == mavlink.mavlink_map[msg_id].crc_extra
            )


def _sample_args(cls: Any, salt: int) -> list[Any]:
    args: list[Any] = []
    # array_lengths follows the wire (ordered) field order, fieldtypes the declared one
    wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        alen = wire_len[name]
        if ftype == "char":
            args.append(b"ab"[: max(alen, 1)] if alen else b"a")
        elif ftype in ("float", "double"):
            v = 0.5 + salt
            args.append([v] * alen if alen else v)
        else:
            v = (salt * 7 + 3) % 100
            args.append([v] * alen if alen else v)
    return args


@pytest.mark.parametrize("msg_id", sorted(pymavlink_common.mavlink_map))
def test_every_common_message_interoperates_with_pymavlink_common(msg_id: int) -> None:
    ours = mavlink.mavlink_map[msg_id]
    theirs = pymavlink_common.mavlink_map[msg_id]
    assert ours.msgname == theirs.msgname
    assert ours.crc_extra == theirs.crc_extra
    frame = ours(*_sample_args(ours, msg_id)).pack(new_codec(7, 8))
    parser = pymavlink_common.MAVLink(None, srcSystem=1, srcComponent=1)
    decoded = parser.parse_buffer(frame)
    assert decoded is not None and len(decoded) == 1
    assert decoded[0].get_msgId() == msg_id
    assert decoded[0].get_srcSystem() == 7
    # and the other way round
    back = new_codec(1, 1).parse_buffer(decoded[0].pack(parser))
    assert back is not None and back[0].to_dict() == decoded[0].to_dict()


def test_esc_status_and_esc_info_round_trip() -> None:
    tx = new_codec(1, 1)
    status = tx.esc_status_encode(
        0, 123_456_789, [9000, 9100, -1, 0], [15.5, 15.4, 0.0, 1.0], [10.25, 9.5, 0.0, 2.0]
    )
    info = tx.esc_info_encode(
        0, 42, 7, 4, 1, 0b1111, [0, 4, 0, 64], [0, 1, 2, 3], [4512, 4600, 32767, -100]
    )
    rx = new_codec(255, 190)
    got = rx.parse_buffer(status.pack(tx) + info.pack(tx))
    assert got is not None and [m.get_type() for m in got] == ["ESC_STATUS", "ESC_INFO"]
    s, i = got
    assert s.time_usec == 123_456_789 and list(s.rpm) == [9000, 9100, -1, 0]
    assert list(s.voltage) == pytest.approx([15.5, 15.4, 0.0, 1.0])
    assert list(s.current) == [10.25, 9.5, 0.0, 2.0]
    assert list(i.temperature) == [4512, 4600, 32767, -100]
    assert list(i.failure_flags) == [0, 4, 0, 64] and i.count == 4
    assert mavlink.ESC_FAILURE_OVER_TEMPERATURE == 4


def test_codec_is_robust_against_garbage() -> None:
    rx = new_codec(255, 190)
    tx = new_codec(1, 1)
    good = tx.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_GENERIC,
        0,
        dialect.MODE_POSHOLD,
        mavlink.MAV_STATE_ACTIVE,
    ).pack(tx)
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF
    got = rx.parse_buffer(b"\x00\xfd\x01garbage" + bytes(corrupted) + good) or []
    assert [m.get_type() for m in got if m.get_type() != "BAD_DATA"] == ["HEARTBEAT"]
