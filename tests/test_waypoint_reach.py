"""A held aircraft's place in its mission moves on where its autopilot's would have.

While the service holds an aircraft in GUIDED its autopilot checks no waypoint, so the service
moves the aircraft's mission item on itself (``MissionPlace.advance_past``), and hands it back
there. ArduPlane counts a waypoint reached within AP_L1_Control::turn_distance(WP_RADIUS,
next_turn_angle), or once past its finish line (Plane::verify_nav_wp); the paper's d_thres
(12 m) is the kinematic Easystar's rule only. The fake ArduPlane flies ArduPlane's rule in
AUTO (``simlink.fake.airframe.ArduPlane.reached``), so the service, fed the fake's fixes, must
move on at the fix where the fake's own mission did.
"""

from __future__ import annotations

import pytest

from groundstation.avoid import geo
from groundstation.core.vehicle import MissionPlace, past_finish_line
from groundstation.mav.performance import Performance
from groundstation.mav.profiles import ARDUPLANE_REACH
from simlink.fake.autopilot import Autopilot
from simlink.fake import airframe

LAT0, LON0 = 32.6, -85.49


def at(east: float, north: float):
    lat, lon = geo.destination(LAT0, LON0, 90.0, east)
    lat, lon = geo.destination(float(lat), float(lon), 0.0, north)
    return float(lat), float(lon)


# a course of turns from 6 to 160 deg either way: most waypoints are cut inside the turn
# distance; the second (a short leg out of a right angle, then a 6 deg turn: 3.5 m of
# acceptance) is passed 12.7 m off, over its finish line alone
COURSE = [(600.0, 0.0), (600.0, 150.0), (650.0, 600.0), (900.0, 300.0), (900.0, 800.0), (500.0, 900.0),
          (100.0, 1400.0), (700.0, 1500.0), (1300.0, 1350.0), (1300.0, 700.0)]


def sitl_perf() -> Performance:
    s = airframe.ARDUPLANE_PRESETS["sitl"]
    return Performance(wp_radius_m=s["WP_RADIUS"], nav_period_s=s["NAVL1_PERIOD"], nav_damping=s["NAVL1_DAMPING"],
                       observed_mps=s["AIRSPEED_CRUISE"])


def fly_fake(seconds=300.0, dt=0.05, fix_every=0.25):
    """The fake ArduPlane (SITL's plane.parm) in AUTO from home over COURSE: its fixes at 4 Hz,
    each with the mission item it was on then."""
    wps = [(*at(e, n), 100.0) for e, n in COURSE]
    ap = Autopilot(1, (LAT0, LON0, 100.0), wps, 0.0, heading=90.0, airframe="arduplane", preset="sitl")
    fixes, t, next_fix = [], 0.0, fix_every
    while t < seconds - 1e-9 and ap.current_seq is not None and ap.current_seq <= len(COURSE):
        t = round(t + dt, 6)
        ap.tick(t)
        if t >= next_fix - 1e-9:
            next_fix += fix_every
            fixes.append((ap.lat, ap.lon, ap.current_seq))
    return wps, fixes


def replay(wps, fixes, acceptance, finish_line):
    """The service's place, started on item 1 from home and moved on at every fix."""
    place = MissionPlace(first_seq=1)
    place.items = [(0, LAT0, LON0, 0.0)] + [(k + 1, la, lo, alt) for k, (la, lo, alt) in enumerate(wps)]
    place.commands = {k: 16 for k in range(len(wps) + 1)}
    place.on_mission_current(1, held=False)
    place.leg_start = (LAT0, LON0)          # the fake's first leg starts where its mission did
    out = []
    for lat, lon, _ in fixes:
        place.advance_past(lat, lon, acceptance, finish_line)
        out.append(place.expected)
    return out


def first_fix_past(seqs, k):
    return next((i for i, s in enumerate(seqs) if s is not None and s > k), None)


def test_the_service_moves_a_held_aircraft_on_at_the_fix_where_arduplane_does():
    wps, fixes = fly_fake()
    fake = [s for *_, s in fixes]
    assert max(fake) > len(COURSE) - 1, "the fake did not fly its course"
    ours = replay(wps, fixes, *ARDUPLANE_REACH.rule(sitl_perf(), 12.0))
    for k in range(1, len(COURSE)):
        a, b = first_fix_past(fake, k), first_fix_past(ours, k)
        assert a is not None and b is not None and abs(a - b) <= 1, (k, a, b)


def test_the_papers_radius_alone_would_keep_it_on_a_waypoint_arduplane_has_left():
    # the check above can fail: within d_thres alone, the service lags the fake or never moves on
    wps, fixes = fly_fake()
    fake = [s for *_, s in fixes]
    ours = replay(wps, fixes, 12.0, False)
    lags = [(first_fix_past(ours, k) or 10 ** 6) - first_fix_past(fake, k) for k in range(1, len(COURSE))]
    assert max(lags) > 4, lags


def test_arduplanes_acceptance_is_the_turn_distance_scaled_below_ninety_degrees():
    perf = sitl_perf()          # WP_RADIUS 50 m; L1 0.3183 * 0.75 * 15 s * 22 m/s = 78.8 m
    accept, finish = ARDUPLANE_REACH.rule(perf, 12.0)
    assert finish is True
    assert accept(120.0) == pytest.approx(50.0)
    assert accept(-45.0) == pytest.approx(25.0)
    slow = Performance(wp_radius_m=90.0, nav_period_s=15.0, nav_damping=0.75, observed_mps=12.0)
    assert ARDUPLANE_REACH.rule(slow, 12.0)[0](90.0) == pytest.approx(0.3183099 * 0.75 * 15.0 * 12.0)
    # an aircraft that reports no WP_RADIUS or no guidance period (the kinematic Easystar): d_thres alone
    assert ARDUPLANE_REACH.rule(Performance(wp_radius_m=50.0, observed_mps=12.0), 12.0) == (12.0, False)
    assert ARDUPLANE_REACH.rule(Performance(nav_period_s=17.0, observed_mps=12.0), 12.0) == (12.0, False)


def test_the_finish_line_is_square_to_the_leg_through_the_waypoint():
    start, end = at(0.0, 0.0), at(100.0, 0.0)
    assert not past_finish_line(start, end, at(99.0, 40.0))
    assert past_finish_line(start, end, at(101.0, -40.0))
    assert past_finish_line(start, end, at(100.5, 300.0))
    assert not past_finish_line(start, end, at(-50.0, 0.0))


def test_a_held_arduplane_flown_past_its_waypoint_off_to_one_side_is_handed_back_to_the_next():
    """Head-on on one line, each aircraft's first waypoint just beyond where they meet: steered
    apart, each passes its waypoint about 30 m off to one side, over its finish line (the leg
    runs east-west: the line is the waypoint's meridian), while held. ArduPlane would have moved
    on there, so the hand-back goes to the next item, not back to the one passed (d_thres alone,
    12 m, never counted it: the hand-back was to item 1)."""
    from tests.test_station import World, wp, LAT0, LON0
    kw = dict(airframe="arduplane", preset="sitl")
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(330.0), wp(1000.0), wp(1600.0)], 0.0, heading=90.0, **kw)
    b = Autopilot(2, wp(700.0), [wp(370.0), wp(-300.0), wp(-900.0)], 0.0, heading=270.0, **kw)
    w = World([a, b])
    first = {1: a.course_waypoints[0], 2: b.course_waypoints[0]}
    side = {1: 1.0, 2: -1.0}                # a flies east, b west
    passed_off = {}                         # how far off its waypoint each was as it crossed its line, held
    resumed = {}

    def watch(w):
        for s, ap in ((1, a), (2, b)):
            if w.vehicle(s).guided.holding and s not in passed_off and (ap.lon - first[s][1]) * side[s] > 0:
                passed_off[s] = float(geo.distance(ap.lat, ap.lon, first[s][0], first[s][1]))
            if w.vehicle(s).guided.handbacks and s not in resumed:
                resumed[s] = ap.current_seq
    w.run(40.0, each_tick=watch)
    assert set(passed_off) == {1, 2}, "neither was held past its waypoint: the scenario lost its point"
    for s in (1, 2):
        assert passed_off[s] > 20.0, passed_off          # d_thres (12 m) would not count it
        sc = w.sent_to(s, "MISSION_SET_CURRENT")
        assert sc and sc[0][1].seq == 2 and resumed[s] == 2, (s, sc[0][1].seq if sc else None, resumed.get(s))
