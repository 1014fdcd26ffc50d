"""A seeded MAVLink fuzzer: garbage, broken frames and valid frames with absurd values.

:class:`MavFuzzer` yields datagrams of these kinds (:data:`KINDS`), in a
seeded, reproducible mix:

``random``
    random bytes, half of them starting with the MAVLink 2 magic 0xFD;
``bitflip``
    a valid frame with 1-3 flipped bits (the CRC catches it);
``truncated``
    a valid frame cut short;
``bad_crc``
    a valid frame whose two CRC bytes are replaced;
``bad_length``
    a valid frame whose length byte lies (longer or shorter than the payload);
``absurd``
    a *valid* frame (correct CRC) from the impersonated system/component whose
    fields are physically absurd: NaN / inf / negative rpm / huge currents in
    ESC_STATUS, NaN attitude and position, ``time_usec`` jumping back or far
    forward, NaN or out-of-range actuator values; and, aimed at a vehicle,
    SET_ACTUATOR_CONTROL_TARGET offsets with NaN, inf, roll/pitch/thrust
    patterns and amplitudes far beyond DIAG_MAX_AMP.

``target="companion"`` impersonates the vehicle (system ``sysid``,
component 1) and sends vehicle telemetry; ``target="vehicle"`` impersonates
the companion (component 191) and sends what a companion sends. The fuzzer
never builds a valid command that would change the vehicle's mode, arming or
parameters: the tests measure robustness to bad input, not obedience to a
valid order.

Frames are built with the project's own dialect (:mod:`rotorlink.dialect`),
so CRC_EXTRA and field layout match what the endpoints parse.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any, Literal

from rotorlink.dialect import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    mavlink,
    new_codec,
)

__all__ = ["KINDS", "MavFuzzer", "Target"]

Target = Literal["companion", "vehicle"]
KINDS: tuple[str, ...] = ("random", "bitflip", "truncated", "bad_crc", "bad_length", "absurd")

_BAD_FLOATS = (math.nan, math.inf, -math.inf, -1.0e9, 1.0e9, 3.4e38, -0.0)


class MavFuzzer:
    """Seeded fuzz datagrams for one target.

    Parameters
    ----------
    seed
        The whole stream is a function of the seed.
    target
        ``"companion"``: vehicle telemetry frames; ``"vehicle"``: companion frames.
    sysid
        The vehicle's system id (both impersonations use it).
    weights
        Relative weight per kind (default: all equal).
    time_jumps
        Let ``absurd`` frames carry ``time_usec`` jumping back or far forward. A
        companion must read those as a vehicle reboot and abort its session; turn them
        off to check that a session *completes* through the rest of the fuzz.
    now_us
        The vehicle's current boot time [us] (e.g. from the ground station's latest
        ATTITUDE); without it the fuzzer keeps its own clock, which a companion sees
        as another vehicle's time.
    """

    def __init__(
        self,
        seed: int,
        target: Target = "companion",
        *,
        sysid: int = 1,
        weights: dict[str, float] | None = None,
        time_jumps: bool = True,
        now_us: Callable[[], int] | None = None,
    ) -> None:
        self._rng = random.Random(seed)
        self.time_jumps = time_jumps
        self._now_us = now_us
        self.target = target
        self.sysid = sysid
        self._codec = new_codec(
            sysid, AUTOPILOT_COMPONENT_ID if target == "companion" else COMPANION_COMPONENT_ID
        )
        w = weights or {}
        unknown = set(w) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown fuzz kinds: {sorted(unknown)}")
        self._kinds = list(KINDS)
        self._weights = [float(w.get(k, 1.0)) for k in KINDS]
        #: How many datagrams of each kind were produced.
        self.counts: Counter[str] = Counter()
        self._boot_us = 10_000_000

    # --- valid templates --------------------------------------------------------------------

    def _bad(self) -> float:
        return self._rng.choice(_BAD_FLOATS)

    def _valid_msg(self) -> Any:
        """A plausible message for this target (the base for the mutations)."""
        rng = self._rng
        if self.target == "companion":
            self._tick()
            pick = rng.randrange(4)
            if pick == 0:
                return mavlink.MAVLink_esc_status_message(
                    0,
                    self._boot_us,
                    [rng.randrange(5000, 9000) for _ in range(4)],
                    [rng.uniform(14.0, 16.0) for _ in range(4)],
                    [rng.uniform(3.0, 8.0) for _ in range(4)],
                )
            if pick == 1:
                return mavlink.MAVLink_actuator_output_status_message(
                    self._boot_us, 4, [rng.uniform(0.3, 0.6) for _ in range(4)] + [0.0] * 28
                )
            if pick == 2:
                return mavlink.MAVLink_attitude_message(
                    self._boot_us // 1000, 0.01, -0.01, 0.2, 0.0, 0.0, 0.0
                )
            return mavlink.MAVLink_local_position_ned_message(
                self._boot_us // 1000, 0.0, 0.0, -5.0, 0.0, 0.0, 0.0
            )
        pick = rng.randrange(3)
        if pick == 0:
            return mavlink.MAVLink_set_actuator_control_target_message(
                0, 3, self.sysid, 1, [rng.uniform(-0.01, 0.01) for _ in range(4)] + [0.0] * 4
            )
        if pick == 1:
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        return mavlink.MAVLink_named_value_float_message(0, b"RH_FUZZ", rng.random())

    def _tick(self) -> None:
        if self._now_us is not None:
            self._boot_us = int(self._now_us())
        else:
            self._boot_us += self._rng.randrange(1_000, 10_000)

    def _ms(self, t_us: int) -> int:
        """A uint32 time_boot_ms: ``t_us`` in ms, or any value at all with time jumps on."""
        if self.time_jumps:
            return self._rng.randrange(0, 2**32)
        return (t_us // 1000) % 2**32

    def _absurd_msg(self) -> Any:
        """A valid frame whose values are physically absurd."""
        rng = self._rng
        bad = self._bad
        if self.target == "companion":
            self._tick()
            pick = rng.randrange(6)
            # time_usec jumping back (to near boot) or far forward, or plausible.
            t = rng.choice(
                (self._boot_us, rng.randrange(0, 1_000_000), self._boot_us + 10**12, 2**63)
                if self.time_jumps
                else (self._boot_us,)
            )
            if pick == 0:
                rpm = [rng.choice((-(2**31), -5000, 0, 2**31 - 1)) for _ in range(4)]
                return mavlink.MAVLink_esc_status_message(
                    0, t, rpm, [bad() for _ in range(4)], [bad() for _ in range(4)]
                )
            if pick == 1:
                return mavlink.MAVLink_esc_status_message(
                    rng.choice((0, 4, 255)),
                    t,
                    [rng.randrange(-(2**31), 2**31) for _ in range(4)],
                    [rng.uniform(14.0, 16.0) for _ in range(4)],
                    [rng.choice((1.0e6, -1.0e6, math.nan)) for _ in range(4)],
                )
            if pick == 2:
                return mavlink.MAVLink_actuator_output_status_message(
                    t, rng.choice((0, 4, 32, 255)), [bad() for _ in range(32)]
                )
            if pick == 3:
                return mavlink.MAVLink_attitude_message(self._ms(t), *[bad() for _ in range(6)])
            if pick == 4:
                return mavlink.MAVLink_local_position_ned_message(
                    self._ms(t), *[bad() for _ in range(6)]
                )
            return mavlink.MAVLink_esc_info_message(
                0,
                t,
                rng.randrange(65536),
                rng.randrange(256),
                rng.randrange(256),
                rng.randrange(256),
                [rng.randrange(65536) for _ in range(4)],
                [rng.randrange(2**32) for _ in range(4)],
                [rng.randrange(-32768, 32768) for _ in range(4)],
            )
        pick = rng.randrange(3)
        if pick == 0:  # non-finite and huge offsets
            controls = [bad() for _ in range(8)]
        elif pick == 1:  # roll / pitch / thrust patterns, well beyond DIAG_MAX_AMP
            a = rng.choice((0.1, 0.5, 1.0, 10.0))
            pattern = rng.choice(([-1, 1, 1, -1], [1, -1, 1, -1], [1, 1, 1, 1]))
            controls = [a * s for s in pattern] + [0.0] * 4
        else:  # random mixtures at random scales
            a = rng.choice((0.01, 0.1, 1.0, 100.0))
            controls = [rng.uniform(-a, a) for _ in range(8)]
        return mavlink.MAVLink_set_actuator_control_target_message(
            rng.randrange(2**63), rng.choice((3, 0, 1, 255)), self.sysid, 1, controls
        )

    def _pack(self, msg: Any) -> bytearray:
        frame = bytearray(msg.pack(self._codec, force_mavlink1=False))
        self._codec.seq = (self._codec.seq + 1) % 256
        return frame

    # --- the stream -------------------------------------------------------------------------

    def frame(self) -> bytes:
        """One fuzz datagram."""
        rng = self._rng
        kind = rng.choices(self._kinds, self._weights)[0]
        self.counts[kind] += 1
        if kind == "random":
            data = bytearray(rng.randbytes(rng.randrange(1, 300)))
            if rng.random() < 0.5:
                data[0] = 0xFD
            return bytes(data)
        if kind == "absurd":
            return bytes(self._pack(self._absurd_msg()))
        frame = self._pack(self._valid_msg())
        if kind == "bitflip":
            # Flip bits after the magic byte: a flipped magic is just 'random'.
            for _ in range(rng.randrange(1, 4)):
                frame[rng.randrange(1, len(frame))] ^= 1 << rng.randrange(8)
        elif kind == "truncated":
            frame = frame[: rng.randrange(1, len(frame))]
        elif kind == "bad_crc":
            crc_at = len(frame) - 2
            old = bytes(frame[crc_at:])
            while bytes(frame[crc_at:]) == old:
                frame[crc_at:] = rng.randbytes(2)
        elif kind == "bad_length":
            old_len = frame[1]
            while frame[1] == old_len:
                frame[1] = rng.randrange(256)
        return bytes(frame)

    def frames(self, n: int) -> Iterator[bytes]:
        """``n`` fuzz datagrams."""
        for _ in range(n):
            yield self.frame()
