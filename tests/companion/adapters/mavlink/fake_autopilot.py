"""A small pymavlink-based fake autopilot on a real UDP socket, for the vehicle-proxy tests.

It speaks like the emulator (docs/INTERFACES.md): system ``sysid``, component 1, HEARTBEAT,
streams set by MAV_CMD_SET_MESSAGE_INTERVAL, every COMMAND_LONG copy ACKed, and it
can be told to lose command copies, refuse commands, answer IN_PROGRESS first, answer
ACCEPTED before the result (as PX4 does DO_SET_MODE), or reboot. It is independent of
:mod:`companion.adapters.mavlink.link` (plain asyncio datagram endpoint + the dialect codec).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any

from rotorlink.dialect import MODE_POSHOLD, mavlink, new_codec

from .udp_peer import UdpPeer


@dataclass
class SeenCommand:
    command: int
    confirmation: int
    params: tuple[float, ...]
    target: tuple[int, int]


@dataclass
class FakeAutopilot:
    peer: UdpPeer
    sysid: int = 1
    autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC
    heartbeat_period_s: float = 0.1
    custom_mode: int = MODE_POSHOLD
    armed: bool = True
    boot_at_s: float = field(default_factory=time.monotonic)
    intervals_s: dict[int, float] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)
    commands: list[SeenCommand] = field(default_factory=list)
    drop_copies: dict[int, int] = field(default_factory=dict)
    results: dict[int, int] = field(default_factory=dict)
    in_progress_s: dict[int, float] = field(default_factory=dict)
    #: Commands first answered ACCEPTED, then with their result ``provisional_s`` later
    #: (PX4's DO_SET_MODE; measured 0.1-12 ms apart on the SITL).
    provisional: set[int] = field(default_factory=set)
    provisional_s: float = 0.05
    received: list[Any] = field(default_factory=list)
    silent: bool = False
    tasks: set[asyncio.Task[None]] = field(default_factory=set)

    @classmethod
    async def open(cls, companion_port: int, **kwargs: Any) -> FakeAutopilot:
        sysid = int(kwargs.get("sysid", 1))
        peer = await UdpPeer.open(codec=new_codec(sysid, 1))
        peer.target = ("127.0.0.1", companion_port)
        return cls(peer=peer, **kwargs)

    @property
    def codec(self) -> Any:
        return self.peer.codec

    def boot_s(self) -> float:
        return time.monotonic() - self.boot_at_s

    def reboot(self) -> None:
        """Forget every stream and restart the boot clock (as a power cycle does)."""
        self.boot_at_s = time.monotonic()
        self.intervals_s.clear()
        self.next_due_s.clear()

    def send(self, msg: Any) -> None:
        if not self.silent:
            self.peer.send(msg)

    def seen(self, command: int) -> list[SeenCommand]:
        return [c for c in self.commands if c.command == command]

    def intervals_requested(self) -> dict[int, float]:
        out: dict[int, float] = {}
        for c in self.seen(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL):
            out[int(c.params[0])] = c.params[1]
        return out

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._heartbeats())
            tg.create_task(self._streams())
            tg.create_task(self._inbox())

    async def _heartbeats(self) -> None:
        while True:
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self.armed:
                base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            self.send(
                self.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    self.autopilot,
                    base_mode,
                    self.custom_mode,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await asyncio.sleep(self.heartbeat_period_s)

    def _message(self, msg_id: int) -> Any:
        c = self.codec
        t_s = self.boot_s()
        t_us = int(t_s * 1e6)
        t_ms = int(t_s * 1e3)
        if msg_id == mavlink.MAVLINK_MSG_ID_ESC_STATUS:
            return c.esc_status_encode(
                0, t_us, [9000, 9100, 9200, 9300], [15.5] * 4, [10.0, 10.5, 11.0, 11.5]
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            return c.actuator_output_status_encode(t_us, 0xF, [0.5, 0.51, 0.52, 0.53] + [0.0] * 28)
        if msg_id == mavlink.MAVLINK_MSG_ID_ESC_INFO:
            return c.esc_info_encode(
                0, t_us, 1, 4, 1, 0xF, [0, 0, 4, 0], [0] * 4, [4512, 4600, 32767, 3000]
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return c.attitude_encode(t_ms, 0.01, -0.02, 1.5, 0.0, 0.0, 0.1)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return c.local_position_ned_encode(t_ms, 1.0, 2.0, -5.0, 0.1, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE:
            return c.scaled_pressure_encode(t_ms, 954.61, 0.0, 2250, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return c.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR)
        if msg_id == mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4:
            return c.esc_telemetry_1_to_4_encode(
                [40, 41, 42, 43],
                [1550] * 4,
                [1000, 1050, 1100, 1150],
                [0] * 4,
                [9000, 9100, 9200, 9300],
                [1] * 4,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return c.servo_output_raw_encode(
                t_us & 0xFFFFFFFF, 0, 1500, 1510, 1520, 2100, 0, 0, 0, 0
            )
        return None

    async def _streams(self) -> None:
        while True:
            now = time.monotonic()
            for msg_id, interval_s in list(self.intervals_s.items()):
                due = self.next_due_s.get(msg_id, now)
                if now >= due:
                    msg = self._message(msg_id)
                    if msg is not None:
                        self.send(msg)
                    self.next_due_s[msg_id] = max(due + interval_s, now - interval_s)
            await asyncio.sleep(0.002)

    async def _inbox(self) -> None:
        while True:
            msg = await self.peer.inbox.get()
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG" and msg.target_component in (0, 1):
                self._on_command(msg)

    def _on_command(self, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self.commands.append(
            SeenCommand(
                msg.command, msg.confirmation, params, (msg.target_system, msg.target_component)
            )
        )
        if self.drop_copies.get(msg.command, 0) > 0:
            self.drop_copies[msg.command] -= 1
            return
        result = self.results.get(msg.command, mavlink.MAV_RESULT_ACCEPTED)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval_us = int(msg.param1), msg.param2
                if interval_us > 0:
                    self.intervals_s[msg_id] = interval_us * 1e-6
                else:
                    self.intervals_s.pop(msg_id, None)
            elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(msg.param2)
        delay_s = self.in_progress_s.get(msg.command)
        ack = self.codec.command_ack_encode
        who = (msg.get_srcSystem(), msg.get_srcComponent())
        if delay_s is None and msg.command not in self.provisional:
            self.send(ack(msg.command, result, 0, 0, *who))
            return

        async def finish() -> None:
            if delay_s is None:  # provisional
                await asyncio.sleep(self.provisional_s)
                self.send(ack(msg.command, result, 0, 0, *who))
                return
            await asyncio.sleep(delay_s)
            self.send(ack(msg.command, mavlink.MAV_RESULT_IN_PROGRESS, 60, 0, *who))
            await asyncio.sleep(delay_s)
            self.send(ack(msg.command, result, 100, 0, *who))

        if delay_s is None:
            self.send(ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *who))
        else:
            self.send(ack(msg.command, mavlink.MAV_RESULT_IN_PROGRESS, 10, 0, *who))
        task = asyncio.get_running_loop().create_task(finish())
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)

    def of_type(self, msg_type: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == msg_type]

    def close(self) -> None:
        for task in self.tasks:
            task.cancel()
        self.peer.close()
