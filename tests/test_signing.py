"""MAVLink 2 signing: MAVProxy's key, pymavlink's frames, and no lock-out by a forged timestamp."""

from __future__ import annotations

import hashlib

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.codec import pack_frame
from groundstation.mav.signing import (EPOCH_2015, Verdict, Verifier, frame_is_signed, key_from_passphrase,
                                   sign_outgoing, timestamp_at)

KEY = key_from_passphrase("correct horse battery staple")
NOW = 1_800_000_000.0


def signed_sender(key=KEY, sysid=1, link_id=0, now=NOW):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    sign_outgoing(mav, key, link_id, now)
    return mav


def hb():
    return mavlink.MAVLink_heartbeat_message(1, 3, 0, 10, 4, 3)


def test_the_key_is_mavproxys():
    # MAVProxy's signing setup: sha256 of the passphrase
    assert KEY == hashlib.sha256(b"correct horse battery staple").digest() and len(KEY) == 32
    with pytest.raises(UnicodeEncodeError):
        key_from_passphrase("clé")
    assert timestamp_at(EPOCH_2015 + 1.0) == 100_000


def test_pymavlink_signed_frames_verify_and_a_wrong_key_does_not():
    frame = pack_frame(signed_sender(), hb())
    assert frame_is_signed(frame)
    assert Verifier(KEY).check(frame, NOW) is Verdict.GOOD
    assert Verifier(key_from_passphrase("other")).check(frame, NOW) is Verdict.BAD
    assert Verifier(KEY).check(pack_frame(mavlink.MAVLink(None, 1, 1), hb()), NOW) is Verdict.UNSIGNED
    tampered = bytearray(frame)
    tampered[12] ^= 1                       # a payload byte
    assert Verifier(KEY).check(bytes(tampered), NOW) is Verdict.BAD


def test_a_replayed_frame_is_rejected():
    mav, v = signed_sender(), Verifier(KEY)
    f1, f2 = pack_frame(mav, hb()), pack_frame(mav, hb())
    assert [v.check(f, NOW) for f in (f1, f2, f1, f2)] == [Verdict.GOOD, Verdict.GOOD, Verdict.BAD, Verdict.BAD]


def test_a_new_stream_more_than_a_minute_old_is_rejected():
    old = pack_frame(signed_sender(now=NOW - 61.0), hb())
    assert Verifier(KEY).check(old, NOW) is Verdict.BAD
    assert Verifier(KEY).check(pack_frame(signed_sender(now=NOW - 59.0), hb()), NOW) is Verdict.GOOD


def test_a_forged_huge_timestamp_does_not_lock_the_real_stream_out():
    v = Verifier(KEY)
    real = signed_sender()
    assert v.check(pack_frame(real, hb()), NOW) is Verdict.GOOD
    # the attacker has no key: a frame claiming the same stream with a timestamp a year ahead
    forged = signed_sender(key=key_from_passphrase("guess"), now=NOW + 365 * 86400)
    assert v.check(pack_frame(forged, hb()), NOW) is Verdict.BAD
    assert v.check(pack_frame(real, hb()), NOW) is Verdict.GOOD          # still accepted
    # pymavlink's own check records the forged timestamp first, and then refuses the real one
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    real2 = signed_sender()
    rx.parse_buffer(pack_frame(real2, hb()))
    with pytest.raises(mavlink.MAVError):
        rx.parse_buffer(pack_frame(forged, hb()))
    with pytest.raises(mavlink.MAVError):
        rx.parse_buffer(pack_frame(real2, hb()))                    # locked out: why we check ourselves


def test_the_new_stream_window_is_a_minute_exactly_and_timestamps_never_go_below_zero():
    """A new stream whose first timestamp is exactly NEW_STREAM_WINDOW behind now is still fresh
    (the rule is 'more than a minute ago'), one unit more is not; the timestamp of a time before
    2015 is 0, not negative."""
    import struct
    from groundstation.mav.signing import NEW_STREAM_WINDOW
    assert NEW_STREAM_WINDOW == 60 * 100_000
    frame = pack_frame(signed_sender(now=NOW - 60.0), hb())
    lo, hi = struct.unpack("<IH", frame[-12:-6])
    ts = lo | (hi << 32)
    at_edge = EPOCH_2015 + (ts + NEW_STREAM_WINDOW + 0.5) / 100_000      # timestamp_at(now) = ts + window
    assert timestamp_at(at_edge) == ts + NEW_STREAM_WINDOW
    assert Verifier(KEY).check(frame, at_edge) is Verdict.GOOD
    assert Verifier(KEY).check(frame, at_edge + 1e-5) is Verdict.BAD
    assert timestamp_at(EPOCH_2015 - 10.0) == 0 and timestamp_at(EPOCH_2015) == 0


def test_what_is_not_a_signed_v2_frame():
    """MAVLink 1, an empty frame, a v2 frame without the signed flag (another incompatibility
    flag set instead), and one with the flag but shorter than a frame: not signed, unsigned, or
    bad, never good."""
    v = Verifier(KEY)
    assert v.check(b"", NOW) is Verdict.NOT_V2 and v.check(b"\xfe" + bytes(20), NOW) is Verdict.NOT_V2
    frame = pack_frame(signed_sender(), hb())
    assert frame_is_signed(frame) and not frame_is_signed(frame[:10]) and not frame_is_signed(b"\xfd" + frame[1:2])
    other_flag = bytearray(frame[:-13])
    other_flag[2] = 0x02
    assert not frame_is_signed(bytes(other_flag)) and v.check(bytes(other_flag), NOW) is Verdict.UNSIGNED
    assert v.check(frame[:24], NOW) is Verdict.BAD
    assert v.check(frame, NOW) is Verdict.GOOD
