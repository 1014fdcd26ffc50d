"""The companion service: wires the MAVLink proxy, the session state machine,
the diagnosis core and the reporters under one TaskGroup.

::

    service = RotorHealthService(config)
    async with service.running() as svc:          # link, proxy, history, MQTT
        report = await svc.diagnose_once(timeout_s=300)
        ...
    # or: await RotorHealthService(config).serve(stop_event)   (``rotor-health run``)

Data flow (one way): vehicle reports -> :class:`DiagnosticSession` ->
actions -> executed here (mode requests with ACK and retry, offsets, logs,
events) -> the session's ``Report`` -> :class:`SessionReport` (the one table)
-> STATUSTEXT, NAMED_VALUE_FLOAT (repeated every 5 s), MQTT, SQLite.

Every exit path leaves the vehicle safe: on a stop request, an exception or
cancellation, :meth:`DiagnosticSession.shutdown`'s actions (zero offsets,
POSHOLD if the session may own the mode) are executed before the link closes.
Blocking work (SQLite) runs in a worker thread; the MQTT reporter never
blocks the caller.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from companion.adapters.history import HistoryStore
from companion.adapters.mavlink.link import open_link
from companion.adapters.mavlink.signing import load_signing_key
from companion.adapters.mavlink.vehicle import CommandRequest, Vehicle, open_vehicle
from companion.adapters.mqtt import MqttReporter
from companion.adapters.sdnotify import SdNotifier, run_watchdog
from companion.config import Config
from companion.diagnosis import Baseline, DiagnosisConfig, SessionFeatures
from companion.errors import BaselineError, LinkError, StateStoreError, VehicleError
from companion.offboard import ARDUPILOT_PARAMS, PX4_PARAMS
from companion.reports import (
    SessionReport,
    session_aborted_event,
    session_finished_event,
    session_report_from,
    session_started_event,
    session_state_event,
)
from companion.session import (
    Action,
    CoreDiagnosis,
    DiagnosticSession,
    ModeOutcome,
    ModeRequestStatus,
    Report,
    RequestMode,
    SendOffsets,
    SendSetpoint,
    SessionState,
    StateChanged,
    StopOffsets,
    TriggerSource,
)
from companion.telemetry import StatusTextReport
from companion.trigger import CommandAction, auto_trigger_due, command_decision, is_diagnose_command
from rotorlink.dialect import COMPANION_COMPONENT_ID, mavlink

__all__ = ["RotorHealthService"]

log = logging.getLogger("rotor_health.service")

#: Session reports kept in memory by the service (the history store keeps all).
REPORTS_KEPT = 16

#: NAMED_VALUE_FLOAT of the latest session are repeated this often [s] (docs/INTERFACES.md).
NAMED_VALUE_PERIOD_S = 5.0
#: A vehicle STATUSTEXT this recent explains a refused mode request [s].
REFUSAL_TEXT_WINDOW_S = 1.5
#: Tick period while no session runs [s]. Each pass costs a fixed amount besides its
#: messages (the wake-up, the whole receive path from cold caches: measured live, a
#: pump at 60 Hz idle costs 2.3x one at 10 Hz), and idle only the gate, the auto
#: trigger (checked once a second) and ground-station commands (acked within a tick) wait on it.
IDLE_TICK_S = 0.2
#: Longest tick period while a session runs (loss and excursion checks) [s].
ACTIVE_TICK_S = 0.02
#: Reports are handed over in batches at most this often [s].
REPORT_BATCH_S = 0.005
#: ... and while no session runs (the gate only needs coarse updates) [s].
IDLE_BATCH_S = 0.05
#: On shutdown, how long POSHOLD may take to be acknowledged [s].
SHUTDOWN_MODE_TIMEOUT_S = 2.0


class _TimerLoop:
    """Run a ``step()`` again and again from event-loop timers; ``step`` returns the delay
    [s] to its next run. :meth:`wake` brings the next run forward to now (or to
    ``not_before``).

    A coroutine that sleeps costs two event-loop passes per wake-up (the timer
    resolves a future, then the task's step is scheduled); a timer callback costs
    one. At the 60 Hz of the offsets that was a tenth of the service's CPU.
    :meth:`run` is the coroutine a TaskGroup holds: it never returns, raises what
    ``step`` raised, and cancels the timer when cancelled. A wake is never lost: one
    before :meth:`run` makes the first run come at once, one during a step brings the
    next run forward to the time it asked for.
    """

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._step: Callable[[], float] | None = None
        self._done: asyncio.Future[None] | None = None
        self._timer: asyncio.TimerHandle | None = None
        #: Loop time of the next run (inf: none scheduled).
        self._next_at = math.inf
        self._stepping = False
        #: Earliest run a wake asked for during a step or before run() (inf: none).
        self._wake_at = math.inf

    async def run(self, step: Callable[[], float], first_delay_s: float) -> None:
        """Run ``step`` first after ``first_delay_s`` (at once if woken meanwhile), then
        after each delay it returns, until cancelled or ``step`` raises."""
        loop = self._loop = asyncio.get_running_loop()
        self._step = step
        done = self._done = loop.create_future()
        self._schedule(min(loop.time() + max(first_delay_s, 0.0), self._wake_at))
        self._wake_at = math.inf
        try:
            await done
        finally:
            self._cancel_timer()
            self._loop = self._step = self._done = None

    def wake(self, not_before: float | None = None) -> None:
        """Run the step now, or at loop time ``not_before``, if that is sooner than planned."""
        loop = self._loop
        if loop is None:
            self._wake_at = -math.inf  # run() starts at once
            return
        at = loop.time() if not_before is None else not_before
        if self._stepping:
            self._wake_at = min(self._wake_at, at)  # taken at the end of this step
        elif at < self._next_at - _WAKE_SLACK_S:
            self._schedule(at)

    def _schedule(self, at: float) -> None:
        loop = self._loop
        assert loop is not None
        self._cancel_timer()
        self._next_at = at = max(at, loop.time())  # -inf: a wake before run()
        self._timer = loop.call_at(at, self._fire)

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._next_at = math.inf

    def _fire(self) -> None:
        self._timer = None
        self._next_at = math.inf
        done, loop, step = self._done, self._loop, self._step
        if done is None or loop is None or step is None or done.done():
            return
        self._stepping = True
        try:
            delay_s = step()
        except Exception as exc:  # ends run() with it, as a failing task would end
            done.set_exception(exc)
            return
        finally:
            self._stepping = False
        self._schedule(min(loop.time() + max(delay_s, 0.0), self._wake_at))
        self._wake_at = math.inf


#: A wake this little sooner than the planned run does not re-arm the timer [s]
#: (each report of a callback transport asks for the same batch deadline).
_WAKE_SLACK_S = 1e-4


class RotorHealthService:
    """The rotor-health companion service.

    Parameters
    ----------
    config
        The validated configuration.
    clock
        Monotonic clock [s] (the session's local time).
    """

    def __init__(self, config: Config, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._clock = clock
        self.diagnosis_config: DiagnosisConfig = config.build_diagnosis_config(DiagnosisConfig)
        self.session_config = config.build_session_config()
        self.session = DiagnosticSession(
            self.session_config, CoreDiagnosis(self.diagnosis_config, self.session_config)
        )
        self.trigger_config = config.build_trigger_config()
        self.vehicle: Vehicle | None = None
        self.history: HistoryStore | None = None
        self.mqtt: MqttReporter | None = None
        self.vehicle_name = "sys?"
        # Only the latest few: the history store keeps them all, and a service that
        # runs for weeks must not hold every report with its features (~45 kB each;
        # measured by benchmarks/bench_soak.py as linear RSS growth).
        self.reports: deque[SessionReport] = deque(maxlen=REPORTS_KEPT)
        self.report_count = 0
        self.latest: SessionReport | None = None
        self._report_event = asyncio.Event()
        self._pump = _TimerLoop()
        self._tg: asyncio.TaskGroup | None = None
        self._mode_task: asyncio.Task[None] | None = None
        self._last_text: tuple[float, str] | None = None
        self._started_utc: datetime | None = None
        self._baseline: Baseline | None = None
        self._notifier = SdNotifier.from_env()
        self._last_attempt_s: float | None = None
        self._last_verdict_s: float | None = None

    # ------------------------------------------------------------------ lifecycle
    @contextlib.asynccontextmanager
    async def running(
        self, *, detect_timeout_s: float | None = None
    ) -> AsyncIterator[RotorHealthService]:
        """Open link, proxy, history and MQTT; run the loops; leave the vehicle safe on exit."""
        cfg = self.config
        key = load_signing_key(cfg.mavlink.signing_key) if cfg.mavlink.signing_key else None
        vcfg = cfg.build_vehicle_config()
        async with contextlib.AsyncExitStack() as stack:
            link = await stack.enter_async_context(
                open_link(
                    cfg.mavlink.connect,
                    source_system=cfg.mavlink.sysid or 1,
                    signing_key=key,
                    rx_batch_s=cfg.mavlink.rx_batch_s,
                )
            )
            vehicle = await stack.enter_async_context(open_vehicle(link, vcfg, clock=self._clock))
            self.vehicle = vehicle
            log.info("link %s open; waiting for the vehicle's heartbeat", cfg.mavlink.connect)
            try:
                sysid = await vehicle.wait_detected(timeout_s=detect_timeout_s)
            except (TimeoutError, VehicleError) as exc:
                raise LinkError(
                    f"no vehicle heartbeat on {cfg.mavlink.connect} within {detect_timeout_s} s"
                ) from exc
            self.vehicle_name = cfg.vehicle_name(sysid)
            log.info("vehicle detected: system %d (%s)", sysid, self.vehicle_name)
            await self._configure_stack(vehicle)
            self.history = await asyncio.to_thread(HistoryStore, cfg.state.dir)
            stack.callback(self.history.close)
            await self._load_baseline()
            if cfg.mqtt.enabled:
                self.mqtt = await stack.enter_async_context(
                    MqttReporter(cfg.mqtt, self.vehicle_name)
                )
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                tasks = [
                    tg.create_task(self._pump_loop(vehicle), name="pump"),
                    tg.create_task(self._repeat_named_values(vehicle), name="named values"),
                    tg.create_task(run_watchdog(self._notifier), name="watchdog"),
                ]
                self._notifier.ready(f"vehicle {self.vehicle_name} connected")
                try:
                    yield self
                finally:
                    self._notifier.stopping("leaving the vehicle safe")
                    await self._leave_safe("service stopping")
                    for t in tasks:
                        t.cancel()
                    if self._mode_task is not None:
                        self._mode_task.cancel()
                    self._tg = None

    async def _configure_stack(self, vehicle: Vehicle) -> None:
        """Tell the session which stack it runs on, with the parameters that bound it.

        Reads the vehicle's own PWM range (SERVO_OUTPUT_RAW and PX4's
        ACTUATOR_OUTPUT_STATUS carry PWM) and its yaw limits; it never writes
        a parameter: the vehicle's tuning is the operator's.
        """
        stack = vehicle.stack
        params: dict[str, float] = {}
        if stack.name == "ardupilot":
            params = await vehicle.read_params(ARDUPILOT_PARAMS)
            lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
            # ArduCopter's MOT_PWM_MIN/MAX of 0 mean "use the RC3 range" (1000..2000 here).
            if 0 < lo < hi:
                vehicle.set_pwm_range(lo, hi)
        elif stack.name == "px4":
            params = await vehicle.read_params(PX4_PARAMS)
            lo, hi = params.get("PWM_MAIN_MIN1", 0.0), params.get("PWM_MAIN_MAX1", 0.0)
            if 0 < lo < hi:
                vehicle.set_pwm_range(lo, hi)
        self.session.set_stack(stack, params)
        log.info(
            "autopilot stack %s%s",
            stack.name,
            f" ({', '.join(f'{k}={v:g}' for k, v in params.items())})" if params else "",
        )

    async def serve(self, stop: asyncio.Event) -> None:
        """``rotor-health run``: serve until ``stop`` is set (SIGTERM / SIGINT)."""
        async with self.running():
            await stop.wait()

    async def diagnose_once(
        self,
        *,
        timeout_s: float | None = None,
        trigger: TriggerSource = TriggerSource.CLI,
        require_gate: bool = True,
        calibrating: bool = False,
        frequency_hz: float | None = None,
    ) -> SessionReport:
        """Run one session now and return its report.

        Waits for steady hover at most ``timeout_s`` (then the report is
        inconclusive and says what was missing). ``calibrating`` leaves the
        stored baseline out (a recalibration plans afresh, at today's ESC rates);
        ``frequency_hz`` pins the excitation frequency.
        """
        n_before = self.report_count
        self._start(
            trigger,
            gate_timeout_s=timeout_s,
            require_gate=require_gate,
            use_baseline=not calibrating,
            frequency_hz=frequency_hz,
        )
        while self.report_count <= n_before:
            self._report_event.clear()
            await self._report_event.wait()
        return self.reports[n_before - (self.report_count - len(self.reports))]

    async def calibrate(
        self, sessions: int, *, timeout_s: float | None = None
    ) -> tuple[Baseline, list[SessionReport]]:
        """Run ``sessions`` sessions on a healthy vehicle and store the baseline built from them.

        Raises
        ------
        BaselineError
            Fewer than two sessions produced usable features.
        """
        reports: list[SessionReport] = []
        feats: list[SessionFeatures] = []
        for k in range(sessions):
            # The first usable session's frequency (planned from the ESC rates)
            # is every later one's: one baseline is made at one frequency.
            pin = feats[0].excitation_freq_hz if feats else None
            rep = await self.diagnose_once(timeout_s=timeout_s, calibrating=True, frequency_hz=pin)
            reports.append(rep)
            log.info("calibration session %d/%d: %s", k + 1, sessions, rep.summary())
            f = self.session.features
            if isinstance(f, SessionFeatures) and rep.result.windows_used > 0:
                feats.append(f)
        if len(feats) < 2:
            raise BaselineError(
                f"calibration needs at least 2 completed sessions, got {len(feats)} of {sessions}"
            )
        baseline = Baseline.from_sessions(feats, self.diagnosis_config)
        assert self.history is not None
        await asyncio.to_thread(
            self.history.save_baseline, self.vehicle_name, baseline.to_json(), n_sessions=len(feats)
        )
        self._baseline = baseline
        log.info("baseline stored for %s from %d sessions", self.vehicle_name, len(feats))
        return baseline, reports

    # ------------------------------------------------------------------ loops
    async def _pump_loop(self, vehicle: Vehicle) -> None:
        """The service's one clock: read the link, feed the session its reports, tick it.

        One wake-up does all three. At 2 x 250 Hz telemetry the cost of the service
        is mostly per wake-up (the event loop, cold caches), not per message, so the
        loop wakes at the session's own pace (the offset rate while exciting, every
        ``ACTIVE_TICK_S`` while otherwise active, ``IDLE_TICK_S`` when idle) and reads
        the UDP socket then; the kernel holds the datagrams in between. Links that deliver from
        callbacks (TCP, serial, in-memory) wake the loop on reports instead, at
        most every ``REPORT_BATCH_S`` (``IDLE_BATCH_S`` when idle). Each pass runs
        from an event-loop timer (:class:`_TimerLoop`), not from a sleeping task.
        """
        pollable = vehicle.pollable
        loop = asyncio.get_running_loop()
        next_auto = 0.0
        last_pass = -math.inf

        def delay_s(now: float) -> float:
            deadline = self.session.next_deadline_s(now)
            return IDLE_TICK_S if deadline is None else min(deadline - now, ACTIVE_TICK_S)

        def on_push() -> None:
            # Reports wake the loop; let a batch gather before handling it.
            batch_s = REPORT_BATCH_S if self.session.active else IDLE_BATCH_S
            pump.wake(not_before=loop.time() + max(0.0, last_pass + batch_s - self._clock()))

        def step() -> float:
            nonlocal next_auto, last_pass
            last_pass = self._clock()
            session = self.session
            if pollable:
                vehicle.poll(next_poll_s=ACTIVE_TICK_S if session.active else IDLE_TICK_S)
            # Caught up with the link here: its silences are measured to this read,
            # not to the tick below (a stall in between is ours, not the link's).
            session.monitor.link_read(self._clock())
            handle, execute = session.handle, self._execute
            for rep in reports.take_all():
                if isinstance(rep, CommandRequest):
                    self._on_command(vehicle, rep)
                    continue
                if isinstance(rep, StatusTextReport):
                    self._last_text = (rep.received_s, rep.text)
                actions = handle(rep)
                if actions:
                    execute(actions)
            now = self._clock()
            self._execute(session.tick(now))
            if now >= next_auto:
                next_auto = now + 1.0
                self._maybe_auto_start(now)
            return delay_s(self._clock())

        pump = self._pump
        with vehicle.subscribe(on_push=None if pollable else on_push) as reports:
            await pump.run(step, delay_s(self._clock()))

    async def _repeat_named_values(self, vehicle: Vehicle) -> None:
        while True:
            await asyncio.sleep(NAMED_VALUE_PERIOD_S)
            if self.latest is not None:
                for name, value in self.latest.named_values():
                    vehicle.send_named_float(name, value)

    # ------------------------------------------------------------------ triggers
    def _start(
        self,
        trigger: TriggerSource,
        *,
        gate_timeout_s: float | None = None,
        require_gate: bool = True,
        use_baseline: bool = True,
        frequency_hz: float | None = None,
    ) -> bool:
        now = self._clock()
        actions = self.session.start(
            now,
            trigger=trigger,
            baseline=self._baseline if use_baseline else None,
            gate_timeout_s=gate_timeout_s,
            require_gate=require_gate,
            frequency_hz=frequency_hz,
        )
        if not actions:
            return False
        self._started_utc = datetime.now(UTC)
        self._last_attempt_s = now
        if self.mqtt is not None:
            self.mqtt.publish_event(
                session_started_event(self.vehicle_name, self._started_utc, trigger=trigger.value)
            )
        self._execute(actions)
        self._pump.wake()
        return True

    def _maybe_auto_start(self, now: float) -> None:
        if not self.trigger_config.enabled:
            return
        due = auto_trigger_due(
            self.trigger_config,
            gate=self.session.gate(now),
            session_active=self.session.active,
            since_last_verdict_s=None
            if self._last_verdict_s is None
            else now - self._last_verdict_s,
            since_last_attempt_s=None
            if self._last_attempt_s is None
            else now - self._last_attempt_s,
        )
        if due:
            log.info("automatic trigger: steady hover and last session old enough")
            self._start(TriggerSource.AUTO)

    def _on_command(self, vehicle: Vehicle, req: CommandRequest) -> None:
        if not is_diagnose_command(req.command, COMPANION_COMPONENT_ID):
            return
        now = self._clock()
        decision = command_decision(
            req.params[0], session_active=self.session.active, gate=self.session.gate(now)
        )
        vehicle.send_command_ack(
            req.command,
            decision.result,
            target_system=req.source_system,
            target_component=req.source_component,
        )
        log.info("ground-station request (param1=%g): %s", req.params[0], decision.reason)
        if decision.action is CommandAction.START:
            self._start(TriggerSource.GROUND_STATION)
        elif decision.action is CommandAction.CANCEL:
            self._execute(self.session.cancel(now))

    # ------------------------------------------------------------------ actions
    def _execute(self, actions: list[Action]) -> None:
        vehicle = self.vehicle
        for a in actions:
            if isinstance(a, SendOffsets):
                if vehicle is not None:
                    vehicle.send_offsets(a.offsets)
            elif isinstance(a, SendSetpoint):
                if vehicle is not None:
                    vehicle.send_position_target(a.x_m, a.y_m, a.z_m, a.yaw_rate_rad_s)
            elif isinstance(a, StopOffsets):
                log.debug("offsets stopped")
            elif isinstance(a, RequestMode):
                self._request_mode(a.custom_mode)
            elif isinstance(a, StateChanged):
                self._on_state(a)
            elif isinstance(a, Report) and self._tg is not None:
                self._tg.create_task(self._on_report(a), name="report")

    def _request_mode(self, custom_mode: int) -> None:
        if self._mode_task is not None and not self._mode_task.done():
            self._mode_task.cancel()  # superseded (the session says so)
        if self._tg is not None:
            self._mode_task = self._tg.create_task(self._do_mode(custom_mode), name="set mode")

    async def _do_mode(self, custom_mode: int) -> None:
        assert self.vehicle is not None
        asked_s = self._clock()
        try:
            result = await self.vehicle.set_mode(custom_mode)
        except VehicleError as exc:
            log.warning("mode %d: %s", custom_mode, exc)
            outcome = ModeOutcome(custom_mode, ModeRequestStatus.NO_ANSWER, str(exc))
        else:
            if result == 0:
                outcome = ModeOutcome(custom_mode, ModeRequestStatus.ACCEPTED)
            else:
                # The vehicle says why in a STATUSTEXT sent with its refusal.
                await asyncio.sleep(0.05)
                reason = None
                if self._last_text is not None and self._last_text[0] >= asked_s - 0.1:
                    reason = self._last_text[1]
                temporary = result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                log.info(
                    "mode %s refused by the vehicle (MAV_RESULT %d%s)%s",
                    self.session.stack.mode_name(custom_mode),
                    result,
                    ", temporarily" if temporary else "",
                    f": {reason}" if reason else "",
                )
                outcome = ModeOutcome(
                    custom_mode, ModeRequestStatus.DENIED, reason, temporary=temporary
                )
        self._execute(self.session.mode_outcome(self._clock(), outcome))

    def _on_state(self, a: StateChanged) -> None:
        why = f" ({a.reason})" if a.reason else ""
        log.info(
            "session %s -> %s%s",
            a.old.value if hasattr(a.old, "value") else a.old,
            a.new.value if hasattr(a.new, "value") else a.new,
            why,
        )
        self._notifier.status(f"session {a.new.name.lower()}{why}")
        if self.mqtt is not None:
            self.mqtt.publish_event(
                session_state_event(
                    self.vehicle_name,
                    datetime.now(UTC),
                    from_state=a.old.name.lower(),
                    to_state=a.new.name.lower(),
                    reason=a.reason,
                )
            )

    async def _on_report(self, rep: Report) -> None:
        finished = datetime.now(UTC)
        started = self._started_utc or finished
        report = session_report_from(
            rep,
            vehicle=self.vehicle_name,
            started_utc=started,
            finished_utc=finished,
            baseline_present=self._baseline is not None,
            payload_kg=self.config.vehicle.payload_kg,
        )
        if self.history is not None:
            try:
                sid = await asyncio.to_thread(self.history.record_session, report)
                trend = await asyncio.to_thread(self.history.trend, self.vehicle_name)
                test = await asyncio.to_thread(
                    self.history.history_test,
                    self.vehicle_name,
                    self.config.build_history_config(),
                )
                report = replace(report, session_id=sid, trend=trend, history=test)
            except StateStoreError as exc:
                log.error("history not written: %s", exc)
        severity, text = report.statustext()
        if self.vehicle is not None:
            self.vehicle.send_statustext(severity, text)
            for name, value in report.named_values():
                self.vehicle.send_named_float(name, value)
        log.log(logging.WARNING if severity <= 4 else logging.INFO, "%s", text)
        if self.mqtt is not None:
            self.mqtt.publish_report(report)
            if rep.metadata.final_state is SessionState.ABORTED:
                self.mqtt.publish_event(
                    session_aborted_event(
                        self.vehicle_name, finished, reason=report.result.reason or "aborted"
                    )
                )
            self.mqtt.publish_event(session_finished_event(report))
        now = self._clock()
        if report.result.verdict.value in (0, 1, 2):
            self._last_verdict_s = now
        self.latest = report
        self.reports.append(report)
        self.report_count += 1
        self._report_event.set()

    async def _leave_safe(self, reason: str) -> None:
        """Execute the session's shutdown actions synchronously (SIGTERM, errors)."""
        actions = self.session.shutdown(self._clock(), reason)
        vehicle = self.vehicle
        for a in actions:
            if isinstance(a, SendOffsets) and vehicle is not None:
                vehicle.send_offsets(a.offsets)
            elif isinstance(a, SendSetpoint) and vehicle is not None:
                vehicle.send_position_target(a.x_m, a.y_m, a.z_m, a.yaw_rate_rad_s)
            elif isinstance(a, RequestMode) and vehicle is not None:
                if self._mode_task is not None and not self._mode_task.done():
                    self._mode_task.cancel()
                try:
                    async with asyncio.timeout(SHUTDOWN_MODE_TIMEOUT_S):
                        result = await vehicle.set_mode(a.custom_mode)
                    log.info("mode %d requested on shutdown: result %d", a.custom_mode, result)
                except (TimeoutError, VehicleError) as exc:
                    log.warning("mode %d on shutdown not confirmed: %s", a.custom_mode, exc)
            elif isinstance(a, Report):
                with contextlib.suppress(Exception):
                    async with asyncio.timeout(2.0):
                        await self._on_report(a)
            elif isinstance(a, StateChanged):
                self._on_state(a)

    async def _load_baseline(self) -> None:
        assert self.history is not None
        try:
            stored = await asyncio.to_thread(self.history.load_baseline, self.vehicle_name)
        except StateStoreError as exc:
            log.error("baseline not loaded: %s", exc)
            return
        if stored is None:
            log.info(
                "no baseline for %s yet: default bands; run `rotor-health calibrate`",
                self.vehicle_name,
            )
            return
        try:
            data = (
                stored.data
                if isinstance(stored.data, str)
                else __import__("json").dumps(stored.data)
            )
            self._baseline = Baseline.from_json(data)
            log.info("baseline for %s loaded (%d sessions)", self.vehicle_name, stored.n_sessions)
        except (BaselineError, ValueError, KeyError, TypeError) as exc:
            log.error("stored baseline unusable (%s): default bands until recalibrated", exc)

    @property
    def state_dir(self) -> Path:
        """Where history and baseline live."""
        return Path(self.config.state.dir)
