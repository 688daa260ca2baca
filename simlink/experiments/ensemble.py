"""Ensembles: K copies of every course, each start moved by a small random offset.

A many-aircraft encounter is chaotic: a last-bit difference in a library or a CPU can turn a
pass into a collision, so one course file's zero says little about a method. A claim that
holds for K perturbed copies of every course is one about the method. Each copy moves every
aircraft's start (not its waypoints) east and north by independent normal offsets of standard
deviation ``sigma`` metres, drawn from a generator seeded by (seed, course name, copy), so a
copy is the same on every machine and in every process; copy 0 is jittered too (the original
file is the unperturbed run, scored apart).

``table`` sums each copy over the courses of a cell and reports the spread across copies:
the mean, and the least and most of the K sums.
"""

from __future__ import annotations

import hashlib
import re
from collections import defaultdict
from dataclasses import replace

import numpy as np

from groundstation.avoid import geo
from groundstation.shell import course as course_mod

COPY_TAG = re.compile(r"~j(?P<sigma>[0-9.]+)s(?P<seed>\d+)c(?P<copy>\d+)$")


def copy_name(name: str, sigma: float, seed: int, copy: int) -> str:
    """The copy's course name (its runs' key): ``final_8_500m_1~j1s0c2``."""
    return f"{name}~j{sigma:g}s{seed}c{copy}"


def base_and_copy(name: str) -> tuple[str, int | None]:
    """A course name split into the original's name and the copy number (None: not a copy)."""
    m = COPY_TAG.search(name)
    return (name, None) if m is None else (name[: m.start()], int(m.group("copy")))


def jittered(c: course_mod.Course, sigma: float, seed: int, copy: int) -> course_mod.Course:
    """Copy ``copy`` of course ``c``: every start moved by N(0, sigma) metres east and north, on
    the 1 Hz world's sphere (simlink.world.sim); the waypoints and altitudes as they were."""
    digest = hashlib.sha256(f"{seed}:{c.name}:{copy}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    sphere = geo.sphere(geo.ORIGINAL_EARTH_RADIUS)
    routes = {}
    for pid in c.plane_ids:
        r = c.routes[pid]
        east, north = rng.normal(0.0, sigma, 2)
        lat, lon = geo.destination(r.start[0], r.start[1], float(np.degrees(np.arctan2(east, north))),
                                   float(np.hypot(east, north)), sphere)
        routes[pid] = replace(r, start=(float(lat), float(lon), r.start[2]))
    return course_mod.Course(routes, name=copy_name(c.name, sigma, seed, copy), comments=list(c.comments))


def copies(c: course_mod.Course, sigma: float, k: int, seed: int) -> list[course_mod.Course]:
    return [jittered(c, sigma, seed, i) for i in range(k)]


def spread(values: np.ndarray) -> str:
    """``mean [least-most]``: the mean to a tenth (no exponent), the extremes whole."""
    mean = f"{float(np.mean(values)):.1f}".rstrip("0").rstrip(".")
    return f"{mean} [{float(np.min(values)):.0f}-{float(np.max(values)):.0f}]"


def tables(rows, interventions: bool) -> tuple[str, str]:
    """The ensemble's two tables: its scores, and its takes (and needless takes, when counted)."""
    return table(rows), table(rows, ("takes", "needless") if interventions else ("takes",))


def table(rows, stats=("waypoints", "conflicts", "collisions")) -> str:
    """Per (planes, field) cell and mode: each stat summed over the cell's courses per copy, as
    ``mean [least-most]`` over the copies; the last line is the whole set's. ``rows``: objects
    with course, planes, field, avoidance and the stats (experiment.Row)."""
    per: dict = defaultdict(lambda: defaultdict(lambda: np.zeros(len(stats))))
    for r in rows:
        _, k = base_and_copy(r.course)
        v = np.array([getattr(r, s) for s in stats], float)
        per[(r.avoidance, r.planes, r.field)][k] += v
        per[(r.avoidance, "total", "")][k] += v
    modes = sorted({m for m, _, _ in per}, key=lambda m: (("none", "paper", "tuned", "coordinated") + (m,)).index(m))
    cells = sorted({(p, f) for _, p, f in per if p != "total"}) + [("total", "")]
    head = ["planes / field"] + modes
    lines = [head]
    for p, f in cells:
        line = [f"{p} / {f} m" if p != "total" else "total"]
        for m in modes:
            by_copy = per.get((m, p, f))
            if not by_copy:
                line.append("-")
                continue
            a = np.array(list(by_copy.values()))
            line.append(" / ".join(spread(a[:, i]) for i in range(len(stats))))
        lines.append(line)
    from simlink.experiments.experiment import markdown_table
    return markdown_table(lines)
