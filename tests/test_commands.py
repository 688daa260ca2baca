"""Guided commands and the GUIDED/AUTO hand-over against a fake ArduPlane, over encoded bytes.

The fake answers as ArduPlane does: DO_SET_MODE and SET_MODE with COMMAND_ACK (command 176, and
11 for the SET_MODE message), a current=2 MISSION_ITEM_INT with MISSION_ACK ACCEPTED only in
GUIDED (MAV_MISSION_ERROR otherwise), DO_REPOSITION with the change-mode flag by entering GUIDED,
MISSION_SET_CURRENT with MISSION_CURRENT(seq) (loading the item even outside AUTO), and a 1 Hz
HEARTBEAT carrying custom_mode.
"""

from __future__ import annotations

import heapq
import itertools

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation import geo
from groundstation.commands import (ARDUPLANE_MODES, POSITION_ONLY_TYPE_MASK, CommandForm,
                                    GuidedController, ModeTable, RetryPolicy, Target,
                                    encode_do_set_mode, encode_guided_item, encode_position_target,
                                    copies_for_loss, encode_reposition, encode_set_mode)

GCS_ID = (255, 190)
PLANE_ID = (1, 1)
AUTO, GUIDED, RTL = 10, 15, 11
T1 = Target(-35.3600, 149.1600, 100.0)
T2 = Target(-35.3610, 149.1620, 100.0)


class FakePlane:
    def __init__(self, mode=AUTO, *, do_set_mode_supported=True, guided=GUIDED):
        self.mode = mode
        self.guided = guided
        self.mission_current = 3
        self.do_set_mode_supported = do_set_mode_supported
        self.guided_target = None
        self.guided_targets_loaded = 0
        self.position_targets = []
        self.silent = False
        self.received = []

    def _cmd_ack(self, command, result):
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, *GCS_ID)

    def handle(self, msg, now):
        self.received.append(msg)
        if self.silent:
            return []
        t = msg.get_type()
        if t == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            if not self.do_set_mode_supported:
                return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_UNSUPPORTED)]
            if int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self.mode = int(msg.param2)
                return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_ACCEPTED)]
            return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_UNSUPPORTED)]
        if t == "SET_MODE":
            self.mode = msg.custom_mode
            return [self._cmd_ack(mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)]
        if t == "COMMAND_INT" and msg.command == mavlink.MAV_CMD_DO_REPOSITION:
            if int(msg.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or self.mode == self.guided:
                self.mode = self.guided
                self._load((msg.x, msg.y, msg.z))
                return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_ACCEPTED)]
            return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_FAILED)]
        if t == "MISSION_ITEM_INT" and msg.current == 2:
            ok = self.mode == self.guided
            if ok:
                self._load((msg.x, msg.y, msg.z))
            return [mavlink.MAVLink_mission_ack_message(
                *GCS_ID, mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_ERROR, 0)]
        if t == "MISSION_SET_CURRENT":
            self.mission_current = msg.seq
            return [mavlink.MAVLink_mission_current_message(msg.seq)]
        if t == "SET_POSITION_TARGET_GLOBAL_INT":
            self.position_targets.append((msg.lat_int, msg.lon_int, msg.alt))
        return []

    def _load(self, point):
        self.guided_target = point
        self.guided_targets_loaded += 1

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            self.mode, mavlink.MAV_STATE_ACTIVE, 3)


class Harness:
    """Controller + fake plane + a byte-level link with latency and a drop predicate."""

    def __init__(self, ctrl, plane, *, latency=0.0, drop=None, heartbeat_every=1.0):
        self.ctrl, self.plane = ctrl, plane
        self.latency = latency
        self.drop = drop or (lambda direction, msg, k: False)
        self.heartbeat_every = heartbeat_every
        self.next_heartbeat = 0.0
        self.now = 0.0
        self.mav = {"up": mavlink.MAVLink(None, srcSystem=GCS_ID[0], srcComponent=GCS_ID[1]),
                    "down": mavlink.MAVLink(None, srcSystem=PLANE_ID[0], srcComponent=PLANE_ID[1])}
        self.parser = {"up": mavlink.MAVLink(None), "down": mavlink.MAVLink(None)}
        self.queue, self.order, self.counts, self.log = [], itertools.count(), {}, []

    def send(self, direction, msgs):
        for m in msgs:
            buf = m.pack(self.mav[direction])
            d = self.parser[direction].parse_buffer(buf)[0]
            key = (direction, d.get_type())
            k = self.counts.get(key, 0)
            self.counts[key] = k + 1
            self.log.append((self.now, direction, d, bytes(d.get_payload())))
            if not self.drop(direction, d, k):
                heapq.heappush(self.queue, (self.now + self.latency, next(self.order), direction, d))

    def advance(self, seconds, dt=0.05):
        end = self.now + seconds
        while self.now < end - 1e-9:
            if self.heartbeat_every and self.now >= self.next_heartbeat - 1e-9:
                self.send("down", [self.plane.heartbeat()])
                self.next_heartbeat = self.now + self.heartbeat_every
            while self.queue and self.queue[0][0] <= self.now + 1e-9:
                _, _, direction, d = heapq.heappop(self.queue)
                if direction == "up":
                    self.send("down", self.plane.handle(d, self.now))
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
        return [(t, m, p) for t, d, m, p in self.log if d == "up" and m.get_type() == kind]


def controller(form=CommandForm.GUIDED_ITEM, **kw):
    return GuidedController(*PLANE_ID, form=form, own_system=GCS_ID[0], own_component=GCS_ID[1], **kw)


def started(ctrl, plane, **kw):
    """A harness that has already heard the vehicle's first heartbeat."""
    h = Harness(ctrl, plane, **kw)
    h.advance(0.1)
    return h


# ------------------------------------------------------------------------------------------
# encoders
# ------------------------------------------------------------------------------------------
def test_encoders_carry_the_absolute_point_in_the_relative_alt_frame():
    gi = encode_guided_item(T1, 1, 1)
    assert (gi.current, gi.frame, gi.command, gi.seq) == (
        2, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0)
    assert (gi.x, gi.y, gi.z, gi.mission_type) == (-353600000, 1491600000, 100.0, mavlink.MAV_MISSION_TYPE_MISSION)

    rp = encode_reposition(T1, 1, 1)
    assert (rp.command, rp.frame) == (mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert int(rp.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert (rp.x, rp.y, rp.z) == (-353600000, 1491600000, 100.0)

    pt = encode_position_target(T1, 1, 1, time_boot_ms=1234)
    assert pt.type_mask == POSITION_ONLY_TYPE_MASK == 0x0DF8
    assert pt.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (pt.lat_int, pt.lon_int, pt.alt) == (-353600000, 1491600000, 100.0)
    # position kept: the x/y/z ignore bits are clear
    assert not pt.type_mask & (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                               | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)

    sm = encode_do_set_mode(GUIDED, 1, 1, confirmation=2)
    assert (sm.command, sm.param1, sm.param2, sm.confirmation) == (
        mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 15.0, 2)
    legacy = encode_set_mode(AUTO, 1)
    assert (legacy.base_mode, legacy.custom_mode) == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10)


def test_target_rejects_impossible_points():
    with pytest.raises(ValueError):
        Target(91.0, 0.0, 100.0)
    with pytest.raises(ValueError):
        Target(0.0, 0.0, float("nan"))


def test_backoff_is_exponential_capped_and_floored_by_rtt():
    p = RetryPolicy(base=0.5, cap=4.0, multiplier=2.0, max_attempts=6)
    assert [p.timeout(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    assert p.timeout(1, srtt=1.5) == 3.0


# ------------------------------------------------------------------------------------------
# guided-item
# ------------------------------------------------------------------------------------------
def test_guided_item_from_auto_switches_mode_first_then_sends_the_item():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane)
    out = c.steer(T1, h.now)
    # outside GUIDED ArduPlane would answer the item with MAV_MISSION_ERROR: mode first
    assert [m.get_type() for m in out] == ["COMMAND_LONG"]
    h.send("up", out)
    h.advance(1.0)
    assert plane.mode == GUIDED and plane.guided_target == T1.key[:2] + (100.0,)
    assert c.holding and c.flying_target == T1
    assert c.stats.sent == 2 and c.stats.acknowledged == 2 and c.stats.failed == 0
    assert c.stats.results["MAV_RESULT_ACCEPTED"] == 1 and c.stats.results["MAV_MISSION_ACCEPTED"] == 1
    assert c.stats.last_rtt == pytest.approx(0.0, abs=0.06) and c.stats.last_ack_time is not None
    assert c.interventions == 1
    # the same target again: acknowledged already, nothing to send
    assert c.steer(T1, h.now) == []


def test_lost_mode_command_is_retried_with_confirmation_incremented():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane, drop=lambda d, m, k: d == "up" and m.get_type() == "COMMAND_LONG" and k < 2)
    h.steer(T1, then=3.0)
    sends = h.up("COMMAND_LONG")
    assert [m.confirmation for _, m, _ in sends] == [0, 1, 2]
    # apart from confirmation, the same command each time
    assert len({(m.command, m.param1, m.param2) for _, m, _ in sends}) == 1
    # backoff: 0.5 s, then 1 s
    assert sends[1][0] - sends[0][0] == pytest.approx(0.5, abs=0.06)
    assert sends[2][0] - sends[1][0] == pytest.approx(1.0, abs=0.06)
    assert plane.mode == GUIDED and c.flying_target == T1
    assert c.stats.retries == 2


def test_guided_item_retries_resend_identical_bytes():
    plane = FakePlane(GUIDED)
    c = controller()
    h = started(c, plane, drop=lambda d, m, k: d == "down" and m.get_type() == "MISSION_ACK" and k < 2)
    h.steer(T1, then=3.0)
    items = h.up("MISSION_ITEM_INT")
    assert len(items) == 3
    assert len({payload for _, _, payload in items}) == 1      # byte-for-byte the same point
    # idempotent on the aircraft: the same absolute point loaded each time
    assert plane.guided_targets_loaded == 3 and plane.guided_target == (T1.key[0], T1.key[1], 100.0)
    assert c.flying_target == T1 and c.stats.acknowledged == 1 and c.stats.retries == 2


def test_guided_item_error_ack_is_a_failure_and_mode_is_asked_again():
    plane = FakePlane(GUIDED)
    c = controller()
    h = started(c, plane)
    plane.mode = AUTO           # the plane leaves GUIDED; our last heartbeat still says GUIDED
    h.heartbeat_every = 0       # ...and no heartbeat tells us before the item goes out
    h.steer(T1, then=0.5)
    assert c.stats.failed == 1 and c.stats.results["MAV_MISSION_ERROR"] == 1
    assert c.flying_target is None
    assert any("MAV_MISSION_ERROR" in e for e in c.drain_events())
    # it may be a pilot who took it: nothing is sent until a heartbeat says which mode
    assert c.steer(T2, h.now) == []
    h.send("down", [plane.heartbeat()])
    h.advance(0.1)
    out = c.steer(T2, h.now)
    assert [m.get_type() for m in out] == ["COMMAND_LONG"]     # from AUTO: GUIDED, then the item
    h.send("up", out)
    h.advance(0.5)
    assert plane.mode == GUIDED and c.flying_target == T2


def test_guided_item_error_because_the_pilot_took_it_never_overrides_the_pilot():
    plane = FakePlane(GUIDED)
    c = controller()
    h = started(c, plane)
    plane.mode = RTL            # the pilot (or a failsafe) switches, before we hear of it
    h.heartbeat_every = 0
    h.steer(T1, then=0.5)
    assert c.stats.results["MAV_MISSION_ERROR"] == 1
    assert c.steer(T2, h.now) == []
    h.send("down", [plane.heartbeat()])
    h.advance(0.1)
    assert c.overridden and c.steer(T2, h.now) == []
    assert h.up("COMMAND_LONG") == [] and plane.mode == RTL


def test_nothing_is_commanded_before_the_first_heartbeat():
    c = controller()
    assert c.steer(T1, 0.0) == [] and not c.holding


def test_command_times_out_after_bounded_attempts():
    plane = FakePlane(GUIDED)
    c = controller(retry=RetryPolicy(base=0.5, cap=2.0, max_attempts=4))
    h = started(c, plane)
    plane.silent = True
    h.steer(T1, then=20.0)
    items = h.up("MISSION_ITEM_INT")
    assert len(items) == 4                                  # bounded: no fifth send
    gaps = [b[0] - a[0] for a, b in zip(items, items[1:])]
    assert gaps == pytest.approx([0.5, 1.0, 2.0], abs=0.06)
    assert c.stats.failed == 1 and c.stats.results["TIMEOUT"] == 1 and c.flying_target is None
    assert h.ctrl.poll(h.now + 100) == []


def test_newer_target_supersedes_a_pending_one_which_is_never_retried():
    plane = FakePlane(GUIDED)
    c = controller()
    # every ack lost for a while: T1 stays pending when T2 arrives
    h = started(c, plane, drop=lambda d, m, k: d == "down" and m.get_type() == "MISSION_ACK" and k < 3)
    h.steer(T1, then=0.3)
    h.steer(T2, then=6.0)
    sent = [(m.x, m.y) for _, m, _ in h.up("MISSION_ITEM_INT")]
    assert sent.count(T1.key[:2]) == 1                      # sent once, never retried
    assert sent.count(T2.key[:2]) >= 2                      # T2 retried until acknowledged
    assert sent.index(T2.key[:2]) > sent.index(T1.key[:2])
    assert all(s == T2.key[:2] for s in sent[1:])
    assert c.stats.superseded == 1 and c.flying_target == T2
    assert plane.guided_target[:2] == T2.key[:2]


def test_same_target_while_pending_does_not_restart_the_retry_schedule():
    plane = FakePlane(GUIDED)
    plane.silent = True
    c = controller()
    h = started(c, plane)
    h.steer(T1, then=0.2)
    assert c.steer(Target(T1.lat, T1.lon, T1.alt), h.now) == []
    h.advance(0.5)
    assert len(h.up("MISSION_ITEM_INT")) == 2 and c.stats.sent == 1


# ------------------------------------------------------------------------------------------
# reposition
# ------------------------------------------------------------------------------------------
def test_reposition_enters_guided_by_itself_and_retries_identical_bytes():
    plane = FakePlane(AUTO)
    c = controller(CommandForm.REPOSITION)
    h = started(c, plane, drop=lambda d, m, k: d == "down" and m.get_type() == "COMMAND_ACK" and k == 0)
    out = c.steer(T1, h.now)
    assert [m.get_type() for m in out] == ["COMMAND_INT"]     # no separate mode command
    h.send("up", out)
    h.advance(2.0)
    cmds = h.up("COMMAND_INT")
    assert len(cmds) == 2 and cmds[0][2] == cmds[1][2]      # retry: the same bytes
    assert h.up("COMMAND_LONG") == []
    assert plane.mode == GUIDED and plane.guided_targets_loaded == 2
    assert plane.guided_target == (T1.key[0], T1.key[1], 100.0)
    assert c.flying_target == T1 and c.stats.acknowledged == 1


def test_reposition_denied_reports_result_name():
    class Denying(FakePlane):
        def handle(self, msg, now):
            if msg.get_type() == "COMMAND_INT":
                return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_DENIED)]
            return super().handle(msg, now)

    c = controller(CommandForm.REPOSITION)
    h = started(c, Denying(AUTO))
    h.steer(T1)
    assert c.stats.failed == 1 and c.stats.results["MAV_RESULT_DENIED"] == 1
    assert len(h.up("COMMAND_INT")) == 1                    # a refusal is final: no retry


# ------------------------------------------------------------------------------------------
# position-target
# ------------------------------------------------------------------------------------------
def test_position_target_is_resent_every_tick_and_acked_only_by_the_track():
    plane = FakePlane(GUIDED)
    c = controller(CommandForm.POSITION_TARGET)
    h = started(c, plane)
    for _ in range(3):
        h.steer(T1, then=1.0)
    pts = h.up("SET_POSITION_TARGET_GLOBAL_INT")
    assert len(pts) == 3 and len(plane.position_targets) == 3
    assert all((m.lat_int, m.lon_int) == T1.key[:2] for _, m, _ in pts)
    assert pts[1][0] - pts[0][0] == pytest.approx(1.0, abs=0.06)
    assert c.stats.sent == 1 and c.stats.transmissions == 3 and c.stats.acknowledged == 0
    assert c.flying_target is None
    # a track 500 m south of the target, flying north: following it
    lat0, lon0 = geo.destination(T1.lat, T1.lon, 180.0, 500.0)
    assert not c.observe_track(float(lat0), float(lon0), 180.0, h.now)   # flying away
    assert c.flying_target is None
    assert c.observe_track(float(lat0), float(lon0), 10.0, h.now)
    assert c.flying_target == T1 and c.stats.acknowledged == 1 and c.stats.results["TRACK"] == 1
    # a new point is a new command
    h.steer(T2, then=0.1)
    assert c.stats.sent == 2


def test_position_target_outside_guided_also_asks_for_guided():
    plane = FakePlane(AUTO)
    c = controller(CommandForm.POSITION_TARGET)
    h = started(c, plane)
    out = c.steer(T1, h.now)
    assert [m.get_type() for m in out] == ["COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"]


# ------------------------------------------------------------------------------------------
# modes
# ------------------------------------------------------------------------------------------
def test_mode_switch_falls_back_to_set_mode_when_do_set_mode_is_unsupported():
    plane = FakePlane(AUTO, do_set_mode_supported=False)
    c = controller()
    h = started(c, plane)
    h.steer(T1, then=1.0)
    assert [m.get_type() for _, m, _ in h.up("COMMAND_LONG")] == ["COMMAND_LONG"]
    assert len(h.up("SET_MODE")) == 1 and h.up("SET_MODE")[0][1].custom_mode == GUIDED
    assert c.legacy_set_mode and c.stats.fallbacks == 1
    assert c.stats.results["MAV_RESULT_UNSUPPORTED"] == 1
    assert plane.mode == GUIDED and c.flying_target == T1
    assert any("falling back" in e for e in c.drain_events())
    # the hand-back uses SET_MODE too, and no second DO_SET_MODE is tried
    h.release(7)
    assert [m.custom_mode for _, m, _ in h.up("SET_MODE")] == [GUIDED, AUTO]
    assert len(h.up("COMMAND_LONG")) == 1
    assert c.released and plane.mode == AUTO


def test_heartbeat_confirms_the_mode_when_the_ack_is_lost():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane, drop=lambda d, m, k: d == "down" and m.get_type() == "COMMAND_ACK")
    h.steer(T1, then=1.5)
    assert c.stats.results["HEARTBEAT"] == 1 and plane.mode == GUIDED
    assert c.flying_target == T1


def test_mode_table_is_a_parameter():
    other = ModeTable("other", guided=0x00060000, auto=0x04040000, names={0x00060000: "OFFBOARD"})
    plane = FakePlane(other.auto, guided=other.guided)
    c = controller(modes=other)
    h = started(c, plane)
    h.steer(T1)
    assert h.up("COMMAND_LONG")[0][1].param2 == float(0x00060000)
    assert plane.mode == 0x00060000 and c.flying_target == T1
    assert ARDUPLANE_MODES.name_of(15) == "GUIDED" and ARDUPLANE_MODES.name_of(10) == "AUTO"


def test_someone_elses_mode_change_stops_all_commanding():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane)
    h.steer(T1)
    assert c.holding
    plane.mode = RTL                     # a failsafe, or the pilot
    h.advance(1.1)
    assert c.overridden and not c.holding
    n = len(h.log)
    assert c.steer(T2, h.now) == [] and c.release(5, h.now) == []
    h.advance(3.0)
    assert not [x for x in h.log[n:] if x[1] == "up"]
    plane.mode = AUTO
    h.advance(1.1)
    assert not c.overridden
    assert c.steer(T2, h.now) != []


# ------------------------------------------------------------------------------------------
# the hand-back
# ------------------------------------------------------------------------------------------
def test_handback_sets_current_item_in_guided_then_auto_and_is_confirmed():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane)
    h.steer(T1)
    assert plane.mode == GUIDED and c.holding
    out = c.release(7, h.now)
    assert [m.get_type() for m in out] == ["MISSION_SET_CURRENT"]     # still in GUIDED
    h.send("up", out)
    h.advance(0.05)                         # the echo has come back: now the mode
    modes = [(t, m) for t, m, _ in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert len(modes) == 1
    set_current_t = h.up("MISSION_SET_CURRENT")[0][0]
    assert modes[0][0] >= set_current_t
    assert plane.mission_current == 7
    assert not c.released                   # ack in, but no AUTO heartbeat yet
    h.advance(1.0)
    assert c.released and not c.holding and not c.releasing
    assert c.handbacks == 1 and c.handback_errors == []
    assert plane.mode == AUTO and plane.mission_current == 7 and c.mission_current == 7


def test_handback_retries_a_lost_set_current():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane, drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_SET_CURRENT" and k == 0)
    h.steer(T1)
    h.release(4)
    assert len(h.up("MISSION_SET_CURRENT")) == 2
    auto = [t for t, m, _ in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert auto and auto[0] > h.up("MISSION_SET_CURRENT")[1][0]
    assert c.released and plane.mission_current == 4 and plane.mode == AUTO


def test_handback_goes_to_auto_even_if_set_current_is_never_confirmed():
    class NoEcho(FakePlane):
        def handle(self, msg, now):
            if msg.get_type() == "MISSION_SET_CURRENT":
                return []
            return super().handle(msg, now)

    plane = NoEcho(AUTO)
    c = controller(retry=RetryPolicy(base=0.2, cap=0.4, max_attempts=3))
    h = started(c, plane)
    h.steer(T1)
    h.release(4, then=4.0)
    assert len(h.up("MISSION_SET_CURRENT")) == 3
    assert plane.mode == AUTO and c.released
    assert c.handback_errors == ["MISSION_SET_CURRENT 4 not confirmed"]


def test_handback_keeps_asking_for_auto_until_a_heartbeat_shows_it():
    class RefusesAutoTwice(FakePlane):
        refusals = 2

        def handle(self, msg, now):
            if (msg.get_type() == "COMMAND_LONG" and msg.param2 == AUTO and self.refusals > 0):
                self.refusals -= 1
                return [self._cmd_ack(msg.command, mavlink.MAV_RESULT_FAILED)]
            return super().handle(msg, now)

    plane = RefusesAutoTwice(AUTO)
    c = controller(retry=RetryPolicy(base=0.5, cap=2.0, max_attempts=3))
    h = started(c, plane)
    h.steer(T1)
    h.release(8, then=10.0)
    auto = [t for t, m, _ in h.up("COMMAND_LONG") if m.param2 == AUTO]
    assert len(auto) == 3 and auto[2] - auto[1] >= 2.0 - 0.06     # re-asked, not spammed
    assert c.released and plane.mode == AUTO and c.flying_target is None
    assert c.handback_errors == ["AUTO not entered (MAV_RESULT_FAILED); asking again"] * 2
    assert c.stats.results["MAV_RESULT_FAILED"] == 2


def test_steer_during_handback_abandons_it():
    plane = FakePlane(AUTO)
    c = controller()
    h = started(c, plane, latency=0.3)
    h.advance(0.5)                          # the first heartbeat has arrived
    h.steer(T1, then=2.0)
    h.send("up", c.release(6, h.now))
    h.advance(0.1)
    h.steer(T2, then=2.0)
    assert c.holding and not c.releasing and not c.released
    assert c.flying_target == T2
    assert any("abandoned" in e for e in c.drain_events())


def test_steer_after_auto_was_requested_asks_for_guided_again_with_the_target():
    # the hand-back's AUTO request is already on its way when a new repulsion arrives: the
    # heartbeats still say GUIDED, but the aircraft will be in AUTO when the target lands, so
    # the target must travel behind a fresh GUIDED request (else it earns MAV_MISSION_ERROR)
    plane = FakePlane(AUTO)
    c = controller(pipeline=True)
    h = started(c, plane, latency=0.3, heartbeat_every=5.0)
    h.advance(0.5)
    h.steer(T1, then=2.0)
    assert plane.mode == GUIDED and c.flying_target == T1
    h.send("up", c.release(6, h.now))
    h.advance(1.0)                          # AUTO has landed; its ack and any heartbeat have not
    assert c.release_phase.value == "mode" and plane.mode == AUTO
    h.steer(T2, then=2.0)
    assert plane.mode == GUIDED and plane.guided_target[:2] == T2.key[:2]
    assert c.flying_target == T2 and c.stats.failed == 0


def test_release_when_not_holding_sends_nothing():
    c = controller()
    assert c.release(3, 0.0) == []


# ------------------------------------------------------------------------------------------
# slow links
# ------------------------------------------------------------------------------------------
def test_a_late_ack_is_credited_to_the_superseded_target_not_the_new_one():
    # 0.5 s each way. T2 goes out 0.9 s after T1 and is lost; T1's ack arrives 0.1 s after
    # T2 left, far sooner than any answer to T2 could, so it is T1 the aircraft flies.
    plane = FakePlane(GUIDED)
    c = controller()
    h = started(c, plane, latency=0.5,
                drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_ITEM_INT" and m.x == T2.key[0] and k == 1)
    c.observe_rtt(1.0)
    h.advance(0.5)                          # the first heartbeat (GUIDED) has arrived
    h.steer(T1, then=0.9)
    h.steer(T2, then=0.3)
    assert c.flying_target == T1 and c.stats.late_acks == 1
    assert plane.guided_target[:2] == T1.key[:2]
    h.advance(4.0)                          # T2 is retried, lands, and is acknowledged
    assert c.flying_target == T2 and plane.guided_target[:2] == T2.key[:2]
    assert [m.x for _, m, _ in h.up("MISSION_ITEM_INT")].count(T2.key[0]) == 2


def test_commands_over_a_slow_lossy_link_believe_only_what_the_aircraft_took():
    lossy = itertools.cycle([False, True, False, False, False])   # every fifth message lost
    plane = FakePlane(AUTO)
    loaded = set()
    original_load = plane._load

    def load(point):
        loaded.add(point[:2])
        original_load(point)

    plane._load = load
    c = controller()
    h = started(c, plane, latency=0.5, drop=lambda d, m, k: next(lossy))
    c.observe_rtt(1.0)                       # as the link's TIMESYNC would report it
    targets = [Target(-35.36 - 0.0002 * i, 149.16, 100.0) for i in range(10)]
    for t in targets:
        h.steer(t, then=1.0)
        # what the controller believes the aircraft flies is something it did accept
        assert c.flying_target is None or c.flying_target.key[:2] in loaded
    h.advance(10.0)
    assert plane.mode == GUIDED and c.flying_target == targets[-1]
    assert plane.guided_target[:2] == targets[-1].key[:2]
    assert c.stats.failed == 0 and c.stats.rtt_min == pytest.approx(1.0, abs=0.06)
    h.release(5, then=10.0)
    assert c.released and plane.mode == AUTO and plane.mission_current == 5


# ------------------------------------------------------------------------------------------
# copies on a lossy link
# ------------------------------------------------------------------------------------------
def test_copies_for_loss_is_the_least_count_reaching_99_percent_delivery():
    assert [copies_for_loss(x) for x in (0.0, 0.01, 0.049)] == [1, 1, 1]   # below the 5 % floor
    assert copies_for_loss(0.1) == 2          # 1 - 0.1**2 = 0.99
    assert copies_for_loss(0.2) == 3          # 0.2**2 = 0.04 misses 99 %, 0.2**3 does not
    assert copies_for_loss(0.3) == 3          # would need 4: capped
    assert copies_for_loss(0.3, cap=5) == 4
    assert copies_for_loss(1.0) == 3 and copies_for_loss(float("nan")) == 1


def test_copies_go_out_back_to_back_and_any_one_of_them_is_enough():
    plane = FakePlane(AUTO)
    c = controller(pipeline=True)
    c.copies = 3
    # the first two copies of every command are lost on the way up
    h = started(c, plane, drop=lambda d, m, k: d == "up" and k % 3 != 2)
    h.steer(T1, then=0.5)
    assert plane.mode == GUIDED and plane.guided_target[:2] == T1.key[:2]
    assert c.flying_target == T1 and c.stats.retries == 0 and c.stats.failed == 0
    assert c.stats.sent == 2 and c.stats.transmissions == 6           # mode + target, 3 copies each
    up = [d.get_type() for _, direction, d, _ in h.log if direction == "up"]
    assert up[:6] == ["COMMAND_LONG"] * 3 + ["MISSION_ITEM_INT"] * 3


def test_a_duplicate_ack_of_the_superseded_target_is_not_taken_for_the_new_ones():
    # 0.5 s each way, two copies of everything. T2 goes out 0.9 s after T1 and both its
    # copies are lost: both of T1's acks arrive after T2 left, and neither may confirm T2.
    plane = FakePlane(GUIDED)
    c = controller()
    c.copies = 2
    h = started(c, plane, latency=0.5,
                drop=lambda d, m, k: d == "up" and m.get_type() == "MISSION_ITEM_INT" and m.x == T2.key[0] and k in (2, 3))
    c.observe_rtt(1.0)
    h.advance(0.5)
    h.steer(T1, then=0.9)
    h.steer(T2, then=0.3)
    assert c.flying_target == T1 and c.stats.late_acks == 2
    assert c._target_cmd is not None and c._target_cmd.target == T2     # still awaiting its answer
    h.advance(4.0)
    assert c.flying_target == T2 and plane.guided_target[:2] == T2.key[:2]
