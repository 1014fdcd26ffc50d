"""The environment of a session in its report: metadata -> JSON, text, and the CLI's payload."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from datetime import UTC, datetime

import pytest

from companion.cli import _build_parser, _config_from
from companion.config import parse_config
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.errors import ConfigError
from companion.reports import environment_of, environment_text, session_report_from

T0 = datetime(2026, 12, 1, 12, 0, tzinfo=UTC)


@dataclass(frozen=True)
class _Meta:
    trigger: str = "cli"
    bus_voltage_mean_v: float = 15.1
    temperature_mean_c: tuple[float, ...] = (35.0,) * 4
    air_pressure_mean_pa: float = 95461.0
    air_temperature_mean_c: float = 22.5
    air_density_mean_kg_m3: float = 1.1218
    air_density_source: str = "baro"


@dataclass(frozen=True)
class _Report:
    result: DiagnosisResult
    metadata: _Meta
    features: object | None = None


def test_environment_reaches_the_json_report_and_the_text() -> None:
    result = DiagnosisResult(Verdict.HEALTHY, s12=0.01, s34=0.0, cm=None, windows_used=7)
    rep = session_report_from(
        _Report(result, _Meta()), vehicle="sys1", started_utc=T0, finished_utc=T0, payload_kg=0.2
    )
    env = json.loads(json.dumps(rep.mqtt_payload(), allow_nan=False))["environment"]
    assert env == {
        "air_density_kg_m3": 1.1218,
        "air_pressure_pa": 95461.0,
        "air_temperature_c": 22.5,
        "density_source": "baro",
        "payload_kg": 0.2,
    }
    assert "air, load: density 1.122 kg/m^3 (954.6 hPa, 22.5 C); payload 0.20 kg" in (
        rep.render_text()
    )


def test_unknown_environment_is_empty_and_nan_is_null() -> None:
    assert environment_of(_Meta(air_density_mean_kg_m3=math.nan)) == {}
    env = environment_of(_Meta(air_density_mean_kg_m3=math.nan), 0.0)
    assert env["payload_kg"] == 0.0 and math.isnan(env["air_density_kg_m3"])
    assert environment_text(env) == "payload 0.00 kg"
    assert environment_text({}) == ""


def _args(*argv: str) -> argparse.Namespace:
    return _build_parser().parse_args(["diagnose", *argv])


def test_payload_from_the_config_and_the_flag() -> None:
    assert parse_config("[vehicle]\npayload_kg = 0.5\n").vehicle.payload_kg == 0.5
    assert _config_from(_args()).vehicle.payload_kg == 0.0
    assert _config_from(_args("--payload-kg", "0.35")).vehicle.payload_kg == pytest.approx(0.35)
    with pytest.raises(ConfigError, match="payload_kg"):
        _config_from(_args("--payload-kg", "-1"))
