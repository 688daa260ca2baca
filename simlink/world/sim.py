"""The in-process 1 Hz simulator, scored by the original AU_UAV_ROS evaluator's rules.

Each second: the policy under test (``groundstation.avoid.apf``, the very code the live service
flies) turns the fleet's arrays into commanded bearings; every live plane turns toward its
bearing by at most 22.5 deg (snapping onto it when within reach) and flies 11.176 m along a
great circle; waypoints within 12 m are reached (several in one step if they lie together);
then every pair closer than 24 m is a conflict and every pair closer than 12 m a collision,
whose planes are deleted after the step's checks.

Interventions, which the original evaluator did not count: an aircraft is *taken* in the second
its decision first repels it (``Decision.repelled``: some other aircraft acts on it, after a
second in which none did). A take is *needless* when its pair (``Decision.threat``, the
aircraft acting on it most), flown on from that second by both with no avoidance (mode
``none``: straight to their waypoints) for ``needless_horizon`` seconds, would not have come
within ``d_conflict`` at any whole second, as the scorer samples. Takes are always counted;
needless ones only when asked (``interventions``): a minute's replay of the pair at every take
makes a run several times slower.

Scoring, as the original score files have it (``courses/au2011/scores``):
* the first record of a plane is its start and is not scored;
* "Distance Traveled" is the distance flown up to the last waypoint reached, "Minimum Travel"
  the straight legs from the start through the waypoints reached, and the path ratio is the
  sum of the first over the sum of the second;
* distances are great circles on a 6371 km sphere (``geo.ORIGINAL_EARTH_RADIUS``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from groundstation.avoid import geo, policy, separation
from groundstation.shell.course import Course
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import PAPER, Params

from simlink.fake import airframe

DURATION_S = 600


@dataclass
class PlaneScore:
    plane_id: int
    distance: float          # flown up to the last waypoint reached, metres
    min_travel: float        # straight legs achieved, metres
    waypoints: int
    death_time: float | None # seconds, None if alive at the end


@dataclass
class RunResult:
    course: str
    planes: int
    avoidance: str
    waypoints: int
    conflicts: int
    collisions: int
    dead: int
    path_ratio: float
    per_plane: list[PlaneScore] = field(default_factory=list)
    min_separation: float = float("inf")
    takes: int = 0                # interventions begun (see the module's docstring)
    needless: int | None = None   # of them, those whose pair would have kept d_conflict unaided (None: not counted)

    def summary(self) -> dict:
        """The keys of ``simlink score --json``."""
        return {k: getattr(self, k) for k in
                ("course", "planes", "avoidance", "waypoints", "conflicts", "collisions", "dead", "path_ratio",
                 "takes", "needless")}

    def to_dict(self) -> dict:
        d = asdict(self)
        return d


class Simulation:
    """A course in flight. ``step()`` advances one second; ``run()`` flies to the end."""

    def __init__(self, course: Course, avoidance: str = "paper", params: Params = PAPER,
                 ghost: bool = False, earth_radius: float = geo.ORIGINAL_EARTH_RADIUS, interventions: bool = False):
        if avoidance not in policy.MODES:
            raise ValueError(f"unknown avoidance mode {avoidance!r}; choose one of {', '.join(policy.MODES)}")
        self.course, self.avoidance, self.p, self.ghost = course, avoidance, params, ghost
        self.geod = geo.sphere(earth_radius)
        self.frame = course.frame(sphere_radius=earth_radius)
        ids = course.plane_ids
        self.ids = np.array(ids)
        n = len(ids)
        starts = course.starts()
        self.lat, self.lon = starts[:, 0].copy(), starts[:, 1].copy()
        self.heading = np.zeros(n)                         # every plane starts heading north
        self.wps = [course.routes[i].waypoints[:, :2] for i in ids]
        self.wp_idx = np.zeros(n, dtype=int)
        self.alive = np.ones(n, bool)
        self.death_time = np.full(n, np.nan)
        self.odometer = np.zeros(n)
        self.distance = np.zeros(n)                        # odometer at the last waypoint reached
        self.min_travel = np.zeros(n)
        self.reached = np.zeros(n, dtype=int)
        self.last_point = starts[:, :2].copy()             # the start counts as a free waypoint
        self.state = APFState.empty(n)
        self.t = 0
        self.conflicts = 0
        self.collisions = 0
        self.min_sep = float("inf")
        self.repelled = np.zeros(n, bool)                  # last second's Decision.repelled
        self.takes = 0
        self.needless = 0 if interventions else None

    # -- the arrays the policy sees ----------------------------------------------------------
    def current_waypoints(self) -> np.ndarray:
        out = np.full((len(self.ids), 2), np.nan)
        for k, (wp, idx) in enumerate(zip(self.wps, self.wp_idx)):
            if idx < len(wp):
                out[k] = wp[idx]
        return out

    def fleet(self, rows: np.ndarray) -> Fleet:
        x, y = self.frame.to_local(self.lat[rows], self.lon[rows])
        wp = self.current_waypoints()[rows]
        has = np.isfinite(wp[:, 0])
        wx, wy = self.frame.to_local(np.where(has, wp[:, 0], self.frame.lat0), np.where(has, wp[:, 1], self.frame.lon0))
        return Fleet.make(x, y, self.heading[rows], np.where(has, wx, np.nan), np.where(has, wy, np.nan))

    # -- one second ----------------------------------------------------------------------------
    def step(self) -> None:
        p = self.p
        self.t += 1
        rows = np.flatnonzero(self.alive)
        if len(rows) == 0:
            return
        fleet = self.fleet(rows)
        decision = policy.step(fleet, self.state.take(rows), p, self.avoidance)
        self.state.put(rows, decision.state())
        self._count_takes(rows, decision)

        lat, lon, hdg, dist = airframe.step(self.lat[rows], self.lon[rows], self.heading[rows],
                                            decision.bearing, 1.0, p, self.geod)
        self.lat[rows], self.lon[rows], self.heading[rows] = lat, lon, hdg
        self.odometer[rows] += dist
        self._reach_waypoints(rows)
        self._separation(rows)

    def _count_takes(self, rows: np.ndarray, decision) -> None:
        """Takes and needless takes (see the module's docstring), before this second is flown."""
        now = decision.repelled
        taken = np.flatnonzero(now & ~self.repelled[rows])
        self.repelled[:] = False
        self.repelled[rows] = now
        self.takes += len(taken)
        if self.needless is None:
            return
        for k in taken.tolist():
            other = int(decision.threat[k])
            if other < 0:
                continue
            if self.unaided_min_separation(rows[[k, other]], self.p.needless_horizon,
                                           stop_below=self.p.d_conflict) >= self.p.d_conflict:
                self.needless += 1

    def unaided_min_separation(self, rows: np.ndarray, seconds: float, stop_below: float | None = None) -> float:
        """The closest the two ``rows`` come at the whole seconds of the next ``seconds``, flown
        from now with no avoidance, as this world flies them (straight to each waypoint in turn).

        ``stop_below``: only whether they come under it matters, so the flight stops once they
        have, or once they are too far apart to in the time left, closing at both their speeds
        (the separation then returned is the least so far, not the least over ``seconds``)."""
        shadow = Simulation.__new__(Simulation)
        shadow.p, shadow.geod, shadow.frame = self.p, self.geod, self.frame
        shadow.ids = self.ids[rows]
        shadow.wps = [self.wps[r] for r in rows]
        for name in ("lat", "lon", "heading", "wp_idx", "odometer", "distance", "min_travel", "reached", "last_point"):
            setattr(shadow, name, getattr(self, name)[rows].copy())
        shadow.alive = np.ones(len(rows), bool)
        shadow.state = APFState.empty(len(rows))
        best = float("inf")
        all_rows = np.arange(len(rows))
        steps = int(round(seconds))
        for k in range(steps):
            fleet = shadow.fleet(all_rows)
            unaided = policy.step(fleet, shadow.state, self.p, "none")
            shadow.lat, shadow.lon, shadow.heading, dist = airframe.step(shadow.lat, shadow.lon, shadow.heading,
                                                                         unaided.bearing, 1.0, self.p, self.geod)
            shadow.odometer += dist
            shadow._reach_waypoints(all_rows)
            # the scorer's distance (great circles on this world's sphere): _separation's
            d = float(np.min(geo.distance(shadow.lat[:-1], shadow.lon[:-1], shadow.lat[1:], shadow.lon[1:], self.geod)))
            best = min(best, d)
            if stop_below is not None and (best < stop_below or d - 2.0 * self.p.d_onesec * (steps - k - 1) >= stop_below):
                break
        return best

    def _reach_waypoints(self, rows: np.ndarray) -> None:
        p = self.p
        pending = rows
        while len(pending):                                # several can be reached in one step
            wp = self.current_waypoints()[pending]
            has = np.isfinite(wp[:, 0])
            pending, wp = pending[has], wp[has]
            if len(pending) == 0:
                break
            d = geo.distance(self.lat[pending], self.lon[pending], wp[:, 0], wp[:, 1], self.geod)
            hit = d < p.d_thres
            pending, wp = pending[hit], wp[hit]
            if len(pending) == 0:
                break
            legs = geo.distance(self.last_point[pending, 0], self.last_point[pending, 1], wp[:, 0], wp[:, 1], self.geod)
            self.min_travel[pending] += legs
            self.last_point[pending] = wp
            self.reached[pending] += 1
            self.wp_idx[pending] += 1
            self.distance[pending] = self.odometer[pending]

    def _separation(self, rows: np.ndarray) -> None:
        p = self.p
        x, y = self.frame.to_local(self.lat[rows], self.lon[rows])
        enc = separation.close_pairs(self.lat[rows], self.lon[rows], x, y, p.d_conflict, p.d_collision, self.geod)
        if len(rows) >= 2:
            self.min_sep = min(self.min_sep, float(np.min(separation.min_separation(x, y))))
        self.conflicts += enc.n_conflicts
        self.collisions += enc.n_collisions
        if enc.n_collisions and not self.ghost:
            hit = np.unique(np.concatenate([enc.i[enc.collision], enc.j[enc.collision]]))
            dead = rows[hit]
            self.alive[dead] = False
            self.death_time[dead] = self.t

    def run(self, duration: int = DURATION_S) -> RunResult:
        while self.t < duration:
            self.step()
        return self.result()

    def result(self) -> RunResult:
        per = [PlaneScore(int(pid), float(self.distance[k]), float(self.min_travel[k]), int(self.reached[k]),
                          None if np.isnan(self.death_time[k]) else float(self.death_time[k]))
               for k, pid in enumerate(self.ids)]
        mt = float(self.min_travel.sum())
        ratio = float(self.distance.sum() / mt) if mt > 0 else float("nan")
        return RunResult(self.course.name, len(self.ids), self.avoidance + ("-ghost" if self.ghost else ""),
                         int(self.reached.sum()), self.conflicts, self.collisions,
                         int(np.count_nonzero(~self.alive)), ratio, per, self.min_sep, self.takes, self.needless)


def score(course: Course, avoidance: str = "paper", params: Params = PAPER, duration: int = DURATION_S,
          ghost: bool = False, interventions: bool = False) -> RunResult:
    return Simulation(course, avoidance, params, ghost=ghost, interventions=interventions).run(duration)
