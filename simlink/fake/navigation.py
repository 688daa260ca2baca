"""The fake autopilot's navigation: what each mode flies, the mission's progress, the modes.

AUTO flies a leg to the current waypoint (Plane::set_next_WP), a NAV_TAKEOFF from the ground
as ArduPlane's takeoff (``simlink.fake.takeoff``), RTL, LOITER and GUIDED a circle round their
point; the altitude target follows ArduPlane's (Plane::setup_alt_slope,
Plane::set_target_altitude_proportion); the mission ends in RTL (Plane::exit_mission_callback).
``NavigationMixin`` is part of :class:`simlink.fake.autopilot.Autopilot`: it reads and writes
the autopilot's state; the airframe (``simlink.fake.airframe``) decides how it flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo

from simlink.fake import airframe
from simlink.fake.fence import ACTION_RTL
from simlink.fake.mission_server import Item

from simlink.fake.personalities import Mode
from simlink.fake.takeoff import Stage, TakeoffRun

STEP_MS = 50                       # flight sub-step: 20 Hz, divides every telemetry period used
OFFBOARD_SETPOINT_TIMEOUT_S = 1.0
_AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})


@dataclass
class GuidedTarget:
    """Where GUIDED (or OFFBOARD) flies: a point, circled."""

    lat: float
    lon: float
    radius: float | None = None         # None: the airframe's loiter radius
    ccw: bool | None = None             # None: the airframe's default direction
    alt: float | None = None            # m above home; None: hold the altitude it had
    # the altitude slope (Plane::set_offset_altitude_location from prev_WP_loc = where it was
    # given): start point and offset, 0 when flown at once
    start: tuple | None = None
    offset: float = 0.0

    def circle(self) -> airframe.Circle:
        return airframe.Circle(self.lat, self.lon, self.radius, self.ccw)


class NavigationMixin:
    """Flight and modes (a part of Autopilot)."""

    def advance(self, now: float) -> list:
        """Fly to ``now`` without sending telemetry (the fleet samples ground truth this way)."""
        return self.advance_to_ms(self._ms(now)) if self.alive else []

    def advance_to_ms(self, t_ms: int) -> list:
        events = self._events
        self._events = []
        while self.t_ms + STEP_MS <= t_ms:
            self._step()
        events += self._events
        self._events = []
        return events

    def _step(self) -> None:
        dt = STEP_MS / 1000.0
        if not self.armed:
            self.t_ms += STEP_MS                        # on the ground: the clock runs, nothing moves
            self.turn_rate = 0.0
            return
        run = self._takeoff_now()
        if run is not None and run.flying_itself:
            # Plane::verify_takeoff: the course held, no navigation; the fit's speed and climb
            v, vz = run.step(dt, self.alt_rel)
            lat, lon = geo.destination(self.lat, self.lon, self.heading, v * dt, self.geod)
            self.lat, self.lon = float(lat), float(lon)
            self.alt_rel, self.vz, self.turn_rate = max(self.alt_rel + vz * dt, 0.0), vz, 0.0
            self.alt_target = self.alt_rel
            self.flight.airspeed = v
            self.odometer += v * dt
            self.t_ms += STEP_MS
            if not run.flying_itself:
                self._takeoff_complete()
        else:
            extra_vz = 0.0
            if run is not None:
                # settling after the takeoff: the mission flies it at the takeoff's speed, and
                # the climb it had dies out on top of what its TECS asks
                self.flight.airspeed, extra_vz = run.step(dt, self.alt_rel)
                if run.stage is Stage.DONE:
                    self._takeoff, self.flight.airspeed = None, None
            lat, lon, hdg, dist = self.flight.step(self.lat, self.lon, self.heading, self._nav(), dt, self.geod)
            self.turn_rate = self.flight.turn_rate
            self.alt_target = self._alt_target()
            self.alt_rel, self.vz = self.flight.climb(self.alt_rel, self.alt_target, dt)
            self.alt_rel += extra_vz * dt
            self.vz += extra_vz
            self.lat, self.lon, self.heading = lat, lon, hdg
            self.odometer += dist
            self.t_ms += STEP_MS
        if self.mode == Mode.AUTO and not self.mission_complete:
            self._check_mission()
        if self.fence is not None:
            action, texts = self.fence.check(self.lat, self.lon, self.armed)    # Plane::fence_check
            self._events += [_statustext(mavlink.MAV_SEVERITY_CRITICAL, s) for s in texts]
            if action == ACTION_RTL and self.mode != Mode.RTL:
                self._enter(Mode.RTL)
        if self.mode == Mode.OFFBOARD:
            self._check_offboard_stream()
        self._check_truth()

    # -- the takeoff (simlink.fake.takeoff) ----------------------------------------------------
    def _takeoff_item(self):
        """The current item if it is a NAV_TAKEOFF this aircraft flies as ArduPlane does, else None."""
        if not (self.personality.takeoff and self.flight.takeoff is not None):
            return None
        if self.mode != Mode.AUTO or self.mission_complete:
            return None
        item = self._current_item()
        return item if item is not None and item.command == mavlink.MAV_CMD_NAV_TAKEOFF else None

    def _takeoff_now(self) -> TakeoffRun | None:
        """The takeoff in progress: begun when a NAV_TAKEOFF is current in AUTO (Plane::do_takeoff;
        the throttle waits for arming, Plane::auto_takeoff_check), dropped when the mode or the
        item changes before it completes (another mode flies the aircraft from where it is)."""
        run = self._takeoff
        if run is not None and run.flying_itself and (self._takeoff_item() is None
                                                      or self.current_seq != self._takeoff_seq):
            self._takeoff = run = None
            self.flight.airspeed = None
        if run is None:
            item = self._takeoff_item()
            if item is not None:
                airborne = self.alt_rel >= 1.0
                run = TakeoffRun(self.flight.takeoff, self._item_alt(item), self.flight.params["AIRSPEED_CRUISE"],
                                 self.alt_rel, self.flight.speed if airborne else 0.0)
                self._takeoff, self._takeoff_seq = run, item.seq
        return run

    def _takeoff_complete(self) -> None:
        """Plane::verify_takeoff's completion: "Takeoff complete at %.2fm", the item reached
        (verify_command_callback), and the next leg from here without crosstrack (next_WP_loc =
        prev_WP_loc = current_loc; auto_state.next_wp_crosstrack = false)."""
        item = self.mission.items[self._takeoff_seq]
        self._events.append(_statustext(mavlink.MAV_SEVERITY_INFO, f"Takeoff complete at {self.alt_rel:.2f}m"))
        if self._advance_past(item) is None:
            return
        self._start_leg_here()
        self._events.append(self._mission_current())

    def _check_offboard_stream(self) -> None:
        """PX4's offboard-loss failsafe: in OFFBOARD with no setpoint for COM_OF_LOSS_T seconds
        (Commander: offboard_control_mode timeout, COM_OF_LOSS_T default 1 s), it leaves
        OFFBOARD for the COM_OBL_RC_ACT action. PX4's default action is Position mode; the fake
        takes Hold (AUTO_LOITER, circling where it is) instead, an assumption for an aircraft
        with no pilot on the sticks that was not checked against PX4, and says so in a
        STATUSTEXT."""
        now = self.now_of(self.t_ms)
        last = self._last_setpoint[0] if self._last_setpoint is not None else -math.inf
        if now - last > OFFBOARD_SETPOINT_TIMEOUT_S:
            self._enter(Mode.LOITER)
            self.stats["offboard_losses"] = self.stats.get("offboard_losses", 0) + 1
            self._events.append(_statustext(mavlink.MAV_SEVERITY_WARNING, "Failsafe: no offboard, Hold"))

    def _inv(self, lat, lon):
        """(azimuth here->there, azimuth there->here, distance), one geodesic on the aircraft's Earth."""
        return self.geod.inv(self.lon, self.lat, lon, lat)

    def _nav(self):
        """What the mode flies: a mission leg, a circle, or nothing (wings level, straight on)."""
        if self.mode == Mode.MANUAL:
            return None                               # no pilot: wings level, straight on
        if self.mode == Mode.AUTO and not self.mission_complete:
            item = self._current_item()
            if item is None or not item.is_nav_position:
                return None
            return self._leg(item)
        if self.target is None:
            return None
        # RTL, LOITER, GUIDED: Plane::update_loiter -> AP_L1_Control::update_loiter (GUIDED and
        # RTL have auto_state.crosstrack off, so update_loiter_update_nav never takes the
        # update_waypoint branch); PX4's hold and OFFBOARD circle their point the same way here
        return self.target.circle()

    def _sloped(self, start: tuple, start_alt: float, lat: float, lon: float, alt: float, offset: float) -> float:
        """Plane::set_target_altitude_proportion(loc, 1 - wp_proportion): the target moves from
        the start's altitude to ``alt`` in proportion to the way flown (line_path_proportion)."""
        if offset == 0.0:
            return alt
        prop = min(max(airframe.line_path_proportion(start, (lat, lon), (self.lat, self.lon), self.geod), 0.0), 1.0)
        return alt - offset * (1.0 - prop)

    def _slope_min(self) -> float:
        return float(self.flight.params.get("ALT_SLOPE_MIN", 15.0))

    def _alt_target(self) -> float:
        """The altitude (above home) the mode asks for now (Mode::update_target_altitude)."""
        if self.mode == Mode.AUTO and not self.mission_complete:
            item = self._current_item()
            if item is None or not item.is_nav_position:
                return self.alt_target
            alt = self._item_alt(item)
            plat, plon, _ = self._leg_start
            # Plane::setup_alt_slope, AUTO: a slope over the leg from prev_WP_loc's altitude,
            # unless the change is under ALT_SLOPE_MIN (set_offset_altitude_location); a climb
            # below CLIMB_SLOPE_HGT (25 m) is flown at once (set_target_altitude_proportion)
            offset = alt - self._leg_start_alt
            if abs(offset) < self._slope_min() or (offset > 0 and self.alt_rel < 25.0):
                offset = 0.0
            return self._sloped((plat, plon), self._leg_start_alt, item.lat, item.lon, alt, offset)
        t = self.target
        if t is None or t.alt is None:
            return self.alt_target
        if t.start is None:
            return t.alt
        return self._sloped(t.start, t.alt - t.offset, t.lat, t.lon, t.alt, t.offset)

    def _item_alt(self, item) -> float:
        """An item's altitude above home (an absolute-frame item less home's altitude)."""
        return float(item.z) - (self.home[2] if item.frame in _AMSL_FRAMES else 0.0)

    def _leg(self, item) -> airframe.Leg:
        plat, plon, crosstrack = self._leg_start
        key = (item.seq, item.lat, item.lon, plat, plon, len(self.mission.items))
        if key != self._turn_angle_key:
            # Plane::setup_turn_angle: the turn onto the leg after this one (AP_Mission::
            # get_next_ground_course_cd), 90 deg when there is none
            self._turn_angle_key, self._turn_angle = key, 90.0
            nxt = self._first_nav(item.seq + 1)
            if nxt is not None and self.mission.items[nxt].is_nav_position:
                after = self.mission.items[nxt]
                course = self.geod.inv(plon, plat, item.lon, item.lat)[0]
                onward = self.geod.inv(item.lon, item.lat, after.lon, after.lat)[0]
                self._turn_angle = float(geo.wrap180(onward - course))
        return airframe.Leg((plat, plon), (item.lat, item.lon), crosstrack, self._turn_angle)

    def _start_leg_here(self) -> None:
        # Plane::set_next_WP without auto_state.next_wp_crosstrack (starting a mission, a jump
        # or MISSION_SET_CURRENT: handle_mission_set_current clears it): prev_WP_loc = current_loc
        self._leg_start = (self.lat, self.lon, False)
        self._leg_start_alt = self.alt_rel

    # -- mission progress ------------------------------------------------------------------

    def _home_item(self) -> Item:
        lat, lon, amsl = self.home
        return Item.waypoint(0, lat, lon, amsl, frame=mavlink.MAV_FRAME_GLOBAL)

    @property

    def first_seq(self) -> int:
        return 1 if self.personality.home_item else 0

    def _first_nav(self, start: int) -> int | None:
        items = self.mission.items
        for seq in range(max(start, self.first_seq), len(items)):
            if items[seq].is_nav_position or items[seq].command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                return seq
        return None

    def _current_item(self) -> Item | None:
        if self.current_seq is None or self.current_seq >= len(self.mission.items):
            return None
        return self.mission.items[self.current_seq]

    def _check_mission(self) -> None:
        # Several items can be reached in one sub-step when they lie together (as sim.py).
        while True:
            item = self._current_item()
            if item is None:
                self._mission_end()
                return
            if item.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._enter(Mode.RTL)
                return
            if self._takeoff_item() is not None:
                return                    # the takeoff completes it (_takeoff_complete), not its position
            if not self.flight.reached(self.lat, self.lon, self._leg(item), self.geod):
                return
            nxt = self._advance_past(item)
            if nxt is None:
                return
            # Plane::set_next_WP with next_wp_crosstrack: the reached waypoint becomes prev_WP_loc,
            # unless we are already past the new leg's finish line (then current_loc)
            self._leg_start = (item.lat, item.lon, True)
            self._leg_start_alt = self._item_alt(item) if item.is_nav_position else self.alt_rel
            after = self.mission.items[nxt]
            if after.is_nav_position and airframe.line_path_proportion(
                    (item.lat, item.lon), (after.lat, after.lon), (self.lat, self.lon), self.geod) >= 1.0:
                self._leg_start = (self.lat, self.lon, True)
                self._leg_start_alt = self.alt_rel
            self._events.append(self._mission_current())

    def _advance_past(self, item) -> int | None:
        """``item`` done (Plane::verify_command_callback: MISSION_ITEM_REACHED): the next
        navigation item made current and returned, or the mission's end (None)."""
        self.stats["waypoints_reached"] += 1
        self._events.append(mavlink.MAVLink_mission_item_reached_message(item.seq))
        nxt = self._first_nav(item.seq + 1)
        if nxt is None:
            self._mission_end()
            return None
        self.current_seq = nxt
        return nxt

    def _mission_end(self) -> None:
        self.mission_complete = True
        last = self._last_nav_item()
        if self.personality.rtl_at_mission_end:
            self._enter(Mode.RTL)
            self._events.append(_statustext(mavlink.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL"))
        else:
            # PX4 holds (loiters) at the last mission waypoint, still in mission mode.
            if last is not None:
                self.target = GuidedTarget(last.lat, last.lon)
            else:
                self.target = GuidedTarget(self.lat, self.lon)
        self._events.append(self._mission_current())

    def _last_nav_item(self) -> Item | None:
        for item in reversed(self.mission.items[self.first_seq:]):
            if item.is_nav_position:
                return item
        return None

    def _check_truth(self) -> None:
        wps = self.course_waypoints
        while self.truth_reached < len(wps):
            lat, lon = wps[self.truth_reached]
            _, _, d = self._inv(lat, lon)
            if d >= self.p.d_thres:
                return
            self.truth_reached += 1
            self.truth_reached_at.append(self.t_ms / 1000.0)

    def _mission_changed(self, items) -> None:
        # After an upload (or a clear) the mission carries on from the same index when it still
        # names a waypoint there, else from the first one.
        if self.current_seq is None or self.current_seq >= len(items) or not items[self.current_seq].is_nav_position:
            self.current_seq = self._first_nav(0)
        self._start_leg_here()
        self.mission_complete = False if self.current_seq is not None else self.mission_complete

    # -- modes -------------------------------------------------------------------------------

    def _enter(self, mode: Mode) -> None:
        # ModeGuided/ModeLoiter::_enter: set_guided_WP(current_loc), altitude included
        here = GuidedTarget(self.lat, self.lon, alt=self.alt_rel)
        if mode == Mode.AUTO:
            if self.mission_complete or self.current_seq is None:
                # AP_Mission::resume restarts a completed mission from its first item.
                self.current_seq = self._first_nav(0)
                self.mission_complete = False
            if self.mode != Mode.AUTO:
                self._start_leg_here()                # Mode::enter: "don't cross-track when starting a mission"
            self.mode = mode
            if self.current_seq is None:
                self._mission_end()
            return
        if mode in (Mode.GUIDED, Mode.LOITER, Mode.OFFBOARD):
            # ModeGuided::_enter: "when entering guided mode we set the target as the current
            # location"; LOITER circles where it was entered.
            self.target = here
        elif mode == Mode.RTL:
            # Plane::do_RTL: home (no rally points), at RTL_ALTITUDE (default ALT_HOLD_HOME, 100 m
            # above home); ModeRTL::update circles it at |RTL_RADIUS|, counter-clockwise if that is
            # negative, and where it is 0 at WP_LOITER_RAD (update_loiter(0); do_RTL's direction)
            rtl = float(self.params.get("RTL_RADIUS", 0.0))
            self.target = GuidedTarget(self.home[0], self.home[1], alt=100.0,
                                       radius=abs(rtl) if rtl else None, ccw=(rtl < 0) if rtl else None)
        else:
            self.target = None
        if mode == Mode.OFFBOARD and self._last_setpoint is not None:
            _, lat, lon = self._last_setpoint
            self.target = GuidedTarget(lat, lon)
        self.mode = mode

    def set_mode(self, mode: Mode, now: float) -> bool:
        if mode not in self.personality.custom_modes:
            return False
        if mode == Mode.OFFBOARD:
            # PX4 refuses OFFBOARD without a live setpoint stream.
            if self._last_setpoint is None or now - self._last_setpoint[0] > OFFBOARD_SETPOINT_TIMEOUT_S:
                return False
        if mode != self.mode:
            self.stats["mode_changes"] += 1
        self._enter(mode)
        return True

    def _set_mode_common(self, base_mode: int, custom_mode: int, now: float) -> int:
        # GCS_MAVLINK::_set_mode_common: only custom modes; an unknown one is FAILED; a base mode
        # without the custom flag is DENIED.
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        mode = self.personality.mode_of(int(custom_mode))
        if mode is None or not self.set_mode(mode, now):
            return mavlink.MAV_RESULT_FAILED
        return mavlink.MAV_RESULT_ACCEPTED

    def _guide_to(self, lat: float, lon: float, radius: float | None = None, ccw: bool | None = None,
                  alt: float | None = None) -> None:
        # radius and direction are the airframe's to resolve (airframe.*.resolve)
        self.stats["guided_targets"] += 1
        if alt is None:
            alt = self.target.alt if self.target is not None and self.target.alt is not None else self.alt_rel
        # Plane::set_guided_WP: prev_WP_loc = current_loc; setup_alt_slope, GUIDED: "glide down
        # slowly if above target altitude, but ascend more rapidly if below it"; a change under
        # ALT_SLOPE_MIN is flown at once (set_offset_altitude_location)
        offset = alt - self.alt_rel
        if offset >= 0 or abs(offset) < self._slope_min():
            offset = 0.0
        self.target = GuidedTarget(lat, lon, radius, ccw, alt, (self.lat, self.lon), offset)

    def _set_current(self, seq: int) -> bool:
        if self.personality.home_item and seq == 0:
            seq = 1                                   # home is not flown; the mission starts at 1
        items = self.mission.items
        if not 0 <= seq < len(items):
            return False
        nxt = self._first_nav(seq)
        if nxt is None:
            return False
        self.current_seq = nxt
        self.mission_complete = False
        self._start_leg_here()
        return True


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0)
