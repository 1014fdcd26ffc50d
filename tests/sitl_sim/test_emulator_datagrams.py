"""Several frames per UDP datagram: every client parses every frame of the emulator's batches.

The real ``quad-sitl run`` process sends to a relay in this process, which forwards
each datagram unchanged to the client under test and its replies back, and keeps
what it forwarded. The emulator streams ESC_STATUS and ACTUATOR_OUTPUT_STATUS at
250 Hz (requested by the relay) besides its default telemetry; at ``--speedup 2``
one flush holds several frames. Each client must have parsed every frame that
travelled in a multi-frame datagram during the recorded window: pymavlink
(``mavutil.mavlink_connection('udpin:...')``), MAVSDK (its native binding,
``mavsdk.asyncio``, through the MavlinkDirect plugin) and the companion's own
``UdpLink`` (fast-path decoder and bare-payload receivers). MAVProxy is not
installed on this machine; its interoperability test (test_emulator_mavproxy.py)
skips, and it is not tested here.

With ``--datagrams single`` (and a link's ``,single``) every datagram is one frame.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from companion.adapters.mavlink.fastpath import split_frames, wire_layout
from harness.mavclient import RECEIVE_BUFFER_BYTES, free_udp_port
from rotorlink.dialect import mavlink, new_codec
from tests.sitl_sim.conftest import STARTUP_S, Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

ML: Any = mavlink
ESC_STATUS = 291
ACTUATOR_OUTPUT_STATUS = 375
HOT = {ESC_STATUS: "ESC_STATUS", ACTUATOR_OUTPUT_STATUS: "ACTUATOR_OUTPUT_STATUS"}
SPEEDUP = "2"
WINDOW_S = 3.0
#: How long the client may take, after the window, to hand over what it received.
SETTLE_S = 2.0


class Relay(threading.Thread):
    """emulator <-> relay <-> client over real UDP sockets, every datagram unchanged.

    ``port`` is where the emulator's ``--out udp:`` link sends; the client gets the
    datagrams at ``client_port`` from a second socket, and its replies go back to the
    emulator. While :attr:`recording`, each datagram from the emulator is kept.
    """

    def __init__(self, client_port: int) -> None:
        super().__init__(daemon=True)
        self.up = self._socket()
        self.down = self._socket()
        self.port = int(self.up.getsockname()[1])
        self.client = ("127.0.0.1", client_port)
        self.emulator: tuple[str, int] | None = None
        self.recording = False
        self.recorded: list[bytes] = []
        self.hot_seen = 0
        self._halt = threading.Event()
        self._mav = new_codec(254, 190)

    @staticmethod
    def _socket() -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        sock.bind(("127.0.0.1", 0))
        return sock

    def run(self) -> None:
        while not self._halt.is_set():
            ready, _, _ = select.select([self.up, self.down], [], [], 0.05)
            for sock in ready:
                with contextlib.suppress(OSError):  # ICMP unreachable before the client binds
                    data, addr = sock.recvfrom(65536)
                    if sock is self.up:
                        self.emulator = addr
                        if self.recording:
                            self.recorded.append(data)
                        self.hot_seen += sum(1 for f in split_frames(data) or [] if _id(f) in HOT)
                        self.down.sendto(data, self.client)
                    elif self.emulator is not None:
                        self.up.sendto(data, self.emulator)

    def request_hot_streams(self) -> None:
        """SET_MESSAGE_INTERVAL 250 Hz for ESC_STATUS and ACTUATOR_OUTPUT_STATUS."""
        assert self.emulator is not None
        for msg_id in HOT:
            cmd = ML.MAVLink_command_long_message(1, 1, 511, 0, msg_id, 4000, 0, 0, 0, 0, 0)
            self.up.sendto(cmd.pack(self._mav), self.emulator)
            self._mav.seq = (self._mav.seq + 1) % 256

    def stop(self) -> None:
        self._halt.set()
        self.join(5)
        self.up.close()
        self.down.close()


def _id(frame: bytes) -> int:
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def _time_usec(frame: bytes) -> int:
    # Both hot messages start with their uint64 time_usec on the wire.
    body = frame[10 : 10 + frame[1]] + bytes(8)
    return int(struct.unpack_from("<Q", body)[0])


def _batched_frames(relay: Relay) -> list[bytes]:
    """Every frame that travelled in a multi-frame datagram while recording."""
    out: list[bytes] = []
    for data in relay.recorded:
        frames = split_frames(data)
        assert frames is not None, "the emulator sent something that is not whole frames"
        if len(frames) > 1:
            out += frames
    return out


def _hot_keys(frames: list[bytes]) -> set[tuple[str, int]]:
    return {(HOT[_id(f)], _time_usec(f)) for f in frames if _id(f) in HOT}


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _record(relay: Relay) -> None:
    """Streams up, then the recording window."""
    _wait(lambda: relay.emulator is not None, STARTUP_S, "the emulator's first datagram")
    relay.request_hot_streams()
    start = relay.hot_seen
    _wait(lambda: relay.hot_seen - start > 200, 30, "the 250 Hz streams")
    relay.recording = True
    time.sleep(WINDOW_S)
    relay.recording = False


def _check(relay: Relay, got_hot: set[tuple[str, int]]) -> list[bytes]:
    batched = _batched_frames(relay)
    multi = [d for d in relay.recorded if len(split_frames(d) or []) > 1]
    # Batches really happened: most datagrams carry several frames.
    assert len(multi) > 0.5 * len(relay.recorded) and len(multi) > 100
    want = _hot_keys(batched)
    assert len(want) > 0.8 * 2 * 250 * float(SPEEDUP) * WINDOW_S
    missing = want - got_hot
    assert not missing, f"{len(missing)} of {len(want)} batched hot frames not parsed"
    return batched


Start = Callable[..., tuple[Emulator, Relay]]


@pytest.fixture
def relayed(start_emulator: Callable[..., Emulator]) -> Iterator[Start]:
    """``relayed(client_port, *args, link_option="")``: an emulator whose one link goes
    through a :class:`Relay` to the client at ``client_port``."""
    relays: list[Relay] = []

    def start(client_port: int, *args: str, link_option: str = "") -> tuple[Emulator, Relay]:
        relay = Relay(client_port)
        relay.start()
        relays.append(relay)
        out = ["--out", f"udp:127.0.0.1:{relay.port}{link_option}"]
        emu = start_emulator("--speedup", SPEEDUP, *out, *args, outs=[])
        return emu, relay

    yield start
    for relay in relays:
        relay.stop()


def test_pymavlink_parses_every_frame_of_a_batched_datagram(
    relayed: Start,
) -> None:
    from pymavlink import mavutil

    port = free_udp_port()
    conn: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    emu, relay = relayed(port)
    got: list[bytes] = []
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None and msg.get_type() != "BAD_DATA":
                got.append(bytes(msg.get_msgbuf()))

    reader = threading.Thread(target=receive, daemon=True)
    reader.start()
    try:
        _record(relay)
        time.sleep(SETTLE_S)
    except BaseException:
        print(emu.stderr())
        raise
    finally:
        stop.set()
        reader.join(5)
        conn.close()
    batched = _check(relay, _hot_keys(got))
    # Every batched frame, whatever its type, byte for byte.
    received = set(got)
    missing = [f for f in batched if f not in received]
    assert not missing, f"pymavlink missed {len(missing)} of {len(batched)} batched frames"


def test_mavsdk_parses_every_frame_of_a_batched_datagram(
    relayed: Start,
) -> None:
    pytest.importorskip("mavsdk.asyncio", reason="mavsdk >= 4 not installed")
    port = free_udp_port()
    got: set[tuple[str, int]] = set()

    async def main() -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            emu, relay = relayed(port)
            try:
                system = await sdk.first_autopilot(timeout_s=STARTUP_S)
                assert system is not None, "MAVSDK saw no autopilot"
                direct = MavlinkDirectAsync(system)

                async def collect(name: str) -> None:
                    async for message in direct.subscribe_message(name):
                        got.add((name, int(json.loads(message.fields_json)["time_usec"])))

                tasks = [asyncio.create_task(collect(name)) for name in HOT.values()]
                await asyncio.sleep(0.5)  # subscribed before the window opens
                await asyncio.to_thread(_record, relay)
                await asyncio.sleep(SETTLE_S)
                for task in tasks:
                    task.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)
            except BaseException:
                print(emu.stderr())
                raise
            _check(relay, got)

    asyncio.run(main())


def test_companion_link_parses_every_frame_of_a_batched_datagram(
    relayed: Start,
) -> None:
    from companion.adapters.mavlink.link import UdpLink, open_link

    got: set[tuple[str, int]] = set()
    objects: list[bytes] = []
    slow_hot = 0

    async def main() -> None:
        nonlocal slow_hot
        async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
            assert isinstance(link, UdpLink)
            for msg_id, name in HOT.items():
                at = wire_layout(msg_id)["time_usec"]
                assert isinstance(at, int)

                def values(
                    src: int, comp: int, v: tuple[Any, ...], name: str = name, at: int = at
                ) -> None:
                    got.add((name, int(v[at])))

                link.set_values_receiver(msg_id, values)

            def message(msg: Any) -> None:
                nonlocal slow_hot
                if msg.get_msgId() in HOT:
                    slow_hot += 1  # the hot ones must take the bare-payload path
                    got.add((msg.get_type(), int(msg.time_usec)))
                objects.append(bytes(msg.get_msgbuf()))

            link.set_receiver(message)
            emu, relay = relayed(link.local_address[1])
            try:
                await asyncio.to_thread(_record, relay)
                await asyncio.sleep(SETTLE_S)
            except BaseException:
                print(emu.stderr())
                raise
            batched = _check(relay, got)
            assert slow_hot == 0
            received = set(objects)
            others = [f for f in batched if _id(f) not in HOT]
            assert others and all(f in received for f in others)
            assert link.stats.bad == 0

    asyncio.run(main())


@pytest.mark.parametrize(
    ("args", "link_option"),
    [(("--datagrams", "single"), ""), ((), ",single")],
    ids=["--datagrams single", "link ,single"],
)
def test_single_datagrams_carry_one_frame_each(
    relayed: Start, args: tuple[str, ...], link_option: str
) -> None:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        emu, relay = relayed(int(sink.getsockname()[1]), *args, link_option=link_option)
        try:
            _record(relay)
        except BaseException:
            print(emu.stderr())
            raise
    finally:
        sink.close()
    assert len(relay.recorded) > 1000
    assert all(len(split_frames(d) or []) == 1 for d in relay.recorded)
