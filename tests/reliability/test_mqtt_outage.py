"""The fleet broker down for the whole flight, and flapping (issue 6).

- Broker down while ``rotor-health run`` completes two sessions, then up: both
  reports and both sessions' events arrive, each once, in order.
- Broker restarted every 2 s under the running service (3 warm-up cycles, then
  8 measured): memory, file descriptors and threads do not grow (the reporter
  keeps one connection task whatever the broker does; its outbox is bounded).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest

from harness.flight import RelayFlight, ServiceProc
from harness.mqtt_tap import MqttTap
from harness.tcp_gate import TcpGate

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

REPORT = "fleet/sys1/rotor_health"
EVENT = "fleet/sys1/event"
#: A short reconnect backoff so the test need not wait out the default 30 s cap.
MQTT_TOML = "[mqtt]\nbackoff_max_s = 1.0\n"


def _figures(pid: int) -> dict[str, int]:
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in status if ":" in line)
    return {
        "rss_kb": int(fields["VmRSS"].split()[0]),
        "fds": len(list(Path(f"/proc/{pid}/fd").iterdir())),
        "threads": int(fields["Threads"]),
    }


def _config(short_session: tuple[str, ...], tmp: Path) -> tuple[str, ...]:
    # short_session = ("--config", FILE, "--state-dir", DIR): add [mqtt] to that file.
    cfg = tmp / "mqtt.toml"
    cfg.write_text(Path(short_session[1]).read_text() + MQTT_TOML)
    return ("--config", str(cfg), *short_session[2:])


def test_reports_queued_while_the_broker_is_down_arrive_once_in_order(
    flight: RelayFlight, short_session: tuple[str, ...], mqtt_broker: Any, tmp_path: Path
) -> None:
    # The service reaches the broker through a gate opened only once the tap has
    # resubscribed to the restarted broker: else a service that reconnects first
    # publishes before the tap listens, and the tap sees only the retained report.
    with (
        MqttTap(mqtt_broker.host, mqtt_broker.port, "fleet/#") as tap,
        TcpGate(mqtt_broker.host, mqtt_broker.port) as gate,
    ):
        mqtt_broker.stop()
        svc = ServiceProc(
            flight, *_config(short_session, tmp_path), "--mqtt", gate.url, name="svc-mqtt"
        )
        try:
            verdicts = []
            for _ in range(2):
                assert svc.trigger() == 0
                verdicts.append(svc.wait_verdict(90.0))
            assert not tap.of(REPORT)  # nothing could have left yet
            mqtt_broker.start()
            tap.wait_subscribed(30.0)
            gate.open()
            tap.wait_for(lambda: len(tap.of(REPORT)) >= 2, 30.0, "both reports")
            tap.wait_for(
                lambda: sum(json.loads(e)["event"] == "session_finish" for e in tap.of(EVENT)) >= 2,
                15.0,
                "both session_finish events",
            )
            time.sleep(1.0)  # anything repeated would have arrived by now
        finally:
            assert svc.stop() == 0
    reports = [json.loads(p) for p in tap.of(REPORT)]
    reports = [r for r in reports if r.get("started")]
    started = [r["started"] for r in reports]
    assert len(started) == 2 and len(set(started)) == 2, started  # each once
    assert started == sorted(started)  # in order
    assert [r["verdict"] for r in reports] == [
        {0: "healthy", 1: "localized", 2: "global", 3: "inconclusive", 4: "aborted"}[v.verdict]
        for v in verdicts
    ]
    kinds = [json.loads(e)["event"] for e in tap.of(EVENT)]
    assert kinds.count("session_start") == 2 and kinds.count("session_finish") == 2, kinds
    assert kinds.index("session_start") < kinds.index("session_finish")
    assert "Traceback" not in svc.log()


def test_a_flapping_broker_does_not_grow_the_service(
    flight: RelayFlight, short_session: tuple[str, ...], mqtt_broker: Any, tmp_path: Path
) -> None:
    svc = ServiceProc(
        flight, *_config(short_session, tmp_path), "--mqtt", mqtt_broker.url, name="svc-flap"
    )
    try:
        flight.gcs.pump(2.0)

        def flap(times: int) -> list[dict[str, int]]:
            out = []
            for _ in range(times):
                mqtt_broker.stop()
                flight.gcs.pump(1.0)
                mqtt_broker.start()
                flight.gcs.pump(1.0)
                out.append(_figures(svc.pid))
            return out

        # Warm-up: the first reconnects load code and start the executor's threads.
        flap(3)
        before = _figures(svc.pid)
        during = flap(8)
        # Settled: the last reconnect may still be in flight (its socket and the
        # connect's executor thread) on a loaded machine, where it took over a second;
        # a leak per reconnect never settles (eight reconnects: eight of it).
        flight.gcs.pump(1.0)
        after = _figures(svc.pid)
        settle_end = time.monotonic() + 15.0
        while (
            after["fds"] > before["fds"] + 1 or after["threads"] > before["threads"]
        ) and time.monotonic() < settle_end:
            flight.gcs.pump(0.5)
            after = _figures(svc.pid)
        assert svc.proc.poll() is None
    finally:
        assert svc.stop() == 0
    # One reconnect leaves at most a socket in flight: fds and threads back to where
    # they were after warm-up; memory within 2 MB over eight more reconnects (a
    # leaked client, task or outbox per reconnect would show as steady growth).
    assert after["fds"] <= before["fds"] + 1, (before, during, after)
    assert max(d["threads"] for d in during) <= before["threads"] + 1, (before, during)
    assert after["threads"] <= before["threads"], (before, after)
    assert after["rss_kb"] - before["rss_kb"] < 2048, (before, during, after)
    print("flapping:", before, during, after)
    log = svc.log()
    assert "Traceback" not in log
