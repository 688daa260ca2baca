"""The original evaluator's .score files (``courses/au2011/scores``): read them.

A score file has one row per plane (distance traveled, minimum travel, waypoints achieved,
time of death or ALIVE), then totals. We read both, so that a run of our simulator can be held
against the original team's, plane by plane.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field


@dataclass
class ScoreRow:
    plane_id: int
    distance: float
    min_travel: float
    waypoints: int
    death_time: float | None


@dataclass
class ScoreFile:
    rows: list[ScoreRow] = field(default_factory=list)
    waypoints: int = 0
    conflicts: int = 0
    collisions: int = 0
    dead: int = 0
    path_ratio: float = float("nan")
    elapsed: float = float("nan")


_TOTALS = {
    "Waypoints reached": ("waypoints", int),
    "Number of conflicts": ("conflicts", int),
    "Number of collisions": ("collisions", int),
    "Distance actual/distance minimum": ("path_ratio", float),
    "Elapsed time": ("elapsed", float),
}


def parse(text: str, path: str = "<score>") -> ScoreFile:
    out = ScoreFile()
    for raw in text.splitlines():
        line = raw.strip()
        parts = line.split()
        if len(parts) == 5 and parts[0].isdigit():
            death = None if parts[4] == "ALIVE" else float(parts[4])
            out.rows.append(ScoreRow(int(parts[0]), float(parts[1]), float(parts[2]), int(parts[3]), death))
            continue
        m = re.match(r"Dead plane count:\s*(\d+)", line)
        if m:
            out.dead = int(m.group(1))
            continue
        key, sep, value = line.partition(":")
        if sep and key.strip() in _TOTALS:
            name, kind = _TOTALS[key.strip()]
            setattr(out, name, kind(value.strip()))
    if not out.rows:
        raise ValueError(f"{path}: no plane rows; not an AU_UAV_ROS score file")
    return out


def load(path) -> ScoreFile:
    with open(path, encoding="utf-8") as fh:
        return parse(fh.read(), str(path))
