"""Where an aircraft on its mission turns for its next waypoint, and a held one's place in it.

ArduPlane counts a waypoint reached within AP_L1_Control::turn_distance(WP_RADIUS,
next_turn_angle), or once past its finish line (Plane::verify_nav_wp), and turns for the next
there. The service predicts an aircraft on its mission turning at that distance (``Fleet.next_leg``,
``Vehicle.turn_distance``): the prediction is held to the fake ArduPlane's own flight
(``simlink.fake.airframe.ArduPlane``), and the planner's rollout to the plain-Python oracle.

A held aircraft is moved on only within d_thres (``MissionPlace.advance_past``): steered wide of a
waypoint, it is brought back to it and handed back to it, so that its mission is flown as
planned. With ArduPlane's rule it skipped the waypoints the avoidance made it miss.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.avoid import coordinated, geo, policy
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import PAPER
from groundstation.mav.performance import Performance
from groundstation.mav.profiles import ARDUPLANE_REACH
from simlink.fake.autopilot import Autopilot
from simlink.fake import airframe

LAT0, LON0 = 32.6, -85.49


def at(east: float, north: float):
    lat, lon = geo.destination(LAT0, LON0, 90.0, east)
    lat, lon = geo.destination(float(lat), float(lon), 0.0, north)
    return float(lat), float(lon)


def sitl_perf() -> Performance:
    s = airframe.ARDUPLANE_PRESETS["sitl"]
    return Performance(wp_radius_m=s["WP_RADIUS"], nav_period_s=s["NAVL1_PERIOD"], nav_damping=s["NAVL1_DAMPING"],
                       observed_mps=s["AIRSPEED_CRUISE"])


def test_arduplanes_turn_distance_is_scaled_below_ninety_degrees():
    perf = sitl_perf()          # WP_RADIUS 50 m; L1 0.3183 * 0.75 * 15 s * 22 m/s = 78.8 m
    accept = ARDUPLANE_REACH.acceptance(perf)
    assert accept(120.0) == pytest.approx(50.0)
    assert accept(-45.0) == pytest.approx(25.0)
    slow = Performance(wp_radius_m=90.0, nav_period_s=15.0, nav_damping=0.75, observed_mps=12.0)
    assert ARDUPLANE_REACH.acceptance(slow)(90.0) == pytest.approx(0.3183099 * 0.75 * 15.0 * 12.0)
    # an aircraft that reports no WP_RADIUS or no guidance period (the kinematic Easystar): not known
    assert ARDUPLANE_REACH.acceptance(Performance(wp_radius_m=50.0, observed_mps=12.0)) is None
    assert ARDUPLANE_REACH.acceptance(Performance(nav_period_s=17.0, observed_mps=12.0)) is None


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
    accept = ARDUPLANE_REACH.acceptance(sitl_perf())(turn)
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


def test_a_held_aircraft_steered_wide_of_its_waypoint_is_brought_back_to_it_and_predicted_so():
    """Head-on on one line, each aircraft's first waypoint just beyond where they meet: steered
    apart, each passes it about 30 m off while held. ArduPlane in AUTO would count it passed (its
    finish line); the service does not skip it: it is handed back to item 1, and while held it is
    predicted turning for its next waypoint only within d_thres of this one, as the service will
    move it on. On its mission, before and after, at ArduPlane's turn distance."""
    from tests.test_station import World, wp, LAT0 as lat0, LON0 as lon0
    kw = dict(airframe="arduplane", preset="sitl")
    a = Autopilot(1, (lat0, lon0, 100.0), [wp(330.0), wp(1000.0), wp(1600.0)], 0.0, heading=90.0, **kw)
    b = Autopilot(2, wp(700.0), [wp(370.0), wp(-300.0), wp(-900.0)], 0.0, heading=270.0, **kw)
    w = World([a, b])
    seen = {"held": set(), "auto": set()}
    off = {}

    def watch(w):
        for s, ap in ((1, a), (2, b)):
            v = w.vehicle(s)
            td = v.turn_distance(w.cfg.params.d_thres)
            seen["held" if v.guided.holding else "auto"].add(None if td is None else round(td, 1))
            if v.guided.holding:
                first = ap.course_waypoints[0]
                off[s] = min(off.get(s, 1e9), float(geo.distance(ap.lat, ap.lon, first[0], first[1])))
    w.run(40.0, each_tick=watch)
    assert seen["held"] == {w.cfg.params.d_thres}, seen
    # straight on over item 1 to item 2: a 0 deg turn, no distance; its params not yet read: None
    assert seen["auto"] <= {None, 0.0} and 0.0 in seen["auto"], seen
    for s in (1, 2):
        assert 20.0 < off[s] < 60.0, off                    # it passed wide while held
        sc = w.sent_to(s, "MISSION_SET_CURRENT")
        assert sc and sc[0][1].seq == 1, (s, [m.seq for _, m in sc])
