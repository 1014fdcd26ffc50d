"""``quad-sitl run``: the MAVLink quadrotor emulator (the adapter around the core).

This module owns what :mod:`sitl_sim.mavlink` must not: UDP sockets, the
wall clock, signals and the command line. The clock paces simulated time
against one absolute start instant (``sim = sim0 + speedup * (wall - wall0)``),
so scheduling jitter never accumulates into drift; physics runs in short
slices between which the event loop takes incoming datagrams.

Links:

``udp:HOST:PORT``
    a socket bound to an ephemeral local port that sends to HOST:PORT and takes
    replies on the same socket, learning the peer's address from them (as PX4's
    SITL does). The default links are a ground station on 127.0.0.1:14550 and
    the companion on 127.0.0.1:14540.
``udpin:HOST:PORT``
    a socket bound to HOST:PORT that answers whoever last sent to it.

Either may end in ``,batched`` or ``,single``: several whole frames per UDP
datagram (the default, ``--datagrams``) or exactly one (for a client that needs
it); see :data:`DATAGRAM_MAX_BYTES`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, cast

from rotorlink.signing import SigningKeyError, load_signing_key, signing_timestamp
from rotorlink.stacks import STACKS
from sitl_sim.faults import parse_fault
from sitl_sim.mavlink import HomePosition, MavlinkVehicle
from sitl_sim.params import DEFAULT_PARAMS, ESC_MODES

__all__ = [
    "DEFAULT_OUTS",
    "LinkSpec",
    "configure_parser",
    "main",
    "parse_link",
    "run",
    "serve",
]

log = logging.getLogger("sitl_sim.emulator")

DEFAULT_OUTS: Final = ("udp:127.0.0.1:14550", "udp:127.0.0.1:14540")
#: Wall-clock period of the pacing loop. Short enough that 250 Hz telemetry at
#: speedup 1 leaves in ones and twos, long enough to cost little CPU when idle.
TICK_WALL_S: Final = 0.002
#: Longest stretch of simulated time one physics slice runs (the core's advance_to).
SLICE_SIM_S: Final = 0.02
#: Longest wall time the clock runs slices while catching up without sending what
#: they queued and letting the event loop read the sockets (so a command is never
#: held up behind seconds of physics). Per slice, as before, cost a flush and an
#: event-loop turn every 20 ms of simulated time: at high --speedup a tenth of the
#: process's CPU, in sendto() calls of half-full datagrams and empty loop turns.
YIELD_WALL_S: Final = 0.001
MAX_SPEEDUP: Final = 1000.0
#: If the process was starved (CPU contention, a suspended laptop) for longer than
#: this much wall time, the clock slips instead of catching up: catching up would
#: burst seconds of telemetry at once and overflow every peer's socket buffer.
MAX_LAG_WALL_S: Final = 0.25
#: A catch-up longer than this much wall time (but under MAX_LAG_WALL_S) is logged:
#: the peers saw nothing from the vehicle for that long and, at --speedup X, the
#: vehicle's own timeouts (DIAG_HOVER's 1 s offset timeout) see X times as much.
CATCH_UP_NOTE_WALL_S: Final = 0.1
#: Most datagrams one link takes per event-loop turn (asyncio alone gives one).
DRAIN_MAX_DATAGRAMS: Final = 64
#: Largest datagram a batched link sends: whole frames queued since the last flush
#: (YIELD_WALL_S of catching up, or one pacing tick) go out together up to this size, never a
#: frame split. 1500-byte Ethernet MTU minus the IPv4 and UDP headers, so a batch is
#: never IP-fragmented on a real network (PX4 reports 1500 bytes, "max length of one
#: packet", as a UDP link's free space: Mavlink::get_free_tx_buf,
#: src/modules/mavlink/mavlink_main.cpp).
#:
#: Neither autopilot batches: PX4 frames every message between send_start and
#: send_finish, one sendto() each, from a buffer that "holds exactly one
#: maximum-length frame" (Mavlink::send_bytes / send_finish, mavlink_main.cpp), and
#: ArduPilot's SITL UDP ports send "just 1 packet at a time (so MAVLink packets are
#: aligned on UDP boundaries)" (mavlink_packetise, libraries/AP_HAL/utility/
#: packetise.cpp, used by AP_HAL_SITL/UARTDriver.cpp). Batching is this emulator's
#: own economy: at high --speedup one sendto() per link per slice instead of one per
#: frame. MAVLink over UDP is a byte stream cut into datagrams at frame boundaries;
#: pymavlink, MAVSDK and the companion parse every frame of such a datagram (tested
#: against the real process: tests/sitl_sim/test_emulator_datagrams.py). ``,single``
#: on a link, or ``--datagrams single``, gives the autopilots' one frame per datagram.
DATAGRAM_MAX_BYTES: Final = 1500 - 20 - 8
DATAGRAM_MODES: Final = ("batched", "single")


@dataclass(frozen=True)
class LinkSpec:
    """One ``--out`` link: ``udp`` sends to (host, port); ``udpin`` binds to it.

    ``datagrams``: ``batched`` (several frames per datagram), ``single`` (one), or
    None for the emulator's ``--datagrams`` default.
    """

    kind: str
    host: str
    port: int
    datagrams: str | None = None

    def __str__(self) -> str:
        tail = "" if self.datagrams is None else f",{self.datagrams}"
        return f"{self.kind}:{self.host}:{self.port}{tail}"


def parse_link(text: str) -> LinkSpec:
    """Parse ``udp:HOST:PORT`` / ``udpin:HOST:PORT``, optionally ``,batched`` / ``,single``.

    (argparse type.)

    Raises
    ------
    argparse.ArgumentTypeError
        On any other form, or a port outside 1..65535 (0 too, for ``udp``).
    """
    datagrams: str | None = None
    address, comma, option = text.partition(",")
    if comma:
        if option not in DATAGRAM_MODES:
            raise argparse.ArgumentTypeError(
                f"link option must be one of {', '.join(DATAGRAM_MODES)}, got {option!r}"
            )
        datagrams = option
    kind, sep, rest = address.partition(":")
    host, sep2, port_text = rest.rpartition(":")
    if not (sep and sep2) or kind not in ("udp", "udpin") or not host:
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT or udpin:HOST:PORT, got {text!r}")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}") from None
    low = 1 if kind == "udp" else 0
    if not low <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return LinkSpec(kind, host, port, datagrams)


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speedup must be a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_SPEEDUP):
        raise argparse.ArgumentTypeError(f"speedup must be in (0, {MAX_SPEEDUP:g}], got {text}")
    return value


def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"system id must be an integer, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"system id must be 1..255, got {value}")
    return value


def _esc_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"ESC rate must be a number, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value <= 500.0):
        raise argparse.ArgumentTypeError(f"ESC rate must be in [0, 500] Hz, got {text}")
    return value


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add ``quad-sitl run``'s options (docs/INTERFACES.md, "Commands") to ``parser``."""
    parser.add_argument(
        "--out",
        action="append",
        type=parse_link,
        metavar="udp:HOST:PORT",
        help="a MAVLink link (repeatable; default: "
        + " and ".join(DEFAULT_OUTS)
        + "); udpin:HOST:PORT listens instead; a ',single' or ',batched' suffix"
        " overrides --datagrams for that link",
    )
    parser.add_argument(
        "--datagrams",
        choices=DATAGRAM_MODES,
        default="batched",
        help="batched: several whole frames per UDP datagram, up to"
        f" {DATAGRAM_MAX_BYTES} bytes (default); single: one frame per datagram,"
        " as PX4 and ArduPilot send",
    )
    parser.add_argument(
        "--framing",
        choices=("fast", "pymavlink"),
        default="fast",
        help="fast: the emulator's own framing of pre-packed payloads (default);"
        " pymavlink: every frame packed by pymavlink (the same bytes, slower: the"
        " benchmark's reference)",
    )
    parser.add_argument(
        "--speedup", type=_speedup, default=1.0, help="simulated seconds per wall second"
    )
    parser.add_argument(
        "--fault",
        action="append",
        type=parse_fault,
        default=[],
        metavar="M:kt=S|M:friction=B",
        help="rotor fault at start (repeatable; M is 1..4 or 'all')",
    )
    parser.add_argument(
        "--noise",
        choices=("none", "paper", "realistic"),
        default="realistic",
        help="ESC telemetry noise preset",
    )
    parser.add_argument("--seed", type=int, default=None, help="reproducible noise and spread")
    parser.add_argument("--sysid", type=_sysid, default=1, help="MAVLink system id")
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="require MAVLink 2 signing (32-byte key or passphrase file)",
    )
    parser.add_argument(
        "--autopilot",
        choices=tuple(STACKS),  # generic, ardupilot, px4 (rotorlink.stacks)
        default="generic",
        help="MAVLink personality: the emulator's own protocol (default), ArduCopter or PX4",
    )
    parser.add_argument(
        "--esc-rate",
        type=_esc_rate,
        default=None,
        metavar="HZ",
        help="per-ESC telemetry refresh rate, ESCs polled round-robin (parameter SIM_ESC_RATE;"
        " default: generic 0 = every sample, ardupilot 10, px4 20)",
    )
    parser.add_argument(
        "--esc-mode",
        choices=ESC_MODES,
        default="speed",
        help="ESC control: speed = closed speed loop (default), duty = open loop, the command"
        " is the duty cycle (parameter SIM_ESC_MODE 0 / 1)",
    )
    parser.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        default="info",
        help="stderr log level",
    )


class _LinkProtocol(asyncio.DatagramProtocol):
    """One link's socket: hands datagrams to the core, learns the peer address."""

    def __init__(
        self,
        emulator: _Emulator,
        index: int,
        peer: tuple[Any, ...] | None,
        batched: bool = True,
    ) -> None:
        self._emulator = emulator
        self._index = index
        self.peer = peer
        #: Several frames per datagram (see DATAGRAM_MAX_BYTES), else one each.
        self.batched = batched
        self.transport: asyncio.DatagramTransport | None = None
        self._sock: socket.socket | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)
        # A second handle on the same (non-blocking) socket, to drain it: see
        # datagram_received.
        sock = transport.get_extra_info("socket")
        if sock is not None:
            self._sock = socket.socket(fileno=os.dup(sock.fileno()))
            self._sock.setblocking(False)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._take(data, addr)
        # asyncio hands over one datagram per event-loop turn, and while the clock
        # catches up the loop turns once per YIELD_WALL_S (starved, once per physics
        # slice, SLICE_SIM_S): a starved emulator read 50 datagrams per simulated
        # second, fewer than a
        # companion's offsets, and its inbound queue (and every command's latency)
        # grew without bound. So take what is already queued now, up to a bound.
        sock = self._sock
        for _ in range(DRAIN_MAX_DATAGRAMS):
            if sock is None:
                return
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.error_received(exc)
                return
            self._take(data, addr)
            sock = self._sock

    def send_frames(self, frames: list[bytes]) -> None:
        """Send ``frames`` in order: as few datagrams as fit (batched), else one each."""
        transport, peer = self.transport, self.peer
        if transport is None or peer is None:
            return
        if not self.batched:
            for frame in frames:
                transport.sendto(frame, peer)
            return
        start, size = 0, 0
        for i, frame in enumerate(frames):
            n = len(frame)
            if size + n > DATAGRAM_MAX_BYTES and size:
                transport.sendto(b"".join(frames[start:i]), peer)
                start, size = i, 0
            size += n
        transport.sendto(b"".join(frames[start:]), peer)

    def _take(self, data: bytes, addr: tuple[Any, ...]) -> None:
        if self.peer != addr:
            if self.peer is not None:
                log.info("link %d: peer is now %s:%s", self._index, addr[0], addr[1])
            self.peer = addr
        self._emulator.on_datagram(self._index, data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet: normal at start-up.
        log.debug("link %d: %s", self._index, exc)


class _Emulator:
    """Sockets + clock around one :class:`MavlinkVehicle`."""

    def __init__(self, core: MavlinkVehicle, speedup: float) -> None:
        self.core = core
        self.speedup = speedup
        self.protocols: list[_LinkProtocol] = []
        self.slips = 0
        self.slipped_s = 0.0

    def on_datagram(self, index: int, data: bytes) -> None:
        self.core.receive(index, data)
        self.flush()

    def flush(self) -> None:
        """Send what the core queued: per link in order, batched links in few datagrams."""
        out = self.core.drain()
        if not out:
            return
        protocols = self.protocols
        if len(protocols) == 1:
            protocols[0].send_frames([frame for _, frame in out])
            return
        per_link: list[list[bytes]] = [[] for _ in protocols]
        for index, frame in out:
            per_link[index].append(frame)
        for proto, frames in zip(protocols, per_link, strict=True):
            if frames:
                proto.send_frames(frames)

    async def pace(self, stop: asyncio.Event) -> None:
        """Run simulated time at ``speedup`` x wall time until ``stop`` is set.

        Notes
        -----
        The target is recomputed from one anchor, ``sim0 + speedup * (wall - wall0)``,
        on every tick, so sleep overshoot and slice granularity never accumulate:
        over a run the simulated/wall ratio is exact up to one physics step. The
        anchor moves only when the process fell behind by more than
        ``MAX_LAG_WALL_S`` (a slip, logged), never in normal running.
        """
        loop = asyncio.get_running_loop()
        core = self.core
        wall0 = loop.time()
        sim0 = core.time_s
        dt = core.physics_dt_s
        max_lag_sim_s = MAX_LAG_WALL_S * self.speedup
        last_signing_s = 0.0
        while not stop.is_set():
            target = sim0 + (loop.time() - wall0) * self.speedup
            lag_s = target - core.time_s
            if lag_s > max_lag_sim_s:
                self.slips += 1
                self.slipped_s += lag_s
                log.warning(
                    "behind by %.3f s of simulated time (--speedup %g too high for this CPU?);"
                    " slipping the clock",
                    lag_s,
                    self.speedup,
                )
                wall0, sim0 = loop.time(), core.time_s
                target = sim0
            elif lag_s > CATCH_UP_NOTE_WALL_S * self.speedup:
                log.info(
                    "catching up %.3f s of simulated time (%.3f s of wall time held up)",
                    lag_s,
                    lag_s / self.speedup,
                )
            if (now_unix := time.time()) - last_signing_s >= 1.0:
                core.set_signing_time(signing_timestamp(now_unix))
                last_signing_s = now_unix
            yielded = loop.time()
            while target - core.time_s >= dt and not stop.is_set():
                core.advance_to(min(target, core.time_s + SLICE_SIM_S))
                if loop.time() - yielded >= YIELD_WALL_S:
                    self.flush()
                    await asyncio.sleep(0)  # let datagrams in between slices
                    yielded = loop.time()
            self.flush()
            # A plain sleep (stop is checked each tick): wait_for would build a task
            # 500 times a second.
            await asyncio.sleep(TICK_WALL_S)


async def _open_link(
    emulator: _Emulator, index: int, spec: LinkSpec, datagrams: str = "batched"
) -> asyncio.DatagramTransport:
    loop = asyncio.get_running_loop()
    try:
        infos = await loop.getaddrinfo(spec.host, spec.port, type=socket.SOCK_DGRAM)
    except OSError as exc:
        raise OSError(f"cannot resolve {spec}: {exc}") from exc
    family, _, _, _, sockaddr = infos[0]
    if spec.kind == "udp":
        local: tuple[Any, ...] = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
        peer: tuple[Any, ...] | None = sockaddr
    else:
        local, peer = sockaddr, None
    mode = spec.datagrams or datagrams
    proto = _LinkProtocol(emulator, index, peer, batched=mode == "batched")
    try:
        transport, _ = await loop.create_datagram_endpoint(
            lambda: proto, local_addr=local, family=family
        )
    except OSError as exc:
        raise OSError(f"cannot open {spec}: {exc.strerror or exc}") from exc
    emulator.protocols.append(proto)
    sockname = transport.get_extra_info("sockname")
    log.info(
        "link %d: %s (local port %s, %s datagrams)",
        index,
        spec,
        sockname[1] if sockname else "?",
        mode,
    )
    return transport


async def serve(
    core: MavlinkVehicle,
    links: Sequence[LinkSpec],
    speedup: float,
    stop: asyncio.Event | None = None,
    *,
    datagrams: str = "batched",
) -> None:
    """Run the emulator until ``stop`` is set, or SIGINT / SIGTERM.

    ``datagrams``: the links' default, ``batched`` or ``single`` (a link's own
    :attr:`LinkSpec.datagrams` wins).

    Raises
    ------
    OSError
        A link cannot be opened (address in use, unresolvable host).
    """
    if len(links) != core.n_links:
        raise ValueError("one link spec per core link is needed")
    loop = asyncio.get_running_loop()
    stop = stop if stop is not None else asyncio.Event()
    emulator = _Emulator(core, speedup)
    transports: list[asyncio.DatagramTransport] = []
    installed: list[signal.Signals] = []
    try:
        for index, spec in enumerate(links):
            transports.append(await _open_link(emulator, index, spec, datagrams))
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, stop.set)
                installed.append(sig)
        log.info(
            "quad-sitl running: %s, sysid %d, speedup %g, %d link(s)",
            core.stack.name,
            core.system_id,
            speedup,
            len(links),
        )
        await emulator.pace(stop)
        log.info(
            "stopping at simulated t = %.3f s (%d clock slip(s), %.3f s)",
            core.time_s,
            emulator.slips,
            emulator.slipped_s,
        )
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        for transport in transports:
            transport.close()


def run(args: argparse.Namespace) -> int:
    """``quad-sitl run``: build the vehicle from ``args`` and serve until stopped.

    Returns 0 on a clean stop, 2 on bad arguments or a link that cannot be opened.
    """
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper()),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
    links: list[LinkSpec] = list(args.out) if args.out else [parse_link(o) for o in DEFAULT_OUTS]
    key: bytes | None = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"quad-sitl run: {exc}", file=sys.stderr)
            return 2
    from sitl_sim.personality.select import build_face  # the slow imports: after the cheap checks
    from sitl_sim.vehicle import SimVehicle

    try:
        params = DEFAULT_PARAMS.with_esc_mode(getattr(args, "esc_mode", "speed"))
        vehicle = SimVehicle(params, noise=args.noise, seed=args.seed)
        for fault in args.fault:
            for name, value in fault.params():
                vehicle.set_param(name, value)
    except (KeyError, ValueError) as exc:
        print(f"quad-sitl run: bad --fault or --noise: {exc}", file=sys.stderr)
        return 2
    lat_deg, lon_deg, alt_m = vehicle.home_lat_lon_alt
    autopilot = getattr(args, "autopilot", "generic")
    core = build_face(
        autopilot,
        vehicle,
        n_links=len(links),
        system_id=args.sysid,
        signing_key=key,
        signing_timestamp=signing_timestamp(time.time()),
        home=HomePosition(lat_deg, lon_deg, alt_m),
        esc_rate_hz=getattr(args, "esc_rate", None),
    )
    core.set_fast_framing(getattr(args, "framing", "fast") == "fast")
    # Load (or compile) the physics' machine code before the clock starts: its
    # first call costs about a second, which would slip the clock at boot.
    from sitl_sim.physics.kernel import warm_up

    warm_up(batch=False)
    try:
        asyncio.run(
            serve(core, links, args.speedup, datagrams=getattr(args, "datagrams", "batched"))
        )
    except OSError as exc:
        print(f"quad-sitl run: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sitl_sim.emulator``: the same as ``quad-sitl run``."""
    parser = argparse.ArgumentParser(prog="quad-sitl run", description=__doc__.splitlines()[0])
    configure_parser(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
