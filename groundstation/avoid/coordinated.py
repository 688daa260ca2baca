"""Coordinated avoidance (issue 17): one joint choice of manoeuvres per cluster of conflicts.

The paper's field (and ``tuned``) computes each aircraft's push as if it decided alone. The
service is not alone: it sees and commands every aircraft, so it can choose a consistent set
of manoeuvres for everyone in an encounter and check each set against everyone's predicted
flight. Pure and deterministic, like ``apf.step``: fleet arrays and the last decision in, the
decision out; every constant is a ``coord_*`` field of :class:`Params`.

One decision:

1. **Candidates.** Every controlled aircraft gets the same menu of manoeuvres (``candidates``):
   fly to its waypoint (column ``NOMINAL``); hold ``tuned``'s bearing (``TUNED``); keep last
   decision's choice (``LAST``); hold the present heading turned by k * ``coord_offset_step``
   for the whole horizon, or for ``coord_t_return`` s and then fly to the waypoint. An aircraft
   we cannot command (ADS-B traffic, a lost or stale track) has one: its prediction.
2. **Prediction** (``rollout``): every candidate of every aircraft flown over
   ``coord_horizon`` in ``coord_dt`` steps by the 1 Hz world's kinematics (constant speed, the
   heading turned at most ``dtheta_max`` a second, as ``simlink.fake.airframe.step``; live, the
   sized ``dtheta_max`` and each aircraft's own speed), array-at-a-time over (aircraft,
   candidate). Flying to the waypoint follows ``tuned``'s rules: straight on when the waypoint
   lies inside the turn circle (4.3.5, ``tuned_loop_straight``).
3. **Clusters.** Pairs within reach (a k-d tree query: no pair farther apart than both
   closing head-on over the horizon can come close) whose nominal flights come within
   ``coord_d_safe`` (plus both uncertainty pads, ``Fleet.pad``) are conflicts; a cluster is a
   connected component of them. Clusters are solved most urgent first.
4. **Joint search** per cluster (``_solve``): a pair's cost table over (candidate, candidate)
   sums, per prediction step, the collision zone's, the conflict zone's and a quadratic margin's
   costs of its separation (so a conflict costs per second, as the original evaluator counts
   it); with ``coord_w_lost`` the same costs again for each aircraft's candidate delayed by a
   lost command (it keeps its last commanded bearing for ``coord_t_lost`` s), the worse of the
   two. Each aircraft adds its mission progress (distance to the waypoint at the horizon) and a
   stability cost (turning away from last decision's target bearing). Clusters of up to
   ``coord_exhaustive`` aircraft are searched exhaustively; larger ones by iterated best
   response from the best of all-nominal, all-tuned and all-last, so the choice never costs
   more than tuned's under the model. A manoeuvre that creates a conflict with an aircraft
   outside the cluster pulls that aircraft in, and the cluster is solved again.
5. **Budget.** The work (pair x candidate x candidate x step evaluations) is counted; a cluster
   that would take the tick past ``coord_budget`` flies ``tuned``'s decision, as do all after it.
   Counting work rather than time keeps the decision deterministic.

``oracle_min_separation`` replays a plan against the same flight model, one aircraft and one
small time step at a time in plain Python: the slow, obviously correct check the tests use.

Size: over the 600-line file limit on purpose: the planner and its plain-Python oracle
(``oracle_min_separation``, the reference the tests hold the vectorised planner to) are kept in
one file so that a change to one is read beside the other.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from groundstation.avoid import apf, predict
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.geo import compass, wrap180
from groundstation.avoid.params import Params

NOMINAL, TUNED, LAST = 0, 1, 2


def n_steps(p: Params) -> int:
    return max(1, int(math.ceil(p.coord_horizon / p.coord_dt - 1e-9)))


def pair_reach(fleet: Fleet, p: Params, d_safe: float) -> float:
    """The farthest apart two aircraft can be now and still come within ``d_safe`` (plus both
    uncertainty pads) over the horizon: both closing head-on at the fleet's top speed."""
    v = p.d_onesec if fleet.speed is None else float(np.max(fleet.speed, initial=p.d_onesec))
    return 2.0 * v * n_steps(p) * p.coord_dt + d_safe + 2.0 * float(np.max(fleet.pad, initial=0.0))


def offsets(p: Params) -> np.ndarray:
    return p.coord_offset_step * np.arange(-p.coord_offset_n, p.coord_offset_n + 1, dtype=float)


def candidates(fleet: Fleet, state: APFState, tuned_bearing: np.ndarray, p: Params):
    """(target, hold), each (n, M): the bearing each candidate holds (nan: fly to the waypoint)
    and for how many seconds before flying to the waypoint (inf: all the horizon)."""
    n = len(fleet)
    h = fleet.heading
    off = offsets(p)
    # last decision's plan, one decision period on: a returning manoeuvre whose hold has run
    # out is flying to its waypoint again
    last_h = state.hold - 1.0 / p.decision_hz
    keep = np.isfinite(state.target) & (last_h > 1e-9)
    last_t = np.where(keep, state.target, np.nan)
    last_h = np.where(keep, last_h, 0.0)
    cols_t = [np.full(n, np.nan), tuned_bearing, last_t]
    cols_h = [np.zeros(n), np.full(n, np.inf), last_h]
    for hold in ([np.inf] + ([p.coord_t_return] if p.coord_t_return > 0 else [])):
        for o in off:
            cols_t.append(np.mod(h + o, 360.0))
            cols_h.append(np.full(n, hold))
    return np.column_stack(cols_t), np.column_stack(cols_h)


def rollout(fleet: Fleet, target: np.ndarray, hold: np.ndarray, p: Params, pre: np.ndarray | None = None,
            pre_s: float = 0.0):
    """Fly every candidate of every row over the horizon.

    ``target``, ``hold``: (n, M) as ``candidates``. ``pre`` (n,): a bearing flown for the first
    ``pre_s`` seconds whatever the candidate (a lost command: the last one stays in force;
    nan: none yet, the row flies to its waypoint). Returns x, y, heading, each (n, M, K + 1),
    index 0 being now, and ``reached`` (n, M): the waypoint reached within the horizon.
    """
    n, m = target.shape
    k_steps = n_steps(p)
    dt = p.coord_dt
    turn = p.dtheta_max * dt
    v = (np.full(n, p.d_onesec) if fleet.speed is None else np.asarray(fleet.speed, float))[:, None] * dt
    x = np.repeat(fleet.x[:, None], m, axis=1).astype(float)
    y = np.repeat(fleet.y[:, None], m, axis=1).astype(float)
    h = np.repeat(fleet.heading[:, None], m, axis=1).astype(float)
    has = (np.isfinite(fleet.wx) & np.isfinite(fleet.wy))[:, None]
    wx = np.where(has, fleet.wx[:, None], 0.0)
    wy = np.where(has, fleet.wy[:, None], 0.0)
    # a row circling its point (Fleet.loiter) never reaches it
    circling = np.zeros((n, 1), bool) if fleet.loiter is None else (np.isfinite(fleet.loiter)[:, None] & has)
    to_reach = has & ~circling
    # only commanded aircraft follow a plan; the others fly their prediction (column 0's rule)
    reached = to_reach & (np.hypot(wx - x, wy - y) < p.d_thres)
    out_x = np.empty((n, m, k_steps + 1))
    out_y = np.empty_like(out_x)
    out_h = np.empty_like(out_x)
    out_x[..., 0], out_y[..., 0], out_h[..., 0] = x, y, h
    free = np.isnan(target)
    lagged = p.nav_gain > 0
    # deg/s: the lagged turn's rate, from the turn each aircraft is in (wings level if not known)
    rate = np.zeros_like(h) if fleet.turn_rate is None else np.repeat(fleet.turn_rate[:, None], m, axis=1).astype(float)
    radius = None if fleet.loiter is None else fleet.loiter[:, None]
    for k in range(k_steps):
        t = k * dt
        want_wp = wanted_to_waypoint(x, y, h, wx, wy, has & ~reached, p)
        if radius is not None:
            want_wp = np.where(circling, loiter_bearing(x, y, wx, wy, radius), want_wp)
        want = np.where(free | (t >= hold - 1e-9), want_wp, target)
        if pre is not None and t < pre_s - 1e-9:
            # the last command stays in force; nan: none yet, the row flies to its waypoint
            want = np.where(np.isfinite(pre)[:, None], pre[:, None], want_wp)
        if lagged:
            x, y, h, rate = predict.lagged_turn(x, y, h, rate, want, v / dt, dt, p)
        else:
            h = np.mod(h + np.clip(wrap180(want - h), -turn, turn), 360.0)
            rad = np.radians(h)
            x = x + v * np.sin(rad)
            y = y + v * np.cos(rad)
        reached |= to_reach & (np.hypot(wx - x, wy - y) < p.d_thres)
        out_x[..., k + 1], out_y[..., k + 1], out_h[..., k + 1] = x, y, h
    return out_x, out_y, out_h, reached


def loiter_bearing(x, y, cx, cy, radius):
    """The bearing flown to circle (cx, cy) at |radius| (positive: clockwise), as ArduPlane's
    L1 loiter does in effect (AP_L1_Control::update_loiter: capture toward the centre from far
    out, then the circle's tangent): at the centre from twice the radius out or more, along the
    tangent on the circle, straight out from its centre."""
    r = np.maximum(np.abs(radius), 1.0)
    d = np.hypot(cx - x, cy - y)
    off = 90.0 * (1.0 - np.clip(2.0 * (d - r) / r, -1.0, 1.0))
    return np.mod(compass(cx - x, cy - y) - np.sign(radius) * off, 360.0)


def wanted_to_waypoint(x, y, h, wx, wy, to_wp, p: Params):
    """The bearing flown to the waypoint (the heading held where ``to_wp`` is False), with
    tuned_loop_straight (4.3.5): the waypoint inside the turn circle, fly straight until
    turning would reach it, as apf.step does in tuned mode."""
    dxw, dyw = wx - x, wy - y
    dd = np.hypot(dxw, dyw)
    want_wp = np.where(to_wp, compass(dxw, dyw), h)
    ask = wrap180(want_wp - h)
    side = np.where(ask >= 0, 1.0, -1.0)
    c_brg = np.radians(h + side * p.loop_centre_angle)
    cx = x + p.r_hexadecagon * np.sin(c_brg)
    cy = y + p.r_hexadecagon * np.cos(c_brg)
    inside = to_wp & (dd <= p.d_loopmax) & (np.abs(ask) > p.dtheta_max) & \
        (np.hypot(wx - cx, wy - cy) <= p.r_unreachable)
    return np.where(inside, h, want_wp)


def step_separation(ax, ay, bx, by, continuous: bool):
    """Separation per step between two broadcastable trajectories (..., K + 1): (..., K), the
    closest approach within each step (both fly straight within a step) or at its end."""
    rx, ry = ax - bx, ay - by
    if not continuous:
        return np.hypot(rx[..., 1:], ry[..., 1:])
    r0x, r0y = rx[..., :-1], ry[..., :-1]
    drx, dry = rx[..., 1:] - r0x, ry[..., 1:] - r0y
    dd = drx * drx + dry * dry
    s = np.clip(-(r0x * drx + r0y * dry) / np.where(dd > 1e-12, dd, 1.0), 0.0, 1.0)
    return np.hypot(r0x + s * drx, r0y + s * dry)


def step_cost(d, pad, p: Params):
    """Cost of each predicted step's separation ``d`` (pad: both aircraft's uncertainty)."""
    c = p.coord_w_collision * (d < p.d_collision + pad) + p.coord_w_conflict * (d < p.d_conflict + pad)
    ramp = np.clip((p.coord_d_safe + pad - d) / p.coord_d_safe, 0.0, None)
    return c + p.coord_w_sep * ramp * ramp


def trajectory_cost(ax, ay, bx, by, pad, reach, p: Params) -> np.ndarray:
    """Summed ``step_cost`` of E pairs of trajectories (E, K + 1): the same as
    ``step_cost(step_separation(...)).sum(-1)``, computed only at the steps that can cost.

    ``reach`` (E,): how far the two can close within one step (both speeds times coord_dt). A
    step whose two ends are both farther apart than coord_d_safe + pad + reach / 2 cannot come
    within coord_d_safe + pad in between (the relative motion is straight within a step), so
    it costs nothing and its closest approach is not computed."""
    e = len(ax)
    rx, ry = ax - bx, ay - by
    thr = (p.coord_d_safe + pad)[:, None]
    if not p.coord_continuous:
        dd = np.hypot(rx, ry)[:, 1:]
        hit = dd < thr
        ee, kk = np.nonzero(hit)
        return np.bincount(ee, weights=step_cost(dd[ee, kk], pad[ee], p), minlength=e)
    # which steps can cost: first by squared distances against a bound a part in 10^9 wide
    # (no hypot over every step), then exactly as stated above on those alone, so the steps
    # taken are the same to the last bit
    sq = rx * rx + ry * ry
    bound = (thr + reach[:, None] / 2.0) * (1.0 + 1e-9)
    k1 = rx.shape[1]
    # the steps that pass, as flat indices: into the (E, K) steps and into the (E, K + 1) points
    fs = np.flatnonzero(np.minimum(sq[:, :-1], sq[:, 1:]) < bound * bound)
    ee = fs // (k1 - 1)
    f0 = fs + ee
    rxf, ryf = rx.ravel(), ry.ravel()
    r0x, r0y, r1x, r1y = rxf.take(f0), ryf.take(f0), rxf.take(f0 + 1), ryf.take(f0 + 1)
    if len(ee):
        lo = np.minimum(np.hypot(r0x, r0y), np.hypot(r1x, r1y)) - reach[ee] / 2.0
        keep = lo < thr[ee, 0]
        ee, r0x, r0y, r1x, r1y = ee[keep], r0x[keep], r0y[keep], r1x[keep], r1y[keep]
    if len(ee) == 0:
        return np.zeros(e)
    drx, dry = r1x - r0x, r1y - r0y
    den = drx * drx + dry * dry
    sf = np.clip(-(r0x * drx + r0y * dry) / np.where(den > 1e-12, den, 1.0), 0.0, 1.0)
    dmin = np.hypot(r0x + sf * drx, r0y + sf * dry)
    return np.bincount(ee, weights=step_cost(dmin, pad[ee], p), minlength=e)


class _Plan:
    """The per-tick workspace: predictions, pairs, their tables, the choice per row."""

    def __init__(self, fleet: Fleet, state: APFState, tuned: apf.Decision, p: Params):
        self.fleet, self.p, self.tuned, self.state = fleet, p, tuned, state
        n = len(fleet)
        self.target, self.hold = candidates(fleet, state, tuned.bearing, p)
        self.m = self.target.shape[1]
        self.lost = p.coord_w_lost > 0
        # what a row flies if this decision's command is lost: its last commanded bearing; one
        # never commanded (nan: a new track, the first decision of a launch) keeps flying its
        # mission, as an aircraft in AUTO does when the GUIDED change never arrives (holding
        # its heading instead planned the launched pair of apf_8_500m_2, turning into each
        # other, as if a lost command stopped the turn)
        self.pre = state.commanded.astype(float)
        # every row's own flight first (column 0), copied to every column: a row's other
        # candidates are flown only once it is in or beside a cluster (expand)
        x, y, h, r = rollout(fleet, self.target[:, :1], self.hold[:, :1], p)
        self.x, self.y, self.h = (np.repeat(a, self.m, axis=1) for a in (x, y, h))
        self.reached = np.repeat(r, self.m, axis=1)
        # every row's lost-command flight likewise, but only once a table needs it (_lost_flights):
        # a tick with no predicted conflict never does
        self.lx = self.ly = None
        self.active = np.zeros(n, bool)
        self.unary = None
        self.reach = pair_reach(fleet, p, p.coord_d_safe)
        i, j = apf.candidate_pairs(fleet.x, fleet.y, self.reach)
        # only pairs that can come close vertically too (issue 19; every pair in the flat world)
        keep = (i < j) & apf.vertical_threat(fleet, i, j, p)
        self.i, self.j = i[keep], j[keep]
        order = np.lexsort((self.j, self.i))           # a fixed order: determinism
        self.i, self.j = self.i[order], self.j[order]
        self.pad = fleet.pad[self.i] + fleet.pad[self.j]
        self.choice = np.zeros(n, dtype=np.intp)
        self.work = 0.0
        self.v = np.full(n, p.d_onesec) if fleet.speed is None else np.asarray(fleet.speed, float)
        self.tables: dict[int, np.ndarray] = {}
        self.have = np.zeros(len(self.i), bool)       # pairs whose table is in self.tables
        self._zero = np.zeros((self.m, self.m))
        self._env = None

    def expand(self, rows: np.ndarray) -> None:
        """Fly every candidate of ``rows`` (the clusters' members, and a row pulled into one).
        A row outside every cluster is never chosen for: it flies its own flight (column 0),
        and its pairs with the members need only that column of their tables. A table computed
        while one of its rows flew one column is computed again once that row is expanded."""
        rows = np.unique(rows)
        rows = rows[~self.active[rows]]
        if len(rows):
            new = np.zeros(len(self.fleet), bool)
            new[rows] = True
            stale = np.flatnonzero(self.have & (new[self.i] | new[self.j]))
            for q1 in stale.tolist():
                del self.tables[q1]
            self.have[stale] = False
            self._lost_flights()
            p, sub = self.p, self.fleet.subset(rows)
            x, y, h, r = rollout(sub, self.target[rows], self.hold[rows], p)
            self.x[rows], self.y[rows], self.h[rows], self.reached[rows] = x, y, h, r
            if self.lost:
                lx, ly, _, _ = rollout(sub, self.target[rows], self.hold[rows], p, pre=self.pre[rows],
                                       pre_s=p.coord_t_lost)
                self.lx[rows], self.ly[rows] = lx, ly
            self.active[rows] = True
        # a row's costs and envelope are its own: only the rows just expanded change
        if self.unary is None:
            self.unary = self._unary(np.arange(len(self.fleet)))
            self.unary[~self.active, 1:] = np.inf
        elif len(rows):
            self.unary[rows] = self._unary(rows)
        if self._env is not None and len(rows):
            cx, cy, r = self._env
            cx[rows], cy[rows], r[rows] = self._row_envelopes(rows)

    def _lost_flights(self) -> None:
        """Every row's own flight (column 0) if this decision's command is lost, copied to every
        column, as __init__ does for the flights themselves."""
        if self.lost and self.lx is None:
            lx, ly, _, _ = rollout(self.fleet, self.target[:, :1], self.hold[:, :1], self.p, pre=self.pre,
                                   pre_s=self.p.coord_t_lost)
            self.lx, self.ly = np.repeat(lx, self.m, axis=1), np.repeat(ly, self.m, axis=1)

    def _unary(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), M): each row's own cost of each candidate, its mission progress and its
        stability; inf where infeasible. A row's costs are its own alone."""
        p, f, state = self.p, self.fleet, self.state
        wx, wy, x0, y0, hd = f.wx[rows], f.wy[rows], f.x[rows], f.y[rows], f.heading[rows]
        target = self.target[rows]
        has = np.isfinite(wx) & np.isfinite(wy)
        end_x, end_y = self.x[rows, :, -1], self.y[rows, :, -1]
        d_end = np.where(self.reached[rows], 0.0, np.hypot(np.where(has, wx, 0.0)[:, None] - end_x,
                                                           np.where(has, wy, 0.0)[:, None] - end_y))
        v = p.d_onesec if f.speed is None else np.asarray(f.speed, float)[rows]
        # (an aircraft standing still, on the ground, has no flight to make progress along)
        flight = np.maximum(np.broadcast_to(v * p.coord_horizon, (len(rows),)), 1e-6)[:, None]
        progress = np.where(has[:, None], (d_end - d_end[:, :1]) / flight, 0.0)
        attr = np.where(has, compass(np.where(has, wx, 0.0) - x0, np.where(has, wy, 0.0) - y0), hd)
        ref = np.where(np.isfinite(state.target[rows]), state.target[rows], attr)
        brg = np.where(np.isnan(target), attr[:, None], target)
        stab = np.abs(wrap180(brg - ref[:, None])) / 180.0
        u = p.coord_w_progress * progress + p.coord_w_stability * stab
        u[~f.controlled[rows], 1:] = np.inf
        # keeping last decision's choice when there was none is flying to the waypoint
        u[np.isnan(target[:, LAST]), LAST] = np.inf
        if f.envelopes is not None:
            # a manoeuvre whose flight over the horizon leaves the aircraft's envelope is
            # infeasible (ArduPlane flies FENCE_ACTION on the breach: Plane::fence_check); its
            # own mission (column 0) is its autopilot's, and stays the fallback
            for r in np.flatnonzero(self.active[rows] & f.controlled[rows]):
                k = int(rows[r])
                env = f.envelopes[k]
                if env is not None and env.horizontal:
                    # and keeps fence_flight_clearance beyond the margin (half the room it has now at most)
                    c = min(p.fence_flight_clearance, 0.5 * max(env.boundary(float(f.x[k]), float(f.y[k]))[0], 0.0))
                    if c > 0:
                        env = replace(env, margin=env.margin + c)
                    out = ~env.inside(self.x[k], self.y[k]).all(axis=-1)
                    out[0] = False
                    u[r, out] = np.inf
        return u

    # -- pair tables ----------------------------------------------------------------------
    def nominal_separation(self) -> np.ndarray:
        """(P, K) the separation per step of every pair in reach, both flying column 0."""
        i, j = self.i, self.j
        return step_separation(self.x[i, 0], self.y[i, 0], self.x[j, 0], self.y[j, 0], self.p.coord_continuous)

    def _envelopes(self):
        """Per row and step, a circle holding every candidate's predicted position (and every
        lost-command variant's): its centre (n, K + 1, 2) and radius (n, K + 1). A row not
        expanded flies its one prediction: its circle is that point (lost variant aside)."""
        self._lost_flights()
        rows = np.flatnonzero(self.active)
        cx, cy = self.x[:, 0].copy(), self.y[:, 0].copy()
        r = np.zeros_like(cx)
        if self.lost:
            r = np.hypot(self.lx[:, 0] - cx, self.ly[:, 0] - cy)
        if len(rows):
            cx[rows], cy[rows], r[rows] = self._row_envelopes(rows)
        return cx, cy, r

    def _row_envelopes(self, rows: np.ndarray):
        """``_envelopes`` of expanded ``rows``: over their feasible candidates."""
        xs = [self.x] + ([self.lx] if self.lost else [])
        ys = [self.y] + ([self.ly] if self.lost else [])
        ax = np.concatenate([a[rows] for a in xs], axis=1)
        ay = np.concatenate([a[rows] for a in ys], axis=1)
        ok = np.concatenate([np.isfinite(self.unary[rows])] * len(xs), axis=1)[..., None]
        ex = (np.where(ok, ax, -np.inf).max(axis=1) + np.where(ok, ax, np.inf).min(axis=1)) / 2.0
        ey = (np.where(ok, ay, -np.inf).max(axis=1) + np.where(ok, ay, np.inf).min(axis=1)) / 2.0
        return ex, ey, np.where(ok, np.hypot(ax - ex[:, None], ay - ey[:, None]), 0.0).max(axis=1)

    def could_conflict(self, q: np.ndarray) -> np.ndarray:
        """False where no candidate of either aircraft of pair q can come within coord_d_safe
        (plus pads) of any of the other's: its table is zero and need not be computed. Within
        a step each point lies within max(r0, r1) of its centre, which moves straight too."""
        if self._env is None:
            self._env = self._envelopes()
        cx, cy, r = self._env
        i, j = self.i[q], self.j[q]
        d = step_separation(cx[i], cy[i], cx[j], cy[j], True)
        ri = np.maximum(r[i, :-1], r[i, 1:])
        rj = np.maximum(r[j, :-1], r[j, 1:])
        bound = np.min(d - ri - rj, axis=1, initial=np.inf)
        return ~(bound >= self.p.coord_d_safe + self.pad[q])        # nan: compute it

    def _missing(self, q: np.ndarray) -> np.ndarray:
        todo = q[~self.have[q]]
        if len(todo) == 0:
            return todo
        maybe = self.could_conflict(todo)
        for k in todo[~maybe].tolist():
            self.tables[k] = self._zero
        self.have[todo[~maybe]] = True
        return todo[maybe]

    def _work(self, q: np.ndarray) -> float:
        """Entries x steps x variants of the tables of pairs q: a row not expanded has one
        candidate (its own flight)."""
        ci = np.where(self.active[self.i[q]], self.m, 1)
        cj = np.where(self.active[self.j[q]], self.m, 1)
        return float(np.sum(ci * cj)) * n_steps(self.p) * (3 if self.lost else 1)

    def table_work(self, q: np.ndarray) -> float:
        return self._work(self._missing(q))

    def _live_rows(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(len(i), M): candidates of row i that can come within coord_d_safe (plus pads) of
        any candidate of row j (against j's envelope); the others' table rows are zero."""
        cx, cy, r = self._env
        thr = self.p.coord_d_safe + self.fleet.pad[i] + self.fleet.pad[j]
        rj = np.maximum(r[j, :-1], r[j, 1:])[:, None, :]
        near = np.zeros((len(i), self.m), bool)
        # a row not expanded has one feasible candidate, its own flight (column 0): only it is flown
        full = self.active[i]
        for cols, sel in ((slice(None), full), (slice(0, 1), ~full)):
            if not sel.any():
                continue
            ii, jj, rs, ts = i[sel], j[sel], rj[sel], thr[sel][:, None]
            ex, ey = cx[jj][:, None, :], cy[jj][:, None, :]
            for tx, ty in ([(self.x, self.y)] + ([(self.lx, self.ly)] if self.lost else [])):
                d = step_separation(tx[ii, cols], ty[ii, cols], ex, ey, True)
                near[sel, cols] |= ~(np.min(d - rs, axis=-1) >= ts)
        return near & np.isfinite(self.unary[i])

    def ensure_tables(self, q: np.ndarray, chunk: int = 20000) -> None:
        """The cost tables of pairs q, computed only at the (candidate, candidate) entries
        whose two predictions can come close (``_live_rows`` both ways); the rest are zero."""
        todo = self._missing(q)
        if len(todo) == 0:
            return
        self._lost_flights()
        p = self.p
        i, j = self.i[todo], self.j[todo]
        ra = self._live_rows(i, j)
        rb = self._live_rows(j, i)
        live = ra[:, :, None] & rb[:, None, :]                 # (Q, M, M)
        qq, aa, bb = np.nonzero(live)
        self.work += self._work(todo)
        flat = np.zeros(len(qq))
        m, k1 = self.m, self.x.shape[2]
        # every trajectory a row of an (n * M, K + 1) view: one take per entry's row, each taken
        # once for all three variants
        xs, ys = self.x.reshape(-1, k1), self.y.reshape(-1, k1)
        for s0 in range(0, len(qq), chunk):
            sl = slice(s0, s0 + chunk)
            ii, jj = i[qq[sl]], j[qq[sl]]
            ra_, rb_ = ii * m + aa[sl], jj * m + bb[sl]
            pad = self.pad[todo[qq[sl]]]
            reach = (self.v[ii] + self.v[jj]) * p.coord_dt
            ax, ay, bx, by = xs.take(ra_, axis=0), ys.take(ra_, axis=0), xs.take(rb_, axis=0), ys.take(rb_, axis=0)
            t = trajectory_cost(ax, ay, bx, by, pad, reach, p)
            if self.lost:
                lxs, lys = self.lx.reshape(-1, k1), self.ly.reshape(-1, k1)
                lost_a = trajectory_cost(lxs.take(ra_, axis=0), lys.take(ra_, axis=0), bx, by, pad, reach, p)
                lost_b = trajectory_cost(ax, ay, lxs.take(rb_, axis=0), lys.take(rb_, axis=0), pad, reach, p)
                t = t + p.coord_w_lost * np.maximum(lost_a, lost_b)
            flat[sl] = t
        tables = np.zeros((len(todo), self.m, self.m))
        tables[qq, aa, bb] = flat
        for k, q1 in enumerate(todo.tolist()):
            self.tables[q1] = tables[k]
        self.have[todo] = True

    # -- one cluster ----------------------------------------------------------------------
    def incident(self, members: np.ndarray) -> np.ndarray:
        inside = np.zeros(len(self.fleet), bool)
        inside[members] = True
        return np.flatnonzero(inside[self.i] | inside[self.j])

    def solve(self, members: np.ndarray) -> None:
        """Choose every member's candidate jointly, the rest of the fleet held at its choice."""
        p = self.p
        members = np.sort(members)
        inside = np.zeros(len(self.fleet), bool)
        inside[members] = True
        q = self.incident(members)
        self.ensure_tables(q)
        pos = {int(r): k for k, r in enumerate(members)}
        u = self.unary[members].copy()
        internal = []
        for q1 in q.tolist():
            a, b = int(self.i[q1]), int(self.j[q1])
            t = self.tables[q1]
            if inside[a] and inside[b]:
                internal.append((pos[a], pos[b], t))
            elif inside[a]:
                u[pos[a]] += t[:, self.choice[b]]
            else:
                u[pos[b]] += t[self.choice[a], :]
        k = len(members)
        if k <= p.coord_exhaustive and self.m ** k <= 200_000:
            total = np.zeros((self.m,) * k)
            for r in range(k):
                shape = [1] * k
                shape[r] = self.m
                total = total + u[r].reshape(shape)
            for a, b, t in internal:
                shape = [1] * k
                shape[a], shape[b] = self.m, self.m
                total = total + (t if a < b else t.T).reshape(shape)
            best = np.unravel_index(int(np.argmin(total)), total.shape)
            self.choice[members] = np.array(best, dtype=np.intp)
            return
        # iterated best response from the cheapest uniform start
        def joint(c):
            return float(sum(u[r, c[r]] for r in range(k)) + sum(t[c[a], c[b]] for a, b, t in internal))
        starts = [np.full(k, col, dtype=np.intp) for col in (NOMINAL, TUNED, LAST)]
        costs = [joint(c) for c in starts]
        c = starts[int(np.argmin(costs))].copy()
        nbrs: list[list] = [[] for _ in range(k)]
        for a, b, t in internal:
            nbrs[a].append((b, t))
            nbrs[b].append((a, t.T))
        for _ in range(p.coord_sweeps):
            changed = False
            for r in range(k):
                cost_r = u[r].copy()
                for o, t in nbrs[r]:
                    cost_r += t[:, c[o]]
                best = int(np.argmin(cost_r))
                if cost_r[best] < cost_r[c[r]] - 1e-9:
                    c[r] = best
                    changed = True
            if not changed:
                break
        self.choice[members] = c

    def new_conflicts(self, members: np.ndarray, nominal_conflict: np.ndarray) -> np.ndarray:
        """Rows outside ``members`` that a member's chosen manoeuvre now comes too close to."""
        inside = np.zeros(len(self.fleet), bool)
        inside[members] = True
        q = self.incident(members)
        a, b = self.i[q], self.j[q]
        keep = ~(inside[a] & inside[b] | nominal_conflict[q])
        q, a, b = q[keep], a[keep], b[keep]
        if len(q) == 0:
            return np.zeros(0, dtype=np.intp)
        ca, cb = self.choice[a], self.choice[b]
        d = step_separation(self.x[a, ca], self.y[a, ca], self.x[b, cb], self.y[b, cb], self.p.coord_continuous)
        near = np.min(d, axis=1) < self.p.coord_d_safe + self.pad[q]
        return np.unique(np.where(inside[a], b, a)[near]).astype(np.intp)


def step(fleet: Fleet, state: APFState | None, p: Params, expired: Callable[[], bool] | None = None) -> apf.Decision:
    """One coordinated decision for every row of the fleet (see the module's docstring).

    ``expired``: asked before each cluster; once it answers True, that cluster and all after it
    fly tuned's decision (``Decision.timed_out``). The live service's guard against a
    tick outrunning its period; None (every experiment, every test) leaves only the work budget,
    which is deterministic."""
    n = len(fleet)
    state = (state or APFState.empty(n)).resized(n)
    tuned = apf.step(fleet, state, p, "tuned")
    if n < 2 or not fleet.controlled.any():
        tuned.target, tuned.hold = np.full(n, np.nan), np.zeros(n)
        tuned.min_sep, tuned.cluster, tuned.degraded = np.full(n, np.inf), np.full(n, -1), np.zeros(n, bool)
        return tuned
    plan = _Plan(fleet, state, tuned, p)
    sep0 = plan.nominal_separation()
    conflict = np.min(sep0, axis=1, initial=np.inf) < p.coord_d_safe + plan.pad
    # clusters: connected components of the predicted conflicts
    ci, cj = plan.i[conflict], plan.j[conflict]
    graph = coo_matrix((np.ones(len(ci)), (ci, cj)), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    cluster = np.full(n, -1, dtype=np.intp)
    in_conflict = np.zeros(n, bool)
    in_conflict[ci], in_conflict[cj] = True, True
    cluster[in_conflict] = label[in_conflict]
    # most urgent first: the earliest step of a predicted conflict, then the lowest row
    below = sep0 < (p.coord_d_safe + plan.pad)[:, None]
    first = np.where(below.any(axis=1), np.argmax(below, axis=1), np.iinfo(np.intp).max)
    urgency: dict[int, tuple] = {}
    for q1 in np.flatnonzero(conflict).tolist():
        c = int(label[plan.i[q1]])
        key = (int(first[q1]), int(min(plan.i[q1], plan.j[q1])))
        urgency[c] = min(urgency.get(c, key), key)
    order = sorted(urgency, key=lambda c: urgency[c])
    members_all = np.flatnonzero(cluster >= 0)
    ring = plan.incident(members_all)
    plan.expand(members_all)
    if plan.table_work(ring) <= p.coord_budget:
        plan.ensure_tables(ring)               # every cluster's tables in one pass
    degraded = np.zeros(n, bool)
    solved = np.zeros(n, bool)
    timed_out = False
    for idx, c in enumerate(order):
        members = np.flatnonzero((cluster == c) & ~solved)
        if len(members) == 0:
            continue
        if not fleet.controlled[members].any():
            solved[members] = True
            continue
        late = expired is not None and expired()
        if late or plan.work + plan.table_work(plan.incident(members)) > p.coord_budget:
            rest = np.isin(cluster, order[idx:]) & ~solved
            degraded |= rest & fleet.controlled
            timed_out = late
            break
        plan.solve(members)
        solved[members] = True
        for _ in range(2):            # a manoeuvre that makes a new conflict pulls the other in
            extra = plan.new_conflicts(members, conflict)
            extra = extra[fleet.controlled[extra] & ~degraded[extra]]
            if len(extra) == 0:
                break
            grown = np.union1d(members, extra)
            plan.expand(grown)                # (its tables' work counted as it will be)
            if plan.work + plan.table_work(plan.incident(grown)) > p.coord_budget:
                break
            members = grown
            cluster[members] = c
            plan.solve(members)
            solved[members] = True

    rows = np.arange(n)
    ch = plan.choice
    ch[degraded] = TUNED                 # tuned's bearing, held: its prediction for min_sep
    bearing = plan.h[rows, ch, 1].copy()
    target = plan.target[rows, ch].copy()
    hold = plan.hold[rows, ch].copy()
    if p.nav_gain > 0:
        # live, the aircraft is not turned a step at a time: its autopilot is given the bearing
        # the plan holds (the point lookahead_s ahead on it) and rolls into the turn itself,
        # as the lagged rollout flew it; a row flying to its waypoint is sent that way
        # (column NOMINAL's first wanted bearing is its step-1 heading's aim)
        held_brg = np.isfinite(target) & (hold > 1e-9)
        has = np.isfinite(fleet.wx) & np.isfinite(fleet.wy)
        to_wp = wanted_to_waypoint(fleet.x, fleet.y, fleet.heading, np.where(has, fleet.wx, 0.0),
                                   np.where(has, fleet.wy, 0.0),
                                   has & ~(np.hypot(fleet.wx - fleet.x, fleet.wy - fleet.y) < p.d_thres), p)
        bearing = np.where(held_brg, target, to_wp)
    bearing[degraded] = tuned.bearing[degraded]
    target[degraded], hold[degraded] = np.nan, 0.0
    ctrl = fleet.controlled
    bearing = np.where(ctrl, bearing, np.mod(fleet.heading, 360.0))
    turn = np.where(ctrl, wrap180(bearing - fleet.heading), 0.0)
    # the plan chosen, from now: a target bearing held for hold s (nan: the waypoint)
    free = (ch == NOMINAL) | ~ctrl | np.isnan(target)
    target[free], hold[free] = np.nan, 0.0

    # every pair in reach under the chosen plan: the closest approach predicted, per row
    i, j = plan.i, plan.j
    d = step_separation(plan.x[i, ch[i]], plan.y[i, ch[i]], plan.x[j, ch[j]], plan.y[j, ch[j]], p.coord_continuous)
    dmin = np.min(d, axis=1, initial=np.inf)
    min_sep = np.full(n, np.inf)
    np.minimum.at(min_sep, i, dmin)
    np.minimum.at(min_sep, j, dmin)
    threat = np.full(n, -1, dtype=np.intp)
    threat_dist = np.full(n, np.nan)
    manoeuvring = ctrl & ((ch != NOMINAL) | (degraded & tuned.repelled))
    n_emit = np.zeros(n, dtype=np.intp)
    if len(i):
        conf = conflict | (dmin < p.coord_d_safe + plan.pad)
        np.add.at(n_emit, i[conf], 1)
        np.add.at(n_emit, j[conf], 1)
        # the partner of the closest predicted approach, for the operators' log lines
        rr = np.concatenate([i, j])
        oo = np.concatenate([j, i])
        dd = np.concatenate([dmin, dmin])
        o = np.lexsort((dd, rr))
        firsts = np.ones(len(o), bool)
        firsts[1:] = rr[o][1:] != rr[o][:-1]
        pick = o[firsts]
        threat[rr[pick]] = oo[pick]
        threat_dist[rr[pick]] = np.hypot(fleet.x[rr[pick]] - fleet.x[oo[pick]], fleet.y[rr[pick]] - fleet.y[oo[pick]])
    n_emit = np.where(manoeuvring, np.maximum(n_emit, 1), 0)
    threat = np.where(manoeuvring, threat, -1)
    threat_dist = np.where(manoeuvring, threat_dist, np.nan)
    return apf.Decision(np.mod(bearing, 360.0), turn, tuned.f_rep, threat, threat_dist, n_emit, tuned.priority,
                        tuned.deadlock, tuned.looping, tuned.mirrored, target=target, hold=hold, min_sep=min_sep,
                        cluster=cluster, degraded=degraded, timed_out=timed_out)


def mission_separation(fleet: Fleet, bearing: np.ndarray, manoeuvring: np.ndarray, p: Params,
                       rows: np.ndarray | None = None) -> np.ndarray:
    """Per row, the closest it is predicted to come to any other aircraft over
    ``handback_horizon`` if it flies its mission from now (the hand-back's test, avoid.plan.plan),
    less both aircraft's uncertainty pads.

    The row flies to its waypoint (column NOMINAL's rule, ``rollout``). Each other aircraft is
    taken both ways: flying its own mission too (it may be handed back as well), and, where
    ``manoeuvring``, holding ``bearing`` (this decision's command to it) over the horizon. Only
    pairs within reach, and close enough vertically (``apf.vertical_threat``), are compared;
    inf where no pair is. ``rows`` (a boolean mask): only these rows are asked about (the ones
    being released), and only they and the aircraft in their reach are flown; inf elsewhere."""
    n = len(fleet)
    out = np.full(n, np.inf)
    if n < 2 or p.handback_horizon <= 0:
        return out
    ask = np.ones(n, bool) if rows is None else np.asarray(rows, bool)
    q = p.replace(coord_horizon=p.handback_horizon)
    i, j = apf.candidate_pairs(fleet.x, fleet.y, pair_reach(fleet, q, p.handback_d_safe))
    keep = (i < j) & (ask[i] | ask[j])
    i, j = i[keep], j[keep]
    keep = apf.vertical_threat(fleet, i, j, p)
    i, j = i[keep], j[keep]
    if len(i) == 0:
        return out
    flown = np.unique(np.concatenate([i, j]))
    at = np.full(n, -1, dtype=np.intp)
    at[flown] = np.arange(len(flown))
    sub = fleet.subset(flown)
    held_brg = np.where(np.asarray(manoeuvring, bool)[flown] & sub.controlled, np.asarray(bearing, float)[flown], np.nan)
    m = len(flown)
    target = np.column_stack([np.full(m, np.nan), held_brg])
    hold = np.column_stack([np.zeros(m), np.full(m, np.inf)])
    x, y, _, _ = rollout(sub, target, hold, q)
    pad = fleet.pad[i] + fleet.pad[j]
    a, b = at[i], at[j]

    def closest(ca, cb):
        return np.min(step_separation(x[a, ca], y[a, ca], x[b, cb], y[b, cb], q.coord_continuous), axis=1) - pad

    both = closest(0, 0)
    np.minimum.at(out, i, np.minimum(both, closest(0, 1)))
    np.minimum.at(out, j, np.minimum(both, closest(1, 0)))
    out[~ask] = np.inf
    return out


# ------------------------------------------------------------------------------------------
# The oracle
# ------------------------------------------------------------------------------------------
def oracle_min_separation(fleet: Fleet, target, hold, p: Params, horizon: float | None = None,
                          substeps: int = 50, pre=None, pre_s: float = 0.0) -> tuple[float, np.ndarray]:
    """Replay a plan against the flight model and report the closest approach: slowly,
    one aircraft and one sub-step at a time, in plain Python floats.

    The plan: each controlled row holds compass bearing ``target[k]`` for ``hold[k]`` seconds
    (nan: from the start) and then flies to its waypoint; an uncontrolled row flies to its
    waypoint (straight on if it has none). ``pre[k]`` (optional): the bearing flown for the
    first ``pre_s`` seconds instead (a lost command), nan: the waypoint (a row never
    commanded stays on its mission). The flight model is the 1 Hz world's
    (``simlink.fake.airframe.step``): at the start of each ``coord_dt`` step the heading turns
    toward the wanted bearing by at most ``dtheta_max * coord_dt`` (snapping onto it within
    reach), then the aircraft flies straight at its speed; flying to the waypoint keeps
    ``tuned_loop_straight``'s rule and holds the heading once the waypoint is reached. Each
    step is sampled ``substeps`` times, so the minimum is the continuous one to within
    speed * coord_dt / substeps. Live (``nav_gain`` > 0) the heading is not turned at the
    step's start but flown through each sub-step by the live airframe's turn law (params.py,
    ``predict.turn_substep``) from each row's ``turn_rate``, integrated here by Euler's rule,
    independently of the planner's closed-form sub-steps.

    Returns (the smallest separation of any pair, the smallest per row).
    """
    horizon = p.coord_horizon if horizon is None else horizon
    n = len(fleet)
    dt = p.coord_dt
    k_steps = int(math.ceil(horizon / dt - 1e-9))
    speed = [p.d_onesec] * n if fleet.speed is None else [float(s) for s in fleet.speed]
    pos = [(float(fleet.x[k]), float(fleet.y[k])) for k in range(n)]
    hdg = [float(fleet.heading[k]) for k in range(n)]
    reached = [False] * n

    def has_wp(k):
        return math.isfinite(fleet.wx[k]) and math.isfinite(fleet.wy[k])

    def dist_wp(k, x, y):
        return math.hypot(fleet.wx[k] - x, fleet.wy[k] - y)

    def wrap(a):
        a = (a + 180.0) % 360.0 - 180.0
        return 180.0 if a == -180.0 else a

    for k in range(n):
        reached[k] = has_wp(k) and dist_wp(k, *pos[k]) < p.d_thres
    best = [math.inf] * n
    for a in range(n):                       # now is part of the horizon
        for b in range(n):
            if a != b:
                best[a] = min(best[a], math.hypot(pos[a][0] - pos[b][0], pos[a][1] - pos[b][1]))
    lagged = p.nav_gain > 0
    # deg/s, the lagged turn's rate, from each row's present turn (wings level if not known)
    rates = [0.0] * n if fleet.turn_rate is None else [float(r) for r in fleet.turn_rate]
    for s in range(k_steps):
        t = s * dt
        lost = pre is not None and t < pre_s - 1e-9
        new_pos, new_hdg, wants = [], [], []
        for k in range(n):
            x, y = pos[k]
            h = hdg[k]
            tk = target[k] if fleet.controlled[k] else math.nan
            goal = (not math.isfinite(tk)) or t >= hold[k] - 1e-9
            if lost and not math.isfinite(pre[k]):
                goal = True             # never commanded: a lost command leaves it on its mission
            if goal:
                if has_wp(k) and not reached[k]:
                    want = math.degrees(math.atan2(fleet.wx[k] - x, fleet.wy[k] - y)) % 360.0
                    ask = wrap(want - h)
                    side = 1.0 if ask >= 0 else -1.0
                    cb = math.radians(h + side * p.loop_centre_angle)
                    cx, cy = x + p.r_hexadecagon * math.sin(cb), y + p.r_hexadecagon * math.cos(cb)
                    if (dist_wp(k, x, y) <= p.d_loopmax and abs(ask) > p.dtheta_max
                            and math.hypot(fleet.wx[k] - cx, fleet.wy[k] - cy) <= p.r_unreachable):
                        want = h
                else:
                    want = h
            else:
                want = tk
            if lost and math.isfinite(pre[k]):
                want = pre[k]           # the last command stays in force
            if not lagged:
                delta = wrap(want - h)
                lim = p.dtheta_max * dt
                h = (h + max(-lim, min(lim, delta))) % 360.0
            new_hdg.append(h)
            new_pos.append((x, y))
            wants.append(want)
        # fly the step in sub-steps; every pair compared at every sub-step
        ds = dt / substeps
        for sub in range(1, substeps + 1):
            f = sub / substeps
            pts = []
            for k in range(n):
                x, y = new_pos[k]
                if lagged:
                    # the live turn's law by Euler's rule in small steps: the rate demanded is
                    # gain * sin(error) (error within +-90 deg), capped at dtheta_max; the rate
                    # follows it at 1 / roll_tc (at once when 0), no faster than roll_rate_max allows
                    err = max(-90.0, min(90.0, wrap(wants[k] - new_hdg[k])))
                    demand = math.degrees(p.nav_gain * math.sin(math.radians(err)))
                    demand = max(-p.dtheta_max, min(p.dtheta_max, demand))
                    change = (demand - rates[k]) * min(1.0, ds / p.roll_tc) if p.roll_tc > 0 else demand - rates[k]
                    if p.roll_rate_max > 0:
                        # no faster than the bank's own rate limit lets the turn rate change
                        lim = float(predict.rate_change_limit(rates[k], speed[k], p)) * ds
                        change = max(-lim, min(lim, change))
                    rates[k] += change
                    new_hdg[k] = (new_hdg[k] + rates[k] * ds) % 360.0
                    r = math.radians(new_hdg[k])
                    x, y = x + speed[k] * ds * math.sin(r), y + speed[k] * ds * math.cos(r)
                    new_pos[k] = (x, y)
                    pts.append((x, y))
                    continue
                r = math.radians(new_hdg[k])
                pts.append((x + speed[k] * dt * f * math.sin(r), y + speed[k] * dt * f * math.cos(r)))
            for a in range(n):
                for b in range(a + 1, n):
                    d = math.hypot(pts[a][0] - pts[b][0], pts[a][1] - pts[b][1])
                    if d < best[a]:
                        best[a] = d
                    if d < best[b]:
                        best[b] = d
        pos = pts
        hdg = new_hdg
        for k in range(n):
            if has_wp(k) and dist_wp(k, *pos[k]) < p.d_thres:
                reached[k] = True
    return min(best, default=math.inf), np.array(best)
