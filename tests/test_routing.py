"""What the core admits (groundstation.core.routing): a frame signed with our key as signed; one
signed with another key, or replayed, never; an unsigned one in the name of an aircraft that
signs, never. Fed to the core itself, not only to the verifier."""

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.core.station import GroundStation
from groundstation.mav.codec import pack_frame
from groundstation.shell.service import ServiceConfig

from test_signing import KEY, NOW, hb, signed_sender
from groundstation.mav.signing import key_from_passphrase

OFFSET = NOW - 100.0          # the core's now 100 s is Unix NOW


def parsed(frame):
    return mavlink.MAVLink(None).parse_buffer(frame)[0]


def core():
    return GroundStation(ServiceConfig(connect=["sim"], signing_key=KEY), links=1, unix_offset=OFFSET)


def test_a_frame_signed_with_our_key_is_admitted_as_signed_one_with_another_key_never():
    gs = core()
    gs.on_message(0, parsed(pack_frame(signed_sender(), hb())), 100.0)
    v = gs.vehicles[(0, 1)]
    assert v.signed and gs.rejected == {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}
    forged = pack_frame(signed_sender(key=key_from_passphrase("not ours"), sysid=2), hb())
    gs.on_message(0, parsed(forged), 100.1)
    assert (0, 2) not in gs.vehicles and gs.rejected["bad"] == 1


def test_a_replayed_frame_is_rejected_and_moves_nothing():
    gs = core()
    sender = signed_sender()
    first = pack_frame(sender, hb())
    gs.on_message(0, parsed(first), 100.0)
    gs.on_message(0, parsed(pack_frame(sender, hb())), 100.1)
    assert gs.rejected["bad"] == 0
    gs.on_message(0, parsed(first), 100.2)                       # the first one again, captured
    assert gs.rejected["bad"] == 1


def test_an_unsigned_frame_in_the_name_of_a_signing_aircraft_is_someone_elses():
    gs = core()
    gs.on_message(0, parsed(pack_frame(signed_sender(), hb())), 100.0)
    unsigned = pack_frame(mavlink.MAVLink(None, srcSystem=1, srcComponent=1),
                          mavlink.MAVLink_mission_current_message(7))
    gs.on_message(0, parsed(unsigned), 100.1)
    assert gs.rejected["unsigned_from_signed"] == 1 and gs.vehicles[(0, 1)].place.reported is None


# --- the route: which address is trusted for an aircraft (Router.another_source) ---------------
A, B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def hb_seq(seq, sysid=1):
    """A HEARTBEAT from sysid 1's autopilot with MAVLink sequence number ``seq``."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq % 256
    return parsed(pack_frame(mav, hb()))


def routed(last_seq=10, at=100.0):
    """An unsigned core that has heard sysid 1 from A up to ``last_seq`` (the last at ``at``)."""
    gs = GroundStation(ServiceConfig(connect=["sim"]), links=1)
    for k, seq in enumerate(range(last_seq - 3, last_seq + 1)):
        gs.on_message(0, hb_seq(seq), at - 0.1 * (3 - k), A)
    return gs, gs.vehicles[(0, 1)]


@pytest.mark.parametrize("last, nxt, moves", [(10, 11, True), (255, 0, True), (10, 12, False), (10, 10, False),
                                              (10, 9, False), (127, 128, True), (0, 1, True)])
def test_the_route_moves_only_for_the_next_sequence_number_after_the_quiet_time(last, nxt, moves):
    """A frame from a new address moves the route when it continues the aircraft's own stream
    (the next sequence number, 255 wrapping to 0) and the old address has been quiet for
    route_quiet_s; any other number is a second source, reported, and the frame dropped."""
    gs, v = routed(last_seq=last)
    quiet = gs.cfg.route_quiet_s
    gs.on_message(0, hb_seq(nxt), 100.0 + quiet + 0.01, B)
    assert (v.source == B) is moves, (v.source, gs.router.route_alerts)
    assert gs.router.route_alerts == (0 if moves else 1)


@pytest.mark.parametrize("after, moves", [(-0.5, False), (0.0, True), (0.5, True)])
def test_the_old_address_must_have_been_quiet_for_route_quiet_s(after, moves):
    gs, v = routed()
    gs.on_message(0, hb_seq(11), 100.0 + gs.cfg.route_quiet_s + after, B)
    assert (v.source == B) is moves


def test_a_second_source_is_reported_once_per_ten_seconds_or_when_another_appears():
    gs, v = routed()
    C = ("127.0.0.1", 40003)
    sent = lambda out: [s.msg.get_type() for s in out]                    # noqa: E731
    assert sent(gs.on_message(0, hb_seq(50), 100.1, B)) == ["STATUSTEXT"]
    assert sent(gs.on_message(0, hb_seq(60), 105.0, B)) == []             # the same rival, 5 s on
    assert sent(gs.on_message(0, hb_seq(61), 105.1, C)) == ["STATUSTEXT"]  # another one
    assert sent(gs.on_message(0, hb_seq(62), 115.2, C)) == ["STATUSTEXT"]  # the same, 10 s on
    assert v.source == A and gs.router.route_alerts == 4 and v.route_doubt_at == 115.2


def test_without_a_key_everything_is_admitted_unsigned():
    gs = GroundStation(ServiceConfig(connect=["sim"]), links=1)
    assert gs.router.admit(None, hb_seq(1), 100.0) == (True, False)
    signed = parsed(pack_frame(signed_sender(), hb()))
    assert gs.router.admit(None, signed, 100.0) == (True, False)         # no key: not "signed with ours"


def test_an_unsigned_frame_for_a_signing_aircraft_is_refused_and_not_taken_for_signed():
    gs = core()
    gs.on_message(0, parsed(pack_frame(signed_sender(), hb())), 100.0)
    v = gs.vehicles[(0, 1)]
    assert gs.router.admit(v, hb_seq(5), 100.1) == (False, False)
