"""CPU cost of the diagnostic session core per report and per tick.

Feeds a :class:`companion.session.DiagnosticSession` a synthetic steady hover
(ESC_STATUS and ACTUATOR_OUTPUT_STATUS at 250 Hz each, ATTITUDE and
LOCAL_POSITION_NED at 50 Hz, HEARTBEAT at 1 Hz, ticks at 100 Hz), through a
whole session (gate, DIAG_HOVER, ramps, measuring), and prints

  1. session only (a no-op accumulator): CPU microseconds per call and the
     implied share of one core at these rates;
  2. session + the real diagnosis accumulator (``CoreDiagnosis``): the same;
  3. the reference: the same loop calling a bare ``isinstance`` dispatch
     (what any consumer of the reports pays), and the ratios against it.

    python benchmarks/bench_session.py [--measure-s 20]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

from companion.diagnosis import (
    DiagnosisConfig,
    DiagnosisResult,
    ExcitationPlan,
    PlanRefusal,
    Verdict,
    plan_excitation,
)
from companion.session import (
    CUSTOM_MODE_POSHOLD,
    CoreDiagnosis,
    DiagnosisBackend,
    DiagnosticSession,
    GateConfig,
    ModeOutcome,
    ModeRequestStatus,
    RequestMode,
    SendOffsets,
    SessionConfig,
    SessionState,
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

ESC_HZ = 250.0
TICK_HZ = 100.0


class _NullAccumulator:
    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None:
        pass

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None:
        pass

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None:
        pass

    def features(self) -> object:
        return None


class _NullBackend:
    def plan(
        self,
        rates_hz: Sequence[float],
        band_hz: tuple[float, float],
        *,
        preferred_hz: float,
        measure_s: float,
    ) -> ExcitationPlan | PlanRefusal:
        return plan_excitation(rates_hz, *band_hz, preferred_hz=preferred_hz)

    def new_accumulator(self, plan: ExcitationPlan | None = None) -> _NullAccumulator:
        return _NullAccumulator()

    def decide(
        self, features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult:
        return DiagnosisResult(verdict=Verdict.HEALTHY)


def _events(duration_s: float) -> list[tuple[float, str]]:
    """(local time, kind) in time order; vehicle time = local + 100 s, 2 ms latency."""
    out: list[tuple[float, str]] = []
    for kind, hz in (("esc", ESC_HZ), ("act", ESC_HZ), ("att", 50.0), ("pos", 50.0), ("hb", 1.0)):
        n = int(duration_s * hz)
        out += [(k / hz, kind) for k in range(n)]
    out += [(k / TICK_HZ + 0.0003, "tick") for k in range(int(duration_s * TICK_HZ))]
    out.sort()
    return out


def run(backend: DiagnosisBackend | None, measure_s: float) -> tuple[float, int, float, str]:
    """(CPU s inside the session, calls, simulated s, final state)."""
    cfg = SessionConfig(measure_s=measure_s, gate=GateConfig(steady_time_s=2.0))
    session = DiagnosticSession(cfg, backend or CoreDiagnosis(DiagnosisConfig(), cfg))
    duration = measure_s + 8.0
    mode = CUSTOM_MODE_POSHOLD
    offsets: tuple[float, ...] = (0.0,) * 4
    cpu = 0.0
    calls = 0
    started = False
    pending: list[ModeOutcome] = []
    clock = time.process_time
    for t, kind in _events(duration):
        rcv, tv = t + 0.002, 100.0 + t
        rep: TelemetryReport | None = None
        if kind == "esc":
            rpm = tuple(5000.0 + 20000.0 * o for o in offsets)
            cur = tuple(6.0 + 100.0 * o for o in offsets)
            # The packet counter marks every report fresh (the values repeat exactly).
            count = (calls % 65536,) * 4
            rep = EscReport(rcv, tv, rpm, (16.0,) * 4, cur, sample_count=count)
        elif kind == "act":
            rep = ActuatorReport(rcv, tv, tuple(0.5 + o for o in offsets))
        elif kind == "att":
            rep = AttitudeReport(rcv, tv, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
        elif kind == "pos":
            rep = PositionReport(rcv, tv, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0)
        c0 = clock()
        if rep is not None:
            actions = session.handle(rep)
        elif kind == "hb":
            actions = session.handle(HeartbeatReport(rcv, True, mode, 4))
            actions += session.handle(ExtendedStateReport(rcv, 2))
        else:
            actions = session.tick(t)
            if pending:
                actions += session.mode_outcome(t, pending.pop())
        cpu += clock() - c0
        calls += 1
        for a in actions:
            if isinstance(a, SendOffsets):
                offsets = a.offsets
            elif isinstance(a, RequestMode):
                mode = a.custom_mode
                pending.append(ModeOutcome(a.custom_mode, ModeRequestStatus.ACCEPTED))
        if not started and t > 0.5:
            session.start(t)
            started = True
    return cpu, calls, duration, session.state.value


def reference(measure_s: float) -> tuple[float, int]:
    """A bare consumer: build the same reports, dispatch on type."""
    counts = dict.fromkeys(("esc", "act", "att", "pos", "hb", "tick"), 0)
    handlers: dict[type, Callable[[object], None]] = {}
    cpu = 0.0
    calls = 0
    clock = time.process_time
    for t, kind in _events(measure_s + 8.0):
        rep: object
        if kind == "esc":
            rep = EscReport(t, t, (5000.0,) * 4, (16.0,) * 4, (6.0,) * 4)
        elif kind == "act":
            rep = ActuatorReport(t, t, (0.5,) * 4)
        else:
            rep = kind
        c0 = clock()
        h = handlers.get(type(rep))
        if h is None:
            counts[kind] += 1
        else:
            h(rep)
        cpu += clock() - c0
        calls += 1
    return cpu, calls


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--measure-s", type=float, default=20.0)
    args = p.parse_args()
    ref_cpu, ref_calls = reference(args.measure_s)
    ref_us = ref_cpu / ref_calls * 1e6
    print(f"reference dispatch: {ref_us:.2f} us/call over {ref_calls} calls")
    for name, backend in (("session only", _NullBackend()), ("session + diagnosis", None)):
        cpu, calls, dur, final = run(backend, args.measure_s)
        us = cpu / calls * 1e6
        share = 100.0 * cpu / dur
        print(
            f"{name:22s}: {us:7.2f} us/call, {share:5.2f} % of one core at 2 x 250 Hz"
            f" (+ 100 Hz ticks), ratio to reference {us / ref_us:6.1f}x, ended {final}"
        )
        assert final == SessionState.FINISHED.value, final
    print("bar (whole service) <= 5 % of one core, goal <= 2 % (issue 5)")


if __name__ == "__main__":
    main()
