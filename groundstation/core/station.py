"""The ground station's sans-IO core: messages and times in, messages to send out.

:class:`GroundStation` takes ``on_message(link, msg, now)``, ``tick(now)``, ``poll(now)`` and
``release_all(now)``; each returns a list of :class:`Send` (link index, the sysid it is for or
None for everyone on the link, a pymavlink message). It opens no socket and reads no clock, so
a test drives it with ``simlink``'s autopilots and impairment on any time it likes; the I/O
shell (:mod:`groundstation.shell.service`) only moves bytes.

Each tick is two pure steps between the protocol machines:

* :func:`picture`: tracks to the fleet arrays the APF takes, with latency compensation (every
  track predicted to when the commands land, a commanded aircraft along its own turn toward
  its known goal, stale tracks widened, the tuned horizon lengthened by the round trip);
* :func:`plan`: the APF's decision to steer and release actions, with the hold hysteresis and
  the target placement.

Policies:

* ``intervene`` (default): the autopilot flies its own mission in AUTO; an aircraft is taken
  into GUIDED only while a repulsive force acts on it (and ``hold_s`` after), then handed back
  to AUTO at the mission item it should be on.
* ``steer``: the paper's: every aircraft is steered every tick.

The target sent lies ``lookahead_s`` seconds of flight ahead on the APF's bearing (not the
paper's one second): ArduPlane loiters at a reached guided point, so a lost command must not
leave an aircraft circling a point 11 m ahead of it.
"""

from __future__ import annotations

import logging
import math
import random
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import alerts as alerts_mod, apf, coordinated, geo, predict, separation
from groundstation.shell import decision_log as dec
from groundstation.mav.autopilots import AutopilotProfile, profile_for
from groundstation.mav.channel import CommandChannel
from groundstation.mav.commands import CommandForm, RetryPolicy, Target, copies_for_loss
from groundstation.shell.course import Course
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.mav.handover import Handover, State
from groundstation.shell.journal import Held
from groundstation.mav.mission import MissionClient
from groundstation.avoid.params import PAPER, Params
from groundstation.mav.peers import Action, Beacon, Presence, Role, heartbeat_message, heartbeat_sign, is_peer_heartbeat
from groundstation.core.percentiles import Percentiles
from groundstation.mav.performance import ParamReader, sized
from groundstation.mav.rtt import RttEstimator
from groundstation.mav.signing import Verdict, Verifier
from groundstation.mav.telemetry import Ask, TelemetryPolicy, TelemetryRequest
from groundstation.mav.tracks import ClockOffset, Track

log = logging.getLogger("groundstation")

POLICIES = ("intervene", "steer")
# horizontal: turn (the APF's bearing, the target at the altitude flown); vertical: keep to the
# mission's course and climb or descend; both: turn and climb or descend (issue 19)
RESOLVE = ("horizontal", "vertical", "both")
COMMAND_FORMS = tuple(f.value for f in CommandForm)


TAKEOFF_SPEED = 1.0        # m/s: a track faster than this after one slower is taking off (tick_now)


@dataclass
class Config:
    connect: list[str]
    tick_hz: float = 1.0
    # at most one new target per aircraft this often, whatever tick_hz (the paper's 1 Hz command
    # rate): faster decisions refine what the next command carries, they do not flood the link
    # or supersede a command still on its way (the start of a hold goes at once)
    command_interval_s: float = 1.0
    # wall seconds a decision may take before coordinated's unsolved clusters fly tuned (set by
    # the Service from its tick period and clock speed: decision_budget_share of a period);
    # None: no wall-clock budget, the decision a function of its inputs (the core's tests)
    decision_budget_s: float | None = None
    decision_budget_share: float = 0.5
    avoidance: str = "tuned"
    policy: str = "intervene"
    command: str | None = None      # None: each autopilot's own default form (autopilots.py)
    sysid: int = 255
    compid: int = 190
    course: Course | None = None
    forward: str | None = None
    tlog: str | None = None
    status: str | None = None
    summary: str | None = None      # the --json summary, rewritten atomically every tick (service.py)
    duration: float | None = None
    compensate: bool = True
    hold_s: float = 3.0             # intervene: stay in GUIDED this long after the last repulsion
    lookahead_s: float = 15.0      # s of flight to the target: far beyond the loiter capture (2 r_turn)
    # m/s: a fix this fast newer than a disarmed HEARTBEAT says airborne (Track.flying); below
    # any fixed wing's stall, above a walk or a taxi
    flying_speed: float = 6.0
    lost_timeout: float = 3.0       # MAVSDK declares a vehicle lost ~3 s after its last HEARTBEAT
    forget_after: float = 20.0      # a lost track is still avoided this long at its prediction
    params: Params = field(default_factory=lambda: PAPER)
    reconnect_s: float = 2.0
    download_missions: bool = True
    redundancy: int | None = None   # copies of each command; None: from each link's loss (copies_for_loss)
    telemetry_hz: float = 4.0       # GLOBAL_POSITION_INT rate asked of every aircraft (0: ask nothing)
    state: str | None = None        # the journal of what we hold; None: journal.default_path(connect)
    journal: bool = True            # False: keep no journal (tests that do not want one)
    size_to_aircraft: bool = True   # size the APF's horizon and turn to each aircraft's performance
    standby: bool = False           # start as the standby: track and log, command nothing
    peer_listen_s: float = 2.0      # listen this long (from the first aircraft heard) for an active peer before commanding
    peer_timeout_s: float = 3.0     # an active peer silent this long is gone: the standby takes over
    beacon_hz: float = 2.0          # TIMESYNC requests a second: the round trip, and behind MAVProxy our sign of life (peers.py)
    nonce: int | None = None        # tie-break between two services started together (random if None)
    route_quiet_s: float = 2.0      # a sysid's route moves to a continuing stream only after this silence
    route_doubt_s: float = 5.0      # an aircraft two sources claim is not commanded until this long after
    signing_key: bytes | None = None  # MAVLink 2 signing (groundstation.mav.signing): we sign, and check
    decision_answer_s: float = 10.0  # a decision's command unanswered this long is logged as such
    decisions: str | None = None    # the decision log, JSON lines (groundstation.shell.decision_log)
    web: str | None = None          # HOST:PORT of the operator's page (groundstation.shell.web)
    tiles: str | None = None        # the page's map tiles, a {z}/{x}/{y} URL (None: no map)
    require_signing: bool = False   # with a key: ignore every frame from an aircraft not signed with it
    resolve: str = "horizontal"     # how a threat is resolved: turn, climb/descend, or both (RESOLVE)
    alt_floor: float | None = None  # m above home: no guided target below (vertical resolution)
    alt_ceiling: float | None = None  # m above home: none above
    exit_grace_s: float = 30.0      # on stop, keep what we hold this long at most, until each is clear

    def check(self) -> None:
        if self.avoidance not in apf.MODES:
            raise ValueError(f"--avoidance {self.avoidance!r}: choose one of {', '.join(apf.MODES)}")
        if self.policy not in POLICIES:
            raise ValueError(f"--policy {self.policy!r}: choose one of {', '.join(POLICIES)}")
        if self.command is not None and self.command not in COMMAND_FORMS:
            raise ValueError(f"--command {self.command!r}: choose one of {', '.join(COMMAND_FORMS)}")
        if not self.connect:
            raise ValueError("give at least one --connect URL")
        if self.require_signing and not self.signing_key:
            raise ValueError("--require-signing needs --signing-key")
        if self.resolve not in RESOLVE:
            raise ValueError(f"--resolve {self.resolve!r}: choose one of {', '.join(RESOLVE)}")
        for name, v in (("--alt-floor", self.alt_floor), ("--alt-ceiling", self.alt_ceiling)):
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} {v!r}: give metres above home")
        if self.alt_floor is not None and self.alt_ceiling is not None and self.alt_floor >= self.alt_ceiling:
            raise ValueError(f"--alt-floor {self.alt_floor:g} must be below --alt-ceiling {self.alt_ceiling:g}")
        if self.web:
            from groundstation.shell.web import parse_address
            parse_address(self.web)
        if self.tiles and not self.web:
            raise ValueError("--tiles needs --web")


FORWARD = -1       # Send.link for what only a forwarded GCS is told (alerts): no aircraft link


@dataclass(frozen=True)
class Send:
    link: int               # a link index, or FORWARD
    sysid: int | None       # the system it is for (routing); None: every peer on the link
    msg: object
    source: int | None = None   # pack as this system (COLLISION about an aircraft); None: ours


class MissionPlace:
    """The one record of where an aircraft is in its mission.

    ``items`` are its navigation items [(seq, lat, lon, alt)]; ``reported`` is the last
    MISSION_CURRENT; ``expected`` is the item it should be on, which follows ``reported`` in
    AUTO and is advanced by the service while the aircraft is held (a waypoint passed within
    d_thres counts, checked at every fix as the autopilot checks every step), so that the APF
    steers for the next one and the hand-back resumes at the right item."""

    def __init__(self, first_seq: int = 1):
        self.first_seq = int(first_seq)   # ArduPilot's item 0 is home, never flown
        self.items: list | None = None
        # True while ``items`` are a download's first items only (seq up to the last received)
        self.partial = False
        self.reported: int | None = None
        self.expected: int | None = None

    def set_items(self, waypoints, fix, partial: bool) -> None:
        """The mission's waypoint items as (seq, lat, lon, alt above home), all of them or a
        download's first ones (``partial``)."""
        self.items = [(it.seq, it.lat, it.lon, _alt_above_home(it, fix)) for it in waypoints]
        self.partial = partial

    def on_mission_current(self, seq: int, held: bool) -> None:
        self.reported = int(seq)
        if self.expected is None or not held:
            self.expected = int(seq)

    def waypoint(self, seq: int | None):
        for s, la, lo, _ in self.items or []:
            if s == seq:
                return la, lo
        return None

    def current_waypoint(self):
        return self.waypoint(self.expected)

    def current_alt(self) -> float | None:
        """The altitude (above home) of the item it should be on: where the hand-back returns it
        (in AUTO ArduPlane flies to next_WP_loc's altitude, Plane::set_next_WP); None if not known."""
        for s, _, _, alt in self.items or []:
            if s == self.expected:
                return None if alt is None else float(alt)
        return None

    def advance_past(self, lat: float, lon: float, d_thres: float) -> None:
        while self.expected is not None:
            wp = self.waypoint(self.expected)
            if wp is None or float(geo.distance(lat, lon, wp[0], wp[1])) >= d_thres:
                return
            self.expected += 1

    @property
    def resume_seq(self) -> int:
        """The item to hand back at: one the autopilot will accept. AP_Mission::set_current_cmd
        refuses an index past the mission's end (and MISSION_SET_CURRENT is then never echoed,
        so a hand-back to it would wait out every retry in GUIDED); home (0) is not flown."""
        seq = self.expected if self.expected is not None else self.reported
        seq = self.first_seq if seq is None else max(int(seq), self.first_seq)
        if self.items and not self.partial:
            seq = min(seq, max(s for s, *_ in self.items))
        return seq


class Vehicle:
    """One cooperative aircraft: its track, its mission place, and its protocol machines, all
    sharing one round-trip estimate."""

    def __init__(self, link: int, sysid: int, compid: int, profile: AutopilotProfile, cfg: Config):
        self.link, self.sysid, self.compid, self.profile = link, sysid, compid, profile
        self.rtt = RttEstimator()
        self.track = Track(link, sysid, clock=ClockOffset(rtt=self.rtt))
        self.place = MissionPlace(first_seq=1 if profile.home_at_seq0 else 0)
        self.mission = MissionClient(sysid, compid, own_system=cfg.sysid, own_component=cfg.compid,
                                     home_at_seq0=profile.home_at_seq0, rtt=self.rtt)
        self.form = command_form_for(profile, cfg.command)
        self.guided = Handover(sysid, compid, profile=profile, form=self.form, retry=RetryPolicy(),
                               rtt=self.rtt, own_system=cfg.sysid, own_component=cfg.compid, pipeline=True)
        # its own channel: SET_MESSAGE_INTERVAL's acks never answer a guided command
        self.telemetry = TelemetryRequest(
            CommandChannel(sysid, compid, retry=RetryPolicy(), rtt=self.rtt, own_system=cfg.sysid,
                           own_component=cfg.compid), TelemetryPolicy(want_hz=cfg.telemetry_hz))
        self.params = ParamReader(sysid, compid, profile.performance_params, rtt=self.rtt,
                                  own_system=cfg.sysid, own_component=cfg.compid)
        self.mission_requested_at: float | None = None
        self.lost_reported = False    # its lost track is in the decision log
        self.conflicts = 0
        self.min_sep = math.inf
        self.last_repelled = -math.inf
        self.seen = False
        self.adopted = False          # held by a previous run of ours (journal), taken back
        self.signed = False           # it has sent a frame signed with our key
        self.source = None            # the address its frames come from, on a many-peer link
        self.source_seen_at = -math.inf
        self.route_doubt_at = -math.inf   # another source claimed its sysid
        self.rival = None
        self.rival_reported_at = -math.inf
        self.sense = 0                # vertical resolution while held: +1 climbs, -1 descends
        self.target_set_at = -math.inf    # its last new target (Config.command_interval_s)
        self.targets_held_back = 0        # new targets not sent for the command interval


def command_form_for(profile: AutopilotProfile, asked: str | None) -> CommandForm:
    """The form asked for if the autopilot steers by it, else the autopilot's default."""
    if asked is None:
        return profile.default_form
    form = CommandForm(asked)
    return form if form in profile.forms else profile.default_form


# ------------------------------------------------------------------------------------------
# The two pure steps of a tick
# ------------------------------------------------------------------------------------------
@dataclass
class Picture:
    """The fleet as the APF sees it at one decision."""

    fleet: Fleet
    p: Params               # the parameters of this decision (the horizon grown by the RTT)
    lat: np.ndarray         # the fixes themselves
    lon: np.ndarray
    speed: np.ndarray
    alt: np.ndarray | None = None   # the fixes' altitudes above home (targets are given in these)


def picture(tracks: list[Track], waypoints: list, goals: list, controlled, frame: geo.LocalFrame,
            now: float, p: Params, compensate: bool, avoidance: str, rtt: float, loss: float,
            plan_alt: list | None = None) -> Picture:
    """Tracks to the APF's fleet arrays.

    ``waypoints[k]``: (lat, lon) each aircraft steers for, or None; ``goals[k]``: (lat, lon)
    it is known to be flying to (its acknowledged guided target when held, its mission
    waypoint in AUTO), or None; ``controlled[k]``: may be commanded; ``rtt``, ``loss``: the
    fleet's median round trip and loss; ``plan_alt[k]``: the altitude above home a held
    aircraft returns to on hand-back (its mission item's), None for one on its own mission.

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
    wx, wy = _local(frame, waypoints)
    turn_rate = np.array([t.turn_rate for t in tracks], float)
    if compensate:
        gx, gy = _local(frame, goals)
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
                       turn_rate=turn_rate)
    return Picture(fleet, p, lat, lon, speed, alt)


def _local(frame: geo.LocalFrame, points: list):
    """(lat, lon) or None per row to local metres; nan where None."""
    has = np.array([q is not None for q in points], bool)
    la = np.array([q[0] if q is not None else 0.0 for q in points], float)
    lo = np.array([q[1] if q is not None else 0.0 for q in points], float)
    x, y = frame.to_local(la, lo) if len(points) else (np.zeros(0), np.zeros(0))
    return np.where(has, x, np.nan), np.where(has, y, np.nan)


@dataclass(frozen=True)
class Steer:
    row: int
    target: Target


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
    ``vertical`` flies); ``floor``/``ceiling``: the user's limits above home (None: none);
    ``early``: the APF's decision over a horizon resolve_horizon_s longer (a climb needs more
    warning than a turn): who must climb or descend, and against whom."""

    resolve: str
    base: np.ndarray
    ids: np.ndarray
    climb: np.ndarray
    sink: np.ndarray
    sense: np.ndarray
    attract: np.ndarray
    floor: float | None = None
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
         vertical: Vertical | None = None, check_mission: bool = True) -> tuple[np.ndarray, list]:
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
    Without it, or under horizontal, the target is at ``alt``."""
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
    actions: list = []
    for k in np.flatnonzero(controlled):
        if steer[k]:
            tlat, tlon = geo.destination(pic.lat[k], pic.lon[k], bearing[k], dist[k])
            actions.append(Steer(int(k), Target(float(tlat), float(tlon), float(alts[k]))))
        elif held[k]:
            actions.append(Release(int(k), int(resume_seq[k])))
    return last, actions


# ------------------------------------------------------------------------------------------
# The core
# ------------------------------------------------------------------------------------------
class GroundStation:
    """Every vehicle on every link, the APF once a tick, and what to send.

    ``inherited``: what a previous run's journal says it held (groundstation.shell.journal); each
    such aircraft is adopted when first heard, if it is still in GUIDED, and then handed back
    by the next tick unless a repulsion keeps it."""

    def __init__(self, cfg: Config, links: int, inherited: list | None = None):
        cfg.check()
        self.inherited = {(h.link, h.sysid): h for h in (inherited or [])}
        self.cfg, self.p = cfg, cfg.params
        self.links = int(links)
        self.vehicles: dict[tuple[int, int], Vehicle] = {}
        self.traffic: dict[int, Track] = {}           # ADS-B, keyed by ICAO address
        self.frame: geo.LocalFrame | None = None
        self.apf_state: dict[tuple, tuple] = {}       # APFState.row() per track key (looping, last choice)
        self.started: float | None = None
        self.ticks = 0
        self.timed_out_ticks = 0      # decisions whose wall-clock budget degraded clusters to tuned
        self.last_rx = 0.0
        self.invalid_positions = 0
        self.interventions = 0
        # bounded, for long runs: the decisions' costs in a fixed histogram, the last interventions
        self.decision_ms = Percentiles()
        self.decision_latency_ms = Percentiles()
        self.interventions_log: deque[dict] = deque(maxlen=256)
        self.sized_params = self.p
        # an adopted aircraft's first fix asks for a decision now rather than at the next tick:
        # it has been circling unattended since the crash
        self.tick_now = False
        # a service restarting on a journal of its own was the active one when it died: it takes
        # its aircraft back at once rather than listening first (if a standby took over meanwhile,
        # both are active for a moment and the nonce decides)
        role = Role.STANDBY if cfg.standby else (Role.ACTIVE if self.inherited else Role.LISTENING)
        self.nonce = cfg.nonce if cfg.nonce is not None else random.SystemRandom().randrange(1, 0xFFFF)
        self.presence = Presence(self.nonce, role, cfg.peer_listen_s, cfg.peer_timeout_s)
        # the shell reads the journal and calls take_over: "take-over" (another service's aircraft,
        # by their modes and its journal) or "journal" (only what a gone writer's journal says)
        self.journal_request: str | None = None
        self.aircraft_since: float | None = None     # the first aircraft heartbeat (peers.py: the listening window)
        self.next_beacon = -math.inf
        self.verifier = Verifier(cfg.signing_key) if cfg.signing_key else None
        self.unix_offset = 0.0          # now + this = Unix time, for signing timestamps (the shell sets it)
        self.rejected = {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}
        self.route_alerts = 0
        # the operator's picture (groundstation.avoid.alerts, groundstation.shell.decision_log)
        self.board = alerts_mod.AlertBoard(self.p)
        self.alerts: list[alerts_mod.Alert] = []
        self.measures: dict[tuple[int, int], alerts_mod.Measure] = {}
        self.last_picture: Picture | None = None
        self.last_tracks: list[Track] = []
        self.decisions: deque[dict] = deque(maxlen=1000)    # the recent ones, for the page
        self.new_decisions: list[dict] = []                 # not yet taken by the shell's log
        self.awaiting: dict[tuple[int, int], tuple[dict, object]] = {}   # a target or hand-back's answer

    # -- messages -------------------------------------------------------------------------------
    def source_of(self, link: int, sysid: int):
        """Where replies to (link, sysid) go: the source the core trusts for it, or None."""
        v = self.vehicles.get((link, sysid))
        return None if v is None else v.source

    def on_message(self, link: int, msg, now: float, source=None) -> list[Send]:
        """``source``: where it came from on a link with many peers (a udpin address), or None.
        Admitted (signing), then a peer's heartbeat, a new vehicle, or a known one's message
        from its trusted source, in that order."""
        sysid, compid, kind = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        self.last_rx = now
        admitted, signed = self._admit(link, sysid, msg, now)
        if not admitted:
            return []
        if kind == "HEARTBEAT" and is_peer_heartbeat(msg):
            sign = heartbeat_sign(msg)
            if sign is not None:
                self._apply(self.presence.heard(*sign, "heartbeat", now), now)
            return []
        v = self.vehicles.get((link, sysid))
        if v is None:
            # a vehicle is an autopilot when component 1 sends HEARTBEAT (MAVLink microservices,
            # heartbeat.md); GCSs and companions (type GCS, autopilot INVALID) are not aircraft
            if kind != "HEARTBEAT" or compid != 1 or msg.type == mavlink.MAV_TYPE_GCS \
                    or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                if kind == "ADSB_VEHICLE":
                    self._on_adsb(msg, now)
                return []
            v = self.vehicles[(link, sysid)] = self._discover(link, sysid, compid, msg)
            v.source = source
        if source is not None and v.source is not None and source != v.source:
            moved, alert = self._another_source(v, source, msg, signed, now)
            if not moved:
                return alert
        if source is not None and source == v.source:
            v.source_seen_at = now
        v.signed = v.signed or signed
        out = self._vehicle_message(v, msg, kind, compid, now)
        self._log_events(v, now)
        return out

    def _admit(self, link: int, sysid: int, msg, now: float) -> tuple[bool, bool]:
        """(admitted, signed with our key). Without a key everything is admitted, unsigned."""
        if self.verifier is None:
            return True, False
        verdict = self.verifier.check(msg.get_msgbuf(), now + self.unix_offset)
        if verdict is Verdict.BAD:
            self.rejected["bad"] += 1             # wrong key, replayed, or stale: never taken
            return False, False
        if verdict is Verdict.GOOD:
            return True, True
        if self.cfg.require_signing:
            self.rejected["unsigned"] += 1
            return False, False
        known = self.vehicles.get((link, sysid))
        if known is not None and known.signed:
            # an aircraft that signs signs everything (ArduPilot's GCS_Signing): an unsigned
            # frame in its name is someone else's, and moves nothing of it
            self.rejected["unsigned_from_signed"] += 1
            return False, False
        return True, False

    def _vehicle_message(self, v: Vehicle, msg, kind: str, compid: int, now: float) -> list[Send]:
        """One message of a known vehicle to its track, place, machines; what they answer."""
        link, sysid, own = v.link, v.sysid, compid == v.compid
        out: list = []
        if own:
            v.track.loss.on_seq(compid, msg.get_seq())
        if kind == "HEARTBEAT" and own:
            was_armed = v.track.armed
            v.track.on_heartbeat(msg, now)
            if v.seen and v.track.armed and not was_armed:
                self.tick_now = True        # armed: it flies now, decide on it before the next tick
            if not v.seen:
                out += [Send(link, sysid, m) for m in v.params.start(now)]     # reading is not commanding
                if self.aircraft_since is None:
                    self.aircraft_since = now
            v.seen = True
        elif kind == "GLOBAL_POSITION_INT":
            self._on_position(v, msg, now)
        elif kind == "COMMAND_ACK" and own:
            out += [Send(link, sysid, m) for m in v.telemetry.on_command_ack(msg, now)]
        elif kind in ("PARAM_VALUE", "PARAM_ERROR") and own:
            v.params.on_message(msg, now)
        elif kind == "MISSION_CURRENT":
            v.place.on_mission_current(msg.seq, v.guided.holding)
        elif kind == "TIMESYNC":
            out += self._on_timesync(v, msg, now)
        elif kind == "ADSB_VEHICLE":
            self._on_adsb(msg, now)
        replies = v.mission.on_message(msg, now) if v.mission.busy else []
        if v.mission.done and (v.place.items is None or v.place.partial) and v.mission.mission is not None:
            wps = v.mission.mission.waypoint_items()
            v.place.set_items(wps, v.track.fix, partial=False)
            log.info("sysid %d: mission downloaded, %d waypoints", sysid, len(wps))
        elif (kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and (v.place.items is None or v.place.partial)
              and (part := v.mission.received) is not None):
            # the first items of a download still under way (they grow only as an item comes):
            # the one the aircraft flies to is known long before the last arrives (a restarted
            # download keeps what is known)
            wps = part.waypoint_items()
            if len(wps) > len(v.place.items or []):
                v.place.set_items(wps, v.track.fix, partial=True)
        first_heard = kind == "HEARTBEAT" and own and v.guided.modes.mode is None
        replies += v.guided.on_message(msg, now)
        if first_heard and v.guided.modes.mode is not None:
            self._take_over_or_not(v, now)
        return out + [Send(link, sysid, m) for m in replies]

    def _on_position(self, v: Vehicle, msg, now: float) -> None:
        if not v.track.on_global_position_int(msg, now):
            self.invalid_positions += 1
            return
        if v.adopted and v.track.fixes == 1:
            self.tick_now = True
        v.telemetry.on_position(msg.time_boot_ms / 1000.0)
        f, prev = v.track.fix, v.track.prev
        speed = math.hypot(f.vn, f.ve)
        if prev is not None and math.hypot(prev.vn, prev.ve) < TAKEOFF_SPEED <= speed:
            # it was standing and now moves (launched, or armed with its HEARTBEAT still to come):
            # an aircraft seen only standing was never predicted to fly, so its first decision
            # cannot wait for the next tick (issue 17: aircraft launched 44 m apart, converging)
            self.tick_now = True
        v.params.perf.observe_speed(speed)
        if v.guided.holding:
            v.place.advance_past(f.lat, f.lon, self.p.d_thres)

    def _discover(self, link: int, sysid: int, compid: int, hb) -> Vehicle:
        profile = profile_for(hb.autopilot)
        v = Vehicle(link, sysid, compid, profile, self.cfg)
        log.info("discovered sysid %d on link %d (type %d, %s), steering by %s",
                 sysid, link, hb.type, profile.name, v.form.value)
        if self.cfg.command is not None and v.form.value != self.cfg.command:
            log.warning("sysid %d: %s does not steer by %s; using %s instead", sysid, profile.name,
                        self.cfg.command, v.form.value)
        c = self.cfg.course
        if c is not None and sysid - 1 in c.routes:
            # a course file's waypoints are the vehicle's mission items 1..n (seq 0 is HOME)
            v.place.items = [(k + 1, lat, lon, alt) for k, (lat, lon, alt) in enumerate(c.routes[sysid - 1].waypoints)]
        return v

    # -- one active service per airspace (groundstation.mav.peers) ------------------------------
    @property
    def role(self) -> Role:
        return self.presence.role

    @property
    def role_changes(self) -> list[tuple[float, str]]:
        return self.presence.changes

    def _update_role(self, now: float) -> None:
        """Called at every poll, not only at ticks: a standby takes over within a poll of the
        active one's timeout, and its first command follows at once (tick_now)."""
        if self.started is not None:
            self._apply(self.presence.update(now, self.started, self.aircraft_since), now)

    def _apply(self, changes, now: float) -> None:
        for c in changes:
            (log.warning if c.after is Role.STANDBY else log.info)("%s", c.why)
            if c.action is Action.TAKE_OVER or c.action is Action.ADOPT:
                self.take_over([], now)           # by the aircraft's modes; the shell adds the journal's targets
                self.journal_request = "take-over"
            elif c.action is Action.ADOPT_JOURNAL:
                self.journal_request = "journal"
            elif c.action is Action.LET_GO:
                for v in self.vehicles.values():
                    if v.guided.holding:
                        v.guided.let_go(now)      # the other service commands it now: never fight it
                        self._log_events(v)

    def _beacon(self, now: float) -> list[Send]:
        """TIMESYNC requests, ``beacon_hz`` a second, to every aircraft on every link: their
        answers give our round trip and, behind MAVProxy, tell the other services we are here."""
        if self.cfg.beacon_hz <= 0 or now < self.next_beacon:
            return []
        self.next_beacon = now + 1.0 / self.cfg.beacon_hz
        ts1 = Beacon.at(self.nonce, self.role, now).ts1()
        return [Send(i, None, mavlink.MAVLink_timesync_message(0, ts1)) for i in range(self.links)]

    def take_over(self, inherited: list, now: float, by_modes: bool = True) -> None:
        """A standby became active: every aircraft held by the service it replaces (the shared
        journal's, or, without one, any found in its hold mode) is adopted, so the next tick hands
        it back or keeps it held. ``by_modes`` False: only the journal's (a service that became
        active after listening never takes an aircraft someone else holds on its mode alone)."""
        journaled = {(h.link, h.sysid): h for h in inherited}
        for key, v in self.vehicles.items():
            h = journaled.pop(key, None)
            if h is None and not by_modes:
                continue
            target = Target(*h.target) if h is not None and h.target else v.guided.flying_target
            if v.adopted and v.guided.state is State.HOLDING:
                if target is not None and v.guided.flying_target is None:
                    v.guided.flying_target = target       # the journal knows what it was flying
                continue
            # while we stood by, nothing of ours put anything in GUIDED: an aircraft in its hold
            # mode now is the replaced service's (held elsewhere, or seen entering it from AUTO)
            if v.guided.state not in (State.FREE, State.HELD_ELSEWHERE) or not v.guided.modes.shows(v.guided.guided_mode):
                continue
            v.guided.adopt(target, now)
            v.adopted, v.last_repelled = True, -math.inf
            if h is not None and v.place.expected is None:
                v.place.expected = h.resume_seq
            log.warning("%s: held by the service we replace (%s); adopted", v.track.name,
                        "its journal says so" if h is not None else f"found in {v.guided.modes.name()}")
        self.inherited.update(journaled)
        self.tick_now = True

    @property
    def commanding(self) -> bool:
        return self.role in (Role.ACTIVE, Role.STOPPING)

    def stop(self, now: float) -> None:
        """Asked to stop: from now on nothing new is taken, and what is held is handed back by
        the ordinary hold hysteresis, each when its own encounter is over (plan()); the shell
        bounds the wait by ``exit_grace_s`` and then hands back the rest (release_all)."""
        self._apply(self.presence.stop(now), now)

    def _another_source(self, v: Vehicle, source, msg, signed: bool, now: float) -> tuple[bool, list]:
        """A frame in v's name from another address than its route. The route moves only for a
        source that proves itself: a frame signed with our key, or, without signing, a stream
        that continues the aircraft's own (the next MAVLink sequence number from its autopilot,
        with the old address silent for ``route_quiet_s``: a radio that rebound its port), never
        for a lone HEARTBEAT. Anything else is two sources claiming one sysid: it is reported,
        the frame is dropped, and the aircraft is not commanded while the doubt lasts."""
        last = v.track.loss.last.get(msg.get_srcComponent())
        continues = last is not None and msg.get_seq() == (last + 1) % 256
        if signed or (continues and now - v.source_seen_at >= self.cfg.route_quiet_s):
            log.warning("%s: moved from %s to %s (%s)", v.track.name, v.source, source,
                        "signed" if signed else "its stream continues")
            v.source, v.source_seen_at = source, now
            return True, []
        v.route_doubt_at = now
        self.route_alerts += 1
        if v.rival != source or now - v.rival_reported_at > 10.0:
            v.rival, v.rival_reported_at = source, now
            log.warning("%s: two sources claim it: %s (trusted) and %s; not commanding it while in doubt",
                        v.track.name, v.source, source)
            return False, [Send(v.link, v.sysid, statustext(f"APF: 2 sources claim sysid {v.sysid}"))]
        return False, []

    def _take_over_or_not(self, v: Vehicle, now: float) -> None:
        """The vehicle's first heartbeat: was it left in GUIDED, and by whom?"""
        h = self.inherited.pop((v.link, v.sysid), None)
        in_hold = v.guided.modes.shows(v.guided.guided_mode)
        if h is not None:
            if in_hold:
                target = Target(*h.target) if h.target else None
                v.guided.adopt(target, now)
                v.adopted = True
                v.last_repelled = -math.inf          # handed back at the next tick unless repelled
                if v.place.expected is None:
                    v.place.expected = h.resume_seq
                log.warning("%s: left in %s by this service's previous run (journal, %s); adopted: "
                            "handing it back at item %d unless it is still repelled",
                            v.track.name, v.guided.modes.name(), h.state, v.place.resume_seq)
            else:
                log.warning("%s: held by the previous run (journal) but now in %s: nothing to hand back",
                            v.track.name, v.guided.modes.name())
        elif in_hold:
            v.guided.found_held(now)
            log.warning("%s: found in %s and no journal of ours says why: held by someone else; "
                        "not commanding it until it is back in AUTO", v.track.name, v.guided.modes.name())

    def held_records(self, now: float) -> list:
        """What the journal must say now: every aircraft this service holds, and, until they are
        heard, those a previous run held."""
        out = []
        for v in self.vehicles.values():
            g = v.guided
            if not g.holding:
                continue
            t = g.flying_target or g.want_target
            out.append(Held(v.link, v.sysid, g.state.value, (t.lat, t.lon, t.alt) if t else None,
                            v.place.resume_seq, round(now, 3)))
        out += [h for k, h in self.inherited.items() if k not in self.vehicles]
        return out

    def _on_timesync(self, v: Vehicle, msg, now: float) -> list[Send]:
        # TIMESYNC: our request carries tc1=0 and a Beacon in ts1; the answer echoes ts1 with
        # the aircraft's clock in tc1 (GCS_MAVLINK::handle_timesync). An answer to our own
        # request gives the round trip; an answer to another service's is its sign of life.
        if msg.tc1 != 0:
            b = Beacon.decode(msg.ts1)
            if b is None:
                return []                         # an answer to someone else's (MAVProxy's, the aircraft's)
            if b.nonce == self.nonce:
                if b.age(now) < 60:
                    v.track.clock.on_rtt(b.age(now))
            else:
                self._apply(self.presence.heard(b.nonce, b.role, "timesync", now), now)
            return []
        if msg.tc1 == 0:
            # the aircraft asks: answer with our clock, echoing its ts1 (ArduPilot does ask)
            return [Send(v.link, v.sysid, mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1))]
        return []

    def _on_adsb(self, msg, now: float) -> None:
        t = self.traffic.get(msg.ICAO_address)
        if t is None:
            t = self.traffic[msg.ICAO_address] = Track(-1, msg.ICAO_address, cooperative=False)
            log.info("ADS-B traffic %06X %s", msg.ICAO_address, msg.callsign)
        if not t.on_adsb_vehicle(msg, now):
            self.invalid_positions += 1

    def _log_events(self, v: Vehicle, now: float | None = None) -> None:
        for e in v.guided.drain_events():
            log.info("sysid %d: %s", v.sysid, e)
        for kind, what, result, attempts in v.guided.drain_failures():
            if now is None:
                now = self.last_rx
            ack = f"{result}" + (f" after {attempts} attempt(s)" if attempts else "")
            pending = self.awaiting.get(v.track.key)
            if kind == "failed" and pending is not None and pending[1][0] == "target" and "MODE" not in what:
                self._emit(v.track.key, "failed: " + ack)       # the target command it awaited
            self._decide(now, kind=dec.REFUSED if kind == "refused" else dec.FAILED, v=v, ack=ack, detail=what)

    # -- protocol timers ------------------------------------------------------------------------
    def poll(self, now: float) -> list[Send]:
        self._update_role(now)
        out: list[Send] = self._beacon(now)
        for v in self.vehicles.values():
            msgs = []
            if self.cfg.download_missions and (v.place.items is None or v.place.partial) and v.seen:
                if not v.mission.busy and (v.mission_requested_at is None or now - v.mission_requested_at > 5.0):
                    v.mission_requested_at = now
                    msgs += v.mission.start_download(now)
            if v.mission.busy:
                msgs += v.mission.poll(now)
            msgs += v.guided.poll(now)
            if v.seen:
                msgs += v.params.poll(now)
                # asking for a stream rate is a command: the active service's, to an aircraft it hears
                if self.commanding and not (v.track.fix is not None and v.track.is_lost(now, self.cfg.lost_timeout)):
                    msgs += v.telemetry.start(now) if v.telemetry.state is Ask.IDLE else v.telemetry.poll(now)
            out += [Send(v.link, v.sysid, m) for m in msgs]
            self._log_events(v, now)
        self._resolve_awaiting(now)
        return out

    # -- the tick -------------------------------------------------------------------------------
    def live(self, now: float) -> list[Track]:
        """Every track that is still avoided: cooperative and ADS-B, not forgotten."""
        out = [v.track for v in self.vehicles.values() if v.track.fix is not None]
        out += [t for t in self.traffic.values() if t.fix is not None]
        return [t for t in out if t.age(now) <= self.cfg.forget_after]

    def tick(self, now: float) -> list[Send]:
        t0 = time.perf_counter()
        self.tick_now = False
        if self.started is None:
            self.started = now
        self.ticks += 1
        cfg = self.cfg
        for v in self.vehicles.values():
            v.guided.copies = cfg.redundancy or copies_for_loss(v.track.loss.fraction)
        self._update_role(now)
        out = [Send(i, None, heartbeat_message(self.role, self.nonce)) for i in range(self.links)]
        self._lost_tracks(now)
        tracks = self.live(now)
        if not tracks:
            self.last_tracks, self.last_picture = [], None
            return out + self._update_alerts([], set(), now)
        vehicles = [self.vehicles.get(t.key) if t.cooperative else None for t in tracks]
        if self.frame is None:
            self.frame = geo.LocalFrame.around(np.array([t.fix.lat for t in tracks]),
                                               np.array([t.fix.lon for t in tracks]))
        waypoints = [v.place.current_waypoint() if v is not None else None for v in vehicles]
        goals = [_known_goal(v, waypoints[k], now) for k, v in enumerate(vehicles)]
        controlled = np.array([v is not None and not t.is_lost(now, cfg.lost_timeout) and t.custom_mode is not None
                               and t.flying(cfg.flying_speed)       # never an aircraft on the ground
                               and now - v.route_doubt_at > cfg.route_doubt_s      # not from a doubtful route
                               for t, v in zip(tracks, vehicles)], bool)
        rtts = [v.rtt.srtt for v in self.vehicles.values() if v.rtt.srtt is not None]
        losses = [v.track.loss.fraction for v in self.vehicles.values()]
        # sized to the aircraft flown (their parameters, their speed), fleet-wide
        p = sized(self.p, [v.params.perf for k, v in enumerate(vehicles) if v is not None and controlled[k]]) \
            if cfg.size_to_aircraft else self.p
        # the coordinated mode's held manoeuvres count down by the decision period
        p = p.replace(decision_hz=cfg.tick_hz)
        self.sized_params = p
        plan_alt = [v.place.current_alt() if v is not None and v.guided.holding else None for v in vehicles]
        pic = picture(tracks, waypoints, goals, controlled, self.frame, now, p, cfg.compensate,
                      cfg.avoidance, float(np.median(rtts)) if rtts else 0.0,
                      float(np.median(losses)) if losses else 0.0, plan_alt)
        state = APFState.from_rows([self.apf_state.get(t.key) for t in tracks])
        d = apf.step(pic.fleet, state, pic.p, cfg.avoidance,
                     None if cfg.decision_budget_s is None else t0 + cfg.decision_budget_s)
        if d.timed_out:
            self.timed_out_ticks += 1
        new_state = d.state()
        for k, t in enumerate(tracks):
            self.apf_state[t.key] = new_state.row(k)
        self._monitor(tracks, vehicles, pic.fleet)
        self.last_tracks, self.last_picture = tracks, pic
        out += self._alerts(d, pic, tracks, vehicles, now)
        if cfg.avoidance != "none" and self.commanding:
            out += self._act(d, pic, tracks, vehicles, controlled, now)
        ms = (time.perf_counter() - t0) * 1000
        self.decision_ms.add(ms)
        if self.last_rx:
            self.decision_latency_ms.add((now - self.last_rx) * 1000 + ms)
        return out

    def _act(self, d, pic: Picture, tracks, vehicles, controlled, now: float) -> list[Send]:
        cfg = self.cfg
        n = len(tracks)
        held = np.array([v is not None and v.guided.holding and not v.guided.releasing for v in vehicles], bool)
        if self.role is Role.STOPPING:
            controlled = controlled & held      # stopping: only what we hold is still steered (and released when clear)
        last = np.array([v.last_repelled if v is not None else -math.inf for v in vehicles], float)
        resume = [v.place.resume_seq if v is not None else 0 for v in vehicles]
        alt = [t.fix.alt if t.fix is not None else 100.0 for t in tracks]
        vertical = None
        if cfg.resolve != "horizontal":
            mission_alt = [v.place.current_alt() if v is not None else None for v in vehicles]
            perf = [v.params.perf if v is not None else None for v in vehicles]
            vertical = Vertical(
                cfg.resolve, np.array([a if m is None else m for a, m in zip(alt, mission_alt)], float),
                np.array([t.sysid for t in tracks]),
                np.array([f.climb_limit if f is not None else 0.0 for f in perf], float),
                np.array([f.sink_limit if f is not None else 0.0 for f in perf], float),
                np.array([v.sense if v is not None else 0 for v in vehicles], int),
                apf.step(pic.fleet, None, pic.p, "none").bearing, cfg.alt_floor, cfg.alt_ceiling,
                # (coordinated's own search is not run twice: its fallback, tuned, looks further)
                apf.step(pic.fleet, d.state(), pic.p.replace(cpa_horizon=pic.p.cpa_horizon + pic.p.resolve_horizon_s),
                         "tuned" if cfg.avoidance == "coordinated" else cfg.avoidance))
        # stopping, even the steer policy lets each aircraft go once nothing repels it
        policy = "intervene" if self.role is Role.STOPPING else cfg.policy
        # stopping, what is held goes back at exit_grace_s anyway: no test of its mission
        check_mission = self.role is not Role.STOPPING and pic.p.handback_horizon > 0
        last, actions = plan(d, pic, controlled, held, last, resume, alt, now, policy, cfg.hold_s,
                             cfg.lookahead_s, vertical, check_mission=check_mission)
        for k in range(n):
            if vehicles[k] is not None:
                vehicles[k].last_repelled = float(last[k])
                if vertical is not None:
                    vehicles[k].sense = int(vertical.sense[k])
        out: list[Send] = []
        for a in actions:
            v = vehicles[a.row]
            msgs: list = []
            if v.guided.holding and v.track.fix is not None:
                # position-target has no ack: the track turning toward the point is its ack
                f = v.track.fix
                v.guided.observe_track(f.lat, f.lon, f.heading, now)
            if isinstance(a, Steer):
                starting = not v.guided.holding
                target = self._rate_limited(v, a.target, starting, now)
                sent = v.guided.steer(target, now)
                msgs += sent
                if starting and v.guided.holding:
                    msgs += self._announce(v, a.row, d, tracks, target, pic.fleet, now,
                                           vertical.early if vertical is not None else None)
                if v.guided.holding and v.guided.want_target == target and target is a.target and (sent or starting):
                    self._decide_target(v, a.row, d, tracks, target, pic.fleet, now,
                                        dec.INTERVENTION if starting else dec.TARGET_CHANGE)
            else:
                msgs += v.guided.release(a.seq, now)
                if msgs:
                    log.info("%s clear: handing back to AUTO at mission item %d", v.track.name, a.seq)
                    msgs.append(statustext(f"APF: clear, AUTO at item {a.seq}"))
                    why = "clear of every field for the hold time"
                    if check_mission:
                        why += (f", its mission predicted {pic.p.handback_d_safe:.0f} m clear for "
                                f"{pic.p.handback_horizon:g} s")
                    self._decide_handback(v, a.seq, now, why)
            out += [Send(v.link, v.sysid, m) for m in msgs]
            self._log_events(v, now)
        return out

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

    def _announce(self, v: Vehicle, k: int, d: apf.Decision, tracks, target: Target, fleet: Fleet, now: float,
                  early: apf.Decision | None = None) -> list:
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
        self.interventions_log.append({"t": round(now - (self.started or now), 2), "aircraft": v.track.name,
                                       "why": why, "what": what})
        return [statustext(f"APF: {why}"[:50])]

    def _monitor(self, tracks, vehicles, fleet: Fleet) -> None:
        if len(tracks) < 2:
            return
        sep = separation.min_separation(fleet.x, fleet.y)
        for k, v in enumerate(vehicles):
            if v is not None:
                v.min_sep = min(v.min_sep, float(sep[k]))
                if sep[k] < self.p.d_conflict:
                    v.conflicts += 1

    # -- alerts (groundstation.avoid.alerts) ------------------------------------------------------------
    def _alerts(self, d: apf.Decision, pic: Picture, tracks, vehicles, now: float) -> list[Send]:
        """This decision's pair measures, the alert machines, and what a forwarded GCS is told."""
        f = pic.fleet
        sysids = [t.sysid for t in tracks]
        commanding = set()
        for k, v in enumerate(vehicles):
            j = int(d.threat[k])
            if v is not None and j >= 0 and v.guided.holding and not v.guided.releasing:
                commanding.add(tuple(sorted((sysids[k], sysids[j]))))
        speed = f.speed if f.speed is not None else np.full(len(f), self.p.d_onesec)
        alt = [t.fix.alt for t in tracks]
        measures = alerts_mod.assess(sysids, f.x, f.y, f.heading, speed, alt, self.p, commanding)
        adsb = {t.sysid for t in tracks if not t.cooperative}
        return self._update_alerts(measures, adsb, now)

    def _update_alerts(self, measures, adsb: set, now: float) -> list[Send]:
        self.measures = {m.pair: m for m in measures}
        self.alerts, edges, cleared = self.board.update(measures, now)
        out: list[Send] = []
        for a in edges:
            i, j = a.pair
            if a.level is alerts_mod.Level.NONE:
                text, sev = f"APF alert clear {i}-{j}", mavlink.MAV_SEVERITY_INFO
            else:
                text = (f"APF {a.level.name.lower()} {i}-{j}: miss {a.miss_m:.0f}m in {a.t_cpa_s:.0f}s, "
                        f"{a.range_m:.0f}m")
                sev = {alerts_mod.Level.ADVISORY: mavlink.MAV_SEVERITY_NOTICE,
                       alerts_mod.Level.WARNING: mavlink.MAV_SEVERITY_WARNING}.get(a.level, mavlink.MAV_SEVERITY_CRITICAL)
            log.info("alert %s: %s", a.edge.value, text)
            out.append(Send(FORWARD, None, statustext(text, sev)))
        # COLLISION once a decision (AP_Avoidance::handle_threat_gcs_notify: once a second while a
        # threat lasts, and a cleared one, at threat level NONE, for a few seconds after), about
        # each of our aircraft in the pair, from that aircraft's system id: a GCS shows COLLISION
        # on the vehicle that sent it, and has no other field to say which aircraft is threatened
        ours = {v.sysid for v in self.vehicles.values()}
        reports = [(a.pair, a.level, a.commanding, a.t_cpa_s, a.alt_delta_m, a.miss_m) for a in self.alerts]
        reports += [(m.pair, alerts_mod.Level.NONE, False, m.t_cpa_s, m.alt_delta_m, m.miss_m) for m in cleared]
        for pair, level, cmd, t_cpa, dalt, miss in reports:
            for me, other in (pair, pair[::-1]):
                if me in ours and me not in adsb:
                    out.append(Send(FORWARD, None, collision_message(other, level, cmd, t_cpa, dalt, miss,
                                                                    adsb=other in adsb), source=me))
        return out

    # -- the decision log (groundstation.shell.decision_log) -------------------------------------------
    def _decide(self, now: float, kind: str, v: Vehicle, awaiting=None, **fields) -> dict:
        r = dec.record(t=now + self.unix_offset, t_s=round(now - (self.started if self.started is not None else now), 3),
                       kind=kind, aircraft=v.sysid, link=v.link,
                       avoidance=f"{self.cfg.avoidance}/{self.cfg.policy}", form=v.form.value, **fields)
        if awaiting is None:
            self.decisions.append(r)
            self.new_decisions.append(r)
        else:
            previous = self.awaiting.get(v.track.key)
            if previous is not None:
                self._emit(v.track.key, "superseded")
            self.awaiting[v.track.key] = (r, awaiting, now)
        return r

    def _emit(self, key, ack: str) -> None:
        r, _, _ = self.awaiting.pop(key)
        r["ack"] = ack
        self.decisions.append(r)
        self.new_decisions.append(r)

    def _decide_target(self, v: Vehicle, k: int, d: apf.Decision, tracks, target: Target, fleet: Fleet,
                       now: float, kind: str) -> None:
        j = int(d.threat[k])
        me = v.sysid
        intruders = [tracks[j].sysid] if j >= 0 else []
        intruders += [q for a in self.alerts if me in a.pair for q in a.pair if q != me and q not in intruders]
        m = self.measures.get(tuple(sorted((me, intruders[0])))) if intruders else None
        brg = float(geo.compass(fleet.x[j] - fleet.x[k], fleet.y[j] - fleet.y[k])) if j >= 0 else None
        self._decide(now, kind, v, awaiting=("target", target, v.guided.handbacks), intruders=intruders,
                     range_m=None if j < 0 else round(float(d.threat_dist[k]), 1),
                     bearing_deg=None if brg is None else round(brg, 1),
                     miss_m=None if m is None else round(m.miss_m, 1), t_cpa_s=None if m is None else round(m.t_cpa_s, 1),
                     target={"lat": round(target.lat, 7), "lon": round(target.lon, 7), "alt": round(target.alt, 1)},
                     detail=f"APF bearing {d.bearing[k]:.0f}, turn {d.turn[k]:+.1f}"
                     + ("" if j >= 0 else " (steer policy)" if self.cfg.policy == "steer"
                        else f" (no force this tick: held for {self.cfg.hold_s:.0f} s after the last)"))

    def _decide_handback(self, v: Vehicle, seq: int, now: float, why: str) -> None:
        self._decide(now, dec.HAND_BACK, v, awaiting=("handback", seq, v.guided.handbacks),
                     target={"mission_item": int(seq)}, detail=why)

    def _resolve_awaiting(self, now: float) -> None:
        """A target's or a hand-back's answer, written into its decision once known."""
        acks = {CommandForm.GUIDED_ITEM: "MISSION_ACK", CommandForm.REPOSITION: "COMMAND_ACK",
                CommandForm.POSITION_TARGET: "the track turning to it"}
        for key, (r, (what, arg, handbacks), t0) in list(self.awaiting.items()):
            v = self.vehicles.get(key)
            g = v.guided
            if what == "target":
                if g.flying_target == arg and g.flying_target_time is not None:
                    self._emit(key, f"accepted ({acks.get(g.form, 'ack')}) after {max(0.0, g.flying_target_time - t0):.2f} s")
                elif g.want_target != arg:
                    self._emit(key, "superseded" if g.state is State.HOLDING or g.releasing
                               else f"not flown: {g.state.value}")
            else:
                if g.handbacks > handbacks:
                    self._emit(key, f"AUTO seen after {now - t0:.2f} s")
                elif g.state is State.HOLDING:
                    self._emit(key, "abandoned: steered again")
                elif g.state is State.OVERRIDDEN:
                    self._emit(key, f"overridden: {g.modes.name()}")
            if key in self.awaiting and now - t0 > self.cfg.decision_answer_s:
                self._emit(key, f"no answer in {self.cfg.decision_answer_s:.0f} s")

    def _lost_tracks(self, now: float) -> None:
        for v in self.vehicles.values():
            if v.track.fix is None:
                continue
            lost = v.track.is_lost(now, self.cfg.lost_timeout)
            if lost and not v.lost_reported:
                f = v.track.fix
                self._decide(now, dec.LOST_TRACK, v, target=None, ack=None,
                             detail=f"no position for {v.track.age(now):.1f} s; last at {f.lat:.6f},{f.lon:.6f}; "
                                    f"avoided at its prediction for {self.cfg.forget_after:.0f} s"
                                    + ("; held: not commanded while lost" if v.guided.holding else ""))
            v.lost_reported = lost

    def drain_decisions(self) -> list[dict]:
        out, self.new_decisions = self.new_decisions, []
        return out

    # -- the end --------------------------------------------------------------------------------
    def release_all(self, now: float) -> list[Send]:
        """Ctrl-C, SIGTERM, --duration: every aircraft we hold goes back to AUTO (a standby holds
        none: what the active service holds is its own to hand back)."""
        out: list[Send] = []
        if not self.commanding:
            return out
        for v in self.vehicles.values():
            if v.guided.holding:
                msgs = v.guided.release(v.place.resume_seq, now)
                out += [Send(v.link, v.sysid, m) for m in msgs]
                if msgs:
                    self._decide_handback(v, v.place.resume_seq, now, "the service is stopping")
                self._log_events(v, now)
        return out

    def holding(self, now: float | None = None) -> list[Vehicle]:
        """The aircraft still ours: held, or on their way back to AUTO (given ``now``: only those
        still heard, the ones a stop's wait for clear air can still steer)."""
        if not self.commanding:
            return []
        return [v for v in self.vehicles.values() if v.guided.holding
                and (now is None or not v.track.is_lost(now, self.cfg.lost_timeout))]

    # -- reports --------------------------------------------------------------------------------
    def vehicle_status(self, v: Vehicle, now: float) -> dict:
        return {**v.track.status(now, self.cfg.lost_timeout), "autopilot": v.profile.name,
                "min_separation_m": None if math.isinf(v.min_sep) else round(v.min_sep, 1),
                "mission_items": len(v.place.items or []), "mission_current": v.place.reported,
                "mission_expected": v.place.expected, "guided": v.guided.summary(),
                "telemetry": v.telemetry.summary(), "performance": v.params.perf.as_dict()}

    def status(self, now: float) -> dict:
        return {"uptime_s": round(now - (self.started if self.started is not None else now), 2),
                "ticks": self.ticks, "interventions": self.interventions, "role": self.role.value,
                "nonce": self.nonce, "peers": self.presence.status(now), "role_changes": self.role_changes,
                "signing_rejected": dict(self.rejected), "route_alerts": self.route_alerts,
                "sized": {"cpa_horizon": round(self.sized_params.cpa_horizon, 2),
                          "dtheta_max": round(self.sized_params.dtheta_max, 2)},
                "tracks": [self.vehicle_status(v, now) for v in self.vehicles.values()]
                + [t.status(now, self.cfg.lost_timeout) for t in self.traffic.values()]}

    def snapshot(self, now: float, recent: int = 50) -> dict:
        """The operator's picture at ``now`` (groundstation.shell.web serves it): every aircraft with
        its fix, mode, target, mission legs ahead and predicted path over the avoidance horizon,
        all also in the airspace's local frame (metres east/north of ``frame``); the alerts in
        force; the recent decisions. Plain data: the shell hands a copy to the web thread."""
        frame = self.frame
        horizon = float(self.sized_params.cpa_horizon)
        craft = []
        rows = [(v, v.track) for v in self.vehicles.values() if v.track.fix is not None]
        rows += [(None, t) for t in self.traffic.values() if t.fix is not None]
        if frame is None and rows:
            frame = geo.LocalFrame.around(np.array([t.fix.lat for _, t in rows]), np.array([t.fix.lon for _, t in rows]))
        if rows:
            lat = np.array([t.fix.lat for _, t in rows])
            lon = np.array([t.fix.lon for _, t in rows])
            x, y = frame.to_local(lat, lon)
            hdg = np.array([t.fix.heading for _, t in rows])
            spd = np.array([math.hypot(t.fix.vn, t.fix.ve) for _, t in rows])
            goals = [None if v is None else _known_goal(v, v.place.current_waypoint(), now) for v, _ in rows]
            gx, gy = _local(frame, goals)
            steps = 6
            path = [(x.copy(), y.copy())]
            px, py, ph = x.copy(), y.copy(), hdg.copy()
            for _ in range(steps):
                px, py, ph = predict.toward_goals(px, py, ph, spd, gx, gy, np.full(len(rows), horizon / steps), self.p)
                path.append((px, py))
        for k, (v, t) in enumerate(rows):
            f = t.fix
            st = t.status(now, self.cfg.lost_timeout)
            e = {"sysid": t.sysid, "link": t.link, "name": t.name, "cooperative": t.cooperative,
                 "lat": f.lat, "lon": f.lon, "alt": round(f.alt, 1), "heading": round(f.heading, 1),
                 "speed": round(float(spd[k]), 2), "x": round(float(x[k]), 2), "y": round(float(y[k]), 2),
                 "fix_time": round(f.t + self.unix_offset, 3), "age_s": st["age_s"], "lost": st["lost"],
                 "path": [[round(float(px_[k]), 1), round(float(py_[k]), 1)] for px_, py_ in path],
                 "loss": st["packet_loss"], "rtt_s": st["rtt_s"]}
            if v is None:
                e.update(mode="ADS-B", held=False, target=None, telemetry_hz=None, mission=[], state=None)
            else:
                g = v.guided
                tgt = (g.want_target or g.flying_target) if g.holding else None
                if tgt is not None:
                    tx, ty = frame.to_local(np.array([tgt.lat]), np.array([tgt.lon]))
                    tgt = {"lat": tgt.lat, "lon": tgt.lon, "alt": tgt.alt, "x": round(float(tx[0]), 1),
                           "y": round(float(ty[0]), 1), "acknowledged": g.flying_target is not None and g.flying_target == g.want_target}
                ahead = [it for it in (v.place.items or []) if v.place.expected is None or it[0] >= v.place.expected][:3]
                if ahead:
                    mx, my = frame.to_local(np.array([it[1] for it in ahead]), np.array([it[2] for it in ahead]))
                    mission = [[int(it[0]), round(float(a), 1), round(float(b), 1)] for it, a, b in zip(ahead, mx, my)]
                else:
                    mission = []
                mode = "lost" if st["lost"] else ("held" if g.state is State.HELD_ELSEWHERE or g.overridden
                                                  else g.modes.name())
                e.update(mode=mode, held=g.holding, state=g.state.value, target=tgt,
                         telemetry_hz=v.telemetry.summary()["measured_hz"], mission=mission)
            craft.append(e)
        return {"time": round(now + self.unix_offset, 3), "uptime_s": round(now - (self.started if self.started is not None else now), 2),
                "role": self.role.value, "avoidance": self.cfg.avoidance, "policy": self.cfg.policy,
                "frame": None if frame is None else {"lat0": frame.lat0, "lon0": frame.lon0},
                "zones": {"conflict_m": self.p.d_conflict, "collision_m": self.p.d_collision, "horizon_s": round(horizon, 2)},
                "aircraft": craft, "alerts": [a.as_dict() for a in self.alerts],
                "decisions": list(self.decisions)[-recent:], "interventions": self.interventions}

    def aircraft_summary(self) -> list[dict]:
        out = []
        for v in self.vehicles.values():
            g = v.guided.summary()
            out.append({
                "aircraft": v.track.name, "link": v.link, "sysid": v.sysid, "seen": v.seen,
                "autopilot": v.profile.name, "form": v.form.value, "state": g["state"],
                "commands_sent": g["sent"], "commands_acknowledged": g["acknowledged"], "commands_failed": g["failed"],
                "transmissions": g["transmissions"], "copies": v.guided.copies,
                "targets_held_back": v.targets_held_back,
                "interventions": g["interventions"], "handbacks": g["handbacks"], "held_at_exit": v.guided.holding,
                "conflicts_seen": v.conflicts,
                "min_separation_m": None if math.isinf(v.min_sep) else round(v.min_sep, 1),
                "packet_loss": round(v.track.loss.fraction, 4),
                "clock_offset_s": None if v.track.clock.offset is None else round(v.track.clock.offset, 4),
                "rtt_s": None if v.rtt.srtt is None else round(v.rtt.srtt, 4),
                "invalid_positions": v.track.invalid, "signed": v.signed,
                "source": None if v.source is None else str(v.source), "rival_source": None if v.rival is None else str(v.rival),
                "telemetry_hz": v.telemetry.summary()["measured_hz"], "telemetry_asked": v.telemetry.state.value,
                "performance": v.params.perf.as_dict(), "params_missing": list(v.params.missing),
            })
        return out


def _alt_above_home(item, fix) -> float | None:
    """A mission item's altitude above home: as given in the RELATIVE_ALT frames; an absolute
    (MSL) one less the aircraft's home altitude as its fix shows it (alt - relative_alt); None
    when that is not known, or for a terrain frame (its height is above the ground below)."""
    if item.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
        if fix is None or not math.isfinite(fix.alt_amsl):
            return None
        return float(item.alt) - (fix.alt_amsl - fix.alt)
    if item.frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
        return None
    return float(item.alt)


def _known_goal(v: Vehicle | None, waypoint, now: float):
    """Where a cooperative aircraft is known to be flying: while held, the guided target it
    has had time to receive or acknowledged (Handover.believed_target; None if neither yet),
    else its mission waypoint."""
    if v is None:
        return None
    if v.guided.holding:
        t = v.guided.believed_target(now)
        return None if t is None else (t.lat, t.lon)
    return waypoint


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE):
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)


def collision_message(threat: int, level, commanding: bool, t_cpa: float, alt_delta: float, miss: float,
                      adsb: bool = False):
    """MAVLink COLLISION (247) about one threat: ``id`` is its sysid (its ICAO address for
    ADS-B traffic), its source the message it is known by (GLOBAL_POSITION_INT, or
    ADSB_VEHICLE), the threat level LOW for an advisory, HIGH from a warning on (as
    AP_Avoidance grades by time and distance to the closest approach), and the action
    MOVE_HORIZONTALLY while the service steers one of the pair away, else REPORT."""
    Level = alerts_mod.Level
    tl = {Level.NONE: mavlink.MAV_COLLISION_THREAT_LEVEL_NONE, Level.ADVISORY: mavlink.MAV_COLLISION_THREAT_LEVEL_LOW}
    return mavlink.MAVLink_collision_message(
        mavlink.MAV_COLLISION_SRC_ADSB if adsb else mavlink.MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT, int(threat),
        mavlink.MAV_COLLISION_ACTION_MOVE_HORIZONTALLY if commanding and level is Level.RESOLUTION
        else mavlink.MAV_COLLISION_ACTION_REPORT,
        tl.get(level, mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH), float(t_cpa), float(alt_delta), float(miss))
