"""The flat layout of the one model's state, inputs and constants, and its compiler.

The model (:mod:`sitl_sim.physics.kernel`, the plant; :mod:`sitl_sim.control.cascade`,
the flight controller) keeps every quantity in flat float vectors:

* the state ``x``: :data:`STATE_SCALARS`, then :data:`ROTOR_FIELDS`, ``n`` values
  each (one vector per vehicle; a row of an ``(N, NX)`` array in a batch);
* the inputs ``u``: :data:`INPUT_SCALARS`, then :data:`INPUT_ROTOR_FIELDS`;
* the constants ``c`` (:data:`CONSTANTS`, from :class:`~sitl_sim.physics.core.Derived`)
  and the per-rotor table ``g`` (:data:`ROTOR_CONSTANTS` for each rotor in turn).

:func:`jit` compiles a function of the model with numba (nopython, no fast-math,
cached on disk) when numba is installed and ``ROTOR_HEALTH_JIT`` is not ``0``;
otherwise it returns the function unchanged, and the same source runs in CPython
(on lists of floats, which is what makes the interpreted path tolerable).
:func:`ijit` is :func:`jit` for a function numba inlines into its callers.

The on-disk cache lives under ``$XDG_CACHE_HOME/rotor-health/numba/<fingerprint>``
(``~/.cache`` by default; ``NUMBA_CACHE_DIR`` wins when set), the fingerprint a
hash of the model's source files and numba's version: numba checks only the
timestamp of the file a cached function is defined in, so a change to a
function it calls from another file would otherwise run stale machine code.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, TypeVar, cast

__all__ = [
    "COMPILED",
    "CONSTANTS",
    "INPUT_ROTOR_FIELDS",
    "INPUT_SCALARS",
    "ROTOR_CONSTANTS",
    "ROTOR_FIELDS",
    "STATE_SCALARS",
    "cache_dir",
    "clip",
    "ijit",
    "input_size",
    "jit",
    "pjit",
    "prange",
    "state_size",
]

#: Scalar state, in vector order (see :class:`sitl_sim.physics.core.CoreState`).
STATE_SCALARS = (
    "px",
    "py",
    "pz",
    "vx",
    "vy",
    "vz",
    "qw",
    "qx",
    "qy",
    "qz",
    "p",
    "q",
    "r",
    "esc_on",
    "soc",
    "v_bus",
    "int_vx",
    "int_vy",
    "int_vz",
    "int_p",
    "int_q",
    "int_r",
    "prev_p",
    "prev_q",
    "prev_r",
    "rate_sp_p",
    "rate_sp_q",
    "rate_sp_r",
    "roll_sp",
    "pitch_sp",
    "thrust_sp",
    "att_roll",
    "att_pitch",
    "att_yaw",
    "step_count",
    "t_s",
)
#: Per-rotor state, ``n`` values each after the scalars.
ROTOR_FIELDS = (
    "w",
    "esc_int",
    "i_ph",
    "i_dc",
    "q_dc_as",
    "u_int_s",
    "temp_c",
    "inv_rw",
    "kt",
    "b",
    "u",
    "u_cmd",
)
INPUT_SCALARS = (
    "armed",
    "flying",
    "x_sp_m",
    "y_sp_m",
    "z_sp_m",
    "yaw_sp_rad",
    "yaw_release",
    "yaw_rate_ff_rad_s",
    "density_ratio",
    "payload_kg",
    "ambient_offset_k",
)
INPUT_ROTOR_FIELDS = ("offsets", "kt_scale", "friction_nms_rad")
#: Scalar constants (names of :class:`~sitl_sim.physics.core.Derived` fields, and
#: the first two of ``rotor_consts``' ESC gains unpacked).
CONSTANTS = (
    "n",
    "dt_s",
    "slow_every",
    "rate_every",
    "attitude_every",
    "position_every",
    "mass_kg",
    "ixx",
    "iyy",
    "izz",
    "dt_ixx",
    "dt_iyy",
    "dt_izz",
    "izz_m_iyy",
    "ixx_m_izz",
    "iyy_m_ixx",
    "c_lin",
    "c_quad",
    "c_rot_x",
    "c_rot_y",
    "c_rot_z",
    "kt_nom",
    "kq",
    "ke",
    "r20",
    "tempco",
    "b0",
    "w_max",
    "idle",
    "esc_kp",
    "esc_ki_dt",
    "dt_j",
    "esc_q_w",
    "esc_r",
    "esc_ksw",
    "c_th",
    "r_th",
    "t_amb",
    "cells",
    "ocv0",
    "ocv1",
    "ocv2",
    "ocv3",
    "r_int",
    "capacity_as",
    "esc_duty",
    "duty_c1",
    "duty_c2",
    "rate_kp_x",
    "rate_kp_y",
    "rate_kp_z",
    "rate_ki_x",
    "rate_ki_y",
    "rate_ki_z",
    "rate_kd_x",
    "rate_kd_y",
    "rate_kd_z",
    "att_kp_x",
    "att_kp_y",
    "att_kp_z",
    "max_tilt",
    "pos_kp_xy",
    "pos_kp_z",
    "vel_kp_xy",
    "vel_ki_xy",
    "vel_kp_z",
    "vel_ki_z",
    "vmax_xy",
    "vmax_up",
    "vmax_down",
    "gravity",
)
#: Per rotor: -y, x, spin, -spin J, the full allocation row (roll, pitch, yaw,
#: thrust) and the yaw-released row (roll, pitch, thrust).
ROTOR_CONSTANTS = (
    "neg_y",
    "x",
    "spin",
    "neg_sj",
    "a0",
    "a1",
    "a2",
    "a3",
    "r0",
    "r1",
    "r2",
)

# Indices, written out as module constants (numba freezes globals at compile time).
(
    PX,
    PY,
    PZ,
    VX,
    VY,
    VZ,
    QW,
    QX,
    QY,
    QZ,
    P,
    Q,
    R,
    ESC_ON,
    SOC,
    V_BUS,
    INT_VX,
    INT_VY,
    INT_VZ,
    INT_P,
    INT_Q,
    INT_R,
    PREV_P,
    PREV_Q,
    PREV_R,
    RATE_SP_P,
    RATE_SP_Q,
    RATE_SP_R,
    ROLL_SP,
    PITCH_SP,
    THRUST_SP,
    ATT_ROLL,
    ATT_PITCH,
    ATT_YAW,
    STEP_COUNT,
    T_S,
) = range(len(STATE_SCALARS))
NS = len(STATE_SCALARS)
(F_W, F_ESC_INT, F_I_PH, F_I_DC, F_Q_DC, F_U_INT, F_TEMP, F_INV_RW, F_KT, F_B, F_U, F_U_CMD) = (
    range(len(ROTOR_FIELDS))
)
(
    ARMED,
    FLYING,
    X_SP,
    Y_SP,
    Z_SP,
    YAW_SP,
    YAW_RELEASE,
    YAW_RATE_FF,
    DENSITY,
    PAYLOAD,
    AMBIENT,
) = range(len(INPUT_SCALARS))
NU = len(INPUT_SCALARS)
(I_OFF, I_KT, I_FRIC) = range(len(INPUT_ROTOR_FIELDS))
(
    C_N,
    C_DT,
    C_SLOW_EVERY,
    C_RATE_EVERY,
    C_ATT_EVERY,
    C_POS_EVERY,
    C_MASS,
    C_IXX,
    C_IYY,
    C_IZZ,
    C_DT_IXX,
    C_DT_IYY,
    C_DT_IZZ,
    C_IZZ_M_IYY,
    C_IXX_M_IZZ,
    C_IYY_M_IXX,
    C_LIN,
    C_QUAD,
    C_ROT_X,
    C_ROT_Y,
    C_ROT_Z,
    C_KT_NOM,
    C_KQ,
    C_KE,
    C_R20,
    C_TEMPCO,
    C_B0,
    C_W_MAX,
    C_IDLE,
    C_ESC_KP,
    C_ESC_KI_DT,
    C_DT_J,
    C_ESC_Q_W,
    C_ESC_R,
    C_ESC_KSW,
    C_TH,
    C_R_TH,
    C_T_AMB,
    C_CELLS,
    C_OCV0,
    C_OCV1,
    C_OCV2,
    C_OCV3,
    C_R_INT,
    C_CAPACITY,
    C_ESC_DUTY,
    C_DUTY_C1,
    C_DUTY_C2,
    C_RATE_KP_X,
    C_RATE_KP_Y,
    C_RATE_KP_Z,
    C_RATE_KI_X,
    C_RATE_KI_Y,
    C_RATE_KI_Z,
    C_RATE_KD_X,
    C_RATE_KD_Y,
    C_RATE_KD_Z,
    C_ATT_KP_X,
    C_ATT_KP_Y,
    C_ATT_KP_Z,
    C_MAX_TILT,
    C_POS_KP_XY,
    C_POS_KP_Z,
    C_VEL_KP_XY,
    C_VEL_KI_XY,
    C_VEL_KP_Z,
    C_VEL_KI_Z,
    C_VMAX_XY,
    C_VMAX_UP,
    C_VMAX_DOWN,
    C_G,
) = range(len(CONSTANTS))
NG = len(ROTOR_CONSTANTS)
(G_NEG_Y, G_X, G_SPIN, G_NEG_SJ, G_A0, G_A1, G_A2, G_A3, G_R0, G_R1, G_R2) = range(NG)


def state_size(n_rotors: int) -> int:
    """Length of the state vector of a vehicle with ``n_rotors`` rotors."""
    return NS + len(ROTOR_FIELDS) * n_rotors


def input_size(n_rotors: int) -> int:
    """Length of the input vector of a vehicle with ``n_rotors`` rotors."""
    return NU + len(INPUT_ROTOR_FIELDS) * n_rotors


#: The files whose source the compiled model is made of (the cache's fingerprint).
MODEL_SOURCES = (
    Path(__file__),
    Path(__file__).with_name("kernel.py"),
    Path(__file__).parents[1] / "control" / "cascade.py",
)


def _jit_wanted() -> bool:
    return os.environ.get("ROTOR_HEALTH_JIT", "1").strip().lower() not in ("0", "no", "false")


def cache_dir(numba_version: str, sources: tuple[Path, ...] = MODEL_SOURCES) -> Path:
    """Where the compiled model is cached for this source and this numba.

    ``sources``: the files hashed (the model's, :data:`MODEL_SOURCES`).
    """
    h = hashlib.sha256(numba_version.encode())
    for path in sources:
        h.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "rotor-health" / "numba" / h.hexdigest()[:16]


_F = TypeVar("_F", bound=Callable[..., Any])


class _Decorator(Protocol):
    def __call__(self, f: _F, /) -> _F: ...


jit: _Decorator
pjit: _Decorator
ijit: _Decorator
prange: Callable[..., Any]
try:  # The compiler is a dependency of the emulator's extra, not of the service.
    if not _jit_wanted():
        raise ImportError("ROTOR_HEALTH_JIT=0")
    import numba as _numba

    if not os.environ.get("NUMBA_CACHE_DIR"):
        setattr(_numba.config, "CACHE_DIR", str(cache_dir(_numba.__version__)))  # noqa: B010
    #: True when the model's functions are compiled by numba.
    COMPILED = True
    # A dispatcher is called like the function it compiles (numba's stubs say Dispatcher).
    jit = cast(_Decorator, _numba.njit(cache=True, nogil=True, error_model="numpy"))
    pjit = cast(_Decorator, _numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy"))
    # Inlined into the caller by numba: the step's parts (the controller's loops, the
    # slow update, a rotor's step, the mixer), called from the step loop, each call
    # passing its arrays (numba's calling convention: seven words per array) and
    # checking a status; LLVM inlined some of them, not all.
    ijit = cast(
        _Decorator,
        _numba.njit(cache=True, nogil=True, error_model="numpy", inline="always"),
    )
    prange = _numba.prange
except ImportError:
    COMPILED = False

    def jit(f: _F, /) -> _F:
        """The function itself: no compiler."""
        return f

    pjit = jit
    ijit = jit
    prange = range


@jit
def clip(v: float, lo: float, hi: float) -> float:
    """``v`` limited to [lo, hi]."""
    return lo if v < lo else (hi if v > hi else v)
