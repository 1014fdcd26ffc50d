"""What the history store holds, as plain records: sessions, baselines, a read of the store.

Pure data (frozen dataclasses), no SQLite: the store
(:mod:`companion.adapters.history`) builds them, the ``rotor-health history``
printout (:mod:`companion.history_report`) reads them, so the printout does not
import the store's I/O. ``companion.adapters.history`` re-exports every name.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from companion.diagnosis.result import Verdict
from companion.environment_model import HistoryAssessment
from companion.trend import TrendAssessment

__all__ = ["HistoryView", "SessionRecord", "StoredBaseline", "VehicleHistory"]


@dataclass(frozen=True)
class SessionRecord:
    """One stored session (floats are NaN where the session had no value).

    ``details`` is the verdict's ``DiagnosisResult.details``; ``features`` the
    diagnosis core's ``SessionFeatures.to_dict()`` (None if not measured),
    what ``rotor-health calibrate`` rebuilds a baseline from
    (``SessionFeatures.from_dict``).
    """

    id: int
    vehicle: str
    started_utc: datetime
    finished_utc: datetime
    trigger: str | None
    verdict: Verdict
    rotors: tuple[int, ...]
    s12: float
    s34: float
    cm: float | None
    windows_used: int
    reason: str | None
    baseline_present: bool
    bus_voltage_v: float
    temperature_c: float
    esc_temperature_c: tuple[float, ...]
    details: Mapping[str, Any]
    features: Mapping[str, Any] | None
    excitation: Mapping[str, Any] = field(default_factory=dict)
    air_density_kg_m3: float = math.nan
    """Mean air density of the session [kg/m^3] (NaN: unknown, or a version-2 row)."""
    air_pressure_pa: float = math.nan
    air_temperature_c: float = math.nan
    density_source: str = ""
    payload_kg: float = math.nan
    """The payload declared for the session [kg] (NaN: not declared)."""

    @property
    def environment(self) -> dict[str, Any]:
        """The stored environment as ``SessionReport.environment`` has it ({} if none)."""
        if not (math.isfinite(self.air_density_kg_m3) or math.isfinite(self.payload_kg)):
            return {}
        return {
            "air_density_kg_m3": self.air_density_kg_m3,
            "air_pressure_pa": self.air_pressure_pa,
            "air_temperature_c": self.air_temperature_c,
            "density_source": self.density_source,
            "payload_kg": self.payload_kg,
        }


@dataclass(frozen=True)
class StoredBaseline:
    """A baseline as stored: the diagnosis core's JSON and its provenance."""

    id: int
    vehicle: str
    created_utc: datetime
    n_sessions: int
    data: str


@dataclass(frozen=True)
class VehicleHistory:
    """What the store holds about one vehicle (see :func:`read_history`).

    Attributes
    ----------
    vehicle
        The fleet name.
    n_sessions
        Sessions stored in total.
    sessions
        The newest sessions, newest first (at most the ``limit`` asked for).
    baseline
        The active (newest) baseline, or None if never calibrated.
    trend
        :meth:`HistoryStore.trend` of this vehicle.
    history
        :meth:`HistoryStore.history_test` of this vehicle (None: not assessed).
    """

    vehicle: str
    n_sessions: int
    sessions: tuple[SessionRecord, ...]
    baseline: StoredBaseline | None
    trend: TrendAssessment
    history: HistoryAssessment | None = None


@dataclass(frozen=True)
class HistoryView:
    """A consistent read of the whole store.

    Attributes
    ----------
    path
        The database file.
    exists
        False when there is no database file yet (no session was ever stored).
    vehicles
        Per vehicle, sorted by name; empty when nothing is stored.
    """

    path: Path
    exists: bool
    vehicles: tuple[VehicleHistory, ...] = ()
