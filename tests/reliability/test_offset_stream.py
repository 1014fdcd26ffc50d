"""The excitation offsets reach the vehicle at the rate of docs/INTERFACES.md, counted on the wire.

The relay between the companion and the emulator timestamps every
SET_ACTUATOR_CONTROL_TARGET the companion sends; docs/INTERFACES.md asks for 50 Hz or
more of vehicle time while in DIAG_HOVER. The service sends one per wake-up on a
fixed grid (``offset_rate_hz``, 60 by default), so a late wake-up must not lower
the rate.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from companion.mavlink.dialect import mavlink
from tests.harness.flight import RelayFlight

from .conftest import SPEEDUP

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

_MAGIC_V2 = 0xFD
_OFFSETS_ID = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET


def test_offsets_reach_the_vehicle_at_50_hz_or_more(
    flight: RelayFlight, short_session: tuple[str, ...]
) -> None:
    sent_at: list[float] = []

    def record(data: bytes) -> bytes:
        if (
            len(data) > 10
            and data[0] == _MAGIC_V2
            and int.from_bytes(data[7:10], "little") == (_OFFSETS_ID)
        ):
            sent_at.append(time.monotonic())
        return data

    flight.relay.down_transform = record
    try:
        run = flight.diagnose(*short_session)
    finally:
        flight.relay.down_transform = None
    assert run.rc in (0, 3), run.stderr[-3000:]
    assert run.report["verdict"] != "aborted", run.report
    t = np.array(sent_at)
    assert len(t) > 200, len(t)
    # Count per second of vehicle time, away from the stream's two ends.
    window_local_s = 1.0 / SPEEDUP
    edges = np.arange(t[0] + window_local_s, t[-1] - window_local_s, window_local_s)
    counts = np.histogram(t, bins=edges)[0]
    assert len(counts) >= 8, counts
    assert counts.min() >= 50, counts
    # ... and not far above the configured 60 Hz: one offset per wake-up, no doubles.
    assert np.median(counts) <= 66, counts
