"""A fake autopilot that speaks MAVLink as ArduPlane (or PX4) does, sans-IO.

``Autopilot.handle(msg, now)`` takes one decoded pymavlink message and the time, and returns the
messages to send; ``tick(now)`` advances the flight to ``now`` and returns the telemetry that fell
due. ``now`` is seconds on the caller's clock (the fleet's simulated clock), so the same object
runs at real time, faster than real time, or under a test that steps it by hand. Nothing here
opens a socket or reads a clock; ``Packer`` turns the messages into MAVLink 2 bytes.

What it does, and where the behaviour comes from:

* identity: sysid = plane ID + 1, compid 1; HEARTBEAT at 1 Hz with MAV_TYPE_FIXED_WING and
  MAV_AUTOPILOT_ARDUPILOTMEGA; the custom mode is ArduPlane's mode number, and ``base_mode`` is
  built as GCS_MAVLINK_Plane::base_mode builds it (see ``Personality.base_mode``);
* telemetry: GLOBAL_POSITION_INT and ATTITUDE at ``rate_hz``, by default the personality's own
  (ArduPlane: its SRn_POSITION/SRn_EXTRA1 defaults, 1 Hz; PX4 4 Hz), SYS_STATUS and
  MISSION_CURRENT at 1 Hz, MISSION_ITEM_REACHED when a waypoint is reached; SET_MESSAGE_INTERVAL
  changes a stream's rate, REQUEST_MESSAGE sends one on demand (HOME_POSITION, AUTOPILOT_VERSION);
  time_boot_ms is the aircraft's own clock (its boot offset plus time since it came up);
* TIMESYNC: a request (tc1 = 0) is answered with tc1 = the aircraft's time since boot in ns and
  ts1 copied back unchanged, whatever it holds, with no target (ArduPlane 4.7's TIMESYNC has only
  tc1 and ts1), as GCS_MAVLINK::handle_timesync does: behind MAVProxy every GCS hears the answer
  to every GCS's request, which is how two services there hear each other (groundstation.mav.peers);
* commands: every COMMAND_LONG and COMMAND_INT gets a COMMAND_ACK; what is not implemented gets
  MAV_RESULT_UNSUPPORTED;
* addressing: a message whose target_system is neither 0 nor ours, or whose target_component is
  neither 0 nor ours, is not acted on (ArduPilot's MAVLink_routing forwards such messages rather
  than handling them) and is counted in ``stats["ignored"]``;
* the mission protocol is ``mission_server.MissionServer``; ArduPlane keeps home as item 0, so
  the course's waypoints are items 1..n (the px4 personality has no home item);
* flight: an airframe of ``simlink.fake.airframe`` in sub-steps of ``STEP_MS`` on a fixed grid of the
  aircraft's clock, so a 1 Hz planner sees continuous flight and the path does not depend on
  when the caller happens to tick. ``airframe="easystar"`` (the default) is the shared Easystar
  model (``airframe.step``: 11.176 m/s, 22.5 deg/s); ``"arduplane"`` is ArduPlane's L1
  navigation over an aircraft that rolls into its turns, with its parameters (ArduPlane's
  names, ``preset`` stock/sitl/easystar plus ``airframe_params``) on the parameter protocol;
* the mode decides what is flown, in ArduPlane's terms: AUTO a leg to the current waypoint
  (from the previous one, or from where the leg began after a mode change or a jump, as
  Plane::set_next_WP), RTL, LOITER and GUIDED a circle round their point; the airframe decides
  when a waypoint is reached (easystar within ``params.d_thres``, 12 m; arduplane as
  Plane::verify_nav_wp); at the end ArduPlane switches to RTL (Plane::exit_mission_callback:
  "Mission complete, changing mode to RTL"); circles are clockwise unless told otherwise, as
  ArduPlane loiters with a positive WP_LOITER_RAD;
* GUIDED targets: MISSION_ITEM_INT with current=2 (accepted only in GUIDED, else MISSION_ACK
  MAV_MISSION_ERROR, as GCS_MAVLINK::handle_mission_item), COMMAND_INT MAV_CMD_DO_REPOSITION
  (with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE it enters GUIDED; without it, outside GUIDED, it is
  MAV_RESULT_FAILED, as GCS_MAVLINK_Plane::handle_command_int_do_reposition), and PX4's
  SET_POSITION_TARGET_GLOBAL_INT position targets in OFFBOARD. ArduPlane 4.7
  (GCS_MAVLINK_Plane::handle_set_position_target_global_int) never flies its lat/lon: in GUIDED
  it takes the altitude only (``guided_alt_rel``, next_WP_loc's altitude);
* altitude (issue 19): the mode sets an altitude target as ArduPlane's does (``_alt_target``:
  AUTO the item's altitude, on a slope over the leg when the change is ALT_SLOPE_MIN or more,
  Plane::setup_alt_slope and Plane::set_target_altitude_proportion; GUIDED the target's
  altitude, at once when climbing and on a slope only when descending by ALT_SLOPE_MIN or
  more; RTL RTL_ALTITUDE, ALT_HOLD_HOME 100 m), and the airframe climbs or descends to it
  (``arduplane``: AP_TECS's height demand, airframe.ArduPlane.climb; ``easystar`` flies level);
  GLOBAL_POSITION_INT carries the altitude and ``vz``;
* ground truth, for the fleet's scoring: ``truth_reached`` counts the course's waypoints reached
  within 12 m by the original evaluator's rule, whoever was steering.

The class is a facade over its parts, one module each under ``simlink/fake/``: personalities
(the per-autopilot tables), navigation (modes, legs, the mission's progress), streams
(telemetry out), commands (messages in) and parameters; the geofence and the mission transfers
live beside them (``fence.py``, ``mission_server.py``).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.signing import Verdict, Verifier
from groundstation.avoid.params import PAPER, Params

from simlink.fake import airframe as _airframe
from simlink.fake.fence import FakeFence
from simlink.fake.mission_server import Item, MissionServer
from simlink.fake.commands import CommandsMixin
from simlink.fake.navigation import STEP_MS, GuidedTarget, NavigationMixin
from simlink.fake.parameters import ParametersMixin
from simlink.fake.personalities import ARDUPLANE, PERSONALITIES, PX4, Mode, Personality, px4_custom_mode
from simlink.fake.streams import STREAMS, Packer, Stream, StreamsMixin

# what callers import from here: the autopilot and its tables
__all__ = ["ARDUPLANE", "PERSONALITIES", "PX4", "STEP_MS", "Autopilot", "GuidedTarget", "Mode", "Packer",
           "Personality", "px4_custom_mode"]

DEFAULT_HOME_AMSL = 200.0          # m; course altitudes are taken as metres above home


class Autopilot(NavigationMixin, StreamsMixin, CommandsMixin, ParametersMixin):
    """One fake aircraft (see the module's docstring): its state, its clocks and its two entry
    points here; what it flies, sends and takes in, in its parts."""

    def __init__(self, sysid: int, start, waypoints, now: float = 0.0, *, personality: Personality = ARDUPLANE,
                 rate_hz: float | None = None, params: Params = PAPER, geod=geo.WGS84, heading: float = 0.0,
                 mode: Mode = Mode.AUTO, boot_ms: int = 0, home_amsl: float = DEFAULT_HOME_AMSL, compid: int = 1,
                 airframe: str = "easystar", preset: str | None = None, airframe_params: dict | None = None,
                 signing_key: bytes | None = None, unix_offset: float = 0.0, armed: bool = True):
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid {sysid} out of range 1..255")
        if rate_hz is not None and rate_hz <= 0:
            raise ValueError("telemetry rate must be positive")
        self.sysid, self.compid = sysid, compid
        self.personality = personality
        self.p, self.geod = params, geod
        # how it flies: simlink.fake.airframe (easystar: the paper's kinematics; arduplane: L1 + roll),
        # its parameters under ArduPlane's names in self.flight.params
        self.flight = _airframe.make(airframe, params, airframe_params, preset)
        self._t0 = float(now)
        self.boot_ms = int(boot_ms)
        self.t_ms = 0                                   # flight state time, ms since this object came up
        self.lat, self.lon, self.alt_rel = float(start[0]), float(start[1]), float(start[2])
        self.heading = float(heading) % 360.0
        self.turn_rate = 0.0                            # deg/s over the last sub-step
        self.home = (self.lat, self.lon, float(home_amsl))
        self.odometer = 0.0
        self.alive = True

        wps = np.asarray(waypoints, dtype=float).reshape(-1, 3) if len(waypoints) else np.zeros((0, 3))
        self.course_waypoints = wps[:, :2].copy()       # what the ground truth scores against
        self.truth_reached = 0
        self.truth_reached_at: list[float] = []         # seconds since the aircraft came up

        items = [Item.waypoint(0, lat, lon, alt) for lat, lon, alt in wps]
        if personality.home_item:
            items = [self._home_item()] + items
        # ArduPilot asks for upload items with the legacy MISSION_REQUEST, PX4 with _INT
        self.mission = MissionServer(items, on_change=self._mission_changed,
                                     legacy_requests=personality.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        self.current_seq = self._first_nav(0)
        self.mission_complete = False
        # ArduPlane's geofence (simlink.fake.fence); PX4's GF_ geofence is not modelled
        self.fence = FakeFence() if personality.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else None

        self.mode = Mode.MANUAL
        # armed: flying. Disarmed, it sits where it is (an ArduPlane on the ground: no throttle)
        # until MAV_CMD_COMPONENT_ARM_DISARM arms it; only then will it not take SETUP_SIGNING
        self.armed = bool(armed)
        self.target: GuidedTarget | None = None
        # the AUTO leg's start (Plane::set_next_WP): prev_WP_loc and auto_state.crosstrack
        self._leg_start: tuple = (self.lat, self.lon, False)
        self._turn_angle_key, self._turn_angle = None, 90.0
        self.guided_alt_rel: float | None = None        # the last GUIDED altitude-only target
        self.vz = 0.0                                   # m/s up over the last sub-step
        self._takeoff = None                            # simlink.fake.takeoff.TakeoffRun in progress
        self._takeoff_seq = None                        # the NAV_TAKEOFF item it flies
        self.alt_target = self.alt_rel                  # what the mode asks, m above home
        self._leg_start_alt = self.alt_rel              # prev_WP_loc's altitude
        self._last_setpoint: tuple[float, float, float] | None = None   # (now, lat, lon) for OFFBOARD
        self._events: list = []                         # messages raised by flight events, not yet returned
        self.stats = dict(received=0, ignored=0, commands=0, unsupported=0, guided_targets=0,
                          mode_changes=0, waypoints_reached=0, rejected_setpoints=0, gcs_heartbeats=0,
                          skipped_telemetry=0, altitude_targets=0)
        periods = dict(personality.stream_periods_ms)
        if rate_hz is not None:
            for msgid in (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE):
                periods[msgid] = int(round(1000.0 / rate_hz))
        self.streams: dict[int, Stream] = {msgid: Stream(periods[msgid], periods[msgid]) for msgid in STREAMS}
        self.params = self._default_params()
        if self.fence is not None:
            self.params.update(self.fence.params)
            self.fence.params = self.params          # one table: PARAM_SET of FENCE_* reaches the fence
            # AP_ADSB's var_info (ADSB_ICAO_ID, default 0: none set), in every ArduPlane with ADS-B
            # compiled in (HAL_ADSB_ENABLED, as SITL is)
            self.params["ADSB_ICAO_ID"] = 0.0
        # GCS_Signing: with a key, only signed frames are acted on (RADIO_STATUS excepted)
        self.key: bytes | None = None
        self.key_timestamp = 0                       # SETUP_SIGNING's initial_timestamp (Packer)
        self.verifier: Verifier | None = None
        self.unix_offset = float(unix_offset)        # caller's now + this = Unix time (signing stamps)
        if signing_key is not None:
            self.set_key(signing_key)
        self._enter(mode if mode in personality.custom_modes else Mode.AUTO)

    # ======================================================================================
    # clocks
    # ======================================================================================
    def _ms(self, now: float) -> int:
        return int(math.floor((now - self._t0) * 1000.0 + 1e-6))

    def time_boot_ms(self, t_ms: int | None = None) -> int:
        return (self.boot_ms + (self.t_ms if t_ms is None else t_ms)) & 0xFFFFFFFF

    def now_of(self, t_ms: int) -> float:
        """The caller's time at which the aircraft's flight clock reads ``t_ms``."""
        return self._t0 + t_ms / 1000.0

    def next_deadline(self) -> float:
        """The caller's time of the next message this aircraft will send unprompted."""
        due = min((s.next_ms for s in self.streams.values() if s.interval_ms > 0), default=self.t_ms + 1000)
        t = self.now_of(due)
        mission = self.mission.next_deadline()
        return min(t, mission) if mission is not None else t

    # ======================================================================================
    # the two entry points
    # ======================================================================================
    def tick(self, now: float) -> list:
        """Fly to ``now`` and return everything that fell due on the way, in time order."""
        if not self.alive:
            return []
        target = self._ms(now)
        out: list = []
        due = []
        for msgid, s in self.streams.items():
            if s.interval_ms > 0 and s.next_ms <= target:
                k = (target - s.next_ms) // s.interval_ms      # periods missed beyond the first
                self.stats["skipped_telemetry"] += k
                at = s.next_ms + k * s.interval_ms
                s.next_ms = at + s.interval_ms
                due.append((at, msgid))
        for at, msgid in sorted(due):
            out += self.advance_to_ms(at - at % STEP_MS)
            out.append(self._telemetry(msgid))
        out += self.advance_to_ms(target)
        out += self.mission.tick(now)
        if self.fence is not None:
            out += self.fence.server.tick(now)
        return out

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        self.key = bytes(key) if key else None
        self.key_timestamp = int(initial_timestamp) if key else 0
        self.verifier = Verifier(self.key) if self.key else None

    def handle(self, msg, now: float) -> list:
        """Act on one message received at ``now``; return the replies (after any due telemetry)."""
        out = self.tick(now)
        if not self.alive or msg.get_type() == "BAD_DATA":
            return out
        self.stats["received"] += 1
        if self.verifier is not None:
            verdict = self.verifier.check(msg.get_msgbuf(), now + self.unix_offset)
            # accept_unsigned_callback (GCS_Signing.cpp): with a key, an unsigned frame is taken
            # only for RADIO_STATUS and RADIO (a radio cannot sign); a badly signed one never. (Its
            # other exception, channel 0 -- USB, "assumed to be secure" -- has no counterpart:
            # the fake's one link is a telemetry link, SERIAL1 and up.)
            if verdict is not Verdict.GOOD and not (verdict is Verdict.UNSIGNED and msg.get_type() in _UNSIGNED_OK):
                self.stats["unsigned_rejected" if verdict is Verdict.UNSIGNED else "badsig_rejected"] = \
                    self.stats.get("unsigned_rejected" if verdict is Verdict.UNSIGNED else "badsig_rejected", 0) + 1
                return out
        if not self._addressed_to_me(msg):
            self.stats["ignored"] += 1
            return out
        handler = self._HANDLERS.get(msg.get_type())
        if handler is not None:
            out += handler(self, msg, now)
        return out

    def _addressed_to_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, self.compid):
            return False
        return True

    _HANDLERS = {
        "HEARTBEAT": CommandsMixin._on_heartbeat,
        "TIMESYNC": CommandsMixin._on_timesync,
        "SET_MODE": CommandsMixin._on_set_mode,
        "COMMAND_LONG": CommandsMixin._on_command,
        "COMMAND_INT": CommandsMixin._on_command,
        "MISSION_COUNT": CommandsMixin._on_mission,
        "MISSION_ITEM_INT": CommandsMixin._on_mission,
        "MISSION_ITEM": CommandsMixin._on_mission,
        "MISSION_REQUEST_LIST": CommandsMixin._on_mission,
        "MISSION_REQUEST_INT": CommandsMixin._on_mission,
        "MISSION_REQUEST": CommandsMixin._on_mission,
        "MISSION_ACK": CommandsMixin._on_mission,
        "MISSION_CLEAR_ALL": CommandsMixin._on_mission,
        "MISSION_SET_CURRENT": CommandsMixin._on_mission,
        "SET_POSITION_TARGET_GLOBAL_INT": CommandsMixin._on_position_target,
        "REQUEST_DATA_STREAM": StreamsMixin._on_request_data_stream,
        "SETUP_SIGNING": CommandsMixin._on_setup_signing,
        "PARAM_REQUEST_READ": ParametersMixin._on_param_request_read,
        "PARAM_REQUEST_LIST": ParametersMixin._on_param_request_list,
        "PARAM_SET": ParametersMixin._on_param_set,
    }

    # ======================================================================================
    # for the fleet's summary
    # ======================================================================================
    def summary(self) -> dict:
        return dict(sysid=self.sysid, mode=self.mode.value, alive=self.alive, lat=self.lat, lon=self.lon,
                    heading=self.heading, mission_seq=self.current_seq, mission_items=len(self.mission.items),
                    truth_waypoints=self.truth_reached, odometer_m=round(self.odometer, 1),
                    uploads=self.mission.uploads, **self.stats)


# accept_unsigned_callback's accept_list (GCS_Signing.cpp)
_UNSIGNED_OK = frozenset({"RADIO_STATUS", "RADIO"})
