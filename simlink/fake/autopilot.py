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

Size: over both limits (file 1,100 lines, ``Autopilot`` 850), and not for a good reason: its
planned split into personalities, navigation, streams, commands and parameters (each its own
module under ``simlink/fake/``, this class a facade over them) is not done yet. The geofence and
the mission transfers already live beside it (``fence.py``, ``mission_server.py``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.codec import pack_frame
from groundstation.mav.signing import NEW_STREAM_WINDOW, Verdict, Verifier, sign_outgoing
from groundstation.avoid.params import PAPER, Params

from simlink.fake import airframe
from simlink.fake import airframe as _airframe
from simlink.fake.fence import ACTION_RTL, FakeFence
from simlink.fake.mission_server import GLOBAL_FRAMES, Item, MissionServer
from simlink.fake.mission_server import ack as mission_ack

STEP_MS = 50                       # flight sub-step: 20 Hz, divides every telemetry period used
DEFAULT_HOME_AMSL = 200.0          # m; course altitudes are taken as metres above home
GRAVITY = 9.80665
BATTERY_MV = 12600

# SET_POSITION_TARGET_GLOBAL_INT type_mask bits (POSITION_TARGET_TYPEMASK)
_POS_XY = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
_VEL_ACC = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_POS_Z = mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
_AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
# PX4 drops out of OFFBOARD, and refuses to enter it, without a setpoint this recent (COM_OF_LOSS_T).
OFFBOARD_SETPOINT_TIMEOUT_S = 1.0


class Mode(enum.Enum):
    MANUAL = "MANUAL"
    AUTO = "AUTO"
    RTL = "RTL"
    LOITER = "LOITER"
    GUIDED = "GUIDED"
    OFFBOARD = "OFFBOARD"


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's union px4_custom_mode: main mode in byte 2, sub mode in byte 3 of custom_mode."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Personality:
    name: str
    autopilot: int                       # HEARTBEAT.autopilot
    custom_modes: dict                   # Mode -> custom_mode
    home_item: bool                      # home is mission item 0 (ArduPilot)
    guided_items: bool                   # MISSION_ITEM_INT current=2 is a guided target
    position_target_modes: frozenset     # modes in which SET_POSITION_TARGET_GLOBAL_INT is acted on
    reposition_mode: Mode                # the mode DO_REPOSITION's change-mode flag enters
    rtl_at_mission_end: bool             # ArduPlane: RTL; PX4: loiter at the last waypoint
    flight_sw_version: int
    # SET_POSITION_TARGET_GLOBAL_INT, in those modes: what of it is flown ("latlon": fly to the
    # point; "alt": the target altitude only), in which frames, and whether the type_mask must
    # be position-only (velocities and accelerations ignored)
    position_target_fields: frozenset = frozenset({"latlon"})
    position_target_frames: frozenset = frozenset()
    position_target_position_only: bool = True
    # the airframe's parameters (ArduPlane's names, simlink.fake.airframe) under this autopilot's own
    # names; an airframe parameter without an entry here is not on the parameter protocol
    param_names: dict = field(default_factory=dict)
    param_error_replies: bool = True     # ArduPilot 4.7 answers an unknown name with PARAM_ERROR
    # telemetry sent unasked: msgid -> period in ms (rate_hz overrides GLOBAL_POSITION_INT and ATTITUDE)
    stream_periods_ms: dict = field(default_factory=dict)

    def mode_of(self, custom_mode: int) -> Mode | None:
        for mode, number in self.custom_modes.items():
            if number == custom_mode:
                return mode
        return None

    def base_mode(self, mode: Mode) -> int:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            # GCS_MAVLINK_Plane::base_mode: MANUAL is MANUAL_INPUT; AUTO, RTL, LOITER and GUIDED
            # are GUIDED|STABILIZE ("MAV_MODE_FLAG_AUTO_ENABLED does not match what APM does in
            # any mode"). STABILIZE is then added whenever training_manual_pitch/roll are false,
            # which they are outside TRAINING, so MANUAL carries it too; and MANUAL_INPUT is added
            # in every mode because STICK_MIXING defaults to FBW. Armed: we are flying.
            if mode == Mode.MANUAL:
                flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            else:
                flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            # PX4 get_mavlink_navigation_mode: manual modes MANUAL_INPUT; AUTO_* and OFFBOARD
            # auto_mode_flags = AUTO|GUIDED|STABILIZE.
            if mode == Mode.MANUAL:
                flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            else:
                flags |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                          | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        return flags


_M = mavlink
ARDUPLANE = Personality(
    name="arduplane", autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    custom_modes={Mode.MANUAL: 0, Mode.AUTO: 10, Mode.RTL: 11, Mode.LOITER: 12, Mode.GUIDED: 15},
    home_item=True, guided_items=True,
    # GCS_MAVLINK_Plane::handle_set_position_target_global_int (4.7): in GUIDED only ("don't screw
    # up failsafes"), silently otherwise; a frame outside mavlink_coordinate_frame_to_location_alt_frame
    # is refused with a warning; lat/lon are never used: unless the type_mask ignores Z, only the
    # altitude goes to handle_change_alt_request (next_WP_loc's altitude). Any type_mask.
    position_target_modes=frozenset({Mode.GUIDED}), position_target_fields=frozenset({"alt"}),
    position_target_frames=frozenset({_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                      _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                      _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}),
    position_target_position_only=False,
    reposition_mode=Mode.GUIDED, rtl_at_mission_end=True,
    flight_sw_version=(4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL,
    # ArduPlane/Parameters.cpp: AIRSPEED_CRUISE, ROLL_LIMIT_DEG, WP_LOITER_RAD, WP_RADIUS;
    # AP_L1_Control: NAVL1_PERIOD, NAVL1_DAMPING; AP_RollController: RLL2SRV_TCONST, RLL2SRV_RMAX
    param_names={n: n for n in airframe.ARDUPLANE_PARAM_NAMES},
    param_error_replies=True,
    # GCS_MAVLink_Parameters.cpp, APM_BUILD_ArduPlane: every SRn_ stream rate defaults to 1 Hz:
    # SRn_POSITION (GLOBAL_POSITION_INT), SRn_EXTRA1 (ATTITUDE), SRn_EXT_STAT (SYS_STATUS,
    # MISSION_CURRENT); HEARTBEAT is sent at 1 Hz regardless
    stream_periods_ms={_M.MAVLINK_MSG_ID_HEARTBEAT: 1000, _M.MAVLINK_MSG_ID_SYS_STATUS: 1000,
                       _M.MAVLINK_MSG_ID_MISSION_CURRENT: 1000, _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1000,
                       _M.MAVLINK_MSG_ID_ATTITUDE: 1000},
)
# PX4: MANUAL 1, AUTO 4 with sub modes LOITER 3, MISSION 4, RTL 5; OFFBOARD 6 (px4_custom_mode.h).
PX4 = Personality(
    name="px4", autopilot=mavlink.MAV_AUTOPILOT_PX4,
    custom_modes={Mode.MANUAL: px4_custom_mode(1), Mode.AUTO: px4_custom_mode(4, 4),
                  Mode.RTL: px4_custom_mode(4, 5), Mode.LOITER: px4_custom_mode(4, 3),
                  Mode.OFFBOARD: px4_custom_mode(6)},
    home_item=False, guided_items=False,
    # OFFBOARD flies to a position-only setpoint
    position_target_modes=frozenset({Mode.OFFBOARD}), position_target_fields=frozenset({"latlon"}),
    position_target_frames=frozenset({_M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                      _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, _M.MAV_FRAME_GLOBAL}),
    position_target_position_only=True,
    reposition_mode=Mode.LOITER, rtl_at_mission_end=False,
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL,
    # fw_pos_control / navigator parameters; PX4 has no L1 period since NPFG: its path period is
    # NPFG_PERIOD, its damping NPFG_DAMPING; the acceptance radius NAV_ACC_RAD; the roll time
    # constant FW_R_TC, roll rate limit FW_R_RMAX. The model under them is still ArduPlane's.
    param_names={"AIRSPEED_CRUISE": "FW_AIRSPD_TRIM", "ROLL_LIMIT_DEG": "FW_R_LIM", "WP_LOITER_RAD": "NAV_LOITER_RAD",
                 "NAVL1_PERIOD": "NPFG_PERIOD", "NAVL1_DAMPING": "NPFG_DAMPING", "WP_RADIUS": "NAV_ACC_RAD",
                 "RLL2SRV_TCONST": "FW_R_TC", "RLL2SRV_RMAX": "FW_R_RMAX",
                 # its TECS: FW_T_CLMB_MAX, FW_T_SINK_MAX (fw_pos_control)
                 "TECS_CLMB_MAX": "FW_T_CLMB_MAX", "TECS_SINK_MAX": "FW_T_SINK_MAX"},
    param_error_replies=False,
    stream_periods_ms={_M.MAVLINK_MSG_ID_HEARTBEAT: 1000, _M.MAVLINK_MSG_ID_SYS_STATUS: 1000,
                       _M.MAVLINK_MSG_ID_MISSION_CURRENT: 1000, _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 250,
                       _M.MAVLINK_MSG_ID_ATTITUDE: 250},
)
PERSONALITIES = {p.name: p for p in (ARDUPLANE, PX4)}

# Streams an autopilot sends unasked, with their default periods (ms); None: sent on request only.
STREAMS = (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
           mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE)
REQUESTABLE = frozenset(STREAMS) | {mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}


class Packer:
    """MAVLink 2 bytes for one aircraft's messages, with its own sequence numbers; signed while
    the aircraft has a key (``key`` of its Autopilot), as ArduPilot signs everything it sends
    once GCS_Signing holds one."""

    def __init__(self, sysid: int, compid: int = 1):
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg, key: bytes | None = None, now_unix: float = 0.0, key_timestamp: int = 0) -> bytes:
        """``key_timestamp``: the initial_timestamp the key came with (SETUP_SIGNING), 0 for a
        key given at start. GCS_MAVLINK::load_signing_key starts signing "1 minute past the
        last recorded timestamp" (key.timestamp + 60 s), and update_signing_timestamp raises
        it to the GPS clock whenever that is later (the fake always has GPS time)."""
        if key is not None and self.mav.signing.secret_key != key:
            self.mav.signing.timestamp = 0
            sign_outgoing(self.mav, key, 0, now_unix)
            if key_timestamp:
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, key_timestamp + NEW_STREAM_WINDOW)
        elif key is None and self.mav.signing.sign_outgoing:
            self.mav.signing.sign_outgoing, self.mav.signing.secret_key = False, None
        return pack_frame(self.mav, msg)


@dataclass
class Stream:
    interval_ms: int                    # 0: off
    default_ms: int
    next_ms: int = 0


@dataclass
class Target:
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


class Autopilot:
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
        self.target: Target | None = None
        # the AUTO leg's start (Plane::set_next_WP): prev_WP_loc and auto_state.crosstrack
        self._leg_start: tuple = (self.lat, self.lon, False)
        self._turn_angle_key, self._turn_angle = None, 90.0
        self.guided_alt_rel: float | None = None        # the last GUIDED altitude-only target
        self.vz = 0.0                                   # m/s up over the last sub-step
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

    # ======================================================================================
    # flight
    # ======================================================================================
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
        lat, lon, hdg, dist = self.flight.step(self.lat, self.lon, self.heading, self._nav(), dt, self.geod)
        self.turn_rate = self.flight.turn_rate
        self.alt_target = self._alt_target()
        self.alt_rel, self.vz = self.flight.climb(self.alt_rel, self.alt_target, dt)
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
            if not self.flight.reached(self.lat, self.lon, self._leg(item), self.geod):
                return
            self.stats["waypoints_reached"] += 1
            self._events.append(mavlink.MAVLink_mission_item_reached_message(item.seq))
            nxt = self._first_nav(item.seq + 1)
            if nxt is None:
                self._mission_end()
                return
            self.current_seq = nxt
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

    def _mission_end(self) -> None:
        self.mission_complete = True
        last = self._last_nav_item()
        if self.personality.rtl_at_mission_end:
            self._enter(Mode.RTL)
            self._events.append(_statustext(mavlink.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL"))
        else:
            # PX4 holds (loiters) at the last mission waypoint, still in mission mode.
            if last is not None:
                self.target = Target(last.lat, last.lon)
            else:
                self.target = Target(self.lat, self.lon)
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
        here = Target(self.lat, self.lon, alt=self.alt_rel)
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
            # Plane::do_RTL: home (no rally points), circled at RTL_RADIUS (0: WP_LOITER_RAD), at
            # RTL_ALTITUDE (default ALT_HOLD_HOME, 100 m above home)
            self.target = Target(self.home[0], self.home[1], alt=100.0)
        else:
            self.target = None
        if mode == Mode.OFFBOARD and self._last_setpoint is not None:
            _, lat, lon = self._last_setpoint
            self.target = Target(lat, lon)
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
        self.target = Target(lat, lon, radius, ccw, alt, (self.lat, self.lon), offset)

    # ======================================================================================
    # messages out
    # ======================================================================================
    def _telemetry(self, msgid: int):
        if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return self._global_position_int()
        if msgid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return self._attitude()
        if msgid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if msgid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position()
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        raise KeyError(msgid)

    def _heartbeat(self):
        base = self.personality.base_mode(self.mode)
        if not self.armed:
            base &= ~mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # GCS_MAVLINK_Plane::vehicle_system_status: STANDBY on the ground, disarmed
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, self.personality.autopilot, base,
            self.personality.custom_modes[self.mode],
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY, 3)

    def _global_position_int(self):
        v = self.flight.speed if self.armed else 0.0
        h = math.radians(self.heading)
        return mavlink.MAVLink_global_position_int_message(
            self.time_boot_ms(), int(round(self.lat * 1e7)), int(round(self.lon * 1e7)),
            int(round((self.home[2] + self.alt_rel) * 1000)), int(round(self.alt_rel * 1000)),
            int(round(v * math.cos(h) * 100)), int(round(v * math.sin(h) * 100)), int(round(-self.vz * 100)),
            int(round(self.heading * 100)) % 36000)

    def _attitude(self):
        omega = math.radians(self.turn_rate)
        roll = math.radians(self.flight.roll_deg)
        yaw = math.radians(float(geo.wrap180(self.heading)))
        return mavlink.MAVLink_attitude_message(self.time_boot_ms(), roll, 0.0, yaw, 0.0, 0.0, omega)

    def _sys_status(self):
        sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
        return mavlink.MAVLink_sys_status_message(sensors, sensors, sensors, 150, BATTERY_MV, -1, -1,
                                                  0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _mission_current(self):
        items = self.mission.items
        total = max(len(items) - (1 if self.personality.home_item else 0), 0)
        if self._first_nav(0) is None:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self.mission_complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.mode == Mode.AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_PAUSED
        seq = self.current_seq if self.current_seq is not None else 0
        return mavlink.MAVLink_mission_current_message(seq, total, state, 1 if self.mode == Mode.AUTO else 2)

    def _home_position(self):
        lat, lon, amsl = self.home
        return mavlink.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_boot_ms() * 1000)

    def _autopilot_version(self):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        return mavlink.MAVLink_autopilot_version_message(
            caps, self.personality.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid, [0] * 18)

    def _command_ack(self, msg, command: int, result: int):
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    # ======================================================================================
    # messages in
    # ======================================================================================
    def _on_heartbeat(self, msg, now):
        self.stats["gcs_heartbeats"] += 1
        return []

    def _on_timesync(self, msg, now):
        if msg.tc1 != 0:
            return []                                 # a reply to a request we never make
        ns = (self.boot_ms * 1_000_000 + int(round((now - self._t0) * 1e9)))
        return [mavlink.MAVLink_timesync_message(ns, msg.ts1)]

    def _on_set_mode(self, msg, now):
        result = self._set_mode_common(msg.base_mode, msg.custom_mode, now)
        # ArduPilot acks SET_MODE with a COMMAND_ACK whose command is the message id (11).
        return [self._command_ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, result)]

    def _on_command(self, msg, now):
        self.stats["commands"] += 1
        is_int = msg.get_type() == "COMMAND_INT"
        result, extra = self._command(msg, is_int, now)
        if result == mavlink.MAV_RESULT_UNSUPPORTED:
            self.stats["unsupported"] += 1
        return [self._command_ack(msg, msg.command, result)] + extra

    def _command(self, msg, is_int: bool, now: float) -> tuple[int, list]:
        c = msg.command
        M = mavlink
        if c == M.MAV_CMD_DO_SET_MODE:
            custom = int(msg.param2)
            if self.personality.autopilot == M.MAV_AUTOPILOT_PX4:
                custom = px4_custom_mode(int(msg.param2), int(msg.param3))
            return self._set_mode_common(int(msg.param1), custom, now), []
        if c == M.MAV_CMD_MISSION_START:
            return (M.MAV_RESULT_ACCEPTED if self.set_mode(Mode.AUTO, now) else M.MAV_RESULT_FAILED), []
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return (M.MAV_RESULT_ACCEPTED if self.set_mode(Mode.RTL, now) else M.MAV_RESULT_FAILED), []
        if c == M.MAV_CMD_NAV_LOITER_UNLIM:
            return (M.MAV_RESULT_ACCEPTED if self.set_mode(Mode.LOITER, now) else M.MAV_RESULT_FAILED), []
        if c == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            return (M.MAV_RESULT_ACCEPTED if self._set_current(int(msg.param1)) else M.MAV_RESULT_FAILED), \
                [self._mission_current()]
        if c == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg, is_int, now), []
        if c == M.MAV_CMD_DO_FENCE_ENABLE and self.fence is not None:
            return self.fence.do_fence_enable(float(msg.param1)), []
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(msg.param1)
            if msgid not in REQUESTABLE:
                return M.MAV_RESULT_FAILED, []
            return M.MAV_RESULT_ACCEPTED, [self._telemetry(msgid)]
        if c == M.MAV_CMD_GET_HOME_POSITION:
            return M.MAV_RESULT_ACCEPTED, [self._home_position()]
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return M.MAV_RESULT_ACCEPTED, [self._autopilot_version()]
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(msg.param1), float(msg.param2)), []
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            # GCS_MAVLINK::handle_command_component_arm_disarm: arming an armed aircraft, or
            # disarming a disarmed one, is ACCEPTED; arming a disarmed one arms it (the fake has
            # no arming checks: ARMING_CHECK 0) and it flies from there; disarming in the air is
            # refused (the fake is in the air whenever it is armed)
            if msg.param1 == 1:
                self.armed = True
                return M.MAV_RESULT_ACCEPTED, []
            if msg.param1 == 0:
                return (M.MAV_RESULT_FAILED if self.armed else M.MAV_RESULT_ACCEPTED), []
            return M.MAV_RESULT_UNSUPPORTED, []
        return M.MAV_RESULT_UNSUPPORTED, []

    def _set_interval(self, msgid: int, interval_us: float) -> int:
        s = self.streams.get(msgid)
        if s is None:
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            s.interval_ms = 0
        elif interval_us == 0:
            s.interval_ms = s.default_ms
        else:
            s.interval_ms = max(int(round(interval_us / 1000.0)), STEP_MS)
        s.next_ms = self.t_ms + (s.interval_ms or 0)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- parameters ---------------------------------------------------------------------------
    def _default_params(self) -> dict:
        """The airframe's parameters (ArduPlane's names) under this autopilot's names, in order."""
        names = self.personality.param_names
        return {names[n]: float(v) for n, v in self.flight.params.items() if n in names}

    def _param_value(self, name: str):
        index = list(self.params).index(name)
        return mavlink.MAVLink_param_value_message(name.encode(), float(self.params[name]),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _on_param_request_read(self, msg, now):
        # GCS_MAVLINK::param_io_timer: by index, or by name when param_index is -1; an unknown
        # one is answered with PARAM_ERROR(MAV_PARAM_ERROR_DOES_NOT_EXIST) (send_param_error)
        names = list(self.params)
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else None
        else:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            name = name.rstrip("\x00")
        if name in self.params:
            return [self._param_value(name)]
        if not self.personality.param_error_replies:
            return []
        return [mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    (name or "").encode()[:16], msg.param_index,
                                                    mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)]

    def _on_param_request_list(self, msg, now):
        return [self._param_value(n) for n in self.params]

    def _on_param_set(self, msg, now):
        # handle_param_set: an unknown name is refused (PARAM_ERROR); a set one is echoed
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.params or not math.isfinite(msg.param_value):
            return [] if not self.personality.param_error_replies else [
                mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16],
                                                    -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)]
        self.params[name] = float(msg.param_value)
        # the airframe flies by it from the next sub-step on (the easystar's kinematics do not
        # depend on its parameters)
        own = {mine: theirs for theirs, mine in self.personality.param_names.items()}
        if name in own:
            self.flight.params[own[name]] = self.params[name]
        return [self._param_value(name)]

    def _on_setup_signing(self, msg, now):
        # GCS_MAVLINK::handle_setup_signing (GCS_Signing.cpp): refused while armed ("setting up
        # signing key when armed generally not useful / possibly not a good idea"), with this
        # STATUSTEXT; otherwise it stores the key and initial_timestamp and load_signing_key
        # activates them at once on every link, where an all-zero key with timestamp 0
        # disables signing. Nothing acknowledges it: a GCS sees it took by the frames that follow
        # (signed, or no longer signed). Without a key held any sender may set one (an unkeyed
        # link accepts every frame, signed or not); with a key held this frame was checked in
        # handle(): only a sender signing with that key can change or clear it.
        if self.armed:
            return [_statustext(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")]
        key = bytes(msg.secret_key)
        if not any(key) and msg.initial_timestamp == 0:
            self.set_key(None)
        else:
            self.set_key(key, msg.initial_timestamp)
        self.stats["signing_setups"] = self.stats.get("signing_setups", 0) + 1
        return []

    # GCS_MAVLINK::handle_request_data_stream: the old stream groups, no acknowledgement;
    # STREAM_POSITION carries MSG_LOCATION (GLOBAL_POSITION_INT), STREAM_EXTRA1 ATTITUDE.
    _DATA_STREAMS = {mavlink.MAV_DATA_STREAM_POSITION: (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
                     mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,)}

    def _on_request_data_stream(self, msg, now):
        if msg.start_stop not in (0, 1):
            return []                                 # neither start nor stop: ignored
        hz = msg.req_message_rate if msg.start_stop == 1 else 0
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            ids = [i for ids in self._DATA_STREAMS.values() for i in ids]
        else:
            ids = self._DATA_STREAMS.get(msg.req_stream_id, ())
        for msgid in ids:
            # a rate of 0 stops the stream (ArduPilot: interval 0 for the stream's messages)
            self._set_interval(msgid, 1e6 / hz if hz > 0 else -1)
        return []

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

    def _reposition(self, msg, is_int: bool, now: float) -> int:
        M = mavlink
        if is_int:
            if msg.frame not in GLOBAL_FRAMES:
                return M.MAV_RESULT_DENIED
            lat, lon = msg.x / 1e7, msg.y / 1e7
        else:
            # COMMAND_LONG carries degrees in param5/6 (ArduPilot converts it to COMMAND_INT).
            lat, lon = float(msg.param5), float(msg.param6)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            return M.MAV_RESULT_DENIED                # check_latlng / Location::sanitize
        if self.fence is not None and not self.fence.destination_ok(lat, lon):
            return M.MAV_RESULT_DENIED                # check_destination_within_fence
        change_mode = int(msg.param2) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        mode = self.personality.reposition_mode
        if not change_mode and self.mode != mode:
            return M.MAV_RESULT_FAILED
        if self.mode != mode:
            self.set_mode(mode, now)
        radius = msg.param3 if (not math.isnan(msg.param3) and msg.param3 > 0) else None
        # yaw param: non-zero loiters CCW (loiter_ccw), else the default direction (set_guided_WP)
        ccw = None if (math.isnan(msg.param4) or msg.param4 == 0) else True
        # the point's altitude in its frame (COMMAND_INT z, COMMAND_LONG param7), above home
        z = float(msg.z if is_int else msg.param7)
        frame = msg.frame if is_int else mavlink.MAV_FRAME_GLOBAL
        alt = None if math.isnan(z) else z - (self.home[2] if frame in _AMSL_FRAMES else 0.0)
        self._guide_to(lat, lon, radius, ccw, alt)
        return M.MAV_RESULT_ACCEPTED

    def _on_mission(self, msg, now):
        kind = msg.get_type()
        if self.fence is not None and getattr(msg, "mission_type", 0) == mavlink.MAV_MISSION_TYPE_FENCE \
                and kind != "MISSION_CLEAR_ALL":
            return self.fence.server.handle(msg, now)        # MissionItemProtocol_Fence
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and msg.current in (2, 3):
            return self._guided_item(msg)
        if kind == "MISSION_CLEAR_ALL":
            if getattr(msg, "mission_type", 0) != mavlink.MAV_MISSION_TYPE_MISSION:
                return [mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
            # MissionItemProtocol::handle_mission_clear_all: refused mid-upload, and AP_Mission::clear
            # refuses while the mission is running.
            if self.mission.receiving or (self.mode == Mode.AUTO and not self.mission_complete):
                return [mission_ack(msg, mavlink.MAV_MISSION_ERROR)]
            self.mission.clear([self._home_item()] if self.personality.home_item else [])
            return [mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
        if kind == "MISSION_SET_CURRENT":
            # GCS_MAVLINK::handle_mission_set_current: only when AP_Mission::set_current_cmd
            # succeeds (it refuses an index >= num_commands) is MISSION_CURRENT sent, carrying
            # exactly the requested seq ("Some GCSs use the fact we return exactly the same
            # mission sequence number in this packet as an ACK"); a refusal sends nothing
            if not self._set_current(msg.seq):
                return []
            cur = self._mission_current()
            cur.seq = int(msg.seq)
            return [cur]
        return self.mission.handle(msg, now)

    def _guided_item(self, msg):
        if not self.personality.guided_items:
            # PX4 has no guided item: an item outside a transfer is ignored with a warning.
            return [_statustext(mavlink.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: No transfer")]
        item = Item.from_msg(msg)
        check = item.check()
        if check != mavlink.MAV_MISSION_ACCEPTED:
            return [mission_ack(msg, check)]
        if msg.current == 3:
            return [mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)]   # altitude change: we fly level
        if self.mode != Mode.GUIDED or item.frame not in GLOBAL_FRAMES:
            return [mission_ack(msg, mavlink.MAV_MISSION_ERROR)]
        self._guide_to(item.lat, item.lon, alt=self._item_alt(item))
        return [mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)]

    def _on_position_target(self, msg, now):
        pers = self.personality
        mask = msg.type_mask
        position_only = not (mask & _POS_XY) and (mask & _VEL_ACC) == _VEL_ACC
        lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
        if "latlon" in pers.position_target_fields:
            # PX4: a setpoint counts (keeps OFFBOARD alive) whatever the mode, if it is one we fly
            if (not position_only or msg.coordinate_frame not in pers.position_target_frames
                    or not (-90 <= lat <= 90 and -180 <= lon <= 180)):
                self.stats["rejected_setpoints"] += 1
                return []
            self._last_setpoint = (now, lat, lon)
        if self.mode not in pers.position_target_modes:
            self.stats["rejected_setpoints"] += 1     # GCS_MAVLINK_Plane: "don't screw up failsafes"
            return []
        if msg.coordinate_frame not in pers.position_target_frames:
            self.stats["rejected_setpoints"] += 1
            return [_statustext(mavlink.MAV_SEVERITY_WARNING, "Invalid coord frame in SET_POSITION_TARGET_GLOBAL_INT")]
        if pers.position_target_position_only and not position_only:
            self.stats["rejected_setpoints"] += 1
            return []
        if "latlon" in pers.position_target_fields:
            self._guide_to(lat, lon, alt=None if mask & _POS_Z else
                           float(msg.alt) - (self.home[2] if msg.coordinate_frame in _AMSL_FRAMES else 0.0))
        if "alt" in pers.position_target_fields and not mask & _POS_Z:
            # handle_change_alt_request: next_WP_loc's altitude, from the message's frame
            amsl = msg.coordinate_frame in _AMSL_FRAMES
            self.guided_alt_rel = float(msg.alt) - (self.home[2] if amsl else 0.0)
            self.stats["altitude_targets"] += 1
            if self.target is not None and "latlon" not in pers.position_target_fields:
                self.target = Target(self.target.lat, self.target.lon, self.target.radius, self.target.ccw,
                                     self.guided_alt_rel)
        return []

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "TIMESYNC": _on_timesync,
        "SET_MODE": _on_set_mode,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "MISSION_COUNT": _on_mission,
        "MISSION_ITEM_INT": _on_mission,
        "MISSION_ITEM": _on_mission,
        "MISSION_REQUEST_LIST": _on_mission,
        "MISSION_REQUEST_INT": _on_mission,
        "MISSION_REQUEST": _on_mission,
        "MISSION_ACK": _on_mission,
        "MISSION_CLEAR_ALL": _on_mission,
        "MISSION_SET_CURRENT": _on_mission,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_position_target,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
        "SETUP_SIGNING": _on_setup_signing,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_SET": _on_param_set,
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


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0)
