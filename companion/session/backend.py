"""The seam between the session and the diagnosis core.

:class:`DiagnosisBackend` is what the session needs (a plan, an accumulator per
session, a decision); :class:`CoreDiagnosis` is the product's, over
:mod:`companion.diagnosis`; tests substitute fakes.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from companion.diagnosis import (
    Baseline,
    DiagnosisConfig,
    DiagnosisResult,
    ExcitationPlan,
    PlanRefusal,
    SessionAccumulator,
    SessionFeatures,
    analyse_session,
    decide,
    plan_for_session,
)
from companion.errors import ConfigError
from companion.session.config import SessionConfig

__all__ = [
    "Accumulator",
    "BufferedAccumulator",
    "CoreDiagnosis",
    "DiagnosisBackend",
    "check_compatible",
]


# ----------------------------------------------------------------------------- diagnosis seam


class Accumulator(Protocol):
    """What the session feeds (``companion.diagnosis.SessionAccumulator``)."""

    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None: ...

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None: ...

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None: ...

    def features(self) -> object: ...


class DiagnosisBackend(Protocol):
    """The excitation plan, a fresh accumulator per session, and the decision.

    ``plan`` is None where the session runs at its configured excitation (an
    ungated session, or one whose ESC rates were never measured).
    """

    def plan(
        self,
        rates_hz: Sequence[float],
        band_hz: tuple[float, float],
        *,
        preferred_hz: float,
        measure_s: float,
    ) -> ExcitationPlan | PlanRefusal: ...

    def new_accumulator(self, plan: ExcitationPlan | None = None) -> Accumulator: ...

    def decide(
        self, features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult: ...


class BufferedAccumulator:
    """Keeps the measuring interval's samples; features by the batch estimator.

    Same estimator as :class:`companion.diagnosis.SessionAccumulator` (the
    diagnosis core tests streaming == batch), at a fraction of the CPU: an
    append per sample (about 1 us) instead of a per-sample numpy update of
    the windows' normal equations (100-200 us), and one vectorised solve at
    the end (about 40 ms for 20 s at 250 Hz). Memory is ``13 * 8`` bytes per
    ESC+actuator sample pair, about 0.5 MB for a 20 s session at 250 Hz; the
    session feeds only samples inside the measuring interval, and
    ``max_samples`` bounds it regardless (later samples are dropped).
    """

    def __init__(self, config: DiagnosisConfig, max_samples: int = 500_000) -> None:
        self._config = config
        self._n = config.n_rotors
        self._max = max_samples
        self._t = array("d")
        self._rpm = array("d")
        self._v = array("d")
        self._i = array("d")
        self._ta = array("d")
        self._cmd = array("d")
        self._temp = array("d")

    def _row(self, values: Sequence[float]) -> Sequence[float]:
        n = self._n
        if len(values) == n:
            return values
        return (tuple(values) + (math.nan,) * n)[:n]

    def add_esc(
        self,
        time_s: float,
        rpm: Sequence[float],
        voltage_v: Sequence[float],
        current_a: Sequence[float],
    ) -> None:
        """One ESC sample (vehicle time, per-rotor values; NaN allowed)."""
        if len(self._t) >= self._max:
            return
        self._t.append(time_s)
        self._rpm.extend(self._row(rpm))
        self._v.extend(self._row(voltage_v))
        self._i.extend(self._row(current_a))

    def add_actuator(self, time_s: float, command: Sequence[float]) -> None:
        """One applied-command sample."""
        if len(self._ta) >= self._max:
            return
        self._ta.append(time_s)
        self._cmd.extend(self._row(command))

    def add_temperature(self, time_s: float, temperature_c: Sequence[float]) -> None:
        """ESC temperatures (only their mean is reported)."""
        self._temp.extend(self._row(temperature_c))

    def features(self) -> SessionFeatures:
        """Session features of everything buffered (one batch solve)."""
        n = self._n
        temps = np.array(self._temp, dtype=float) if len(self._temp) else None
        return analyse_session(
            np.array(self._t, dtype=float),
            np.array(self._rpm, dtype=float).reshape(-1, n),
            np.array(self._v, dtype=float).reshape(-1, n),
            np.array(self._i, dtype=float).reshape(-1, n),
            np.array(self._ta, dtype=float),
            np.array(self._cmd, dtype=float).reshape(-1, n),
            self._config,
            temperature_c=temps,
        )


class CoreDiagnosis:
    """:class:`DiagnosisBackend` over :mod:`companion.diagnosis` (the product's).

    Parameters
    ----------
    config
        The diagnosis configuration; pass the session's configuration too so
        that a mismatch (excitation frequency, pattern, rotor count) is a
        :class:`ConfigError` at start-up instead of a session of invalid windows.
    streaming
        False (default): :class:`BufferedAccumulator`, cheap per sample, one
        batch solve at the end. True: the core's streaming
        :class:`~companion.diagnosis.SessionAccumulator` (bounded memory,
        features available at any time, ~50x the CPU per sample).
    """

    def __init__(
        self,
        config: DiagnosisConfig,
        session: SessionConfig | None = None,
        *,
        streaming: bool = False,
    ) -> None:
        if session is not None:
            check_compatible(session, config)
        self.config = config
        self.streaming = streaming

    def plan(
        self,
        rates_hz: Sequence[float],
        band_hz: tuple[float, float],
        *,
        preferred_hz: float,
        measure_s: float,
    ) -> ExcitationPlan | PlanRefusal:
        """:func:`companion.diagnosis.plan_for_session` with this diagnosis' config.

        A plan whose windows do not fit ``config.min_windows`` times into
        ``measure_s`` [vehicle s] is refused too, with the length it needs.
        """
        return plan_for_session(
            rates_hz, band_hz, self.config, preferred_hz=preferred_hz, measure_s=measure_s
        )

    def _config_for(self, plan: ExcitationPlan | None) -> DiagnosisConfig:
        return self.config if plan is None else plan.apply(self.config)

    def new_accumulator(
        self, plan: ExcitationPlan | None = None
    ) -> SessionAccumulator | BufferedAccumulator:
        """A fresh accumulator (see ``streaming``) for ``plan``'s excitation."""
        config = self._config_for(plan)
        if self.streaming:
            return SessionAccumulator(config)
        return BufferedAccumulator(config)

    def decide(
        self, features: object, baseline: object | None, plan: ExcitationPlan | None = None
    ) -> DiagnosisResult:
        """:func:`companion.diagnosis.decide`; wrong types give an inconclusive result."""
        if not isinstance(features, SessionFeatures):
            return DiagnosisResult.inconclusive(f"no session features ({type(features).__name__})")
        if baseline is not None and not isinstance(baseline, Baseline):
            return DiagnosisResult.inconclusive(f"not a baseline ({type(baseline).__name__})")
        return decide(features, baseline, self._config_for(plan))


def check_compatible(session: SessionConfig, diagnosis: DiagnosisConfig) -> None:
    """Raise :class:`ConfigError` unless the session excites what the diagnosis expects."""
    problems: list[str] = []
    exc = session.excitation
    if session.n_rotors != diagnosis.n_rotors:
        problems.append(f"n_rotors {session.n_rotors} != diagnosis {diagnosis.n_rotors}")
    if not math.isclose(exc.frequency_hz, diagnosis.excitation_freq_hz, rel_tol=1e-9):
        problems.append(
            f"excitation frequency {exc.frequency_hz:g} Hz != diagnosis"
            f" {diagnosis.excitation_freq_hz:g} Hz"
        )
    if len(exc.pattern) == len(diagnosis.excitation_pattern) and any(
        abs(a - b) > 1e-9 for a, b in zip(exc.pattern, diagnosis.excitation_pattern, strict=True)
    ):
        problems.append(f"excitation pattern {exc.pattern} != {diagnosis.excitation_pattern}")
    if session.measure_s < diagnosis.window_s * diagnosis.min_windows / 2:
        problems.append(
            f"measure_s {session.measure_s:g} s too short for {diagnosis.min_windows}"
            f" windows of {diagnosis.window_s:g} s"
        )
    if problems:
        raise ConfigError("session and diagnosis configs disagree: " + "; ".join(problems))
