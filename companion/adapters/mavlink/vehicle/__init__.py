"""The vehicle proxy: our side of the MAVLink conversation with the autopilot.

::

    async with open_link(url, source_system=1) as link:
        async with open_vehicle(link, VehicleConfig()) as vehicle:
            await vehicle.wait_detected(timeout_s=10)
            with vehicle.subscribe() as reports:
                async for report in reports:      # companion.telemetry reports
                    ...                           # (and CommandRequest)
            result = await vehicle.set_mode(MODE_DIAG_HOVER)   # MAV_RESULT
            vehicle.send_offsets([0.01, -0.01, 0.01, -0.01])

What it does
------------
- Sends our HEARTBEAT (ONBOARD_CONTROLLER, autopilot INVALID, component 191) every
  ``heartbeat_period_s``; from detection on with the vehicle's system id (before
  it, with ``target_system`` or the link's ``source_system``, so that a router that
  waits to hear from us starts forwarding).
- Detects the vehicle: the first HEARTBEAT from component 1 whose autopilot is not
  INVALID (or from ``target_system`` when configured); adopts its system id.
- Requests its streams with MAV_CMD_SET_MESSAGE_INTERVAL: ESC_STATUS and
  ACTUATOR_OUTPUT_STATUS at ``fast_rate_hz`` (default 200 Hz), ATTITUDE,
  LOCAL_POSITION_NED and EXTENDED_SYS_STATE at ``slow_rate_hz``, ESC_INFO at
  ``esc_info_rate_hz``, SCALED_PRESSURE (the barometer: pressure and air
  temperature, the session's air density) at ``air_data_rate_hz`` on every
  stack; for an ArduPilot vehicle also ESC_TELEMETRY_1_TO_4 and SERVO_OUTPUT_RAW.
  GLOBAL_POSITION_INT, which every stack streams by itself, is translated but
  not requested (its altitude is the air density's fallback without a barometer).
  It asks again, with backoff, for any stream that goes silent, and for all of
  them after a reboot (a heartbeat gap longer than ``vehicle_timeout_s``, or the
  vehicle's boot time going backwards).
- Translates messages into :mod:`companion.telemetry` reports and hands them to
  subscribers (bounded, drop-oldest for telemetry; acks, statustexts and incoming
  commands are never dropped for telemetry) and to registered callbacks.
- Sends commands with MAVSDK's confirmation handling (see :meth:`Vehicle.command_long`).

Layout
------
One class, :class:`Vehicle`, built up in layers, each in its own module: state,
send, commands, decode and proxy each define a base class of the next (proxy's
is ``Vehicle``); config and subscriptions hold the types they share. The names
are the public ones::

    config.py         VehicleConfig
    subscriptions.py  CommandRequest, VehicleReport, Subscription (bounded queues)
    state.py          what the proxy knows (detection, stack, clocks) and its fan-out
                      (subscribe, add_listener, latest); message ids
    send.py           the fire-and-forget senders (heartbeat, offsets, statustext, ...)
    commands.py       COMMAND_LONG with ACK/retry, set_mode, parameters, stream requests
                      and their supervision
    decode.py         the receive path: MAVLink message -> companion.telemetry report
    proxy.py          Vehicle (life cycle: receive, heartbeat, supervise) and open_vehicle

Every module logs to ``companion.adapters.mavlink.vehicle``.
"""

from __future__ import annotations

from companion.adapters.mavlink.vehicle.config import VehicleConfig
from companion.adapters.mavlink.vehicle.decode import scaled_pressure_report
from companion.adapters.mavlink.vehicle.proxy import Vehicle, open_vehicle
from companion.adapters.mavlink.vehicle.send import POSITION_YAW_RATE_TYPE_MASK
from companion.adapters.mavlink.vehicle.state import (
    ID_ACTUATOR_OUTPUT_STATUS,
    ID_ATTITUDE,
    ID_ESC_INFO,
    ID_ESC_STATUS,
    ID_ESC_TELEMETRY_1_TO_4,
    ID_EXTENDED_SYS_STATE,
    ID_HEARTBEAT,
    ID_LOCAL_POSITION_NED,
    ID_SCALED_PRESSURE,
    ID_SERVO_OUTPUT_RAW,
)
from companion.adapters.mavlink.vehicle.subscriptions import (
    CommandRequest,
    Subscription,
    VehicleReport,
)

__all__ = [
    "ID_ACTUATOR_OUTPUT_STATUS",
    "ID_ATTITUDE",
    "ID_ESC_INFO",
    "ID_ESC_STATUS",
    "ID_ESC_TELEMETRY_1_TO_4",
    "ID_EXTENDED_SYS_STATE",
    "ID_HEARTBEAT",
    "ID_LOCAL_POSITION_NED",
    "ID_SCALED_PRESSURE",
    "ID_SERVO_OUTPUT_RAW",
    "POSITION_YAW_RATE_TYPE_MASK",
    "CommandRequest",
    "Subscription",
    "Vehicle",
    "VehicleConfig",
    "VehicleReport",
    "open_vehicle",
    "scaled_pressure_report",
]
