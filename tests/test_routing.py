"""What the core admits (groundstation.core.routing): a frame signed with our key as signed; one
signed with another key, or replayed, never; an unsigned one in the name of an aircraft that
signs, never. Fed to the core itself, not only to the verifier."""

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
