"""The operator's alerts: graded, with hysteresis and a minimum dwell. Pure; no clock, no I/O.

Levels as ASTM F3442 / DO-365 grade a detect-and-avoid alert, on this airspace's scale
(``Params.alert_*``, thresholds in seconds of flight at the faster aircraft's speed):

* ADVISORY (preventive): the pair will pass closer than the advisory distance within
  ``alert_advisory_tau`` seconds;
* WARNING (corrective): it will pass closer than the warning distance (the conflict zone,
  scaled by speed) within ``alert_warning_tau`` seconds, or is inside it now;
* RESOLUTION: at least an advisory, and the service is commanding one of the two away from
  the other (held in GUIDED with the other as its APF threat).

:func:`assess` measures every close pair (closest point of approach, both flying straight at
their predicted headings and speeds, as the tuned field's CPA does); :class:`AlertBoard` keeps
one :class:`PairAlert` machine per pair, which escalates at once (a warning is never late)
and steps down only when the raw level has been lower for ``alert_min_dwell_s`` and the
level's thresholds, widened by ``alert_hysteresis``, no longer hold: an alert starts,
escalates and clears, and never flickers. What the board returns (start, escalate, ease,
clear, and the per-tick reports) the core turns into STATUSTEXT and MAVLink COLLISION for a
forwarded GCS (ArduPilot's AP_Avoidance::handle_threat_gcs_notify reports a threat once a
second while it lasts, and a cleared one for a few seconds after: so does the board).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from groundstation.avoid.params import Params


class Level(enum.IntEnum):
    NONE = 0
    ADVISORY = 1
    WARNING = 2
    RESOLUTION = 3


class Event(enum.Enum):
    RISE = "rise"           # the raw level is above the alert's
    SAME = "same"           # at the alert's level (or held by the hysteresis)
    LOWER = "lower"         # below it, dwell not yet served
    DROP = "drop"           # below it for the minimum dwell: step down to the raw level


class Edge(enum.Enum):
    START = "start"
    ESCALATE = "escalate"
    EASE = "ease"           # down a level, still alerting
    CLEAR = "clear"
    KEEP = "keep"


# (level, event) -> what happens. RISE always escalates; DROP steps down; a pair absent from
# the table (SAME, LOWER anywhere; anything at NONE but RISE) keeps its level.
TRANSITIONS: dict[tuple[Level, Event], Edge] = {
    (Level.NONE, Event.RISE): Edge.START,
    (Level.ADVISORY, Event.RISE): Edge.ESCALATE,
    (Level.WARNING, Event.RISE): Edge.ESCALATE,
    (Level.ADVISORY, Event.DROP): Edge.CLEAR,
    (Level.WARNING, Event.DROP): Edge.EASE,
    (Level.RESOLUTION, Event.DROP): Edge.EASE,
}


@dataclass(frozen=True)
class Measure:
    """One pair's geometry at a decision."""
    pair: tuple[int, int]       # (sysid, sysid), lower first
    range_m: float
    t_cpa_s: float              # 0 when the range is opening
    miss_m: float               # predicted horizontal miss at the CPA
    alt_delta_m: float
    speed: float                # the faster aircraft's speed, m/s
    commanding: bool            # the service steers one of the two away from the other


def thresholds(p: Params, speed: float, widen: float = 1.0) -> dict[Level, tuple[float, float]]:
    """(miss distance, time to CPA) per level at ``speed``; ``widen`` > 1 for clearing."""
    v = max(float(speed), 0.0)
    return {Level.ADVISORY: (widen * max(p.alert_advisory_miss_m, p.alert_advisory_miss_s * v), widen * p.alert_advisory_tau),
            Level.WARNING: (widen * max(p.alert_warning_miss_m, p.alert_warning_miss_s * v), widen * p.alert_warning_tau)}


def raw_level(m: Measure, p: Params, widen: float = 1.0) -> Level:
    """The level the geometry alone calls for (``widen``: the thresholds times that)."""
    th = thresholds(p, m.speed, widen)
    level = Level.NONE
    for lv in (Level.ADVISORY, Level.WARNING):
        miss, tau = th[lv]
        if m.range_m < miss or (m.miss_m < miss and m.t_cpa_s <= tau):
            level = lv
    if level >= Level.ADVISORY and m.commanding:
        level = Level.RESOLUTION
    return level


def assess(sysids, x, y, heading, speed, alt, p: Params, commanding_pairs=frozenset()) -> list[Measure]:
    """Every pair close enough to matter: those that could meet the advisory thresholds at
    the fleet's top speed (a k-d tree radius query, as the APF's own neighbour search).
    ``commanding_pairs``: the (sysid, sysid) pairs, lower first, the service is resolving."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    if n < 2:
        return []
    h, v = np.radians(np.asarray(heading, float)), np.asarray(speed, float)
    vmax = float(np.max(v, initial=0.0))
    th = thresholds(p, vmax, p.alert_hysteresis)[Level.ADVISORY]
    reach = th[0] + 2.0 * vmax * th[1]
    pairs = cKDTree(np.column_stack([x, y])).query_pairs(reach, output_type="ndarray")
    out = []
    for i, j in pairs:
        rx, ry = x[j] - x[i], y[j] - y[i]
        vx = v[j] * math.sin(h[j]) - v[i] * math.sin(h[i])
        vy = v[j] * math.cos(h[j]) - v[i] * math.cos(h[i])
        vv = vx * vx + vy * vy
        t = max(0.0, -(rx * vx + ry * vy) / vv) if vv > 1e-9 else 0.0
        a, b = int(sysids[i]), int(sysids[j])
        key = (a, b) if a < b else (b, a)
        out.append(Measure(key, float(math.hypot(rx, ry)), float(t), float(math.hypot(rx + vx * t, ry + vy * t)),
                           float(abs(alt[j] - alt[i])), float(max(v[i], v[j])), key in commanding_pairs))
    return out


class PairAlert:
    """One pair's alert level, changed only through :data:`TRANSITIONS`."""

    def __init__(self, pair):
        self.pair = pair
        self.level = Level.NONE
        self.since = -math.inf          # when the present level was entered
        self.below_since: float | None = None
        self.started = -math.inf
        self.peak = Level.NONE

    def update(self, m: Measure | None, now: float, p: Params) -> tuple[Edge, Level]:
        """The raw level (none if the pair is not measured), the hysteresis and the dwell; the
        edge taken and the level the alert is at after it."""
        raw = Level.NONE if m is None else raw_level(m, p)
        held = Level.NONE if m is None else raw_level(m, p, p.alert_hysteresis)
        if raw > self.level:
            event = Event.RISE
        elif held >= self.level or raw >= self.level:
            event = Event.SAME
        elif now - self.since >= p.alert_min_dwell_s and self.below_since is not None \
                and now - self.below_since >= p.alert_min_dwell_s:
            event = Event.DROP
        else:
            event = Event.LOWER
        if event is Event.LOWER and self.below_since is None:
            self.below_since = now
        if event in (Event.SAME, Event.RISE):
            self.below_since = None
        edge = TRANSITIONS.get((self.level, event), Edge.KEEP)
        if edge is Edge.START or edge is Edge.ESCALATE:
            self.level, self.since, self.below_since = raw, now, None
            if edge is Edge.START:
                self.started, self.peak = now, raw
            self.peak = max(self.peak, raw)
        elif edge is Edge.EASE or edge is Edge.CLEAR:
            # one level at a time, each held for the dwell: a warning clears through an advisory
            self.level = Level(self.level - 1)
            # still below the new level: its dwell below starts now, not at the next decision
            self.since, self.below_since = now, (now if max(raw, held) < self.level else None)
            if self.level is Level.NONE:
                edge = Edge.CLEAR
        return edge, self.level


@dataclass(frozen=True)
class Alert:
    """An alert as the operator sees it (also an edge when ``edge`` is not KEEP)."""
    pair: tuple[int, int]
    level: Level
    edge: Edge
    range_m: float
    t_cpa_s: float
    miss_m: float
    alt_delta_m: float
    commanding: bool
    since: float

    def as_dict(self) -> dict:
        return {"pair": list(self.pair), "level": self.level.name.lower(), "range_m": round(self.range_m, 1),
                "t_cpa_s": round(self.t_cpa_s, 1), "miss_m": round(self.miss_m, 1),
                "alt_delta_m": round(self.alt_delta_m, 1), "commanding": self.commanding,
                "since": round(self.since, 2)}


class AlertBoard:
    """Every pair's machine. ``update`` takes this decision's measures and returns the alerts
    in force (level above NONE), the edges taken, and the pairs cleared within
    ``alert_cleared_report_s`` (still reported, at threat level NONE)."""

    def __init__(self, p: Params):
        self.p = p
        self.pairs: dict[tuple[int, int], PairAlert] = {}
        self.last: dict[tuple[int, int], Measure] = {}
        self.cleared: dict[tuple[int, int], tuple[float, Measure]] = {}

    def update(self, measures: list[Measure], now: float) -> tuple[list[Alert], list[Alert], list[Measure]]:
        by_pair = {m.pair: m for m in measures}
        active, edges = [], []
        for key in set(by_pair) | set(self.pairs):
            m = by_pair.get(key)
            machine = self.pairs.get(key)
            if machine is None:
                if m is None or raw_level(m, self.p) is Level.NONE:
                    continue
                machine = self.pairs[key] = PairAlert(key)
            edge, level = machine.update(m, now, self.p)
            shown = m if m is not None else self.last.get(key)
            if m is not None:
                self.last[key] = m
            a = Alert(key, level, edge, shown.range_m, shown.t_cpa_s, shown.miss_m, shown.alt_delta_m,
                      shown.commanding, machine.started)
            if edge is not Edge.KEEP:
                edges.append(a)
            if level is Level.NONE:
                del self.pairs[key]
                self.last.pop(key, None)
                self.cleared[key] = (now, shown)
            else:
                self.cleared.pop(key, None)
                active.append(a)
        for key in [k for k, (t, _) in self.cleared.items() if now - t > self.p.alert_cleared_report_s]:
            del self.cleared[key]
        active.sort(key=lambda a: (-a.level, a.pair))
        return active, edges, [m for _, m in self.cleared.values()]
