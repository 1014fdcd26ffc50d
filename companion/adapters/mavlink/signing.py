"""MAVLink 2 signing in the companion: key files, timestamps, and the codec set-up the link uses.

The key file format and the signing clock are the protocol's (:mod:`rotorlink.signing`,
shared with the emulator); this adapter raises the service's
:class:`~companion.errors.SigningError` for them and sets a codec up for signing.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from companion.errors import SigningError
from rotorlink import signing as _protocol
from rotorlink.dialect import UNSIGNED_ALLOWED_IDS
from rotorlink.signing import KEY_LEN_BYTES, SIGNING_EPOCH_UNIX_S, signing_timestamp

__all__ = [
    "KEY_LEN_BYTES",
    "SIGNING_EPOCH_UNIX_S",
    "enable_signing",
    "key_from_passphrase",
    "load_signing_key",
    "signing_timestamp",
]


def key_from_passphrase(passphrase: str | bytes) -> bytes:
    """SHA-256 of a passphrase (MAVProxy's ``signing setup PASSPHRASE``).

    Raises
    ------
    SigningError
        The passphrase is empty.
    """
    try:
        return _protocol.key_from_passphrase(passphrase)
    except _protocol.SigningKeyError as exc:
        raise SigningError(str(exc)) from exc


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file (:func:`rotorlink.signing.load_signing_key`).

    Raises
    ------
    SigningError
        The file cannot be read, or holds an empty passphrase.
    """
    try:
        return _protocol.load_signing_key(path)
    except _protocol.SigningKeyError as exc:
        raise SigningError(str(exc)) from exc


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
