"""MAVLink 2 signing keys: from bytes, a hex string, a passphrase (SHA-256, as MAVProxy's
``signing setup PASSPHRASE``), a key file, or the ``QUADLINK_SIGNING_KEY`` environment variable."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

ENV_VAR = "QUADLINK_SIGNING_KEY"
EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 µs units since 2015-01-01 UTC


def key_from_text(text: str) -> bytes:
    """64 hex digits -> those 32 bytes; anything else is a passphrase -> SHA-256(passphrase)."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    if not t:
        raise ValueError("signing key: empty passphrase")
    return hashlib.sha256(t.encode("utf-8")).digest()


def load_signing_key(source: str | bytes | Path | None = None) -> bytes | None:
    """A 32-byte key from ``source`` (bytes, a file path, hex or passphrase), else from the env var.

    A file holding exactly 32 bytes is taken raw; otherwise its text is hex or a passphrase.
    Returns None when neither ``source`` nor the env var is given.
    """
    if source is None:
        env = os.environ.get(ENV_VAR)
        return key_from_text(env) if env else None
    if isinstance(source, bytes):
        if len(source) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(source)}")
        return source
    p = Path(source)
    if p.is_file():
        raw = p.read_bytes()
        if len(raw) == 32:
            return raw
        return key_from_text(raw.decode("utf-8", errors="strict"))
    return key_from_text(str(source))


def signing_timestamp_now() -> int:
    """Current MAVLink signing timestamp (10 µs units since 2015-01-01)."""
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * 100_000)
