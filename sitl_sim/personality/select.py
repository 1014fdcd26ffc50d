"""``--autopilot NAME``: build the MAVLink face of the chosen personality."""

from __future__ import annotations

from typing import Final

from rotorlink.stacks import STACKS
from sitl_sim.mavlink import HomePosition, MavlinkVehicle
from sitl_sim.vehicle import SimVehicle

__all__ = ["AUTOPILOTS", "build_face"]

#: The ``--autopilot`` choices (generic is the default and the emulator's own protocol).
AUTOPILOTS: Final = tuple(STACKS)


def build_face(
    autopilot: str,
    sim: SimVehicle,
    *,
    n_links: int,
    system_id: int = 1,
    signing_key: bytes | None = None,
    signing_timestamp: int = 0,
    home: HomePosition,
    esc_rate_hz: float | None = None,
) -> MavlinkVehicle:
    """The MAVLink face (sans-I/O core) of ``sim`` speaking as ``autopilot``.

    Parameters
    ----------
    autopilot
        ``generic``, ``ardupilot`` or ``px4``.
    sim
        The simulated vehicle.
    n_links, system_id, signing_key, signing_timestamp, home
        As :class:`sitl_sim.mavlink.MavlinkVehicle`.
    esc_rate_hz
        SIM_ESC_RATE [Hz] (None: the personality's default: generic 0 = every
        sample, ardupilot 10, px4 20).

    Raises
    ------
    ValueError
        An unknown autopilot, or an ESC rate out of range.
    """
    face: MavlinkVehicle
    if autopilot == "generic":
        if esc_rate_hz is not None:
            sim.set_param("SIM_ESC_RATE", esc_rate_hz)
        face = MavlinkVehicle(
            sim,
            n_links=n_links,
            system_id=system_id,
            signing_key=signing_key,
            signing_timestamp=signing_timestamp,
            home=home,
        )
        return face
    if autopilot == "ardupilot":
        from sitl_sim.personality.ardupilot import ArduCopterFace, ArduCopterVehicle

        copter = ArduCopterVehicle(sim)
        if esc_rate_hz is not None:
            copter.set_param("SIM_ESC_RATE", esc_rate_hz)
        face = ArduCopterFace(
            copter,
            n_links=n_links,
            system_id=system_id,
            signing_key=signing_key,
            signing_timestamp=signing_timestamp,
            home=home,
        )
        return face
    if autopilot == "px4":
        from sitl_sim.personality.px4 import Px4Face, Px4Vehicle

        px4 = Px4Vehicle(sim)
        if esc_rate_hz is not None:
            px4.set_param("SIM_ESC_RATE", esc_rate_hz)
        face = Px4Face(
            px4,
            n_links=n_links,
            system_id=system_id,
            signing_key=signing_key,
            signing_timestamp=signing_timestamp,
            home=home,
        )
        return face
    raise ValueError(f"unknown autopilot {autopilot!r} (one of {', '.join(AUTOPILOTS)})")
