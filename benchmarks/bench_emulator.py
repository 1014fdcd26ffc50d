"""Real-time factor of the MAVLink emulator (issue 3's benchmark).

Scenario: the vehicle hovering, two links each streaming ESC_STATUS and
ACTUATOR_OUTPUT_STATUS at 250 Hz (plus the default telemetry). Three figures:

1. reference: the physics alone (``SimVehicle.advance`` in the same 4 ms chunks),
   measured in this process, so the MAVLink face's own cost shows as a ratio;
2. the sans-I/O core (``MavlinkVehicle``: physics + telemetry + framing, no sockets);
3. the real ``quad-sitl run`` subprocess at ``--speedup 1000`` (as fast as it can)
   with two real UDP peers: achieved simulated/wall ratio and the process's CPU
   seconds per simulated second.

Bar: >= 20x, goal: >= 100x (full emulator). Run: ``python benchmarks/bench_emulator.py``.
The machine's load matters: the script prints the load average beside the figures.
"""

from __future__ import annotations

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
from sitl_sim.mavlink import MavlinkVehicle, VehicleLike
from sitl_sim.vehicle import SimVehicle

REPO = Path(__file__).resolve().parents[1]
SIM_S = 10.0
STREAM_IDS = (291, 375)  # ESC_STATUS, ACTUATOR_OUTPUT_STATUS
CLK_TCK = os.sysconf("SC_CLK_TCK")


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

    def actuator_outputs(self) -> tuple[float, ...]:
        return (0.55, 0.55, 0.55, 0.55)

    def pop_events(self) -> list[Any]:
        return []

    def param_names(self) -> list[str]:
        return []


def bench_face_alone() -> float:
    """CPU s per simulated s of the MAVLink face with a vehicle that costs nothing."""
    core = MavlinkVehicle(cast(VehicleLike, _StillVehicle()), n_links=2)
    _set_streams(core)
    c0 = time.process_time()
    while core.time_s < SIM_S:
        core.advance_to(core.time_s + 0.02)
        core.drain()
    return (time.process_time() - c0) / SIM_S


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


def bench_core() -> tuple[float, float, int]:
    vehicle = hovering_vehicle()
    core = MavlinkVehicle(vehicle, n_links=2)
    _set_streams(core)
    start_s = core.time_s
    c0, t0 = time.process_time(), time.perf_counter()
    frames = 0
    while core.time_s < start_s + SIM_S:
        core.advance_to(core.time_s + 0.02)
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


def bench_emulator(duration_s: float = 5.0) -> tuple[float, float, float, int]:
    """Returns (real-time factor, CPU s per simulated s, delivered ESC_STATUS rate, frames)."""
    peers = [_peer(), _peer()]
    args = [sys.executable, "-m", "sitl_sim.emulator", "--speedup", "1000", "--log-level", "error"]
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
        frames = 0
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
                frames += 1
                # Only the header is looked at: a full parse here would cost the peer
                # more CPU than the emulator spends, on a machine with two cores.
                if i == 0 and data[0] == 0xFD and data[7:10] == b"\x23\x01\x00":
                    esc_count += 1
                    if esc_count % 50 == 1:
                        (time_usec,) = struct.unpack_from("<Q", data, 10)
                        esc_t.append((time.monotonic(), time_usec * 1e-6))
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
    return rtf, cpu / (rtf * duration_s), delivered_hz, frames


def main() -> int:
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f}")
    print("(CPU ms per simulated second is the load-independent figure;")
    print(" 1000 / that = the real-time factor one free core would give)")
    ref, ref_cpu = bench_physics()
    print(
        f"reference: physics alone, 4 ms chunks   {ref:7.1f} x real time,"
        f" {ref_cpu * 1e3:6.1f} ms CPU per simulated s"
    )
    core_rtf, core_cpu, core_frames = bench_core()
    print(
        f"core, 2 links x 2 streams at 250 Hz     {core_rtf:7.1f} x real time,"
        f" {core_cpu * 1e3:6.1f} ms CPU per simulated s ({core_frames / SIM_S:.0f} frames/s)"
    )
    print(f"  CPU ratio core / physics reference    {core_cpu / ref_cpu:7.2f}")
    esc_cpu = bench_esc_sample() * 250.0
    mav_cpu = core_cpu - ref_cpu - esc_cpu
    face_cpu = bench_face_alone()
    print(
        f"  breakdown per simulated s: physics {ref_cpu * 1e3:.1f} ms, ESC noise model"
        f" (esc_sample x 250) {esc_cpu * 1e3:.1f} ms, the rest {mav_cpu * 1e3:.1f} ms"
    )
    print(
        f"  MAVLink face alone (vehicle that costs nothing): {face_cpu * 1e3:.1f} ms CPU per"
        f" simulated s, i.e. {1.0 / face_cpu:.0f} x real time on one core"
    )
    rtf, cpu_per_s, esc_hz, _ = bench_emulator()
    print(
        f"emulator process, 2 real UDP peers      {rtf:7.1f} x real time,"
        f" {cpu_per_s * 1e3:6.1f} ms CPU per simulated s"
    )
    print(f"  ESC_STATUS delivered on one link at {esc_hz:.0f} Hz (simulated time)")
    print(f"  CPU ratio emulator / physics reference {cpu_per_s / ref_cpu:6.2f}")
    one_core = 1.0 / cpu_per_s
    print(
        f"  bar >= 20x: {'met' if rtf >= 20 else 'NOT met'} (measured),"
        f" {'met' if one_core >= 20 else 'NOT met'} (one free core: {one_core:.0f}x);"
        f" goal >= 100x: {'met' if rtf >= 100 else 'not met'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
