"""What ``rotor-health history`` prints: the stored sessions, baseline, trend and history test.

Public API (pure; :func:`companion.adapters.history.read_history` does the reading)::

    session_report(record: SessionRecord) -> SessionReport
        # the stored session as the report the service sent (no trend)
    session_excitation(record: SessionRecord) -> dict[str, Any]
        # the stored excitation mapping + frequency_hz, applied_amplitude
    history_payload(view: HistoryView) -> dict[str, Any]     # the --json object
    render_history_text(view: HistoryView) -> str             # the default printout
    HISTORY_SCHEMA = 1

The verdict words and severities come from :data:`companion.reports.VERDICT_TABLE`
through :class:`~companion.reports.SessionReport`, so a session reads the same
in the history as it did on the radio and over MQTT; each JSON session is the
``fleet/<vehicle>/rotor_health`` payload of that session, without ``trend``
(the trend is the vehicle's, once).

The excitation frequency and the applied amplitude (normalised command units,
the median the lock-in measured) come from the stored session features; the
ArduPilot / PX4 figures (``autopilot``, ``yaw_rate_amplitude_deg_s``,
``bound_by``, ...) from the stored ``SessionReport.excitation``.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Any

from companion.diagnosis.result import DiagnosisResult
from companion.history_records import HistoryView, SessionRecord, StoredBaseline, VehicleHistory
from companion.reports import VERDICT_TABLE, SessionReport, iso_utc, json_safe

__all__ = [
    "HISTORY_SCHEMA",
    "history_payload",
    "render_history_text",
    "session_excitation",
    "session_report",
]

HISTORY_SCHEMA = 1


def _number(x: object) -> float:
    """``x`` as a float, NaN when it is not a finite number."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return math.nan
    return float(x) if math.isfinite(x) else math.nan


def session_excitation(record: SessionRecord) -> dict[str, Any]:
    """The stored excitation figures plus the frequency and applied amplitude.

    Parameters
    ----------
    record
        A stored session.

    Returns
    -------
    dict
        ``record.excitation`` (empty on the generic stack) with
        ``frequency_hz`` and ``applied_amplitude`` from the session features
        (NaN when the session has none, e.g. aborted before measuring).
    """
    out: dict[str, Any] = dict(record.excitation)
    feats = record.features or {}
    out["frequency_hz"] = _number(feats.get("excitation_freq_hz"))
    out["applied_amplitude"] = _number(feats.get("ref_amplitude"))
    return out


def session_report(record: SessionRecord) -> SessionReport:
    """The stored session as a :class:`SessionReport` (without its trend)."""
    result = DiagnosisResult(
        record.verdict,
        rotors=record.rotors,
        s12=record.s12,
        s34=record.s34,
        cm=record.cm,
        windows_used=record.windows_used,
        reason=record.reason,
        details=record.details,
    )
    return SessionReport(
        result=result,
        vehicle=record.vehicle,
        started_utc=record.started_utc,
        finished_utc=record.finished_utc,
        baseline_present=record.baseline_present,
        session_id=record.id,
        trigger=record.trigger,
        bus_voltage_v=record.bus_voltage_v,
        esc_temperature_c=record.esc_temperature_c,
        excitation=session_excitation(record),
        environment=record.environment,
    )


def _session_payload(record: SessionRecord) -> dict[str, Any]:
    payload = session_report(record).mqtt_payload()
    payload.pop("trend", None)
    payload.pop("history", None)
    payload["temperature_c"] = json_safe(record.temperature_c)
    return payload


def _baseline_payload(b: StoredBaseline | None) -> dict[str, Any] | None:
    if b is None:
        return None
    return {"id": b.id, "created": iso_utc(b.created_utc), "n_sessions": b.n_sessions}


def _vehicle_payload(v: VehicleHistory) -> dict[str, Any]:
    return {
        "vehicle": v.vehicle,
        "n_sessions": v.n_sessions,
        "sessions": [_session_payload(r) for r in v.sessions],
        "baseline": _baseline_payload(v.baseline),
        "trend": v.trend.to_dict(),
        "history": v.history.to_dict() if v.history is not None else None,
    }


def history_payload(view: HistoryView) -> dict[str, Any]:
    """The ``rotor-health history --json`` object (JSON-ready, no NaN).

    ``{"schema", "database", "exists", "vehicles": [{"vehicle", "n_sessions",
    "sessions": [...newest first], "baseline": {...} | null, "trend": {...},
    "history": {...} | null}]}`` (``history``: the history test,
    :meth:`companion.environment_model.HistoryAssessment.to_dict`).
    """
    return {
        "schema": HISTORY_SCHEMA,
        "database": str(view.path),
        "exists": view.exists,
        "vehicles": [_vehicle_payload(v) for v in view.vehicles],
    }


def _time_text(dt: datetime) -> str:
    return dt.astimezone(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _score_text(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.3f}"


def _cm_text(cm: float | None) -> str:
    return "n/a" if cm is None or not math.isfinite(cm) else f"{cm * 100:+.1f}%"


def _excitation_text(record: SessionRecord) -> str:
    exc = session_excitation(record)
    freq = exc["frequency_hz"]
    amp = exc["applied_amplitude"]
    if not math.isfinite(amp):
        amp = _number(exc.get("amplitude"))
    parts = []
    if math.isfinite(freq):
        parts.append(f"{freq:g} Hz")
    if math.isfinite(amp):
        parts.append(f"a={amp:.3f}")
    yaw = _number(exc.get("yaw_rate_amplitude_deg_s"))
    if math.isfinite(yaw):
        parts.append(f"yaw +-{yaw:.1f} deg/s ({exc.get('autopilot', '?')})")
    return " ".join(parts) if parts else "n/a"


_COLUMNS = ("finished (UTC)", "verdict", "rotors", "s12", "s34", "cm", "excitation")
_WIDTHS = (20, 15, 6, 6, 6, 6)


def _row(cells: tuple[str, ...]) -> str:
    fixed = "  ".join(c.ljust(w) for c, w in zip(cells, _WIDTHS, strict=False))
    return ("  " + fixed + "  " + "  ".join(cells[len(_WIDTHS) :])).rstrip()


def _session_line(record: SessionRecord) -> str:
    line = _row(
        (
            _time_text(record.finished_utc),
            VERDICT_TABLE[record.verdict].headline,
            ",".join(str(r) for r in record.rotors) or "-",
            _score_text(record.s12),
            _score_text(record.s34),
            _cm_text(record.cm),
            _excitation_text(record),
        )
    )
    return line + (f"  reason: {record.reason}" if record.reason else "")


def _vehicle_text(v: VehicleHistory) -> list[str]:
    shown = len(v.sessions)
    more = f"the newest {shown} shown" if shown < v.n_sessions else "newest first"
    lines = [f"vehicle {v.vehicle}: {v.n_sessions} session(s), {more}"]
    if v.sessions:
        lines.append(_row(_COLUMNS))
        lines.extend(_session_line(r) for r in v.sessions)
    if v.baseline is None:
        lines.append("  baseline: none (rotor-health calibrate makes one)")
    else:
        b = v.baseline
        lines.append(
            f"  baseline: from {b.n_sessions} healthy session(s), made {_time_text(b.created_utc)}"
        )
    if v.history is not None:
        lines.append(f"  history test: {v.history.status.value}: {v.history.explanation}")
    lines.append(f"  trend: {v.trend.kind.value}: {v.trend.explanation}")
    return lines


def render_history_text(view: HistoryView, *, vehicle: str | None = None) -> str:
    """The default ``rotor-health history`` printout (see docs/INTERFACES.md).

    ``vehicle`` is the one asked for, if any (it names it when nothing is stored).
    """
    if not view.exists:
        return f"no sessions yet: {view.path} does not exist (the service has stored nothing)"
    if not view.vehicles:
        of = f" of vehicle {vehicle}" if vehicle is not None else ""
        return f"no sessions{of} yet in {view.path}"
    blocks = ["\n".join(_vehicle_text(v)) for v in view.vehicles]
    return f"history in {view.path}\n\n" + "\n\n".join(blocks)
