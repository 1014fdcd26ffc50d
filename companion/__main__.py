"""``python -m companion`` is ``rotor-health``."""

from companion.cli import main_entry

main_entry()
