"""Allocation and null-space projection, for the quad and for larger layouts."""

import math

import numpy as np
import pytest

from sitl_sim.control.mixer import (
    allocation,
    controlled_rows,
    effectiveness_matrix,
    null_space,
    project_offsets,
)
from sitl_sim.params import DEFAULT_PARAMS, VehicleParams


def test_quad_null_space_is_the_yaw_pattern() -> None:
    n = null_space(controlled_rows(DEFAULT_PARAMS))
    assert n.shape == (4, 1)
    v = n[:, 0] / np.max(np.abs(n[:, 0]))
    v = v * np.sign(v[0])
    np.testing.assert_allclose(v, [1, 1, -1, -1], atol=1e-12)


def test_quad_rows_match_method() -> None:
    m = controlled_rows(DEFAULT_PARAMS)
    arm = DEFAULT_PARAMS.airframe.arm_length_m * math.sqrt(0.5)
    np.testing.assert_allclose(m[0], arm * np.array([-1, 1, 1, -1]))
    np.testing.assert_allclose(m[1], arm * np.array([1, -1, 1, -1]))
    np.testing.assert_allclose(m[2], [1, 1, 1, 1])


def test_full_allocation_inverts_effectiveness() -> None:
    a = allocation(DEFAULT_PARAMS)
    b = effectiveness_matrix(DEFAULT_PARAMS)
    np.testing.assert_allclose(b @ np.array(a.full), np.eye(4), atol=1e-9)


def _hexa() -> VehicleParams:
    r = 0.275
    xy = tuple(
        (r * math.cos(math.radians(30 + 60 * k)), r * math.sin(math.radians(30 + 60 * k)))
        for k in range(6)
    )
    return VehicleParams(rotor_xy_m=xy, rotor_spin=(1, -1, 1, -1, 1, -1))


def test_hexa_has_a_larger_null_space_with_the_same_code() -> None:
    p = _hexa()
    n_rel = null_space(controlled_rows(p))
    assert n_rel.shape == (6, 3)
    # With yaw controlled too, a hexa keeps a two-dimensional null space (paper 6.3).
    n_full = null_space(effectiveness_matrix(p))
    assert n_full.shape == (6, 2)
    np.testing.assert_allclose(controlled_rows(p) @ n_rel, 0.0, atol=1e-12)


def test_projection_removes_roll_pitch_thrust_and_clips() -> None:
    a = allocation(DEFAULT_PARAMS)
    m = controlled_rows(DEFAULT_PARAMS)
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.normal(0, 0.2, 4)
        y = project_offsets(x, a, 0.08)
        np.testing.assert_allclose(m @ y, 0.0, atol=1e-12)
        assert np.linalg.norm(y) <= np.linalg.norm(np.clip(x, -0.08, 0.08)) + 1e-12
        assert np.all(np.abs(y) <= 0.08 + 1e-12)


def test_projection_keeps_a_pure_null_vector_and_zeroes_nan() -> None:
    a = allocation(DEFAULT_PARAMS)
    x = np.array([0.01, 0.01, -0.01, -0.01])
    np.testing.assert_allclose(project_offsets(x, a, 0.08), x, atol=1e-15)
    y = project_offsets([math.nan, math.inf, 0.0, 0.0], a, 0.08)
    assert np.all(np.isfinite(y))
    with pytest.raises(ValueError):
        project_offsets([0.0, 0.0, 0.0], a, 0.08)
