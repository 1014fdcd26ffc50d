"""End-to-end verdicts through a bad radio link (issue 6, first bullet).

20 % random loss + 5 % duplication + reordering + 30 ms +- 20 ms latency in
both directions: the verdicts for the healthy vehicle, kT x 0.9 on rotor 3 and
friction (5 % of hover torque) on rotor 2 must be the clean link's (see
tests/companion/test_service_e2e.py for the clean-link ones). One seeded run
each here; ``benchmarks/bench_soak.py --link`` runs ten per verdict.
"""

from __future__ import annotations

import pytest

from sitl_sim.params import friction_for_fraction
from tests.harness.flight import RelayFlight
from tests.harness.relay import RADIO_BAD

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

CASES = [
    ("healthy", None, "healthy", []),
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
    flight.relay.profile = RADIO_BAD
    before = flight.relay.stats("up")
    if fault is not None:
        flight.set_param(*fault)
    try:
        run = flight.diagnose()
    finally:
        if fault is not None:
            flight.set_param(fault[0], 1.0 if fault[0].endswith("_KT") else 0.0)
    rep = run.report
    up = flight.relay.stats("up")
    # The link really was bad while the session ran.
    judged = up.received - before.received
    assert judged > 1000
    assert 0.15 < (up.lost - before.lost) / judged < 0.25
    assert up.late > before.late
    assert rep["verdict"] == verdict, (rep, run.stderr[-2000:])
    assert rep["rotors"] == rotors
    assert "Traceback" not in run.stderr
