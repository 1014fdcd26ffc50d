"""Cost of reporting a session: what the event loop and the history thread pay.

Prints, per call,
  1. MqttReporter.publish_report / publish_event with the broker unreachable
     (only the outbox: the cost the session path ever sees), against the
     reference json.dumps of the same payload measured here;
     bar <= 200 us, goal <= 50 us (a 250 Hz telemetry period is 4 ms);
  2. HistoryStore.record_session (WAL, synchronous=NORMAL, run in a worker
     thread by the service), against a raw sqlite3 INSERT of the same row
     size on the same disk; bar <= 20 ms, goal <= 2 ms;
  3. assess_trend over a 100-session history; bar <= 50 ms, goal <= 10 ms.

    python benchmarks/bench_reporting.py [--n 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sqlite3
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from companion.adapters.history import HistoryStore
from companion.adapters.mqtt import MqttReporter
from companion.config import MqttConfig
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.reports import SessionReport, session_finished_event
from companion.trend import TrendPoint, assess_trend

T0 = datetime(2026, 12, 1, tzinfo=UTC)


def _report(k: int) -> SessionReport:
    details = {"isolation": [0.01, -0.02, 0.003, 0.0], "pair_spread": [0.01, 0.012]}
    features = {"version": 1, "amp_speed_rpm": [[100.0 + i for i in range(4)]] * 9}
    return SessionReport(
        result=DiagnosisResult(
            Verdict.HEALTHY, s12=0.004, s34=-0.002, cm=-0.01, windows_used=9, details=details
        ),
        vehicle="sys1",
        started_utc=T0 + timedelta(hours=k),
        finished_utc=T0 + timedelta(hours=k, seconds=24),
        baseline_present=True,
        bus_voltage_v=15.8,
        esc_temperature_c=(30.0, 31.0, 32.0, 33.0),
        features=features,
    )


def bench_publish(n: int) -> tuple[float, float, float]:
    async def run() -> tuple[float, float, float]:
        # Port 9 (discard) on localhost: connection refused, the outbox fills.
        cfg = MqttConfig(
            url="mqtt://127.0.0.1:9", outbox_size=n * 3, backoff_initial_s=60, backoff_max_s=60
        )
        rep = _report(0)
        async with MqttReporter(cfg, "sys1", flush_timeout_s=0.1) as mqtt:
            t0 = time.perf_counter()
            for _ in range(n):
                mqtt.publish_report(rep)
            t_report = (time.perf_counter() - t0) / n
            ev = session_finished_event(rep)
            t0 = time.perf_counter()
            for _ in range(n):
                mqtt.publish_event(ev)
            t_event = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            json.dumps(rep.mqtt_payload(), allow_nan=False)
        t_ref = (time.perf_counter() - t0) / n
        return t_report, t_event, t_ref

    return asyncio.run(run())


def bench_history(n: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        store = HistoryStore(Path(tmp) / "a")
        t0 = time.perf_counter()
        for k in range(n):
            store.record_session(_report(k))
        t_store = (time.perf_counter() - t0) / n
        store.close()

        raw = sqlite3.connect(Path(tmp) / "raw.sqlite3", isolation_level=None)
        raw.execute("PRAGMA journal_mode=WAL")
        raw.execute("PRAGMA synchronous=NORMAL")
        raw.execute("CREATE TABLE t (id INTEGER PRIMARY KEY, a TEXT, b TEXT)")
        blob = json.dumps(_report(0).features)
        t0 = time.perf_counter()
        for k in range(n):
            raw.execute("INSERT INTO t (a, b) VALUES (?, ?)", (str(k), blob))
        t_raw = (time.perf_counter() - t0) / n
        raw.close()
    return t_store, t_raw


def bench_trend(repeats: int = 20) -> float:
    rng = np.random.default_rng(0)
    pts = [
        TrendPoint(
            time_s=k * 3600.0,
            cm=float(rng.normal(0, 0.01)),
            bus_voltage_v=float(rng.uniform(14.8, 16.8)),
            temperature_c=float(rng.uniform(5, 35)),
        )
        for k in range(100)
    ]
    assess_trend(pts)
    t0 = time.perf_counter()
    for _ in range(repeats):
        assess_trend(pts)
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    n = ap.parse_args().n
    t_report, t_event, t_ref = bench_publish(n)
    print(
        f"publish_report     : {t_report * 1e6:8.1f} us/call  "
        f"(json.dumps reference {t_ref * 1e6:.1f} us, ratio {t_report / t_ref:.2f}; "
        f"bar <= 200, goal <= 50)"
    )
    print(f"publish_event      : {t_event * 1e6:8.1f} us/call")
    t_store, t_raw = bench_history(max(n // 10, 50))
    print(
        f"record_session     : {t_store * 1e3:8.3f} ms/call  "
        f"(raw INSERT reference {t_raw * 1e3:.3f} ms, ratio {t_store / t_raw:.1f}; "
        f"bar <= 20, goal <= 2)"
    )
    t_trend = bench_trend()
    print(f"assess_trend (100) : {t_trend * 1e3:8.3f} ms/call  (bar <= 50, goal <= 10)")


if __name__ == "__main__":
    main()
