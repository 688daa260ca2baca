"""One cooperative aircraft as the core knows it: its track, its place in its mission, and its
protocol machines, all sharing one round-trip estimate."""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.core.config import Config
from groundstation.mav.profiles import AutopilotProfile, profile_for
from groundstation.mav.channel import CommandChannel
from groundstation.mav.commands import CommandForm, RetryPolicy
from groundstation.mav.handover import Handover
from groundstation.mav.fence import FENCE, FenceParams, envelope
from groundstation.mav.mission import MissionClient
from groundstation.mav.phase import LANDING_CMDS, TAKEOFF_CMDS, Phase, phase_of
from groundstation.mav.performance import ParamReader
from groundstation.mav.rtt import RttEstimator
from groundstation.mav.telemetry import TelemetryPolicy, TelemetryRequest
from groundstation.mav.tracks import ClockOffset, Track

log = logging.getLogger("groundstation")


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
        # every item's MAV_CMD by seq (a download's items, DO_ commands too): the phase of
        # flight reads the current one, the hand-back skips a takeoff already flown
        self.commands: dict[int, int] = {}
        # the waypoints the service has moved it past since its autopilot last reported, and how
        # near it came: [(seq, m)], for the hand-back's log line
        self.passed: list = []

    def set_items(self, waypoints, fix, partial: bool) -> None:
        """The mission's waypoint items as (seq, lat, lon, alt above home), all of them or a
        download's first ones (``partial``)."""
        self.items = [(it.seq, it.lat, it.lon, alt_above_home(it, fix)) for it in waypoints]
        self.partial = partial

    def set_commands(self, items) -> None:
        self.commands = {int(it.seq): int(it.command) for it in items}

    def floor(self, safe_alt: float) -> float:
        """The lowest target altitude (above home) this aircraft is given: the lowest of its
        en-route waypoints (those before its landing sequence, whose approach descends), or
        ``safe_alt`` when none is known."""
        land = [s for s, c in self.commands.items() if c == mavlink.MAV_CMD_DO_LAND_START or c in LANDING_CMDS]
        first_land = min(land) if land else math.inf
        alts = [alt for s, _, _, alt in self.items or [] if alt is not None and s < first_land and s >= self.first_seq]
        return float(min(alts)) if alts else float(safe_alt)

    def on_mission_current(self, seq: int, held: bool) -> None:
        self.reported = int(seq)
        if self.expected is None or not held:
            self.expected = int(seq)
            self.passed = []

    def waypoint(self, seq: int | None):
        for s, la, lo, _ in self.items or []:
            if s == seq:
                return la, lo
        return None

    def current_waypoint(self):
        return self.waypoint(self.expected)

    def next_waypoint(self):
        """(lat, lon) of the waypoint item after the one it should be on: the leg its autopilot
        turns onto there (Plane::verify_nav_wp, then set_next_WP); None at the end or unknown."""
        seqs = [s for s, *_ in self.items or []]
        k = seqs.index(self.expected) + 1 if self.expected in seqs else len(seqs)
        return tuple(self.items[k][1:3]) if k < len(seqs) else None

    def current_alt(self) -> float | None:
        """The altitude (above home) of the item it should be on: where the hand-back returns it
        (in AUTO ArduPlane flies to next_WP_loc's altitude, Plane::set_next_WP); None if not known."""
        for s, _, _, alt in self.items or []:
            if s == self.expected:
                return None if alt is None else float(alt)
        return None

    def advance_past(self, lat: float, lon: float, d_thres: float) -> None:
        """Move ``expected`` on past every waypoint this fix comes within ``d_thres`` of. Not
        ArduPlane's own rule (AP_L1_Control::turn_distance, or past the finish line:
        Plane::verify_nav_wp): a held aircraft steered wide of its waypoint is brought back to
        it, and handed back to it, so that its mission is flown as planned (with ArduPlane's rule
        it skipped waypoints the avoidance had made it miss: `./run demo` reached 17 of the
        no-service run's 33 waypoints, twice, against 23 to 30)."""
        while self.expected is not None:
            wp = self.waypoint(self.expected)
            if wp is None:
                return
            off = float(geo.distance(lat, lon, wp[0], wp[1]))
            if off >= d_thres:
                return
            self.passed.append((self.expected, off))
            self.expected += 1

    @property
    def resume_seq(self) -> int:
        """The item to hand back at: one the autopilot will accept. AP_Mission::set_current_cmd
        refuses an index past the mission's end (and MISSION_SET_CURRENT is then never echoed,
        so a hand-back to it would wait out every retry in GUIDED); home (0) is not flown."""
        seq = self.expected if self.expected is not None else self.reported
        seq = self.first_seq if seq is None else max(int(seq), self.first_seq)
        # never back into a takeoff already flown (only an aircraft en route is held): ArduPlane
        # would start it again from where it is, on the course it then holds (Plane::do_takeoff,
        # Plane::verify_takeoff's "Holding course")
        last = max(self.commands, default=seq)
        while self.commands.get(seq) in TAKEOFF_CMDS and seq < last:
            seq += 1
        if self.items and not self.partial:
            seq = min(seq, max(s for s, *_ in self.items))
        return seq

    def resume_note(self) -> str:
        """Why the hand-back goes to ``resume_seq`` (the decision log says it)."""
        seq = self.resume_seq
        asked = self.expected if self.expected is not None else self.reported
        skipped = [s for s, c in self.commands.items() if c in TAKEOFF_CMDS and asked is not None and asked <= s < seq]
        flown = "; ".join(f"item {s} passed while held, {off:.0f} m off" for s, off in self.passed if s < seq)
        return (f"mission item {seq}" + (f" (item {', '.join(map(str, skipped))}, a takeoff, already flown)"
                                         if skipped else "") + (f" ({flown})" if flown else ""))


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
        # its geofence: the FENCE mission type and the FENCE_* parameters (groundstation.mav.fence)
        self.fence_client = MissionClient(sysid, compid, own_system=cfg.sysid, own_component=cfg.compid,
                                          home_at_seq0=False, rtt=self.rtt, mission_type=FENCE)
        self.fence_params = ParamReader(sysid, compid, profile.fence_params, rtt=self.rtt, own_system=cfg.sysid,
                                        own_component=cfg.compid, into=FenceParams())
        self.fence_zones: dict | None = None      # fence.zones() of the last download
        self.fence_requested_at: float | None = None
        self.envelope = None                      # avoid.envelope.Envelope in the core's frame, or None
        self._envelope_key = None
        self.breaching = False                    # outside its envelope (reported once a breach)
        self.breach_predicted = False             # predicted to leave it on its mission (reported once)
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
        self._circling_at = None          # (lat, lon) of the circle a loiter mode flies (_circling_centre)
        self.phase = Phase.GROUND         # of flight (groundstation.mav.phase): only EN_ROUTE is commanded

    def update_envelope(self, frame) -> None:
        """Its envelope in ``frame``, rebuilt when its fence or its parameters changed."""
        key = (id(self.fence_zones), tuple(sorted(self.fence_params.perf.read.items())), id(frame))
        if key == self._envelope_key:
            return
        self._envelope_key = key
        m = self.mission.mission
        home = (m.home.lat, m.home.lon) if m is not None and m.home is not None and m.home.lat is not None else None
        self.envelope = envelope(self.fence_zones, self.fence_params.perf, frame, home)

    def _home_if_returning(self):
        """(lat, lon) of its home in a mode that flies home (PhaseModes.returning), when its
        mission's home item is known; else None."""
        phases, m = self.profile.phases, self.mission.mission
        if phases is not None and self.track.custom_mode in phases.returning and m is not None \
                and m.home is not None and m.home.lat is not None:
            return (m.home.lat, m.home.lon)
        return None

    def on_mode_seen(self) -> None:
        """After each of its HEARTBEATs: in a mode that circles where it was entered
        (PhaseModes.circling: ArduPlane's LOITER, whose Plane::do_loiter_at_location takes
        current_loc), the circle's centre is its fix when the mode is first seen (ArduPlane sends
        HEARTBEAT at 1 Hz, so up to a second after the change); out of it, none."""
        phases = self.profile.phases
        if phases is None or self.track.custom_mode not in phases.circling:
            self._circling_at = None
        elif self._circling_at is None and self.track.fix is not None:
            self._circling_at = (self.track.fix.lat, self.track.fix.lon)

    def _circling_centre(self):
        """(lat, lon) of the circle it flies in a loiter mode, else None (on_mode_seen keeps it:
        it follows every HEARTBEAT, the one source of the mode)."""
        return self._circling_at

    def steering_for(self):
        """(lat, lon) it is flying for, as the prediction takes it: home in a mode that flies
        home when its mission's home item is known, where it began to circle in a loiter mode,
        else the mission waypoint it is on. (Its rally points are not read: ArduPlane's RTL takes
        the nearest of them or home, Plane::calc_best_rally_or_home_location.)"""
        return self._home_if_returning() or self._circling_centre() or self.place.current_waypoint()

    def loiter_radius(self) -> float | None:
        """m, positive clockwise: the circle it flies round the point ``steering_for`` gives, in
        a mode that circles. ArduPlane's RTL circles home at RTL_RADIUS, counter-clockwise if
        negative (ModeRTL::update), and where that is 0 or not read at WP_LOITER_RAD, clockwise
        unless negative (Plane::do_RTL, update_loiter); its LOITER at WP_LOITER_RAD by the same
        sign (Plane::do_loiter_at_location, ModeLoiter::update); PX4's Return at NAV_LOITER_RAD.
        None where it flies to its point, or the radius is not known."""
        perf = self.params.perf
        if self._home_if_returning() is not None:
            r = perf.rtl_radius_m or perf.loiter_radius_m
        elif self._circling_centre() is not None:
            r = perf.loiter_radius_m
        else:
            return None
        return float(r) if r else None

    def update_phase(self, flying_speed: float, floor: float, alt_safe: float) -> Phase:
        """Its phase of flight now, from its mode, its current item and its height. While it is
        held the item it is on is the one the service expects (it flies our target, not them)."""
        t = self.track
        alt = t.fix.alt if t.fix is not None else None
        current = self.place.expected if self.guided.holding else self.place.reported
        phase = phase_of(self.profile.phases, t.custom_mode, t.flying(flying_speed), self.place.commands,
                         current, alt, min(floor, alt_safe))
        if phase is not self.phase:
            log.info("%s: %s (was %s)", t.name, phase.value, self.phase.value)
        self.phase = phase
        return phase


def command_form_for(profile: AutopilotProfile, asked: str | None) -> CommandForm:
    """The form asked for if the autopilot steers by it, else the autopilot's default."""
    if asked is None:
        return profile.default_form
    form = CommandForm(asked)
    return form if form in profile.forms else profile.default_form


def alt_above_home(item, fix) -> float | None:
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


def known_goal(v: Vehicle | None, waypoint, now: float):
    """Where a cooperative aircraft is known to be flying: while held, the guided target it
    has had time to receive or acknowledged (Handover.believed_target; None if neither yet),
    else its mission waypoint."""
    if v is None:
        return None
    if v.guided.holding:
        t = v.guided.believed_target(now)
        return None if t is None else (t.lat, t.lon)
    return waypoint


def discover(link: int, sysid: int, compid: int, hb, cfg: Config) -> Vehicle:
    """A new aircraft, from its first HEARTBEAT: its autopilot's table, its command form, and its
    mission from a course file when one is given."""
    profile = profile_for(hb.autopilot)
    v = Vehicle(link, sysid, compid, profile, cfg)
    log.info("discovered sysid %d on link %d (type %d, %s), steering by %s",
             sysid, link, hb.type, profile.name, v.form.value)
    if cfg.command is not None and v.form.value != cfg.command:
        log.warning("sysid %d: %s does not steer by %s; using %s instead", sysid, profile.name,
                    cfg.command, v.form.value)
    c = cfg.course
    if c is not None and sysid - 1 in c.routes:
        # a course file's waypoints are the vehicle's mission items 1..n (seq 0 is HOME)
        v.place.items = [(k + 1, lat, lon, alt) for k, (lat, lon, alt) in enumerate(c.routes[sysid - 1].waypoints)]
    return v
