"""Acting on a decision: the plan's actions become guided targets and hand-backs, each
within the aircraft's floor, ceiling and envelope, rate-limited, announced and logged; and the
separation monitor and fence-breach reports that go with them. Part of the sans-IO core
(groundstation.core.station calls it once a tick)."""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import replace
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo, policy, predict, separation
from groundstation.avoid.envelope import inside_each
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.plan import Picture, Steer, Vertical, plan
from groundstation.core import decisions as dec
from groundstation.core.output import FORWARD, Send
from groundstation.core.vehicle import Vehicle
from groundstation.mav.codec import statustext
from groundstation.mav.commands import Target
from groundstation.mav.phase import Phase
from groundstation.mav.tracks import Track

log = logging.getLogger("groundstation")


class Acting:
    def __init__(self, cfg, book, alerting):
        self.cfg, self.book, self.alerting = cfg, book, alerting
        self.interventions = 0
        self.log: deque[dict] = deque(maxlen=256)      # the last interventions, for the status file
        self.started: float | None = None

    def breaches(self, vehicles, pic: Picture, now: float) -> list[Send]:
        """An aircraft outside its envelope (predicted to now), or predicted to leave it on its
        own mission within fence_predict_s: each reported once an episode, to the log and a
        forwarded GCS. The autopilot flies its own FENCE_ACTION on a breach; the prediction is
        the warning ArduPlane does not give (Plane::fence_check looks at the present only)."""
        out: list[Send] = []
        fenced = [k for k, v in enumerate(vehicles) if v is not None and v.envelope is not None and v.envelope.horizontal]
        outside = {k: not bool(vehicles[k].envelope.inside(pic.fleet.x[k], pic.fleet.y[k])) for k in fenced}
        # predicted only for a flight to its mission's waypoint (en route, not held by us), from
        # inside: in RTL, LOITER or a landing it flies somewhere else
        ask = [k for k in fenced if not outside[k] and vehicles[k].phase is Phase.EN_ROUTE
               and not vehicles[k].guided.holding]
        exit_in = dict(zip(ask, self._predicted_exit(pic, ask, [vehicles[k].envelope for k in ask]))) if ask else {}
        for k in fenced:
            v = vehicles[k]
            if outside[k] and not v.breaching:
                log.warning("%s: outside its fence (phase %s)", v.track.name, v.phase.value)
                out.append(Send(FORWARD, None, statustext(f"APF fence: sysid {v.sysid} outside its fence",
                                                          mavlink.MAV_SEVERITY_WARNING)))
            t_exit = exit_in.get(k)
            predicted = t_exit is not None
            if predicted and not v.breach_predicted:
                log.warning("%s: on its own mission, predicted to leave its fence in %.0f s (phase %s)",
                            v.track.name, t_exit, v.phase.value)
                out.append(Send(FORWARD, None, statustext(f"APF fence: sysid {v.sysid} to leave its fence in "
                                                          f"{t_exit:.0f}s", mavlink.MAV_SEVERITY_WARNING)))
            v.breaching, v.breach_predicted = outside[k], predicted
        return out

    def _predicted_exit(self, pic: Picture, rows: list[int], envelopes: list) -> list[float | None]:
        """For each of ``rows``, the first second (in steps of fence_predict_dt, up to
        fence_predict_s) at which its flight to its waypoint (predict.toward_goals_turning, every
        row at once, by the decision's sized turn, ``pic.p``) is outside its envelope; None where
        it stays in. At its waypoint it turns for the one after (``pic.next_x``) and flies on."""
        p, f = pic.p, pic.fleet
        r = np.asarray(rows, dtype=np.intp)
        x, y, h = f.x[r].astype(float), f.y[r].astype(float), f.heading[r].astype(float)
        rate = np.zeros(len(r)) if f.turn_rate is None else f.turn_rate[r].astype(float)
        v = np.full(len(r), p.d_onesec) if f.speed is None else f.speed[r].astype(float)
        out: list[float | None] = [None] * len(r)
        inside = inside_each(envelopes)
        wx, wy = f.wx[r].astype(float), f.wy[r].astype(float)
        known = pic.next_x is not None
        nx = pic.next_x[r].astype(float) if known else np.full(len(r), np.nan)
        ny = pic.next_y[r].astype(float) if known else np.full(len(r), np.nan)
        # a row within fence_predict_arrive_s of flight of its waypoint has arrived: its
        # autopilot turns there for the next leg (ArduPlane within min(WP_RADIUS, its L1
        # distance), Plane::verify_nav_wp, then set_next_WP), and so does the prediction, its
        # turn's swing included (at an edge waypoint, the breach); past that second waypoint,
        # or with none known, flying on or circling is no prediction of where it goes
        legs = np.zeros(len(r), int)            # waypoints arrived at
        done = np.zeros(len(r), bool)           # past the last leg predicted
        t = 0.0
        while t < p.fence_predict_s - 1e-9:
            dt = min(p.fence_predict_dt, p.fence_predict_s - t)
            x, y, h, rate = predict.toward_goals_turning(x, y, h, rate, v, wx, wy, dt, p)
            t += dt
            for n in np.flatnonzero(~inside(x, y) & ~done).tolist():
                if out[n] is None:
                    out[n] = t
            at = ~done & (np.hypot(x - wx, y - wy) < p.fence_predict_arrive_s * v)
            turn = at & (legs == 0) & np.isfinite(nx)
            wx, wy = np.where(turn, nx, wx), np.where(turn, ny, wy)
            legs = legs + at
            done = (legs >= 2) | ((legs == 1) & ~np.isfinite(nx))
            if all(o is not None or d for o, d in zip(out, done)):
                break
        return out

    def target_min(self, pic: Picture, vehicles) -> np.ndarray:
        """Per row, the nearest a target may be brought in (near a fence): lookahead_min_radii
        loiter radii (WP_LOITER_RAD / NAV_LOITER_RAD as read, else the sized turn radius) plus
        one command interval of flight. A GUIDED point is flown straight at only while the
        aircraft is outside its loiter circle's capture (AP_L1_Control::update_loiter switches
        from capture to circling where the two demands cross); nearer, it would circle it."""
        radius = np.array([v.params.perf.loiter_radius_m if v is not None and v.params.perf.loiter_radius_m
                           else pic.p.r_turn for v in vehicles], float)
        speed = np.maximum(np.asarray(pic.speed, float), pic.p.d_onesec)
        return self.cfg.lookahead_min_radii * np.abs(radius) + speed * self.cfg.command_interval_s

    def flying(self, pic: Picture, vehicles, held) -> np.ndarray:
        """Per row, the bearing from its fix to the target it was last sent, while held (nan: none)."""
        out = np.full(len(vehicles), np.nan)
        for k, v in enumerate(vehicles):
            t = v.guided.want_target if v is not None and held[k] else None
            if t is not None:
                out[k] = float(geo.bearing(pic.lat[k], pic.lon[k], t.lat, t.lon))
        return out

    def mission_exits(self, pic: Picture, vehicles, ask) -> np.ndarray:
        """Per row: asked (``ask``, the rows being handed back), in a fence, and its mission flown
        from here predicted to leave it, less handback_fence_clearance_m, within fence_predict_s
        (``_predicted_exit``, the breach warning's own prediction), or its waypoint more than
        fence_ask_max off its heading: handed back then, its autopilot turns to it either way (the
        L1 takes the shorter turn and past 0.9 pi keeps its last: AP_L1_Control::_prevent_indecision),
        and the prediction flies one. Held on, it is turned that far round on the side predicted
        (envelope.inside_bearings), then released."""
        out = np.zeros(len(vehicles), bool)
        rows = [k for k, v in enumerate(vehicles) if ask[k] and v is not None and v.envelope is not None
                and v.envelope.horizontal and bool(v.envelope.inside(pic.fleet.x[k], pic.fleet.y[k]))]
        f = pic.fleet
        behind = [k for k in rows if np.isfinite(f.wx[k]) and np.isfinite(f.wy[k]) and abs(float(geo.wrap180(
            geo.compass(f.wx[k] - f.x[k], f.wy[k] - f.y[k]) - f.heading[k]))) > pic.p.fence_ask_max]
        out[behind] = True
        rows = [k for k in rows if k not in behind]
        if rows:
            c = self.cfg.handback_fence_clearance_m
            envs = [replace(vehicles[k].envelope, margin=vehicles[k].envelope.margin + c) for k in rows]
            t = self._predicted_exit(pic, rows, envs)
            out[rows] = [e is not None for e in t]
        return out

    def floor(self, v: Vehicle) -> float:
        """No target below this (m above home): --alt-floor, else the aircraft's own."""
        return self.cfg.alt_floor if self.cfg.alt_floor is not None else v.place.floor(self.cfg.params.alt_safe)

    def level(self, v: Vehicle | None, t: Track) -> float:
        """A horizontal resolution's target altitude: level at the mission leg's altitude (the
        fix's when no leg is known), within the aircraft's floor and --alt-ceiling (the fence's
        band is applied by the plan, to every target it steers)."""
        alt = t.fix.alt if t.fix is not None else 100.0
        if v is None:
            return alt
        leg = v.place.current_alt()
        alt = max(leg if leg is not None else alt, self.floor(v))
        return alt if self.cfg.alt_ceiling is None else min(alt, self.cfg.alt_ceiling)

    def vertical(self, d, pic: Picture, tracks, vehicles, alt) -> Vertical | None:
        """What plan needs to resolve vertically (--resolve vertical|both), or None."""
        cfg = self.cfg
        if cfg.resolve == "horizontal":
            return None
        mission_alt = [v.place.current_alt() if v is not None else None for v in vehicles]
        perf = [v.params.perf if v is not None else None for v in vehicles]
        return Vertical(
            cfg.resolve, np.array([a if m is None else m for a, m in zip(alt, mission_alt)], float),
            np.array([t.sysid for t in tracks]),
            np.array([f.climb_limit if f is not None else 0.0 for f in perf], float),
            np.array([f.sink_limit if f is not None else 0.0 for f in perf], float),
            np.array([v.sense if v is not None else 0 for v in vehicles], int),
            policy.step(pic.fleet, None, pic.p, "none").bearing,
            np.array([self.floor(v) if v is not None else -np.inf for v in vehicles], float), cfg.alt_ceiling,
            # (coordinated's own search is not run twice: its fallback, tuned, looks further)
            policy.step(pic.fleet, d.state(), pic.p.replace(cpa_horizon=pic.p.cpa_horizon + pic.p.resolve_horizon_s),
                        "tuned" if cfg.avoidance == "coordinated" else cfg.avoidance))

    def act(self, d, pic: Picture, tracks, vehicles, controlled, now: float, stopping: bool,
            log_events: Callable, started: float | None) -> list[Send]:
        """The decision to commands: the plan's actions, each a guided target or a hand-back.
        ``stopping``: the service is stopping (nothing new is taken, and what it holds is
        released when clear, its mission tested as always); ``log_events(v, now)`` drains a
        vehicle's machine events after its command."""
        self.started = started
        cfg = self.cfg
        held = np.array([v is not None and v.guided.holding and not v.guided.releasing for v in vehicles], bool)
        if stopping:
            controlled = controlled & held      # stopping: only what we hold is still steered (and released when clear)
        last = np.array([v.last_repelled if v is not None else -math.inf for v in vehicles], float)
        resume = [v.place.resume_seq if v is not None else 0 for v in vehicles]
        alt = [self.level(v, t) for t, v in zip(tracks, vehicles)]
        vertical = self.vertical(d, pic, tracks, vehicles, alt)
        # stopping, even the steer policy lets each aircraft go once nothing repels it
        policy_now = "intervene" if stopping else cfg.policy
        # stopping too, an aircraft goes back only once its mission is clear: what is still held
        # at exit_grace_s goes back then anyway (release_all), but one released into a conflict
        # its own mission flies it into has nobody left to steer it out
        check_mission = pic.p.handback_horizon > 0
        last, actions = plan(d, pic, controlled, held, last, resume, alt, now, policy_now, cfg.hold_s,
                             cfg.lookahead_s, vertical, check_mission=check_mission,
                             dist_min=self.target_min(pic, vehicles), clearance=cfg.fence_clearance_m,
                             mission_exits=(lambda rows: self.mission_exits(pic, vehicles, rows)) if check_mission else None,
                             flying=self.flying(pic, vehicles, held))
        for k, v in enumerate(vehicles):
            if v is not None:
                v.last_repelled = float(last[k])
                if vertical is not None:
                    v.sense = int(vertical.sense[k])
        out: list[Send] = []
        for a in actions:
            v = vehicles[a.row]
            msgs: list = []
            if v.guided.holding and v.track.fix is not None:
                # position-target has no ack: the track turning toward the point is its ack
                f = v.track.fix
                v.guided.observe_track(f.lat, f.lon, f.heading, now)
            if isinstance(a, Steer):
                msgs += self._steer(v, a, d, tracks, pic, vertical, now)
            else:
                msgs += v.guided.release(a.seq, now)
                if msgs:
                    log.info("%s clear: handing back to AUTO at mission item %d", v.track.name, a.seq)
                    msgs.append(statustext(f"APF: clear, AUTO at item {a.seq}"))
                    why = f"to {v.place.resume_note()}: clear of every field for the hold time"
                    if check_mission:
                        why += (f", its mission predicted {pic.p.handback_d_safe:.0f} m clear for "
                                f"{pic.p.handback_horizon:g} s")
                    self.book.handback(v, a.seq, now, why)
            out += [Send(v.link, v.sysid, m) for m in msgs]
            log_events(v, now)
        return out

    def _steer(self, v: Vehicle, a: Steer, d, tracks, pic: Picture, vertical, now: float) -> list:
        wanted = Target(a.lat, a.lon, a.alt)
        starting = not v.guided.holding
        target = self._rate_limited(v, wanted, starting, now)
        msgs = v.guided.steer(target, now)
        sent = bool(msgs)
        if starting and v.guided.holding:
            msgs += self._announce(v, a.row, d, tracks, target, pic.fleet, now,
                                   vertical.early if vertical is not None else None)
        if v.guided.holding and v.guided.want_target == target and target is wanted and (sent or starting):
            sent_brg = float(geo.bearing(pic.lat[a.row], pic.lon[a.row], a.lat, a.lon))
            self.book.target(v, a.row, d, tracks, target, pic.fleet, self.alerting.alerts, self.alerting.measures,
                             now, dec.INTERVENTION if starting else dec.TARGET_CHANGE, sent_bearing=sent_brg)
        return msgs

    def _rate_limited(self, v: Vehicle, target: Target, starting: bool, now: float) -> Target:
        """The target to send: ``target``, or the one already sent while the command interval
        since it runs (within half a tick: a late tick must not make the next one wait a whole
        period more); the first target of a hold goes at once."""
        held = v.guided.want_target
        if starting or held is None or held.key == target.key:
            if starting:
                v.target_set_at = now
            return target
        if now - v.target_set_at < self.cfg.command_interval_s - 0.5 / self.cfg.tick_hz:
            v.targets_held_back += 1
            return held                  # the one sent stands until the interval is up
        v.target_set_at = now
        return target

    def _announce(self, v: Vehicle, k: int, d, tracks, target: Target, fleet: Fleet, now: float,
                  early=None) -> list:
        j, dist = int(d.threat[k]), d.threat_dist[k]
        if j < 0 and early is not None and early.threat[k] >= 0:
            # held for a climb or descent on the longer horizon (--resolve vertical|both)
            j, dist = int(early.threat[k]), early.threat_dist[k]
        if j >= 0:
            brg = float(geo.compass(fleet.x[j] - fleet.x[k], fleet.y[j] - fleet.y[k]))
            why = f"intruder {tracks[j].name} at {dist:.0f} m bearing {brg:03.0f}"
        else:
            why = "steer policy"
        what = (f"GUIDED {v.form.value} to {target.lat:.6f},{target.lon:.6f} at {target.alt:.0f} m "
                f"(bearing {d.bearing[k]:03.0f}, turn {d.turn[k]:+.1f})")
        log.info("%s: %s: %s", v.track.name, why, what)
        self.interventions += 1
        self.log.append({"t": round(now - (self.started or now), 2), "aircraft": v.track.name,
                                       "why": why, "what": what})
        return [statustext(f"APF: {why}"[:50])]

    def monitor(self, tracks, vehicles, fleet: Fleet) -> None:
        if len(tracks) < 2:
            return
        sep = separation.min_separation(fleet.x, fleet.y)
        for k, v in enumerate(vehicles):
            if v is not None:
                v.min_sep = min(v.min_sep, float(sep[k]))
                if sep[k] < self.cfg.params.d_conflict:
                    v.conflicts += 1
