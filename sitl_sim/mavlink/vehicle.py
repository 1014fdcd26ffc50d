"""The emulator's MAVLink face: :class:`MavlinkVehicle`, a sans-I/O core.

Built in layers, each a module of this package: :mod:`.core` (links, outbox,
sending), :mod:`.telemetry` (streams and their builders, the ESC poll),
:mod:`.params` (the parameter protocol), :mod:`.commands` (COMMAND_LONG /
COMMAND_INT), and here the vehicle's life cycle: its state, simulated time,
intake (parse, route, dispatch), companion heartbeats and DIAG_HOVER offsets.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from rotorlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    new_codec,
)
from sitl_sim.mavlink.commands import _Commands
from sitl_sim.mavlink.core import ML, _allow_unsigned, _finite, _Link, _reset_parser
from sitl_sim.mavlink.fastframe import FAST_FRAMING
from sitl_sim.mavlink.interface import DEFAULT_HOME, HomePosition, VehicleLike
from sitl_sim.mavlink.streams import DUE_SLACK_S, StreamSchedule
from sitl_sim.mavlink.telemetry import _ESC_POLL, DEFAULT_RATES_HZ

__all__ = ["MavlinkVehicle"]


class MavlinkVehicle(_Commands):
    """One simulated vehicle behind ``n_links`` MAVLink links (sans-I/O).

    Parameters
    ----------
    vehicle
        The simulated vehicle; this object is the only one that advances it.
    n_links
        Number of links, numbered ``0 .. n_links - 1``.
    system_id
        MAVLink system id of the vehicle (component id is 1, AUTOPILOT1).
    signing_key
        32-byte MAVLink 2 secret key, or None for no signing.
    signing_timestamp
        Initial signing timestamp (10 us since 2015, from the wall clock: the
        adapter passes it, this core has no clock). Incoming streams whose
        timestamps are more than a minute older are rejected as replays.
    home
        Geodetic origin for GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION.
    rates_hz
        Default stream rates per message id (simulated Hz), for every link.

    Notes
    -----
    The autopilot personalities (:mod:`sitl_sim.personality`) subclass this
    face: :attr:`stack` says how MAV_CMD_DO_SET_MODE encodes a mode, and they
    replace builders, handlers and default rates after ``__init__``. With the
    vehicle's ``SIM_ESC_RATE`` > 0, ESC values are refreshed round-robin
    (:class:`sitl_sim.personality.esc.EscRoundRobin`), one ESC per poll.
    """

    def __init__(
        self,
        vehicle: VehicleLike,
        *,
        n_links: int,
        system_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        home: HomePosition = DEFAULT_HOME,
        rates_hz: dict[int, float] | None = None,
    ) -> None:
        if n_links < 1:
            raise ValueError("at least one link is needed")
        if not 1 <= system_id <= 255:
            raise ValueError(f"system id must be 1..255, got {system_id}")
        self._vehicle = vehicle
        self.system_id = system_id
        self.component_id = AUTOPILOT_COMPONENT_ID
        self._home = home
        self._signing_key = signing_key
        self._fast_framing = FAST_FRAMING
        self._links = []
        for index in range(n_links):
            parser = new_codec(system_id, self.component_id)
            encoder = new_codec(system_id, self.component_id)
            if signing_key is not None:
                for mav in (parser, encoder):
                    mav.signing.secret_key = signing_key
                    mav.signing.timestamp = signing_timestamp
                    mav.signing.link_id = index
                encoder.signing.sign_outgoing = True
                parser.signing.allow_unsigned_callback = _allow_unsigned
            self._links.append(_Link(parser, encoder))
        self._routes = {}  # (sysid, compid) -> link last heard on
        self._outbox = []
        self._schedule = StreamSchedule()
        self._default_rates = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        now = vehicle.time_s
        for link in range(n_links):
            for msg_id, rate in self._default_rates.items():
                if rate > 0:
                    self._schedule.set_interval(link, msg_id, 1.0 / rate, now)
        self._builders = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            ML.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            ML.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            ML.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            ML.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            ML.MAVLINK_MSG_ID_ESC_STATUS: self._esc_status,
            ML.MAVLINK_MSG_ID_ESC_INFO: self._esc_info,
            ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            ML.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            ML.MAVLINK_MSG_ID_SCALED_PRESSURE: self._scaled_pressure,
        }
        # Resolved once, not per message: both are built at 250 Hz on the companion's link.
        self._esc_report = getattr(vehicle, "esc_report", vehicle.esc_sample)
        self._reported_outputs = getattr(vehicle, "reported_outputs", vehicle.actuator_outputs)
        self._esc_cache = None
        self._esc_cache_time_s = math.nan
        self._esc_info_counter = 0
        self._statustext_id = 0
        self._log_counts = {}
        self._handlers = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            ML.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            ML.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            ML.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            ML.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            ML.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            ML.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            ML.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            ML.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_set_actuator_control_target,
        }
        self._param_names = list(vehicle.param_names())
        self._internal = {_ESC_POLL: self._esc_poll}
        self._commands = {}
        self._esc_rr = None
        self._esc_model = None
        self._configure_esc_rate()

    def advance_to(self, target_time_s: float, max_chunk_s: float = 0.01) -> None:
        """Advance the vehicle to ``target_time_s``, emitting every stream due on the way.

        The vehicle is stepped in whole physics steps, stopping at each stream's
        due time so that every message carries the state of its own instant.
        ``max_chunk_s`` bounds one physics call so that a long advance still
        interleaves telemetry the way a real flight controller would.
        """
        vehicle = self._vehicle
        schedule = self._schedule
        dt = vehicle.physics_dt_s
        last_s = target_time_s - 0.5 * dt
        ceil = math.ceil
        # One turn per stream instant (250 Hz streams make it the face's commonest
        # path): min() and max() written out, the events popped here.
        now = vehicle.time_s
        if schedule.next_due_s() <= now + DUE_SLACK_S:  # (else _emit_due has nothing to do)
            self._emit_due(now)
        while now < last_s:
            stop = schedule.next_due_s()
            if target_time_s < stop:
                stop = target_time_s
            if now + max_chunk_s < stop:
                stop = now + max_chunk_s
            steps = ceil((stop - now) / dt - 1e-6)
            vehicle.advance((steps if steps > 1 else 1) * dt)
            events = vehicle.pop_events()
            if events:
                self._emit_events(events)
            now = vehicle.time_s
            self._emit_due(now)

    def receive(self, link: int, datagram: bytes) -> None:
        """Take one datagram that arrived on ``link``: parse, route, act.

        Never raises on anything a peer can send.
        """
        state = self._links[link]
        counters = state.counters
        counters.rx_datagrams += 1
        parser = state.parser
        _reset_parser(parser)
        try:
            msg = parser.parse_char(datagram)
            while msg is not None:
                self._dispatch(link, msg)
                msg = parser.parse_char(b"")
        except Exception:
            # pymavlink's robust mode should not raise; if a corner of it does,
            # the link lives on and the log says where.
            counters.rx_errors += 1
            self._log_limited(link, "parser", logging.ERROR, "parser raised", exc=True)
        finally:
            _reset_parser(parser)

    def _dispatch(self, link: int, msg: Any) -> None:
        counters = self._links[link].counters
        msg_id = msg.get_msgId()
        if msg_id < 0:  # MAVLink_bad_data
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason:
                counters.rx_rejected_signature += 1
                self._log_limited(
                    link, "signature", logging.WARNING, "rejected unsigned or badly signed frame"
                )
            else:
                counters.rx_bad += 1
                self._log_limited(link, "bad", logging.DEBUG, f"bad data: {reason}")
            return
        counters.rx_messages += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.system_id, self.component_id):
            return  # our own frame looped back (or an impostor): never act or forward
        self._routes[src] = link
        if isinstance(msg, ML.MAVLink_unknown):
            counters.rx_unknown += 1
            if self._signing_key is not None:
                # pymavlink checks signatures only on ids it knows: an unknown id
                # on a signed link is unauthenticated, so it is not passed on.
                return
        for_us = self._route(link, msg)
        if not for_us:
            return
        handler = self._handlers.get(msg_id)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception:
            counters.rx_errors += 1
            self._log_limited(
                link,
                f"handler{msg_id}",
                logging.ERROR,
                f"handling {msg.get_type()} failed",
                exc=True,
            )
        self._emit_events()

    def _route(self, link: int, msg: Any) -> bool:
        """Forward ``msg`` per MAVLink routing; return whether it is also for this vehicle."""
        target_system = int(getattr(msg, "target_system", 0) or 0)
        target_component = int(getattr(msg, "target_component", 0) or 0)
        out: list[int]
        if target_system == 0:
            out = [i for i in range(len(self._links)) if i != link]
            for_us = True
        else:
            if target_component == 0:
                links = {via for (sysid, _), via in self._routes.items() if sysid == target_system}
            else:
                known = self._routes.get((target_system, target_component))
                links = set() if known is None else {known}
            out = sorted(links - {link})
            for_us = target_system == self.system_id and target_component in (0, self.component_id)
        if out:
            frame = bytes(msg.get_msgbuf())
        for i in out:
            self._outbox.append((i, frame))
            self._links[i].counters.forwarded_out += 1
        return for_us

    def _on_heartbeat(self, link: int, msg: Any) -> None:
        if (
            msg.get_srcSystem() != self.system_id
            or msg.get_srcComponent() != COMPANION_COMPONENT_ID
        ):
            return
        # Unsigned heartbeats pass a signed link (to be seen), but only a signed one
        # may keep DIAG_HOVER alive: liveness of the companion is a safety input.
        if self._signing_key is None or getattr(msg, "_signed", False):
            self._vehicle.companion_heartbeat()

    def _on_set_actuator_control_target(self, link: int, msg: Any) -> None:
        if msg.group_mlx != ACTUATOR_GROUP_DIAG:
            return
        offsets = [float(c) for c in msg.controls[:4]]
        if not _finite(*offsets):
            self._log_limited(link, "offsets", logging.WARNING, "non-finite offsets dropped")
            return
        self._vehicle.submit_offsets(offsets)

    def _on_timesync(self, link: int, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(
                link, ML.MAVLink_timesync_message(round(self._vehicle.time_s * 1e9), msg.ts1)
            )
