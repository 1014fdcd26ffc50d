"""CPU of the companion service during a diagnostic session, against a reference commit.

Starts the emulator in real time (speed-up 1), flies it to hover with a
pymavlink ground station, then, for this tree and for a reference commit
(default :data:`REFERENCE_REV`, the service before issue 14's cuts) measured in
the same run, alternately, against the same hovering vehicle:

1. ``rotor-health run`` idle (no session) beside the vehicle, both fast streams
   flowing;
2. ``rotor-health diagnose`` with ESC_STATUS and ACTUATOR_OUTPUT_STATUS at
   250 Hz, measured from the excitation on;

reading the companion process's CPU time from /proc. Prints each share of one
core (session: bar <= 2 %, goal 1.5 %; idle: bar <= 0.8 %), the wake-ups per
second, the ratio of this tree to the reference, the ratio of the session to a
bare pymavlink parse of the same two streams in this process (goal <= 2.5x), and
the load average before and after.

The emulator sends the companion one MAVLink frame per UDP datagram by default,
as PX4 and ArduPilot do (``--datagrams batched``: the emulator's own batching,
which real vehicles never give).

    python benchmarks/bench_service_cpu.py [--duration 20] [--idle 10]
        [--reference REV | --reference none] [--rounds 1] [--datagrams single]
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from harness.mavclient import MavClient, free_udp_port  # noqa: E402
from harness.reference import reference_tree, tree_env  # noqa: E402
from rotorlink.dialect import mavlink  # noqa: E402

#: The service before issue 14's cuts (main when they began).
REFERENCE_REV = "444f68a"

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


@dataclass
class Figures:
    """One tree's idle and session shares."""

    idle: Share
    session: Share


def measure_tree(tree: Path, gcs: MavClient, comp_port: int, args: argparse.Namespace) -> Figures:
    """Idle and session CPU of the service of ``tree`` against the hovering emulator."""
    env = tree_env(tree)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "c.toml"
        cfg.write_text(
            f'[mavlink]\nconnect = "udpin:127.0.0.1:{comp_port}"\nfast_rate_hz = 250.0\n'
            f"[session]\nmeasure_s = {args.duration}\ngate_steady_time_s = 2.0\n"
            f'[state]\ndir = "{tmp}"\n'
        )
        # Idle: the service running (no trigger) while the vehicle hovers and both
        # fast streams flow at 250 Hz.
        svc = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tree, env=env,
        )  # fmt: skip
        try:
            time.sleep(6.0)  # start-up, detection, stream requests
            idle = measure(svc.pid, args.idle)
        finally:
            svc.terminate()
            svc.wait(30)
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "diagnose", "--config", str(cfg), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=tree, env=env,
        )  # fmt: skip
        try:
            # Skip start-up (imports, detection, gate): measure from the excitation on.
            gcs.wait_for(
                "HEARTBEAT", 60.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == 25
            )
            session = measure(proc.pid, args.duration * 0.8)
            proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        # The vehicle back in its hold mode before the next tree's idle run.
        gcs.wait_for("HEARTBEAT", 30.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode != 25)
    return Figures(idle, session)


def _best(shares: list[Share]) -> Share:
    """The least disturbed of repeated measurements (least CPU)."""
    return min(shares, key=lambda s: s.cpu)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="session measuring time [s]")
    ap.add_argument("--idle", type=float, default=10.0, help="idle measuring time [s]")
    ap.add_argument("--reference", default=REFERENCE_REV, help="git revision, or 'none'")
    ap.add_argument("--rounds", type=int, default=1, help="measurements of each tree")
    ap.add_argument(
        "--datagrams", choices=("single", "batched"), default="single",
        help="the emulator's datagrams to the companion (single: as real autopilots)",
    )  # fmt: skip
    args = ap.parse_args()
    load_before = _load()
    gcs = MavClient()
    comp = free_udp_port()
    emu = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", "run", "--out", f"udp:127.0.0.1:{gcs.port}",
         "--out", f"udp:127.0.0.1:{comp},{args.datagrams}", "--speedup", "1", "--seed", "3"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    got: dict[str, list[Figures]] = {"this": [], "reference": []}
    try:
        with reference_tree(args.reference, ("companion", "rotorlink")) as ref_tree:
            gcs.wait_for("HEARTBEAT", 20.0, lambda m: m.get_srcComponent() == 1)
            gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
            gcs.wait_for("EXTENDED_SYS_STATE", 60.0, lambda m: m.landed_state == 2)
            for k in range(args.rounds):
                order = [("this", ROOT), ("reference", ref_tree)]
                for label, tree in order if k % 2 == 0 else order[::-1]:
                    if tree is not None:
                        got[label].append(measure_tree(tree, gcs, comp, args))
    finally:
        emu.terminate()
        emu.wait(10)
        gcs.close()
    bare = bare_parse_share(250.0, 5.0)
    this_idle = _best([f.idle for f in got["this"]])
    this_session = _best([f.session for f in got["this"]])
    print(f"emulator -> companion: {args.datagrams} datagrams; best of {args.rounds}")
    print(this_session.lines("companion service CPU during a session (2 x 250 Hz)"))
    print("   bar 2 %, goal 1.5 %")
    print(this_idle.lines("companion service CPU idle, no session (2 x 250 Hz)"))
    print("   bar 0.8 %")
    if got["reference"]:
        ref_idle = _best([f.idle for f in got["reference"]])
        ref_session = _best([f.session for f in got["reference"]])
        print(ref_session.lines(f"reference {args.reference} during a session"))
        print(ref_idle.lines(f"reference {args.reference} idle"))
        print(
            f"ratio this / reference: session {this_session.cpu / ref_session.cpu:5.2f} x,"
            f" idle {this_idle.cpu / ref_idle.cpu:5.2f} x"
        )
    print(f"reference: bare pymavlink parse of the same streams: {100 * bare:5.2f} % of one core")
    print(
        f"ratio service in session / bare parse:               {this_session.cpu / bare:5.1f} x"
        "   (goal 2.5 x)"
    )
    print(f"load average: before {load_before}, after {_load()}")


if __name__ == "__main__":
    main()
