"""Campaign scenarios: the paper's 17 (bundled ``paper.toml``) or a user's TOML file.

File format (the acceptance checks use it; keep it)::

    noise = "paper"          # or "realistic", "none"
    duration_s = 20          # diagnostic excitation time per realisation
    telemetry = "ideal"      # ESC telemetry preset: "ideal", "dronecan", "blheli32", "edt"
    esc_rate_hz = 25         # optional: refresh rate of each ESC [Hz] (overrides the preset's)
    timestamps = false       # optional: stamped refreshes or arrival times (overrides too)
    esc_mode = "speed"       # or "duty": closed-loop speed ESCs or open-loop duty ESCs
    [[scenario]]
    name = "kt7-M3"
    faults = [{ rotor = 3, kt = 0.93 }]            # rotor = 1..4 or "all"
    expect = { verdict = "localized", rotors = [3] }
    [[scenario]]
    name = "fric-M2"
    faults = [{ rotor = 2, friction_frac = 0.04 }]  # or friction = <N m s/rad>
    expect = { verdict = "localized", rotors = [2] }

A file with a ``[history]`` table is a history campaign (docs/DIAGNOSIS.md,
"Changes that hit every rotor"): every vehicle flies ``sessions`` sessions, the
faults start at ``onset_session`` and the service's history test runs over them::

    [history]
    sessions = 40            # per vehicle
    onset_session = 20       # first faulty session (0-based)
    ramp_sessions = 0        # the fault grows linearly over this many sessions (0: a step)
    temperature_c_std = 8    # optional: session-to-session spread of the air temperature [K]
    baro_alt_m_std = 300     # optional: ... of the pressure altitude [m]
    payload_kg_std = 0       # optional: ... of the declared payload [kg] (half-normal)
    [[scenario]]
    name = "fric5-all"
    faults = [{ rotor = "all", friction_frac = 0.05 }]
    expect = { verdict = "global", within_sessions = 5 }
    [[scenario]]
    name = "baseline-payload"
    payload_step_kg = 0.127  # optional: a declared payload added from a random session on
    expect = { verdict = "healthy" }
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis.result import DiagnosisResult, Verdict
from sitl_sim.esc_telemetry import TELEMETRY_PRESETS, EscTelemetryModel
from sitl_sim.params import DEFAULT_PARAMS, ESC_MODES, VehicleParams, friction_for_fraction

__all__ = [
    "CampaignSpec",
    "Expectation",
    "Fault",
    "HistoryPlan",
    "Scenario",
    "ScenarioError",
    "history_scenarios",
    "load_scenarios",
    "paper_scenarios",
    "parse_scenarios",
]

_NOISES = ("none", "paper", "realistic")
#: Per-ESC refresh rates a scenario file may ask for [Hz] (the record is 200 Hz).
ESC_RATE_RANGE_HZ = (0.1, 200.0)
_TOP_KEYS = {
    "noise",
    "duration_s",
    "telemetry",
    "esc_rate_hz",
    "timestamps",
    "esc_mode",
    "scenario",
    "history",
}
_HISTORY_KEYS = {
    "sessions",
    "onset_session",
    "ramp_sessions",
    "temperature_c_std",
    "baro_alt_m_std",
    "payload_kg_std",
}


class ScenarioError(ValueError):
    """A scenario file is malformed (the message names the scenario and field)."""


@dataclass(frozen=True)
class Fault:
    """One fault entry: rotors (1-based), thrust-coefficient scale, added friction.

    ``friction_frac`` is resolved to N m s/rad against the healthy hover of the
    default vehicle (:func:`sitl_sim.params.friction_for_fraction`).
    """

    rotors: tuple[int, ...]
    kt: float = 1.0
    friction_nms_rad: float = 0.0
    friction_frac: float | None = None


@dataclass(frozen=True)
class HistoryPlan:
    """How a history campaign's histories are drawn (the ``[history]`` table).

    Attributes
    ----------
    sessions
        Sessions per vehicle.
    onset_session
        First session (0-based) with the scenario's faults.
    ramp_sessions
        Sessions over which the faults grow to full size (0: a step).
    temperature_c_mean, temperature_c_std
        Air temperature per session [degC]: normal, truncated at 3 sigma.
    baro_alt_m_mean, baro_alt_m_std
        Pressure altitude per session [m]: normal, truncated at 3 sigma.
    payload_kg_std
        Declared payload per session [kg]: half-normal (``|N(0, std)|``,
        truncated at 3 sigma), declared to the history test as a user would.
    payload_kg_max
        Declared payload per session [kg]: uniform on ``[0, payload_kg_max]``
        (added to the half-normal draw; 0: none).
    soc_min
        Battery charge at the start of each session: uniform on ``[soc_min, 1]``.
    within_sessions
        A detection counts when it comes within this many sessions of the onset
        (a scenario's ``expect.within_sessions`` overrides it).
    """

    sessions: int = 40
    onset_session: int = 20
    ramp_sessions: int = 0
    temperature_c_mean: float = 15.0
    temperature_c_std: float = 8.0
    baro_alt_m_mean: float = 200.0
    baro_alt_m_std: float = 300.0
    payload_kg_std: float = 0.0
    payload_kg_max: float = 0.0
    soc_min: float = 0.7
    within_sessions: int = 5

    def __post_init__(self) -> None:
        if self.sessions < 2:
            raise ValueError("sessions must be >= 2")
        if not 0 <= self.onset_session <= self.sessions:
            raise ValueError("onset_session must be within 0..sessions")
        if self.ramp_sessions < 0 or self.within_sessions < 1:
            raise ValueError("ramp_sessions must be >= 0 and within_sessions >= 1")
        if not 0.0 <= self.soc_min <= 1.0 or self.payload_kg_max < 0.0:
            raise ValueError("soc_min must be in 0..1 and payload_kg_max >= 0")
        if min(self.temperature_c_std, self.baro_alt_m_std, self.payload_kg_std) < 0.0:
            raise ValueError("the environment's spreads must be >= 0")


@dataclass(frozen=True)
class Expectation:
    """What the diagnosis should conclude; ``rotors`` None means "any".

    ``within_sessions`` (history campaigns, ``verdict = "global"``): the alarm
    must come within this many sessions of the onset.
    """

    verdict: Verdict
    rotors: tuple[int, ...] | None = None
    within_sessions: int | None = None

    def matches(self, result: DiagnosisResult) -> bool:
        """Whether ``result`` is right: same verdict and, if given, same rotors."""
        if result.verdict is not self.verdict:
            return False
        if self.rotors is None or self.verdict is not Verdict.LOCALIZED:
            return True
        return tuple(sorted(result.rotors)) == tuple(sorted(self.rotors))

    def to_dict(self) -> dict[str, Any]:
        """``{"verdict": "localized", "rotors": [3]}`` (rotors only when given)."""
        out: dict[str, Any] = {"verdict": self.verdict.label}
        if self.rotors is not None:
            out["rotors"] = list(self.rotors)
        if self.within_sessions is not None:
            out["within_sessions"] = self.within_sessions
        return out


@dataclass(frozen=True)
class Scenario:
    """A named set of faults and the expected verdict.

    ``payload_step_kg`` (history campaigns): a declared payload added from a
    random session of each vehicle's history on.
    """

    name: str
    faults: tuple[Fault, ...]
    expect: Expectation
    payload_step_kg: float = 0.0

    def fault_arrays(
        self, n_rotors: int, params: VehicleParams = DEFAULT_PARAMS
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per-rotor ``(kt_scale, friction_nms_rad)`` of this scenario."""
        kt = np.ones(n_rotors)
        fr = np.zeros(n_rotors)
        for f in self.faults:
            b = f.friction_nms_rad
            if f.friction_frac is not None:
                b += friction_for_fraction(f.friction_frac, params)
            for r in f.rotors:
                kt[r - 1] *= f.kt
                fr[r - 1] += b
        return kt, fr

    @property
    def is_healthy(self) -> bool:
        """No fault at all."""
        return all(
            f.kt == 1.0 and f.friction_nms_rad == 0.0 and not f.friction_frac for f in self.faults
        )


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign: noise preset, session length, scenarios (baseline first), telemetry.

    ``telemetry`` names an ESC telemetry preset (:data:`sitl_sim.esc_telemetry.TELEMETRY_PRESETS`);
    ``esc_rate_hz`` and ``timestamps``, when given, override the preset's.
    ``esc_mode`` is the ESCs' control mode in the batch physics.
    """

    noise: str
    duration_s: float
    scenarios: tuple[Scenario, ...]
    telemetry: str = "ideal"
    esc_rate_hz: float | None = None
    timestamps: bool | None = None
    esc_mode: str = "speed"
    history: HistoryPlan | None = None

    @property
    def telemetry_model(self) -> EscTelemetryModel:
        """The preset with this campaign's explicit rate and stamp mode applied."""
        return TELEMETRY_PRESETS[self.telemetry].with_overrides(self.esc_rate_hz, self.timestamps)

    @property
    def baseline(self) -> Scenario:
        """The scenario that calibrates the bands."""
        return self.scenarios[0]


def _rotors(value: Any, n_rotors: int, where: str) -> tuple[int, ...]:
    if isinstance(value, str) and value.strip().lower() == "all":
        return tuple(range(1, n_rotors + 1))
    vals = value if isinstance(value, list) else [value]
    out: list[int] = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= n_rotors:
            raise ScenarioError(f'{where}: rotor must be 1..{n_rotors} or "all", got {v!r}')
        out.append(v)
    return tuple(out)


def _number(d: Mapping[str, Any], key: str, where: str, lo: float, hi: float) -> float | None:
    if key not in d:
        return None
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"{where}: {key} must be a number, got {v!r}")
    if not lo <= float(v) <= hi:
        raise ScenarioError(f"{where}: {key} = {v} outside [{lo}, {hi}]")
    return float(v)


def _parse_fault(d: Any, n_rotors: int, where: str) -> Fault:
    if not isinstance(d, Mapping):
        raise ScenarioError(f"{where}: a fault is a table like {{ rotor = 3, kt = 0.93 }}")
    unknown = set(d) - {"rotor", "kt", "friction", "friction_frac"}
    if unknown:
        raise ScenarioError(f"{where}: unknown fault key(s) {sorted(unknown)}")
    if "rotor" not in d:
        raise ScenarioError(f"{where}: fault without rotor")
    kt = _number(d, "kt", where, 0.1, 2.0)
    fr = _number(d, "friction", where, 0.0, 1.0)
    frac = _number(d, "friction_frac", where, 0.0, 1.0)
    return Fault(
        rotors=_rotors(d["rotor"], n_rotors, where),
        kt=1.0 if kt is None else kt,
        friction_nms_rad=0.0 if fr is None else fr,
        friction_frac=frac,
    )


def _parse_expect(d: Any, n_rotors: int, where: str) -> Expectation:
    if d is None:
        raise ScenarioError(f"{where}: missing expect = {{ verdict = ... }}")
    if not isinstance(d, Mapping) or "verdict" not in d:
        raise ScenarioError(f"{where}: expect must be a table with a verdict")
    try:
        verdict = Verdict.from_label(str(d["verdict"]))
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc
    if verdict is Verdict.ABORTED:
        raise ScenarioError(f"{where}: 'aborted' is not a campaign verdict")
    unknown = set(d) - {"verdict", "rotors", "within_sessions"}
    if unknown:
        raise ScenarioError(f"{where}: unknown expect key(s) {sorted(unknown)}")
    rotors = _rotors(d["rotors"], n_rotors, where) if "rotors" in d else None
    within = _number(d, "within_sessions", where, 1, 10_000)
    if within is not None and (verdict is not Verdict.GLOBAL or within != int(within)):
        raise ScenarioError(f"{where}: within_sessions is a whole number, with verdict 'global'")
    return Expectation(
        verdict,
        tuple(sorted(rotors)) if rotors is not None else None,
        None if within is None else int(within),
    )


def _parse_history(d: Any) -> HistoryPlan:
    where = "[history]"
    if not isinstance(d, Mapping):
        raise ScenarioError(f"{where} must be a table")
    unknown = set(d) - _HISTORY_KEYS
    if unknown:
        raise ScenarioError(
            f"{where}: unknown key(s) {sorted(unknown)}; known: {', '.join(sorted(_HISTORY_KEYS))}"
        )
    ints: dict[str, int] = {}
    for key, lo, hi in (
        ("sessions", 2, 10_000),
        ("onset_session", 0, 10_000),
        ("ramp_sessions", 0, 10_000),
    ):
        v = _number(d, key, where, lo, hi)
        if v is not None:
            if v != int(v):
                raise ScenarioError(f"{where}: {key} must be a whole number, got {v}")
            ints[key] = int(v)
    floats: dict[str, float] = {}
    for key, top in (
        ("temperature_c_std", 30.0),
        ("baro_alt_m_std", 2000.0),
        ("payload_kg_std", 10.0),
    ):
        x = _number(d, key, where, 0.0, top)
        if x is not None:
            floats[key] = x
    if "sessions" not in ints:
        raise ScenarioError(f"{where}: missing sessions")
    ints.setdefault("onset_session", ints["sessions"] // 2)
    try:
        kwargs: dict[str, Any] = {**ints, **floats}
        return HistoryPlan(**kwargs)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc


def parse_scenarios(data: Mapping[str, Any], n_rotors: int = 4) -> CampaignSpec:
    """Build a :class:`CampaignSpec` from parsed TOML.

    The first scenario named ``baseline`` moves to the front; without one, a
    healthy ``baseline`` is added there.
    """
    noise = str(data.get("noise", "paper"))
    if noise not in _NOISES:
        raise ScenarioError(f"noise must be one of {', '.join(_NOISES)}, got {noise!r}")
    duration = _number(data, "duration_s", "top level", 4.0, 3600.0)
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ScenarioError(
            f"top level: unknown key(s) {sorted(unknown)}; known: {', '.join(sorted(_TOP_KEYS))}"
        )
    telemetry = data.get("telemetry", "ideal")
    if not isinstance(telemetry, str) or telemetry not in TELEMETRY_PRESETS:
        raise ScenarioError(
            f"telemetry must be one of {', '.join(TELEMETRY_PRESETS)}, got {telemetry!r}"
        )
    esc_rate = _number(data, "esc_rate_hz", "top level", *ESC_RATE_RANGE_HZ)
    timestamps = data.get("timestamps")
    if timestamps is not None and not isinstance(timestamps, bool):
        raise ScenarioError(f"top level: timestamps must be true or false, got {timestamps!r}")
    esc_mode = data.get("esc_mode", "speed")
    if not isinstance(esc_mode, str) or esc_mode not in ESC_MODES:
        raise ScenarioError(f"esc_mode must be one of {', '.join(ESC_MODES)}, got {esc_mode!r}")
    raw = data.get("scenario", [])
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("no [[scenario]] tables")
    scenarios: list[Scenario] = []
    seen: set[str] = set()
    for k, s in enumerate(raw):
        if not isinstance(s, Mapping) or "name" not in s:
            raise ScenarioError(f"scenario #{k + 1}: missing name")
        name = str(s["name"])
        where = f"scenario {name!r}"
        if name in seen:
            raise ScenarioError(f"{where}: duplicate name")
        seen.add(name)
        faults_raw = s.get("faults", [])
        if not isinstance(faults_raw, list):
            raise ScenarioError(f"{where}: faults must be a list of tables")
        faults = tuple(_parse_fault(f, n_rotors, where) for f in faults_raw)
        unknown = set(s) - {"name", "faults", "expect", "payload_step_kg"}
        if unknown:
            raise ScenarioError(f"{where}: unknown key(s) {sorted(unknown)}")
        step = _number(s, "payload_step_kg", where, 0.0, 10.0)
        if step and "history" not in data:
            raise ScenarioError(f"{where}: payload_step_kg needs a [history] table")
        expect = _parse_expect(s.get("expect"), n_rotors, where)
        scenarios.append(Scenario(name, faults, expect, payload_step_kg=step or 0.0))
    idx = next((i for i, s in enumerate(scenarios) if s.name == "baseline"), None)
    if idx is None:
        scenarios.insert(0, Scenario("baseline", (), Expectation(Verdict.HEALTHY)))
    else:
        scenarios.insert(0, scenarios.pop(idx))
    if not scenarios[0].is_healthy:
        raise ScenarioError("scenario 'baseline' must have no faults")
    return CampaignSpec(
        noise,
        20.0 if duration is None else duration,
        tuple(scenarios),
        telemetry=telemetry,
        esc_rate_hz=esc_rate,
        timestamps=timestamps,
        esc_mode=esc_mode,
        history=_parse_history(data["history"]) if "history" in data else None,
    )


def load_scenarios(source: str | Path, n_rotors: int = 4) -> CampaignSpec:
    """``"paper"`` (the bundled 17), ``"history"`` (the bundled history set) or a TOML file.

    Raises
    ------
    ScenarioError
        If the file cannot be read or is malformed.
    """
    if str(source) == "paper":
        return paper_scenarios(n_rotors)
    if str(source) == "history":
        return history_scenarios(n_rotors)
    path = Path(source)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: {exc}") from exc
    return parse_scenarios(data, n_rotors)


def paper_scenarios(n_rotors: int = 4) -> CampaignSpec:
    """The 17 scenarios of docs/METHOD.md, "Test campaign"."""
    text = resources.files("sitl_sim.campaign").joinpath("paper.toml").read_text("utf-8")
    return parse_scenarios(tomllib.loads(text), n_rotors)


def history_scenarios(n_rotors: int = 4) -> CampaignSpec:
    """The bundled history set (``history.toml``: the faults that hit every rotor)."""
    text = resources.files("sitl_sim.campaign").joinpath("history.toml").read_text("utf-8")
    return parse_scenarios(tomllib.loads(text), n_rotors)
