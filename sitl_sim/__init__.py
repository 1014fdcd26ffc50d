"""sitl_sim: a quadrotor emulator that speaks MAVLink, and the batch engine of the
Monte Carlo campaign. One physics model serves both."""

__all__ = ["__version__"]

__version__ = "0.1.0"
