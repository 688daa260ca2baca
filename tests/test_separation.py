"""groundstation.avoid.separation by hand-worked geometry: the original evaluator's thresholds.

Points are placed with pyproj's own geodesic (Geod.fwd), not with the code under test, at
distances chosen a tenth of a metre either side of the thresholds: d_collision = 12 m and
d_conflict = 24 m, both strict (closer than).
"""

import math

import numpy as np
import pytest
from pyproj import Geod

from groundstation.avoid import geo, separation
from groundstation.avoid.params import PAPER as P

WGS84 = Geod(ellps="WGS84")
LAT0, LON0 = 32.6, -85.49


def north_of_start(*metres, geod=WGS84):
    """lat, lon of points due north of (LAT0, LON0) at the given geodesic distances."""
    m = np.asarray(metres, float)
    lon, lat, _ = geod.fwd(np.full(len(m), LON0), np.full(len(m), LAT0), np.zeros(len(m)), m)
    return np.asarray(lat), np.asarray(lon)


def pairs(*metres, geod=geo.WGS84, **kw):
    lat, lon = north_of_start(*metres)
    x, y = geo.LocalFrame.around(lat, lon).to_local(lat, lon) if len(lat) else ([], [])
    return separation.close_pairs(lat, lon, x, y, P.d_conflict, P.d_collision, geod, **kw)


@pytest.mark.parametrize("gap, conflict, collision", [
    (0.0, True, True),
    (11.9, True, True),
    (11.999, True, True),
    (12.001, True, False),      # 12 m itself is not a potential collision: "closer than"
    (12.1, True, False),
    (23.9, True, False),
    (23.999, True, False),
    (24.001, False, False),
    (24.1, False, False),
    (100.0, False, False),
])
def test_one_pair_either_side_of_each_threshold(gap, conflict, collision):
    enc = pairs(0.0, gap)
    assert (enc.n_conflicts, enc.n_collisions) == (int(conflict), int(collision))
    if conflict:
        assert (list(enc.i), list(enc.j)) == ([0], [1])
        assert enc.dist[0] == pytest.approx(gap, abs=1e-6)
        assert bool(enc.collision[0]) == collision and bool(enc.conflict[0])
    else:
        assert len(enc.i) == len(enc.j) == len(enc.dist) == 0


def test_three_in_a_line_count_every_pair():
    # 0, 11.9 and 23.8 m: two neighbouring pairs at 11.9 m (collisions, so conflicts too) and
    # the outer pair at 23.8 m (a conflict only): 3 conflicts, 2 collisions
    enc = pairs(0.0, 11.9, 23.8)
    got = sorted(zip(enc.i.tolist(), enc.j.tolist(), np.round(enc.dist, 6).tolist(), enc.collision.tolist()))
    assert got == [(0, 1, 11.9, True), (0, 2, 23.8, False), (1, 2, 11.9, True)]
    assert (enc.n_conflicts, enc.n_collisions) == (3, 2)
    # the fourth one at 47.7 m is 23.9 m past the third: one more conflict, no more collisions
    enc = pairs(0.0, 11.9, 23.8, 47.7)
    assert (enc.n_conflicts, enc.n_collisions) == (4, 2)


def test_alone_or_far_apart_there_is_nothing():
    for metres in [(), (0.0,), (0.0, 500.0, 1000.0)]:
        enc = pairs(*metres)
        assert (enc.n_conflicts, enc.n_collisions, len(enc.i), len(enc.dist)) == (0, 0, 0, 0)


def test_the_geodesic_decides_not_the_local_frame():
    # candidates come from the local x/y within d_conflict + margin (25 m); the count is by
    # the geodesic. A pair 23.9 m apart whose local coordinates say 24.9 m is still found...
    lat, lon = north_of_start(0.0, 23.9)
    enc = separation.close_pairs(lat, lon, [0.0, 0.0], [0.0, 24.9], P.d_conflict, P.d_collision)
    assert enc.n_conflicts == 1 and enc.dist[0] == pytest.approx(23.9, abs=1e-6)
    # ...and local coordinates that put a 30 m pair at 10 m do not make it a collision
    lat, lon = north_of_start(0.0, 30.0)
    enc = separation.close_pairs(lat, lon, [0.0, 0.0], [0.0, 10.0], P.d_conflict, P.d_collision)
    assert (enc.n_conflicts, enc.n_collisions) == (0, 0)
    # beyond the margin the local frame rules the candidate out (25.1 m > 24 + 1)
    lat, lon = north_of_start(0.0, 23.9)
    enc = separation.close_pairs(lat, lon, [0.0, 0.0], [0.0, 25.1], P.d_conflict, P.d_collision)
    assert enc.n_conflicts == 0


def test_the_original_sphere_and_wgs84_differ_at_the_threshold():
    # along a meridian at 32.6 deg a WGS84 metre is longer on the 6371 km sphere by the ratio
    # of the meridian arcs: R / M, M = a (1 - e^2) / (1 - e^2 sin^2 phi)^1.5 = 6,352.8 km, so
    # 11.98 m on WGS84 is 11.98 * 6371.0 / 6352.8 = 12.014 m on the sphere: a potential
    # collision by one, not by the other
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    M = a * (1 - e2) / (1 - e2 * math.sin(math.radians(LAT0)) ** 2) ** 1.5
    on_sphere = 11.98 * geo.ORIGINAL_EARTH_RADIUS / M
    assert 12.0 < on_sphere < 12.03
    assert pairs(0.0, 11.98).n_collisions == 1
    sph = pairs(0.0, 11.98, geod=geo.sphere(geo.ORIGINAL_EARTH_RADIUS))
    assert sph.n_collisions == 0 and sph.dist[0] == pytest.approx(on_sphere, abs=2e-3)


def test_min_separation_is_the_nearest_neighbour():
    # a 3-4-5 triangle and a far one: 5, 5 and the far one's distance to (3, 4)
    d = separation.min_separation([0.0, 3.0, 100.0], [0.0, 4.0, 0.0])
    assert d == pytest.approx([5.0, 5.0, math.hypot(97.0, 4.0)])
    assert separation.min_separation([0.0, 6.0], [0.0, 8.0]) == pytest.approx([10.0, 10.0])   # a pair
    assert separation.min_separation([1.0], [2.0]).tolist() == [math.inf]
    assert separation.min_separation([], []).tolist() == []


class ExactGeod:
    """A geodesic that measures every pair at exactly ``d`` metres: the thresholds themselves
    cannot be hit to the last bit by placing points, so the distance is given."""

    def __init__(self, d):
        self.d = d

    def inv(self, lon1, lat1, lon2, lat2):
        n = np.shape(lon1)
        return np.zeros(n), np.zeros(n), np.full(n, self.d)


@pytest.mark.parametrize("d, conflicts, collisions", [(24.0, 0, 0), (12.0, 1, 0)])
def test_exactly_at_a_threshold_is_outside_it(d, conflicts, collisions):
    # "closer than" 24 m and 12 m: a pair at exactly 24 m is no conflict, at 12 m no collision
    lat, lon = north_of_start(0.0, 5.0)
    enc = separation.close_pairs(lat, lon, [0.0, 0.0], [0.0, 5.0], P.d_conflict, P.d_collision, ExactGeod(d))
    assert (enc.n_conflicts, enc.n_collisions) == (conflicts, collisions)


@pytest.mark.parametrize("dz, conflict3, collision3", [
    (0.0, True, True), (11.9, True, True), (12.0, True, False), (12.1, True, False), (23.9, True, False),
    (24.0, False, False), (24.1, False, False), (-11.9, True, True), (-24.1, False, False),
])
def test_the_3d_counts_are_within_the_cylinders_half_heights(dz, conflict3, collision3):
    """Two aircraft 5 m apart horizontally: a conflict and a collision in the flat world; in 3-D
    only within h_conflict (24 m) and h_collision (12 m) vertically, either way up, strictly."""
    enc = pairs(0.0, 5.0, alt=np.array([100.0, 100.0 + dz]))
    assert enc.n_conflicts == 1 and enc.n_collisions == 1
    assert enc.dz.tolist() == pytest.approx([abs(dz)])
    assert enc.n_conflicts_3d == int(conflict3) and enc.n_collisions_3d == int(collision3)
    assert enc.conflict3.tolist() == [conflict3] and enc.collision3.tolist() == [collision3]


def test_a_conflict_apart_but_level_is_no_3d_collision_and_without_altitudes_3d_is_2d():
    """18 m apart at one level: a 3-D conflict, no collision (the horizontal rule still holds);
    without altitudes the 3-D counts are the flat ones."""
    enc = pairs(0.0, 18.0, alt=np.array([100.0, 100.0]))
    assert (enc.n_conflicts_3d, enc.n_collisions_3d) == (1, 0)
    flat = pairs(0.0, 5.0, 18.0)
    assert flat.dz is None and (flat.n_conflicts_3d, flat.n_collisions_3d) == (flat.n_conflicts, flat.n_collisions) == (3, 1)


def test_alone_there_are_no_pairs_and_no_neighbour():
    enc = pairs(0.0)
    assert len(enc.i) == 0 and enc.n_conflicts == 0
    assert separation.min_separation([0.0], [0.0]).tolist() == [np.inf]
    assert separation.min_separation([0.0, 3.0], [0.0, 4.0]).tolist() == pytest.approx([5.0, 5.0])
