"""The fake autopilot and its mission server, driven by pymavlink messages: no sockets, no clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.avoid.params import PAPER
from simlink.fake.autopilot import PX4, STEP_MS, Autopilot, Mode, Packer, px4_custom_mode
from simlink.fake.mission_server import REQUEST_RETRY_S, UPLOAD_TIMEOUT_S, Item

GCS_SYS, GCS_COMP = 255, 190
START = (32.600000, -85.490000, 400.0)


def gcs(msg, sysid=GCS_SYS, compid=GCS_COMP):
    """A message as it arrives from the GCS: packed and parsed, so the source ids are real."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def waypoints_east(n=3, spacing=200.0):
    lat, lon = geo.destination(START[0], START[1], np.full(n, 90.0), spacing * np.arange(1, n + 1))
    return np.column_stack([lat, lon, np.full(n, 400.0)])


def make(**kw):
    kw.setdefault("boot_ms", 50_000)
    kw.setdefault("rate_hz", 4.0)                      # what a ground station asks (test_default_stream_rates)
    return Autopilot(1, START, kw.pop("waypoints", waypoints_east()), 100.0, **kw)


def of_type(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


def only(msgs, kind):
    found = of_type(msgs, kind)
    assert len(found) == 1, [m.get_type() for m in msgs]
    return found[0]


def run(ap, t0, t1, dt=0.1):
    out = []
    for k in range(int(round((t1 - t0) / dt))):
        out += ap.tick(t0 + (k + 1) * dt)
    return out


def command_long(command, *params, target=1):
    p = list(params) + [0.0] * (7 - len(params))
    return gcs(mavlink.MAVLink_command_long_message(target, 1, command, 0, *p))


def set_mode_msg(custom, base=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, target=1):
    return gcs(mavlink.MAVLink_set_mode_message(target, base, custom))


def guided_item(lat, lon, current=2, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    return gcs(mavlink.MAVLink_mission_item_int_message(1, 1, 0, frame, mavlink.MAV_CMD_NAV_WAYPOINT, current, 1,
                                                        0, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), 400, 0))


def distance_to(ap, lat, lon):
    return float(geo.distance(ap.lat, ap.lon, lat, lon))


# --- identity and telemetry ---------------------------------------------------------------

def test_heartbeat_identity_and_arduplane_base_mode():
    ap = make()
    hb = only(ap.tick(100.0), "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 10)
    F = mavlink
    # GCS_MAVLINK_Plane::base_mode with STICK_MIXING at its default, armed: never AUTO_ENABLED
    assert hb.base_mode == (F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | F.MAV_MODE_FLAG_GUIDED_ENABLED
                            | F.MAV_MODE_FLAG_STABILIZE_ENABLED | F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                            | F.MAV_MODE_FLAG_SAFETY_ARMED)
    assert not hb.base_mode & F.MAV_MODE_FLAG_AUTO_ENABLED
    ap.handle(set_mode_msg(0), 100.5)
    hb = only(ap.tick(101.0), "HEARTBEAT")
    assert hb.custom_mode == 0 and not hb.base_mode & F.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.base_mode & F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def test_global_position_int_units_and_own_clock():
    ap = make(heading=90.0)
    gpi = only(ap.tick(100.0), "GLOBAL_POSITION_INT")
    assert gpi.time_boot_ms == 50_000                       # the aircraft's clock, not the caller's
    assert gpi.lat == round(START[0] * 1e7) and gpi.lon == round(START[1] * 1e7)
    assert gpi.relative_alt == 400_000 and gpi.alt == (200 + 400) * 1000
    assert (gpi.vx, gpi.vy, gpi.hdg) == (0, 1118, 9000)     # cm/s north, east; cdeg
    later = of_type(ap.tick(102.5), "GLOBAL_POSITION_INT")[-1]
    assert later.time_boot_ms == 52_500
    assert math.hypot(later.vx, later.vy) == pytest.approx(PAPER.d_onesec * 100, abs=1)
    assert later.lat / 1e7 == pytest.approx(ap.lat, abs=1e-7)


def test_telemetry_rates():
    ap = make(rate_hz=4.0)
    out = ap.tick(100.0) + run(ap, 100.0, 110.0)
    assert len(of_type(out, "GLOBAL_POSITION_INT")) == 41    # t = 0, 0.25, ..., 10.0
    assert len(of_type(out, "ATTITUDE")) == 41
    assert len(of_type(out, "HEARTBEAT")) == 11
    assert len(of_type(out, "SYS_STATUS")) == 11
    ts = [m.time_boot_ms for m in of_type(out, "GLOBAL_POSITION_INT")]
    assert np.all(np.diff(ts) == 250)


def test_default_stream_rates_follow_the_personality_until_asked():
    # ArduPlane: GCS_MAVLink_Parameters.cpp, every SRn_ rate 1 Hz (SRn_POSITION: GLOBAL_POSITION_INT)
    counts = {}
    for name, kw in (("arduplane", dict(rate_hz=None)), ("px4", dict(rate_hz=None, personality=PX4)),
                     ("explicit", dict(rate_hz=4.0))):
        ap = make(**kw)
        out = ap.tick(100.0) + run(ap, 100.0, 110.0)
        counts[name] = (len(of_type(out, "GLOBAL_POSITION_INT")), len(of_type(out, "ATTITUDE")),
                        len(of_type(out, "SYS_STATUS")))
    assert counts == {"arduplane": (11, 11, 11), "px4": (41, 41, 11), "explicit": (41, 41, 11)}
    ap = make(rate_hz=None)
    ap.handle(command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 250_000), 100.0)
    assert len(of_type(run(ap, 100.0, 110.0), "GLOBAL_POSITION_INT")) == 40
    ap.handle(command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0), 110.0)
    assert len(of_type(run(ap, 110.0, 120.0), "GLOBAL_POSITION_INT")) == 10   # 0: back to the default


def test_telemetry_does_not_depend_on_how_often_the_caller_ticks():
    a, b, c = make(), make(), make()
    fa = of_type(a.tick(100.0) + run(a, 100.0, 130.0, dt=0.01), "GLOBAL_POSITION_INT")
    # a caller that sleeps until each aircraft's own deadline (as the fleet does) sees the same
    out, t = b.tick(100.0), 100.0
    while t < 130.0:
        t = b.next_deadline()
        out += b.tick(t)
    fb = of_type(out, "GLOBAL_POSITION_INT")
    key = [(m.time_boot_ms, m.lat, m.lon) for m in fa]
    assert [(m.time_boot_ms, m.lat, m.lon) for m in fb][:len(key)] == key
    # a caller that falls behind gets the latest report, not a burst, and the same path
    fc = of_type(c.tick(100.0) + run(c, 100.0, 130.0, dt=0.7) + c.tick(130.0), "GLOBAL_POSITION_INT")
    assert set((m.time_boot_ms, m.lat, m.lon) for m in fc) <= set(key)
    assert c.stats["skipped_telemetry"] > 0


def test_flight_is_the_easystar_model():
    ap = make(waypoints=waypoints_east(1, 2000.0))
    heads, pos = [], []
    for k in range(21):
        ap.tick(100.0 + k)
        heads.append(ap.heading)
        pos.append((ap.lat, ap.lon))
    turns = np.abs(geo.wrap180(np.diff(heads)))
    assert turns.max() <= PAPER.dtheta_max + 1e-6           # 22.5 deg a second at most
    assert turns[0] == pytest.approx(PAPER.dtheta_max)      # north to east: a maximum-rate turn
    assert heads[-1] == pytest.approx(90.0, abs=1.0)
    step = geo.distance(pos[-2][0], pos[-2][1], pos[-1][0], pos[-1][1])
    assert float(step) == pytest.approx(PAPER.d_onesec, rel=1e-6)


def test_timesync_reply_uses_the_aircraft_clock():
    ap = make()
    ap.tick(100.0)
    reply = only(ap.handle(gcs(mavlink.MAVLink_timesync_message(0, 123456789)), 101.5), "TIMESYNC")
    assert reply.ts1 == 123456789
    assert reply.tc1 == (50_000 + 1_500) * 1_000_000
    assert of_type(ap.handle(gcs(mavlink.MAVLink_timesync_message(5, 6)), 101.6), "TIMESYNC") == []


def test_timesync_reply_copies_any_ts1_back_to_everyone_as_arduplane_does():
    """GCS_MAVLINK::handle_timesync: rsync.ts1 = tsync.ts1, sent on the channel with no target
    (ArduPlane 4.7's TIMESYNC has only tc1 and ts1): a service's beacon in ts1 comes back whole,
    to whoever shares the channel (behind MAVProxy: every --out)."""
    from groundstation.mav.peers import Beacon, Role
    ap = make()
    ts1 = Beacon.at(0xABCD, Role.ACTIVE, 12.25).ts1()
    reply = only(ap.handle(gcs(mavlink.MAVLink_timesync_message(0, ts1)), 101.5), "TIMESYNC")
    assert reply.ts1 == ts1 and Beacon.decode(reply.ts1) == Beacon.at(0xABCD, Role.ACTIVE, 12.25)
    assert reply.fieldnames == ["tc1", "ts1"]                  # no target_system: for the whole channel


# --- commands, modes, addressing ----------------------------------------------------------

def test_every_command_is_acknowledged_unsupported_ones_so():
    ap = make()
    ap.tick(100.0)
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_DIGICAM_CONTROL), 100.1), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_DO_DIGICAM_CONTROL, mavlink.MAV_RESULT_UNSUPPORTED)
    assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    cmd_int = gcs(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0,
                                                      0, 0, 0, 0, 0, 0, 0))
    ack = only(ap.handle(cmd_int, 100.2), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert ap.stats["unsupported"] == 2


def test_messages_for_another_system_are_ignored_and_counted():
    ap = make()
    ap.tick(100.0)
    assert of_type(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 15, target=7), 100.1), "COMMAND_ACK") == []
    assert of_type(ap.handle(set_mode_msg(15, target=9), 100.2), "COMMAND_ACK") == []
    assert ap.mode == Mode.AUTO and ap.stats["ignored"] == 2
    # another component of our own system is not us either
    other_comp = gcs(mavlink.MAVLink_command_long_message(1, 154, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0))
    assert of_type(ap.handle(other_comp, 100.3), "COMMAND_ACK") == []
    assert ap.stats["ignored"] == 3
    # broadcast (target 0) is for everyone
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 15, target=0), 100.4), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ap.mode == Mode.GUIDED


def test_set_mode_and_do_set_mode_are_acknowledged_as_arduplane_does():
    ap = make()
    ap.tick(100.0)
    ack = only(ap.handle(set_mode_msg(15), 100.1), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    assert only(ap.tick(101.0), "HEARTBEAT").custom_mode == 15
    assert only(ap.handle(set_mode_msg(99), 101.1), "COMMAND_ACK").result == mavlink.MAV_RESULT_FAILED
    assert only(ap.handle(set_mode_msg(10, base=0), 101.2), "COMMAND_ACK").result == mavlink.MAV_RESULT_DENIED
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 12), 101.3), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    assert ap.mode == Mode.LOITER
    assert only(ap.handle(command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), 101.4), "COMMAND_ACK").result == 0
    assert ap.mode == Mode.RTL
    assert only(ap.handle(command_long(mavlink.MAV_CMD_MISSION_START), 101.5), "COMMAND_ACK").result == 0
    assert ap.mode == Mode.AUTO


def test_home_position_and_autopilot_version_on_request():
    ap = make()
    ap.tick(100.0)
    out = ap.handle(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION), 100.1)
    assert only(out, "COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
    home = only(out, "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (round(START[0] * 1e7), round(START[1] * 1e7), 200_000)
    out = ap.handle(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 100.2)
    ver = only(out, "AUTOPILOT_VERSION")
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    out = ap.handle(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS), 100.3)
    assert only(out, "COMMAND_ACK").result == mavlink.MAV_RESULT_FAILED


def test_set_message_interval_changes_the_position_rate():
    ap = make()
    ap.tick(100.0)
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                      mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000), 100.0), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert len(of_type(run(ap, 100.0, 102.0), "GLOBAL_POSITION_INT")) == 20


# --- mission protocol -----------------------------------------------------------------------

def upload(ap, items, now, sysid=GCS_SYS):
    """Drive an upload to the end the way a well-behaved GCS does; returns the final MISSION_ACK."""
    out = ap.handle(gcs(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0), sysid=sysid), now)
    for _ in range(len(items) + 1):
        req = of_type(out, "MISSION_REQUEST")
        acks = of_type(out, "MISSION_ACK")
        if acks:
            return acks[-1]
        assert len(req) == 1
        it = items[req[0].seq]
        out = ap.handle(gcs(it.to_int_msg(1, 1), sysid=sysid), now)
    raise AssertionError("upload did not finish")


def download(ap, now):
    count = only(ap.handle(gcs(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), now), "MISSION_COUNT").count
    items = []
    for seq in range(count):
        msg = only(ap.handle(gcs(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0)), now), "MISSION_ITEM_INT")
        assert msg.seq == seq and (msg.target_system, msg.target_component) == (GCS_SYS, GCS_COMP)
        items.append(Item.from_msg(msg))
    ap.handle(gcs(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0)), now)
    return items


def test_the_course_mission_is_there_at_start_with_home_at_zero():
    wps = waypoints_east(3)
    ap = make(waypoints=wps)
    assert only(ap.tick(100.0), "MISSION_CURRENT").seq == 1
    items = download(ap, 100.0)
    assert len(items) == 4
    assert (items[0].frame, items[0].lat, items[0].lon) == (mavlink.MAV_FRAME_GLOBAL, START[0], START[1])
    for item, (lat, lon, alt) in zip(items[1:], wps):
        assert item.command == mavlink.MAV_CMD_NAV_WAYPOINT
        assert (item.lat, item.lon, item.z) == pytest.approx((lat, lon, alt), abs=1e-7)


def test_upload_then_download_comes_back_equal():
    ap = make()
    ap.tick(100.0)
    new = [Item.waypoint(i, 32.601 + i * 1e-3, -85.489 - i * 1e-3, 300.0 + i) for i in range(6)]
    new[3] = Item(3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 0, 11.0, -1, 0, 0, 0, 0)
    assert upload(ap, new, 100.5).type == mavlink.MAV_MISSION_ACCEPTED
    assert download(ap, 101.0) == new
    assert ap.mission.uploads == 1


def test_out_of_sequence_item_gets_invalid_sequence_and_the_upload_carries_on():
    ap = make()
    ap.tick(100.0)
    items = [Item.waypoint(i, 32.601, -85.489 - i * 1e-3, 300.0) for i in range(3)]
    out = ap.handle(gcs(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 100.1)
    assert only(out, "MISSION_REQUEST").seq == 0
    assert only(ap.handle(gcs(items[1].to_int_msg(1, 1)), 100.2), "MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert only(ap.handle(gcs(items[0].to_int_msg(1, 1)), 100.3), "MISSION_REQUEST").seq == 1
    # a repeat of an item already stored is out of sequence too
    assert only(ap.handle(gcs(items[0].to_int_msg(1, 1)), 100.4), "MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    ap.handle(gcs(items[1].to_int_msg(1, 1)), 100.5)
    assert only(ap.handle(gcs(items[2].to_int_msg(1, 1)), 100.6), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED


def test_item_without_an_upload_and_guided_item_outside_guided_get_mission_error():
    ap = make()
    ap.tick(100.0)
    stray = Item.waypoint(0, 32.601, -85.489, 300.0).to_int_msg(1, 1)
    assert only(ap.handle(gcs(stray), 100.1), "MISSION_ACK").type == mavlink.MAV_MISSION_ERROR
    assert only(ap.handle(guided_item(32.601, -85.489), 100.2), "MISSION_ACK").type == mavlink.MAV_MISSION_ERROR
    assert ap.mode == Mode.AUTO and ap.stats["guided_targets"] == 0
    ap.handle(set_mode_msg(15), 100.3)
    assert only(ap.handle(guided_item(32.601, -85.489), 100.4), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert only(ap.handle(guided_item(95.0, -85.489), 100.5), "MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_PARAM5_X


def test_upload_retries_and_times_out():
    ap = make()
    ap.tick(100.0)
    ap.handle(gcs(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 100.0)
    assert only(ap.tick(100.0 + REQUEST_RETRY_S + 0.1), "MISSION_REQUEST").seq == 0   # asked again
    out = []
    t = 100.0 + REQUEST_RETRY_S + 0.1
    while t < 100.0 + UPLOAD_TIMEOUT_S + 0.2:
        t += 0.1
        out += ap.tick(t)
    assert only(out, "MISSION_ACK").type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert 5 <= len(of_type(out, "MISSION_REQUEST")) <= 8
    assert len(download(ap, t)) == 4                     # the old mission is untouched


def test_transfer_conflicts_and_limits():
    ap = make()
    ap.tick(100.0)
    ap.handle(gcs(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 100.0)
    other = gcs(mavlink.MAVLink_mission_count_message(1, 1, 2, 0), sysid=254)
    assert only(ap.handle(other, 100.1), "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    item = Item.waypoint(0, 32.601, -85.489, 300.0).to_int_msg(1, 1)
    assert only(ap.handle(gcs(item, sysid=254), 100.2), "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    lst = gcs(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert only(ap.handle(lst, 100.3), "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    big = gcs(mavlink.MAVLink_mission_count_message(1, 1, 5000, 0))
    assert only(ap.handle(big, 100.4), "MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE
    beyond = gcs(mavlink.MAVLink_mission_request_int_message(1, 1, 99, 0))
    assert only(ap.handle(beyond, 100.5), "MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    # the fence is a transfer of its own (MissionItemProtocol_Fence: simlink.fake.fence), not
    # blocked by the mission's upload; rally points are not modelled
    fence = gcs(mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_FENCE))
    count = only(ap.handle(fence, 100.6), "MISSION_COUNT")
    assert count.count == 0 and count.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
    rally = gcs(mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_RALLY))
    assert only(ap.handle(rally, 100.7), "MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED


def test_clear_all_is_refused_while_the_mission_runs():
    ap = make()
    ap.tick(100.0)
    clear = gcs(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert only(ap.handle(clear, 100.1), "MISSION_ACK").type == mavlink.MAV_MISSION_ERROR   # AP_Mission::clear
    ap.handle(set_mode_msg(12), 100.2)
    assert only(ap.handle(clear, 100.3), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert len(download(ap, 100.4)) == 1                 # home stays at item 0


def test_mission_set_current():
    ap = make()
    ap.tick(100.0)
    cur = only(ap.handle(gcs(mavlink.MAVLink_mission_set_current_message(1, 1, 3)), 100.1), "MISSION_CURRENT")
    assert cur.seq == 3 and cur.total == 3 and cur.mission_state == mavlink.MISSION_STATE_ACTIVE
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2), 100.2), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ap.current_seq == 2
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 40), 100.3), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_FAILED and ap.current_seq == 2


@pytest.mark.parametrize("seq", [4, 5, 40, 65535])
def test_mission_set_current_past_the_end_is_refused_without_an_echo(seq):
    # home and three waypoints: items 0..3. GCS_MAVLINK::handle_mission_set_current sends
    # MISSION_CURRENT only when AP_Mission::set_current_cmd succeeds, and that refuses an index
    # >= num_commands; a GCS takes an echo of any seq for success, so none may come back
    ap = make()
    ap.tick(100.0)
    assert len(ap.mission.items) == 4
    out = ap.handle(gcs(mavlink.MAVLink_mission_set_current_message(1, 1, seq)), 100.1)
    assert of_type(out, "MISSION_CURRENT") == [], out
    assert ap.current_seq == 1
    # the last item is in the mission: accepted and echoed exactly
    cur = only(ap.handle(gcs(mavlink.MAVLink_mission_set_current_message(1, 1, 3)), 100.2), "MISSION_CURRENT")
    assert cur.seq == 3 and ap.current_seq == 3


# --- flight behaviour -------------------------------------------------------------------------

def test_auto_reaches_waypoints_in_order_then_returns_home():
    wps = waypoints_east(2, 150.0)
    ap = make(waypoints=wps)
    out = ap.tick(100.0) + run(ap, 100.0, 160.0)
    reached = [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")]
    assert reached == [1, 2]
    assert ap.truth_reached == 2
    assert [m.seq for m in of_type(out, "MISSION_CURRENT")][:2] == [1, 1]
    assert any(b"Mission complete" in m.text.encode() for m in of_type(out, "STATUSTEXT"))
    assert ap.mode == Mode.RTL                           # Plane::exit_mission_callback
    run(ap, 160.0, 260.0)
    assert 15.0 < distance_to(ap, START[0], START[1]) < 45.0   # circling home


def test_guided_target_is_followed_then_loitered_at_the_turn_radius():
    ap = make()
    ap.tick(100.0)
    ap.handle(set_mode_msg(15), 100.0)
    lat, lon = (float(v) for v in geo.destination(START[0], START[1], 225.0, 300.0))
    assert only(ap.handle(guided_item(lat, lon), 100.0), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    d = []
    for k in range(1, 121):
        ap.tick(100.0 + k)
        d.append(distance_to(ap, lat, lon))
    assert d[0] > d[10] > d[20] > 100                    # flying to it
    circling = np.array(d[60:])
    assert circling.min() > 0.8 * PAPER.r_turn and circling.max() < 1.3 * PAPER.r_turn
    assert ap.mode == Mode.GUIDED and ap.truth_reached == 0


def test_reposition_enters_guided_only_with_the_change_mode_flag():
    ap = make()
    ap.tick(100.0)
    lat, lon = 32.598, -85.492

    def reposition(flags):
        return gcs(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                       mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, 0,
                                                       int(lat * 1e7), int(lon * 1e7), 400))
    assert only(ap.handle(reposition(0), 100.1), "COMMAND_ACK").result == mavlink.MAV_RESULT_FAILED
    assert ap.mode == Mode.AUTO
    ack = only(ap.handle(reposition(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 100.2), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.command == mavlink.MAV_CMD_DO_REPOSITION
    assert ap.mode == Mode.GUIDED and (ap.target.lat, ap.target.lon) == pytest.approx((lat, lon))
    run(ap, 100.2, 200.0)
    assert distance_to(ap, lat, lon) < 1.3 * PAPER.r_turn


def position_target(lat, lon, mask=None, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, alt=400):
    if mask is None:
        mask = 0b110111111000                            # position only
    return gcs(mavlink.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, mask, int(lat * 1e7),
                                                                      int(lon * 1e7), alt, 0, 0, 0, 0, 0, 0, 0, 0))


def test_arduplane_position_target_sets_only_the_altitude_and_only_in_guided():
    # GCS_MAVLINK_Plane::handle_set_position_target_global_int (4.7): lat/lon never used
    ap = make()
    ap.tick(100.0)
    lat, lon = 32.603, -85.487
    ap.handle(position_target(lat, lon, alt=150), 100.1)
    assert ap.target is None and ap.guided_alt_rel is None and ap.stats["rejected_setpoints"] == 1   # AUTO
    ap.handle(set_mode_msg(15), 100.2)
    entered = (ap.target.lat, ap.target.lon)
    ap.handle(position_target(lat, lon, alt=150), 100.4)
    assert (ap.target.lat, ap.target.lon) == entered and ap.stats["guided_targets"] == 0
    assert ap.guided_alt_rel == pytest.approx(150.0)
    ap.handle(position_target(lat, lon, alt=700, frame=mavlink.MAV_FRAME_GLOBAL_INT), 100.5)
    assert ap.guided_alt_rel == pytest.approx(700.0 - 200.0)                 # AMSL, home at 200 m
    ap.handle(position_target(lat, lon, alt=90, mask=0b110111111100), 100.6)   # Z ignored: nothing
    assert ap.guided_alt_rel == pytest.approx(500.0)
    ap.handle(position_target(lat, lon, alt=90, mask=0b110111000000), 100.7)   # with velocities too: taken
    assert ap.guided_alt_rel == pytest.approx(90.0)
    out = ap.handle(position_target(lat, lon, alt=50, frame=mavlink.MAV_FRAME_LOCAL_NED), 100.8)
    assert "Invalid coord frame" in only(out, "STATUSTEXT").text and ap.guided_alt_rel == pytest.approx(90.0)
    run(ap, 100.8, 160.0)
    assert distance_to(ap, *entered) < 2 * PAPER.r_turn                     # still circling where it was


def test_px4_offboard_flies_to_the_position_target():
    ap = make(personality=PX4)
    ap.tick(100.0)
    lat, lon = 32.603, -85.487
    ap.handle(position_target(lat, lon, mask=0b110111000111), 100.1)         # velocity: not a setpoint
    assert ap.stats["rejected_setpoints"] == 1
    ap.handle(position_target(lat, lon), 100.2)
    ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0), 100.3)
    t = 100.3
    while t < 160.0:
        t += 0.5
        ap.handle(position_target(lat, lon), t)
    assert distance_to(ap, lat, lon) < 1.5 * PAPER.r_turn


# --- px4 personality ----------------------------------------------------------------------------

def test_px4_personality_modes_offboard_and_no_guided_items():
    ap = make(personality=PX4)
    hb = only(ap.tick(100.0), "HEARTBEAT")
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == px4_custom_mode(4, 4) == (4 << 16) | (4 << 24)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    assert download(ap, 100.0)[0].seq == 0 and len(download(ap, 100.0)) == 3   # no home item
    assert only(ap.tick(100.0 + 1.0), "MISSION_CURRENT").seq == 0
    ack = only(ap.handle(set_mode_msg(px4_custom_mode(6), base=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 101.0),
               "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_FAILED       # no setpoint stream yet
    lat, lon = 32.603, -85.487
    ap.handle(position_target(lat, lon), 101.1)
    ack = only(ap.handle(command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0), 101.2), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ap.mode == Mode.OFFBOARD
    assert (ap.target.lat, ap.target.lon) == pytest.approx((lat, lon))
    assert of_type(ap.handle(guided_item(32.6, -85.49), 101.3), "MISSION_ACK") == []
    ap.handle(set_mode_msg(12), 101.4)                   # ArduPlane's LOITER is not a PX4 mode
    assert ap.mode == Mode.OFFBOARD


# --- bytes ------------------------------------------------------------------------------------------

def test_everything_sent_packs_as_mavlink2_from_our_ids():
    ap = make()
    out = ap.tick(100.0) + run(ap, 100.0, 103.0)
    out += ap.handle(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 103.0)
    out += ap.handle(command_long(mavlink.MAV_CMD_GET_HOME_POSITION), 103.0)
    packer, parser = Packer(1), mavlink.MAVLink(None)
    data = b"".join(packer.pack(m) for m in out)
    back = parser.parse_buffer(data)
    assert [m.get_type() for m in back] == [m.get_type() for m in out]
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in back)
    assert [m.get_seq() for m in back] == [k % 256 for k in range(len(back))]
    assert data[0] == 0xFD                               # MAVLink 2 start byte


def test_sub_step_is_at_least_ten_hertz():
    assert STEP_MS <= 100
