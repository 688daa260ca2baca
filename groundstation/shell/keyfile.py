"""The --signing-key file: a passphrase, read here (the key itself is derived in the sans-IO
groundstation.mav.signing, as MAVProxy's signing setup derives it)."""

from __future__ import annotations

from pathlib import Path

from groundstation.mav.signing import key_from_text


def read_key(path: str | Path) -> bytes:
    """A --signing-key FILE holds a passphrase (surrounding white space ignored)."""
    return key_from_text(Path(path).read_text(encoding="utf-8"), str(path))
