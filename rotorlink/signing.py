"""MAVLink 2 signing as both programs read it: the key file format and the signing clock.

A key file holds either exactly 32 raw bytes (the key itself) or a passphrase,
hashed with SHA-256 the way MAVProxy's ``signing setup`` does, so one file keys the
emulator, the companion and a MAVProxy ground station. The companion's link adapter
(``companion.adapters.mavlink.signing``) adds the codec set-up and turns
:class:`SigningKeyError` into its own ``SigningError``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Final

__all__ = [
    "KEY_LEN_BYTES",
    "SIGNING_EPOCH_UNIX_S",
    "SigningKeyError",
    "key_from_passphrase",
    "load_signing_key",
    "signing_timestamp",
]

KEY_LEN_BYTES: Final = 32
#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400


class SigningKeyError(ValueError):
    """A signing key file cannot be read, or holds no usable key."""


def key_from_passphrase(passphrase: str | bytes) -> bytes:
    """SHA-256 of a passphrase (MAVProxy's ``signing setup PASSPHRASE``).

    Raises
    ------
    SigningKeyError
        The passphrase is empty.
    """
    raw = passphrase.encode("utf-8") if isinstance(passphrase, str) else passphrase
    if not raw:
        raise SigningKeyError("empty signing passphrase")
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
    SigningKeyError
        The file cannot be read, or holds an empty passphrase.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key {path}: {exc.strerror or exc}") from exc
    if len(raw) == KEY_LEN_BYTES:
        return raw
    passphrase = raw.strip()
    if not passphrase:
        raise SigningKeyError(f"signing key file {path} is empty")
    return key_from_passphrase(passphrase)


def signing_timestamp(unix_time_s: float) -> int:
    """The MAVLink 2 signing timestamp (10 us units since 2015) of a Unix time."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))
