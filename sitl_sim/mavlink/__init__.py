"""The emulator's MAVLink face, as a sans-I/O core.

:class:`MavlinkVehicle` wraps one simulated vehicle and ``n`` numbered links.
Datagrams go in with :meth:`MavlinkVehicle.receive`, simulated time moves with
:meth:`MavlinkVehicle.advance_to`, and the frames to send come out of
:meth:`MavlinkVehicle.drain` as ``(link, bytes)``. No sockets, no clock: the
adapter (:mod:`sitl_sim.emulator`) owns both, which is what lets the unit tests
drive the protocol deterministically and the benchmark measure it alone.

What it does, as an autopilot does:

- routing between links (MAVLink's routing rules: broadcast and untargeted
  messages go to every other link, targeted ones to the link their target was
  last heard on; messages for another component are forwarded, not acted on),
- telemetry streams at rates set by ``MAV_CMD_SET_MESSAGE_INTERVAL`` per link,
  scheduled in simulated time, timestamps = simulated boot time,
- the commands of docs/INTERFACES.md (every copy ACKed, the vehicle acts idempotently),
- the parameter protocol, DIAG_HOVER offset intake, companion heartbeats,
- MAVLink 2 signing: with a key, every frame out is signed and everything in
  except heartbeats and radio status must carry a valid signature.

Garbage, truncated frames, CRC errors, unknown ids and wrong targets are
counted and dropped; nothing a peer sends can raise out of :meth:`receive`.

The package, one job a module: :mod:`.vehicle` (:class:`MavlinkVehicle`, intake
and simulated time), :mod:`.commands`, :mod:`.params`, :mod:`.telemetry`
(streams, builders, ESC poll), :mod:`.core` (links, sending), :mod:`.interface`
(:class:`VehicleLike`, :class:`HomePosition`, :class:`LinkCounters`),
:mod:`.streams` (the stream schedule) and :mod:`.fastframe` (framing of
pre-packed payloads, signed or not, byte-identical to pymavlink's).
``from sitl_sim.mavlink import ...`` gives the public names.
"""

from __future__ import annotations

from sitl_sim.mavlink.interface import DEFAULT_HOME, HomePosition, LinkCounters, VehicleLike
from sitl_sim.mavlink.telemetry import DEFAULT_RATES_HZ
from sitl_sim.mavlink.vehicle import MavlinkVehicle

__all__ = [
    "DEFAULT_HOME",
    "DEFAULT_RATES_HZ",
    "HomePosition",
    "LinkCounters",
    "MavlinkVehicle",
    "VehicleLike",
]
