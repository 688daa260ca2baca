"""An aircraft's envelope as the picture sees it: where it may be flown, in local metres.

ArduPilot's fence (libraries/AC_Fence) is the model. An aircraft breaches when it is outside any
inclusion zone, or inside any exclusion zone (``AC_PolyFence_loader::breached``), beyond the
circle of FENCE_RADIUS round home (AC_FENCE_TYPE_CIRCLE), or above FENCE_ALT_MAX or below
FENCE_ALT_MIN (``AC_Fence::check_destination_within_fence``); FENCE_MARGIN is the distance
an autopilot keeps from the boundary (``AC_Fence::get_horizontal_margin``). ArduPlane accepts a
guided target outside the fence (GCS_MAVLINK::handle_mission_item, current=2) and then
breaches and flies FENCE_ACTION (``Plane::fence_check``), so the service keeps its own targets
inside: :meth:`Envelope.path_inside` tests the leg a target commands, and
:func:`inside_bearing` turns a bearing that leaves the envelope to the nearest one that does
not. Pure: numpy arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from groundstation.avoid.geo import wrap180
from groundstation.avoid.predict import toward_goals_turning


def _inside_polygon(x: np.ndarray, y: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule (AP_Math's Polygon_outside, negated), every point against one polygon."""
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    x = np.asarray(x, float)[..., None]
    y = np.asarray(y, float)[..., None]
    crosses = ((py > y) != (qy > y)) & (x < (qx - px) * (y - py) / np.where(qy != py, qy - py, np.inf) + px)
    return (np.count_nonzero(crosses, axis=-1) % 2) == 1


def _edge_distance(x: np.ndarray, y: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Each point's distance to the polygon's boundary (its nearest edge)."""
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    x = np.asarray(x, float)[..., None]
    y = np.asarray(y, float)[..., None]
    ex, ey = qx - px, qy - py
    length2 = np.maximum(ex * ex + ey * ey, 1e-12)
    s = np.clip(((x - px) * ex + (y - py) * ey) / length2, 0.0, 1.0)
    return np.min(np.hypot(x - (px + s * ex), y - (py + s * ey)), axis=-1)


@dataclass
class Envelope:
    """Where one aircraft may fly. Polygons are (n, 2) arrays of local (x, y) metres; circles
    (x, y, r). ``margin``: FENCE_MARGIN, kept from every boundary; ``alt_min``/``alt_max``: m
    above home (None: no bound)."""

    inclusion: list = field(default_factory=list)
    exclusion: list = field(default_factory=list)
    inclusion_circles: list = field(default_factory=list)
    exclusion_circles: list = field(default_factory=list)
    margin: float = 0.0
    alt_min: float | None = None
    alt_max: float | None = None

    @property
    def horizontal(self) -> bool:
        return bool(self.inclusion or self.exclusion or self.inclusion_circles or self.exclusion_circles)

    def inside(self, x, y) -> np.ndarray:
        """Each point inside every inclusion zone and outside every exclusion zone, by at least
        ``margin`` from each boundary."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = np.ones(np.broadcast(x, y).shape, bool)
        m = self.margin
        for poly in self.inclusion:
            ok &= _inside_polygon(x, y, poly) & (_edge_distance(x, y, poly) >= m)
        for poly in self.exclusion:
            ok &= ~_inside_polygon(x, y, poly) & (_edge_distance(x, y, poly) >= m)
        for cx, cy, r in self.inclusion_circles:
            ok &= np.hypot(x - cx, y - cy) <= r - m
        for cx, cy, r in self.exclusion_circles:
            ok &= np.hypot(x - cx, y - cy) >= r + m
        return ok

    def boundary(self, x: float, y: float) -> tuple[float, float, float]:
        """(room, ux, uy) at one point: how far inside the envelope it is (metres to the nearest
        boundary less ``margin``; negative outside) and the unit vector from that boundary into
        the allowed side. (inf, 0, 0) with no horizontal zone."""
        best = (np.inf, 0.0, 0.0)
        m = self.margin
        pt = np.array([[x, y]], float)
        for polys, keep_inside in ((self.inclusion, True), (self.exclusion, False)):
            for poly in polys:
                px, py = poly[:, 0], poly[:, 1]
                ex, ey = np.roll(px, -1) - px, np.roll(py, -1) - py
                s = np.clip(((x - px) * ex + (y - py) * ey) / np.maximum(ex * ex + ey * ey, 1e-12), 0.0, 1.0)
                qx, qy = px + s * ex, py + s * ey
                k = int(np.argmin(np.hypot(x - qx, y - qy)))
                vx, vy = x - qx[k], y - qy[k]
                d = float(np.hypot(vx, vy))
                inside = bool(_inside_polygon(pt[:, 0], pt[:, 1], poly)[0])
                # the side the point is on is the allowed one when it is inside an inclusion or
                # outside an exclusion: from the edge toward the point; else away from it
                sign = 1.0 if inside == keep_inside else -1.0
                room = sign * d - m
                if room < best[0]:
                    u = (sign * vx / d, sign * vy / d) if d > 1e-9 else (0.0, 0.0)
                    best = (room, *u)
        for circles, keep_inside in ((self.inclusion_circles, True), (self.exclusion_circles, False)):
            for cx, cy, r in circles:
                vx, vy = x - cx, y - cy
                d = float(np.hypot(vx, vy))
                room = (r - d if keep_inside else d - r) - m
                if room < best[0]:
                    sign = -1.0 if keep_inside else 1.0          # toward the centre, or away from it
                    best = (room, sign * vx / d, sign * vy / d) if d > 1e-9 else (room, 0.0, 0.0)
        return best

    def path_inside(self, x0, y0, bearing_deg, dist, steps: int = 8) -> np.ndarray:
        """The straight leg from (x0, y0) on ``bearing_deg`` for ``dist`` m stays inside, sampled
        at ``steps`` points (the target's own included): what a guided target makes it fly."""
        b = np.radians(np.asarray(bearing_deg, float))
        f = np.linspace(1.0 / steps, 1.0, steps)
        d = np.asarray(dist, float)[..., None] * f
        xs = np.asarray(x0, float)[..., None] + d * np.sin(b)[..., None]
        ys = np.asarray(y0, float)[..., None] + d * np.cos(b)[..., None]
        return self.inside(xs, ys).all(axis=-1)

    def clamp_alt(self, alt: float) -> float:
        """An altitude within the band (FENCE_ALT_MIN + margin .. FENCE_ALT_MAX - margin)."""
        if self.alt_max is not None:
            alt = min(alt, self.alt_max - self.margin)
        if self.alt_min is not None:
            alt = max(alt, self.alt_min + self.margin)
        return alt


def walls(envelopes: list | None, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row (n,): its room inside its envelope (``Envelope.boundary``; inf for a row with no
    horizontal zone) and the unit vector away from its nearest boundary."""
    n = len(x)
    room, ux, uy = np.full(n, np.inf), np.zeros(n), np.zeros(n)
    for k, env in enumerate(envelopes or []):
        if env is not None and env.horizontal:
            room[k], ux[k], uy[k] = env.boundary(float(x[k]), float(y[k]))
    return room, ux, uy


def inside_bearing(env: Envelope, x0: float, y0: float, bearing: float, dist: float,
                   step_deg: float = 15.0, flight: tuple | None = None, target_from: tuple | None = None) -> float | None:
    """``bearing`` if its leg stays inside; else the nearest bearing (turning either way, in
    ``step_deg`` steps) whose leg does; None when none does.

    ``flight`` (heading deg, speed m/s, turn rate deg/s, Params): the leg is the one the
    aircraft flies to the target, turning from its heading as the live airframe turns
    (``predict.toward_goals_turning``), sampled each second until it is there, not the
    straight line: an aircraft heading for the edge needs its turn's room inside (on ArduPlane
    SITL a target 18 m inside the fence was reached only after a breach, the aircraft swinging
    out on its turn to it). None again when no flown path stays inside: no target is to be sent
    (an aircraft on its mission is not taken; one held keeps the target it has).

    ``target_from`` (x, y): where the target is measured from, when not where the flight starts
    (the core places a target from the aircraft's fix, and predicts its flight from where it
    will be when the command lands). One row of :func:`inside_bearings`."""
    if flight is None:
        bearings = _candidates(np.array([float(bearing)]), step_deg)[0]
        n = len(bearings)
        ok = env.path_inside(np.full(n, x0), np.full(n, y0), bearings, np.full(n, dist))
        k = np.flatnonzero(ok)
        return float(bearings[k[0]]) if len(k) else None
    heading, speed, rate, p = flight
    tx, ty = target_from if target_from is not None else (x0, y0)
    b = inside_bearings([env], [x0], [y0], [bearing], [dist], [heading], [speed], [rate], p, [tx], [ty], step_deg)[0][0]
    return None if np.isnan(b) else float(b)


def inside_each(envs: list):
    """A test of points one per row, each against its own row's envelope (``envs[k]``): a
    function (x, y) -> bool array. Rows sharing an envelope object are tested in one call."""
    groups: dict = {}
    for k, env in enumerate(envs):
        groups.setdefault(id(env), (env, []))[1].append(k)
    groups = [(env, np.asarray(rows, dtype=np.intp)) for env, rows in groups.values()]

    def inside(x, y) -> np.ndarray:
        ok = np.empty(len(envs), bool)
        for env, rows in groups:
            ok[rows] = env.inside(x[rows], y[rows])
        return ok
    return inside


def _candidates(bearing: np.ndarray, step_deg: float) -> np.ndarray:
    """(n, m): each row's bearing, then step_deg either side of it, then twice that ... to 180."""
    offsets = np.concatenate([[0.0], np.repeat(np.arange(step_deg, 180.0 + 1e-9, step_deg), 2)
                              * np.tile([1.0, -1.0], int(round(180.0 / step_deg)))])
    return np.mod(np.asarray(bearing, float)[:, None] + offsets[None, :], 360.0)


def inside_bearings(envs: list, x0, y0, bearing, dist, heading, speed, rate, p, tx, ty,
                    step_deg: float = 15.0, dist_min=None, lengths: int = 3,
                    clearance: float = 0.0, prefer=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inside_bearing` with a flight, for every row at once (each row its own envelope
    ``envs[k]``, aircraft at (x0, y0) on ``heading`` at ``speed`` turning at ``rate``, its target
    ``dist`` from (tx, ty) on ``bearing``): every candidate bearing of every row flown in one set
    of arrays, a second at a time, rows that are there already standing still. Row for row the
    same arithmetic as one row alone: the live decision needs it for every steered aircraft in a
    fenced field each tick.

    ``clearance`` (a number, or (n,)): m the target itself keeps inside the envelope beyond its margin.

    ``dist_min`` (n,), optional: each bearing is tried at ``lengths`` target distances, from
    ``dist`` down to ``dist_min``, before the next bearing is: near a fence the field's bearing
    is kept and its target brought in, where a target a whole ``lookahead_s`` out would leave
    the envelope. No bearing more than ``p.fence_ask_max`` off the heading is taken (the way
    the aircraft turns to it is a near thing). Returns (bearing, distance), each (n,), nan where
    no flown path stays inside."""
    n = len(envs)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    brg = _candidates(np.asarray(bearing, float), step_deg)                 # (n, b)
    dist = np.asarray(dist, float)
    lo = dist if dist_min is None else np.minimum(np.asarray(dist_min, float), dist)
    k = 1 if dist_min is None else max(1, int(lengths))
    lens = dist[:, None] - (dist - lo)[:, None] * np.linspace(0.0, 1.0, k)[None, :]   # (n, k): longest first
    b = brg.shape[1]
    cand = np.repeat(brg, k, axis=1)                                        # (n, b * k): bearing-major
    leng = np.tile(lens, (1, b))
    m = cand.shape[1]
    rep = (lambda a: np.repeat(np.asarray(a, float), m))
    speed = np.maximum(np.asarray(speed, float), 1.0)
    gx = (np.asarray(tx, float)[:, None] + leng * np.sin(np.radians(cand))).ravel()
    gy = (np.asarray(ty, float)[:, None] + leng * np.cos(np.radians(cand))).ravel()
    x, y, h, r, v = rep(x0), rep(y0), rep(heading), rep(rate), np.repeat(speed, m)
    steps = np.maximum(np.ceil(leng.ravel() / v).astype(int), 1)
    inside = inside_each([env for env in envs for _ in range(m)])
    goal_inside = inside
    clear = np.broadcast_to(np.asarray(clearance, float), (n,))
    if (clear > 0).any():
        # the target itself keeps a clearance from the fence beyond FENCE_MARGIN: a target re-sent
        # each second on a new bearing, and a late fix, swing the flight wider than one target's
        # (the flight to it keeps FENCE_MARGIN: an aircraft flying close to the edge can be steered)
        shrunk: dict = {}
        for e, c in zip(envs, clear.tolist()):
            shrunk.setdefault((id(e), c), replace(e, margin=e.margin + max(c, 0.0)))
        goal_inside = inside_each([shrunk[(id(e), c)] for e, c in zip(envs, clear.tolist()) for _ in range(m)])

    first_out = np.where(goal_inside(gx, gy), steps + 1, 0)        # a target outside is worst
    for s in range(1, int(steps.max()) + 1):
        flying = s <= steps
        x, y, h, r = toward_goals_turning(x, y, h, r, v, gx, gy, flying.astype(float), p)
        out = ~inside(x, y) & (first_out > s) & flying
        first_out = np.where(out, s, first_out)
    fence_ok = (first_out == steps + 1).reshape(n, m)
    # nor a target so far round that the way the aircraft turns to it is a near thing (params.py
    # fence_ask_max): it is flown either way, and only one was predicted
    turn = wrap180(cand - np.asarray(heading, float)[:, None])
    ok = fence_ok & (np.abs(turn) <= p.fence_ask_max)
    pick = np.argmax(ok, axis=1)
    # the asked bearing's flight stays inside, but it is too far round: the nearest inside one
    # on the side it turns to, so the turn flown is the one the decision predicted (a reversal
    # asked a second at a time is flown as a turn at full rate that way, not straight on)
    far = fence_ok[:, :k].any(axis=1) & ~ok[:, :k].any(axis=1)
    side = np.where(turn[:, :1] >= 0.0, 1.0, -1.0)
    dev_asked = np.abs(wrap180(cand - brg[:, :1]))
    same = np.where(ok & (turn * side >= 0.0), dev_asked, np.inf)
    on_side = far & np.isfinite(same).any(axis=1)
    pick = np.where(on_side, np.argmin(same, axis=1), pick)
    if prefer is not None:
        # where the asked bearing itself cannot be flown at any length (its flight leaves the
        # fence), the inside one nearest the bearing already being flown (``prefer``, its last
        # target's; nan: none): asked afresh each decision, the nearest to a field bearing
        # pointing at the edge fell on one side and then the other, and the aircraft, its
        # autopilot slow to roll in, flew on straight between the two into the fence
        pref = np.asarray(prefer, float)
        dev = np.where(ok, np.abs(wrap180(cand - np.where(np.isfinite(pref), pref, 0.0)[:, None])), np.inf)
        use = np.isfinite(pref) & ~fence_ok[:, :k].any(axis=1)
        pick = np.where(use, np.argmin(dev, axis=1), pick)
    any_ok = ok.any(axis=1)
    rows = np.arange(n)
    return (np.where(any_ok, cand[rows, pick], np.nan), np.where(any_ok, leng[rows, pick], np.nan))
