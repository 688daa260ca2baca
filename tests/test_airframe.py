"""The fake autopilot's airframes: the ArduPlane model (L1 guidance, rolling airframe) against
the rules of the ArduPilot functions it follows, and its parameters on the MAVLink protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.avoid.params import PAPER
from simlink.fake import airframe
from simlink.fake.airframe import ARDUPLANE_PRESETS, ArduPlane, Circle, Easystar, Leg
from simlink.fake.autopilot import PX4, STEP_MS, Autopilot, Mode

DT = STEP_MS / 1000.0
LAT0, LON0 = -35.36, 149.16
G = airframe.GRAVITY_MSS


def fly(model, lat, lon, heading, nav, seconds):
    """Step the model alone; returns arrays t, lat, lon, heading, roll."""
    rows = []
    for k in range(int(round(seconds / DT))):
        lat, lon, heading, _ = model.step(lat, lon, heading, nav, DT, geo.WGS84)
        rows.append(((k + 1) * DT, lat, lon, heading, model.roll))
    return [np.array(c) for c in zip(*rows)]


def point(bearing, dist, lat=LAT0, lon=LON0):
    a, b = geo.destination(lat, lon, bearing, dist)
    return float(a), float(b)


def gcs(msg):
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def param_set(name, value):
    return gcs(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))


# --- parameters -----------------------------------------------------------------------------

def test_presets_are_arduplane_defaults_and_sitl_plane_parm():
    stock, sitl = ARDUPLANE_PRESETS["stock"], ARDUPLANE_PRESETS["sitl"]
    # ArduPlane/config.h, Parameters.cpp; AP_L1_Control PERIOD 17, DAMPING 0.75; AP_RollController
    assert stock == dict(AIRSPEED_CRUISE=12, ROLL_LIMIT_DEG=45, WP_LOITER_RAD=60, NAVL1_PERIOD=17, NAVL1_DAMPING=0.75,
                         WP_RADIUS=90, RLL2SRV_TCONST=0.5, RLL2SRV_RMAX=0, SIM_TURN_EFF=1,
                         # AP_TECS.cpp CLMB_MAX 5, SINK_MAX 5, HDEM_TCONST 3, TIME_CONST 5; ALT_SLOPE_MIN 15
                         TECS_CLMB_MAX=5, TECS_SINK_MAX=5, TECS_HDEM_TCONST=3, TECS_TIME_CONST=5, ALT_SLOPE_MIN=15,
                         RTL_RADIUS=0)                  # Parameters.cpp GSCALAR(rtl_radius, "RTL_RADIUS", 0)
    # Tools/autotest/models/plane.parm
    assert sitl == dict(stock, AIRSPEED_CRUISE=22, ROLL_LIMIT_DEG=65, WP_LOITER_RAD=80, NAVL1_PERIOD=15,
                        WP_RADIUS=50, RLL2SRV_TCONST=0.25, RLL2SRV_RMAX=90,
                        SIM_TURN_EFF=0.74)              # SITL's airframe, tests/test_calibration.py
    assert ARDUPLANE_PRESETS["easystar"]["AIRSPEED_CRUISE"] == 12
    assert ArduPlane(PAPER).params == sitl                       # the default preset
    with pytest.raises(KeyError):
        ArduPlane(PAPER, {"NOT_A_PARAM": 1})


def test_every_arduplane_parameter_is_on_the_protocol_and_flies_at_once():
    ap = Autopilot(1, (LAT0, LON0, 100.0), [], 0.0, airframe="arduplane", preset="stock", mode=Mode.LOITER)
    names = [m.param_id for m in ap.handle(gcs(mavlink.MAVLink_param_request_list_message(1, 1)), 0.0)
             if m.get_type() == "PARAM_VALUE"]
    # the airframe's, then the fence's (simlink.fake.fence: ArduPlane's FENCE_* group)
    assert names == list(ARDUPLANE_PRESETS["stock"]) + ["FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_MARGIN",
                                                        "ADSB_ICAO_ID"]
    ap.handle(gcs(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000,
                                                       0, 0, 0, 0, 0)), 0.0)
    echo = [m for m in ap.handle(param_set("AIRSPEED_CRUISE", 15.0), 1.0) if m.get_type() == "PARAM_VALUE"]
    assert echo[0].param_value == 15.0
    gpi = [m for m in ap.tick(1.2) if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert math.hypot(gpi.vx, gpi.vy) == pytest.approx(1500, abs=1)
    ap.handle(param_set("ROLL_LIMIT_DEG", 20.0), 1.2)
    ap.handle(param_set("WP_LOITER_RAD", 40.0), 1.2)        # 15 m/s on 40 m needs 30 deg: capped at 20
    rolls = []
    for k in range(1, 400):
        ap.tick(1.2 + 0.1 * k)
        rolls.append(ap.flight.roll)
    assert max(abs(r) for r in rolls) == pytest.approx(20.0, abs=0.01)


def test_px4_names_the_same_parameters_its_own_way():
    ap = Autopilot(1, (LAT0, LON0, 100.0), [], 0.0, personality=PX4, airframe="arduplane")
    assert list(ap.params)[:4] == ["FW_AIRSPD_TRIM", "FW_R_LIM", "NAV_LOITER_RAD", "NPFG_PERIOD"]
    ap.handle(param_set("FW_AIRSPD_TRIM", 17.0), 0.0)
    assert ap.flight.speed == 17.0


def test_easystar_keeps_its_three_names_and_its_kinematics():
    # no NAVL1_PERIOD: it has no L1 controller and turns at once (a service sizing by the
    # period must add no response time for it)
    ap = Autopilot(1, (LAT0, LON0, 100.0), [], 0.0)
    assert [n for n in ap.params if not n.startswith(("FENCE_", "ADSB_"))] == ["AIRSPEED_CRUISE", "ROLL_LIMIT_DEG",
                                                                               "WP_LOITER_RAD"]
    assert ap.params["AIRSPEED_CRUISE"] == PAPER.d_onesec
    e = Easystar(PAPER)
    lat, lon, hdg, dist = e.step(LAT0, LON0, 0.0, Leg((LAT0, LON0), point(90.0, 1000.0)), 1.0, geo.WGS84)
    ref = airframe.step(LAT0, LON0, 0.0, 90.0, 1.0, PAPER, geo.WGS84)
    assert (lat, lon, hdg, dist) == pytest.approx(tuple(float(v) for v in ref))
    assert hdg == pytest.approx(PAPER.dtheta_max)            # turns at once, at 22.5 deg/s


# --- the rolling airframe ------------------------------------------------------------------------

def test_roll_lags_the_demand_by_rll2srv_tconst():
    # stock: TCONST 0.5, no rate limit; a 30 deg limit under the L1's 34 deg demand (12 m/s, Nu 90)
    m = ArduPlane(PAPER, {"ROLL_LIMIT_DEG": 30.0}, preset="stock")
    t, _, _, hdg, roll = fly(m, LAT0, LON0, 0.0, Circle(*point(90.0, 300.0)), 0.5)
    assert m.nav_roll == pytest.approx(30.0)                  # the demand is at the limit throughout
    assert roll[-1] == pytest.approx(30.0 * (1 - math.exp(-1.0)), rel=1e-6)   # one time constant: 63 %
    assert hdg[0] < 0.5                                       # no instant turn
    m.params["RLL2SRV_TCONST"] = 0.25
    m.roll = 0.0
    fly(m, LAT0, LON0, 0.0, Circle(*point(90.0, 300.0)), 0.25)
    assert m.roll == pytest.approx(30.0 * (1 - math.exp(-1.0)), rel=1e-6)


def test_roll_rate_is_limited_by_rll2srv_rmax():
    m = ArduPlane(PAPER, preset="sitl")                       # TCONST 0.25, RMAX 90 deg/s, limit 65
    _, _, _, _, roll = fly(m, LAT0, LON0, 0.0, Circle(*point(90.0, 400.0)), 2.0)
    rate = np.abs(np.diff(np.concatenate([[0.0], roll]))) / DT
    assert rate.max() == pytest.approx(90.0)
    m = ArduPlane(PAPER, {"RLL2SRV_RMAX": 0.0}, preset="sitl")
    _, _, _, _, roll = fly(m, LAT0, LON0, 0.0, Circle(*point(90.0, 400.0)), 2.0)
    assert np.abs(np.diff(np.concatenate([[0.0], roll]))).max() / DT > 150.0


def test_heading_rate_is_g_tan_roll_over_v_and_the_loiter_is_wp_loiter_rad():
    m = ArduPlane(PAPER, preset="sitl")
    centre = point(90.0, 300.0)
    t, lat, lon, hdg, roll = fly(m, LAT0, LON0, 0.0, Circle(*centre), 90.0)
    rate = geo.wrap180(np.diff(hdg)) / DT
    mid_roll = 0.5 * (roll[1:] + roll[:-1])
    k = m.params["SIM_TURN_EFF"]
    assert rate == pytest.approx(k * np.degrees(G * np.tan(np.radians(mid_roll)) / 22.0), abs=1e-6)
    # the circle's PD term makes up for the airframe turning at k of the bank's rate: it settles
    # e metres outside WP_LOITER_RAD, where e Kx = (1/k - 1) v^2 / (80 + e) (update_loiter)
    kx = (2 * math.pi / 15.0) ** 2
    e = 0.0
    for _ in range(50):
        e = (1 / k - 1) * 22.0 ** 2 / (80.0 + e) / kx
    r = geo.distance(lat[-200:], lon[-200:], *centre)
    assert e > 5.0 and np.all(np.abs(r - 80.0 - e) < 0.5)
    assert rate[-1] > 0 and roll[-1] == pytest.approx(math.degrees(math.atan(22.0 ** 2 / (80.0 + e) / G / k)), abs=0.5)
    m = ArduPlane(PAPER, {"SIM_TURN_EFF": 1.0}, preset="sitl")        # coordinated: on the circle
    _, lat, lon, _, roll = fly(m, LAT0, LON0, 0.0, Circle(*centre), 90.0)
    assert np.all(np.abs(geo.distance(lat[-200:], lon[-200:], *centre) - 80.0) < 0.5)
    assert roll[-1] == pytest.approx(math.degrees(math.atan(22.0 ** 2 / 80.0 / G)), abs=0.5)
    m = ArduPlane(PAPER, {"WP_LOITER_RAD": -80.0}, preset="sitl")   # negative: counter-clockwise
    _, _, _, hdg, _ = fly(m, LAT0, LON0, 0.0, Circle(*centre), 90.0)
    assert geo.wrap180(hdg[-1] - hdg[-2]) < 0


def crosstrack(lat, lon, leg):
    """Metres left (+) of the leg prev -> next."""
    az = geo.bearing(*leg.prev, *leg.next)
    d = geo.distance(*leg.prev, lat, lon)
    b = geo.bearing(*leg.prev, lat, lon)
    return -d * np.sin(np.radians(b - az))


def test_l1_converges_onto_the_leg_in_about_its_period():
    leg = Leg((LAT0, LON0), point(90.0, 20_000.0), crosstrack=True)
    start = point(0.0, 100.0)                                 # 100 m left of an eastbound leg, flying east

    def settle(period):
        m = ArduPlane(PAPER, {"NAVL1_PERIOD": period}, preset="sitl")
        t, lat, lon, hdg, _ = fly(m, *start, 90.0, leg, 120.0)
        xt = crosstrack(lat, lon, leg)
        return t[np.flatnonzero(np.abs(xt) > 5.0)[-1]], xt

    t15, xt = settle(15.0)
    assert abs(xt[-1]) < 0.5 and xt.min() > -10.0             # on the leg, hardly overshooting (damping 0.75)
    t25, _ = settle(25.0)
    assert 5.0 < t15 < t25                                   # a longer period converges more slowly


def test_capture_angle_is_limited_to_45_degrees():
    leg = Leg((LAT0, LON0), point(90.0, 20_000.0), crosstrack=True)
    m = ArduPlane(PAPER, preset="sitl")
    _, lat, lon, hdg, _ = fly(m, *point(0.0, 2000.0), 90.0, leg, 30.0)
    assert hdg[-1] == pytest.approx(135.0, abs=0.5)          # sine_Nu1 clipped at 0.7071


def test_prevent_indecision_keeps_the_last_turn_decision():
    # AP_L1_Control::_prevent_indecision: a point just left of straight behind, but the last
    # decision (_last_Nu) was a right turn: it keeps turning right, where a fresh one turns left
    behind_left = Circle(*point(180.5, 330.0))
    fresh = ArduPlane(PAPER, preset="sitl")
    fresh.step(LAT0, LON0, 0.0, behind_left, DT, geo.WGS84)
    assert fresh.lat_acc < 0                                  # left
    decided = ArduPlane(PAPER, preset="sitl")
    decided._last_nu = 3.0                                    # > 0.9 pi: was turning right
    decided.step(LAT0, LON0, 0.0, behind_left, DT, geo.WGS84)
    assert decided.lat_acc > 0
    decided = ArduPlane(PAPER, preset="sitl")
    decided._last_nu = 2.0                                    # not pointing away: decide afresh
    decided.step(LAT0, LON0, 0.0, behind_left, DT, geo.WGS84)
    assert decided.lat_acc < 0


def test_verify_nav_wp_reached_within_turn_distance_or_past_the_finish_line():
    m = ArduPlane(PAPER, preset="sitl")                       # WP_RADIUS 50
    m.l1_dist = 0.3183099 * 0.75 * 15 * 22                    # 78.8 m: WP_RADIUS is the smaller
    wp = point(90.0, 1000.0)
    right = Leg((LAT0, LON0), wp, True, next_turn_angle=90.0)
    half = Leg((LAT0, LON0), wp, True, next_turn_angle=45.0)
    straight = Leg((LAT0, LON0), wp, True, next_turn_angle=0.0)
    at = lambda d: point(90.0, 1000.0 - d)                    # noqa: E731  d metres short of it
    assert m.reached(*at(49.0), right, geo.WGS84) and not m.reached(*at(51.0), right, geo.WGS84)
    assert m.reached(*at(24.0), half, geo.WGS84) and not m.reached(*at(26.0), half, geo.WGS84)
    assert not m.reached(*at(1.0), straight, geo.WGS84) and m.reached(*at(-0.5), straight, geo.WGS84)
    abeam = point(0.0, 200.0, *point(90.0, 1000.5))           # 200 m off, just past the line
    assert m.reached(*abeam, straight, geo.WGS84)


def test_an_arduplane_mission_flies_its_legs_and_reports_each_waypoint():
    wps = [(*point(0.0, 600.0), 100.0), (*point(45.0, 900.0), 100.0), (*point(90.0, 600.0), 100.0)]
    ap = Autopilot(1, (LAT0, LON0, 100.0), wps, 0.0, airframe="arduplane", rate_hz=1)
    reached, t = [], 0.0
    while t < 200.0 and not ap.mission_complete:
        t += 0.5
        reached += [m.seq for m in ap.tick(t) if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 2, 3] and ap.mode is Mode.RTL
    assert ap._leg_start[2] is True                           # legs after the first cross-track


def test_a_guided_turn_takes_seconds_not_one_step():
    """The reason for the model: a 90 degree turn onto a point 15 s ahead."""
    target = point(90.0, 22.0 * 15.0)
    easy = Autopilot(1, (LAT0, LON0, 100.0), [], 0.0, mode=Mode.GUIDED)
    ardu = Autopilot(1, (LAT0, LON0, 100.0), [], 0.0, mode=Mode.GUIDED, airframe="arduplane")
    for ap in (easy, ardu):
        ap._guide_to(*target)
        ap.tick(0.25)
    assert easy.heading == pytest.approx(22.5 / 4, abs=0.01)  # at once
    assert ardu.heading < 1.5 and 20.0 < ardu.flight.roll < 25.0   # still rolling in at 90 deg/s
