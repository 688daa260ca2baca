"""The vehicle side of the MAVLink mission protocol, sans-IO, answered as ArduPilot answers it.

``MissionServer.handle(msg, now)`` takes a decoded pymavlink message and returns the messages to
send back; ``tick(now)`` returns re-requests and timeouts. No sockets, no clock of its own.

Behaviour follows ArduPilot's ``MissionItemProtocol`` (libraries/GCS_MAVLink):

* upload: MISSION_COUNT starts a transfer (``count`` above capacity: MAV_MISSION_NO_SPACE;
  ``count`` 0 completes at once); the vehicle asks for each item with the legacy
  MISSION_REQUEST, as ArduPilot's ``MissionItemProtocol::queued_request_send`` does
  (``mavlink_msg_mission_request_send``; ArduPilot PR #15067, which would have switched it to
  MISSION_REQUEST_INT, was closed unmerged to keep older GCSs working), or with
  MISSION_REQUEST_INT when built with ``legacy_requests=False`` (PX4), and re-asks when no
  item arrived for 1 s (``wp_recv_timeout_ms``); after 8 s without an item
  (``upload_timeout_ms``) it gives up with MISSION_ACK MAV_MISSION_OPERATION_CANCELLED;
  the last item is answered with MISSION_ACK MAV_MISSION_ACCEPTED;
* an item whose ``seq`` is not the one requested gets MAV_MISSION_INVALID_SEQUENCE, and the
  transfer carries on waiting for the right one (as ArduPilot: it only acks and returns);
* an item from another system or component than the one uploading gets MAV_MISSION_DENIED, and
  so does a second MISSION_COUNT from someone else mid-transfer (the uploader itself may
  restart);
* an item when no upload is in progress gets MAV_MISSION_ERROR (GCS_MAVLINK::handle_mission_item);
* download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT -> MISSION_ITEM_INT,
  MISSION_REQUEST (the float form) -> MISSION_ITEM (``MissionItemProtocol::handle_mission_request``
  converts with ``AP_Mission::convert_MISSION_ITEM_INT_to_MISSION_ITEM``); both are refused with
  MAV_MISSION_DENIED while an upload runs;
* a request for a ``seq`` past the end (``seq >= count``; seq 0, home, is always readable):
  ``MissionItemProtocol_Waypoints::get_item`` returns MAV_MISSION_INVALID_SEQUENCE, and
  ``MissionItemProtocol::handle_mission_request_int`` first "educate[s] the GCS on the actual
  size of the mission" with a MISSION_COUNT, then sends MISSION_ACK(INVALID_SEQUENCE);
  ``handle_mission_request`` (legacy) sends only the MISSION_ACK. This is ArduPilot master
  since PR #29223 (2025); before it, ``get_item`` sent the MISSION_COUNT for both forms and
  the ack carried MAV_MISSION_ERROR. A GCS must treat either as the end of its download;
* mission types other than MAV_MISSION_TYPE_MISSION get MAV_MISSION_UNSUPPORTED (this vehicle
  has no fence or rally store: GCS_MAVLINK answers so when it has no protocol for the type).

Guided items (``current`` = 2 or 3) are not part of the mission: the autopilot takes them before
they reach this server. MISSION_CLEAR_ALL and MISSION_SET_CURRENT depend on the flight mode and
are handled there too, through ``clear`` and the item list.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

UPLOAD_TIMEOUT_S = 8.0       # ArduPilot MissionItemProtocol::upload_timeout_ms
REQUEST_RETRY_S = 1.0        # ArduPilot wp_recv_timeout_ms (1000 + stream slowdown)
MAX_ITEMS = 724              # ArduPilot's mission capacity on a 16 kB storage board

# Frames whose x/y are latitude/longitude (checked like AP_Mission::mavlink_int_to_mission_cmd).
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
SUPPORTED_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
# Commands that carry a position which the vehicle flies to (a waypoint, for this aircraft).
NAV_POSITION_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LOITER_TO_ALT, mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF,
})


@dataclass(frozen=True)
class Item:
    """One mission item as MISSION_ITEM_INT carries it (x, y in 1e-7 degrees for global frames)."""
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0

    @classmethod
    def waypoint(cls, seq: int, lat: float, lon: float, alt: float,
                 frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT) -> "Item":
        return cls(seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                   int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt))

    @classmethod
    def from_msg(cls, msg) -> "Item":
        """From MISSION_ITEM_INT, or from MISSION_ITEM (float degrees) converted as ArduPilot does."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM" and msg.frame in GLOBAL_FRAMES:
            x, y = int(round(x * 1e7)), int(round(y * 1e7))
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, int(x), int(y), float(msg.z))

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    @property
    def is_nav_position(self) -> bool:
        return self.command in NAV_POSITION_COMMANDS and self.frame in GLOBAL_FRAMES

    def check(self) -> int:
        """MAV_MISSION_ACCEPTED, or the error ArduPilot's conversion would give this item."""
        if self.frame not in SUPPORTED_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if self.frame in GLOBAL_FRAMES and self.command in NAV_POSITION_COMMANDS:
            if not -900000000 <= self.x <= 900000000:
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not -1800000000 <= self.y <= 1800000000:
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        return mavlink.MAV_MISSION_ACCEPTED

    def to_int_msg(self, target_system: int, target_component: int,
                   mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION):
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
            mission_type)

    def to_float_msg(self, target_system: int, target_component: int,
                     mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION):
        x, y = (self.lat, self.lon) if self.frame in GLOBAL_FRAMES else (float(self.x), float(self.y))
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, x, y, self.z,
            mission_type)


def ack(msg, result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION):
    """MISSION_ACK addressed to the sender of ``msg`` (MissionItemProtocol::send_mission_ack)."""
    return mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)


class MissionServer:
    """Holds the mission items and runs transfers. ``on_change(items)`` fires after an upload."""

    def __init__(self, items: list[Item] | None = None, max_items: int = MAX_ITEMS, on_change=None,
                 legacy_requests: bool = True, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION):
        # MAV_MISSION_TYPE_MISSION, or _FENCE: ArduPilot runs one MissionItemProtocol per type
        # (MissionItemProtocol_Waypoints, MissionItemProtocol_Fence), each its own transfers
        self.mission_type = int(mission_type)
        self.items: list[Item] = [replace(it, seq=i) for i, it in enumerate(items or [])]
        self.max_items = max_items
        self.on_change = on_change
        self.legacy_requests = legacy_requests     # ArduPilot: MISSION_REQUEST; PX4: _INT
        self.receiving = False
        self._incoming: list[Item] = []
        self._count = 0
        self._dest = (0, 0)
        self._last_receive = 0.0
        self._last_request = 0.0
        self.uploads = 0          # completed uploads, for the summary
        # how much of the mission a GCS has read: every item below the highest it has asked for
        # (it asks in order), all of them once it closes a download with MISSION_ACK(ACCEPTED).
        # Bookkeeping only (the launch gate's: simlink.world.fleet), nothing is sent for it
        self.read_through = 0

    # -- the transfer state machine -------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if mission_type != self.mission_type:
            return [ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if kind == "MISSION_COUNT":
            return self._count_msg(msg, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, now)
        if kind == "MISSION_REQUEST_LIST":
            if self.receiving:
                return [ack(msg, mavlink.MAV_MISSION_DENIED, self.mission_type)]
            return [mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          len(self.items), self.mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.receiving:
                return [ack(msg, mavlink.MAV_MISSION_DENIED, self.mission_type)]
            if not 0 <= msg.seq < len(self.items):
                # MissionItemProtocol_Waypoints::get_item: INVALID_SEQUENCE; the INT handler
                # tells the GCS the real count first (handle_mission_request_int)
                refuse = [ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, self.mission_type)]
                if kind == "MISSION_REQUEST_INT":
                    return [mavlink.MAVLink_mission_count_message(
                        msg.get_srcSystem(), msg.get_srcComponent(), len(self.items),
                        self.mission_type)] + refuse
                return refuse
            item = self.items[msg.seq]
            self.read_through = max(self.read_through, int(msg.seq))
            if kind == "MISSION_REQUEST_INT":
                return [item.to_int_msg(msg.get_srcSystem(), msg.get_srcComponent(), self.mission_type)]
            return [item.to_float_msg(msg.get_srcSystem(), msg.get_srcComponent(), self.mission_type)]
        if kind == "MISSION_ACK":
            # the GCS closing a download: nothing is pending on our side
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                self.read_through = len(self.items)
            return []
        return []

    def _count_msg(self, msg, now: float) -> list:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.receiving and src != self._dest:
            return [ack(msg, mavlink.MAV_MISSION_DENIED, self.mission_type)]
        if msg.count > self.max_items:
            self.receiving = False
            return [ack(msg, mavlink.MAV_MISSION_NO_SPACE, self.mission_type)]
        if msg.count == 0:
            self.receiving = False
            self._replace([])
            return [ack(msg, mavlink.MAV_MISSION_ACCEPTED, self.mission_type)]
        self.receiving = True
        self._incoming = []
        self._count = msg.count
        self._dest = src
        self._last_receive = now
        return [self._request(now)]

    def _item(self, msg, now: float) -> list:
        if not self.receiving:
            return [ack(msg, mavlink.MAV_MISSION_ERROR, self.mission_type)]
        if msg.seq != len(self._incoming):
            return [ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, self.mission_type)]
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self._dest:
            return [ack(msg, mavlink.MAV_MISSION_DENIED, self.mission_type)]
        item = Item.from_msg(msg)
        result = item.check()
        if result != mavlink.MAV_MISSION_ACCEPTED:
            # ArduPilot abandons the upload when an item cannot be stored.
            self.receiving = False
            return [ack(msg, result, self.mission_type)]
        self._incoming.append(replace(item, current=0))
        self._last_receive = now
        if len(self._incoming) == self._count:
            self.receiving = False
            self._replace(self._incoming)
            self.uploads += 1
            return [ack(msg, mavlink.MAV_MISSION_ACCEPTED, self.mission_type)]
        return [self._request(now)]

    def _request(self, now: float):
        self._last_request = now
        # MissionItemProtocol::queued_request_send: mavlink_msg_mission_request_send
        make = (mavlink.MAVLink_mission_request_message if self.legacy_requests
                else mavlink.MAVLink_mission_request_int_message)
        return make(self._dest[0], self._dest[1], len(self._incoming), self.mission_type)

    def tick(self, now: float) -> list:
        if not self.receiving:
            return []
        if now - self._last_receive > UPLOAD_TIMEOUT_S:
            self.receiving = False
            return [mavlink.MAVLink_mission_ack_message(self._dest[0], self._dest[1],
                                                        mavlink.MAV_MISSION_OPERATION_CANCELLED,
                                                        self.mission_type)]
        if now - self._last_request > REQUEST_RETRY_S:
            return [self._request(now)]
        return []

    def next_deadline(self) -> float | None:
        if not self.receiving:
            return None
        return min(self._last_receive + UPLOAD_TIMEOUT_S, self._last_request + REQUEST_RETRY_S)

    # -- the store -----------------------------------------------------------------------
    def _replace(self, items: list[Item]) -> None:
        self.items = [replace(it, seq=i) for i, it in enumerate(items)]
        self.read_through = 0
        if self.on_change is not None:
            self.on_change(self.items)

    def load(self, items: list[Item]) -> None:
        """These items, renumbered, as a completed upload leaves them (a fleet's or a test's
        starting mission, without the transfer)."""
        self._replace(items)

    def clear(self, keep: list[Item] | None = None) -> None:
        """Remove every item (ArduPilot keeps home at seq 0: pass it as ``keep``)."""
        self._replace(list(keep or []))
