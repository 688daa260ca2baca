"""The live service: links -> tracks -> APF -> guided commands -> links, once a tick.

The I/O loop only moves bytes: it reads every link, hands each decoded message to the track,
mission client and guided controller of its vehicle (keyed by link and sysid: sysids repeat
across links), and at each tick builds the fleet arrays, runs the APF once over all of them,
and sends what the protocol machines return. Nothing here decides anything the cores do not.

Policies:

* ``intervene`` (default): the autopilot flies its own mission in AUTO; an aircraft is taken
  into GUIDED only while a repulsive force acts on it, and handed back to AUTO, at the mission
  item it should be on, once clear.
* ``steer``: the paper's: every aircraft is steered every tick.

The target sent lies ``lookahead_s`` seconds of flight ahead on the APF's bearing (not the
paper's one second): ArduPlane loiters at a reached guided point, so a lost command must not
leave an aircraft circling a point 11 m ahead of it.

On a lossy link every command transmission goes out as several back-to-back copies
(:func:`groundstation.commands.copies_for_loss`, from the loss the MAVLink sequence numbers
show on the downlink, taken as the uplink's too): a lost GUIDED request costs a retry timeout of
two round trips, a second at 500 ms, while the aircraft flies on toward the intruder.
"""

from __future__ import annotations

import json
import logging
import math
import os
import selectors
import signal
import time
from dataclasses import dataclass, field

import numpy as np

from . import apf, geo, predict, separation
from .clock import Clock
from .commands import ARDUPLANE_MODES, CommandForm, GuidedController, RetryPolicy, Target, copies_for_loss
from .course import Course
from .fleet import APFState, Fleet
from .links import Link, LinkError, TlogWriter, mavlink, parse_url
from .mission import MissionClient
from .params import PAPER, Params
from .tracks import Track

log = logging.getLogger("groundstation")

POLICIES = ("intervene", "steer")
COMMAND_FORMS = tuple(f.value for f in CommandForm)


@dataclass
class Config:
    connect: list[str]
    tick_hz: float = 1.0
    avoidance: str = "tuned"
    policy: str = "intervene"
    command: str = "guided-item"
    sysid: int = 255
    compid: int = 190
    course: Course | None = None
    forward: str | None = None
    tlog: str | None = None
    status: str | None = None
    duration: float | None = None
    compensate: bool = True
    hold_s: float = 3.0             # intervene: stay in GUIDED this long after the last repulsion
    lookahead_s: float = 15.0      # s of flight to the target: far beyond the loiter capture (2 r_turn)
    lost_timeout: float = 3.0       # MAVSDK declares a vehicle lost ~3 s after its last HEARTBEAT
    forget_after: float = 20.0      # a lost track is still avoided this long at its prediction
    params: Params = field(default_factory=lambda: PAPER)
    reconnect_s: float = 2.0
    download_missions: bool = True
    redundancy: int | None = None   # copies of each command; None: from each link's loss (copies_for_loss)


class Vehicle:
    """One cooperative aircraft: its track and its protocol machines."""

    def __init__(self, link: Link, sysid: int, compid: int, cfg: Config):
        self.link = link
        self.track = Track(link.index, sysid)
        self.compid = compid
        self.mission = MissionClient(sysid, compid, own_system=cfg.sysid, own_component=cfg.compid)
        self.guided = GuidedController(sysid, compid, form=cfg.command, modes=ARDUPLANE_MODES,
                                       retry=RetryPolicy(), own_system=cfg.sysid, own_component=cfg.compid,
                                       pipeline=True)
        self.mission_requested_at: float | None = None
        self.expected_seq: int | None = None      # the item it should be on (advanced while held)
        self.conflicts = 0
        self.min_sep = math.inf
        self.last_repelled = -math.inf
        self.seen = False


class Service:
    def __init__(self, cfg: Config, clock: Clock | None = None):
        if cfg.avoidance not in apf.MODES:
            raise ValueError(f"--avoidance {cfg.avoidance!r}: choose one of {', '.join(apf.MODES)}")
        if cfg.policy not in POLICIES:
            raise ValueError(f"--policy {cfg.policy!r}: choose one of {', '.join(POLICIES)}")
        if cfg.command not in COMMAND_FORMS:
            raise ValueError(f"--command {cfg.command!r}: choose one of {', '.join(COMMAND_FORMS)}")
        if not cfg.connect:
            raise ValueError("give at least one --connect URL")
        self.cfg, self.p = cfg, cfg.params
        self.clock = clock or Clock()
        self.links: list[Link] = [parse_url(i, url, cfg.sysid, cfg.compid) for i, url in enumerate(cfg.connect)]
        self.senders = {l.index: mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid) for l in self.links}
        self.vehicles: dict[tuple[int, int], Vehicle] = {}
        self.traffic: dict[int, Track] = {}           # ADS-B, keyed by ICAO address
        self.frame: geo.LocalFrame | None = None
        self.apf_state: dict[tuple, bool] = {}        # looping flag per vehicle key
        self.tlog = TlogWriter(cfg.tlog) if cfg.tlog else None
        self.forward: Link | None = parse_url(len(self.links), cfg.forward, cfg.sysid, cfg.compid) if cfg.forward else None
        self.forward_sender = mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.sel = selectors.DefaultSelector()
        self.next_open: dict[int, float] = {}
        self.stop_requested = False
        self.ticks = 0
        self.missed_ticks = 0
        self.decision_ms: list[float] = []
        self.decision_latency_ms: list[float] = []
        self.last_rx = 0.0
        self.invalid_positions = 0
        self.interventions_log: list[dict] = []
        self.started = None
        self.link_events: list[str] = []

    # -- links ----------------------------------------------------------------------------------
    def _open(self, link: Link, now: float) -> None:
        try:
            link.open()
        except (LinkError, OSError, ValueError) as exc:
            if link.error != str(exc):
                log.warning("%s; retrying every %.0f s", exc, self.cfg.reconnect_s)
                self.link_events.append(str(exc))
            link.error = str(exc)
            self.next_open[link.index] = now + self.cfg.reconnect_s
            return
        log.info("%s open", link.describe())
        self.sel.register(link.fileno(), selectors.EVENT_READ, link)

    def _drop(self, link: Link, why: str, now: float) -> None:
        log.warning("%s died: %s; reconnecting", link.describe(), why)
        self.link_events.append(f"{link.describe()} died: {why}")
        try:
            self.sel.unregister(link.fileno())
        except (KeyError, ValueError, OSError, AttributeError):
            pass
        link.close()
        link.error = why
        self.next_open[link.index] = now + self.cfg.reconnect_s

    def send(self, link: Link, msgs, sysid: int | None) -> None:
        mav = self.senders[link.index]
        for m in msgs:
            frame = m.pack(mav)
            # pack() stamps the sequence number but, unlike MAVLink.send(), does not advance it:
            # a receiver counts its losses from these (MAVLink serialization, "packet sequence")
            mav.seq = (mav.seq + 1) % 256
            link.send(frame, sysid)
            if self.tlog:
                self.tlog.write(frame)
            if self.forward is not None and self.forward.up:
                self.forward.send(frame)

    # -- messages -------------------------------------------------------------------------------
    def on_message(self, link: Link, msg, now: float) -> None:
        if self.tlog:
            self.tlog.write(msg.get_msgbuf())
        if self.forward is not None and self.forward.up and link is not self.forward:
            self.forward.send(msg.get_msgbuf())
        if link is self.forward:
            self._from_gcs(msg)
            return
        sysid, compid, kind = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        self.last_rx = now
        key = (link.index, sysid)
        v = self.vehicles.get(key)
        if v is None:
            # 4.3 of the MAVLink microservices: a vehicle is an autopilot when component 1
            # sends HEARTBEAT; GCSs and companions (type GCS, autopilot INVALID) are not aircraft
            if kind != "HEARTBEAT" or compid != 1 or msg.type == mavlink.MAV_TYPE_GCS \
                    or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                if kind == "ADSB_VEHICLE":
                    self._on_adsb(msg, now)
                return
            v = self.vehicles[key] = Vehicle(link, sysid, compid, self.cfg)
            log.info("discovered sysid %d on %s (type %d, autopilot %d)", sysid, link.describe(), msg.type, msg.autopilot)
            self._assign_mission(v)
        if compid == v.compid:
            v.track.loss.on_seq(compid, msg.get_seq())
        if kind == "HEARTBEAT" and compid == v.compid:
            v.track.on_heartbeat(msg, now)
            v.seen = True
        elif kind == "GLOBAL_POSITION_INT":
            if not v.track.on_global_position_int(msg, now):
                self.invalid_positions += 1
            elif v.guided.holding:
                self._keep_mission_place(v)
        elif kind == "MISSION_CURRENT":
            v.track.on_mission_current(msg.seq)
            if v.expected_seq is None or not v.guided.holding:
                v.expected_seq = int(msg.seq)
        elif kind == "MISSION_ITEM_REACHED":
            v.track.on_item_reached(msg.seq, now)
        elif kind == "TIMESYNC":
            self._on_timesync(v, msg, now)
        elif kind == "ADSB_VEHICLE":
            self._on_adsb(msg, now)
        out = v.mission.on_message(msg, now) if v.mission.busy else []
        if v.mission.done and v.track.mission is None and v.mission.mission is not None:
            wps = v.mission.mission.waypoint_items()
            v.track.mission = [(it.seq, it.lat, it.lon, it.alt) for it in wps]
            log.info("sysid %d: mission downloaded, %d waypoints", sysid, len(wps))
        out += v.guided.on_message(msg, now)
        if out:
            self.send(link, out, sysid)
        for e in v.guided.drain_events():
            log.info("sysid %d: %s", sysid, e)

    def _assign_mission(self, v: Vehicle) -> None:
        c = self.cfg.course
        if c is not None:
            pid = v.track.sysid - 1
            if pid in c.routes:
                # a course file's waypoints are the vehicle's mission items 1..n (seq 0 is HOME)
                v.track.mission = [(k + 1, lat, lon, alt) for k, (lat, lon, alt) in enumerate(c.routes[pid].waypoints)]

    def _on_timesync(self, v: Vehicle, msg, now: float) -> None:
        # TIMESYNC: our request carries tc1=0, ts1=our clock in ns; the answer echoes ts1 in
        # ts1 with the peer's clock in tc1. An answer gives the round trip.
        if msg.tc1 != 0 and msg.ts1 and abs(msg.ts1 / 1e9 - now) < 60:
            v.track.clock.on_rtt(max(0.0, now - msg.ts1 / 1e9))
            v.guided.observe_rtt(v.track.clock.rtt)
            v.mission.observe_rtt(v.track.clock.rtt)
        elif msg.tc1 == 0:
            # the aircraft asks: answer with our clock, echoing its ts1 (ArduPilot does ask)
            self.send(v.link, [mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1)], v.track.sysid)

    def _on_adsb(self, msg, now: float) -> None:
        t = self.traffic.get(msg.ICAO_address)
        if t is None:
            t = self.traffic[msg.ICAO_address] = Track(-1, msg.ICAO_address, cooperative=False)
            log.info("ADS-B traffic %06X %s", msg.ICAO_address, msg.callsign)
        if not t.on_adsb_vehicle(msg, now):
            self.invalid_positions += 1

    def _from_gcs(self, msg) -> None:
        """A GCS behind --forward talks to the aircraft: route by target_system."""
        target = getattr(msg, "target_system", 0)
        frame = msg.get_msgbuf()
        for (li, sysid), v in self.vehicles.items():
            if target in (0, sysid):
                v.link.send(frame, sysid)

    # -- the tick -------------------------------------------------------------------------------
    def live(self, now: float) -> list:
        """Every track that is still avoided: cooperative and ADS-B, not forgotten."""
        out = [v.track for v in self.vehicles.values() if v.track.fix is not None]
        out += [t for t in self.traffic.values() if t.fix is not None]
        return [t for t in out if t.age(now) <= self.cfg.forget_after]

    def tick(self, now: float) -> None:
        t0 = time.perf_counter()
        self.ticks += 1
        tracks = self.live(now)
        for v in self.vehicles.values():
            v.guided.copies = self.cfg.redundancy or copies_for_loss(v.track.loss.fraction)
        for link in self.links:
            if link.up:
                self.send(link, [self._heartbeat_msg()], None)
                self.send(link, [mavlink.MAVLink_timesync_message(0, int(now * 1e9))], None)
        if not tracks:
            return
        p, cfg = self.p, self.cfg
        react = 0.0
        if cfg.compensate:
            # Latency compensation. A command decided now lands one uplink delay later, and is
            # acknowledged (or found lost and re-sent) a round trip after that: predict every
            # track to the moment the commands take effect, and look that much further ahead.
            rtts = [v.track.clock.rtt for v in self.vehicles.values() if v.track.clock.rtt is not None]
            losses = [v.track.loss.fraction for v in self.vehicles.values()]
            rtt = float(np.median(rtts)) if rtts else 0.0
            loss = float(np.median(losses)) if losses else 0.0
            react = rtt * (1.0 + 2.0 * loss)
            p = p.replace(cpa_horizon=p.cpa_horizon + p.latency_horizon_gain * react)
        pred = [t.predicted(now + (t.clock.one_way_delay if cfg.compensate else 0.0), p, cfg.compensate)
                for t in tracks]
        lat = np.array([q[0] for q in pred])
        lon = np.array([q[1] for q in pred])
        if self.frame is None:
            self.frame = geo.LocalFrame.around(lat, lon)
        x0, y0 = self.frame.to_local(lat, lon)            # the fixes themselves
        x = x0 + np.array([q[2] for q in pred])
        y = y0 + np.array([q[3] for q in pred])
        heading = np.array([q[4] for q in pred])
        speed = np.array([q[5] for q in pred])
        pad = np.array([q[6] for q in pred])
        if cfg.compensate and cfg.avoidance == "paper":
            pad = pad + speed * react          # the paper's field has no horizon: widen it instead
        wps = [t.current_waypoint() if t.cooperative else None for t in tracks]
        vehicles = [self.vehicles.get(t.key) if t.cooperative else None for t in tracks]
        for k, v in enumerate(vehicles):
            if v is not None and v.expected_seq is not None and v.track.mission:
                wp = self._item(v, v.expected_seq)
                if wp is not None:
                    wps[k] = wp
        has = np.array([w is not None for w in wps])
        wlat = np.array([w[0] if w else lat[k] for k, w in enumerate(wps)])
        wlon = np.array([w[1] if w else lon[k] for k, w in enumerate(wps)])
        wx, wy = self.frame.to_local(wlat, wlon)
        wx, wy = np.where(has, wx, np.nan), np.where(has, wy, np.nan)
        if cfg.compensate:
            self._predict_to_goals(tracks, vehicles, x0, y0, wx, wy, x, y, heading, speed, now)
        lost = np.array([t.is_lost(now, cfg.lost_timeout) for t in tracks])
        controlled = np.array([v is not None and not lost[k] and v.track.custom_mode is not None
                               for k, v in enumerate(vehicles)])
        fleet = Fleet.make(x, y, heading, wx, wy, controlled=controlled, pad=pad if cfg.compensate else None)
        state = APFState(looping=np.array([self.apf_state.get(t.key, False) for t in tracks]))
        d = apf.step(fleet, state, p, cfg.avoidance)
        for k, t in enumerate(tracks):
            self.apf_state[t.key] = bool(d.looping[k])

        self._monitor(tracks, vehicles, x, y)
        if cfg.avoidance != "none":
            for k, v in enumerate(vehicles):
                if v is None or not controlled[k]:
                    continue
                self._command(v, k, d, tracks, lat[k], lon[k], speed[k], x, y, now)
        self.decision_ms.append((time.perf_counter() - t0) * 1000)
        if self.last_rx:
            self.decision_latency_ms.append((now - self.last_rx) * 1000 + self.decision_ms[-1])

    def _predict_to_goals(self, tracks, vehicles, x0, y0, wx, wy, x, y, heading, speed, now: float) -> None:
        """Replace the straight/arc prediction of every cooperative aircraft whose goal is known
        (its acknowledged guided target, or its mission waypoint (wx, wy) in AUTO) by the
        airframe's own turn toward that goal from its fix (x0, y0) (groundstation.predict); in
        place."""
        gx, gy = wx.copy(), wy.copy()
        rows, held, held_at = [], [], []
        for k, v in enumerate(vehicles):
            if v is None:
                continue
            if v.guided.holding:
                goal = v.guided.flying_target
                if goal is None:
                    continue
                held.append(k)
                held_at.append((goal.lat, goal.lon))
            elif not np.isfinite(gx[k]):
                continue
            rows.append(k)
        if not rows:
            return
        if held:
            gx[held], gy[held] = self.frame.to_local(np.array([g[0] for g in held_at]),
                                                     np.array([g[1] for g in held_at]))
        rows = np.array(rows)
        fh = np.array([tracks[k].fix.heading for k in rows])
        dts = np.array([tracks[k].age(now + tracks[k].clock.one_way_delay) for k in rows])
        px, py, ph = predict.toward_goals(x0[rows], y0[rows], fh, speed[rows], gx[rows], gy[rows], dts, self.p)
        x[rows], y[rows], heading[rows] = px, py, ph

    def _keep_mission_place(self, v: Vehicle) -> None:
        """While held, the service keeps the mission's place: a waypoint passed within d_thres
        counts (checked at every fix, as the autopilot checks every step), so that the APF
        steers for the next one and the hand-back resumes at the item it should be on."""
        f = v.track.fix
        while v.expected_seq is not None:
            wp = self._item(v, v.expected_seq)
            if wp is None or float(geo.distance(f.lat, f.lon, wp[0], wp[1])) >= self.p.d_thres:
                return
            v.expected_seq += 1

    def _item(self, v: Vehicle, seq: int):
        for s, la, lo, _ in v.track.mission or []:
            if s == seq:
                return la, lo
        return None

    def _command(self, v: Vehicle, k: int, d: apf.Decision, tracks, lat, lon, speed, x, y, now: float) -> None:
        cfg = self.cfg
        if d.repelled[k]:
            v.last_repelled = now
        # hysteresis: a repulsion that flickers off for a tick is no reason to hand back; the
        # aircraft stays in GUIDED until hold_s has passed with nothing acting on it
        steer = cfg.policy == "steer" or now - v.last_repelled < cfg.hold_s
        out: list = []
        if v.guided.holding and v.track.fix is not None:
            # position-target has no ack: the track turning toward the point is its ack
            v.guided.observe_track(v.track.fix.lat, v.track.fix.lon, v.track.fix.heading, now)
        if steer:
            dist = max(speed, self.p.d_onesec) * cfg.lookahead_s
            tlat, tlon = geo.destination(lat, lon, d.bearing[k], dist)
            alt = v.track.fix.alt if v.track.fix else 100.0
            target = Target(float(tlat), float(tlon), float(alt))
            starting = not v.guided.holding
            out += v.guided.steer(target, now)
            if starting and v.guided.holding:
                self._announce(v, k, d, tracks, target, x, y, now)
        elif v.guided.holding and not v.guided.releasing:
            seq = v.expected_seq if v.expected_seq is not None else (v.track.mission_current or 1)
            out += v.guided.release(seq, now)
            log.info("%s clear: handing back to AUTO at mission item %d", v.track.name, seq)
            self.send(v.link, [self._statustext(f"APF: clear, AUTO at item {seq}")], v.track.sysid)
        if out:
            self.send(v.link, out, v.track.sysid)

    def _announce(self, v: Vehicle, k: int, d: apf.Decision, tracks, target: Target, x, y, now: float) -> None:
        j = int(d.threat[k])
        if j >= 0:
            intruder = tracks[j].name
            brg = float(geo.compass(x[j] - x[k], y[j] - y[k]))
            why = f"intruder {intruder} at {d.threat_dist[k]:.0f} m bearing {brg:03.0f}"
        else:
            why = "steer policy"
        what = f"GUIDED {self.cfg.command} to {target.lat:.6f},{target.lon:.6f} (bearing {d.bearing[k]:03.0f}, turn {d.turn[k]:+.1f})"
        log.info("%s: %s: %s", v.track.name, why, what)
        self.interventions_log.append({"t": round(now - (self.started or now), 2), "aircraft": v.track.name,
                                       "why": why, "what": what})
        self.send(v.link, [self._statustext(f"APF: {why}"[:50])], v.track.sysid)

    def _monitor(self, tracks, vehicles, x, y) -> None:
        if len(tracks) < 2:
            return
        sep = separation.min_separation(x, y)
        for k, v in enumerate(vehicles):
            if v is not None:
                v.min_sep = min(v.min_sep, float(sep[k]))
                if sep[k] < self.p.d_conflict:
                    v.conflicts += 1

    def _heartbeat_msg(self):
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink.MAV_STATE_ACTIVE, 3)

    def _statustext(self, text: str):
        return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_NOTICE, text.encode()[:50], 0, 0)

    # -- the loop -------------------------------------------------------------------------------
    def poll_machines(self, now: float) -> None:
        for v in self.vehicles.values():
            out = []
            if self.cfg.download_missions and v.track.mission is None and v.seen:
                if not v.mission.busy and (v.mission_requested_at is None or now - v.mission_requested_at > 5.0):
                    v.mission_requested_at = now
                    out += v.mission.start_download(now)
            if v.mission.busy:
                out += v.mission.poll(now)
            out += v.guided.poll(now)
            if out:
                self.send(v.link, out, v.track.sysid)

    def hand_back_all(self, timeout: float = 10.0) -> None:
        """Ctrl-C, SIGTERM, --duration: every aircraft we hold goes back to AUTO before exit."""
        held = [v for v in self.vehicles.values() if v.guided.holding or v.guided.releasing]
        if not held:
            return
        now = self.clock()
        for v in held:
            seq = v.expected_seq if v.expected_seq is not None else (v.track.mission_current or 1)
            out = v.guided.release(seq, now)
            self.send(v.link, out, v.track.sysid)
        log.info("handing %d aircraft back to AUTO", len(held))
        end = now + timeout
        while self.clock() < end and any(not v.guided.released and not v.guided.overridden for v in held):
            self._pump(0.05)
            now = self.clock()
            for v in held:
                out = v.guided.poll(now)
                if out:
                    self.send(v.link, out, v.track.sysid)

    def _pump(self, timeout: float) -> None:
        now = self.clock()
        for link in self.links + ([self.forward] if self.forward else []):
            if not link.up and now >= self.next_open.get(link.index, 0.0):
                self._open(link, now)
        for key, _ in self.sel.select(self.clock.real(timeout)):
            link = key.data
            try:
                msgs = link.read()
            except LinkError as exc:
                self._drop(link, str(exc), self.clock())
                continue
            now = self.clock()
            for m, _addr in msgs:
                self.on_message(link, m, now)

    def run(self) -> dict:
        cfg = self.cfg
        self.started = self.clock()
        period = 1.0 / cfg.tick_hz
        next_tick = self.started + period
        stop_at = self.started + cfg.duration if cfg.duration else math.inf
        for link in self.links + ([self.forward] if self.forward else []):
            if not link.up:
                self._open(link, self.started)
        if cfg.status:
            self.write_status(self.started)
        while not self.stop_requested:
            now = self.clock()
            if now >= stop_at:
                break
            self._pump(max(0.0, min(next_tick - now, 0.05)))
            now = self.clock()
            self.poll_machines(now)
            if now >= next_tick:
                late = now - next_tick
                if late > period:
                    self.missed_ticks += int(late // period)
                    next_tick += period * int(late // period)
                self.tick(now)
                next_tick += period
                if cfg.status:
                    self.write_status(now)
        self.hand_back_all()
        summary = self.summary(self.clock())
        if cfg.status:
            self.write_status(self.clock())
        self.close()
        return summary

    def request_stop(self, *_args) -> None:
        self.stop_requested = True

    def install_signals(self) -> None:
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGTERM, self.request_stop)

    def close(self) -> None:
        for link in self.links + ([self.forward] if self.forward else []):
            link.close()
        if self.tlog:
            self.tlog.close()

    # -- reports --------------------------------------------------------------------------------
    def write_status(self, now: float) -> None:
        data = {"time": time.time(), "uptime_s": round(now - self.started, 2), "ticks": self.ticks,
                "tracks": [t.status(now, self.cfg.lost_timeout) for t in
                           [v.track for v in self.vehicles.values()] + list(self.traffic.values())],
                "links": [self._link_status(l) for l in self.links]}
        for entry, v in zip(data["tracks"], self.vehicles.values()):
            entry["guided"] = v.guided.summary()
        tmp = self.cfg.status + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=1, default=str)
        os.replace(tmp, self.cfg.status)

    def _link_status(self, l: Link) -> dict:
        return {"index": l.index, "url": l.url, "up": l.up, "messages": l.messages, "bad": l.bad,
                "sent": l.sent, "error": l.error}

    def summary(self, now: float) -> dict:
        aircraft = []
        for v in self.vehicles.values():
            g = v.guided.summary()
            aircraft.append({
                "aircraft": v.track.name, "link": v.track.link, "sysid": v.track.sysid, "seen": v.seen,
                "commands_sent": g["sent"], "commands_acknowledged": g["acknowledged"], "commands_failed": g["failed"],
                "transmissions": g["transmissions"], "copies": v.guided.copies,
                "interventions": g["interventions"], "handbacks": g["handbacks"], "held_at_exit": v.guided.holding,
                "conflicts_seen": v.conflicts,
                "min_separation_m": None if math.isinf(v.min_sep) else round(v.min_sep, 1),
                "packet_loss": round(v.track.loss.fraction, 4),
                "clock_offset_s": None if v.track.clock.offset is None else round(v.track.clock.offset, 4),
                "rtt_s": None if v.track.clock.rtt is None else round(v.track.clock.rtt, 4),
                "invalid_positions": v.track.invalid,
            })
        def pct(values, q):
            return round(float(np.percentile(values, q)), 3) if values else None
        return {
            "duration_s": round(now - self.started, 2), "ticks": self.ticks, "missed_ticks": self.missed_ticks,
            "avoidance": self.cfg.avoidance, "policy": self.cfg.policy, "command": self.cfg.command,
            "compensation": self.cfg.compensate,
            "aircraft": aircraft, "traffic": len(self.traffic),
            "interventions": len(self.interventions_log),
            "garbled_bytes_events": sum(l.bad for l in self.links), "invalid_positions": self.invalid_positions,
            "links": [self._link_status(l) for l in self.links], "link_events": self.link_events,
            "decision_ms_p50": pct(self.decision_ms, 50), "decision_ms_p99": pct(self.decision_ms, 99),
            "decision_latency_ms_p50": pct(self.decision_latency_ms, 50),
            "decision_latency_ms_p99": pct(self.decision_latency_ms, 99),
        }
