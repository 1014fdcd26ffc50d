"""The real-SITL fixtures ``arducopter`` and ``px4`` (from :mod:`tests.harness.real_sitl`)."""

from tests.harness.real_sitl import arducopter, px4

__all__ = ["arducopter", "px4"]
