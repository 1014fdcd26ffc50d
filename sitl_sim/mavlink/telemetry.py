"""The MAVLink face's telemetry: streams, their builders and the ESC poll.

:class:`_Telemetry` builds each streamed message from the vehicle's state of
the instant (timestamps = simulated boot time), emits the streams that
:class:`sitl_sim.mavlink.streams.StreamSchedule` says are due, answers
MAV_CMD_SET_MESSAGE_INTERVAL, and runs the round-robin ESC poll
(``SIM_ESC_RATE``, :class:`sitl_sim.personality.esc.EscRoundRobin`).
"""

from __future__ import annotations

import math
from typing import Any, Final

from sitl_sim.esc_telemetry import EscTelemetryModel
from sitl_sim.mavlink.core import (
    _INT16_MAX,
    _UINT16_MAX,
    INTERNAL_LINK,
    ML,
    _clamp_int,
    _FaceCore,
    _finite,
)
from sitl_sim.mavlink.fastframe import Prepacked, lead_packer, prepack
from sitl_sim.mavlink.interface import _EscSample
from sitl_sim.personality.esc import EscRoundRobin

__all__ = ["DEFAULT_RATES_HZ", "ESC_RATE_PARAM", "N_ESCS"]

#: Default per-link stream rates [Hz, simulated time]. Modest: a ground station on
#: a radio does not want more; the companion raises ESC_STATUS and
#: ACTUATOR_OUTPUT_STATUS to 250 Hz on its own link.
DEFAULT_RATES_HZ: Final[dict[int, float]] = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    ML.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    ML.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    ML.MAVLINK_MSG_ID_ESC_STATUS: 10.0,
    ML.MAVLINK_MSG_ID_ESC_INFO: 1.0,
    ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
    ML.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    # The barometer (ArduPilot's EXTRA3 / SENSOR group; PX4 streams it too).
    ML.MAVLINK_MSG_ID_SCALED_PRESSURE: 2.0,
}


# MAV_SYS_STATUS_SENSOR bits the emulator claims, all healthy: gyro, accel, mag,
# baro, GPS, angular rate / attitude / position control, motor outputs, AHRS,
# battery. Ground stations and SDKs read them as "sensors present and calibrated".
_SENSORS: Final = (
    1 | 2 | 4 | 8 | 32 | (1 << 10) | (1 << 11) | (1 << 12) | (1 << 14) | (1 << 15) | (1 << 21)
) | (1 << 25)


# MAV_PROTOCOL_CAPABILITY: PARAM_FLOAT, COMMAND_INT, SET_ACTUATOR_TARGET, MAVLINK2.
_CAPABILITIES: Final = 2 | 8 | 32 | 8192


#: Internal schedule id of the round-robin ESC poll.
_ESC_POLL: Final = 0x10000

#: ESCs whose telemetry the face reports (ESC_STATUS carries four).
N_ESCS: Final = 4

ESC_RATE_PARAM: Final = "SIM_ESC_RATE"


_EARTH_RADIUS_M: Final = 6_378_137.0

_AOS: Final = ML.MAVLink_actuator_output_status_message
#: ACTUATOR_OUTPUT_STATUS's outputs (the length of its array).
_N_ACTUATORS: Final = 32

_INT32_MIN: Final = -(2**31)
_INT32_MAX: Final = 2**31 - 1


class _Telemetry(_FaceCore):
    """Stream scheduling and the message builders (the layer above :class:`_FaceCore`)."""

    def _emit_due(self, now: float) -> None:
        due = self._schedule.pop_due(now)
        if not due:
            return
        built: dict[int, Any] = {}
        packed: dict[int, tuple[bytes, int]] | None = None
        builders = self._builders
        fast = self._fast_framing
        links = self._links
        outbox = self._outbox
        system_id, component_id = self.system_id, self.component_id
        for link, msg_id in due:
            if link == INTERNAL_LINK:
                self._internal[msg_id]()
                continue
            msg = built.get(msg_id)
            if msg is None:
                msg = built[msg_id] = builders[msg_id]()
            if fast and type(msg) is Prepacked:
                # _send's fast path written out: a 250 Hz stream on two links is
                # a thousand frames per simulated second, and the call was a tenth
                # of each.
                state = links[link]
                encoder = state.encoder
                seq = encoder.seq
                frame = msg.frame(seq, system_id, component_id, encoder.signing)
                encoder.seq = (seq + 1) & 0xFF
                state.counters.tx_messages += 1
                outbox.append((link, frame))
            else:
                if packed is None:
                    packed = {}
                self._send(link, msg, packed)

    def _set_interval(self, link: int, p1: float, p2: float) -> tuple[int, str]:
        if not _finite(p1, p2):
            return ML.MAV_RESULT_DENIED, ""
        msg_id = int(p1)
        if msg_id not in self._builders:
            return self._refuse_stream(msg_id)
        now = self._vehicle.time_s
        if p2 == -1.0:
            self._schedule.set_interval(link, msg_id, None, now)
        elif p2 == 0.0:
            rate = self._default_rates.get(msg_id, 0.0)
            self._schedule.set_interval(link, msg_id, 1.0 / rate if rate > 0 else None, now)
        elif p2 > 0.0:
            self._schedule.set_interval(link, msg_id, p2 * 1e-6, now)
        else:
            return ML.MAV_RESULT_DENIED, ""
        return ML.MAV_RESULT_ACCEPTED, ""

    def _refuse_stream(self, msg_id: int) -> tuple[int, str]:
        """MAV_RESULT (and text) for SET_MESSAGE_INTERVAL of a message this face cannot stream."""
        return ML.MAV_RESULT_DENIED, ""

    def _boot_ms(self) -> int:
        return int(self._vehicle.time_s * 1000.0) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return round(self._vehicle.time_s * 1e6)

    def _geodetic(self) -> tuple[int, int, int, int]:
        """(lat 1e7 deg, lon 1e7 deg, alt AMSL mm, relative alt mm): flat earth at home."""
        north, east, down = self._vehicle.position_ned_m
        home = self._home
        lat = home.lat_deg + math.degrees(north / _EARTH_RADIUS_M)
        lon = home.lon_deg + math.degrees(
            east / (_EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg)))
        )
        rel_mm = _clamp_int(-down * 1000.0, -(2**31), 2**31 - 1)
        alt_mm = _clamp_int(home.alt_amsl_m * 1000.0 - down * 1000.0, -(2**31), 2**31 - 1)
        return round(lat * 1e7), round(lon * 1e7), alt_mm, rel_mm

    def _heartbeat(self) -> Any:
        vehicle = self._vehicle
        base_mode = (
            ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | ML.MAV_MODE_FLAG_STABILIZE_ENABLED
            | ML.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if vehicle.armed:
            base_mode |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        status = ML.MAV_STATE_ACTIVE if vehicle.armed else ML.MAV_STATE_STANDBY
        return prepack(
            ML.MAVLink_heartbeat_message,
            ML.MAV_TYPE_QUADROTOR,
            ML.MAV_AUTOPILOT_GENERIC,
            base_mode,
            int(vehicle.mode),
            status,
            3,
        )

    def _sys_status(self) -> Any:
        vehicle = self._vehicle
        return prepack(
            ML.MAVLink_sys_status_message,
            _SENSORS,
            _SENSORS,
            _SENSORS,
            0,
            _clamp_int(vehicle.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1),
            _clamp_int(vehicle.battery_current_a * 100.0, -1, _INT16_MAX),
            _clamp_int(vehicle.battery_remaining * 100.0, 0, 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _gps_raw_int(self) -> Any:
        lat, lon, alt, _ = self._geodetic()
        vn, ve, _ = self._vehicle.velocity_ned_m_s
        speed = math.hypot(vn, ve)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 0.2 else 0.0
        return prepack(
            ML.MAVLink_gps_raw_int_message,
            self._boot_us(),
            3,  # GPS_FIX_TYPE_3D_FIX
            lat,
            lon,
            alt,
            80,  # eph [cm] -> HDOP 0.8
            120,
            _clamp_int(speed * 100.0, 0, _UINT16_MAX - 1),
            _clamp_int(cog * 100.0, 0, 35999),
            14,
        )

    def _attitude(self) -> Any:
        roll, pitch, yaw = self._vehicle.attitude_rad
        p, q, r = self._vehicle.body_rates_rad_s
        return prepack(ML.MAVLink_attitude_message, self._boot_ms(), roll, pitch, yaw, p, q, r)

    def _local_position_ned(self) -> Any:
        x, y, z = self._vehicle.position_ned_m
        vx, vy, vz = self._vehicle.velocity_ned_m_s
        return prepack(ML.MAVLink_local_position_ned_message, self._boot_ms(), x, y, z, vx, vy, vz)

    def _global_position_int(self) -> Any:
        lat, lon, alt, rel = self._geodetic()
        vx, vy, vz = self._vehicle.velocity_ned_m_s
        yaw_deg = math.degrees(self._vehicle.attitude_rad[2]) % 360.0
        lim = _INT16_MAX
        return prepack(
            ML.MAVLink_global_position_int_message,
            self._boot_ms(),
            lat,
            lon,
            alt,
            rel,
            _clamp_int(vx * 100.0, -lim, lim),
            _clamp_int(vy * 100.0, -lim, lim),
            _clamp_int(vz * 100.0, -lim, lim),
            _clamp_int(yaw_deg * 100.0, 0, 35999),
        )

    def _extended_sys_state(self) -> Any:
        # vtol_state 0 = MAV_VTOL_STATE_UNDEFINED (not a VTOL).
        return prepack(ML.MAVLink_extended_sys_state_message, 0, int(self._vehicle.landed_state))

    def _battery_status(self) -> Any:
        vehicle = self._vehicle
        voltages = [_clamp_int(vehicle.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1)]
        voltages += [_UINT16_MAX] * 9
        return prepack(
            ML.MAVLink_battery_status_message,
            0,
            1,  # MAV_BATTERY_FUNCTION_ALL
            1,  # MAV_BATTERY_TYPE_LIPO
            _INT16_MAX,  # temperature unknown
            voltages,
            _clamp_int(vehicle.battery_current_a * 100.0, -1, _INT16_MAX),
            -1,
            -1,
            _clamp_int(vehicle.battery_remaining * 100.0, 0, 100),
        )

    def _esc_now(self, fresh: bool) -> _EscSample:
        # One noise draw per instant: two links streaming ESC_STATUS at the same
        # time see the same sample, as two ground stations behind one ESC would.
        now = self._vehicle.time_s
        cached = self._esc_cache
        if cached is None or (fresh and self._esc_cache_time_s != now):
            cached = self._esc_cache = self._esc_report()
            self._esc_cache_time_s = now
        return cached

    def set_esc_telemetry_model(self, model: EscTelemetryModel | None) -> None:
        """Apply an ESC telemetry model (a preset of :mod:`sitl_sim.esc_telemetry`) to the poll.

        The batch campaign's model, run one poll at a time (docs/TELEMETRY.md):
        the preset's order (round robin or all at once), mean current, slow EDT
        current frames, low-pass and wire quanta. The refresh rate stays the
        vehicle's SIM_ESC_RATE (0: every message a fresh sample, no model) and the
        stamps are the links' own. None: the default live model (round robin, mean
        current, no quanta beyond the message builders' wire formats).
        """
        self._esc_model = model
        self._configure_esc_rate()

    def _configure_esc_rate(self) -> None:
        """(Re)start the round-robin ESC poll at the vehicle's SIM_ESC_RATE (0: every sample)."""
        rate = (
            float(self._vehicle.get_param(ESC_RATE_PARAM))
            if ESC_RATE_PARAM in self._param_names
            else 0.0
        )
        now = self._vehicle.time_s
        if rate > 0.0:
            model = self._esc_model
            if model is not None:
                model = model.with_overrides(esc_rate_hz=rate)
            self._esc_rr = EscRoundRobin(N_ESCS, rate, self._vehicle.esc_sample(), model)
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, None, now)
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, self._esc_rr.poll_interval_s, now)
        else:
            self._esc_rr = None
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, None, now)

    def _esc_poll(self) -> None:
        if self._esc_rr is not None:
            average = getattr(self._vehicle, "esc_current_average", None)
            self._esc_rr.poll(self._vehicle.esc_sample(), average() if average else None)

    def _esc_status(self) -> Any:
        rr = self._esc_rr
        if rr is not None:
            held = rr.readings
            return prepack(
                ML.MAVLink_esc_status_message,
                0,
                round(rr.newest_time_s * 1e6),
                [_clamp_int(r.rpm, -(2**31), 2**31 - 1) for r in held],
                [r.voltage_v for r in held],
                [r.current_a for r in held],
            )
        # (_esc_now(fresh=True), written out: once per ESC_STATUS instant)
        now = self._vehicle.time_s
        sample = self._esc_cache
        if sample is None or self._esc_cache_time_s != now:
            sample = self._esc_cache = self._esc_report()
            self._esc_cache_time_s = now
        return prepack(
            ML.MAVLink_esc_status_message,
            0,
            round(sample.time_s * 1e6),
            # _clamp_int's value, without its call for the in-range (finite) value
            [
                round(v) if _INT32_MIN <= v <= _INT32_MAX else _clamp_int(v, _INT32_MIN, _INT32_MAX)
                for v in sample.rpm
            ],
            list(map(float, sample.voltage_v)),
            list(map(float, sample.current_a)),
        )

    def _esc_info(self) -> Any:
        sample = self._esc_now(fresh=False)
        temps = (
            sample.temperature_c
            if self._esc_rr is None
            else tuple(r.temperature_c for r in self._esc_rr.readings)
        )
        self._esc_info_counter = (self._esc_info_counter + 1) % (_UINT16_MAX + 1)
        return prepack(
            ML.MAVLink_esc_info_message,
            0,
            self._boot_us(),
            self._esc_info_counter,
            4,
            5,  # ESC_CONNECTION_TYPE_DSHOT
            0b1111,  # all four ESCs online
            [0, 0, 0, 0],
            [0, 0, 0, 0],
            [_clamp_int(t * 100.0, -_INT16_MAX, _INT16_MAX) for t in temps],
        )

    def _actuator_output_status(self) -> Any:
        # The mean command since the previous report where the vehicle keeps its
        # integral (SimVehicle.reported_outputs says why), else the last output.
        outputs = list(map(float, self._reported_outputs()))
        time_us = round(self._vehicle.time_s * 1e6)  # (_boot_us)
        n = len(outputs)
        if n > _N_ACTUATORS:
            raise ValueError("ACTUATOR_OUTPUT_STATUS: an array field has the wrong length")
        # (prepack's payload, without packing the unused outputs: lead_packer says why)
        return Prepacked(
            _AOS,
            lead_packer(_AOS, n)(time_us, 0b1111, *outputs),
            (time_us, 0b1111, outputs + [0.0] * (_N_ACTUATORS - n)),
        )

    def _scaled_pressure(self) -> Any:
        # press_abs [hPa], press_diff [hPa] (no airspeed sensor: 0), temperature
        # [cdegC], temperature_press_diff (extension, 0: not available).
        pressure_pa, temperature_c = self._vehicle.baro_sample()
        return prepack(
            ML.MAVLink_scaled_pressure_message,
            self._boot_ms(),
            pressure_pa * 0.01,
            0.0,
            _clamp_int(temperature_c * 100.0, -_INT16_MAX, _INT16_MAX),
            0,
        )

    def _home_position(self) -> Any:
        home = self._home
        return prepack(
            ML.MAVLink_home_position_message,
            round(home.lat_deg * 1e7),
            round(home.lon_deg * 1e7),
            round(home.alt_amsl_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._boot_us(),
        )

    def _autopilot_version(self) -> Any:
        return prepack(
            ML.MAVLink_autopilot_version_message,
            _CAPABILITIES,
            0x00010000 | 0xFF,  # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5349544C00000000 | self.system_id,  # "SITL" + sysid: stable per vehicle
        )
