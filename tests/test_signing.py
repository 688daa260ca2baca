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
