"""MAVLink on the wire, ours: the one ``pack_frame``, and an encoder for every message the
ground station originates (guided targets, mode changes, STATUSTEXT, COLLISION).

The command forms these encode, and why each exists, are :mod:`groundstation.mav.commands`'s.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import alerts as alerts_mod
from groundstation.mav.commands import Target
from groundstation.mav.mission import MISSION


def pack_frame(mav: mavlink.MAVLink, msg) -> bytes:
    """One message as MAVLink 2 bytes from ``mav``'s system, with the next sequence number.
    pack() stamps the sequence number but, unlike MAVLink.send(), does not advance it; a
    receiver counts its losses from these (MAVLink serialization, "packet sequence")."""
    frame = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return frame


# SET_POSITION_TARGET_GLOBAL_INT.type_mask bits are "ignore" flags: keep x, y, z, ignore
# velocity, acceleration, yaw and yaw rate (0x0DF8, the usual position-only mask).
POSITION_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def encode_guided_item(target: Target, target_system: int, target_component: int = 1):
    """MISSION_ITEM_INT current=2: ArduPilot's guided waypoint (not stored in the mission)."""
    x, y, _ = target.key
    return mavlink.MAVLink_mission_item_int_message(
        target_system, target_component, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0,
        0.0, 0.0, 0.0, 0.0,            # hold, acceptance radius, pass radius, yaw: defaults
        x, y, float(target.alt), MISSION)


def encode_reposition(target: Target, target_system: int, target_component: int = 1):
    """COMMAND_INT MAV_CMD_DO_REPOSITION with the change-mode flag (enters GUIDED)."""
    x, y, _ = target.key
    return mavlink.MAVLink_command_int_message(
        target_system, target_component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
        -1.0,                                           # ground speed: -1 = default
        float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
        0.0,      # loiter radius: ArduPlane only applies a value > 0, so 0 keeps its own
        0.0,      # yaw: ArduPlane reads 0 (like NaN) as clockwise loiter; 0 is explicit
        x, y, float(target.alt))


def encode_position_target(target: Target, target_system: int, target_component: int = 1,
                           time_boot_ms: int = 0):
    """SET_POSITION_TARGET_GLOBAL_INT, position only, in the relative-altitude frame."""
    x, y, _ = target.key
    return mavlink.MAVLink_set_position_target_global_int_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY_TYPE_MASK,
        x, y, float(target.alt), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def encode_do_set_mode(custom_mode: int, target_system: int, target_component: int = 1,
                       confirmation: int = 0, params: tuple[float, float] | None = None):
    """COMMAND_LONG MAV_CMD_DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED. ``params`` is
    (param2, param3) as the autopilot reads them (AutopilotProfile.set_mode_params); by default
    the whole custom mode in param2, as ArduPilot reads it (_set_mode_common)."""
    p2, p3 = params if params is not None else (float(custom_mode), 0.0)
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE, min(int(confirmation), 255),
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), p2, p3, 0.0, 0.0, 0.0, 0.0)


def encode_set_mode(custom_mode: int, target_system: int):
    """The legacy SET_MODE message, for autopilots that refuse DO_SET_MODE."""
    return mavlink.MAVLink_set_mode_message(
        target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(custom_mode))


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE):
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)


def collision_message(threat: int, level, commanding: bool, t_cpa: float, alt_delta: float, miss: float,
                      adsb: bool = False):
    """MAVLink COLLISION (247) about one threat: ``id`` is its sysid (its ICAO address for
    ADS-B traffic), its source the message it is known by (GLOBAL_POSITION_INT, or
    ADSB_VEHICLE), the threat level LOW for an advisory, HIGH from a warning on (as
    AP_Avoidance grades by time and distance to the closest approach), and the action
    MOVE_HORIZONTALLY while the service steers one of the pair away, else REPORT."""
    Level = alerts_mod.Level
    tl = {Level.NONE: mavlink.MAV_COLLISION_THREAT_LEVEL_NONE, Level.ADVISORY: mavlink.MAV_COLLISION_THREAT_LEVEL_LOW}
    return mavlink.MAVLink_collision_message(
        mavlink.MAV_COLLISION_SRC_ADSB if adsb else mavlink.MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT, int(threat),
        mavlink.MAV_COLLISION_ACTION_MOVE_HORIZONTALLY if commanding and level is Level.RESOLUTION
        else mavlink.MAV_COLLISION_ACTION_REPORT,
        tl.get(level, mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH), float(t_cpa), float(alt_delta), float(miss))
