"""The companion end to end on ESC telemetry refreshed 25 times a second per ESC.

Real parts: ``quad-sitl run --esc-rate 25`` (each ESC refreshed round-robin at
25 Hz, the others' values held in every ESC_STATUS), a pymavlink ground station
flying it, the ``rotor-health`` CLI on a real UDP link. The gate measures the
fresh-sample rates, plans a 3.3 Hz excitation (docs/DIAGNOSIS.md, "Excitation
planned from the telemetry's rate"), calibrates there and names a weak rotor.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.diagnosis.plan import samples_needed
from harness.flight import RelayFlight

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture
def flight(tmp_path: Path) -> Iterator[RelayFlight]:
    f = RelayFlight(tmp_path, seed=3, extra_args=("--esc-rate", "25"))
    try:
        f.start_emulator()
        f.take_off()
        yield f
    finally:
        f.close()


def test_25_hz_esc_telemetry_plans_a_lower_frequency_and_localises_a_weak_rotor(
    flight: RelayFlight,
) -> None:
    cal = flight.calibrate(sessions=5)
    assert cal.rc == 0, cal.stderr[-2000:]
    flight.set_param("SIM_M3_KT", 0.9)
    try:
        weak = flight.diagnose()
    finally:
        flight.set_param("SIM_M3_KT", 1.0)
    assert weak.rc == 0, weak.stderr[-2000:]
    rep = weak.report
    assert (rep["verdict"], rep["rotors"]) == ("localized", [3]), rep["text"]
    exc = rep["excitation"]
    rates = exc["esc_rate_hz"]
    assert all(23.0 < r < 27.0 for r in rates), rates
    # Pinned at the calibration's frequency, planned from about 25 Hz per ESC.
    assert exc["frequency_hz"] == pytest.approx(25.0 * 10 / samples_needed(5.0, 10), rel=0.06)
    assert "excitation at 3.3 Hz" in weak.stderr
    print(f"generic 25 Hz kT x0.9 rotor 3: {rep['text']} | {exc}")
