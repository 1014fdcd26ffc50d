"""The verdict of a diagnostic session: the one type every reporter consumes.

The numeric values of :class:`Verdict` are the ``RH_VERDICT`` values of
docs/INTERFACES.md; :attr:`Verdict.label` is the word used in JSON, MQTT and the
campaign's TOML (``healthy``, ``localized``, ``global``, ``inconclusive``,
``aborted``).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["DiagnosisResult", "Verdict"]


class Verdict(enum.IntEnum):
    """Outcome of one diagnostic session (value = RH_VERDICT of docs/INTERFACES.md)."""

    HEALTHY = 0
    LOCALIZED = 1
    GLOBAL = 2
    INCONCLUSIVE = 3
    ABORTED = 4

    @property
    def label(self) -> str:
        """Lower-case word used in JSON payloads and scenario files."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> Verdict:
        """Parse ``healthy`` / ``localized`` (or ``localised``) / ``global`` / ..."""
        key = label.strip().lower().replace("localised", "localized")
        try:
            return cls[key.upper()]
        except KeyError as exc:
            raise ValueError(f"unknown verdict {label!r}") from exc


@dataclass(frozen=True)
class DiagnosisResult:
    """What one session concluded.

    Attributes
    ----------
    verdict
        The decision.
    rotors
        Suspected rotors, 1-based, ascending; empty unless ``LOCALIZED``
        (or ``GLOBAL``, where it may list all rotors).
    s12, s34
        Session medians of the pairwise scores of the diagonal pairs (1,2)
        and (3,4), dimensionless (natural log of a sensitivity ratio); NaN if
        not computed.
    cm
        Common-mode deviation ``CM / CM_baseline - 1``; ``None`` without a baseline.
    windows_used
        Number of valid lock-in windows that entered the statistics.
    reason
        Why the session was inconclusive or aborted; ``None`` otherwise.
    details
        Everything else worth keeping (per-rotor isolation scores, spreads,
        steady-state features, fault-type hint); JSON-serialisable values only.
    """

    verdict: Verdict
    rotors: tuple[int, ...] = ()
    s12: float = float("nan")
    s34: float = float("nan")
    cm: float | None = None
    windows_used: int = 0
    reason: str | None = None
    details: Mapping[str, Any] = field(default_factory=dict)

    @property
    def rotor_mask(self) -> int:
        """Bitmask of :attr:`rotors` (bit 0 = rotor 1), as RH_ROTORS."""
        mask = 0
        for r in self.rotors:
            mask |= 1 << (r - 1)
        return mask

    @classmethod
    def inconclusive(cls, reason: str, **kwargs: Any) -> DiagnosisResult:
        """An inconclusive result with its reason (never a guessed verdict)."""
        return cls(verdict=Verdict.INCONCLUSIVE, reason=reason, **kwargs)
