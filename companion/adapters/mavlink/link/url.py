"""``--connect`` URLs: ``udpin:``, ``udpout:``, ``tcp:`` and ``serial:``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from companion.errors import ConfigError

__all__ = ["DEFAULT_CONNECT", "ConnectUrl", "parse_connect_url"]

DEFAULT_CONNECT: Final = "udpin:0.0.0.0:14540"
_DEFAULT_BAUD: Final = 57600


@dataclass(frozen=True, slots=True)
class ConnectUrl:
    """A parsed ``--connect`` URL."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_connect_url(url: str) -> ConnectUrl:
    """Parse ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P`` or ``serial:DEV[:BAUD]``.

    ``udp:`` is accepted as ``udpin:`` (as in MAVProxy).

    Raises
    ------
    ConfigError
        The URL is malformed (a usage error, exit code 2).
    """
    scheme, sep, rest = url.strip().partition(":")
    scheme = scheme.lower()
    if not sep or not rest:
        raise ConfigError(f"bad --connect URL {url!r}: expected SCHEME:ADDRESS")
    if scheme == "udp":
        scheme = "udpin"
    if scheme == "serial":
        device, colon, baud_text = rest.rpartition(":")
        if not colon:
            device, baud_text = rest, str(_DEFAULT_BAUD)
        try:
            baud = int(baud_text)
        except ValueError as exc:
            raise ConfigError(
                f"bad --connect URL {url!r}: baud {baud_text!r} is not a number"
            ) from exc
        if not device or baud <= 0:
            raise ConfigError(f"bad --connect URL {url!r}: expected serial:/dev/ttyX:BAUD")
        return ConnectUrl("serial", device=device, baud=baud)
    if scheme not in ("udpin", "udpout", "tcp"):
        raise ConfigError(f"bad --connect URL {url!r}: scheme must be udpin, udpout, tcp or serial")
    host, colon, port_text = rest.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ConfigError(f"bad --connect URL {url!r}: port {port_text!r} is not a number") from exc
    if not colon or not host or not 0 <= port <= 65535 or (port == 0 and scheme != "udpin"):
        raise ConfigError(f"bad --connect URL {url!r}: expected {scheme}:HOST:PORT")
    return ConnectUrl(scheme, host=host, port=port)
