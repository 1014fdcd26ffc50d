"""The one table from a session's verdict to everything the world sees.

Every reporter (STATUSTEXT, NAMED_VALUE_FLOAT, MQTT, the CLI's printout)
reads :data:`VERDICT_TABLE` through :class:`SessionReport`, so a verdict
cannot be a WARNING on the radio and "healthy" on the fleet dashboard.

Public API (pure; no sockets or clocks: times are given)::

    SessionReport(result: DiagnosisResult, vehicle: str,
                  started_utc: datetime, finished_utc: datetime,
                  trend: TrendAssessment | None = None, baseline_present: bool = False,
                  session_id: int | None = None, trigger: str | None = None,
                  bus_voltage_v: float = nan, esc_temperature_c: tuple[float, ...] = (),
                  features: Mapping[str, Any] | None = None,
                  excitation: Mapping[str, Any] = {}, environment: Mapping[str, Any] = {},
                  history: HistoryAssessment | None = None)
        .verdict -> Verdict                       # GLOBAL when the history test flags a
                                                  # change on a healthy session
        .statustext() -> tuple[int, str]          # (MAV_SEVERITY, "RH: ...")
        .named_values() -> list[tuple[str, float]]
            # [("RH_VERDICT", v), ("RH_ROTORS", mask), ("RH_S12", s12),
            #  ("RH_S34", s34), ("RH_CM", cm)]; NaN where not available
        .mqtt_payload() -> dict[str, Any]         # JSON-ready (no NaN: None)
        .summary() -> str                         # statustext without the prefix
        .render_text() -> str                     # multi-line, for `rotor-health diagnose`
        .severity -> int
    session_report_from(report, *, vehicle, started_utc, finished_utc, trend=None,
                        baseline_present=False, session_id=None,
                        payload_kg=nan) -> SessionReport
        # from companion.session.Report (result, metadata, features)
    VERDICT_TABLE: Mapping[Verdict, VerdictRow]   # severity, headline, MQTT severity label
    event_payload(kind, vehicle, at_utc, **fields) -> dict[str, Any]
    session_started_event(vehicle, at_utc, *, trigger=None, session_id=None) -> dict
    session_state_event(vehicle, at_utc, *, from_state, to_state, reason=None,
                        session_id=None) -> dict
    session_aborted_event(vehicle, at_utc, *, reason, session_id=None) -> dict
    session_finished_event(report: SessionReport) -> dict
    iso_utc(dt: datetime) -> str                  # "2026-12-13T13:14:00.123Z"
    json_safe(obj) -> Any          # NaN/inf -> None, tuples -> lists, numpy -> python
    STATUSTEXT_PREFIX = "RH: "
    SEVERITY_WARNING = 4, SEVERITY_NOTICE = 5, SEVERITY_INFO = 6   # MAV_SEVERITY values

Severities per docs/INTERFACES.md: INFO healthy, NOTICE global change or
inconclusive, WARNING localised fault or aborted session. Naive datetimes are
taken as UTC.

A global change comes from the session itself (the lock-in CM out of its
band) or from the history test across sessions
(:func:`companion.environment_model.assess_history`, attached as
``SessionReport.history``): a session the diagnosis judged healthy is reported
as GLOBAL (RH_VERDICT 2, NOTICE, MQTT ``verdict: "global"``) while the history
test flags a change; the MQTT payload keeps the session's own verdict in
``session_verdict`` and the test in ``history``. A localised fault stays one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Protocol

from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.environment_model import HistoryAssessment
from companion.trend import TrendAssessment, TrendKind

__all__ = [
    "EVENT_SESSION_ABORT",
    "EVENT_SESSION_FINISH",
    "EVENT_SESSION_START",
    "EVENT_STATE",
    "NAMED_VALUE_NAMES",
    "PAYLOAD_SCHEMA",
    "SEVERITY_INFO",
    "SEVERITY_NOTICE",
    "SEVERITY_WARNING",
    "STATUSTEXT_PREFIX",
    "VERDICT_TABLE",
    "SessionReport",
    "VerdictRow",
    "environment_of",
    "environment_text",
    "event_payload",
    "iso_utc",
    "json_safe",
    "session_aborted_event",
    "session_finished_event",
    "session_report_from",
    "session_started_event",
    "session_state_event",
]

#: MAV_SEVERITY values (common.xml).
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6

STATUSTEXT_PREFIX = "RH: "
PAYLOAD_SCHEMA = 1

#: The NAMED_VALUE_FLOAT names of docs/INTERFACES.md, in the order they are sent.
NAMED_VALUE_NAMES = ("RH_VERDICT", "RH_ROTORS", "RH_S12", "RH_S34", "RH_CM")

EVENT_SESSION_START = "session_start"
EVENT_SESSION_ABORT = "session_abort"
EVENT_SESSION_FINISH = "session_finish"
EVENT_STATE = "state"

_SEVERITY_LABEL = {SEVERITY_INFO: "info", SEVERITY_NOTICE: "notice", SEVERITY_WARNING: "warning"}


def _rotor_list(rotors: tuple[int, ...]) -> str:
    if not rotors:
        return "none"
    word = "rotor" if len(rotors) == 1 else "rotors"
    return f"{word} {','.join(str(r) for r in rotors)}"


def _scores(r: DiagnosisResult) -> str:
    text = f"s12 {_fmt_signed(r.s12)}, s34 {_fmt_signed(r.s34)}"
    if isinstance(r.details, Mapping) and r.details.get("scores") == "speed-only":
        # No current or power statistic took part (refused channels): say so,
        # with the speed-response pair scores that stood in for them.
        dev = r.details.get("speed_response_deviation")
        pairs = (
            [
                f"{k} {_fmt_signed(v)}"
                for k, v in dev.items()
                if k.startswith("w") and k[1:].isdigit() and isinstance(v, float)
            ]
            if isinstance(dev, Mapping)
            else []
        )
        text += "; speed-only scores" + (f" ({', '.join(pairs)} vs baseline)" if pairs else "")
    return text


def _fmt_signed(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.3f}"


def _cm_text(report: SessionReport) -> str:
    cm = report.result.cm
    if cm is None or not math.isfinite(cm):
        return "CM: no baseline yet" if not report.baseline_present else "CM: n/a"
    return f"CM {cm * 100:+.1f} %"


def _trend_text(report: SessionReport, *, always: bool = False) -> str:
    """The trend's word: always for a global change (it is what tells environment
    from degradation), otherwise only when the history shows something."""
    t = report.trend
    if t is None:
        return "; trend: not assessed" if always else ""
    if t.kind in (TrendKind.ENVIRONMENT, TrendKind.DEGRADATION) or always:
        return f"; trend: {t.kind.value.replace('_', ' ')}"
    return ""


def _healthy(report: SessionReport) -> str:
    r = report.result
    return (
        f"healthy, no rotor fault ({_scores(r)}; {_cm_text(report)}; "
        f"{r.windows_used} windows){_trend_text(report)}"
    )


def _localized(report: SessionReport) -> str:
    r = report.result
    hint = r.details.get("fault_type") if isinstance(r.details, Mapping) else None
    kind = f" ({hint})" if isinstance(hint, str) and hint else ""
    return f"FAULT {_rotor_list(r.rotors)} suspected{kind} ({_scores(r)}; {r.windows_used} windows)"


def _global(report: SessionReport) -> str:
    r = report.result
    hist = report.history
    if hist is not None and hist.flagged:
        if r.verdict is not Verdict.GLOBAL:
            return (
                f"{hist.explanation} (this session: {_scores(r)}; {_cm_text(report)}; "
                f"{r.windows_used} windows){_trend_text(report)}"
            )
        return (
            f"global change, all rotors alike ({_cm_text(report)} vs baseline; {_scores(r)}; "
            f"{r.windows_used} windows); history: {hist.indicator} "
            f"{hist.change * 100:+.1f} % after {hist.sessions_to_detect} session(s)"
            f"{_trend_text(report, always=True)}"
        )
    return (
        f"global change, all rotors alike ({_cm_text(report)} vs baseline; {_scores(r)}; "
        f"{r.windows_used} windows){_trend_text(report, always=True)}"
    )


def _inconclusive(report: SessionReport) -> str:
    return f"inconclusive: {report.result.reason or 'no reason given'}"


def _aborted(report: SessionReport) -> str:
    return f"session aborted: {report.result.reason or 'no reason given'}"


@dataclass(frozen=True)
class VerdictRow:
    """How one verdict is presented.

    Attributes
    ----------
    severity
        MAV_SEVERITY of the STATUSTEXT (and the MQTT ``severity`` label).
    headline
        Short noun phrase for dashboards and the CLI (``"localised fault"``).
    text
        Builds the one-line human text (without the ``RH: `` prefix).
    """

    severity: int
    headline: str
    text: Callable[[SessionReport], str]

    @property
    def severity_label(self) -> str:
        """``info`` / ``notice`` / ``warning``."""
        return _SEVERITY_LABEL[self.severity]


#: THE table (severities of docs/INTERFACES.md).
VERDICT_TABLE: Mapping[Verdict, VerdictRow] = {
    Verdict.HEALTHY: VerdictRow(SEVERITY_INFO, "healthy", _healthy),
    Verdict.LOCALIZED: VerdictRow(SEVERITY_WARNING, "localised fault", _localized),
    Verdict.GLOBAL: VerdictRow(SEVERITY_NOTICE, "global change", _global),
    Verdict.INCONCLUSIVE: VerdictRow(SEVERITY_NOTICE, "inconclusive", _inconclusive),
    Verdict.ABORTED: VerdictRow(SEVERITY_WARNING, "aborted", _aborted),
}


def _as_utc(dt: datetime) -> datetime:
    return dt.replace(tzinfo=UTC) if dt.tzinfo is None else dt.astimezone(UTC)


def iso_utc(dt: datetime) -> str:
    """UTC ISO 8601 with milliseconds and a ``Z`` (naive datetimes are taken as UTC)."""
    return _as_utc(dt).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` that ``json.dumps(..., allow_nan=False)`` accepts.

    Non-finite floats become None, tuples and sets become lists, numpy scalars
    and arrays become Python numbers and lists, mapping keys become strings,
    anything else unknown becomes its ``str``.
    """
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [json_safe(v) for v in obj]
    if isinstance(obj, datetime):
        return iso_utc(obj)
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):  # numpy scalars and arrays
        return json_safe(tolist())
    return str(obj)


def _nan_if_none(x: float | None) -> float:
    return math.nan if x is None else float(x)


@dataclass(frozen=True)
class SessionReport:
    """One finished session, ready to be reported everywhere.

    Attributes
    ----------
    result
        The diagnosis core's verdict.
    vehicle
        The fleet name (``sys<sysid>`` by default).
    started_utc, finished_utc
        Session start and end (wall clock, UTC).
    trend
        The common-mode trend across sessions; None when not assessed.
    baseline_present
        Whether a baseline of this vehicle existed (without one the CM part
        says "no baseline yet").
    session_id
        History row id, when stored.
    trigger
        What started the session: ``auto``, ``gcs``, ``cli``, ``calibrate``.
    bus_voltage_v
        Mean ESC bus voltage during the measurement [V] (NaN if unknown).
    esc_temperature_c
        Mean temperature per ESC during the measurement [degC] (empty if unknown).
    features
        The diagnosis core's session features as a JSON-ready mapping
        (``SessionFeatures.to_dict()``), kept in the history for
        ``rotor-health calibrate``; not sent over MQTT (kilobytes per session).
    excitation
        How the excitation went: ``autopilot`` (the stack), and on ArduPilot /
        PX4 ``yaw_rate_amplitude_deg_s`` (commanded), ``amplitude`` (per-motor
        null-space amplitude measured in the applied outputs), ``bound_by``
        (what capped it below target), ``esc_rate_hz`` (fresh samples per ESC),
        ``frequency_hz`` (the excitation frequency planned from those rates),
        ``max_excursion_m``, ``max_altitude_excursion_m``, ``max_yaw_excursion_deg``.
    environment
        What the session flew in (:func:`environment_of`): ``air_density_kg_m3``,
        ``air_pressure_pa``, ``air_temperature_c`` (session means of the
        barometer, SCALED_PRESSURE), ``density_source`` (``baro``,
        ``baro_isa_temperature``, ``altitude`` or ``""``) and ``payload_kg`` (declared with
        ``--payload-kg`` or ``[vehicle] payload_kg``); empty if unknown.
    history
        The history test across sessions (environment model and CUSUM,
        :mod:`companion.environment_model`); None when not assessed. A flagged
        change turns a healthy session's report into GLOBAL (:attr:`verdict`).
    """

    result: DiagnosisResult
    vehicle: str
    started_utc: datetime
    finished_utc: datetime
    trend: TrendAssessment | None = None
    baseline_present: bool = False
    session_id: int | None = None
    trigger: str | None = None
    bus_voltage_v: float = math.nan
    esc_temperature_c: tuple[float, ...] = ()
    features: Mapping[str, Any] | None = None
    excitation: Mapping[str, Any] = field(default_factory=dict)
    environment: Mapping[str, Any] = field(default_factory=dict)
    history: HistoryAssessment | None = None

    @property
    def verdict(self) -> Verdict:
        """The verdict reported: the session's, or GLOBAL when the history test
        flags a change and the session itself found no rotor fault."""
        v = self.result.verdict
        if v is Verdict.HEALTHY and self.history is not None and self.history.flagged:
            return Verdict.GLOBAL
        return v

    @property
    def row(self) -> VerdictRow:
        """This verdict's row of :data:`VERDICT_TABLE`."""
        return VERDICT_TABLE[self.verdict]

    @property
    def severity(self) -> int:
        """MAV_SEVERITY of this report."""
        return self.row.severity

    def summary(self) -> str:
        """The one-line human text, without the ``RH: `` prefix."""
        return self.row.text(self)

    def statustext(self) -> tuple[int, str]:
        """``(severity, text)`` for STATUSTEXT; the MAVLink layer chunks long texts."""
        return self.severity, STATUSTEXT_PREFIX + self.summary()

    def named_values(self) -> list[tuple[str, float]]:
        """The NAMED_VALUE_FLOAT values of docs/INTERFACES.md, NaN where not available."""
        r = self.result
        return [
            ("RH_VERDICT", float(int(self.verdict))),
            ("RH_ROTORS", float(r.rotor_mask)),
            ("RH_S12", float(r.s12)),
            ("RH_S34", float(r.s34)),
            ("RH_CM", _nan_if_none(r.cm)),
        ]

    def mqtt_payload(self) -> dict[str, Any]:
        """The retained ``fleet/<vehicle>/rotor_health`` JSON object."""
        r = self.result
        started, finished = _as_utc(self.started_utc), _as_utc(self.finished_utc)
        payload: dict[str, Any] = {
            "schema": PAYLOAD_SCHEMA,
            "vehicle": self.vehicle,
            "session_id": self.session_id,
            "trigger": self.trigger,
            "verdict": self.verdict.label,
            "verdict_code": int(self.verdict),
            "session_verdict": r.verdict.label,
            "headline": self.row.headline,
            "severity": self.row.severity_label,
            "text": self.summary(),
            "rotors": list(r.rotors),
            "rotor_mask": r.rotor_mask,
            "s12": r.s12,
            "s34": r.s34,
            "cm": r.cm,
            "baseline": self.baseline_present,
            "started": iso_utc(started),
            "finished": iso_utc(finished),
            "duration_s": (finished - started).total_seconds(),
            "windows_used": r.windows_used,
            "reason": r.reason,
            "bus_voltage_v": self.bus_voltage_v,
            "esc_temperature_c": list(self.esc_temperature_c),
            "trend": self.trend.to_dict() if self.trend is not None else None,
            "history": self.history.to_dict() if self.history is not None else None,
            "excitation": dict(self.excitation),
            "environment": dict(self.environment),
            "details": dict(r.details),
        }
        return dict(json_safe(payload))

    def render_text(self) -> str:
        """A readable multi-line report (what ``rotor-health diagnose`` prints)."""
        r = self.result
        lines = [
            f"rotor-health report for {self.vehicle}",
            f"  verdict   : {self.row.headline.upper()}  ({self.summary()})",
            f"  rotors    : {_rotor_list(r.rotors)}",
            f"  scores    : {_scores(r)}",
            f"  common    : {_cm_text(self)}",
            f"  windows   : {r.windows_used}",
            f"  session   : {iso_utc(self.started_utc)} .. {iso_utc(self.finished_utc)}",
        ]
        if r.reason:
            lines.append(f"  reason    : {r.reason}")
        exc = _excitation_text(self.excitation)
        if exc:
            lines.append(f"  excitation: {exc}")
        env = environment_text(self.environment)
        if env:
            lines.append(f"  air, load: {env}")
        if self.trend is not None:
            lines.append(f"  trend     : {self.trend.kind.value}: {self.trend.explanation}")
        if self.history is not None:
            lines.append(f"  history   : {self.history.status.value}: {self.history.explanation}")
        return "\n".join(lines)


def _excitation_text(exc: Mapping[str, Any]) -> str:
    """One line on the excitation of an offboard session ('' on generic)."""
    amp = exc.get("amplitude")
    rate = exc.get("yaw_rate_amplitude_deg_s")
    if not isinstance(rate, float) or not math.isfinite(rate):
        return ""
    parts = [f"{exc.get('autopilot', '?')}: yaw rate +-{rate:.1f} deg/s"]
    if isinstance(amp, float) and math.isfinite(amp):
        parts.append(f"{amp:.4f} per motor in the outputs")
    if exc.get("bound_by"):
        parts.append(f"bounded by {exc['bound_by']}")
    h = exc.get("max_excursion_m")
    if isinstance(h, float) and math.isfinite(h):
        parts.append(
            f"held within {h:.2f} m, {exc.get('max_altitude_excursion_m', math.nan):.2f} m"
            f" vertically, {exc.get('max_yaw_excursion_deg', math.nan):.1f} deg"
        )
    return "; ".join(parts)


def environment_text(env: Mapping[str, Any]) -> str:
    """One line on a session's air and payload ('' when nothing is known)."""
    parts = []
    rho = env.get("air_density_kg_m3")
    if isinstance(rho, float) and math.isfinite(rho):
        p, t = env.get("air_pressure_pa"), env.get("air_temperature_c")
        detail = []
        if isinstance(p, float) and math.isfinite(p):
            detail.append(f"{p / 100.0:.1f} hPa")
        if isinstance(t, float) and math.isfinite(t):
            detail.append(f"{t:.1f} C")
        parts.append(f"density {rho:.3f} kg/m^3" + (f" ({', '.join(detail)})" if detail else ""))
    payload = env.get("payload_kg")
    if isinstance(payload, float) and math.isfinite(payload):
        parts.append(f"payload {payload:.2f} kg")
    return "; ".join(parts)


def event_payload(kind: str, vehicle: str, at_utc: datetime, **fields: Any) -> dict[str, Any]:
    """A ``fleet/<vehicle>/event`` JSON object: ``event``, ``vehicle``, ``time`` + fields."""
    payload: dict[str, Any] = {"event": kind, "vehicle": vehicle, "time": iso_utc(at_utc)}
    payload.update(fields)
    return dict(json_safe(payload))


def session_started_event(
    vehicle: str, at_utc: datetime, *, trigger: str | None = None, session_id: int | None = None
) -> dict[str, Any]:
    """Event: a session started (the vehicle accepted DIAG_HOVER)."""
    return event_payload(
        EVENT_SESSION_START, vehicle, at_utc, trigger=trigger, session_id=session_id
    )


def session_state_event(
    vehicle: str,
    at_utc: datetime,
    *,
    from_state: str,
    to_state: str,
    reason: str | None = None,
    session_id: int | None = None,
) -> dict[str, Any]:
    """Event: the session state machine moved from one state to another."""
    return event_payload(
        EVENT_STATE,
        vehicle,
        at_utc,
        from_state=from_state,
        to_state=to_state,
        reason=reason,
        session_id=session_id,
    )


def session_aborted_event(
    vehicle: str, at_utc: datetime, *, reason: str, session_id: int | None = None
) -> dict[str, Any]:
    """Event: a session was aborted (the vehicle is sent back to POSHOLD)."""
    return event_payload(
        EVENT_SESSION_ABORT,
        vehicle,
        at_utc,
        reason=reason,
        severity=_SEVERITY_LABEL[SEVERITY_WARNING],
        session_id=session_id,
    )


def session_finished_event(report: SessionReport) -> dict[str, Any]:
    """Event: a session finished with a verdict (any verdict, aborted included)."""
    r = report.result
    return event_payload(
        EVENT_SESSION_FINISH,
        report.vehicle,
        report.finished_utc,
        session_id=report.session_id,
        verdict=r.verdict.label,
        severity=report.row.severity_label,
        rotors=list(r.rotors),
        text=report.summary(),
        reason=r.reason,
    )


class _MetadataLike(Protocol):
    @property
    def trigger(self) -> Any: ...
    @property
    def bus_voltage_mean_v(self) -> float: ...
    @property
    def temperature_mean_c(self) -> tuple[float, ...]: ...


class _SessionReportLike(Protocol):
    @property
    def result(self) -> DiagnosisResult: ...
    @property
    def metadata(self) -> _MetadataLike: ...
    @property
    def features(self) -> object | None: ...


def session_report_from(
    report: _SessionReportLike,
    *,
    vehicle: str,
    started_utc: datetime,
    finished_utc: datetime,
    trend: TrendAssessment | None = None,
    baseline_present: bool = False,
    session_id: int | None = None,
    payload_kg: float = math.nan,
) -> SessionReport:
    """Build a :class:`SessionReport` from the session core's ``Report``.

    The session core keeps monotonic times; the adapter that calls this gives
    the wall-clock (UTC) start and end. ``metadata.trigger`` may be an enum
    (its ``value`` is used, lower-cased) or a string; ``features`` is kept if
    it has ``to_dict()`` or is a mapping. ``payload_kg`` is the payload the
    operator declared for this session (NaN: not declared).
    """
    md = report.metadata
    trig = getattr(md.trigger, "value", md.trigger)
    feats = report.features
    to_dict = getattr(feats, "to_dict", None)
    features: Mapping[str, Any] | None
    if callable(to_dict):
        features = to_dict()
    elif isinstance(feats, Mapping):
        features = feats
    else:
        features = None
    return SessionReport(
        result=report.result,
        vehicle=vehicle,
        started_utc=started_utc,
        finished_utc=finished_utc,
        trend=trend,
        baseline_present=baseline_present,
        session_id=session_id,
        trigger=None if trig is None else str(trig).lower(),
        bus_voltage_v=float(md.bus_voltage_mean_v),
        esc_temperature_c=tuple(float(t) for t in md.temperature_mean_c),
        features=features,
        excitation=_excitation_of(md),
        environment=environment_of(md, payload_kg),
    )


def environment_of(md: object, payload_kg: float = math.nan) -> dict[str, Any]:
    """The air and load of a session (its metadata's barometer means, the declared payload).

    Empty when neither is known; otherwise every key, NaN where unknown.
    """
    rho = float(getattr(md, "air_density_mean_kg_m3", math.nan))
    payload = float(payload_kg)
    if not (math.isfinite(rho) or math.isfinite(payload)):
        return {}
    return {
        "air_density_kg_m3": rho,
        "air_pressure_pa": float(getattr(md, "air_pressure_mean_pa", math.nan)),
        "air_temperature_c": float(getattr(md, "air_temperature_mean_c", math.nan)),
        "density_source": str(getattr(md, "air_density_source", "")),
        "payload_kg": payload,
    }


def _excitation_of(md: object) -> dict[str, Any]:
    """The excitation figures of a session's metadata (absent fields are left out)."""
    autopilot = getattr(md, "autopilot", None)
    if autopilot is None:
        return {}
    yaw_max = float(getattr(md, "max_yaw_excursion_rad", math.nan))
    yaw_rate = float(getattr(md, "yaw_rate_amplitude_rad_s", math.nan))
    return {
        "autopilot": str(autopilot),
        "amplitude": float(getattr(md, "excitation_amplitude", math.nan)),
        "yaw_rate_amplitude_deg_s": math.degrees(yaw_rate),
        "bound_by": str(getattr(md, "excitation_bound_by", "")),
        "esc_rate_hz": [float(x) for x in getattr(md, "esc_rate_hz", ())],
        "frequency_hz": float(getattr(md, "excitation_frequency_hz", math.nan)),
        "max_excursion_m": float(getattr(md, "max_excursion_m", math.nan)),
        "max_altitude_excursion_m": float(getattr(md, "max_altitude_excursion_m", math.nan)),
        "max_yaw_excursion_deg": math.degrees(yaw_max),
        "esc_time_jitter_ms": 1e3 * float(getattr(md, "esc_time_jitter_s", math.nan)),
    }
