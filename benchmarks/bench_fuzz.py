"""Fuzz figures (issue 6): 100,000 fuzzed frames into the companion and into the emulator.

Usage::

    python benchmarks/bench_fuzz.py            # 100,000 frames each way
    python benchmarks/bench_fuzz.py --quick    # 10,000 each way

One emulator flies (``--speedup 2``, realistic noise) with the companion's link
through :class:`harness.relay.LossyRelay` (clean profile); the fuzz enters
through the relay from the socket each endpoint trusts as its peer.

Companion: ``rotor-health diagnose`` sessions run back to back while fuzz
frames go in at ``--rate`` per second, until the frame budget is spent. Two
mixes: *full* (absurd frames carry ``time_usec`` jumping back and forward,
which a companion must read as a reboot: those sessions abort) and
*consistent-time* (the same fuzz, absurd frames stamped with the vehicle's own
time, so sessions can complete). Figures: sessions and verdict counts per mix,
tracebacks in the logs, and the clean reference session.

Emulator: the same number of frames into its companion link in POSHOLD;
figures: alive, mode, altitude, still answering, and the simulated-clock rate
during the fuzz against the rate measured just before it (the reference ratio).
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.flight import RelayFlight
from harness.fuzz import MavFuzzer

FALSE_FAULTS = ("localized", "global")


def _latest_vehicle_us(flight: RelayFlight) -> int:
    for m in reversed(flight.gcs.log[-200:]):
        if m.get_type() == "ATTITUDE":
            return int(m.time_boot_ms) * 1000
    return 0


def _sim_rate(flight: RelayFlight, wall_s: float) -> float:
    """Simulated seconds per wall second over ``wall_s`` of ground-station ATTITUDE."""
    mark = len(flight.gcs.log)
    w0 = time.monotonic()
    flight.gcs.pump(wall_s)
    att = [m for m in flight.gcs.log[mark:] if m.get_type() == "ATTITUDE"]
    if len(att) < 2:
        return 0.0
    return float(att[-1].time_boot_ms - att[0].time_boot_ms) * 1e-3 / (time.monotonic() - w0)


def fuzz_companion(
    flight: RelayFlight, frames: int, rate_hz: float, *, time_jumps: bool, seed: int
) -> dict[str, Any]:
    fuzz = MavFuzzer(
        seed, "companion", time_jumps=time_jumps, now_us=lambda: _latest_vehicle_us(flight)
    )
    per_tick = max(1, int(rate_hz * 0.1))
    sent = 0
    verdicts: collections.Counter[str] = collections.Counter()
    tracebacks = 0
    reasons: collections.Counter[str] = collections.Counter()
    t0 = time.monotonic()
    while sent < frames:

        def during(_proc: Any) -> bool:
            nonlocal sent
            n = min(per_tick, frames - sent)
            for data in fuzz.frames(n):
                flight.relay.inject_to_companion(data)
            sent += n
            return sent >= frames

        run = flight.diagnose_with(during)
        tracebacks += run.stderr.count("Traceback")
        try:
            rep = run.report
        except AssertionError:
            verdicts["no report (crash)"] += 1
            continue
        verdicts[rep["verdict"]] += 1
        if rep.get("reason"):
            reasons[str(rep["reason"]).split(":")[0][:60]] += 1
    return {
        "frames": sent,
        "wall_s": time.monotonic() - t0,
        "verdicts": dict(verdicts),
        "reasons": dict(reasons.most_common(4)),
        "tracebacks": tracebacks,
        "kinds": dict(fuzz.counts),
    }


def fuzz_emulator(flight: RelayFlight, frames: int, rate_hz: float, seed: int) -> dict[str, Any]:
    ref_rate = _sim_rate(flight, 2.0)
    log_before = len(flight.emulator_log())
    fuzz = MavFuzzer(seed, "vehicle")
    per_tick = max(1, int(rate_hz * 0.02))
    sent = 0
    mark = len(flight.gcs.log)
    w0 = time.monotonic()
    while sent < frames:
        n = min(per_tick, frames - sent)
        for data in fuzz.frames(n):
            flight.relay.inject_to_vehicle(data)
        sent += n
        flight.gcs.pump(0.02)
    wall = time.monotonic() - w0
    att = [m for m in flight.gcs.log[mark:] if m.get_type() == "ATTITUDE"]
    rate = (att[-1].time_boot_ms - att[0].time_boot_ms) * 1e-3 / wall if len(att) > 1 else 0.0
    pos = flight.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=len(flight.gcs.log))
    new_log = flight.emulator_log()[log_before:]
    return {
        "frames": sent,
        "wall_s": wall,
        "alive": flight.alive(),
        "mode": flight.vehicle_mode(),
        "altitude_m": -float(pos.z),
        "answers": flight.gcs.command(31999) == 3,
        "sim_rate": rate,
        "ref_sim_rate": ref_rate,
        "tracebacks": new_log.count("Traceback"),
        "kinds": dict(fuzz.counts),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10,000 frames each way")
    ap.add_argument("--frames", type=int, default=None, help="frames each way (default 100000)")
    ap.add_argument("--rate", type=float, default=2000.0, help="fuzz frames per second")
    ap.add_argument("--seed", type=int, default=20261213)
    args = ap.parse_args()
    frames = args.frames or (10_000 if args.quick else 100_000)
    with tempfile.TemporaryDirectory() as tmp:
        flight = RelayFlight(Path(tmp), speedup=2.0, seed=3)
        try:
            flight.start_emulator()
            flight.take_off()
            t0 = time.monotonic()
            ref = flight.diagnose()
            ref_wall = time.monotonic() - t0
            ref_rep = ref.report
            print(
                f"reference (clean, no fuzz): {ref_rep['verdict']}, "
                f"{ref_rep['windows_used']} windows, {ref_wall:.1f} s wall"
            )
            results = {}
            for mix, jumps in (("full", True), ("consistent-time", False)):
                r = fuzz_companion(flight, frames // 2, args.rate, time_jumps=jumps, seed=args.seed)
                results[mix] = r
                sessions = sum(r["verdicts"].values())
                false = sum(r["verdicts"].get(v, 0) for v in FALSE_FAULTS)
                print(
                    f"companion fuzz [{mix}]: {r['frames']} frames in {r['wall_s']:.1f} s "
                    f"({r['frames'] / r['wall_s']:.0f}/s), {sessions} sessions "
                    f"{r['verdicts']}, false faults {false}, tracebacks {r['tracebacks']}, "
                    f"wall per session / reference {r['wall_s'] / max(sessions, 1) / ref_wall:.2f}"
                )
                print(f"  reasons: {r['reasons']}")
            e = fuzz_emulator(flight, frames, args.rate, args.seed + 1)
            print(
                f"emulator fuzz: {e['frames']} frames in {e['wall_s']:.1f} s "
                f"({e['frames'] / e['wall_s']:.0f}/s), alive {e['alive']}, mode {e['mode']}, "
                f"altitude {e['altitude_m']:.2f} m, answers {e['answers']}, "
                f"tracebacks {e['tracebacks']}, sim rate {e['sim_rate']:.2f} vs "
                f"{e['ref_sim_rate']:.2f} before (ratio "
                f"{e['sim_rate'] / max(e['ref_sim_rate'], 1e-9):.2f})"
            )
            ok = (
                all(
                    r["tracebacks"] == 0
                    and not any(r["verdicts"].get(v) for v in (*FALSE_FAULTS, "no report (crash)"))
                    for r in results.values()
                )
                and e["alive"]
                and e["tracebacks"] == 0
            )
            print("PASS" if ok else "FAIL")
            return 0 if ok else 1
        finally:
            flight.close()


if __name__ == "__main__":
    raise SystemExit(main())
