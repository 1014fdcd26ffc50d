"""CPU cost of the companion's MAVLink receive path (link parser + vehicle proxy).

Prints
  1. micro: CPU microseconds per message for ESC_STATUS / ACTUATOR_OUTPUT_STATUS frames
     going through ``Link.feed`` -> ``Vehicle`` translation -> a subscription, and the
     reference: pymavlink's bare ``parse_buffer`` of the same frames (ratio = ours / bare);
     and the implied share of one core at 2 x 250 Hz;
  2. live (unless --no-live): this process's CPU share of one core while the real
     emulator streams ESC_STATUS and ACTUATOR_OUTPUT_STATUS at 250 Hz each over UDP to a
     proxy with a consumer draining its reports (bar <= 5 %, goal <= 2 %, issue 5; the
     service adds the session and diagnosis on top): a consumer awaiting every report,
     one draining every 10 ms, and one polling the socket every 20 ms as the service
     does (``Vehicle.poll``).

    python benchmarks/bench_mavlink_rx.py [--messages 20000] [--live-seconds 10] [--no-live]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from typing import Any

from companion.adapters.mavlink.link import UdpLink, open_link
from companion.adapters.mavlink.memory import memory_link_pair
from companion.adapters.mavlink.vehicle import (
    ID_ACTUATOR_OUTPUT_STATUS,
    ID_ESC_STATUS,
    Vehicle,
    VehicleConfig,
    open_vehicle,
)
from rotorlink.dialect import new_codec

RATE_HZ = 250.0


def _frames(n: int) -> list[bytes]:
    codec = new_codec(1, 1)
    out = []
    for i in range(n):
        t_us = i * 2000
        if i % 2:
            msg = codec.esc_status_encode(
                0, t_us, [9000 + i % 7, 9100, 9200, 9300], [15.4] * 4, [10.1, 10.2, 10.3, 10.4]
            )
        else:
            msg = codec.actuator_output_status_encode(
                t_us, 0xF, [0.51, 0.52, 0.53, 0.54] + [0.0] * 28
            )
        out.append(msg.pack(codec))
        codec.seq = (codec.seq + 1) % 256
    return out


def micro(n: int, per_datagram: int = 1) -> tuple[float, float]:
    """(ours, bare) CPU microseconds per message, ``per_datagram`` whole frames per datagram."""
    frames = _frames(n)
    datagrams = [b"".join(frames[i : i + per_datagram]) for i in range(0, n, per_datagram)]
    bare = new_codec(255, 190)
    t0 = time.process_time()
    for f in frames:
        bare.parse_buffer(f)
    bare_us = (time.process_time() - t0) / n * 1e6

    autopilot, us = memory_link_pair(queue_size=n + 10)
    vehicle = Vehicle(us, VehicleConfig())
    us.feed(autopilot.encode(autopilot.codec.heartbeat_encode(2, 0, 0, 16, 4)))
    vehicle._handle(us.recv_nowait())
    sub = vehicle.subscribe(maxsize=n + 10)
    # Wired as the proxy's receive loop wires it: message objects to the vehicle, and
    # the two 250 Hz streams as bare payloads (Link.set_values_receiver).
    us.set_receiver(vehicle._handle_safely)
    us.set_values_receiver(
        ID_ESC_STATUS, vehicle._esc_status_values, count=vehicle._esc_values_count
    )
    us.set_values_receiver(
        ID_ACTUATOR_OUTPUT_STATUS,
        vehicle._actuator_output_values,
        count=vehicle._act_values_count,
    )
    t0 = time.process_time()
    for d in datagrams:
        us.feed(d, datagram=True)
        for _ in range(per_datagram):
            sub.get_nowait()
    ours_us = (time.process_time() - t0) / n * 1e6
    return ours_us, bare_us


async def _live(seconds: float, tick_s: float, *, polled: bool = False) -> tuple[float, int, Any]:
    config = VehicleConfig(fast_rate_hz=RATE_HZ)
    async with open_link("udpin:127.0.0.1:0", source_system=1, rx_batch_s=0.0) as link:
        assert isinstance(link, UdpLink)
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl_sim", "run",
            "--out", f"udp:127.0.0.1:{link.local_address[1]}", "--seed", "1",
        )  # fmt: skip
        try:
            async with open_vehicle(link, config) as vehicle:
                await vehicle.wait_detected(60)
                with vehicle.subscribe() as sub:
                    await asyncio.sleep(2.0)  # streams requested and flowing
                    while sub.get_nowait() is not None:
                        pass
                    received0 = link.stats.received
                    cpu0, wall0 = time.process_time(), time.perf_counter()
                    deadline = wall0 + seconds
                    # tick_s 0: one await per report; else a consumer working in ticks
                    # (telemetry keeps coming, so the deadline needs no timer of its own).
                    while time.perf_counter() < deadline:
                        if polled:
                            # The service's pump: sleep a tick, read the socket, take all.
                            await asyncio.sleep(tick_s)
                            vehicle.poll(next_poll_s=tick_s)
                            sub.take_all()
                        elif tick_s > 0:
                            await sub.drain(tick_s)
                        else:
                            await sub.get()
                    share = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
                    return share, link.stats.received - received0, link.stats
        finally:
            proc.terminate()
            await proc.wait()


async def _floor(seconds: float) -> float:
    """CPU share of an asyncio datagram endpoint that only counts the same streams."""
    loop = asyncio.get_running_loop()
    codec = new_codec(1, 191)

    class Counter(asyncio.DatagramProtocol):
        transport: Any = None
        started = False

        def connection_made(self, transport: Any) -> None:
            self.transport = transport

        def datagram_received(self, data: bytes, addr: Any) -> None:
            if not self.started:
                self.started = True
                for msg_id in (291, 375):
                    cmd = codec.command_long_encode(
                        1, 1, 511, 0, msg_id, 1e6 / RATE_HZ, 0, 0, 0, 0, 0
                    )
                    self.transport.sendto(cmd.pack(codec), addr)

    transport, _ = await loop.create_datagram_endpoint(Counter, local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl_sim", "run", "--out", f"udp:127.0.0.1:{port}",
        stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    try:
        await asyncio.sleep(4.0)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        await asyncio.sleep(seconds)
        return (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    finally:
        transport.close()
        proc.terminate()
        await proc.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--live-seconds", type=float, default=10.0)
    parser.add_argument("--no-live", action="store_true")
    args = parser.parse_args()

    ours_us, bare_us = micro(args.messages)
    print(
        f"micro: receive path {ours_us:.1f} us/msg, bare pymavlink parse {bare_us:.1f} us/msg, "
        f"ratio {ours_us / bare_us:.2f}"
    )
    # The emulator's batched links (--datagrams batched): several whole frames a datagram.
    batched_us, _ = micro(args.messages, per_datagram=4)
    print(
        f"micro: 4 frames per datagram {batched_us:.1f} us/msg, ratio to 1 per datagram"
        f" {batched_us / ours_us:.2f}"
    )
    implied = ours_us * 2 * RATE_HZ / 1e4
    print(f"micro: implied CPU at 2 x {RATE_HZ:.0f} Hz: {implied:.2f} % of one core")
    if not args.no_live:
        for tick_s, polled, how in (
            (0.0, False, "await per report"),
            (0.01, False, "100 Hz drain"),
            (0.02, True, "50 Hz poll, as the service"),
        ):
            share, n, stats = asyncio.run(_live(args.live_seconds, tick_s, polled=polled))
            rate = n / args.live_seconds
            print(
                f"live ({how}): {share * 100:.2f} % of one core at {rate:.0f} msg/s "
                f"(bar 5 %, goal 2 %); dropped {stats.dropped}, bad {stats.bad}"
            )
        floor = asyncio.run(_floor(args.live_seconds))
        print(f"reference: bare asyncio UDP receive of the same streams: {floor * 100:.2f} %")


if __name__ == "__main__":
    main()
