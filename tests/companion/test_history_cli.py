"""``rotor-health history``: a store filled by the real HistoryStore, read by main()."""

from __future__ import annotations

import json
import math
import sqlite3
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

import companion.adapters.history
from companion.adapters.history import DB_FILENAME, HistoryStore
from companion.cli import EXIT_ERROR, EXIT_OK, main
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.reports import SessionReport

T0 = datetime(2026, 12, 1, 12, 0, tzinfo=UTC)

ARDUPILOT_EXCITATION = {
    "autopilot": "ardupilot",
    "amplitude": 0.0271,
    "yaw_rate_amplitude_deg_s": 21.5,
    "bound_by": "ATC_ACCEL_Y_MAX",
    "max_excursion_m": math.nan,
}


def _report(
    day: int,
    verdict: Verdict,
    *,
    vehicle: str = "sys1",
    cm: float | None = None,
    s12: float = 0.01,
    reason: str | None = None,
    excitation: dict[str, Any] | None = None,
) -> SessionReport:
    rotors = (3,) if verdict is Verdict.LOCALIZED else ()
    features = (
        None
        if verdict is Verdict.ABORTED
        else {"version": 1, "excitation_freq_hz": 5.0, "ref_amplitude": 0.0298}
    )
    return SessionReport(
        result=DiagnosisResult(
            verdict,
            rotors=rotors,
            s12=s12,
            s34=-0.004,
            cm=cm,
            windows_used=0 if verdict is Verdict.ABORTED else 8,
            reason=reason,
            details={"fault_type": "thrust"} if verdict is Verdict.LOCALIZED else {},
        ),
        vehicle=vehicle,
        started_utc=T0 + timedelta(days=day),
        finished_utc=T0 + timedelta(days=day, seconds=30),
        baseline_present=cm is not None,
        trigger="gcs",
        bus_voltage_v=15.6,
        esc_temperature_c=(31.0, 32.0, 33.0, 34.0),
        features=features,
        excitation=excitation or {},
    )


def _fill(state: Path) -> None:
    """Healthy, localised (ArduPilot), inconclusive, aborted; a baseline after day 0."""
    with HistoryStore(state) as store:
        store.record_session(_report(0, Verdict.HEALTHY))
        store.save_baseline("sys1", "{}", n_sessions=4, created_utc=T0 + timedelta(days=0, hours=2))
        store.record_session(
            _report(1, Verdict.LOCALIZED, cm=-0.012, s12=0.215, excitation=ARDUPILOT_EXCITATION)
        )
        store.record_session(
            _report(2, Verdict.INCONCLUSIVE, s12=math.nan, reason="too few valid windows")
        )
        store.record_session(
            _report(3, Verdict.ABORTED, s12=math.nan, reason="vehicle left DIAG_HOVER")
        )


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["history", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def _no_nan(text: str) -> Any:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in JSON output")

    return json.loads(text, parse_constant=refuse)


def test_text_lists_sessions_newest_first_then_baseline_and_trend(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(tmp_path)
    code, out, err = _run(capsys, "--state-dir", str(tmp_path))
    assert code == EXIT_OK and err == ""
    lines = out.splitlines()
    assert lines[0] == f"history in {tmp_path / DB_FILENAME}"
    assert "vehicle sys1: 4 session(s), newest first" in lines
    rows = [ln for ln in lines if ln.startswith("  2026-")]
    assert [r.split()[0] for r in rows] == [
        "2026-12-04T12:00:30Z",
        "2026-12-03T12:00:30Z",
        "2026-12-02T12:00:30Z",
        "2026-12-01T12:00:30Z",
    ]
    aborted, inconclusive, localised, healthy = rows
    assert " aborted " in aborted and aborted.endswith("reason: vehicle left DIAG_HOVER")
    assert " n/a  reason" in aborted  # no features: no excitation figures
    assert " inconclusive " in inconclusive
    assert inconclusive.endswith("5 Hz a=0.030  reason: too few valid windows")
    assert " localised fault  3 " in localised and "+0.215" in localised
    assert "-1.2%" in localised
    assert localised.endswith("5 Hz a=0.030 yaw +-21.5 deg/s (ardupilot)")
    assert " healthy " in healthy and "reason" not in healthy
    assert "  baseline: from 4 healthy session(s), made 2026-12-01T14:00:00Z" in lines
    assert lines[-1].startswith("  trend: insufficient_history: 0 session(s) with a baseline")


def test_json_is_one_object_with_sessions_baseline_and_trend(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(tmp_path)
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--json")
    assert code == EXIT_OK
    assert len(out.strip().splitlines()) == 1
    doc = _no_nan(out)
    assert doc["exists"] is True and doc["database"] == str(tmp_path / DB_FILENAME)
    (veh,) = doc["vehicles"]
    assert veh["vehicle"] == "sys1" and veh["n_sessions"] == 4
    sessions = veh["sessions"]
    assert [s["verdict"] for s in sessions] == ["aborted", "inconclusive", "localized", "healthy"]
    assert [s["reason"] for s in sessions][:2] == [
        "vehicle left DIAG_HOVER",
        "too few valid windows",
    ]
    loc = sessions[2]
    assert loc["rotors"] == [3] and loc["s12"] == pytest.approx(0.215)
    assert loc["cm"] == pytest.approx(-0.012) and loc["severity"] == "warning"
    assert loc["finished"] == "2026-12-02T12:00:30.000Z"
    assert loc["excitation"]["yaw_rate_amplitude_deg_s"] == pytest.approx(21.5)
    assert loc["excitation"]["bound_by"] == "ATC_ACCEL_Y_MAX"
    assert loc["excitation"]["max_excursion_m"] is None
    assert loc["excitation"]["frequency_hz"] == pytest.approx(5.0)
    assert loc["excitation"]["applied_amplitude"] == pytest.approx(0.0298)
    assert "trend" not in loc and "features" not in loc
    assert sessions[0]["excitation"] == {"frequency_hz": None, "applied_amplitude": None}
    assert veh["baseline"] == {"id": 1, "created": "2026-12-01T14:00:00.000Z", "n_sessions": 4}
    assert veh["trend"]["kind"] == "insufficient_history"


def test_limit_keeps_the_newest(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fill(tmp_path)
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--limit", "2")
    assert code == EXIT_OK
    assert "vehicle sys1: 4 session(s), the newest 2 shown" in out
    rows = [ln for ln in out.splitlines() if ln.startswith("  2026-")]
    assert [r.split()[0][:10] for r in rows] == ["2026-12-04", "2026-12-03"]
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--limit", "1", "--json")
    (veh,) = _no_nan(out)["vehicles"]
    assert [s["verdict"] for s in veh["sessions"]] == ["aborted"] and veh["n_sessions"] == 4


@pytest.mark.parametrize("bad", ["0", "-3", "x"])
def test_limit_must_be_positive(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str
) -> None:
    code, _, err = _run(capsys, "--state-dir", str(tmp_path), "--limit", bad)
    assert code == EXIT_ERROR and "--limit" in err


def test_vehicles_are_grouped_and_one_can_be_chosen(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(tmp_path)
    with HistoryStore(tmp_path) as store:
        store.record_session(_report(9, Verdict.HEALTHY, vehicle="alpha"))
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path))
    assert code == EXIT_OK
    assert out.index("vehicle alpha: 1 session(s)") < out.index("vehicle sys1: 4 session(s)")
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--vehicle", "alpha", "--json")
    doc = _no_nan(out)
    assert [v["vehicle"] for v in doc["vehicles"]] == ["alpha"]
    assert doc["vehicles"][0]["baseline"] is None
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--vehicle", "nobody")
    assert code == EXIT_OK and out.startswith("no sessions of vehicle nobody yet")


def test_empty_store_says_no_sessions_yet(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    HistoryStore(tmp_path).close()
    code, out, err = _run(capsys, "--state-dir", str(tmp_path))
    assert (code, err) == (EXIT_OK, "")
    assert out == f"no sessions yet in {tmp_path / DB_FILENAME}\n"
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--json")
    assert code == EXIT_OK and _no_nan(out)["vehicles"] == []


def test_missing_state_dir_says_no_sessions_yet_and_creates_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "never"
    code, out, err = _run(capsys, "--state-dir", str(missing))
    assert (code, err) == (EXIT_OK, "")
    assert out.startswith("no sessions yet:") and "does not exist" in out
    code, out, _ = _run(capsys, "--state-dir", str(missing), "--json")
    assert _no_nan(out) == {
        "schema": 1,
        "database": str(missing / DB_FILENAME),
        "exists": False,
        "vehicles": [],
    }
    assert not missing.exists()


def test_state_dir_without_a_flag_comes_from_the_configuration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(tmp_path / "state")
    cfg = tmp_path / "config.toml"
    cfg.write_text(f'[state]\ndir = "{tmp_path / "state"}"\n')
    code, out, _ = _run(capsys, "--config", str(cfg))
    assert code == EXIT_OK and "vehicle sys1: 4 session(s)" in out


def test_corrupt_database_is_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / DB_FILENAME).write_bytes(bytes(range(256)) * 64)
    for extra in ((), ("--json",)):
        code, out, err = _run(capsys, "--state-dir", str(tmp_path), *extra)
        assert code == EXIT_ERROR and out == ""
        assert err.count("\n") == 1 and err.startswith("rotor-health: history database ")
        assert "not a database" in err


def test_state_dir_that_is_a_file_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, out, err = _run(capsys, "--state-dir", str(blocker))
    assert code == EXIT_ERROR and out == "" and "not a directory" in err


def test_reading_beside_an_open_write_transaction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The service's connection mid-write (WAL): the reader neither waits nor blocks it."""
    _fill(tmp_path)
    writer = HistoryStore(tmp_path)
    try:
        writer._conn.execute("BEGIN IMMEDIATE")
        writer.record_session(_report(5, Verdict.HEALTHY, cm=0.001))
        t0 = time.monotonic()
        code, out, err = _run(capsys, "--state-dir", str(tmp_path), "--json")
        elapsed_s = time.monotonic() - t0
        assert (code, err) == (EXIT_OK, "")
        assert elapsed_s < companion.adapters.history.DEFAULT_BUSY_TIMEOUT_S / 2
        assert _no_nan(out)["vehicles"][0]["n_sessions"] == 4  # the committed ones
        writer._conn.execute("COMMIT")  # the reader held no lock that stops it
        writer.record_session(_report(6, Verdict.HEALTHY, cm=0.002))
    finally:
        writer.close()
    code, out, _ = _run(capsys, "--state-dir", str(tmp_path), "--json")
    assert _no_nan(out)["vehicles"][0]["n_sessions"] == 6


def test_a_database_locked_for_too_long_is_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rollback journal (WAL refused, e.g. a network mount) and a writer that keeps the lock."""
    _fill(tmp_path)
    monkeypatch.setattr(companion.adapters.history, "DEFAULT_BUSY_TIMEOUT_S", 0.2)
    raw = sqlite3.connect(tmp_path / DB_FILENAME, isolation_level=None)
    try:
        assert raw.execute("PRAGMA journal_mode=DELETE").fetchone()[0] == "delete"
        raw.execute("BEGIN EXCLUSIVE")
        t0 = time.monotonic()
        code, out, err = _run(capsys, "--state-dir", str(tmp_path))
        assert time.monotonic() - t0 < 5.0
        assert code == EXIT_ERROR and out == ""
        assert err.count("\n") == 1 and "busy" in err and "waited 0.2 s" in err
        raw.execute("ROLLBACK")
        code, out, _ = _run(capsys, "--state-dir", str(tmp_path))
        assert code == EXIT_OK and "vehicle sys1: 4 session(s)" in out
    finally:
        raw.close()


def test_reading_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fill(tmp_path)
    db = tmp_path / DB_FILENAME
    before = db.read_bytes()
    code, _, _ = _run(capsys, "--state-dir", str(tmp_path))
    assert code == EXIT_OK
    assert db.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [DB_FILENAME]
