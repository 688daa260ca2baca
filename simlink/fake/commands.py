"""The fake autopilot's messages in: commands, mode changes, GUIDED targets, the mission.

Every COMMAND_LONG and COMMAND_INT gets a COMMAND_ACK, MAV_RESULT_UNSUPPORTED for what is not
modelled; GUIDED targets arrive as MISSION_ITEM_INT current=2 (GCS_MAVLINK::handle_mission_item),
DO_REPOSITION (GCS_MAVLINK_Plane::handle_command_int_do_reposition) or PX4's
SET_POSITION_TARGET_GLOBAL_INT in OFFBOARD. ``CommandsMixin`` is part of
:class:`simlink.fake.autopilot.Autopilot`; each rule cites the function it follows.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink


from simlink.fake.mission_server import GLOBAL_FRAMES, Item
from simlink.fake.mission_server import ack as mission_ack

from simlink.fake.navigation import _AMSL_FRAMES, GuidedTarget, _statustext
from simlink.fake.personalities import Mode, px4_custom_mode
from simlink.fake.streams import REQUESTABLE

# SET_POSITION_TARGET_GLOBAL_INT type_mask bits (POSITION_TARGET_TYPEMASK)
_POS_XY = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
_VEL_ACC = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_POS_Z = mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE


class CommandsMixin:
    """Messages in (a part of Autopilot)."""

    def _command_ack(self, msg, command: int, result: int):
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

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
                self.target = GuidedTarget(self.target.lat, self.target.lon, self.target.radius, self.target.ccw,
                                     self.guided_alt_rel)
        return []
