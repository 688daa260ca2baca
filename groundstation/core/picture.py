"""The picture step of a tick: every live track to the fleet arrays the APF takes, with latency
compensation (every track predicted to when the commands land, a commanded aircraft along its
own turn toward its known goal, stale tracks widened, the tuned horizon lengthened by the round
trip). What follows it, the plan step, is pure arrays: ``groundstation.avoid.plan``."""

from __future__ import annotations

import numpy as np

from groundstation.avoid import geo, predict
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import Params
from groundstation.avoid.plan import Picture
from groundstation.mav.tracks import Track


def picture(tracks: list[Track], waypoints: list, goals: list, controlled, frame: geo.LocalFrame,
            now: float, p: Params, compensate: bool, avoidance: str, rtt: float, loss: float,
            plan_alt: list | None = None, envelopes: list | None = None, next_waypoints: list | None = None,
            loiter: list | None = None) -> Picture:
    """Tracks to the APF's fleet arrays.

    ``waypoints[k]``: (lat, lon) each aircraft steers for, or None; ``goals[k]``: (lat, lon)
    it is known to be flying to (its acknowledged guided target when held, its mission
    waypoint in AUTO), or None; ``next_waypoints[k]``: the mission waypoint after
    ``waypoints[k]``, or None; ``controlled[k]``: may be commanded; ``rtt``, ``loss``: the
    fleet's median round trip and loss; ``plan_alt[k]``: the altitude above home a held
    aircraft returns to on hand-back (its mission item's), None for one on its own mission;
    ``envelopes[k]``: its fence in ``frame`` (avoid.envelope.Envelope) or None, which the
    field's walls and coordinated's feasibility read.

    Altitudes: every track predicted vertically as horizontally (Track.predicted_alt, MSL); a
    track without one is given an infinite vertical pad, so that no pair with it is ever
    judged vertically clear."""
    react = 0.0
    if compensate:
        # A command decided now lands one uplink delay later, and is acknowledged (or found
        # lost and re-sent) a round trip after that: predict every track to the moment the
        # commands take effect, and look that much further ahead.
        react = rtt * (1.0 + 2.0 * loss)
        # coordinated: a lost command leaves the last one in force until the re-sent one lands
        p = p.replace(cpa_horizon=p.cpa_horizon + p.latency_horizon_gain * react,
                      coord_t_lost=p.coord_t_lost + react)
    pred = [t.predicted(now + (t.clock.one_way_delay if compensate else 0.0), p, compensate) for t in tracks]
    lat = np.array([q[0] for q in pred])
    lon = np.array([q[1] for q in pred])
    x0, y0 = frame.to_local(lat, lon)
    x = x0 + np.array([q[2] for q in pred])
    y = y0 + np.array([q[3] for q in pred])
    heading = np.array([q[4] for q in pred])
    speed = np.array([q[5] for q in pred])
    pad = np.array([q[6] for q in pred])
    if compensate and len(speed):
        # what an aircraft may do unseen before a correction lands widens the separation
        # coordinated plans for (params.py coord_react_margin), and the one a hand-back must
        # keep in either mode: the release stays the wider of the two (hysteresis)
        grow = p.coord_react_margin * react * float(np.max(speed))
        p = p.replace(handback_d_safe=p.handback_d_safe + grow)
        if avoidance == "coordinated":
            p = p.replace(coord_d_safe=p.coord_d_safe + grow)
    if compensate and avoidance == "paper":
        pad = pad + speed * react          # the paper's field has no horizon: widen it instead
    wx, wy = local(frame, waypoints)
    turn_rate = np.array([t.turn_rate for t in tracks], float)
    if compensate:
        gx, gy = local(frame, goals)
        rows = np.flatnonzero(np.isfinite(gx))
        if len(rows):
            # the airframe's own turn toward its known goal, from the fix and the turn it was
            # seen in (groundstation.avoid.predict; live, by the L1 controller's law)
            fh = np.array([tracks[k].fix.heading for k in rows])
            dts = np.array([tracks[k].age(now + tracks[k].clock.one_way_delay) for k in rows])
            px, py, ph, pr = predict.toward_goals_turning(x0[rows], y0[rows], fh, turn_rate[rows], speed[rows],
                                                          gx[rows], gy[rows], dts, p)
            x[rows], y[rows], heading[rows], turn_rate[rows] = px, py, ph, pr
    # each aircraft at the speed it is seen flying (the tuned field's closest points of approach
    # need it: a 22 m/s ArduPlane is not the paper's 11.176 m/s Easystar)
    when = [now + (t.clock.one_way_delay if compensate else 0.0) for t in tracks]
    vert = np.array([t.predicted_alt(w, p, compensate) for t, w in zip(tracks, when)], float).reshape(-1, 3)
    z, vz, pad_z = vert[:, 0], vert[:, 1], vert[:, 2]
    known = np.isfinite(z)
    pad_z = np.where(known, pad_z, np.inf)
    alt = np.array([t.fix.alt for t in tracks], float)
    # the planned altitude in the same MSL frame: mission altitude above home + (MSL - above home)
    plan = np.array([np.nan if q is None else float(q) for q in (plan_alt or [None] * len(tracks))], float)
    z_plan = np.where(known, plan + np.array([t.fix.alt_amsl for t in tracks], float) - alt, np.nan)
    fleet = Fleet.make(x, y, heading, wx, wy, controlled=controlled, pad=pad if compensate else None, speed=speed,
                       z=np.where(known, z, 0.0), vz=np.where(known, vz, 0.0), pad_z=pad_z, z_plan=z_plan,
                       turn_rate=turn_rate, envelopes=envelopes,
                       loiter=None if loiter is None else [np.nan if r is None else r for r in loiter])
    nx, ny = local(frame, next_waypoints or [None] * len(tracks))
    return Picture(fleet, p, lat, lon, speed, alt, x0, y0, nx, ny)


def local(frame: geo.LocalFrame, points: list):
    """(lat, lon) or None per row to local metres; nan where None."""
    has = np.array([q is not None for q in points], bool)
    la = np.array([q[0] if q is not None else 0.0 for q in points], float)
    lo = np.array([q[1] if q is not None else 0.0 for q in points], float)
    x, y = frame.to_local(la, lo) if len(points) else (np.zeros(0), np.zeros(0))
    return np.where(has, x, np.nan), np.where(has, y, np.nan)
