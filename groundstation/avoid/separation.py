"""Separation by the original evaluator's rules: conflicts and potential collisions.

Per 1 Hz step, every pair closer than ``d_conflict`` (24 m) counts one conflict (a pair that
stays close counts every second); a pair closer than ``d_collision`` (12 m) is a potential
collision, which counts as a conflict too. Candidate pairs come from a k-d tree on local
metres; the distance that decides is the geodesic one, as the original used great circles.

In three dimensions (issue 19) the same pairs are also counted as 3-D conflicts and collisions
when their vertical separation is under ``h_conflict`` / ``h_collision`` (Params: the paper's
radii as the half-heights of cylinders, see params.py for why). Without altitudes the 3-D counts
are the 2-D ones: the paper's world is flat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import Geod
from scipy.spatial import cKDTree

from groundstation.avoid import geo


@dataclass
class Encounters:
    i: np.ndarray          # row of the first aircraft of each close pair (i < j)
    j: np.ndarray
    dist: np.ndarray       # geodesic distance, metres
    conflict: np.ndarray   # bool: closer than d_conflict
    collision: np.ndarray  # bool: closer than d_collision
    dz: np.ndarray | None = None          # |vertical separation|, metres (None: no altitudes)
    conflict3: np.ndarray | None = None   # bool: a conflict and within h_conflict vertically
    collision3: np.ndarray | None = None  # bool: a collision and within h_collision vertically

    @property
    def n_conflicts(self) -> int:
        return int(np.count_nonzero(self.conflict))

    @property
    def n_collisions(self) -> int:
        return int(np.count_nonzero(self.collision))

    @property
    def n_conflicts_3d(self) -> int:
        return self.n_conflicts if self.conflict3 is None else int(np.count_nonzero(self.conflict3))

    @property
    def n_collisions_3d(self) -> int:
        return self.n_collisions if self.collision3 is None else int(np.count_nonzero(self.collision3))


def close_pairs(lat, lon, x, y, d_conflict: float, d_collision: float, geod: Geod = geo.WGS84,
                margin: float = 1.0, alt=None, h_conflict: float = 24.0, h_collision: float = 12.0) -> Encounters:
    """All pairs within ``d_conflict`` (and which of them within ``d_collision``).

    ``x``/``y`` are the same points in a local frame, used only to find candidates: the
    projection's distortion is far below ``margin`` metres over an airspace. ``alt``: each
    point's altitude (one datum for all, e.g. MSL), for the 3-D counts.
    """
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    i = j = np.zeros(0, dtype=np.intp)
    d = np.zeros(0)
    if len(lat) >= 2:
        pairs = cKDTree(np.column_stack([x, y])).query_pairs(d_conflict + margin, output_type="ndarray")
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            d = geo.distance(lat[i], lon[i], lat[j], lon[j], geod)
            keep = d < d_conflict
            i, j, d = i[keep], j[keep], d[keep]
    enc = Encounters(i, j, d, np.ones(len(i), bool), d < d_collision)
    if alt is not None:
        alt = np.asarray(alt, float)
        enc.dz = np.abs(alt[i] - alt[j])
        enc.conflict3 = enc.dz < h_conflict
        enc.collision3 = enc.collision & (enc.dz < h_collision)
    return enc


def min_separation(x, y) -> np.ndarray:
    """Each aircraft's distance to its nearest neighbour (inf when alone), local metres."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 2:
        return np.full(len(x), np.inf)
    d, _ = cKDTree(np.column_stack([x, y])).query(np.column_stack([x, y]), k=2)
    return d[:, 1]
