"""sd_notify against a real AF_UNIX datagram socket standing in for systemd."""

from __future__ import annotations

import asyncio
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.adapters.sdnotify import SdNotifier, run_watchdog, watchdog_interval_s


def _recv_all(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    try:
        yield path, sock
    finally:
        sock.close()


def test_messages_arrive_on_a_path_socket(path_socket: tuple[str, socket.socket]) -> None:
    path, server = path_socket
    with SdNotifier.from_env({"NOTIFY_SOCKET": path}) as n:
        assert n.enabled
        assert n.ready("up")
        assert n.status("waiting\nfor vehicle")
        assert n.watchdog()
        assert n.stopping()
    got = _recv_all(server)
    assert got == ["READY=1\nSTATUS=up", "STATUS=waiting for vehicle", "WATCHDOG=1", "STOPPING=1"]


def test_abstract_socket() -> None:
    name = f"rh-test-{uuid.uuid4().hex}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(b"\0" + name.encode())
    server.setblocking(False)
    try:
        with SdNotifier(f"@{name}") as n:
            assert n.notify("READY=1", "STATUS=ok")
        assert _recv_all(server) == ["READY=1\nSTATUS=ok"]
    finally:
        server.close()


def test_unset_socket_is_a_noop() -> None:
    n = SdNotifier.from_env({})
    assert not n.enabled
    assert not n.ready()
    assert not n.watchdog()
    n.close()


def test_vanished_socket_never_raises(tmp_path: Path) -> None:
    n = SdNotifier(str(tmp_path / "nobody-listens"))
    assert n.enabled
    assert not n.watchdog()
    n.close()


def test_full_socket_does_not_block(path_socket: tuple[str, socket.socket]) -> None:
    path, _server = path_socket  # never read: its queue fills up
    n = SdNotifier(path)
    results = [n.watchdog() for _ in range(5000)]
    n.close()
    assert results[0]
    # The kernel queue is bounded; once it is full, sends fail fast instead of waiting.
    assert not results[-1]


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "10000000"}, 5.0),
        ({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid())}, 1.5),
        ({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "abc"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(env: dict[str, str], expected: float | None) -> None:
    assert watchdog_interval_s(env) == expected


def test_run_watchdog_pings_from_the_loop(path_socket: tuple[str, socket.socket]) -> None:
    path, server = path_socket

    async def main() -> None:
        with SdNotifier(path) as n:
            task = asyncio.create_task(run_watchdog(n, interval_s=0.01))
            got: list[str] = []
            async with asyncio.timeout(10):
                while len(got) < 3:
                    await asyncio.sleep(0.01)
                    got += _recv_all(server)
            task.cancel()
            assert set(got) == {"WATCHDOG=1"}

    asyncio.run(main())


def test_run_watchdog_returns_without_a_watchdog(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    # No socket, or no WATCHDOG_USEC: nothing to do, the coroutine ends.
    asyncio.run(run_watchdog(SdNotifier(None), interval_s=0.01))
    asyncio.run(run_watchdog(SdNotifier("/nonexistent/socket")))
