"""Clock slips in the emulator logs a test run left: how the suite's speed-up held.

The emulator runs simulated time at ``--speedup`` x wall time; when its process
was starved for longer than ``sitl_sim.emulator.MAX_LAG_WALL_S`` (a loaded
machine) it logs a warning and slips its clock instead of catching up. A flight
test that failed beside slips ran faster than the machine could carry at that
moment: the summary at the end of ``make test`` names those logs, so a failure
can be read against the load it met.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SlipReport", "count_slips", "scan_slips"]

#: The emulator's warning (sitl_sim/emulator.py, ``_Emulator.pace``).
_SLIP = re.compile(r"behind by ([0-9.]+) s of simulated time \(--speedup ([0-9.eE+-]+)")


@dataclass(frozen=True)
class SlipReport:
    """Slips of one emulator log: count, simulated seconds skipped, the speed-up."""

    path: Path
    slips: int
    slipped_s: float
    speedup: float


def count_slips(text: str) -> tuple[int, float, float]:
    """(slips, simulated seconds slipped, speed-up) in one emulator log's text."""
    found = _SLIP.findall(text)
    return len(found), sum(float(s) for s, _ in found), float(found[-1][1]) if found else 0.0


def scan_slips(root: Path, names: Iterable[str] = ("emulator*.log",)) -> list[SlipReport]:
    """Every log under ``root`` (matching ``names``) with at least one slip, worst first."""
    out: list[SlipReport] = []
    for pattern in names:
        for path in root.rglob(pattern):
            try:
                text = path.read_text(errors="replace")
            except OSError:
                continue
            slips, slipped_s, speedup = count_slips(text)
            if slips:
                out.append(SlipReport(path, slips, slipped_s, speedup))
    return sorted(out, key=lambda r: -r.slipped_s)
