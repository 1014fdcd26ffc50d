"""A pymavlink ground station on a real UDP socket, and what it needs.

``MavClient(source=(255, 190), key=None)``
    binds 127.0.0.1:0 (``.port``), learns the emulator's address from the first
    datagram, keeps every decoded message in ``.log`` (arrival times in ``.wall``);
    ``pump(s)``, ``wait_for(type, timeout_s, cond, since=index)``, ``send(msg)``,
    ``send_raw(bytes)``, ``command(cmd, *params) -> MAV_RESULT`` (retries like MAVSDK),
    ``set_rate(msg_id, hz)``.
``free_udp_port()``
    a UDP port on 127.0.0.1 that was free a moment ago.
``REPO``
    the repository root (the working directory of the processes the harness starts).

Used by the tests (``tests/sitl_sim/conftest.py``'s emulator fixtures,
:mod:`harness.flight`) and the benchmarks alike.
"""

from __future__ import annotations

import contextlib
import gc
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rotorlink.dialect import mavlink, new_codec

__all__ = ["RECEIVE_BUFFER_BYTES", "REPO", "MavClient", "free_udp_port"]

REPO = Path(__file__).resolve().parents[1]
#: Receive buffer a :class:`MavClient` asks for (see its constructor).
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


def free_udp_port() -> int:
    """A UDP port that was free a moment ago (for clients that insist on binding themselves)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


#: Messages kept between two ``gc.freeze()`` calls (see :meth:`MavClient.pump`).
FREEZE_EVERY_MESSAGES = 5000


class MavClient:
    """A MAVLink endpoint on a real UDP socket (``udpin``-style: binds, learns the emulator).

    Every message received is kept in :attr:`log` so tests can look back.
    """

    def __init__(self, source: tuple[int, int] = (255, 190), *, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # The default receive buffer (208 KiB) holds ~0.2 s of the emulator's telemetry
        # at --speedup 2: a client starved for longer (a loaded machine) loses the
        # overflow in the kernel (RcvbufErrors) and a test reads it as a low stream rate
        # (measured: 0.4 s pauses gave 223 ESC_STATUS per simulated s, 348 datagrams
        # dropped; with this buffer 250.0 and none). The kernel caps it at rmem_max.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sock.bind(("127.0.0.1", 0))
        self.port = int(self.sock.getsockname()[1])
        self.mav = new_codec(*source)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
        self.peer: tuple[str, int] | None = None
        self.log: list[Any] = []
        self.wall: list[float] = []  # arrival wall time of each entry of ``log``
        self._frozen_at = 0  # len(log) at the last gc.freeze()

    def close(self) -> None:
        self.sock.close()

    def pump(self, duration_s: float) -> list[Any]:
        """Receive for ``duration_s``; return what arrived."""
        end = time.monotonic() + duration_s
        got: list[Any] = []
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(max(left, 1e-3))
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                break
            self.peer = addr
            now = time.monotonic()
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_msgId() >= 0:
                    got.append(msg)
                    self.log.append(msg)
                    self.wall.append(now)
            if len(self.log) - self._frozen_at >= FREEZE_EVERY_MESSAGES:
                # The log keeps every message of a flight (tests index into it), hundreds
                # of thousands of objects that each full collection walked while holding
                # the GIL: 25-61 ms of CPU per gen-2 pass on a quiet machine, and on a
                # loaded one a relay thread in the same process held a companion frame
                # 0.77 s past due (the PX4 personality's offboard-loss failsafe then
                # flew RTL). Frozen, the kept messages are no longer walked.
                gc.freeze()
                self._frozen_at = len(self.log)
        return got

    def wait_for(
        self,
        type_: str,
        timeout_s: float = 10.0,
        cond: Callable[[Any], bool] = lambda m: True,
        since: int | None = None,
    ) -> Any:
        """The next ``type_`` message satisfying ``cond``; AssertionError after ``timeout_s``.

        With ``since`` (an index into :attr:`log`), messages already received from there
        on count too.
        """
        if since is not None:
            for msg in self.log[since:]:
                if msg.get_type() == type_ and cond(msg):
                    return msg
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for msg in self.pump(min(0.05, max(end - time.monotonic(), 1e-3))):
                if msg.get_type() == type_ and cond(msg):
                    return msg
        raise AssertionError(f"no {type_} within {timeout_s} s")

    def send(self, msg: Any) -> None:
        assert self.peer is not None, "no emulator heard yet"
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(frame, self.peer)

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0, target: int = 1) -> int:
        """Send COMMAND_LONG (retrying like MAVSDK, same confirmation) and return the ACK result."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for _ in range(3):
            self.send(mavlink.MAVLink_command_long_message(1, target, cmd, 0, *p))
            with contextlib.suppress(AssertionError):
                ack = self.wait_for("COMMAND_ACK", timeout_s / 3, lambda m: m.command == cmd)
                return int(ack.result)
        raise AssertionError(f"command {cmd} not acknowledged")

    def set_rate(self, msg_id: int, rate_hz: float) -> None:
        assert (
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
            == mavlink.MAV_RESULT_ACCEPTED
        )
