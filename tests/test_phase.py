"""The phase of flight (groundstation.mav.phase) and what the core does with it: only an
aircraft en route is commanded, the others are avoided; no target below the floor; no hand-back
into a takeoff already flown."""

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.core.vehicle import MissionPlace
from groundstation.mav.profiles import ARDUPLANE, PX4, PX4_AUTO_MISSION, PX4_AUTO_RTL, px4_mode
from groundstation.mav.phase import Phase, landing_sequence, phase_of
from groundstation.shell.service import ServiceConfig

from test_station import World, head_on

TAKEOFF, WP, LAND, LAND_START = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT,
                                 mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_LAND_START)
# home, a takeoff, three legs, the landing sequence: DO_LAND_START, an approach waypoint, NAV_LAND
MISSION = {0: WP, 1: TAKEOFF, 2: WP, 3: WP, 4: WP, 5: LAND_START, 6: WP, 7: LAND}
AUTO, GUIDED, RTL, TAKEOFF_MODE, QLAND = 10, 15, 11, 13, 20


def ap(mode, current, alt=100.0, airborne=True, commands=MISSION, floor=50.0):
    return phase_of(ARDUPLANE.phases, mode, airborne, commands, current, alt, floor)


@pytest.mark.parametrize("mode, current, alt, airborne, want", [
    (AUTO, 1, 0.0, False, Phase.GROUND),          # disarmed or not yet rolling
    (AUTO, 1, 0.0, True, Phase.TAKEOFF),          # the ground roll: NAV_TAKEOFF current
    (AUTO, 1, 80.0, True, Phase.TAKEOFF),         # the climb, until verify_takeoff moves on
    (AUTO, 2, 30.0, True, Phase.TAKEOFF),         # past the takeoff item, still below the floor
    (AUTO, 2, 60.0, True, Phase.EN_ROUTE),
    (AUTO, 4, 100.0, True, Phase.EN_ROUTE),
    (AUTO, 6, 60.0, True, Phase.LANDING),         # the approach after DO_LAND_START
    (AUTO, 7, 20.0, True, Phase.LANDING),         # NAV_LAND: flight stage LAND
    (GUIDED, 3, 100.0, True, Phase.EN_ROUTE),     # held (by us, or handled as held elsewhere)
    (RTL, 3, 100.0, True, Phase.FOREIGN),
    (TAKEOFF_MODE, 3, 20.0, True, Phase.TAKEOFF),
    (QLAND, 3, 20.0, True, Phase.LANDING),
])
def test_arduplane_phases(mode, current, alt, airborne, want):
    assert ap(mode, current, alt, airborne) is want


def test_the_landing_sequence_is_ap_missions_flag():
    """AP_Mission::start_command: DO_LAND_START or a landing item sets it, a takeoff clears it."""
    m = {1: TAKEOFF, 2: WP, 3: LAND_START, 4: WP, 5: LAND, 6: TAKEOFF, 7: WP}
    assert [landing_sequence(m, s) for s in range(1, 8)] == [False, False, True, True, True, False, False]
    assert ap(AUTO, 7, 100.0, commands=m) is Phase.EN_ROUTE       # a touch-and-go, airborne again


def test_a_mission_without_a_takeoff_is_en_route_at_any_height():
    """Launched on a waypoint (a catapult or a hand launch): en route at once, as before."""
    assert ap(AUTO, 1, 5.0, commands={0: WP, 1: WP, 2: WP}) is Phase.EN_ROUTE
    assert ap(AUTO, 1, 5.0, commands={}) is Phase.EN_ROUTE      # no mission known yet


@pytest.mark.parametrize("mode, current, want", [
    (px4_mode(4, 2), 1, Phase.TAKEOFF), (px4_mode(4, 6), 1, Phase.LANDING), (px4_mode(4, 9), 1, Phase.LANDING),
    (PX4_AUTO_MISSION, 1, Phase.TAKEOFF), (PX4_AUTO_MISSION, 3, Phase.EN_ROUTE), (PX4_AUTO_MISSION, 7, Phase.LANDING),
    (PX4_AUTO_RTL, 3, Phase.FOREIGN),
])
def test_px4_phases(mode, current, want):
    assert phase_of(PX4.phases, mode, True, MISSION, current, 100.0, 50.0) is want


class _Item:
    def __init__(self, seq, command):
        self.seq, self.command = seq, command


def place(expected, alts=None):
    p = MissionPlace()
    p.set_commands([_Item(s, c) for s, c in MISSION.items()])
    alts = alts or {2: 100.0, 3: 120.0, 4: 90.0, 6: 40.0}
    p.items = [(s, -35.0, 149.0 + s * 1e-3, a) for s, a in alts.items()]
    p.expected = p.reported = expected
    return p


def test_the_hand_back_never_returns_to_a_takeoff_already_flown():
    p = place(1)
    assert p.resume_seq == 2 and "item 1, a takeoff, already flown" in p.resume_note()
    assert place(3).resume_seq == 3 and "takeoff" not in place(3).resume_note()


def test_the_floor_is_the_lowest_en_route_waypoint_not_the_approach():
    assert place(3).floor(50.0) == 90.0          # item 6 (40 m) is the landing approach
    assert MissionPlace().floor(50.0) == 50.0    # no mission known: the safe height


# --- in the core ----------------------------------------------------------------------------------
def fly_head_on(command, seconds=60.0):
    """The head-on pair, aircraft 1's current item (its first) reported as ``command``."""
    a, b = head_on()
    a.mission.items[1] = dataclasses.replace(a.mission.items[1], command=command)
    w = World([a, b], ServiceConfig(connect=["sim"], download_missions=True))
    closest = []
    w.run(seconds, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    return w, min(closest)


@pytest.mark.parametrize("command, phase", [(TAKEOFF, Phase.TAKEOFF), (LAND, Phase.LANDING)])
def test_an_aircraft_on_its_takeoff_or_landing_is_never_commanded_and_the_other_gives_way(command, phase):
    w, closest = fly_head_on(command)
    assert w.vehicle(1).phase is phase
    modes = [m for _, m in w.sent_to(1, "COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert not w.sent_to(1, "MISSION_ITEM_INT") and not modes and not w.sent_to(1, "MISSION_SET_CURRENT")
    assert w.sent_to(2, "MISSION_ITEM_INT")           # the one en route steered clear of it
    assert closest > 24.0, closest


def test_targets_are_level_at_the_leg_not_at_the_fix():
    """A held aircraft below its leg (a climb under way) is sent to the leg's altitude."""
    a, b = head_on()
    a.alt_rel = 70.0
    w = World([a, b], ServiceConfig(connect=["sim"], download_missions=True))
    w.run(40.0)
    z = {round(m.z, 1) for _, m in w.sent_to(1, "MISSION_ITEM_INT")}
    assert z == {100.0}, z
    assert math.isfinite(w.vehicle(1).min_sep)


def takeoff_crossing(avoidance="tuned"):
    """Aircraft 1 takes off from the runway northward (the fake flies ArduPlane's takeoff:
    simlink.fake.takeoff, calibrated against SITL) and climbs through 100 m about 290 m out;
    aircraft 2, en route at 100 m, crosses its climb-out 300 m north at the same time. Returns
    the world, when aircraft 1's takeoff completed, and the closest 3-D approach."""
    from simlink.fake.autopilot import Autopilot, Mode
    from simlink.fake.mission_server import Item
    from test_station import LAT0, LON0
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    north = geo.destination(LAT0, LON0, 0.0, 3000.0)
    a = Autopilot(1, (LAT0, LON0, 0.0), [], 0.0, heading=0.0, airframe="arduplane", preset="sitl")
    a.mission.load([Item.waypoint(0, LAT0, LON0, 584.0, frame=mavlink.MAV_FRAME_GLOBAL),
                    Item(1, rel, TAKEOFF, param1=15.0, x=int(LAT0 * 1e7), y=int(LON0 * 1e7), z=100.0),
                    Item.waypoint(2, float(north[0]), float(north[1]), 100.0)])
    assert a.set_mode(Mode.AUTO, 0.0) and a.current_seq == 1
    crossing = geo.destination(LAT0, LON0, 0.0, 300.0)
    start = geo.destination(float(crossing[0]), float(crossing[1]), 90.0, 22.0 * 13.5)
    west = geo.destination(float(crossing[0]), float(crossing[1]), 270.0, 3000.0)
    b = Autopilot(2, (float(start[0]), float(start[1]), 100.0), [(float(west[0]), float(west[1]), 100.0)], 0.0,
                  heading=270.0, airframe="arduplane", preset="sitl")
    w = World([a, b], ServiceConfig(connect=["sim"], download_missions=True, avoidance=avoidance))
    done, closest = [], []

    def watch(w):
        if a.current_seq == 2 and not done:
            done.append(w.now)
        closest.append(math.hypot(float(geo.distance(a.lat, a.lon, b.lat, b.lon)), a.alt_rel - b.alt_rel))
    w.run(45.0, each_tick=watch)
    return w, (done[0] if done else None), min(closest)


def test_a_takeoff_run_is_never_commanded_until_it_completes_and_the_crossing_traffic_gives_way():
    """Until aircraft 1's takeoff completes nothing is sent to it (it is an obstacle with right
    of way), nothing sent to it afterwards is below its floor, and aircraft 2 is steered clear
    of it; with no avoidance the two come within the conflict distance."""
    w, done, closest = takeoff_crossing()
    assert done is not None and 12.0 < done < 16.0, done             # the takeoff completed, as SITL's does
    to_a = [(t, m) for t, s, m in w.sent if s == 1 and m.get_type() in ("MISSION_ITEM_INT", "COMMAND_LONG",
                                                                        "MISSION_SET_CURRENT", "COMMAND_INT")]
    commands = [(t, m) for t, m in to_a if not (m.get_type() == "COMMAND_LONG" and m.command in (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE))]
    assert all(t >= done for t, _ in commands), [(t, m.get_type()) for t, m in commands if t < done]
    assert all(m.z >= 50.0 for _, m in w.sent_to(1, "MISSION_ITEM_INT"))
    assert w.sent_to(2, "MISSION_ITEM_INT")                         # the one en route gave way
    assert closest > 24.0, closest
    _, _, unaided = takeoff_crossing("none")
    assert unaided < 24.0, unaided


def test_the_converging_launch_in_the_fake_world_keeps_the_services_promises():
    """tests/launch_fake.py's launch (sitl_launch's course, homes, missions and fence) with 6
    aircraft for 60 s under the service: nobody commanded before its takeoff completes, no target
    below 50 m, no aircraft breaching its fence while the service holds it. (With the phase rule
    broken, every flying aircraft commanded, the takeoffs are taken and the test fails.)"""
    import launch_fake
    from shared_data import au2011_or_skip
    au2011_or_skip()
    r = launch_fake.run(planes=6, seconds=60.0)
    assert r["interventions"] > 0
    for a in r["aircraft"]:
        assert a["takeoff_complete_s"] is not None and 12.0 < a["takeoff_complete_s"] < 16.0, a
        assert a["commands_before_takeoff_complete"] == [], a
        assert a["lowest_target_alt_m"] is None or a["lowest_target_alt_m"] >= 50.0, a
        assert "GUIDED" not in a["breached_in"], a
