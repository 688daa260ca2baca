"""Takes and needless takes in the 1 Hz world (simlink.world.sim): an intervention is needless
when its pair, flown on unaided from the take, would have kept d_conflict apart."""

from __future__ import annotations

import math

import numpy as np

from groundstation.avoid import geo
from groundstation.avoid.params import PAPER
from groundstation.shell.course import Course, Route
from simlink.world import sim

LAT0, LON0 = 32.6, -85.49
SPHERE = geo.sphere(geo.ORIGINAL_EARTH_RADIUS)


def _at(east: float, north: float) -> tuple[float, float]:
    d, b = math.hypot(east, north), math.degrees(math.atan2(east, north))
    lat, lon = geo.destination(LAT0, LON0, b, d, SPHERE)
    return float(lat), float(lon)


def _course(routes: list[tuple[tuple[float, float], list[tuple[float, float]]]]) -> Course:
    out = {}
    for pid, (start, wps) in enumerate(routes):
        out[pid] = Route(pid, (*_at(*start), 400.0), np.array([(*_at(*w), 400.0) for w in wps]))
    return Course(out, name="needless")


def test_parallel_traffic_that_never_closes_is_taken_needlessly():
    # side by side 60 m apart, both flying north: the field repels, yet unaided they stay 60 m apart
    c = _course([((0, 0), [(0, 2000)]), ((60, 0), [(60, 2000)])])
    r = sim.score(c, "paper", PAPER, duration=60, interventions=True)
    assert r.conflicts == 0 and r.takes >= 1
    assert r.needless == r.takes, (r.takes, r.needless)
    # not asked: the takes alone, the same run
    plain = sim.score(c, "paper", PAPER, duration=60)
    assert plain.needless is None and plain.takes == r.takes and plain.summary()["waypoints"] == r.waypoints


CONVERGING = [((0, 0), [(300, 600), (0, 1400)]), ((600, 0), [(300, 600), (600, 1400)])]


def test_a_converging_encounter_is_taken_and_was_needed():
    # both for one waypoint, from 600 m apart: unaided they meet there about 60 s on
    c = _course(CONVERGING)
    none = sim.score(c, "none", PAPER, duration=60)
    assert none.collisions == 1 and none.takes == 0                 # unaided they meet
    s = sim.Simulation(c, "tuned", PAPER, interventions=True)
    first = None
    while s.t < 60 and first is None:
        s.step()
        if s.takes:
            first = (s.takes, s.needless)
    assert first is not None and first[1] == 0, first                # the first take was needed
    r = sim.score(c, "tuned", PAPER, duration=60, interventions=True)
    assert r.collisions == 0 and r.needless < r.takes


def test_the_counterfactual_flies_the_pair_unaided_without_touching_the_run():
    c = _course(CONVERGING)
    s = sim.Simulation(c, "none", PAPER)
    before = (s.lat.copy(), s.lon.copy(), s.heading.copy(), s.wp_idx.copy())
    # 670 m each at 11.176 m/s: they meet a minute on, and are still far apart 40 s on
    assert s.unaided_min_separation(np.array([0, 1]), 60) < PAPER.d_collision
    assert s.unaided_min_separation(np.array([0, 1]), 40) > 100
    after = (s.lat, s.lon, s.heading, s.wp_idx)
    assert all(np.array_equal(a, b) for a, b in zip(before, after))
