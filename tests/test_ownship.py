"""Own aircraft heard as ADS-B traffic are own aircraft (groundstation.core.ownship): each fleet
aircraft's own ADS-B report, mirrored back 0.3 s late as an ADS-B-in receiver on the link would
(AP_ADSB forwards what it hears), changes nothing of what the service does."""

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell.service import ServiceConfig

from test_station import World, head_on

ICAO = {1: 0xA00001, 2: 0xA00002}


def mirrored(cfg=None, delay=0.3, seconds=60.0, mirror=True):
    a, b = head_on()
    w = World([a, b], cfg or ServiceConfig(connect=["sim"], download_missions=True))
    queue = []

    def tap(w, sysid, m):
        if mirror and m.get_type() == "GLOBAL_POSITION_INT":
            hdg = math.degrees(math.atan2(m.vy, m.vx)) % 360.0
            adsb = mavlink.MAVLink_adsb_vehicle_message(
                ICAO[sysid], m.lat, m.lon, mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, m.alt, int(hdg * 100),
                int(math.hypot(m.vx, m.vy)), 0, b"OWN%d" % sysid, mavlink.ADSB_EMITTER_TYPE_LIGHT, 0, 0x1F, 0)
            # the receiver is aboard: the report comes from the aircraft's own autopilot
            wire = adsb.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))
            queue.append((w.now + delay, mavlink.MAVLink(None).parse_buffer(wire)[0]))
        while queue and queue[0][0] <= w.now:
            _, msg = queue.pop(0)
            w._to_planes(w.gs.on_message(0, msg, w.now))
        return False

    w.lose = tap
    pairs = []
    w.run(seconds, each_tick=lambda w: pairs.extend(a_.pair for a_ in w.gs.alerting.alerts))
    return w, pairs


def test_an_aircrafts_own_adsb_report_is_merged_and_changes_nothing():
    base, _ = mirrored(mirror=False)
    w, pairs = mirrored()
    assert {w.gs.ownship.own(ICAO[1]), w.gs.ownship.own(ICAO[2])} == {1, 2}
    assert "agreed" in w.gs.ownship.merged[ICAO[1]][1]
    own = {tuple(sorted((s, i))) for s, i in ((1, ICAO[1]), (2, ICAO[2]))}
    assert not own & set(pairs)                     # no alert names an aircraft and its own report
    for s in (1, 2):
        assert abs(w.vehicle(s).guided.interventions - base.vehicle(s).guided.interventions) <= 1


def test_named_by_the_operator_it_is_merged_at_once():
    cfg = ServiceConfig(connect=["sim"], download_missions=True, adsb_own={ICAO[1]: 1, ICAO[2]: 2})
    w, pairs = mirrored(cfg, seconds=10.0)
    assert "ICAO address" in w.gs.ownship.merged[ICAO[1]][1]


def test_not_merged_its_ghost_repels_the_aircraft():
    """The rule switched off (an agreement it can never hold long enough): the same run's own
    reports are traffic, and the service steers each aircraft away from its own ghost."""
    base, _ = mirrored(mirror=False)
    cfg = ServiceConfig(connect=["sim"], download_missions=True, adsb_own_s=1e9)
    w, _ = mirrored(cfg)
    assert w.gs.ownship.own(ICAO[1]) is None
    more = sum(len(w.sent_to(s, "MISSION_ITEM_INT")) for s in (1, 2))
    assert more > sum(len(base.sent_to(s, "MISSION_ITEM_INT")) for s in (1, 2))
