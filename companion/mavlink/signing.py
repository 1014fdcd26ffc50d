"""MAVLink 2 signing: key files, timestamps, and the codec set-up the link uses.

A key file holds either exactly 32 raw bytes (the key itself) or a passphrase,
hashed with SHA-256 the way MAVProxy's ``signing setup`` does, so one file keys the
emulator, the companion and a MAVProxy ground station.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any, Final

from companion.errors import SigningError
from companion.mavlink.dialect import UNSIGNED_ALLOWED_IDS

__all__ = [
    "KEY_LEN_BYTES",
    "SIGNING_EPOCH_UNIX_S",
    "enable_signing",
    "key_from_passphrase",
    "load_signing_key",
    "signing_timestamp",
]

KEY_LEN_BYTES: Final = 32
#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400


def key_from_passphrase(passphrase: str | bytes) -> bytes:
    """SHA-256 of a passphrase (MAVProxy's ``signing setup PASSPHRASE``)."""
    raw = passphrase.encode("utf-8") if isinstance(passphrase, str) else passphrase
    if not raw:
        raise SigningError("empty signing passphrase")
    return hashlib.sha256(raw).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file.

    Parameters
    ----------
    path
        A file of exactly 32 bytes (the raw key) or a text passphrase (leading and
        trailing whitespace ignored), hashed with SHA-256.

    Returns
    -------
    bytes
        The 32-byte secret key.

    Raises
    ------
    SigningError
        The file cannot be read, or holds an empty passphrase.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read signing key {path}: {exc.strerror or exc}") from exc
    if len(raw) == KEY_LEN_BYTES:
        return raw
    passphrase = raw.strip()
    if not passphrase:
        raise SigningError(f"signing key file {path} is empty")
    return key_from_passphrase(passphrase)


def signing_timestamp(unix_time_s: float) -> int:
    """The MAVLink 2 signing timestamp (10 us units since 2015) of a Unix time."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def _allow_unsigned(_mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED_IDS


def enable_signing(codec: Any, key: bytes, *, link_id: int = 0) -> None:
    """Sign everything ``codec`` packs and reject unsigned input except HEARTBEAT/RADIO_STATUS.

    Raises
    ------
    SigningError
        ``key`` is not 32 bytes.
    """
    if len(key) != KEY_LEN_BYTES:
        raise SigningError(f"signing key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
    codec.signing.secret_key = bytes(key)
    codec.signing.link_id = link_id & 0xFF
    codec.signing.sign_outgoing = True
    codec.signing.allow_unsigned_callback = _allow_unsigned
    codec.signing.timestamp = signing_timestamp(time.time())
