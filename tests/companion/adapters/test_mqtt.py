"""MqttReporter against a real broker (tests/conftest.py's ``mqtt_broker``)."""

from __future__ import annotations

import asyncio
import functools
import json
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Callable, Coroutine
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from companion.adapters.mqtt import MqttReporter, topics_for
from companion.config import MqttConfig
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.reports import SessionReport, session_started_event
from harness.mqtt_tap import MqttSubscriber
from harness.mqtt_tap import mqtt_subscribed as subscribed

T0 = datetime(2026, 12, 13, 13, 0, tzinfo=UTC)
TIMEOUT_S = 15.0


def asyncio_test(
    fn: Callable[..., Coroutine[Any, Any, None]],
) -> Callable[..., None]:
    """Run an async test body in a fresh event loop (no asyncio pytest plugin here)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        asyncio.run(fn(*args, **kwargs))

    return wrapper


def _report(n: int, vehicle: str = "sys1") -> SessionReport:
    return SessionReport(
        result=DiagnosisResult(Verdict.HEALTHY, s12=0.001 * n, s34=0.0, windows_used=n),
        vehicle=vehicle,
        started_utc=T0 + timedelta(minutes=n),
        finished_utc=T0 + timedelta(minutes=n, seconds=22),
        session_id=n,
    )


def _cfg(url: str, **kw: object) -> MqttConfig:
    return MqttConfig(url=url, **kw)  # type: ignore[arg-type]


async def _wait_ready(sub: MqttSubscriber) -> None:
    async with asyncio.timeout(TIMEOUT_S):
        await sub.ready.wait()


def test_outbox_policy_without_a_broker() -> None:
    # Pure bookkeeping: no connection is attempted outside ``async with``.
    rep = MqttReporter(_cfg("mqtt://127.0.0.1:1", outbox_size=5), "sys1")
    rep.publish_report(_report(1))
    for i in range(10):
        rep.publish_event({"event": "x", "i": i})
    rep.publish_report(_report(2))
    assert rep.pending == 5
    items = list(rep._outbox)
    reports = [json.loads(i.payload)["session_id"] for i in items if i.is_report]
    events = [json.loads(i.payload)["i"] for i in items if not i.is_report]
    # Both reports kept, the oldest events dropped, order preserved.
    assert reports == [1, 2]
    assert events == [7, 8, 9]
    assert rep.stats.dropped_events == 7
    for n in range(3, 10):
        rep.publish_report(_report(n))
    latest = [json.loads(i.payload)["session_id"] for i in rep._outbox if i.is_report]
    assert latest[-1] == 9 and len(latest) == 5


@pytest.mark.integration
@asyncio_test
async def test_online_report_event_and_offline_on_clean_exit(mqtt_broker) -> None:  # type: ignore[no-untyped-def]
    topics = topics_for("fleet", "sys1")
    async with subscribed(mqtt_broker.host, mqtt_broker.port, "fleet/sys1/#") as sub:
        async with MqttReporter(_cfg(mqtt_broker.url), "sys1") as rep:
            await sub.wait_for(lambda: sub.of(topics.status)[-1:] == [b"online"], "online")
            rep.publish_event(session_started_event("sys1", T0, trigger="cli"))
            rep.publish_report(_report(1))
            await sub.wait_for(lambda: len(sub.of(topics.rotor_health)) == 1, "report")
            assert rep.connected
        await sub.wait_for(lambda: sub.of(topics.status)[-1:] == [b"offline"], "offline")
        ev = json.loads(sub.of(topics.event)[0])
        assert ev["event"] == "session_start" and ev["trigger"] == "cli"
    # The report and the availability are retained: a late subscriber sees them.
    async with subscribed(mqtt_broker.host, mqtt_broker.port, "fleet/sys1/#") as late:
        await late.wait_for(
            lambda: bool(late.of(topics.rotor_health)) and bool(late.of(topics.status)),
            "retained",
        )
        report = json.loads(late.of(topics.rotor_health)[0])
        assert report["session_id"] == 1 and report["verdict"] == "healthy"
        assert late.of(topics.status) == [b"offline"]
        assert all(retained for _, _, retained in late.messages)


_CHILD = textwrap.dedent(
    """
    import asyncio, sys
    from companion.config import MqttConfig
    from companion.adapters.mqtt import MqttReporter

    async def main() -> None:
        async with MqttReporter(MqttConfig(url=sys.argv[1], keepalive_s=60), "crashy") as r:
            while not r.connected:
                await asyncio.sleep(0.01)
            print("connected", flush=True)
            await asyncio.sleep(3600)

    asyncio.run(main())
    """
)


@pytest.mark.integration
@asyncio_test
async def test_last_will_when_the_process_dies(mqtt_broker, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    topics = topics_for("fleet", "crashy")
    async with subscribed(mqtt_broker.host, mqtt_broker.port, topics.status) as sub:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            _CHILD,
            mqtt_broker.url,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            assert proc.stdout is not None
            async with asyncio.timeout(TIMEOUT_S):
                line = await proc.stdout.readline()
            assert line.strip() == b"connected", await proc.stderr.read()  # type: ignore[union-attr]
            await sub.wait_for(lambda: sub.of(topics.status)[-1:] == [b"online"], "online")
            os.kill(proc.pid, signal.SIGKILL)  # no DISCONNECT packet: the broker sends the will
            await proc.wait()
            await sub.wait_for(lambda: sub.of(topics.status)[-1:] == [b"offline"], "will")
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()


@pytest.mark.integration
@asyncio_test
async def test_broker_down_at_start_then_up_delivers_in_order(mqtt_broker) -> None:  # type: ignore[no-untyped-def]
    topics = topics_for("fleet", "sys1")
    mqtt_broker.stop()
    # A long first backoff leaves time for the test's subscriber to be in place
    # before the reporter's retry finds the broker back.
    cfg = _cfg(mqtt_broker.url, backoff_initial_s=3.0, backoff_max_s=3.0)
    async with MqttReporter(cfg, "sys1") as rep:
        await asyncio.sleep(0.1)
        assert not rep.connected
        rep.publish_event({"event": "a"})
        rep.publish_report(_report(1))
        rep.publish_event({"event": "b"})
        rep.publish_report(_report(2))
        assert rep.pending == 4
        mqtt_broker.start()
        async with subscribed(mqtt_broker.host, mqtt_broker.port, "fleet/sys1/#") as sub:
            await sub.wait_for(lambda: len(sub.of(topics.rotor_health)) >= 2, "reports")
            await sub.wait_for(lambda: len(sub.of(topics.event)) >= 2, "events")
            order = [
                json.loads(p).get("event") or json.loads(p)["session_id"]
                for t, p, _ in sub.messages
                if t != topics.status
            ]
            assert order == ["a", 1, "b", 2]
            # The subscriber may see the last message before the PUBACK reaches us.
            async with asyncio.timeout(TIMEOUT_S):
                while rep.pending:  # noqa: ASYNC110 - polling a counter, no event exists
                    await asyncio.sleep(0.01)


@pytest.mark.integration
@asyncio_test
async def test_broker_restart_mid_run_still_delivers(mqtt_broker) -> None:  # type: ignore[no-untyped-def]
    topics = topics_for("fleet", "sys1")
    cfg = _cfg(mqtt_broker.url, backoff_initial_s=3.0, backoff_max_s=3.0)
    async with (
        subscribed(mqtt_broker.host, mqtt_broker.port, "fleet/sys1/#") as sub,
        MqttReporter(cfg, "sys1") as rep,
    ):
        await sub.wait_for(lambda: rep.connected and bool(sub.of(topics.status)), "online")
        mqtt_broker.stop()
        # Noticed while idle: the reporter drops its connection state.
        async with asyncio.timeout(TIMEOUT_S):
            while rep.connected:  # noqa: ASYNC110 - polling a flag, no event exists
                await asyncio.sleep(0.01)
        rep.publish_report(_report(7))
        assert rep.pending == 1
        mqtt_broker.start()
        await _wait_ready(sub)
        await sub.wait_for(lambda: bool(sub.of(topics.rotor_health)), "report after restart")
        assert json.loads(sub.of(topics.rotor_health)[-1])["session_id"] == 7
        # The restarted broker lost the retained "online": the reconnect restores it.
        await sub.wait_for(lambda: sub.of(topics.status).count(b"online") >= 2, "online again")
        assert rep.stats.connects == 2


@pytest.mark.integration
@asyncio_test
async def test_publish_never_blocks_and_memory_and_tasks_stay_bounded(mqtt_broker) -> None:  # type: ignore[no-untyped-def]
    topics = topics_for("fleet", "sys1")
    cfg = _cfg(mqtt_broker.url, backoff_initial_s=0.05, backoff_max_s=0.2, outbox_size=50)
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            ticks += 1
            await asyncio.sleep(0.005)

    async with asyncio.TaskGroup() as tg:
        tick_task = tg.create_task(ticker())
        async with MqttReporter(cfg, "sys1") as rep:
            async with asyncio.timeout(TIMEOUT_S):
                while not rep.connected:  # noqa: ASYNC110 - polling a flag, no event exists
                    await asyncio.sleep(0.01)
            await asyncio.sleep(0.1)
            # Connected: the reporter's task, its watcher and aiomqtt's own helpers.
            baseline_tasks = len(asyncio.all_tasks())
            for cycle in range(4):  # the broker flaps
                mqtt_broker.stop()
                before = ticks
                for i in range(2000):
                    rep.publish_event({"event": "spam", "cycle": cycle, "i": i})
                rep.publish_report(_report(cycle))
                assert rep.pending <= 50
                await asyncio.sleep(0.3)
                # The loop kept running while the broker was gone.
                assert ticks > before
                assert len(asyncio.all_tasks()) <= baseline_tasks
                mqtt_broker.start()
                await asyncio.sleep(0.3)
            assert rep.stats.dropped_events > 0
            async with subscribed(mqtt_broker.host, mqtt_broker.port, topics.rotor_health) as s:
                await s.wait_for(
                    lambda: any(
                        json.loads(p)["session_id"] == 3 for p in s.of(topics.rotor_health)
                    ),
                    "latest report",
                )
            assert len(asyncio.all_tasks()) <= baseline_tasks
        tick_task.cancel()


@pytest.mark.integration
@asyncio_test
async def test_exit_with_dead_broker_is_prompt(mqtt_broker) -> None:  # type: ignore[no-untyped-def]
    mqtt_broker.stop()
    async with MqttReporter(_cfg(mqtt_broker.url), "sys1", flush_timeout_s=0.5) as rep:
        rep.publish_report(_report(1))
        await asyncio.sleep(0.1)
    # The exit returned although nothing could be delivered (pytest-timeout guards a hang).
    assert rep.pending == 1
    assert not rep.connected
