"""The fake ArduPlane's geofence (simlink.fake.fence): what ArduPlane does, checked message by
message, and the service's fence download against it."""

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.fence import FENCE, zones
from groundstation.mav.mission import MissionClient, MissionItem
from simlink.fake.autopilot import Mode

from test_autopilot import START, command_long, gcs, guided_item, make, of_type, only, run


def square(half_m: float):
    """A polygon inclusion fence ``half_m`` m each way round START, as MissionItems to upload."""
    pts = [geo.destination(START[0], START[1], b, half_m * math.sqrt(2)) for b in (45.0, 135.0, 225.0, 315.0)]
    return [MissionItem(seq=k, frame=mavlink.MAV_FRAME_GLOBAL, command=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                        current=False, autocontinue=True, params=(4.0, 0, 0, 0), x=int(float(la) * 1e7),
                        y=int(float(lo) * 1e7), alt=0.0) for k, (la, lo) in enumerate(pts)]


def transfer(ap, client, first, t=100.0):
    """Run a MissionClient against the fake until it is done."""
    out = first
    for _ in range(200):
        replies = []
        for m in out:
            replies += ap.handle(gcs(m), t)
        out = []
        for r in replies:
            out += client.on_message(mavlink.MAVLink(None).parse_buffer(r.pack(mavlink.MAVLink(None, srcSystem=1,
                                                                                           srcComponent=1)))[0], t)
        t += 0.05
        out += client.poll(t)
        if not client.busy:
            return t
    raise AssertionError("transfer did not finish")


def test_a_fence_uploads_and_downloads_as_its_own_mission_type_and_leaves_the_mission_alone():
    ap = make()
    ap.tick(100.0)
    up = MissionClient(1, 1, home_at_seq0=False, mission_type=FENCE)
    transfer(ap, up, up.start_upload(square(300.0), 100.0))
    assert up.done and len(ap.fence.server.items) == 4 and len(ap.mission.items) == 4     # home + 3 waypoints
    down = MissionClient(1, 1, home_at_seq0=False, mission_type=FENCE)
    transfer(ap, down, down.start_download(100.0))
    z = zones(down.mission.items)
    assert len(z["inclusion"]) == 1 and len(z["inclusion"][0]) == 4


def test_a_breach_of_an_enabled_fence_prints_and_flies_rtl_once():
    ap = make()
    ap.tick(100.0)
    ap.fence.server.items = [it for it in ap.fence.server.items]
    up = MissionClient(1, 1, home_at_seq0=False, mission_type=FENCE)
    transfer(ap, up, up.start_upload(square(300.0), 100.0))
    # disabled: flying out is no breach (Plane::fence_check returns early)
    out = run(ap, 100.0, 130.0)
    assert ap.mode == Mode.AUTO and not [m for m in of_type(out, "STATUSTEXT") if b"fence" in m.text.encode()
                                         if isinstance(m.text, str)]
    assert only(ap.handle(command_long(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1), 130.0), "COMMAND_ACK").result == 0
    out = run(ap, 130.0, 131.0)
    texts = [m.text for m in of_type(out, "STATUSTEXT")]
    assert "Polygon fence breached" in texts and ap.mode == Mode.RTL and ap.fence.breaches == 1
    run(ap, 131.0, 140.0)
    assert ap.fence.breaches == 1                      # in recovery: not triggered again


def test_a_reposition_outside_an_enabled_fence_is_denied_a_guided_item_is_not():
    ap = make()
    ap.tick(100.0)
    up = MissionClient(1, 1, home_at_seq0=False, mission_type=FENCE)
    transfer(ap, up, up.start_upload(square(2000.0), 100.0))
    ap.handle(command_long(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1), 100.0)
    far = geo.destination(START[0], START[1], 90.0, 3000.0)
    near = geo.destination(START[0], START[1], 90.0, 500.0)

    def reposition(lat, lon):
        return gcs(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                       mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                                                       mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                                                       int(float(lat) * 1e7), int(float(lon) * 1e7), 400))
    assert only(ap.handle(reposition(*far), 100.1), "COMMAND_ACK").result == mavlink.MAV_RESULT_DENIED
    assert only(ap.handle(reposition(*near), 100.2), "COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
    ack = only(ap.handle(guided_item(float(far[0]), float(far[1])), 100.3), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED             # handle_mission_item: not checked
