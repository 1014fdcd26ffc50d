"""CPU of the companion service during a diagnostic session.

Starts the emulator in real time (speed-up 1), flies it to hover with a
pymavlink ground station, then runs ``rotor-health diagnose`` with ESC_STATUS
and ACTUATOR_OUTPUT_STATUS requested at 250 Hz, and reads the companion
process's CPU time from /proc while it runs. Prints the share of one core
(bar <= 5 %, goal <= 2 %), the same for ``rotor-health run`` idle beside the
hovering vehicle, and, as the reference measured in the same run, the CPU share
of bare pymavlink parsing of the same two streams.

    python benchmarks/bench_service_cpu.py [--duration 20] [--idle 10]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from harness.mavclient import MavClient, free_udp_port  # noqa: E402
from rotorlink.dialect import mavlink  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_split_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) / TICKS, int(fields[12]) / TICKS


def cpu_exact_s(pid: int) -> float:
    """CPU seconds of all of ``pid``'s threads so far, from the scheduler's nanosecond
    account (``/proc/PID/task/*/schedstat``; /proc/PID/stat is sampled at the clock tick)."""
    total_ns = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(FileNotFoundError):  # a thread that just ended
            total_ns += int((task / "schedstat").read_text().split()[0])
    return total_ns * 1e-9


def wakeups(pid: int) -> int:
    """Voluntary context switches of ``pid``'s threads: how often it slept and woke."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        for line in (task / "status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches"):
                total += int(line.split()[1])
    return total


def bare_parse_share(rate_hz: float, seconds: float) -> float:
    """CPU share that merely parsing 2 streams at ``rate_hz`` costs (pymavlink, this process)."""
    from rotorlink.dialect import new_codec

    enc = new_codec(1, 1)
    frames = []
    for k in range(int(rate_hz * seconds)):
        t = k * 4000
        frames.append(enc.esc_status_encode(0, t, [4500] * 4, [15.0] * 4, [2.6] * 4).pack(enc))
        frames.append(enc.actuator_output_status_encode(t, 4, [0.41] * 4 + [0.0] * 28).pack(enc))
    dec = new_codec(255, 190)
    t0 = time.process_time()
    for f in frames:
        dec.parse_buffer(f)
    return (time.process_time() - t0) / seconds


@dataclass
class Share:
    """CPU of one process over a span of wall time."""

    cpu: float
    user: float
    system: float
    wakeups_hz: float

    def lines(self, what: str) -> str:
        return (
            f"{what}: {100 * self.cpu:5.2f} % of one core\n"
            f"   of which user {100 * self.user:5.2f} %, system {100 * self.system:5.2f} %"
            f" (tick-sampled), {self.wakeups_hz:6.0f} wake-ups/s"
        )


def measure(pid: int, seconds: float) -> Share:
    """CPU share of ``pid`` over the next ``seconds``."""
    (u0, s0), c0, w0, t0 = cpu_split_s(pid), cpu_exact_s(pid), wakeups(pid), time.monotonic()
    time.sleep(seconds)
    (u1, s1), c1, w1, t1 = cpu_split_s(pid), cpu_exact_s(pid), wakeups(pid), time.monotonic()
    span = t1 - t0
    return Share((c1 - c0) / span, (u1 - u0) / span, (s1 - s0) / span, (w1 - w0) / span)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="session measuring time [s]")
    ap.add_argument("--idle", type=float, default=10.0, help="idle measuring time [s]")
    args = ap.parse_args()
    gcs = MavClient()
    comp = free_udp_port()
    emu = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", "run", "--out", f"udp:127.0.0.1:{gcs.port}",
         "--out", f"udp:127.0.0.1:{comp}", "--speedup", "1", "--seed", "3"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        gcs.wait_for("HEARTBEAT", 20.0, lambda m: m.get_srcComponent() == 1)
        gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        gcs.wait_for("EXTENDED_SYS_STATE", 60.0, lambda m: m.landed_state == 2)
        with tempfile.TemporaryDirectory() as tmp:
            cfg = Path(tmp) / "c.toml"
            cfg.write_text(
                f'[mavlink]\nconnect = "udpin:127.0.0.1:{comp}"\nfast_rate_hz = 250.0\n'
                f"[session]\nmeasure_s = {args.duration}\ngate_steady_time_s = 2.0\n"
                f'[state]\ndir = "{tmp}"\n'
            )
            # Idle: the service running (no trigger) while the vehicle hovers and both
            # fast streams flow at 250 Hz.
            svc = subprocess.Popen(
                [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            try:
                time.sleep(6.0)  # start-up, detection, stream requests
                idle = measure(svc.pid, args.idle)
            finally:
                svc.terminate()
                svc.wait(30)
            proc = subprocess.Popen(
                [sys.executable, "-m", "companion", "diagnose", "--config", str(cfg), "--json"],
                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            # Skip start-up (imports, detection, gate): measure from the excitation on.
            gcs.wait_for(
                "HEARTBEAT", 60.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == 25
            )
            session = measure(proc.pid, args.duration * 0.8)
            proc.wait(120)
    finally:
        emu.terminate()
        emu.wait(10)
        gcs.close()
    ref = bare_parse_share(250.0, 5.0)
    print(session.lines("companion service CPU during a session (2 x 250 Hz)"))
    print("   bar 5 %, goal 2 %")
    print(idle.lines("companion service CPU idle, no session (2 x 250 Hz)"))
    print(f"reference: bare pymavlink parse of the same streams: {100 * ref:5.2f} % of one core")
    print(f"ratio service in session / bare parse:               {session.cpu / ref:5.1f} x")


if __name__ == "__main__":
    main()
