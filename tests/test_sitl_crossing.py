"""tests/sitl_crossing.py's course and scoring, without SITL."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sitl                                   # noqa: E402
import sitl_crossing as sx                    # noqa: E402


def test_course_homes_on_the_circle_face_outward_and_legs_cross_the_centre():
    homes, missions = sx.course(4)
    for i, (h, (a, b)) in enumerate(zip(homes, missions)):
        assert h.heading == pytest.approx(90.0 * i)
        assert sitl.distance(*sx.CENTRE, h.lat, h.lon) == pytest.approx(sx.RADIUS, abs=0.5)
        assert sitl.distance(h.lat, h.lon, *a) < 0.5                        # A over its home
        assert sitl.distance(*sx.CENTRE, *b) == pytest.approx(sx.RADIUS, abs=0.5)
        assert sitl.distance(*a, *b) == pytest.approx(2 * sx.RADIUS, abs=1.0)   # through the centre


def _truth(sysid, east0, north0, ve, vn, t0=0.0, seconds=20.0, hz=10.0):
    tr = sx.Truth(sysid)
    for k in range(int(seconds * hz) + 1):
        t = t0 + k / hz
        lat, lon = sitl.offset(*sitl.offset(*sx.CENTRE, 90, east0 + ve * (t - t0)), 0, north0 + vn * (t - t0))
        tr.fixes.append((t, int(t * 1000), lat, lon, 100.0, sitl.AUTO))
    return tr


def test_score_counts_per_second_by_the_original_rules():
    # head-on at 20 m/s each along one east-west line, 5 m apart north-south: they pass at t=10
    a = _truth(1, -200, 0, 20, 0)
    b = _truth(2, 200, 5, -20, 0)
    s = sx.score([a, b], 0.0, 20.0)
    # at t=10 they are 5 m apart; at t=9 and 11 about 80 m: one second under 12 m
    assert s["collisions"] == 1 and s["conflicts"] == 1
    assert s["closest_m"] == pytest.approx(5.0, abs=0.2)
    assert s["closest_at_s"] == pytest.approx(10.0)
    assert s["collision_pairs"] == [(1, 2)]
    assert s["collision_seconds"] == [[10.0, 1]]
    assert sx.realtime_ratio(a, 0.0, 20.0) == pytest.approx(1.0, abs=0.01)


def test_score_far_apart_has_nothing():
    s = sx.score([_truth(1, 0, 0, 0, 20), _truth(2, 100, 0, 0, 20)], 0.0, 20.0)
    assert s["conflicts"] == 0 and s["collisions"] == 0 and s["collision_seconds"] == []
    assert s["closest_m"] == pytest.approx(100.0, abs=0.5)


def test_layers_split_collisions_and_interventions():
    # a head-on pair 70 m apart vertically: a 2-D collision between layers, none in 3-D
    a, b = _truth(1, -200, 0, 20, 0), _truth(2, 200, 5, -20, 0)
    b.layer = 170.0
    b.fixes = [(w, t, la, lo, 170.0, m) for w, t, la, lo, _, m in b.fixes]
    s = sx.score([a, b], 0.0, 20.0)
    assert s["collisions"] == 1 and s["collisions_between_layers"] == 1 and s["collisions_within_layer"] == 0
    assert s["collisions_3d"] == 0 and s["conflicts_3d"] == 0
    assert s["closest_3d_m"] == pytest.approx(70.2, abs=0.5) and s["vertical_between_layers_m"] == [70.0, 70.0]
    log = ("03:38:04 I sysid 1: intruder sysid 2 on link 1 at 150 m bearing 090: GUIDED ...\n"
           "03:38:05 I sysid 3 on link 2: intruder sysid 1 at 140 m bearing 270: GUIDED ...\n")
    assert sx.interventions_by_layer(log, {1: 100.0, 2: 170.0, 3: 100.0}) == \
        {"within_layer": 1, "between_layers": 1, "other": 0}
