"""The envelope (groundstation.avoid.envelope), the fence as the aircraft reports it
(groundstation.mav.fence), and the plan keeping every target's leg inside."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.avoid.envelope import Envelope, inside_bearing
from groundstation.mav import fence
from groundstation.mav.mission import MissionItem

SQUARE = np.array([[-500.0, -500.0], [500.0, -500.0], [500.0, 500.0], [-500.0, 500.0]])


def test_inside_a_polygon_by_the_margin_and_outside_an_exclusion():
    env = Envelope(inclusion=[SQUARE], exclusion=[SQUARE / 10.0], margin=20.0)
    x = np.array([0.0, 100.0, 470.0, 490.0, 600.0, 40.0, 75.0])
    y = np.zeros_like(x)
    # the centre is in the exclusion (50 m square); 75 m clears it by 25; 490 m is 10 m from the edge
    assert env.inside(x, y).tolist() == [False, True, True, False, False, False, True]


def test_circles_and_the_altitude_band():
    env = Envelope(inclusion_circles=[(0.0, 0.0, 300.0)], exclusion_circles=[(100.0, 0.0, 30.0)], margin=5.0,
                   alt_min=20.0, alt_max=120.0)
    assert env.inside(np.array([0.0, 290.0, 296.0, 100.0, 136.0]), np.zeros(5)).tolist() == [True, True, False, False, True]
    assert env.clamp_alt(200.0) == 115.0 and env.clamp_alt(0.0) == 25.0 and env.clamp_alt(80.0) == 80.0


def test_a_leg_that_leaves_is_turned_to_the_nearest_that_stays():
    env = Envelope(inclusion=[SQUARE], margin=10.0)
    # 300 m east of the centre, heading east for 330 m: it would end 130 m outside
    assert not env.path_inside(np.array([300.0]), np.array([0.0]), np.array([90.0]), np.array([330.0]))[0]
    b = inside_bearing(env, 300.0, 0.0, 90.0, 330.0)
    assert b is not None and b != 90.0
    assert env.path_inside(np.array([300.0]), np.array([0.0]), np.array([b]), np.array([330.0]))[0]
    # the nearest: no bearing closer to east stays inside
    closer = [c for c in np.arange(0.0, 360.0, 15.0) if abs(geo.wrap180(c - 90.0)) < abs(geo.wrap180(b - 90.0))]
    assert not any(env.path_inside(np.array([300.0]), np.array([0.0]), np.array([c]), np.array([330.0]))[0] for c in closer)
    assert inside_bearing(env, 0.0, 0.0, 90.0, 100.0) == 90.0          # already inside: unchanged
    assert inside_bearing(env, 900.0, 0.0, 90.0, 100.0) is None        # outside already: nothing stays in


def item(seq, command, lat=0.0, lon=0.0, p1=0.0):
    return MissionItem(seq=seq, frame=mavlink.MAV_FRAME_GLOBAL, command=command, current=False, autocontinue=True,
                       params=(p1, 0.0, 0.0, 0.0), x=int(lat * 1e7), y=int(lon * 1e7), alt=0.0)


LAT0, LON0 = -35.36, 149.16


def corners(d_deg=0.005):
    return [(LAT0 - d_deg, LON0 - d_deg), (LAT0 - d_deg, LON0 + d_deg), (LAT0 + d_deg, LON0 + d_deg),
            (LAT0 + d_deg, LON0 - d_deg)]


def test_fence_items_become_zones_and_an_envelope():
    inc = [item(k, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, la, lo, 4) for k, (la, lo) in enumerate(corners())]
    exc = [item(4 + k, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, la, lo, 4)
           for k, (la, lo) in enumerate(corners(0.0005))]
    ring = [item(8, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, LAT0 + 0.003, LON0, 40.0),
            item(9, mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, LAT0, LON0)]
    z = fence.zones(inc + exc + ring)
    assert len(z["inclusion"]) == 1 and len(z["exclusion"]) == 1 and len(z["exclusion_circles"]) == 1
    assert z["return"] == pytest.approx((LAT0, LON0))
    frame = geo.LocalFrame(LAT0, LON0)
    # FENCE_ENABLE 0: the uploaded zones are kept, the parameters' circle and ceiling are not
    p = fence.FenceParams(enable=0, type=7, radius=300.0, alt_max=100.0, margin=10.0)
    env = fence.envelope(z, p, frame, home=(LAT0, LON0))
    assert env.horizontal and env.alt_max is None and not env.inclusion_circles and env.margin == 10.0
    x, y = frame.to_local(np.array([LAT0, LAT0 + 0.002, LAT0 + 0.003, LAT0 + 0.006]), np.full(4, LON0))
    assert env.inside(x, y).tolist() == [False, True, False, False]
    # enabled: the circle round home and the ceiling join
    env = fence.envelope(z, fence.FenceParams(enable=1, type=7, radius=300.0, alt_max=100.0), frame, (LAT0, LON0))
    assert env.alt_max == 100.0 and len(env.inclusion_circles) == 1
    # FENCE_TYPE without the polygon bit: the zones are not in force
    assert fence.envelope(z, fence.FenceParams(enable=0, type=1), frame, None) is None


def test_the_plan_keeps_a_steered_target_inside_the_fence():
    from groundstation.avoid import apf
    from groundstation.avoid.fleet import Fleet
    from groundstation.avoid.params import PAPER
    from groundstation.avoid.plan import Picture, Steer, plan
    frame = geo.LocalFrame(LAT0, LON0)
    # one aircraft 300 m east of the centre heading east, 11 m/s, 15 s ahead: 168 m, past the edge
    f = Fleet.make(np.array([300.0]), np.array([0.0]), np.array([90.0]), np.array([5000.0]), np.array([0.0]),
                   controlled=np.array([True]), speed=np.array([11.176]))
    lat, lon = frame.to_geo(f.x, f.y)
    pic = Picture(f, PAPER, np.atleast_1d(lat), np.atleast_1d(lon), np.array([11.176]), np.array([100.0]))
    d = apf.step(f, None, PAPER, "none")
    env = Envelope(inclusion=[SQUARE / 1.25], margin=10.0)           # 400 m half-width
    kw = dict(now=10.0, policy="steer", hold_s=3.0, lookahead_s=15.0, check_mission=False)
    _, free = plan(d, pic, np.array([True]), np.array([True]), np.array([0.0]), [1], [100.0], **kw)
    _, kept = plan(d, pic, np.array([True]), np.array([True]), np.array([0.0]), [1], [100.0], envelopes=[env], **kw)
    assert isinstance(free[0], Steer) and isinstance(kept[0], Steer)
    fx, fy = frame.to_local(np.array([free[0].lat]), np.array([free[0].lon]))
    kx, ky = frame.to_local(np.array([kept[0].lat]), np.array([kept[0].lon]))
    assert not env.inside(fx, fy)[0] and env.inside(kx, ky)[0]
    assert env.path_inside(f.x, f.y, np.array([geo.compass(kx[0] - 300.0, ky[0])]), np.hypot(kx - 300.0, ky))[0]


# --- in the core, against the fake ArduPlane's fence ---------------------------------------------
def fenced_head_on(serve_fence: bool, south_m: float = 20.0, exclusion: bool = False):
    """The head-on pair of test_station under a polygon inclusion fence whose southern edge is
    ``south_m`` south of their track: the tuned field turns each to its right, aircraft 1 (flying
    east) toward that edge. ``serve_fence`` False: the fakes do not answer the fence download,
    so the service steers by the APF alone. ``exclusion``: instead, an exclusion polygon (a
    no-fly zone inside the field) whose northern edge is ``south_m`` south of the track, 3 km
    wide and 400 m deep; the missions run clear of it."""
    from simlink.fake.mission_server import Item
    from test_station import LAT0 as LA, LON0 as LO, World, head_on
    from groundstation.shell.service import ServiceConfig
    a, b = head_on()
    s = geo.destination(LA, LO, 180.0, south_m)[0]
    n = geo.destination(LA, LO, 0.0, 2000.0)[0]
    w_, e_ = geo.destination(LA, LO, 270.0, 3000.0)[1], geo.destination(LA, LO, 90.0, 4000.0)[1]
    kind = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    if exclusion:
        kind = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        n, s = s, geo.destination(LA, LO, 180.0, south_m + 400.0)[0]
        w_, e_ = geo.destination(LA, LO, 270.0, 1000.0)[1], geo.destination(LA, LO, 90.0, 2000.0)[1]
    vertices = [(float(s), float(w_)), (float(s), float(e_)), (float(n), float(e_)), (float(n), float(w_))]
    for ap in (a, b):
        ap.fence.server.items = [Item(k, mavlink.MAV_FRAME_GLOBAL, kind, param1=4.0, x=int(la * 1e7), y=int(lo * 1e7))
                                 for k, (la, lo) in enumerate(vertices)]
        ap.fence.enabled_now = True
        ap.params["FENCE_MARGIN"] = 10.0
        if not serve_fence:
            ap.fence.server.mission_type = 99            # answers UNSUPPORTED: the service sees no fence
    w = World([a, b], ServiceConfig(connect=["sim"], download_missions=True))
    closest = []
    w.run(70.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    return w, a, b, min(closest)


def test_under_the_service_no_aircraft_leaves_its_fence_where_the_apf_alone_takes_one_out():
    w, a, b, closest = fenced_head_on(serve_fence=True)
    assert w.vehicle(1).envelope is not None and w.vehicle(1).envelope.horizontal
    assert a.fence.breaches == 0 and b.fence.breaches == 0, (a.fence.breaches, b.fence.breaches)
    assert w.gs.interventions >= 1 and closest > 24.0, closest
    # the decision log says where the fence's rules turned a target off the decision's bearing
    steered = [r for r in w.gs.book.recent if r["kind"] in ("intervention", "target-change")]
    assert any("sent on" in r["detail"] for r in steered), [r["detail"] for r in steered]
    w2, a2, b2, _ = fenced_head_on(serve_fence=False)
    assert w2.vehicle(1).envelope is None
    assert not any("sent on" in str(r.get("detail")) for r in w2.gs.book.recent)
    assert a2.fence.breaches + b2.fence.breaches >= 1          # the field alone took one out: RTL


def test_under_the_service_no_aircraft_enters_an_exclusion_zone_where_the_apf_alone_takes_one_in():
    """A no-fly zone inside the field, 20 m to the right of aircraft 1's track: the tuned field's
    head-on turn to the right takes it in (the fake breaches it: AC_PolyFence_loader::breached
    counts being inside an exclusion polygon); under the service's envelope its targets stay
    out, and the pair still passes apart."""
    w, a, b, closest = fenced_head_on(serve_fence=True, exclusion=True)
    w2, a2, b2, closest2 = fenced_head_on(serve_fence=False, exclusion=True)
    print(f"no-fly zone: under the service {a.fence.breaches + b.fence.breaches} entries, closest {closest:.1f} m; "
          f"APF alone {a2.fence.breaches + b2.fence.breaches} entries, closest {closest2:.1f} m")
    env = w.vehicle(1).envelope
    assert env is not None and len(env.exclusion) == 1 and not env.inclusion
    assert a.fence.breaches == 0 and b.fence.breaches == 0, (a.fence.breaches, b.fence.breaches)
    assert w.gs.interventions >= 1 and closest > 24.0, closest
    assert w2.vehicle(1).envelope is None
    assert a2.fence.breaches >= 1                              # the field alone flew it into the zone


def test_no_bearing_whose_flown_turn_leaves_the_fence_and_none_at_all_when_every_turn_does():
    """On ArduPlane SITL an aircraft heading for the fence's edge, taken with a target 18 m
    inside it, breached on its turn to the target. The check flies each candidate's turn
    (predict.toward_goals_turning): heading east 50 m from the margin line, every turn needs
    more room than that, and no target is given; 150 m from it, the nearest bearing that
    keeps the turn inside is."""
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # east edge at x = 500, kept from at 490
    assert inside_bearing(env, 440.0, 0.0, 0.0, 360.0) == 0.0                # the straight line: fine
    assert inside_bearing(env, 440.0, 0.0, 0.0, 360.0, flight=(90.0, 24.0, 0.0, PAPER)) is None
    b = inside_bearing(env, 340.0, 0.0, 60.0, 360.0, flight=(90.0, 24.0, 0.0, PAPER))
    assert b is not None and b != 60.0 and env.path_inside(340.0, 0.0, b, 360.0)


def test_near_the_edge_the_bearing_is_kept_and_its_target_brought_in():
    """In the 12-aircraft fenced launch (a 580 m box, targets 330 m ahead) the fence check
    turned more than half of all targets, by 45 deg at the median, away from the field's
    bearing. Aircraft flying east 250 m from the margin line: a 330 m target on their bearing
    leaves the fence; with ``dist_min`` the bearing is kept and the target brought in (to no
    less than dist_min), without it the bearing is turned."""
    from groundstation.avoid.envelope import inside_bearings
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # east edge at x = 500, kept from at 490
    args = ([env, env], [240.0, 0.0], [0.0, 0.0], [90.0, 90.0], [330.0, 330.0], [90.0, 90.0], [22.0, 22.0],
            [0.0, 0.0], PAPER, [240.0, 0.0], [0.0, 0.0])
    turned, full = inside_bearings(*args)
    assert turned[0] != 90.0 and full[0] == 330.0           # without: turned off the field's bearing
    kept, short = inside_bearings(*args, dist_min=[180.0, 180.0])
    assert kept[0] == 90.0 and 180.0 <= short[0] < 250.0      # with: the same bearing, nearer
    assert kept[1] == 90.0 and short[1] == 330.0              # room for the whole lookahead: unchanged
    # a target's own clearance beyond the margin: 250 m of room allows no 180 m target kept
    # 80 m clear, so the bearing is turned again
    clear, _ = inside_bearings(*args, dist_min=[180.0, 180.0], clearance=80.0)
    assert clear[0] != 90.0 and clear[1] == 90.0


def test_in_a_fence_no_target_is_sent_so_far_round_that_the_turns_way_is_a_near_thing():
    """A target nearly behind the aircraft is turned to either way (ArduPlane's L1 takes the
    shorter, and past 0.9 pi keeps its last turn: AP_L1_Control::_prevent_indecision); the
    check predicts one. In the middle of the box a reversal fits both ways, yet the bearing sent
    is one at most fence_ask_max off the heading, which the aircraft turns to the way predicted."""
    from groundstation.avoid.envelope import inside_bearings
    from groundstation.avoid.geo import wrap180
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=10.0)
    args = ([env], [0.0], [0.0], [180.0], [330.0], [0.0], [22.0], [0.0])
    anyway, _ = inside_bearings(*args, PAPER.replace(fence_ask_max=180.0), [0.0], [0.0])
    assert anyway[0] == 180.0
    sent, _ = inside_bearings(*args, PAPER, [0.0], [0.0])
    assert abs(wrap180(sent[0] - 0.0)) <= PAPER.fence_ask_max and sent[0] != 180.0


def test_a_reversal_too_far_round_is_sent_as_a_turn_the_way_it_was_predicted_not_straight_on():
    """On SITL a held aircraft heading 240 in its fence was asked, five decisions running, for
    its waypoint behind it (bearing 53: a right turn of 173). Too far round to send, it was
    given the inside bearing nearest the one it was flying (``prefer``), straight on, and flew
    into the aircraft the decision had turned it away from. Where the asked bearing's flight
    stays inside and only the turn is too far round, the bearing sent is on the asked side."""
    from groundstation.avoid.envelope import inside_bearings
    from groundstation.avoid.geo import wrap180
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=10.0)
    for asked, heading, side in ((53.0, 240.0, 1.0), (67.0, 240.0, -1.0)):
        sent, _ = inside_bearings([env], [0.0], [0.0], [asked], [330.0], [heading], [22.0], [0.0], PAPER,
                                  [0.0], [0.0], dist_min=[180.0], prefer=[heading + 3.0])
        turn = wrap180(sent[0] - heading)
        assert 90.0 <= turn * side <= PAPER.fence_ask_max, (asked, sent[0])


def test_where_the_fields_bearing_leaves_the_fence_the_one_being_flown_is_kept():
    """Near an edge the nearest inside bearing to a field bearing pointing at it lies on either
    side; asked afresh each decision the choice fell left and then right, and the aircraft flew
    on straight between the two into the fence. With ``prefer`` (the bearing of the target it
    is flying) the inside bearing nearest that one is taken; the field's own bearing, where it
    can be flown, still wins."""
    from groundstation.avoid.envelope import inside_bearings
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # east edge at x = 500, kept from at 490
    args = ([env], [400.0], [0.0], [90.0], [330.0], [90.0], [22.0], [0.0], PAPER, [400.0], [0.0])
    free, _ = inside_bearings(*args, dist_min=[180.0])
    north, _ = inside_bearings(*args, dist_min=[180.0], prefer=[20.0])
    south, _ = inside_bearings(*args, dist_min=[180.0], prefer=[160.0])
    assert 90.0 < free[0] < 180.0                          # unasked: the clockwise side first
    assert 0.0 < north[0] < 90.0 and 90.0 < south[0] < 180.0
    open_field, _ = inside_bearings([env], [-400.0], [0.0], [90.0], [330.0], [90.0], [22.0], [0.0], PAPER,
                                    [-400.0], [0.0], dist_min=[180.0], prefer=[20.0])
    assert open_field[0] == 90.0


def test_the_target_is_checked_where_it_is_placed_from_the_fix_not_the_prediction():
    """On SITL some targets lay up to 7.6 m outside the fence: the check measured the leg from
    where the aircraft was predicted to be, the target was placed from its fix."""
    from groundstation.avoid import apf
    from groundstation.avoid.fleet import Fleet
    from groundstation.avoid.params import PAPER
    from groundstation.avoid.plan import Picture, plan
    frame = geo.LocalFrame(LAT0, LON0)
    env = Envelope(inclusion=[SQUARE], margin=10.0)
    # predicted 40 m west of its fix (x 300 -> 260), flying north; the wanted bearing east, 200 m
    f = Fleet.make(np.array([260.0]), np.array([0.0]), np.array([0.0]), np.array([5000.0]), np.array([0.0]),
                   controlled=np.array([True]), speed=np.array([200.0 / 15.0]))
    lat, lon = frame.to_geo(np.array([300.0]), np.array([0.0]))
    pic = Picture(f, PAPER, np.atleast_1d(lat), np.atleast_1d(lon), np.array([200.0 / 15.0]), np.array([100.0]),
                  np.array([300.0]), np.array([0.0]))
    d = apf.step(f, None, PAPER, "none")
    d.bearing[:] = 90.0
    _, acts = plan(d, pic, np.array([True]), np.array([True]), np.array([0.0]), [1], [100.0], now=10.0, policy="steer",
                   hold_s=3.0, lookahead_s=15.0, check_mission=False, envelopes=[env])
    assert acts, "a bearing that stays inside exists (north)"
    tx, ty = frame.to_local(np.array([acts[0].lat]), np.array([acts[0].lon]))
    assert env.inside(tx, ty)[0], (tx, ty)



def test_an_aircraft_whose_own_mission_leaves_the_fence_is_reported_before_it_breaches(caplog):
    """One aircraft in AUTO flying east to a waypoint 400 m beyond the fence's eastern edge, which
    lies 500 m ahead: nobody threatens it, so the service never commands it, but it warns once,
    fence_predict_s ahead, and then reports the breach once."""
    import logging
    from simlink.fake.mission_server import Item
    from test_station import LAT0 as LA, LON0 as LO, World, wp
    from simlink.fake.autopilot import Autopilot
    from groundstation.shell.service import ServiceConfig
    a = Autopilot(1, (LA, LO, 100.0), [wp(900.0), wp(1500.0)], 0.0, heading=90.0)
    s, n = geo.destination(LA, LO, 180.0, 1000.0)[0], geo.destination(LA, LO, 0.0, 1000.0)[0]
    w_, e_ = geo.destination(LA, LO, 270.0, 1000.0)[1], geo.destination(LA, LO, 90.0, 500.0)[1]
    vertices = [(float(s), float(w_)), (float(s), float(e_)), (float(n), float(e_)), (float(n), float(w_))]
    a.fence.server.items = [Item(k, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                 param1=4.0, x=int(la * 1e7), y=int(lo * 1e7)) for k, (la, lo) in enumerate(vertices)]
    a.fence.enabled_now = True
    world = World([a], ServiceConfig(connect=["sim"], download_missions=True))
    with caplog.at_level(logging.WARNING, logger="groundstation"):
        world.run(60.0)
    warned = [r for r in caplog.records if "predicted to leave its fence" in r.getMessage()]
    breached = [r for r in caplog.records if "outside its fence" in r.getMessage()]
    assert len(warned) == 1 and len(breached) == 1, [r.getMessage() for r in caplog.records]
    assert warned[0].created <= breached[0].created
    assert world.gs.interventions == 0
    # warned with fence_predict_s (20 s) or less to go: "in N s", N at most 20
    secs = float(warned[0].getMessage().split(" in ")[1].split(" s")[0])
    assert 0 < secs <= 20.0


def test_the_snapshot_carries_each_fence_once_for_the_page():
    """Both aircraft of the fenced head-on carry the same polygon: the operator's page gets it once,
    in the core's local metres (the southern edge 20 m south of the track through the origin)."""
    w, a, b, _ = fenced_head_on(serve_fence=True)
    snap = w.gs.snapshot(w.now)
    assert len(snap["fences"]) == 1, snap["fences"]
    z = snap["fences"][0]
    assert z["kind"] == "inclusion" and len(z["points"]) == 4 and z["margin_m"] == 10.0
    ys = sorted(p[1] for p in z["points"])
    from test_station import LAT0 as LA, LON0 as LO
    frame_y0 = w.gs.frame.to_local(np.array([LA]), np.array([LO]))[1][0]
    assert abs(ys[0] - (frame_y0 - 20.0)) < 1.0 and abs(ys[-1] - (frame_y0 + 2000.0)) < 1.0, (ys, frame_y0)



# --- the envelope in the avoidance: walls in the field, infeasible manoeuvres in coordinated ----
def test_the_room_to_the_nearest_boundary_and_the_way_back_in():
    env = Envelope(inclusion=[SQUARE], exclusion=[SQUARE / 10.0], exclusion_circles=[(300.0, 300.0, 40.0)], margin=10.0)
    room, ux, uy = env.boundary(0.0, -400.0)          # 100 m north of the southern edge
    assert room == pytest.approx(90.0) and (ux, uy) == pytest.approx((0.0, 1.0))
    room, ux, uy = env.boundary(0.0, -520.0)          # 20 m outside it: negative, pointing in
    assert room == pytest.approx(-30.0) and (ux, uy) == pytest.approx((0.0, 1.0))
    room, ux, uy = env.boundary(-80.0, 0.0)           # 30 m west of the 50 m exclusion square
    assert room == pytest.approx(20.0) and (ux, uy) == pytest.approx((-1.0, 0.0))
    room, ux, uy = env.boundary(-40.0, 0.0)           # inside it: out the nearest side
    assert room == pytest.approx(-20.0) and (ux, uy) == pytest.approx((-1.0, 0.0))
    room, ux, uy = env.boundary(300.0, 240.0)         # 60 m south of the no-fly circle's centre
    assert room == pytest.approx(10.0) and (ux, uy) == pytest.approx((0.0, -1.0))
    assert Envelope().boundary(0.0, 0.0) == (np.inf, 0.0, 0.0)


def walled_head_on(with_envelope: bool, gap: float = 80.0, south: float = -30.0):
    """A at the origin flying east, B ``gap`` m east flying west, and C far west heading
    south-south-east for the fence's southern edge, ``south`` m (y) from A's track, clear of
    everyone; FENCE_MARGIN 5 m."""
    from groundstation.avoid.fleet import Fleet
    box = np.array([[-3000.0, south], [3000.0, south], [3000.0, 3000.0], [-3000.0, 3000.0]])
    env = Envelope(inclusion=[box], margin=5.0) if with_envelope else None
    return Fleet.make(np.array([0.0, gap, -1500.0]), np.array([0.0, 0.0, south + 40.0]), np.array([90.0, 270.0, 150.0]),
                      np.array([5000.0, -5000.0, -1000.0]), np.array([0.0, 0.0, -2000.0]),
                      speed=np.full(3, 11.176), envelopes=[env] * 3)


def test_a_fence_edge_cancels_the_push_into_it_so_the_pinned_aircraft_stands_on():
    """Head-on, the tuned field turns each aircraft to its right: A (east-bound) toward the
    fence edge 25 m of room away. With the wall the push into the edge is cancelled: A holds
    its course and B, clear of the edge, still gives way. C, whom nothing repels, is not
    touched by the wall, however close it flies to it."""
    from groundstation.avoid import policy
    from groundstation.avoid.params import Params
    p = Params()
    free = policy.step(walled_head_on(False), None, p, "tuned")
    walled = policy.step(walled_head_on(True), None, p, "tuned")
    assert free.bearing[0] == pytest.approx(112.5) and walled.bearing[0] == pytest.approx(90.0)
    assert free.bearing[1] == walled.bearing[1] == pytest.approx(292.5)
    assert not walled.repelled[2] and walled.bearing[2] == free.bearing[2]
    # beyond wall_reach_s of flight the edge is not felt
    far = policy.step(walled_head_on(True, south=-80.0), None, p, "tuned")
    assert far.bearing[0] == pytest.approx(112.5)


def test_coordinated_plans_no_manoeuvre_whose_flight_leaves_the_envelope():
    """The same head-on pair under coordinated: with no envelope its plan sends B south for 5 s,
    out through the edge; with the envelope every chosen manoeuvre, flown over the horizon,
    stays inside it (FENCE_MARGIN included)."""
    from groundstation.avoid import coordinated, policy
    from groundstation.avoid.params import Params
    p = Params()
    fenced = walled_head_on(True)
    for with_envelope, stays in ((False, False), (True, True)):
        st = policy.step(walled_head_on(with_envelope), None, p, "coordinated").state()
        x, y, _, _ = coordinated.rollout(fenced, st.target[:, None], st.hold[:, None], p)
        inside = [bool(fenced.envelopes[k].inside(x[k], y[k]).all()) for k in range(2)]
        assert all(inside) is stays, (with_envelope, st.target, st.hold, inside)


def test_on_the_converging_launch_only_the_aircraft_that_breach_are_warned_and_each_before(caplog):
    """tests/launch_fake.py's launch, 6 aircraft for 60 s with no avoidance (the service only
    watches): two aircraft leave the fence on their own (sysid 1 on its takeoff heading, 5 on a
    turn near the edge). Each is warned before its breach, and no other aircraft is: the
    prediction ends where an aircraft reaches its waypoint (params.py fence_predict_arrive_s),
    where its autopilot turns for the next leg; flown on past the waypoint it warned 5 aircraft,
    16 times."""
    import logging
    import launch_fake
    from shared_data import au2011_or_skip
    au2011_or_skip()
    with caplog.at_level(logging.WARNING, logger="groundstation"):
        r = launch_fake.run(planes=6, seconds=60.0, service=False)
    warned = {int(m.split(":")[0].split()[1]) for m in (x.getMessage() for x in caplog.records) if "predicted to leave" in m}
    breached = {a["sysid"] for a in r["aircraft"] if a["fence_breaches"]}
    assert breached and warned == breached, (warned, breached)
    first = {}
    for x in caplog.records:
        m = x.getMessage()
        sysid = int(m.split(":")[0].split()[1]) if m.startswith("sysid") else None
        if sysid is not None and ("predicted to leave" in m or "outside its fence" in m):
            first.setdefault((sysid, "outside" in m), x.created)
    assert all(first[(s, False)] <= first[(s, True)] for s in breached), first


def test_on_a_slow_link_the_fence_is_known_before_a_long_mission_has_arrived():
    """A mission comes an item a round trip: on a 300 ms link (each way) fifty items took half a
    minute, and the fence, fetched after it, came later still: the fake launch flew its first
    30 s with no fence known, and targets were placed outside it. The fence now comes first."""
    from simlink.fake.autopilot import Autopilot
    from simlink.fake.mission_server import Item
    from simlink.world.impair import Impairment
    from test_station import LAT0 as LA, LON0 as LO, World
    from groundstation.shell.service import ServiceConfig
    wps = [geo.destination(LA, LO, 90.0, 100.0 * (k + 1)) for k in range(60)]
    ap = Autopilot(1, (LA, LO, 100.0), [(float(a), float(b), 100.0) for a, b in wps], 0.0, heading=90.0)
    corners = [geo.destination(LA, LO, brg, 9000.0) for brg in (45.0, 135.0, 225.0, 315.0)]
    ap.fence.server.items = [Item(k, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                  param1=4.0, x=int(float(la) * 1e7), y=int(float(lo) * 1e7))
                             for k, (la, lo) in enumerate(corners)]
    w = World([ap], ServiceConfig(connect=["sim"], download_missions=True), impairment=Impairment(latency_ms=300.0))
    w.run(10.0)
    v = w.vehicle(1)
    assert v.mission.busy or v.place.items is None or v.place.partial      # the mission still coming
    assert v.envelope is not None and v.envelope.horizontal                 # the fence already known


def test_the_bearing_being_flown_is_the_one_from_the_fix_to_the_held_aircrafts_target():
    """What ``inside_bearings`` is asked to keep to (``prefer``): for a held aircraft, the bearing
    from its fix to the target it was last sent; none for one not held."""
    from types import SimpleNamespace as NS
    from groundstation.core.acting import Acting
    from groundstation.mav.commands import Target
    from test_station import LAT0 as LA, LON0 as LO
    tlat, tlon = geo.destination(LA, LO, 30.0, 200.0)
    v = NS(guided=NS(want_target=Target(float(tlat), float(tlon), 100.0)))
    pic = NS(lat=np.array([LA, LA]), lon=np.array([LO, LO]))
    out = Acting.flying(None, pic, [v, v, None], np.array([True, False, False]))
    assert abs(out[0] - 30.0) < 0.1 and np.isnan(out[1]) and np.isnan(out[2])


def test_a_target_is_brought_in_no_nearer_than_two_loiter_radii_and_a_second_of_flight():
    """``Acting.target_min``: 2 x WP_LOITER_RAD as read (80 m on SITL's plane.parm) plus one
    command interval at the aircraft's speed: 182 m at 22 m/s; the sized turn radius where the
    aircraft has not said its loiter radius."""
    from types import SimpleNamespace as NS
    from groundstation.avoid.params import PAPER
    from groundstation.core.acting import Acting
    from groundstation.core.config import Config
    acting = Acting(Config(), None, None)
    said = NS(params=NS(perf=NS(loiter_radius_m=80.0)))
    silent = NS(params=NS(perf=NS(loiter_radius_m=None)))
    pic = NS(speed=np.array([22.0, 22.0, 22.0]), p=PAPER)
    out = acting.target_min(pic, [said, silent, None])
    assert out[0] == 2 * 80.0 + 22.0
    assert out[1] == out[2] == 2 * PAPER.r_turn + 22.0


def test_only_a_held_aircraft_whose_own_mission_leaves_its_fence_is_flagged():
    """``Acting.mission_exits``: held, inside its fence, and its flight to its waypoint predicted
    out of it (the breach warning's own prediction); not one flying along inside, nor one not
    held, nor one already outside."""
    from types import SimpleNamespace as NS
    from groundstation.avoid.fleet import Fleet
    from groundstation.core.acting import Acting
    from groundstation.core.config import Config
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # east edge at x = 500
    acting = Acting(Config(), None, None)
    # rows: 0 heads east for a waypoint beyond the edge; 1 heads north inside; 2 as 0 but not
    # held; 3 already outside
    f = Fleet.make(np.array([300.0, 0.0, 300.0, 600.0]), np.zeros(4), np.array([90.0, 0.0, 90.0, 90.0]),
                   np.array([900.0, 0.0, 900.0, 900.0]), np.array([0.0, 400.0, 0.0, 0.0]),
                   speed=np.full(4, 22.0), turn_rate=np.zeros(4))
    v = NS(envelope=env)
    pic = NS(fleet=f, p=Config().params, next_x=None, next_y=None)
    out = acting.mission_exits(pic, [v, v, v, v], np.array([True, True, False, True]))
    assert out.tolist() == [True, False, False, False]


def test_the_fence_exit_prediction_flies_the_turn_onto_the_next_leg():
    """An aircraft flies north 60 m inside the fence's eastern margin line for its waypoint; the
    next leg runs back south, so ArduPlane turns right for it at the waypoint, toward the edge
    (Plane::verify_nav_wp, set_next_WP). On SITL such a turn, in AUTO, took an aircraft out of
    the fence and into RTL 12 to 20 s after its hand-back. With the next waypoint known the
    prediction flies that turn at the turn SITL's airframe makes (sized: nav_gain x
    nav_turn_eff) and sees the exit; stopping at the waypoint, as it did, it saw none."""
    from types import SimpleNamespace as NS
    from groundstation.avoid.fleet import Fleet
    from groundstation.core.acting import Acting
    from groundstation.core.config import Config
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # east edge at x = 500, its margin line at 490
    p = Config().params.replace(nav_gain=4 * np.pi * 0.75 / 15.0 * Config().params.nav_turn_eff, roll_tc=0.25,
                                dtheta_max=45.0)
    f = Fleet.make(np.array([430.0]), np.array([-250.0]), np.array([0.0]), np.array([430.0]), np.array([0.0]),
                   speed=np.full(1, 22.0), turn_rate=np.zeros(1))
    acting = Acting(Config(), None, None)
    v = NS(envelope=env)
    turning = NS(fleet=f, p=p, next_x=np.array([440.0]), next_y=np.array([-400.0]))
    assert acting.mission_exits(turning, [v], np.array([True])).tolist() == [True]
    unknown = NS(fleet=f, p=p, next_x=np.array([np.nan]), next_y=np.array([np.nan]))
    assert acting.mission_exits(unknown, [v], np.array([True])).tolist() == [False]
    # a next leg turning away from the edge needs no room on that side
    away = NS(fleet=f, p=p, next_x=np.array([0.0]), next_y=np.array([100.0]))
    assert acting.mission_exits(away, [v], np.array([True])).tolist() == [False]


def test_a_held_aircraft_is_handed_back_only_where_its_mission_keeps_a_clearance_from_the_fence():
    """Its mission flies it straight north 20 m inside the margin line: inside, but not by
    Config.handback_fence_clearance_m (25 m), so it stays held; with no clearance it would go."""
    from dataclasses import replace
    from types import SimpleNamespace as NS
    from groundstation.avoid.fleet import Fleet
    from groundstation.core.acting import Acting
    from groundstation.core.config import Config
    env = Envelope(inclusion=[SQUARE], margin=10.0)        # the margin line at x = 490
    f = Fleet.make(np.array([470.0]), np.array([-300.0]), np.array([0.0]), np.array([470.0]), np.array([300.0]),
                   speed=np.full(1, 22.0), turn_rate=np.zeros(1))
    pic = NS(fleet=f, p=Config().params, next_x=None, next_y=None)
    held = Acting(Config(), None, None).mission_exits(pic, [NS(envelope=env)], np.array([True]))
    let_go = Acting(replace(Config(), handback_fence_clearance_m=0.0), None, None).mission_exits(
        pic, [NS(envelope=env)], np.array([True]))
    assert held.tolist() == [True] and let_go.tolist() == [False]



def test_a_held_aircraft_is_not_handed_back_while_its_waypoint_lies_nearly_behind_it():
    """In the middle of its fence, an aircraft heading north whose waypoint lies 160 deg round
    (a right turn): ArduPlane's L1, handed it, turns the shorter way or, past 0.9 pi, keeps its
    last turn (AP_L1_Control::_prevent_indecision), so the way it goes is a near thing, and the
    hand-back's prediction flies one. Over twelve fake launches handing back such aircraft was
    followed by 8 more fence RTLs from AUTO. It stays held (turned on the side predicted) until
    its waypoint is within fence_ask_max of its heading."""
    from types import SimpleNamespace as NS
    from groundstation.avoid.fleet import Fleet
    from groundstation.core.acting import Acting
    from groundstation.core.config import Config
    env = Envelope(inclusion=[SQUARE], margin=10.0)
    p = Config().params
    wx, wy = 300.0 * np.sin(np.radians([160.0, 120.0])), 300.0 * np.cos(np.radians([160.0, 120.0]))
    f = Fleet.make(np.zeros(2), np.zeros(2), np.zeros(2), wx, wy, speed=np.full(2, 22.0), turn_rate=np.zeros(2))
    v = NS(envelope=env)
    out = Acting(Config(), None, None).mission_exits(NS(fleet=f, p=p, next_x=None, next_y=None), [v, v],
                                                     np.array([True, True]))
    assert out.tolist() == [True, False]
    out = Acting(Config(), None, None).mission_exits(NS(fleet=f, p=p.replace(fence_ask_max=180.0), next_x=None,
                                                        next_y=None), [v, v], np.array([True, True]))
    assert out.tolist() == [False, False]


def test_a_manoeuvre_grazing_the_fence_is_not_planned():
    """On SITL, at the take, an aircraft 102 m inside its fence's west edge (beyond FENCE_MARGIN
    2 m), heading 265 at its climb-out speed of 29 m/s and turning right at 19 deg/s, was planned
    a left turn to 175 held 5 s: predicted to keep 4.3 m from the edge, it went 3 m out. Every
    candidate's flight now keeps fence_flight_clearance (15 m) beyond the margin, or half the room
    the aircraft has now if less; with none, that candidate is feasible and the planner took it."""
    from groundstation.avoid import coordinated, policy
    from groundstation.avoid.fleet import APFState, Fleet
    from groundstation.avoid.params import PAPER
    env = Envelope(inclusion=[SQUARE], margin=2.0)             # west edge at x = -500
    x0 = -500.0 + 2.0 + 102.0
    wx, wy = x0 + 300.0 * np.sin(np.radians(48.0)), 300.0 * np.cos(np.radians(48.0))
    f = Fleet.make(np.array([x0, 400.0]), np.array([0.0, 400.0]), np.array([265.0, 0.0]), np.array([wx, 400.0]),
                   np.array([wy, 800.0]), speed=np.array([29.1, 22.0]), turn_rate=np.array([18.9, 0.0]),
                   envelopes=[env, env])
    p = PAPER.replace(nav_gain=4 * np.pi * 0.75 / 15.0 * PAPER.nav_turn_eff, roll_tc=0.25, dtheta_max=45.0,
                      roll_rate_max=90.0)

    def feasible(q):
        plan = coordinated._Plan(f, APFState.empty(2), policy.step(f, None, q, "tuned"), q)
        plan.expand(np.array([0]))
        col = int(np.flatnonzero((np.abs(plan.target[0] - 175.0) < 1e-6) & (plan.hold[0] == q.coord_t_return))[0])
        return bool(np.isfinite(plan.unary[0, col]))
    assert not feasible(p)
    assert feasible(p.replace(fence_flight_clearance=0.0))
