"""Live and batch physics give the same current AC/DC ratio; the 200 Hz samples alias it.

docs/DIAGNOSIS.md ("In flight"): the live ratio scattered 0.9-1.7 % from flight to
flight against 0.36-0.5 % in the batch histories. Measured with
harness/acdc_alias.py: seen at every physics step, the live vehicle
(offsets as the companion sends them, 60 Hz zero-order hold, taken at the
emulator's ~4 ms ticks) and the batch (a sine per step) agree within 0.08 % at
two densities and two charges; at the 200 Hz instantaneous samples the live
ratio moves by -8 % to +6 % with the offset steps' timing against the
sample grid, and by at most 0.12 % with the air and the charge.
"""

from __future__ import annotations

import math

import pytest

from harness.acdc_alias import fly_batch, fly_live
from sitl_sim.params import Environment

ENVS = (Environment(baro_alt_m=0.0), Environment(baro_alt_m=1500.0))  # ln rho 0, -0.181
SOCS = (1.0, 0.75)
MEASURE_S = 10.0
#: |live - batch| in ln ratio at full rate: 0.08 % measured at 20 s (the study), doubled.
FULL_RATE_TOL = 0.002


@pytest.fixture(scope="module")
def batch_ratios() -> dict[tuple[float, float], float]:
    cases = [(e, s) for e in ENVS for s in SOCS]
    got = fly_batch([c[0] for c in cases], [c[1] for c in cases], measure_s=MEASURE_S)
    return {(e.baro_alt_m, s): r for (e, s), r in zip(cases, got, strict=True)}


@pytest.mark.parametrize("soc", SOCS)
@pytest.mark.parametrize("env", ENVS, ids=("rho0", "alt1500"))
def test_live_ratio_at_every_step_is_the_batch_ratio(
    env: Environment, soc: float, batch_ratios: dict[tuple[float, float], float]
) -> None:
    # 4.2 ms: a 2.1 ms wall tick at --speedup 2 (sitl_sim/emulator.py, TICK_WALL_S).
    live = fly_live(env, soc, tick_ms=4.2, measure_s=MEASURE_S).ratios()
    batch = batch_ratios[(env.baro_alt_m, soc)]
    assert live["full"] == pytest.approx(batch, abs=FULL_RATE_TOL)
    assert live["avg"] == pytest.approx(batch, abs=FULL_RATE_TOL)


def test_instantaneous_samples_alias_the_offset_staircase(
    batch_ratios: dict[tuple[float, float], float],
) -> None:
    # The offsets changed on a 4 ms grid that beats with the 5 ms samples: the
    # current's kick at each step (the speed ESC's feed-forward and P gain act at
    # once, sitl_sim/physics/kernel.py rotor_step) and the held command are seen
    # at a fixed pattern of delays, which lands on 5 Hz. Seen at every step the
    # same flight is the batch's ratio.
    env, soc = ENVS[0], SOCS[0]
    live = fly_live(env, soc, tick_ms=4.0, measure_s=MEASURE_S).ratios()
    batch = batch_ratios[(env.baro_alt_m, soc)]
    assert live["full"] == pytest.approx(batch, abs=FULL_RATE_TOL)
    assert abs(live["inst"] - batch) > 0.02
    assert math.isfinite(live["avg"])
