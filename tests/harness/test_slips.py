"""Counting the emulator's clock slips in its logs (harness.slips)."""

from __future__ import annotations

from pathlib import Path

from harness.slips import count_slips, scan_slips

WARNING = (
    "12:00:01 WARNING sitl_sim.emulator: behind by {lag} s of simulated time"
    " (--speedup {speedup} too high for this CPU?); slipping the clock\n"
)


def test_counts_each_warning_and_sums_the_lag() -> None:
    text = "start\n" + WARNING.format(lag="0.612", speedup="2") + "x\n"
    text += WARNING.format(lag="1.250", speedup="2")
    assert count_slips(text) == (2, 1.862, 2.0)
    assert count_slips("quad-sitl running: 0 clock slip(s)\n") == (0, 0.0, 0.0)


def test_scan_finds_the_slipped_logs_worst_first(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "emu1.txt").write_text(WARNING.format(lag="0.5", speedup="4"))
    (tmp_path / "emu2.txt").write_text(WARNING.format(lag="2.0", speedup="4") * 2)
    (tmp_path / "emu3.txt").write_text("no slip here\n")
    (tmp_path / "service.txt").write_text(WARNING.format(lag="9", speedup="4"))  # not an emulator's
    # (not the default emulator*.log names: this run's summary would list these files)
    reports = scan_slips(tmp_path, names=("emu*.txt",))
    assert [(r.path.name, r.slips, r.slipped_s) for r in reports] == [
        ("emu2.txt", 2, 4.0),
        ("emu1.txt", 1, 0.5),
    ]
