"""The diagnostic session as a pure state machine: events in, actions out.

No sockets, clocks, files or asyncio here. The service feeds the session

- every typed telemetry report (:mod:`companion.telemetry`), with
  :meth:`DiagnosticSession.handle`;
- the outcome of each mode request it executed, with
  :meth:`DiagnosticSession.mode_outcome`;
- timer ticks with its monotonic clock, :meth:`DiagnosticSession.tick`
  (at least 100 Hz wall; during the excitation at least as often as
  :meth:`DiagnosticSession.next_deadline_s` asks, i.e. faster at speedup);
- operator requests: :meth:`DiagnosticSession.start`,
  :meth:`DiagnosticSession.cancel`, and :meth:`DiagnosticSession.shutdown`
  (SIGTERM, exceptions).

Each call returns a list of actions, in the order they must be executed.
A service loop, in outline (the adapter names are the service's)::

    session = DiagnosticSession(SessionConfig(...), CoreDiagnosis(DiagnosisConfig(...)))
    on report:            execute(session.handle(report))
    on mode outcome:      execute(session.mode_outcome(now(), outcome))
    every tick:           execute(session.tick(now()))
                          sleep until min(session.next_deadline_s(now()) or +10 ms, +10 ms)
    diagnose / MAV_CMD:   execute(session.start(now(), trigger=..., baseline=...))
    cancel:               execute(session.cancel(now()))
    SIGTERM / exception:  execute(session.shutdown(now()))   # then exit

Actions (frozen dataclasses; the service executes them)
-------------------------------------------------------
``RequestMode(custom_mode)``
    Send MAV_CMD_DO_SET_MODE (param1 = 1, param2 = custom_mode) with retries
    and ACK handling, then call ``mode_outcome(now_s, ModeOutcome(...))``
    once: ACCEPTED, DENIED (with the vehicle's STATUSTEXT reason if any) or
    NO_ANSWER. A later ``RequestMode`` supersedes one still being retried
    (stop retrying the old one); its outcome need not be reported.
``SendOffsets(offsets, time_s)``
    Send SET_ACTUATOR_CONTROL_TARGET (group_mlx 3, controls[0..n-1] =
    ``offsets``, the rest 0) now. ``time_s`` is the vehicle time the offsets
    were computed for (for logs; may go in the message's time_usec).
``StopOffsets()``
    Stop streaming offsets. It is always preceded by a ``SendOffsets`` of
    zeros, so "stop" holds even if only one of the two is executed.
``StateChanged(old, new, reason)``
    Log it and publish a session event (MQTT ``event`` topic).
``Report(result, metadata, features)``
    The session's end (FINISHED or ABORTED): report, store in history.
    ``result`` is a :class:`~companion.diagnosis.DiagnosisResult` (ABORTED
    with the reason, INCONCLUSIVE with the reason, or the decision);
    ``features`` the :class:`~companion.diagnosis.SessionFeatures` with
    :class:`CoreDiagnosis` (None unless a measurement completed).

States
------
``IDLE -> WAITING_FOR_HOVER -> REQUESTING_MODE -> RAMP_IN -> MEASURING ->
RAMP_OUT -> RESTORING -> FINISHED``, and ``ABORTING -> ABORTED`` from any
active state. ``WAITING_FOR_HOVER`` and ``REQUESTING_MODE`` may also end in
``FINISHED`` with an inconclusive result (gate timeout, DIAG_HOVER refused),
through ``RESTORING`` when the mode may have changed. A finished or aborted
session can be started again; one object serves the service's lifetime.

Safety choices (why, not what)
------------------------------
- Offsets are only ever non-zero in RAMP_IN, MEASURING and RAMP_OUT, never
  exceed ``ExcitationConfig.amplitude``, and every exit from those states
  sends zeros and StopOffsets first. REQUESTING_MODE sends zeros on each
  tick (liveness for the vehicle until the switch is confirmed).
- POSHOLD is requested on every exit path *on which the session may own the
  flight mode*: after it asked for DIAG_HOVER, as long as the vehicle is
  known (or may be) in DIAG_HOVER or POSHOLD. When another component put the
  vehicle in a third mode (LAND, RTL, a pilot's choice...), the session does
  not override it: forcing POSHOLD over a failsafe landing is the one thing
  a diagnostic add-on must never do. For the same reason a vehicle that
  reports itself landing or on ground is not asked for POSHOLD. The vehicle
  itself falls back from
  DIAG_HOVER to POSHOLD 1 s after offsets stop (docs/INTERFACES.md), a second line
  of defence if our request is lost.
- Loss timeouts run on the companion's clock (what is lost is the link);
  the excitation and the measuring interval run on the vehicle's clock.

Modules: :mod:`~companion.session.actions` (states, actions, the report),
:mod:`~companion.session.config`, :mod:`~companion.session.backend` (the
diagnosis seam), :mod:`~companion.session.monitor` (the vehicle as seen, the
gate) and :mod:`~companion.session.machine` (the state machine).
"""

from __future__ import annotations

from companion.session.actions import (
    CUSTOM_MODE_DIAG_HOVER,
    CUSTOM_MODE_LAND,
    CUSTOM_MODE_POSHOLD,
    MAV_LANDED_STATE_IN_AIR,
    Action,
    ModeOutcome,
    ModeRequestStatus,
    Report,
    RequestMode,
    SendOffsets,
    SendSetpoint,
    SessionMetadata,
    SessionState,
    StateChanged,
    StopOffsets,
    TriggerSource,
    mode_name,
)
from companion.session.backend import (
    Accumulator,
    BufferedAccumulator,
    CoreDiagnosis,
    DiagnosisBackend,
    check_compatible,
)
from companion.session.config import (
    AbortLimits,
    GateConfig,
    OffboardConfig,
    SessionConfig,
)
from companion.session.machine import DiagnosticSession
from companion.session.monitor import (
    GateStatus,
    VehicleMonitor,
    arrival_jitter_s,
    tilt_rad,
)

__all__ = [
    "CUSTOM_MODE_DIAG_HOVER",
    "CUSTOM_MODE_LAND",
    "CUSTOM_MODE_POSHOLD",
    "MAV_LANDED_STATE_IN_AIR",
    "AbortLimits",
    "Accumulator",
    "Action",
    "BufferedAccumulator",
    "CoreDiagnosis",
    "DiagnosisBackend",
    "DiagnosticSession",
    "GateConfig",
    "GateStatus",
    "ModeOutcome",
    "ModeRequestStatus",
    "OffboardConfig",
    "Report",
    "RequestMode",
    "SendOffsets",
    "SendSetpoint",
    "SessionConfig",
    "SessionMetadata",
    "SessionState",
    "StateChanged",
    "StopOffsets",
    "TriggerSource",
    "VehicleMonitor",
    "arrival_jitter_s",
    "check_compatible",
    "mode_name",
    "tilt_rad",
]
