"""One flying emulator for the reliability tests, its companion link through a relay.

Session-scoped: the takeoff and the baseline calibration (two healthy sessions
on a clean link, as an operator would calibrate on the bench) are paid once.
Every test leaves the flight as it found it: relay clean and uncut, no
transform, fault parameters at their defaults, vehicle airborne in POSHOLD.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.harness.flight import RelayFlight
from tests.harness.relay import CLEAN


@pytest.fixture(scope="session")
def relay_flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RelayFlight]:
    """An airborne, calibrated emulator at --speedup 2 (see module docstring)."""
    flight = RelayFlight(tmp_path_factory.mktemp("reliability"), speedup=2.0, seed=3)
    try:
        flight.start_emulator()
        flight.take_off()
        cal = flight.calibrate(2)
        assert cal.rc == 0, cal.stderr[-3000:]
        yield flight
    finally:
        flight.close()


@pytest.fixture
def flight(relay_flight: RelayFlight) -> Iterator[RelayFlight]:
    """The shared flight, reset to a clean link after the test."""
    yield relay_flight
    relay_flight.relay.profile = CLEAN
    relay_flight.relay.down_profile = None
    relay_flight.relay.up_transform = relay_flight.relay.down_transform = None
    relay_flight.relay.restore()
