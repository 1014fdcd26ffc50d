"""Fixtures for the emulator's integration tests: the real ``quad-sitl run`` as a subprocess
on free ports, with the pymavlink client of :mod:`harness.mavclient` (``MavClient``,
``free_udp_port``, ``REPO``: import those from there) on its links.

Also imported by other test packages (keep these names stable):

``STARTUP_S``, ``Emulator``
``start_emulator(*args, outs=[port, ...]) -> Emulator`` (fixture factory)
    one ``--out udp:127.0.0.1:PORT`` per port; ``Emulator.stop(sig) -> returncode``,
    ``.stderr()``; everything still running is killed at teardown.
``emulator_with_client(*args, key=None) -> (Emulator, MavClient)`` (fixture factory)
    one link, first vehicle heartbeat already seen.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from harness.mavclient import REPO, MavClient
from rotorlink.dialect import mavlink

#: How long an emulator may take to speak after launch. Mostly imports (numpy, scipy,
#: the generated dialect): a few seconds on an idle machine, far more on a loaded one.
STARTUP_S = 60.0


@dataclass
class Emulator:
    """A running ``quad-sitl run`` subprocess."""

    proc: subprocess.Popen[bytes]
    args: list[str]
    stderr_path: Path
    clients: list[MavClient] = field(default_factory=list)

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise AssertionError(
                    "emulator did not stop on " + signal.Signals(sig).name
                ) from None
        return int(self.proc.returncode)


@pytest.fixture
def start_emulator(tmp_path: Path) -> Iterator[Callable[..., Emulator]]:
    """Factory: ``start_emulator(*extra_args, outs=[port, ...])`` starts the emulator with one
    ``--out udp:127.0.0.1:PORT`` per port; all are stopped at teardown."""
    started: list[Emulator] = []

    def start(*extra: str, outs: Sequence[int]) -> Emulator:
        args = [sys.executable, "-m", "sitl_sim", "run", "--seed", "7"]
        for port in outs:
            args += ["--out", f"udp:127.0.0.1:{port}"]
        args += list(extra)
        stderr_path = tmp_path / f"emulator{len(started)}.log"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with stderr_path.open("wb") as err:
            proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err, env=env)
        emu = Emulator(proc, args, stderr_path)
        started.append(emu)
        return emu

    yield start
    for emu in started:
        if emu.proc.poll() is None:
            emu.proc.kill()
            emu.proc.wait()
        for client in emu.clients:
            client.close()


@pytest.fixture
def emulator_with_client(
    start_emulator: Callable[..., Emulator],
) -> Callable[..., tuple[Emulator, MavClient]]:
    """Factory: an emulator with one pymavlink client on its only link, heartbeat seen."""

    def start(*extra: str, key: bytes | None = None) -> tuple[Emulator, MavClient]:
        client = MavClient(key=key)
        emu = start_emulator(*extra, outs=[client.port])
        emu.clients.append(client)
        try:
            client.wait_for(
                "HEARTBEAT",
                STARTUP_S,
                lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1,
            )
        except AssertionError:
            raise AssertionError("emulator never spoke:\n" + emu.stderr()) from None
        return emu, client

    return start
