"""Real-time factor of the MAVLink emulator (issue 3's benchmark).

Scenario: the vehicle hovering, two links each streaming ESC_STATUS and
ACTUATOR_OUTPUT_STATUS at 250 Hz (plus the default telemetry). Every figure is
measured twice in this run, for the reference path and the new one, so that the
machine's load cancels in their ratio:

- reference (a): every frame packed by pymavlink (``--framing pymavlink``), one
  frame per UDP datagram (``--datagrams single``);
- new (b): the emulator's own framing (:mod:`sitl_sim.mavlink.fastframe`: packed
  once per instant, header + CRC (+ signature) per link) and several frames per
  datagram (``--datagrams batched``, the default).

Figures:

1. the physics alone (``SimVehicle.advance`` in the same 4 ms chunks), what the
   MAVLink side is compared with;
2. the MAVLink side alone, per 250 Hz tick (4 ms of simulated time): a vehicle that
   costs nothing, the face building, framing and the emulator's own send path
   (``_Emulator.flush``) sending over real UDP sockets, in microseconds of CPU;
3. the sans-I/O core (``MavlinkVehicle``: physics + telemetry + framing, no sockets);
4. the real ``quad-sitl run`` subprocess at ``--speedup 1000`` (as fast as it can)
   with two real UDP peers: achieved simulated/wall ratio and the process's CPU
   seconds per simulated second, (a) then (b), ``--rounds`` times.

Bar: >= 20x, goal: >= 100x (full emulator). Run: ``python benchmarks/bench_emulator.py``.
The machine's load matters: the script prints the load average beside the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, cast

from rotorlink.dialect import mavlink, new_codec
from sitl_sim.emulator import SLICE_SIM_S, LinkSpec, _Emulator, _open_link
from sitl_sim.mavlink import MavlinkVehicle, VehicleLike
from sitl_sim.vehicle import SimVehicle

REPO = Path(__file__).resolve().parents[1]
SIM_S = 10.0
STREAM_IDS = (291, 375)  # ESC_STATUS, ACTUATOR_OUTPUT_STATUS
CLK_TCK = os.sysconf("SC_CLK_TCK")
TICK_S = 0.004  # one 250 Hz stream period
#: (label, --framing, --datagrams) of the two paths compared.
PATHS = (
    ("(a) pymavlink, 1 frame/datagram", "pymavlink", "single"),
    ("(b) fast, batched", "fast", "batched"),
)


def hovering_vehicle() -> SimVehicle:
    vehicle = SimVehicle(seed=1, noise="realistic")
    vehicle.arm(True)
    vehicle.takeoff(5.0)
    vehicle.advance(8.0)
    vehicle.pop_events()
    return vehicle


class _StillVehicle:
    """A vehicle that costs nothing: constant state, free time steps. With it the core's
    figure is the MAVLink face alone (streams, framing, scheduling)."""

    physics_dt_s = 0.001
    armed = True
    mode = 16
    landed_state = 2
    position_ned_m = (0.0, 0.0, -5.0)
    velocity_ned_m_s = (0.0, 0.0, 0.0)
    attitude_rad = (0.0, 0.0, 0.3)
    body_rates_rad_s = (0.0, 0.0, 0.0)
    battery_voltage_v = 15.2
    battery_current_a = 14.0
    battery_remaining = 0.8

    def __init__(self) -> None:
        self._ticks = 0
        self._esc = SimVehicle(noise="none").esc_sample()

    @property
    def time_s(self) -> float:
        return self._ticks * 0.001

    def advance(self, duration_s: float) -> None:
        self._ticks += round(duration_s / 0.001)

    def esc_sample(self) -> Any:
        return self._esc

    def baro_sample(self) -> tuple[float, float]:
        return (95_000.0, 20.0)

    def actuator_outputs(self) -> tuple[float, ...]:
        return (0.55, 0.55, 0.55, 0.55)

    def pop_events(self) -> list[Any]:
        return []

    def param_names(self) -> list[str]:
        return []


def bench_face_alone(fast: bool) -> float:
    """CPU s per simulated s of the MAVLink face with a vehicle that costs nothing."""
    core = MavlinkVehicle(cast(VehicleLike, _StillVehicle()), n_links=2)
    core.set_fast_framing(fast)
    _set_streams(core)
    c0 = time.process_time()
    while core.time_s < SIM_S:
        core.advance_to(core.time_s + SLICE_SIM_S)
        core.drain()
    return (time.process_time() - c0) / SIM_S


async def _face_io(fast: bool, datagrams: str) -> tuple[float, int, int]:
    sinks = [_peer(), _peer()]
    core = MavlinkVehicle(cast(VehicleLike, _StillVehicle()), n_links=2)
    core.set_fast_framing(fast)
    _set_streams(core)
    emulator = _Emulator(core, 1000.0)
    transports = [
        await _open_link(emulator, i, LinkSpec("udp", "127.0.0.1", s.getsockname()[1]), datagrams)
        for i, s in enumerate(sinks)
    ]
    cpu = 0.0
    sent = [0, 0]
    try:
        while core.time_s < SIM_S:
            c0 = time.process_time()
            core.advance_to(core.time_s + SLICE_SIM_S)
            emulator.flush()
            cpu += time.process_time() - c0
            for i, sink in enumerate(sinks):  # the peers' reads are not the emulator's cost
                with contextlib.suppress(BlockingIOError):
                    while True:
                        sink.recv(65536)
                        sent[i] += 1
    finally:
        for transport in transports:
            transport.close()
        for sink in sinks:
            sink.close()
    return cpu, sent[0], core.counters(0).tx_messages


def bench_face_io(fast: bool, datagrams: str) -> tuple[float, float]:
    """(CPU us per 250 Hz tick, frames per datagram) of the MAVLink side with real sends.

    A vehicle that costs nothing; the face's streams, framing and the emulator's
    send path (``_Emulator.flush``, batching included) over two real UDP sockets.
    """
    cpu, datagrams_0, frames_0 = asyncio.run(_face_io(fast, datagrams))
    return cpu / (SIM_S / TICK_S) * 1e6, frames_0 / max(datagrams_0, 1)


def _set_streams(core: MavlinkVehicle) -> None:
    enc = new_codec(1, 191)
    for link in range(2):
        for msg_id in STREAM_IDS:
            frame = mavlink.MAVLink_command_long_message(
                1, 1, 511, 0, msg_id, 4000, 0, 0, 0, 0, 0
            ).pack(enc)
            core.receive(link, frame)
    core.drain()


def bench_physics() -> tuple[float, float]:
    """(real-time factor, CPU s per simulated s) of the physics alone."""
    vehicle = hovering_vehicle()
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(round(SIM_S / 0.004)):
        vehicle.advance(0.004)
    return SIM_S / (time.perf_counter() - t0), (time.process_time() - c0) / SIM_S


def bench_esc_sample() -> float:
    """CPU seconds of one ``SimVehicle.esc_sample()`` (the ESC noise model, one per ESC_STATUS)."""
    vehicle = hovering_vehicle()
    c0 = time.process_time()
    for _ in range(2000):
        vehicle.esc_sample()
    return (time.process_time() - c0) / 2000


def bench_core(fast: bool) -> tuple[float, float, int]:
    vehicle = hovering_vehicle()
    core = MavlinkVehicle(vehicle, n_links=2)
    core.set_fast_framing(fast)
    _set_streams(core)
    start_s = core.time_s
    c0, t0 = time.process_time(), time.perf_counter()
    frames = 0
    while core.time_s < start_s + SIM_S:
        core.advance_to(core.time_s + SLICE_SIM_S)
        frames += len(core.drain())
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return SIM_S / wall, cpu / SIM_S, frames


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def _peer() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.setblocking(False)
    return sock


def _esc_stamps(data: bytes) -> list[float]:
    """time_usec [s] of every ESC_STATUS frame in a datagram (headers only, no full parse)."""
    out: list[float] = []
    start, n = 0, len(data)
    while start + 12 <= n and data[start] == 0xFD:
        if data[start + 7 : start + 10] == b"\x23\x01\x00":
            (time_usec,) = struct.unpack_from("<Q", data, start + 10)
            out.append(time_usec * 1e-6)
        start += 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
    return out


def bench_emulator(
    framing: str, datagrams: str, duration_s: float = 5.0
) -> tuple[float, float, float, int, int]:
    """(real-time factor, CPU s per simulated s, delivered ESC_STATUS rate, datagrams, frames)."""
    peers = [_peer(), _peer()]
    args = [sys.executable, "-m", "sitl_sim.emulator", "--speedup", "1000", "--log-level", "error"]
    args += ["--framing", framing, "--datagrams", datagrams]
    for sock in peers:
        args += ["--out", f"udp:127.0.0.1:{sock.getsockname()[1]}"]
    proc = subprocess.Popen(args, cwd=REPO)
    encs = [new_codec(1, 191), new_codec(255, 190)]
    addrs: list[tuple[str, int] | None] = [None, None]
    try:
        deadline = time.monotonic() + 60
        while None in addrs and time.monotonic() < deadline:
            for i, sock in enumerate(peers):
                with contextlib.suppress(BlockingIOError):
                    _, addrs[i] = sock.recvfrom(65536)
            time.sleep(0.01)
        for i, sock in enumerate(peers):
            addr = addrs[i]
            if addr is None:
                raise RuntimeError(f"no datagram from the emulator on peer {i} within 60 s")
            for msg_id in STREAM_IDS:
                msg = mavlink.MAVLink_command_long_message(
                    1, 1, 511, 0, msg_id, 4000, 0, 0, 0, 0, 0
                )
                sock.sendto(msg.pack(encs[i]), addr)
        time.sleep(0.5)
        esc_t: list[tuple[float, float]] = []  # (wall, simulated) of ESC_STATUS on peer 0
        n_datagrams = 0
        n_frames = 0
        cpu0 = _proc_cpu_s(proc.pid)
        t_end = time.monotonic() + duration_s
        esc_count = 0
        while time.monotonic() < t_end:
            idle = True
            for i, sock in enumerate(peers):
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    continue
                idle = False
                n_datagrams += 1
                if i != 0:
                    continue
                # Only the headers are looked at: a full parse here would cost the peer
                # more CPU than the emulator spends, on a machine with two cores.
                start = 0
                while start + 12 <= len(data):
                    n_frames += 1
                    start += 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
                for stamp in _esc_stamps(data):
                    esc_count += 1
                    if esc_count % 50 == 1:
                        esc_t.append((time.monotonic(), stamp))
            if idle:
                time.sleep(0.0005)
        cpu = _proc_cpu_s(proc.pid) - cpu0
    finally:
        proc.terminate()
        proc.wait(10)
        for sock in peers:
            sock.close()
    (w0, s0), (w1, s1) = esc_t[0], esc_t[-1]
    rtf = (s1 - s0) / (w1 - w0)
    delivered_hz = (esc_count / duration_s) / rtf
    return rtf, cpu / (rtf * duration_s), delivered_hz, n_datagrams, n_frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--rounds", type=int, default=2, help="emulator process runs per path, (a) (b) alternating"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="wall seconds per process run")
    opts = parser.parse_args(argv)
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("(CPU ms per simulated second is the load-independent figure;")
    print(" 1000 / that = the real-time factor one free core would give)")
    ref, ref_cpu = bench_physics()
    print(
        f"physics alone, 4 ms chunks                  {ref:7.1f} x real time,"
        f" {ref_cpu * 1e3:6.1f} ms CPU per simulated s"
    )
    esc_us = bench_esc_sample() * 1e6
    print(
        f"  + the vehicle's ESC noise model (esc_sample, once per ESC_STATUS instant):"
        f" {esc_us:.1f} us per tick"
    )

    print("MAVLink side per 250 Hz tick (2 links x 2 streams + default telemetry, real sends):")
    face: dict[str, float] = {}
    for label, framing, datagrams in PATHS:
        us, per_datagram = bench_face_io(framing == "fast", datagrams)
        face[framing] = us
        alone = bench_face_alone(framing == "fast") * TICK_S * 1e6
        print(
            f"  {label:32s} {us:6.1f} us CPU per tick (framing without sockets"
            f" {alone:5.1f} us), {per_datagram:4.1f} frames per datagram"
        )
    print(f"  ratio (a) / (b)                  {face['pymavlink'] / face['fast']:6.2f}")

    core: dict[str, float] = {}
    for label, framing, _ in PATHS:
        core_rtf, core_cpu, core_frames = bench_core(framing == "fast")
        core[framing] = core_cpu
        print(
            f"core {label:32s} {core_rtf:6.1f} x real time, {core_cpu * 1e3:6.1f} ms CPU per"
            f" simulated s ({core_frames / SIM_S:.0f} frames/s),"
            f" {core_cpu / ref_cpu:5.2f} x physics"
        )
    print(f"  ratio (a) / (b)                       {core['pymavlink'] / core['fast']:6.2f}")

    runs: dict[str, list[tuple[float, float, float, int, int]]] = {f: [] for _, f, _ in PATHS}
    for _ in range(opts.rounds):
        for _, framing, datagrams in PATHS:
            runs[framing].append(bench_emulator(framing, datagrams, opts.seconds))
    print("emulator process, --speedup 1000, 2 real UDP peers (median of the rounds):")
    best: dict[str, tuple[float, float]] = {}
    for label, framing, _ in PATHS:
        results = sorted(runs[framing])
        rtf, cpu_per_s, esc_hz, n_dgrams, n_frames = results[len(results) // 2]
        best[framing] = (rtf, cpu_per_s)
        print(
            f"  {label:32s} {rtf:7.1f} x real time, {cpu_per_s * 1e3:6.1f} ms CPU per simulated s"
            f" ({cpu_per_s / ref_cpu:4.2f} x physics); ESC_STATUS {esc_hz:.0f} Hz on link 0,"
            f" {n_frames / max(n_dgrams / 2, 1):.1f} frames per datagram"
        )
        print("    rounds: " + ", ".join(f"{r[0]:.1f}x" for r in runs[framing]))
    (rtf_a, cpu_a), (rtf_b, cpu_b) = best["pymavlink"], best["fast"]
    print(
        f"  ratio (b) / (a) real-time factor {rtf_b / rtf_a:6.2f},"
        f" CPU (a) / (b) {cpu_a / cpu_b:6.2f}"
    )
    mav_a = (cpu_a - ref_cpu) * TICK_S * 1e6
    mav_b = (cpu_b - ref_cpu) * TICK_S * 1e6
    print(
        f"  process CPU beyond the physics, per tick: (a) {mav_a:.0f} us, (b) {mav_b:.0f} us"
        f" (MAVLink side + ESC noise model + event loop)"
    )
    one_core = 1.0 / cpu_b
    print(
        f"  bar >= 20x: {'met' if rtf_b >= 20 else 'NOT met'} (measured),"
        f" {'met' if one_core >= 20 else 'NOT met'} (one free core: {one_core:.0f}x);"
        f" goal >= 100x: {'met' if rtf_b >= 100 else 'not met'}"
    )
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
