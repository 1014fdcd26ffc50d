"""The real emulator and the real companion CLI, wired through a :class:`LossyRelay`.

Topology (every arrow a real UDP socket on 127.0.0.1)::

    quad-sitl run --out GCS --out RELAY.vehicle_port
        GCS  <-> MavClient (pymavlink ground station: arms, takes off, sets parameters)
        RELAY.vehicle_port <-> LossyRelay <-> rotor-health ... --connect udpin:127.0.0.1:COMP

:class:`RelayFlight` owns the emulator process, the ground station and the
relay; :meth:`RelayFlight.restart_emulator` kills the emulator and starts a
new one on the same ports (a vehicle reboot); :func:`run_companion` runs one
CLI command while the ground station keeps reading.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.mavclient import REPO, MavClient, free_udp_port
from harness.relay import CLEAN, LinkProfile, LossyRelay
from harness.slips import count_slips
from rotorlink.dialect import COMPANION_COMPONENT_ID, MAV_CMD_USER_1, mavlink
from sitl_sim.emulator import CATCH_UP_NOTE_WALL_S

__all__ = [
    "ENV",
    "FLIGHT_SPEEDUP",
    "CompanionRun",
    "RelayFlight",
    "ServiceProc",
    "Verdicts",
    "companion_cmd",
    "run_companion",
]

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
#: The emulator's catch-up note (sitl_sim/emulator.py, ``_Emulator.pace``): wall seconds.
_CATCH_UP = re.compile(r"catching up [0-9.]+ s of simulated time \(([0-9.]+) s of wall")


def _flight_speedup() -> float:
    raw = os.environ.get("RH_TEST_SPEEDUP", "2")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"RH_TEST_SPEEDUP must be a number, got {raw!r}") from None
    if not 0.1 <= value <= 50.0:
        raise ValueError(f"RH_TEST_SPEEDUP must be within 0.1-50, got {value:g}")
    return value


#: Simulated seconds per wall second of the flight tests (the emulator's ``--speedup``):
#: one figure for all of them, ``RH_TEST_SPEEDUP`` in the environment overrides it.
#: What a loaded 2-core machine holds with three flights side by side (``make test``'s
#: workers) is in the README ("How fast the tests fly"); the
#: end-of-run summary names every emulator run that slipped its clock anyway.
FLIGHT_SPEEDUP: float = _flight_speedup()


def companion_cmd(*args: str) -> list[str]:
    """``python -m companion ARGS`` with this interpreter."""
    return [sys.executable, "-m", "companion", *args]


def set_param(gcs: MavClient, name: str, value: float, attempts: int = 5) -> None:
    """PARAM_SET to the vehicle from ``gcs`` until a PARAM_VALUE confirms it."""
    for _ in range(attempts):
        gcs.send(
            mavlink.MAVLink_param_set_message(
                1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32
            )
        )
        try:
            gcs.wait_for(
                "PARAM_VALUE",
                2.0,
                lambda m: m.param_id == name and abs(m.param_value - value) < 1e-6,
            )
            return
        except AssertionError:
            continue
    raise AssertionError(f"PARAM_SET {name} not confirmed")


@dataclass
class CompanionRun:
    """What one CLI run produced."""

    rc: int
    stdout: str
    stderr: str

    @property
    def report(self) -> dict[str, Any]:
        """The last JSON line of stdout (``--json``); AssertionError naming stderr if none."""
        lines = self.stdout.strip().splitlines()
        assert lines, f"no report (rc {self.rc}):\n{self.stderr[-3000:]}"
        out: dict[str, Any] = json.loads(lines[-1])
        return out


@dataclass
class RelayFlight:
    """An emulator flying with a ground station, its companion link through a relay."""

    tmp: Path
    speedup: float = FLIGHT_SPEEDUP
    seed: int = 3
    noise: str = "realistic"
    profile: LinkProfile = CLEAN
    relay_seed: int = 0
    extra_args: tuple[str, ...] = ()
    gcs_key: bytes | None = None
    gcs: MavClient = field(init=False)
    relay: LossyRelay = field(init=False)
    comp_port: int = field(init=False)
    proc: subprocess.Popen[bytes] | None = field(init=False, default=None)
    boots: int = field(init=False, default=0)
    #: time.monotonic() when the current emulator's first HEARTBEAT arrived.
    booted_at: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        self.gcs = MavClient(key=self.gcs_key)
        self.comp_port = free_udp_port()
        self.relay = LossyRelay(self.comp_port, self.profile, seed=self.relay_seed)
        self.state_dir = self.tmp / "state"

    @property
    def log_path(self) -> Path:
        """The current emulator process's stderr."""
        return self.tmp / f"emulator{self.boots}.log"

    def emulator_log(self) -> str:
        """Every emulator boot's stderr, concatenated."""
        return "".join(
            (self.tmp / f"emulator{k}.log").read_text(errors="replace")
            for k in range(1, self.boots + 1)
        )

    def start_emulator(self) -> None:
        """Start ``quad-sitl run`` on the flight's ports; wait for its heartbeat."""
        self.boots += 1
        args = [
            sys.executable, "-m", "sitl_sim", "run",
            "--out", f"udp:127.0.0.1:{self.gcs.port}",
            # Batched datagrams on the relayed link too (the emulator's default, as PX4
            # sends): the relay judges each frame on its own (loss, duplicates,
            # reordering, its transforms) and passes the survivors of a datagram on
            # together. One frame per datagram cost the emulator a third more CPU in
            # sendto() (ardupilot personality at --speedup 2: 17-26 % of a core against
            # 11-16 %), which on a loaded machine starved it into clock slips.
            "--out", f"udp:127.0.0.1:{self.relay.vehicle_port}",
            "--speedup", str(self.speedup), "--seed", str(self.seed), "--noise", self.noise,
            *self.extra_args,
        ]  # fmt: skip
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                args, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=log
            )
        mark = len(self.gcs.log)
        self.gcs.wait_for(
            "HEARTBEAT",
            30.0,
            lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1,
            since=mark,
        )
        self.booted_at = time.monotonic()

    def take_off(self, altitude_m: float = 5.0) -> None:
        """Arm, take off, wait until airborne."""
        assert (
            self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        )
        assert (
            self.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)
            == mavlink.MAV_RESULT_ACCEPTED
        )
        mark = len(self.gcs.log)
        self.gcs.wait_for("EXTENDED_SYS_STATE", 60.0, lambda m: m.landed_state == 2, since=mark)

    def stop_emulator(self, sig: int = signal.SIGKILL) -> None:
        """Stop the emulator (SIGKILL by default: a power cut, no goodbye)."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.proc = None

    def restart_emulator(self, *, fly: bool = True) -> None:
        """A vehicle reboot: kill, start again on the same ports, optionally take off."""
        self.stop_emulator()
        self.start_emulator()
        if fly:
            self.take_off()

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET from the ground station until PARAM_VALUE confirms it."""
        set_param(self.gcs, name, value)

    def vehicle_mode(self, within_s: float = 3.0) -> int:
        """custom_mode of the next vehicle HEARTBEAT."""
        beat = self.gcs.wait_for(
            "HEARTBEAT",
            within_s,
            lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1,
            since=len(self.gcs.log),
        )
        return int(beat.custom_mode)

    def link_report(self) -> str:
        """Where a session's datagrams could have been held up, for a failure message.

        The relay's counters per direction (``max_overdue_s``: its own hold-up) and the
        emulator's catch-ups and clock slips over every boot (a starved vehicle process).
        """
        text = self.emulator_log()
        held = [float(w) for w in _CATCH_UP.findall(text)]
        slips, slipped_s, _ = count_slips(text)
        return (
            f"relay up {self.relay.stats('up')}; relay down {self.relay.stats('down')}; "
            f"emulator: {len(held)} catch-up(s) over {CATCH_UP_NOTE_WALL_S} s wall, "
            f"longest {max(held, default=0.0):.3f} s; {slips} clock slip(s), {slipped_s:.3f} s"
        )

    def alive(self) -> bool:
        """The emulator process is running."""
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        """Stop everything (idempotent)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.relay.close()
        self.gcs.close()

    def connect_url(self) -> str:
        """The companion's ``--connect`` for this flight."""
        return f"udpin:127.0.0.1:{self.comp_port}"

    def diagnose(self, *extra: str, timeout_s: float = 60.0) -> CompanionRun:
        """``rotor-health diagnose --json`` through the relay."""
        return run_companion(
            self.gcs,
            "diagnose", "--connect", self.connect_url(), "--state-dir", str(self.state_dir),
            "--json", "--timeout", str(timeout_s), *extra,
            timeout_s=timeout_s + 120.0,
        )  # fmt: skip

    def diagnose_with(self, during: Any, *extra: str, timeout_s: float = 60.0) -> CompanionRun:
        """:meth:`diagnose`, calling ``during(proc)`` every ~0.1 s (see :func:`run_companion`)."""
        return run_companion(
            self.gcs,
            "diagnose", "--connect", self.connect_url(), "--state-dir", str(self.state_dir),
            "--json", "--timeout", str(timeout_s), *extra,
            timeout_s=timeout_s + 120.0, during=during,
        )  # fmt: skip

    def calibrate(self, sessions: int = 2) -> CompanionRun:
        """``rotor-health calibrate --sessions N --json`` through the relay."""
        return run_companion(
            self.gcs,
            "calibrate", "--connect", self.connect_url(), "--state-dir", str(self.state_dir),
            "--sessions", str(sessions), "--json", "--timeout", "60",
            timeout_s=60.0 + 60.0 * sessions,
        )  # fmt: skip


def run_companion(
    gcs: MavClient | None,
    *args: str,
    timeout_s: float = 150.0,
    during: Any = None,
) -> CompanionRun:
    """Run the companion CLI; the ground station keeps reading; ``during(proc)`` is called
    every ~0.1 s while it runs (return True to stop calling it)."""
    proc = subprocess.Popen(
        companion_cmd(*args), cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out: list[bytes] = []
    err: list[bytes] = []
    assert proc.stdout is not None and proc.stderr is not None
    stdout, stderr = proc.stdout, proc.stderr
    t_out = threading.Thread(target=lambda: out.append(stdout.read()))
    t_err = threading.Thread(target=lambda: err.append(stderr.read()))
    t_out.start()
    t_err.start()
    end = time.monotonic() + timeout_s
    active = during is not None
    while proc.poll() is None and time.monotonic() < end:
        if gcs is not None:
            gcs.pump(0.1)
        else:
            time.sleep(0.1)
        if active and during(proc):
            active = False
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    t_out.join()
    t_err.join()
    return CompanionRun(int(proc.returncode), b"".join(out).decode(), b"".join(err).decode())


@dataclass
class Verdicts:
    """What the ground station saw of one service session."""

    text: str
    severity: int
    verdict: int


class ServiceProc:
    """``rotor-health run`` as a subprocess, sessions triggered from the ground station.

    The trigger is MAV_CMD_USER_1 (31010, docs/INTERFACES.md) to component 191 through
    the vehicle's routing; a session's end is its ``RH: `` STATUSTEXT, followed
    by the RH_VERDICT NAMED_VALUE_FLOAT.
    """

    def __init__(self, flight: RelayFlight, *extra: str, name: str = "service") -> None:
        self.flight = flight
        self.log_path = flight.tmp / f"{name}.log"
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                companion_cmd(
                    "run", "--connect", flight.connect_url(),
                    "--state-dir", str(flight.state_dir), "--no-auto", *extra,
                ),
                cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=log,
            )  # fmt: skip

    @property
    def pid(self) -> int:
        """The service's process id."""
        return int(self.proc.pid)

    def log(self) -> str:
        """The service's stderr so far."""
        return self.log_path.read_text(errors="replace")

    def trigger(self, timeout_s: float = 30.0) -> int:
        """Ask for a session until the service ACKs; the ACK result (MAV_RESULT)."""
        end = time.monotonic() + timeout_s
        result = -1
        while time.monotonic() < end:
            try:
                result = self.flight.gcs.command(MAV_CMD_USER_1, 1, target=COMPANION_COMPONENT_ID)
            except AssertionError:
                continue  # the service is not up yet, or the link lost the ACK
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return result
            self.flight.gcs.pump(0.5)
        return result

    def wait_verdict(self, timeout_s: float, since: int | None = None) -> Verdicts:
        """The next finished session seen by the ground station (AssertionError on timeout)."""
        gcs = self.flight.gcs
        mark = len(gcs.log) if since is None else since
        st = gcs.wait_for(
            "STATUSTEXT",
            timeout_s,
            lambda m: m.get_srcComponent() == COMPANION_COMPONENT_ID and m.text.startswith("RH: "),
            since=mark,
        )
        idx = gcs.log.index(st)
        nvf = gcs.wait_for("NAMED_VALUE_FLOAT", 10.0, lambda m: m.name == "RH_VERDICT", since=idx)
        return Verdicts(str(st.text), int(st.severity), int(nvf.value))

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM and wait; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return int(self.proc.returncode)
