"""``python -m sitl_sim`` is ``quad-sitl``."""

from sitl_sim.cli import main_entry

if __name__ == "__main__":  # worker processes (spawn) re-import this module
    main_entry()
