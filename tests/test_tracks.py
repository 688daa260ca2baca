"""Tracks: fix dating, prediction, uncertainty, loss from sequence numbers, bad values."""

import math

import pytest

from groundstation.shell.links import mavlink
from groundstation.avoid.params import PAPER as P
from groundstation.mav.tracks import ClockOffset, SeqLoss, Track


def gpi(t_boot_s, lat=32.6, lon=-85.49, vn=11.176, ve=0.0, hdg=0):
    return mavlink.MAVLink_global_position_int_message(int(t_boot_s * 1000), int(lat * 1e7), int(lon * 1e7),
                                                       500000, 100000, int(vn * 100), int(ve * 100), 0, hdg)


def test_fix_is_dated_by_boot_time_with_a_minimum_filter():
    t = Track(0, 1)
    # boot clock 100 s behind ours; delays of 0.30, 0.10, 0.25 s
    for boot, delay in ((1.0, 0.30), (2.0, 0.10), (3.0, 0.25)):
        t.on_global_position_int(gpi(boot), boot + 100.0 + delay)
    assert t.clock.offset == pytest.approx(100.10)
    assert t.fix.t == pytest.approx(3.0 + 100.10)          # the least-delayed sample sets the clock
    t.clock.on_rtt(0.2)                                     # TIMESYNC: 0.1 s one way on top
    assert t.clock.local_time(4.0, 104.5) == pytest.approx(4.0 + 100.10 - 0.1)


def test_the_worst_delay_counts_a_fix_held_up_on_its_way_not_a_sender_gone_quiet():
    t = Track(0, 1)
    for boot in (1.0, 1.25, 1.5):                           # on time: 0.1 s each
        t.on_global_position_int(gpi(boot), boot + 100.1)
    assert t.worst_delay == pytest.approx(0.0)
    t.on_global_position_int(gpi(4.0), 104.1)               # the sender silent 2.5 s: on time again
    assert t.worst_delay == pytest.approx(0.0)
    assert t.status(104.1, 5.0)["worst_delay_s"] == 0.0
    # read 2.25 s after it was sent (a reader stalled): 2.15 s later than the quickest fix, by
    # which the clock dates them all
    t.on_global_position_int(gpi(4.25), 106.5)
    assert t.worst_delay == pytest.approx(2.15)
    t.on_global_position_int(gpi(4.5), 104.6)               # and on time once more: the worst stays
    assert t.worst_delay == pytest.approx(2.15)


def test_straight_prediction_and_uncertainty_grow_with_age():
    t = Track(0, 1)
    t.on_global_position_int(gpi(1.0), 10.0)
    lat, lon, de, dn, hdg, speed, pad = t.predicted(12.0, P)
    assert (de, dn) == pytest.approx((0.0, 2 * 11.17), abs=1e-6)         # vx is in cm/s: 1117
    assert speed == pytest.approx(11.176, abs=0.01) and hdg == pytest.approx(0.0)
    assert pad == pytest.approx(0.5 * 11.176 * math.radians(22.5) * 4, rel=1e-3)
    assert t.predicted(12.0, P, compensate=False)[2:4] == (0.0, 0.0)


def test_prediction_follows_an_observed_turn():
    t = Track(0, 1)
    v = 11.176
    t.on_global_position_int(gpi(1.0, vn=v, ve=0.0), 1.0)
    h = math.radians(10.0)
    t.on_global_position_int(gpi(2.0, vn=v * math.cos(h), ve=v * math.sin(h)), 2.0)
    assert t.turn_rate == pytest.approx(10.0, abs=0.05)
    _, _, de, dn, hdg, _, _ = t.predicted(3.0, P)
    assert hdg == pytest.approx(20.0, abs=0.1)
    assert math.degrees(math.atan2(de, dn)) == pytest.approx(15.0, abs=0.2)   # chord on the mean heading


def test_impossible_positions_are_counted_and_ignored():
    t = Track(0, 1)
    assert not t.on_global_position_int(gpi(1.0, lat=0, lon=0), 1.0)
    bad = mavlink.MAVLink_global_position_int_message(1000, 2**31 - 1, 2**31 - 1, 0, 0, 0, 0, 0, 0)
    assert not t.on_global_position_int(bad, 1.0)
    out_of_range = mavlink.MAVLink_global_position_int_message(1000, 950_000_000, 0, 0, 0, 0, 0, 0, 0)
    assert not t.on_global_position_int(out_of_range, 1.0)
    assert t.invalid == 3 and t.fix is None


def test_a_reordered_older_fix_does_not_replace_a_newer_one():
    t = Track(0, 1)
    t.on_global_position_int(gpi(2.0, lat=32.601), 2.0)
    t.on_global_position_int(gpi(1.0, lat=32.600), 2.1)
    assert t.fix.lat == pytest.approx(32.601)


def test_loss_from_sequence_numbers_wraps_and_ignores_reorders():
    s = SeqLoss()
    for seq in (250, 251, 253, 254, 2, 3, 1):   # lost 252, 255, 0, 1; then 1 arrives late
        s.on_seq(1, seq)
    assert s.received == 7
    assert s.lost == 4
    assert s.fraction == pytest.approx(4 / 11)


def test_reboot_resets_the_clock_filter():
    c = ClockOffset()
    c.on_boot_time(500.0, 1000.0)
    c.on_boot_time(1.0, 1001.0)                  # boot clock went back: a reboot
    assert c.offset == pytest.approx(1000.0)


# --- ADS-B traffic (ADSB_VEHICLE, common.xml) ---------------------------------------------------
# lat/lon int32 degE7, altitude int32 mm (ASL), heading uint16 cdeg, hor_velocity uint16 cm/s,
# tslc uint8 seconds since the last communication with the transponder.
ALL_VALID = (mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE | mavlink.ADSB_FLAGS_VALID_HEADING
             | mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_CALLSIGN)


def adsb(lat=32.6, lon=-85.49, alt_mm=152_400, heading_cdeg=27_000, speed_cms=5_144, tslc=2,
         icao=0xABCDEF, callsign=b"N123AB", flags=ALL_VALID):
    m = mavlink.MAVLink_adsb_vehicle_message(icao, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, alt_mm, heading_cdeg, speed_cms,
                                             0, callsign, mavlink.ADSB_EMITTER_TYPE_LIGHT, tslc, flags, 1200)
    # through the wire format, so that field types (signed lat/lon, uint16 heading) are real
    return mavlink.MAVLink(None).parse_buffer(m.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))[0]


def test_adsb_units_position_altitude_velocity_heading_and_age():
    t = Track(-1, 0xABCDEF, cooperative=False)
    assert t.on_adsb_vehicle(adsb(), 1000.0)
    f = t.fix
    assert (f.lat, f.lon) == (pytest.approx(32.6, abs=1e-7), pytest.approx(-85.49, abs=1e-7))    # degE7
    assert f.alt == pytest.approx(152.4)                     # 152 400 mm = 500 ft
    assert f.heading == pytest.approx(270.0)                 # 27 000 cdeg: due west
    # 5 144 cm/s (100 kt) toward 270 deg: all of it west
    assert (f.vn, f.ve) == (pytest.approx(0.0, abs=1e-9), pytest.approx(-51.44))
    assert f.t == pytest.approx(1000.0 - 2.0) and f.rx == 1000.0          # heard 2 s ago (tslc)
    assert "ABCDEF" in t.label and "N123AB" in t.label
    # 3 s later the report is 5 s old: 5 * 51.44 m west, nothing north, no turn seen yet
    lat, lon, de, dn, hdg, speed, pad = t.predicted(1003.0, P)
    assert (de, dn) == (pytest.approx(-5 * 51.44), pytest.approx(0.0, abs=1e-6))
    assert speed == pytest.approx(51.44) and hdg == pytest.approx(270.0)


def test_adsb_northeast_and_the_southern_western_hemisphere():
    t = Track(-1, 1, cooperative=False)
    # 4 500 cdeg = 45 deg at 1 000 cm/s: 7.071 m/s north and east; fresh (tslc 0)
    assert t.on_adsb_vehicle(adsb(lat=-35.363261, lon=-149.165230, heading_cdeg=4_500, speed_cms=1_000, tslc=0,
                                  alt_mm=-2_500), 50.0)
    f = t.fix
    assert (f.lat, f.lon) == (pytest.approx(-35.363261, abs=1e-7), pytest.approx(-149.16523, abs=1e-7))
    assert f.alt == pytest.approx(-2.5)                     # below sea level is allowed (int32)
    assert (f.vn, f.ve) == (pytest.approx(10 / math.sqrt(2)), pytest.approx(10 / math.sqrt(2)))
    assert f.t == 50.0


def test_adsb_turn_rate_from_successive_reports():
    t = Track(-1, 1, cooperative=False)
    t.on_adsb_vehicle(adsb(heading_cdeg=35_000, tslc=0), 10.0)        # 350 deg
    t.on_adsb_vehicle(adsb(heading_cdeg=1_000, tslc=0), 12.0)         # 10 deg, across north
    assert t.turn_rate == pytest.approx(10.0)               # +20 deg in 2 s, not -340


@pytest.mark.parametrize("lat, lon", [(91.0, 0.0), (0.0, 181.0), (0.0, 0.0), (-90.5, 10.0)])
def test_adsb_impossible_positions_are_counted_and_ignored(lat, lon):
    t = Track(-1, 1, cooperative=False)
    assert not t.on_adsb_vehicle(adsb(lat=lat, lon=lon), 1.0)
    assert t.fix is None and t.invalid == 1


def test_adsb_report_without_valid_coordinates_is_not_a_position():
    t = Track(-1, 1, cooperative=False)
    assert not t.on_adsb_vehicle(adsb(flags=ALL_VALID & ~mavlink.ADSB_FLAGS_VALID_COORDS), 1.0)
    assert t.fix is None


def hb(armed: bool):
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 10, 3, 3)


def test_an_aircraft_at_flying_speed_since_its_disarmed_heartbeat_is_taken_as_flying():
    """Track.flying: armed by its HEARTBEAT, or a fix received after a disarmed one at flying
    speed (a disarmed ArduPlane holds zero throttle; its armed HEARTBEAT is up to a second and
    a lost packet behind the first moving fix). Standing, or moving only before the HEARTBEAT
    that says disarmed: not flying."""
    t = Track(0, 1)
    assert not t.flying(6.0)                                    # nothing heard
    t.on_heartbeat(hb(False), 10.0)
    t.on_global_position_int(gpi(1.0, vn=0.0), 10.2)
    assert not t.armed and not t.flying(6.0)                    # on the ground, standing
    t.on_global_position_int(gpi(1.2, vn=3.0), 10.4)
    assert not t.flying(6.0)                                    # a walk, a taxi
    t.on_global_position_int(gpi(1.4, vn=12.0), 10.6)
    assert not t.armed and t.flying(6.0)                        # launched: its HEARTBEAT to come
    t.on_heartbeat(hb(False), 10.7)
    assert not t.flying(6.0)                                    # a newer HEARTBEAT says disarmed
    t.on_heartbeat(hb(True), 11.0)
    t.on_global_position_int(gpi(1.9, vn=0.0), 11.1)
    assert t.armed and t.flying(6.0)                            # armed: flying whatever its speed


def test_a_stale_tracks_uncertainty_widens_what_it_is_avoided_by():
    """A track not heard for a while may have turned unseen: its pad (the distance it can have
    strayed) widens the separation kept from it, in the picture and in the field."""
    import numpy as np
    from groundstation.avoid import geo, policy
    from groundstation.avoid.fleet import Fleet
    from groundstation.core.picture import picture
    fresh, stale = Track(0, 1), Track(0, 2)
    fresh.on_global_position_int(gpi(1.0), 10.0)
    stale.on_global_position_int(gpi(1.0), 10.0)
    frame = geo.LocalFrame(fresh.fix.lat, fresh.fix.lon)
    pic = picture([fresh], [None], [None], np.array([True]), frame, 10.0, P, True, "tuned", 0.0, 0.0)
    old = picture([stale], [None], [None], np.array([True]), frame, 14.0, P, True, "tuned", 0.0, 0.0)
    assert pic.fleet.pad[0] == pytest.approx(0.0, abs=1e-9) and old.fleet.pad[0] > 20.0
    # an intruder passing 60 m to one side, head-on: clear of the tuned field's 44 m when fresh,
    # a threat with the pad a stale track carries
    args = (np.array([0.0, 60.0]), np.array([0.0, 60.0]), np.array([0.0, 180.0]), np.array([0.0, 60.0]),
            np.array([5000.0, -5000.0]))
    kw = dict(controlled=np.array([True, False]), speed=np.array([11.176, 11.176]))
    assert not policy.step(Fleet.make(*args, **kw), None, P, "tuned").repelled[0]
    assert policy.step(Fleet.make(*args, **kw, pad=np.array([0.0, old.fleet.pad[0]])), None, P, "tuned").repelled[0]
