"""The GUIDED/AUTO hand-over machine against simlink's autopilot, over encoded bytes.

Every aircraft here is ``simlink.fake.autopilot.Autopilot``: the same fake the fleet flies, with a
5-waypoint mission (items 1..5, home at 0, as ArduPlane numbers them), its own 1 Hz HEARTBEAT
and MISSION_CURRENT and 4 Hz GLOBAL_POSITION_INT. Where a test needs an aircraft that misbehaves
(refuses AUTO, never echoes MISSION_SET_CURRENT, an older dialect), it is a subclass that
changes only that answer. There is one test per row of the transition table; each asserts the
row it covers was taken.
"""

from __future__ import annotations

import heapq
import itertools

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.profiles import PX4 as PX4_PROFILE
from groundstation.mav.profiles import PX4_AUTO_LOITER, PX4_AUTO_MISSION
from groundstation.mav.commands import CommandForm, RetryPolicy, Target
from groundstation.mav.handover import TRANSITIONS, Event, Handover, State
from groundstation.mav.codec import pack_frame
from simlink.fake.autopilot import PX4, Autopilot, Mode

GCS_ID = (255, 190)
LAT0, LON0 = -35.3600, 149.1600
AUTO, GUIDED, RTL = 10, 15, 11
WAYPOINTS = [(LAT0 + 0.004 * k, LON0 + 0.002 * (k % 2), 100.0) for k in range(1, 6)]   # items 1..5
T1 = Target(LAT0 - 0.003, LON0 + 0.003, 100.0)
T2 = Target(LAT0 - 0.004, LON0 - 0.003, 100.0)    # lat differs: tests tell them apart by x


class NoEcho(Autopilot):
    """Takes MISSION_SET_CURRENT without a word (and without acting on it)."""

    def handle(self, msg, now):
        if msg.get_type() == "MISSION_SET_CURRENT":
            return self.tick(now)
        return super().handle(msg, now)


def plane(mode=Mode.AUTO, cls=Autopilot, **kw):
    return cls(1, (LAT0, LON0, 100.0), WAYPOINTS, 0.0, mode=mode, heading=0.0, **kw)


class Harness:
    """Machine + simlink autopilot + a byte-level link with latency and a drop predicate."""

    def __init__(self, ctrl, ap, *, latency=0.0, drop=None):
        self.ctrl, self.ap = ctrl, ap
        self.latency = latency
        self.drop = drop or (lambda direction, msg, k: False)
        self.now = 0.0
        self.mav = {"up": mavlink.MAVLink(None, srcSystem=GCS_ID[0], srcComponent=GCS_ID[1]),
                    "down": mavlink.MAVLink(None, srcSystem=ap.sysid, srcComponent=1)}
        self.parser = {"up": mavlink.MAVLink(None), "down": mavlink.MAVLink(None)}
        self.queue, self.order, self.counts, self.log = [], itertools.count(), {}, []

    def send(self, direction, msgs):
        for m in msgs:
            buf = pack_frame(self.mav[direction], m)
            d = self.parser[direction].parse_buffer(buf)[0]
            key = (direction, d.get_type())
            k = self.counts.get(key, 0)
            self.counts[key] = k + 1
            self.log.append((self.now, direction, d))
            if not self.drop(direction, d, k):
                heapq.heappush(self.queue, (self.now + self.latency, next(self.order), direction, d))

    def advance(self, seconds, dt=0.05):
        end = self.now + seconds
        while self.now < end - 1e-9:
            self.send("down", self.ap.tick(self.now))
            while self.queue and self.queue[0][0] <= self.now + 1e-9:
                _, _, direction, d = heapq.heappop(self.queue)
                if direction == "up":
                    self.send("down", self.ap.handle(d, self.now))
                else:
                    self.send("up", self.ctrl.on_message(d, self.now))
            self.send("up", self.ctrl.poll(self.now))
            self.now += dt

    def steer(self, target, then=1.0):
        self.send("up", self.ctrl.steer(target, self.now))
        self.advance(then)

    def release(self, seq, then=3.0):
        self.send("up", self.ctrl.release(seq, self.now))
        self.advance(then)

    def up(self, kind):
        return [(t, m) for t, d, m in self.log if d == "up" and m.get_type() == kind]


def controller(form=CommandForm.GUIDED_ITEM, **kw):
    return Handover(1, 1, form=form, own_system=GCS_ID[0], own_component=GCS_ID[1], **kw)


def started(ctrl, ap, **kw):
    """A harness that has already heard the vehicle's first heartbeat."""
    h = Harness(ctrl, ap, **kw)
    h.advance(0.1)
    return h


def flies_toward(ap, target: Target, tol_m=1.0) -> bool:
    """The autopilot's guided point is the target (its own record, metres)."""
    return ap.target is not None and float(geo.distance(ap.target.lat, ap.target.lon, target.lat, target.lon)) < tol_m


def took(ctrl, before, event, after):
    return (before, event, after) in ctrl.transitions


# ------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------
def test_the_transition_table_is_the_one_these_tests_cover():
    covered = {
        (State.FREE, Event.STEER), (State.HOLDING, Event.STEER), (State.SETTING_CURRENT, Event.STEER),
        (State.RETURNING, Event.STEER), (State.FREE, Event.REFUSED_MODE), (State.HOLDING, Event.RELEASE),
        (State.SETTING_CURRENT, Event.RELEASE), (State.RETURNING, Event.RELEASE),
        (State.SETTING_CURRENT, Event.CURRENT_SET), (State.SETTING_CURRENT, Event.CURRENT_GAVE_UP),
        (State.RETURNING, Event.AUTO_SEEN), (State.HOLDING, Event.FOREIGN_MODE),
        (State.SETTING_CURRENT, Event.FOREIGN_MODE), (State.RETURNING, Event.FOREIGN_MODE),
        (State.OVERRIDDEN, Event.OURS_MODE), (State.FREE, Event.ADOPT), (State.FREE, Event.FOUND_HELD),
        (State.HELD_ELSEWHERE, Event.IN_AUTO), (State.HELD_ELSEWHERE, Event.ADOPT),
        (State.HOLDING, Event.LET_GO), (State.SETTING_CURRENT, Event.LET_GO), (State.RETURNING, Event.LET_GO)}
    assert set(TRANSITIONS) == covered       # a new row needs a new test below
    for (state, event), (nxt, action) in TRANSITIONS.items():
        assert hasattr(Handover, action), action


# ------------------------------------------------------------------------------------------
# FREE -> HOLDING, HOLDING -> HOLDING
# ------------------------------------------------------------------------------------------
def test_free_steer_enters_guided_first_then_the_item_flies_the_aircraft_at_the_target():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap)
    out = c.steer(T1, h.now)
    # without pipelining, a guided item outside GUIDED would earn MAV_MISSION_ERROR: mode first
    assert [m.get_type() for m in out] == ["COMMAND_LONG"] and out[0].param2 == GUIDED
    h.send("up", out)
    h.advance(0.2)
    assert ap.mode is Mode.GUIDED and c.state is State.HOLDING
    assert len(h.up("MISSION_ITEM_INT")) == 1 and flies_toward(ap, T1)
    assert c.flying_target == T1 and took(c, State.FREE, Event.STEER, State.HOLDING)
    # and it really turns toward it: the target lies south-east, the plane starts heading north
    h.advance(12.0)
    brg = float(geo.bearing(ap.lat, ap.lon, T1.lat, T1.lon))
    assert abs(float(geo.wrap180(ap.heading - brg))) < 20.0


def test_holding_steer_supersedes_the_pending_target_which_is_never_retried():
    ap = plane(Mode.GUIDED)
    c = controller()
    h = started(c, ap, drop=lambda d, m, k: d == "down" and m.get_type() == "MISSION_ACK")
    h.steer(T1, then=0.2)
    h.steer(T2, then=6.0)
    items = [m for _, m in h.up("MISSION_ITEM_INT")]
    assert items[0].x == T1.key[0] and all(m.x == T2.key[0] for m in items[1:])
    assert len(items) >= 3 and c.stats.superseded == 1
    assert flies_toward(ap, T2) and took(c, State.HOLDING, Event.STEER, State.HOLDING)


def test_nothing_is_commanded_before_the_first_heartbeat():
    c = controller()
    assert c.steer(T1, 0.0) == [] and c.state is State.FREE


def test_lost_mode_command_is_retried_with_confirmation_incremented():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap, drop=lambda d, m, k: d == "up" and m.get_type() == "COMMAND_LONG" and k < 2)
    h.steer(T1, then=4.0)
    modes = [m for _, m in h.up("COMMAND_LONG")]
    assert [m.confirmation for m in modes] == [0, 1, 2]
    assert ap.mode is Mode.GUIDED and flies_toward(ap, T1) and c.stats.retries == 2


def test_a_target_times_out_after_bounded_attempts_and_says_so():
    ap = plane(Mode.GUIDED)
    c = controller(retry=RetryPolicy(base=0.2, cap=0.4, max_attempts=3))
    h = started(c, ap, drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_ITEM_INT")
    h.steer(T1, then=3.0)
    assert len(h.up("MISSION_ITEM_INT")) == 3 and c.stats.failed == 1
    assert c.stats.results["TIMEOUT"] == 1 and c.flying_target is None
    assert any("failed: TIMEOUT after 3" in e for e in c.drain_events())


def test_a_guided_item_refused_outside_guided_waits_for_a_fresh_heartbeat():
    # the plane answers MAV_MISSION_ERROR (GCS_MAVLINK::handle_mission_item outside GUIDED): the
    # machine sends nothing more until a heartbeat says which mode it is in
    ap = plane(Mode.GUIDED)
    c = controller(pipeline=True)
    h = started(c, ap)
    ap.set_mode(Mode.AUTO, h.now)           # someone put it in AUTO; no heartbeat yet
    h.send("up", c.steer(T1, h.now))
    h.advance(0.1)
    assert c.stats.results["MAV_MISSION_ERROR"] == 1
    assert c.steer(T2, h.now) == []         # doubted: no command until the next heartbeat
    h.advance(1.0)
    assert c.modes.known and c.modes.shows(AUTO)
    h.steer(T2, then=0.5)
    assert ap.mode is Mode.GUIDED and flies_toward(ap, T2)


def test_reposition_enters_guided_by_itself():
    ap = plane(Mode.AUTO)
    c = controller(form=CommandForm.REPOSITION)
    h = started(c, ap)
    h.steer(T1, then=0.5)
    assert h.up("COMMAND_LONG") == []       # no mode command: the change-mode flag does it
    assert len(h.up("COMMAND_INT")) == 1 and ap.mode is Mode.GUIDED and flies_toward(ap, T1)
    assert c.stats.results["MAV_RESULT_ACCEPTED"] == 1 and c.flying_target == T1


def test_position_target_is_acknowledged_only_by_the_track():
    # PX4 OFFBOARD: ArduPlane 4.7 takes only the altitude of SET_POSITION_TARGET_GLOBAL_INT
    # (GCS_MAVLINK_Plane::handle_set_position_target_global_int), so the form is PX4's
    ap = Autopilot(1, (LAT0, LON0, 100.0), WAYPOINTS, 0.0, personality=PX4, mode=Mode.AUTO, heading=0.0)
    c = Handover(1, 1, profile=PX4_PROFILE, form=CommandForm.POSITION_TARGET,
                 own_system=GCS_ID[0], own_component=GCS_ID[1])
    h = started(c, ap)
    for _ in range(4):                        # a setpoint stream: OFFBOARD needs a live one to enter
        h.steer(T1, then=0.25)
    assert ap.mode is Mode.OFFBOARD and c.flying_target is None    # no ack exists
    # ...but the prediction takes the point the stream has had time to deliver: PX4 flies each
    # setpoint on arrival, so all through the turn the aircraft flies T1, not its old track
    assert c.believed_target(h.now) == T1
    assert not c.observe_track(ap.lat, ap.lon, ap.heading, h.now)  # still heading north
    for _ in range(40):
        h.steer(T1, then=0.25)
    assert c.observe_track(ap.lat, ap.lon, ap.heading, h.now) and c.flying_target == T1
    assert c.stats.results["TRACK"] == 1


def test_legacy_set_mode_when_do_set_mode_is_unsupported():
    class OldDialect(Autopilot):
        def _command(self, msg, is_int, now):
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                return mavlink.MAV_RESULT_UNSUPPORTED, []
            return super()._command(msg, is_int, now)

    ap = plane(Mode.AUTO, cls=OldDialect)
    c = controller()
    h = started(c, ap)
    h.steer(T1, then=1.0)
    assert len(h.up("COMMAND_LONG")) == 1 and [m.custom_mode for _, m in h.up("SET_MODE")] == [GUIDED]
    assert c.legacy_set_mode and c.stats.fallbacks == 1 and c.stats.failed == 0
    assert ap.mode is Mode.GUIDED and flies_toward(ap, T1)
    h.release(3, then=3.0)
    assert [m.custom_mode for _, m in h.up("SET_MODE")] == [GUIDED, AUTO]
    assert len(h.up("COMMAND_LONG")) == 1 and c.released and ap.mode is Mode.AUTO


def test_the_heartbeat_confirms_the_mode_when_the_ack_is_lost():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap, drop=lambda d, m, k: d == "down" and m.get_type() == "COMMAND_ACK")
    h.steer(T1, then=1.5)
    assert c.stats.results["HEARTBEAT"] == 1 and ap.mode is Mode.GUIDED and flies_toward(ap, T1)


@pytest.mark.parametrize("pending", ["mode", "target", "set-current"])
def test_a_pilots_mode_change_cancels_every_retry_still_due(pending):
    """The pilot (or a failsafe) takes the aircraft while one of our commands is still unanswered
    and due to be sent again: not one more copy of it goes out (the service never fights the
    pilot). Its answers are dropped on the way down, so its retries would still be due."""
    # the mode command lost on its way up (the aircraft stays in AUTO, nothing answers); the
    # target's ack and the set-current's echo lost on their way down
    lost = {"mode": ("up", "COMMAND_LONG"), "target": ("down", "MISSION_ACK"),
            "set-current": ("down", "MISSION_CURRENT")}[pending]
    ap = plane(Mode.AUTO, cls=NoEcho if pending == "set-current" else Autopilot)
    c = controller(retry=RetryPolicy(base=1.0, cap=1.0, max_attempts=10))
    h = started(c, ap, drop=lambda direction, msg, k: (direction, msg.get_type()) == lost)
    h.send("up", c.steer(T1, h.now))
    h.advance(1.5)
    if pending == "set-current":
        h.send("up", c.release(3, h.now))
        h.advance(0.2)
    assert c.channel.pending, c.state           # something is still due for a retry
    ap.set_mode(Mode.RTL, h.now)
    h.advance(1.1)                               # the next heartbeat shows RTL
    assert c.state is State.OVERRIDDEN
    n = len(h.log)
    h.advance(5.0)
    assert not [x for x in h.log[n:] if x[1] == "up"], [x[2].get_type() for x in h.log[n:] if x[1] == "up"]
    assert ap.mode is Mode.RTL


# ------------------------------------------------------------------------------------------
# FREE -> OVERRIDDEN, held -> OVERRIDDEN, OVERRIDDEN -> FREE
# ------------------------------------------------------------------------------------------
def test_free_steer_in_someone_elses_mode_commands_nothing():
    ap = plane(Mode.RTL)
    c = controller()
    h = started(c, ap, )
    h.advance(1.0)
    assert c.steer(T1, h.now) == [] and c.state is State.OVERRIDDEN
    assert took(c, State.FREE, Event.REFUSED_MODE, State.OVERRIDDEN)


@pytest.mark.parametrize("phase", [State.HOLDING, State.SETTING_CURRENT, State.RETURNING])
def test_someone_elses_mode_stops_all_commanding_in_every_held_state(phase):
    class Slow(NoEcho):          # never echoes MISSION_SET_CURRENT, never leaves GUIDED for AUTO
        def _command(self, msg, is_int, now):
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE and int(msg.param2) == AUTO:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, []
            return super()._command(msg, is_int, now)

    ap = plane(Mode.AUTO, cls=Slow)
    # SETTING_CURRENT must outlast the second it takes the next heartbeat to show RTL
    retry = RetryPolicy(base=5.0, cap=5.0, max_attempts=2) if phase is State.SETTING_CURRENT else \
        RetryPolicy(base=0.2, cap=0.4, max_attempts=2)
    c = controller(retry=retry)
    h = started(c, ap)
    h.steer(T1)
    if phase is not State.HOLDING:
        h.send("up", c.release(3, h.now))
        h.advance(0.1 if phase is State.SETTING_CURRENT else 1.2)
    assert c.state is phase
    ap.set_mode(Mode.RTL, h.now)             # a failsafe, or the pilot
    h.advance(1.1)
    assert c.state is State.OVERRIDDEN and took(c, phase, Event.FOREIGN_MODE, State.OVERRIDDEN)
    n = len(h.log)
    assert c.steer(T2, h.now) == [] and c.release(5, h.now) == []
    h.advance(3.0)
    assert not [x for x in h.log[n:] if x[1] == "up"] and ap.mode is Mode.RTL
    ap.set_mode(Mode.AUTO, h.now)
    h.advance(1.1)
    assert c.state is State.FREE and took(c, State.OVERRIDDEN, Event.OURS_MODE, State.FREE)
    assert c.steer(T2, h.now) != []


# ------------------------------------------------------------------------------------------
# the hand-back
# ------------------------------------------------------------------------------------------
def test_handback_sets_the_item_in_guided_then_auto_and_the_aircraft_resumes_there():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap)
    h.steer(T1)
    assert ap.current_seq == 1
    out = c.release(4, h.now)
    assert [m.get_type() for m in out] == ["MISSION_SET_CURRENT"] and out[0].seq == 4   # still in GUIDED
    assert c.state is State.SETTING_CURRENT and took(c, State.HOLDING, Event.RELEASE, State.SETTING_CURRENT)
    h.send("up", out)
    h.advance(0.05)                          # the echo is back: now the mode
    assert c.state is State.RETURNING and took(c, State.SETTING_CURRENT, Event.CURRENT_SET, State.RETURNING)
    auto = [(t, m) for t, m in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert len(auto) == 1 and auto[0][0] >= h.up("MISSION_SET_CURRENT")[0][0]
    h.advance(1.1)
    assert c.state is State.FREE and c.released and took(c, State.RETURNING, Event.AUTO_SEEN, State.FREE)
    assert c.handbacks == 1 and c.handback_errors == [] and c.flying_target is None
    assert ap.mode is Mode.AUTO and ap.current_seq == 4
    # and it flies to item 4
    h.advance(5.0)
    brg = float(geo.bearing(ap.lat, ap.lon, WAYPOINTS[3][0], WAYPOINTS[3][1]))
    assert abs(float(geo.wrap180(ap.heading - brg))) < 25.0


def test_a_mission_current_for_another_item_does_not_confirm_the_handback():
    # MISSION_CURRENT streams at 1 Hz whatever was sent: only the asked item confirms
    ap = plane(Mode.AUTO, cls=NoEcho)
    c = controller(retry=RetryPolicy(base=1.0, cap=2.0, max_attempts=5))
    h = started(c, ap)
    h.steer(T1)
    h.release(4, then=2.5)                   # two MISSION_CURRENT(1) have come
    assert ap.current_seq == 1 and c.state is State.SETTING_CURRENT
    assert [m for _, m in h.up("COMMAND_LONG") if m.param2 == AUTO] == []


def test_handback_goes_to_auto_even_if_set_current_is_never_confirmed():
    ap = plane(Mode.AUTO, cls=NoEcho)
    c = controller(retry=RetryPolicy(base=0.2, cap=0.4, max_attempts=3))
    h = started(c, ap)
    h.steer(T1)
    h.release(4, then=4.0)
    assert len(h.up("MISSION_SET_CURRENT")) == 3
    assert took(c, State.SETTING_CURRENT, Event.CURRENT_GAVE_UP, State.RETURNING)
    assert ap.mode is Mode.AUTO and c.released
    assert c.handback_errors == ["MISSION_SET_CURRENT 4 not confirmed"]


def test_handback_retries_a_lost_set_current():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap, drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_SET_CURRENT" and k == 0)
    h.steer(T1)
    h.release(4)
    assert len(h.up("MISSION_SET_CURRENT")) == 2
    auto = [t for t, m in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert auto and auto[0] > h.up("MISSION_SET_CURRENT")[1][0]
    assert c.released and ap.current_seq == 4 and ap.mode is Mode.AUTO


def test_handback_keeps_asking_for_auto_until_a_heartbeat_shows_it():
    class RefusesAutoTwice(Autopilot):
        refusals = 2

        def _command(self, msg, is_int, now):
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE and int(msg.param2) == AUTO and self.refusals > 0:
                self.refusals -= 1
                return mavlink.MAV_RESULT_FAILED, []
            return super()._command(msg, is_int, now)

    ap = plane(Mode.AUTO, cls=RefusesAutoTwice)
    c = controller(retry=RetryPolicy(base=0.5, cap=2.0, max_attempts=3))
    h = started(c, ap)
    h.steer(T1)
    h.release(3, then=10.0)
    auto = [t for t, m in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert len(auto) == 3 and auto[2] - auto[1] >= 2.0 - 0.06     # re-asked, not spammed
    assert c.released and ap.mode is Mode.AUTO and c.flying_target is None
    assert c.handback_errors == ["AUTO not entered (MAV_RESULT_FAILED); asking again"] * 2


def test_release_to_another_item_during_the_handback_restarts_it():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap, latency=0.3)
    h.advance(0.5)
    h.steer(T1, then=2.0)
    h.send("up", c.release(2, h.now))
    h.advance(0.1)
    assert c.state is State.SETTING_CURRENT
    h.release(5, then=0.2)                   # SETTING_CURRENT -> SETTING_CURRENT
    assert took(c, State.SETTING_CURRENT, Event.RELEASE, State.SETTING_CURRENT)
    h.advance(0.7)
    assert c.state is State.RETURNING
    h.release(3, then=4.0)                   # RETURNING -> SETTING_CURRENT
    assert took(c, State.RETURNING, Event.RELEASE, State.SETTING_CURRENT)
    assert c.released and ap.mode is Mode.AUTO and ap.current_seq == 3 and c.release_seq == 3


def test_steer_during_set_current_abandons_the_handback():
    ap = plane(Mode.AUTO)
    c = controller()
    h = started(c, ap, latency=0.3)
    h.advance(0.5)
    h.steer(T1, then=2.0)
    h.send("up", c.release(4, h.now))
    h.advance(0.1)
    h.steer(T2, then=2.0)
    assert c.state is State.HOLDING and took(c, State.SETTING_CURRENT, Event.STEER, State.HOLDING)
    assert c.flying_target == T2 and flies_toward(ap, T2) and ap.mode is Mode.GUIDED
    assert any("abandoned" in e for e in c.drain_events())


def test_steer_after_auto_was_requested_asks_for_guided_again_with_the_target():
    # the AUTO request is on its way when a new repulsion arrives: the heartbeats still say
    # GUIDED, but the aircraft will be in AUTO when the target lands, so the target must travel
    # behind a fresh GUIDED request (else it earns MAV_MISSION_ERROR)
    ap = plane(Mode.AUTO)
    ap.streams[mavlink.MAVLINK_MSG_ID_HEARTBEAT].interval_ms = 5000
    c = controller(pipeline=True)
    h = started(c, ap, latency=0.3)
    h.advance(0.5)
    h.steer(T1, then=2.0)
    h.send("up", c.release(4, h.now))
    h.advance(1.0)                           # AUTO has landed; its ack and any heartbeat have not
    assert c.state is State.RETURNING and ap.mode is Mode.AUTO
    h.steer(T2, then=2.0)
    assert took(c, State.RETURNING, Event.STEER, State.HOLDING)
    assert ap.mode is Mode.GUIDED and flies_toward(ap, T2)
    assert c.flying_target == T2 and c.stats.failed == 0


def test_release_when_not_holding_sends_nothing():
    assert controller().release(3, 0.0) == []


# ------------------------------------------------------------------------------------------
# PX4: the same machine, another table
# ------------------------------------------------------------------------------------------
def test_px4_is_steered_by_reposition_and_handed_back_to_its_mission():
    ap = Autopilot(1, (LAT0, LON0, 100.0), WAYPOINTS, 0.0, personality=PX4, mode=Mode.AUTO)
    c = Handover(1, 1, profile=PX4_PROFILE, own_system=GCS_ID[0], own_component=GCS_ID[1])
    assert c.form is CommandForm.REPOSITION and c.guided_mode == PX4_AUTO_LOITER
    h = started(c, ap)
    h.steer(T1, then=1.5)
    assert ap.mode is Mode.LOITER and flies_toward(ap, T1) and c.flying_target == T1
    assert c.state is State.HOLDING and not c.overridden    # AUTO_LOITER is ours under this form
    h.release(3, then=3.0)                                  # PX4 numbers its mission from 0
    modes = [m for _, m in h.up("COMMAND_LONG")]
    assert [(m.param2, m.param3) for m in modes] == [(4.0, 4.0)]   # main AUTO, sub MISSION
    assert c.released and ap.mode is Mode.AUTO and ap.current_seq == 3
    assert c.modes.shows(PX4_AUTO_MISSION)


# ------------------------------------------------------------------------------------------
# slow and lossy links
# ------------------------------------------------------------------------------------------
def test_a_late_ack_is_credited_to_the_superseded_target_not_the_new_one():
    # 0.5 s each way. T2 goes out 0.9 s after T1 and is lost; T1's ack arrives 0.1 s after
    # T2 left, far sooner than any answer to T2 could, so it is T1 the aircraft flies.
    ap = plane(Mode.GUIDED)
    c = controller()
    h = started(c, ap, latency=0.5,
                drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_ITEM_INT" and m.x == T2.key[0] and k == 1)
    c.observe_rtt(1.0)
    h.advance(0.5)
    h.steer(T1, then=0.9)
    h.steer(T2, then=0.3)
    assert c.flying_target == T1 and c.stats.late_acks == 1 and flies_toward(ap, T1)
    h.advance(4.0)                           # T2 is retried, lands, and is acknowledged
    assert c.flying_target == T2 and flies_toward(ap, T2)
    assert [m.x for _, m in h.up("MISSION_ITEM_INT")].count(T2.key[0]) == 2


def test_commands_over_a_slow_lossy_link_believe_only_what_the_aircraft_took():
    lossy = itertools.cycle([False, True, False, False, False])   # every fifth message lost
    ap = plane(Mode.AUTO)
    taken = set()
    guide = ap._guide_to

    def record(lat, lon, *a, **kw):
        taken.add((round(lat * 1e7), round(lon * 1e7)))
        guide(lat, lon, *a, **kw)

    ap._guide_to = record
    c = controller()
    h = started(c, ap, latency=0.5, drop=lambda d, m, k: next(lossy))
    c.observe_rtt(1.0)                       # as the link's TIMESYNC would report it
    targets = [Target(LAT0 - 0.0002 * i, LON0 + 0.003, 100.0) for i in range(10)]
    for t in targets:
        h.steer(t, then=1.0)
        assert c.flying_target is None or c.flying_target.key[:2] in taken
    h.advance(10.0)
    assert ap.mode is Mode.GUIDED and c.flying_target == targets[-1] and flies_toward(ap, targets[-1])
    assert c.stats.failed == 0 and c.rtt.rtt_min == pytest.approx(1.0, abs=0.06)
    h.release(5, then=10.0)
    assert c.released and ap.mode is Mode.AUTO and ap.current_seq == 5


def test_copies_go_out_back_to_back_and_any_one_of_them_is_enough():
    ap = plane(Mode.AUTO)
    c = controller(pipeline=True)
    c.copies = 3
    h = started(c, ap, drop=lambda d, m, k: d == "up" and k % 3 != 2)   # two copies of three lost
    h.steer(T1, then=0.5)
    assert ap.mode is Mode.GUIDED and flies_toward(ap, T1)
    assert c.flying_target == T1 and c.stats.retries == 0 and c.stats.failed == 0
    assert c.stats.sent == 2 and c.stats.transmissions == 6           # mode + target, 3 copies each
    up = [d.get_type() for _, direction, d in h.log if direction == "up"]
    assert up[:6] == ["COMMAND_LONG"] * 3 + ["MISSION_ITEM_INT"] * 3


def test_a_duplicate_ack_of_the_superseded_target_is_not_taken_for_the_new_ones():
    ap = plane(Mode.GUIDED)
    c = controller()
    c.copies = 2
    h = started(c, ap, latency=0.5,
                drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_ITEM_INT" and m.x == T2.key[0] and k in (2, 3))
    c.observe_rtt(1.0)
    h.advance(0.5)
    h.steer(T1, then=0.9)
    h.steer(T2, then=0.3)
    assert c.flying_target == T1 and c.stats.late_acks == 2
    assert c.channel.pending[next(iter(c.channel.pending))].target == T2     # still awaiting its answer
    h.advance(4.0)
    assert c.flying_target == T2 and flies_toward(ap, T2)


def test_px4_offboard_needs_the_setpoint_stream_and_fails_safe_without_it():
    ap = Autopilot(1, (LAT0, LON0, 100.0), WAYPOINTS, 0.0, personality=PX4, mode=Mode.AUTO)
    c = Handover(1, 1, profile=PX4_PROFILE, form=CommandForm.POSITION_TARGET,
                 own_system=GCS_ID[0], own_component=GCS_ID[1])
    h = started(c, ap)
    h.steer(T1, then=3.0)
    assert ap.mode is Mode.OFFBOARD and flies_toward(ap, T1)
    sp = [t for t, _ in h.up("SET_POSITION_TARGET_GLOBAL_INT")]
    # streamed at 4 Hz (on the harness's 50 ms steps), above the 2 Hz PX4 wants, and the first
    # setpoint ahead of the OFFBOARD request
    assert len(sp) >= 11 and max(b - a for a, b in zip(sp, sp[1:])) <= 0.25 + 0.05 + 1e-6
    assert sp[0] <= h.up("COMMAND_LONG")[0][0]
    h.advance(10.0)
    assert ap.mode is Mode.OFFBOARD                    # held as long as the stream flows
    # the stream stops (the link dies): COM_OF_LOSS_T later PX4 leaves OFFBOARD for Hold
    h.drop = lambda d, m, k: d == "up"
    h.advance(2.0)
    assert ap.mode is Mode.LOITER and ap.stats["offboard_losses"] == 1
    h.advance(1.5)
    assert c.state is State.OVERRIDDEN      # AUTO_LOITER is not this form's mode: someone else's


# ------------------------------------------------------------------------------------------
# after a restart: adopted from our journal, or held by someone else
# ------------------------------------------------------------------------------------------
def test_an_adopted_aircraft_is_held_on_its_last_target_and_can_be_handed_back():
    ap = plane(Mode.GUIDED)
    ap._guide_to(T1.lat, T1.lon)                # as the crashed run left it
    c = controller()
    h = started(c, ap)
    assert c.adopt(T1, h.now) == [] and c.state is State.HOLDING
    assert took(c, State.FREE, Event.ADOPT, State.HOLDING) and c.flying_target == T1
    h.release(3, then=3.0)
    assert c.released and ap.mode is Mode.AUTO and ap.current_seq == 3


def test_an_aircraft_someone_else_holds_is_never_taken_until_it_is_back_in_auto():
    ap = plane(Mode.GUIDED)
    c = controller()
    h = started(c, ap)
    c.found_held(h.now)
    assert c.state is State.HELD_ELSEWHERE and took(c, State.FREE, Event.FOUND_HELD, State.HELD_ELSEWHERE)
    n = len(h.log)
    assert c.steer(T1, h.now) == [] and c.release(2, h.now) == []
    h.advance(3.0)
    assert not [x for x in h.log[n:] if x[1] == "up"] and c.state is State.HELD_ELSEWHERE
    ap.set_mode(Mode.AUTO, h.now)               # its owner handed it back
    h.advance(1.1)
    assert c.state is State.FREE and took(c, State.HELD_ELSEWHERE, Event.IN_AUTO, State.FREE)
    h.steer(T2, then=1.0)
    assert flies_toward(ap, T2)


def test_a_standby_taking_over_adopts_what_it_saw_held_elsewhere():
    ap = plane(Mode.GUIDED)
    c = controller()
    h = started(c, ap)
    c.found_held(h.now)
    c.adopt(None, h.now)                     # the service that held it is gone; we take over
    assert c.state is State.HOLDING and took(c, State.HELD_ELSEWHERE, Event.ADOPT, State.HOLDING)
    h.release(2, then=3.0)
    assert c.released and ap.mode is Mode.AUTO and ap.current_seq == 2


# ------------------------------------------------------------------------------------------
# the command channel on its own (pure): what the mutation run found untested
# ------------------------------------------------------------------------------------------
from groundstation.mav.channel import CommandChannel, Kind, PendingCommand  # noqa: E402
from groundstation.mav.rtt import RttEstimator  # noqa: E402


def channel(retry=RetryPolicy(base=0.5, cap=4.0, max_attempts=5), srtt=None):
    rtt = RttEstimator()
    if srtt is not None:
        rtt.sample(srtt)
    return CommandChannel(1, 1, retry=retry, rtt=rtt, own_system=255, own_component=190)


def mode_cmd(mode=15):
    return PendingCommand(Kind.MODE, "mode", lambda a: mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, a - 1, 1, mode, 0, 0, 0, 0, 0),
        mode=mode, ack_command=mavlink.MAV_CMD_DO_SET_MODE)


def ack(result, command=mavlink.MAV_CMD_DO_SET_MODE):
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, 255, 190)


def test_in_progress_extends_the_wait_to_cap_times_attempts():
    c = channel()
    c.issue(mode_cmd(), 0.0)
    assert c.on_command_ack(ack(mavlink.MAV_RESULT_IN_PROGRESS), 0.2) is None
    assert c.pending[Kind.MODE].deadline == pytest.approx(0.2 + 4.0 * 5)
    out, answers = c.poll(19.0)
    assert out == [] and answers == []                       # still waiting, no re-send
    a = c.on_command_ack(ack(mavlink.MAV_RESULT_ACCEPTED), 19.5)
    assert a.ok and a.result == "MAV_RESULT_ACCEPTED" and Kind.MODE not in c.pending


def test_an_ack_for_another_command_or_another_gcs_answers_nothing():
    c = channel()
    c.issue(mode_cmd(), 0.0)
    assert c.on_command_ack(ack(0, command=mavlink.MAV_CMD_DO_REPOSITION), 0.1) is None
    other = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 0, 254, 190)
    assert c.on_command_ack(other, 0.1) is None and Kind.MODE in c.pending


def test_cancel_by_mode_drops_only_that_mode_and_counts_it():
    c = channel()
    c.issue(mode_cmd(15), 0.0)
    c.cancel(Kind.MODE, mode=10)
    assert Kind.MODE in c.pending and c.stats.superseded == 0
    c.cancel(Kind.MODE, mode=15)
    assert Kind.MODE not in c.pending and c.stats.superseded == 1
    c.cancel(Kind.MODE)                                      # nothing pending: nothing counted
    assert c.stats.superseded == 1


def test_retries_wait_the_backoff_or_two_round_trips_whichever_is_longer():
    c = channel(srtt=1.5)
    c.issue(mode_cmd(), 0.0)
    assert c.pending[Kind.MODE].deadline == pytest.approx(3.0)           # 2 x 1.5 s > 0.5 s
    assert c.poll(2.99) == ([], [])
    out, _ = c.poll(3.0)
    assert len(out) == 1 and out[0].confirmation == 1 and c.stats.retries == 1


def test_the_superseded_target_is_remembered_for_two_round_trips_or_the_cap():
    tgt = lambda t: PendingCommand(Kind.TARGET, "t", lambda a: None, target=t)     # noqa: E731
    c = channel(srtt=3.0)
    c.issue(tgt(T1), 0.0)
    c.issue(tgt(T2), 0.5)
    assert c._superseded_in_flight(5.9) is not None        # 2 x 3 s = 6 s after T1 was last sent
    assert c._superseded_in_flight(6.01) is None
    c2 = channel(srtt=0.1)
    c2.issue(tgt(T1), 0.0)
    c2.issue(tgt(T2), 0.1)
    assert c2._superseded_in_flight(3.9) is not None and c2._superseded_in_flight(4.01) is None   # the 4 s cap


def test_an_ack_sooner_than_most_of_the_minimum_round_trip_is_the_superseded_ones():
    tgt = lambda t: PendingCommand(Kind.TARGET, "t", lambda a: None, target=t)     # noqa: E731
    c = channel(srtt=1.0)                                  # rtt_min 1.0 s
    c.issue(tgt(T1), 0.0)
    c.issue(tgt(T2), 0.9)
    mack = mavlink.MAVLink_mission_ack_message(255, 190, 0, 0)
    a = c.on_mission_ack(mack, 0.9 + 0.79)                 # 0.79 s < 0.8 x 1.0 s: T1's answer
    assert a.late and a.cmd.target == T1 and c.stats.late_acks == 1
    b = c.on_mission_ack(mack, 0.9 + 0.81)                 # past 0.8 x rtt_min: T2's
    assert not b.late and b.cmd.target == T2


@pytest.mark.parametrize("rtt_min, early, late", [(1.0, 0.79, 0.81), (0.5, 0.39, 0.41), (2.0, 1.59, 1.61)])
def test_the_early_ack_bound_is_eight_tenths_of_the_minimum_round_trip(rtt_min, early, late):
    """The bound scales with the path's minimum round trip (0.8 x rtt_min), whatever it is."""
    tgt = lambda t: PendingCommand(Kind.TARGET, "t", lambda a: None, target=t)     # noqa: E731
    c = channel(srtt=rtt_min)
    c.issue(tgt(T1), 0.0)
    c.issue(tgt(T2), 0.9)
    mack = mavlink.MAVLink_mission_ack_message(255, 190, 0, 0)
    assert c.on_mission_ack(mack, 0.9 + early).late
    assert not c.on_mission_ack(mack, 0.9 + late).late


def test_a_command_out_of_attempts_does_not_hold_back_another_due_for_a_retry():
    """One poll: the mode command has used its attempts (answered TIMEOUT), the target behind it
    in the table is due for its retry, and is sent (the timeout ends that command only)."""
    c = channel(retry=RetryPolicy(base=0.5, cap=4.0, max_attempts=2))
    c.issue(mode_cmd(), 0.0)
    c.poll(0.5)                                              # the mode command's second attempt
    c.issue(PendingCommand(Kind.TARGET, "t", lambda a: mavlink.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 2, 1, 0, 0, 0, 0, 0, 0, 100.0), target=T1), 0.6)
    out, answers = c.poll(5.0)
    assert [a.result for a in answers] == ["TIMEOUT"] and Kind.MODE not in c.pending
    assert len(out) == 1 and out[0].get_type() == "MISSION_ITEM_INT" and c.pending[Kind.TARGET].attempts == 2


@pytest.mark.parametrize("result", [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED,
                                    6, mavlink.MAV_RESULT_COMMAND_LONG_ONLY, mavlink.MAV_RESULT_COMMAND_INT_ONLY])
def test_a_final_refusal_answers_the_command_only_in_progress_keeps_it_waiting(result):
    """Every result but IN_PROGRESS is final (command.md), those numbered after it too (6 is
    MAV_RESULT_CANCELLED in common.xml, which this dialect's table lacks)."""
    c = channel()
    c.issue(mode_cmd(), 0.0)
    a = c.on_command_ack(ack(result), 0.2)
    assert a is not None and not a.ok and Kind.MODE not in c.pending and c.stats.failed == 1


@pytest.mark.parametrize("state", [State.HOLDING, State.SETTING_CURRENT, State.RETURNING])
def test_letting_go_drops_every_pending_command_and_sends_nothing_more(state):
    """Two services were active at once and this one yields (groundstation.mav.peers): in whatever
    held state, with a retry pending, nothing more goes up."""
    ap = plane(cls=NoEcho if state is State.SETTING_CURRENT else Autopilot)
    deaf = {"kinds": set()}
    c = controller()
    h = started(c, ap, drop=lambda direction, m, k: direction == "up" and m.get_type() in deaf["kinds"])
    if state is State.HOLDING:
        deaf["kinds"] = {"MISSION_ITEM_INT"}            # the target never lands: it is retried
        h.steer(T1, then=0.5)
    else:
        h.steer(T1, then=1.5)
        if state is State.RETURNING:
            deaf["kinds"] = {"COMMAND_LONG"}            # AUTO is never heard: it is asked again
        h.release(2, then=0.5)
    assert c.state is state and c.channel.pending
    n = len(h.log)
    assert c.let_go(h.now) == []
    assert c.state is State.FREE and took(c, state, Event.LET_GO, State.FREE) and not c.channel.pending
    h.advance(10.0)
    assert [x[2].get_type() for x in h.log[n:] if x[1] == "up"] == []
    assert c.want_target is None and c.flying_target is None


def test_a_target_is_believed_after_one_way_delay_answered_or_not_and_a_failed_one_never():
    """Handover.believed_target, what the prediction flies a held aircraft toward: a new point
    once half the smoothed round trip has passed since it was first sent, whether streamed
    (position-target, no answer) or a command whose answer is still to come; the acknowledged
    one if that is newer; never a command that failed."""
    ap = Autopilot(1, (LAT0, LON0, 100.0), WAYPOINTS, 0.0, personality=PX4, mode=Mode.AUTO, heading=0.0)
    c = Handover(1, 1, profile=PX4_PROFILE, form=CommandForm.POSITION_TARGET,
                 own_system=GCS_ID[0], own_component=GCS_ID[1])
    h = started(c, ap)
    for _ in range(4):
        h.steer(T1, then=0.25)
    assert c.believed_target(h.now) == T1
    for _ in range(60):
        c.rtt.sample(0.8, clean=True)             # a slow link: 0.4 s one way
    srtt = c.rtt.srtt
    assert srtt and srtt > 0.2
    c.steer(T2, h.now)                            # a new point, first sent now
    t0 = h.now
    assert c.believed_target(t0) == T1
    assert c.believed_target(t0 + 0.5 * srtt - 0.01) == T1
    assert c.believed_target(t0 + 0.5 * srtt + 0.01) == T2
    # DO_REPOSITION has an answer, a round trip after it is sent: the aircraft flies the point
    # from its arrival, half of that
    ap2 = plane(Mode.AUTO)
    c2 = controller(form=CommandForm.REPOSITION)
    h2 = started(c2, ap2)
    for _ in range(60):
        c2.rtt.sample(0.8, clean=True)
    owd = 0.5 * c2.rtt.srtt
    t1 = h2.now
    out = c2.steer(T1, t1)
    assert out and c2.flying_target is None
    assert c2.believed_target(t1 + owd - 0.01) is None          # not yet arrived
    assert c2.believed_target(t1 + owd + 0.01) == T1            # arrived, its answer on its way
    h2.send("up", out)
    h2.advance(0.5)
    assert c2.believed_target(h2.now) == T1 == c2.flying_target
    # a second point whose every transmission is lost: believed once it could have arrived,
    # and no longer once its retries have run out (the aircraft flies T1 still)
    t2 = h2.now
    owd = 0.5 * c2.rtt.srtt                       # (the answer was timed too)
    assert owd > 0.1
    c2.steer(T2, t2)
    assert c2.believed_target(t2 + owd - 0.01) == T1
    assert c2.believed_target(t2 + owd + 0.01) == T2
    t = t2
    while c2.channel.get(Kind.TARGET) is not None and t < t2 + 120.0:
        t += 0.25
        c2.poll(t)                                # retries sent into the void, then given up
    assert c2.channel.get(Kind.TARGET) is None and c2.stats.failed >= 1
    assert c2.believed_target(t) == T1
