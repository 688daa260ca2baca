"""Flight models: the Easystar kinematics (constant speed, turn rate limited, array-at-a-time),
and, for the fake autopilot only, ArduPlane's L1 navigation over a rolling airframe (``ArduPlane``).

One model for the 1 Hz simulator (one step of 1 s, as the original simulator) and for the
MAVLink endpoint (sub-steps of 0.1 s or less, so that a 1 Hz planner sees continuous flight).
A step turns each aircraft toward its commanded bearing by at most ``dtheta_max * dt`` degrees,
snapping onto the commanded bearing when it is within reach, then flies ``d_onesec * dt``
metres along the new bearing on a great circle (pyproj Geod, on the caller's Earth).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pyproj import Geod

from groundstation.avoid import geo
from groundstation.avoid.params import Params

from simlink.fake.takeoff import ARDUPLANE_SITL_TAKEOFF


def turn_toward(heading, commanded, max_turn_deg):
    """New heading: the commanded one if within ``max_turn_deg``, else turned that far toward it."""
    delta = geo.wrap180(np.asarray(commanded, float) - np.asarray(heading, float))
    return np.mod(heading + np.clip(delta, -max_turn_deg, max_turn_deg), 360.0)


def step(lat, lon, heading, commanded, dt: float, p: Params, geod: Geod, speed=None):
    """Advance every aircraft by ``dt`` seconds. Returns (lat, lon, heading, distance flown)."""
    new_heading = turn_toward(heading, commanded, p.dtheta_max * dt)
    dist = (p.d_onesec if speed is None else np.asarray(speed, float)) * dt
    dist = np.broadcast_to(dist, np.shape(lat)).astype(float)
    lat2, lon2 = geo.destination(lat, lon, new_heading, dist, geod)
    return lat2, lon2, new_heading, dist


# ==========================================================================================
# Airframes for the fake autopilot: what it is told to fly (a leg or a circle) and how it flies
# ==========================================================================================
#
# The fake autopilot decides, per mode, *what* to fly, in ArduPlane's own terms: a waypoint leg
# (``Leg``: AP_L1_Control::update_waypoint(prev_WP_loc, next_WP_loc)) or a loiter circle
# (``Circle``: AP_L1_Control::update_loiter(center, radius, direction)), or ``None`` (wings level).
# An airframe decides *how*: ``Easystar`` is the paper's kinematic aircraft above (the original
# simulator's, unchanged), ``ArduPlane`` is ArduPlane's L1 navigation over a rolling airframe.
# Both carry their performance as a dict of parameters under ArduPlane's names.

GRAVITY_MSS = 9.80665                    # AP_Math definitions.h GRAVITY_MSS


@dataclasses.dataclass(frozen=True)
class Leg:
    """Fly to ``next`` (lat, lon) on the leg from ``prev``; ``crosstrack`` False: ArduPlane's
    auto_state.crosstrack is off (the first leg after a mode change or a jump), so it steers
    update_waypoint(current_loc, next) and only the finish line uses ``prev``."""
    prev: tuple
    next: tuple
    crosstrack: bool = True
    next_turn_angle: float = 90.0        # Plane::setup_turn_angle: deg to the leg after, 90 unknown


@dataclasses.dataclass(frozen=True)
class Circle:
    """Circle (lat, lon); ``radius`` None: the airframe's loiter radius; ``ccw`` None: its default."""
    lat: float
    lon: float
    radius: float | None = None
    ccw: bool | None = None


def _ne(geod, lat1, lon1, lat2, lon2):
    """Location::get_distance_NE: metres north, east from point 1 to point 2 (on ``geod``)."""
    az, _, d = geod.inv(lon1, lat1, lon2, lat2)
    a = math.radians(az)
    return d * math.cos(a), d * math.sin(a)


def _cross(a, b):                        # Vector2f operator%  (x north, y east)
    return a[0] * b[1] - a[1] * b[0]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def _norm(a):
    return math.hypot(a[0], a[1])


class Easystar:
    """The paper's kinematic Easystar (``step`` above): constant ``d_onesec``, heading changes of
    up to ``dtheta_max`` deg/s, a waypoint reached within ``d_thres``. Its parameters are its
    performance under ArduPlane's names, for the parameter protocol only: setting them does not
    change how it flies (the 1 Hz simulator's scores depend on it flying exactly so)."""

    name = "easystar"

    def __init__(self, p: Params, params: dict | None = None, preset: str | None = None):
        if preset is not None:
            raise KeyError("the easystar airframe has no presets (its performance is the paper's)")
        self.p = p
        v, omega = p.d_onesec, math.radians(p.dtheta_max)
        # it cruises at d_onesec; turning at dtheta_max at that speed is the bank
        # tan(phi) = v*omega/g; it loiters at r_turn. It has no L1 controller and no roll lag (it
        # turns at once), so it claims no NAVL1_PERIOD or RLL2SRV_TCONST: asked for them, it
        # answers PARAM_ERROR, and a service sizing its avoidance by them adds no response time
        self.params = dict(AIRSPEED_CRUISE=v, ROLL_LIMIT_DEG=math.degrees(math.atan(v * omega / GRAVITY_MSS)),
                           WP_LOITER_RAD=p.r_turn)
        for name, value in (params or {}).items():
            if name not in self.params:
                raise KeyError(f"{name}: not a parameter of the easystar airframe ({', '.join(self.params)})")
            self.params[name] = float(value)
        self.turn_rate = 0.0             # deg/s over the last step
        self.takeoff = None              # no takeoff model: the 1 Hz world's aircraft start in the air

    @property
    def speed(self) -> float:
        return self.p.d_onesec

    @property
    def roll_deg(self) -> float:         # coordinated turn at the last step's rate
        return math.degrees(math.atan(self.p.d_onesec * math.radians(self.turn_rate) / GRAVITY_MSS))

    def resolve(self, radius, ccw):
        r = self.p.r_turn if radius is None else max(float(radius), self.p.r_turn)
        return r, bool(ccw)

    def commanded_heading(self, lat, lon, heading, nav, geod) -> float:
        if nav is None:
            return heading
        if isinstance(nav, Leg):
            az, _, _ = geod.inv(lon, lat, nav.next[1], nav.next[0])
            return az % 360.0
        return self._loiter_heading(lat, lon, nav, geod)

    def _loiter_heading(self, lat, lon, c: Circle, geod) -> float:
        """Fly to the point and circle it at its radius, in the manner of ArduPlane's L1 loiter.

        AP_L1_Control::update_loiter has two phases: capture, which steers at the centre (its
        Nu is the angle between the ground track and the line to the centre), and circle
        tracking once the aircraft is near the circle. Here: straight at the centre beyond two
        radii, then blending linearly onto the tangent, so the aircraft settles on the circle
        at the largest turn rate the airframe allows (r_turn is exactly the radius of a
        22.5 deg/s turn). A target far ahead is therefore flown straight at, as on the real
        autopilot; one within a turn radius or two is circled.
        """
        radius, ccw = self.resolve(c.radius, c.ccw)
        inward, _, d = geod.inv(lon, lat, c.lon, c.lat)   # azimuth, here, toward the centre
        outward = (inward + 180.0) % 360.0
        correction = 90.0 * min(max((d - radius) / radius, -1.0), 1.0)
        if ccw:
            return (outward - 90.0 - correction) % 360.0
        return (outward + 90.0 + correction) % 360.0

    def climb(self, alt: float, target_alt: float, dt: float) -> tuple[float, float]:
        """The paper's Easystar flies level at its altitude (the 1 Hz world is flat): (alt, 0)."""
        return alt, 0.0

    def step(self, lat, lon, heading, nav, dt, geod):
        commanded = self.commanded_heading(lat, lon, heading, nav, geod)
        lat2, lon2, hdg, dist = step(lat, lon, heading, commanded, dt, self.p, geod)
        new_heading = float(hdg)
        self.turn_rate = float(geo.wrap180(new_heading - heading)) / dt
        return float(lat2), float(lon2), new_heading, float(dist)

    def reached(self, lat, lon, leg: Leg, geod) -> bool:
        _, _, d = geod.inv(lon, lat, leg.next[1], leg.next[0])
        return d < self.p.d_thres


# ArduPlane's parameters the model flies by, in the order the parameter protocol lists them.
# ``stock``: ArduPlane 4.7's defaults: ArduPlane/config.h AIRSPEED_CRUISE 12, ROLL_LIMIT_DEG 45,
# WP_RADIUS_DEFAULT 90, LOITER_RADIUS_DEFAULT 60 (Parameters.cpp WP_RADIUS, WP_LOITER_RAD);
# AP_L1_Control PERIOD 17, DAMPING 0.75; AP_RollController 2SRV_TCONST 0.5, 2SRV_RMAX 0 (no limit)
# (RLL2SRV_TCONST, RLL2SRV_RMAX).
# ``sitl``: what Tools/autotest/models/plane.parm sets over those (it sets WP_RADIUS 50,
# RLL2SRV_TCONST 0.25 and RLL2SRV_RMAX 90 too).
# ``easystar``: our choice for a small 12 m/s trainer like the paper's Easystar: stock ArduPlane
# with the paper's loiter radius (r_turn, 28.5 m: its 22.5 deg/s turn) and its waypoint
# radius (d_thres, 12 m).
# Vertical (issue 19), AP_TECS.cpp's defaults, which plane.parm leaves alone: TECS_CLMB_MAX 5,
# TECS_SINK_MAX 5 m/s (the height demand's rate limits), TECS_HDEM_TCONST 3 s (its first-order
# lag), TECS_TIME_CONST 5 s (the energy loop's); ArduPlane/Parameters.cpp ALT_SLOPE_MIN 15 m (a
# smaller height change is flown at once, a larger one as a slope over the leg); RTL_RADIUS 0
# (GSCALAR(rtl_radius, "RTL_RADIUS", 0): RTL circles at WP_LOITER_RAD).
# SIM_TURN_EFF is not ArduPlane's but the simulated airframe's (as SITL's SIM_* are): the turn
# rate it achieves as a fraction of a coordinated level turn's g tan(roll) / v. 1 is an ideal
# coordinated airframe; SITL's plane model turns at about 0.74 of it for the roll its ATTITUDE
# shows (fitted to tests/data/sitl: course rate against g tan(roll) / v gives 0.72-0.86, the
# steady circles 0.73-0.79; 0.74 holds every recording closest, tests/test_calibration.py).
ARDUPLANE_PRESETS = {
    "stock": dict(AIRSPEED_CRUISE=12.0, ROLL_LIMIT_DEG=45.0, WP_LOITER_RAD=60.0, NAVL1_PERIOD=17.0,
                  NAVL1_DAMPING=0.75, WP_RADIUS=90.0, RLL2SRV_TCONST=0.5, RLL2SRV_RMAX=0.0, SIM_TURN_EFF=1.0,
                  TECS_CLMB_MAX=5.0, TECS_SINK_MAX=5.0, TECS_HDEM_TCONST=3.0, TECS_TIME_CONST=5.0, ALT_SLOPE_MIN=15.0,
                  RTL_RADIUS=0.0,),
    "sitl": dict(AIRSPEED_CRUISE=22.0, ROLL_LIMIT_DEG=65.0, WP_LOITER_RAD=80.0, NAVL1_PERIOD=15.0,
                 NAVL1_DAMPING=0.75, WP_RADIUS=50.0, RLL2SRV_TCONST=0.25, RLL2SRV_RMAX=90.0, SIM_TURN_EFF=0.74,
                 TECS_CLMB_MAX=5.0, TECS_SINK_MAX=5.0, TECS_HDEM_TCONST=3.0, TECS_TIME_CONST=5.0, ALT_SLOPE_MIN=15.0,
                 RTL_RADIUS=0.0,),
    "easystar": dict(AIRSPEED_CRUISE=12.0, ROLL_LIMIT_DEG=45.0, WP_LOITER_RAD=28.5, NAVL1_PERIOD=17.0,
                     NAVL1_DAMPING=0.75, WP_RADIUS=12.0, RLL2SRV_TCONST=0.5, RLL2SRV_RMAX=0.0,
                     SIM_TURN_EFF=1.0, TECS_CLMB_MAX=5.0, TECS_SINK_MAX=5.0, TECS_HDEM_TCONST=3.0, TECS_TIME_CONST=5.0,
                     ALT_SLOPE_MIN=15.0, RTL_RADIUS=0.0,),
}
ARDUPLANE_PARAM_NAMES = tuple(ARDUPLANE_PRESETS["stock"])
# preset -> its takeoff (fitted to a SITL recording of that preset's aircraft)
TAKEOFF_FITS = {"sitl": ARDUPLANE_SITL_TAKEOFF}


class ArduPlane:
    """ArduPlane's lateral navigation over a rolling, constant-airspeed, level airframe (no wind).

    Each step: the L1 controller's lateral acceleration demand for the leg or circle
    (AP_L1_Control::update_waypoint / update_loiter), the bank it asks for
    (AP_L1_Control::nav_roll_cd, clipped at ROLL_LIMIT_DEG by Plane::calc_nav_roll), the roll
    following it as AP_RollController::_get_rate_out asks (rate = error / RLL2SRV_TCONST, limited to
    RLL2SRV_RMAX when non-zero, an ideal rate loop below it), and the heading rate of a level
    turn at that bank, psi_dot = SIM_TURN_EFF * g tan(roll) / v (1: coordinated), at AIRSPEED_CRUISE.
    Left out: NAVL1_XTRACK_I (the integrator that trims a steady crosstrack offset: there is no
    trim error here to trim), NAVL1_LIM_BANK and EAS2TAS (loiter radius scaling: sea level),
    wind, pitch and airspeed changes in turns; guidance runs every sub-step (ArduPlane's
    navigate() runs at 10 Hz, its attitude loop faster).
    """

    name = "arduplane"

    def __init__(self, p: Params, params: dict | None = None, preset: str | None = None):
        preset = "sitl" if preset is None else preset
        if preset not in ARDUPLANE_PRESETS:
            raise KeyError(f"preset {preset!r}: choose {', '.join(ARDUPLANE_PRESETS)}")
        self.p = p
        self.params = dict(ARDUPLANE_PRESETS[preset])
        for name, value in (params or {}).items():
            if name not in self.params:
                raise KeyError(f"{name}: not a parameter of the arduplane airframe ({', '.join(self.params)})")
            self.params[name] = float(value)
        self.roll = 0.0                  # deg, right wing down positive
        self.turn_rate = 0.0             # deg/s over the last step
        self.nav_roll = 0.0              # deg, the last demand
        self.lat_acc = 0.0               # m/s/s, the last demand (AP_L1_Control::_latAccDem)
        self.l1_dist = 0.0               # m (AP_L1_Control::_L1_dist)
        self._last_nu = 0.0              # AP_L1_Control::_last_Nu
        self._hgt = None                 # AP_TECS height demand state (see climb), set at first use
        self.airspeed: float | None = None   # set while a takeoff flies it (simlink.fake.takeoff)
        # the takeoff's fit (simlink.fake.takeoff), for the preset it was fitted to; None: the
        # other presets' NAV_TAKEOFF is flown as a waypoint (not calibrated)
        self.takeoff = TAKEOFF_FITS.get(preset)

    @property
    def speed(self) -> float:
        return self.params["AIRSPEED_CRUISE"] if self.airspeed is None else self.airspeed

    @property
    def roll_deg(self) -> float:
        return self.roll

    def resolve(self, radius, ccw):
        # Plane::update_loiter: a radius <= 1 is |WP_LOITER_RAD| (LOITER_RADIUS_DEFAULT if that is
        # <= 1 too), the direction then counter-clockwise for a negative WP_LOITER_RAD;
        # Plane::set_guided_WP: the same sign rule unless the location says loiter_ccw.
        wp_loiter = self.params["WP_LOITER_RAD"]
        if radius is None or radius <= 1:
            radius = abs(wp_loiter) if abs(wp_loiter) > 1 else ARDUPLANE_PRESETS["stock"]["WP_LOITER_RAD"]
        if ccw is None:
            ccw = wp_loiter < 0
        return float(radius), bool(ccw)

    # -- AP_L1_Control ------------------------------------------------------------------------
    def _prevent_indecision(self, nu, target_bearing_deg, heading):
        # AP_L1_Control::_prevent_indecision: keep the last turn decision when pointing away from
        # the target and the sign of Nu flips
        limit = 0.9 * math.pi
        if (abs(nu) > limit and abs(self._last_nu) > limit
                and abs(float(geo.wrap180(target_bearing_deg - heading))) > 120.0 and nu * self._last_nu < 0.0):
            return self._last_nu
        return nu

    def update_waypoint(self, lat, lon, heading, leg: Leg, geod) -> float:
        """AP_L1_Control::update_waypoint(prev_WP, next_WP): the lateral acceleration demand."""
        damping, period = self.params["NAVL1_DAMPING"], self.params["NAVL1_PERIOD"]
        k_l1 = 4.0 * damping * damping
        gs = max(self.speed, 0.1)
        h = math.radians(heading)
        vel = (gs * math.cos(h), gs * math.sin(h))
        # verify_nav_wp: update_waypoint(prev_WP_loc, ...) when crosstracking, else (current_loc, ...)
        prev = leg.prev if leg.crosstrack else (lat, lon)
        target_bearing = geod.inv(lon, lat, leg.next[1], leg.next[0])[0]
        self.l1_dist = max(0.3183099 * damping * period * gs, 0.1)   # 1/pi; guarded against PERIOD 0
        ab = _ne(geod, prev[0], prev[1], leg.next[0], leg.next[1])
        ab_length = _norm(ab)
        if ab_length < 1e-6:
            ab = _ne(geod, lat, lon, leg.next[0], leg.next[1])
            if _norm(ab) < 1e-6:
                ab = (math.cos(h), math.sin(h))
        n = _norm(ab)
        ab = (ab[0] / n, ab[1] / n)
        a_air = _ne(geod, prev[0], prev[1], lat, lon)
        crosstrack = _cross(a_air, ab)
        wp_a_dist = _norm(a_air)
        along = _dot(a_air, ab)
        if wp_a_dist > self.l1_dist and along / max(wp_a_dist, 1.0) < -0.7071:
            # behind WP A by more than L1 and outside +-135 deg: fly to WP A
            u = (-a_air[0] / wp_a_dist, -a_air[1] / wp_a_dist)
            nu = math.atan2(_cross(vel, u), _dot(vel, u))
        elif along > ab_length + gs * 3.0:
            # passed B by 3 seconds: fly to B
            b_air = _ne(geod, leg.next[0], leg.next[1], lat, lon)
            bn = max(_norm(b_air), 1e-9)
            u = (-b_air[0] / bn, -b_air[1] / bn)
            nu = math.atan2(_cross(vel, u), _dot(vel, u))
        else:
            nu2 = math.atan2(_cross(vel, ab), _dot(vel, ab))
            sine_nu1 = min(max(crosstrack / max(self.l1_dist, 0.1), -0.7071), 0.7071)
            nu = math.asin(sine_nu1) + nu2      # NAVL1_XTRACK_I left out (see the class)
        nu = self._prevent_indecision(nu, target_bearing, heading)
        self._last_nu = nu
        nu = min(max(nu, -1.5708), 1.5708)
        return k_l1 * gs * gs / self.l1_dist * math.sin(nu)

    def update_loiter(self, lat, lon, heading, c: Circle, geod) -> float:
        """AP_L1_Control::update_loiter(center_WP, radius, loiter_direction): capture from
        outside on the L1 law, then the circle's PD plus centripetal demand."""
        radius, ccw = self.resolve(c.radius, c.ccw)
        direction = -1.0 if ccw else 1.0
        damping, period = self.params["NAVL1_DAMPING"], self.params["NAVL1_PERIOD"]
        omega = 6.2832 / max(period, 1e-3)
        kx, kv = omega * omega, 2.0 * damping * omega
        k_l1 = 4.0 * damping * damping
        gs = max(self.speed, 1.0)
        h = math.radians(heading)
        vel = (gs * math.cos(h), gs * math.sin(h))
        target_bearing = geod.inv(lon, lat, c.lon, c.lat)[0]
        self.l1_dist = max(0.3183099 * damping * period * gs, 0.1)
        a_air = _ne(geod, c.lat, c.lon, lat, lon)
        dist = _norm(a_air)
        u = (a_air[0] / dist, a_air[1] / dist) if dist > 0.1 else (math.cos(h), math.sin(h))
        xtrack_vel_cap = _cross(u, vel)
        ltrack_vel_cap = -_dot(vel, u)
        nu = math.atan2(xtrack_vel_cap, ltrack_vel_cap)
        nu = self._prevent_indecision(nu, target_bearing, heading)
        self._last_nu = nu
        nu = min(max(nu, -math.pi / 2), math.pi / 2)
        lat_acc_cap = k_l1 * gs * gs / self.l1_dist * math.sin(nu)
        xtrack_vel_circ = -ltrack_vel_cap
        xtrack_err_circ = dist - radius
        pd = xtrack_err_circ * kx + xtrack_vel_circ * kv
        vel_tangent = xtrack_vel_cap * direction
        if ltrack_vel_cap < 0.0 and vel_tangent < 0.0:
            pd = max(pd, 0.0)
        centripetal = vel_tangent * vel_tangent / max(0.5 * radius, radius + xtrack_err_circ)
        lat_acc_circ = direction * (pd + centripetal)
        if xtrack_err_circ > 0.0 and direction * lat_acc_cap < direction * lat_acc_circ:
            return lat_acc_cap
        return lat_acc_circ

    # -- AP_TECS: the height channel -------------------------------------------------------------
    def climb(self, alt: float, target_alt: float, dt: float) -> tuple[float, float]:
        """One step of height toward ``target_alt`` (the altitude target the mode sets, see the
        fake's Autopilot._alt_target): (new altitude, climb rate m/s).

        AP_TECS::_update_height_demand: the demand is averaged over two samples, its rate of
        change limited to TECS_CLMB_MAX up and TECS_SINK_MAX down, then lagged by a first-order
        filter of TECS_HDEM_TCONST, which also gives the height-rate demand; the energy balance
        loop (AP_TECS::_update_pitch: SEBdot_dem = hgt_rate_dem g + SEB_error / TECS_TIME_CONST,
        clipped at -TECS_SINK_MAX g and TECS_CLMB_MAX g) is taken as achieved: the aircraft
        climbs at hgt_rate_dem + (hgt_dem - height) / TECS_TIME_CONST within those limits. Left
        out: the speed/height weighting (TECS_SPDWEIGHT: height only here, at constant
        airspeed), the pitch and throttle loops' own lags and limits, and the climb and sink
        scalers that shrink the limits when pitch or throttle saturate."""
        P = self.params
        climb_max, sink_max = abs(P["TECS_CLMB_MAX"]), abs(P["TECS_SINK_MAX"])
        tconst = max(P["TECS_HDEM_TCONST"], dt)
        if self._hgt is None:
            # AP_TECS::_initialise_states: every height state at the present height
            self._hgt = dict(prev_in=target_alt, rate_ltd=alt, lpf=alt)
        h = self._hgt
        dem = 0.5 * (target_alt + h["prev_in"])
        h["prev_in"] = target_alt
        h["rate_ltd"] = min(max(dem, h["rate_ltd"] - sink_max * dt), h["rate_ltd"] + climb_max * dt)
        coef = min(dt / (dt + tconst), 1.0)
        rate_dem = (h["rate_ltd"] - h["lpf"]) / tconst
        h["lpf"] = h["rate_ltd"] * coef + (1.0 - coef) * h["lpf"]
        vz = rate_dem + (h["lpf"] - alt) / max(P["TECS_TIME_CONST"], 0.1)
        vz = min(max(vz, -sink_max), climb_max)
        return alt + vz * dt, vz

    # -- the airframe -----------------------------------------------------------------------------
    def step(self, lat, lon, heading, nav, dt, geod):
        if nav is None:
            lat_acc = 0.0                            # wings level
        elif isinstance(nav, Leg):
            lat_acc = self.update_waypoint(lat, lon, heading, nav, geod)
        else:
            lat_acc = self.update_loiter(lat, lon, heading, nav, geod)
        self.lat_acc = lat_acc
        limit = abs(self.params["ROLL_LIMIT_DEG"])
        # AP_L1_Control::nav_roll_cd (level: pitch 0), constrained to +-90 deg, then
        # Plane::calc_nav_roll: nav_roll_cd = constrain(commanded, -roll_limit_cd, roll_limit_cd)
        demand = min(max(math.degrees(math.atan(lat_acc / GRAVITY_MSS)), -90.0), 90.0)
        self.nav_roll = min(max(demand, -limit), limit)
        # AP_RollController::_get_rate_out: desired_rate = angle_err / tau (tau at least 0.05),
        # limited to +-rmax_pos when non-zero; the roll follows the desired rate: a first-order lag
        tau = max(self.params["RLL2SRV_TCONST"], 0.05)
        change = (self.nav_roll - self.roll) * (1.0 - math.exp(-dt / tau))
        rmax = self.params["RLL2SRV_RMAX"]
        if rmax > 0:
            change = min(max(change, -rmax * dt), rmax * dt)
        roll_mid = self.roll + 0.5 * change
        self.roll = min(max(self.roll + change, -limit), limit)
        v = self.speed
        # a level turn: psi_dot = g tan(roll) / v when coordinated, SIM_TURN_EFF times that here
        psi_dot = self.params["SIM_TURN_EFF"] * math.degrees(GRAVITY_MSS * math.tan(math.radians(roll_mid)) / max(v, 0.1))
        dpsi = psi_dot * dt
        dist = v * dt
        lat2, lon2 = geo.destination(lat, lon, heading + 0.5 * dpsi, dist, geod)   # along the arc's chord
        self.turn_rate = psi_dot
        return float(lat2), float(lon2), float((heading + dpsi) % 360.0), float(dist)

    def reached(self, lat, lon, leg: Leg, geod) -> bool:
        """Plane::verify_nav_wp: within AP_L1_Control::turn_distance(WP_RADIUS, next_turn_angle)
        (the smaller of WP_RADIUS and the L1 distance, scaled down for turns under 90 deg), or past
        the finish line (Location::past_interval_finish_line(prev_WP_loc, next_WP_loc))."""
        distance_90 = min(self.params["WP_RADIUS"], self.l1_dist)
        turn = abs(leg.next_turn_angle)
        acceptance = distance_90 if turn >= 90.0 else distance_90 * turn / 90.0
        _, _, d = geod.inv(lon, lat, leg.next[1], leg.next[0])
        if d <= acceptance:
            return True
        return line_path_proportion(leg.prev, leg.next, (lat, lon), geod) >= 1.0


def line_path_proportion(point1, point2, here, geod) -> float:
    """Location::line_path_proportion: how far along point1 -> point2 ``here`` is (> 1: past it)."""
    vec1 = _ne(geod, point1[0], point1[1], point2[0], point2[1])
    vec2 = _ne(geod, point1[0], point1[1], here[0], here[1])
    dsq = vec1[0] ** 2 + vec1[1] ** 2
    if dsq < 0.001:
        return 1.0
    return _dot(vec1, vec2) / dsq


AIRFRAMES = {"easystar": Easystar, "arduplane": ArduPlane}


def make(name: str, p: Params, params: dict | None = None, preset: str | None = None):
    """The airframe ``name`` with ``params`` (ArduPlane names) over its ``preset``."""
    if name not in AIRFRAMES:
        raise KeyError(f"airframe {name!r}: choose {', '.join(AIRFRAMES)}")
    return AIRFRAMES[name](p, params, preset)
