"""The plan step of a tick: the APF's decision to steer and release actions, pure arrays.

:func:`plan` turns one decision (``policy.step``) over a :class:`Picture` into actions: a
repelled aircraft is steered ``lookahead_s`` of flight ahead on the APF's bearing; the hold is
hysteretic; a release waits until the aircraft's mission is predicted clear. With vertical
resolution, :func:`senses` and :func:`target_alt` choose who climbs and to what height.
The picture itself (tracks to these arrays) is the core's (``groundstation.core.picture``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.avoid import apf, coordinated, geo
from groundstation.avoid.envelope import inside_bearings, walls
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import Params


@dataclass
class Picture:
    """The fleet as the APF sees it at one decision."""

    fleet: Fleet
    p: Params               # the parameters of this decision (the horizon grown by the RTT)
    lat: np.ndarray         # the fixes themselves
    lon: np.ndarray
    speed: np.ndarray
    alt: np.ndarray | None = None   # the fixes' altitudes above home (targets are given in these)
    # lat/lon in the fleet's local metres (targets are placed from here; the fleet's x/y are
    # where the aircraft will be when the commands land); None: the fleet's x/y
    x0: np.ndarray | None = None
    y0: np.ndarray | None = None
    # the waypoint after each one's present waypoint (local metres; nan: none known): the leg its
    # autopilot turns onto there, which the fence-exit prediction flies too
    next_x: np.ndarray | None = None
    next_y: np.ndarray | None = None


@dataclass(frozen=True)
class Steer:
    """Steer row ``row`` to the point (lat, lon) at ``alt`` m above home."""
    row: int
    lat: float
    lon: float
    alt: float


@dataclass(frozen=True)
class Release:
    row: int
    seq: int


@dataclass
class Vertical:
    """What plan needs to resolve vertically (issue 19), one entry per row.

    ``base``: the altitude above home each returns to (its mission item's; the fix's when no
    mission is known); ``ids``: sysids, the tie-break; ``climb``/``sink``: m/s, the aircraft's
    TECS_CLMB_MAX / TECS_SINK_MAX (PX4 FW_T_CLMB_MAX / FW_T_SINK_MAX); ``sense``: the sense
    each held aircraft was given (+1 climb, -1 descend, 0 none), kept while it is held so a
    pair never swaps; ``attract``: the bearing toward its waypoint with no repulsion (what
    ``vertical`` flies); ``floor``: each row's lowest target altitude above home (an array, or None: none);
    ``ceiling``: the highest (None: none);
    ``early``: the APF's decision over a horizon resolve_horizon_s longer (a climb needs more
    warning than a turn): who must climb or descend, and against whom."""

    resolve: str
    base: np.ndarray
    ids: np.ndarray
    climb: np.ndarray
    sink: np.ndarray
    sense: np.ndarray
    attract: np.ndarray
    floor: np.ndarray | float | None = None
    ceiling: float | None = None
    early: apf.Decision | None = None


def senses(d: apf.Decision, pic: Picture, v: Vertical, steer) -> np.ndarray:
    """Who climbs and who descends: each steered aircraft against its strongest threat, the
    higher (predicted MSL altitude, more than 1 m apart) climbing and the lower descending,
    ties by sysid (the higher climbs). Both ends of a pair compute the same answer from the
    same arrays, so one climbs and the other descends. A sense once given is kept while held."""
    z = pic.fleet.z if pic.fleet.z is not None else np.zeros(len(pic.lat))
    out = np.where(steer, np.asarray(v.sense, int), 0)
    j = np.asarray(d.threat, int)
    if v.early is not None:
        j = np.where(v.early.threat >= 0, v.early.threat, j)
    new = steer & (out == 0) & (j >= 0)
    jj = np.where(j >= 0, j, 0)
    dz = z - z[jj]
    up = np.where(np.abs(dz) > 1.0, dz > 0, np.asarray(v.ids) > np.asarray(v.ids)[jj])
    return np.where(new, np.where(up, 1, -1), out)


def target_alt(pic: Picture, v: Vertical, sense, lookahead_s: float) -> np.ndarray:
    """Each row's target altitude above home: its base altitude, moved resolve_dz by its sense,
    led at most resolve_lead_s of its climb or sink rate from where it is (a GUIDED descent to
    a point more than ALT_SLOPE_MIN, 15 m, below is flown as a glide slope over the whole leg,
    Plane::setup_alt_slope, which a target re-sent every tick would never finish; a climb
    target beyond reach only saturates TECS), within the floor and ceiling."""
    p = pic.p
    base = np.asarray(v.base, float)
    # (the lead is in seconds of each aircraft's own climb or sink rate)
    goal = base + np.asarray(sense, float) * p.resolve_dz
    alt = pic.alt if pic.alt is not None else base
    lead = p.resolve_lead_s
    moving = np.asarray(sense) != 0
    want = np.clip(goal, alt - np.asarray(v.sink) * lead, alt + np.asarray(v.climb) * lead)
    want = np.where(moving, want, base)
    if v.floor is not None:
        want = np.maximum(want, v.floor)
    if v.ceiling is not None:
        want = np.minimum(want, v.ceiling)
    return want


def plan(d: apf.Decision, pic: Picture, controlled, held, last_repelled, resume_seq, alt,
         now: float, policy: str, hold_s: float, lookahead_s: float,
         vertical: Vertical | None = None, check_mission: bool = True,
         envelopes: list | None = None, dist_min=None, clearance: float = 0.0,
         mission_exits=None, flying=None) -> tuple[np.ndarray, list]:
    """The APF's decision to actions: returns the new last-repelled times and the actions.

    A repelled aircraft is steered ``lookahead_s`` of flight ahead on the APF's bearing. The
    hold is hysteretic: a repulsion that flickers off for a tick is no reason to hand back;
    the aircraft stays in GUIDED until ``hold_s`` has passed with nothing acting on it, then is
    released at ``resume_seq`` if its mission, flown from there, is predicted clear of every
    other aircraft (``coordinated.mission_separation`` at least ``handback_d_safe`` over
    ``handback_horizon``); until then it is steered on the decision's bearing, which with
    nothing acting on it is its waypoint's (``check_mission`` False, as when the service stops:
    no such test; what it holds then goes back at exit_grace_s anyway, better before it has
    gone). Under ``steer`` every controlled aircraft is steered.

    ``vertical`` (its ``resolve`` vertical or both): the target's altitude climbs or descends
    (``senses``, ``target_alt``); under ``vertical`` its bearing is the one to the waypoint,
    not the APF's. Its ``sense`` is updated in place (the caller keeps it per aircraft).
    Without it, or under horizontal, the target is at ``alt``.

    ``envelopes[k]`` (an ``envelope.Envelope``, or None; by default the picture fleet's): no target is sent whose flight (the
    aircraft's turn to it, predicted) leaves it; a bearing that would is turned to the nearest
    one that does not (``envelope.inside_bearings``, every steered aircraft at once), and the
    altitude kept within its band. Where no bearing's flight stays inside (the aircraft is
    outside already, or heading for the edge within its turn), no target is sent: one on its
    mission is not taken (its autopilot flies it, and its own fence action applies), one held
    keeps the target it has; the core reports a breach.

    ``dist_min`` (n,), optional: near a fence a target may be brought in to this distance on the
    decision's bearing before the bearing is turned (``envelope.inside_bearings``); ``clearance``:
    m every target keeps from the fence beyond its FENCE_MARGIN (its flight keeps the margin),
    or less where the aircraft is nearer the edge than that now. ``mission_exits``, optional: a
    function of the rows being released (an (n,) mask) giving which of them have a mission that,
    flown from here, is predicted to leave their envelope (n, bool); one is not handed back until
    its mission is not (asked only when some row is released: the prediction is not free).
    ``flying`` (n,), optional: the bearing from each fix to the target it was last sent (nan:
    none); where the fence rules out the decision's own bearing, the inside bearing nearest
    this one is taken."""
    vert = vertical is not None and vertical.resolve in ("vertical", "both")
    repelled = d.repelled
    if vert and vertical.early is not None:
        # a climb or descent is begun on the longer horizon's threats; ``vertical`` answers only
        # those, ``both`` turns too when the turn's own horizon sees one
        repelled = vertical.early.repelled if vertical.resolve == "vertical" else (repelled | vertical.early.repelled)
    last = np.where(repelled & controlled, now, np.asarray(last_repelled, float))
    steer = (now - last < hold_s) | (policy == "steer")
    dist = np.maximum(pic.speed, pic.p.d_onesec) * lookahead_s
    alts = np.asarray(alt, float)
    bearing = d.bearing
    if vert:
        sense = senses(d, pic, vertical, steer & controlled)
        vertical.sense[:] = sense
        alts = target_alt(pic, vertical, sense, lookahead_s)
        if vertical.resolve == "vertical":
            bearing = vertical.attract
    held = np.asarray(held, bool)
    releasing = held & ~steer & controlled
    if check_mission and releasing.any():
        # a hand-back into a conflict is re-taken a mode change later, while its AUTO leg turns it
        clear = coordinated.mission_separation(pic.fleet, bearing, repelled & controlled, pic.p,
                                               rows=releasing) >= pic.p.handback_d_safe
        steer = steer | (releasing & ~clear)
    if mission_exits is not None and releasing.any():
        # nor into its fence's edge: handed back there, its autopilot's turn for the next
        # waypoint swings it out (Plane::fence_check then flies FENCE_ACTION)
        steer = steer | (releasing & np.asarray(mission_exits(releasing), bool))
    actions: list = []
    # every steered aircraft in a fence: the bearings whose flights stay inside, all at once
    if envelopes is None:
        envelopes = pic.fleet.envelopes               # the picture's (core.picture): one source
    fenced = np.array([k for k in np.flatnonzero(controlled & steer) if envelopes is not None
                       and envelopes[k] is not None and envelopes[k].horizontal], dtype=np.intp)
    inside = {}
    if len(fenced):
        f = pic.fleet
        rate = f.turn_rate[fenced] if f.turn_rate is not None else np.zeros(len(fenced))
        x0, y0 = (f.x, f.y) if pic.x0 is None else (pic.x0, pic.y0)
        envs = [envelopes[k] for k in fenced]
        lo = None if dist_min is None else np.asarray(dist_min, float)[fenced]
        # the target's clearance, but never more than the room the aircraft has now
        clear = np.minimum(clearance, np.maximum(walls(envs, x0[fenced], y0[fenced])[0], 0.0)) if clearance > 0 else 0.0
        brg, length = inside_bearings(
            envs, f.x[fenced], f.y[fenced], bearing[fenced], dist[fenced], f.heading[fenced],
            pic.speed[fenced], rate, pic.p, x0[fenced], y0[fenced], dist_min=lo, clearance=clear,
            prefer=None if flying is None else np.asarray(flying, float)[fenced])
        inside = dict(zip(fenced.tolist(), zip(brg.tolist(), length.tolist())))
    for k in np.flatnonzero(controlled):
        if steer[k]:
            b, a = float(bearing[k]), float(alts[k])
            step = float(dist[k])
            env = envelopes[k] if envelopes is not None else None
            if env is not None:
                if env.horizontal:
                    b, step = inside[int(k)]
                    if np.isnan(b):
                        continue          # no target whose flight stays inside: none is sent
                a = env.clamp_alt(a)
            tlat, tlon = geo.destination(pic.lat[k], pic.lon[k], b, step)
            actions.append(Steer(int(k), float(tlat), float(tlon), a))
        elif held[k]:
            actions.append(Release(int(k), int(resume_seq[k])))
    return last, actions
