"""Telemetry stream scheduling in simulated time.

Each (link, message id) stream has an interval; its sends fall on the grid
``anchor + k * interval`` of simulated time, so the long-run rate is exact and
does not drift however the physics is chunked. Pure: no clock, no sockets.
"""

from __future__ import annotations

import heapq
import math

__all__ = ["DUE_SLACK_S", "MAX_RATE_HZ", "StreamSchedule"]

#: The physics runs at 1 kHz; faster streams would only repeat samples.
MAX_RATE_HZ = 1000.0
#: A send due this little after ``now`` is due now (float round-off of the grid).
DUE_SLACK_S = 1e-9


class _Stream:
    """One active stream. ``live`` turns False when it is changed or stopped, which
    makes its heap entries stale."""

    __slots__ = ("anchor_s", "interval_s", "k", "live")

    def __init__(self, interval_s: float, anchor_s: float) -> None:
        self.interval_s = interval_s
        self.anchor_s = anchor_s
        self.k = 0
        self.live = True


class StreamSchedule:
    """When each (link, message id) stream is due next, in simulated seconds.

    Notes
    -----
    A heap holds one entry per active stream; changing or stopping a stream marks
    its object dead so that stale heap entries are skipped lazily, which keeps
    every operation O(log n) even when a client changes rates in a loop. An entry
    is ``(due_s, link, msg_id, generation, stream)``: the generation (unique per
    entry's stream) settles every tie before the stream object would be compared,
    and the entry carries its stream, so a send costs no dictionary look-up.
    """

    def __init__(self) -> None:
        self._streams: dict[tuple[int, int], _Stream] = {}
        # (due_s, link, msg_id, generation, stream)
        self._heap: list[tuple[float, int, int, int, _Stream]] = []
        self._generation = 0

    def set_interval(self, link: int, msg_id: int, interval_s: float | None, now_s: float) -> None:
        """Stream ``msg_id`` on ``link`` every ``interval_s`` from ``now_s``; None stops it.

        Raises
        ------
        ValueError
            ``interval_s`` is not a positive finite number.
        """
        key = (link, msg_id)
        self._generation += 1
        if interval_s is None:
            old = self._streams.pop(key, None)
            if old is not None:
                old.live = False
            return
        if not (math.isfinite(interval_s) and interval_s > 0.0):
            raise ValueError(f"stream interval must be positive and finite, got {interval_s}")
        interval_s = max(interval_s, 1.0 / MAX_RATE_HZ)
        old = self._streams.get(key)
        if old is not None:
            if old.interval_s == interval_s:
                return  # a repeated request (MAVSDK retries) must not reset the phase
            old.live = False
        stream = _Stream(interval_s, now_s)
        self._streams[key] = stream
        heapq.heappush(self._heap, (now_s, link, msg_id, self._generation, stream))

    def interval_s(self, link: int, msg_id: int) -> float | None:
        """The current interval of a stream, None when it is off."""
        stream = self._streams.get((link, msg_id))
        return None if stream is None else stream.interval_s

    def next_due_s(self) -> float:
        """Simulated time of the earliest pending send (inf when nothing streams)."""
        heap = self._heap
        while heap:
            head = heap[0]
            if head[4].live:
                return head[0]
            heapq.heappop(heap)
        return math.inf

    def pop_due(self, now_s: float) -> list[tuple[int, int]]:
        """All (link, msg_id) due at or before ``now_s``, each once, rescheduled.

        A stream that fell behind by several periods sends once and skips ahead
        (a real autopilot does not burst stale telemetry either).
        """
        # Called at every stream instant (1000+ times per simulated second with two
        # links at 250 Hz): stale entries are dropped inline and a due entry is
        # rescheduled in place (heapreplace), one heap operation per send.
        due: list[tuple[int, int]] = []
        limit = now_s + DUE_SLACK_S
        heap = self._heap
        floor = math.floor
        replace = heapq.heapreplace
        while heap:
            due_s, link, msg_id, generation, stream = heap[0]
            if not stream.live:
                heapq.heappop(heap)
                continue
            if due_s > limit:
                return due
            due.append((link, msg_id))
            anchor_s, interval_s = stream.anchor_s, stream.interval_s
            k = floor((limit - anchor_s) / interval_s) + 1
            if k <= stream.k:  # (max(k + 1, ...) without the call)
                k = stream.k + 1
            stream.k = k
            replace(heap, (anchor_s + k * interval_s, link, msg_id, generation, stream))
        return due
