"""In-memory MAVLink links with the :class:`~companion.adapters.mavlink.link.Link` interface.

For unit tests of the vehicle proxy, the session and the service: two connected
ends, each packing real MAVLink 2 frames (sequence numbers, signing) that the other
end's real parser decodes, without sockets::

    vehicle_end, companion_end = memory_link_pair(
        a_system=1, a_component=1, b_system=1, b_component=191
    )
    vehicle_end.send_nowait(vehicle_end.codec.heartbeat_encode(2, 0, 129, 16, 4))
    msg = await companion_end.recv()

``pair.cut()`` / ``pair.restore()`` on an end simulate a radio link that silently
loses everything (both directions), as a lost link does.
"""

from __future__ import annotations

from typing import Any

from companion.adapters.mavlink.link import DEFAULT_QUEUE_SIZE, Link
from rotorlink.dialect import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID

__all__ = ["MemoryLink", "memory_link_pair"]


class MemoryLink(Link):
    """One end of an in-memory link; frames written are fed to the peer at once."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._peer: MemoryLink | None = None
        self._cut = False
        self.frames_lost = 0

    @property
    def peer(self) -> MemoryLink | None:
        return self._peer

    def connect(self, peer: MemoryLink) -> None:
        """Wire this end to ``peer`` (both directions)."""
        self._peer = peer
        peer._peer = self

    def cut(self) -> None:
        """Silently lose every frame in both directions until :meth:`restore`."""
        self._cut = True
        if self._peer is not None:
            self._peer._cut = True

    def restore(self) -> None:
        """Undo :meth:`cut`."""
        self._cut = False
        if self._peer is not None:
            self._peer._cut = False

    def _write(self, frame: bytes) -> bool:
        peer = self._peer
        if peer is None:
            return False
        if self._cut or peer.closed:
            # Like a radio: the sender cannot tell the frame went nowhere.
            self.frames_lost += 1
            return True
        peer.feed(frame, datagram=True)
        return True


def memory_link_pair(
    *,
    a_system: int = 1,
    a_component: int = AUTOPILOT_COMPONENT_ID,
    b_system: int = 1,
    b_component: int = COMPANION_COMPONENT_ID,
    signing_key: bytes | None = None,
    b_signing_key: bytes | None = None,
    queue_size: int = DEFAULT_QUEUE_SIZE,
) -> tuple[MemoryLink, MemoryLink]:
    """Two connected in-memory ends: ``a`` (default: the vehicle) and ``b`` (us).

    ``signing_key`` keys both ends unless ``b_signing_key`` gives ``b`` another one
    (to test rejection of frames signed with the wrong key).
    """
    a = MemoryLink(
        source_system=a_system,
        source_component=a_component,
        signing_key=signing_key,
        queue_size=queue_size,
        name="memory-a",
    )
    b = MemoryLink(
        source_system=b_system,
        source_component=b_component,
        signing_key=b_signing_key if b_signing_key is not None else signing_key,
        queue_size=queue_size,
        name="memory-b",
    )
    a.connect(b)
    return a, b
