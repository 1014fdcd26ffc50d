"""The diagnostic session state machine against a synthetic vehicle (fake clock).

The :class:`SimVehicle` below plays both the vehicle and the service's action
executor: it emits timestamped telemetry (vehicle clock running ``rate`` times
the local clock, delivery delayed by a latency with random jitter), applies the
offsets it receives (zero-order hold, with transport latency), answers mode
requests as docs/INTERFACES.md says the emulator does, and ticks the session. Nothing
here is a wall clock.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from companion.diagnosis.plan import ExcitationPlan, PlanRefusal, plan_excitation
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.excitation import ExcitationConfig
from companion.session import (
    CUSTOM_MODE_DIAG_HOVER,
    CUSTOM_MODE_LAND,
    CUSTOM_MODE_POSHOLD,
    AbortLimits,
    Action,
    DiagnosticSession,
    GateConfig,
    ModeOutcome,
    ModeRequestStatus,
    Report,
    RequestMode,
    SendOffsets,
    SessionConfig,
    SessionState,
    StateChanged,
    StopOffsets,
    TriggerSource,
)
from companion.telemetry import (
    ActuatorReport,
    AttitudeReport,
    EscInfoReport,
    EscReport,
    ExtendedStateReport,
    HeartbeatReport,
    PositionReport,
    StatusTextReport,
    TelemetryReport,
)

S = SessionState
PATTERN = (1.0, 1.0, -1.0, -1.0)


# ----------------------------------------------------------------------------- fake diagnosis


class FakeAccumulator:
    def __init__(self) -> None:
        self.esc: list[float] = []
        self.act: list[float] = []
        self.temps: list[float] = []

    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None:
        self.esc.append(time_s)

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None:
        self.act.append(time_s)

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None:
        self.temps.append(time_s)

    def features(self) -> object:
        return {"esc": len(self.esc), "act": len(self.act)}


class FakeBackend:
    def __init__(self) -> None:
        self.accumulators: list[FakeAccumulator] = []
        self.decided: list[tuple[object, object | None]] = []

    def plan(
        self,
        rates_hz: Sequence[float],
        band_hz: tuple[float, float],
        *,
        preferred_hz: float,
        measure_s: float,
    ) -> ExcitationPlan | PlanRefusal:
        return plan_excitation(rates_hz, *band_hz, preferred_hz=preferred_hz)

    def new_accumulator(self, plan: ExcitationPlan | None = None) -> FakeAccumulator:
        acc = FakeAccumulator()
        self.accumulators.append(acc)
        return acc

    def decide(
        self, features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult:
        self.decided.append((features, baseline))
        return DiagnosisResult(verdict=Verdict.HEALTHY, windows_used=17)


# ----------------------------------------------------------------------------- synthetic vehicle


@dataclass
class VehicleState:
    armed: bool = True
    landed_state: int = 2
    mode: int = CUSTOM_MODE_POSHOLD
    roll_rad: float = 0.0
    x_m: float = 0.0
    z_m: float = -10.0
    vx_m_s: float = 0.0
    heartbeat: bool = True
    esc_alive: list[bool] = field(default_factory=lambda: [True] * 4)
    esc_zero: list[bool] = field(default_factory=lambda: [False] * 4)
    attitude_alive: bool = True
    silent: bool = False  # the whole link: nothing at all arrives
    time_offset_s: float = 0.0  # a reboot sets it negative


class SimVehicle:
    """Synthetic vehicle + action executor around one DiagnosticSession.

    Parameters
    ----------
    rate
        Vehicle seconds per local second (10 = ``--speedup 10``).
    latency_s, jitter_s
        Telemetry delivery delay: latency + exponential jitter of this mean
        (with 2 % of the reports delayed by a further 40 ms burst).
    tick_hz
        Service tick rate [local Hz]; None = follow ``next_deadline_s``
        (bounded to 1 ms .. ``tick_cap_s``), each tick ``tick_late_s`` after it.
    tick_cap_s, tick_late_s
        Longest tick period, and the wake-up latency of a deadline-driven tick.
    tick_stall
        ``(n, extra_s)``: every n-th deadline-driven tick wakes ``extra_s`` later
        still (a loaded machine's occasional long wake-up); n = 0 never.
    companion_stalls
        ``(start_s, duration_s)`` local intervals in which the companion's loop does
        not run (see :meth:`run_until`).
    deny_reason
        Refuse DIAG_HOVER with this STATUSTEXT.
    answer_modes
        False: mode requests never get an answer (the adapter reports NO_ANSWER).
    current_gain
        Per-rotor DC current response to the speed response (synthetic
        "physics": a faulty rotor draws more current per unit speed).
    """

    def __init__(
        self,
        session: DiagnosticSession,
        *,
        rate: float = 1.0,
        latency_s: float = 0.003,
        jitter_s: float = 0.002,
        tick_hz: float | None = 100.0,
        tick_cap_s: float = 0.01,
        tick_late_s: float = 0.0,
        tick_stall: tuple[int, float] = (0, 0.0),
        seed: int = 1,
        deny_reason: str | None = None,
        answer_modes: bool = True,
        outcome_reason: bool = True,
        current_gain: Sequence[float] = (1.0, 1.0, 1.0, 1.0),
        vehicle_t0_s: float = 123.4,
        esc_hz: float = 250.0,
        companion_stalls: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.session = session
        self.companion_stalls = list(companion_stalls)
        self._read_s = 0.0
        self.rate = rate
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.tick_hz = tick_hz
        self.tick_cap_s = tick_cap_s
        self.tick_late_s = tick_late_s
        self.tick_stall = tick_stall
        self._ticks = 0
        self.rng = random.Random(seed)
        self.deny_reason = deny_reason
        self.answer_modes = answer_modes
        self.outcome_reason = outcome_reason
        self.current_gain = tuple(current_gain)
        self.v0 = vehicle_t0_s
        self.esc_hz = esc_hz
        self.v = VehicleState()
        self.now_s = 0.0
        self._state_before: SessionState = session.state
        self._events: list[tuple[float, int, str, object]] = []
        self._seq = itertools.count()
        # (local arrival at the vehicle, offsets), in arrival order
        self._offsets_in: list[tuple[float, tuple[float, ...]]] = []
        self.actions: list[tuple[float, SessionState, Action]] = []
        self.sent: list[tuple[float, float, SendOffsets, SessionState]] = []  # local, v_true
        self.mode_requests: list[tuple[float, int]] = []
        self.hooks: list[tuple[float, Callable[[SimVehicle], None]]] = []
        self._streams = (
            ("esc", 1.0 / esc_hz),
            ("act", 1.0 / esc_hz),
            ("att", 1.0 / 50.0),
            ("pos", 1.0 / 50.0),
            ("escinfo", 1.0),
            ("hb", 1.0),
            ("ext", 1.0),
        )
        for name, _period in self._streams:
            self._push(0.0, "gen", (name, 0))
        if tick_hz is not None:
            self._push(0.0, "tick", None)
        else:
            self._push(0.0, "tick", None)

    # --- clock --------------------------------------------------------------------------------

    def vehicle_time(self, local_s: float) -> float:
        return self.v0 + self.v.time_offset_s + self.rate * local_s

    def _push(self, t: float, kind: str, payload: object) -> None:
        heapq.heappush(self._events, (t, next(self._seq), kind, payload))

    def _delay(self) -> float:
        d = self.latency_s + self.rng.expovariate(1.0 / self.jitter_s) if self.jitter_s else 0.0
        if self.jitter_s == 0.0:
            d = self.latency_s
        if self.rng.random() < 0.02:
            d += 0.04
        return d

    # --- physics (synthetic) ------------------------------------------------------------------

    def applied_offsets(self, local_s: float) -> tuple[float, ...]:
        """Latest offsets arrived at the vehicle, faded to 0 after 0.3 vehicle s."""
        last: tuple[float, tuple[float, ...]] | None = None
        # Walk back from the end: arrivals are in order, the latest is near the end.
        for arr, off in reversed(self._offsets_in):
            if arr <= local_s:
                last = (arr, off)
                break
        if last is None or self.v.mode != CUSTOM_MODE_DIAG_HOVER:
            return (0.0, 0.0, 0.0, 0.0)
        if (local_s - last[0]) * self.rate > 0.3:
            return (0.0, 0.0, 0.0, 0.0)
        return last[1]

    def _make(self, name: str, gen_local: float) -> TelemetryReport | None:
        v = self.v
        if v.silent:
            return None
        t_v = self.vehicle_time(gen_local)
        rcv = gen_local + self._delay()
        if name == "esc":
            u = self.applied_offsets(gen_local)
            rpm = []
            cur = []
            for i in range(4):
                if not v.esc_alive[i]:
                    rpm.append(math.nan)
                    cur.append(math.nan)
                    continue
                w = 0.0 if v.esc_zero[i] else 5000.0 + 20000.0 * u[i]
                rpm.append(w)
                cur.append(6.0 + self.current_gain[i] * 100.0 * u[i])
            volts = tuple(16.0 if math.isfinite(r) else math.nan for r in rpm)
            # Every ESC_STATUS carries a fresh sample of every ESC (the steady
            # synthetic values repeat exactly, which a real stream's never do).
            counts = (round(gen_local * self.esc_hz),) * 4
            return EscReport(rcv, t_v, tuple(rpm), volts, tuple(cur), sample_count=counts)
        if name == "act":
            u = self.applied_offsets(gen_local)
            return ActuatorReport(rcv, t_v, tuple(0.5 + x for x in u))
        if name == "att":
            if not v.attitude_alive:
                return None
            return AttitudeReport(rcv, t_v, v.roll_rad, 0.0, 0.3, 0.0, 0.0, 0.0)
        if name == "pos":
            if not v.attitude_alive:
                return None
            return PositionReport(rcv, t_v, v.x_m, 0.0, v.z_m, v.vx_m_s, 0.0, 0.0)
        if name == "escinfo":
            return EscInfoReport(rcv, t_v, (40.0, 41.0, 42.0, 43.0), (0, 0, 0, 0))
        if name == "hb":
            if not v.heartbeat:
                return None
            return HeartbeatReport(rcv, v.armed, v.mode, 4)
        if name == "ext":
            if not v.heartbeat:
                return None
            return ExtendedStateReport(rcv, v.landed_state)
        raise AssertionError(name)

    # --- action executor ----------------------------------------------------------------------

    def execute(self, actions: list[Action]) -> None:
        for a in actions:
            self.actions.append((self.now_s, self.session.state, a))
            if isinstance(a, SendOffsets):
                self.sent.append((self.now_s, self.vehicle_time(self.now_s), a, self._state_before))
                self._offsets_in.append((self.now_s + self.latency_s, a.offsets))
            elif isinstance(a, RequestMode):
                self.mode_requests.append((self.now_s, a.custom_mode))
                self._push(self.now_s + self.latency_s, "mode", a.custom_mode)
            elif isinstance(a, StateChanged):
                self._state_before = a.new

    def _vehicle_mode_request(self, mode: int) -> None:
        v = self.v
        if mode == CUSTOM_MODE_DIAG_HOVER:
            ok = v.armed and v.landed_state == 2 and v.mode == CUSTOM_MODE_POSHOLD
            ok = ok and self.deny_reason is None
            reason = self.deny_reason if self.deny_reason is not None else "not in steady POSHOLD"
        else:
            ok, reason = True, ""
        if not self.answer_modes:
            # The request is lost on the way: nothing changes, nothing answers.
            out = ModeOutcome(mode, ModeRequestStatus.NO_ANSWER)
            self._push(self.now_s + 3.0, "outcome", out)
            return
        if ok:
            v.mode = mode
        else:
            st = StatusTextReport(self.now_s + self.latency_s, 4, reason)
            self._push(st.received_s, "report", st)
        status = ModeRequestStatus.ACCEPTED if ok else ModeRequestStatus.DENIED
        out = ModeOutcome(mode, status, None if ok or not self.outcome_reason else reason)
        self._push(self.now_s + 2 * self.latency_s, "outcome", out)

    # --- loop ---------------------------------------------------------------------------------

    def start(self, **kwargs: object) -> None:
        self._state_before = self.session.state
        self.execute(self.session.start(self.now_s, **kwargs))  # type: ignore[arg-type]

    def run_until(self, t_end_s: float, stop: Callable[[SimVehicle], bool] | None = None) -> None:
        self._state_before = self.session.state
        self.hooks.sort(key=lambda h: h[0])
        while self._events and self._events[0][0] <= t_end_s:
            while self.hooks and self.hooks[0][0] <= self._events[0][0]:
                t, hook = self.hooks.pop(0)
                self.now_s = max(self.now_s, t)
                hook(self)
            t, _, kind, payload = heapq.heappop(self._events)
            stall_end = self._stalled_until(t) if kind in ("report", "tick") else None
            if stall_end is not None:
                # The companion's loop is not running: its next tick comes at the end
                # of the stall, *before* it reads the backlog (the worst order), and
                # every report waiting in the socket is stamped when it is read.
                if kind == "tick":
                    self._push(stall_end, "tick", self._read_s)
                else:
                    rep = replace(payload, received_s=stall_end + 1e-6)  # type: ignore[type-var]
                    self._push(stall_end + 1e-6, "report", rep)
                continue
            self.now_s = max(self.now_s, t)
            if kind in ("report", "tick"):
                self._read_s = self.now_s  # the companion's loop ran
            if kind == "gen":
                assert isinstance(payload, tuple)
                name, k = payload
                period = dict(self._streams)[name]
                gen_local = (k * period) / self.rate
                rep = self._make(name, gen_local)
                if rep is not None:
                    self._push(rep.received_s if hasattr(rep, "received_s") else t, "report", rep)
                self._push(((k + 1) * period) / self.rate, "gen", (name, k + 1))
            elif kind == "report":
                assert not isinstance(payload, (tuple, type(None), int, ModeOutcome))
                self.execute(self.session.handle(payload))  # type: ignore[arg-type]
            elif kind == "tick":
                # Reports are delivered as they arrive: read up to now, except for the
                # tick that ends a stall (read up to the stall's start).
                read_s = self.now_s if payload is None else payload
                assert isinstance(read_s, float)
                self.session.monitor.link_read(read_s)
                self.execute(self.session.tick(self.now_s))
                if self.tick_hz is not None:
                    nxt = self.now_s + 1.0 / self.tick_hz
                else:
                    dl = self.session.next_deadline_s(self.now_s)
                    cap = self.tick_cap_s
                    step = cap if dl is None else min(max(dl - self.now_s, 0.001), cap)
                    nxt = self.now_s + step + self.tick_late_s
                    self._ticks += 1
                    every, extra_s = self.tick_stall
                    if every and self._ticks % every == 0:
                        nxt += extra_s
                self._push(nxt, "tick", None)
            elif kind == "mode":
                assert isinstance(payload, int)
                self._vehicle_mode_request(payload)
            elif kind == "outcome":
                assert isinstance(payload, ModeOutcome)
                self.execute(self.session.mode_outcome(self.now_s, payload))
            if stop is not None and stop(self):
                return

    def _stalled_until(self, t: float) -> float | None:
        for start, duration in self.companion_stalls:
            if start <= t < start + duration:
                return start + duration
        return None

    def run_to_state(self, state: SessionState, t_max_s: float = 120.0) -> None:
        self.run_until(t_max_s, stop=lambda s: s.session.state is state)
        assert self.session.state is state, f"never reached {state}, in {self.session.state}"

    # --- views --------------------------------------------------------------------------------

    def transitions(self) -> list[tuple[SessionState, SessionState, str | None]]:
        return [(a.old, a.new, a.reason) for _, _, a in self.actions if isinstance(a, StateChanged)]

    def states(self) -> list[SessionState]:
        tr = self.transitions()
        return [tr[0][0]] + [t[1] for t in tr] if tr else [self.session.state]

    def reports(self) -> list[Report]:
        return [a for _, _, a in self.actions if isinstance(a, Report)]


def make_session(**overrides: object) -> tuple[DiagnosticSession, FakeBackend]:
    kw: dict[str, object] = {
        "measure_s": 4.0,
        "gate": GateConfig(steady_time_s=2.0),
        "gate_timeout_s": 60.0,
    }
    kw.update(overrides)
    backend = FakeBackend()
    return DiagnosticSession(SessionConfig(**kw), backend), backend  # type: ignore[arg-type]


def started(
    rate: float = 1.0, ramp_s: float = 1.0, **sim_kw: object
) -> tuple[SimVehicle, FakeBackend]:
    session, backend = make_session(excitation=ExcitationConfig(ramp_s=ramp_s))
    sim = SimVehicle(session, rate=rate, **sim_kw)  # type: ignore[arg-type]
    sim.run_until(0.5)
    sim.start()
    return sim, backend


# ----------------------------------------------------------------------------- the happy path


def test_full_session_visits_every_state_in_order() -> None:
    sim, backend = started()
    sim.run_to_state(S.FINISHED)
    assert sim.states() == [
        S.IDLE,
        S.WAITING_FOR_HOVER,
        S.REQUESTING_MODE,
        S.RAMP_IN,
        S.MEASURING,
        S.RAMP_OUT,
        S.RESTORING,
        S.FINISHED,
    ]
    (report,) = sim.reports()
    assert report.result.verdict is Verdict.HEALTHY
    assert report.features == {
        "esc": len(backend.accumulators[0].esc),
        "act": report.metadata.actuator_samples,
    }
    assert sim.session.result is report.result
    assert sim.session.metadata is report.metadata
    assert [m for _, m in sim.mode_requests] == [CUSTOM_MODE_DIAG_HOVER, CUSTOM_MODE_POSHOLD]
    assert sim.v.mode == CUSTOM_MODE_POSHOLD
    assert report.metadata.restore_confirmed is True
    assert report.metadata.final_state is S.FINISHED


def test_what_the_vehicle_says_during_a_session_is_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    session, _ = make_session()
    said = "DIAG_HOVER: no offsets for 1 s, back to POSHOLD"
    with caplog.at_level("INFO", logger="companion.session.machine"):
        session.handle(StatusTextReport(1.0, 4, "before any session"))
        sim = SimVehicle(session)
        sim.run_until(0.5)
        sim.start()
        sim.run_to_state(S.MEASURING)
        session.handle(StatusTextReport(sim.now_s, 4, said))
        session.handle(StatusTextReport(sim.now_s, 6, "RH: healthy, our own report"))
    says = [r.getMessage() for r in caplog.records if "vehicle says" in r.getMessage()]
    assert says == [f"vehicle says (severity 4): {said}"]


def test_measuring_feeds_only_samples_inside_the_interval() -> None:
    sim, backend = started()
    sim.run_to_state(S.FINISHED)
    meta = sim.reports()[0].metadata
    acc = backend.accumulators[0]
    assert meta.measure_start_vehicle_s is not None and meta.measure_end_vehicle_s is not None
    lo, hi = meta.measure_start_vehicle_s, meta.measure_end_vehicle_s
    assert hi - lo == pytest.approx(4.0)
    assert lo == pytest.approx(round(lo))  # aligned to the 1 s window grid
    assert all(lo <= t <= hi for t in acc.esc + acc.act)
    # 250 Hz over 4 s: all of them, save the 40 ms delivery burst edge effects.
    assert len(acc.esc) >= 0.99 * 250 * 4
    assert len(acc.act) >= 0.99 * 250 * 4
    assert meta.bus_voltage_mean_v == pytest.approx(16.0)
    assert meta.temperature_mean_c == pytest.approx((40.0, 41.0, 42.0, 43.0))
    assert meta.esc_samples == len(acc.esc)


def test_session_can_run_again_and_start_is_ignored_while_running() -> None:
    sim, backend = started()
    sim.run_to_state(S.MEASURING)
    assert sim.session.start(sim.now_s) == []
    sim.run_to_state(S.FINISHED)
    sim.start(trigger=TriggerSource.GROUND_STATION, baseline="B")
    sim.run_to_state(S.FINISHED, t_max_s=240.0)
    assert len(sim.reports()) == 2
    assert len(backend.accumulators) == 2
    assert backend.decided[-1][1] == "B"
    assert sim.reports()[1].metadata.trigger is TriggerSource.GROUND_STATION


def test_diag_heartbeat_before_the_ack_starts_the_excitation() -> None:
    session, _ = make_session()
    sim = SimVehicle(session, answer_modes=True)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.REQUESTING_MODE)
    # The vehicle switched, its ACK is lost, a heartbeat shows DIAG_HOVER.
    sim.v.mode = CUSTOM_MODE_DIAG_HOVER
    sim.execute(session.handle(HeartbeatReport(sim.now_s, True, CUSTOM_MODE_DIAG_HOVER, 4)))
    assert session.state is S.RAMP_IN


# ----------------------------------------------------------------------------- offsets


def _check_offsets(sim: SimVehicle, amplitude: float) -> None:
    for _, _, so, state in sim.sent:
        assert max(abs(x) for x in so.offsets) <= amplitude + 1e-12
        if state not in (S.RAMP_IN, S.MEASURING, S.RAMP_OUT):
            assert all(x == 0.0 for x in so.offsets), state


@pytest.mark.parametrize("rate", [1.0, 10.0])
def test_offsets_bounded_only_while_exciting_and_at_least_50_hz(rate: float) -> None:
    sim, _ = started(rate=rate, tick_hz=100.0 if rate == 1.0 else None)
    sim.run_to_state(S.FINISHED)
    cfg = sim.session.config.excitation
    _check_offsets(sim, cfg.amplitude)
    nonzero = [(loc, vt, so) for loc, vt, so, _ in sim.sent if any(so.offsets)]
    assert nonzero
    # The sine sampled at the offset rate: its largest sample is at worst half a
    # sample period from the crest (12 samples a period at 60 Hz and 5 Hz).
    crest = math.cos(math.pi * cfg.frequency_hz / sim.session.config.offset_rate_hz)
    assert max(max(abs(x) for x in so.offsets) for _, _, so in nonzero) > crest * cfg.amplitude
    # Every offset is the pattern times one scalar.
    for _, _, so in nonzero:
        k = so.offsets[0]
        assert so.offsets == pytest.approx(tuple(k * n for n in PATTERN))
    # Rate in vehicle time: no gap above 1/50 s between consecutive sends.
    times = [vt for _, vt, so, st in sim.sent if st in (S.RAMP_IN, S.MEASURING, S.RAMP_OUT)]
    gaps = np.diff(times)
    assert gaps.max() <= 1.0 / 50.0
    # The stream ends with zeros then StopOffsets, then POSHOLD.
    kinds = [a for _, _, a in sim.actions if isinstance(a, (SendOffsets, StopOffsets, RequestMode))]
    last_nonzero = max(
        i for i, a in enumerate(kinds) if isinstance(a, SendOffsets) and any(a.offsets)
    )
    tail = kinds[last_nonzero + 1 :]
    assert isinstance(tail[0], SendOffsets) and not any(tail[0].offsets)
    assert isinstance(tail[1], StopOffsets)
    assert tail[2] == RequestMode(CUSTOM_MODE_POSHOLD)


@pytest.mark.parametrize(("rate", "tick_hz"), [(1.0, 100.0), (1.0, None), (10.0, None)])
def test_offsets_phase_locked_to_vehicle_time_under_jitter(
    rate: float, tick_hz: float | None
) -> None:
    # Heavy jitter: 3 ms latency + exponential 5 ms, 2 % of reports 40 ms late.
    sim, _ = started(rate=rate, tick_hz=tick_hz, jitter_s=0.005)
    sim.run_to_state(S.FINISHED)
    f_e = sim.session.config.excitation.frequency_hz
    meas = [(loc, vt, so) for loc, vt, so, st in sim.sent if st is S.MEASURING]
    assert len(meas) > 50 * 4
    v_true = np.array([vt for _, vt, _ in meas])
    v_est = np.array([so.time_s for _, _, so in meas])
    err = v_est - v_true
    # The estimate lags by about the least delivery delay (3 ms local), steadily;
    # an unusually late newest report costs at most its excess over the clock's
    # 3 ms margin (see VehicleClock).
    lag_v = 0.003 * rate
    assert np.all(err <= 1e-6 + 0.0005 * rate)
    assert -(lag_v + 0.001 * rate) <= np.mean(err) <= -lag_v + 0.001 * rate
    assert np.all(err >= -(lag_v + 0.006 * rate))
    assert np.std(err) < 0.0005 * rate
    # And what reaches the vehicle is a clean f_e sinusoid of vehicle time: fit it.
    y = np.array([so.offsets[0] for _, _, so in meas])
    w = 2 * np.pi * f_e
    X = np.column_stack([np.sin(w * v_true), np.cos(w * v_true), np.ones_like(v_true)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    amp = math.hypot(coef[0], coef[1])
    assert amp == pytest.approx(sim.session.config.excitation.amplitude, rel=0.01)
    assert np.sqrt(np.mean(resid**2)) < 0.02 * amp


def test_offsets_from_a_local_clock_would_fail_the_phase_check() -> None:
    # Negative control for the test above: at 10x, a sine of local time is not
    # an f_e sinusoid of vehicle time, and the same fit finds nothing.
    t_local = np.linspace(0.0, 0.4, 400)
    v = 100.0 + 10.0 * t_local
    y = 0.03 * np.sin(2 * np.pi * 5.0 * t_local)
    w = 2 * np.pi * 5.0
    X = np.column_stack([np.sin(w * v), np.cos(w * v), np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    assert math.hypot(coef[0], coef[1]) < 0.2 * 0.03


@pytest.mark.parametrize("late_s", [0.0, 0.002, 0.008])
def test_offset_rate_holds_when_every_tick_wakes_late(late_s: float) -> None:
    # The service ticks at the session's deadlines (at most 20 ms apart) and every
    # wake-up comes a little late: the offsets must still go at offset_rate_hz (the
    # docs/INTERFACES.md's minimum is 50 Hz), not at 1 / (period + latency), and not twice.
    sim, _ = started(tick_hz=None, tick_cap_s=0.02, tick_late_s=late_s)
    sim.run_to_state(S.FINISHED)
    local = np.array([loc for loc, _, so, st in sim.sent if st is S.MEASURING])
    assert len(local) > 100
    rate_hz = (len(local) - 1) / (local[-1] - local[0])
    want = sim.session.config.offset_rate_hz
    assert want * 0.999 <= rate_hz <= want * 1.02  # 0.1 %: the vehicle-clock fit
    assert np.max(np.diff(local)) <= 1.001 / want + late_s


@pytest.mark.parametrize("stall_periods", [1.5, 3.0])
def test_offset_rate_recovers_from_occasional_long_wake_ups(stall_periods: float) -> None:
    # On a loaded machine one wake-up in a few comes more than a period late. The
    # missed send is made up by sending the next ones sooner (never closer than
    # half a period, never twice per wake-up), so the rate over the measurement
    # stays offset_rate_hz instead of losing one offset per stall.
    want = SessionConfig().offset_rate_hz
    stall = (7, stall_periods / want)
    sim, _ = started(tick_hz=None, tick_cap_s=0.02, tick_stall=stall)
    sim.run_to_state(S.FINISHED)
    local = np.array([loc for loc, _, so, st in sim.sent if st is S.MEASURING])
    assert len(local) > 100
    rate_hz = (len(local) - 1) / (local[-1] - local[0])
    assert rate_hz >= want * 0.98, rate_hz
    assert np.min(np.diff(local)) >= 0.45 / want


def test_a_long_stall_starts_a_new_send_grid_instead_of_a_burst() -> None:
    # A stall of many periods is not made up: the next sends keep their spacing.
    want = SessionConfig().offset_rate_hz
    sim, _ = started(tick_hz=None, tick_cap_s=0.02, tick_stall=(50, 20.0 / want))
    sim.run_to_state(S.FINISHED)
    local = np.array([loc for loc, _, so, st in sim.sent if st is S.MEASURING])
    gaps = np.diff(local)
    after_stall = gaps[1:][gaps[:-1] > 10.0 / want]
    assert len(after_stall) >= 1
    assert np.all(after_stall >= 0.9 / want), after_stall


def test_next_deadline_scales_with_vehicle_rate() -> None:
    sim, _ = started(rate=10.0, tick_hz=None)
    sim.run_to_state(S.MEASURING)
    dl = sim.session.next_deadline_s(sim.now_s)
    assert dl is not None
    period_local = 1.0 / (sim.session.config.offset_rate_hz * 10.0)
    assert dl - sim.now_s <= period_local * 1.05


# ----------------------------------------------------------------------------- gate


def _gate_refused(setup: Callable[[SimVehicle], None]) -> tuple[SimVehicle, Report]:
    session, _ = make_session(gate_timeout_s=3.0)
    sim = SimVehicle(session)
    setup(sim)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.FINISHED)
    (rep,) = sim.reports()
    return sim, rep


@pytest.mark.parametrize(
    ("setup", "expected"),
    [
        (lambda s: setattr(s.v, "armed", False), "not armed"),
        (lambda s: setattr(s.v, "landed_state", 1), "on ground"),
        (lambda s: setattr(s.v, "mode", CUSTOM_MODE_LAND), "not in POSHOLD (in LAND)"),
        (lambda s: s.v.esc_alive.__setitem__(2, False), "ESC 3 telemetry lost"),
        (lambda s: s.v.esc_zero.__setitem__(1, True), "ESC 2 reports 0 rpm"),
        (lambda s: setattr(s.v, "esc_alive", [False] * 4), "no ESC telemetry"),
        (lambda s: setattr(s.v, "heartbeat", False), "no heartbeat"),
        (lambda s: setattr(s.v, "roll_rad", math.radians(8.0)), "tilt 8.0 deg > 5.0 deg"),
        (lambda s: setattr(s.v, "vx_m_s", 1.2), "horizontal speed 1.20 m/s > 0.5 m/s"),
        (lambda s: setattr(s.v, "attitude_alive", False), "no attitude telemetry"),
    ],
)
def test_gate_refusal_ends_inconclusive_with_what_was_missing(
    setup: Callable[[SimVehicle], None], expected: str
) -> None:
    sim, rep = _gate_refused(setup)
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert rep.result.reason is not None
    assert rep.result.reason.startswith("vehicle not in steady hover within 3 s: ")
    assert expected in rep.result.reason
    assert sim.mode_requests == []
    assert sim.sent == []
    assert sim.states() == [S.IDLE, S.WAITING_FOR_HOVER, S.FINISHED]


def test_gate_waits_for_steady_time_then_opens() -> None:
    session, _ = make_session()
    sim = SimVehicle(session)
    sim.v.vx_m_s = 1.0
    sim.run_until(0.5)
    sim.start()
    sim.hooks.append((5.0, lambda s: setattr(s.v, "vx_m_s", 0.0)))
    sim.run_to_state(S.REQUESTING_MODE)
    # Steady time is 2 vehicle s from the moment the motion settled at 5 s.
    assert 7.0 <= sim.now_s <= 7.2


def test_altitude_change_resets_the_steady_timer() -> None:
    session, _ = make_session()
    sim = SimVehicle(session)
    sim.run_until(0.5)
    gate = session.gate(sim.now_s)
    assert not gate.ok and "steady for" in gate.reason
    sim.run_until(2.6)
    assert session.gate(sim.now_s).ok
    sim.v.z_m -= 0.8  # climbed 0.8 m (z down)
    sim.run_until(2.7)
    g = session.gate(sim.now_s)
    assert not g.ok and g.blocking == ()
    assert "altitude changed" in g.reason or "steady for" in g.reason


# ----------------------------------------------------------------------------- mode refusals


@pytest.mark.parametrize("reason_via_outcome", [True, False])
def test_diag_refusal_is_inconclusive_with_the_vehicles_reason(reason_via_outcome: bool) -> None:
    session, _ = make_session()
    sim = SimVehicle(
        session, deny_reason="DIAG refused: battery low", outcome_reason=reason_via_outcome
    )
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.FINISHED)
    (rep,) = sim.reports()
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert rep.result.reason == "DIAG_HOVER refused by the vehicle: DIAG refused: battery low"
    assert [m for _, m in sim.mode_requests] == [CUSTOM_MODE_DIAG_HOVER]  # nothing to restore
    assert sim.sent == []
    assert sim.states() == [S.IDLE, S.WAITING_FOR_HOVER, S.REQUESTING_MODE, S.FINISHED]


def test_no_answer_is_inconclusive_and_still_restores_poshold() -> None:
    session, _ = make_session()
    sim = SimVehicle(session, answer_modes=False)
    sim.v.mode = CUSTOM_MODE_POSHOLD
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.FINISHED)
    (rep,) = sim.reports()
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert rep.result.reason == "vehicle did not answer the DIAG_HOVER request"
    assert sim.mode_requests[-1][1] == CUSTOM_MODE_POSHOLD
    assert not any(any(so.offsets) for _, _, so, _ in sim.sent)


# ----------------------------------------------------------------------------- aborts


def _lose_heartbeat(s: SimVehicle) -> None:
    s.v.heartbeat = False


def _reboot(s: SimVehicle) -> None:
    s.v.time_offset_s = -s.vehicle_time(s.now_s) + 0.5


def _cancel(s: SimVehicle) -> None:
    s.execute(s.session.cancel(s.now_s))


def _other_mode(mode: int) -> Callable[[SimVehicle], None]:
    def f(s: SimVehicle) -> None:
        s.v.mode = mode

    return f


ABORT_CASES: list[tuple[str, Callable[[SimVehicle], None], str, bool]] = [
    (
        "tilt",
        lambda s: setattr(s.v, "roll_rad", math.radians(20.0)),
        "attitude excursion: tilt 20.0 deg > 15.0 deg",
        True,
    ),
    (
        "drift",
        lambda s: setattr(s.v, "x_m", 2.5),
        "position excursion: 2.50 m horizontally > 2 m",
        True,
    ),
    (
        "sink",
        lambda s: setattr(s.v, "z_m", -8.5),
        "position excursion: 1.50 m vertically > 1 m",
        True,
    ),
    (
        "mode-poshold",
        _other_mode(CUSTOM_MODE_POSHOLD),
        "mode changed by another component (to POSHOLD)",
        True,
    ),
    (
        "mode-land",
        _other_mode(CUSTOM_MODE_LAND),
        "mode changed by another component (to LAND)",
        False,
    ),
    ("heartbeat", _lose_heartbeat, "vehicle heartbeat lost", True),
    ("esc3", lambda s: s.v.esc_alive.__setitem__(2, False), "ESC 3 telemetry lost", True),
    ("esc-all", lambda s: setattr(s.v, "esc_alive", [False] * 4), "ESC telemetry lost", True),
    ("esc-zero", lambda s: s.v.esc_zero.__setitem__(0, True), "ESC 1 reports 0 rpm", True),
    ("link-silent", lambda s: setattr(s.v, "silent", True), "vehicle link lost", True),
    ("attitude", lambda s: setattr(s.v, "attitude_alive", False), "attitude telemetry lost", True),
    ("attitude-nan", lambda s: setattr(s.v, "roll_rad", math.nan), "attitude telemetry lost", True),
    ("disarm", lambda s: setattr(s.v, "armed", False), "vehicle disarmed", True),
    ("landing", lambda s: setattr(s.v, "landed_state", 4), "vehicle landing", False),
    ("cancel", _cancel, "cancelled by operator", True),
    ("reboot", _reboot, "vehicle rebooted", True),
]


@pytest.mark.parametrize(
    ("cause", "reason", "poshold"),
    [(c[1], c[2], c[3]) for c in ABORT_CASES],
    ids=[c[0] for c in ABORT_CASES],
)
@pytest.mark.parametrize("when", [S.RAMP_IN, S.MEASURING, S.RAMP_OUT])
def test_each_abort_cause_stops_offsets_and_restores_poshold(
    cause: Callable[[SimVehicle], None], reason: str, poshold: bool, when: SessionState
) -> None:
    # Ramps longer than the loss timeouts, so every cause can strike in every state.
    sim, _ = started(ramp_s=4.0)
    sim.run_to_state(when)
    t_cause = sim.now_s
    n_req = len(sim.mode_requests)
    cause(sim)
    sim.run_to_state(S.ABORTED, t_max_s=t_cause + 10.0)
    (rep,) = sim.reports()
    assert rep.result.verdict is Verdict.ABORTED
    assert rep.result.reason == reason
    assert rep.features is None
    assert sim.transitions()[-2][1] is S.ABORTING
    assert sim.transitions()[-2][2] == reason
    # Offsets stopped: zeros + StopOffsets, and nothing non-zero afterwards.
    idx_stop = max(i for i, (_, _, a) in enumerate(sim.actions) if isinstance(a, StopOffsets))
    _, _, before = sim.actions[idx_stop - 1]
    assert isinstance(before, SendOffsets) and not any(before.offsets)
    assert not any(
        isinstance(a, SendOffsets) and any(a.offsets) for _, _, a in sim.actions[idx_stop:]
    )
    new_requests = [m for _, m in sim.mode_requests[n_req:]]
    if poshold:
        assert new_requests == [CUSTOM_MODE_POSHOLD]
    else:
        # Another component owns the vehicle (LAND, a landing): never fight it.
        assert new_requests == []
    # Detection latency: within the loss timeouts (local s) or at once.
    assert sim.now_s - t_cause <= 3.0 + 0.2 + sim.session.config.restore_timeout_s


@pytest.mark.parametrize("stall_s", [0.8, 1.5, 2.5])
def test_a_companion_stall_is_not_blamed_on_the_vehicle(stall_s: float) -> None:
    # The companion's loop does not run for longer than the ESC (0.5 s) and telemetry
    # (1 s) timeouts, then ticks before it has read the backlog: the datagrams are in
    # its socket, the vehicle sent everything. Nothing was lost, so the session goes on.
    sim, _ = started()
    sim.run_to_state(S.MEASURING)
    t0 = sim.now_s + 0.5
    sim.companion_stalls.append((t0, stall_s))
    sim.run_until(t0 + stall_s + 0.1)
    assert sim.session.state is S.MEASURING, sim.transitions()
    sim.run_to_state(S.FINISHED)
    (rep,) = sim.reports()
    assert rep.result.verdict is Verdict.HEALTHY, rep.result.reason


def test_esc_loss_is_still_found_after_a_companion_stall() -> None:
    # The ESCs stop during a stall; the backlog read after it shows the other streams
    # went on without them: lost, within the timeout of the stall's end.
    sim, _ = started(ramp_s=4.0)
    sim.run_to_state(S.MEASURING)
    t0 = sim.now_s + 0.5
    sim.companion_stalls.append((t0, 1.5))
    sim.hooks.append((t0 + 0.2, lambda s: setattr(s.v, "esc_alive", [False] * 4)))
    sim.run_to_state(S.ABORTED, t_max_s=t0 + 10.0)
    (rep,) = sim.reports()
    assert rep.result.reason == "ESC telemetry lost"
    (t_abort,) = [
        t for t, _, a in sim.actions if isinstance(a, StateChanged) and a.new is S.ABORTING
    ]
    assert t_abort - (t0 + 1.5) <= sim.session.config.gate.esc_timeout_s + 0.05


def test_abort_during_mode_request_restores_poshold() -> None:
    session, _ = make_session()
    sim = SimVehicle(session, latency_s=0.2, jitter_s=0.001)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.REQUESTING_MODE)
    sim.execute(session.cancel(sim.now_s))
    sim.run_to_state(S.ABORTED)
    assert [m for _, m in sim.mode_requests] == [CUSTOM_MODE_DIAG_HOVER, CUSTOM_MODE_POSHOLD]
    assert sim.reports()[0].result.reason == "cancelled by operator"
    assert not any(any(so.offsets) for _, _, so, _ in sim.sent)


def test_cancel_while_waiting_for_hover_touches_nothing() -> None:
    session, _ = make_session()
    sim = SimVehicle(session)
    sim.v.armed = False
    sim.run_until(0.5)
    sim.start()
    sim.run_until(1.0)
    sim.execute(session.cancel(sim.now_s))
    assert session.state is S.ABORTED
    assert sim.mode_requests == []
    assert sim.reports()[0].result.reason == "cancelled by operator"


def test_poshold_heartbeat_just_after_the_ack_is_not_a_mode_change() -> None:
    session, _ = make_session()
    sim = SimVehicle(session)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.RAMP_IN)
    # A beat sent before the switch, delivered after the ACK.
    sim.execute(session.handle(HeartbeatReport(sim.now_s + 0.01, True, CUSTOM_MODE_POSHOLD, 4)))
    assert session.state is S.RAMP_IN
    sim.run_to_state(S.FINISHED)


def test_no_diag_heartbeat_after_accept_aborts() -> None:
    session, _ = make_session()
    sim = SimVehicle(session)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.REQUESTING_MODE)
    # The adapter says accepted, but the vehicle never changes mode.
    sim.execute(
        session.mode_outcome(
            sim.now_s, ModeOutcome(CUSTOM_MODE_DIAG_HOVER, ModeRequestStatus.ACCEPTED)
        )
    )
    sim.deny_reason = "ignored"
    sim.run_to_state(S.ABORTED)
    reasons = [r for _, _, r in sim.transitions()]
    assert (
        "vehicle did not enter DIAG_HOVER" in reasons
        or "mode changed by another component (to POSHOLD)" in reasons
    )


# ----------------------------------------------------------------------------- shutdown


SHUTDOWN_FROM = [
    S.IDLE,
    S.WAITING_FOR_HOVER,
    S.REQUESTING_MODE,
    S.RAMP_IN,
    S.MEASURING,
    S.RAMP_OUT,
    S.RESTORING,
    S.ABORTING,
    S.FINISHED,
    S.ABORTED,
]


@pytest.mark.parametrize("state", SHUTDOWN_FROM, ids=[s.value for s in SHUTDOWN_FROM])
def test_shutdown_from_every_state_is_safe(state: SessionState) -> None:
    session, _ = make_session()
    # Slow links so the transient states last long enough to stop in.
    sim = SimVehicle(session, latency_s=0.15, jitter_s=0.001)
    if state is S.WAITING_FOR_HOVER:
        sim.v.armed = False
    sim.run_until(0.5)
    if state is not S.IDLE:
        sim.start()
    if state is S.ABORTING:
        sim.run_to_state(S.MEASURING)
        sim.execute(session.cancel(sim.now_s))
    elif state is S.ABORTED:
        sim.run_to_state(S.MEASURING)
        sim.execute(session.cancel(sim.now_s))
        sim.run_to_state(S.ABORTED)
    elif state is not S.IDLE:
        sim.run_to_state(state)
    assert session.state is state
    was_in_diag = state in (
        S.REQUESTING_MODE,
        S.RAMP_IN,
        S.MEASURING,
        S.RAMP_OUT,
        S.RESTORING,
        S.ABORTING,
    )
    acts = session.shutdown(sim.now_s)
    assert not session.active
    assert not any(isinstance(a, SendOffsets) and any(a.offsets) for a in acts)
    assert RequestMode(CUSTOM_MODE_DIAG_HOVER) not in acts
    if was_in_diag:
        assert RequestMode(CUSTOM_MODE_POSHOLD) in acts
    if state in (S.RAMP_IN, S.MEASURING, S.RAMP_OUT):
        i = acts.index(StopOffsets())
        zero = acts[i - 1]
        assert isinstance(zero, SendOffsets) and not any(zero.offsets)
    reports = [a for a in acts if isinstance(a, Report)]
    if state.active:
        assert len(reports) == 1
        assert session.state in (S.ABORTED, S.FINISHED)
    else:
        assert acts == []
    assert session.shutdown(sim.now_s) == []
    # And nothing is sent on later ticks.
    assert session.tick(sim.now_s + 1.0) == []


# ----------------------------------------------------------------------------- config


def test_config_rejects_slow_offsets_and_wrong_pattern() -> None:
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match="offset_rate_hz"):
        SessionConfig(offset_rate_hz=20.0)
    with pytest.raises(ConfigError, match="pattern"):
        SessionConfig(n_rotors=6, excitation=ExcitationConfig())
    with pytest.raises(ConfigError, match="max_tilt_rad"):
        AbortLimits(max_tilt_rad=0.0)


# ----------------------------------------------------------------------------- with the real core


def _real_session(measure_s: float = 10.0, streaming: bool = False) -> DiagnosticSession:
    from companion.diagnosis import DiagnosisConfig
    from companion.session import CoreDiagnosis

    cfg = SessionConfig(measure_s=measure_s, gate=GateConfig(steady_time_s=2.0))
    return DiagnosticSession(cfg, CoreDiagnosis(DiagnosisConfig(), cfg, streaming=streaming))


def test_buffered_and_streaming_accumulators_agree() -> None:
    # Same seed, same synthetic vehicle: identical sample streams into both.
    results = []
    for streaming in (False, True):
        session = _real_session(measure_s=6.0, streaming=streaming)
        sim = SimVehicle(session, current_gain=(1.0, 1.1, 1.0, 1.0), seed=7)
        sim.run_until(0.5)
        sim.start()
        sim.run_to_state(S.FINISHED)
        results.append(sim.reports()[0].result)
    a, b = results
    assert a.windows_used == b.windows_used >= 4
    assert a.verdict is b.verdict
    assert a.s12 == pytest.approx(b.s12, abs=1e-9)
    assert a.s34 == pytest.approx(b.s34, abs=1e-9)


@pytest.mark.parametrize("rate", [1.0, 10.0])
def test_real_lockin_sees_the_excitation_healthy(rate: float) -> None:
    # Synthetic physics with a known 5 Hz response: the rotor speed and DC
    # current follow the offsets the vehicle actually received (latency, hold).
    session = _real_session()
    sim = SimVehicle(session, rate=rate, tick_hz=100.0 if rate == 1.0 else None)
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.FINISHED)
    (rep,) = sim.reports()
    res = rep.result
    assert res.verdict is Verdict.HEALTHY, res.reason
    # 10 s of measuring on a 1 s grid of 2 s windows: 9 whole windows.
    assert res.windows_used >= 8
    assert abs(res.s12) < 0.01 and abs(res.s34) < 0.01
    assert rep.features is not None and session.features is rep.features


def test_real_lockin_names_the_rotor_that_draws_more_current() -> None:
    session = _real_session()
    # Rotor 3 draws 30 % more DC current per unit of speed response.
    sim = SimVehicle(session, current_gain=(1.0, 1.0, 1.3, 1.0))
    sim.run_until(0.5)
    sim.start()
    sim.run_to_state(S.FINISHED)
    res = sim.reports()[0].result
    assert res.verdict is Verdict.LOCALIZED, res.reason
    assert res.rotors == (3,)
    assert res.s34 == pytest.approx(math.log(1.3), rel=0.1)
    assert abs(res.s12) < 0.01


def test_real_core_rejects_a_mismatched_excitation() -> None:
    from companion.diagnosis import DiagnosisConfig
    from companion.errors import ConfigError
    from companion.session import CoreDiagnosis

    cfg = SessionConfig(excitation=ExcitationConfig(frequency_hz=7.0))
    with pytest.raises(ConfigError, match="excitation frequency"):
        CoreDiagnosis(DiagnosisConfig(), cfg)


def test_ungated_start_lets_the_vehicle_refuse_on_the_ground() -> None:
    session, _ = make_session()
    sim = SimVehicle(session, deny_reason="DIAG_HOVER refused: not airborne")
    sim.v.armed = False
    sim.v.landed_state = 1
    sim.v.esc_zero = [True] * 4
    sim.run_until(1.5)
    sim.start(require_gate=False)
    assert sim.mode_requests == [(sim.now_s, CUSTOM_MODE_DIAG_HOVER)]
    sim.run_to_state(S.FINISHED)
    rep = sim.reports()[0]
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    assert (
        rep.result.reason == "DIAG_HOVER refused by the vehicle: DIAG_HOVER refused: not airborne"
    )
    assert [m for _, m in sim.mode_requests] == [CUSTOM_MODE_DIAG_HOVER]
    assert sim.sent == []


# ----------------------------------------------------------------------------- random events

ALLOWED = {
    (S.IDLE, S.WAITING_FOR_HOVER),
    (S.FINISHED, S.WAITING_FOR_HOVER),
    (S.ABORTED, S.WAITING_FOR_HOVER),
    (S.WAITING_FOR_HOVER, S.REQUESTING_MODE),
    (S.WAITING_FOR_HOVER, S.FINISHED),
    (S.REQUESTING_MODE, S.RAMP_IN),
    (S.REQUESTING_MODE, S.RESTORING),
    (S.REQUESTING_MODE, S.FINISHED),
    (S.RAMP_IN, S.MEASURING),
    (S.MEASURING, S.RAMP_OUT),
    (S.RAMP_OUT, S.RESTORING),
    (S.RESTORING, S.FINISHED),
    (S.ABORTING, S.ABORTED),
} | {(s, S.ABORTING) for s in S if s.active and s not in (S.ABORTING, S.RESTORING)}

RANDOM_EVENTS: list[Callable[[SimVehicle], None]] = [c[1] for c in ABORT_CASES] + [
    lambda s: s.execute(s.session.shutdown(s.now_s)),
    lambda s: s.start(),
    lambda s: s.start(require_gate=False),
    lambda s: setattr(s.v, "roll_rad", 0.0),
    lambda s: setattr(s.v, "mode", CUSTOM_MODE_POSHOLD),
    lambda s: setattr(s.v, "armed", True),
    lambda s: setattr(s.v, "heartbeat", True),
    lambda s: setattr(s.v, "esc_alive", [True] * 4),
    lambda s: setattr(s.v, "landed_state", 2),
    lambda s: setattr(s.v, "x_m", 0.0),
]


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(12))
def test_invariants_hold_under_random_events(seed: int) -> None:
    rng = random.Random(seed)
    session, _ = make_session(measure_s=3.0)
    rate = 10.0 if seed % 4 == 3 else 1.0
    sim = SimVehicle(session, seed=seed, rate=rate, tick_hz=None, esc_hz=100.0)
    sim.run_until(0.5)
    sim.start()
    t = 0.5
    for _ in range(14):
        t += rng.expovariate(1.0 / 1.2)
        sim.hooks.append((t, rng.choice(RANDOM_EVENTS)))
    sim.run_until(t + 8.0)
    sim.execute(session.shutdown(sim.now_s))
    assert not session.active

    amp = session.config.excitation.amplitude
    prev: Action | None = None
    reports_due = 0
    offsets_live = False
    for _, state, a in sim.actions:
        if isinstance(a, StateChanged):
            assert (a.old, a.new) in ALLOWED, (a.old, a.new)
            if a.new in (S.FINISHED, S.ABORTED):
                reports_due += 1
                # Offsets must have been stopped before a session ends.
                assert not offsets_live
        elif isinstance(a, SendOffsets):
            assert max(abs(x) for x in a.offsets) <= amp + 1e-12
            if any(a.offsets):
                assert state in (S.RAMP_IN, S.MEASURING, S.RAMP_OUT), state
                offsets_live = True
        elif isinstance(a, StopOffsets):
            assert isinstance(prev, SendOffsets) and not any(prev.offsets)
            offsets_live = False
        elif isinstance(a, RequestMode) and a.custom_mode == CUSTOM_MODE_DIAG_HOVER:
            assert isinstance(prev, StateChanged) and prev.new is S.REQUESTING_MODE
        elif isinstance(a, Report):
            assert isinstance(prev, StateChanged) and prev.new in (S.FINISHED, S.ABORTED)
            reports_due -= 1
        prev = a
    assert reports_due == 0
    assert not offsets_live


def test_decision_runs_after_the_safety_actions_went_out() -> None:
    # The (slow) decision must not delay zero offsets and the POSHOLD request:
    # when decide() runs, both must already have been executed.
    sim, backend = started()
    executed_at_decide: list[list[Action]] = []
    real_decide = backend.decide

    def decide(
        features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult:
        executed_at_decide.append([a for _, _, a in sim.actions])
        return real_decide(features, baseline, plan)

    backend.decide = decide  # type: ignore[method-assign]
    sim.run_to_state(S.FINISHED)
    (done,) = executed_at_decide
    assert StopOffsets() in done
    assert RequestMode(CUSTOM_MODE_POSHOLD) in done
