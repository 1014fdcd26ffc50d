"""``python -m sitl_sim`` is ``quad-sitl``."""

from sitl_sim.cli import main_entry

main_entry()
