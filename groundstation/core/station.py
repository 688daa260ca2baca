"""The ground station's sans-IO core: messages and times in, an :class:`Output` out.

:class:`GroundStation` takes ``on_message(link, msg, now)``, ``tick(now)``, ``poll(now)``,
``take_over(...)`` and ``release_all(now)``; each returns one
:class:`~groundstation.core.output.Output` (what to send, routes, decisions, journal writes,
"tick soon"). It opens no socket and reads no clock: the wall-clock budget of a decision comes
in as a callable (``timer``), so a test drives it with ``simlink``'s autopilots and impairment
on any time it likes; the I/O shell (:mod:`groundstation.shell.service`) only moves bytes.

Each tick is two steps between the protocol machines: the picture
(:func:`groundstation.core.picture.picture`: tracks to fleet arrays, latency compensated) and
the plan (:func:`groundstation.avoid.plan.plan`: the decision to steer and release actions).

Policies:

* ``intervene`` (default): the autopilot flies its own mission in AUTO; an aircraft is taken
  into GUIDED only while a repulsive force acts on it (and ``hold_s`` after), then handed back
  to AUTO at the mission item it should be on.
* ``steer``: the paper's: every aircraft is steered every tick.

The target sent lies ``lookahead_s`` seconds of flight ahead on the APF's bearing (not the
paper's one second): ArduPlane loiters at a reached guided point, so a lost command must not
leave an aircraft circling a point 11 m ahead of it.

The concerns around the tick live beside it: :mod:`~groundstation.core.vehicle` (one aircraft),
:mod:`~groundstation.core.routing` (signing and routes), :mod:`~groundstation.core.roles`
(one active service, take-over), :mod:`~groundstation.core.decisions` (the decision book),
:mod:`~groundstation.core.alerting` and :mod:`~groundstation.core.reports`.
"""

from __future__ import annotations

import logging
import math
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo, policy
from groundstation.avoid.fleet import APFState
from groundstation.avoid.plan import Picture
from groundstation.core import reports
from groundstation.core.acting import Acting
from groundstation.core.alerting import Alerting
from groundstation.core.config import Config
from groundstation.core.decisions import DecisionBook
from groundstation.core.output import Output, Send
from groundstation.core.ownship import OwnShip
from groundstation.core.percentiles import Percentiles
from groundstation.core.picture import picture
from groundstation.core.roles import Roles
from groundstation.core.routing import Router
from groundstation.core.vehicle import Vehicle, discover, known_goal
from groundstation.mav import fence
from groundstation.mav.commands import copies_for_loss
from groundstation.mav.peers import Beacon, Role, heartbeat_message, heartbeat_sign, is_peer_heartbeat
from groundstation.mav.performance import sized
from groundstation.mav.phase import Phase
from groundstation.mav.telemetry import Ask
from groundstation.mav.tracks import Track

log = logging.getLogger("groundstation")

TAKEOFF_SPEED = 1.0        # m/s: a track faster than this after one slower is taking off (tick soon)


class GroundStation:
    """Every vehicle on every link, the APF once a tick, and what to send.

    ``inherited``: what a previous run's journal says it held (groundstation.shell.journal); each
    such aircraft is adopted when first heard, if it is still in GUIDED, and then handed back
    by the next tick unless a repulsion keeps it. ``unix_offset``: now + this = Unix time (signing
    stamps, the decision log's ``t``). ``timer``: a wall clock in seconds (the shell's
    ``time.perf_counter``), read only to time each decision and, with ``decision_budget_s``, to
    bound it; None: decisions are untimed, a function of their inputs alone."""

    def __init__(self, cfg: Config, links: int, inherited: list | None = None, unix_offset: float = 0.0,
                 timer: Callable[[], float] | None = None, decision_budget_s: float | None = None):
        cfg.check()
        self.cfg, self.p = cfg, cfg.params
        self.links = int(links)
        self.unix_offset = float(unix_offset)
        self.timer, self.decision_budget_s = timer, decision_budget_s
        self.vehicles: dict[tuple[int, int], Vehicle] = {}
        self.traffic: dict[int, Track] = {}           # ADS-B, keyed by ICAO address
        self.frame: geo.LocalFrame | None = None
        self.apf_state: dict[tuple, tuple] = {}       # APFState.row() per track key (looping, last choice)
        self.started: float | None = None
        self.ticks = 0
        self.timed_out_ticks = 0      # decisions whose wall-clock budget degraded clusters to tuned
        self.last_rx = 0.0
        self.invalid_positions = 0
        # bounded, for long runs: the decisions' costs in a fixed histogram, the last interventions
        self.decision_ms = Percentiles()
        self.decision_latency_ms = Percentiles()
        self.sized_params = self.p
        self.roles = Roles(cfg, links, self.vehicles, inherited)
        self.router = Router(cfg, self.unix_offset)
        self.book = DecisionBook(cfg, self.unix_offset)
        self.alerting = Alerting(self.p)
        self.acting = Acting(cfg, self.book, self.alerting)
        self.ownship = OwnShip(cfg)
        self.last_picture: Picture | None = None
        self.last_tracks: list[Track] = []
        self._tick_soon = False
        self._journaled: list | None = None     # the journal as last handed out

    # -- the one output ---------------------------------------------------------------------------
    def _output(self, sends: list[Send], now: float | None = None) -> Output:
        """Everything this call produced. ``now`` given: the journal too, if what is held changed."""
        for v in self.roles.let_go:
            self._log_events(v)
        self.roles.let_go.clear()
        out = Output(sends, self.router.drain(), self.book.drain(),
                     tick_soon=self._tick_soon or self.roles.tick_soon, read_journal=self.roles.read_journal)
        self._tick_soon = self.roles.tick_soon = False
        self.roles.read_journal = None
        if now is not None and self.commanding:
            held = self.roles.held_records(now)
            key = [(h.link, h.sysid, h.state, h.target, h.resume_seq) for h in held]
            if key != self._journaled:
                out.journal, self._journaled = held, key
        return out

    def flush(self, now: float) -> Output:
        """Whatever is pending, the journal included (the shell's last call before it exits)."""
        return self._output([], now)

    def start(self, now: float) -> None:
        """The service starts now (its uptime, and the peers' listening window, count from here)."""
        self.started = self.book.started = now

    # -- messages ---------------------------------------------------------------------------------
    def on_message(self, link: int, msg, now: float, source=None) -> Output:
        """``source``: where it came from on a link with many peers (a udpin address), or None.
        Admitted (signing), then a peer's heartbeat, a new vehicle, or a known one's message
        from its trusted source, in that order."""
        sysid, compid, kind = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        self.last_rx = now
        v = self.vehicles.get((link, sysid))
        admitted, signed = self.router.admit(v, msg, now)
        if not admitted:
            return self._output([])
        if kind == "HEARTBEAT" and is_peer_heartbeat(msg):
            sign = heartbeat_sign(msg)
            if sign is not None:
                self.roles.heard(*sign, "heartbeat", now)
            return self._output([])
        if v is None:
            # a vehicle is an autopilot when component 1 sends HEARTBEAT (MAVLink microservices,
            # heartbeat.md); GCSs and companions (type GCS, autopilot INVALID) are not aircraft
            if kind != "HEARTBEAT" or compid != 1 or msg.type == mavlink.MAV_TYPE_GCS \
                    or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                if kind == "ADSB_VEHICLE":
                    self._on_adsb(msg, now)
                return self._output([])
            v = self.vehicles[(link, sysid)] = discover(link, sysid, compid, msg, self.cfg)
            self.router.route(v, source)
        if source is not None and v.source is not None and source != v.source:
            moved, alert = self.router.another_source(v, source, msg, signed, now)
            if not moved:
                return self._output(alert)
        if source is not None and source == v.source:
            v.source_seen_at = now
        v.signed = v.signed or signed
        out = self._vehicle_message(v, msg, kind, compid, now)
        self._log_events(v, now)
        return self._output(out)

    def _vehicle_message(self, v: Vehicle, msg, kind: str, compid: int, now: float) -> list[Send]:
        """One message of a known vehicle to its track, place, machines; what they answer."""
        link, sysid, own = v.link, v.sysid, compid == v.compid
        out: list = []
        if own:
            v.track.loss.on_seq(compid, msg.get_seq())
        if kind == "HEARTBEAT" and own:
            was_armed = v.track.armed
            v.track.on_heartbeat(msg, now)
            v.on_mode_seen()
            if v.seen and v.track.armed and not was_armed:
                self._tick_soon = True        # armed: it flies now, decide on it before the next tick
            if not v.seen:
                # reading is not commanding
                out += [Send(link, sysid, m) for m in v.params.start(now) + v.fence_params.start(now)]
                if self.roles.aircraft_since is None:
                    self.roles.aircraft_since = now
            v.seen = True
        elif kind == "GLOBAL_POSITION_INT":
            self._on_position(v, msg, now)
        elif kind == "COMMAND_ACK" and own:
            out += [Send(link, sysid, m) for m in v.telemetry.on_command_ack(msg, now)]
        elif kind in ("PARAM_VALUE", "PARAM_ERROR") and own:
            v.params.on_message(msg, now)
            v.fence_params.on_message(msg, now)
        elif kind == "MISSION_CURRENT":
            v.place.on_mission_current(msg.seq, v.guided.holding)
        elif kind == "TIMESYNC":
            out += self._on_timesync(v, msg, now)
        elif kind == "ADSB_VEHICLE":
            self._on_adsb(msg, now)
        replies = v.mission.on_message(msg, now) if v.mission.busy else []
        if v.fence_client.busy:
            replies += v.fence_client.on_message(msg, now)
            if v.fence_client.done and v.fence_client.mission is not None:
                v.fence_zones = fence.zones(v.fence_client.mission.items)
                log.info("sysid %d: fence downloaded, %d items", sysid, len(v.fence_client.mission.items))
        if v.mission.done and (v.place.items is None or v.place.partial) and v.mission.mission is not None:
            wps = v.mission.mission.waypoint_items()
            v.place.set_items(wps, v.track.fix, partial=False)
            v.place.set_commands(v.mission.mission.items)
            log.info("sysid %d: mission downloaded, %d waypoints", sysid, len(wps))
        elif (kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and (v.place.items is None or v.place.partial)
              and (part := v.mission.received) is not None):
            # the first items of a download still under way (they grow only as an item comes):
            # the one the aircraft flies to is known long before the last arrives (a restarted
            # download keeps what is known)
            wps = part.waypoint_items()
            if len(wps) > len(v.place.items or []):
                v.place.set_items(wps, v.track.fix, partial=True)
            v.place.set_commands(part.items)
        first_heard = kind == "HEARTBEAT" and own and v.guided.modes.mode is None
        replies += v.guided.on_message(msg, now)
        if first_heard and v.guided.modes.mode is not None:
            self.roles.first_heartbeat(v, now)
        return out + [Send(link, sysid, m) for m in replies]

    def _on_position(self, v: Vehicle, msg, now: float) -> None:
        if not v.track.on_global_position_int(msg, now):
            self.invalid_positions += 1
            return
        if v.adopted and v.track.fixes == 1:
            self._tick_soon = True      # adopted: it has been circling unattended since the crash
        v.telemetry.on_position(msg.time_boot_ms / 1000.0)
        f, prev = v.track.fix, v.track.prev
        speed = math.hypot(f.vn, f.ve)
        if prev is not None and math.hypot(prev.vn, prev.ve) < TAKEOFF_SPEED <= speed:
            # it was standing and now moves (launched, or armed with its HEARTBEAT still to come):
            # an aircraft seen only standing was never predicted to fly, so its first decision
            # cannot wait for the next tick (aircraft launched 44 m apart, converging)
            self._tick_soon = True
        v.params.perf.observe_speed(speed)
        if v.guided.holding:
            v.place.advance_past(f.lat, f.lon, self.p.d_thres)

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
                self.roles.heard(b.nonce, b.role, "timesync", now)
            return []
        # the aircraft asks: answer with our clock, echoing its ts1 (ArduPilot does ask)
        return [Send(v.link, v.sysid, mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1))]

    def _on_adsb(self, msg, now: float) -> None:
        t = self.traffic.get(msg.ICAO_address)
        if t is None:
            t = self.traffic[msg.ICAO_address] = Track(-1, msg.ICAO_address, cooperative=False)
            log.info("ADS-B traffic %06X %s", msg.ICAO_address, msg.callsign)
        if not t.on_adsb_vehicle(msg, now):
            self.invalid_positions += 1
            return
        self.ownship.observe(msg.ICAO_address, t, self.vehicles.values(), now)

    def _log_events(self, v: Vehicle, now: float | None = None) -> None:
        for e in v.guided.drain_events():
            log.info("sysid %d: %s", v.sysid, e)
        self.book.failures(v, self.last_rx if now is None else now)

    # -- roles (groundstation.core.roles) ---------------------------------------------------------
    @property
    def role(self) -> Role:
        return self.roles.role

    @property
    def role_changes(self) -> list[tuple[float, str]]:
        return self.roles.presence.changes

    @property
    def nonce(self) -> int:
        return self.roles.nonce

    @property
    def rejected(self) -> dict:
        return self.router.rejected

    @property
    def interventions(self) -> int:
        return self.acting.interventions

    @property
    def interventions_log(self):
        return self.acting.log

    @property
    def commanding(self) -> bool:
        return self.roles.commanding

    def take_over(self, inherited: list, now: float, by_modes: bool = True) -> Output:
        """The shell read the journal the core asked for (Output.read_journal): adopt what it
        says was held (groundstation.core.roles.Roles.take_over)."""
        self.roles.take_over(inherited, now, by_modes)
        self._journaled = None          # rewrite it as ours now, whoever wrote it last
        return self._output([], now)

    def stop(self, now: float) -> None:
        """Asked to stop: from now on nothing new is taken, and what is held is handed back by
        the ordinary hold hysteresis, each when its own encounter is over (plan()); the shell
        bounds the wait by ``exit_grace_s`` and then hands back the rest (release_all)."""
        self.roles.stop(now)

    def held_records(self, now: float) -> list:
        return self.roles.held_records(now)

    # -- protocol timers --------------------------------------------------------------------------
    def poll(self, now: float) -> Output:
        self.roles.update(now, self.started)
        out: list[Send] = self.roles.beacon(now)
        for v in self.vehicles.values():
            msgs = []
            if self.cfg.download_missions and v.seen and not v.mission.busy and not v.fence_client.busy and (
                    v.fence_requested_at is None or now - v.fence_requested_at > self.cfg.fence_refresh_s):
                # the fence first (one transfer at a time): it is a few items, and no target may be
                # placed without it, while a mission of fifty items takes fifty round trips (on a
                # 300 ms link, half a minute) and is flown from its first items long before its
                # last arrives; then again every fence_refresh_s, between mission transfers: a
                # fence changed by another GCS is announced to nobody else
                v.fence_requested_at = now
                msgs += v.fence_client.start_download(now)
            if self.cfg.download_missions and (v.place.items is None or v.place.partial) and v.seen \
                    and not v.fence_client.busy:
                if not v.mission.busy and (v.mission_requested_at is None or now - v.mission_requested_at > 5.0):
                    v.mission_requested_at = now
                    msgs += v.mission.start_download(now)
            if v.mission.busy:
                msgs += v.mission.poll(now)
            if v.fence_client.busy:
                msgs += v.fence_client.poll(now)
            msgs += v.guided.poll(now)
            if v.seen:
                msgs += v.params.poll(now) + v.fence_params.poll(now)
                # asking for a stream rate is a command: the active service's, to an aircraft it hears
                if self.commanding and not (v.track.fix is not None and v.track.is_lost(now, self.cfg.lost_timeout)):
                    msgs += v.telemetry.start(now) if v.telemetry.state is Ask.IDLE else v.telemetry.poll(now)
            out += [Send(v.link, v.sysid, m) for m in msgs]
            self._log_events(v, now)
        self.book.resolve(self.vehicles, now)
        return self._output(out, now)

    # -- the tick ---------------------------------------------------------------------------------
    def live(self, now: float) -> list[Track]:
        """Every track that is still avoided: cooperative and ADS-B, not forgotten."""
        out = [v.track for v in self.vehicles.values() if v.track.fix is not None]
        out += [t for icao, t in self.traffic.items() if t.fix is not None and not self.ownship.ours(icao)]
        return [t for t in out if t.age(now) <= self.cfg.forget_after]

    def tick(self, now: float) -> Output:
        t0 = self.timer() if self.timer is not None else None
        if self.started is None:
            self.start(now)
        self.ticks += 1
        cfg = self.cfg
        for v in self.vehicles.values():
            v.guided.copies = cfg.redundancy or copies_for_loss(v.track.loss.fraction)
        self.roles.update(now, self.started)
        out = [Send(i, None, heartbeat_message(self.role, self.nonce)) for i in range(self.links)]
        self.book.lost_tracks(self.vehicles.values(), now)
        tracks = self.live(now)
        if not tracks:
            self.last_tracks, self.last_picture = [], None
            return self._output(out + self.alerting.update([], set(), self._ours(), now), now)
        vehicles = [self.vehicles.get(t.key) if t.cooperative else None for t in tracks]
        if self.frame is None:
            self.frame = geo.LocalFrame.around(np.array([t.fix.lat for t in tracks]),
                                               np.array([t.fix.lon for t in tracks]))
        waypoints = [v.steering_for() if v is not None else None for v in vehicles]
        goals = [known_goal(v, waypoints[k], now) for k, v in enumerate(vehicles)]
        for v in vehicles:
            if v is not None:
                v.update_phase(cfg.flying_speed, self.acting.floor(v), self.p.alt_safe)
                v.update_envelope(self.frame)
        controlled = np.array([v is not None and not t.is_lost(now, cfg.lost_timeout) and t.custom_mode is not None
                               and t.flying(cfg.flying_speed)       # never an aircraft on the ground
                               and v.phase is Phase.EN_ROUTE        # nor on its takeoff or landing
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
                      float(np.median(losses)) if losses else 0.0, plan_alt,
                      [v.envelope if v is not None else None for v in vehicles],
                      [v.place.next_waypoint() if v is not None else None for v in vehicles],
                      [v.loiter_radius() if v is not None else None for v in vehicles])
        state = APFState.from_rows([self.apf_state.get(t.key) for t in tracks])
        expired = None
        if t0 is not None and self.decision_budget_s is not None:
            def expired() -> bool:
                return self.timer() - t0 > self.decision_budget_s
        d = policy.step(pic.fleet, state, pic.p, cfg.avoidance, expired)
        if d.timed_out:
            self.timed_out_ticks += 1
        new_state = d.state()
        for k, t in enumerate(tracks):
            self.apf_state[t.key] = new_state.row(k)
        self.acting.monitor(tracks, vehicles, pic.fleet)
        self.last_tracks, self.last_picture = tracks, pic
        out += self.alerting.assess(d, pic, tracks, vehicles, self._ours(), now)
        out += self.acting.breaches(vehicles, pic, now)
        if cfg.avoidance != "none" and self.commanding:
            out += self.acting.act(d, pic, tracks, vehicles, controlled, now, self.role is Role.STOPPING,
                                   self._log_events, self.started)
        if t0 is not None:
            ms = (self.timer() - t0) * 1000
            self.decision_ms.add(ms)
            if self.last_rx:
                self.decision_latency_ms.add((now - self.last_rx) * 1000 + ms)
        return self._output(out, now)

    def _ours(self) -> set:
        return {v.sysid for v in self.vehicles.values()}

    # -- the end ----------------------------------------------------------------------------------
    def release_all(self, now: float) -> Output:
        """Ctrl-C, SIGTERM, --duration: every aircraft we hold goes back to AUTO (a standby holds
        none: what the active service holds is its own to hand back)."""
        out: list[Send] = []
        if not self.commanding:
            return self._output(out)
        for v in self.vehicles.values():
            if v.guided.holding:
                msgs = v.guided.release(v.place.resume_seq, now)
                out += [Send(v.link, v.sysid, m) for m in msgs]
                if msgs:
                    self.book.handback(v, v.place.resume_seq, now, "the service is stopping")
                self._log_events(v, now)
        return self._output(out, now)

    def holding(self, now: float | None = None) -> list[Vehicle]:
        """The aircraft still ours: held, or on their way back to AUTO (given ``now``: only those
        still heard, the ones a stop's wait for clear air can still steer)."""
        if not self.commanding:
            return []
        return [v for v in self.vehicles.values() if v.guided.holding
                and (now is None or not v.track.is_lost(now, self.cfg.lost_timeout))]

    # -- reports (groundstation.core.reports) -----------------------------------------------------
    def status(self, now: float) -> dict:
        return reports.status(self, now)

    def snapshot(self, now: float, recent: int = 50) -> dict:
        return reports.snapshot(self, now, recent)

    def aircraft_summary(self) -> list[dict]:
        return reports.aircraft_summary(self)
