"""Rotor fault specifications: the ``--fault M:kt=S`` / ``M:friction=B`` syntax.

Shared by ``quad-sitl run``, ``quad-sitl hover`` and ``rotor-health demo``: a
fault maps onto the vehicle's fault parameters (``SIM_Mn_KT``, ``SIM_Mn_FRIC``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

__all__ = ["FaultSpec", "parse_fault"]


@dataclass(frozen=True)
class FaultSpec:
    """One fault on one rotor (1-based) or on all rotors (``rotor=None``)."""

    rotor: int | None
    kind: str  # "kt" or "friction"
    value: float

    def params(self, n_rotors: int = 4) -> list[tuple[str, float]]:
        """The (parameter name, value) pairs that inject this fault."""
        suffix = "KT" if self.kind == "kt" else "FRIC"
        rotors = range(1, n_rotors + 1) if self.rotor is None else (self.rotor,)
        return [(f"SIM_M{m}_{suffix}", self.value) for m in rotors]

    def __str__(self) -> str:
        who = "all" if self.rotor is None else str(self.rotor)
        return f"{who}:{self.kind}={self.value:g}"


def parse_fault(text: str, n_rotors: int = 4) -> FaultSpec:
    """Parse ``M:kt=S`` or ``M:friction=B`` (M = 1..n or ``all``).

    Raises ``argparse.ArgumentTypeError`` (a ``ValueError``) with a clear message.
    """
    try:
        who, rest = text.split(":", 1)
        kind, value_s = rest.split("=", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad fault {text!r}: expected M:kt=S or M:friction=B"
        ) from None
    who = who.strip().lower()
    kind = kind.strip().lower()
    if who == "all":
        rotor: int | None = None
    else:
        try:
            rotor = int(who)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"bad fault {text!r}: rotor must be 1..{n_rotors} or 'all'"
            ) from None
        if not 1 <= rotor <= n_rotors:
            raise argparse.ArgumentTypeError(
                f"bad fault {text!r}: rotor must be 1..{n_rotors} or 'all'"
            )
    if kind not in ("kt", "friction"):
        raise argparse.ArgumentTypeError(f"bad fault {text!r}: kind must be 'kt' or 'friction'")
    try:
        value = float(value_s)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad fault {text!r}: {value_s!r} is not a number"
        ) from None
    if (
        not math.isfinite(value)
        or (kind == "kt" and not 0.2 <= value <= 2.0)
        or (kind == "friction" and not 0.0 <= value <= 1e-3)
    ):
        lim = "0.2..2.0" if kind == "kt" else "0..1e-3 N m s/rad"
        raise argparse.ArgumentTypeError(f"bad fault {text!r}: {kind} must be within {lim}")
    return FaultSpec(rotor=rotor, kind=kind, value=value)
