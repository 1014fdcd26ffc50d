"""The asyncio link over real UDP / TCP sockets and a real pty, and the in-memory link."""

from __future__ import annotations

import asyncio
import hashlib
import os
import random
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

import pytest
from pymavlink.dialects.v20 import common as pymavlink_common

from companion.adapters.mavlink.link import ConnectUrl, Link, UdpLink, open_link, parse_connect_url
from companion.adapters.mavlink.memory import memory_link_pair
from companion.adapters.mavlink.signing import enable_signing, load_signing_key
from companion.errors import ConfigError, LinkError, SigningError
from rotorlink.dialect import COMPANION_COMPONENT_ID, MODE_POSHOLD, mavlink, new_codec

from .udp_peer import UdpPeer

T = TypeVar("T")
KEY = hashlib.sha256(b"rotor-health test key").digest()


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 20.0) -> T:
    async def bounded() -> T:
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


async def until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110 - polling counters of the code under test
            await asyncio.sleep(0.005)


def heartbeat(codec: Any, custom_mode: int = MODE_POSHOLD) -> Any:
    return codec.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_GENERIC,
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
        mavlink.MAV_STATE_ACTIVE,
    )


# -- URL parsing ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:0.0.0.0:14540", ConnectUrl("udpin", host="0.0.0.0", port=14540)),
        ("udp:127.0.0.1:0", ConnectUrl("udpin", host="127.0.0.1", port=0)),
        ("udpout:10.0.0.2:14550", ConnectUrl("udpout", host="10.0.0.2", port=14550)),
        ("tcp:localhost:5760", ConnectUrl("tcp", host="localhost", port=5760)),
        ("serial:/dev/ttyAMA0:921600", ConnectUrl("serial", device="/dev/ttyAMA0", baud=921600)),
        ("serial:/dev/ttyUSB0", ConnectUrl("serial", device="/dev/ttyUSB0", baud=57600)),
    ],
)
def test_parse_connect_url(url: str, expected: ConnectUrl) -> None:
    assert parse_connect_url(url) == expected


@pytest.mark.parametrize(
    "url",
    [
        "",
        "udpin",
        "udpin:",
        "udpin:host",
        "udpin:host:x",
        "tcp:host:0",
        "ftp:host:1",
        "serial::57600",
        "serial:/dev/x:fast",
        "udpout:h:70000",
    ],
)
def test_parse_connect_url_rejects_bad_urls(url: str) -> None:
    with pytest.raises(ConfigError):
        parse_connect_url(url)


# -- UDP -------------------------------------------------------------------------------------
@pytest.mark.integration
def test_udpin_learns_peer_and_replies_to_pymavlink_common_peer() -> None:
    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
            assert isinstance(link, UdpLink)
            assert not link.send_nowait(heartbeat(link.codec))  # no peer known yet
            peer = await UdpPeer.open(codec=pymavlink_common.MAVLink(None, 1, 1))
            peer.target = ("127.0.0.1", link.local_address[1])
            peer.send(heartbeat(peer.codec))
            msg = await asyncio.wait_for(link.recv(), 5)
            assert (
                msg.get_type() == "HEARTBEAT"
                and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            )
            assert link.send_nowait(
                link.codec.command_ack_encode(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, 1
                )
            )
            ack = await peer.expect("COMMAND_ACK")
            assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == COMPANION_COMPONENT_ID
            assert ack.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            assert link.stats.received == 1 and link.stats.sent == 1
            assert link.stats.send_failed == 1
            peer.close()

    run(main())


@pytest.mark.integration
def test_udpout_sends_to_fixed_peer_and_takes_replies() -> None:
    async def main() -> None:
        peer = await UdpPeer.open()
        async with open_link(f"udpout:127.0.0.1:{peer.port}", source_system=3) as link:
            await link.send(heartbeat(link.codec))
            hb = await peer.expect("HEARTBEAT")
            assert hb.get_srcSystem() == 3
            peer.send(peer.codec.attitude_encode(1000, 0.1, 0.2, 0.3, 0, 0, 0))
            msg = await asyncio.wait_for(link.recv(), 5)
            assert msg.get_type() == "ATTITUDE" and msg.roll == pytest.approx(0.1)
        peer.close()

    run(main())


@pytest.mark.integration
def test_garbage_bad_crc_and_unknown_ids_are_counted_not_raised() -> None:
    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
            assert isinstance(link, UdpLink)
            peer = await UdpPeer.open()
            peer.target = ("127.0.0.1", link.local_address[1])
            good = heartbeat(peer.codec).pack(peer.codec)
            bad_crc = bytearray(good)
            bad_crc[-1] ^= 0x55
            # A well-formed frame with an id nobody defines (crc is irrelevant: the
            # parser cannot check a CRC_EXTRA it does not know).
            unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00, 7, 0, 0])
            noise = random.Random(1).randbytes(300)
            for chunk in (b"\x01\x02garbage", bytes(bad_crc), unknown, noise, good):
                peer.send_raw(chunk)
            await until(lambda: link.stats.received >= 1)
            msg = link.recv_nowait()
            assert msg is not None and msg.get_type() == "HEARTBEAT"
            assert link.stats.bad >= 2
            assert link.stats.unknown >= 1
            peer.close()

    run(main())


@pytest.mark.integration
def test_udp_flood_is_bounded() -> None:
    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1, queue_size=64) as link:
            assert isinstance(link, UdpLink)
            peer = await UdpPeer.open()
            peer.target = ("127.0.0.1", link.local_address[1])
            for i in range(1000):
                peer.send(peer.codec.system_time_encode(i, i))
                if i % 50 == 0:
                    await asyncio.sleep(0.001)  # let the link's protocol run
            await until(lambda: link.stats.received > 200, 10)
            await asyncio.sleep(0.05)
            assert link._queue.qsize() <= 64
            assert link.stats.dropped == link.stats.received - link._queue.qsize()
            peer.close()

    run(main())


@pytest.mark.integration
def test_batched_udp_reads_lose_nothing_and_wake_once_per_batch() -> None:
    # A 1 kHz stream for 0.6 s with 20 ms batches: every message, in order, within
    # a batch period (plus scheduling slack) of being sent, in about 30 reads.
    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_link("udpin:127.0.0.1:0", source_system=1, rx_batch_s=0.02) as link:
            assert isinstance(link, UdpLink)
            got: list[tuple[int, float]] = []
            link.set_receiver(lambda m: got.append((m.time_boot_ms, loop.time())))
            peer = await UdpPeer.open()
            peer.target = ("127.0.0.1", link.local_address[1])
            sent_at: list[float] = []
            t0 = loop.time()
            for i in range(600):
                await asyncio.sleep(max(t0 + i * 0.001 - loop.time(), 0.0))
                sent_at.append(loop.time())
                peer.send(peer.codec.system_time_encode(i, i))
            await until(lambda: len(got) >= 600, 5)
            assert [i for i, _ in got] == list(range(600))
            late = max(t - sent_at[i] for i, t in got)
            assert late < 0.02 + 0.03
            assert link.stats.reads <= 0.6 / 0.02 * 1.5 + 5
            assert link.stats.received == 600 and link.stats.bad == 0
            peer.close()

    run(main())


@pytest.mark.integration
def test_batched_udp_reads_a_datagram_after_a_quiet_spell_at_once() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_link("udpin:127.0.0.1:0", source_system=1, rx_batch_s=0.1) as link:
            assert isinstance(link, UdpLink)
            peer = await UdpPeer.open()
            peer.target = ("127.0.0.1", link.local_address[1])
            peer.send(heartbeat(peer.codec))
            await asyncio.wait_for(link.recv(), 5)
            await asyncio.sleep(0.3)  # quiet: the link goes back to waiting on the socket
            t_sent = loop.time()
            peer.send(heartbeat(peer.codec))
            await asyncio.wait_for(link.recv(), 5)
            assert loop.time() - t_sent < 0.05  # not a 100 ms batch later
            peer.close()

    run(main())


@pytest.mark.integration
def test_poll_reads_on_demand_and_the_link_steps_in_when_polls_stop() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with open_link("udpin:127.0.0.1:0", source_system=1, rx_batch_s=0.01) as link:
            assert isinstance(link, UdpLink) and link.pollable
            peer = await UdpPeer.open()
            peer.target = ("127.0.0.1", link.local_address[1])
            assert link.poll(next_poll_s=0.5) == 0
            peer.send(heartbeat(peer.codec))
            await asyncio.sleep(0.15)
            # The poller promised to come back: the datagram waits in the kernel.
            assert link.stats.received == 0
            assert link.poll(next_poll_s=0.2) == 1
            assert link.recv_nowait() is not None
            # Then the poller goes quiet: the link reads by itself once the promise
            # (plus its margin) has lapsed, not before.
            t_sent = loop.time()
            peer.send(heartbeat(peer.codec))
            await asyncio.wait_for(link.recv(), 5)
            waited = loop.time() - t_sent
            assert 0.15 <= waited < 1.0
            peer.close()

    run(main())


def test_full_queue_drops_oldest() -> None:
    a, b = memory_link_pair(queue_size=10)
    for i in range(100):
        a.send_nowait(a.codec.system_time_encode(i, i))
    kept = []
    while (m := b.recv_nowait()) is not None:
        kept.append(m.time_boot_ms)
    assert kept == list(range(90, 100))
    assert b.stats.dropped == 90 and b.stats.received == 100


@pytest.mark.integration
def test_signed_link_accepts_signed_and_whitelisted_unsigned_only() -> None:
    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1, signing_key=KEY) as link:
            assert isinstance(link, UdpLink)
            signed = await UdpPeer.open()
            enable_signing(signed.codec, KEY)
            unsigned = await UdpPeer.open()
            wrong = await UdpPeer.open()
            enable_signing(wrong.codec, hashlib.sha256(b"other").digest())
            for p in (signed, unsigned, wrong):
                p.target = ("127.0.0.1", link.local_address[1])
            signed.send(signed.codec.attitude_encode(1, 0.5, 0, 0, 0, 0, 0))
            unsigned.send(unsigned.codec.attitude_encode(2, 0.6, 0, 0, 0, 0, 0))
            wrong.send(wrong.codec.attitude_encode(3, 0.7, 0, 0, 0, 0, 0))
            unsigned.send(heartbeat(unsigned.codec))
            unsigned.send(unsigned.codec.radio_status_encode(1, 2, 3, 4, 5, 6, 7))
            await until(lambda: link.stats.received + link.stats.rejected >= 5)
            got = []
            while (msg := link.recv_nowait()) is not None:
                got.append((msg.get_type(), getattr(msg, "time_boot_ms", None)))
            assert sorted(got, key=str) == sorted(
                [("ATTITUDE", 1), ("HEARTBEAT", None), ("RADIO_STATUS", None)], key=str
            )
            assert link.stats.rejected == 2
            # Our replies go to the last valid sender, signed: the keyed peer accepts them.
            signed.send(heartbeat(signed.codec))
            await until(lambda: link.stats.received >= 4)
            link.send_nowait(link.codec.system_time_encode(5, 5))
            reply = await signed.expect("SYSTEM_TIME")
            assert reply._signed
            for p in (signed, unsigned, wrong):
                p.close()

    run(main())


# -- TCP -------------------------------------------------------------------------------------
@pytest.mark.integration
def test_tcp_link_exchanges_and_reconnects_after_server_drops() -> None:
    async def main() -> None:
        conns: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = asyncio.Queue()

        async def on_client(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            await conns.put((r, w))

        server = await asyncio.start_server(on_client, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        vehicle = new_codec(1, 1)
        async with server, open_link(f"tcp:127.0.0.1:{port}", source_system=1) as link:
            reader, writer = await conns.get()
            writer.write(heartbeat(vehicle).pack(vehicle))
            assert (await asyncio.wait_for(link.recv(), 5)).get_type() == "HEARTBEAT"
            await link.send(link.codec.system_time_encode(7, 7))
            data = await reader.read(100)
            parsed = new_codec(9, 9).parse_buffer(data)
            assert parsed and parsed[0].get_type() == "SYSTEM_TIME"
            writer.close()  # the router restarts ...
            _reader2, writer2 = await asyncio.wait_for(conns.get(), 5)  # ... we come back
            writer2.write(vehicle.attitude_encode(9, 0, 0, 0, 0, 0, 0).pack(vehicle))
            msg = await asyncio.wait_for(link.recv(), 5)
            assert msg.get_type() == "ATTITUDE" and msg.time_boot_ms == 9
            writer2.close()

    run(main())


@pytest.mark.integration
def test_tcp_connect_refused_is_link_error() -> None:
    from .udp_peer import free_udp_port

    async def main() -> None:
        with pytest.raises(LinkError):
            async with open_link(f"tcp:127.0.0.1:{free_udp_port()}", source_system=1):
                pass

    run(main())


# -- serial (a real pty: the same termios + add_reader path as a UART) ------------------------
@pytest.mark.integration
def test_serial_link_over_pty() -> None:
    master, slave = os.openpty()
    device = os.ttyname(slave)

    async def main() -> None:
        vehicle = new_codec(1, 1)
        async with open_link(f"serial:{device}:115200", source_system=1) as link:
            os.write(master, heartbeat(vehicle).pack(vehicle) + b"\x00junk")
            os.write(master, vehicle.system_time_encode(1, 42).pack(vehicle))
            first = await asyncio.wait_for(link.recv(), 5)
            second = await asyncio.wait_for(link.recv(), 5)
            assert [first.get_type(), second.get_type()] == ["HEARTBEAT", "SYSTEM_TIME"]
            assert second.time_boot_ms == 42
            await link.send(link.codec.system_time_encode(3, 3))
            loop = asyncio.get_running_loop()
            data = await loop.run_in_executor(None, os.read, master, 100)
            parsed = new_codec(9, 9).parse_buffer(data)
            assert parsed and parsed[0].get_type() == "SYSTEM_TIME"

    try:
        run(main())
    finally:
        os.close(master)
        os.close(slave)


def test_serial_missing_device_is_link_error(tmp_path: Path) -> None:
    async def main() -> None:
        with pytest.raises(LinkError):
            async with open_link(f"serial:{tmp_path / 'nope'}:57600", source_system=1):
                pass

    run(main())


# -- life cycle ------------------------------------------------------------------------------
@pytest.mark.integration
def test_body_exception_propagates_unwrapped_and_closes() -> None:
    seen: list[Link] = []

    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
            seen.append(link)
            raise KeyError("boom")

    with pytest.raises(KeyError):
        run(main())
    assert seen[0].closed


def test_iteration_ends_when_closed() -> None:
    async def main() -> list[str]:
        a, b = memory_link_pair()
        a.send_nowait(heartbeat(a.codec))
        a.send_nowait(a.codec.system_time_encode(1, 1))
        b.close()
        return [m.get_type() async for m in b]

    assert run(main()) == ["HEARTBEAT", "SYSTEM_TIME"]
    with pytest.raises(LinkError):
        a, _ = memory_link_pair()
        a.close()
        a.send_nowait(heartbeat(a.codec))


# -- memory link -----------------------------------------------------------------------------
def test_memory_link_pair_roundtrip_cut_and_signing() -> None:
    async def main() -> None:
        vehicle, us = memory_link_pair(signing_key=KEY)
        vehicle.send_nowait(vehicle.codec.attitude_encode(5, 0.1, 0, 0, 0, 0, 0))
        msg = await us.recv()
        assert msg.get_type() == "ATTITUDE" and msg._signed
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
        us.send_nowait(heartbeat(us.codec))
        assert (await vehicle.recv()).get_srcComponent() == COMPANION_COMPONENT_ID
        us.cut()
        vehicle.send_nowait(heartbeat(vehicle.codec))
        assert us.recv_nowait() is None and vehicle.frames_lost == 1
        us.restore()
        vehicle.send_nowait(heartbeat(vehicle.codec))
        assert us.recv_nowait() is not None

        bad_vehicle, keyed = memory_link_pair(
            signing_key=hashlib.sha256(b"x").digest(), b_signing_key=KEY
        )
        bad_vehicle.send_nowait(bad_vehicle.codec.attitude_encode(5, 0.1, 0, 0, 0, 0, 0))
        bad_vehicle.send_nowait(heartbeat(bad_vehicle.codec))
        assert keyed.stats.rejected == 1
        hb = keyed.recv_nowait()
        assert hb is not None and hb.get_type() == "HEARTBEAT"

    run(main())


def test_sequence_numbers_increment() -> None:
    a, b = memory_link_pair()
    for _ in range(300):
        a.send_nowait(heartbeat(a.codec))
    seqs = []
    while (m := b.recv_nowait()) is not None:
        seqs.append(m.get_seq())
    assert seqs == [i % 256 for i in range(300)]


# -- signing keys ----------------------------------------------------------------------------
def test_signing_key_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    assert load_signing_key(raw) == bytes(range(32))
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    empty = tmp_path / "empty.key"
    empty.write_text("  \n")
    for bad in (empty, tmp_path / "missing.key"):
        with pytest.raises(SigningError):
            load_signing_key(bad)
