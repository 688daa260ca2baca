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
    assert sx.realtime_ratio(a, 0.0, 20.0) == pytest.approx(1.0, abs=0.01)


def test_score_far_apart_has_nothing():
    s = sx.score([_truth(1, 0, 0, 0, 20), _truth(2, 100, 0, 0, 20)], 0.0, 20.0)
    assert s["conflicts"] == 0 and s["collisions"] == 0
    assert s["closest_m"] == pytest.approx(100.0, abs=0.5)
