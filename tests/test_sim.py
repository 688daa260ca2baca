"""The 1 Hz simulator and the original evaluator's scoring rules."""

import numpy as np
import pytest

from groundstation.shell import course
from groundstation.avoid import geo
from simlink.fake import airframe
from simlink.experiments import scorefile
from simlink.world import sim

from shared_data import au2011_or_skip

G = geo.sphere(geo.ORIGINAL_EARTH_RADIUS)
LAT0, LON0 = 32.6, -85.49


def at(east, north):
    """lat, lon of a point metres east/north of (LAT0, LON0)."""
    lat, lon = geo.destination(LAT0, LON0, 0.0, north, G)
    lat, lon = geo.destination(lat, lon, 90.0, east, G)
    return float(lat), float(lon)


def make_course(planes):
    """planes: list of (start (e, n), [waypoints (e, n)])."""
    routes = {}
    for pid, (start, wps) in enumerate(planes):
        s = at(*start)
        w = np.array([(*at(*p), 400.0) for p in wps])
        routes[pid] = course.Route(pid, (s[0], s[1], 400.0), w)
    return course.Course(routes, name="t")


def test_turn_limit_and_snap():
    assert airframe.turn_toward(0.0, 90.0, 22.5) == pytest.approx(22.5)
    assert airframe.turn_toward(0.0, -90.0, 22.5) == pytest.approx(337.5)
    assert airframe.turn_toward(0.0, 20.0, 22.5) == pytest.approx(20.0)       # snaps within reach
    assert airframe.turn_toward(350.0, 10.0, 22.5) == pytest.approx(10.0)     # across north


def test_planes_start_heading_north_and_fly_11_176_m_a_second():
    c = make_course([((0, 0), [(0, 1000)])])
    s = sim.Simulation(c, "none")
    assert s.heading.tolist() == [0.0]
    s.step()
    d = geo.distance(c.routes[0].start[0], c.routes[0].start[1], s.lat[0], s.lon[0], G)
    assert float(d) == pytest.approx(11.176, abs=1e-6)
    assert s.heading[0] == pytest.approx(0.0, abs=1e-6)


def test_first_turn_is_limited_from_north():
    c = make_course([((0, 0), [(1000, 0)])])          # waypoint due east
    s = sim.Simulation(c, "none")
    s.step()
    assert s.heading[0] == pytest.approx(22.5)
    s.step()
    assert s.heading[0] == pytest.approx(45.0)


def test_several_waypoints_in_one_step_and_the_start_is_free():
    # two waypoints within 12 m of where the plane is after one step: both count
    c = make_course([((0, 0), [(0, 12.0), (0, 20.0), (0, 500)])])
    r = sim.score(c, "none", duration=1)
    assert r.waypoints == 2
    assert r.per_plane[0].distance == pytest.approx(11.176)
    assert r.per_plane[0].min_travel == pytest.approx(20.0, abs=0.01)


def test_conflict_every_second_and_collision_deletes_both_after_the_checks():
    # two planes side by side 20 m apart, flying north in parallel: one conflict a second
    c = make_course([((0, 0), [(0, 5000)]), ((20, 0), [(20, 5000)])])
    r = sim.score(c, "none", duration=10)
    assert (r.conflicts, r.collisions, r.dead) == (10, 0, 0)
    # three planes: 0 and 1 converge within 12 m in the same step as 1 and 2: two collisions,
    # three dead, and the step's conflicts include the collisions
    c = make_course([((0, 0), [(0, 5000)]), ((10, 0), [(10, 5000)]), ((20, 0), [(20, 5000)])])
    r = sim.score(c, "none", duration=5)
    assert r.collisions == 2          # (0,1) and (1,2); (0,2) is 20 m: a conflict only
    assert r.conflicts == 3
    assert r.dead == 3
    assert all(p.death_time == 1 for p in r.per_plane)


def test_ghost_mode_ignores_collisions():
    c = make_course([((0, 0), [(0, 5000)]), ((10, 0), [(10, 5000)])])
    r = sim.score(c, "none", duration=5, ghost=True)
    assert r.collisions == 5 and r.dead == 0


def test_path_ratio_is_flown_over_straight_legs_up_to_the_last_waypoint():
    c = make_course([((0, 0), [(0, 200), (0, 5000)])])
    r = sim.score(c, "none", duration=60)
    p = r.per_plane[0]
    assert p.waypoints == 1
    steps = np.ceil((200 - 12) / 11.176)
    assert p.distance == pytest.approx(steps * 11.176)
    assert r.path_ratio == pytest.approx(p.distance / p.min_travel)


def test_one_au2011_course_matches_its_score_file():
    root = au2011_or_skip()
    c = course.load(root / "final_8_500m_1.course")
    ref = scorefile.load(root / "scores" / "NoAvoidance" / "final_8_500m_1_test.score")
    r = sim.score(c, "none")
    assert (r.waypoints, r.conflicts, r.collisions, r.dead) == (ref.waypoints, ref.conflicts, ref.collisions, ref.dead)
    assert len(r.per_plane) == len(ref.rows) == 8          # zip() would stop at the shorter
    for ours, theirs in zip(r.per_plane, ref.rows):
        assert ours.waypoints == theirs.waypoints
        assert ours.distance == pytest.approx(theirs.distance, abs=1e-3)
        assert ours.min_travel == pytest.approx(theirs.min_travel, abs=1e-3)
    assert r.path_ratio == pytest.approx(ref.path_ratio, abs=1e-5)


def test_no_avoidance_totals_within_half_a_percent_of_published():
    root = au2011_or_skip()
    tot = np.zeros(3)
    exact = 0
    files = sorted(root.glob("*.course"))
    assert len(files) == 24
    for f in files:
        c = course.load(f)
        r = sim.score(c, "none")
        ref = scorefile.load(root / "scores" / "NoAvoidance" / f"{c.name}_test.score")
        tot += (r.waypoints, r.conflicts, r.collisions)
        exact += (r.waypoints, r.conflicts, r.collisions) == (ref.waypoints, ref.conflicts, ref.collisions)
    # the published NoAvoidance totals (the sums of the 24 score files)
    published = np.array([1703, 742, 147])
    # 18 of the 24 courses reproduce their score file exactly; the other six differ by a few
    # waypoints and conflicts either way (the 32-plane courses most), which in sum is 4
    # waypoints (0.23 %) and 3 conflicts (0.40 %) short and no collision off. 0.5 % (8 waypoints, 3.7 conflicts) and one
    # collision leave no room for
    # another course to go wrong by more than a couple of events.
    assert np.all(np.abs(tot[:2] - published[:2]) <= 0.005 * published[:2]), tot
    assert abs(tot[2] - published[2]) <= 1, tot
    assert exact >= 18, f"only {exact} of 24 courses match their score files"
