"""Real autopilot SITLs (ArduCopter, PX4 SIH) as test fixtures.

The SITL builds are test tools, not part of the project: the repository never
assumes where they live outside itself. They are used where the environment says:

``ARDUPILOT_SITL``
    the ``arducopter`` binary (or the folder holding it and its ``.parm`` files).
``PX4_SITL``
    the folder holding ``start-sih`` and ``px4_sitl_sih_portable.tar.gz``.

or else in the repository's own (gitignored) ``.sitl/`` folder, where a developer
links them once: ``.sitl/ardupilot/arducopter`` beside its ``copter.parm`` /
``copter-X.parm``, ``.sitl/px4/`` with ``start-sih`` and the SIH tarball. When
absent, :func:`require_arducopter` / :func:`require_px4` (and the fixtures) call
``pytest.skip`` with the reason.

Use::

    with arducopter_sitl(tmp_path, speedup=5) as ac:     # started, heartbeat seen
        comp = ac.connect_companion()                    # udpin on its SERIAL1 port
        ac.take_off(10)                                  # GUIDED, arm (retried), takeoff
        ac.set_mode(ArduCopterMode.LOITER)
        ac.gcs.set_param("SIM_VIB_MOT_MAX", 250)
        comp.wait_for("ESC_TELEMETRY_1_TO_4", 10)

    with px4_sitl(tmp_path) as px:                       # started, heartbeat seen
        comp = px.connect_companion()                    # udpin on the API link
        px.wait_ready()                                  # "Ready for takeoff" / armable
        px.take_off(10)                                  # MIS_TAKEOFF_ALT, arm, NaN takeoff
                                                          # -> AUTO.LOITER

or the pytest fixtures ``arducopter`` / ``px4`` (function scoped, same objects).
Or ``async with arducopter_sitl_async(...)`` / ``px4_sitl_async(...)`` from async
tests: the start and the stop run in a worker thread; the objects' blocking
helpers should then be called through ``asyncio.to_thread``.

Every SITL runs in its own temporary working directory, on free ports (an
ArduCopter ``-I`` instance whose TCP port is free; a PX4 instance whose UDP ports
are free), in its own process group, which teardown kills (TERM, then KILL).

:class:`MavConn` is a small pymavlink (ardupilotmega dialect, MAVLink 2)
endpoint that keeps every message it received (``log``, arrival times in
``wall``): ``wait_for``, ``command`` (COMMAND_LONG until COMMAND_ACK),
``set_param`` / ``get_param`` (PX4's byte-wise integer encoding handled),
``set_message_interval``, ``heartbeat``.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import random
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from rotorlink.stacks import (
    MAV_AUTOPILOT_PX4,
    PX4,
    ArduCopterMode,
    Px4MainMode,
    Px4SubModeAuto,
    px4_custom_mode,
)

__all__ = [
    "ArduCopterSitl",
    "MavConn",
    "Px4Sitl",
    "arducopter",
    "arducopter_paths",
    "arducopter_sitl",
    "arducopter_sitl_async",
    "px4",
    "px4_dir",
    "px4_sitl",
    "px4_sitl_async",
    "require_arducopter",
    "require_px4",
]

REPO = Path(__file__).resolve().parents[1]
#: Where the SITL builds are looked for when the environment does not say (gitignored).
SITL_DIR = REPO / ".sitl"

#: pymavlink's ardupilotmega dialect (what MavConn parses with). It lacks ESC_INFO /
#: ESC_STATUS (290 / 291): take those ids from ``rotorlink.dialect``.
mavlink: Any = importlib.import_module("pymavlink.dialects.v20.ardupilotmega")

#: How long a SITL may take to send its first heartbeat (a loaded 2-core machine).
START_TIMEOUT_S = 90.0
#: How long ArduCopter may take to accept arming (EKF on GPS: ~20 s vehicle time).
ARM_TIMEOUT_S = 180.0

MAV_RESULT_ACCEPTED = 0


# --------------------------------------------------------------------------- locate


def arducopter_paths() -> tuple[Path, list[Path]] | None:
    """(binary, default .parm files) of the ArduCopter SITL, or None when absent."""
    env = os.environ.get("ARDUPILOT_SITL")
    path = Path(env) if env else SITL_DIR / "ardupilot" / "arducopter"
    binary = path / "arducopter" if path.is_dir() else path
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        return None
    parms = [binary.parent / n for n in ("copter.parm", "copter-X.parm")]
    return binary, [p for p in parms if p.is_file()]


def px4_dir() -> Path | None:
    """The folder holding ``start-sih`` and the PX4 SIH tarball, or None when absent."""
    env = os.environ.get("PX4_SITL")
    path = Path(env) if env else SITL_DIR / "px4"
    if path.is_file():
        path = path.parent
    if (path / "start-sih").is_file() and (path / "px4_sitl_sih_portable.tar.gz").is_file():
        return path
    return None


def require_arducopter() -> tuple[Path, list[Path]]:
    """The ArduCopter SITL's paths; ``pytest.skip`` when it is not installed."""
    found = arducopter_paths()
    if found is None:
        pytest.skip(
            "no ArduCopter SITL: set ARDUPILOT_SITL to the arducopter binary "
            "(default: .sitl/ardupilot/arducopter in the repository)"
        )
    return found


def require_px4() -> Path:
    """The PX4 SITL's folder; ``pytest.skip`` when it is not installed."""
    found = px4_dir()
    if found is None:
        pytest.skip(
            "no PX4 SITL: set PX4_SITL to the folder with start-sih "
            "(default: .sitl/px4 in the repository)"
        )
    return found


# --------------------------------------------------------------------------- ports


def _tcp_free(port: int, host: str = "0.0.0.0") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def _udp_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def free_udp_port() -> int:
    """A localhost UDP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pick_instance(ports_of: Callable[[int], list[tuple[str, int]]], limit: int) -> int:
    """A random instance number whose ports are all free (random: parallel runs collide less)."""
    candidates = list(range(1, limit))
    random.shuffle(candidates)
    for n in candidates:
        if all(_tcp_free(p) if kind == "tcp" else _udp_free(p) for kind, p in ports_of(n)):
            return n
    raise RuntimeError("no free SITL instance number")


def _arducopter_ports(n: int) -> list[tuple[str, int]]:
    # Measured with ss: SERIAL0 (tcp:0) listens on 5760 + 10 n, SERIAL3 on 5763 + 10 n
    # (TCP, 0.0.0.0), the RC input on UDP 5501 + 10 n.
    return [("tcp", 5760 + 10 * n), ("tcp", 5763 + 10 * n), ("udp", 5501 + 10 * n)]


def _px4_ports(n: int) -> list[tuple[str, int]]:
    # Measured (ss, and the px4 log's "mavlink: mode ... on udp port P remote port R"):
    # ground station 18570 + n, API 14580 + n (remote 14540 + n), a second onboard link
    # 14280 + n, gimbal 13030 + n, custom 19450 + n (remote 19410 + n). The remote
    # ports only follow n up to 9 (instance 94 sent its API link to 14549), hence
    # instances 1..9 only.
    return [
        ("udp", 18570 + n), ("udp", 14580 + n), ("udp", 14540 + n), ("udp", 14280 + n),
        ("udp", 13030 + n), ("udp", 19450 + n), ("udp", 19410 + n),
    ]  # fmt: skip


# --------------------------------------------------------------------------- link


class MavConn:
    """A pymavlink endpoint (ardupilotmega dialect, MAVLink 2) that keeps what it received.

    ``url`` is a pymavlink address (``tcp:H:P``, ``udpin:H:P``, ``udpout:H:P``).
    Messages from every system are kept in :attr:`log` (``BAD_DATA`` dropped),
    arrival times (``time.monotonic()``) in :attr:`wall`.
    """

    def __init__(
        self,
        url: str,
        *,
        source_system: int = 255,
        source_component: int = 190,
        target_system: int = 1,
        connect_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        self.url = url
        self.target_system = target_system
        deadline = time.monotonic() + connect_timeout_s
        while True:  # a TCP server may not be listening yet
            try:
                self.conn = mavutil.mavlink_connection(
                    url,
                    source_system=source_system,
                    source_component=source_component,
                    dialect="ardupilotmega",
                    autoreconnect=False,
                )
                break
            except (ConnectionRefusedError, OSError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.log: list[Any] = []
        self.wall: list[float] = []
        #: True for PX4 (integer parameters travel byte-wise in param_value).
        self.bytewise_params = False
        self._last_hb_sent = 0.0
        #: our HEARTBEAT's type: a ground station, or the onboard computer (component 191).
        self.mav_type = (
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            if source_component == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
            else mavlink.MAV_TYPE_GCS
        )

    def close(self) -> None:
        """Close the socket (idempotent)."""
        with contextlib.suppress(Exception):
            self.conn.close()

    # ---- receive

    def heartbeat(self) -> None:
        """Send our HEARTBEAT (so UDP peers learn our address)."""
        self.mav.heartbeat_send(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self._last_hb_sent = time.monotonic()

    def pump(self, duration_s: float) -> list[Any]:
        """Receive for ``duration_s`` (sending our heartbeat at 1 Hz); return what arrived."""
        end = time.monotonic() + duration_s
        got: list[Any] = []
        while True:
            now = time.monotonic()
            if now - self._last_hb_sent >= 1.0:
                with contextlib.suppress(OSError):
                    self.heartbeat()
            left = end - now
            if left <= 0:
                break
            try:
                msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.05))
            except (ConnectionResetError, ConnectionRefusedError, OSError):
                time.sleep(0.01)
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() == "HEARTBEAT" and msg.autopilot == MAV_AUTOPILOT_PX4:
                self.bytewise_params = True
            got.append(msg)
            self.log.append(msg)
            self.wall.append(time.monotonic())
        return got

    def wait_for(
        self,
        type_: str | tuple[str, ...],
        timeout_s: float = 10.0,
        cond: Callable[[Any], bool] = lambda m: True,
        since: int | None = None,
    ) -> Any:
        """The next ``type_`` message satisfying ``cond``; AssertionError after ``timeout_s``.

        With ``since`` (an index into :attr:`log`) messages already received count too.
        """
        types = (type_,) if isinstance(type_, str) else type_
        if since is not None:
            for msg in self.log[since:]:
                if msg.get_type() in types and cond(msg):
                    return msg
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for msg in self.pump(min(0.1, max(end - time.monotonic(), 1e-3))):
                if msg.get_type() in types and cond(msg):
                    return msg
        raise AssertionError(f"no {'/'.join(types)} within {timeout_s} s")

    def vehicle_heartbeat(self, timeout_s: float = 10.0) -> Any:
        """The next HEARTBEAT of the autopilot (target system, component 1)."""
        return self.wait_for(
            "HEARTBEAT",
            timeout_s,
            lambda m: (
                m.get_srcSystem() == self.target_system
                and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            ),
        )

    def of(self, type_: str, since: int = 0) -> list[Any]:
        """Messages of one type received so far (from index ``since`` of :attr:`log`)."""
        return [m for m in self.log[since:] if m.get_type() == type_]

    # ---- send

    def send(self, msg: Any) -> None:
        """Send one message object built with ``self.mav.<name>_encode(...)``."""
        self.mav.send(msg)

    def command(
        self,
        cmd: int,
        *params: float,
        target_component: int = 1,
        timeout_s: float = 6.0,
        attempts: int = 3,
        settle_s: float = 0.0,
    ) -> int:
        """COMMAND_LONG (retried, confirmation counted) until its COMMAND_ACK; the MAV_RESULT.

        IN_PROGRESS acks are skipped. With ``settle_s`` it keeps listening that long after
        the first ack and returns the last one: PX4 answers DO_SET_MODE twice, first
        always ACCEPTED, then with its verdict. AssertionError when nothing answers.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for attempt in range(attempts):
            mark = len(self.log)
            self.mav.command_long_send(self.target_system, target_component, cmd, attempt, *p)
            end = time.monotonic() + timeout_s / attempts
            while time.monotonic() < end:
                self.pump(0.05)
                acks = [
                    m
                    for m in self.log[mark:]
                    if m.get_type() == "COMMAND_ACK"
                    and m.command == cmd
                    and m.result != mavlink.MAV_RESULT_IN_PROGRESS
                ]
                if acks:
                    if settle_s > 0:
                        since = len(self.log)
                        self.pump(settle_s)
                        acks += [
                            m
                            for m in self.log[since:]
                            if m.get_type() == "COMMAND_ACK" and m.command == cmd
                        ]
                    return int(acks[-1].result)
        raise AssertionError(f"command {cmd} not acknowledged within {timeout_s} s")

    def set_message_interval(self, msg_id: int, rate_hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL; the MAV_RESULT (rate 0 = stop: interval -1)."""
        interval = 1e6 / rate_hz if rate_hz > 0 else -1
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval)

    def _decode_param(self, m: Any) -> float:
        if self.bytewise_params and m.param_type in (
            mavlink.MAV_PARAM_TYPE_INT32,
            mavlink.MAV_PARAM_TYPE_UINT32,
            mavlink.MAV_PARAM_TYPE_INT16,
            mavlink.MAV_PARAM_TYPE_UINT16,
            mavlink.MAV_PARAM_TYPE_INT8,
            mavlink.MAV_PARAM_TYPE_UINT8,
        ):
            return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        return float(m.param_value)

    def get_param_msg(self, name: str, timeout_s: float = 6.0, attempts: int = 3) -> Any:
        """The PARAM_VALUE answering PARAM_REQUEST_READ(name), or None when none comes."""
        for _ in range(attempts):
            mark = len(self.log)
            self.mav.param_request_read_send(self.target_system, 1, name.encode(), -1)
            with contextlib.suppress(AssertionError):
                return self.wait_for(
                    "PARAM_VALUE", timeout_s / attempts, lambda m: m.param_id == name, since=mark
                )
        return None

    def get_param(self, name: str, timeout_s: float = 6.0) -> float | None:
        """The value of parameter ``name`` (None when the vehicle does not answer)."""
        m = self.get_param_msg(name, timeout_s)
        return None if m is None else self._decode_param(m)

    def set_param(self, name: str, value: float, attempts: int = 5) -> float:
        """PARAM_SET until a PARAM_VALUE confirms ``value``; the confirmed value."""
        current = self.get_param_msg(name)
        if current is None:
            raise AssertionError(f"parameter {name} unknown to the vehicle")
        ptype = int(current.param_type)
        wire = float(value)
        if self.bytewise_params and ptype != mavlink.MAV_PARAM_TYPE_REAL32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        for _ in range(attempts):
            mark = len(self.log)
            self.mav.param_set_send(self.target_system, 1, name.encode(), wire, ptype)
            with contextlib.suppress(AssertionError):
                m = self.wait_for(
                    "PARAM_VALUE",
                    2.0,
                    lambda m: (
                        m.param_id == name
                        and math.isclose(
                            self._decode_param(m), float(value), rel_tol=1e-5, abs_tol=1e-6
                        )
                    ),
                    since=mark,
                )
                return self._decode_param(m)
        raise AssertionError(f"PARAM_SET {name}={value} not confirmed")


# --------------------------------------------------------------------------- processes


def _kill_group(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    """TERM the process group, then KILL it; reap the leader."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout_s)
    with contextlib.suppress(ProcessLookupError):  # anything left in the group
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout_s)


@dataclass
class _Sitl:
    workdir: Path
    proc: subprocess.Popen[bytes]
    instance: int
    companion_port: int
    gcs: MavConn = field(init=False)
    companions: list[MavConn] = field(default_factory=list)

    @property
    def log_path(self) -> Path:
        return self.workdir / "sitl.log"

    def log_text(self) -> str:
        """The SITL's stdout/stderr so far."""
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        """The SITL process is running."""
        return self.proc.poll() is None

    @property
    def companion_url(self) -> str:
        """``udpin:127.0.0.1:PORT``: where the companion listens for this SITL."""
        return f"udpin:127.0.0.1:{self.companion_port}"

    @property
    def sysid(self) -> int:
        """The autopilot's MAVLink system id (ArduCopter 1; PX4 SITL 1 + instance)."""
        return self.gcs.target_system

    def connect_companion(
        self,
        source_system: int | None = None,
        source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
    ) -> MavConn:
        """A pymavlink endpoint listening on the companion port (closed at stop); it sends
        as the onboard computer of the vehicle's system by default."""
        conn = MavConn(
            self.companion_url,
            source_system=self.sysid if source_system is None else source_system,
            source_component=source_component,
            target_system=self.sysid,
        )
        self.companions.append(conn)
        return conn

    def stop(self) -> None:
        """Kill the SITL's process group and close every connection (idempotent)."""
        with contextlib.suppress(AttributeError):
            self.gcs.close()
        for c in self.companions:
            c.close()
        _kill_group(self.proc)

    def mode(self, timeout_s: float = 10.0) -> int:
        """custom_mode of the next autopilot HEARTBEAT."""
        return int(self.gcs.vehicle_heartbeat(timeout_s).custom_mode)

    def armed(self, timeout_s: float = 10.0) -> bool:
        """Armed bit of the next autopilot HEARTBEAT."""
        hb = self.gcs.vehicle_heartbeat(timeout_s)
        return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, custom_mode: int, timeout_s: float = 30.0) -> Any:
        """Wait for an autopilot HEARTBEAT in ``custom_mode``; that HEARTBEAT."""
        return self.gcs.wait_for(
            "HEARTBEAT",
            timeout_s,
            lambda m: (
                m.get_srcSystem() == self.sysid
                and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                and m.custom_mode == custom_mode
            ),
        )

    def relative_alt_m(self, timeout_s: float = 10.0) -> float:
        """GLOBAL_POSITION_INT.relative_alt of the next such message, in metres."""
        return float(self.gcs.wait_for("GLOBAL_POSITION_INT", timeout_s).relative_alt) / 1000.0

    def wait_altitude(self, alt_m: float, timeout_s: float = 60.0, tol_m: float = 1.0) -> float:
        """Wait until the relative altitude is within ``tol_m`` of ``alt_m``; the altitude."""
        m = self.gcs.wait_for(
            "GLOBAL_POSITION_INT", timeout_s, lambda m: abs(m.relative_alt / 1000.0 - alt_m) < tol_m
        )
        return float(m.relative_alt) / 1000.0

    def arm(self, timeout_s: float = ARM_TIMEOUT_S) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM, retried until accepted (pre-arm checks pass)."""
        deadline = time.monotonic() + timeout_s
        result = None
        while time.monotonic() < deadline:
            result = self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result == MAV_RESULT_ACCEPTED:
                return
            self.gcs.pump(1.0)
        texts = [m.text for m in self.gcs.of("STATUSTEXT")][-5:]
        raise AssertionError(f"arming refused for {timeout_s} s (last result {result}): {texts}")


@dataclass
class ArduCopterSitl(_Sitl):
    """A running ArduCopter SITL: ``gcs`` on SERIAL0 (TCP), the companion on SERIAL1 (UDP)."""

    speedup: float = 1.0

    @property
    def gcs_port(self) -> int:
        """SERIAL0's TCP port (5760 + 10 x instance)."""
        return 5760 + 10 * self.instance

    #: What the ground-station helpers read, at 10 Hz (ArduPilot streams nothing
    #: on a link until asked: every SRn_/MAVn_ rate is 0 in SITL).
    GCS_STREAMS = (
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    )

    def request_gcs_streams(self, rate_hz: float = 10.0) -> None:
        """SET_MESSAGE_INTERVAL on the ground-station link for :attr:`GCS_STREAMS`."""
        for msg_id in self.GCS_STREAMS:
            result = self.gcs.set_message_interval(msg_id, rate_hz)
            assert result == MAV_RESULT_ACCEPTED, f"stream {msg_id} refused: {result}"

    def set_mode(self, mode: ArduCopterMode, timeout_s: float = 30.0) -> int:
        """MAV_CMD_DO_SET_MODE (param1 1, param2 mode); waits for the HEARTBEAT when accepted."""
        result = self.gcs.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode)
        )
        if result == MAV_RESULT_ACCEPTED:
            self.wait_mode(int(mode), timeout_s)
        return result

    def wait_ready(self, timeout_s: float = ARM_TIMEOUT_S) -> None:
        """Wait for a 3D GPS fix and an EKF using absolute horizontal position."""
        self.gcs.wait_for("GPS_RAW_INT", timeout_s, lambda m: m.fix_type >= 3)
        self.gcs.wait_for(
            "EKF_STATUS_REPORT",
            timeout_s,
            lambda m: (
                m.flags & mavlink.EKF_POS_HORIZ_ABS and m.flags & mavlink.EKF_PRED_POS_HORIZ_ABS
            ),
        )

    def take_off(self, altitude_m: float = 10.0, timeout_s: float = 120.0) -> float:
        """GUIDED, arm (retried until the EKF is ready), MAV_CMD_NAV_TAKEOFF, wait at altitude."""
        # A mode set before the autopilot finished booting is overwritten by its
        # initial mode, and arming succeeds in STABILIZE long before GUIDED may arm
        # (EKF on GPS), where takeoff is then refused: so check the mode from the
        # heartbeat each round and arm only in GUIDED.
        deadline = time.monotonic() + ARM_TIMEOUT_S
        mark = len(self.gcs.log)
        result: int | None = None
        while True:
            if time.monotonic() > deadline:
                texts = [m.text for m in self.gcs.of("STATUSTEXT", mark)][-8:]
                raise AssertionError(f"takeoff refused (last result {result}): {texts}")
            hb = self.gcs.vehicle_heartbeat()
            if hb.custom_mode != ArduCopterMode.GUIDED:
                if hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                    self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                with contextlib.suppress(AssertionError):  # overwritten at boot: again
                    self.set_mode(ArduCopterMode.GUIDED, timeout_s=5.0)
                continue
            if not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                result = self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if result != MAV_RESULT_ACCEPTED:
                    self.gcs.pump(1.0)
                    continue
            result = self.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)
            if result == MAV_RESULT_ACCEPTED:
                break
            self.gcs.pump(1.0)
        return self.wait_altitude(altitude_m, timeout_s, tol_m=max(0.5, 0.1 * altitude_m))

    def centre_sticks(self) -> None:
        """Hold the sticks centred for good (throttle 1500: LOITER holds altitude).

        The SITL's own RC input has the throttle at its minimum: in LOITER (which
        takes the climb rate from the throttle stick) the vehicle then descends,
        lands and disarms. A pilot would centre the stick; here RC_OVERRIDE_TIME
        -1 (overrides never time out) and one RC_CHANNELS_OVERRIDE with channels
        1-4 at 1500 do it (0 on 5-8 leaves them to the RC input).
        """
        self.gcs.set_param("RC_OVERRIDE_TIME", -1)
        for _ in range(3):
            self.gcs.mav.rc_channels_override_send(
                self.sysid, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0
            )
            self.gcs.pump(0.1)

    def hold(self) -> None:
        """Centre the sticks and switch to LOITER (position hold); AssertionError if refused."""
        self.centre_sticks()
        assert self.set_mode(ArduCopterMode.LOITER) == MAV_RESULT_ACCEPTED


@dataclass
class Px4Sitl(_Sitl):
    """A running PX4 SIH SITL: ``gcs`` on its ground-station port, companion on the API link."""

    @property
    def gcs_port(self) -> int:
        """The port PX4 listens on for the ground station (18570 + instance)."""
        return 18570 + self.instance

    @property
    def api_port(self) -> int:
        """The port PX4 listens on for the API / offboard link (14580 + instance)."""
        return 14580 + self.instance

    def stop(self) -> None:
        """Kill PX4 and remove its per-instance lock and socket files in /tmp."""
        super().stop()
        for leftover in (f"px4-sock-{self.instance}", f"px4_lock-{self.instance}"):
            with contextlib.suppress(OSError):
                (Path("/tmp") / leftover).unlink()  # PX4 hard-codes /tmp

    def set_mode(self, main: int, sub: int = 0, timeout_s: float = 30.0) -> int:
        """MAV_CMD_DO_SET_MODE (param1 1, param2 main, param3 sub); waits for it when accepted."""
        custom = px4_custom_mode(main, sub)
        p1, p2, p3 = PX4.set_mode_params(custom)
        # PX4 acks DO_SET_MODE twice (first always ACCEPTED): take the last of them.
        result = self.gcs.command(mavlink.MAV_CMD_DO_SET_MODE, p1, p2, p3, settle_s=0.7)
        if result == MAV_RESULT_ACCEPTED:
            self.wait_mode(custom, timeout_s)
        return result

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Wait for "Ready for takeoff" (STATUSTEXT) or, if it was missed, a 3D GPS fix
        and a valid home position (PX4 arms only then)."""
        end = time.monotonic() + timeout_s
        for m in self.gcs.of("STATUSTEXT"):
            if "ready for takeoff" in m.text.lower():
                return
        while time.monotonic() < end:
            for m in self.gcs.pump(0.2):
                if m.get_type() == "STATUSTEXT" and "ready for takeoff" in m.text.lower():
                    return
            if self.gcs.of("HOME_POSITION") and any(
                g.fix_type >= 3 for g in self.gcs.of("GPS_RAW_INT")[-3:]
            ):
                return
        raise AssertionError(f"PX4 not ready for takeoff within {timeout_s} s")

    def take_off(self, altitude_m: float = 10.0, timeout_s: float = 90.0) -> float:
        """MIS_TAKEOFF_ALT, arm (retried), MAV_CMD_NAV_TAKEOFF (param7 NaN), wait AUTO.LOITER
        at altitude; the altitude reached."""
        self.gcs.set_param("MIS_TAKEOFF_ALT", altitude_m)
        deadline = time.monotonic() + ARM_TIMEOUT_S
        while True:
            self.arm(max(deadline - time.monotonic(), 1.0))
            nan = float("nan")
            result = self.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)
            if result == MAV_RESULT_ACCEPTED:
                break
            if time.monotonic() > deadline:
                raise AssertionError(f"takeoff refused: {result}")
            self.gcs.pump(1.0)
        self.wait_mode(px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER), timeout_s)
        return self.wait_altitude(altitude_m, timeout_s, tol_m=max(0.5, 0.1 * altitude_m))


def _tmpdir(workdir: Path | None, prefix: str) -> tuple[Path, bool]:
    if workdir is not None:
        workdir.mkdir(parents=True, exist_ok=True)
        return workdir, False
    return Path(tempfile.mkdtemp(prefix=prefix)), True


@contextlib.contextmanager
def arducopter_sitl(
    workdir: Path | None = None,
    *,
    speedup: float = 1.0,
    companion_port: int | None = None,
    extra_args: tuple[str, ...] = (),
) -> Iterator[ArduCopterSitl]:
    """Start ArduCopter SITL (X frame, autotest defaults, stored params wiped) and wait for
    its heartbeat on SERIAL0; SERIAL1 sends to ``udpin:127.0.0.1:companion_port``.

    ``workdir`` defaults to a fresh temporary directory (removed afterwards).
    """
    binary, parms = require_arducopter()
    where, owned = _tmpdir(workdir, "arducopter-")
    port = companion_port or free_udp_port()
    sitl: ArduCopterSitl | None = None
    try:
        for _attempt in range(3):
            inst = _pick_instance(_arducopter_ports, 30)
            args = [
                str(binary), "--model", "x", "--speedup", str(speedup), "-I", str(inst), "-w",
                "--serial0", "tcp:0", "--serial1", f"udpclient:127.0.0.1:{port}",
            ]  # fmt: skip
            if parms:
                args += ["--defaults", ",".join(str(p) for p in parms)]
            args += list(extra_args)
            with (where / "sitl.log").open("ab") as log:
                proc = subprocess.Popen(
                    args, cwd=where, stdout=log, stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL, start_new_session=True,
                )  # fmt: skip
            sitl = ArduCopterSitl(where, proc, inst, port, speedup=speedup)
            try:
                sitl.gcs = MavConn(f"tcp:127.0.0.1:{sitl.gcs_port}")
                sitl.gcs.vehicle_heartbeat(START_TIMEOUT_S)
                sitl.request_gcs_streams()
                break
            except (AssertionError, OSError):
                died = not sitl.alive()
                sitl.stop()
                if not died:
                    raise
                sitl = None  # lost a port race with another SITL: try another instance
        if sitl is None:
            raise RuntimeError("ArduCopter SITL did not start: " + (where / "sitl.log").read_text())
        yield sitl
    finally:
        if sitl is not None:
            sitl.stop()
        if owned:
            shutil.rmtree(where, ignore_errors=True)


@contextlib.contextmanager
def px4_sitl(workdir: Path | None = None) -> Iterator[Px4Sitl]:
    """Unpack PX4 SIH into ``workdir`` (once), start it on a free instance, wait for its
    heartbeat on the ground-station port (we talk to 18570 + N from our own socket)."""
    folder = require_px4()
    where, owned = _tmpdir(workdir, "px4-")
    sitl: Px4Sitl | None = None
    try:
        for _attempt in range(3):
            inst = _pick_instance(_px4_ports, 10)
            with (where / "sitl.log").open("ab") as log:
                proc = subprocess.Popen(
                    [str(folder / "start-sih"), str(where / "px4"), str(inst)],
                    cwd=where, stdout=log, stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL, start_new_session=True,
                )  # fmt: skip
            sitl = Px4Sitl(where, proc, inst, 14540 + inst)
            try:
                # PX4 SITL's MAV_SYS_ID is 1 + instance (instance 2 is system 3).
                sitl.gcs = MavConn(f"udpout:127.0.0.1:{18570 + inst}", target_system=inst + 1)
                sitl.gcs.bytewise_params = True
                sitl.gcs.vehicle_heartbeat(START_TIMEOUT_S)
                break
            except (AssertionError, OSError):
                died = not sitl.alive()
                sitl.stop()
                if not died:
                    raise
                sitl = None
        if sitl is None:
            raise RuntimeError("PX4 SITL did not start: " + (where / "sitl.log").read_text())
        yield sitl
    finally:
        if sitl is not None:
            sitl.stop()
        if owned:
            shutil.rmtree(where, ignore_errors=True)


@contextlib.asynccontextmanager
async def arducopter_sitl_async(
    workdir: Path | None = None, **kwargs: Any
) -> AsyncIterator[ArduCopterSitl]:
    """:func:`arducopter_sitl` for async tests (start and stop in a worker thread)."""
    import asyncio

    cm = arducopter_sitl(workdir, **kwargs)
    sitl = await asyncio.to_thread(cm.__enter__)
    try:
        yield sitl
    finally:
        await asyncio.to_thread(cm.__exit__, None, None, None)


@contextlib.asynccontextmanager
async def px4_sitl_async(workdir: Path | None = None) -> AsyncIterator[Px4Sitl]:
    """:func:`px4_sitl` for async tests (start and stop in a worker thread)."""
    import asyncio

    cm = px4_sitl(workdir)
    sitl = await asyncio.to_thread(cm.__enter__)
    try:
        yield sitl
    finally:
        await asyncio.to_thread(cm.__exit__, None, None, None)


# --------------------------------------------------------------------------- fixtures


@pytest.fixture
def arducopter(tmp_path: Path) -> Iterator[ArduCopterSitl]:
    """A started ArduCopter SITL (speedup 4) in ``tmp_path``; skips when not installed."""
    with arducopter_sitl(tmp_path / "arducopter", speedup=4) as sitl:
        yield sitl


@pytest.fixture
def px4(tmp_path: Path) -> Iterator[Px4Sitl]:
    """A started PX4 SIH SITL in ``tmp_path``; skips when not installed."""
    with px4_sitl(tmp_path / "px4") as sitl:
        yield sitl
