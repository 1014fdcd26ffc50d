"""What each autopilot stack means by its numbers: the one home of mode tables.

Three stacks speak to the companion, and the bundled emulator can play each:

``generic``
    The bundled emulator's own protocol: POSHOLD 16, LAND 9, DIAG_HOVER 25 in
    HEARTBEAT.custom_mode, per-motor offsets in SET_ACTUATOR_CONTROL_TARGET.
``ardupilot``
    ArduCopter. HEARTBEAT.autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA (3) and
    custom_mode = the ArduCopter mode number (``enum class Mode::Number`` in
    ArduCopter/mode.h). The same numbers mean other things here: 25 is SYSTEMID,
    which holds neither altitude nor position, so DIAG_HOVER's number must never
    be sent to an ArduPilot vehicle.
``px4``
    PX4. HEARTBEAT.autopilot = MAV_AUTOPILOT_PX4 (12); custom_mode packs
    ``main_mode << 16 | sub_mode << 24`` (``union px4_custom_mode`` in
    src/modules/commander/px4_custom_mode.h), and MAV_CMD_DO_SET_MODE takes
    param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode, param3 = sub
    mode (Commander's handling of VEHICLE_CMD_DO_SET_MODE).

:class:`Stack` gathers, per stack, what the companion and the emulator both
need: mode names, which modes are a steady position hold, which is the offboard
mode the excitation runs in, how MAV_CMD_DO_SET_MODE encodes a mode.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Final

from rotorlink.dialect import MODE_DIAG_HOVER, MODE_LAND, MODE_NAMES, MODE_POSHOLD, mavlink

__all__ = [
    "ARDUCOPTER_MODES",
    "ARDUPILOT",
    "GENERIC",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_PX4",
    "PX4",
    "STACKS",
    "ArduCopterMode",
    "Px4MainMode",
    "Px4SubModeAuto",
    "Stack",
    "px4_custom_mode",
    "px4_split",
    "stack_for_autopilot",
    "stack_named",
]

MAV_AUTOPILOT_ARDUPILOTMEGA: Final[int] = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_PX4: Final[int] = mavlink.MAV_AUTOPILOT_PX4
#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: DO_SET_MODE param1, HEARTBEAT.base_mode bit.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final[int] = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class ArduCopterMode(enum.IntEnum):
    """ArduCopter flight modes (ArduCopter/mode.h, ``Mode::Number``)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


ARDUCOPTER_MODES: Final[dict[int, str]] = {m.value: m.name for m in ArduCopterMode}


class Px4MainMode(enum.IntEnum):
    """PX4 main modes (px4_custom_mode.h, ``PX4_CUSTOM_MAIN_MODE_*``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4SubModeAuto(enum.IntEnum):
    """PX4 AUTO sub modes (px4_custom_mode.h, ``PX4_CUSTOM_SUB_MODE_AUTO_*``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode (``main << 16 | sub << 24``)."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def _px4_name(custom_mode: int) -> str:
    main, sub = px4_split(custom_mode)
    try:
        main_name = Px4MainMode(main).name
    except ValueError:
        return f"PX4 mode 0x{custom_mode:08x}"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4SubModeAuto(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return main_name


@dataclass(frozen=True)
class Stack:
    """One autopilot stack's vocabulary.

    Attributes
    ----------
    name : str
        ``generic``, ``ardupilot`` or ``px4`` (the ``--autopilot`` choices).
    autopilot : int
        HEARTBEAT.autopilot it reports (generic: MAV_AUTOPILOT_GENERIC 0).
    hold_modes : frozenset[int]
        custom_mode values in which a session may start: steady position hold.
    excite_mode : int
        The mode the excitation runs in (DIAG_HOVER, GUIDED, OFFBOARD).
    land_modes : frozenset[int]
        Modes that take the vehicle down; never overridden by the companion.
    offboard : bool
        True when the excitation is a yaw-rate setpoint in
        SET_POSITION_TARGET_LOCAL_NED (ardupilot, px4); False for offsets in
        SET_ACTUATOR_CONTROL_TARGET (generic).
    names : dict[int, str]
        Known custom_mode -> name (PX4 names are derived, see :meth:`mode_name`).
    """

    name: str
    autopilot: int
    hold_modes: frozenset[int]
    excite_mode: int
    land_modes: frozenset[int]
    offboard: bool
    names: dict[int, str]

    def mode_name(self, custom_mode: int | None) -> str:
        """Human name of a custom_mode on this stack ("mode N" when unknown)."""
        if custom_mode is None:
            return "unknown mode"
        if self.name == "px4":
            return _px4_name(custom_mode)
        return self.names.get(custom_mode, f"mode {custom_mode}")

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 that ask this stack for ``custom_mode``."""
        if self.name == "px4":
            main, sub = px4_split(custom_mode)
            return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0

    def mode_from_set_mode(self, param2: float, param3: float) -> int:
        """The custom_mode a received MAV_CMD_DO_SET_MODE asks for (inverse of the above)."""
        if self.name == "px4":
            return px4_custom_mode(int(param2), int(param3))
        return int(param2)

    def hold_names(self) -> str:
        """The hold modes by name, for refusal texts ("LOITER or POSHOLD")."""
        return " or ".join(self.mode_name(m) for m in sorted(self.hold_modes))


GENERIC: Final = Stack(
    name="generic",
    autopilot=mavlink.MAV_AUTOPILOT_GENERIC,
    hold_modes=frozenset({MODE_POSHOLD}),
    excite_mode=MODE_DIAG_HOVER,
    land_modes=frozenset({MODE_LAND}),
    offboard=False,
    names=MODE_NAMES,
)
ARDUPILOT: Final = Stack(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    hold_modes=frozenset({ArduCopterMode.LOITER.value, ArduCopterMode.POSHOLD.value}),
    excite_mode=ArduCopterMode.GUIDED.value,
    land_modes=frozenset(
        {
            ArduCopterMode.LAND.value,
            ArduCopterMode.RTL.value,
            ArduCopterMode.SMART_RTL.value,
            ArduCopterMode.AUTO_RTL.value,
        }
    ),
    offboard=True,
    names=ARDUCOPTER_MODES,
)
PX4: Final = Stack(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    hold_modes=frozenset(
        {
            px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER),
            px4_custom_mode(Px4MainMode.POSCTL),
        }
    ),
    excite_mode=px4_custom_mode(Px4MainMode.OFFBOARD),
    land_modes=frozenset(
        {
            px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LAND),
            px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.RTL),
            px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.PRECLAND),
        }
    ),
    offboard=True,
    names={},
)

STACKS: Final[dict[str, Stack]] = {s.name: s for s in (GENERIC, ARDUPILOT, PX4)}


def stack_for_autopilot(autopilot: int) -> Stack:
    """The stack a HEARTBEAT.autopilot value means (3 ardupilot, 12 px4, else generic)."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return PX4
    return GENERIC


def stack_named(name: str) -> Stack:
    """The stack called ``name``; ValueError for anything else."""
    try:
        return STACKS[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r} (one of {', '.join(STACKS)})") from None
