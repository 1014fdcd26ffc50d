"""``python -m companion`` is ``rotor-health``."""

from companion.cli import main_entry

if __name__ == "__main__":
    main_entry()
