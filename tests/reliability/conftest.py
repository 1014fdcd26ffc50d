"""One flying emulator for the reliability tests, its companion link through a relay.

Session-scoped: the takeoff and the baseline calibration (two healthy sessions
on a clean link, as an operator would calibrate on the bench) are paid once.
Every test leaves the flight as it found it: relay clean and uncut, no
transform, fault parameters at their defaults, vehicle airborne in POSHOLD.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness.flight import FLIGHT_SPEEDUP, RelayFlight
from harness.relay import CLEAN

#: Simulated seconds per wall second (harness.flight.FLIGHT_SPEEDUP). History: 2 was
#: reliable on a loaded 2-core machine and 3 was not (measured before the compiled
#: physics: the emulator slipped its clock by ~1 s several times per session, the
#: excitation lost coherence and sessions went inconclusive or mislocalised).
SPEEDUP = FLIGHT_SPEEDUP

#: Session length for the tests that exercise the session's life cycle (dropout,
#: reboot, fuzz, signing) rather than its detection power: 10 s of excitation instead
#: of 20. Tests that judge a verdict's correctness use the default length.
SHORT_SESSION_TOML = "[session]\nmeasure_s = 10.0\n"


@pytest.fixture(scope="session")
def short_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, ...]:
    """CLI arguments for a short session: :data:`SHORT_SESSION_TOML`, and a state
    directory of its own without a baseline (the calibrated one holds 20 s sessions'
    spreads, which a 10 s session would not honour: the default bands apply)."""
    tmp = tmp_path_factory.mktemp("short")
    path = tmp / "short.toml"
    path.write_text(SHORT_SESSION_TOML)
    return ("--config", str(path), "--state-dir", str(tmp / "state"))


@pytest.fixture(scope="session")
def relay_flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RelayFlight]:
    """An airborne, calibrated emulator at :data:`SPEEDUP` (see module docstring)."""
    flight = RelayFlight(tmp_path_factory.mktemp("reliability"), speedup=SPEEDUP, seed=3)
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
