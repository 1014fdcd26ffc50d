"""What reading 2 x 250 Hz telemetry at the service's pace costs at the least, stage by stage.

The companion wakes 50 times a second during a session (the offset rate) and reads
the UDP socket then. This measures, in this process, the CPU share of one core of
an asyncio loop that at 50 Hz

  1. only sleeps (the cost of the wake-ups themselves: timer, epoll, scheduler);
  2. also drains the socket the real emulator streams ESC_STATUS and
     ACTUATOR_OUTPUT_STATUS into at 250 Hz each (``recvfrom`` per datagram);
  3. also decodes every frame with the link's ``FrameDecoder`` (the emulator's
     batched datagrams cut with ``split_frames``, as ``Link.feed`` does);

so the service's own figure (``bench_service_cpu.py``) can be read against the floor
under it. The reference for the ratios is stage 1, run in the same process.

    python benchmarks/bench_wakeup_floor.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.adapters.mavlink.fastpath import FrameDecoder, split_frames  # noqa: E402
from rotorlink.dialect import mavlink, new_codec  # noqa: E402

RATE_HZ = 250.0
TICK_S = 0.02


async def _stage(sock: socket.socket, seconds: float, *, drain: bool, decode: bool) -> float:
    dec = FrameDecoder()

    def read_all() -> None:
        while True:
            try:
                data, _ = sock.recvfrom(65535)
            except BlockingIOError:
                return
            if decode:
                for frame in split_frames(data) or [data]:
                    dec.decode(frame)

    read_all()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    while time.perf_counter() < wall0 + seconds:
        await asyncio.sleep(TICK_S)
        if drain:
            read_all()
    share = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    read_all()
    return share


async def _run(seconds: float) -> list[tuple[str, float]]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    port = sock.getsockname()[1]
    emu = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl_sim", "run", "--out", f"udp:127.0.0.1:{port}",
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        codec = new_codec(1, 191)
        deadline = time.monotonic() + 30.0
        while True:
            try:
                _, addr = sock.recvfrom(65535)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise RuntimeError("no datagram from the emulator") from None
                await asyncio.sleep(0.05)
        for msg_id in (
            mavlink.MAVLINK_MSG_ID_ESC_STATUS,
            mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
        ):
            cmd = codec.command_long_encode(
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / RATE_HZ, 0, 0, 0, 0, 0
            )
            sock.sendto(cmd.pack(codec), addr)
        await asyncio.sleep(3.0)
        return [
            ("sleep only (50 wake-ups/s)", await _stage(sock, seconds, drain=False, decode=False)),
            ("+ recvfrom every datagram", await _stage(sock, seconds, drain=True, decode=False)),
            ("+ FrameDecoder.decode", await _stage(sock, seconds, drain=True, decode=True)),
        ]
    finally:
        emu.terminate()
        await emu.wait()
        sock.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    stages = asyncio.run(_run(args.seconds))
    ref = stages[0][1]
    for what, share in stages:
        print(f"{what:30s} {100 * share:5.2f} % of one core, {share / ref:4.1f} x sleep only")


if __name__ == "__main__":
    main()
