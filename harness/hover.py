"""The physics tests' and benchmarks' hover: the model's inputs of a vehicle holding its spot.

:func:`hover_inputs` builds :class:`~sitl_sim.physics.core.CoreInputs` armed and
flying, holding ``(0, 0, -altitude_m)`` (NED) at heading ``yaw_sp_rad``, with no
excitation offsets; the faults, the yaw release, the yaw-rate feed-forward and
the environment are the caller's. Any of them may be a per-vehicle array (a
batch's inputs), as :class:`~sitl_sim.physics.core.CoreInputs` takes them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from sitl_sim.physics.core import CoreInputs

__all__ = ["hover_inputs"]

#: A scalar input, or one value per vehicle of a batch.
Value = float | NDArray[np.float64]


def hover_inputs(
    n_rotors: int = 4,
    *,
    altitude_m: float = 5.0,
    yaw_sp_rad: Value = 0.0,
    yaw_release: Value = 1.0,
    kt_scale: Sequence[Value] | None = None,
    friction_nms_rad: Sequence[Value] | None = None,
    yaw_rate_ff_rad_s: Value = 0.0,
    density_ratio: Value = 1.0,
    payload_kg: Value = 0.0,
    ambient_offset_k: Value = 0.0,
) -> CoreInputs:
    """The inputs of a hover at ``altitude_m`` [m] with ``n_rotors`` rotors.

    ``kt_scale`` and ``friction_nms_rad``: one value (or per-vehicle array) per
    rotor; None: healthy rotors (1 and 0 [N m s/rad]). ``yaw_release`` 1 (the
    default) is DIAG_HOVER's yaw-released allocation.
    """
    return CoreInputs(
        armed=1.0,
        flying=1.0,
        x_sp_m=0.0,
        y_sp_m=0.0,
        z_sp_m=-altitude_m,
        yaw_sp_rad=yaw_sp_rad,
        yaw_release=yaw_release,
        offsets=[0.0] * n_rotors,
        kt_scale=list(kt_scale) if kt_scale is not None else [1.0] * n_rotors,
        friction_nms_rad=(
            list(friction_nms_rad) if friction_nms_rad is not None else [0.0] * n_rotors
        ),
        yaw_rate_ff_rad_s=yaw_rate_ff_rad_s,
        density_ratio=density_ratio,
        payload_kg=payload_kg,
        ambient_offset_k=ambient_offset_k,
    )
