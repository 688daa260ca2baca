"""MAVLink 2 message signing, as ArduPilot and MAVProxy do it. Pure: frames and times in.

* The key is 32 bytes: the SHA-256 of a passphrase, as MAVProxy's ``signing setup PASSPHRASE``
  derives it (MAVProxy/modules/mavproxy_signing.py), so the same passphrase works in both.
* A signed frame (incompat_flags bit MAVLINK_IFLAG_SIGNED) ends with a 13-byte block: link id
  (1), timestamp (6, little-endian, units of 10 us since 2015-01-01 00:00 UTC) and the first 6
  bytes of SHA-256(key + frame up to and including the timestamp) (mavlink-devguide
  guide/message_signing.md).
* Timestamps must increase strictly per (link id, system, component) stream; a stream never
  seen before is accepted only if its timestamp is at most one minute behind ours.

:class:`Verifier` does what pymavlink's ``MAVLink.check_signature`` does with one difference
that matters: pymavlink stores a stream's timestamp *before* it checks the signature, so one
forged frame with a huge timestamp locks the real stream out until that time comes. Here the
timestamp is recorded only for a frame whose signature is good.
"""

from __future__ import annotations

import enum
import hashlib
import struct
from pymavlink.dialects.v20 import ardupilotmega as mavlink

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015 = 1420070400          # 2015-01-01T00:00:00Z, Unix seconds
NEW_STREAM_WINDOW = 60 * 100_000  # one minute, in 10 us units


def key_from_passphrase(passphrase: str) -> bytes:
    """MAVProxy's derivation (SigningModule.passphrase_to_key): SHA-256 of the passphrase's
    ASCII bytes (MAVProxy encodes as ASCII, so a non-ASCII passphrase is refused here too)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def key_from_text(text: str, where: str) -> bytes:
    """The key a --signing-key file's text gives: its passphrase (surrounding white space
    ignored). ``where`` names the file in the error."""
    text = text.strip()
    if not text:
        raise ValueError(f"{where}: empty: the signing key file holds a passphrase")
    try:
        return key_from_passphrase(text)
    except UnicodeEncodeError:
        raise ValueError(f"{where}: the passphrase must be ASCII, as MAVProxy's signing setup takes it") from None


def timestamp_at(unix_seconds: float) -> int:
    """A signing timestamp: 10 us units since 2015-01-01."""
    return max(0, int((unix_seconds - EPOCH_2015) * 100_000))


class Verdict(enum.Enum):
    GOOD = "good"             # signed with our key, timestamp fresh for its stream
    UNSIGNED = "unsigned"
    BAD = "bad"               # signed, but not with our key, or a replayed / stale timestamp
    NOT_V2 = "not-v2"         # MAVLink 1 cannot carry a signature


def frame_is_signed(frame: bytes) -> bool:
    return len(frame) > 10 and frame[0] == 0xFD and bool(frame[2] & IFLAG_SIGNED)


class Verifier:
    """Checks signed frames against one key, per-stream timestamps included."""

    def __init__(self, key: bytes):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self.key = bytes(key)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts = {v: 0 for v in Verdict}

    def check(self, frame: bytes, now_unix: float) -> Verdict:
        v = self._check(bytes(frame), now_unix)
        self.counts[v] += 1
        return v

    def _check(self, frame: bytes, now_unix: float) -> Verdict:
        if not frame or frame[0] != 0xFD:
            return Verdict.NOT_V2
        if not frame_is_signed(frame):
            return Verdict.UNSIGNED
        if len(frame) < 12 + SIGNATURE_LEN:
            return Verdict.BAD
        sysid, compid = frame[5], frame[6]
        link_id = frame[-13]
        lo, hi = struct.unpack("<IH", frame[-12:-6])
        ts = lo | (hi << 32)
        sig = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if sig != frame[-6:]:
            return Verdict.BAD                 # and nothing about its stream is remembered
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                return Verdict.BAD             # a replay, or out of order
        elif ts + NEW_STREAM_WINDOW < timestamp_at(now_unix):
            return Verdict.BAD                 # a new stream from more than a minute ago
        self.streams[key] = ts
        return Verdict.GOOD


class Resigner:
    """Recorded messages signed anew (``groundstation replay --forward --signing-key``): each is
    packed again as from its own system, component and sequence number, signed with ``key`` and
    a timestamp of now. A recorded signature cannot be kept: a receiver that saw the frame
    rejects it as a replay, and one that did not rejects a stream from more than a minute ago;
    an unsigned frame has none. One timestamp counter serves every stream, so each stream's
    timestamps increase strictly, and it never lags the clock (a stream first heard late in a
    long log is still fresh)."""

    def __init__(self, key: bytes, link_id: int = 0):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self.mav = mavlink.MAVLink(None)
        sign_outgoing(self.mav, key, link_id, 0.0)

    def frame(self, msg, now_unix: float) -> bytes | None:
        """The message as a frame signed now; None for one the dialect does not know (its
        CRC_EXTRA is needed to pack it again)."""
        if isinstance(msg, mavlink.MAVLink_unknown) or type(msg).pack is mavlink.MAVLink_message.pack:
            return None
        mav = self.mav
        mav.srcSystem, mav.srcComponent, mav.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
        mav.signing.timestamp = max(int(mav.signing.timestamp), timestamp_at(now_unix))
        return bytes(msg.pack(mav))


def sign_outgoing(mav, key: bytes, link_id: int, now_unix: float) -> None:
    """Make a pymavlink MAVLink object sign what it packs (its ``_pack`` appends the block and
    advances the timestamp by one per frame), starting from the present."""
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = max(int(mav.signing.timestamp or 0), timestamp_at(now_unix))
