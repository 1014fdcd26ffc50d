"""Shared test fixtures.

``mqtt_broker``
    A real MQTT broker on a free localhost port, started for the test and torn
    down after it: mosquitto (``/usr/sbin/mosquitto`` or on ``PATH``) when
    installed, else amqtt's broker script from the venv. The fixture yields a
    :class:`MqttBroker` with ``host``, ``port``, ``url`` (``mqtt://host:port``)
    and ``stop()`` / ``start()`` / ``restart()`` (same port), so tests can kill
    the broker mid-run and bring it back. Tests that use it are integration
    tests: mark them ``@pytest.mark.integration``. ``RH_TEST_BROKER=amqtt`` in
    the environment forces the amqtt fallback (to check it on a machine that
    has mosquitto).

``free_tcp_port``
    A TCP port on 127.0.0.1 that was free a moment ago.

The recording subscriber that reads such a broker, ``mqtt_subscribed`` (async)
and ``MqttTap`` (on its own thread), is in :mod:`harness.mqtt_tap`.

At the start of the session the compiled physics model is built (or loaded
from its cache) once, here, so the emulator processes the tests start find the
cache filled instead of each compiling it, side by side, on a fresh machine.
"""

from __future__ import annotations

import contextlib
import gc
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from harness.scheduling import TestFacts, order_key, shared_fixture_groups
from harness.slips import scan_slips

# The harness lives outside tests/, where pytest rewrites no asserts by itself; the
# ground station's asserts (harness/mavclient.py, once in tests/sitl_sim/conftest.py)
# keep their detailed failure messages.
pytest.register_assert_rewrite("harness.mavclient")

__all__ = [
    "MqttBroker",
    "find_mosquitto",
    "pick_free_tcp_port",
]


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the physics model once before any test starts an emulator."""
    from sitl_sim.physics.kernel import warm_up
    from sitl_sim.telemetry import warm_up_noise

    warm_up()
    warm_up_noise()
    # What is loaded now (modules, the compiled model) lives for the session: out of
    # the collector's way, so a full collection in a flight test's process (the
    # relay thread shares it) walks only what the tests made (harness.mavclient).
    gc.freeze()


def _facts(item: pytest.Item) -> TestFacts:
    """What :mod:`harness.scheduling` needs of a collected test."""
    mark = item.get_closest_marker("timeout")
    timeout_s = None
    if mark is not None and (mark.args or "timeout" in mark.kwargs):
        timeout_s = float(mark.args[0] if mark.args else mark.kwargs["timeout"])
    shared: set[tuple[str, str]] = set()
    info: Any = getattr(item, "_fixtureinfo", None)
    for name, defs in info.name2fixturedefs.items() if info is not None else ():
        fixturedef = defs[-1]
        module = getattr(fixturedef.func, "__module__", "") or ""
        if fixturedef.scope != "function" and module.split(".")[0] in ("tests", "harness"):
            shared.add((fixturedef.baseid, name))
    return TestFacts(
        nodeid=item.nodeid,
        integration=item.get_closest_marker("integration") is not None,
        slow=item.get_closest_marker("slow") is not None,
        timeout_s=timeout_s,
        shared_fixtures=frozenset(shared),
    )


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(session: pytest.Session, items: list[pytest.Item]) -> None:
    """Order the suite longest first and keep tests sharing a fixture on one worker.

    See :mod:`harness.scheduling` (``make test`` runs the suite on several xdist
    workers). Runs before xdist's own hook, which reads the ``xdist_group`` marks.
    """
    facts = [_facts(item) for item in items]
    key = order_key(facts)
    groups = shared_fixture_groups(facts)
    for item in items:
        if (group := groups.get(item.nodeid)) is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: key[item.nodeid])


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    """Name the emulator runs that slipped their clock (see :mod:`harness.slips`)."""
    factory = getattr(config, "_tmp_path_factory", None)
    if factory is None or hasattr(config, "workerinput"):
        return  # an xdist worker: the controller scans every worker's directory
    try:
        root = factory.getbasetemp()
    except OSError:
        return
    reports = scan_slips(root)
    if not reports:
        return
    write = terminalreporter.write_line
    terminalreporter.section("emulator clock slips (the machine could not hold the speed-up)")
    total = sum(r.slipped_s for r in reports)
    write(f"{len(reports)} emulator run(s) slipped, {total:.1f} s of simulated time in all:")
    for r in reports[:10]:
        write(f"  {r.slips} slip(s), {r.slipped_s:.1f} s at --speedup {r.speedup:g}: {r.path}")


def pick_free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port the kernel just handed out (bind to port 0, then release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def find_mosquitto() -> str | None:
    """Path of the mosquitto binary, or None when it is not installed (or not wanted)."""
    if os.environ.get("RH_TEST_BROKER") == "amqtt":
        return None
    found = shutil.which("mosquitto")
    if found:
        return found
    if os.access("/usr/sbin/mosquitto", os.X_OK):
        return "/usr/sbin/mosquitto"
    return None


def _amqtt_script() -> str | None:
    candidate = Path(sys.executable).with_name("amqtt")
    if candidate.exists():
        return str(candidate)
    return shutil.which("amqtt")


class MqttBroker:
    """A broker subprocess bound to one port for its whole life (restarts keep the port)."""

    def __init__(self, workdir: Path, host: str = "127.0.0.1") -> None:
        self.host = host
        self.port = pick_free_tcp_port(host)
        self.workdir = workdir
        self.kind = "mosquitto" if find_mosquitto() else "amqtt"
        self._proc: subprocess.Popen[bytes] | None = None
        self._log = workdir / "broker.log"

    @property
    def url(self) -> str:
        """``mqtt://host:port`` as the companion's ``--mqtt`` flag takes it."""
        return f"mqtt://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        """True while the broker process is alive."""
        return self._proc is not None and self._proc.poll() is None

    def _command(self) -> list[str]:
        mosquitto = find_mosquitto()
        if mosquitto:
            conf = self.workdir / "mosquitto.conf"
            conf.write_text(
                f"listener {self.port} {self.host}\n"
                "allow_anonymous true\n"
                "persistence false\n"
                "log_dest stderr\n"
                "log_type error\n"
                "log_type warning\n"
                "log_type notice\n"
            )
            return [mosquitto, "-c", str(conf)]
        script = _amqtt_script()
        if script is None:
            pytest.skip("no MQTT broker available (neither mosquitto nor amqtt installed)")
        conf = self.workdir / "amqtt.yaml"
        conf.write_text(
            "listeners:\n"
            "  default:\n"
            "    type: tcp\n"
            f"    bind: {self.host}:{self.port}\n"
            "plugins:\n"
            "  amqtt.plugins.authentication.AnonymousAuthPlugin:\n"
            "    allow_anonymous: true\n"
        )
        return [script, "-c", str(conf)]

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the broker and wait until it accepts TCP connections."""
        if self.running:
            return
        log = self._log.open("ab")
        self._proc = subprocess.Popen(
            self._command(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        log.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(
                    f"{self.kind} exited with {self._proc.returncode}: "
                    f"{self._log.read_text(errors='replace')[-2000:]}"
                )
            with (
                contextlib.suppress(OSError),
                socket.create_connection((self.host, self.port), timeout=0.2),
            ):
                return
            time.sleep(0.02)
        self.stop()
        raise RuntimeError(f"{self.kind} did not listen on {self.host}:{self.port}")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Kill the broker (SIGKILL: clients see the connection drop, as in a crash)."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=timeout_s)
        self._proc = None

    def restart(self) -> None:
        """Stop and start again on the same port."""
        self.stop()
        self.start()


@pytest.fixture
def mqtt_broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MqttBroker]:
    """A running real MQTT broker for one test (see module docstring)."""
    broker = MqttBroker(tmp_path_factory.mktemp("broker"))
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


@pytest.fixture
def free_tcp_port() -> int:
    """A localhost TCP port that was free a moment ago."""
    return pick_free_tcp_port()
