"""`simlink fleet` over UDP loopback, with pymavlink as the ground station."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell import course as course_mod
from groundstation.avoid import geo
from groundstation.avoid.params import PAPER

from .conftest import GCS_COMPID, GCS_SYSID, Gcs, FleetProcess, write_course

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]

M = mavlink


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One real-time fleet of 4 for the protocol tests; each test talks to its own sysid."""
    d = tmp_path_factory.mktemp("shared")
    course = write_course(d / "four.course", 4, 500.0, seed=2)
    gcs = Gcs()
    # an explicit --rate 4 (unasked, ArduPlane's default is SRn_POSITION 1 Hz); the paper's
    # kinematic Easystar, whose speed and turn the units and the box below are checked against
    fp = FleetProcess([str(course), "--gcs", gcs.url, "--bind", "127.0.0.1", "--rate", "4", "--airframe", "easystar"], d)
    try:
        gcs.wait_for_systems({1, 2, 3, 4}, timeout=15)
        yield gcs, course_mod.load(course)
    finally:
        fp.stop()
        gcs.close()


def test_telemetry_decodes_with_the_right_units(shared):
    gcs, course = shared
    start = len(gcs.log)
    t0 = time.monotonic()
    gcs.poll(3.0)
    elapsed = time.monotonic() - t0
    msgs = [m for _, m in gcs.log[start:]]
    for sysid in (1, 2, 3, 4):
        mine = [m for m in msgs if m.get_srcSystem() == sysid]
        assert all(m.get_srcComponent() == 1 for m in mine)
        hb = [m for m in mine if m.get_type() == "HEARTBEAT"]
        assert hb and hb[-1].type == M.MAV_TYPE_FIXED_WING and hb[-1].autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb[-1].custom_mode == 10                  # AUTO at start
        gpi = [m for m in mine if m.get_type() == "GLOBAL_POSITION_INT"]
        assert 3.2 * elapsed <= len(gpi) <= 4.5 * elapsed + 1   # 4 Hz
        last = gpi[-1]
        lat0, lon0, alt0 = course.routes[sysid - 1].start
        # degrees * 1e7: inside the course's box (its start and waypoints, the 500 m field)
        # widened by how far a mission can carry an aircraft out of it: a waypoint counts as
        # reached d_thres (12 m) away, and the turn to the next one is at most a half circle
        # of radius R = v / omega = 11.176 m/s / 22.5 deg/s = 28.5 m, i.e. 2 R further out
        route = course.routes[sysid - 1]
        lats = np.r_[lat0, route.waypoints[:, 0]]
        lons = np.r_[lon0, route.waypoints[:, 1]]
        frame = geo.LocalFrame.around(lats, lons)
        ex, ny = frame.to_local(lats, lons)
        x, y = frame.to_local(last.lat / 1e7, last.lon / 1e7)
        margin = PAPER.d_thres + 2 * PAPER.d_onesec / math.radians(PAPER.dtheta_max)
        assert ex.min() - margin <= float(x) <= ex.max() + margin, (float(x), ex.min(), ex.max())
        assert ny.min() - margin <= float(y) <= ny.max() + margin, (float(y), ny.min(), ny.max())
        assert last.relative_alt == round(alt0 * 1000) and last.alt == round((alt0 + 200) * 1000)   # mm
        assert math.hypot(last.vx, last.vy) == pytest.approx(PAPER.d_onesec * 100, abs=2)           # cm/s
        assert 0 <= last.hdg < 36000                                                                # cdeg
        steps = np.diff([m.time_boot_ms for m in gpi])
        assert set(steps) <= {250, 500}                  # the aircraft's own clock, in ms
        assert {m.get_type() for m in mine} >= {"SYS_STATUS", "ATTITUDE", "MISSION_CURRENT"}


def test_a_mission_uploaded_then_downloaded_comes_back_equal(shared):
    gcs, _ = shared
    sysid = 2
    items = [M.MAVLink_mission_item_int_message(sysid, 1, k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                                0, 1, 0, 0, 0, 0, int((32.6 + 0.001 * k) * 1e7),
                                                int((-85.49 + 0.0007 * k) * 1e7), 120 + k, 0) for k in range(5)]
    # ArduPilot asks for upload items with the legacy MISSION_REQUEST (queued_request_send)
    msg = gcs.request(sysid, M.MAVLink_mission_count_message(sysid, 1, len(items), 0), "MISSION_REQUEST")
    while True:
        assert msg.get_type() == "MISSION_REQUEST", msg
        assert (msg.target_system, msg.target_component) == (GCS_SYSID, GCS_COMPID)
        msg = gcs.request(sysid, items[msg.seq], "MISSION_REQUEST" if msg.seq < len(items) - 1 else "MISSION_ACK")
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == M.MAV_MISSION_ACCEPTED
            break
    count = gcs.request(sysid, M.MAVLink_mission_request_list_message(sysid, 1, 0), "MISSION_COUNT")
    assert count.count == len(items)
    back = [gcs.request(sysid, M.MAVLink_mission_request_int_message(sysid, 1, k, 0), "MISSION_ITEM_INT")
            for k in range(count.count)]
    gcs.send(sysid, M.MAVLink_mission_ack_message(sysid, 1, M.MAV_MISSION_ACCEPTED, 0))
    fields = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")
    assert [tuple(getattr(m, f) for f in fields) for m in back] == [tuple(getattr(m, f) for f in fields) for m in items]


def test_mode_switches_are_acknowledged(shared):
    gcs, _ = shared
    sysid = 3
    ack = gcs.request(sysid, M.MAVLink_set_mode_message(sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15), "COMMAND_ACK")
    assert (ack.command, ack.result) == (M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_ACCEPTED)
    hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
    assert hb.custom_mode == 15 and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    ack = gcs.request(sysid, M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 0, 0, 0, 0, 0),
                      "COMMAND_ACK")
    assert (ack.command, ack.result) == (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED)
    assert gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid).custom_mode == 10
    ack = gcs.request(sysid, M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_DO_FLIGHTTERMINATION, 0,
                                                            1, 0, 0, 0, 0, 0, 0), "COMMAND_ACK")
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_bad_sequences_get_the_right_mission_ack_errors(shared):
    gcs, _ = shared
    sysid = 4

    def item(seq, current=0):
        return M.MAVLink_mission_item_int_message(sysid, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                  M.MAV_CMD_NAV_WAYPOINT, current, 1, 0, 0, 0, 0,
                                                  int(32.601e7), int(-85.489e7), 100, 0)
    ack = gcs.request(sysid, item(0, current=2), "MISSION_ACK")          # guided item in AUTO
    assert ack.type == M.MAV_MISSION_ERROR
    req = gcs.request(sysid, M.MAVLink_mission_count_message(sysid, 1, 3, 0), "MISSION_REQUEST")
    assert req.seq == 0
    assert gcs.request(sysid, item(2), "MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    assert gcs.request(sysid, item(0), "MISSION_REQUEST").seq == 1
    # an upload abandoned by the GCS is cancelled by the vehicle (8 s, ArduPilot's upload timeout)
    ack = gcs.wait(lambda m: m.get_type() == "MISSION_ACK" and m.get_srcSystem() == sysid, timeout=12)
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED


def test_guided_waypoint_followed_then_loitered_and_a_clean_exit(tmp_path, gcs, start_fleet):
    course_path = write_course(tmp_path / "two.course", 2, 500.0, seed=5)
    truth_path = tmp_path / "truth.json"
    fp = start_fleet(course_path, gcs.url, "--speed", "10", "--truth", truth_path, "--json")
    gcs.wait_for_systems({1, 2})
    sysid = 1
    assert gcs.request(sysid, M.MAVLink_set_mode_message(sysid, 1, 15), "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    here = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid)
    lat, lon = (float(v) for v in geo.destination(here.lat / 1e7, here.lon / 1e7, 135.0, 250.0))
    guided = M.MAVLink_mission_item_int_message(sysid, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                                2, 1, 0, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), 400, 0)
    assert gcs.request(sysid, guided, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    # a message for a system that is not on this socket is ignored (and counted at exit)
    gcs.send(sysid, M.MAVLink_command_long_message(77, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 10, 0, 0, 0, 0, 0))
    start = len(gcs.log)
    gcs.poll(6.5)                                        # 65 s simulated
    fixes = [m for _, m in gcs.log[start:] if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid]
    sim_s = (fixes[-1].time_boot_ms - fixes[0].time_boot_ms) / 1000
    assert sim_s > 50                                    # --speed 10: the aircraft clock ran ~10x
    d = np.array([float(geo.distance(m.lat / 1e7, m.lon / 1e7, lat, lon)) for m in fixes])
    assert d[0] > 200 and d[len(d) // 4] < d[0]           # on its way
    circling = d[-len(d) // 4:]                          # the last ~16 s simulated
    assert circling.min() > 0.8 * PAPER.r_turn and circling.max() < 1.4 * PAPER.r_turn
    hb = [m for _, m in gcs.log[start:] if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid][-1]
    assert hb.custom_mode == 15                          # still GUIDED (the other target was ignored)

    assert fp.stop() == 0                                # SIGTERM: a clean exit
    assert "Traceback" not in fp.stderr
    summary = json.loads(fp.stdout.strip().splitlines()[-1])
    assert summary["stop_reason"] == "SIGTERM"
    assert summary["per_plane"][0]["ignored"] >= 1 and summary["ignored"] >= 1
    truth = json.loads(truth_path.read_text())
    assert {"waypoints", "conflicts", "collisions", "positions", "per_plane"} <= set(truth)
    assert abs(len(truth["positions"]) - truth["duration_s"]) <= 2      # one sample per simulated second
    assert truth["positions"][1]["t"] - truth["positions"][0]["t"] == 1.0
    assert truth["waypoints"] == sum(p["waypoints"] for p in truth["per_plane"])


def test_impairment_acts_on_both_directions(tmp_path, gcs, start_fleet):
    course_path = write_course(tmp_path / "one.course", 1, 500.0, seed=3)
    fp = start_fleet(course_path, gcs.url, "--latency-ms", "150", "--loss", "0.3", "--seed", "4", "--json",
                     "--rate", "4")
    gcs.wait_for_systems({1})
    # round trip of TIMESYNC: 150 ms each way (a lost one is retried)
    rtts = []
    for k in range(5):
        t = time.monotonic()
        try:
            gcs.request(1, M.MAVLink_timesync_message(0, k + 1), "TIMESYNC", timeout=0.8, retries=0)
        except AssertionError:
            continue
        rtts.append(time.monotonic() - t)
    assert rtts and min(rtts) >= 0.29
    start = len(gcs.log)
    gcs.poll(4.0)
    n = sum(1 for _, m in gcs.log[start:] if m.get_type() == "GLOBAL_POSITION_INT")
    assert 6 <= n <= 15                                  # 16 sent, 30 % lost
    assert fp.stop() == 0
    plane = json.loads(fp.stdout.strip().splitlines()[-1])["per_plane"][0]
    assert plane["downlink"]["lost"] > 0 and plane["uplink"]["lost"] + plane["uplink"]["delivered"] == plane["uplink"]["sent"]


@pytest.mark.parametrize("case", ["course", "port", "url"])
def test_clear_one_line_errors(tmp_path, gcs, start_fleet, case):
    good = write_course(tmp_path / "good.course", 3, 500.0, seed=1)
    holder = None
    if case == "course":
        bad = tmp_path / "bad.course"
        bad.write_text("0 32.6 -85.49 400\n0 32.6 -85.48 400\n1 32.6 north 400\n")
        fp = start_fleet(bad, gcs.url)
        expect = "bad.course:3"
    elif case == "port":
        import socket
        holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        fp = start_fleet(good, gcs.url, "--base-port", port - 1)
        expect = "already in use"
    else:
        fp = start_fleet(good, "udpout:no-such-host.invalid:14550")
        expect = "cannot resolve"
    try:
        rc = fp.wait(15)
    finally:
        if holder is not None:
            holder.close()
    assert rc != 0
    lines = fp.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0] and "Traceback" not in fp.stderr


def head_on_course(path):
    """Two planes 200 m apart on one parallel, each with its waypoint beyond the other."""
    lat, lon = 32.6, -85.49
    east = float(geo.destination(lat, lon, 90.0, 200.0)[1])
    path.write_text(f"0 {lat} {lon} 400\n1 {lat} {east} 400\n"
                    f"0 {lat} {lon + 0.02} 400\n1 {lat} {lon - 0.02} 400\n")
    return path


@pytest.mark.parametrize("delete", [False, True])
def test_ground_truth_counts_conflicts_and_collisions(tmp_path, gcs, start_fleet, delete):
    truth_path = tmp_path / "truth.json"
    extra = ["--delete-on-collision"] if delete else []
    # the paper's kinematic Easystar: the head-on pair closes at exactly 2 x 11.176 m/s, so the
    # second it crosses 24 m is the second it crosses 12 m (the counting rules are what is tested)
    fp = start_fleet(head_on_course(tmp_path / "head_on.course"), gcs.url, "--speed", "20", "--duration", "40",
                     "--truth", truth_path, "--quiet", "--airframe", "easystar", *extra)
    assert fp.wait(20) == 0
    truth = json.loads(truth_path.read_text())
    assert truth["duration_s"] == 40 and len(truth["positions"]) == 41
    # by hand: both start heading north (the autopilot's default) and turn at 22.5 deg/s onto
    # the parallel toward each other, a quarter circle of R = 11.176 / 0.3927 = 28.5 m each, so
    # at t = 4 s they are 200 - 2 R = 143.1 m apart and close at 2 x 11.176 m/s: 31.3 m at
    # 9 s, 9.0 m at 10 s (a collision), 13.4 m at 11 s after passing, 35.7 m at 12 s. Two
    # conflict-seconds and one collision; with deletion, both die at 10 s: one of each. The
    # nearest threshold is 1.4 m away, more than the 4 Hz flight step's 0.6 m off the circle.
    assert (truth["conflicts"], truth["collisions"]) == ((1, 1) if delete else (2, 1)), truth["encounters"]
    hits = [e for e in truth["encounters"] if e["collision"]]
    assert all(e["dist"] < 12 for e in hits) and {hits[0]["a"], hits[0]["b"]} == {0, 1}
    alive = [p["alive"] for p in truth["per_plane"]]
    if delete:
        assert alive == [False, False] and len(hits) == 1          # deleted at the first one
        assert truth["positions"][-1]["lat"] == [None, None]
    else:
        assert alive == [True, True]                               # recorded, not enacted
        assert truth["positions"][-1]["lat"][0] is not None
