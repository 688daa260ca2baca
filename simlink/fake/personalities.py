"""The fake autopilot's personalities: what differs between ArduPlane and PX4, as data.

Each :class:`Personality` is one autopilot's table: its flight modes and their custom-mode
numbers, how it is steered (guided items, DO_REPOSITION, position targets), its stream rates and
parameter names. The autopilot (``simlink.fake.autopilot``) reads the table, never the
autopilot's name. Each entry cites the autopilot function it follows.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink


from simlink.fake import airframe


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
    # NAV_TAKEOFF flown as ArduPlane's do_takeoff / verify_takeoff (simlink.fake.takeoff) when the
    # airframe has a takeoff fit; False: flown as a waypoint (PX4's fixed-wing takeoff,
    # FixedwingPositionControl::control_auto_takeoff, is not modelled)
    takeoff: bool = False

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
    takeoff=True,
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
