"""The live telemetry gives the batch's current AC/DC ratio at any tick timing.

docs/DIAGNOSIS.md ("In flight"): the live ratio scattered 0.9-1.7 % from flight to
flight against 0.36-0.5 % in the batch histories. Measured with
harness/acdc_alias.py: the live vehicle (offsets as the companion sends them,
60 Hz zero-order hold, taken at the emulator's ~4 ms ticks) and the batch (a
sine per step) have the same physics (within 0.08 % seen at every step), but
the 200 Hz reports carried instantaneous values, which aliased the offset
staircase onto 5 Hz by the ticks' timing against the report grid (-8 % to
+6 %). The reports now carry each interval's mean current and command
(``SimVehicle.esc_report``, ``reported_outputs``; the batch records the same
means), and the live ratio is the batch's within 0.1 % at every tick timing.
"""

from __future__ import annotations

import pytest

from harness.acdc_alias import fly_batch, fly_live
from sitl_sim.params import Environment

ENVS = (Environment(baro_alt_m=0.0), Environment(baro_alt_m=1500.0))  # ln rho 0, -0.181
SOCS = (1.0, 0.75)
MEASURE_S = 10.0
#: |live - batch| in ln ratio at full rate: 0.08 % measured at 20 s (the study), doubled.
FULL_RATE_TOL = 0.002
#: |live reports - batch| in ln ratio: at most 0.10 % measured (ticks locked to
#: 4.0 ms; <= 0.03 % at 4.1-4.4 ms and at the first step after each offset is
#: due), tripled.
REPORT_TOL = 0.003


@pytest.fixture(scope="module")
def batch_ratios() -> dict[tuple[float, float], float]:
    cases = [(e, s) for e in ENVS for s in SOCS]
    got = fly_batch([c[0] for c in cases], [c[1] for c in cases], measure_s=MEASURE_S)
    return {(e.baro_alt_m, s): r for (e, s), r in zip(cases, got, strict=True)}


# 4.0 ms: ticks locked to the vehicle's steps, the worst aliasing of instantaneous
# samples (+6 %); 4.2 ms: a 2.1 ms wall tick at --speedup 2
# (sitl_sim/emulator.py, TICK_WALL_S).
@pytest.mark.parametrize("tick_ms", (4.0, 4.2))
@pytest.mark.parametrize("soc", SOCS)
@pytest.mark.parametrize("env", ENVS, ids=("rho0", "alt1500"))
def test_live_reports_give_the_batch_ratio(
    env: Environment, soc: float, tick_ms: float, batch_ratios: dict[tuple[float, float], float]
) -> None:
    live = fly_live(env, soc, tick_ms=tick_ms, measure_s=MEASURE_S).ratios()
    batch = batch_ratios[(env.baro_alt_m, soc)]
    assert live["report"] == pytest.approx(batch, abs=REPORT_TOL)
    assert live["full"] == pytest.approx(batch, abs=FULL_RATE_TOL)


@pytest.mark.parametrize("tick_ms", (0.0, 4.1))
def test_live_reports_give_the_batch_ratio_at_other_tick_timings(
    tick_ms: float, batch_ratios: dict[tuple[float, float], float]
) -> None:
    # 0: each offset taken at the first physics step after it is due (no ticks).
    env, soc = ENVS[0], SOCS[0]
    live = fly_live(env, soc, tick_ms=tick_ms, measure_s=MEASURE_S).ratios()
    assert live["report"] == pytest.approx(batch_ratios[(env.baro_alt_m, soc)], abs=REPORT_TOL)


def test_instantaneous_samples_would_alias_the_offset_staircase(
    batch_ratios: dict[tuple[float, float], float],
) -> None:
    # Why the reports are means: the offsets changed on a 4 ms grid that beats
    # with the 5 ms samples; the current's kick at each step (the speed ESC's
    # feed-forward and P gain act at once, sitl_sim/physics/kernel.py
    # rotor_step) and the held command, seen at a fixed pattern of delays,
    # land on 5 Hz. The mean current alone is not enough: the held command's
    # instantaneous samples still alias.
    env, soc = ENVS[0], SOCS[0]
    live = fly_live(env, soc, tick_ms=4.0, measure_s=MEASURE_S).ratios()
    batch = batch_ratios[(env.baro_alt_m, soc)]
    assert abs(live["inst"] - batch) > 0.02
    assert abs(live["imean"] - batch) > 0.005
    assert live["report"] == pytest.approx(batch, abs=REPORT_TOL)
