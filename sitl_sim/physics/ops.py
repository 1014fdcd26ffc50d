"""Array back-ends for the one physics model.

The model in :mod:`sitl_sim.physics.core` is written once, in element-wise
arithmetic on per-quantity variables. Run with :data:`SCALAR_OPS` and Python
floats it is the live single-vehicle path (fast: no per-operation array
overhead); run with :data:`ARRAY_OPS` and ``(N,)`` numpy arrays it is the batch
path over N vehicles. Same code, same operation order, so the two agree to
floating-point rounding (a test checks it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ARRAY_OPS", "SCALAR_OPS", "Ops"]


class Ops:
    """The handful of non-arithmetic functions the model needs."""

    __slots__ = ()
    #: Per-rotor quantities are stacked (n, N) arrays (array path) rather than lists.
    stacked: bool = False

    def sqrt(self, x: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def sin(self, x: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def cos(self, x: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def atan2(self, y: Any, x: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def minimum(self, a: Any, b: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def maximum(self, a: Any, b: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def clip(self, x: Any, lo: Any, hi: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def where(self, cond: Any, a: Any, b: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def abs(self, x: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def any(self, x: Any) -> bool:  # pragma: no cover - interface
        raise NotImplementedError


class _ScalarOps(Ops):
    __slots__ = ()
    stacked = False
    sqrt = staticmethod(math.sqrt)  # type: ignore[assignment]
    sin = staticmethod(math.sin)  # type: ignore[assignment]
    cos = staticmethod(math.cos)  # type: ignore[assignment]
    atan2 = staticmethod(math.atan2)  # type: ignore[assignment]
    abs = staticmethod(abs)  # type: ignore[assignment]

    @staticmethod
    def minimum(a: Any, b: Any) -> Any:
        return a if a < b else b

    @staticmethod
    def maximum(a: Any, b: Any) -> Any:
        return a if a > b else b

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        return lo if x < lo else (hi if x > hi else x)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b

    @staticmethod
    def any(x: Any) -> bool:
        return bool(x)


class _ArrayOps(Ops):
    __slots__ = ()
    stacked = True
    sqrt = staticmethod(np.sqrt)  # type: ignore[assignment]
    sin = staticmethod(np.sin)  # type: ignore[assignment]
    cos = staticmethod(np.cos)  # type: ignore[assignment]
    atan2 = staticmethod(np.arctan2)  # type: ignore[assignment]
    minimum = staticmethod(np.minimum)  # type: ignore[assignment]
    maximum = staticmethod(np.maximum)  # type: ignore[assignment]
    where = staticmethod(np.where)  # type: ignore[assignment]
    abs = staticmethod(np.abs)  # type: ignore[assignment]

    @staticmethod
    def any(x: Any) -> bool:
        return bool(np.any(x))

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        # np.clip is slow on small arrays; two ufuncs are not. Float bounds become
        # cached 0-d arrays: numpy converts a Python float on every call otherwise.
        if type(lo) is float:
            lo = _zero_d(lo)
        if type(hi) is float:
            hi = _zero_d(hi)
        return np.minimum(np.maximum(x, lo), hi)


_ZERO_D: dict[float, Any] = {}


def _zero_d(v: float) -> Any:
    a = _ZERO_D.get(v)
    if a is None:
        if len(_ZERO_D) > 256:  # bounds are a handful of constants; never grow unbounded
            _ZERO_D.clear()
        a = _ZERO_D[v] = np.asarray(v)
    return a


SCALAR_OPS: Ops = _ScalarOps()
ARRAY_OPS: Ops = _ArrayOps()
