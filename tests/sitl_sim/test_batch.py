"""The batch engine: its record agrees with the live vehicle and carries the fault physics."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_sim.batch import (
    BatchRecord,
    BatchSpec,
    excitation_pattern,
    manufacturing_spread,
    run_hover_batch,
)
from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction
from sitl_sim.physics.core import derive


def _amp(t: np.ndarray, x: np.ndarray) -> float:
    a = np.column_stack([np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 5 * t), np.ones_like(t), t])
    c, *_ = np.linalg.lstsq(a, x, rcond=None)
    return float(np.hypot(c[0], c[1]))


@pytest.fixture(scope="module")
def record() -> BatchRecord:
    kt = np.ones((4, 4))
    fr = np.zeros((4, 4))
    kt[1, 2] = 0.9
    fr[2, 1] = friction_for_fraction(0.05)
    kt[3, :] = 0.95
    spec = BatchSpec(
        kt_scale=kt,
        friction_nms_rad=fr,
        seeds=np.zeros(4, dtype=int),
        duration_s=4.0,
        settle_s=2.0,
        manufacturing_spread=False,
    )
    return run_hover_batch(spec)


@pytest.mark.slow
def test_shapes_and_rates(record: BatchRecord) -> None:
    assert record.omega_rad_s.shape == (4, 800, 4)
    assert np.allclose(np.diff(record.t_s), 1 / 200.0)
    assert record.t_s[0] == pytest.approx(2.005)


def test_excitation_is_the_null_space_pattern() -> None:
    np.testing.assert_allclose(
        excitation_pattern(derive(DEFAULT_PARAMS)), [1, 1, -1, -1], atol=1e-12
    )


@pytest.mark.slow
def test_fault_signatures_in_the_record(record: BatchRecord) -> None:
    t = record.t_s

    def s_i(v: int, i: int) -> float:
        return _amp(t, record.current_a[v, :, i]) / _amp(t, record.omega_rad_s[v, :, i])

    healthy = [s_i(0, i) for i in range(4)]
    # A symmetric vehicle responds (almost) symmetrically: the two spin
    # directions differ only through the small yaw motion the excitation makes.
    assert max(healthy) / min(healthy) - 1 < 1e-4
    # kt-10 on rotor 3 raises its current sensitivity against rotor 4 (same pair).
    assert np.log(s_i(1, 2) / s_i(1, 3)) > 0.03
    # Friction on rotor 2: the pair score (1,2) goes negative (points at rotor 2).
    assert np.log(s_i(2, 0) / s_i(2, 1)) < -0.005
    # Mean current of the rotor with friction rises ~5 % at the same speed.
    mean_i = record.current_a[2].mean(axis=0)
    assert mean_i[1] / mean_i[0] - 1 == pytest.approx(0.05, abs=0.015)


@pytest.mark.slow
def test_same_thrust_loss_on_one_diagonal_pair_is_invisible(record: BatchRecord) -> None:
    # docs/METHOD.md, "Physical limits": kT loss on both rotors of a pair leaves them at the
    # same speed and current as the other pair. Verify it in this model.
    kt = np.ones((1, 4))
    kt[0, 0] = kt[0, 1] = 0.95
    spec = BatchSpec(
        kt_scale=kt,
        friction_nms_rad=np.zeros((1, 4)),
        seeds=np.zeros(1, dtype=int),
        duration_s=2.0,
        settle_s=3.0,
        manufacturing_spread=False,
    )
    r = run_hover_batch(spec)
    w = r.omega_rad_s[0].mean(axis=0)
    i = r.current_a[0].mean(axis=0)
    assert w[0] / w[2] == pytest.approx(1.0, abs=2e-3)
    assert i[0] / i[2] == pytest.approx(1.0, abs=5e-3)


def test_manufacturing_spread_is_seeded_and_bounded() -> None:
    a = manufacturing_spread(3, 4, 0.01)
    assert np.array_equal(a, manufacturing_spread(3, 4, 0.01))
    assert not np.array_equal(a, manufacturing_spread(4, 4, 0.01))
    assert np.all(np.abs(a - 1) <= 0.01)
