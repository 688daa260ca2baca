"""Mission protocol client against a fake ArduPlane, over encoded MAVLink 2 bytes, no sockets.

The fake answers the way libraries/GCS_MAVLink/MissionItemProtocol.cpp does: seq 0 is HOME, the
first upload request is MISSION_REQUEST_INT and later ones the legacy MISSION_REQUEST
(queued_request_send), a wrong-seq item earns MISSION_ACK(INVALID_SEQUENCE) without ending the
upload, the vehicle re-requests after 1 s and cancels after 8 s, and MISSION_SET_CURRENT is echoed
by MISSION_CURRENT(seq).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.mission import (Mission, MissionClient, MissionItem, Operation,
                                   mission_result_name, waypoint_mission)

GCS_ID = (255, 190)
PLANE_ID = (1, 1)
HOME = (-35.363261, 149.165230, 584.0)


def course(n=6):
    return [(-35.36 + 0.001 * i, 149.16 + 0.0005 * i, 100.0 + i) for i in range(n)]


class FakePlane:
    """Just enough of ArduPlane's mission handling to talk to."""

    def __init__(self, waypoints=(), *, max_items=700, legacy_items=False):
        self.home = HOME
        self.stored = [self._item_int(i + 1, lat, lon, alt) for i, (lat, lon, alt) in enumerate(waypoints)]
        self.max_items = max_items
        self.legacy_items = legacy_items   # answer downloads with MISSION_ITEM (float degrees)
        self.current = 1
        self.receiving = False
        self.request_i = 0
        self.request_last = 0
        self.incoming: list = []
        self.last_request = self.last_receive = 0.0
        self.duplicate_items = False       # send every download item twice
        self.wrong_item_once: int | None = None   # answer a request for seq k with k+1, once
        self.duplicate_request_once: int | None = None
        self.silent = False
        self.received: list = []

    @staticmethod
    def _item_int(seq, lat, lon, alt):
        return dict(seq=seq, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    command=mavlink.MAV_CMD_NAV_WAYPOINT, x=int(round(lat * 1e7)),
                    y=int(round(lon * 1e7)), z=float(alt), params=(0.0, 0.0, 0.0, 0.0))

    def _get(self, seq):
        if seq == 0:   # AP_Mission::read_cmd_from_storage: index 0 is always ahrs home
            return dict(seq=0, frame=mavlink.MAV_FRAME_GLOBAL_INT, command=mavlink.MAV_CMD_NAV_WAYPOINT,
                        x=int(round(self.home[0] * 1e7)), y=int(round(self.home[1] * 1e7)),
                        z=self.home[2], params=(0.0, 0.0, 0.0, 0.0))
        return self.stored[seq - 1]

    def _send_item(self, seq, legacy):
        it = self._get(seq)
        p = it["params"]
        cur = int(seq == self.current)
        if legacy:
            frame = {mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}[it["frame"]]
            return mavlink.MAVLink_mission_item_message(*GCS_ID, seq, frame, it["command"], cur, 1, *p,
                                                        it["x"] / 1e7, it["y"] / 1e7, it["z"], 0)
        return mavlink.MAVLink_mission_item_int_message(*GCS_ID, seq, it["frame"], it["command"], cur, 1,
                                                        *p, it["x"], it["y"], it["z"], 0)

    def _ack(self, result):
        return mavlink.MAVLink_mission_ack_message(*GCS_ID, result, 0)

    def handle(self, msg, now):
        self.received.append(msg)
        if self.silent:
            return []
        t = msg.get_type()
        n = len(self.stored) + 1
        if t == "MISSION_REQUEST_LIST":
            if self.receiving:
                return [self._ack(mavlink.MAV_MISSION_DENIED)]
            return [mavlink.MAVLink_mission_count_message(*GCS_ID, n, 0)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if seq != 0 and seq >= n:   # get_item: educate the GCS, then refuse
                return [mavlink.MAVLink_mission_count_message(*GCS_ID, n, 0), self._ack(mavlink.MAV_MISSION_ERROR)]
            if self.wrong_item_once == seq and seq + 1 < n:
                self.wrong_item_once = None
                return [self._send_item(seq + 1, self.legacy_items)]
            out = [self._send_item(seq, self.legacy_items or t == "MISSION_REQUEST")]
            return out * 2 if self.duplicate_items else out
        if t == "MISSION_COUNT":
            if msg.count > self.max_items:
                return [self._ack(mavlink.MAV_MISSION_NO_SPACE)]
            self.incoming = []
            if msg.count == 0:
                self.stored = []
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            self.receiving, self.request_i, self.request_last = True, 0, msg.count - 1
            self.last_request = self.last_receive = now
            return [mavlink.MAVLink_mission_request_int_message(*GCS_ID, 0, 0)]
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if not self.receiving:
                return [self._ack(mavlink.MAV_MISSION_ERROR)]
            if msg.seq != self.request_i:
                return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)]
            self.incoming.append(dict(seq=msg.seq, frame=msg.frame, command=msg.command, x=msg.x,
                                      y=msg.y, z=msg.z, params=(msg.param1, msg.param2, msg.param3, msg.param4)))
            self.last_receive = now
            self.request_i += 1
            if self.request_i > self.request_last:
                self.receiving = False
                self.stored = self.incoming[1:]     # seq 0 is home: never stored
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            self.last_request = now
            req = mavlink.MAVLink_mission_request_message(*GCS_ID, self.request_i, 0)
            if self.duplicate_request_once == self.request_i:
                self.duplicate_request_once = None
                return [req, mavlink.MAVLink_mission_request_message(*GCS_ID, self.request_i, 0)]
            return [req]
        if t == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < n:
                self.current = msg.seq
                return [mavlink.MAVLink_mission_current_message(msg.seq)]
            return []
        return []

    def tick(self, now):
        """MissionItemProtocol::update(): re-request after 1 s, give up after 8 s."""
        if not self.receiving or self.silent:
            return []
        if now - self.last_receive > 8.0:
            self.receiving = False
            return [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        if now - self.last_request > 1.0:
            self.last_request = now
            return [mavlink.MAVLink_mission_request_message(*GCS_ID, self.request_i, 0)]
        return []

    def stream(self, now):
        return [mavlink.MAVLink_mission_current_message(self.current)]


class Link:
    """Both directions of one link: every message is packed to bytes by its sender's MAVLink
    object and parsed back by the receiver's, delivered after ``latency`` seconds unless the
    ``drop`` predicate (direction, message, index-of-that-type) discards it."""

    def __init__(self, latency=0.0, drop=None):
        self.latency = latency
        self.drop = drop or (lambda direction, msg, k: False)
        self.mav = {"up": mavlink.MAVLink(None, srcSystem=GCS_ID[0], srcComponent=GCS_ID[1]),
                    "down": mavlink.MAVLink(None, srcSystem=PLANE_ID[0], srcComponent=PLANE_ID[1])}
        self.parser = {"up": mavlink.MAVLink(None), "down": mavlink.MAVLink(None)}
        self.queue: list = []
        self.order = itertools.count()
        self.counts: dict = {}
        self.log: list = []

    def send(self, direction, msgs, now):
        for m in msgs:
            buf = m.pack(self.mav[direction])
            decoded = self.parser[direction].parse_buffer(buf)
            assert decoded and len(decoded) == 1, f"{m.get_type()} did not survive encoding"
            d = decoded[0]
            key = (direction, d.get_type())
            k = self.counts.get(key, 0)
            self.counts[key] = k + 1
            self.log.append((now, direction, d))
            if self.drop(direction, d, k):
                continue
            heapq.heappush(self.queue, (now + self.latency, next(self.order), direction, d))

    def due(self, now):
        out = []
        while self.queue and self.queue[0][0] <= now + 1e-9:
            _, _, direction, d = heapq.heappop(self.queue)
            out.append((direction, d))
        return out

    def sent(self, direction, kind):
        return [d for _, dr, d in self.log if dr == direction and d.get_type() == kind]


def run(client, plane, first, link=None, *, t0=0.0, dt=0.05, until=60.0, stream_every=None):
    link = link or Link()
    now = t0
    link.send("up", first, now)
    next_stream = t0
    while now < until:
        for direction, msg in link.due(now):
            if direction == "up":
                link.send("down", plane.handle(msg, now), now)
            else:
                link.send("up", client.on_message(msg, now), now)
        link.send("down", plane.tick(now), now)
        if stream_every is not None and now >= next_stream:
            link.send("down", plane.stream(now), now)
            next_stream = now + stream_every
        link.send("up", client.poll(now), now)
        if not client.busy and not link.queue:
            break
        now += dt
    return link, now


def new_client(**kw):
    return MissionClient(*PLANE_ID, own_system=GCS_ID[0], own_component=GCS_ID[1], **kw)


# ------------------------------------------------------------------------------------------
# download
# ------------------------------------------------------------------------------------------
def test_download_clean_flags_home_and_lists_waypoints():
    plane = FakePlane(course(6))
    c = new_client()
    link, _ = run(c, plane, c.start_download(0.0))
    assert c.done and not c.failed and c.error is None and c.progress == 1.0
    assert len(c.mission) == 7
    home = c.mission.items[0]
    assert home.is_home and c.mission.home is home
    assert home.lat == pytest.approx(HOME[0], abs=1e-7) and home.alt == HOME[2]
    assert not any(it.is_home for it in c.mission.items[1:])
    wps = c.mission.waypoints()
    assert len(wps) == 6
    for (lat, lon, alt), (elat, elon, ealt) in zip(wps, course(6)):
        assert lat == pytest.approx(elat, abs=1e-7) and lon == pytest.approx(elon, abs=1e-7) and alt == ealt
    assert len(c.mission.waypoints(include_home=True)) == 7
    assert c.mission.items[1].current and not c.mission.items[2].current
    # the exchange ends with our MISSION_ACK(ACCEPTED)
    acks = link.sent("up", "MISSION_ACK")
    assert [a.type for a in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    assert [r.seq for r in link.sent("up", "MISSION_REQUEST_INT")] == list(range(7))


def test_download_recovers_a_lost_message_at_every_step():
    def drop(direction, msg, k):
        t = msg.get_type()
        if direction == "up" and t == "MISSION_REQUEST_LIST":
            return k == 0                           # the first request lost
        if direction == "down" and t == "MISSION_COUNT":
            return k == 0                           # the answer to the second lost
        if direction == "up" and t == "MISSION_REQUEST_INT":
            return msg.seq == 2 and k == 2          # the first request for item 2 lost
        if direction == "down" and t == "MISSION_ITEM_INT":
            return msg.seq == 4 and k == 4          # the first copy of item 4 lost
        return False

    plane = FakePlane(course(6))
    c = new_client()
    link, _ = run(c, plane, c.start_download(0.0), Link(drop=drop))
    assert c.done, c.error
    assert len(c.mission) == 7 and [it.seq for it in c.mission.items] == list(range(7))
    assert len(link.sent("up", "MISSION_REQUEST_LIST")) == 3      # one retry per loss
    reqs = [r.seq for r in link.sent("up", "MISSION_REQUEST_INT")]
    assert reqs.count(2) == 2 and reqs.count(4) == 2
    assert all(reqs.count(s) == 1 for s in (0, 1, 3, 5, 6))
    assert c.stats.retries == 4


def test_download_ignores_duplicates_and_rerequests_after_out_of_order():
    plane = FakePlane(course(5))
    plane.duplicate_items = True
    plane.wrong_item_once = 3
    c = new_client()
    link, _ = run(c, plane, c.start_download(0.0))
    assert c.done, c.error
    assert [it.seq for it in c.mission.items] == list(range(6))     # no duplicates kept
    assert c.stats.stale_ignored >= 6
    # the out-of-order item 4 (answering a request for 3) made us ask for 3 again at once,
    # not after the 250 ms item timeout
    times = [t for t, d, m in link.log if d == "up" and m.get_type() == "MISSION_REQUEST_INT" and m.seq == 3]
    assert len(times) == 2 and times[1] - times[0] < 0.1


def test_download_accepts_legacy_mission_item_and_converts_degrees():
    plane = FakePlane(course(3), legacy_items=True)
    c = new_client()
    run(c, plane, c.start_download(0.0))
    assert c.done, c.error
    assert len(c.mission.items) == 1 + 3                     # home and the three waypoints
    for it, (lat, lon, alt) in zip(c.mission.items[1:], course(3)):
        assert it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        # MISSION_ITEM carries float32 degrees (~4e-6 deg at this latitude): the reason
        # MISSION_ITEM_INT exists. The conversion must be exact to what the float carried.
        assert isinstance(it.x, int) and it.x == int(round(float(np.float32(lat)) * 1e7))
        assert it.lat == pytest.approx(lat, abs=5e-6) and it.lon == pytest.approx(lon, abs=1e-5)
    assert c.mission.items[0].frame == mavlink.MAV_FRAME_GLOBAL_INT and c.mission.items[0].is_home


def test_download_times_out_after_bounded_retries():
    plane = FakePlane(course(3))
    plane.silent = True
    c = new_client(timeout=1.5, max_retries=5)
    link, end = run(c, plane, c.start_download(0.0), until=100.0)
    assert c.failed and not c.done
    assert "MISSION_COUNT" in c.error and "5 retries" in c.error
    assert len(link.sent("up", "MISSION_REQUEST_LIST")) == 6         # 1 + 5 retries, no more
    assert end == pytest.approx(9.0, abs=0.4)          # 6 * 1.5 s, polled every 0.05 s
    assert [a.type for a in link.sent("up", "MISSION_ACK")] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]
    assert c.poll(200.0) == []


def test_download_item_timeout_fails_naming_the_item():
    plane = FakePlane(course(3))
    c = new_client(item_timeout=0.25, max_retries=3)

    def drop(direction, msg, k):
        return direction == "down" and msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 2

    run(c, plane, c.start_download(0.0), Link(drop=drop))
    assert c.failed and "mission item 2" in c.error and "3 retries" in c.error


def test_download_fails_when_the_mission_shrinks_under_it():
    class Shrinking(FakePlane):
        def handle(self, msg, now):
            out = super().handle(msg, now)
            if msg.get_type() == "MISSION_REQUEST_LIST":
                self.stored = self.stored[:1]      # someone else uploads a shorter mission
            return out

    plane = Shrinking(course(3))
    c = new_client()
    link, _ = run(c, plane, c.start_download(0.0))
    # ArduPlane's get_item answers a request past the end with MISSION_COUNT (the real size)
    # and MISSION_ACK(MAV_MISSION_ERROR): either ends the download
    assert c.failed and "mission changed during download (count 4 -> 2)" in c.error
    assert [a.type for a in link.sent("up", "MISSION_ACK")] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]


def test_download_error_ack_alone_reports_enum_name():
    class Refusing(FakePlane):
        def handle(self, msg, now):
            if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 1:
                return [self._ack(mavlink.MAV_MISSION_ERROR)]
            return super().handle(msg, now)

    c = new_client()
    run(c, Refusing(course(3)), c.start_download(0.0))
    assert c.failed and c.error == "vehicle refused the download: MAV_MISSION_ERROR"


def test_download_refused_by_vehicle_reports_enum_name():
    plane = FakePlane(course(3))
    plane.receiving = True          # an upload from someone else is running: DENIED
    c = new_client()
    run(c, plane, c.start_download(0.0))
    assert c.failed and "MAV_MISSION_DENIED" in c.error


def test_download_empty_mission():
    c = new_client(home_at_seq0=False)

    class Empty(FakePlane):
        def handle(self, msg, now):
            if msg.get_type() == "MISSION_REQUEST_LIST":
                return [mavlink.MAVLink_mission_count_message(*GCS_ID, 0, 0)]
            return []

    link, _ = run(c, Empty(), c.start_download(0.0))
    assert c.done and len(c.mission) == 0 and c.mission.waypoints() == []
    assert [a.type for a in link.sent("up", "MISSION_ACK")] == [mavlink.MAV_MISSION_ACCEPTED]


def test_messages_from_other_vehicles_are_ignored():
    c = new_client()
    c.start_download(0.0)
    other = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    parser = mavlink.MAVLink(None)
    msg = parser.parse_buffer(mavlink.MAVLink_mission_count_message(*GCS_ID, 3, 0).pack(other))[0]
    assert c.on_message(msg, 0.1) == [] and c.busy and c.operation is Operation.DOWNLOAD
    # and one addressed to another ground station
    plane = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = parser.parse_buffer(mavlink.MAVLink_mission_count_message(254, 190, 3, 0).pack(plane))[0]
    assert c.on_message(msg, 0.1) == []


# ------------------------------------------------------------------------------------------
# upload
# ------------------------------------------------------------------------------------------
def test_upload_clean_answers_int_and_legacy_requests():
    plane = FakePlane([])
    mission = waypoint_mission(course(5), home=HOME)
    assert mission.items[0].is_home and [it.seq for it in mission.items] == list(range(6))
    assert sum(it.current for it in mission.items) == 1
    c = new_client()
    link, _ = run(c, plane, c.start_upload(mission, 0.0))
    assert c.done and not c.failed and c.progress == 1.0, c.error
    # ArduPlane asked with MISSION_REQUEST_INT first, then legacy MISSION_REQUEST
    assert len(link.sent("down", "MISSION_REQUEST_INT")) == 1
    assert len(link.sent("down", "MISSION_REQUEST")) == 5
    # always answered with MISSION_ITEM_INT
    assert [m.seq for m in link.sent("up", "MISSION_ITEM_INT")] == list(range(6))
    assert link.sent("up", "MISSION_ITEM") == []
    assert len(plane.stored) == 5
    for st, (lat, lon, alt) in zip(plane.stored, course(5)):
        assert st["x"] == int(round(lat * 1e7)) and st["y"] == int(round(lon * 1e7)) and st["z"] == alt


def test_upload_recovers_lost_count_item_and_request_and_ignores_invalid_sequence():
    def drop(direction, msg, k):
        t = msg.get_type()
        if direction == "up" and t == "MISSION_COUNT":
            return k == 0                             # first MISSION_COUNT lost
        if direction == "up" and t == "MISSION_ITEM_INT":
            return msg.seq == 2 and k == 2            # first copy of item 2 lost
        if direction == "down" and t == "MISSION_REQUEST":
            return msg.seq == 4 and k == 3            # first request for item 4 lost
        return False

    plane = FakePlane([])
    plane.duplicate_request_once = 3                  # a duplicated request: we answer twice
    c = new_client()
    link, end = run(c, plane, c.start_upload(waypoint_mission(course(5), home=HOME), 0.0), Link(drop=drop))
    assert c.done, c.error
    assert len(link.sent("up", "MISSION_COUNT")) == 2
    items = [m.seq for m in link.sent("up", "MISSION_ITEM_INT")]
    assert items.count(2) == 2 and items.count(3) == 2
    assert c.stats.invalid_sequence_ignored == 1      # ArduPlane's NACK for the duplicate 3
    assert len(plane.stored) == 5
    assert end < 8.0


def test_upload_error_ack_reports_enum_name():
    plane = FakePlane([], max_items=3)
    c = new_client()
    run(c, plane, c.start_upload(waypoint_mission(course(5), home=HOME), 0.0))
    assert c.failed and "MAV_MISSION_NO_SPACE" in c.error
    assert mission_result_name(mavlink.MAV_MISSION_NO_SPACE) == "MAV_MISSION_NO_SPACE"


def test_upload_vehicle_cancel_is_a_failure():
    plane = FakePlane([])

    def drop(direction, msg, k):        # every item after 1 lost: ArduPlane gives up after 8 s
        return direction == "up" and msg.get_type() == "MISSION_ITEM_INT" and msg.seq >= 2

    c = new_client(timeout=1.5, max_retries=10)
    run(c, plane, c.start_upload(waypoint_mission(course(5), home=HOME), 0.0), Link(drop=drop))
    assert c.failed and "MAV_MISSION_OPERATION_CANCELLED" in c.error


def test_upload_times_out_by_resending_count():
    plane = FakePlane([])
    plane.silent = True
    c = new_client(timeout=1.5, max_retries=4)
    link, _ = run(c, plane, c.start_upload(waypoint_mission(course(3), home=HOME), 0.0))
    assert c.failed and "first MISSION_REQUEST" in c.error
    assert len(link.sent("up", "MISSION_COUNT")) == 5


def test_upload_rejects_misnumbered_items():
    m = waypoint_mission(course(3), home=HOME)
    with pytest.raises(ValueError):
        new_client().start_upload(m.items[1:], 0.0)


def test_one_operation_at_a_time():
    c = new_client()
    c.start_download(0.0)
    with pytest.raises(RuntimeError):
        c.start_upload(waypoint_mission(course(2), home=HOME), 0.0)


def test_upload_then_download_round_trip():
    plane = FakePlane([])
    c = new_client()
    run(c, plane, c.start_upload(waypoint_mission(course(4), home=HOME), 0.0))
    assert c.done
    d = new_client()
    run(d, plane, d.start_download(10.0), t0=10.0, until=70.0)
    assert d.done
    assert len(d.mission.waypoints()) == 4                   # zip() would stop at the shorter
    for (lat, lon, alt), (elat, elon, ealt) in zip(d.mission.waypoints(), course(4)):
        assert lat == pytest.approx(elat, abs=1e-7) and lon == pytest.approx(elon, abs=1e-7) and alt == ealt


# ------------------------------------------------------------------------------------------
# set current
# ------------------------------------------------------------------------------------------
def test_set_current_retries_until_mission_current_shows_it():
    plane = FakePlane(course(6))

    def drop(direction, msg, k):
        return direction == "up" and msg.get_type() == "MISSION_SET_CURRENT" and k == 0

    c = new_client(timeout=1.5)
    # MISSION_CURRENT streamed at 1 Hz with the old seq must not count as confirmation
    link, end = run(c, plane, c.start_set_current(4, 0.0), Link(drop=drop), stream_every=1.0)
    assert c.done and c.operation is Operation.SET_CURRENT
    assert len(link.sent("up", "MISSION_SET_CURRENT")) == 2
    assert plane.current == 4 and c.current_seq == 4
    assert end >= 1.5


def test_set_current_fails_when_never_confirmed():
    plane = FakePlane(course(6))
    plane.silent = True
    c = new_client(timeout=1.0, max_retries=2)
    link, _ = run(c, plane, c.start_set_current(4, 0.0), stream_every=0.5)
    assert c.failed and "MISSION_CURRENT 4" in c.error
    assert len(link.sent("up", "MISSION_SET_CURRENT")) == 3


# ------------------------------------------------------------------------------------------
# slow links
# ------------------------------------------------------------------------------------------
def test_download_over_a_one_second_link_adapts_its_timeouts():
    plane = FakePlane(course(8))
    c = new_client(timeout=1.5, item_timeout=0.25, max_retries=5)
    link, end = run(c, plane, c.start_download(0.0), Link(latency=1.0), until=200.0)
    assert c.done, c.error
    assert c.srtt == pytest.approx(2.0, abs=0.15)
    # with the RTT floor, no item is asked for more than twice (the 250 ms default would
    # have spent all 5 retries before the first answer could arrive)
    reqs = [r.seq for r in link.sent("up", "MISSION_REQUEST_INT")]
    assert max(reqs.count(s) for s in set(reqs)) <= 2


def test_mission_item_from_message_in_mission_frame_keeps_raw_params():
    msg = mavlink.MAVLink_mission_item_message(255, 190, 3, mavlink.MAV_FRAME_MISSION,
                                               mavlink.MAV_CMD_DO_JUMP, 0, 1, 2.0, 3.0, 0.0, 0.0,
                                               7.0, 9.0, 0.0, 0)
    it = MissionItem.from_message(msg, home_at_seq0=True)
    assert it.x == 7 and it.y == 9 and it.lat is None and it.lon is None and not it.is_home
    assert Mission([it]).waypoints() == []


# ------------------------------------------------------------------------------------------
# against simlink's vehicle side: the same client, the fake ArduPlane the e2e tests fly
# ------------------------------------------------------------------------------------------
from simlink.fake.autopilot import ARDUPLANE, PX4, Autopilot       # noqa: E402
from simlink.fake.mission_server import Item, MissionServer        # noqa: E402


def simlink_server(waypoints, cls=MissionServer, **kw):
    """simlink's MissionServer holding HOME at seq 0 and ``waypoints`` after it, as ArduPlane."""
    items = [Item.waypoint(0, *HOME, frame=mavlink.MAV_FRAME_GLOBAL)]
    items += [Item.waypoint(i + 1, lat, lon, alt) for i, (lat, lon, alt) in enumerate(waypoints)]
    return cls(items, **kw)


def test_simlink_server_answers_a_request_past_the_end_as_ardupilot_master():
    # MissionItemProtocol::handle_mission_request_int: get_item refuses seq >= count with
    # INVALID_SEQUENCE, and the INT handler sends the real MISSION_COUNT first; the legacy
    # handle_mission_request sends only the MISSION_ACK
    srv = simlink_server(course(2))
    parse = Link().parser["up"]
    up = mavlink.MAVLink(None, srcSystem=GCS_ID[0], srcComponent=GCS_ID[1])

    def ask(msg):
        return srv.handle(parse.parse_buffer(msg.pack(up))[0], 0.0)

    out = ask(mavlink.MAVLink_mission_request_int_message(*PLANE_ID, 3, 0))
    assert [m.get_type() for m in out] == ["MISSION_COUNT", "MISSION_ACK"]
    assert out[0].count == 3 and (out[0].target_system, out[0].target_component) == GCS_ID
    assert out[1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    out = ask(mavlink.MAVLink_mission_request_message(*PLANE_ID, 3, 0))
    assert [(m.get_type(), m.type) for m in out] == [("MISSION_ACK", mavlink.MAV_MISSION_INVALID_SEQUENCE)]
    # in range, the legacy request is answered in the legacy form: MISSION_ITEM, float degrees
    (item,) = ask(mavlink.MAVLink_mission_request_message(*PLANE_ID, 2, 0))
    assert item.get_type() == "MISSION_ITEM" and item.seq == 2
    assert (item.x, item.y, item.z) == pytest.approx(course(2)[1], abs=1e-5)


def test_download_from_simlink_fails_when_the_mission_shrinks_under_it():
    class Shrinking(MissionServer):
        def handle(self, msg, now):
            out = super().handle(msg, now)
            if msg.get_type() == "MISSION_REQUEST_LIST":
                self.items = self.items[:2]      # someone else uploads a shorter mission
            return out

    srv = simlink_server(course(3), Shrinking)
    c = new_client()
    link, _ = run(c, srv, c.start_download(0.0))
    # the request for seq 2 of what is now a 2-item mission: MISSION_COUNT(2) tells the client
    assert [r.seq for r in link.sent("up", "MISSION_REQUEST_INT")] == [0, 1, 2]
    assert [m.count for m in link.sent("down", "MISSION_COUNT")] == [4, 2]
    assert c.failed and "mission changed during download (count 4 -> 2)" in c.error
    assert [a.type for a in link.sent("up", "MISSION_ACK")] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]


def test_upload_to_simlink_server_over_legacy_requests():
    srv = simlink_server([])
    mission = waypoint_mission(course(4), home=HOME)
    c = new_client()
    link, _ = run(c, srv, c.start_upload(mission, 0.0))
    assert c.done and not c.failed, c.error
    # ArduPilot's queued_request_send asks with the legacy MISSION_REQUEST, every time
    assert [r.seq for r in link.sent("down", "MISSION_REQUEST")] == list(range(5))
    assert link.sent("down", "MISSION_REQUEST_INT") == []
    # answered with MISSION_ITEM_INT only (the spec: treat MISSION_REQUEST as _INT)
    assert [m.seq for m in link.sent("up", "MISSION_ITEM_INT")] == list(range(5))
    assert link.sent("up", "MISSION_ITEM") == []
    assert [a.type for a in link.sent("down", "MISSION_ACK")] == [mavlink.MAV_MISSION_ACCEPTED]
    assert srv.uploads == 1 and len(srv.items) == 5
    for it, (lat, lon, alt) in zip(srv.items[1:], course(4)):
        assert (it.x, it.y, it.z) == (int(round(lat * 1e7)), int(round(lon * 1e7)), alt)


@pytest.mark.parametrize("personality, request_kind", [(ARDUPLANE, "MISSION_REQUEST"), (PX4, "MISSION_REQUEST_INT")])
def test_upload_then_download_through_simlink_autopilot(personality, request_kind):
    ap = Autopilot(PLANE_ID[0], (HOME[0], HOME[1], 100.0), course(2), 0.0, personality=personality)
    wps = course(5)
    home0 = personality is ARDUPLANE
    c = new_client(home_at_seq0=home0)
    link, t = run(c, ap, c.start_upload(waypoint_mission(wps, home=HOME, home_at_seq0=home0), 0.0))
    assert c.done, c.error
    n = len(wps) + home0
    assert [r.seq for r in link.sent("down", request_kind)] == list(range(n))
    d = new_client(home_at_seq0=home0)
    run(d, ap, d.start_download(t), t0=t, until=t + 60)
    assert d.done, d.error
    back = d.mission.waypoints()
    assert len(back) == len(wps)
    for (lat, lon, alt), (elat, elon, ealt) in zip(back, wps):
        assert (lat, lon, alt) == (pytest.approx(elat, abs=1e-7), pytest.approx(elon, abs=1e-7), ealt)
