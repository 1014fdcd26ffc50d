"""systemd notification protocol (``sd_notify``) without libsystemd.

Public API (what :mod:`companion.service` calls)::

    notifier = SdNotifier.from_env()          # reads $NOTIFY_SOCKET; no-op if unset
    with notifier:                            # closes the socket on exit
        notifier.ready("listening on udpin:0.0.0.0:14540")   # READY=1 (+ STATUS=...)
        notifier.status("waiting for vehicle")                # STATUS=...
        notifier.watchdog()                                   # WATCHDOG=1
        notifier.stopping()                                   # STOPPING=1
    watchdog_interval_s(os.environ) -> float | None           # half of WATCHDOG_USEC
    await run_watchdog(notifier, interval_s=None)   # in the service's TaskGroup: pings
                                                    # WATCHDOG=1 forever; returns at once
                                                    # when there is no watchdog

:meth:`SdNotifier.notify` sends raw ``KEY=VALUE`` lines. Every method returns
``True`` when the datagram went out and never raises or blocks: the socket is
non-blocking, and a full or vanished socket is logged at DEBUG and ignored (a
missed ping is systemd's business; a crash would be ours).

Send READY once the service is up and listening (config loaded, state store
open, MAVLink link open), not once a vehicle is seen: a vehicle may power up
minutes later, and the unit's ``TimeoutStartSec=30s`` would kill the service
while it waits. Report the wait in ``STATUS=`` instead.

The watchdog ping must come from inside the event loop (:func:`run_watchdog`,
a coroutine that awaits ``asyncio.sleep(interval)`` and then calls
:meth:`SdNotifier.watchdog`), so a stalled loop stops the pings and systemd
restarts the service; a thread would keep pinging for a dead loop.

Notes
-----
``$NOTIFY_SOCKET`` is either a filesystem path or, when it starts with ``@``,
a Linux abstract socket name (the ``@`` stands for a leading NUL byte).
``WATCHDOG_PID``, when set, names the process the watchdog is meant for; any
other process (e.g. a child) must not ping, so :func:`watchdog_interval_s`
returns None for it.

References
----------
sd_notify(3), sd_watchdog_enabled(3), systemd.service(5) ``WatchdogSec=``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from collections.abc import Mapping
from types import TracebackType

__all__ = ["SdNotifier", "run_watchdog", "watchdog_interval_s"]

_log = logging.getLogger("companion.sdnotify")  # unchanged by the move to adapters/


def _socket_address(raw: str) -> str | bytes:
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()
    return raw


def watchdog_interval_s(env: Mapping[str, str] | None = None) -> float | None:
    """Interval at which the service should send ``WATCHDOG=1``, or None if no watchdog.

    Parameters
    ----------
    env
        The environment (default ``os.environ``).

    Returns
    -------
    float or None
        Half of ``WATCHDOG_USEC`` in seconds (systemd's recommendation, so one
        late ping does not trip it); None when the variable is unset, not a
        positive integer, or ``WATCHDOG_PID`` names another process.
    """
    env = os.environ if env is None else env
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid:
        try:
            if int(pid) != os.getpid():
                return None
        except ValueError:
            return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    if usec <= 0:
        return None
    return usec / 2e6


class SdNotifier:
    """Sends sd_notify datagrams to one ``$NOTIFY_SOCKET``; a no-op without one.

    Parameters
    ----------
    address
        The socket as ``$NOTIFY_SOCKET`` gives it (path, or ``@name`` for an
        abstract socket); None disables the notifier.
    """

    def __init__(self, address: str | None) -> None:
        self.address = address or None
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> SdNotifier:
        """A notifier for ``$NOTIFY_SOCKET`` (disabled when unset or empty)."""
        env = os.environ if env is None else env
        return cls(env.get("NOTIFY_SOCKET"))

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify."""
        return self.address is not None

    def _socket(self) -> socket.socket:
        if self._sock is None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)
            self._sock = sock
        return self._sock

    def notify(self, *lines: str) -> bool:
        """Send ``KEY=VALUE`` lines as one datagram; True if it was sent."""
        if self.address is None or not lines:
            return False
        payload = "\n".join(lines).encode("utf-8", errors="replace")
        try:
            self._socket().sendto(payload, _socket_address(self.address))
        except OSError as exc:
            _log.debug("sd_notify to %s failed: %s", self.address, exc)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``, optionally with a ``STATUS=`` line."""
        lines = ["READY=1"]
        if status is not None:
            lines.append(f"STATUS={_one_line(status)}")
        return self.notify(*lines)

    def status(self, text: str) -> bool:
        """``STATUS=<text>`` (shown by ``systemctl status``)."""
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``, optionally with a ``STATUS=`` line."""
        lines = ["STOPPING=1"]
        if status is not None:
            lines.append(f"STATUS={_one_line(status)}")
        return self.notify(*lines)

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SdNotifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _one_line(text: str) -> str:
    # A newline would start a new KEY=VALUE assignment in the datagram.
    return " ".join(text.splitlines())


async def run_watchdog(notifier: SdNotifier, interval_s: float | None = None) -> None:
    """Send ``WATCHDOG=1`` every ``interval_s`` from the running event loop.

    Parameters
    ----------
    notifier
        Where to send; a disabled notifier makes this return at once.
    interval_s
        Ping period [s]; None takes :func:`watchdog_interval_s` from the
        environment, and returns at once when systemd set no watchdog.
    """
    period = watchdog_interval_s() if interval_s is None else interval_s
    if not notifier.enabled or period is None or period <= 0:
        return
    while True:
        notifier.watchdog()
        await asyncio.sleep(period)
