"""rotor-health companion service: in-hover rotor diagnosis from ESC telemetry.

The package never imports :mod:`sitl_sim` outside its demo and tests, so the
service installs on a companion board without the emulator's weight.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
