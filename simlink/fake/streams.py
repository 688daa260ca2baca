"""The fake autopilot's messages out: its telemetry streams and their rates, and the packer.

HEARTBEAT, SYS_STATUS, MISSION_CURRENT, GLOBAL_POSITION_INT and ATTITUDE are sent unasked at
their personality's periods; SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change them, and
REQUEST_MESSAGE sends HOME_POSITION or AUTOPILOT_VERSION once (ArduPilot's GCS_MAVLINK streams).
``StreamsMixin`` is part of :class:`simlink.fake.autopilot.Autopilot`: it reads and writes the
autopilot's state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.codec import pack_frame
from groundstation.mav.signing import NEW_STREAM_WINDOW, sign_outgoing

from simlink.fake.navigation import STEP_MS
from simlink.fake.personalities import Mode

GRAVITY = 9.80665
BATTERY_MV = 12600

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


# each stream's message, by the method that builds it
_SENDERS = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: "_heartbeat", mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "_global_position_int",
            mavlink.MAVLINK_MSG_ID_ATTITUDE: "_attitude", mavlink.MAVLINK_MSG_ID_SYS_STATUS: "_sys_status",
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: "_mission_current", mavlink.MAVLINK_MSG_ID_HOME_POSITION: "_home_position",
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "_autopilot_version"}


class StreamsMixin:
    """Telemetry out (a part of Autopilot)."""

    def _telemetry(self, msgid: int):
        return getattr(self, _SENDERS[msgid])()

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
