"""The real-SITL fixtures ``arducopter`` and ``px4`` (from :mod:`harness.real_sitl`)."""

from harness.real_sitl import arducopter, px4

__all__ = ["arducopter", "px4"]
