"""A seeded lossy UDP relay for MAVLink: a bad radio link between two real endpoints.

The relay owns two sockets. The *vehicle side* binds ``vehicle_port`` (the
emulator's ``--out udp:127.0.0.1:<vehicle_port>`` points at it) and learns the
vehicle's address from whatever arrives there, so a restarted emulator (new
source port) is followed without help. The *companion side* sends from its own
ephemeral socket to the companion's ``udpin`` port; the companion learns that
socket as its peer and replies to it, and the relay carries the replies back.

Every MAVLink frame is judged once by a :class:`LinkProfile`, with one seeded
:class:`random.Random` per direction (so the two directions do not perturb
each other's draws). A datagram holding several frames (the emulator batches
its telemetry, as PX4 does; ArduPilot's UDP ports send what the loop queued) is
split into its frames first, and the frames of one datagram that survive with
the same delivery time go on together, in one datagram as they came: on a clean
link nothing changes, and on a bad one each frame has its own fate, as it had
when every frame was a datagram. Bytes that are not MAVLink frames are one unit.
The judgement:

- loss: independent (``loss``) and bursty (a Gilbert-Elliott two-state
  chain: ``burst_enter`` / ``burst_exit`` per frame, ``burst_loss`` inside
  a burst);
- duplication (``duplicate``: a second copy, with its own delay);
- latency ``latency_s`` plus uniform jitter in ``[-jitter_s, +jitter_s]``
  (clipped at 0): jitter larger than the datagram spacing reorders by itself;
- explicit reordering (``reorder``: that datagram is held back a further
  ``reorder_delay_s``).

``cut()`` drops everything in both directions until ``restore()``. Optional
per-direction ``transform`` callables may rewrite (or drop, by returning None)
a frame before it is judged: the ESC-dropout test uses it. ``inject_*``
put arbitrary bytes on the wire as if they came from that side (the fuzzer's
way in), bypassing the profile.

A single daemon thread does all of it (``selectors`` plus a heap of pending
deliveries); it is a test tool, not product code, and a thread keeps it
usable from synchronous tests that drive subprocesses.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import random
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal

__all__ = [
    "CLEAN",
    "MAX_DATAGRAM",
    "RADIO_BAD",
    "DirectionStats",
    "LinkProfile",
    "LossyRelay",
    "Transform",
    "split_frames",
]

#: Rewrites one frame (or drops it: None). Runs on the relay thread.
Transform = Callable[[bytes], bytes | None]
Direction = Literal["up", "down"]  # up: vehicle -> companion, down: companion -> vehicle


@dataclass(frozen=True)
class LinkProfile:
    """What the link does to each frame (probabilities per frame, times in seconds)."""

    loss: float = 0.0
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_loss: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.02
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "burst_enter", "burst_exit", "burst_loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability, got {p!r}")
        for name in ("reorder_delay_s", "latency_s", "jitter_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0")


#: A perfect link (the relay then only adds its own sub-millisecond hop).
CLEAN = LinkProfile()
#: The issue's bad radio: 20 % random loss, 5 % duplication, reordering, 30 ms +- 20 ms.
RADIO_BAD = LinkProfile(loss=0.20, duplicate=0.05, reorder=0.05, latency_s=0.030, jitter_s=0.020)


@dataclass
class DirectionStats:
    """Counters of one direction (frames; bytes that are not MAVLink count as one)."""

    received: int = 0
    delivered: int = 0
    lost: int = 0
    burst_lost: int = 0
    cut: int = 0
    duplicated: int = 0
    reordered: int = 0
    transformed_away: int = 0
    injected: int = 0
    late: int = 0  # delivered out of arrival order
    #: Longest a frame waited past its due time in the relay (its own hold-up:
    #: scheduling, the GIL), seconds.
    max_overdue_s: float = 0.0


@dataclass
class _Chain:
    rng: random.Random
    in_burst: bool = False
    last_seq_delivered: int = -1
    stats: DirectionStats = field(default_factory=DirectionStats)


#: Largest datagram the relay puts together from one datagram's surviving frames.
MAX_DATAGRAM = 65507


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink 1 / 2 frames of ``data``, in order; what does not parse is one last unit.

    Frame lengths from the headers alone (MAVLink 2: 10 header + payload + 2 CRC, plus
    13 of signature when the incompat flag says signed; MAVLink 1: 6 + payload + 2):
    the relay judges frames, it does not check them (the endpoints do).
    """
    units: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            length = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and i + 2 <= n:
            length = 8 + data[i + 1]
        else:
            length = n - i
        if i + length > n:
            length = n - i
        units.append(data[i : i + length])
        i += length
    return units


class LossyRelay:
    """Relay UDP datagrams between a vehicle and a companion through a bad link.

    Parameters
    ----------
    companion_port
        The companion's ``udpin`` port on ``host``.
    profile
        The link's behaviour (both directions, unless :attr:`down_profile` is set for the
        companion -> vehicle one); change either live.
    seed
        Seeds both directions' random streams (``seed`` and ``seed + 1``).
    vehicle_port
        Port the vehicle sends to; 0 picks a free one (read :attr:`vehicle_port`).
    up, down
        Optional :data:`Transform` for vehicle -> companion and companion -> vehicle.
    """

    def __init__(
        self,
        companion_port: int,
        profile: LinkProfile = CLEAN,
        *,
        seed: int = 0,
        host: str = "127.0.0.1",
        vehicle_port: int = 0,
        up: Transform | None = None,
        down: Transform | None = None,
    ) -> None:
        self.profile = profile
        #: When set, the companion -> vehicle direction uses this instead of :attr:`profile`.
        self.down_profile: LinkProfile | None = None
        self.up_transform = up
        self.down_transform = down
        self._companion_addr = (host, companion_port)
        self._vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vside.bind((host, vehicle_port))
        self._cside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cside.bind((host, 0))
        for s in (self._vside, self._cside):
            s.setblocking(False)
            # 250 Hz ESC streams plus a fuzzer: do not let the kernel drop for us.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.vehicle_port = int(self._vside.getsockname()[1])
        self.companion_side_port = int(self._cside.getsockname()[1])
        self.vehicle_addr: tuple[str, int] | None = None
        self._chains: dict[Direction, _Chain] = {
            "up": _Chain(random.Random(seed)),
            "down": _Chain(random.Random(seed + 1)),
        }
        self._cut = False
        self._lock = threading.Lock()
        # (due, order, direction, arrival seq, source datagram (-1: never merged), bytes)
        self._heap: list[tuple[float, int, Direction, int, int, bytes]] = []
        self._order = itertools.count()
        self._arrival = {"up": itertools.count(), "down": itertools.count()}
        self._datagrams = itertools.count()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-relay", daemon=True)
        self._thread.start()

    # --- control ---------------------------------------------------------------------------

    def cut(self) -> None:
        """Drop everything, both directions, until :meth:`restore` (pending ones too)."""
        with self._lock:
            self._cut = True
            self._heap.clear()

    def restore(self) -> None:
        """End a :meth:`cut`."""
        with self._lock:
            self._cut = False

    def reseed(self, seed: int) -> None:
        """Restart both directions' random streams from ``seed`` (burst state cleared)."""
        with self._lock:
            for k, direction in enumerate(("up", "down")):
                chain = self._chains[direction]  # type: ignore[index]
                chain.rng.seed(seed + k)
                chain.in_burst = False

    @property
    def is_cut(self) -> bool:
        """True between :meth:`cut` and :meth:`restore`."""
        return self._cut

    def stats(self, direction: Direction) -> DirectionStats:
        """A copy of one direction's counters ("up" = vehicle -> companion)."""
        with self._lock:
            return DirectionStats(**vars(self._chains[direction].stats))

    def inject_to_companion(self, data: bytes) -> None:
        """Send ``data`` to the companion from the relay's socket (as if the vehicle said it)."""
        self._chains["up"].stats.injected += 1
        self._sendto(self._cside, data, self._companion_addr)

    def inject_to_vehicle(self, data: bytes) -> None:
        """Send ``data`` to the vehicle (as if the companion said it); no-op before it spoke."""
        addr = self.vehicle_addr
        if addr is not None:
            self._chains["down"].stats.injected += 1
            self._sendto(self._vside, data, addr)

    def close(self) -> None:
        """Stop the thread and close the sockets (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake_w.send(b"x")
        self._thread.join(5.0)
        for s in (self._vside, self._cside, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> LossyRelay:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- the link --------------------------------------------------------------------------

    @staticmethod
    def _sendto(sock: socket.socket, data: bytes | bytearray, addr: tuple[str, int]) -> None:
        # A full buffer or a peer that went away: a radio drops it too.
        with contextlib.suppress(OSError):
            sock.sendto(data, addr)

    def _judge(self, direction: Direction, data: bytes, now: float) -> None:
        """Decide the fate of each frame of one received datagram; schedule its deliveries."""
        units = split_frames(data)
        group = next(self._datagrams) if len(units) > 1 else -1
        for unit in units:
            self._judge_unit(direction, unit, now, group)

    def _judge_unit(self, direction: Direction, data: bytes, now: float, group: int) -> None:
        """Decide the fate of one frame; schedule its deliveries (copies never merged)."""
        chain = self._chains[direction]
        st = chain.stats
        st.received += 1
        seq = next(self._arrival[direction])
        transform = self.up_transform if direction == "up" else self.down_transform
        if transform is not None:
            out = transform(data)
            if out is None:
                st.transformed_away += 1
                return
            data = out
        if self._cut:
            st.cut += 1
            return
        p = self.profile
        if direction == "down" and self.down_profile is not None:
            p = self.down_profile
        rng = chain.rng
        # Gilbert-Elliott: the state moves first, then this datagram is judged in it.
        if chain.in_burst:
            chain.in_burst = rng.random() >= p.burst_exit
        else:
            chain.in_burst = rng.random() < p.burst_enter
        if chain.in_burst and rng.random() < p.burst_loss:
            st.burst_lost += 1
            return
        if rng.random() < p.loss:
            st.lost += 1
            return
        copies = 2 if rng.random() < p.duplicate else 1
        if copies == 2:
            st.duplicated += 1
        for copy in range(copies):
            delay = p.latency_s + (rng.uniform(-p.jitter_s, p.jitter_s) if p.jitter_s else 0.0)
            if rng.random() < p.reorder:
                st.reordered += 1
                delay += p.reorder_delay_s
            heapq.heappush(
                self._heap,
                (
                    now + max(delay, 0.0),
                    next(self._order),
                    direction,
                    seq,
                    group if copy == 0 else -1,
                    data,
                ),
            )

    def _deliver_due(self, now: float) -> float | None:
        """Send what is due; return the time until the next delivery (None: nothing pending)."""
        # [direction, source datagram, due, bytes]: frames of one datagram due together
        # go on together, in their order.
        out: list[list[Any]] = []
        while self._heap and self._heap[0][0] <= now:
            due, _, direction, seq, group, data = heapq.heappop(self._heap)
            chain = self._chains[direction]
            chain.stats.max_overdue_s = max(chain.stats.max_overdue_s, now - due)
            if seq < chain.last_seq_delivered:
                chain.stats.late += 1
            chain.last_seq_delivered = max(chain.last_seq_delivered, seq)
            chain.stats.delivered += 1
            last = out[-1] if out else None
            if (
                group >= 0
                and last is not None
                and last[0] == direction
                and last[1] == group
                and last[2] == due
                and len(last[3]) + len(data) <= MAX_DATAGRAM
            ):
                last[3] += data
            else:
                out.append([direction, group, due, bytearray(data)])
        for direction, _, _, data in out:
            if direction == "up":
                self._sendto(self._cside, data, self._companion_addr)
            elif self.vehicle_addr is not None:
                self._sendto(self._vside, data, self.vehicle_addr)
        return self._heap[0][0] - now if self._heap else None

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._vside, selectors.EVENT_READ, "up")
        sel.register(self._cside, selectors.EVENT_READ, "down")
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            while not self._stop.is_set():
                with self._lock:
                    wait = self._deliver_due(time.monotonic())
                events = sel.select(0.05 if wait is None else min(wait, 0.05))
                now = time.monotonic()
                for key, _ in events:
                    if key.data is None:
                        return
                    sock: socket.socket = key.fileobj  # type: ignore[assignment]
                    # Drain the socket: one select wake-up per datagram is too slow at 500/s.
                    for _ in range(256):
                        try:
                            data, addr = sock.recvfrom(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break  # e.g. ICMP port unreachable surfaced on a UDP socket
                        with self._lock:
                            if key.data == "up":
                                self.vehicle_addr = addr
                            self._judge(key.data, data, now)
        finally:
            sel.close()
