"""The excitation offsets reach the vehicle at the rate of docs/INTERFACES.md, counted on the wire.

The relay between the companion and the emulator sees every
SET_ACTUATOR_CONTROL_TARGET the companion sends; docs/INTERFACES.md asks for 50 Hz or
more of vehicle time while in DIAG_HOVER. The service sends one per wake-up on a
fixed grid (``offset_rate_hz``, 60 by default), so a late wake-up must not lower
the rate.

The offsets are counted by the companion's own send times (each message's
``time_usec``, the companion's monotonic uptime), not by their arrival at the relay,
which a starved test process would bunch up. Only seconds without a companion-side
stall are judged: when the companion's own loop wakes later than the grid's catch-up
window (a starved machine) it skips the missed sends and logs the stall's interval
(``offset stream stalled from A to B s``); a second that holds such a stall says
nothing about the sender. Too few clean seconds (a machine starved throughout) skip
the test with the figures; a sender that streams too slowly on a machine that let it
run still fails.
"""

from __future__ import annotations

import itertools
import re
import time

import numpy as np
import pytest

from harness.flight import RelayFlight
from rotorlink.dialect import mavlink

from .conftest import SPEEDUP

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

_MAGIC_V2 = 0xFD
_OFFSETS_ID = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
_STALL = re.compile(r"offset stream stalled from ([0-9.]+) to ([0-9.]+) s")
#: Fewest clean vehicle seconds that make a verdict (a 10 s session has about 12).
_MIN_CLEAN = 5


def test_offsets_reach_the_vehicle_at_50_hz_or_more(
    flight: RelayFlight, short_session: tuple[str, ...]
) -> None:
    recv_at: list[float] = []
    sent_usec: list[int] = []

    def record(data: bytes) -> bytes:
        if (
            len(data) > 10
            and data[0] == _MAGIC_V2
            and int.from_bytes(data[7:10], "little") == (_OFFSETS_ID)
        ):
            recv_at.append(time.monotonic())
            # time_usec, the payload's first field (zero-truncation may shorten it).
            payload = data[10 : 10 + min(8, data[1])]
            sent_usec.append(int.from_bytes(payload.ljust(8, b"\0"), "little"))
        return data

    flight.relay.down_transform = record
    try:
        run = flight.diagnose(*short_session)
    finally:
        flight.relay.down_transform = None
    assert run.rc in (0, 3), run.stderr[-3000:]
    assert run.report["verdict"] != "aborted", run.report
    assert len(sent_usec) > 200, len(sent_usec)
    # The companion's send times on the monotonic clock: its uptime plus the offset
    # its least-delayed datagram shows (arrival is never before sending).
    up = np.array(sent_usec, dtype=float) * 1e-6
    t = np.sort(up + float(np.min(np.array(recv_at) - up)))
    stalls = [(float(a), float(b)) for a, b in _STALL.findall(run.stderr)]

    # Count per second of vehicle time, away from the stream's two ends.
    window_local_s = 1.0 / SPEEDUP
    edges = np.arange(t[0] + window_local_s, t[-1] - window_local_s, window_local_s)
    counts = np.histogram(t, bins=edges)[0]
    assert len(counts) >= 8, counts
    clean = np.array(
        [not any(a < hi and b > lo for a, b in stalls) for lo, hi in itertools.pairwise(edges)]
    )
    figures = f"counts {counts.tolist()}, clean {clean.astype(int).tolist()}, stalls {stalls}"
    if clean.sum() < _MIN_CLEAN:
        pytest.skip(f"the companion's loop stalled in all but {clean.sum()} seconds: {figures}")
    assert counts[clean].min() >= 50, figures
    # ... and not far above the configured 60 Hz: one offset per wake-up, no doubles.
    assert np.median(counts) <= 66, figures
