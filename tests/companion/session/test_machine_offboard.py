"""The session on ArduPilot / PX4 stacks: a yaw-rate setpoint in GUIDED / OFFBOARD.

A synthetic offboard vehicle (fake clock, no sockets) plays the stack: it holds
a point, takes SET_POSITION_TARGET_LOCAL_NED setpoints, answers mode requests as
ArduCopter (GUIDED always) or PX4 (OFFBOARD only while setpoints stream) do, and
turns the commanded yaw rate into applied motor outputs along [1, 1, -1, -1]
with a gain per rad/s. ESCs are refreshed round-robin at a per-ESC rate and
repeat their last values in between, as serial ESC telemetry does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest

from companion.diagnosis.plan import ExcitationPlan, PlanRefusal, plan_excitation
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.excitation import ExcitationConfig
from companion.session import (
    Action,
    DiagnosticSession,
    GateConfig,
    ModeOutcome,
    ModeRequestStatus,
    OffboardConfig,
    Report,
    RequestMode,
    SendOffsets,
    SendSetpoint,
    SessionConfig,
    SessionState,
    arrival_jitter_s,
)
from companion.telemetry import (
    ActuatorReport,
    AttitudeReport,
    EscReport,
    ExtendedStateReport,
    HeartbeatReport,
    PositionReport,
    TelemetryReport,
)
from rotorlink.stacks import (
    ARDUPILOT,
    PX4,
    ArduCopterMode,
    Px4MainMode,
    Px4SubModeAuto,
    Stack,
    px4_custom_mode,
)

PATTERN = (1.0, 1.0, -1.0, -1.0)
LOITER = int(ArduCopterMode.LOITER)
GUIDED = int(ArduCopterMode.GUIDED)
PX4_LOITER = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER)
PX4_OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)


class RecordingAccumulator:
    def __init__(self) -> None:
        self.esc: list[tuple[float, tuple[float, ...]]] = []
        self.act: list[float] = []

    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None:
        self.esc.append((time_s, tuple(rpm)))

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None:
        self.act.append(time_s)

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None:
        pass

    def features(self) -> object:
        return {"esc": len(self.esc)}


class Backend:
    def __init__(self) -> None:
        self.accumulators: list[RecordingAccumulator] = []

    def plan(
        self,
        rates_hz: Sequence[float],
        band_hz: tuple[float, float],
        *,
        preferred_hz: float,
        measure_s: float,
    ) -> ExcitationPlan | PlanRefusal:
        return plan_excitation(rates_hz, *band_hz, preferred_hz=preferred_hz)

    def new_accumulator(self, plan: ExcitationPlan | None = None) -> RecordingAccumulator:
        self.accumulators.append(RecordingAccumulator())
        return self.accumulators[-1]

    def decide(
        self, features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult:
        return DiagnosisResult(verdict=Verdict.HEALTHY, windows_used=17)


@dataclass
class OffboardVehicle:
    """Synthetic ArduCopter / PX4 around one session; local time = vehicle time."""

    stack: Stack
    params: dict[str, float] = field(default_factory=dict)
    esc_rate_hz: float = 50.0
    esc_stream_hz: float = 100.0
    #: Applied per-motor null-space amplitude per rad/s of commanded yaw rate.
    gain_per_rad_s: float = 0.05
    #: Largest yaw rate the "stack" passes [rad/s] (input shaping stand-in).
    clip_rad_s: float = math.inf
    esc_alive: bool = True
    drift_yaw_rad_s: float = 0.0
    mode: int = 0
    now_s: float = 100.0
    yaw_rad: float = 0.3
    session: DiagnosticSession = field(init=False)
    actions: list[tuple[float, Action]] = field(default_factory=list)
    reports: list[Report] = field(default_factory=list)
    setpoint_times: list[float] = field(default_factory=list)
    yaw_cmd_rad_s: float = 0.0
    #: OFFBOARD requests answered TEMPORARILY_REJECTED first (PX4 after a setpoint gap).
    temp_rejects: int = 0

    def __post_init__(self) -> None:
        self.mode = LOITER if self.stack is ARDUPILOT else PX4_LOITER
        cfg = SessionConfig(
            excitation=ExcitationConfig(amplitude=0.013, ramp_s=1.0),
            measure_s=10.0,
            gate=GateConfig(steady_time_s=2.0, esc_timeout_s=1.0),
            offset_rate_hz=60.0,
            offboard=OffboardConfig(settle_s=4.0, rate_probe_s=4.0),
        )
        self.session = DiagnosticSession(cfg, Backend())
        self.session.set_stack(self.stack, self.params)
        self._next = {"hb": 0.0, "ext": 0.0, "att": 0.0, "pos": 0.0, "esc": 0.0, "act": 0.0}
        self._esc_values = [[4500.0, 2.5, 15.0] for _ in range(4)]
        self._esc_next_refresh = 0.0
        self._esc_turn = 0

    # --- the stack ----------------------------------------------------------------------
    def _streaming(self) -> bool:
        recent = [t for t in self.setpoint_times if t > self.now_s - 1.2]
        return len(recent) > 30 and recent[0] < self.now_s - 1.0

    def _execute(self, actions: list[Action]) -> None:
        for a in actions:
            self.actions.append((self.now_s, a))
            if isinstance(a, SendSetpoint):
                self.setpoint_times.append(self.now_s)
                if self.mode == self.stack.excite_mode:
                    self.yaw_cmd_rad_s = a.yaw_rate_rad_s
            elif isinstance(a, RequestMode):
                ok = True
                temporary = False
                if a.custom_mode == PX4_OFFBOARD and not self._streaming():
                    ok = False
                if a.custom_mode == PX4_OFFBOARD and self.temp_rejects > 0:
                    self.temp_rejects -= 1
                    ok, temporary = False, True
                if ok:
                    self.mode = a.custom_mode
                    if a.custom_mode != self.stack.excite_mode:
                        self.yaw_cmd_rad_s = 0.0
                status = ModeRequestStatus.ACCEPTED if ok else ModeRequestStatus.DENIED
                self._execute(
                    self.session.mode_outcome(
                        self.now_s, ModeOutcome(a.custom_mode, status, temporary=temporary)
                    )
                )
                self._next["hb"] = self.now_s  # the stacks beat on a mode change
            elif isinstance(a, Report):
                self.reports.append(a)
            elif isinstance(a, SendOffsets):
                raise AssertionError("no SET_ACTUATOR_CONTROL_TARGET on a real stack")

    def _feed(self, rep: TelemetryReport) -> None:
        self._execute(self.session.handle(rep))

    def _emit(self) -> None:
        t = self.now_s
        n = self._next
        if t >= n["hb"]:
            n["hb"] = t + 1.0
            self._feed(HeartbeatReport(t, True, self.mode, 4))
        if t >= n["ext"]:
            n["ext"] = t + 0.5
            self._feed(ExtendedStateReport(t, 2))
        if t >= n["att"]:
            n["att"] = t + 0.02
            self.yaw_rad += self.drift_yaw_rad_s * 0.02
            self._feed(AttitudeReport(t, t, 0.0, 0.0, self.yaw_rad, 0.0, 0.0, 0.0))
        if t >= n["pos"]:
            n["pos"] = t + 0.02
            self._feed(PositionReport(t, t, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0))
        while self.esc_alive and t >= self._esc_next_refresh:
            # Round robin: one ESC per poll, each refreshed at esc_rate_hz.
            self._esc_next_refresh = max(self._esc_next_refresh, t - 0.1) + 1.0 / (
                4 * self.esc_rate_hz
            )
            i = self._esc_turn
            self._esc_turn = (i + 1) % 4
            self._esc_values[i] = [4500.0 + 100 * math.sin(7 * t + i), 2.5, 15.0 + 1e-3 * t]
        if self.esc_alive and t >= n["esc"]:
            n["esc"] = t + 1.0 / self.esc_stream_hz
            v = self._esc_values
            self._feed(
                EscReport(
                    t,
                    t,
                    tuple(e[0] for e in v),
                    tuple(e[2] for e in v),
                    tuple(e[1] for e in v),
                    "ESC_TELEMETRY_1_TO_4",
                )
            )
        if t >= n["act"]:
            n["act"] = t + 0.02
            c = self.gain_per_rad_s * max(
                -self.clip_rad_s, min(self.clip_rad_s, self.yaw_cmd_rad_s)
            )
            self._feed(ActuatorReport(t, t, tuple(0.43 + c * p for p in PATTERN)))

    def run(self, duration_s: float, dt_s: float = 0.002) -> None:
        end = self.now_s + duration_s
        while self.now_s < end:
            self._emit()
            self._execute(self.session.tick(self.now_s))
            self.now_s += dt_s

    def start(self) -> None:
        self._execute(self.session.start(self.now_s))

    def requests(self) -> list[tuple[float, int]]:
        return [(t, a.custom_mode) for t, a in self.actions if isinstance(a, RequestMode)]


def _run_session(v: OffboardVehicle, *, max_s: float = 60.0) -> Report:
    v.run(1.0)
    v.start()
    step = 0.5
    waited = 0.0
    while not v.reports and waited < max_s:
        v.run(step)
        waited += step
    assert v.reports, f"no report within {max_s} s (state {v.session.state})"
    return v.reports[-1]


def test_ardupilot_session_excites_through_guided_and_restores_loiter() -> None:
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 0.0})
    rep = _run_session(v)
    assert rep.metadata.final_state is SessionState.FINISHED
    assert rep.result.verdict is Verdict.HEALTHY
    modes = [m for _, m in v.requests()]
    assert modes == [GUIDED, LOITER]
    assert v.mode == LOITER
    # Hold-point setpoints streamed for >= 1.5 s before GUIDED was requested.
    t_guided = v.requests()[0][0]
    first_sp = next(t for t, a in v.actions if isinstance(a, SendSetpoint))
    assert t_guided - first_sp >= 1.5 - 0.01
    setpoints = [a for _, a in v.actions if isinstance(a, SendSetpoint)]
    assert all((a.x_m, a.y_m, a.z_m) == (1.0, 2.0, -10.0) for a in setpoints)
    # >= 50 setpoints per second throughout the excitation.
    times = [t for t, a in v.actions if isinstance(a, SendSetpoint)]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) < 1.0 / 50.0 + 0.003
    # The amplitude loop brought the measured null-space amplitude to the target.
    md = rep.metadata
    assert md.excitation_amplitude == pytest.approx(0.013, rel=0.1)
    assert md.yaw_rate_amplitude_rad_s == pytest.approx(0.013 / v.gain_per_rad_s, rel=0.1)
    assert md.excitation_bound_by == ""
    assert md.autopilot == "ardupilot"
    assert md.max_excursion_m == pytest.approx(0.0, abs=1e-9)
    # The yaw rate commanded is a 5 Hz sinusoid: its sign flips ~10 times a second.
    exc = [a.yaw_rate_rad_s for a in setpoints if a.yaw_rate_rad_s != 0.0]
    flips = sum(1 for a, b in itertools.pairwise(exc) if a * b < 0)
    duration = md.measure_end_vehicle_s - md.excitation_start_vehicle_s  # type: ignore[operator]
    assert flips == pytest.approx(10 * duration, rel=0.15)
    # The last setpoint before LOITER carries zero yaw rate.
    t_loiter = v.requests()[1][0]
    last = [a for t, a in v.actions if isinstance(a, SendSetpoint) and t <= t_loiter][-1]
    assert last.yaw_rate_rad_s == 0.0


def test_ardupilot_yaw_acceleration_limit_bounds_the_excitation_and_says_so() -> None:
    # 27000 cdeg/s^2 at 5 Hz allows 8.6 deg/s = 0.15 rad/s; at 0.05 per rad/s
    # the outputs can reach only 0.0075 of the 0.013 target.
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 27000.0})
    rep = _run_session(v)
    md = rep.metadata
    assert md.yaw_rate_amplitude_rad_s == pytest.approx(math.radians(270) / (2 * math.pi * 5))
    assert md.excitation_amplitude == pytest.approx(0.05 * 0.15, rel=0.1)
    assert "ATC_ACCEL_Y_MAX" in md.excitation_bound_by


def test_pilot_switch_to_loiter_mid_session_aborts_and_requests_nothing() -> None:
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 0.0})
    v.run(1.0)
    v.start()
    while v.session.state is not SessionState.MEASURING:
        v.run(0.1)
    v.run(2.0)
    t_switch = v.now_s
    v.mode = LOITER  # the pilot's mode switch
    v.yaw_cmd_rad_s = 0.0
    v._next["hb"] = v.now_s
    v.run(3.0)
    assert v.reports and v.reports[-1].metadata.final_state is SessionState.ABORTED
    assert "mode changed" in (v.reports[-1].result.reason or "")
    assert [m for t, m in v.requests() if t >= t_switch] == []
    assert not [a for t, a in v.actions if isinstance(a, SendSetpoint) and t > t_switch + 0.1]


def test_slow_esc_telemetry_refuses_naming_servo_blh_trate() -> None:
    v = OffboardVehicle(ARDUPILOT, esc_rate_hz=10.0)
    rep = _run_session(v)
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert "SERVO_BLH_TRATE" in (rep.result.reason or "")
    assert "10 Hz" in (rep.result.reason or "")
    assert v.requests() == []
    assert not any(isinstance(a, SendSetpoint) for _, a in v.actions)


def test_px4_without_esc_telemetry_refuses_promptly_and_requests_no_mode() -> None:
    v = OffboardVehicle(PX4, esc_alive=False)
    rep = _run_session(v, max_s=10.0)
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert "no ESC telemetry" in (rep.result.reason or "")
    assert v.requests() == []


def test_px4_offboard_is_requested_after_streaming_and_comes_back_to_loiter() -> None:
    v = OffboardVehicle(PX4, params={"MC_YAWRATE_MAX": 200.0})
    rep = _run_session(v)
    assert rep.metadata.final_state is SessionState.FINISHED
    assert [m for _, m in v.requests()] == [PX4_OFFBOARD, PX4_LOITER]
    assert rep.metadata.excitation_amplitude == pytest.approx(0.013, rel=0.1)


def test_px4_ungated_session_waits_for_the_hold_point_when_the_heartbeat_comes_first() -> None:
    # `diagnose --no-gate` starts the session as the service starts reading the link;
    # its first report may be the heartbeat, the position and attitude a moment later
    # (the real-PX4 test failed so on a loaded machine: "no position, attitude or
    # heartbeat to hold", OFFBOARD never requested).
    v = OffboardVehicle(PX4)
    v._execute(v.session.start(v.now_s, require_gate=False))
    v._feed(HeartbeatReport(v.now_s, True, v.mode, 4))
    v._execute(v.session.tick(v.now_s))
    assert v.session.state is SessionState.WAITING_FOR_HOVER
    assert not v.reports
    waited = 0.0
    while not v.reports and waited < 60.0:
        v.run(0.5)
        waited += 0.5
    assert [m for _, m in v.requests()] == [PX4_OFFBOARD, PX4_LOITER]
    assert v.reports[-1].metadata.final_state is SessionState.FINISHED


def test_px4_ungated_session_without_position_says_so_at_the_timeout() -> None:
    v = OffboardVehicle(PX4)
    v._execute(v.session.start(v.now_s, gate_timeout_s=3.0, require_gate=False))
    for _ in range(5):  # heartbeats only
        v.now_s += 1.0
        v._feed(HeartbeatReport(v.now_s, True, v.mode, 4))
        v._execute(v.session.tick(v.now_s))
    assert v.reports, v.session.state
    reason = v.reports[-1].result.reason or ""
    assert reason.startswith("no position, attitude, vehicle time to hold within 3 s"), reason
    assert v.requests() == []


def test_px4_offboard_temporarily_rejected_is_asked_again_while_streaming() -> None:
    # PX4 answers TEMPORARILY_REJECTED while it saw no setpoint within COM_OF_LOSS_T
    # (a companion starved just before its request): the session keeps the hold
    # setpoints going and asks again, and the excitation runs.
    v = OffboardVehicle(PX4, temp_rejects=2)
    rep = _run_session(v)
    assert rep.metadata.final_state is SessionState.FINISHED
    reqs = v.requests()
    assert [m for _, m in reqs] == [PX4_OFFBOARD] * 3 + [PX4_LOITER]
    assert [round(b[0] - a[0], 2) for a, b in itertools.pairwise(reqs[:3])] == [0.5, 0.5]
    # The hold setpoints never paused between the requests.
    times = [t for t, a in v.actions if isinstance(a, SendSetpoint) and t <= reqs[2][0]]
    assert max(b - a for a, b in itertools.pairwise(times)) < 1.0 / 50.0 + 0.003


def test_px4_offboard_rejected_for_good_or_for_too_long_is_refused() -> None:
    v = OffboardVehicle(PX4, temp_rejects=10**6)
    rep = _run_session(v)
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    reason = rep.result.reason or ""
    assert "OFFBOARD refused by the vehicle (" in reason and "requests)" in reason, reason
    reqs = v.requests()
    assert all(m == PX4_OFFBOARD for _, m in reqs)
    assert reqs[-1][0] - reqs[0][0] <= v.session.config.mode_request_timeout_s
    # A plain refusal (not temporary) is not asked again.
    v = OffboardVehicle(PX4)
    v.run(1.0)
    v.start()
    v.setpoint_times.clear()
    v._streaming = lambda: False  # type: ignore[method-assign]
    while not v.reports:
        v.run(0.5)
    assert [m for _, m in v.requests()] == [PX4_OFFBOARD]
    assert "refused by the vehicle: " in (v.reports[-1].result.reason or "")


def test_yaw_excursion_aborts_and_restores_the_hold_mode() -> None:
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 0.0})
    v.run(1.0)
    v.start()
    while v.session.state is not SessionState.MEASURING:
        v.run(0.1)
    v.drift_yaw_rad_s = 0.5  # heading runs away at 29 deg/s
    v.run(3.0)
    rep = v.reports[-1]
    assert rep.metadata.final_state is SessionState.ABORTED
    assert "yaw excursion" in (rep.result.reason or "")
    assert v.requests()[-1][1] == LOITER


def test_round_robin_escs_feed_only_fresh_samples() -> None:
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 0.0}, esc_rate_hz=30.0)
    _run_session(v)
    acc = v.session._backend.accumulators[-1]  # type: ignore[attr-defined]
    assert acc.esc
    # Streamed at 100 Hz, refreshed at 30 Hz per ESC: each fed row carries the fresh
    # ESC(s) only, the others NaN, and each ESC appears at about its own rate.
    per_esc = [sum(1 for _, rpm in acc.esc if math.isfinite(rpm[i])) for i in range(4)]
    span = acc.esc[-1][0] - acc.esc[0][0]
    for count in per_esc:
        assert count / span == pytest.approx(30.0, rel=0.15)
    assert all(sum(math.isfinite(x) for x in rpm) <= 2 for _, rpm in acc.esc)


def test_stack_mode_encoding_round_trips() -> None:
    for stack, mode in ((ARDUPILOT, GUIDED), (PX4, PX4_OFFBOARD), (PX4, PX4_LOITER)):
        p1, p2, p3 = stack.set_mode_params(mode)
        assert p1 == 1.0
        assert stack.mode_from_set_mode(p2, p3) == mode
    assert PX4.set_mode_params(PX4_LOITER)[1:] == (4.0, 3.0)
    assert PX4.mode_name(PX4_LOITER) == "AUTO.LOITER"
    assert ARDUPILOT.mode_name(25) == "SYSTEMID"


def test_set_stack_refused_while_a_session_runs() -> None:
    v = OffboardVehicle(ARDUPILOT)
    v.run(1.0)
    v.start()
    with pytest.raises(RuntimeError):
        v.session.set_stack(PX4)


def test_arrival_jitter_estimate_recovers_a_known_stamp_noise() -> None:
    rng = np.random.default_rng(3)
    for sigma_s in (0.001, 0.003, 0.01):
        stamps = 0.02 * np.arange(2000) + rng.normal(0.0, sigma_s, 2000)
        assert arrival_jitter_s(list(stamps)) == pytest.approx(sigma_s, rel=0.1)
    assert math.isnan(arrival_jitter_s([0.0, 0.1]))


def test_session_reports_arrival_stamp_jitter() -> None:
    v = OffboardVehicle(ARDUPILOT, params={"ATC_ACCEL_Y_MAX": 0.0})
    rep = _run_session(v)
    # The synthetic link delivers on a 10 ms grid (2 ms steps): no jitter to speak of.
    assert rep.metadata.esc_time_jitter_s == pytest.approx(0.0, abs=0.002)
