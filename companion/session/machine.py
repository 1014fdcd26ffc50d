"""The diagnostic session's state machine (:class:`DiagnosticSession`).

See :mod:`companion.session` for the protocol with the service, the states
and the safety choices.
"""

from __future__ import annotations

import logging
import math
from array import array
from collections.abc import Sequence
from dataclasses import replace

from companion.diagnosis import (
    DiagnosisResult,
    ExcitationPlan,
    PlanRefusal,
    Verdict,
)
from companion.environment import session_air_density_kg_m3
from companion.excitation import excitation_offsets, ramp_gain
from companion.offboard import (
    NullSpaceAmplitude,
    YawRatePlan,
    next_yaw_rate_amplitude,
    plan_yaw_rate,
    yaw_error_rad,
)
from companion.session.actions import (
    _EXCITING,
    _IN_DIAG,
    _LANDED_NAMES,
    CUSTOM_MODE_DIAG_HOVER,
    CUSTOM_MODE_POSHOLD,
    HEADING_GAIN_1_S,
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
)
from companion.session.backend import (
    Accumulator,
    DiagnosisBackend,
)
from companion.session.config import SessionConfig
from companion.session.monitor import (
    GateStatus,
    VehicleMonitor,
    arrival_jitter_s,
    tilt_rad,
)
from companion.telemetry import (
    ActuatorReport,
    AirDataReport,
    AttitudeReport,
    EscInfoReport,
    EscReport,
    ExtendedStateReport,
    GlobalPositionReport,
    HeartbeatReport,
    PositionReport,
    StatusTextReport,
    TelemetryReport,
)
from rotorlink.stacks import GENERIC, Stack

__all__ = [
    "DiagnosticSession",
]

_log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- the session


# How many periods late a send-grid wake-up may be and still be made up (see
# DiagnosisSession._advance_send_grid).
_CATCH_UP_PERIODS = 4.0
#: After a TEMPORARILY_REJECTED offboard mode request, ask again this much vehicle time
#: later (the hold setpoints keep streaming meanwhile), within mode_request_timeout_s.
#: PX4 refuses OFFBOARD while OffboardChecks (src/modules/commander/
#: HealthAndArmingChecks/checks/offboardCheck.cpp) finds no setpoint within
#: COM_OF_LOSS_T of its last check (Commander runs the checks at about 10 Hz): a
#: companion starved past COM_OF_LOSS_T just before its request (a loaded board)
#: meets exactly that, and the stream that resumed makes the next request pass.
_MODE_RETRY_S = 0.5


class _Means:
    """Running per-channel means (sum and count), NaN-aware."""

    def __init__(self, n: int) -> None:
        self.sum = [0.0] * n
        self.count = [0] * n

    def add(self, values: Sequence[float]) -> None:
        for i in range(min(len(values), len(self.sum))):
            v = values[i]
            if math.isfinite(v):
                self.sum[i] += v
                self.count[i] += 1

    def per_channel(self) -> tuple[float, ...]:
        return tuple(s / c if c else math.nan for s, c in zip(self.sum, self.count, strict=True))

    def overall(self) -> float:
        n = sum(self.count)
        return sum(self.sum) / n if n else math.nan


class DiagnosticSession:
    """One diagnostic session at a time, as a pure state machine.

    Parameters
    ----------
    config
        Timing, limits and excitation.
    backend
        Creates the accumulator and decides (``companion.diagnosis``).

    Notes
    -----
    Every public method takes the companion's monotonic time (a report's
    ``received_s`` for :meth:`handle`) and returns the actions to execute in
    order. The session never raises on bad telemetry; a :class:`ConfigError`
    only comes from invalid configuration at construction.
    """

    def __init__(self, config: SessionConfig, backend: DiagnosisBackend) -> None:
        self.config = config
        self._backend = backend
        self.monitor = VehicleMonitor(config.n_rotors, config.gate)
        self._stack: Stack = GENERIC
        self._stack_params: dict[str, float] = {}
        self._set_state(SessionState.IDLE)
        self._result: DiagnosisResult | None = None
        self._metadata: SessionMetadata | None = None
        self._features: object | None = None
        self._reset_run(0.0, TriggerSource.CLI, None, config.gate_timeout_s)

    def _reset_run(
        self, now_s: float, trigger: TriggerSource, baseline: object | None, gate_timeout_s: float
    ) -> None:
        self._trigger = trigger
        self._pinned_hz: float | None = None
        self._gated = True
        self._baseline = baseline
        self._gate_timeout_s = gate_timeout_s
        self._started_local_s = now_s
        self._started_vehicle_s: float | None = None
        self._state_entered_s = now_s
        self._acc: Accumulator | None = None
        self._may_own_mode = False
        self._mode_requested_s = now_s
        self._mode_requested_v: float | None = None
        self._accepted_s: float | None = None
        self._diag_confirmed = False
        self._restore_requested_s: float | None = None
        self._restore_confirmed: bool | None = None
        self._pending: DiagnosisResult | None = None
        self._exit_ready = False
        self._exc_start_v: float | None = None
        self._meas_start_v: float | None = None
        self._meas_end_v: float | None = None
        self._exc_stop_v: float | None = None
        self._pos_ref: tuple[float, float, float] | None = None
        self._last_send_v: float | None = None
        self._send_due_local: float | None = None
        self._last_send_local: float | None = None
        self._offsets_sent = 0
        self._offsets_skipped = 0
        self._esc_samples = 0
        self._act_samples = 0
        self._voltage = _Means(1)
        self._temperature = _Means(self.config.n_rotors)
        # The barometer over the whole session: (pressure [Pa], temperature [degC]);
        # the altitude AMSL [m] for the density without a barometer.
        self._air = _Means(2)
        self._altitude = _Means(1)
        # Offboard stacks (ardupilot, px4): hold point, heading and mode to restore.
        self._hold: tuple[float, float, float] | None = None
        self._heading_ref: float | None = None
        self._restore_to = CUSTOM_MODE_POSHOLD
        self._prestream_until_v: float | None = None
        self._mode_request_sent = not self._stack.offboard
        self._mode_retry_at_v: float | None = None
        self._mode_attempts = 0
        self._yaw_plan: YawRatePlan | None = None
        self._yaw_amp = 0.0
        self._amp_est: NullSpaceAmplitude | None = None
        self._next_amp_update_v = math.inf
        self._amp_measured: list[float] = []
        self._esc_rates: tuple[float, ...] = ()
        # The gate's plan from the measured ESC rates; None: the configured excitation.
        self._plan: ExcitationPlan | None = None
        self._excitation = self.config.excitation
        self._max_h = math.nan
        self._max_v = math.nan
        self._max_yaw = math.nan
        self._arrival_stamps: array[float] = array("d")

    # --- read-only view ---------------------------------------------------------------------

    @property
    def state(self) -> SessionState:
        """Current state."""
        return self._state

    @property
    def active(self) -> bool:
        """A session is running (a ground-station start is TEMPORARILY_REJECTED)."""
        return self._state.active

    @property
    def result(self) -> DiagnosisResult | None:
        """The last finished or aborted session's result."""
        return self._result

    @property
    def metadata(self) -> SessionMetadata | None:
        """The last finished or aborted session's metadata."""
        return self._metadata

    @property
    def features(self) -> object | None:
        """The last completed measurement's SessionFeatures (None if aborted)."""
        return self._features

    def gate(self, now_s: float) -> GateStatus:
        """The steady-hover gate now (also for triggers and progress display)."""
        return self.monitor.gate(now_s)

    @property
    def stack(self) -> Stack:
        """The autopilot stack sessions are run for."""
        return self._stack

    def set_stack(self, stack: Stack, params: dict[str, float] | None = None) -> None:
        """Run sessions for ``stack`` (set once the vehicle is known; idle only).

        Parameters
        ----------
        stack
            The vehicle's stack: its hold modes gate a session, its excite mode
            runs it (DIAG_HOVER offsets on generic, a yaw-rate setpoint in
            GUIDED / OFFBOARD on ardupilot / px4).
        params
            The vehicle's parameters that bound the excitation
            (:data:`companion.offboard.ARDUPILOT_PARAMS`, ``PX4_PARAMS``).

        Raises
        ------
        RuntimeError
            While a session runs: a session never changes stack midway.
        """
        if self._state.active:
            raise RuntimeError("cannot change the autopilot stack while a session runs")
        self._stack = stack
        self._stack_params = dict(params or {})
        self.monitor.stack = stack

    def next_deadline_s(self, now_s: float) -> float | None:
        """Local time by which the session wants its next :meth:`tick`.

        During the excitation this keeps SendOffsets at ``offset_rate_hz`` of
        vehicle time whatever the vehicle's clock rate (at ``--speedup 10``
        ten times more often in local time); otherwise 50 ms while active,
        None when idle.
        """
        if self._state in _EXCITING or self._streams_setpoints():
            due = self._send_due_local
            if due is None or due > now_s or self._last_send_local is None:
                return now_s if due is None else due
            # Behind the grid (catching up): not sooner than the send headroom after
            # the last send, so a late loop neither spins nor sends twice.
            return max(due, self._last_send_local + 0.5 * self._send_period_local())
        if self._state.active:
            return now_s + 0.05
        return None

    # --- operator ---------------------------------------------------------------------------

    def start(
        self,
        now_s: float,
        *,
        trigger: TriggerSource = TriggerSource.CLI,
        baseline: object | None = None,
        gate_timeout_s: float | None = None,
        require_gate: bool = True,
        frequency_hz: float | None = None,
    ) -> list[Action]:
        """Begin a session (IDLE/FINISHED/ABORTED -> WAITING_FOR_HOVER).

        Parameters
        ----------
        now_s
            Local time.
        trigger
            Who asked (kept in the metadata).
        baseline
            The vehicle's baseline for :meth:`DiagnosisBackend.decide`, or None.
        gate_timeout_s
            Override of ``SessionConfig.gate_timeout_s`` (``diagnose --timeout``).
        require_gate
            False asks for DIAG_HOVER as soon as the vehicle's heartbeat is
            seen and lets the *vehicle* judge (it refuses unless armed,
            airborne and in steady POSHOLD, and says why): for tests of that
            refusal and for experts. The session's own excursion and loss
            checks still apply once DIAG_HOVER is accepted.
        frequency_hz
            Excite at this frequency or not at all [Hz], instead of planning it
            from the ESC rates (or taking the baseline's): the later sessions of
            a calibration take the first one's, so that they make one baseline.

        Returns no actions when a session is already running (the caller
        decides how to answer, see :mod:`companion.trigger`).
        """
        if self._state.active:
            return []
        timeout = self.config.gate_timeout_s if gate_timeout_s is None else gate_timeout_s
        self._reset_run(now_s, trigger, baseline, timeout)
        self._pinned_hz = frequency_hz
        self._gated = require_gate
        self._started_vehicle_s = self.monitor.clock.now(now_s)
        self.monitor.rebooted = False
        actions: list[Action] = []
        self._go(SessionState.WAITING_FOR_HOVER, now_s, f"started ({trigger.value})", actions)
        self._check_gate(now_s, actions)
        return actions

    def cancel(self, now_s: float, reason: str = "cancelled by operator") -> list[Action]:
        """Operator cancel: an abort with ``reason`` (no-op when idle)."""
        actions: list[Action] = []
        # RESTORING and ABORTING are already leaving the vehicle safe.
        if self._state.active and self._state not in (
            SessionState.ABORTING,
            SessionState.RESTORING,
        ):
            self._abort(now_s, reason, actions)
        return actions

    def shutdown(self, now_s: float, reason: str = "service stopping") -> list[Action]:
        """Actions that leave the vehicle safe now (SIGTERM, exceptions).

        Ends any running session at once (no waiting for confirmations):
        zero offsets, StopOffsets, POSHOLD if the session may own the mode,
        and its Report. Safe, and idempotent, from every state.
        """
        actions: list[Action] = []
        st = self._state
        if not st.active:
            return actions
        if st is SessionState.RESTORING:
            # Re-request: the adapter may have given up retrying the first one.
            self._leave_mode(now_s, actions, force=True)
            self._finish(now_s, self._pending or self._decide(), actions)
        elif st is SessionState.ABORTING:
            self._leave_mode(now_s, actions, force=True)
            self._end_abort(now_s, actions)
        else:
            self._abort(now_s, reason, actions)
            if self._state is SessionState.ABORTING:
                self._end_abort(now_s, actions)
        return actions

    # --- events -----------------------------------------------------------------------------

    def handle(self, report: TelemetryReport) -> list[Action]:
        """Take one telemetry report (``report.received_s`` is now)."""
        mon = self.monitor
        mon.update(report)
        actions: list[Action] = []
        if not self._active:
            return actions
        st = self._state
        exciting = self._exciting
        # Ungated, the vehicle alone judges its state until it accepts DIAG_HOVER.
        in_diag = self._in_diag and (self._gated or exciting)
        now_s = report.received_s
        if in_diag and mon.rebooted:
            self._abort(now_s, "vehicle rebooted", actions)
            return actions
        if isinstance(report, EscReport):
            if exciting:
                self._feed_esc(report)
        elif isinstance(report, ActuatorReport):
            if exciting and self._amp_est is not None:
                self._amp_est.add(report.time_s, report.command)
            if exciting and self._in_measure(report.time_s):
                assert self._acc is not None
                self._acc.add_actuator(report.time_s, report.command)
                self._act_samples += 1
        elif isinstance(report, AirDataReport):
            self._air.add((report.pressure_pa, report.temperature_c))
        elif isinstance(report, GlobalPositionReport):
            self._altitude.add((report.altitude_amsl_m,))
        elif isinstance(report, EscInfoReport):
            if exciting:
                assert self._acc is not None
                self._acc.add_temperature(report.time_s, report.temperature_c)
                self._temperature.add(report.temperature_c)
        elif isinstance(report, HeartbeatReport):
            self._on_heartbeat(report, actions)
        elif isinstance(report, StatusTextReport):
            if not report.text.startswith("RH: "):  # ours, routed back by the autopilot
                # What the vehicle says during a session (why it left a mode, why it
                # refused one) goes in the log beside the session's own transitions:
                # an abort for a foreign mode change names only the mode.
                _log.info("vehicle says (severity %d): %s", report.severity, report.text)
        elif isinstance(report, ExtendedStateReport):
            if in_diag and report.landed_state != MAV_LANDED_STATE_IN_AIR:
                what = _LANDED_NAMES.get(report.landed_state, "not airborne")
                if report.landed_state in (1, 4):
                    # Landing or landed: never pull a landing vehicle back into POSHOLD;
                    # it leaves DIAG_HOVER by itself once the offsets stop.
                    self._may_own_mode = False
                self._abort(now_s, f"vehicle {what}", actions)
            elif st is SessionState.WAITING_FOR_HOVER:
                self._check_gate(now_s, actions)
        elif isinstance(report, AttitudeReport):
            if in_diag:
                tilt = tilt_rad(report)
                lim = self.config.limits.max_tilt_rad
                if tilt > lim:
                    self._abort(
                        now_s,
                        f"attitude excursion: tilt {math.degrees(tilt):.1f} deg > "
                        f"{math.degrees(lim):.1f} deg",
                        actions,
                    )
                elif self._heading_ref is not None and math.isfinite(report.yaw_rad):
                    self._check_heading(report, actions)
        elif isinstance(report, PositionReport) and in_diag:
            self._check_position(report, actions)
        return actions

    def mode_outcome(self, now_s: float, outcome: ModeOutcome) -> list[Action]:
        """The adapter's outcome of a :class:`RequestMode` it executed."""
        actions: list[Action] = []
        st = self._state
        excite = self._stack.excite_mode
        if st is SessionState.REQUESTING_MODE and outcome.custom_mode == excite:
            if outcome.status is ModeRequestStatus.ACCEPTED:
                self._begin_excitation(now_s, actions)
            elif self._retry_mode_request(now_s, outcome):
                pass  # asked again from tick, the hold setpoints streaming meanwhile
            elif outcome.status is ModeRequestStatus.DENIED:
                # Refused: the mode never changed, nothing to restore.
                self._may_own_mode = False
                self._finish(now_s, DiagnosisResult.inconclusive(self._refusal(outcome)), actions)
            else:
                self._restore(
                    now_s,
                    DiagnosisResult.inconclusive(
                        f"vehicle did not answer the {self._mode_name(excite)} request"
                    ),
                    actions,
                )
        elif (
            st in (SessionState.RESTORING, SessionState.ABORTING)
            and outcome.custom_mode == self._restore_to
        ):
            self._restore_confirmed = outcome.status is ModeRequestStatus.ACCEPTED
            self._complete_exit(now_s, actions)
        return actions

    def tick(self, now_s: float) -> list[Action]:
        """Timer tick: timeouts, vehicle-time transitions and offsets."""
        actions: list[Action] = []
        st = self._state
        if not st.active:
            return actions
        mon = self.monitor
        cfg = self.config
        if st is SessionState.WAITING_FOR_HOVER:
            self._check_gate(now_s, actions)
            if (
                self._state is SessionState.WAITING_FOR_HOVER
                and now_s - self._started_local_s > self._gate_timeout_s
            ):
                gate = mon.gate(now_s)
                if not self._gated:
                    why = (
                        f"no {self._hold_missing(now_s)} to hold within {self._gate_timeout_s:g} s"
                    )
                else:
                    why = f"vehicle not in steady hover within {self._gate_timeout_s:g} s: "
                    why += gate.reason
                self._finish(
                    now_s,
                    DiagnosisResult.inconclusive(why, details={"missing": list(gate.missing)}),
                    actions,
                )
            return actions
        if st in (SessionState.RESTORING, SessionState.ABORTING):
            if self._streams_setpoints():
                self._hold_setpoint(now_s, actions)
            if st is SessionState.RESTORING and self._pending is None:
                self._pending = self._decide()
            if self._exit_ready:
                self._complete_exit(now_s, actions)
            elif now_s - self._state_entered_s > cfg.restore_timeout_s:
                self._restore_confirmed = False
                self._complete_exit(now_s, actions)
            return actions
        # REQUESTING_MODE, RAMP_IN, MEASURING, RAMP_OUT: watch for losses.
        problem = self._loss(now_s)
        if problem is not None:
            self._abort(now_s, problem, actions)
            return actions
        if st is SessionState.REQUESTING_MODE and self._stack.offboard:
            self._offboard_request_tick(now_s, actions)
            return actions
        if st is SessionState.REQUESTING_MODE:
            if now_s - self._mode_requested_s > cfg.mode_request_timeout_s:
                self._restore(
                    now_s,
                    DiagnosisResult.inconclusive("vehicle did not answer the DIAG_HOVER request"),
                    actions,
                )
                return actions
            # Zero offsets keep the vehicle's 1 s companion-liveness timer fed while the
            # switch stays unconfirmed: with the ACK and the next heartbeat both lost on
            # a bad radio, the vehicle would otherwise time out of DIAG_HOVER before the
            # first excitation offset (seen: 4 of 30 sessions at 20 % loss). Not before
            # 0.2 s of vehicle time: an answered request never sees one.
            v_now = mon.clock.now(now_s)
            v_req = self._mode_requested_v
            if v_now is not None and v_req is not None and v_now - v_req >= 0.2:
                zeros = tuple(0.0 for _ in range(cfg.n_rotors))
                actions.append(SendOffsets(zeros, v_now))
            return actions
        assert self._accepted_s is not None
        if not self._diag_confirmed and now_s - self._accepted_s > cfg.mode_confirm_timeout_s:
            self._abort(
                now_s, f"vehicle did not enter {self._mode_name(self._stack.excite_mode)}", actions
            )
            return actions
        v_now = mon.clock.now(now_s)
        if v_now is None:  # cannot happen after the gate; stay safe anyway
            self._abort(now_s, "no vehicle time", actions)
            return actions
        assert self._meas_start_v is not None and self._meas_end_v is not None
        assert self._exc_stop_v is not None
        if self._state is SessionState.RAMP_IN and v_now >= self._meas_start_v:
            self._go(SessionState.MEASURING, now_s, None, actions)
        if self._state is SessionState.MEASURING and v_now >= self._meas_end_v:
            self._go(SessionState.RAMP_OUT, now_s, None, actions)
        if self._state is SessionState.RAMP_OUT and v_now >= self._exc_stop_v:
            self._restore(now_s, None, actions)
            return actions
        if self._amp_est is not None and v_now >= self._next_amp_update_v:
            self._amplitude_step(v_now)
        self._maybe_send(now_s, v_now, actions)
        return actions

    # --- internals --------------------------------------------------------------------------

    def _go(
        self, new: SessionState, now_s: float, reason: str | None, actions: list[Action]
    ) -> None:
        actions.append(StateChanged(self._state, new, reason))
        self._set_state(new)
        self._state_entered_s = now_s

    def _set_state(self, new: SessionState) -> None:
        # Cached flags: enum hashing in set lookups is slow on the per-report path.
        self._state = new
        self._active = new.active
        self._exciting = new in _EXCITING
        self._in_diag = new in _IN_DIAG

    def _check_gate(self, now_s: float, actions: list[Action]) -> None:
        if self._state is not SessionState.WAITING_FOR_HOVER:
            return
        mon = self.monitor
        if not self._gated:
            if not mon.heartbeat_fresh(now_s):
                return
            if self._stack.offboard and self._hold_missing(now_s):
                # The hold point needs a position, a heading and vehicle time. A session
                # starts as the service starts reading the link, whose first report may
                # well be the heartbeat (seen on a loaded machine against PX4 SITL: the
                # session then gave up, "no position, attitude or heartbeat to hold",
                # before the position arrived): wait for them, within the gate timeout.
                return
            reason = "gate skipped: the vehicle decides"
        else:
            gate = mon.gate(now_s)
            if self._stack.offboard:
                refusal = self._telemetry_refusal(now_s, gate)
                if refusal is not None:
                    self._finish(now_s, DiagnosisResult.inconclusive(refusal), actions)
                    return
            if not gate.ok:
                return
            self._esc_rates = mon.esc_rate_hz()
            if any(math.isnan(r) for r in self._esc_rates):
                return  # rates not measured yet: a moment more of telemetry
            slow = self._plan_excitation(self._esc_rates)
            if slow is not None:
                self._finish(now_s, DiagnosisResult.inconclusive(slow), actions)
                return
            reason = "steady hover"
            if self._plan is not None and self._excitation is not self.config.excitation:
                reason += f"; excitation at {self._excitation.frequency_hz:.2g} Hz"
                reason += f" for ESC telemetry at {self._plan.slowest_rate_hz:.3g} Hz"
        if self._stack.offboard:
            self._begin_offboard_request(now_s, reason, actions)
            return
        self._go(SessionState.REQUESTING_MODE, now_s, reason, actions)
        self._may_own_mode = True
        self._mode_requested_s = now_s
        self._mode_requested_v = mon.clock.now(now_s)
        actions.append(RequestMode(CUSTOM_MODE_DIAG_HOVER))

    # --- offboard stacks (ardupilot, px4) ------------------------------------------------------

    def _mode_name(self, custom_mode: int | None) -> str:
        return self._stack.mode_name(custom_mode)

    def _rate_hint(self) -> str:
        if self._stack.name == "ardupilot":
            return "raise SERVO_BLH_TRATE (BLHeli telemetry rate per ESC, default 10 Hz)"
        if self._stack.name == "px4":
            return "raise the ESC telemetry rate (ESC_STATUS stream and the ESC driver's rate)"
        return "raise SIM_ESC_RATE"

    def _plan_excitation(self, rates_hz: Sequence[float]) -> str | None:
        """Plan the excitation for the measured per-ESC rates; why not, or None.

        Without a baseline the band is ``[min_excitation_freq_hz, frequency_hz]``
        and the configured frequency is preferred; a baseline pins the
        frequency it was made at (its statistics hold only there).
        """
        cfg = self.config
        f_cfg = cfg.excitation.frequency_hz
        raw = self._pinned_hz
        if raw is None:
            raw = getattr(self._baseline, "excitation_freq_hz", None)
        f_base = float(raw) if isinstance(raw, float) and math.isfinite(raw) and raw > 0 else None
        pinned = f_base is not None
        band = (f_base, f_base) if f_base is not None else (cfg.min_excitation_freq_hz, f_cfg)
        plan = self._backend.plan(
            rates_hz, band, preferred_hz=band[1] if pinned else f_cfg, measure_s=cfg.measure_s
        )
        if isinstance(plan, PlanRefusal):
            what = plan.reason
            if pinned and self._pinned_hz is not None:
                what += f" (this calibration excites at {f_base:.3g} Hz)"
            elif pinned:
                what += f" (the baseline was made at {f_base:.3g} Hz; recalibrate at this rate)"
            return f"{what}; {self._rate_hint()}"
        self._plan = plan
        if not math.isclose(plan.frequency_hz, f_cfg, rel_tol=1e-9):
            self._excitation = replace(cfg.excitation, frequency_hz=plan.frequency_hz)
        return None

    def _telemetry_refusal(self, now_s: float, gate: GateStatus) -> str | None:
        """A prompt, reasoned refusal when only ESC telemetry stands in the way.

        On a real vehicle missing or zero-rpm ESC telemetry is a setup matter
        (no ESC telemetry wired, rpm not reported), not a passing state:
        waiting out the gate timeout would only delay the same answer.
        """
        if now_s - self._started_local_s < self.config.offboard.rate_probe_s:
            return None
        blocking = gate.blocking
        esc = [b for b in blocking if b.startswith(("ESC", "no ESC"))]
        if not esc or len(esc) != len(blocking):
            return None
        what = "; ".join(esc)
        if any(b.endswith("0 rpm") for b in esc):
            hint = "the ESCs report no speed: enable rpm telemetry (bidirectional DShot or ESC"
            hint += " serial telemetry)"
        elif self._stack.name == "ardupilot":
            hint = "enable ESC telemetry (BLHeli/AM32 telemetry with SERVO_BLH_MASK, or DroneCAN"
            hint += " ESCs) and stream ESC_TELEMETRY_1_TO_4 to this link"
        else:
            hint = "enable ESC telemetry (PX4 publishes ESC_STATUS only from ESCs that report it)"
        return f"cannot diagnose: {what}; {hint}"

    def _hold_missing(self, now_s: float) -> str:
        """What an offboard hold point still lacks ("" when nothing): a readable list."""
        mon = self.monitor
        missing = [
            name
            for name, value in (
                ("position", mon.position),
                ("attitude", mon.attitude),
                ("heartbeat", mon.heartbeat),
                ("vehicle time", mon.clock.now(now_s)),
            )
            if value is None
        ]
        return ", ".join(missing)

    def _begin_offboard_request(self, now_s: float, reason: str, actions: list[Action]) -> None:
        mon = self.monitor
        pos, att, hb = mon.position, mon.attitude, mon.heartbeat
        v_now = mon.clock.now(now_s)
        if pos is None or att is None or hb is None or v_now is None:
            self._finish(
                now_s,
                DiagnosisResult.inconclusive("no position, attitude or heartbeat to hold"),
                actions,
            )
            return
        self._hold = (pos.x_m, pos.y_m, pos.z_m)
        self._heading_ref = att.yaw_rad if math.isfinite(att.yaw_rad) else None
        if hb.custom_mode in self._stack.hold_modes:
            self._restore_to = hb.custom_mode
        else:
            # Ungated from a non-hold mode: come back to the stack's position hold.
            self._restore_to = min(self._stack.hold_modes)
        self._prestream_until_v = v_now + self.config.offboard.prestream_s
        self._mode_request_sent = False
        self._go(SessionState.REQUESTING_MODE, now_s, reason, actions)
        self._may_own_mode = True
        self._hold_setpoint(now_s, actions)

    def _streams_setpoints(self) -> bool:
        """Hold-point setpoints go out now (offboard stacks, outside the excitation)."""
        if self._hold is None or not self._stack.offboard:
            return False
        st = self._state
        if st is SessionState.REQUESTING_MODE:
            return True
        return st in (SessionState.RESTORING, SessionState.ABORTING) and self._may_own_mode

    def _hold_setpoint(self, now_s: float, actions: list[Action]) -> None:
        """The hold point with zero yaw rate, on the setpoint grid."""
        due = self._send_due_local
        if due is not None and now_s < due:
            return
        hold = self._hold
        assert hold is not None
        v_now = self.monitor.clock.now(now_s) or 0.0
        actions.append(SendSetpoint(hold[0], hold[1], hold[2], 0.0, v_now))
        self._advance_send_grid(now_s)

    def _offboard_request_tick(self, now_s: float, actions: list[Action]) -> None:
        cfg = self.config
        self._hold_setpoint(now_s, actions)
        v_now = self.monitor.clock.now(now_s)
        if not self._mode_request_sent:
            assert self._prestream_until_v is not None
            if v_now is not None and v_now >= self._prestream_until_v:
                self._mode_request_sent = True
                self._mode_requested_s = now_s
                self._mode_requested_v = v_now
                self._mode_attempts = 1
                actions.append(RequestMode(self._stack.excite_mode))
            return
        retry_at = self._mode_retry_at_v
        if retry_at is not None and v_now is not None and v_now >= retry_at:
            self._mode_retry_at_v = None
            self._mode_attempts += 1
            actions.append(RequestMode(self._stack.excite_mode))
        if now_s - self._mode_requested_s > cfg.mode_request_timeout_s:
            self._restore(
                now_s,
                DiagnosisResult.inconclusive(
                    f"vehicle did not answer the {self._mode_name(self._stack.excite_mode)} request"
                ),
                actions,
            )

    def _retry_mode_request(self, now_s: float, outcome: ModeOutcome) -> bool:
        """Schedule another request after a TEMPORARILY_REJECTED offboard switch; False
        when it is not one, or the request's time (mode_request_timeout_s) is up."""
        if not (
            outcome.status is ModeRequestStatus.DENIED
            and outcome.temporary
            and self._stack.offboard
            and self._mode_request_sent
        ):
            return False
        v_now = self.monitor.clock.now(now_s)
        left_s = self.config.mode_request_timeout_s - (now_s - self._mode_requested_s)
        if v_now is None or left_s <= _MODE_RETRY_S:
            return False
        self._mode_retry_at_v = v_now + _MODE_RETRY_S
        _log.info(
            "%s temporarily rejected (attempt %d%s): asking again in %.1f s, hold setpoints "
            "streaming",
            self._mode_name(outcome.custom_mode),
            self._mode_attempts,
            f": {outcome.reason}" if outcome.reason else "",
            _MODE_RETRY_S,
        )
        return True

    def _amplitude_step(self, v_now: float) -> None:
        """Once a second: measure the null-space amplitude; adjust the yaw rate while settling."""
        est, plan = self._amp_est, self._yaw_plan
        assert est is not None and plan is not None
        self._next_amp_update_v = v_now + 1.0
        measured = est.amplitude()
        if self._state is SessionState.RAMP_IN:
            self._yaw_amp = next_yaw_rate_amplitude(
                self._yaw_amp, measured, self.config.excitation.amplitude, plan.cap_rad_s
            )
        elif self._state is SessionState.MEASURING and math.isfinite(measured):
            self._amp_measured.append(measured)

    def _heading_hold(self) -> float:
        """A slow yaw-rate correction back to the hold heading [rad/s].

        With the yaw angle ignored, the stack integrates our yaw rate into its
        heading target: late or lost setpoints (a loaded companion, a lossy
        link) leave a non-zero mean that walks the heading away. A proportional
        term with a 2 s time constant (``HEADING_GAIN_1_S``) pulls it back; at the
        5 Hz excitation it is a few per cent of the sinusoid, and the lock-in's
        reference is the applied outputs anyway. Bounded to half the yaw-rate cap.
        """
        att, ref, plan = self.monitor.attitude, self._heading_ref, self._yaw_plan
        if att is None or ref is None or plan is None or not math.isfinite(att.yaw_rad):
            return 0.0
        corr = -HEADING_GAIN_1_S * yaw_error_rad(att.yaw_rad, ref)
        lim = 0.5 * plan.cap_rad_s
        return max(-lim, min(lim, corr))

    def _check_heading(self, att: AttitudeReport, actions: list[Action]) -> None:
        ref = self._heading_ref
        assert ref is not None
        err = abs(yaw_error_rad(att.yaw_rad, ref))
        if self._exciting:
            self._max_yaw = err if math.isnan(self._max_yaw) else max(self._max_yaw, err)
        lim = self.config.offboard.max_yaw_excursion_rad
        if err > lim:
            self._abort(
                att.received_s,
                f"yaw excursion: {math.degrees(err):.1f} deg > {math.degrees(lim):.1f} deg",
                actions,
            )

    def _refusal(self, outcome: ModeOutcome) -> str:
        reason = outcome.reason
        if not reason:
            st = self.monitor.last_statustext
            # The vehicle explains refusals in a STATUSTEXT next to the ACK.
            if st is not None and st.received_s >= self._mode_requested_s - 0.5:
                reason = st.text
        name = self._mode_name(self._stack.excite_mode)
        tries = f" ({self._mode_attempts} requests)" if self._mode_attempts > 1 else ""
        return f"{name} refused by the vehicle{tries}: {reason or 'no reason given'}"

    def _begin_excitation(self, now_s: float, actions: list[Action]) -> None:
        mon = self.monitor
        v_now = mon.clock.now(now_s)
        if v_now is None:
            self._abort(now_s, "no vehicle time", actions)
            return
        cfg = self.config
        stack = self._stack
        self._accepted_s = now_s
        hb = mon.heartbeat
        self._diag_confirmed = (
            hb is not None
            and hb.custom_mode == stack.excite_mode
            and hb.received_s >= self._mode_requested_s
        )
        self._exc_start_v = v_now
        meas_start = v_now + cfg.excitation.ramp_s
        if stack.offboard:
            exc = self._excitation
            self._yaw_plan = plan_yaw_rate(
                stack, self._stack_params, exc.frequency_hz, cfg.offboard.max_yaw_rate_rad_s
            )
            self._yaw_amp = min(cfg.offboard.initial_yaw_rate_rad_s, self._yaw_plan.cap_rad_s)
            self._amp_est = NullSpaceAmplitude(exc.pattern, exc.frequency_hz)
            self._next_amp_update_v = v_now + exc.ramp_s + 1.0
            meas_start += cfg.offboard.settle_s
        if cfg.measure_align_s > 0:
            meas_start = math.ceil(meas_start / cfg.measure_align_s) * cfg.measure_align_s
        self._meas_start_v = meas_start
        self._meas_end_v = meas_start + cfg.measure_s
        self._exc_stop_v = self._meas_end_v + cfg.excitation.ramp_s
        pos = mon.position
        if self._hold is not None:
            self._pos_ref = self._hold
        else:
            self._pos_ref = None if pos is None else (pos.x_m, pos.y_m, pos.z_m)
        self._acc = self._backend.new_accumulator(self._plan)
        self._go(
            SessionState.RAMP_IN, now_s, f"{self._mode_name(stack.excite_mode)} accepted", actions
        )
        self._maybe_send(now_s, v_now, actions)

    def _in_measure(self, time_s: float) -> bool:
        lo, hi = self._meas_start_v, self._meas_end_v
        return lo is not None and hi is not None and lo <= time_s <= hi

    def _feed_esc(self, report: EscReport) -> None:
        if not self._in_measure(report.time_s):
            return
        assert self._acc is not None
        if report.source.startswith("ESC_TELEMETRY") and len(self._arrival_stamps) < 100_000:
            self._arrival_stamps.append(report.time_s)
        rpm, volt, cur = report.rpm, report.voltage_v, report.current_a
        # Round-robin ESCs repeat a value until their next refresh: feed each ESC's
        # fresh samples only (a repeat at a new time would smear the lock-in's phase).
        fresh = self.monitor.last_fresh
        if not any(fresh):
            return
        if not all(fresh):
            nan = math.nan
            rpm = tuple(v if f else nan for v, f in zip(rpm, fresh, strict=False))
            volt = tuple(v if f else nan for v, f in zip(volt, fresh, strict=False))
            cur = tuple(v if f else nan for v, f in zip(cur, fresh, strict=False))
        self._acc.add_esc(report.time_s, rpm, volt, cur)
        self._esc_samples += 1
        vals = [v for v in report.voltage_v if math.isfinite(v) and v > 0]
        if vals:
            self._voltage.add((sum(vals) / len(vals),))

    def _maybe_send(self, now_s: float, v_now: float, actions: list[Action]) -> None:
        last = self._last_send_v
        # Under half a period of headroom: a tick that comes a little early still
        # sends, and so does one at next_deadline_s's catch-up spacing.
        if last is not None and v_now - last < 0.45 / self.config.offset_rate_hz:
            return
        assert self._exc_start_v is not None and self._exc_stop_v is not None
        exc = self._excitation
        if self._hold is not None:
            start, stop = self._exc_start_v, self._exc_stop_v
            gain = min(ramp_gain(v_now - start, exc.ramp_s), ramp_gain(stop - v_now, exc.ramp_s))
            phase = 2.0 * math.pi * exc.frequency_hz * (v_now - start)
            rate = self._yaw_amp * max(0.0, gain) * math.sin(phase) + self._heading_hold()
            x, y, z = self._hold
            actions.append(SendSetpoint(x, y, z, rate, v_now))
        else:
            offsets = excitation_offsets(exc, v_now, self._exc_start_v, self._exc_stop_v)
            actions.append(SendOffsets(offsets, v_now))
        self._last_send_v = v_now
        self._advance_send_grid(now_s)
        self._offsets_sent += 1

    def _advance_send_grid(self, now_s: float) -> None:
        # The next send is due one period after this one was *due*, not after it went
        # out: a tick's wake-up latency must not lower the rate below offset_rate_hz.
        # A wake-up up to _CATCH_UP_PERIODS late leaves the grid in the past, and the
        # missed sends are made up at half-period spacing (next_deadline_s); a longer
        # stall starts a new grid instead of a burst.
        period_local = self._send_period_local()
        due = self._send_due_local
        if due is not None and now_s - due >= _CATCH_UP_PERIODS * period_local:
            # Our own loop stalled (a starved machine): the sends it missed are skipped,
            # not burst, and said so. The interval is in the session's local clock.
            skipped = int((now_s - due) / period_local)
            self._offsets_skipped += skipped
            _log.warning(
                "offset stream stalled from %.4f to %.4f s (local clock): %d send(s) skipped",
                due,
                now_s,
                skipped,
            )
        if due is None or not 0.0 <= now_s - due < _CATCH_UP_PERIODS * period_local:
            due = now_s  # first send, an early one, or a long stall: new grid
        self._send_due_local = due + period_local
        self._last_send_local = now_s

    def _send_period_local(self) -> float:
        return 1.0 / (self.config.offset_rate_hz * self.monitor.clock.rate)

    def _stop_offsets(self, actions: list[Action]) -> None:
        if self._hold is not None:
            # Zero yaw rate at once: the stack's own input shaping smooths the step,
            # and the vehicle never keeps an excitation we no longer send.
            x, y, z = self._hold
            actions.append(SendSetpoint(x, y, z, 0.0, self._last_send_v or 0.0))
        else:
            zeros = tuple(0.0 for _ in range(self.config.n_rotors))
            actions.append(SendOffsets(zeros, self._last_send_v or 0.0))
        actions.append(StopOffsets())

    def _loss(self, now_s: float) -> str | None:
        mon = self.monitor
        # Nothing at all for the telemetry timeout: blind to excursions, whichever
        # stream one would name (the per-stream checks need other reports to judge).
        if mon.link_silent_s(now_s) > self.config.gate.telemetry_timeout_s:
            return "vehicle link lost"
        if not mon.heartbeat_fresh(now_s):
            return "vehicle heartbeat lost"
        if not self._gated and not self._exciting:
            return None
        esc = mon.esc_problems(now_s, in_session=self._gated)
        if esc and not (not self._gated and esc[0] == "no ESC telemetry"):
            # Ungated on a vehicle that never sent ESC telemetry: the excitation
            # still runs (an interface check); the decision says it had no data.
            return esc[0]
        tel = mon.telemetry_problems(now_s)
        if tel:
            return tel[0]
        return None

    def _on_heartbeat(self, hb: HeartbeatReport, actions: list[Action]) -> None:
        st = self._state
        now_s = hb.received_s
        if st is SessionState.WAITING_FOR_HOVER:
            self._check_gate(now_s, actions)
            return
        excite = self._stack.excite_mode
        if st in (SessionState.RESTORING, SessionState.ABORTING):
            if hb.custom_mode == self._restore_to and (
                self._restore_requested_s is None or now_s >= self._restore_requested_s
            ):
                self._restore_confirmed = True
                self._complete_exit(now_s, actions)
            elif hb.custom_mode != excite:
                # Someone else took the vehicle into another mode: not ours to fight.
                self._may_own_mode = False
                self._restore_confirmed = False
                self._complete_exit(now_s, actions)
            return
        if not self._in_diag:
            return
        mode = hb.custom_mode
        if st is SessionState.REQUESTING_MODE:
            if mode == excite and self._mode_request_sent:
                # The heartbeat is the truth: the switch happened even if its ACK is late.
                self._begin_excitation(now_s, actions)
                self._diag_confirmed = True
            elif not self._gated and not self._stack.offboard:
                pass  # the vehicle answers for its own state
            elif not hb.armed:
                self._abort(now_s, "vehicle disarmed", actions)
            elif mode != self._restore_to:
                self._foreign_mode(now_s, mode, actions)
            return
        if not hb.armed:
            self._abort(now_s, "vehicle disarmed", actions)
            return
        if mode == excite:
            self._diag_confirmed = True
            return
        assert self._accepted_s is not None
        if (
            not self._diag_confirmed
            and mode == self._restore_to
            and now_s - self._accepted_s <= self.config.mode_confirm_grace_s
        ):
            return  # sent before the switch, delivered after the ACK
        self._foreign_mode(now_s, mode, actions)

    def _foreign_mode(self, now_s: float, mode: int, actions: list[Action]) -> None:
        # Generic: POSHOLD is our own way back, still ours to confirm. Offboard stacks:
        # any switch (even to the hold mode we would restore) is the pilot's or a
        # failsafe's, and the companion requests nothing after it.
        if self._stack.offboard or mode != CUSTOM_MODE_POSHOLD:
            self._may_own_mode = False
        self._abort(
            now_s, f"mode changed by another component (to {self._mode_name(mode)})", actions
        )

    def _check_position(self, pos: PositionReport, actions: list[Action]) -> None:
        ref = self._pos_ref
        if ref is None:
            if self._exciting and self.monitor.position is pos:  # a finite fix
                self._pos_ref = (pos.x_m, pos.y_m, pos.z_m)
            return
        lim = self.config.limits
        h = math.hypot(pos.x_m - ref[0], pos.y_m - ref[1])
        v = abs(pos.z_m - ref[2])
        if self._exciting:
            self._max_h = h if math.isnan(self._max_h) else max(self._max_h, h)
            self._max_v = v if math.isnan(self._max_v) else max(self._max_v, v)
        if h > lim.max_horizontal_excursion_m:
            self._abort(
                pos.received_s,
                f"position excursion: {h:.2f} m horizontally"
                f" > {lim.max_horizontal_excursion_m:g} m",
                actions,
            )
        elif v > lim.max_vertical_excursion_m:
            self._abort(
                pos.received_s,
                f"position excursion: {v:.2f} m vertically > {lim.max_vertical_excursion_m:g} m",
                actions,
            )

    def _leave_mode(self, now_s: float, actions: list[Action], *, force: bool = False) -> None:
        """Request the mode to restore if the session may own the mode (see module Notes)."""
        if not self._may_own_mode:
            return
        hb = self.monitor.heartbeat
        back = self._restore_to
        if hb is not None and hb.custom_mode not in (back, self._stack.excite_mode):
            self._may_own_mode = False
            return
        if self._stack.offboard and not self._mode_request_sent:
            # Still streaming ahead of the request: the vehicle never left its mode.
            self._may_own_mode = False
            self._restore_confirmed = True
            return
        if self._restore_requested_s is None or force:
            actions.append(RequestMode(back))
            self._restore_requested_s = now_s

    def _restore(
        self, now_s: float, pending: DiagnosisResult | None, actions: list[Action]
    ) -> None:
        """Leave normally: stop offsets, POSHOLD; decide and finish on later calls.

        ``pending`` None means "decide on the measurement". The decision (tens
        of ms of numpy) is deferred to the next call so that the zero offsets
        and the POSHOLD request returned now are executed without waiting for it.
        """
        if self._exciting:
            self._stop_offsets(actions)
        self._leave_mode(now_s, actions)
        self._go(
            SessionState.RESTORING, now_s, None if pending is None else pending.reason, actions
        )
        self._pending = pending
        # Nothing to confirm: finish on the next tick.
        self._exit_ready = self._restore_requested_s is None

    def _decide(self) -> DiagnosisResult:
        acc = self._acc
        if acc is None:
            return DiagnosisResult.inconclusive("no measurement")
        try:
            self._features = acc.features()
            return self._backend.decide(self._features, self._baseline, self._plan)
        except Exception as exc:
            # A numeric bug must not leave the session (and the vehicle) hanging.
            return DiagnosisResult.inconclusive(
                f"diagnosis failed: {type(exc).__name__}: {exc}",
                details={"error": repr(exc)},
            )

    def _abort(self, now_s: float, reason: str, actions: list[Action]) -> None:
        aborted_in = self._state
        if self._in_diag:
            self._stop_offsets(actions)
        self._features = None
        self._go(SessionState.ABORTING, now_s, reason, actions)
        self._pending = DiagnosisResult(
            verdict=Verdict.ABORTED, reason=reason, details={"aborted_in": aborted_in.value}
        )
        self._leave_mode(now_s, actions)
        if self._restore_requested_s is None:
            self._end_abort(now_s, actions)
        else:
            # POSHOLD may already show (a foreign switch to POSHOLD, an early beat).
            hb = self.monitor.heartbeat
            if (
                hb is not None
                and hb.custom_mode == self._restore_to
                and hb.received_s >= self._restore_requested_s
            ):
                self._restore_confirmed = True
                self._end_abort(now_s, actions)

    def _end_abort(self, now_s: float, actions: list[Action]) -> None:
        pending = self._pending
        assert pending is not None
        self._go(SessionState.ABORTED, now_s, pending.reason, actions)
        self._emit_report(now_s, pending, actions)

    def _complete_exit(self, now_s: float, actions: list[Action]) -> None:
        if self._state is SessionState.ABORTING:
            self._end_abort(now_s, actions)
        elif self._state is SessionState.RESTORING:
            self._finish(now_s, self._pending or self._decide(), actions)

    def _finish(self, now_s: float, result: DiagnosisResult, actions: list[Action]) -> None:
        self._go(SessionState.FINISHED, now_s, result.verdict.label, actions)
        self._emit_report(now_s, result, actions)

    def _achieved_amplitude(self) -> float:
        vals = sorted(self._amp_measured)
        return vals[len(vals) // 2] if vals else math.nan

    def _bound_by(self) -> str:
        """What kept the excitation below its target (empty when it reached it)."""
        plan = self._yaw_plan
        achieved = self._achieved_amplitude()
        target = self.config.excitation.amplitude
        if plan is None or not math.isfinite(achieved) or achieved >= 0.9 * target:
            return ""
        if self._yaw_amp >= 0.999 * plan.cap_rad_s:
            return plan.bound_by
        return "the amplitude loop had not converged"

    def _emit_report(self, now_s: float, result: DiagnosisResult, actions: list[Action]) -> None:
        if result.verdict is Verdict.ABORTED or self._acc is None:
            self._features = None
        temps = self._temperature.per_channel()
        if all(math.isnan(t) for t in temps) and self.monitor.temperature_c is not None:
            temps = tuple(self.monitor.temperature_c[: self.config.n_rotors])
        pressure_pa, air_temp_c = self._air.per_channel()
        altitude_m = self._altitude.overall()
        air = session_air_density_kg_m3(
            pressure_pa, air_temp_c, altitude_m if math.isfinite(altitude_m) else None
        )
        meta = SessionMetadata(
            trigger=self._trigger,
            started_local_s=self._started_local_s,
            finished_local_s=now_s,
            started_vehicle_s=self._started_vehicle_s,
            finished_vehicle_s=self.monitor.clock.now(now_s),
            excitation_start_vehicle_s=self._exc_start_v,
            measure_start_vehicle_s=self._meas_start_v,
            measure_end_vehicle_s=self._meas_end_v,
            bus_voltage_mean_v=self._voltage.overall(),
            temperature_mean_c=temps,
            esc_samples=self._esc_samples,
            actuator_samples=self._act_samples,
            offsets_sent=self._offsets_sent,
            offsets_skipped=self._offsets_skipped,
            restore_confirmed=self._restore_confirmed,
            final_state=self._state,
            autopilot=self._stack.name,
            excitation_amplitude=self._achieved_amplitude(),
            yaw_rate_amplitude_rad_s=self._yaw_amp if self._amp_est is not None else math.nan,
            excitation_bound_by=self._bound_by(),
            esc_rate_hz=self._esc_rates,
            excitation_frequency_hz=self._excitation.frequency_hz,
            max_excursion_m=self._max_h,
            max_altitude_excursion_m=self._max_v,
            max_yaw_excursion_rad=self._max_yaw,
            esc_time_jitter_s=arrival_jitter_s(self._arrival_stamps),
            air_pressure_mean_pa=pressure_pa,
            air_temperature_mean_c=air_temp_c,
            air_density_mean_kg_m3=math.nan if air is None else air[0],
            air_density_source="" if air is None else air[1],
        )
        self._result = result
        self._metadata = meta
        self._may_own_mode = False
        actions.append(Report(result, meta, self._features))
