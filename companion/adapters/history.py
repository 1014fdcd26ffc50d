"""Session history and baseline in SQLite under the state directory.

Public API (what :mod:`companion.service` and ``rotor-health calibrate`` call;
every method is short and thread-safe, meant for ``asyncio.to_thread``)::

    store = HistoryStore(state_dir)                 # opens/creates <state_dir>/history.sqlite3
    with HistoryStore(state_dir) as store: ...      # closes on exit
    store.record_session(report: SessionReport) -> int           # row id
    store.sessions(vehicle=None, *, limit=None, verdicts=None) -> list[SessionRecord]
                                                    # newest first
    store.last_session(vehicle, *, verdicts=None) -> SessionRecord | None
        # verdicts=REACHED_VERDICTS: the last session that reached a verdict
    store.healthy_features(vehicle, *, limit=None) -> list[Mapping]   # newest first:
        # SessionFeatures.to_dict() of HEALTHY sessions, for calibrate
    store.trend_points(vehicle, *, limit=100, since_baseline=True) -> list[TrendPoint]
                                                    # oldest first
    store.trend(vehicle, config: TrendConfig | None = None) -> TrendAssessment
    store.history_sessions(vehicle) -> list[HistorySession]   # oldest first
    store.history_test(vehicle, config: HistoryConfig | None = None) -> HistoryAssessment
        # companion.environment_model.assess_history: the "global change" over sessions
    store.save_baseline(vehicle, data: str | Mapping, *, n_sessions: int,
                        created_utc: datetime | None = None) -> int
    store.load_baseline(vehicle) -> StoredBaseline | None        # the newest one
    store.vehicles() -> dict[str, int]              # every vehicle -> its stored sessions
    store.path -> Path ; store.close()
    SCHEMA_VERSION = 3 ; DB_FILENAME = "history.sqlite3"

Reading only (``rotor-health history``, also while the service writes)::

    HistoryStore(state_dir, read_only=True, busy_timeout_s=2.0)   # never writes
    read_history(state_dir, *, vehicle=None, limit=20) -> HistoryView
        # HistoryView(path, exists, vehicles: tuple[VehicleHistory, ...]);
        # VehicleHistory(vehicle, n_sessions, sessions (newest first, at most
        # limit), baseline: StoredBaseline | None, trend: TrendAssessment,
        # history: HistoryAssessment | None)

After a session the service typically does (each call via ``asyncio.to_thread``)::

    sid = store.record_session(report)
    trend = store.trend(report.vehicle)           # includes the new session
    test = store.history_test(report.vehicle)     # the CUSUM over the history
    report = dataclasses.replace(report, session_id=sid, trend=trend, history=test)
    # ... then STATUSTEXT / NAMED_VALUE_FLOAT / MQTT from ``report``

Every failure (unwritable directory, corrupt file, a database written by a
newer schema, a full disk) is a :class:`companion.errors.StateStoreError`
with a one-line message naming the file; the caller decides whether to go on
without history (the service does: a diagnosis is still worth reporting).

Notes
-----
The schema version lives in ``PRAGMA user_version``; version 2 added the
``excitation`` column (``SessionReport.excitation`` as JSON, NULL when empty),
version 3 the environment (``air_density_kg_m3``, ``air_pressure_pa``,
``air_temperature_c``, ``density_source``, ``payload_kg``: the session's mean
barometer figures and the declared payload, NULL when unknown; plain columns,
so that a fit of a vehicle's healthy levels against them is one query), and
an older file is migrated when it is opened for writing, its rows kept (a
reader takes it as it is). The database runs in
WAL mode (readers never block the writer; a crash mid-write loses at most
the last transaction) with ``synchronous=NORMAL``, which is durable across an
application crash and costs no fsync per session. One connection is opened
once and shared under a lock, so calls from ``asyncio.to_thread`` workers
are serialised.

The baseline is stored as the diagnosis core's own JSON
(``Baseline.to_json()``), opaque here, with its creation time and the number
of healthy sessions it was built from; saving a new one keeps the old rows
(the newest wins), so a bad calibration can be inspected afterwards.

A read-only store (``read_only=True``) never creates the file, runs with
``PRAGMA query_only``, never migrates it nor changes its journal mode, and reads each answer of
:func:`read_history` inside one read transaction, so the sessions, the
baseline and the trend agree with each other. In WAL mode a reader neither
waits for the service's writes nor holds them up; in rollback-journal mode a
write lock held longer than ``busy_timeout_s`` is a :class:`StateStoreError`
saying the database is busy.

Trend points come from sessions with a common-mode value whose verdict is
HEALTHY or GLOBAL: a localised fault also moves the median speed response,
and would be mistaken for a common-mode trend. The history test's sessions
(:meth:`HistoryStore.history_sessions`) are of the same verdicts, from the
oldest of the healthy sessions the newest baseline was made from (its
``n_sessions`` newest healthy sessions before it was saved) on, or all of
them without a baseline: a recalibration restarts the test.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from companion.diagnosis.result import Verdict
from companion.environment_model import (
    HistoryAssessment,
    HistoryConfig,
    HistorySession,
    assess_history,
)
from companion.errors import StateStoreError
from companion.history_records import HistoryView, SessionRecord, StoredBaseline, VehicleHistory
from companion.reports import SessionReport, iso_utc, json_safe
from companion.trend import TrendAssessment, TrendConfig, TrendPoint, assess_trend

__all__ = [
    "DB_FILENAME",
    "DEFAULT_BUSY_TIMEOUT_S",
    "REACHED_VERDICTS",
    "SCHEMA_VERSION",
    "HistoryStore",
    "HistoryView",
    "SessionRecord",
    "StoredBaseline",
    "VehicleHistory",
    "read_history",
]

SCHEMA_VERSION = 3
DB_FILENAME = "history.sqlite3"

#: How long a reader waits for a write lock to clear before giving up [s].
DEFAULT_BUSY_TIMEOUT_S = 2.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id                INTEGER PRIMARY KEY AUTOINCREMENT,
    vehicle           TEXT    NOT NULL,
    started_utc       TEXT    NOT NULL,
    finished_utc      TEXT    NOT NULL,
    finished_s        REAL    NOT NULL,
    trigger           TEXT,
    verdict           INTEGER NOT NULL,
    verdict_label     TEXT    NOT NULL,
    rotors            TEXT    NOT NULL,
    s12               REAL,
    s34               REAL,
    cm                REAL,
    windows_used      INTEGER NOT NULL,
    reason            TEXT,
    baseline_present  INTEGER NOT NULL,
    bus_voltage_v     REAL,
    temperature_c     REAL,
    esc_temperature_c TEXT    NOT NULL,
    details           TEXT    NOT NULL,
    features          TEXT,
    excitation        TEXT,
    air_density_kg_m3 REAL,
    air_pressure_pa   REAL,
    air_temperature_c REAL,
    density_source    TEXT,
    payload_kg        REAL
);
CREATE INDEX IF NOT EXISTS sessions_by_vehicle_time ON sessions (vehicle, finished_s);
CREATE TABLE IF NOT EXISTS baselines (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    vehicle     TEXT    NOT NULL,
    created_utc TEXT    NOT NULL,
    n_sessions  INTEGER NOT NULL,
    data        TEXT    NOT NULL
);
CREATE INDEX IF NOT EXISTS baselines_by_vehicle ON baselines (vehicle, id);
"""

#: Schema upgrades, by the version they start from.
_MIGRATIONS = {
    1: "ALTER TABLE sessions ADD COLUMN excitation TEXT;",
    2: "ALTER TABLE sessions ADD COLUMN air_density_kg_m3 REAL;"
    "ALTER TABLE sessions ADD COLUMN air_pressure_pa REAL;"
    "ALTER TABLE sessions ADD COLUMN air_temperature_c REAL;"
    "ALTER TABLE sessions ADD COLUMN density_source TEXT;"
    "ALTER TABLE sessions ADD COLUMN payload_kg REAL;",
}

_TREND_VERDICTS = (int(Verdict.HEALTHY), int(Verdict.GLOBAL))

#: Verdicts of a session that reached a decision (not inconclusive, not aborted).
REACHED_VERDICTS = (Verdict.HEALTHY, Verdict.LOCALIZED, Verdict.GLOBAL)


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _parse_utc(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).astimezone(UTC)


def _mean_finite(values: Iterable[float]) -> float | None:
    vals = [v for v in values if math.isfinite(v)]
    return sum(vals) / len(vals) if vals else None


def _history_session(row: Mapping[str, Any]) -> HistorySession:
    """A ``sessions`` row (``SELECT *``) as the history test sees it.

    An older file (read-only, not migrated) lacks the environment columns: NaN.
    """
    try:
        features = json.loads(row["features"]) if row.get("features") else None
    except ValueError:
        features = None
    return HistorySession.from_features(
        float(row["finished_s"]),
        features if isinstance(features, Mapping) else None,
        air_density_kg_m3=_nan(row.get("air_density_kg_m3")),
        payload_kg=_nan(row.get("payload_kg")),
        bus_voltage_v=_nan(row.get("bus_voltage_v")),
        temperature_c=_nan(row.get("temperature_c")),
    )


class HistoryStore:
    """The SQLite history of one companion (all vehicles it has seen).

    Parameters
    ----------
    state_dir
        Directory holding the database (created if missing).
    filename
        Database file name inside ``state_dir``.
    read_only
        Open an existing file for reading only (``PRAGMA query_only``):
        nothing is created, migrated or written (what ``rotor-health
        history`` uses beside a running service).
    busy_timeout_s
        How long a statement waits for another connection's lock [s].

    Raises
    ------
    StateStoreError
        The directory or file cannot be created, opened or read as a
        database of a schema this version understands, or (read-only) the
        file does not exist or stays locked longer than ``busy_timeout_s``.
    """

    def __init__(
        self,
        state_dir: Path | str,
        *,
        filename: str = DB_FILENAME,
        read_only: bool = False,
        busy_timeout_s: float = 5.0,
    ) -> None:
        self.path = Path(state_dir) / filename
        self.read_only = read_only
        self._busy_timeout_s = float(busy_timeout_s)
        self._lock = threading.Lock()
        #: False for an empty file without our tables (read-only stores only).
        self.initialised = True
        if not read_only:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StateStoreError(
                    f"history database {self.path}: cannot create its directory: "
                    f"{exc.strerror or exc}"
                ) from exc
        try:
            if read_only:
                if not self.path.is_file():
                    raise StateStoreError(f"history database {self.path}: no such file")
                # mode=rw: never create the file. Not mode=ro: a read-only
                # connection to a WAL file creates -wal / -shm and leaves them
                # behind, owned by whoever read (root beside a DynamicUser
                # service); this one removes them when it is the last to close.
                self._conn = sqlite3.connect(
                    self.path.absolute().as_uri() + "?mode=rw",
                    uri=True,
                    timeout=self._busy_timeout_s,
                    check_same_thread=False,
                    isolation_level=None,
                )
            else:
                self._conn = sqlite3.connect(
                    self.path,
                    timeout=self._busy_timeout_s,
                    check_same_thread=False,
                    isolation_level=None,
                )
        except OSError as exc:
            raise StateStoreError(
                f"history database {self.path}: cannot read: {exc.strerror or exc}"
            ) from exc
        except sqlite3.Error as exc:
            raise StateStoreError(f"history database {self.path}: cannot open: {exc}") from exc
        try:
            if read_only:
                self._check_schema()
            else:
                self._init_schema()
        except (sqlite3.Error, StateStoreError) as exc:
            self._conn.close()
            if isinstance(exc, StateStoreError):
                raise
            raise self._unusable(exc) from exc

    # ------------------------------------------------------------- lifecycle

    def _unusable(self, exc: sqlite3.Error) -> StateStoreError:
        if _is_busy(exc):
            return StateStoreError(
                f"history database {self.path}: busy, another process holds a write lock "
                f"(waited {self._busy_timeout_s:g} s); try again"
            )
        return StateStoreError(
            f"history database {self.path}: unusable ({exc}); move it aside to start afresh"
        )

    def _schema_version(self) -> int:
        version = int(self._conn.execute("PRAGMA user_version").fetchone()[0])
        if version > SCHEMA_VERSION:
            raise StateStoreError(
                f"history database {self.path}: schema version {version} is newer than "
                f"this rotor-health understands ({SCHEMA_VERSION})"
            )
        return version

    def _check_schema(self) -> None:
        """Read-only: the file is a history of a known schema (or empty)."""
        c = self._conn
        c.execute("PRAGMA query_only=ON")
        version = self._schema_version()
        if version == 0:
            tables = c.execute(
                "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'sessions'"
            ).fetchone()[0]
            if not tables:
                self.initialised = False
                return
        # A corrupt file can pass the header check; make it read the tables now.
        c.execute("SELECT count(*) FROM sessions").fetchone()
        c.execute("SELECT count(*) FROM baselines").fetchone()

    def _init_schema(self) -> None:
        c = self._conn
        version = self._schema_version()
        mode = str(c.execute("PRAGMA journal_mode=WAL").fetchone()[0]).lower()
        if mode != "wal":
            # Some filesystems (network mounts) refuse WAL; rollback journal still works.
            c.execute("PRAGMA journal_mode=DELETE")
        c.execute("PRAGMA synchronous=NORMAL")
        c.execute("PRAGMA foreign_keys=ON")
        if version < SCHEMA_VERSION:
            steps = "".join(_MIGRATIONS[v] for v in range(max(version, 1), SCHEMA_VERSION))
            # A fresh file gets the current tables; an older one its upgrade steps.
            script = _SCHEMA if version == 0 else steps
            try:
                c.executescript(
                    "BEGIN IMMEDIATE;" + script + f"PRAGMA user_version={SCHEMA_VERSION};COMMIT;"
                )
            except sqlite3.Error:
                if c.in_transaction:
                    c.execute("ROLLBACK")
                raise
        # A corrupt file can pass the header check; make it read the tables now.
        c.execute("SELECT count(*) FROM sessions").fetchone()

    def close(self) -> None:
        """Close the connection (idempotent)."""
        with self._lock:
            self._conn.close()

    def __enter__(self) -> HistoryStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _fail(self, action: str, exc: Exception) -> StateStoreError:
        if isinstance(exc, sqlite3.Error) and _is_busy(exc):
            return self._unusable(exc)
        return StateStoreError(f"history database {self.path}: cannot {action}: {exc}")

    @contextmanager
    def _read_transaction(self) -> Iterator[None]:
        """Everything read inside sees one snapshot of the database."""
        try:
            with self._lock:
                self._conn.execute("BEGIN")
        except sqlite3.Error as exc:
            raise self._fail("start reading", exc) from exc
        try:
            yield
        finally:
            with self._lock:
                if self._conn.in_transaction:
                    self._conn.execute("COMMIT")

    # -------------------------------------------------------------- sessions

    def record_session(self, report: SessionReport) -> int:
        """Store a finished session; returns its row id."""
        r = report.result
        temps = tuple(float(t) for t in report.esc_temperature_c)
        env = report.environment
        row = (
            report.vehicle,
            iso_utc(report.started_utc),
            iso_utc(report.finished_utc),
            _as_epoch_s(report.finished_utc),
            report.trigger,
            int(r.verdict),
            r.verdict.label,
            json.dumps(list(r.rotors)),
            _finite_or_none(r.s12),
            _finite_or_none(r.s34),
            _finite_or_none(r.cm),
            int(r.windows_used),
            r.reason,
            int(report.baseline_present),
            _finite_or_none(report.bus_voltage_v),
            _mean_finite(temps),
            json.dumps(json_safe(list(temps)), allow_nan=False),
            json.dumps(json_safe(dict(r.details)), allow_nan=False),
            None
            if report.features is None
            else json.dumps(json_safe(report.features), allow_nan=False),
            json.dumps(json_safe(dict(report.excitation)), allow_nan=False)
            if report.excitation
            else None,
            _finite_or_none(env.get("air_density_kg_m3")),
            _finite_or_none(env.get("air_pressure_pa")),
            _finite_or_none(env.get("air_temperature_c")),
            str(env.get("density_source") or "") or None,
            _finite_or_none(env.get("payload_kg")),
        )
        try:
            with self._lock:
                cur = self._conn.execute(
                    "INSERT INTO sessions (vehicle, started_utc, finished_utc, finished_s, "
                    "trigger, verdict, verdict_label, rotors, s12, s34, cm, windows_used, "
                    "reason, baseline_present, bus_voltage_v, temperature_c, "
                    "esc_temperature_c, details, features, excitation, air_density_kg_m3, "
                    "air_pressure_pa, air_temperature_c, density_source, payload_kg) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
                    "?, ?, ?, ?, ?)",
                    row,
                )
                return int(cur.lastrowid or 0)
        except sqlite3.Error as exc:
            raise self._fail("record the session", exc) from exc

    def sessions(
        self,
        vehicle: str | None = None,
        *,
        limit: int | None = None,
        verdicts: Iterable[Verdict] | None = None,
    ) -> list[SessionRecord]:
        """Stored sessions, newest first, optionally of one vehicle and some verdicts."""
        where: list[str] = []
        args: list[Any] = []
        if vehicle is not None:
            where.append("vehicle = ?")
            args.append(vehicle)
        if verdicts is not None:
            codes = [int(v) for v in verdicts]
            where.append(f"verdict IN ({', '.join('?' * len(codes))})" if codes else "0")
            args.extend(codes)
        sql = "SELECT * FROM sessions"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY finished_s DESC, id DESC"
        if limit is not None:
            sql += " LIMIT ?"
            args.append(int(limit))
        try:
            with self._lock:
                cur = self._conn.execute(sql, args)
                cols = [d[0] for d in cur.description]
                rows = [dict(zip(cols, values, strict=True)) for values in cur.fetchall()]
        except sqlite3.Error as exc:
            raise self._fail("read sessions", exc) from exc
        return [self._record(row) for row in rows]

    def last_session(
        self, vehicle: str, *, verdicts: Iterable[Verdict] | None = None
    ) -> SessionRecord | None:
        """The newest session of ``vehicle`` (of the given verdicts; default any), or None.

        For the automatic trigger across restarts: ``last_session(v)`` is the
        last attempt, ``last_session(v, verdicts=REACHED_VERDICTS)`` the last
        session that reached a verdict.
        """
        found = self.sessions(vehicle, limit=1, verdicts=verdicts)
        return found[0] if found else None

    def healthy_features(
        self, vehicle: str, *, limit: int | None = None
    ) -> list[Mapping[str, Any]]:
        """Stored features of ``vehicle``'s HEALTHY sessions, newest first."""
        return [
            r.features
            for r in self.sessions(vehicle, limit=limit, verdicts=[Verdict.HEALTHY])
            if r.features is not None
        ]

    @staticmethod
    def _record(row: Mapping[str, Any]) -> SessionRecord:
        return SessionRecord(
            id=int(row["id"]),
            vehicle=str(row["vehicle"]),
            started_utc=_parse_utc(row["started_utc"]),
            finished_utc=_parse_utc(row["finished_utc"]),
            trigger=row["trigger"],
            verdict=Verdict(int(row["verdict"])),
            rotors=tuple(int(x) for x in json.loads(row["rotors"])),
            s12=_nan(row["s12"]),
            s34=_nan(row["s34"]),
            cm=None if row["cm"] is None else float(row["cm"]),
            windows_used=int(row["windows_used"]),
            reason=row["reason"],
            baseline_present=bool(row["baseline_present"]),
            bus_voltage_v=_nan(row["bus_voltage_v"]),
            temperature_c=_nan(row["temperature_c"]),
            esc_temperature_c=tuple(_nan(x) for x in json.loads(row["esc_temperature_c"])),
            details=json.loads(row["details"]),
            features=None if row["features"] is None else json.loads(row["features"]),
            # Absent in a version-1 file read as it is.
            excitation=json.loads(row["excitation"]) if row.get("excitation") else {},
            # Absent in a version-2 file read as it is.
            air_density_kg_m3=_nan(row.get("air_density_kg_m3")),
            air_pressure_pa=_nan(row.get("air_pressure_pa")),
            air_temperature_c=_nan(row.get("air_temperature_c")),
            density_source=str(row.get("density_source") or ""),
            payload_kg=_nan(row.get("payload_kg")),
        )

    def vehicles(self) -> dict[str, int]:
        """Every vehicle with a stored session or baseline -> its number of sessions."""
        try:
            with self._lock:
                counts = dict(
                    self._conn.execute(
                        "SELECT vehicle, count(*) FROM sessions GROUP BY vehicle"
                    ).fetchall()
                )
                calibrated = self._conn.execute("SELECT DISTINCT vehicle FROM baselines").fetchall()
        except sqlite3.Error as exc:
            raise self._fail("read the vehicles", exc) from exc
        for (name,) in calibrated:
            counts.setdefault(name, 0)
        return {str(k): int(v) for k, v in sorted(counts.items())}

    # ----------------------------------------------------------------- trend

    def trend_points(
        self, vehicle: str, *, limit: int = 100, since_baseline: bool = True
    ) -> list[TrendPoint]:
        """The newest ``limit`` trend-eligible sessions of ``vehicle``, oldest first.

        With ``since_baseline`` (the default) only sessions finished after the
        newest baseline count: ``cm`` is relative to the baseline, so values
        from before a recalibration are on another scale.
        """
        since_s = -math.inf
        if since_baseline:
            stored = self.load_baseline(vehicle)
            if stored is not None:
                since_s = stored.created_utc.timestamp()
        try:
            with self._lock:
                rows = self._conn.execute(
                    "SELECT finished_s, cm, bus_voltage_v, temperature_c FROM sessions "
                    f"WHERE vehicle = ? AND cm IS NOT NULL AND finished_s > ? AND verdict IN "
                    f"({', '.join('?' * len(_TREND_VERDICTS))}) "
                    "ORDER BY finished_s DESC, id DESC LIMIT ?",
                    (vehicle, since_s, *_TREND_VERDICTS, int(limit)),
                ).fetchall()
        except sqlite3.Error as exc:
            raise self._fail("read the trend", exc) from exc
        return [
            TrendPoint(time_s=float(t), cm=float(cm), bus_voltage_v=_nan(v), temperature_c=_nan(c))
            for t, cm, v, c in reversed(rows)
        ]

    def trend(self, vehicle: str, config: TrendConfig | None = None) -> TrendAssessment:
        """:func:`companion.trend.assess_trend` over :meth:`trend_points`."""
        return assess_trend(self.trend_points(vehicle), config)

    def history_sessions(self, vehicle: str) -> list[HistorySession]:
        """The history test's sessions of ``vehicle``, oldest first (module Notes)."""
        since_s = -math.inf
        try:
            with self._lock:
                base = self._conn.execute(
                    "SELECT created_utc, n_sessions FROM baselines WHERE vehicle = ? "
                    "ORDER BY id DESC LIMIT 1",
                    (vehicle,),
                ).fetchone()
                if base is not None:
                    created_s = _parse_utc(base[0]).timestamp()
                    first = self._conn.execute(
                        "SELECT MIN(finished_s) FROM (SELECT finished_s FROM sessions "
                        "WHERE vehicle = ? AND verdict = ? AND finished_s <= ? "
                        "ORDER BY finished_s DESC LIMIT ?)",
                        (vehicle, int(Verdict.HEALTHY), created_s, max(1, int(base[1]))),
                    ).fetchone()
                    since_s = float(first[0]) if first and first[0] is not None else created_s
                cur = self._conn.execute(
                    "SELECT * FROM sessions "
                    f"WHERE vehicle = ? AND finished_s >= ? AND verdict IN "
                    f"({', '.join('?' * len(_TREND_VERDICTS))}) "
                    "ORDER BY finished_s, id",
                    (vehicle, since_s, *_TREND_VERDICTS),
                )
                cols = [d[0] for d in cur.description]
                # One row at a time: the test scans every session since the baseline
                # (each with its features JSON, ~10 kB), and a list of them all made
                # the service's peak memory, hence its RSS, grow with every session
                # (docs/RELIABILITY.md, Soak). A HistorySession is ~0.3 kB.
                out = [_history_session(dict(zip(cols, values, strict=True))) for values in cur]
        except sqlite3.Error as exc:
            raise self._fail("read the history", exc) from exc
        return out

    def history_test(self, vehicle: str, config: HistoryConfig | None = None) -> HistoryAssessment:
        """:func:`companion.environment_model.assess_history` over :meth:`history_sessions`."""
        return assess_history(self.history_sessions(vehicle), config)

    # -------------------------------------------------------------- baseline

    def save_baseline(
        self,
        vehicle: str,
        data: str | Mapping[str, Any],
        *,
        n_sessions: int,
        created_utc: datetime | None = None,
    ) -> int:
        """Store a new baseline for ``vehicle`` (the newest one is the active one)."""
        text = data if isinstance(data, str) else json.dumps(json_safe(data), allow_nan=False)
        created = created_utc if created_utc is not None else datetime.now(UTC)
        try:
            with self._lock:
                cur = self._conn.execute(
                    "INSERT INTO baselines (vehicle, created_utc, n_sessions, data) "
                    "VALUES (?, ?, ?, ?)",
                    (vehicle, iso_utc(created), int(n_sessions), text),
                )
                return int(cur.lastrowid or 0)
        except sqlite3.Error as exc:
            raise self._fail("save the baseline", exc) from exc

    def load_baseline(self, vehicle: str) -> StoredBaseline | None:
        """The newest baseline of ``vehicle``, or None if it was never calibrated."""
        try:
            with self._lock:
                row = self._conn.execute(
                    "SELECT id, vehicle, created_utc, n_sessions, data FROM baselines "
                    "WHERE vehicle = ? ORDER BY id DESC LIMIT 1",
                    (vehicle,),
                ).fetchone()
        except sqlite3.Error as exc:
            raise self._fail("read the baseline", exc) from exc
        if row is None:
            return None
        return StoredBaseline(
            id=int(row[0]),
            vehicle=str(row[1]),
            created_utc=_parse_utc(row[2]),
            n_sessions=int(row[3]),
            data=str(row[4]),
        )


def read_history(
    state_dir: Path | str,
    *,
    vehicle: str | None = None,
    limit: int | None = 20,
    busy_timeout_s: float | None = None,
    history_config: HistoryConfig | None = None,
) -> HistoryView:
    """Read the store without writing to it (safe beside a running service).

    Parameters
    ----------
    state_dir
        The service's state directory.
    vehicle
        Only this vehicle (default: every vehicle in the store).
    limit
        Newest sessions per vehicle (None: all).
    busy_timeout_s
        Wait for a write lock at most this long [s] (default
        :data:`DEFAULT_BUSY_TIMEOUT_S`).
    history_config
        The history test's configuration (``[vehicle] mass_kg``,
        :meth:`companion.config.Config.build_history_config`); default
        :class:`~companion.environment_model.HistoryConfig`.

    Returns
    -------
    HistoryView
        ``exists=False`` when there is no database file yet; no vehicles
        when the file holds nothing (or nothing of ``vehicle``).

    Raises
    ------
    StateStoreError
        The directory or file cannot be read, is not a history database of
        a schema this version understands, or stays locked.
    """
    path = Path(state_dir) / DB_FILENAME
    try:
        if Path(state_dir).exists() and not Path(state_dir).is_dir():
            raise StateStoreError(f"history database {path}: {state_dir} is not a directory")
        if not path.exists():
            return HistoryView(path=path, exists=False)
    except OSError as exc:
        raise StateStoreError(
            f"history database {path}: cannot read: {exc.strerror or exc}"
        ) from exc
    timeout = DEFAULT_BUSY_TIMEOUT_S if busy_timeout_s is None else busy_timeout_s
    with HistoryStore(state_dir, read_only=True, busy_timeout_s=timeout) as store:
        if not store.initialised:
            return HistoryView(path=path, exists=True)
        with store._read_transaction():
            counts = store.vehicles()
            names = [v for v in counts if vehicle is None or v == vehicle]
            found = tuple(
                VehicleHistory(
                    vehicle=name,
                    n_sessions=counts[name],
                    sessions=tuple(store.sessions(name, limit=limit)),
                    baseline=store.load_baseline(name),
                    trend=store.trend(name),
                    history=store.history_test(name, history_config),
                )
                for name in names
            )
    return HistoryView(path=path, exists=True, vehicles=found)


def _is_busy(exc: sqlite3.Error) -> bool:
    name = str(getattr(exc, "sqlite_errorname", ""))
    return name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "locked" in str(exc)


def _as_epoch_s(dt: datetime) -> float:
    aware = dt.replace(tzinfo=UTC) if dt.tzinfo is None else dt
    return aware.timestamp()
