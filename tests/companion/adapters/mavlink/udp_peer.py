"""A plain-socket MAVLink peer for the tests: pymavlink's own codec on a real UDP socket.

It deliberately does not use :mod:`companion.adapters.mavlink.link`, so the link is tested
against an independent implementation.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Any, cast

from rotorlink.dialect import new_codec


class UdpPeer(asyncio.DatagramProtocol):
    """Binds 127.0.0.1:0; queues every decoded message; sends to ``target`` or the last sender."""

    def __init__(self, codec: Any) -> None:
        self.codec = codec
        self.inbox: asyncio.Queue[Any] = asyncio.Queue()
        self.transport: asyncio.DatagramTransport | None = None
        self.target: Any = None
        self.raw_datagrams = 0

    @classmethod
    async def open(cls, *, system: int = 1, component: int = 1, codec: Any = None) -> UdpPeer:
        peer = cls(codec if codec is not None else new_codec(system, component))
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: peer, local_addr=("127.0.0.1", 0))
        return peer

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.raw_datagrams += 1
        self.target = self.target or addr
        for msg in self.codec.parse_buffer(data) or ():
            if msg.get_msgId() >= 0:
                self.inbox.put_nowait(msg)

    def send(self, msg: Any) -> None:
        self.send_raw(msg.pack(self.codec))
        self.codec.seq = (self.codec.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.target is not None
        self.transport.sendto(data, self.target)

    async def expect(self, msg_type: str, timeout_s: float = 5.0) -> Any:
        async with asyncio.timeout(timeout_s):
            while True:
                msg = await self.inbox.get()
                if msg.get_type() == msg_type:
                    return msg

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
