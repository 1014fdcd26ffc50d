""":func:`open_link`: the link for a ``--connect`` URL, for an ``async with`` block."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

from companion.adapters.mavlink.link.core import DEFAULT_QUEUE_SIZE, Link
from companion.adapters.mavlink.link.serial import SerialLink
from companion.adapters.mavlink.link.tcp import TcpLink
from companion.adapters.mavlink.link.udp import UdpLink
from companion.adapters.mavlink.link.url import DEFAULT_CONNECT, ConnectUrl, parse_connect_url
from rotorlink.dialect import COMPANION_COMPONENT_ID

__all__ = ["open_link"]


def _make_link(url: ConnectUrl, kwargs: dict[str, Any], rx_batch_s: float) -> Link:
    if url.scheme in ("udpin", "udpout"):
        return UdpLink(url, rx_batch_s=rx_batch_s, **kwargs)
    if url.scheme == "tcp":
        return TcpLink(url, **kwargs)
    return SerialLink(url, **kwargs)


@contextlib.asynccontextmanager
async def open_link(
    url: str | ConnectUrl = DEFAULT_CONNECT,
    *,
    source_system: int,
    source_component: int = COMPANION_COMPONENT_ID,
    signing_key: bytes | None = None,
    queue_size: int = DEFAULT_QUEUE_SIZE,
    rx_batch_s: float = 0.0,
) -> AsyncIterator[Link]:
    """Open a link for the duration of an ``async with`` block.

    ``rx_batch_s`` applies to UDP links (see :class:`UdpLink`); stream transports
    already receive in chunks.

    Raises
    ------
    ConfigError
        ``url`` is malformed.
    LinkError
        The transport could not be opened.
    """
    spec = parse_connect_url(url) if isinstance(url, str) else url
    link = _make_link(
        spec,
        {
            "source_system": source_system,
            "source_component": source_component,
            "signing_key": signing_key,
            "queue_size": queue_size,
        },
        rx_batch_s,
    )
    await link._open()
    body_error: BaseException | None = None
    async with asyncio.TaskGroup() as tg:
        link._start_tasks(tg)
        try:
            yield link
        except BaseException as exc:  # re-raised below, unwrapped
            # Raised after the TaskGroup so callers see the body's own exception,
            # not an ExceptionGroup around it.
            body_error = exc
        finally:
            link.close()
    if body_error is not None:
        raise body_error
