"""One active service per airspace: the role machine (groundstation.mav.peers) on its own, the
TIMESYNC beacon, and what the core does on each change (let go, adopt), against simlink's
autopilots. The machine behind routers (mavlink-router, MAVProxy) is in tests/test_station.py."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.codec import pack_frame
from groundstation.mav.peers import (TRANSITIONS, Action, Beacon, Event, Presence, Role, heartbeat_message,
                                 heartbeat_sign)
from groundstation.shell.service import ServiceConfig
from simlink.fake.autopilot import Mode

from test_station import World, head_on


def test_the_transition_table_is_the_one_these_tests_cover():
    covered = {(Role.LISTENING, Event.QUIET), (Role.LISTENING, Event.ACTIVE_PEER),
               (Role.LISTENING, Event.SENIOR_ACTIVE), (Role.LISTENING, Event.SENIOR_LISTENER),
               (Role.ACTIVE, Event.SENIOR_ACTIVE), (Role.ACTIVE, Event.PEER_STOPPED), (Role.STANDBY, Event.GONE),
               (Role.ACTIVE, Event.STOP)}
    assert set(TRANSITIONS) == covered       # a new row needs a new test


def test_a_stopping_service_still_reads_as_active_to_its_peers_and_only_an_active_one_stops():
    p = Presence(50, Role.ACTIVE, listen_s=2.0, timeout_s=3.0)
    assert fired(p.stop(1.0)) == [(Role.ACTIVE, Event.STOP, Role.STOPPING, Action.NONE)]
    # its peers must not take over what it is still steering: it says ACTIVE in both signs
    hb = heartbeat_message(Role.STOPPING, 50)
    assert heartbeat_sign(hb) == (50, Role.ACTIVE)
    assert Beacon.decode(Beacon.at(50, Role.STOPPING, 1.0).ts1()).role is Role.ACTIVE
    # a peer's signs change nothing while it stops (no standby, no adoption)
    assert p.heard(10, Role.ACTIVE, "heartbeat", 1.5) == [] and p.role is Role.STOPPING
    for role in (Role.LISTENING, Role.STANDBY):
        assert Presence(50, role, 2.0, 3.0).stop(1.0) == []


def fired(changes):
    return [(c.before, c.event, c.after, c.action) for c in changes]


def test_listening_goes_active_only_listen_s_after_the_first_aircraft():
    p = Presence(50, Role.LISTENING, listen_s=2.0, timeout_s=3.0)
    assert p.update(10.0, started=0.0, aircraft_since=None) == []      # 10 s, no aircraft: nobody to hear
    assert p.update(11.9, started=0.0, aircraft_since=10.0) == []
    assert fired(p.update(12.0, 0.0, 10.0)) == [(Role.LISTENING, Event.QUIET, Role.ACTIVE, Action.ADOPT_JOURNAL)]
    assert p.changes == [(12.0, "active")]


@pytest.mark.parametrize("nonce, role, event", [(60, Role.ACTIVE, Event.ACTIVE_PEER),
                                                 (40, Role.ACTIVE, Event.SENIOR_ACTIVE),
                                                 (40, Role.LISTENING, Event.SENIOR_LISTENER)])
def test_listening_stands_by_for_an_active_peer_or_an_older_listener(nonce, role, event):
    p = Presence(50, Role.LISTENING, 2.0, 3.0)
    assert fired(p.heard(nonce, role, "timesync", 1.0)) == [(Role.LISTENING, event, Role.STANDBY, Action.NONE)]
    assert p.claimant == nonce


@pytest.mark.parametrize("nonce, role", [(60, Role.LISTENING), (40, Role.STANDBY), (60, Role.STANDBY),
                                         (50, Role.ACTIVE)])   # the last: our own, looped back
def test_listening_ignores_younger_listeners_standbys_and_itself(nonce, role):
    p = Presence(50, Role.LISTENING, 2.0, 3.0)
    assert p.heard(nonce, role, "heartbeat", 1.0) == [] and p.role is Role.LISTENING
    assert fired(p.update(3.0, 0.0, 0.5)) == [(Role.LISTENING, Event.QUIET, Role.ACTIVE, Action.ADOPT_JOURNAL)]


def test_a_standby_takes_over_timeout_s_after_the_last_claimant_and_not_before():
    p = Presence(50, Role.LISTENING, 2.0, 3.0)
    p.heard(60, Role.ACTIVE, "timesync", 1.0)
    p.heard(60, Role.ACTIVE, "timesync", 4.5)
    assert p.update(7.49, 0.0, 0.5) == []
    assert fired(p.update(7.5, 0.0, 0.5)) == [(Role.STANDBY, Event.GONE, Role.ACTIVE, Action.TAKE_OVER)]


def test_a_forced_standby_never_takes_over_from_nobody():
    p = Presence(50, Role.STANDBY, 2.0, 3.0)
    assert p.update(100.0, 0.0, 0.5) == [] and p.role is Role.STANDBY
    p.heard(60, Role.ACTIVE, "heartbeat", 100.0)
    assert fired(p.update(103.0, 0.0, 0.5)) == [(Role.STANDBY, Event.GONE, Role.ACTIVE, Action.TAKE_OVER)]


def test_two_active_settle_on_the_lower_nonce_and_the_one_that_stays_adopts():
    young = Presence(60, Role.ACTIVE, 2.0, 3.0)
    old = Presence(40, Role.ACTIVE, 2.0, 3.0)
    assert old.heard(60, Role.ACTIVE, "timesync", 1.0) == []                # the higher nonce yields, not us
    assert fired(young.heard(40, Role.ACTIVE, "timesync", 1.0)) == [
        (Role.ACTIVE, Event.SENIOR_ACTIVE, Role.STANDBY, Action.LET_GO)]
    assert fired(old.heard(60, Role.STANDBY, "timesync", 1.5)) == [
        (Role.ACTIVE, Event.PEER_STOPPED, Role.ACTIVE, Action.ADOPT)]
    # an active peer that falls silent stopped too (killed while both were active)
    p = Presence(40, Role.ACTIVE, 2.0, 3.0)
    p.heard(60, Role.ACTIVE, "heartbeat", 1.0)
    assert p.update(3.9, 0.0, 0.0) == []
    assert fired(p.update(4.0, 0.0, 0.0)) == [(Role.ACTIVE, Event.PEER_STOPPED, Role.ACTIVE, Action.ADOPT)]
    assert p.peers == {}


SIGNED_ROLES = [r for r in Role if r is not Role.STOPPING]     # a stopping service signs as active


def test_the_beacon_survives_the_echo_and_nothing_else_reads_as_one():
    for role in SIGNED_ROLES:
        b = Beacon.at(0xBEEF, role, 1234.567891)
        assert 0 < b.ts1() < 2**63                                          # an int64 field
        back = Beacon.decode(b.ts1())
        assert back == b and back.age(1234.567891 + 0.25) == pytest.approx(0.25, abs=1e-6)
    # round trips across the 32-bit microsecond wrap
    b = Beacon.at(1, Role.ACTIVE, (2**32 - 10) / 1e6)
    assert Beacon.decode(b.ts1()).age((2**32 + 90) / 1e6) == pytest.approx(100e-6, abs=2e-6)
    # what other senders put in ts1: ns since boot or since 1970 (ArduPilot, MAVProxy, QGC), us
    for ts1 in (0, 123456789, time.monotonic_ns(), time.time_ns(), int(time.time() * 1e6) * 1000 + 7,
                2**62 - 1, -5, 2**63 - 1):
        assert Beacon.decode(ts1) is None, ts1


def test_heartbeat_carries_each_role_and_the_nonce():
    parse = mavlink.MAVLink(None)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    for role in SIGNED_ROLES:
        m = parse.parse_buffer(pack_frame(mav, heartbeat_message(role, 0x1234)))[0]
        assert heartbeat_sign(m) == (0x1234, role)


# ------------------------------------------------------------------------------------------
# the core: each action, against simlink's autopilots
# ------------------------------------------------------------------------------------------
PEER = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)


def peer_says(w, role, nonce):
    m = mavlink.MAVLink(None).parse_buffer(pack_frame(PEER, heartbeat_message(role, nonce)))[0]
    w._to_planes(w.gs.on_message(0, m, w.now))


def commands_after(w, t):
    kinds = ("COMMAND_LONG", "COMMAND_INT", "MISSION_ITEM_INT", "MISSION_SET_CURRENT", "SET_MODE",
             "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM")
    return [(round(at, 2), m.get_type()) for at, _, m in w.sent if at > t and m.get_type() in kinds]


def test_an_active_core_that_meets_a_senior_active_one_lets_go_of_everything_and_goes_quiet():
    a, b = head_on(gap=700.0)
    w = World([a, b], ServiceConfig(connect=["sim"], nonce=500, policy="steer"))
    w.run(8.0)
    assert w.gs.role is Role.ACTIVE and a.mode is Mode.GUIDED and all(v.guided.holding for v in w.gs.vehicles.values())
    t = w.now
    peer_says(w, Role.ACTIVE, 100)
    assert w.gs.role is Role.STANDBY
    w.run(20.0, each_tick=lambda w: peer_says(w, Role.ACTIVE, 100))
    assert commands_after(w, t) == []                        # not one retry, not one hand-back
    assert not any(v.guided.holding for v in w.gs.vehicles.values()) and w.gs.holding() == []


@pytest.mark.parametrize("how", ["stands-by", "falls-silent"])
def test_the_core_that_stays_active_adopts_what_the_other_left_in_guided_and_hands_it_back(how):
    a, b = head_on(gap=3000.0)                               # nothing repels anything: all is handed back
    w = World([a, b], ServiceConfig(connect=["sim"], nonce=100))
    w.run(4.0)
    assert w.gs.role is Role.ACTIVE
    w.run(2.0, each_tick=lambda w: peer_says(w, Role.ACTIVE, 500))     # both active: the other should yield
    assert w.gs.role is Role.ACTIVE
    a.set_mode(Mode.GUIDED, w.now)                           # the other one held it, then yielded or died
    w.run(2.0, each_tick=lambda w: peer_says(w, Role.ACTIVE, 500))
    assert w.vehicle(1).guided.holding is False
    w.run(6.0, each_tick=(lambda w: peer_says(w, Role.STANDBY, 500)) if how == "stands-by" else None)
    assert w.vehicle(1).adopted and a.mode is Mode.AUTO and b.mode is Mode.AUTO
    assert w.gs.role is Role.ACTIVE


def test_a_peer_s_timesync_answers_are_its_sign_of_life_never_our_round_trip():
    a, _ = head_on(gap=3000.0)
    w = World([a], ServiceConfig(connect=["sim"], nonce=100, beacon_hz=0.0))     # we send no requests of our own
    w.run(3.0)
    v = w.vehicle(1)
    n = v.rtt.samples                                        # (the parameter reads' replies are samples too)
    parse, mav = mavlink.MAVLink(None), mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def answer(ts1):
        m = parse.parse_buffer(pack_frame(mav, mavlink.MAVLink_timesync_message(10**9, ts1)))[0]
        w.gs.on_message(0, m, w.now)
    answer(Beacon.at(500, Role.ACTIVE, w.now - 5.0).ts1())   # a peer's request, 5 s ago on its clock
    assert v.rtt.samples == n and [p["nonce"] for p in w.gs.roles.presence.status(w.now)] == [500]
    answer(int(w.now * 1e9))                                 # someone's clock in ns: not ours, not a peer
    assert v.rtt.samples == n and len(w.gs.roles.presence.peers) == 1
    answer(Beacon.at(100, Role.ACTIVE, w.now - 0.3).ts1())   # ours, 0.3 s ago
    assert v.rtt.samples == n + 1 and v.rtt.last == pytest.approx(0.3, abs=1e-3)
    assert not math.isinf(w.gs.roles.presence.claimant_at)


def test_active_after_listening_it_takes_back_only_what_the_journal_says_never_by_mode_alone():
    from groundstation.shell.journal import Held
    a, b = head_on(gap=3000.0)
    a.set_mode(Mode.GUIDED, 0.0)
    b.set_mode(Mode.GUIDED, 0.0)
    w = World([a, b], ServiceConfig(connect=["sim"]))
    w.run(4.0)
    assert w.gs.role is Role.ACTIVE and w.read_journal == "journal"   # the shell reads the journal now
    assert {v.guided.state.value for v in w.gs.vehicles.values()} == {"held-elsewhere"}
    # the journal (its writer gone) has aircraft 1 only
    w.gs.take_over([Held(0, 1, "holding", None, 1, 0.0)], w.now, by_modes=False)
    w.run(5.0)
    assert w.vehicle(1).adopted and a.mode is Mode.AUTO
    assert not w.vehicle(2).adopted and b.mode is Mode.GUIDED and w.vehicle(2).guided.state.value == "held-elsewhere"
