"""The service's tick without a socket (issue 5): messages in, the tick, messages out.

The Service is built but never run: its link is never opened, every message is handed to
``on_message`` as the I/O loop would, and ``send`` is replaced by a recorder. Two aircraft
close head-on; one falls silent. A lost track is still avoided at its predicted position, for
a bounded time, and is never commanded.
"""

from __future__ import annotations

import pytest

from groundstation import geo
from groundstation.commands import copies_for_loss
from groundstation.links import mavlink
from groundstation.service import Config, Service

LAT0, LON0 = -35.36, 149.16
AUTO = 10
SPEED = 11.0


class Recorder:
    def __init__(self):
        self.sent = []          # (sysid, message type)

    def __call__(self, link, msgs, sysid):
        self.sent += [(sysid, m.get_type()) for m in msgs]

    def to(self, sysid, kind=None):
        return [k for s, k in self.sent if s == sysid and (kind is None or k == kind)]

    def clear(self):
        self.sent.clear()


class Plane:
    """Wire-format messages from one aircraft: packed and parsed as the link would."""

    def __init__(self, sysid):
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.seq_skip = 0

    def wire(self, msg):
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self.parser.parse_buffer(buf)[0]

    def heartbeat(self):
        return self.wire(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            AUTO, mavlink.MAV_STATE_ACTIVE, 3))

    def position(self, now, east_m, heading):
        lat, lon = geo.destination(LAT0, LON0, 90.0, east_m) if east_m >= 0 else geo.destination(LAT0, LON0, 270.0, -east_m)
        vn, ve = 0.0, SPEED if heading == 90.0 else -SPEED
        return self.wire(mavlink.MAVLink_global_position_int_message(
            int(now * 1000), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 100000, 100000,
            int(vn * 100), int(ve * 100), 0, int(heading * 100)))

    def mission_current(self, seq):
        return self.wire(mavlink.MAVLink_mission_current_message(seq))


def service():
    svc = Service(Config(connect=["udpin:127.0.0.1:0"], download_missions=False))
    rec = Recorder()
    svc.send = rec
    return svc, rec, svc.links[0]


def discover(svc, link, planes, now):
    for p in planes:
        svc.on_message(link, p.heartbeat(), now)
        v = svc.vehicles[(0, p.sysid)]
        far = 2000.0 if p.sysid == 1 else -2000.0       # each flies toward the other's side
        lat, lon = geo.destination(LAT0, LON0, 90.0 if far > 0 else 270.0, abs(far))
        v.track.mission = [(1, float(lat), float(lon), 100.0)]
        svc.on_message(link, p.mission_current(1), now)


def test_a_lost_track_is_avoided_at_its_prediction_for_a_bounded_time_and_never_commanded():
    svc, rec, link = service()
    a, b = Plane(1), Plane(2)
    discover(svc, link, (a, b), 0.0)
    # t = 0: A at the origin flying east, B 300 m east flying west: far apart, nothing to do
    svc.on_message(link, a.position(0.0, 0.0, 90.0), 0.0)
    svc.on_message(link, b.position(0.0, 300.0, 270.0), 0.0)
    svc.tick(0.0)
    assert rec.to(1, "MISSION_ITEM_INT") == [] and rec.to(2, "MISSION_ITEM_INT") == []
    # B is never heard again. A keeps reporting (always at the origin, as if it held there),
    # so the only thing that brings them together is B's prediction: 11 m/s west.
    lost_at = None
    for t in range(1, 20):
        now = float(t)
        svc.on_message(link, a.heartbeat(), now)
        svc.on_message(link, a.position(now, 0.0, 90.0), now)
        rec.clear()
        svc.tick(now)
        assert rec.to(2, "MISSION_ITEM_INT") == [] and rec.to(2, "COMMAND_LONG") == [], now
        if lost_at is None and (rec.to(1, "COMMAND_LONG") or rec.to(1, "MISSION_ITEM_INT")):
            lost_at = now       # and go on: B's prediction passes through A, repelling both
    # it was lost (age > 3 s) well before its prediction came near A: it is avoided anyway
    assert lost_at is not None and lost_at > svc.cfg.lost_timeout
    track_b = svc.vehicles[(0, 2)].track
    assert track_b.status(lost_at, svc.cfg.lost_timeout)["lost"] is True
    assert track_b in svc.live(lost_at)
    # past forget_after it is no longer an obstacle
    assert track_b not in svc.live(svc.cfg.forget_after + 0.5)


def test_each_aircraft_gets_the_copies_its_own_link_loss_calls_for():
    svc, rec, link = service()
    a, b = Plane(1), Plane(2)
    discover(svc, link, (a, b), 0.0)
    for k in range(1, 400):
        now = k * 0.25
        svc.on_message(link, a.position(now, 0.0, 90.0), now)
        if k % 10 < 7:                          # 30 % of B's messages never arrive...
            svc.on_message(link, b.position(now, 3000.0, 270.0), now)
        else:
            b.wire(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3))   # ...but were sent
    svc.tick(100.0)
    lb = svc.vehicles[(0, 2)].track.loss.fraction
    assert lb == pytest.approx(0.3, abs=0.01)
    assert svc.vehicles[(0, 1)].guided.copies == 1
    assert svc.vehicles[(0, 2)].guided.copies == copies_for_loss(lb) == 3
    svc2, _, _ = service()
    svc2.cfg.redundancy = 2
    discover(svc2, svc2.links[0], (Plane(3),), 0.0)
    svc2.tick(1.0)
    assert svc2.vehicles[(0, 3)].guided.copies == 2


def test_every_frame_the_service_sends_carries_the_next_sequence_number():
    svc = Service(Config(connect=["udpin:127.0.0.1:0"], download_missions=False))
    frames = []

    class Wire:
        index = 0

        def send(self, frame, sysid=None):
            frames.append(frame)

    parser = mavlink.MAVLink(None)
    svc.send(Wire(), [svc._heartbeat_msg() for _ in range(300)], None)
    seqs = [parser.parse_buffer(f)[0].get_seq() for f in frames]
    assert seqs == [k % 256 for k in range(300)]
