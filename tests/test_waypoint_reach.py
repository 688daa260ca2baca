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

import math

import numpy as np
import pytest

from groundstation.avoid import coordinated, geo, policy
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import PAPER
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
        # and the decision log says why item 2
        why = [r["detail"] for r in w.decisions if r["kind"] == "hand-back" and r["aircraft"] == s]
        assert why and "mission item 2 (item 1 passed while held, past its finish line" in why[0], why


# -- the prediction: an aircraft turns for its next waypoint where its autopilot does -------
LIVE_SITL = PAPER.replace(nav_gain=4.0 * math.pi * 0.75 / 15.0, roll_tc=0.25, roll_rate_max=90.0, dtheta_max=26.6,
                          coord_horizon=20.0)


def _auto_over_a_turn(turn: float):
    """The fake ArduPlane (SITL's plane.parm) in AUTO flying east to a waypoint 600 m out, then
    ``turn`` deg right onto the next leg: from 8 s short of the waypoint, its position each
    second for 20 s, and where it was then (x, y, heading, turn rate)."""
    frame = geo.LocalFrame(LAT0, LON0)
    brg = math.radians(90.0 + turn)
    wp1, nxt = (600.0, 0.0), (600.0 + 400.0 * math.sin(brg), 400.0 * math.cos(brg))
    after = (nxt[0] + 500.0 * math.sin(brg), nxt[1] + 500.0 * math.cos(brg))
    wps = [(*at(*q), 100.0) for q in (wp1, nxt, after)]
    ap = Autopilot(1, (LAT0, LON0, 100.0), wps, 0.0, heading=90.0, airframe="arduplane", preset="sitl")
    t, start, track = 0.0, None, []
    while t < 60.0:
        t = round(t + 0.05, 6)
        ap.tick(t)
        x, y = (float(a[0]) for a in frame.to_local(np.array([ap.lat]), np.array([ap.lon])))
        if start is None and x >= wp1[0] - 22.0 * 8.0:
            start = (t, x, y, ap.heading, ap.turn_rate)
        if start is not None and abs((t - start[0]) - round(t - start[0])) < 1e-6:
            track.append((x, y))
        if start is not None and t - start[0] >= 20.0:
            break
    return wp1, nxt, start, np.array(track)


@pytest.mark.parametrize("turn", [60.0, 90.0, 135.0])
def test_the_prediction_of_an_aircraft_on_its_mission_turns_for_the_next_leg_where_arduplane_does(turn):
    wp1, nxt, (_, x0, y0, h0, r0), track = _auto_over_a_turn(turn)
    accept = ARDUPLANE_REACH.rule(sitl_perf(), 12.0)[0](turn)
    dev = {}
    for label, leg in (("known", [[nxt[0], nxt[1], accept]]), ("not known", None)):
        f = Fleet.make([x0], [y0], [h0], [wp1[0]], [wp1[1]], speed=[22.0], turn_rate=[r0], next_leg=leg)
        x, y, _, _ = coordinated.rollout(f, np.array([[np.nan]]), np.array([[0.0]]), LIVE_SITL)
        k = min(len(track), x.shape[2])
        dev[label] = float(np.mean(np.hypot(x[0, 0, :k] - track[:k, 0], y[0, 0, :k] - track[:k, 1])))
    # its next leg known, the prediction follows ArduPlane's turn; without it, the aircraft is
    # predicted flying on over the waypoint (70 to 140 m off on average)
    assert dev["known"] < 15.0 and dev["not known"] > 50.0, dev


@pytest.mark.parametrize("seed", [1, 2])
def test_the_planners_turn_onto_the_next_leg_is_the_oracles(seed):
    # ten aircraft 60 to 120 m from their waypoints, most with a next leg known, each heading
    # within 60 deg of its waypoint: most turn for the next within the horizon
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 350.0, 10), rng.uniform(0, 350.0, 10)
    a, r = rng.uniform(0, 2 * np.pi, 10), rng.uniform(60.0, 120.0, 10)
    wx, wy = x + r * np.sin(a), y + r * np.cos(a)
    h = np.mod(np.degrees(a) + rng.uniform(-60.0, 60.0, 10), 360.0)
    leg = np.column_stack([rng.uniform(0, 350.0, 10), rng.uniform(0, 350.0, 10), rng.uniform(12.0, 60.0, 10)])
    leg[::4] = np.nan                          # some with no next leg known
    f = Fleet.make(x, y, h, wx, wy, speed=np.full(10, 12.0), next_leg=leg)
    d = policy.step(f, None, PAPER, "coordinated")
    hold = np.where(np.isfinite(d.target), d.hold, 0.0)
    _, per_row = coordinated.oracle_min_separation(f, d.target, hold, PAPER, substeps=100)
    fin = np.isfinite(d.min_sep)
    assert fin.any()
    assert d.min_sep[fin] == pytest.approx(per_row[fin], abs=0.3)
    # and the next leg is not a rounding: flown without it, the plans come out elsewhere
    plain = Fleet.make(f.x, f.y, f.heading, f.wx, f.wy, speed=np.full(10, 12.0))
    _, without = coordinated.oracle_min_separation(plain, d.target, hold, PAPER, substeps=100)
    assert np.max(np.abs(without[fin] - per_row[fin])) > 1.0
