"""Soak and link-quality figures (issue 6).

Usage::

    python benchmarks/bench_soak.py                 # 200 sessions, --speedup 10
    python benchmarks/bench_soak.py --quick         # 20 sessions
    python benchmarks/bench_soak.py --link          # 10 seeded bad-radio runs per verdict
    python benchmarks/bench_soak.py --link --quick  # 3 per verdict

Soak: ``rotor-health run`` stays up while the ground station triggers session
after session (MAV_CMD_USER_1) on an emulator at ``--speedup 10``. The emulated
battery lasts minutes of hover, so every ``--swap-every`` sessions (10) the
emulator is restarted and flown again: a battery swap, i.e. a reboot under the
running service. After each
session the service's resident memory (VmRSS), open file descriptors and
threads are read from /proc. Figures: verdict counts, sessions without an
answer, RSS / fd / thread growth after warm-up (the first 10 % of sessions,
at least 5), and the last session's wall time against the first's (the
reference ratio: no slowdown over the run).

Link: one emulator at ``--speedup 2``, calibrated (2 sessions) on a clean
link; the reference verdict of each case (healthy, kT x 0.9 on rotor 3,
friction 5 % on rotor 2) is measured on the clean link, then each case runs
``--runs`` times through :data:`harness.relay.RADIO_BAD` with relay seeds
0..runs-1. Figure: runs whose verdict and rotors equal the clean link's.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.flight import RelayFlight, ServiceProc
from harness.relay import CLEAN, RADIO_BAD
from sitl_sim.params import friction_for_fraction

VERDICT_NAMES = {0: "healthy", 1: "localized", 2: "global", 3: "inconclusive", 4: "aborted"}


def proc_figures(pid: int) -> dict[str, int]:
    """VmRSS [kB], open fds and threads of a process, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in status if ":" in line)
    return {
        "rss_kb": int(fields["VmRSS"].split()[0]),
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
        "threads": int(fields["Threads"]),
    }


def slipped_ok(reasons: collections.Counter[str]) -> bool:
    """Every non-verdict names a reason (an empty or generic text would hide a bug)."""
    return all(":" in text for text in reasons)


def soak(sessions: int, speedup: float, swap_every: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        flight = RelayFlight(Path(tmp), speedup=speedup, seed=3)
        verdicts: collections.Counter[str] = collections.Counter()
        samples: list[dict[str, int]] = []
        walls: list[float] = []
        reasons: collections.Counter[str] = collections.Counter()
        missing = 0
        swaps = 0
        try:
            flight.start_emulator()
            flight.take_off()
            svc = ServiceProc(flight, name="soak")
            try:
                for k in range(sessions):
                    if k and swap_every and k % swap_every == 0:
                        # Battery swap: the emulated pack (5 Ah at 55 %) lasts minutes of
                        # hover, 200 sessions are ~100 simulated minutes. A swap is a
                        # reboot, which the service must ride through.
                        flight.restart_emulator()
                        swaps += 1
                    t0 = time.monotonic()
                    if svc.trigger(timeout_s=60.0) != 0:
                        missing += 1
                        flight.gcs.pump(1.0)
                        continue
                    try:
                        v = svc.wait_verdict(120.0)
                    except AssertionError:
                        missing += 1
                        continue
                    walls.append(time.monotonic() - t0)
                    verdicts[VERDICT_NAMES.get(v.verdict, str(v.verdict))] += 1
                    if v.verdict in (3, 4):
                        reasons[v.text[:120]] += 1
                        if reasons[v.text[:120]] == 1:
                            print(f"  session {k + 1}: {v.text}", flush=True)
                    elif v.verdict in (1, 2):
                        # No fault is injected: every such verdict is a false alarm.
                        print(f"  session {k + 1}: FALSE ALARM {v.text}", flush=True)
                    samples.append(proc_figures(svc.pid))
                    # The gcs log grows with every message; keep the bench's own memory flat.
                    if len(flight.gcs.log) > 50_000:
                        del flight.gcs.log[:-5_000]
                        del flight.gcs.wall[:-5_000]
                    if (k + 1) % 10 == 0:
                        print(f"  {k + 1} sessions: {dict(verdicts)}, {samples[-1]}", flush=True)
                alive = svc.proc.poll() is None
                beat = flight.gcs.wait_for(
                    "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1, since=len(flight.gcs.log)
                )
                pos = flight.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=len(flight.gcs.log))
                vehicle = (
                    f"mode {beat.custom_mode}, armed {bool(beat.base_mode & 128)}, "
                    f"altitude {-pos.z:.2f} m"
                )
            finally:
                rc = svc.stop()
            tracebacks = svc.log().count("Traceback")
        finally:
            flight.close()
    warm = max(5, sessions // 10)
    if len(samples) <= warm:
        print("too few sessions for growth figures")
        return 1
    first, last = samples[warm - 1], samples[-1]
    peak_rss = max(s["rss_kb"] for s in samples[warm - 1 :])
    growth_mb = (last["rss_kb"] - first["rss_kb"]) / 1024
    peak_growth_mb = (peak_rss - first["rss_kb"]) / 1024
    print(f"soak: {sessions} sessions at --speedup {speedup:g}, {swaps} battery swaps (reboots)")
    print(f"  verdicts {dict(verdicts)}, no answer {missing}")
    for text, n in reasons.most_common(5):
        print(f"    {n} x {text}")
    print(
        f"  RSS after warm-up ({warm} sessions) {first['rss_kb'] / 1024:.1f} MB, "
        f"at end {last['rss_kb'] / 1024:.1f} MB: growth {growth_mb:+.2f} MB "
        f"(peak {peak_growth_mb:+.2f} MB; limit 10 MB, ratio {peak_growth_mb / 10:.2f})"
    )
    print(f"  fds {first['fds']} -> {last['fds']}, threads {first['threads']} -> {last['threads']}")
    print(
        f"  session wall: first {walls[0]:.2f} s, last {walls[-1]:.2f} s, median "
        f"{sorted(walls)[len(walls) // 2]:.2f} s (last / first {walls[-1] / walls[0]:.2f})"
    )
    print(f"  service alive {alive}, exit {rc}, tracebacks {tracebacks}; vehicle at end: {vehicle}")
    verdict_share = (verdicts.get("healthy", 0)) / max(sum(verdicts.values()), 1)
    print(f"  sessions that reached a verdict: {verdict_share:.0%}")
    bad = verdicts.get("localized", 0) + verdicts.get("global", 0)
    ok = (
        alive
        and rc == 0
        and tracebacks == 0
        and missing == 0
        and bad == 0
        and peak_growth_mb <= 10
        and slipped_ok(reasons)
        and verdict_share >= 0.8
        and last["fds"] <= first["fds"]
    )
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


def link(runs: int) -> int:
    cases: list[tuple[str, tuple[str, float, float] | None]] = [
        ("healthy", None),
        ("kt-10 rotor 3", ("SIM_M3_KT", 0.9, 1.0)),
        ("friction rotor 2", ("SIM_M2_FRIC", friction_for_fraction(0.05), 0.0)),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        flight = RelayFlight(Path(tmp), speedup=2.0, seed=3)
        results: dict[str, Any] = {}
        try:
            flight.start_emulator()
            flight.take_off()
            cal = flight.calibrate(2)
            if cal.rc != 0:
                print("calibration failed:", cal.stderr[-2000:])
                return 1
            for name, fault in cases:
                if fault is not None:
                    flight.set_param(fault[0], fault[1])
                try:
                    flight.relay.profile = CLEAN
                    ref = flight.diagnose().report
                    want = (ref["verdict"], ref["rotors"])
                    got = []
                    flight.relay.profile = RADIO_BAD
                    for seed in range(runs):
                        flight.relay.reseed(seed)
                        rep = flight.diagnose().report
                        got.append((rep["verdict"], rep["rotors"]))
                        why = f" [{rep.get('reason')}]" if rep.get("reason") else ""
                        print(f"  {name} seed {seed}: {got[-1]}{why} (clean {want})", flush=True)
                finally:
                    flight.relay.profile = CLEAN
                    if fault is not None:
                        flight.set_param(fault[0], fault[2])
                results[name] = (want, got)
        finally:
            flight.close()
    ok = True
    print(f"link quality: {runs} seeded runs per case through {RADIO_BAD}")
    for name, (want, got) in results.items():
        same = sum(g == want for g in got)
        need = -(-9 * runs // 10)
        ok &= same >= need
        print(f"  {name}: clean {want}; same on the bad link in {same}/{runs} (need {need})")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 sessions / 3 runs per case")
    ap.add_argument("--link", action="store_true", help="the link-quality figures instead")
    ap.add_argument("--sessions", type=int, default=None, help="soak sessions (default 200)")
    ap.add_argument("--runs", type=int, default=None, help="link runs per case (default 10)")
    ap.add_argument("--speedup", type=float, default=10.0, help="soak emulator speed-up")
    ap.add_argument(
        "--swap-every", type=int, default=10, help="battery swap (emulator restart) every N"
    )
    args = ap.parse_args()
    if args.link:
        return link(args.runs or (3 if args.quick else 10))
    return soak(args.sessions or (20 if args.quick else 200), args.speedup, args.swap_every)


if __name__ == "__main__":
    raise SystemExit(main())
