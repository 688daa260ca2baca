"""One GLOBAL_POSITION_INT decoder for the live tracks and the replay (issue 13)."""

import math
from types import SimpleNamespace

import pytest

from groundstation.tools import replay
from groundstation.shell.links import TlogWriter, mavlink
from groundstation.mav.position import (INT32_MAX, INT32_MIN, UINT16_MAX, Invalid, Position,
                                    decode_global_position_int)
from groundstation.mav.tracks import Track

T0 = 1_800_000_000.0


def gpi(t_ms=1000, lat=326000000, lon=-854900000, alt=250000, rel=100000, vx=0, vy=0, vz=0, hdg=UINT16_MAX):
    return mavlink.MAVLink_global_position_int_message(t_ms, lat, lon, alt, rel, vx, vy, vz, hdg)


def test_units():
    p = decode_global_position_int(gpi(12345, 326000001, -854900002, 250500, 100250, 1118, -300, 50, 9000))
    assert isinstance(p, Position)
    assert p.time_boot_s == pytest.approx(12.345)
    assert p.lat == pytest.approx(32.6000001) and p.lon == pytest.approx(-85.4900002)
    assert p.alt_amsl == pytest.approx(250.5) and p.alt_rel == pytest.approx(100.25)      # mm -> m
    assert (p.vn, p.ve, p.vd) == pytest.approx((11.18, -3.0, 0.5))                          # cm/s -> m/s
    assert p.heading == pytest.approx(90.0)                                                 # cdeg -> deg
    assert p.course() == pytest.approx(math.degrees(math.atan2(-3.0, 11.18)) % 360.0)       # moving: ground track


def test_unknown_heading_is_none_not_655_35():
    p = decode_global_position_int(gpi(hdg=UINT16_MAX))
    assert p.heading is None
    assert p.course(fallback=123.0) == 123.0                  # not moving, heading unknown
    assert decode_global_position_int(gpi(hdg=36000)).heading == 0.0
    assert decode_global_position_int(gpi(hdg=40000)).heading is None     # out of 0..359.99


@pytest.mark.parametrize("lat, lon, why", [
    (INT32_MAX, INT32_MAX, "placeholder"), (INT32_MIN, 0, "placeholder"), (326000000, INT32_MAX, "placeholder"),
    (0, 0, "0/0"), (950_000_000, 0, "latitude"), (0, 1_850_000_000, "longitude"),
    (-950_000_000, 10, "latitude")])
def test_sentinels_and_range(lat, lon, why):
    p = decode_global_position_int(gpi(lat=lat, lon=lon))
    assert isinstance(p, Invalid) and not p
    assert why in p.reason


def test_non_finite_and_not_a_message():
    fields = dict(time_boot_ms=0, lat=1, lon=1, alt=0, relative_alt=0, vx=0, vy=0, vz=0, hdg=0)
    assert decode_global_position_int(SimpleNamespace(**fields))
    for k in ("lat", "vx", "time_boot_ms"):
        p = decode_global_position_int(SimpleNamespace(**{**fields, k: float("nan")}))
        assert not p and k in p.reason
    assert not decode_global_position_int(SimpleNamespace(lat=1))
    # the equator and the meridian alone are places
    assert decode_global_position_int(gpi(lat=0, lon=10))


def test_track_and_replay_refuse_the_same():
    msgs = [gpi(lat=INT32_MAX, lon=INT32_MAX), gpi(lat=0, lon=0), gpi(lat=0, lon=5), gpi(lat=950_000_000)]
    t = Track(0, 1)
    live = [t.on_global_position_int(m, 1.0 + k) for k, m in enumerate(msgs)]
    assert live == [bool(decode_global_position_int(m)) for m in msgs] == [False, False, True, False]


def _tlog(path, fixes):
    """A .tlog of one aircraft (sysid 1): a HEARTBEAT and the given GLOBAL_POSITION_INT per second."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           0, 10, mavlink.MAV_STATE_ACTIVE, 3)
    k = 0
    fh = TlogWriter(str(path), clock=lambda: T0 + k, append=False)
    for k, m in enumerate(fixes):
        fh.write(hb.pack(mav))
        fh.write(m.pack(mav))
    fh.close()
    return path


def test_replay_reads_unknown_heading_as_unknown(tmp_path):
    # a slow aircraft (under 0.5 m/s: no ground track) first reporting hdg 90.00, then hdg
    # unknown (UINT16_MAX): its direction stays the last known, never 65535 cdeg = 655.35 deg
    fixes = [gpi(1000 * (k + 1), 326000000 + 10 * k, -854900000, hdg=9000 if k == 0 else UINT16_MAX)
             for k in range(5)]
    lr = replay.read_tlog(str(_tlog(tmp_path / "slow.tlog", fixes)))
    craft = replay.tracks(lr.records)
    assert craft[1].heading == pytest.approx([90.0] * 5)
    # the same messages give the same direction on the live track
    t = Track(0, 1)
    for k, m in enumerate(fixes):
        assert t.on_global_position_int(m, 100.0 + k)
        assert t.fix.heading == pytest.approx(90.0)


def test_replay_refuses_what_the_track_refuses(tmp_path):
    # a 0-latitude fix on the meridian of 5 deg east is a place; the old replay dropped any lat == 0
    fixes = [gpi(1000 * (k + 1), 0, 50_000_000 + 10 * k, vx=0, hdg=0) for k in range(3)] + \
            [gpi(4000, INT32_MIN, INT32_MIN), gpi(5000, 0, 0)]
    craft = replay.tracks(replay.read_tlog(str(_tlog(tmp_path / "eq.tlog", fixes))).records)
    assert len(craft[1].t) == 3


def test_simlink_autopilot_encodes_what_the_decoder_reads():
    # simlink only encodes GLOBAL_POSITION_INT (simlink.fake.autopilot); the decoder reads its
    # message back to the autopilot's own state, in the same units
    from simlink.fake.autopilot import Autopilot
    ap = Autopilot(1, (32.6, -85.49, 400.0), [(32.61, -85.49, 400.0)], 100.0, heading=45.0, boot_ms=50_000)
    m = [m for m in ap.tick(100.0) if m.get_type() == "GLOBAL_POSITION_INT"][0]
    p = decode_global_position_int(m)
    assert p.time_boot_s == 50.0
    assert (p.lat, p.lon) == pytest.approx((ap.lat, ap.lon), abs=1e-7)
    assert p.alt_rel == pytest.approx(ap.alt_rel, abs=1e-3)
    assert p.alt_amsl == pytest.approx(ap.home[2] + ap.alt_rel, abs=1e-3)
    assert p.heading == pytest.approx(45.0) and p.course() == pytest.approx(45.0, abs=0.1)
    assert p.ground_speed == pytest.approx(ap.p.d_onesec, abs=0.01) and p.vd == 0.0
