"""The ground station's sans-IO core against simlink's autopilots: no socket, simulated time.

A :class:`World` holds ``simlink.fake.autopilot.Autopilot`` aircraft and a ``simlink.world.impair.ImpairedLink``
each way per aircraft; every message is packed to bytes and parsed back, as the shell would.
The core's ``on_message``/``poll``/``tick`` are called on the world's clock, and what they
return is delivered to the aircraft it names. Nothing here is a hand-written plane.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.commands import copies_for_loss
from groundstation.mav.handover import State
from groundstation.mav.codec import pack_frame
from groundstation.shell.service import Service, ServiceConfig
from groundstation.mav.peers import Beacon
from groundstation.core.station import GroundStation
from groundstation.core.vehicle import MissionPlace
from groundstation.mav.peers import heartbeat_message
from simlink.fake.autopilot import Autopilot, Mode, Packer
from simlink.world.impair import ImpairedLink, Impairment

LAT0, LON0 = -35.36, 149.16


def east(m):
    lat, lon = geo.destination(LAT0, LON0, 90.0 if m >= 0 else 270.0, abs(m))
    return float(lat), float(lon)


def wp(m, alt=100.0):
    return (*east(m), alt)


def north_of(lat, lon, m):
    la, lo = geo.destination(lat, lon, 0.0 if m >= 0 else 180.0, abs(m))
    return float(la), float(lo)


class World:
    def __init__(self, planes, cfg=None, impairment=Impairment(), dt=0.05, inherited=None, now=0.0,
                 unix_offset=0.0):
        self.cfg = cfg or ServiceConfig(connect=["sim"], download_missions=True)
        self.gs = GroundStation(self.cfg, links=1, inherited=inherited, unix_offset=unix_offset)
        self.planes = {p.sysid: p for p in planes}
        self.pack = {p.sysid: Packer(p.sysid) for p in planes}
        self.gcs = mavlink.MAVLink(None, srcSystem=self.cfg.sysid, srcComponent=self.cfg.compid)
        self.down = {s: ImpairedLink(impairment, f"down{s}") for s in self.planes}
        self.up = {s: ImpairedLink(impairment, f"up{s}") for s in self.planes}
        self.parser = {s: mavlink.MAVLink(None) for s in self.planes}
        self.aparser = {s: mavlink.MAVLink(None) for s in self.planes}
        self.now, self.dt = float(now), dt
        self.next_tick = self.now + 1.0
        self.sent = []            # (time, sysid or None, message) from the core
        self.handed = []          # (time, sysid, seq) of MISSION_SET_CURRENT sent
        self.where_sent = {}      # id(message) -> (lat, lon, heading) of its aircraft when it was sent
        self.extra_ticks = False  # take the decisions the core asks for off the schedule (Output.tick_soon)
        self.tick_soon = False    # the core asked for one
        self.read_journal = None  # the last journal read the core asked of the shell
        self.decisions = []       # every decision record the core handed out
        self.late_every_other = False   # every other tick a step late, as a loaded service's are
        self.lose = lambda w, sysid, m: False   # a message from an aircraft lost on its way down

    def _to_planes(self, sends):
        # the core's Output: what the shell does with its asks, kept for the tests to read
        self.tick_soon = self.tick_soon or getattr(sends, "tick_soon", False)
        self.read_journal = getattr(sends, "read_journal", None) or self.read_journal
        self.decisions += getattr(sends, "decisions", [])
        for s in sends:
            frame = pack_frame(self.gcs, s.msg)
            self.sent.append((self.now, s.sysid, s.msg))
            if s.sysid in self.planes:
                p = self.planes[s.sysid]
                self.where_sent[id(s.msg)] = (p.lat, p.lon, p.heading)     # where it was when sent
            for sysid in ([s.sysid] if s.sysid is not None else list(self.planes)):
                self.up[sysid].send(frame, self.now)

    def run(self, seconds, each_tick=None):
        end = self.now + seconds
        while self.now < end - 1e-9:
            self.now = round(self.now + self.dt, 6)
            for sysid, ap in self.planes.items():
                for frame in self.up[sysid].due(self.now):
                    for m in self.aparser[sysid].parse_buffer(frame) or []:
                        for r in ap.handle(m, self.now):
                            self.down[sysid].send(self.pack[sysid].pack(r), self.now)
                for r in ap.tick(self.now):
                    self.down[sysid].send(self.pack[sysid].pack(r), self.now)
                for frame in self.down[sysid].due(self.now):
                    for m in self.parser[sysid].parse_buffer(frame) or []:
                        if not self.lose(self, sysid, m):
                            self._to_planes(self.gs.on_message(0, m, self.now))
            self._to_planes(self.gs.poll(self.now))
            if self.extra_ticks and self.tick_soon and self.now < self.next_tick - 1e-9:
                self.tick_soon = False
                self._to_planes(self.gs.tick(self.now))      # as Service._loop: the core asked
            if self.now >= self.next_tick - 1e-9 + (self.dt if self.late_every_other and self.gs.ticks % 2 else 0.0):
                self.next_tick += 1.0 / self.cfg.tick_hz
                self.tick_soon = False
                self._to_planes(self.gs.tick(self.now))
                if each_tick:
                    each_tick(self)

    def vehicle(self, sysid):
        return self.gs.vehicles[(0, sysid)]

    def sent_to(self, sysid, kind):
        return [(t, m) for t, s, m in self.sent if s == sysid and m.get_type() == kind]


def head_on(gap=700.0, **kw):
    """A at the origin flying east, B ``gap`` m east flying west, each with a mission whose
    first waypoint is the other's start (so in AUTO they meet head-on) and a second beyond."""
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(gap), wp(gap + 600.0), wp(gap + 1200.0)], 0.0, heading=90.0, **kw)
    b = Autopilot(2, wp(gap), [wp(0.0), wp(-600.0), wp(-1200.0)], 0.0, heading=270.0, **kw)
    return a, b


# ------------------------------------------------------------------------------------------
# steering the right way
# ------------------------------------------------------------------------------------------
def test_head_on_each_aircraft_is_steered_off_to_its_right_and_forward_and_they_pass():
    a, b = head_on()
    w = World([a, b])
    closest = []
    w.run(60.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    for sysid, ap, course in ((1, a, 90.0), (2, b, 270.0)):
        targets = w.sent_to(sysid, "MISSION_ITEM_INT")
        assert targets, f"aircraft {sysid} was never steered"
        t0, first = targets[0]
        # the first target, seen from where the aircraft was when it was sent: ahead (not behind
        # it) and to the right of its course (the tuned field's head-on bias, as the rules of the
        # air turn)
        lat, lon = first.x / 1e7, first.y / 1e7
        at_lat, at_lon, _ = w.where_sent[id(first)]
        rel = float(geo.wrap180(float(geo.bearing(at_lat, at_lon, lat, lon)) - course))
        assert 0.0 < rel < 90.0, (sysid, rel)
    assert min(closest) > separation_floor(), min(closest)
    # and without the service they would have met within a collision
    a2, b2 = head_on()
    w2 = World([a2, b2], cfg=ServiceConfig(connect=["sim"], avoidance="none"))
    closest2 = []
    w2.run(60.0, each_tick=lambda w: closest2.append(float(geo.distance(a2.lat, a2.lon, b2.lat, b2.lon))))
    assert min(closest2) < 12.0


def test_an_aircraft_on_the_ground_is_avoided_but_never_commanded():
    """A disarmed aircraft (HEARTBEAT without MAV_MODE_FLAG_SAFETY_ARMED) stands in A's path:
    A is steered round it; it is never sent a mode or a target (ArduPlane takes GUIDED on the
    ground and would fly it at its arming)."""
    a, b = head_on(gap=400.0)
    b.armed = False
    w = World([a, b])
    closest = []
    w.run(40.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    assert w.vehicle(2).track.fix is not None and not w.vehicle(2).track.armed
    assert w.vehicle(1).guided.interventions >= 1 and min(closest) > separation_floor()
    assert w.vehicle(2).guided.interventions == 0 and b.mode is Mode.AUTO
    steering = [m for t, s, m in w.sent if s == 2 and (
        m.get_type() in ("MISSION_ITEM_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_SET_CURRENT")
        or (m.get_type() in ("COMMAND_LONG", "COMMAND_INT")
            and m.command in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_DO_REPOSITION)))]
    assert not steering


def _b_switched_to(mode, **b_params):
    """The head-on pair 1500 m apart; B, its parameters so set, switched to ``mode`` after 6 s
    (by a pilot or a failsafe, not by the service), 3 s on: (world, B, the picture, B's row)."""
    a, b = head_on(gap=1500.0)
    b.params.update(b_params)
    w = World([a, b])
    w.run(6.0)
    b.set_mode(mode, w.now)
    w.run(3.0)
    pic, keys = w.gs.last_picture, [t.key for t in w.gs.last_tracks]
    return w, b, pic, keys


def test_an_aircraft_in_rtl_is_predicted_flying_home_not_on_to_its_mission():
    """B is sent home (RTL, as a fence breach or a failsafe does): ArduPlane flies it to home
    and circles there (ModeRTL::_enter -> Plane::do_RTL). The others avoid it where it goes:
    the picture steers it for its home item (seq 0), not for the mission waypoint it left."""
    w, b, pic, keys = _b_switched_to(Mode.RTL)
    k = keys.index((0, 2))
    hx, hy = w.gs.frame.to_local(np.array([b.home[0]]), np.array([b.home[1]]))
    assert (pic.fleet.wx[k], pic.fleet.wy[k]) == pytest.approx((hx[0], hy[0]), abs=1.0)
    mx, my = w.gs.frame.to_local(np.array([LAT0]), np.array([LON0]))        # its first waypoint (A's start)
    assert math.hypot(pic.fleet.wx[k] - mx[0], pic.fleet.wy[k] - my[0]) > 1000.0
    # round its circle there: its WP_LOITER_RAD as read (Plane::do_RTL)
    r = w.vehicle(2).params.perf.loiter_radius_m
    assert r and pic.fleet.loiter is not None and pic.fleet.loiter[k] == pytest.approx(r)
    # and A, on its mission in AUTO, is still predicted flying for its mission's waypoint
    ka = keys.index((0, 1))
    assert np.isnan(pic.fleet.loiter[ka])
    ax, ay = w.gs.frame.to_local(np.array([wp(1500.0)[0]]), np.array([wp(1500.0)[1]]))
    assert (pic.fleet.wx[ka], pic.fleet.wy[ka]) == pytest.approx((ax[0], ay[0]), abs=1.0)


def test_an_aircraft_in_rtl_is_predicted_round_its_rtl_radius_where_one_is_set():
    """ArduPlane's RTL circles home at |RTL_RADIUS|, counter-clockwise where it is negative, and
    only where it is 0 at WP_LOITER_RAD (ModeRTL::update). Read from the aircraft, it is the
    circle the others avoid; the fake flies the same circle."""
    w, b, pic, keys = _b_switched_to(Mode.RTL, RTL_RADIUS=-150.0)
    assert pic.fleet.loiter[keys.index((0, 2))] == pytest.approx(-150.0)
    assert (b.target.radius, b.target.ccw) == (150.0, True)


def test_an_aircraft_in_loiter_is_predicted_round_the_circle_it_began_where_it_was():
    """An operator puts B in LOITER: ArduPlane circles where the mode was entered
    (ModeLoiter::_enter -> Plane::do_loiter_at_location: current_loc) at WP_LOITER_RAD. The
    others avoid it there, not on the mission it left; back in AUTO it is on its mission again."""
    w, b, pic, keys = _b_switched_to(Mode.LOITER)
    k = keys.index((0, 2))
    cx, cy = w.gs.frame.to_local(np.array([b.target.lat]), np.array([b.target.lon]))   # the fake's centre
    # its first fix seen in the mode: within a HEARTBEAT period's flight of where it entered it
    assert math.hypot(pic.fleet.wx[k] - cx[0], pic.fleet.wy[k] - cy[0]) <= 1.2 * b.flight.speed
    assert pic.fleet.loiter[k] == pytest.approx(w.vehicle(2).params.perf.loiter_radius_m)
    b.set_mode(Mode.AUTO, w.now)
    w.run(2.0)
    pic, keys = w.gs.last_picture, [t.key for t in w.gs.last_tracks]
    assert pic.fleet.loiter is None or np.isnan(pic.fleet.loiter[keys.index((0, 2))])


def test_an_aircraft_seen_flying_before_its_armed_heartbeat_arrives_is_commanded():
    """B stands disarmed, then launches (armed) with every HEARTBEAT of its from then on lost:
    its fixes at flying speed, newer than the last HEARTBEAT (which said disarmed), make it
    commandable (Track.flying), and it is steered; by the HEARTBEAT alone it would never be."""
    a, b = head_on(gap=500.0)
    b.armed = False
    w = World([a, b])
    w.run(5.0)
    assert w.vehicle(2).track.fix is not None and not w.vehicle(2).track.flying(w.cfg.flying_speed)
    b.armed = True
    w.lose = lambda w, sysid, m: sysid == 2 and m.get_type() == "HEARTBEAT"
    closest = []
    w.run(40.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    assert not w.vehicle(2).track.armed                 # no armed HEARTBEAT ever came
    assert w.vehicle(2).guided.interventions >= 1 and w.sent_to(2, "MISSION_ITEM_INT")
    assert min(closest) > separation_floor()


@pytest.mark.parametrize("avoidance", ["tuned", "coordinated"])
def test_decisions_at_the_telemetry_rate_send_at_most_one_new_target_a_command_interval(avoidance):
    """--tick-hz 4 (the 4 Hz the aircraft deliver) with the 1 s --command-interval: every new
    target of a hold at least a second after the one before it (the first at once), and the
    pair still kept apart; with no interval the same decisions send several new targets a
    second, each superseding one still on its way."""
    def new_targets(interval):
        a, b = head_on()
        w = World([a, b], cfg=ServiceConfig(connect=["sim"], download_missions=True, tick_hz=4.0,
                                     command_interval_s=interval, avoidance=avoidance))
        closest = []
        w.run(60.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
        out = {}
        for sysid in (1, 2):
            keys, times = None, []
            for t, m in w.sent_to(sysid, "MISSION_ITEM_INT"):
                if (m.x, m.y) != keys:           # a retry or a redundant copy repeats the same point
                    keys = (m.x, m.y)
                    times.append(t)
            out[sysid] = times
        return out, min(closest), w

    limited, closest, w = new_targets(1.0)
    assert closest > separation_floor()
    for sysid, times in limited.items():
        assert len(times) >= 2, (sysid, times)
        assert min(b - a for a, b in zip(times, times[1:])) >= 1.0 - 0.125 - 1e-6, (sysid, times)
    assert sum(w.vehicle(s).targets_held_back for s in (1, 2)) > 0
    free, _, _ = new_targets(0.0)
    assert any(min(b - a for a, b in zip(t, t[1:])) < 0.5 for t in free.values() if len(t) > 1)
    assert sum(len(t) for t in free.values()) > sum(len(t) for t in limited.values())


def test_at_one_decision_a_second_a_late_tick_holds_no_target_back():
    a, b = head_on()
    w = World([a, b])
    w.late_every_other = True                    # ticks 0.95 and 1.05 s apart
    w.run(60.0)
    assert w.vehicle(1).guided.interventions >= 1
    assert w.vehicle(1).targets_held_back == w.vehicle(2).targets_held_back == 0


def test_an_aircraft_taking_off_is_decided_on_at_once_not_at_the_next_tick():
    a, b = head_on(gap=300.0)
    a.armed = b.armed = False
    w = World([a, b])
    w.extra_ticks = True
    w.run(10.3)                                  # standing, tracked; the ticks fall on whole seconds
    ticks = w.gs.ticks
    a.armed = b.armed = True                     # both launched, 300 m apart, head-on
    w.run(0.6)
    assert w.gs.ticks == ticks + 1 or w.gs.ticks == ticks + 2, (ticks, w.gs.ticks)   # before t = 11
    # and that decision saw them flying (the fix that showed it was what asked for it)
    assert w.gs.last_tracks and all(math.hypot(t.fix.vn, t.fix.ve) > 5.0 for t in w.gs.last_tracks)


def separation_floor():
    return 24.0            # the original rules' conflict distance: kept apart by more than this


# ------------------------------------------------------------------------------------------
# the intervene policy: hold, look-ahead, resume
# ------------------------------------------------------------------------------------------
def test_an_aircraft_is_held_hold_s_past_its_last_repulsion_and_resumes_at_the_item_it_should_be_on():
    a, b = head_on()
    w = World([a, b])
    first_wp = {1: a.course_waypoints[0], 2: b.course_waypoints[0]}
    passed = {1: False, 2: False}          # ground truth: came within d_thres of item 1 while held
    resumed = {}                           # the autopilot's own item when the hand-back completed
    repulsions = {1: [], 2: []}

    def watch(w):
        for s, ap in ((1, a), (2, b)):
            v = w.vehicle(s)
            if v.last_repelled == w.now:
                repulsions[s].append(w.now)
            if v.guided.holding and geo.distance(ap.lat, ap.lon, *first_wp[s]) < w.cfg.params.d_thres:
                passed[s] = True
            if v.guided.handbacks and s not in resumed:
                resumed[s] = (ap.current_seq, ap.mode)

    w.run(120.0, each_tick=watch)
    for s in (1, 2):
        v = w.vehicle(s)
        assert v.guided.interventions >= 1 and v.guided.handbacks >= 1, s
        sc = w.sent_to(s, "MISSION_SET_CURRENT")
        assert sc, s
        t_release, msg = sc[0]
        # released only once hold_s had passed since the last repulsion before it
        reps = [t for t in repulsions[s] if t < t_release]
        assert reps and t_release - reps[-1] >= w.cfg.hold_s - 1e-6
        # and steered every tick from the first repulsion until then (targets each second)
        steered = {round(t) for t, _ in w.sent_to(s, "MISSION_ITEM_INT") if reps[0] <= t < t_release}
        assert steered >= {float(t) for t in range(int(reps[0]), int(t_release))}
        # the hand-back's item is the one it should be on: item 2 if it passed item 1 while
        # held, else item 1 again; and the autopilot really resumed there, in AUTO
        want = 2 if passed[s] else 1
        assert msg.seq == want and resumed[s] == (want, Mode.AUTO), (s, msg.seq, resumed[s], passed[s])


@pytest.mark.parametrize("b_start_y, released", [(-184.0, False), (-2000.0, True)])
def test_a_held_aircraft_is_handed_back_only_when_its_mission_is_predicted_clear(b_start_y, released):
    """A (held, nothing acting on it for longer than hold_s) has its waypoint 400 m east, across
    the track of B, 200 m east, both flying north: the field sees nothing. B timed to meet A's
    turn: A is kept and steered toward its waypoint (station.plan); B far behind: released."""
    import numpy as np
    from groundstation.avoid import apf, coordinated
    from groundstation.avoid.fleet import Fleet
    from groundstation.avoid.params import PAPER
    from groundstation.avoid.plan import Picture, Release, Steer, plan
    p = PAPER.replace(handback_horizon=25.0)
    f = Fleet.make(np.array([0.0, 200.0]), np.array([0.0, b_start_y]), np.zeros(2), np.array([400.0, 200.0]),
                   np.array([0.0, 5000.0]))
    d = apf.step(f, None, p, "tuned")
    assert not d.repelled.any()
    _, truth = coordinated.oracle_min_separation(f, np.full(2, np.nan), np.zeros(2), p, horizon=25.0)
    assert (truth[0] >= p.handback_d_safe) == released          # the oracle's own verdict on A's mission
    pic = Picture(f, p, np.array([-35.0, -35.0]), np.array([149.0, 149.002]), np.full(2, p.d_onesec))
    ctl, held = np.array([True, True]), np.array([True, False])
    _, actions = plan(d, pic, ctl, held, np.full(2, -100.0), [3, 1], [100.0, 100.0], 0.0, "intervene", 3.0, 15.0)
    a = [x for x in actions if x.row == 0]
    assert len(a) == 1
    if released:
        assert isinstance(a[0], Release) and a[0].seq == 3
    else:
        assert isinstance(a[0], Steer)
        brg = geo.bearing(-35.0, 149.0, a[0].lat, a[0].lon)
        # on the decision's bearing, which (nothing acting on it) turns toward the waypoint east
        assert abs(apf.wrap180(brg - d.bearing[0])) < 0.5 and 0.0 < d.bearing[0] <= 90.0
    assert not [x for x in actions if x.row == 1]                # B was never held: nothing for it


def _stopped_mid_encounter(stop):
    """A head-on pair, and a second pair 3 km north timed to meet later. The service is stopped
    (``stop(world)``) the tick both of the first pair are first held; the run goes on 60 s.
    Returns the world, the first pair's closest approach after the stop, the second pair's."""
    a, b = head_on()
    c, d = (Autopilot(3, north_of(LAT0, LON0, 3000.0) + (100.0,), [(*north_of(*east(1500.0), 3000.0), 100.0)],
                      0.0, heading=90.0),
            Autopilot(4, north_of(*east(1500.0), 3000.0) + (100.0,), [(*north_of(LAT0, LON0, 3000.0), 100.0)],
                      0.0, heading=270.0))
    w = World([a, b, c, d])
    held = lambda s: (0, s) in w.gs.vehicles and w.vehicle(s).guided.holding
    while not (held(1) and held(2)):
        w.run(1.0)
        assert w.now < 60.0, "the head-on pair was never held"
    stop(w)
    first, second = [], []
    w.run(60.0, each_tick=lambda w: (first.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))),
                                      second.append(float(geo.distance(c.lat, c.lon, d.lat, d.lon)))))
    return w, min(first), min(second)


def test_a_stop_mid_encounter_keeps_each_held_aircraft_until_clear_and_takes_nothing_new():
    w, first, second = _stopped_mid_encounter(lambda w: w.gs.stop(w.now))
    # the held pair is steered on until its encounter is over, then each is handed back
    assert first > separation_floor(), first
    for s in (1, 2):
        v = w.vehicle(s)
        assert not v.guided.holding and v.guided.handbacks == 1, s
        assert w.planes[s].mode is Mode.AUTO
    # the second pair, not held when the stop came, is never taken (it meets unavoided)
    assert w.sent_to(3, "MISSION_ITEM_INT") == [] and w.sent_to(4, "MISSION_ITEM_INT") == []
    assert second < 12.0, second
    # against the old hand-back at once, at the same moment: the first pair collides
    _, at_once, _ = _stopped_mid_encounter(lambda w: w._to_planes(w.gs.release_all(w.now)) or w.gs.stop(w.now))
    assert at_once < 12.0, at_once
    # and each went back only once its mission too was predicted clear, as it would have running
    backs = [r for r in w.decisions if r["kind"] == "hand-back" and r["aircraft"] in (1, 2)]
    assert len(backs) == 2 and all("its mission predicted" in r["detail"] for r in backs), backs


def test_targets_lie_lookahead_seconds_of_flight_ahead():
    a, b = head_on()
    w = World([a, b])
    seen = []

    def watch(w):                          # each new target, with where the aircraft was
        items = w.sent_to(1, "MISSION_ITEM_INT")
        if items and (not seen or items[-1][0] > seen[-1][0]):
            seen.append((items[-1][0], items[-1][1], a.lat, a.lon))

    w.run(40.0, each_tick=watch)
    assert seen
    for t, m, lat, lon in seen:
        d = float(geo.distance(lat, lon, m.x / 1e7, m.y / 1e7))
        # 15 s at the Easystar's 11.176 m/s from the fix the tick used (at most 0.25 s old)
        assert d == pytest.approx(w.cfg.lookahead_s * 11.176, abs=0.25 * 11.176 + 3.0), d


def test_mission_place_never_resumes_at_home_or_past_the_missions_end():
    p = MissionPlace(first_seq=1)
    assert p.resume_seq == 1
    p.items = [(1, 0.0, 0.0, 100.0), (2, 0.0, 0.001, 100.0), (3, 0.0, 0.002, 100.0)]
    p.on_mission_current(0, held=False)
    assert p.resume_seq == 1
    p.on_mission_current(2, held=False)
    p.advance_past(0.0, 0.001, 12.0)          # passed item 2 while held: item 3 next
    assert p.expected == 3 and p.resume_seq == 3
    assert p.resume_note() == "mission item 3 (item 2 passed while held, 0 m off)"    # the log says why
    p.advance_past(0.0, 0.002, 12.0)          # and the last one: the mission has no item 4
    assert p.expected == 4 and p.resume_seq == 3
    assert MissionPlace(first_seq=0).resume_seq == 0    # PX4: no home item


# ------------------------------------------------------------------------------------------
# lost tracks, ADS-B traffic, copies, sequence numbers
# ------------------------------------------------------------------------------------------
def test_a_lost_track_is_avoided_at_its_prediction_for_a_bounded_time_and_never_commanded():
    a, b = head_on(gap=500.0)
    w = World([a, b])
    w.run(3.0)
    b.alive = False                        # falls silent: its prediction flies on west
    lost_at = None
    for _ in range(40):
        w.run(1.0)
        v = w.vehicle(2)
        if lost_at is None and v.track.is_lost(w.now, w.cfg.lost_timeout):
            lost_at = w.now
    assert lost_at is not None
    after = [x for x in w.sent if x[1] == 2 and x[0] > lost_at + 0.05
             and x[2].get_type() in ("COMMAND_LONG", "MISSION_ITEM_INT", "MISSION_SET_CURRENT")]
    assert after == []                    # never commanded once lost
    assert w.vehicle(1).guided.interventions >= 1     # A avoided B's prediction
    track_b = w.vehicle(2).track
    assert track_b in w.gs.live(lost_at) and track_b not in w.gs.live(track_b.fix.t + w.cfg.forget_after + 0.5)


def test_adsb_traffic_is_avoided_and_never_commanded():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(2000.0)], 0.0, heading=90.0)
    w = World([a])
    icao = 0xABCDEF

    def traffic(w):
        # a non-cooperative aircraft flying west at 11 m/s along A's line, 600 m out at t=0, at
        # A's own altitude (300 m MSL: the fake's home is 200 m MSL, A flies 100 m above it)
        lat, lon = east(600.0 - 11.0 * w.now)
        msg = mavlink.MAVLink_adsb_vehicle_message(
            icao, int(lat * 1e7), int(lon * 1e7), mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, 300000,
            27000, 1100, 0, b"INTRUDR", mavlink.ADSB_EMITTER_TYPE_LIGHT, 0, 0x1F, 0)
        parsed = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, srcSystem=200, srcComponent=1)))[0]
        w._to_planes(w.gs.on_message(0, parsed, w.now))

    w.run(40.0, each_tick=traffic)
    assert icao in w.gs.traffic and not w.gs.traffic[icao].cooperative
    assert all(s in (1, None) for _, s, _ in w.sent)          # nothing addressed to the traffic
    assert w.vehicle(1).guided.interventions >= 1
    t, first = w.sent_to(1, "MISSION_ITEM_INT")[0]
    at_lat, at_lon, _ = w.where_sent[id(first)]
    rel = float(geo.wrap180(float(geo.bearing(at_lat, at_lon, first.x / 1e7, first.y / 1e7)) - 90.0))
    assert 0.0 < rel < 90.0, rel                              # ahead and off to the right, not into it


def test_each_aircraft_gets_the_copies_its_own_link_loss_calls_for():
    a, b = head_on(gap=3000.0)
    w = World([a, b])
    w.down[2] = ImpairedLink(Impairment(loss=0.3), "lossy")
    w.run(60.0)
    lb = w.vehicle(2).track.loss.fraction
    assert lb == pytest.approx(0.3, abs=0.05)
    assert w.vehicle(1).guided.copies == 1
    assert w.vehicle(2).guided.copies == copies_for_loss(lb) == 3
    w2 = World(list(head_on(gap=3000.0)), cfg=ServiceConfig(connect=["sim"], redundancy=2))
    w2.run(2.0)
    assert w2.vehicle(1).guided.copies == 2


def test_one_round_trip_estimate_per_vehicle_measures_the_link():
    a, b = head_on(gap=3000.0)
    w = World([a, b], impairment=Impairment(latency_ms=250.0))
    w.run(20.0)
    v = w.vehicle(1)
    assert v.rtt is v.guided.rtt is v.mission.rtt is v.track.clock.estimator
    assert v.rtt.srtt == pytest.approx(0.5, abs=0.06)
    assert v.track.clock.one_way_delay == pytest.approx(0.25, abs=0.03)


def test_every_frame_the_service_sends_carries_the_next_sequence_number():
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], download_missions=False))
    frames = []

    class Wire:
        index, up = 0, True

        def send(self, frame, sysid=None):
            frames.append(frame)

    parser = mavlink.MAVLink(None)
    svc.send(Wire(), [heartbeat_message() for _ in range(300)], None)
    seqs = [parser.parse_buffer(f)[0].get_seq() for f in frames]
    assert seqs == [k % 256 for k in range(300)]


# ------------------------------------------------------------------------------------------
# telemetry rate
# ------------------------------------------------------------------------------------------
def test_an_aircraft_streaming_at_1_hz_is_asked_for_4_and_delivers_it():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0, rate_hz=1.0)   # ArduPlane's default
    w = World([a])
    w.run(15.0)
    v = w.vehicle(1)
    asks = w.sent_to(1, "COMMAND_LONG")
    assert [(m.command, m.param1, m.param2) for _, m in asks if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] == \
        [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), 250000.0)]
    assert v.telemetry.state.value == "granted"
    assert v.telemetry.measured_hz == pytest.approx(4.0, abs=0.1)
    assert v.guided.stats.sent == 0              # a separate channel: no guided command counted


def test_a_refused_interval_falls_back_to_request_data_stream():
    class OldStreams(Autopilot):
        def _command(self, msg, is_int, now):
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                return mavlink.MAV_RESULT_DENIED, []
            return super()._command(msg, is_int, now)

    a = OldStreams(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0, rate_hz=1.0)
    w = World([a])
    w.run(15.0)
    v = w.vehicle(1)
    rds = w.sent_to(1, "REQUEST_DATA_STREAM")
    assert [(m.req_stream_id, m.req_message_rate, m.start_stop) for _, m in rds] == [(mavlink.MAV_DATA_STREAM_POSITION, 4, 1)]
    assert v.telemetry.refusals == ["MAV_RESULT_DENIED"] and v.telemetry.measured_hz == pytest.approx(4.0, abs=0.1)


def test_an_aircraft_that_forgets_the_rate_is_asked_again():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0, rate_hz=1.0)
    w = World([a])
    w.run(12.0)
    a._set_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0)   # back to its 1 Hz default
    w.run(25.0)
    v = w.vehicle(1)
    assert v.telemetry.requests == 2 and v.telemetry.measured_hz == pytest.approx(4.0, abs=0.1)


# ------------------------------------------------------------------------------------------
# the aircraft's own performance
# ------------------------------------------------------------------------------------------
def test_each_aircraft_s_performance_is_read_under_its_autopilot_s_names():
    from simlink.fake.autopilot import PX4
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0, airframe="arduplane", preset="sitl")
    b = Autopilot(2, wp(-500.0), [wp(-3000.0)], 0.0, heading=270.0, personality=PX4, airframe="arduplane",
                  preset="stock")
    c = Autopilot(3, wp(500.0), [wp(3000.0)], 0.0, heading=90.0)            # the kinematic Easystar
    w = World([a, b, c])
    w.run(10.0)
    pa, pb, pc = (w.vehicle(s).params for s in (1, 2, 3))
    assert pa.done and pa.missing == [] and pb.done and pb.missing == [] and pc.done
    # plane.parm's values, read back under ArduPlane's names
    assert pa.perf.read == {"AIRSPEED_CRUISE": 22.0, "ROLL_LIMIT_DEG": 65.0, "WP_LOITER_RAD": 80.0,
                            "NAVL1_PERIOD": 15.0, "NAVL1_DAMPING": 0.75, "RLL2SRV_TCONST": 0.25,
                            "TECS_CLMB_MAX": 5.0, "TECS_SINK_MAX": 5.0, "ADSB_ICAO_ID": 0.0, "RTL_RADIUS": 0.0,
                            "RLL2SRV_RMAX": 90.0}
    assert set(pb.perf.read) == {"FW_AIRSPD_TRIM", "FW_R_LIM", "NAV_LOITER_RAD", "NPFG_PERIOD", "NPFG_DAMPING", "FW_R_TC",
                                 "FW_T_CLMB_MAX", "FW_T_SINK_MAX"}
    assert pa.perf.climb_limit == 5.0 and pb.perf.sink_limit == 5.0
    assert pb.perf.cruise_mps == 12.0 and pb.perf.nav_period_s == 17.0
    # the Easystar has no guidance period, roll lag, climb limits or RTL radius to report (it flies level):
    # PARAM_ERROR, given up at once
    assert sorted(pc.missing) == ["NAVL1_DAMPING", "NAVL1_PERIOD", "RLL2SRV_RMAX", "RLL2SRV_TCONST", "RTL_RADIUS",
                                  "TECS_CLMB_MAX", "TECS_SINK_MAX"]
    assert pc.perf.response_s is None
    assert pc.perf.observed_mps == pytest.approx(11.176, abs=0.05)
    assert pc.perf.turn_rate_dps == pytest.approx(22.5, abs=0.2)        # its bank limit says so back
    assert pa.perf.response_s == pytest.approx(0.75 * 15.0 / math.pi + 0.25)
    # g tan(65 deg) / v, with v the speed the aircraft is really seen flying (a little over cruise)
    v = pa.perf.observed_mps
    assert 22.0 <= v <= 24.0
    assert pa.perf.turn_rate_dps == pytest.approx(math.degrees(9.80665 * math.tan(math.radians(65.0)) / v), rel=1e-6)


def test_a_parameter_nobody_answers_is_retried_then_given_up():
    from simlink.fake.autopilot import PX4
    # PX4 (param_error_replies False) says nothing about a name it does not have
    b = Autopilot(2, wp(-500.0), [wp(-3000.0)], 0.0, heading=270.0, personality=PX4)    # Easystar: no NPFG_*
    w = World([b])
    w.run(10.0)
    r = w.vehicle(2).params
    assert r.done and sorted(r.missing) == ["FW_R_TC", "FW_T_CLMB_MAX", "FW_T_SINK_MAX", "NPFG_DAMPING", "NPFG_PERIOD"]
    asked = [m.param_id for _, m in w.sent_to(2, "PARAM_REQUEST_READ")]
    assert asked.count("NPFG_PERIOD") == 3 and asked.count("FW_AIRSPD_TRIM") == 1    # 3 attempts, then given up


# ------------------------------------------------------------------------------------------
# a crash and a restart
# ------------------------------------------------------------------------------------------
def test_after_a_crash_the_restarted_core_hands_back_what_its_journal_says_within_2_s():
    a, b = head_on(gap=3000.0)
    c = Autopilot(3, wp(1500.0), [(*north_of(*east(1500.0), 3000.0), 100.0)], 0.0, heading=0.0)
    w = World([a, b, c], cfg=ServiceConfig(connect=["sim"], policy="steer"))
    w.run(8.0)
    records = w.gs.held_records(w.now)
    assert sorted(h.sysid for h in records) == [1, 2, 3] and all(h.target for h in records)
    records = [h for h in records if h.sysid != 3]    # the journal never knew about aircraft 3
    # kill -9: the core is gone; 5 s of outage, the aircraft circle in GUIDED
    t = w.now
    for _ in range(100):
        t = round(t + 0.05, 6)
        for ap in (a, b, c):
            ap.tick(t)
    assert a.mode is b.mode is c.mode is Mode.GUIDED
    w2 = World([a, b, c], cfg=ServiceConfig(connect=["sim"]), inherited=records, now=t)
    heard, back = {}, {}
    for _ in range(200):                     # 10 s in 50 ms steps
        w2.run(0.05)
        for s, ap in ((1, a), (2, b)):
            if (0, s) in w2.gs.vehicles and s not in heard:
                heard[s] = w2.now
            if ap.mode is Mode.AUTO and s not in back:
                back[s] = w2.now
    # back in AUTO within 2 s of being heard again (and of the restart: they speak within 1 s)
    assert set(back) == {1, 2} and all(back[s] - heard[s] <= 2.0 for s in back), (heard, back, t)
    assert all(back[s] - t <= 3.0 for s in back)
    assert w2.gs.roles.inherited == {} and w2.gs.held_records(w2.now) == []
    # and the one it never held is someone else's: reported, never commanded
    assert w2.vehicle(3).guided.state is State.HELD_ELSEWHERE and c.mode is Mode.GUIDED
    assert [m for _, m in w2.sent_to(3, "COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE] == []
    assert w2.sent_to(3, "MISSION_SET_CURRENT") == [] and w2.sent_to(3, "MISSION_ITEM_INT") == []


# ------------------------------------------------------------------------------------------
# sized to the aircraft it flies
# ------------------------------------------------------------------------------------------
def test_the_apf_is_sized_to_the_aircraft_s_own_response_and_turn():
    from groundstation.avoid.params import PAPER
    from groundstation.mav.performance import Performance, sized
    easystar = Performance(cruise_mps=11.176, bank_limit_deg=24.11, loiter_radius_m=28.5)
    e = sized(PAPER, [easystar])
    assert e.cpa_horizon == PAPER.cpa_horizon and e.dtheta_max == pytest.approx(22.5, abs=0.01)   # the paper's
    assert sized(PAPER, []) is PAPER
    # SITL's plane.parm: 22 m/s, 65 deg of bank, NAVL1 15 s / 0.75, RLL2SRV_TCONST 0.25
    sitl = Performance(cruise_mps=22.0, bank_limit_deg=65.0, nav_period_s=15.0, nav_damping=0.75, roll_tc_s=0.25)
    p = sized(PAPER, [sitl])
    assert p.cpa_horizon == pytest.approx(3.0 + 0.75 * 15.0 / math.pi + 0.25)        # 6.83 s
    assert sitl.turn_rate_dps == pytest.approx(math.degrees(9.80665 * math.tan(math.radians(65)) / 22.0))
    assert p.dtheta_max == 45.0                                                       # 54.7 deg/s, capped
    # a mixed fleet: the slowest response, the least turn
    slow = Performance(cruise_mps=12.0, bank_limit_deg=20.0, nav_period_s=20.0)
    q = sized(PAPER, [sitl, slow])
    assert q.cpa_horizon == pytest.approx(3.0 + 0.75 * 20.0 / math.pi + 0.5)
    # the slow one turns 17 deg/s: never below the paper's 22.5 (a sharper target only saturates its bank)
    assert slow.turn_rate_dps == pytest.approx(math.degrees(9.80665 * math.tan(math.radians(20)) / 12.0))
    assert q.dtheta_max == 22.5


def crossing(n, preset, r=350.0):
    """n ArduPlane-like aircraft on a circle, each flying through the centre and back."""
    def point(brg, dist):
        la, lo = geo.destination(LAT0, LON0, brg, dist)
        return float(la), float(lo)
    planes = []
    for k in range(n):
        brg = 360.0 * k / n
        start, opp = point(brg, r), point(brg + 180.0, r)
        planes.append(Autopilot(k + 1, (*start, 100.0), [(*opp, 100.0), (*start, 100.0)] * 4, 0.0,
                                heading=(brg + 180.0) % 360.0, airframe="arduplane", preset=preset))
    return planes


@pytest.mark.parametrize("size", [True, False])
def test_four_22_mps_arduplanes_crossing_are_kept_apart_only_when_sized(size):
    planes = crossing(4, "sitl")
    w = World(planes, cfg=ServiceConfig(connect=["sim"], size_to_aircraft=size))
    closest = []
    w.run(100.0, each_tick=lambda w: closest.append(min(
        float(geo.distance(a.lat, a.lon, b.lat, b.lon)) for i, a in enumerate(planes) for b in planes[i + 1:])))
    if size:
        assert w.gs.sized_params.cpa_horizon == pytest.approx(3.0 + 0.75 * 15.0 / math.pi + 0.25)
        assert min(closest) > 24.0, min(closest)                  # no conflict at all
    else:
        assert min(closest) < 24.0, min(closest)                  # the paper's sizing lets them in


# ------------------------------------------------------------------------------------------
# one active service per airspace
# ------------------------------------------------------------------------------------------
class Router:
    """Aircraft and several cores behind a router that forwards everything to everyone but the
    sender, as mavlink-router does between its endpoints. Each core ticks once a second, and
    at once when it asks (tick_now), as the shell does."""

    COMMANDS = ("COMMAND_LONG", "COMMAND_INT", "MISSION_ITEM_INT", "MISSION_SET_CURRENT", "SET_MODE",
                "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM")

    def __init__(self, planes, cfgs, starts):
        self.planes = {p.sysid: p for p in planes}
        self.cores = [GroundStation(c, links=1) for c in cfgs]
        self.starts = list(starts)                 # when each core comes up
        self.dead = [math.inf] * len(self.cores)   # when each is killed
        self.mav = [mavlink.MAVLink(None, srcSystem=255, srcComponent=190) for _ in self.cores]
        self.pack = {s: Packer(s) for s in self.planes}
        self.parse = mavlink.MAVLink(None)
        self.now, self.next_tick = 0.0, [s + 1.0 for s in self.starts]
        self.commands = []                         # (time, core, sysid, type)
        self.soon = [False] * len(self.cores)      # each core's Output.tick_soon
        self.echoes = []                           # (time, nonce): the aircraft's answers to a core's TIMESYNC
        self.appear = 0.0                          # the aircraft are silent and deaf until then

    def up(self, k):
        return self.starts[k] <= self.now < self.dead[k]

    def _from_core(self, k, sends):
        self.soon[k] = self.soon[k] or sends.tick_soon
        for s in sends:
            frame = pack_frame(self.mav[k], s.msg)
            m = self.parse.parse_buffer(frame)[0]
            if m.get_type() in self.COMMANDS:
                self.commands.append((self.now, k, s.sysid, m.get_type()))
            for sysid, ap in self.planes.items():
                if s.sysid in (None, sysid):
                    for r in ap.handle(m, self.now):
                        self._from_plane(sysid, r)
            for j in range(len(self.cores)):
                if j != k and self.up(j):
                    self._from_core(j, self.cores[j].on_message(0, m, self.now))

    def _from_plane(self, sysid, msg):
        m = self.parse.parse_buffer(self.pack[sysid].pack(msg))[0]
        if m.get_type() == "TIMESYNC" and m.tc1 != 0 and Beacon.decode(m.ts1) is not None:
            self.echoes.append((self.now, Beacon.decode(m.ts1).nonce))
        for k, gs in enumerate(self.cores):
            if self.up(k):
                self._from_core(k, gs.on_message(0, m, self.now))

    def run(self, seconds):
        end = self.now + seconds
        while self.now < end - 1e-9:
            self.now = round(self.now + 0.05, 6)
            for sysid, ap in self.planes.items():
                for r in ap.tick(self.now):
                    if self.now >= self.appear:
                        self._from_plane(sysid, r)
            for k, gs in enumerate(self.cores):
                if not self.up(k):
                    continue
                self._from_core(k, gs.poll(self.now))
                if self.now >= self.next_tick[k] - 1e-9:
                    self.next_tick[k] += 1.0
                    self.soon[k] = False
                    self._from_core(k, gs.tick(self.now))
                elif self.soon[k]:
                    self.soon[k] = False
                    self._from_core(k, gs.tick(self.now))


def test_a_later_service_stands_by_and_only_the_active_one_commands():
    a, b = head_on(gap=700.0)
    r = Router([a, b], [ServiceConfig(connect=["sim"], nonce=500), ServiceConfig(connect=["sim"], nonce=100)], starts=[0.0, 5.0])
    r.run(60.0)
    first, second = r.cores
    assert first.role.value == "active" and second.role.value == "standby"
    assert {k for _, k, _, _ in r.commands} == {0} and first.interventions >= 2
    assert second.interventions == 0 and second.vehicles          # it tracks them, commands nothing
    both = {(round(t), s) for t, k, s, _ in r.commands if k == 0} & {(round(t), s) for t, k, s, _ in r.commands if k == 1}
    assert both == set()


def test_the_standby_takes_over_3_s_after_the_active_one_falls_silent():
    a, b = head_on(gap=700.0)
    r = Router([a, b], [ServiceConfig(connect=["sim"], nonce=500, policy="steer"), ServiceConfig(connect=["sim"], nonce=100)],
               starts=[0.0, 3.0])
    r.run(20.0)
    assert a.mode is Mode.GUIDED and b.mode is Mode.GUIDED          # the active one holds both
    assert r.cores[1].role.value == "standby"
    r.dead[0] = r.now                                                # kill -9
    last_heartbeat = r.now
    r.run(15.0)
    standby = r.cores[1]
    assert standby.role.value == "active"
    first = min(t for t, k, _, _ in r.commands if k == 1)
    assert first - last_heartbeat <= 3.5, first - last_heartbeat
    # what the dead one held is adopted and handed back (intervene policy, nothing repels them now)
    assert all(v.adopted for v in standby.vehicles.values())


def test_two_services_started_together_settle_on_one_active():
    a, b = head_on(gap=3000.0)
    r = Router([a, b], [ServiceConfig(connect=["sim"], nonce=7), ServiceConfig(connect=["sim"], nonce=9)], starts=[0.0, 0.0])
    r.run(10.0)
    assert sorted(gs.role.value for gs in r.cores) == ["active", "standby"]
    assert r.cores[0].role.value == "active"                         # the lower nonce stays
    assert {k for t, k, _, _ in r.commands if t > 3.0} <= {0}


class MavProxy(Router):
    """The same cores behind MAVProxy: a GCS's message goes only to the master, which is every
    aircraft on its udpin (mavproxy.py process_mavlink; pymavlink's udpin writes to every client,
    each aircraft acts only on what is addressed to it); what the aircraft send goes to every
    --out (mavproxy_link.py master_callback). One service never hears another's HEARTBEAT."""

    def _from_core(self, k, sends):
        for s in sends:
            m = self.parse.parse_buffer(pack_frame(self.mav[k], s.msg))[0]
            if m.get_type() in self.COMMANDS:
                self.commands.append((self.now, k, s.sysid, m.get_type()))
            for sysid, ap in self.planes.items():
                if self.now >= self.appear:
                    for r in ap.handle(m, self.now):
                        self._from_plane(sysid, r)


def commanded(r, k, after=-math.inf, before=math.inf):
    return {(math.floor(t), s) for t, c, s, _ in r.commands if c == k and after <= t < before}


def test_behind_mavproxy_the_later_service_stands_by_hearing_the_first_through_the_aircraft():
    a, b = head_on(gap=700.0)
    r = MavProxy([a, b], [ServiceConfig(connect=["sim"], nonce=500), ServiceConfig(connect=["sim"], nonce=100)],
                 starts=[0.0, 5.0])
    r.run(60.0)
    first, second = r.cores
    # the later one stands by though its nonce is the lower: it heard an active service first
    assert first.role.value == "active" and second.role.value == "standby", (first.role_changes, second.role_changes)
    assert second.role_changes == [(pytest.approx(5.05, abs=0.6), "standby")]
    assert [p["via"] for p in second.roles.presence.status(r.now)] == ["timesync"]
    assert first.interventions >= 2 and second.interventions == 0 and second.vehicles
    assert commanded(r, 1) == set() and commanded(r, 0) & commanded(r, 1) == set()


def test_behind_mavproxy_the_standby_commands_within_3_5_s_of_the_active_ones_last_sign_of_life():
    a, b = head_on(gap=700.0)
    r = MavProxy([a, b], [ServiceConfig(connect=["sim"], nonce=500, policy="steer"), ServiceConfig(connect=["sim"], nonce=100)],
                 starts=[0.0, 3.0])
    r.run(20.3)                       # between two of the standby's ticks: it must not wait for the next
    assert a.mode is Mode.GUIDED and b.mode is Mode.GUIDED          # the active one holds both
    assert r.cores[1].role.value == "standby" and commanded(r, 1) == set()
    r.dead[0] = r.now                                                # kill -9
    r.run(15.0)
    standby = r.cores[1]
    last_sign = max(t for t, nonce in r.echoes if nonce == 500)
    first = min(t for t, k, _, _ in r.commands if k == 1)
    assert standby.role.value == "active"
    assert 3.0 <= first - last_sign <= 3.5, first - last_sign
    assert commanded(r, 0) & commanded(r, 1) == set()
    # it adopted both (nothing repels them now under its intervene policy) and handed them back
    assert all(v.adopted for v in standby.vehicles.values())
    assert a.mode is Mode.AUTO and b.mode is Mode.AUTO


def test_behind_mavproxy_two_services_started_together_never_both_command():
    a, b = head_on(gap=700.0)
    r = MavProxy([a, b], [ServiceConfig(connect=["sim"], nonce=9), ServiceConfig(connect=["sim"], nonce=7)], starts=[0.0, 0.0])
    r.run(40.0)
    # both listening when the aircraft are first heard: the lower nonce goes active, the other
    # stands by before either commands anything
    assert [gs.role.value for gs in r.cores] == ["standby", "active"]
    (t, role), = r.cores[0].role_changes
    assert role == "standby" and t < r.cores[0].cfg.peer_listen_s
    assert commanded(r, 0) == set() and r.cores[1].interventions >= 1


def test_behind_mavproxy_services_up_before_any_aircraft_never_both_command():
    """Without aircraft nothing carries one's TIMESYNC to the other: both listen until aircraft
    are heard, and settle then, before either commands."""
    a, b = head_on(gap=700.0)
    r = MavProxy([a, b], [ServiceConfig(connect=["sim"], nonce=9), ServiceConfig(connect=["sim"], nonce=7)], starts=[0.0, 4.0])
    r.appear = 10.0
    r.run(40.0)
    assert [gs.role.value for gs in r.cores] == ["standby", "active"], [gs.role_changes for gs in r.cores]
    assert commanded(r, 0) == set() and commanded(r, 1)


def test_a_forced_standby_alone_only_monitors_and_takes_over_only_from_an_active_one_it_heard():
    a, b = head_on(gap=700.0)
    r = MavProxy([a, b], [ServiceConfig(connect=["sim"], standby=True), ServiceConfig(connect=["sim"], nonce=100)],
                 starts=[0.0, 20.0])
    r.run(15.0)
    assert r.cores[0].role.value == "standby" and commanded(r, 0) == set()    # nobody to replace
    r.run(15.0)                                              # the other starts at 20 s: it is active
    assert r.cores[1].role.value == "active" and commanded(r, 0) == set()
    r.dead[1] = r.now
    r.run(5.0)
    assert r.cores[0].role.value == "active" and commanded(r, 0)


# ------------------------------------------------------------------------------------------
# signed MAVLink
# ------------------------------------------------------------------------------------------
class SignedWorld(World):
    """The World with a signing key on both sides: the core's frames signed like the shell's."""

    def __init__(self, planes, cfg, key):
        super().__init__(planes, cfg=cfg, unix_offset=1_800_000_000.0)
        from groundstation.mav.signing import sign_outgoing
        sign_outgoing(self.gcs, key, 0, 1_800_000_000.0)
        for s, ap in self.planes.items():
            ap.unix_offset = 1_800_000_000.0
        self.key = key

    def run(self, seconds, each_tick=None):
        # the aircraft sign what they send (the fleet's Packer does it with the aircraft's key)
        for s, p in self.pack.items():
            self.pack[s] = _SigningPacker(p, self.planes[s])
        super().run(seconds, each_tick)


class _SigningPacker:
    def __init__(self, packer, ap):
        self.packer = getattr(packer, "packer", packer)
        self.ap = ap

    def pack(self, msg):
        return self.packer.pack(msg, self.ap.key, 1_800_000_000.0 + self.ap.now_of(self.ap.t_ms))


KEY = __import__("groundstation.mav.signing", fromlist=["x"]).key_from_passphrase("fleet passphrase")


def test_a_signed_fleet_under_a_signed_service_is_kept_apart():
    a, b = head_on(gap=700.0, signing_key=KEY)
    w = SignedWorld([a, b], ServiceConfig(connect=["sim"], signing_key=KEY, require_signing=True), KEY)
    closest = []
    w.run(60.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    assert w.vehicle(1).signed and w.vehicle(2).signed and w.gs.rejected == {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}
    assert w.vehicle(1).guided.interventions >= 1 and min(closest) > 24.0
    assert a.stats.get("unsigned_rejected", 0) == 0 and a.stats.get("badsig_rejected", 0) == 0


def test_unsigned_commands_to_a_keyed_aircraft_are_all_rejected():
    from groundstation.mav.commands import Target
    from groundstation.mav.codec import encode_do_set_mode, encode_guided_item, encode_reposition
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0), wp(4000.0)], 0.0, heading=90.0, signing_key=KEY,
                  unix_offset=1_800_000_000.0)
    rogue = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parse = mavlink.MAVLink(None)
    t = Target(LAT0 - 0.003, LON0, 100.0)
    cmds = [encode_do_set_mode(15, 1), encode_guided_item(t, 1), encode_reposition(t, 1),
            mavlink.MAVLink_mission_clear_all_message(1, 1, 0), mavlink.MAVLink_mission_set_current_message(1, 1, 2)]
    items = len(a.mission.items)
    for k, m in enumerate(cmds * 20):
        a.handle(parse.parse_buffer(pack_frame(rogue, m))[0], 0.1 * k)
    assert a.stats["unsigned_rejected"] == 100 and a.mode is Mode.AUTO and len(a.mission.items) == items
    assert a.current_seq == 1
    # signed with our key, the same commands are obeyed; replayed, they are not
    from groundstation.mav.signing import sign_outgoing
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sign_outgoing(gcs, KEY, 0, 1_800_000_011.0)
    frame = pack_frame(gcs, encode_do_set_mode(15, 1))
    a.handle(parse.parse_buffer(frame)[0], 11.0)
    assert a.mode is Mode.GUIDED
    a.set_mode(Mode.AUTO, 11.5)
    a.handle(parse.parse_buffer(frame)[0], 12.0)            # the captured frame, again
    assert a.mode is Mode.AUTO and a.stats["badsig_rejected"] == 1


def test_an_unsigned_frame_in_a_signed_aircrafts_name_moves_nothing():
    a, b = head_on(gap=3000.0, signing_key=KEY)
    w = SignedWorld([a, b], ServiceConfig(connect=["sim"], signing_key=KEY), KEY)
    w.run(5.0)
    v = w.vehicle(1)
    assert v.signed and v.guided.modes.shows(10)
    rogue = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(1, 3, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11, 4, 3)   # "RTL"
    for k in range(10):
        w._to_planes(w.gs.on_message(0, mavlink.MAVLink(None).parse_buffer(pack_frame(rogue, hb))[0], w.now))
    assert v.guided.modes.shows(10) and v.guided.state is State.FREE and w.gs.rejected["unsigned_from_signed"] == 10


def test_require_signing_ignores_an_unsigned_aircraft_and_counts_it():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0)       # no key
    w = World([a], cfg=ServiceConfig(connect=["sim"], signing_key=KEY, require_signing=True))
    w.run(5.0)
    assert w.gs.vehicles == {} and w.gs.rejected["unsigned"] > 20


# ------------------------------------------------------------------------------------------
# routes that cannot be hijacked
# ------------------------------------------------------------------------------------------
def _feed(gs, packer, msg, now, source):
    m = mavlink.MAVLink(None).parse_buffer(packer.pack(msg))[0]
    return gs.on_message(0, m, now, source=source)


def test_a_lone_heartbeat_from_another_address_does_not_take_the_route():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0)
    gs = GroundStation(ServiceConfig(connect=["sim"]), links=1)
    real, rogue = Packer(1), Packer(1)
    A, R = ("127.0.0.1", 40001), ("127.0.0.1", 40666)
    hb_rtl = mavlink.MAVLink_heartbeat_message(1, 3, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11, 4, 3)
    alerts = []
    for k in range(1, 200):
        now = k * 0.05
        for m in a.tick(now):
            _feed(gs, real, m, now, A)
        if k % 4 == 0:                                    # 5 Hz of "sysid 1 is in RTL" from elsewhere
            alerts += [s.msg for s in _feed(gs, rogue, hb_rtl, now, R)]
        if k % 20 == 0:
            gs.tick(now)
    v = gs.vehicles[(0, 1)]
    assert gs.vehicles[(0, 1)].source == A and v.rival == R and gs.router.route_alerts >= 40
    assert v.guided.modes.shows(10) and v.track.custom_mode == 10      # the rogue's RTL moved nothing
    text = alerts[0].text if isinstance(alerts[0].text, str) else alerts[0].text.decode()
    assert [m.get_type() for m in alerts] == ["STATUSTEXT"] and "2 sources claim sysid 1" in text   # once
    assert now - v.route_doubt_at <= gs.cfg.route_doubt_s                 # in doubt: not commanded


def test_a_radio_that_rebinds_its_port_keeps_its_route_when_its_stream_continues():
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(3000.0)], 0.0, heading=90.0)
    gs = GroundStation(ServiceConfig(connect=["sim"]), links=1)
    p = Packer(1)
    A, B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)
    for k in range(1, 60):
        for m in a.tick(k * 0.05):
            _feed(gs, p, m, k * 0.05, A)
    # 2.5 s of nothing, then the same stream (the next sequence numbers) from a new port
    for k in range(110, 160):
        for m in a.tick(k * 0.05):
            _feed(gs, p, m, k * 0.05, B)
    assert gs.vehicles[(0, 1)].source == B and gs.router.route_alerts == 0


def test_a_slow_download_s_first_items_are_flown_by_before_its_last_arrives():
    # 500 ms each way: a 41-item mission takes 40 round trips or more to download, while the
    # aircraft flies to item 1 from the start; the first items received are known at once
    far = [wp(400.0 + 300.0 * k) for k in range(40)]
    a = Autopilot(1, (LAT0, LON0, 100.0), far, 0.0, heading=90.0)
    w = World([a], impairment=Impairment(latency_ms=500.0))
    w.run(8.0)
    v = w.vehicle(1)
    assert v.mission.busy and not v.mission.done
    assert v.place.partial and 1 <= len(v.place.items) < 40
    assert v.place.current_waypoint() == pytest.approx(far[0][:2])
    # the hand-back is not clipped to the last item known yet
    v.place.expected = 30
    assert v.place.resume_seq == 30
    v.place.expected = None
    w.run(80.0)
    assert v.mission.done and not v.place.partial and len(v.place.items) == 40
