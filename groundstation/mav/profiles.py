"""What differs between autopilots, as data; and the mode tracker that reads their heartbeats.

An :class:`AutopilotProfile` is one autopilot's table: its custom_mode numbers, the mode each
command form flies a target in, the command forms it steers by (the first is its default),
and whether its mission has a home item 0. The hand-over machine (:mod:`groundstation.
handover`) is written once against this table; adding an autopilot is a new table.

ArduPlane (Mode::Number in ArduPlane/mode.h): MANUAL 0, AUTO 10, RTL 11, LOITER 12,
GUIDED 15. Targets: MISSION_ITEM_INT current=2 (GCS_MAVLINK::handle_mission_item, accepted
only in GUIDED) and DO_REPOSITION with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (GCS_MAVLINK_Plane::
handle_command_int_do_reposition enters GUIDED itself). Not SET_POSITION_TARGET_GLOBAL_INT:
GCS_MAVLINK_Plane::handle_set_position_target_global_int changes only the altitude, so it would
steer nothing. Home is mission item 0 (AP_Mission).

PX4 (px4_custom_mode.h): custom_mode = main mode << 16 | sub mode << 24; AUTO is main mode 4
with sub modes LOITER 3, MISSION 4, RTL 5; OFFBOARD is main mode 6. DO_REPOSITION with the
change-mode flag puts it in AUTO_LOITER flying to the point (Commander's handling of
VEHICLE_CMD_DO_REPOSITION; without the flag it answers UNSUPPORTED); SET_POSITION_TARGET_GLOBAL_
INT steers it in OFFBOARD only. PX4 missions have no home item.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.commands import CommandForm
from groundstation.mav.fence import FENCE_PARAMS, PX4_FENCE_PARAMS
from groundstation.mav.phase import PhaseModes


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's union px4_custom_mode: main mode in byte 2, sub mode in byte 3 of custom_mode."""
    return (int(main) << 16) | (int(sub) << 24)


@dataclass(frozen=True)
class AutopilotProfile:
    name: str
    autopilot: int                          # HEARTBEAT.autopilot (MAV_AUTOPILOT)
    auto: int                               # the mission mode a hand-back returns to
    hold: Mapping[CommandForm, int]         # the mode each command form flies its target in
    forms: tuple[CommandForm, ...]          # forms it steers by, its default first
    names: Mapping[int, str] = field(default_factory=dict)
    home_at_seq0: bool = True
    # how MAV_CMD_DO_SET_MODE carries a custom mode: ArduPilot reads all of it from param2
    # (GCS_MAVLINK::_set_mode_common); PX4 reads the main mode from param2 and the sub mode
    # from param3 (Commander::handle_command, VEHICLE_CMD_DO_SET_MODE)
    split_mode_params: bool = False
    # parameter name -> groundstation.mav.performance.Performance field: how it flies
    performance_params: Mapping[str, str] = field(default_factory=dict)
    # position-target setpoints re-sent this often while held (0: once per steer). PX4 refuses
    # OFFBOARD without a live stream and leaves it after COM_OF_LOSS_T; it wants more than 2 Hz
    setpoint_hz: float = 0.0
    # which modes are the mission, our hold, a takeoff or a landing (groundstation.mav.phase)
    phases: PhaseModes | None = None
    # parameter name -> groundstation.mav.fence.FenceParams field: its geofence's settings
    fence_params: Mapping[str, str] = field(default_factory=dict)

    def set_mode_params(self, mode: int) -> tuple[float, float]:
        """(param2, param3) of DO_SET_MODE for ``mode``."""
        if self.split_mode_params:
            return float((int(mode) >> 16) & 0xFF), float((int(mode) >> 24) & 0xFF)
        return float(mode), 0.0

    @property
    def default_form(self) -> CommandForm:
        return self.forms[0]

    def guided(self, form: CommandForm) -> int:
        """The mode this form's targets are flown in (ArduPlane: GUIDED for every form)."""
        return self.hold[CommandForm(form)]

    def ours(self, form: CommandForm) -> tuple[int, int]:
        """The modes this service puts an aircraft in: any other mode is someone else's."""
        return (self.guided(form), self.auto)

    def name_of(self, mode: int | None) -> str:
        if mode is None:
            return "unknown"
        return self.names.get(int(mode), f"mode {int(mode)}")

    @staticmethod
    def matches(reported: int | None, wanted: int) -> bool:
        return reported is not None and int(reported) == int(wanted)


ARDUPLANE = AutopilotProfile(
    "ArduPlane", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, auto=10,
    hold={f: 15 for f in CommandForm},
    # ArduPlane/mode.h: AUTO 10, GUIDED 15, TAKEOFF 13; QLAND 20, AUTOLAND 26 (landings of their
    # own; Plane::avoid_adsb_handle takes no action in QLAND); RTL 11 flies home and circles it
    # (ModeRTL::_enter -> Plane::do_RTL: calc_best_rally_or_home_location); LOITER 12 circles
    # where it was entered (ModeLoiter::_enter -> Plane::do_loiter_at_location: current_loc)
    phases=PhaseModes(mission=(10,), held=(15,), takeoff=(13,), landing=(20, 26), returning=(11,),
                      circling=(12,)),
    fence_params=FENCE_PARAMS,
    forms=(CommandForm.GUIDED_ITEM, CommandForm.REPOSITION),
    names=dict(mavutil.mode_mapping_apm), home_at_seq0=True,
    # ArduPlane/Parameters.cpp (AIRSPEED_CRUISE m/s, ROLL_LIMIT_DEG, WP_LOITER_RAD m since 4.5;
    # TRIM_ARSPD_CM and LIM_ROLL_CD before); AP_L1_Control.cpp NAVL1_PERIOD s; AP_TECS.cpp
    # TECS_CLMB_MAX, TECS_SINK_MAX m/s (the height demand's rate limits)
    performance_params={"AIRSPEED_CRUISE": "cruise_mps", "ROLL_LIMIT_DEG": "bank_limit_deg",
                        "WP_LOITER_RAD": "loiter_radius_m", "NAVL1_PERIOD": "nav_period_s",
                        # ModeRTL::update: RTL circles home at |RTL_RADIUS| (0: WP_LOITER_RAD)
                        "RTL_RADIUS": "rtl_radius_m",
                        "NAVL1_DAMPING": "nav_damping", "RLL2SRV_TCONST": "roll_tc_s",
                        "RLL2SRV_RMAX": "roll_rate_max_dps",
                        "TECS_CLMB_MAX": "climb_mps", "TECS_SINK_MAX": "sink_mps",
                        # AP_ADSB's ADSB_ICAO_ID: its own address, to know its own ADS-B report
                        "ADSB_ICAO_ID": "adsb_icao_id"})

PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_OFFBOARD = px4_mode(4, 3), px4_mode(4, 4), px4_mode(4, 5), px4_mode(6)
PX4 = AutopilotProfile(
    "PX4", mavlink.MAV_AUTOPILOT_PX4, auto=PX4_AUTO_MISSION,
    hold={CommandForm.REPOSITION: PX4_AUTO_LOITER, CommandForm.POSITION_TARGET: PX4_OFFBOARD,
          CommandForm.GUIDED_ITEM: PX4_OFFBOARD},
    forms=(CommandForm.REPOSITION, CommandForm.POSITION_TARGET),
    names={px4_mode(1): "MANUAL", px4_mode(2): "ALTCTL", px4_mode(3): "POSCTL",
           PX4_AUTO_LOITER: "AUTO_LOITER", PX4_AUTO_MISSION: "AUTO_MISSION", PX4_AUTO_RTL: "AUTO_RTL",
           PX4_OFFBOARD: "OFFBOARD"},
    home_at_seq0=False, split_mode_params=True, setpoint_hz=4.0,
    # px4_custom_mode.h: AUTO sub modes TAKEOFF 2, LAND 6, PRECLAND 9; the hold modes as above
    phases=PhaseModes(mission=(PX4_AUTO_MISSION,), held=(PX4_AUTO_LOITER, PX4_OFFBOARD),
                      takeoff=(px4_mode(4, 2),), landing=(px4_mode(4, 6), px4_mode(4, 9)),
                      returning=(PX4_AUTO_RTL,)),
    fence_params=PX4_FENCE_PARAMS,
    # fw_pos_control's FW_AIRSPD_TRIM m/s and FW_R_LIM deg; navigator's NAV_LOITER_RAD m; NPFG_PERIOD s;
    # FW_T_CLMB_MAX, FW_T_SINK_MAX m/s (its TECS)
    performance_params={"FW_AIRSPD_TRIM": "cruise_mps", "FW_R_LIM": "bank_limit_deg",
                        "NAV_LOITER_RAD": "loiter_radius_m", "NPFG_PERIOD": "nav_period_s",
                        "NPFG_DAMPING": "nav_damping", "FW_R_TC": "roll_tc_s",
                        "FW_T_CLMB_MAX": "climb_mps", "FW_T_SINK_MAX": "sink_mps"})

PROFILES = {p.autopilot: p for p in (ARDUPLANE, PX4)}


def profile_for(heartbeat_autopilot: int) -> AutopilotProfile:
    """The table for a HEARTBEAT.autopilot; ArduPilot's for any autopilot we have none for
    (the common MAVLink command set it uses is the one most others answer)."""
    return PROFILES.get(int(heartbeat_autopilot), ARDUPLANE)


class ModeTracker:
    """The vehicle's mode as its HEARTBEATs report it, plus what acks let us assume.

    * ``mode``/``mode_time``: the last HEARTBEAT.custom_mode (with CUSTOM_MODE_ENABLED set).
    * ``assume(mode)``: an accepted mode command; heartbeats sent before the change may still
      be in flight for ``grace`` seconds, during which ``in_mode`` trusts the ack.
    * ``doubt()``: the vehicle refused a target as it does outside GUIDED (MAV_MISSION_ERROR):
      whatever the last heartbeat said is stale, and ``known`` is False until a fresh one.
    """

    def __init__(self, profile: AutopilotProfile, grace: float = 3.0):
        self.profile = profile
        self.grace = float(grace)
        self.mode: int | None = None
        self.mode_time: float | None = None
        self._assumed: tuple[int, float] | None = None
        self._doubted_at: float | None = None

    def on_heartbeat(self, msg, now: float) -> bool:
        """Read a vehicle HEARTBEAT; False if it carries no custom mode (or is a GCS's)."""
        if msg.type == mavlink.MAV_TYPE_GCS or not (msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return False
        self.mode, self.mode_time = int(msg.custom_mode), now
        self._doubted_at = None
        if self._assumed is not None and self.profile.matches(self.mode, self._assumed[0]):
            self._assumed = None
        return True

    def assume(self, mode: int, now: float) -> None:
        self._assumed = (int(mode), now)

    def forget_assumed(self) -> None:
        self._assumed = None

    def doubt(self, now: float) -> None:
        self._assumed = None
        self._doubted_at = now

    @property
    def known(self) -> bool:
        return self.mode is not None and self._doubted_at is None

    def shows(self, wanted: int) -> bool:
        """The last heartbeat says so."""
        return self.profile.matches(self.mode, wanted)

    def in_mode(self, wanted: int, now: float) -> bool:
        """The heartbeat shows it, or an ack accepted it within the grace."""
        if self.shows(wanted):
            return True
        if self._assumed is not None:
            mode, since = self._assumed
            return mode == wanted and now - since <= self.grace
        return False

    def name(self) -> str:
        return self.profile.name_of(self.mode)
