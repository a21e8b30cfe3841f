"""--signing-key FILE, read the same way by `mavctl` and `sim-bridge`."""

from __future__ import annotations

from pathlib import Path


class SigningKeyError(ValueError):
    """A bad --signing-key file; str() is one line."""


def read_signing_key(path: str) -> bytes:
    """32 raw bytes, or 64 hex digits."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise SigningKeyError(f"--signing-key {path}: cannot read: {e.strerror or e}") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise SigningKeyError(f"--signing-key {path}: must hold 32 bytes (or 64 hex digits), got {len(data)} bytes")
