"""Round-robin ESC telemetry: one ESC refreshed per poll, the others hold their values."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from sitl_sim.personality.esc import EscRoundRobin


@dataclass(frozen=True)
class Sample:
    time_s: float
    rpm: tuple[float, ...]
    voltage_v: tuple[float, ...]
    current_a: tuple[float, ...]
    temperature_c: tuple[float, ...]


def sample(t: float, k: float) -> Sample:
    return Sample(t, (k,) * 4, (15.0,) * 4, (k / 100,) * 4, (30.0,) * 4)


def test_one_esc_per_poll_in_turn_and_the_others_held() -> None:
    rr = EscRoundRobin(4, 10.0, sample(0.0, 1.0))
    assert rr.poll_interval_s == pytest.approx(0.025)
    assert rr.next_index == 0
    assert rr.poll(sample(0.025, 2.0)) == 0
    assert [r.rpm for r in rr.readings] == [2.0, 1.0, 1.0, 1.0]
    assert rr.poll(sample(0.05, 3.0)) == 1
    assert [r.rpm for r in rr.readings] == [2.0, 3.0, 1.0, 1.0]
    rr.poll(sample(0.075, 4.0))
    rr.poll(sample(0.1, 5.0))
    assert rr.poll(sample(0.125, 6.0)) == 0
    assert [r.count for r in rr.readings] == [3, 2, 2, 2]
    assert rr.newest_time_s == pytest.approx(0.125)


def test_consumed_charge_integrates_between_an_escs_refreshes() -> None:
    rr = EscRoundRobin(1, 1.0, Sample(0.0, (0.0,), (15.0,), (3.6,), (30.0,)))
    rr.poll(Sample(1.0, (0.0,), (15.0,), (3.6,), (30.0,)))
    assert rr.readings[0].consumed_mah == pytest.approx(1.0)  # 3.6 A for 1 s = 1 mAh


def test_rate_must_be_positive() -> None:
    with pytest.raises(ValueError):
        EscRoundRobin(4, 0.0, sample(0.0, 1.0))


def test_the_live_face_applies_a_telemetry_preset() -> None:
    """The batch presets, live: quanta, slow EDT current, simultaneous refreshes."""
    import numpy as np

    from sitl_sim.esc_telemetry import TELEMETRY_PRESETS
    from tests.sitl_sim.personality.helpers import Rig

    rig = Rig("generic", noise="realistic", esc_rate_hz=25.0)
    rig.set_rate(291, 100.0)  # ESC_STATUS

    def currents(seconds: float) -> np.ndarray:  # type: ignore[type-arg]
        mark = len(rig.gcs.received)
        rig.run(seconds)
        return np.array([m.current for m in rig.since(mark, "ESC_STATUS")])

    default = currents(1.0)
    assert not np.allclose(default * 100, np.round(default * 100))  # no quanta by default
    rig.face.set_esc_telemetry_model(TELEMETRY_PRESETS["blheli32"])
    blh = currents(1.0)
    assert np.allclose(blh * 100, np.round(blh * 100), atol=1e-6)  # cA
    rig.face.set_esc_telemetry_model(TELEMETRY_PRESETS["edt"])
    edt = currents(3.0)
    assert np.allclose(edt, np.round(edt))  # 1 A steps
    for i in range(4):  # about one current frame a second per ESC
        assert np.count_nonzero(np.diff(edt[:, i])) <= 4
