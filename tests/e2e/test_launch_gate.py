"""`simlink fleet --launch when-active` (issue 17): the fleet holds its aircraft on the ground until
every one has heard an active collision-avoidance service that has read its mission up to its
first waypoint, then launches them all at once.

The gate is the harness's, not an autopilot's: what must hold is that nothing flies (or is
scored) before it opens, that only an *active* service's HEARTBEAT heard by *every* aircraft,
each with its first waypoint read, opens it, that it opens for all at one instant, and that a
fleet never heard by a service launches anyway at its timeout, saying so.
"""

from __future__ import annotations

import dataclasses
import json
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.shell import course as course_mod
from groundstation.mav.peers import Role, heartbeat_message

from .conftest import write_course

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _latest(gcs, since: int, kind: str) -> dict:
    out = {}
    for _, m in gcs.log[since:]:
        if m.get_type() == kind:
            out[m.get_srcSystem()] = m
    return out


def _flying(gcs, since: int) -> dict[int, bool]:
    """Per sysid: armed in its last HEARTBEAT and moving in its last GLOBAL_POSITION_INT."""
    hb, gpi = _latest(gcs, since, "HEARTBEAT"), _latest(gcs, since, "GLOBAL_POSITION_INT")
    return {s: bool(hb[s].base_mode & ARMED) and (gpi[s].vx, gpi[s].vy) != (0, 0) for s in hb if s in gpi}


@pytest.mark.xdist_group("busy")
def test_a_gated_fleet_flies_only_once_every_aircraft_has_heard_an_active_service(tmp_path, gcs, start_fleet):
    course = write_course(tmp_path / "three.course", 3, 500.0, seed=4)
    truth = tmp_path / "truth.json"
    fp = start_fleet(course, gcs.url, "--launch", "when-active", "--launch-timeout", "100", "--rate", "4",
                     "--duration", "3", "--truth", truth, "--json", "--quiet")
    gcs.wait_for_systems({1, 2, 3}, timeout=15)

    def settle(seconds: float) -> dict[int, bool]:
        mark = len(gcs.log)
        gcs.poll(seconds)
        return _flying(gcs, mark)

    assert settle(1.0) == {1: False, 2: False, 3: False}          # on the ground, standing
    hb = _latest(gcs, 0, "HEARTBEAT")
    assert all(m.system_status == mavlink.MAV_STATE_STANDBY for m in hb.values())
    for s in (1, 2, 3):                                            # a service still listening: not yet
        gcs.send(s, heartbeat_message(Role.LISTENING, 7))
    assert settle(1.0) == {1: False, 2: False, 3: False}
    for s in (1, 2):                                               # active, but heard by two of three
        gcs.send(s, heartbeat_message(Role.ACTIVE, 7))
    assert settle(1.0) == {1: False, 2: False, 3: False}
    gcs.send(3, heartbeat_message(Role.ACTIVE, 7))                 # by all three, no mission read
    assert settle(1.0) == {1: False, 2: False, 3: False}
    for s in (1, 2):                  # read up to the first waypoint (seq 1, behind HOME): asked for 2
        for seq in (0, 1, 2):
            gcs.send(s, mavlink.MAVLink_mission_request_int_message(s, 1, seq, 0))
    for seq in (0, 1):                # the third: its first waypoint asked for, not yet known held
        gcs.send(3, mavlink.MAVLink_mission_request_int_message(3, 1, seq, 0))
    assert settle(1.0) == {1: False, 2: False, 3: False}
    sent = time.monotonic()           # a download closed by its MISSION_ACK: all of it read
    gcs.send(3, mavlink.MAVLink_mission_ack_message(3, 1, mavlink.MAV_MISSION_ACCEPTED, 0))
    assert settle(1.0) == {1: True, 2: True, 3: True}
    assert fp.wait(15) == 0
    t = json.loads(truth.read_text())
    assert t["launch_reason"] == "every aircraft heard an active service that has read its first waypoint"
    # the flight (and its score) runs --duration from the launch; nothing before it is scored
    assert t["duration_s"] == pytest.approx(t["launched_at"] + 3.0, abs=0.05)
    assert t["launched_at"] >= 3.0
    moved = [p for p in t["positions"] if p["lat"] != t["positions"][0]["lat"]]
    assert moved and moved[0]["t"] > t["launched_at"]             # every aircraft moved only after it
    assert time.monotonic() - sent < 10


def test_a_gated_fleet_no_service_hears_launches_at_its_timeout_and_says_so(tmp_path, gcs, start_fleet):
    # two aircraft standing 10 m apart: a collision every second, were the ground scored
    c = course_mod.generate(2, 500.0, seed=5)
    lat, lon, alt = c.routes[0].start
    c.routes[1] = dataclasses.replace(c.routes[1], start=(lat + 10.0 / 111_000.0, lon, alt))
    course = tmp_path / "two.course"
    course_mod.save(c, course)
    truth = tmp_path / "truth.json"
    fp = start_fleet(course, gcs.url, "--launch", "when-active", "--launch-timeout", "1.5", "--duration", "1",
                     "--truth", truth, "--json", "--quiet")
    assert fp.wait(20) == 0
    t = json.loads(truth.read_text())
    assert t["launched_at"] == pytest.approx(1.5, abs=0.1)
    assert t["launch_reason"].startswith("no active service heard by every aircraft, with its first waypoint "
                                          "read, within 1.5 s")
    assert all(e["t"] > t["launched_at"] for e in t["encounters"])     # nothing scored on the ground
    assert any(p["t"] < t["launched_at"] for p in t["positions"])      # (though it was sampled)
    summary = json.loads(fp.stdout.strip().splitlines()[-1])
    assert summary["launched_at"] == t["launched_at"] and summary["launch"] == "when-active"
