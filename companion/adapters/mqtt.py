"""Fleet reporting over MQTT (aiomqtt >= 2.5, < 3), never in the way of the vehicle.

Public API (what :mod:`companion.service` calls)::

    async with MqttReporter(cfg.mqtt, vehicle="sys1") as mqtt:   # cfg.mqtt.url must be set
        mqtt.publish_event(session_started_event(...))   # non-blocking, returns None
        mqtt.publish_report(report)                      # non-blocking, returns None
        mqtt.connected -> bool ; mqtt.pending -> int ; mqtt.stats -> MqttStats
    topics_for(prefix, vehicle) -> MqttTopics(status, rotor_health, event)

Topics (docs/INTERFACES.md): ``<prefix>/<vehicle>/status`` retained ``online`` on
every (re)connect, ``offline`` as the last will (retained) and on clean exit;
``<prefix>/<vehicle>/rotor_health`` the retained JSON report
(:meth:`companion.reports.SessionReport.mqtt_payload`);
``<prefix>/<vehicle>/event`` JSON events, not retained. Everything is QoS 1.

Behaviour
---------
* ``publish_*`` only append to an in-memory outbox and wake the connection
  task; they never await, never touch the network and never raise for a dead
  broker. Call them from the event loop's thread.
* One connection task (inside the reporter's own TaskGroup) connects, publishes
  ``online``, then drains the outbox in order; an item leaves the outbox only
  after the broker acknowledged it (PUBACK), so what was queued while the broker
  was down is delivered when it returns, in order. (QoS 1 is at-least-once: a
  connection lost between the broker's receipt and its PUBACK can repeat one
  message.)
* A lost connection (noticed at once, also while idle) is retried with
  exponential backoff from ``backoff_initial_s`` doubling to ``backoff_max_s``,
  with jitter so a fleet does not reconnect in lockstep.
* The outbox holds at most ``outbox_size`` items. When full, the oldest event
  is dropped first; reports are dropped only when nothing else is left, and the
  newest report is never dropped (the retained topic must end up current).
  There is one task per reporter whatever the broker does.
* On exit the reporter flushes what it can within ``flush_timeout_s`` while
  connected, publishes ``offline`` and disconnects; an unreachable broker does
  not hold the exit up beyond ``flush_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import random
import ssl
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import aiomqtt

from companion.config import MqttConfig
from companion.errors import ConfigError
from companion.reports import SessionReport, json_safe

__all__ = ["MqttReporter", "MqttStats", "MqttTopics", "topics_for"]

_log = logging.getLogger("companion.mqtt")  # unchanged by the move to adapters/

ONLINE = b"online"
OFFLINE = b"offline"


@dataclass(frozen=True)
class MqttTopics:
    """The three topics of one vehicle."""

    status: str
    rotor_health: str
    event: str


def topics_for(prefix: str, vehicle: str) -> MqttTopics:
    """The docs/INTERFACES.md topics under ``prefix`` (default ``fleet``) for ``vehicle``."""
    base = f"{prefix}/{vehicle}"
    return MqttTopics(
        status=f"{base}/status", rotor_health=f"{base}/rotor_health", event=f"{base}/event"
    )


@dataclass
class MqttStats:
    """Counters for logs, tests and the benchmark."""

    connects: int = 0
    connection_losses: int = 0
    published: int = 0
    dropped_events: int = 0
    dropped_reports: int = 0


@dataclass(frozen=True, eq=False)
class _Outgoing:
    topic: str
    payload: bytes
    retain: bool
    is_report: bool


class MqttReporter:
    """Availability, reports and events for one vehicle (see the module docstring).

    Parameters
    ----------
    cfg
        The ``[mqtt]`` section; its ``url`` must be set.
    vehicle
        The ``<vehicle>`` topic level (``cfg.vehicle`` or ``sys<sysid>``,
        see :meth:`companion.config.Config.vehicle_name`).
    flush_timeout_s
        How long a clean exit may spend delivering the outbox and ``offline``.
    connect_timeout_s
        Timeout of one connection attempt and of one publish acknowledgement.
    """

    def __init__(
        self,
        cfg: MqttConfig,
        vehicle: str,
        *,
        flush_timeout_s: float = 3.0,
        connect_timeout_s: float = 5.0,
    ) -> None:
        endpoint = cfg.endpoint
        if endpoint is None:
            raise ConfigError("[mqtt] url: MqttReporter needs a broker URL")
        self._cfg = cfg
        self._endpoint = endpoint
        self.vehicle = vehicle
        self.topics = topics_for(cfg.topic_prefix, vehicle)
        self._flush_timeout_s = flush_timeout_s
        self._connect_timeout_s = connect_timeout_s
        self._outbox: deque[_Outgoing] = deque()
        self._wakeup = asyncio.Event()
        self._stopping = asyncio.Event()
        self._connected = False
        self._drop_logged = False
        self._task: asyncio.Task[None] | None = None
        self._tg: asyncio.TaskGroup | None = None
        self.stats = MqttStats()

    # ----------------------------------------------------------------- public

    @property
    def connected(self) -> bool:
        """True while a broker connection is up."""
        return self._connected

    @property
    def pending(self) -> int:
        """Items waiting in the outbox."""
        return len(self._outbox)

    def publish_report(self, report: SessionReport) -> None:
        """Queue the retained ``rotor_health`` report; returns at once."""
        payload = json.dumps(report.mqtt_payload(), allow_nan=False).encode()
        self._enqueue(_Outgoing(self.topics.rotor_health, payload, retain=True, is_report=True))

    def publish_event(self, payload: Mapping[str, Any]) -> None:
        """Queue one ``event`` JSON object; returns at once."""
        data = json.dumps(json_safe(payload), allow_nan=False).encode()
        self._enqueue(_Outgoing(self.topics.event, data, retain=False, is_report=False))

    async def __aenter__(self) -> MqttReporter:
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()
        self._task = self._tg.create_task(self._run(), name=f"mqtt-{self.vehicle}")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stopping.set()
        self._wakeup.set()
        task, tg = self._task, self._tg
        assert task is not None and tg is not None
        # The run task owns the flush deadline; this is only the backstop for a
        # connect attempt stuck in its executor thread.
        _, not_done = await asyncio.wait({task}, timeout=self._flush_timeout_s + 1.0)
        if not_done:
            task.cancel()
        await tg.__aexit__(None, None, None)

    # --------------------------------------------------------------- internal

    def _enqueue(self, item: _Outgoing) -> None:
        if len(self._outbox) >= self._cfg.outbox_size:
            self._drop_one()
        self._outbox.append(item)
        self._wakeup.set()

    def _drop_one(self) -> None:
        if not self._drop_logged:
            # Once per outage: a flapping broker must not flood the journal.
            _log.warning(
                "MQTT outbox full (%d): dropping the oldest events until the broker is back",
                self._cfg.outbox_size,
            )
            self._drop_logged = True
        for old in self._outbox:
            if not old.is_report:
                self._outbox.remove(old)
                self.stats.dropped_events += 1
                return
        # Only reports left: drop the oldest; the one being enqueued is newer.
        self._outbox.popleft()
        self.stats.dropped_reports += 1

    def _client(self) -> aiomqtt.Client:
        ep = self._endpoint
        return aiomqtt.Client(
            ep.host,
            ep.port,
            username=ep.username,
            password=ep.password,
            identifier=self._cfg.client_id or f"rotor-health-{self.vehicle}",
            keepalive=self._cfg.keepalive_s,
            will=aiomqtt.Will(self.topics.status, OFFLINE, qos=1, retain=True),
            timeout=self._connect_timeout_s,
            tls_context=ssl.create_default_context() if ep.tls else None,
        )

    async def _run(self) -> None:
        delay = self._cfg.backoff_initial_s
        outage_logged = False
        while not self._stopping.is_set():
            try:
                async with self._client() as client:
                    self._connected = True
                    self.stats.connects += 1
                    delay = self._cfg.backoff_initial_s
                    outage_logged = False
                    _log.info(
                        "MQTT connected to %s:%d as %s",
                        self._endpoint.host,
                        self._endpoint.port,
                        self.vehicle,
                    )
                    await client.publish(self.topics.status, ONLINE, qos=1, retain=True)
                    await self._serve(client)
                    return
            except* (aiomqtt.MqttError, OSError) as group:
                if self._connected:
                    self.stats.connection_losses += 1
                if not outage_logged:
                    _log.warning(
                        "MQTT broker %s:%d unavailable (%s); retrying with backoff",
                        self._endpoint.host,
                        self._endpoint.port,
                        group.exceptions[0],
                    )
                    outage_logged = True
            except* Exception:
                # A bug here must not take the vehicle side down with it: log it
                # with its traceback and keep reconnecting; fleet reporting is
                # secondary to the session.
                _log.exception("MQTT reporter failed unexpectedly; reconnecting")
            finally:
                self._connected = False
            # Jitter in [0.5, 1] x delay: a fleet must not reconnect in lockstep.
            wait_s = delay * (0.5 + 0.5 * random.random())
            delay = min(delay * 2.0, self._cfg.backoff_max_s)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), timeout=wait_s)

    async def _serve(self, client: aiomqtt.Client) -> None:
        """Drain the outbox until asked to stop; raise MqttError if the link drops."""
        async with asyncio.TaskGroup() as tg:
            # Iterating the (unsubscribed) message stream is how aiomqtt reports
            # a dropped connection while we have nothing to send.
            watcher = tg.create_task(self._watch(client))
            await self._drain(client)
            watcher.cancel()

    @staticmethod
    async def _watch(client: aiomqtt.Client) -> None:
        async for _ in client.messages:
            pass

    async def _drain(self, client: aiomqtt.Client) -> None:
        deadline: float | None = None
        loop = asyncio.get_running_loop()
        while True:
            while self._outbox:
                # A stop may arrive mid-drain: from then on the flush deadline runs.
                if self._stopping.is_set() and deadline is None:
                    deadline = loop.time() + self._flush_timeout_s
                if deadline is not None and loop.time() >= deadline:
                    _log.warning("MQTT exit: %d message(s) undelivered", len(self._outbox))
                    break
                item = self._outbox[0]
                await client.publish(item.topic, item.payload, qos=1, retain=item.retain)
                self.stats.published += 1
                # The item may have been dropped for space while we awaited.
                if self._outbox and self._outbox[0] is item:
                    self._outbox.popleft()
                else:
                    with contextlib.suppress(ValueError):
                        self._outbox.remove(item)
            if self._stopping.is_set():
                await client.publish(
                    self.topics.status, OFFLINE, qos=1, retain=True, timeout=self._flush_timeout_s
                )
                return
            self._wakeup.clear()
            if not self._outbox:
                self._drop_logged = False
                await self._wakeup.wait()
