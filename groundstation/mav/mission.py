"""The MAVLink mission protocol, client side, for one vehicle: sans-IO.

In the manner of h11: a :class:`MissionClient` never touches a socket or a clock. The I/O loop
feeds it every message from its vehicle with ``on_message(msg, now)``, calls ``poll(now)``
regularly (every tick is enough; faster makes retries more punctual), and sends whatever
MAVLink messages either call returns. ``now`` is any monotonic time in seconds.

Three operations, one at a time (MAVLink allows one transfer per mission type at a time, and
ArduPilot enforces it: ``MissionItemProtocol::receiving`` locks out downloads during an upload):

- download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq) ->
  MISSION_ITEM_INT (or the deprecated MISSION_ITEM) ... -> our MISSION_ACK(ACCEPTED);
- upload: MISSION_COUNT -> the vehicle's MISSION_REQUEST_INT / MISSION_REQUEST(seq) -> our
  MISSION_ITEM_INT(seq) ... -> the vehicle's MISSION_ACK;
- set current: MISSION_SET_CURRENT, confirmed by a MISSION_CURRENT carrying that seq.

Timeouts and retry counts follow the mission-protocol spec (mavlink-devguide
services/mission.md, "Timeouts and Retries": 1500 ms default, 250 ms for mission items, at most
5 retries), the values QGroundControl's PlanManager uses (_ackTimeoutMilliseconds = 1500,
_retryTimeoutMilliseconds = 250, _maxRetryCount = 5). On a slow link a fixed 250 ms re-request
only multiplies duplicates and spends the retry budget before the first answer can arrive, so
every timeout here is also floored at a multiple of the round-trip time measured on this very
exchange (Karn's rule: only requests answered without a retry are timed).

ArduPilot facts this code relies on (libraries/GCS_MAVLink/MissionItemProtocol.cpp, AP_Mission):

- seq 0 of a mission is HOME: ``AP_Mission::read_cmd_from_storage`` answers index 0 with a
  NAV_WAYPOINT at ``ahrs.get_home()``, and ``get_item`` "always allow[s] HOME to be read". An
  upload must therefore carry a placeholder at seq 0 (QGC's ``sendHomePositionToVehicle``).
- During an upload ArduPilot asks for items with the legacy MISSION_REQUEST
  (``queued_request_send`` calls ``mavlink_msg_mission_request_send``) but stores MISSION_ITEM_INT
  natively; we always answer with MISSION_ITEM_INT (the spec: treat MISSION_REQUEST as
  MISSION_REQUEST_INT; MAVSDK does the same for ArduPilot).
- It re-requests an item after 1 s (``wp_recv_timeout_ms``) and gives up after 8 s
  (``upload_timeout_ms``) with MISSION_ACK(OPERATION_CANCELLED).
- An item whose seq is not the one it asked for (a duplicate we re-sent) is answered with
  MISSION_ACK(INVALID_SEQUENCE) but does NOT end the upload; QGC ignores those acks from
  ArduPilot for exactly this reason, and so do we.
- MISSION_SET_CURRENT is answered with MISSION_CURRENT(seq) ("Some GCSs use the fact we return
  exactly the same mission sequence number in this packet as an ACK").

Size: at the 600-line file limit: the item record, the client machine and its message
constructors are one protocol (mavlink-devguide services/mission.md) and are kept together.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.rtt import RttEstimator

MISSION = mavlink.MAV_MISSION_TYPE_MISSION

# Frames whose x/y are latitude/longitude. The non-_INT variants are what the deprecated
# MISSION_ITEM carries as float degrees; they map onto their _INT twins.
_FLOAT_TO_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
GLOBAL_FRAMES = frozenset(_FLOAT_TO_INT_FRAME) | frozenset(_FLOAT_TO_INT_FRAME.values())


def mission_result_name(code: int) -> str:
    """MAV_MISSION_RESULT enum name of a MISSION_ACK.type (e.g. 'MAV_MISSION_NO_SPACE')."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(int(code))
    return entry.name if entry is not None else f"MAV_MISSION_RESULT_{int(code)}"


def addressed_to(msg, system: int, component: int) -> bool:
    """Whether a message is for (system, component): its target fields, where it has them, are
    ours or 0, the broadcast address (mavlink-devguide routing: "0 ... broadcast")."""
    return (getattr(msg, "target_system", 0) in (0, system)
            and getattr(msg, "target_component", 0) in (0, component))


def set_current_message(target_system: int, target_component: int, seq: int):
    """MISSION_SET_CURRENT: the mission protocol's one way to move an aircraft to item seq."""
    return mavlink.MAVLink_mission_set_current_message(target_system, target_component, int(seq))


# ------------------------------------------------------------------------------------------
# The result: mission items
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MissionItem:
    """One mission item, as MISSION_ITEM_INT carries it, with lat/lon also in degrees.

    ``x``/``y`` are the raw int32 fields (degrees * 1e7 in global frames, unscaled otherwise);
    ``lat``/``lon`` are degrees, or None when the frame is not a global one (e.g. a DO_ command
    in MAV_FRAME_MISSION, where x/y are free parameters). ``is_home`` flags ArduPilot's seq 0.
    """

    seq: int
    frame: int
    command: int
    current: bool
    autocontinue: bool
    params: tuple[float, float, float, float]
    x: int
    y: int
    alt: float
    is_home: bool = False

    @property
    def lat(self) -> float | None:
        return self.x * 1e-7 if self.frame in GLOBAL_FRAMES else None

    @property
    def lon(self) -> float | None:
        return self.y * 1e-7 if self.frame in GLOBAL_FRAMES else None

    @property
    def is_nav_waypoint(self) -> bool:
        return self.command == mavlink.MAV_CMD_NAV_WAYPOINT

    @classmethod
    def from_message(cls, msg, home_at_seq0: bool) -> "MissionItem":
        """From MISSION_ITEM_INT, or the deprecated MISSION_ITEM (float degrees -> 1e7 ints)."""
        frame = int(msg.frame)
        if msg.get_type() == "MISSION_ITEM":
            # MISSION_ITEM's x/y are floats ("PARAM5 / local: x position, global: latitude"):
            # NaN or inf is no position and no integer (fuzzing found int(round(nan)) raising)
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                raise ValueError(f"item {msg.seq}: x/y {msg.x}/{msg.y} are not finite")
            if frame in _FLOAT_TO_INT_FRAME:
                x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
                frame = _FLOAT_TO_INT_FRAME[frame]
            else:
                # MAV_FRAME_MISSION and local frames: x/y are sent as-is (mission.md, "Frames")
                x, y = int(round(msg.x)), int(round(msg.y))
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            seq=int(msg.seq), frame=frame, command=int(msg.command),
            current=bool(msg.current), autocontinue=bool(msg.autocontinue),
            params=(float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
            x=x, y=y, alt=float(msg.z),
            is_home=home_at_seq0 and int(msg.seq) == 0,
        )

    def to_message(self, target_system: int, target_component: int, mission_type: int = MISSION):
        """The MISSION_ITEM_INT that uploads this item (as an item of ``mission_type``)."""
        p1, p2, p3, p4 = self.params
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            int(self.current), int(self.autocontinue), p1, p2, p3, p4,
            self.x, self.y, self.alt, mission_type)


@dataclass
class Mission:
    """A downloaded (or to-be-uploaded) mission: items in seq order, seq 0 first."""

    items: list[MissionItem]

    def __len__(self) -> int:
        return len(self.items)

    def waypoint_items(self, include_home: bool = False) -> list[MissionItem]:
        """The NAV_WAYPOINT items with a position, in order; HOME skipped unless asked for."""
        return [it for it in self.items
                if it.is_nav_waypoint and it.lat is not None and (include_home or not it.is_home)]

    def waypoints(self, include_home: bool = False) -> list[tuple[float, float, float]]:
        """(lat, lon, alt) of each NAV_WAYPOINT, in mission order."""
        return [(it.lat, it.lon, it.alt) for it in self.waypoint_items(include_home)]

    @property
    def home(self) -> MissionItem | None:
        return self.items[0] if self.items and self.items[0].is_home else None


def waypoint_mission(
    waypoints, *, home: tuple[float, float, float] | None = None, home_at_seq0: bool = True,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, acceptance_radius: float = 0.0,
) -> Mission:
    """A mission of NAV_WAYPOINTs from (lat, lon, alt) points, ready for upload.

    With ``home_at_seq0`` (ArduPilot) seq 0 is a HOME placeholder: ArduPilot never reads it back
    from storage (index 0 is always ahrs home), but the items after it must start at seq 1.
    Exactly one item is marked current, as MAVSDK's upload insists (``Result::CurrentInvalid``).
    """
    items: list[MissionItem] = []
    seq = 0
    if home_at_seq0:
        hlat, hlon, halt = home if home is not None else (waypoints[0][0], waypoints[0][1], 0.0)
        items.append(MissionItem(0, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                 True, True, (0.0, 0.0, 0.0, 0.0),
                                 int(round(hlat * 1e7)), int(round(hlon * 1e7)), float(halt), True))
        seq = 1
    for lat, lon, alt in waypoints:
        items.append(MissionItem(seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, seq == 0, True,
                                 (0.0, float(acceptance_radius), 0.0, 0.0),
                                 int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt)))
        seq += 1
    return Mission(items)


# ------------------------------------------------------------------------------------------
# The client
# ------------------------------------------------------------------------------------------
class Operation(enum.Enum):
    IDLE = "idle"
    DOWNLOAD = "download"
    UPLOAD = "upload"
    SET_CURRENT = "set-current"


class _Step(enum.Enum):
    NONE = 0
    AWAIT_COUNT = 1        # download: sent MISSION_REQUEST_LIST
    AWAIT_ITEM = 2         # download: sent MISSION_REQUEST_INT(_next)
    AWAIT_REQUEST = 3      # upload: sent MISSION_COUNT, waiting for the first request
    SENDING_ITEMS = 4      # upload: answering requests, waiting for more or the final ack
    AWAIT_CURRENT = 5      # set current: sent MISSION_SET_CURRENT


@dataclass
class TransferStats:
    """Counters over the life of one client, for the service's status and summary."""

    messages_sent: int = 0
    retries: int = 0
    stale_ignored: int = 0            # duplicated or out-of-order items/requests dropped
    invalid_sequence_ignored: int = 0  # ArduPilot's benign MISSION_ACK(INVALID_SEQUENCE)
    rtt_samples: list[float] = field(default_factory=list)


class MissionClient:
    """Mission transfers with one vehicle (``target_system``/``target_component``).

    Parameters: ``own_system``/``own_component`` are our ids (acks addressed elsewhere are
    ignored); ``timeout`` is the wait for MISSION_COUNT / the first MISSION_REQUEST / a
    MISSION_CURRENT; ``item_timeout`` the wait for each MISSION_ITEM during a download;
    ``max_retries`` re-sends per step before failing; ``rtt_factor`` floors every timeout at
    that many measured round trips; ``home_at_seq0`` flags seq 0 as HOME (ArduPilot; PX4 has
    no such item).

    State: ``operation``, ``done``, ``failed``, ``error`` (a sentence naming the cause, with
    the MAV_MISSION_RESULT name when the vehicle refused), ``progress`` (0..1), ``busy``,
    ``mission`` (the downloaded :class:`Mission`), ``current_seq`` (last MISSION_CURRENT seen).
    """

    def __init__(self, target_system: int, target_component: int = 1, *,
                 own_system: int = 255, own_component: int = 190,
                 timeout: float = 1.5, item_timeout: float = 0.25, max_retries: int = 5,
                 rtt_factor: float = 2.0, home_at_seq0: bool = True, rtt: RttEstimator | None = None,
                 mission_type: int = MISSION):
        # MAV_MISSION_TYPE_MISSION, or _FENCE for the geofence (the same protocol; its items
        # are fence vertices and circles, groundstation.mav.fence)
        self.mission_type = int(mission_type)
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.own_system = int(own_system)
        self.own_component = int(own_component)
        self.timeout = float(timeout)
        self.item_timeout = float(item_timeout)
        self.max_retries = int(max_retries)
        self.rtt_factor = float(rtt_factor)
        self.home_at_seq0 = bool(home_at_seq0)

        self.operation = Operation.IDLE
        self.done = False
        self.failed = False
        self.error: str | None = None
        self.progress = 0.0
        self.mission: Mission | None = None
        self.current_seq: int | None = None
        self.stats = TransferStats()
        # the vehicle's one round-trip estimate, shared with its command channel and TIMESYNC
        self.rtt = rtt if rtt is not None else RttEstimator()

        self._step = _Step.NONE
        self._deadline = math.inf
        self._retries = 0
        self._sent_at: float | None = None     # when the awaited request was first sent
        self._resent = False                   # Karn: no RTT sample from a retried request
        # download
        self._count = 0
        self._next = 0
        self._items: list[MissionItem] = []
        # upload
        self._upload: list[MissionItem] = []
        self._highest_requested = -1
        # set current
        self._want_seq = 0

    # -- public operations ------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self._step is not _Step.NONE

    @property
    def received(self) -> Mission | None:
        """The items of the download under way received so far (seq 0 up, in order), or None
        when none is under way: a slow link's download takes minutes (one round trip an item),
        but the item an aircraft is flying to is among the first."""
        if self.operation is not Operation.DOWNLOAD or not self.busy:
            return None
        return Mission(list(self._items))

    def start_download(self, now: float) -> list:
        self._begin(Operation.DOWNLOAD)
        self._items = []
        self._step = _Step.AWAIT_COUNT
        return self._send_fresh(self._request_list(), now, self.timeout)

    def start_upload(self, mission: Mission | list[MissionItem], now: float) -> list:
        items = list(mission.items if isinstance(mission, Mission) else mission)
        for i, it in enumerate(items):
            if it.seq != i:
                raise ValueError(f"upload items must be numbered 0..n-1 in order; item {i} has seq {it.seq}")
        self._begin(Operation.UPLOAD)
        self._upload = items
        self._highest_requested = -1
        self._step = _Step.AWAIT_REQUEST
        return self._send_fresh(self._count_msg(), now, self.timeout)

    def start_set_current(self, seq: int, now: float) -> list:
        self._begin(Operation.SET_CURRENT)
        self._want_seq = int(seq)
        self._step = _Step.AWAIT_CURRENT
        return self._send_fresh(self._set_current_msg(), now, self.timeout)

    @property
    def srtt(self) -> float | None:
        return self.rtt.srtt

    def observe_rtt(self, rtt: float) -> None:
        """A round trip measured elsewhere on this vehicle's link (TIMESYNC, say)."""
        self.rtt.sample(rtt, clean=True)

    def cancel(self, now: float, reason: str = "cancelled by the ground station") -> list:
        """Abandon the running transfer; the spec's cancel is MISSION_ACK(OPERATION_CANCELLED)."""
        if not self.busy:
            return []
        out = []
        if self.operation in (Operation.DOWNLOAD, Operation.UPLOAD):
            out.append(self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED))
        self._fail(reason)
        return self._count_out(out)

    # -- events -----------------------------------------------------------------------------
    def on_message(self, msg, now: float) -> list:
        """Feed one message received on the vehicle's link; returns messages to send."""
        if not self._from_target(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            self.current_seq = int(msg.seq)
            if self._step is _Step.AWAIT_CURRENT and int(msg.seq) == self._want_seq:
                self._rtt_sample(now)
                self.progress = 1.0
                self._finish()
            return []
        if not self.busy or not self._addressed_to_us(msg):
            return []
        if getattr(msg, "mission_type", MISSION) != self.mission_type:
            # a reply of another transfer (mission, fence, rally: QGC guards the same way)
            return []
        if kind == "MISSION_ACK":
            return self._on_ack(msg, now)
        if self.operation is Operation.DOWNLOAD:
            if kind == "MISSION_COUNT":
                return self._on_count(msg, now)
            if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                return self._on_item(msg, now)
        elif self.operation is Operation.UPLOAD:
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                return self._on_request(msg, now)
        return []

    def poll(self, now: float) -> list:
        """Retries and timeouts due at ``now``; returns messages to send."""
        if not self.busy or now < self._deadline:
            return []
        if self._retries >= self.max_retries:
            return self._give_up(now)
        self._retries += 1
        self.stats.retries += 1
        self._resent = True
        if self._step is _Step.AWAIT_COUNT:
            return self._resend(self._request_list(), now, self.timeout)
        if self._step is _Step.AWAIT_ITEM:
            # re-request the same item; a lost request and a lost item look alike from here
            return self._resend(self._request_item(self._next), now, self.item_timeout)
        if self._step is _Step.AWAIT_REQUEST:
            # no MISSION_REQUEST came back: the MISSION_COUNT (or the request) was lost.
            # ArduPilot restarts an upload from the same sysid on a repeated MISSION_COUNT.
            return self._resend(self._count_msg(), now, self.timeout)
        if self._step is _Step.SENDING_ITEMS:
            # The vehicle drives this phase and re-requests on its own (ArduPilot every 1 s);
            # we only wait, counting silence, as MAVSDK does in Step::SendItems.
            self._deadline = now + self._timeout(self.timeout)
            return []
        if self._step is _Step.AWAIT_CURRENT:
            return self._resend(self._set_current_msg(), now, self.timeout)
        return []

    # -- download ---------------------------------------------------------------------------
    def _on_count(self, msg, now):
        count = int(msg.count)
        if self._step is _Step.AWAIT_COUNT:
            self._rtt_sample(now)
            if count == 0:
                self.mission = Mission([])
                self.progress = 1.0
                self._finish()
                return self._count_out([self._ack(mavlink.MAV_MISSION_ACCEPTED)])
            self._count = count
            self._next = 0
            self._step = _Step.AWAIT_ITEM
            return self._send_fresh(self._request_item(0), now, self.item_timeout)
        if count != self._count:
            # ArduPilot sends MISSION_COUNT mid-download only "to educate the GCS" after a
            # request beyond the end (get_item): the mission changed under us.
            return self._fail_with_cancel(f"mission changed during download (count {self._count} -> {count})")
        self.stats.stale_ignored += 1    # duplicate answer to a retried REQUEST_LIST
        return []

    def _on_item(self, msg, now):
        if self._step is not _Step.AWAIT_ITEM:
            return []
        seq = int(msg.seq)
        if seq != self._next:
            self.stats.stale_ignored += 1
            if seq > self._next:
                # out of order (never asked for yet): the wanted one is lost; ask again now
                # rather than waiting out the timer. Older seqs are duplicates of retries and
                # are dropped silently, or every duplicate would breed another request.
                return self._resend(self._request_item(self._next), now, self.item_timeout)
            return []
        try:
            item = MissionItem.from_message(msg, self.home_at_seq0)
        except ValueError as exc:
            # an item that cannot be read is the end of this download, said and cancelled,
            # never a silently wrong mission (the core asks again later)
            return self._fail_with_cancel(f"unreadable mission item: {exc}")
        self._rtt_sample(now)
        self._items.append(item)
        self._next += 1
        self.progress = self._next / self._count
        if self._next == self._count:
            self.mission = Mission(self._items)
            self._finish()
            return self._count_out([self._ack(mavlink.MAV_MISSION_ACCEPTED)])
        return self._send_fresh(self._request_item(self._next), now, self.item_timeout)

    # -- upload -----------------------------------------------------------------------------
    def _on_request(self, msg, now):
        seq = int(msg.seq)
        # seq is a uint16 on the wire; a negative one (a message built in code) would index
        # the upload from its end (fuzzing found it), so it is refused like one past the end
        if not 0 <= seq < len(self._upload):
            return self._fail_with_cancel(
                f"vehicle requested item {seq} of a {len(self._upload)}-item upload")
        if seq > self._highest_requested:
            if self._highest_requested < 0:
                self._rtt_sample(now)
            self._highest_requested = seq
            self._retries = 0           # progress: a fresh retry budget, as QGC resets it
            self._resent = False
            self._sent_at = now
        else:
            self.stats.stale_ignored += 1   # the vehicle re-asked (its 1 s timer); answer again
        self._step = _Step.SENDING_ITEMS
        self.progress = (self._highest_requested + 1) / (len(self._upload) + 1)
        self._deadline = now + self._timeout(self.timeout)
        return self._count_out([self._upload[seq].to_message(self.target_system, self.target_component, self.mission_type)])

    def _on_ack(self, msg, now):
        result = int(msg.type)
        name = mission_result_name(result)
        if self.operation is Operation.UPLOAD:
            if result == mavlink.MAV_MISSION_ACCEPTED:
                if len(self._upload) == 0 or self._highest_requested == len(self._upload) - 1:
                    self.progress = 1.0
                    self._finish()
                else:
                    self._fail(f"vehicle accepted the upload after only {self._highest_requested + 1} "
                               f"of {len(self._upload)} items")
                return []
            if result == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                # ArduPilot answers a duplicate item this way and carries on (mission.md,
                # "ArduPilot ... A MISSION_ACK returning an error value (NACK) does not
                # terminate the upload"); QGC ignores these from ArduPilot too.
                self.stats.invalid_sequence_ignored += 1
                return []
            self._fail(f"vehicle refused the upload: {name}")
            return []
        if self.operation is Operation.DOWNLOAD:
            if result == mavlink.MAV_MISSION_ACCEPTED:
                return []      # not something a vehicle sends during a download
            self._fail(f"vehicle refused the download: {name}")
            return []
        return []

    # -- helpers ----------------------------------------------------------------------------
    def _begin(self, op: Operation):
        if self.busy:
            raise RuntimeError(f"a {self.operation.value} is already running")
        self.operation = op
        self.done = False
        self.failed = False
        self.error = None
        self.progress = 0.0
        self._retries = 0

    def _finish(self):
        self.done = True
        self._step = _Step.NONE
        self._deadline = math.inf

    def _fail(self, reason: str):
        self.failed = True
        self.error = reason
        self._step = _Step.NONE
        self._deadline = math.inf

    def _fail_with_cancel(self, reason: str) -> list:
        self._fail(reason)
        return self._count_out([self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)])

    def _give_up(self, now) -> list:
        waiting_for = {
            _Step.AWAIT_COUNT: "MISSION_COUNT",
            _Step.AWAIT_ITEM: f"mission item {self._next}",
            _Step.AWAIT_REQUEST: "the first MISSION_REQUEST",
            _Step.SENDING_ITEMS: (
                "the final MISSION_ACK (ArduPilot sends it once; download to verify)"
                if self._highest_requested == len(self._upload) - 1
                else f"a request after item {self._highest_requested}"),
            _Step.AWAIT_CURRENT: f"MISSION_CURRENT {self._want_seq}",
        }[self._step]
        reason = f"timeout waiting for {waiting_for} after {self._retries} retries"
        if self.operation in (Operation.DOWNLOAD, Operation.UPLOAD):
            # tell the vehicle we stopped, so it returns to idle (mission.md, "Canceling")
            return self._fail_with_cancel(reason)
        self._fail(reason)
        return []

    def _timeout(self, base: float) -> float:
        return self.rtt.floor(base, self.rtt_factor)

    def _send_fresh(self, msg, now, base) -> list:
        """Send the next request of the exchange: a new retry budget, timed for RTT."""
        self._retries = 0
        self._resent = False
        self._sent_at = now
        self._deadline = now + self._timeout(base)
        return self._count_out([msg])

    def _resend(self, msg, now, base) -> list:
        self._resent = True
        self._deadline = now + self._timeout(base)
        return self._count_out([msg])

    def _rtt_sample(self, now):
        # Karn's rule: a reply to a re-sent request is ambiguous, so it is not timed, except
        # to bootstrap: with no estimate yet, time it from the first send. That over-estimates
        # at worst, which only lengthens timeouts; without it a link slower than the base
        # timeout would never be measured at all.
        if self._sent_at is None or (self._resent and self.srtt is not None):
            return
        rtt = now - self._sent_at
        if rtt < 0:
            return
        self.stats.rtt_samples.append(rtt)
        self.rtt.sample(rtt, clean=not self._resent)
        self._sent_at = None

    def _count_out(self, out: list) -> list:
        self.stats.messages_sent += len(out)
        return out

    def _from_target(self, msg) -> bool:
        return (msg.get_srcSystem() == self.target_system
                and msg.get_srcComponent() == self.target_component)

    def _addressed_to_us(self, msg) -> bool:
        return addressed_to(msg, self.own_system, self.own_component)

    # -- message constructors ---------------------------------------------------------------
    def _request_list(self):
        return mavlink.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, self.mission_type)

    def _request_item(self, seq: int):
        return mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.mission_type)

    def _count_msg(self):
        return mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self._upload), self.mission_type)

    def _set_current_msg(self):
        return set_current_message(self.target_system, self.target_component, self._want_seq)

    def _ack(self, result: int):
        return mavlink.MAVLink_mission_ack_message(
            self.target_system, self.target_component, result, self.mission_type)
