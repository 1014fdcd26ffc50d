"""When a diagnostic session starts: the automatic policy and the ground station's command.

Pure functions over numbers the service already has; no clocks inside.

- :func:`auto_trigger_due`: the automatic policy (steady hover for T s, and
  the last session older than an interval), off by default.
- :func:`command_decision`: what to do with a COMMAND_LONG MAV_CMD_USER_1
  (31010) addressed to the companion (component 191), and what to ACK:
  param1 = 1 start, 0 cancel.
- The CLI's ``rotor-health diagnose`` needs no policy: it calls
  :meth:`companion.session.DiagnosticSession.start` with
  ``trigger=TriggerSource.CLI``.

ACK policy (MAV_RESULT)
-----------------------
========================  ==========================  ===========================
request                   situation                   ACK, action
========================  ==========================  ===========================
start (param1 = 1)        a session is running        TEMPORARILY_REJECTED (1)
start                     unsafe now (gate blocking:  DENIED (2), with the reason
                          not armed, on ground, not
                          in POSHOLD, link or ESC
                          telemetry missing)
start                     otherwise (even if not yet  ACCEPTED (0), START: the
                          steady: the session waits)  session waits for the gate
cancel (param1 = 0)       a session is running        ACCEPTED (0), CANCEL
cancel                    nothing running             ACCEPTED (0), nothing to do
                                                      (cancel is idempotent)
anything else             param1 not 0 or 1           DENIED (2)
========================  ==========================  ===========================
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Final

from companion.errors import ConfigError
from companion.session import GateStatus
from rotorlink.dialect import COMPANION_COMPONENT_ID, MAV_CMD_USER_1, mavlink

__all__ = [
    "MAV_CMD_USER_1",
    "MAV_COMP_ID_ONBOARD_COMPUTER",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_DENIED",
    "MAV_RESULT_TEMPORARILY_REJECTED",
    "AutoTriggerConfig",
    "CommandAction",
    "CommandDecision",
    "auto_trigger_due",
    "command_decision",
    "is_diagnose_command",
]

# The protocol numbers come from rotorlink.dialect (re-exported here).
MAV_COMP_ID_ONBOARD_COMPUTER: Final[int] = COMPANION_COMPONENT_ID
MAV_RESULT_ACCEPTED: Final[int] = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED: Final[int] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED: Final[int] = mavlink.MAV_RESULT_DENIED


@dataclass(frozen=True)
class AutoTriggerConfig:
    """The automatic policy.

    Attributes
    ----------
    enabled
        Off by default (the CLI's default); the shipped config turns it on.
    steady_hover_s
        The gate must have been steadily open this long [vehicle s]; longer
        than the gate's own steady time, so a session never starts on the
        first calm seconds after a manoeuvre.
    min_interval_s
        Time since the last session that reached a verdict [s].
    retry_interval_s
        Time since the last attempt of any outcome (inconclusive, aborted)
        [s], so a vehicle that keeps refusing is not asked every few seconds.
    """

    enabled: bool = False
    steady_hover_s: float = 30.0
    min_interval_s: float = 3600.0
    retry_interval_s: float = 300.0

    def __post_init__(self) -> None:
        for name in ("steady_hover_s", "min_interval_s", "retry_interval_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"auto trigger {name} must be >= 0, got {v}")


def auto_trigger_due(
    config: AutoTriggerConfig,
    *,
    gate: GateStatus,
    session_active: bool,
    since_last_verdict_s: float | None,
    since_last_attempt_s: float | None,
) -> bool:
    """Whether the automatic policy starts a session now.

    Parameters
    ----------
    config
        The policy.
    gate
        :meth:`DiagnosticSession.gate` now. ``steady_for_s`` counts from the
        moment every gate condition held; a gate failing only because its own
        steady time has not elapsed still counts, the policy's longer
        ``steady_hover_s`` covers it.
    session_active
        A session is running (never start a second one).
    since_last_verdict_s, since_last_attempt_s
        Age of the last session that reached a verdict, and of the last
        attempt of any outcome; None if there was none (from the history, so
        the policy survives restarts).
    """
    if not config.enabled or session_active or gate.blocking:
        return False
    if gate.steady_for_s < config.steady_hover_s:
        return False
    if since_last_verdict_s is not None and since_last_verdict_s < config.min_interval_s:
        return False
    return not (since_last_attempt_s is not None and since_last_attempt_s < config.retry_interval_s)


class CommandAction(enum.Enum):
    """What the service does after ACKing a MAV_CMD_USER_1."""

    NONE = "none"
    START = "start"
    CANCEL = "cancel"


@dataclass(frozen=True)
class CommandDecision:
    """ACK result (MAV_RESULT), the action to take, and a readable reason."""

    result: int
    action: CommandAction
    reason: str


def is_diagnose_command(command: int, target_component: int) -> bool:
    """True for the rotor-health command: MAV_CMD_USER_1 to component 191.

    A broadcast (component 0) is not ours: MAV_CMD_USER_1 is a generic id that
    other components may also interpret.
    """
    return command == MAV_CMD_USER_1 and target_component == MAV_COMP_ID_ONBOARD_COMPUTER


def command_decision(param1: float, *, session_active: bool, gate: GateStatus) -> CommandDecision:
    """Decide the answer to MAV_CMD_USER_1 (see the module's ACK table)."""
    if param1 == 1.0:
        if session_active:
            return CommandDecision(
                MAV_RESULT_TEMPORARILY_REJECTED,
                CommandAction.NONE,
                "a diagnostic session is already running",
            )
        if gate.blocking:
            return CommandDecision(
                MAV_RESULT_DENIED, CommandAction.NONE, "unsafe now: " + ", ".join(gate.blocking)
            )
        return CommandDecision(
            MAV_RESULT_ACCEPTED, CommandAction.START, "session started" if gate.ok else gate.reason
        )
    if param1 == 0.0:
        if session_active:
            return CommandDecision(
                MAV_RESULT_ACCEPTED, CommandAction.CANCEL, "cancelled by operator"
            )
        return CommandDecision(MAV_RESULT_ACCEPTED, CommandAction.NONE, "no session running")
    return CommandDecision(
        MAV_RESULT_DENIED,
        CommandAction.NONE,
        f"param1 must be 1 (start) or 0 (cancel), got {param1:g}",
    )
