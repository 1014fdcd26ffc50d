"""Control allocation (mixer) and null-space projection of excitation offsets.

The allocation matrix ``B`` maps per-rotor thrusts f [N] to the body's
[roll torque, pitch torque, yaw torque, total thrust]:

    roll_i  = -y_i            (FRD body: a rotor on the right, y > 0, rolls left)
    pitch_i = +x_i
    yaw_i   = s_i kQ / kT     (reaction torque per newton of thrust; s_i = +1 CCW)
    thrust_i = 1

For the quad-X in docs/INTERFACES.md order this gives roll l*[-1, +1, +1, -1], pitch
l*[+1, -1, +1, -1] (l = arm x cos 45 deg), exactly docs/METHOD.md, "Null-space excitation".

With yaw released, the controlled outputs are the rows roll, pitch, thrust
(``M``, 3 x n). Its null space is computed by SVD, not hard-coded, so the same
code serves hexa- and octocopters (larger null spaces). For the quad it is
spanned by [+1, +1, -1, -1] / 2.

Offsets arrive in normalised command units. Near hover every rotor's thrust
responds to a command change with the same slope (2 kT w0 w_max), so the null
space in command space is that of ``M``; a faulted rotor changes its slope by a
few percent, and the attitude loop absorbs that residual.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sitl_sim.params import VehicleParams

__all__ = ["Allocation", "allocation", "controlled_rows", "null_space", "project_offsets"]


@dataclass(frozen=True)
class Allocation:
    """Mixer matrices as nested tuples of floats (fast in the scalar model path).

    ``full[i]`` = rotor i's thrust per unit (roll, pitch, yaw, thrust) demand;
    ``reduced[i]`` = its thrust per unit (roll, pitch, thrust) demand with yaw released;
    ``null_basis`` = orthonormal basis of the null space of the reduced rows (n x k).
    """

    full: tuple[tuple[float, float, float, float], ...]
    reduced: tuple[tuple[float, float, float], ...]
    null_basis: tuple[tuple[float, ...], ...]
    effectiveness: tuple[tuple[float, ...], ...]


def effectiveness_matrix(params: VehicleParams) -> NDArray[np.float64]:
    """The 4 x n matrix B (rows roll, pitch, yaw, thrust) of the vehicle."""
    pp = params.propulsion
    yaw_per_n = pp.k_torque_nm_per_rad2_s2 / pp.k_thrust_n_per_rad2_s2
    cols = []
    for (x, y), s in zip(params.rotor_xy_m, params.rotor_spin, strict=True):
        cols.append([-y, x, s * yaw_per_n, 1.0])
    return np.array(cols, dtype=float).T


def controlled_rows(params: VehicleParams) -> NDArray[np.float64]:
    """``M``: the roll, pitch and thrust rows of B (3 x n), what DIAG_HOVER still controls."""
    return effectiveness_matrix(params)[[0, 1, 3], :]


def null_space(m: NDArray[np.float64], rtol: float = 1e-10) -> NDArray[np.float64]:
    """Orthonormal basis (n x k) of the null space of ``m``, by SVD."""
    _, sv, vt = np.linalg.svd(m)
    rank = int(np.sum(sv > rtol * max(sv[0], 1e-300)))
    return np.asarray(vt[rank:].T, dtype=float)


def allocation(params: VehicleParams) -> Allocation:
    """Compute the full and yaw-released allocations and the null-space basis."""
    b = effectiveness_matrix(params)
    full = np.linalg.pinv(b)
    m = b[[0, 1, 3], :]
    reduced = np.linalg.pinv(m)
    basis = null_space(m)
    return Allocation(
        full=tuple(tuple(float(v) for v in row) for row in full),  # type: ignore[misc]
        reduced=tuple(tuple(float(v) for v in row) for row in reduced),  # type: ignore[misc]
        null_basis=tuple(tuple(float(v) for v in row) for row in basis),
        effectiveness=tuple(tuple(float(v) for v in row) for row in b),
    )


def project_offsets(
    offsets: NDArray[np.float64] | list[float] | tuple[float, ...],
    alloc: Allocation,
    max_amp: float,
) -> NDArray[np.float64]:
    """Clip each offset to +-``max_amp``, then project onto the null space.

    Clipping first bounds what any input can do; projecting second removes every
    roll, pitch and thrust component, so the result can only excite the null
    space. The projection never increases a vector's norm, so the result stays
    within the clip bound's norm as well.
    """
    x = np.asarray(offsets, dtype=float)
    if x.shape != (len(alloc.null_basis),):
        raise ValueError(f"expected {len(alloc.null_basis)} offsets, got shape {x.shape}")
    x = np.where(np.isfinite(x), x, 0.0)
    x = np.clip(x, -max_amp, max_amp)
    n = np.asarray(alloc.null_basis, dtype=float)
    if n.size == 0:
        return np.zeros(x.shape, dtype=np.float64)
    return np.asarray(n @ (n.T @ x), dtype=float)
