"""Geodesy, all through pyproj: a local metric frame per airspace, and geodesic lines.

The APF works in metres east/north of a local origin (an azimuthal-equidistant projection
centred on the airspace: within a few kilometres its distortion is far below a millimetre per
metre). Wherever the original simulator measured great circles (distances, bearings, a step
along a bearing) we use pyproj's Geod, whose Earth model is chosen per use: WGS84 for real
aircraft, or the original simulator's sphere when reproducing its scores.
"""

from __future__ import annotations

import numpy as np
from pyproj import Geod, Transformer

WGS84 = Geod(ellps="WGS84")
# The original AU_UAV_ROS simulator's Earth: great circles on a 6371 km sphere. Its score
# files' "Minimum Travel" sums match this radius to the micrometre (5719.558035 m for plane 0
# of final_4_500m_1), and WGS84 geodesics by only 2 m.
ORIGINAL_EARTH_RADIUS = 6371000.0


def sphere(radius_m: float) -> Geod:
    """A spherical Earth, on which Geod's geodesics are exactly great circles."""
    return Geod(a=radius_m, b=radius_m)


class LocalFrame:
    """Metres east/north of an origin, array-at-a-time, both ways."""

    def __init__(self, lat0: float, lon0: float, sphere_radius: float | None = None):
        if not (-90.0 <= lat0 <= 90.0 and -180.0 <= lon0 <= 180.0):
            raise ValueError(f"frame origin out of range: {lat0}, {lon0}")
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        # on a sphere when the caller's distances are great circles on that sphere
        earth = f"+R={sphere_radius}" if sphere_radius else "+datum=WGS84"
        proj = f"+proj=aeqd +lat_0={self.lat0:.9f} +lon_0={self.lon0:.9f} {earth} +units=m +no_defs"
        self._fwd = Transformer.from_crs("EPSG:4326", proj, always_xy=True)
        self._inv = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)

    @classmethod
    def around(cls, lat, lon, sphere_radius: float | None = None) -> "LocalFrame":
        """A frame centred on the middle of a set of points."""
        lat = np.asarray(lat, dtype=float)
        lon = np.asarray(lon, dtype=float)
        return cls(float((lat.min() + lat.max()) / 2), float((lon.min() + lon.max()) / 2), sphere_radius)

    def to_local(self, lat, lon):
        e, n = self._fwd.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        return np.asarray(e, dtype=float), np.asarray(n, dtype=float)

    def to_geo(self, east, north):
        lon, lat = self._inv.transform(np.asarray(east, dtype=float), np.asarray(north, dtype=float))
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)


def _arrays(*values):
    """Broadcast to one shape, as float arrays (Geod's calls do not broadcast themselves)."""
    return [np.array(v, dtype=float) for v in np.broadcast_arrays(*values)]


def _inv(lat1, lon1, lat2, lon2, geod: Geod):
    lat1, lon1, lat2, lon2 = _arrays(lat1, lon1, lat2, lon2)
    az, _, d = geod.inv(lon1, lat1, lon2, lat2)
    return np.asarray(az, dtype=float).reshape(lat1.shape), np.asarray(d, dtype=float).reshape(lat1.shape)


def distance(lat1, lon1, lat2, lon2, geod: Geod = WGS84):
    """Geodesic distance in metres, array-wise."""
    return _inv(lat1, lon1, lat2, lon2, geod)[1]


def bearing(lat1, lon1, lat2, lon2, geod: Geod = WGS84):
    """Initial geodesic bearing from point 1 to point 2, compass degrees in [0, 360)."""
    return np.mod(_inv(lat1, lon1, lat2, lon2, geod)[0], 360.0)


def destination(lat, lon, bearing_deg, dist_m, geod: Geod = WGS84):
    """The point reached by flying dist_m along the geodesic that leaves on bearing_deg."""
    lat, lon, bearing_deg, dist_m = _arrays(lat, lon, bearing_deg, dist_m)
    lon2, lat2, _ = geod.fwd(lon, lat, bearing_deg, dist_m)
    return np.asarray(lat2, dtype=float).reshape(lat.shape), np.asarray(lon2, dtype=float).reshape(lat.shape)


def wrap180(angle_deg):
    """Angle in (-180, 180]."""
    a = np.mod(np.asarray(angle_deg, dtype=float) + 180.0, 360.0) - 180.0
    return np.where(a == -180.0, 180.0, a)


def compass(east, north):
    """Compass bearing (0 = north, clockwise) of a vector, degrees in [0, 360)."""
    return np.mod(np.degrees(np.arctan2(east, north)), 360.0)


def unit(bearing_deg):
    """East/north unit vector of a compass bearing."""
    b = np.radians(bearing_deg)
    return np.sin(b), np.cos(b)
