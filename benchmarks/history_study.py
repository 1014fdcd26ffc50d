"""The synthetic study of docs/DIAGNOSIS.md, "Changes that hit every rotor: the history test".

Histories from sitl_sim/campaign/synthetic_history.py (the environment model's
own physics, 40 sessions per vehicle, temperature spread 8 K, pressure altitude
300 m), a step at session 20; prints per case the vehicles flagged within 5
sessions of onset, the median delay (onset and alarm sessions both counted),
the median size, the alarming indicators and the false alarms per 1,000
sessions before onset (all sessions for the cases without a step). About two
minutes on one core.

    python benchmarks/history_study.py [--json OUT]
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.environment_model import HistoryConfig, assess_history
from sitl_sim.campaign.synthetic_history import DAY_S, T0_S, history

N_SESSIONS = 40
ONSET = 20
WITHIN = 5


def _case(n: int, kw: dict[str, Any], *, step: bool, seed: int = 123) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    cfg = HistoryConfig()
    flagged = detected = before = 0
    delays: list[int] = []
    sizes: list[float] = []
    indicators: collections.Counter[str] = collections.Counter()
    for _ in range(n):
        args = dict(kw)
        if args.pop("random_payload", False):
            args["payload_at"] = int(rng.integers(10, 35))
        a = assess_history(history(rng, N_SESSIONS, **args), cfg)
        if not a.flagged:
            continue
        at = round((a.alarm_time_s - T0_S) / DAY_S)
        flagged += 1
        indicators[a.indicator] += 1
        if not step or at < ONSET:
            before += 1
        elif at < ONSET + WITHIN:
            detected += 1
            delays.append(at - ONSET + 1)
            sizes.append(a.change)
    monitored = n * (ONSET if step else N_SESSIONS)
    return {
        "vehicles": n,
        "flagged": flagged,
        "false_alarms_per_1000_sessions": before / monitored * 1000,
        "detected_within_5": detected / n if step else None,
        "median_delay_sessions": float(np.median(delays)) if delays else None,
        "median_size": float(np.median(sizes)) if sizes else None,
        "indicators": dict(indicators),
    }


EMULATOR_NOISE: dict[str, Any] = {
    "speed_noise": 0.008,
    "p_w3_noise": 0.028,
    "cm_noise": 0.0085,
    "ac_dc": True,
    "ac_dc_noise": 0.004,
}

CASES: dict[str, tuple[int, dict[str, Any], bool]] = {
    "healthy": (300, {}, False),
    "declared +10% payload at a random session": (300, {"random_payload": True}, False),
    "undeclared +10% payload": (100, {"payload_at": ONSET, "declared": False}, True),
    "kT x0.95 on all rotors": (
        200,
        {"step_at": ONSET, "speed_step": 0.025, "p_w3_step": 0.001},
        True,
    ),
    "friction 5% on all rotors": (200, {"step_at": ONSET, "p_w3_step": 0.05}, True),
    "friction 5%, P/w^3 noise 3.4%": (
        200,
        {"step_at": ONSET, "p_w3_step": 0.05, "p_w3_noise": 0.034},
        True,
    ),
    "+1% hover speed": (200, {"step_at": ONSET, "speed_step": 0.01}, True),
    # The emulator's realistic-preset spreads (0.8 % speed, 2.8 % P/w^3, 0.85 % CM,
    # 0.4 % current AC/DC) and the AC/DC ratio's shifts it measured.
    "emulator noise, healthy": (300, {**EMULATOR_NOISE}, False),
    "emulator noise, declared +10% payload at a random session": (
        300,
        {**EMULATOR_NOISE, "random_payload": True},
        False,
    ),
    "emulator noise, kT x0.95 on all rotors": (
        200,
        {
            **EMULATOR_NOISE,
            "step_at": ONSET,
            "speed_step": 0.025,
            "p_w3_step": 0.001,
            "ac_dc_step": -0.048,
        },
        True,
    ),
    "emulator noise, friction 5% on all rotors": (
        200,
        {**EMULATOR_NOISE, "step_at": ONSET, "p_w3_step": 0.05, "ac_dc_step": -0.044},
        True,
    ),
}


def main() -> None:
    """Run every case and print one line each (``--json OUT`` also writes them)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    out = {}
    for name, (n, kw, step) in CASES.items():
        out[name] = _case(n, kw, step=step)
        print(f"{name}: {out[name]}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
