"""Provisioning signing keys (issue 14): the fake autopilot takes SETUP_SIGNING as ArduPilot's
GCS_MAVLINK::handle_setup_signing does, and provision.Provisioner says whether it took.

Sans-IO: the aircraft and the machine are wired together in simulated time, every frame
packed and parsed as on a link. The loopback tests of ``groundstation signing`` against a
``simlink fleet`` are in tests/e2e/test_provision.py.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.codec import pack_frame
from groundstation.mav.provision import Provisioner, SetupTimes, State, setup_signing_message
from groundstation.mav.signing import (NEW_STREAM_WINDOW, Verdict, Verifier, frame_is_signed, key_from_passphrase,
                                   sign_outgoing, timestamp_at)
from simlink.fake.autopilot import Autopilot, Mode, Packer

UNIX = 1_800_000_000.0                   # the aircraft's and our Unix clock at t = 0
KEY, OTHER = key_from_passphrase("fleet passphrase"), key_from_passphrase("someone else's")
START = (32.6, -85.49, 100.0)
WPS = [(32.61, -85.49, 100.0), (32.62, -85.49, 100.0)]


def aircraft(**kw):
    kw.setdefault("armed", False)
    return Autopilot(1, START, WPS, 0.0, unix_offset=UNIX, **kw)


def frames_from(ap, packer, msgs, t):
    return [packer.pack(m, ap.key, UNIX + t, ap.key_timestamp) for m in msgs]


def parse(frame):
    return mavlink.MAVLink(None).parse_buffer(frame)[0]


def run(ap, prov, seconds, gcs_key=None, dt=0.1, drop_first=0):
    """Aircraft and provisioner on one lossless link for ``seconds`` (or until done); ``gcs_key``
    signs what the provisioner sends; the first ``drop_first`` of its messages are lost."""
    packer = Packer(ap.sysid)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if gcs_key is not None:
        sign_outgoing(gcs, gcs_key, 0, UNIX)
    sent = []
    t = 0.0
    while t < seconds and not prov.done:
        t += dt
        out = []
        for f in frames_from(ap, packer, ap.tick(t), t):
            out += prov.on_message(parse(f), UNIX + t)
        out += prov.poll(UNIX + t)
        for m in out:
            sent.append(m)
            if len(sent) <= drop_first:
                continue
            replies = ap.handle(parse(pack_frame(gcs, m)), t)
            for f in frames_from(ap, packer, replies, t):
                out_after = prov.on_message(parse(f), UNIX + t)
                assert out_after == []
    return sent, t


# --- the fake, as ArduPilot ----------------------------------------------------------------

def test_an_armed_aircraft_refuses_setup_signing_with_arduplanes_statustext():
    ap = aircraft(armed=True)
    out = ap.handle(parse(pack_frame(mavlink.MAVLink(None, 255, 190), setup_signing_message(1, 1, KEY, UNIX))), 1.0)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    # GCS_MAVLINK::handle_setup_signing: "ERROR: Won't setup signing when armed"
    assert texts == ["ERROR: Won't setup signing when armed"] and ap.key is None


def test_a_disarmed_aircraft_takes_an_unsigned_key_then_signs_from_a_minute_past_its_timestamp():
    ap = aircraft()
    ap.handle(parse(pack_frame(mavlink.MAVLink(None, 255, 190), setup_signing_message(1, 1, KEY, UNIX))), 1.0)
    assert ap.key == KEY and ap.key_timestamp == timestamp_at(UNIX)
    packer = Packer(1)
    f = frames_from(ap, packer, [ap._heartbeat()], 1.0)[0]
    assert frame_is_signed(f) and Verifier(KEY).check(f, UNIX + 1.0) is Verdict.GOOD
    # GCS_MAVLINK::load_signing_key: "use a timestamp 1 minute past the last recorded timestamp"
    ts = int.from_bytes(f[-12:-6], "little")
    assert ts >= timestamp_at(UNIX) + NEW_STREAM_WINDOW
    # with the key held, an unsigned SETUP_SIGNING (anyone's) changes nothing
    ap.handle(parse(pack_frame(mavlink.MAVLink(None, 255, 190), setup_signing_message(1, 1, OTHER, UNIX + 2))), 2.0)
    ap.handle(parse(pack_frame(mavlink.MAVLink(None, 255, 190), setup_signing_message(1, 1, None, UNIX + 2))), 2.0)
    assert ap.key == KEY and ap.stats["unsigned_rejected"] == 2
    # signed with it, the all-zero key with timestamp 0 clears it (load_signing_key: all_zero)
    gcs = mavlink.MAVLink(None, 255, 190)
    sign_outgoing(gcs, KEY, 0, UNIX + 3)
    ap.handle(parse(pack_frame(gcs, setup_signing_message(1, 1, None, UNIX + 3))), 3.0)
    assert ap.key is None and not frame_is_signed(frames_from(ap, packer, [ap._heartbeat()], 3.0)[0])


def test_a_keyed_aircraft_takes_radio_and_radio_status_unsigned_and_nothing_else():
    ap = aircraft(signing_key=KEY)
    rogue = mavlink.MAVLink(None, 51, 68)                  # a SiK radio's ids
    for m in (mavlink.MAVLink_radio_status_message(200, 190, 90, 10, 20, 0, 0),
              mavlink.MAVLink_radio_message(200, 190, 90, 10, 20, 0, 0),
              mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)):
        ap.handle(parse(pack_frame(rogue, m)), 1.0)
    # accept_unsigned_callback's accept_list: RADIO_STATUS and RADIO
    assert ap.stats["unsigned_rejected"] == 1 and ap.stats["gcs_heartbeats"] == 0


def test_a_disarmed_aircraft_stays_put_until_armed_and_says_so_in_its_heartbeat():
    ap = aircraft()
    out = []
    for k in range(1, 31):
        out += ap.tick(k * 0.1)
    hb = [m for m in out if m.get_type() == "HEARTBEAT"][-1]
    gpi = [m for m in out if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert (ap.lat, ap.lon) == START[:2] and (gpi.vx, gpi.vy) == (0, 0)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_STANDBY
    arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    disarm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs = mavlink.MAVLink(None, 255, 190)
    # handle_command_component_arm_disarm: disarming a disarmed aircraft is ACCEPTED
    acks = [m for m in ap.handle(parse(pack_frame(gcs, disarm)), 3.1) if m.get_type() == "COMMAND_ACK"]
    assert acks[0].result == mavlink.MAV_RESULT_ACCEPTED and not ap.armed
    acks = [m for m in ap.handle(parse(pack_frame(gcs, arm)), 3.2) if m.get_type() == "COMMAND_ACK"]
    assert acks[0].result == mavlink.MAV_RESULT_ACCEPTED and ap.armed
    ap.tick(5.0)
    assert (ap.lat, ap.lon) != START[:2] and ap.mode is Mode.AUTO
    hb = ap._heartbeat()
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    acks = [m for m in ap.handle(parse(pack_frame(gcs, disarm)), 5.1) if m.get_type() == "COMMAND_ACK"]
    assert acks[0].result == mavlink.MAV_RESULT_FAILED                 # not in the air


# --- the provisioner -----------------------------------------------------------------------

def test_setup_on_a_disarmed_aircraft_takes_and_is_proved_by_its_signed_frames():
    ap = aircraft()
    prov = Provisioner(1, KEY, UNIX)
    sent, t = run(ap, prov, 10.0)
    assert prov.state is State.DONE and prov.ok and "key installed" in prov.result
    assert [m.get_type() for m in sent] == ["SETUP_SIGNING"] and ap.key == KEY
    # MAVProxy's get_signing_timestamp: now, in 10 us units since 2015-01-01 (heard at its first frame)
    assert list(sent[0].secret_key) == list(KEY) and timestamp_at(UNIX) <= sent[0].initial_timestamp <= timestamp_at(UNIX + t)
    assert t < 2.5                    # heard at its first heartbeat, proved by the next frame


def test_a_lost_setup_signing_is_sent_again():
    ap = aircraft()
    prov = Provisioner(1, KEY, UNIX, times=SetupTimes(proof_s=1.0))
    sent, _ = run(ap, prov, 10.0, drop_first=2)
    assert prov.ok and len(sent) == 3 and ap.key == KEY


def test_setup_on_an_armed_aircraft_fails_with_its_refusal():
    ap = aircraft(armed=True)
    prov = Provisioner(1, KEY, UNIX)
    run(ap, prov, 10.0)
    assert prov.state is State.FAILED and not prov.ok
    assert "Won't setup signing when armed" in prov.result and "disarmed" in prov.result and ap.key is None


def test_no_such_sysid_fails_naming_what_was_heard():
    ap = aircraft()
    prov = Provisioner(7, KEY, UNIX, times=SetupTimes(listen_s=3.0))
    sent, t = run(ap, prov, 10.0)
    assert sent == [] and not prov.ok and prov.result == "no frame from sysid 7 in 3 s (heard sysids 1)"
    assert 3.0 <= t < 3.2


def test_an_aircraft_holding_another_key_ignores_us_and_we_say_so():
    ap = aircraft(signing_key=OTHER)
    prov = Provisioner(1, KEY, UNIX, times=SetupTimes(proof_s=0.5))
    sent, _ = run(ap, prov, 10.0)
    assert len(sent) == 3 and ap.key == OTHER and not prov.ok
    assert "neither this one nor the current one" in prov.result and "--current-key" in prov.result
    # with its key given as the current one, the change is signed with it, and takes
    prov = Provisioner(1, KEY, UNIX + 10, current_key=OTHER)
    ap2 = aircraft(signing_key=OTHER)
    run(ap2, prov, 10.0, gcs_key=OTHER)
    assert prov.ok and ap2.key == KEY


def test_already_keyed_with_this_key_sends_nothing():
    ap = aircraft(signing_key=KEY, armed=True)
    prov = Provisioner(1, KEY, UNIX)
    sent, _ = run(ap, prov, 10.0)
    assert sent == [] and prov.ok and "already signs with this key" in prov.result


def test_clear_signed_with_the_key_takes_and_unsigned_it_does_not():
    ap = aircraft(signing_key=KEY)
    prov = Provisioner(1, None, UNIX, current_key=KEY, times=SetupTimes(proof_s=0.5))
    run(ap, prov, 10.0)                                 # sent unsigned: ignored
    assert not prov.ok and ap.key == KEY and "still signed" in prov.result
    prov = Provisioner(1, None, UNIX + 10, current_key=KEY)
    run(ap, prov, 10.0, gcs_key=KEY)
    assert prov.ok and ap.key is None and "signing cleared" in prov.result
    prov = Provisioner(1, None, UNIX + 20)
    sent, _ = run(ap, prov, 10.0)
    assert sent == [] and prov.ok and "nothing to clear" in prov.result


def test_a_replayed_signed_frame_is_no_proof():
    """An attacker who captured the aircraft's signed frames under the old key cannot make a
    failed re-key look like success: only a fresh frame verifies."""
    ap = aircraft(signing_key=KEY)
    packer = Packer(1)
    captured = frames_from(ap, packer, [ap._heartbeat()], 0.5)[0]
    prov = Provisioner(1, KEY, UNIX)
    assert prov.on_message(parse(captured), UNIX + 1.0) == [] and prov.ok     # fresh: it holds the key
    prov = Provisioner(1, KEY, UNIX)
    prov.new.check(captured, UNIX + 0.9)                      # we saw it once already
    out = prov.on_message(parse(captured), UNIX + 1.0)
    assert not prov.ok and [m.get_type() for m in out] == ["SETUP_SIGNING"]


def test_bad_input_is_refused_clearly():
    with pytest.raises(ValueError, match="sysid 0"):
        Provisioner(0, KEY, UNIX)
    with pytest.raises(ValueError, match="32 bytes"):
        setup_signing_message(1, 1, b"short", UNIX)
