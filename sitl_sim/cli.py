"""``quad-sitl``: command-line entry point.

Each subcommand lives in its own module exposing
``configure_parser(parser: argparse.ArgumentParser) -> None`` and
``run(args: argparse.Namespace) -> int``; this module only dispatches, so that
``quad-sitl campaign`` does not pay for importing the MAVLink stack and vice versa.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["main", "main_entry"]

#: (subcommand, module, one-line help)
_SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "sitl_sim.emulator", "the MAVLink quadrotor emulator (blocks until Ctrl-C / SIGTERM)"),
    ("campaign", "sitl_sim.campaign.cli", "the batch Monte Carlo campaign (no MAVLink)"),
    ("hover", "sitl_sim.hover", "fly one simulated hover and print rotor telemetry"),
)


def _build_parser(chosen: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quad-sitl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name, help_text in _SUBCOMMANDS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        # Only the chosen subcommand's module is imported (startup cost, and the
        # campaign's plotting stack stays out of the emulator's process).
        if name == chosen:
            module = importlib.import_module(module_name)
            module.configure_parser(p)
            p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``quad-sitl`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    names = {name for name, _, _ in _SUBCOMMANDS}
    chosen = next((a for a in args_list if not a.startswith("-")), None)
    parser = _build_parser(chosen if chosen in names else None)
    args = parser.parse_args(args_list)
    try:
        return int(args._module.run(args))
    except KeyboardInterrupt:
        return 130


def main_entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
