"""SQLite history: round trips, baseline, trend points, threads, broken files."""

from __future__ import annotations

import asyncio
import json
import math
import sqlite3
import threading
import tracemalloc
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from companion.adapters.history import (
    DB_FILENAME,
    REACHED_VERDICTS,
    SCHEMA_VERSION,
    HistoryStore,
    HistoryView,
    read_history,
)
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.errors import StateStoreError
from companion.reports import SessionReport
from companion.trend import TrendKind

T0 = datetime(2026, 12, 1, 12, 0, tzinfo=UTC)


def _report(
    k: int,
    verdict: Verdict = Verdict.HEALTHY,
    *,
    cm: float | None = 0.0,
    vehicle: str = "sys1",
    voltage: float = 15.8,
    temps: tuple[float, ...] = (30.0, 31.0, 32.0, 33.0),
) -> SessionReport:
    rotors = (3,) if verdict is Verdict.LOCALIZED else ()
    reason = "too few windows" if verdict is Verdict.INCONCLUSIVE else None
    result = DiagnosisResult(
        verdict,
        rotors=rotors,
        s12=0.001 * k,
        s34=-0.002,
        cm=cm,
        windows_used=7,
        reason=reason,
        details={"iso": [0.1, float("nan")], "k": k},
    )
    features = None if verdict is Verdict.ABORTED else {"version": 1, "k": k, "x": math.nan}
    return SessionReport(
        features=features,
        result=result,
        vehicle=vehicle,
        started_utc=T0 + timedelta(days=k),
        finished_utc=T0 + timedelta(days=k, seconds=25),
        baseline_present=cm is not None,
        trigger="auto",
        bus_voltage_v=voltage,
        esc_temperature_c=temps,
    )


def test_round_trip_and_queries(tmp_path: Path) -> None:
    with HistoryStore(tmp_path / "state") as store:
        ids = [store.record_session(_report(k)) for k in range(3)]
        ids.append(store.record_session(_report(3, Verdict.LOCALIZED, cm=-0.01)))
        ids.append(
            store.record_session(
                _report(4, Verdict.INCONCLUSIVE, cm=None, temps=(math.nan,) * 4, voltage=math.nan)
            )
        )
        store.record_session(_report(5, vehicle="sys2"))
        assert len(set(ids)) == 5

        all1 = store.sessions("sys1")
        assert [r.finished_utc for r in all1] == sorted(
            (r.finished_utc for r in all1), reverse=True
        )
        assert len(all1) == 5 and len(store.sessions()) == 6

        loc = store.sessions("sys1", verdicts=[Verdict.LOCALIZED])
        assert len(loc) == 1
        rec = loc[0]
        assert rec.rotors == (3,)
        assert rec.cm == pytest.approx(-0.01)
        assert rec.s12 == pytest.approx(0.003)
        assert rec.temperature_c == pytest.approx(31.5)
        assert rec.esc_temperature_c == (30.0, 31.0, 32.0, 33.0)
        assert rec.bus_voltage_v == pytest.approx(15.8)
        assert rec.started_utc == T0 + timedelta(days=3)
        assert rec.trigger == "auto"
        assert rec.details == {"iso": [0.1, None], "k": 3}
        assert rec.features == {"version": 1, "k": 3, "x": None}

        last = store.last_session("sys1")
        assert last is not None and last.verdict is Verdict.INCONCLUSIVE
        assert last.cm is None and math.isnan(last.bus_voltage_v)
        assert math.isnan(last.temperature_c) and last.reason == "too few windows"
        assert store.last_session("nobody") is None
        reached = store.last_session("sys1", verdicts=REACHED_VERDICTS)
        assert reached is not None and reached.verdict is Verdict.LOCALIZED


def test_healthy_features_for_calibration(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(_report(1))
        store.record_session(_report(2, Verdict.LOCALIZED))
        store.record_session(_report(3))
        store.record_session(_report(4, Verdict.ABORTED, cm=None))
        store.record_session(_report(5, vehicle="other"))
        feats = store.healthy_features("sys1")
        assert [f["k"] for f in feats] == [3, 1]
        assert [f["k"] for f in store.healthy_features("sys1", limit=1)] == [3]


def test_persistent_wal_and_versioned(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(_report(1))
        path = store.path
    raw = sqlite3.connect(path)
    try:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    finally:
        raw.close()
    with HistoryStore(tmp_path) as again:
        assert len(again.sessions()) == 1


def test_baseline_newest_wins(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        assert store.load_baseline("sys1") is None
        store.save_baseline("sys1", '{"v": 1}', n_sessions=3, created_utc=T0)
        store.save_baseline("sys1", {"v": 2, "x": float("nan")}, n_sessions=5)
        store.save_baseline("sys2", '{"v": 9}', n_sessions=1)
        b = store.load_baseline("sys1")
        assert b is not None
        assert json.loads(b.data) == {"v": 2, "x": None}
        assert b.n_sessions == 5 and b.vehicle == "sys1"
        assert b.created_utc > T0


def test_trend_points_use_only_common_mode_sessions(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(_report(0, cm=None))  # no baseline yet
        store.record_session(_report(1, cm=0.01))
        store.record_session(_report(2, Verdict.LOCALIZED, cm=-0.05))
        store.record_session(_report(3, Verdict.GLOBAL, cm=-0.04, temps=()))
        store.record_session(_report(4, Verdict.ABORTED, cm=None))
        pts = store.trend_points("sys1")
        assert [p.cm for p in pts] == pytest.approx([0.01, -0.04])
        assert pts[0].time_s < pts[1].time_s
        assert pts[0].temperature_c == pytest.approx(31.5) and math.isnan(pts[1].temperature_c)
        assert store.trend("sys1").kind is TrendKind.INSUFFICIENT


def test_trend_points_restart_at_a_new_baseline(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        for k in range(3):
            store.record_session(_report(k, cm=-0.05))
        store.save_baseline("sys1", "{}", n_sessions=3, created_utc=T0 + timedelta(days=5))
        for k in range(6, 9):
            store.record_session(_report(k, cm=0.001 * k))
        assert [p.cm for p in store.trend_points("sys1")] == pytest.approx([0.006, 0.007, 0.008])
        assert len(store.trend_points("sys1", since_baseline=False)) == 6


def test_trend_from_a_degrading_history(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        for k in range(12):
            wobble = 0.004 * (-1) ** k
            store.record_session(_report(k, cm=-0.006 * k + wobble, voltage=15.0 + (k % 3) * 0.5))
        assert store.trend("sys1").kind is TrendKind.DEGRADATION


def test_history_scan_memory_does_not_grow_with_the_history(tmp_path: Path) -> None:
    """The history test reads every session since the baseline, each with its features
    (~10 kB of JSON in a flight): one row at a time, so the scan's peak memory grows by
    a HistorySession (~0.3 kB) per stored session, not by the rows (docs/RELIABILITY.md,
    Soak: before, the service's RSS grew with every session)."""

    def record(store: HistoryStore, ks: range) -> None:
        for k in ks:
            blob = [math.sin(0.1 * i + k) for i in range(450)]
            store.record_session(replace(_report(k), features={"version": 1, "blob": blob}))

    def scan_peak(store: HistoryStore) -> int:
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            assert store.history_sessions("sys1")
            return tracemalloc.get_traced_memory()[1] - before
        finally:
            tracemalloc.stop()

    with HistoryStore(tmp_path) as store:
        record(store, range(20))
        small = scan_peak(store)
        record(store, range(20, 220))
        large = scan_peak(store)
    # Before: +2.2 MB for the 200 more sessions (their rows held at once); now +33 kB.
    assert large - small < 200 * 1_000, (small, large)


def test_thread_safe_under_concurrent_writers(tmp_path: Path) -> None:
    store = HistoryStore(tmp_path)
    errors: list[BaseException] = []

    def writer(n: int) -> None:
        try:
            for k in range(40):
                store.record_session(_report(k, vehicle=f"v{n}"))
                store.sessions(f"v{n}", limit=1)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(n,)) for n in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(store.sessions()) == 240

    async def via_to_thread() -> list[int]:
        return await asyncio.gather(
            *(asyncio.to_thread(store.record_session, _report(k)) for k in range(20))
        )

    ids = asyncio.run(via_to_thread())
    assert len(set(ids)) == 20
    store.close()


def test_corrupt_file_is_a_state_store_error(tmp_path: Path) -> None:
    (tmp_path / "history.sqlite3").write_bytes(b"this is not a database" * 100)
    with pytest.raises(StateStoreError, match=r"history\.sqlite3") as info:
        HistoryStore(tmp_path)
    assert "\n" not in str(info.value)


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    raw = sqlite3.connect(tmp_path / "history.sqlite3")
    raw.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    raw.close()
    with pytest.raises(StateStoreError, match="newer"):
        HistoryStore(tmp_path)


def test_unwritable_location_is_a_state_store_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StateStoreError, match="cannot create its directory"):
        HistoryStore(blocker / "state")


def test_closed_store_raises_state_store_error(tmp_path: Path) -> None:
    store = HistoryStore(tmp_path)
    store.close()
    with pytest.raises(StateStoreError):
        store.record_session(_report(1))


def test_excitation_round_trip(tmp_path: Path) -> None:
    exc = {"autopilot": "px4", "yaw_rate_amplitude_deg_s": 18.0, "max_excursion_m": math.nan}
    with HistoryStore(tmp_path) as store:
        store.record_session(replace(_report(1), excitation=exc))
        store.record_session(_report(2))
        newest, oldest = store.sessions("sys1")
    assert oldest.excitation == {
        "autopilot": "px4",
        "yaw_rate_amplitude_deg_s": 18.0,
        "max_excursion_m": None,
    }
    assert newest.excitation == {}


_V3_COLUMNS = (
    "air_density_kg_m3",
    "air_pressure_pa",
    "air_temperature_c",
    "density_source",
    "payload_kg",
)


def _as_version_2(path: Path) -> None:
    """What a store written before the environment columns looks like."""
    raw = sqlite3.connect(path)
    try:
        for column in _V3_COLUMNS:
            raw.execute(f"ALTER TABLE sessions DROP COLUMN {column}")
        raw.execute("PRAGMA user_version=2")
        raw.commit()
    finally:
        raw.close()


def _as_version_1(path: Path) -> None:
    """What a store written before the excitation column looks like."""
    _as_version_2(path)
    raw = sqlite3.connect(path)
    try:
        raw.execute("ALTER TABLE sessions DROP COLUMN excitation")
        raw.execute("PRAGMA user_version=1")
        raw.commit()
    finally:
        raw.close()


def test_version_1_file_is_read_as_is_and_migrated_on_write(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(_report(1))
        path = store.path
    _as_version_1(path)
    view = read_history(tmp_path)
    assert [len(v.sessions) for v in view.vehicles] == [1]
    assert view.vehicles[0].sessions[0].excitation == {}
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA user_version").fetchone()[0] == 1  # the reader changed nothing
    raw.close()
    with HistoryStore(tmp_path) as store:
        store.record_session(replace(_report(2), excitation={"autopilot": "ardupilot"}))
        assert [r.excitation for r in store.sessions("sys1")] == [{"autopilot": "ardupilot"}, {}]
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
    raw.close()


ENV = {
    "air_density_kg_m3": 1.118,
    "air_pressure_pa": 95461.0,
    "air_temperature_c": 24.5,
    "density_source": "baro",
    "payload_kg": 0.25,
}


def test_environment_is_stored_and_read_back(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(replace(_report(1), environment=ENV))
        store.record_session(_report(2))
        newest, oldest = store.sessions("sys1")
    assert oldest.environment == ENV and oldest.payload_kg == 0.25
    assert newest.environment == {} and math.isnan(newest.air_density_kg_m3)
    assert newest.density_source == ""


def test_version_2_file_is_migrated_to_3_keeping_its_rows(tmp_path: Path) -> None:
    with HistoryStore(tmp_path) as store:
        store.record_session(replace(_report(1), excitation={"autopilot": "px4"}))
        store.record_session(_report(2, cm=0.002))
        path = store.path
        before = [(r.verdict, r.cm, r.excitation, r.features) for r in store.sessions()]
    _as_version_2(path)
    view = read_history(tmp_path)  # a reader takes it as it is
    assert [r.environment for r in view.vehicles[0].sessions] == [{}, {}]
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA user_version").fetchone()[0] == 2
    raw.close()
    with HistoryStore(tmp_path) as store:
        store.record_session(replace(_report(3), environment=ENV))
        rows = store.sessions()
    assert [(r.verdict, r.cm, r.excitation, r.features) for r in rows[1:]] == before
    assert rows[0].environment == ENV
    assert [r.environment for r in rows[1:]] == [{}, {}]
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA user_version").fetchone()[0] == 3
    cols = {row[1] for row in raw.execute("PRAGMA table_info(sessions)")}
    raw.close()
    assert set(_V3_COLUMNS) <= cols


def test_read_only_store_never_writes(tmp_path: Path) -> None:
    with pytest.raises(StateStoreError, match="no such file"):
        HistoryStore(tmp_path / "none", read_only=True)
    assert not (tmp_path / "none").exists()
    HistoryStore(tmp_path).close()
    with HistoryStore(tmp_path, read_only=True) as ro:
        with pytest.raises(StateStoreError, match="readonly"):
            ro.record_session(_report(1))
        assert ro.sessions() == [] and ro.vehicles() == {}


def test_read_history_groups_vehicles_with_baseline_and_trend(tmp_path: Path) -> None:
    assert read_history(tmp_path / "none") == HistoryView(tmp_path / "none" / DB_FILENAME, False)
    with HistoryStore(tmp_path) as store:
        for k in range(8):
            store.record_session(_report(k, cm=0.001 * (k % 2)))
        store.record_session(_report(3, vehicle="b"))
        store.save_baseline("c", "{}", n_sessions=2, created_utc=T0)
    view = read_history(tmp_path, limit=3)
    assert [(v.vehicle, v.n_sessions, len(v.sessions)) for v in view.vehicles] == [
        ("b", 1, 1),
        ("c", 0, 0),
        ("sys1", 8, 3),
    ]
    sys1 = view.vehicles[2]
    assert [r.started_utc for r in sys1.sessions] == [T0 + timedelta(days=k) for k in (7, 6, 5)]
    assert sys1.baseline is None and sys1.trend.kind is TrendKind.STABLE
    assert view.vehicles[1].baseline is not None and view.vehicles[1].baseline.n_sessions == 2
    only = read_history(tmp_path, vehicle="b", limit=None)
    assert [v.vehicle for v in only.vehicles] == ["b"]


def test_read_history_refuses_a_newer_schema(tmp_path: Path) -> None:
    raw = sqlite3.connect(tmp_path / DB_FILENAME)
    raw.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    raw.close()
    with pytest.raises(StateStoreError, match="newer"):
        read_history(tmp_path)
