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
   seconds per simulated second, (a) then (b), once per round.

Every figure is taken for this tree and for a reference commit (default
:data:`REFERENCE_REV`, the code before issue 14's cuts to the emulator's CPU),
extracted with ``git archive`` and measured in a subprocess by this same script
(:mod:`harness.reference`), the trees alternating ``--rounds`` times; the best
of the rounds is printed for each, with the ratio reference / this.

Bar: >= 100x on one free core, i.e. <= 10 ms of process CPU per simulated second
(goal 300x, 3.3 ms). Run: ``python benchmarks/bench_emulator.py [--reference REV |
--reference none] [--rounds 2] [--seconds 5]``. The machine's load matters: the
script prints the load average before and after the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, cast

# The harness from this repository, after the tree under test (PYTHONPATH): a
# reference tree's packages must not be shadowed by this tree's.
sys.path.append(str(Path(__file__).resolve().parents[1]))

import sitl_sim
from harness.reference import reference_tree, run_measurement
from rotorlink.dialect import mavlink, new_codec
from sitl_sim.emulator import SLICE_SIM_S, LinkSpec, _Emulator, _open_link
from sitl_sim.mavlink import MavlinkVehicle, VehicleLike
from sitl_sim.vehicle import SimVehicle

#: The tree whose code is measured (this repository, or a reference tree on PYTHONPATH).
TREE = Path(sitl_sim.__file__).resolve().parents[1]
#: The code before issue 14's cuts (noise block draws, framing, schedule, vehicle reads).
REFERENCE_REV = "444f68a"
BAR_CPU_MS = 10.0
GOAL_CPU_MS = 1000.0 / 300.0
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
    for _ in range(100):  # the DC-current kernel's first calls load it
        vehicle.esc_sample()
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
    proc = subprocess.Popen(args, cwd=TREE)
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


def measure(seconds: float) -> dict[str, float]:
    """One tree's figures, in this process (the tree imported): CPU per simulated s,
    per tick and per call, and one emulator process run per path."""
    got: dict[str, float] = {}
    got["physics_ms"] = bench_physics()[1] * 1e3
    got["esc_sample_us"] = bench_esc_sample() * 1e6
    for _, framing, datagrams in PATHS:
        p = "a" if framing == "pymavlink" else "b"
        us, _ = bench_face_io(framing == "fast", datagrams)
        got[f"face_io_us_{p}"] = us
        got[f"face_alone_us_{p}"] = bench_face_alone(framing == "fast") * TICK_S * 1e6
        got[f"core_ms_{p}"] = bench_core(framing == "fast")[1] * 1e3
    for _, framing, datagrams in PATHS:
        p = "a" if framing == "pymavlink" else "b"
        rtf, cpu_per_s, esc_hz, n_dgrams, n_frames = bench_emulator(framing, datagrams, seconds)
        got[f"proc_ms_{p}"] = cpu_per_s * 1e3
        got[f"proc_rtf_{p}"] = rtf
        got[f"proc_esc_hz_{p}"] = esc_hz
        got[f"proc_frames_per_datagram_{p}"] = n_frames / max(n_dgrams / 2, 1)
    return got


def best_of(rounds: list[dict[str, float]]) -> dict[str, float]:
    """Each CPU figure's lowest round; the process run's rate, frames per datagram and
    real-time factor from the round of its lowest CPU."""
    lowest = min(rounds, key=lambda r: r["proc_ms_b"])
    return {k: lowest[k] if k in _FROM_LOWEST else min(r[k] for r in rounds) for k in rounds[0]}


_FROM_LOWEST = frozenset(
    f"proc_{k}_{p}" for k in ("rtf", "esc_hz", "frames_per_datagram") for p in "ab"
)
#: (key, label, unit, lower is better) of the printed figures.
FIGURES = (
    ("physics_ms", "physics alone, 4 ms chunks", "ms CPU / sim s", True),
    ("esc_sample_us", "ESC noise model (esc_sample, one per ESC_STATUS instant)", "us", True),
    ("face_alone_us_a", "MAVLink face, no sockets, (a) pymavlink", "us / tick", True),
    ("face_alone_us_b", "MAVLink face, no sockets, (b) fast", "us / tick", True),
    ("face_io_us_a", "MAVLink side + real sends, (a) 1 frame/datagram", "us / tick", True),
    ("face_io_us_b", "MAVLink side + real sends, (b) batched", "us / tick", True),
    ("core_ms_a", "sans-I/O core (physics + telemetry + framing), (a)", "ms CPU / sim s", True),
    ("core_ms_b", "sans-I/O core (physics + telemetry + framing), (b)", "ms CPU / sim s", True),
    ("proc_ms_a", "emulator process, (a) pymavlink, single", "ms CPU / sim s", True),
    ("proc_ms_b", "emulator process, (b) fast, batched", "ms CPU / sim s", True),
    ("proc_rtf_b", "  (b) achieved at --speedup 1000 on this machine", "x real time", False),
    ("proc_esc_hz_b", "  (b) ESC_STATUS delivered on link 0", "Hz (simulated)", False),
    ("proc_frames_per_datagram_b", "  (b) frames per datagram", "", False),
)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--rounds", type=int, default=2, help="alternations of the trees (best of them is printed)"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="wall seconds per process run")
    parser.add_argument("--reference", default=REFERENCE_REV, help="git revision, or 'none'")
    parser.add_argument("--measure-only", action="store_true", help=argparse.SUPPRESS)
    opts = parser.parse_args(argv)
    if opts.measure_only:
        print(json.dumps(measure(opts.seconds)))
        return 0
    print(f"machine: {os.cpu_count()} CPUs, load average {_load()}")
    print("(CPU per simulated second is the load-independent figure;")
    print(" 1000 / (ms per simulated s) = the real-time factor one free core would give)")
    script = Path(__file__).resolve()
    args = ["--measure-only", "--seconds", str(opts.seconds)]
    rounds: dict[str, list[dict[str, float]]] = {"this": [], "reference": []}
    with reference_tree(opts.reference) as ref_tree:
        trees = {"this": TREE} if ref_tree is None else {"this": TREE, "reference": ref_tree}
        for _ in range(opts.rounds):
            for label, tree in trees.items():
                rounds[label].append(run_measurement(tree, script, args))
    this = best_of(rounds["this"])
    ref = best_of(rounds["reference"]) if rounds["reference"] else {}
    name = opts.reference if ref else "none"
    print(f"best of {opts.rounds} round(s); reference {name}")
    print(f"{'':62s} {'this':>9s} {'reference':>10s} {'ref/this':>9s}")
    for key, label, unit, lower_better in FIGURES:
        line = f"{label:62s} {this[key]:9.2f}"
        if key in ref:
            ratio = ref[key] / this[key] if lower_better else this[key] / ref[key]
            line += f" {ref[key]:10.2f} {ratio:8.2f}x"
        print(f"{line}  {unit}")
    face_ab = this["face_io_us_a"] / this["face_io_us_b"]
    print(
        f"paths (a) / (b) in this tree: MAVLink side with sends {face_ab:.2f},"
        f" process CPU {this['proc_ms_a'] / this['proc_ms_b']:.2f}"
    )
    beyond_us = (this["proc_ms_b"] - this["physics_ms"]) * TICK_S * 1e3
    print(
        f"process CPU beyond the physics, per 250 Hz tick: {beyond_us:.0f} us"
        " (MAVLink side + ESC noise model + event loop)"
    )
    one_core = 1000.0 / this["proc_ms_b"]
    print(
        f"one free core: {one_core:.0f}x real time; bar >= 100x"
        f" ({BAR_CPU_MS:g} ms): {'met' if this['proc_ms_b'] <= BAR_CPU_MS else 'NOT met'};"
        f" goal >= 300x ({GOAL_CPU_MS:.1f} ms): "
        f"{'met' if this['proc_ms_b'] <= GOAL_CPU_MS else 'not met'}"
    )
    print(f"load average at the end {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
