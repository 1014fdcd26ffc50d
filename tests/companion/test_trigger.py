"""Automatic policy and the ground station's MAV_CMD_USER_1 decisions (pure)."""

from __future__ import annotations

import pytest

from companion.errors import ConfigError
from companion.session import (
    CUSTOM_MODE_POSHOLD,
    GateConfig,
    GateStatus,
    VehicleMonitor,
)
from companion.telemetry import (
    AttitudeReport,
    EscReport,
    ExtendedStateReport,
    HeartbeatReport,
    PositionReport,
)
from companion.trigger import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    AutoTriggerConfig,
    CommandAction,
    auto_trigger_due,
    command_decision,
    is_diagnose_command,
)
from rotorlink.dialect import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    MAV_CMD_USER_1,
    mavlink,
)

READY = GateStatus(ok=True, missing=(), blocking=(), steady_for_s=100.0)
NOT_YET_STEADY = GateStatus(
    ok=False, missing=("steady for 1.0 s of 5 s",), blocking=(), steady_for_s=1.0
)
ON_GROUND = GateStatus(
    ok=False,
    missing=("not armed", "on ground"),
    blocking=("not armed", "on ground"),
    steady_for_s=0,
)

ON = AutoTriggerConfig(
    enabled=True, steady_hover_s=30.0, min_interval_s=3600.0, retry_interval_s=300
)


def _due(cfg: AutoTriggerConfig = ON, **kw: object) -> bool:
    args: dict[str, object] = {
        "gate": READY,
        "session_active": False,
        "since_last_verdict_s": None,
        "since_last_attempt_s": None,
    }
    args.update(kw)
    return auto_trigger_due(cfg, **args)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- automatic policy


def test_auto_trigger_is_off_by_default() -> None:
    assert AutoTriggerConfig().enabled is False
    assert not _due(AutoTriggerConfig())


def test_auto_trigger_fires_after_long_steady_hover_and_old_last_session() -> None:
    assert _due()
    assert _due(since_last_verdict_s=3601.0, since_last_attempt_s=3601.0)


@pytest.mark.parametrize(
    "kw",
    [
        {"session_active": True},
        {"gate": ON_GROUND},
        {"gate": GateStatus(ok=True, missing=(), blocking=(), steady_for_s=29.0)},
        {"since_last_verdict_s": 100.0},
        {"since_last_verdict_s": 5000.0, "since_last_attempt_s": 60.0},
    ],
    ids=["running", "unsafe", "hover-too-short", "recent-verdict", "recent-attempt"],
)
def test_auto_trigger_holds_back(kw: dict[str, object]) -> None:
    assert not _due(**kw)  # type: ignore[arg-type]


def test_auto_trigger_counts_a_not_yet_steady_gate_by_its_steady_time() -> None:
    long = GateStatus(ok=False, missing=("steady",), blocking=(), steady_for_s=31.0)
    assert _due(gate=long)
    assert not _due(gate=NOT_YET_STEADY)


def test_auto_trigger_config_validation() -> None:
    with pytest.raises(ConfigError, match="steady_hover_s"):
        AutoTriggerConfig(steady_hover_s=-1.0)


def test_auto_trigger_with_a_monitor_fed_by_reports() -> None:
    mon = VehicleMonitor(4, GateConfig(steady_time_s=2.0))
    cfg = AutoTriggerConfig(enabled=True, steady_hover_s=10.0)
    due_at = None
    t = 0.0
    while t < 20.0:
        v = 1000.0 + t
        mon.update(EscReport(t, v, (5000.0,) * 4, (16.0,) * 4, (6.0,) * 4))
        mon.update(AttitudeReport(t, v, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
        mon.update(PositionReport(t, v, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0))
        if abs(t - round(t)) < 1e-9:
            mon.update(HeartbeatReport(t, True, CUSTOM_MODE_POSHOLD, 4))
            mon.update(ExtendedStateReport(t, 2))
        gate = mon.gate(t)
        if due_at is None and auto_trigger_due(
            cfg,
            gate=gate,
            session_active=False,
            since_last_verdict_s=None,
            since_last_attempt_s=None,
        ):
            due_at = t
        t = round(t + 0.02, 6)
    assert due_at is not None and 10.0 <= due_at <= 10.1


# ----------------------------------------------------------------------------- ground station


def test_only_user_1_to_the_companion_is_ours() -> None:
    assert is_diagnose_command(MAV_CMD_USER_1, COMPANION_COMPONENT_ID)
    assert not is_diagnose_command(MAV_CMD_USER_1, 0)  # broadcast
    assert not is_diagnose_command(MAV_CMD_USER_1, AUTOPILOT_COMPONENT_ID)
    assert not is_diagnose_command(mavlink.MAV_CMD_USER_2, COMPANION_COMPONENT_ID)


def test_start_accepted_when_safe() -> None:
    d = command_decision(1.0, session_active=False, gate=READY)
    assert (d.result, d.action) == (MAV_RESULT_ACCEPTED, CommandAction.START)


def test_start_accepted_and_waits_when_only_not_yet_steady() -> None:
    d = command_decision(1.0, session_active=False, gate=NOT_YET_STEADY)
    assert (d.result, d.action) == (MAV_RESULT_ACCEPTED, CommandAction.START)
    assert "steady for" in d.reason


def test_start_temporarily_rejected_while_running() -> None:
    d = command_decision(1.0, session_active=True, gate=READY)
    assert (d.result, d.action) == (MAV_RESULT_TEMPORARILY_REJECTED, CommandAction.NONE)


def test_start_denied_when_unsafe_with_the_reason() -> None:
    d = command_decision(1.0, session_active=False, gate=ON_GROUND)
    assert (d.result, d.action) == (MAV_RESULT_DENIED, CommandAction.NONE)
    assert d.reason == "unsafe now: not armed, on ground"


def test_cancel() -> None:
    d = command_decision(0.0, session_active=True, gate=ON_GROUND)
    assert (d.result, d.action) == (MAV_RESULT_ACCEPTED, CommandAction.CANCEL)
    d = command_decision(0.0, session_active=False, gate=READY)
    assert (d.result, d.action) == (MAV_RESULT_ACCEPTED, CommandAction.NONE)


@pytest.mark.parametrize("p1", [2.0, -1.0, 0.5, float("nan")])
def test_other_param1_denied(p1: float) -> None:
    d = command_decision(p1, session_active=False, gate=READY)
    assert (d.result, d.action) == (MAV_RESULT_DENIED, CommandAction.NONE)


def test_nan_attitude_never_counts_as_steady() -> None:
    mon = VehicleMonitor(4, GateConfig(steady_time_s=0.0))
    t = 0.0
    mon.update(HeartbeatReport(t, True, CUSTOM_MODE_POSHOLD, 4))
    mon.update(ExtendedStateReport(t, 2))
    mon.update(EscReport(t, 1.0, (5000.0,) * 4, (16.0,) * 4, (6.0,) * 4))
    mon.update(PositionReport(t, 1.0, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0))
    mon.update(AttitudeReport(t, 1.0, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))
    assert not mon.gate(t).ok
    mon.update(AttitudeReport(t, 1.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert mon.gate(t).ok
