"""An asyncio MAVLink 2 link: UDP, TCP or serial bytes into pymavlink's parser.

::

    async with open_link("udpin:0.0.0.0:14540", source_system=1) as link:
        await link.send(link.codec.heartbeat_encode(18, 8, 0, 0, 4))
        async for msg in link:          # pymavlink message objects
            ...

Every transport feeds the generated dialect's parser (``parse_buffer``) from an
asyncio protocol or reader callback, so nothing blocks the event loop and no thread
is started (serial ports use ``os.open`` + ``termios`` + ``loop.add_reader``).
Datagrams holding one plain frame (the usual case) take the equivalent, faster
:class:`~companion.adapters.mavlink.fastpath.FrameDecoder` first.
Garbage, CRC failures, unknown message ids and signing rejections are counted in
:class:`LinkStats` and logged at debug level; they never raise. Received messages
go to a bounded queue that drops its oldest entry when full, so a flood cannot
grow memory; ``stats.dropped`` says how often that happened.

URLs (``--connect``)
    ``udpin:HOST:PORT``   bind there; reply to whoever last sent a valid frame
    ``udpout:HOST:PORT``  send to HOST:PORT from an ephemeral port, take replies on it
    ``tcp:HOST:PORT``     TCP client; reconnects with backoff if the peer goes away
    ``serial:DEVICE:BAUD``  raw 8N1 serial port (BAUD defaults to 57600)

Layout
    ``url.py``      ``--connect`` URLs: :class:`ConnectUrl`, :func:`parse_connect_url`
    ``core.py``     :class:`Link`, the transport-independent core (codec, signing,
                    stats, receive queue), :class:`LinkStats`
    ``udp.py``      :class:`UdpLink` (udpin, udpout)
    ``tcp.py``      :class:`TcpLink`
    ``serial.py``   :class:`SerialLink`
    ``factory.py``  :func:`open_link`
    The in-memory link is :mod:`companion.adapters.mavlink.memory`. Every module logs to
    ``companion.adapters.mavlink.link``.
"""

from __future__ import annotations

from companion.adapters.mavlink.link.core import DEFAULT_QUEUE_SIZE, Link, LinkStats, ValuesReceiver
from companion.adapters.mavlink.link.factory import open_link
from companion.adapters.mavlink.link.serial import SerialLink
from companion.adapters.mavlink.link.tcp import TcpLink
from companion.adapters.mavlink.link.udp import UdpLink
from companion.adapters.mavlink.link.url import DEFAULT_CONNECT, ConnectUrl, parse_connect_url

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_QUEUE_SIZE",
    "ConnectUrl",
    "Link",
    "LinkStats",
    "SerialLink",
    "TcpLink",
    "UdpLink",
    "ValuesReceiver",
    "open_link",
    "parse_connect_url",
]
