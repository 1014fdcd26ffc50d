"""Logging to stderr in a form journald understands.

Public API (what :mod:`companion.cli` calls)::

    setup_logging(level="INFO", *, stream=None, journal=None, env=None) -> logging.Handler
    parse_level("debug") -> int        # ConfigError on an unknown name
    running_under_journal(stream, env) -> bool
    syslog_priority(logging.WARNING) -> 4
    JournalFormatter, ConsoleFormatter, ClosedSocketRaceFilter (installed by setup_logging)

Under systemd (``$JOURNAL_STREAM`` set and naming the stream's device:inode),
each line starts with a syslog priority prefix ``<N>`` and carries no
timestamp (journald stamps it and maps ``<N>`` to PRIORITY=); every line of a
multi-line record (tracebacks) gets the prefix, because journald splits the
stream on newlines. Elsewhere the format is a readable
``2026-12-13 13:14:00.123 INFO    companion.session: message``.

:func:`setup_logging` replaces the handlers this module installed before, so
calling it twice (tests, ``demo`` calling ``run``) does not duplicate lines.
"""

from __future__ import annotations

import errno
import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

from companion.errors import ConfigError

__all__ = [
    "ClosedSocketRaceFilter",
    "ConsoleFormatter",
    "JournalFormatter",
    "parse_level",
    "running_under_journal",
    "setup_logging",
    "syslog_priority",
]

#: logging level -> syslog priority (sd-daemon(3) prefixes).
_SYSLOG_PRIORITY = (
    (logging.CRITICAL, 2),
    (logging.ERROR, 3),
    (logging.WARNING, 4),
    (logging.INFO, 6),
    (logging.DEBUG, 7),
)

_LEVELS = {
    "critical": logging.CRITICAL,
    "error": logging.ERROR,
    "warning": logging.WARNING,
    "warn": logging.WARNING,
    "info": logging.INFO,
    "debug": logging.DEBUG,
}

_HANDLER_MARK = "_rotor_health_handler"


class ClosedSocketRaceFilter(logging.Filter):
    """Demote asyncio's report of aiomqtt's closed-socket race to DEBUG.

    When a broker connection drops, aiomqtt (2.x) may schedule
    ``loop.add_writer`` / ``add_reader`` for a socket that paho has already
    closed; asyncio then logs "Exception in callback ..." with EBADF at ERROR
    and a traceback. The reporter reconnects on a new socket regardless, so
    this is noise that would put an ERROR in the journal on every broker
    restart. Only that exact record is demoted; any other asyncio error stays.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        info = record.exc_info
        if record.name != "asyncio" or not isinstance(info, tuple):
            return True
        exc = info[1]
        msg = str(record.msg)
        if not (
            isinstance(exc, OSError)
            and exc.errno == errno.EBADF
            and msg.startswith("Exception in callback")
            and ("add_writer" in record.getMessage() or "add_reader" in record.getMessage())
        ):
            return True
        record.levelno = logging.DEBUG
        record.levelname = logging.getLevelName(logging.DEBUG)
        return logging.getLogger().isEnabledFor(logging.DEBUG)


def syslog_priority(levelno: int) -> int:
    """The syslog priority (0..7) of a logging level (between levels: the more severe)."""
    for threshold, prio in _SYSLOG_PRIORITY:
        if levelno >= threshold:
            return prio
    return 7


def parse_level(level: str | int) -> int:
    """A logging level from a name (``debug`` .. ``critical``, any case) or a number."""
    if isinstance(level, int):
        return level
    key = level.strip().lower()
    if key.isdigit():
        return int(key)
    try:
        return _LEVELS[key]
    except KeyError:
        names = ", ".join(k for k in _LEVELS if k != "warn")
        raise ConfigError(f"log level {level!r} is not one of {names}") from None


class JournalFormatter(logging.Formatter):
    """``<N>logger: message``, the prefix repeated on every line."""

    def __init__(self) -> None:
        super().__init__("%(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in text.splitlines() or [""])


class ConsoleFormatter(logging.Formatter):
    """Timestamped, aligned lines for a terminal or a log file."""

    def __init__(self) -> None:
        super().__init__(
            "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s",
            datefmt="%Y-%m-%d %H:%M:%S",
        )


def running_under_journal(stream: TextIO, env: Mapping[str, str] | None = None) -> bool:
    """True when ``stream`` is journald's stream (``$JOURNAL_STREAM`` = its dev:inode).

    A stream without a file descriptor (tests' StringIO) counts as the journal's
    whenever ``$JOURNAL_STREAM`` is set; a real descriptor must match, so output
    the user redirected to a file keeps its timestamps.
    """
    env = os.environ if env is None else env
    raw = env.get("JOURNAL_STREAM")
    if not raw:
        return False
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return True
    try:
        st = os.fstat(fd)
    except OSError:
        return False
    dev, _, ino = raw.partition(":")
    try:
        return int(dev) == st.st_dev and int(ino) == st.st_ino
    except ValueError:
        return False


def setup_logging(
    level: str | int = "INFO",
    *,
    stream: TextIO | None = None,
    journal: bool | None = None,
    env: Mapping[str, str] | None = None,
) -> logging.Handler:
    """Install one stderr handler on the root logger and set its level.

    Parameters
    ----------
    level
        ``debug`` / ``info`` / ``warning`` / ``error`` / ``critical`` or a number.
    stream
        Where to write (default ``sys.stderr``).
    journal
        Force the journald format on or off; None detects it from ``$JOURNAL_STREAM``.
    env
        Environment for the detection (default ``os.environ``).

    Returns
    -------
    logging.Handler
        The installed handler.
    """
    levelno = parse_level(level)
    out = sys.stderr if stream is None else stream
    use_journal = running_under_journal(out, env) if journal is None else journal
    handler = logging.StreamHandler(out)
    handler.setFormatter(JournalFormatter() if use_journal else ConsoleFormatter())
    handler.addFilter(ClosedSocketRaceFilter())
    setattr(handler, _HANDLER_MARK, True)
    root = logging.getLogger()
    for old in list(root.handlers):
        if getattr(old, _HANDLER_MARK, False):
            root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(levelno)
    return handler
