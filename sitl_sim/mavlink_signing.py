"""MAVLink 2 signing keys and timestamps for the emulator.

A key file holds either exactly 32 raw bytes (the key itself) or a passphrase,
which is hashed with SHA-256 the way MAVProxy's ``signing setup`` does, so that
the same file keys the emulator, the companion and a MAVProxy ground station.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Final

from companion.errors import SigningError

__all__ = ["KEY_LEN_BYTES", "SIGNING_EPOCH_UNIX_S", "load_signing_key", "signing_timestamp"]

KEY_LEN_BYTES: Final = 32
#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400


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
    return hashlib.sha256(passphrase).digest()


def signing_timestamp(unix_time_s: float) -> int:
    """The MAVLink 2 signing timestamp (10 us units since 2015) of a Unix time."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))
