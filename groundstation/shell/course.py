"""The original AU_UAV_ROS course format: read, write, validate, generate.

One record a line, ``planeID latitude longitude altitude``, whitespace-separated, decimal
degrees; ``#`` lines and blank lines are comments. The first record of each plane is its
start position; its later records are its waypoints in order. A file is read whole and checked
whole before anything is returned, so nothing is ever flown from a half-read file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from groundstation.avoid import geo

# The original generator's settings (header of every au2011 course file).
NW_CORNER = (32.606573, -85.490356)
WAYPOINTS_PER_PLANE = 50
MIN_START_SPACING_M = 36.0
ALTITUDE = 400.0


class CourseError(ValueError):
    """A bad course file: names the file, the line and the cause."""

    def __init__(self, path: str, line: int | None, cause: str):
        self.path, self.line, self.cause = path, line, cause
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {cause}")


@dataclass
class Route:
    plane_id: int
    start: tuple[float, float, float]                       # lat, lon, alt
    waypoints: np.ndarray                                   # (n, 3): lat, lon, alt
    start_line: int = 0

    @property
    def n_waypoints(self) -> int:
        return len(self.waypoints)


@dataclass
class Course:
    routes: dict[int, Route]
    name: str = "course"
    comments: list[str] = field(default_factory=list)

    @property
    def plane_ids(self) -> list[int]:
        return sorted(self.routes)

    def __len__(self) -> int:
        return len(self.routes)

    def starts(self) -> np.ndarray:
        """(n, 3) start positions in plane-ID order."""
        return np.array([self.routes[p].start for p in self.plane_ids], dtype=float)

    def frame(self, sphere_radius: float | None = None) -> geo.LocalFrame:
        """A local metric frame centred on everything in the course."""
        pts = np.vstack([self.starts()] + [self.routes[p].waypoints for p in self.plane_ids])
        return geo.LocalFrame.around(pts[:, 0], pts[:, 1], sphere_radius)


def _parse_float(text: str, what: str, path: str, lineno: int) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CourseError(path, lineno, f"{what} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise CourseError(path, lineno, f"{what} {text!r} is not finite")
    return value


def parse(text: str, path: str = "<course>") -> Course:
    records: dict[int, list[tuple[int, float, float, float]]] = {}
    comments: list[str] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append(line)
            continue
        parts = line.split()
        if len(parts) != 4:
            raise CourseError(path, lineno, f"expected 4 fields 'planeID latitude longitude altitude', got {len(parts)}")
        try:
            pid = int(parts[0])
        except ValueError:
            raise CourseError(path, lineno, f"plane ID {parts[0]!r} is not an integer") from None
        if pid < 0:
            raise CourseError(path, lineno, f"plane ID {pid} is negative")
        lat = _parse_float(parts[1], "latitude", path, lineno)
        lon = _parse_float(parts[2], "longitude", path, lineno)
        alt = _parse_float(parts[3], "altitude", path, lineno)
        if not -90.0 <= lat <= 90.0:
            raise CourseError(path, lineno, f"latitude {lat} is out of range [-90, 90]")
        if not -180.0 <= lon <= 180.0:
            raise CourseError(path, lineno, f"longitude {lon} is out of range [-180, 180]")
        records.setdefault(pid, []).append((lineno, lat, lon, alt))
    if not records:
        raise CourseError(path, None, "no plane records (is this a course file?)")
    routes = {}
    for pid, recs in records.items():
        if len(recs) < 2:
            raise CourseError(path, recs[0][0], f"plane {pid} has a start position but no waypoints")
        start = recs[0]
        wps = np.array([r[1:] for r in recs[1:]], dtype=float)
        routes[pid] = Route(pid, (start[1], start[2], start[3]), wps, start_line=start[0])
    name = os.path.splitext(os.path.basename(path))[0] if path != "<course>" else "course"
    return Course(routes, name=name, comments=comments)


def load(path: str | os.PathLike) -> Course:
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise CourseError(path, None, "no such file") from None
    except IsADirectoryError:
        raise CourseError(path, None, "is a directory, not a course file") from None
    except UnicodeDecodeError as exc:
        raise CourseError(path, None, f"not a text file ({exc.reason})") from None
    except OSError as exc:
        raise CourseError(path, None, exc.strerror or str(exc)) from None
    return parse(text, path)


def dumps(course: Course, settings: dict | None = None) -> str:
    """The original layout: all starts first, then each plane's waypoints."""
    out = ["#Auburn University ATTRACT Project - AU_UAV_ROS Sub-project compatible course file"]
    if settings:
        out.append("#Settings:")
        out += [f"#\t{k}: {v}" for k, v in settings.items()]
    out += ["", "#Starting waypoints", "#Plane ID\tLatitude\tLongitude\tAltitude"]
    for pid in course.plane_ids:
        lat, lon, alt = course.routes[pid].start
        out.append(f"{pid}\t\t{lat:.6f}\t{lon:.6f}\t{alt:.6f}")
    for pid in course.plane_ids:
        out += ["", f"#Plane ID: {pid}"]
        for lat, lon, alt in course.routes[pid].waypoints:
            out.append(f"{pid}\t\t{lat:.6f}\t{lon:.6f}\t{alt:.6f}")
    return "\n".join(out) + "\n"


def save(course: Course, path: str | os.PathLike, settings: dict | None = None) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(dumps(course, settings))


def generate(planes: int, field_m: float, seed: int, waypoints: int = WAYPOINTS_PER_PLANE,
             nw_corner: tuple[float, float] = NW_CORNER, min_start_spacing_m: float = MIN_START_SPACING_M,
             altitude: float = ALTITUDE, name: str | None = None) -> Course:
    """A random course with the original generator's settings, reproducible from its seed.

    Points are drawn uniformly in a square field whose north-west corner is ``nw_corner``;
    start positions are redrawn until every pair is at least ``min_start_spacing_m`` apart
    (the original kept planes from starting inside each other's conflict zones).
    """
    if planes < 1 or waypoints < 1 or field_m <= 0:
        raise ValueError("need at least one plane, one waypoint and a positive field size")
    rng = np.random.default_rng(seed)
    frame = geo.LocalFrame(*nw_corner)
    starts = np.empty((0, 2))
    tries = 0
    while len(starts) < planes:
        tries += 1
        if tries > 100000:
            raise ValueError(f"cannot place {planes} starts {min_start_spacing_m} m apart in {field_m} m")
        p = rng.uniform(0, field_m, size=2) * (1, -1)      # east, south of the corner
        if len(starts) and np.min(np.hypot(*(starts - p).T)) < min_start_spacing_m:
            continue
        starts = np.vstack([starts, p])
    routes = {}
    for pid in range(planes):
        wp = rng.uniform(0, field_m, size=(waypoints, 2)) * (1, -1)
        pts = np.vstack([starts[pid], wp])
        lat, lon = frame.to_geo(pts[:, 0], pts[:, 1])
        lat, lon = np.round(lat, 6), np.round(lon, 6)       # the format's six decimals
        alt = np.full(len(lat), altitude)
        routes[pid] = Route(pid, (lat[0], lon[0], altitude), np.column_stack([lat[1:], lon[1:], alt[1:]]))
    return Course(routes, name=name or f"gen_{planes}_{int(field_m)}m_s{seed}")
