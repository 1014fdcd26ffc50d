"""End-to-end verdicts through a bad radio link (issue 6, first bullet).

20 % random loss + 5 % duplication + reordering + 30 ms +- 20 ms latency in
both directions: the verdicts for the healthy vehicle, kT x 0.9 on rotor 3 and
friction (5 % of hover torque) on rotor 2 must be the clean link's (see
tests/companion/test_service_e2e.py for the clean-link ones). One seeded run
each here (the healthy one in test_esc_and_reboot.py);
``benchmarks/bench_soak.py --link`` runs ten per verdict.
"""

from __future__ import annotations

from typing import Any

import pytest

from harness.flight import RelayFlight
from harness.relay import RADIO_BAD
from sitl_sim.params import friction_for_fraction

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

# The healthy vehicle through the same bad radio is the second session of
# test_esc_and_reboot.py's dropout test (one session less in the CI budget).
CASES = [
    ("kt3", ("SIM_M3_KT", 0.9), "localized", [3]),
    ("fric2", ("SIM_M2_FRIC", friction_for_fraction(0.05)), "localized", [2]),
]


@pytest.mark.parametrize(("name", "fault", "verdict", "rotors"), CASES, ids=[c[0] for c in CASES])
def test_verdict_survives_a_bad_radio(
    flight: RelayFlight,
    name: str,
    fault: tuple[str, float] | None,
    verdict: str,
    rotors: list[int],
) -> None:
    if fault is not None:
        flight.set_param(*fault)
    try:
        rep = diagnose_through_bad_radio(flight)
    finally:
        if fault is not None:
            flight.set_param(fault[0], 1.0 if fault[0].endswith("_KT") else 0.0)
    assert rep["verdict"] == verdict, rep
    assert rep["rotors"] == rotors


def diagnose_through_bad_radio(flight: RelayFlight) -> dict[str, Any]:
    """One full-length session through :data:`RADIO_BAD`; checks the link was that bad."""
    flight.relay.profile = RADIO_BAD
    before = flight.relay.stats("up")
    run = flight.diagnose()
    up = flight.relay.stats("up")
    judged = up.received - before.received
    assert judged > 1000
    assert 0.15 < (up.lost - before.lost) / judged < 0.25
    assert 0.03 < (up.duplicated - before.duplicated) / judged < 0.07
    assert up.late > before.late
    assert "Traceback" not in run.stderr
    return run.report
