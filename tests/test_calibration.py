"""The fake ArduPlane against real ArduPlane SITL: each recording of tests/data/sitl/ replayed
through ``simlink.fake.autopilot.Autopilot(airframe="arduplane")``, its track held to SITL's.

Each recording (tests/data/sitl/README.md) is one command sent to ArduPlane 4.7 SITL in level
cruise: GUIDED and a guided MISSION_ITEM_INT to a point 15 s of flight away at 90 or 180 deg
right of the ground track, or, in AUTO, MISSION_SET_CURRENT to a waypoint 15 s away at 90 deg
right of the leg (with one 3 km beyond it). The replay puts the fake where SITL was at t = 0
(position and ground course interpolated from its 10 Hz GLOBAL_POSITION_INT, wings level as
SITL's ATTITUDE shows), with SITL's turn parameters as read back into the sidecar, sends it the
same MAVLink command at t = 0, and flies it at 10 Hz. Its track must stay within
``TOLERANCE_M`` of SITL's, sample by sample on SITL's clock, over the first ``WINDOW_S``.

The speed: the model flies a constant airspeed with no wind, so AIRSPEED_CRUISE is set to
SITL's ground speed at t = 0 (5-6 % above its AIRSPEED_CRUISE: that is an equivalent airspeed at
684 m AMSL, and SITL's plane speeds up a little in the turn). RLL2SRV_RMAX is not in the
sidecars: it is plane.parm's (90), the ``sitl`` preset's. So is SIM_TURN_EFF, the one thing
tuned here: SITL's airframe turns at about 0.74 of g tan(roll) / v for the roll it reports
(simlink.fake.airframe.ARDUPLANE_PRESETS); with 1 (a coordinated turn) the worst deviations are
9.8-64 m (18.7 m on guided_90_22, 64 m on guided_180_22). ArduPlane's own parameters are SITL's as read back.

With the target straight behind, which way the aircraft turns is L1's memory of its last
decision (AP_L1_Control::_last_Nu), which the recording does not hold: the replay takes the
direction from SITL's first roll, and holds the rest of the turn to SITL's.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from simlink.fake.autopilot import Autopilot, Mode

DATA = Path(__file__).resolve().parent / "data" / "sitl"
NAMES = ["guided_90_22", "guided_180_22", "leg_90_22", "guided_90_12", "guided_180_12", "leg_90_12"]
TOLERANCE_M = 15.0
WINDOW_S = 20.0
# the model's parameters a sidecar carries (read back from SITL), the rest the sitl preset's
READ_BACK = ("ROLL_LIMIT_DEG", "WP_LOITER_RAD", "NAVL1_PERIOD", "NAVL1_DAMPING", "WP_RADIUS", "RLL2SRV_TCONST")


def load(name):
    csv_path, json_path = DATA / f"{name}.csv", DATA / f"{name}.json"
    if not csv_path.exists() or not json_path.exists():
        pytest.skip(f"no SITL recording {name} in {DATA} (recorded by tests/data/sitl/record.py on the wt-sitl branch)")
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    rec = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    return rec, json.loads(json_path.read_text())


def gcs(msg):
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def state_at_zero(rec):
    """SITL's position, ground course and roll at t = 0, interpolated between its fixes."""
    t = rec["t_s"]
    k = int(np.searchsorted(t, 0.0))
    a, b = k - 1, k
    w = (0.0 - t[a]) / (t[b] - t[a])
    lat = rec["lat"][a] + w * (rec["lat"][b] - rec["lat"][a])
    lon = rec["lon"][a] + w * (rec["lon"][b] - rec["lon"][a])
    course = (rec["course_deg"][a] + w * float(geo.wrap180(rec["course_deg"][b] - rec["course_deg"][a]))) % 360.0
    roll = rec["roll_deg"][a] + w * (rec["roll_deg"][b] - rec["roll_deg"][a])
    speed = rec["ground_speed_mps"][a] + w * (rec["ground_speed_mps"][b] - rec["ground_speed_mps"][a])
    return float(lat), float(lon), float(course), float(roll), float(speed)


def replay(name, overrides=None):
    """SITL's sample times in [0, WINDOW_S], the fake's positions then and SITL's, the fake's
    flight events (MISSION_ITEM_REACHED ...) and the sidecar."""
    rec, side = load(name)
    lat0, lon0, course0, roll0, speed0 = state_at_zero(rec)
    read = side["params_read_back"]
    params = {n: float(read[n]["value"]) for n in READ_BACK if read.get(n)}
    params["AIRSPEED_CRUISE"] = speed0
    params.update(overrides or {})
    alt = float(side["target"]["rel_alt_m"])
    target = (float(side["target"]["lat"]), float(side["target"]["lon"]))
    if side["kind"] == "guided":
        # AUTO on a leg straight ahead (the racetrack), then at t = 0 GUIDED and the guided item
        ahead = tuple(float(v) for v in geo.destination(lat0, lon0, course0, 2000.0))
        waypoints = [(*ahead, alt)]
    else:
        # AUTO on the leg; items 2 and 3 the target and the waypoint 3 km beyond it (SITL's 5, 6)
        leg = float(side["leg_bearing_deg"])
        ahead = tuple(float(v) for v in geo.destination(lat0, lon0, leg, 2000.0))
        beyond = tuple(float(v) for v in geo.destination(*target, leg + float(side["angle_deg_right_of_track"]), 3000.0))
        waypoints = [(*ahead, alt), (*target, alt), (*beyond, alt)]
    ap = Autopilot(1, (lat0, lon0, alt), waypoints, 0.0, heading=course0, mode=Mode.AUTO, rate_hz=10.0,
                   airframe="arduplane", preset="sitl", airframe_params=params)
    ap.flight.roll = roll0
    if abs(float(side["angle_deg_right_of_track"])) == 180.0:
        # straight behind: the turn's direction is L1's memory, AP_L1_Control::_last_Nu (kept by
        # _prevent_indecision while Nu is within 0.9 pi of +-pi), set by noise in SITL before
        # t = 0 and not in the recording; taken from the way SITL's roll first went
        first = rec["roll_deg"][(rec["t_s"] > 0.0) & (np.abs(rec["roll_deg"]) > 5.0)][0]
        ap.flight._last_nu = math.copysign(0.95 * math.pi, first)
    ap.tick(0.0)
    if side["kind"] == "guided":
        ap.handle(gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15,
                                                           0, 0, 0, 0, 0)), 0.0)
        ap.handle(gcs(mavlink.MAVLink_mission_item_int_message(
            1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 2, 1, 0, 0, 0, 0,
            int(round(target[0] * 1e7)), int(round(target[1] * 1e7)), alt)), 0.0)
        assert ap.mode is Mode.GUIDED and ap.target is not None
    else:
        ap.handle(gcs(mavlink.MAVLink_mission_set_current_message(1, 1, 2)), 0.0)
        assert ap.current_seq == 2
    times = rec["t_s"][(rec["t_s"] >= 0.0) & (rec["t_s"] <= WINDOW_S)]
    fake, events = [], []
    for t in times:
        events += ap.advance(float(t))
        fake.append((ap.lat, ap.lon))
    fake = np.array(fake)
    keep = (rec["t_s"] >= 0.0) & (rec["t_s"] <= WINDOW_S)
    sitl = np.column_stack([rec["lat"][keep], rec["lon"][keep]])
    return times, fake, sitl, events, side


@pytest.mark.parametrize("name", NAMES)
def test_the_fake_flies_within_15_m_of_sitl(name):
    times, fake, sitl, events, side = replay(name)
    dev = geo.distance(fake[:, 0], fake[:, 1], sitl[:, 0], sitl[:, 1])
    k = int(np.argmax(dev))
    print(f"{name}: worst deviation {dev[k]:.1f} m at t = {times[k]:.1f} s (mean {dev.mean():.1f} m)")
    assert times[-1] >= WINDOW_S - 0.2 and len(times) >= 10 * WINDOW_S - 2
    assert dev[k] <= TOLERANCE_M, f"{name}: {dev[k]:.1f} m from SITL at t = {times[k]:.1f} s"
    if side["kind"] == "leg":
        # SITL: "Passed waypoint #5", then MISSION_CURRENT 6 (the waypoint beyond); the fake's 2, 3
        assert any("Passed waypoint #5" in r.get("text", "") for r in side["replies"])
        reached = [m.seq for m in events if m.get_type() == "MISSION_ITEM_REACHED"]
        assert reached == [2]


def test_the_kinematic_easystar_would_not_pass():
    """The test can fail: the paper's Easystar, on the same replays, strays beyond the tolerance."""
    rec, side = load("guided_90_22")
    lat0, lon0, course0, _, _ = state_at_zero(rec)
    target = (float(side["target"]["lat"]), float(side["target"]["lon"]))
    ap = Autopilot(1, (lat0, lon0, 100.0), [], 0.0, heading=course0, mode=Mode.GUIDED)
    ap._guide_to(*target)
    keep = (rec["t_s"] >= 0.0) & (rec["t_s"] <= WINDOW_S)
    dev = []
    for t, la, lo in zip(rec["t_s"][keep], rec["lat"][keep], rec["lon"][keep]):
        ap.advance(float(t))
        dev.append(float(geo.distance(ap.lat, ap.lon, la, lo)))
    assert max(dev) > TOLERANCE_M



# --- the height channel (issue 19) ------------------------------------------------------------
CLIMBS = ["guided_climb_22"]
ALT_TOLERANCE_M = 4.0
CLIMB_WINDOW_S = 30.0


def replay_climb(name, overrides=None):
    """SITL's sample times in [0, CLIMB_WINDOW_S], the fake's altitude and SITL's, and both
    tracks: the fake put where SITL was at t = 0, at SITL's altitude then, in AUTO on a leg
    straight ahead at that altitude, then (t = 0) GUIDED and the recording's guided item, straight
    ahead 60 s of flight away and 50 m higher. Its TECS parameters are SITL's as read back."""
    rec, side = load(name)
    lat0, lon0, course0, roll0, speed0 = state_at_zero(rec)
    read = side["params_read_back"]
    names = READ_BACK + ("TECS_CLMB_MAX", "TECS_SINK_MAX", "TECS_TIME_CONST", "TECS_HDEM_TCONST", "ALT_SLOPE_MIN")
    params = {n: float(read[n]["value"]) for n in names if read.get(n)}
    params["AIRSPEED_CRUISE"] = speed0
    params.update(overrides or {})
    t = rec["t_s"]
    alt0 = float(np.interp(0.0, t, rec["rel_alt_m"]))
    talt = float(side["target"]["rel_alt_m"])
    target = (float(side["target"]["lat"]), float(side["target"]["lon"]))
    ahead = tuple(float(v) for v in geo.destination(lat0, lon0, course0, 3000.0))
    ap = Autopilot(1, (lat0, lon0, alt0), [(*ahead, alt0)], 0.0, heading=course0, mode=Mode.AUTO, rate_hz=10.0,
                   airframe="arduplane", preset="sitl", airframe_params=params)
    ap.flight.roll = roll0
    ap.tick(0.0)
    ap.handle(gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)), 0.0)
    ap.handle(gcs(mavlink.MAVLink_mission_item_int_message(
        1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 2, 1, 0, 0, 0, 0,
        int(round(target[0] * 1e7)), int(round(target[1] * 1e7)), talt)), 0.0)
    assert ap.mode is Mode.GUIDED and ap.target.alt == pytest.approx(talt)
    keep = (t >= 0.0) & (t <= CLIMB_WINDOW_S)
    fake_alt, fake_pos, vz = [], [], []
    for tt in t[keep]:
        ap.advance(float(tt))
        fake_alt.append(ap.alt_rel)
        fake_pos.append((ap.lat, ap.lon))
        vz.append(ap.vz)
    return (t[keep], np.array(fake_alt), rec["rel_alt_m"][keep], np.array(fake_pos),
            np.column_stack([rec["lat"][keep], rec["lon"][keep]]), np.array(vz), talt)


@pytest.mark.parametrize("name", CLIMBS)
def test_the_fake_climbs_as_sitl_does(name):
    times, fake, sitl_alt, fpos, spos, vz, talt = replay_climb(name)
    dev = np.abs(fake - sitl_alt)
    k = int(np.argmax(dev))
    print(f"{name}: worst altitude deviation {dev[k]:.2f} m at t = {times[k]:.1f} s "
          f"(rms {np.sqrt(np.mean(dev ** 2)):.2f} m); SITL {sitl_alt[0]:.1f} -> {sitl_alt[-1]:.1f} m")
    assert times[-1] >= CLIMB_WINDOW_S - 0.2
    assert sitl_alt[-1] == pytest.approx(talt, abs=2.0)          # SITL got there: a climb, recorded
    assert dev[k] <= ALT_TOLERANCE_M, f"{name}: {dev[k]:.1f} m from SITL's altitude at t = {times[k]:.1f} s"
    assert vz.max() <= 5.0 + 1e-9                                 # never faster than TECS_CLMB_MAX
    hdev = geo.distance(fpos[:, 0], fpos[:, 1], spos[:, 0], spos[:, 1])
    assert hdev.max() <= TOLERANCE_M


def test_a_fake_climbing_without_the_tecs_limit_would_not_pass():
    """The test can fail: with TECS_CLMB_MAX at 20 m/s (an aircraft that all but jumps to the new
    altitude) the fake leaves SITL's altitude by more than the tolerance."""
    times, fake, sitl_alt, *_ = replay_climb("guided_climb_22", {"TECS_CLMB_MAX": 20.0})
    assert np.max(np.abs(fake - sitl_alt)) > ALT_TOLERANCE_M


# --- the takeoff: NAV_TAKEOFF from the runway (simlink.fake.takeoff) ------------------------------
TAKEOFF = "takeoff_22"
TAKEOFF_WINDOW_S = 20.0


def replay_takeoff(fitted: bool = True):
    """SITL's takeoff_22 replayed: the fake on the runway at SITL's home facing its runway
    heading, the same mission (home, NAV_TAKEOFF param1 15 deg to 100 m, a waypoint 2.5 km north),
    AUTO, armed at t = 0 by MAV_CMD_COMPONENT_ARM_DISARM. AIRSPEED_CRUISE is SITL's steady ground
    speed after the takeoff (t 25-40 s), as the turn replays above take its speed at t = 0.
    ``fitted`` False: the airframe without its takeoff fit, NAV_TAKEOFF flown as a waypoint.
    Returns SITL's sample times in [0, TAKEOFF_WINDOW_S], the fake's horizontal and vertical
    deviation from SITL at each, and the fake's flight events."""
    from simlink.fake.mission_server import Item
    rec, side = load(TAKEOFF)
    home = side["sitl"]["home"]
    lat0, lon0, runway = float(home["lat"]), float(home["lon"]), float(side["runway_heading_deg"])
    t = rec["t_s"]
    cruise = float(np.mean(rec["ground_speed_mps"][(t >= 25.0) & (t <= 40.0)]))
    north = tuple(float(v) for v in geo.destination(lat0, lon0, 0.0, 2500.0))
    ap = Autopilot(1, (lat0, lon0, 0.0), [], 0.0, heading=runway, mode=Mode.AUTO, rate_hz=10.0,
                   airframe="arduplane", preset="sitl", airframe_params={"AIRSPEED_CRUISE": cruise}, armed=False)
    if not fitted:
        ap.flight.takeoff = None
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    ap.mission.load([Item.waypoint(0, lat0, lon0, float(home["alt_amsl"]), frame=mavlink.MAV_FRAME_GLOBAL),
                     Item(1, rel, mavlink.MAV_CMD_NAV_TAKEOFF, param1=15.0, x=int(round(lat0 * 1e7)),
                          y=int(round(lon0 * 1e7)), z=100.0),
                     Item.waypoint(2, *north, 100.0)])
    assert ap.set_mode(Mode.AUTO, 0.0) and ap.current_seq == 1       # (no mission yet: it was in RTL)
    ap.tick(0.0)
    ack = ap.handle(gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                             0, 0, 0, 0, 0, 0)), 0.0)
    assert ap.armed, ack
    keep = (t >= 0.0) & (t <= TAKEOFF_WINDOW_S)
    events, fake = [], []
    for s in t[keep]:
        events += [(float(s), e) for e in ap.advance(float(s))]
        fake.append((ap.lat, ap.lon, ap.alt_rel))
    fake = np.array(fake)
    horizontal = geo.distance(fake[:, 0], fake[:, 1], rec["lat"][keep], rec["lon"][keep])
    vertical = np.abs(fake[:, 2] - rec["rel_alt_m"][keep])
    return t[keep], np.asarray(horizontal), vertical, events


def test_the_fake_takes_off_within_15_m_of_sitl():
    """Ground roll, rotation, climb on the runway heading and the level-off after "Takeoff
    complete": within 15 m of SITL in 3-D, sample by sample, for its first 20 s; the takeoff
    completes within a second of SITL's, and the mission goes on to the next item then."""
    times, horizontal, vertical, events = replay_takeoff()
    dev = np.hypot(horizontal, vertical)
    k = int(np.argmax(dev))
    print(f"takeoff: worst deviation {dev[k]:.1f} m at t = {times[k]:.1f} s (horizontal {horizontal.max():.1f}, "
          f"vertical {vertical.max():.1f})")
    assert times[-1] >= TAKEOFF_WINDOW_S - 0.2
    assert dev[k] <= TOLERANCE_M, f"{dev[k]:.1f} m from SITL at t = {times[k]:.1f} s"
    _, side = load(TAKEOFF)
    sitl_done = next(r["t_s"] for r in side["replies"] if "Takeoff complete" in (r.get("text") or ""))
    done = [t for t, e in events if e.get_type() == "STATUSTEXT" and e.text.startswith("Takeoff complete at ")]
    assert len(done) == 1 and abs(done[0] - sitl_done) <= 1.0, (done, sitl_done)
    assert [(t, e.seq) for t, e in events if e.get_type() == "MISSION_ITEM_REACHED"] == [(done[0], 1)]
    assert (done[0], 2) in [(t, e.seq) for t, e in events if e.get_type() == "MISSION_CURRENT"]


def test_a_fake_flying_the_takeoff_item_as_a_waypoint_would_not_pass():
    """The test can fail: without the takeoff (NAV_TAKEOFF flown as a waypoint at cruise speed
    from t = 0, as the fake did before) it leaves SITL's track by more than the tolerance."""
    _, horizontal, vertical, _ = replay_takeoff(fitted=False)
    assert np.max(np.hypot(horizontal, vertical)) > TOLERANCE_M


# -- the service's own turn model (Params.nav_turn_eff over the L1 law) against the same recordings
@pytest.mark.parametrize("name", ["guided_180_22", "guided_180_12"])
def test_the_services_turn_model_swings_out_in_a_reversal_as_far_as_sitl(name):
    # the swing across the original track a reversal needs room for near a fence: the model the
    # fence check and the coordinated rollouts fly must not promise a tighter turn than SITL
    # flies (at nav_turn_eff 1 it swung 31 to 35 % short)
    from turn_model import compare
    r = compare(name)
    assert 0.85 * r["swing_sitl_m"] <= r["swing_model_m"] <= 1.15 * r["swing_sitl_m"], r
