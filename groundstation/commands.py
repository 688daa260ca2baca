"""Guided commands for one vehicle: encoders, tracked retries, and the GUIDED/AUTO hand-over.

Sans-IO, in the manner of h11 (see :mod:`groundstation.mission`): a :class:`GuidedController`
takes ``steer(target, now)``, ``release(mission_seq, now)``, ``on_message(msg, now)`` and
``poll(now)``, and each returns the list of MAVLink messages to send. It owns no socket and no
clock; ``now`` is a monotonic time in seconds supplied by the caller.

Three command forms carry a target point (lat, lon, alt above home), because autopilots differ:

- ``guided-item``: MISSION_ITEM_INT with current=2 in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT. ArduPilot
  (GCS_MAVLINK::handle_mission_item) treats current==2 as "a guided mode waypoint and not for the
  mission" and answers MISSION_ACK: ACCEPTED, or MAV_MISSION_ERROR when
  ``control_mode->handle_guided_request`` refuses, i.e. outside GUIDED. So this form needs the
  vehicle in GUIDED first.
- ``reposition``: COMMAND_INT MAV_CMD_DO_REPOSITION with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE.
  ArduPlane (GCS_MAVLINK_Plane::handle_command_int_do_reposition) switches to GUIDED itself when
  the flag is set, converts the point to an absolute altitude and answers COMMAND_ACK.
- ``position-target``: SET_POSITION_TARGET_GLOBAL_INT, position-only type_mask. It has no
  acknowledgement at all, so it is re-sent on every ``steer`` and counts as acknowledged only
  when the caller (or :meth:`GuidedController.observe_track`) sees the track turn toward it.
  Beware: ArduPlane's handle_set_position_target_global_int only honours the altitude (and only
  in GUIDED); this form is for PX4 OFFBOARD and builds that fly it laterally.

Mode changes use COMMAND_LONG MAV_CMD_DO_SET_MODE (base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
custom mode from a :class:`ModeTable`), acknowledged by COMMAND_ACK; when that says
MAV_RESULT_UNSUPPORTED the controller falls back, for good, to the legacy SET_MODE message, which
ArduPilot acknowledges with a COMMAND_ACK whose ``command`` is 11, SET_MODE's message id
(GCS_MAVLINK::handle_set_mode: "we are sending a command-ack for a message which is not a
command"). Either is also confirmed by HEARTBEAT.custom_mode. Re-sending a mode the vehicle is
already in is harmless: Plane::set_mode returns at once "if we are already in the correct mode".

Retries (command protocol, mavlink-devguide services/command.md): an unacknowledged command is
re-sent with exponential backoff up to a bounded number of attempts; COMMAND_LONG re-sends
increment ``confirmation`` as the spec prescribes (COMMAND_INT and MISSION_ITEM_INT have no such
field and are re-sent byte-for-byte). Every target is an absolute point, so a duplicate changes
nothing on the aircraft; a newer target supersedes an older pending one, which is then never
retried. Acks carry no request id: an ack that arrives after a newer target was sent is credited
to the newer one (the MAVLink protocol offers no way to tell them apart).

Hand-back to the mission: MISSION_SET_CURRENT(seq) first, while still in GUIDED, then
DO_SET_MODE AUTO. ArduPlane's ModeAuto::_exit stops the mission when it leaves AUTO, and
AP_Mission::set_current_cmd on a stopped mission loads that item "so that if the user resumes
the mission it will begin at the specified index"; ModeAuto then calls start_or_resume() on
entry (MIS_RESTART=0, the default, resumes). ArduPlane echoes MISSION_SET_CURRENT with
MISSION_CURRENT(seq). Switching to AUTO first would work too (set_current_cmd on a running
mission jumps at once), but the aircraft would briefly fly toward the item it left. The AUTO
request waits for that echo (or for MISSION_SET_CURRENT's retries to run out: then it goes to
AUTO anyway and reports it, since an aircraft left in GUIDED loiters). The hand-back is
confirmed by a MISSION_CURRENT carrying the seq and a HEARTBEAT in AUTO received after the AUTO
request went out; until then AUTO is asked for again, at most once per backoff cap.

Safety: nothing is commanded before the vehicle's first HEARTBEAT, nor while it is in a mode
other than AUTO or GUIDED (a failsafe RTL, the pilot's MANUAL...): the controller marks itself
``overridden`` and stays silent until a heartbeat shows AUTO or GUIDED again. After a
MAV_MISSION_ERROR (not in GUIDED) it waits for a fresh heartbeat before asking for GUIDED,
because the reason may be a pilot who just took the aircraft.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Mapping

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import geo
from .mission import mission_result_name

MISSION = mavlink.MAV_MISSION_TYPE_MISSION

# SET_POSITION_TARGET_GLOBAL_INT.type_mask bits are "ignore" flags: keep x, y, z, ignore
# velocity, acceleration, yaw and yaw rate (0x0DF8, the usual position-only mask).
POSITION_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def command_result_name(code: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(int(code))
    return entry.name if entry is not None else f"MAV_RESULT_{int(code)}"


# ------------------------------------------------------------------------------------------
# Forms, targets, modes
# ------------------------------------------------------------------------------------------
class CommandForm(str, enum.Enum):
    GUIDED_ITEM = "guided-item"
    REPOSITION = "reposition"
    POSITION_TARGET = "position-target"

    @property
    def needs_guided_mode(self) -> bool:
        """Whether the vehicle must already be in GUIDED (DO_REPOSITION enters it itself)."""
        return self is not CommandForm.REPOSITION

    @property
    def acknowledged(self) -> bool:
        return self is not CommandForm.POSITION_TARGET


@dataclass(frozen=True)
class Target:
    """An absolute point: degrees, and metres above home (the RELATIVE_ALT frames)."""

    lat: float
    lon: float
    alt: float

    def __post_init__(self):
        if not (-90.0 <= self.lat <= 90.0 and -180.0 <= self.lon <= 180.0) or not math.isfinite(self.alt):
            raise ValueError(f"target out of range: {self.lat}, {self.lon}, {self.alt}")

    @property
    def key(self) -> tuple[int, int, int]:
        """Identity as the wire carries it (1e-7 deg, cm): equal keys are the same command."""
        return (int(round(self.lat * 1e7)), int(round(self.lon * 1e7)), int(round(self.alt * 100)))


@dataclass(frozen=True)
class ModeTable:
    """An autopilot's custom_mode numbers. ArduPlane's are plain integers; a PX4 personality
    would supply its packed main/sub modes and, if needed, a ``matches`` that masks them."""

    name: str
    guided: int
    auto: int
    names: Mapping[int, str] = field(default_factory=dict)

    def name_of(self, mode: int | None) -> str:
        if mode is None:
            return "unknown"
        return self.names.get(int(mode), f"mode {int(mode)}")

    def matches(self, reported: int | None, wanted: int) -> bool:
        return reported is not None and int(reported) == int(wanted)


# ArduPlane's Mode::Number: AUTO = 10, GUIDED = 15 (the table pymavlink's mavutil keeps).
ARDUPLANE_MODES = ModeTable("ArduPlane", guided=15, auto=10, names=dict(mavutil.mode_mapping_apm))


# ------------------------------------------------------------------------------------------
# Encoders
# ------------------------------------------------------------------------------------------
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


def encode_target(form: CommandForm, target: Target, target_system: int,
                  target_component: int = 1, now: float = 0.0):
    form = CommandForm(form)
    if form is CommandForm.GUIDED_ITEM:
        return encode_guided_item(target, target_system, target_component)
    if form is CommandForm.REPOSITION:
        return encode_reposition(target, target_system, target_component)
    return encode_position_target(target, target_system, target_component, int(now * 1000))


def encode_do_set_mode(custom_mode: int, target_system: int, target_component: int = 1,
                       confirmation: int = 0):
    """COMMAND_LONG MAV_CMD_DO_SET_MODE; ArduPilot only honours custom modes (_set_mode_common)."""
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE, min(int(confirmation), 255),
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)


def encode_set_mode(custom_mode: int, target_system: int):
    """The legacy SET_MODE message, for autopilots that refuse DO_SET_MODE."""
    return mavlink.MAVLink_set_mode_message(
        target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(custom_mode))


# ------------------------------------------------------------------------------------------
# Retry policy and statistics
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RetryPolicy:
    """Exponential backoff: attempt n waits min(cap, base * multiplier**(n-1)) for its ack,
    floored at ``rtt_factor`` smoothed round trips so a slow link is not flooded; after
    ``max_attempts`` transmissions without an ack the command has failed (MAV_RESULT name
    'TIMEOUT'). MAVSDK re-sends a command 3 times at 0.5 s; the defaults are in that range."""

    base: float = 0.5
    cap: float = 4.0
    multiplier: float = 2.0
    max_attempts: int = 5
    rtt_factor: float = 2.0

    def timeout(self, attempt: int, srtt: float | None = None) -> float:
        t = min(self.cap, self.base * self.multiplier ** max(0, attempt - 1))
        if srtt is not None:
            t = max(t, self.rtt_factor * srtt)
        return t


def copies_for_loss(loss: float, want: float = 0.99, cap: int = 3, floor: float = 0.05) -> int:
    """How many back-to-back copies of each command transmission to send on a link losing
    ``loss`` of its packets, so that at least one arrives with probability ``want``: the least
    n with 1 - loss**n >= want, at most ``cap``, and 1 below ``floor``. Every command is
    idempotent (an absolute target, a mode, an item number), so a second copy that arrives
    changes nothing; it only saves the round trip (or two, at RTT-scaled timeouts) that a
    retry would cost. Copies are independent only if the loss is: a burst takes them all."""
    if not (loss >= floor):
        return 1
    if loss >= 1.0:
        return int(cap)
    return int(max(1, min(cap, math.ceil(math.log(1.0 - want) / math.log(loss)))))


@dataclass
class CommandStats:
    """What the summary reports per aircraft. ``sent`` counts distinct commands (a retry is
    not a new command); ``transmissions`` counts every message, retries included."""

    sent: int = 0
    acknowledged: int = 0
    failed: int = 0
    transmissions: int = 0
    retries: int = 0
    superseded: int = 0
    late_acks: int = 0      # acks credited to a superseded command (see _early_for)
    fallbacks: int = 0
    results: Counter = field(default_factory=Counter)
    last_ack_time: float | None = None
    last_rtt: float | None = None
    srtt: float | None = None
    rtt_min: float | None = None   # from unambiguous samples only

    def as_dict(self) -> dict:
        return {
            "sent": self.sent, "acknowledged": self.acknowledged, "failed": self.failed,
            "transmissions": self.transmissions, "retries": self.retries,
            "superseded": self.superseded, "late_acks": self.late_acks,
            "fallbacks": self.fallbacks,
            "results": dict(self.results), "last_ack_time": self.last_ack_time,
            "last_rtt": self.last_rtt, "srtt": self.srtt, "rtt_min": self.rtt_min,
        }


class Kind(enum.Enum):
    TARGET = "target"
    MODE = "mode"
    SET_CURRENT = "set-current"


@dataclass
class PendingCommand:
    """One command awaiting its acknowledgement."""

    kind: Kind
    label: str
    build: Callable[[int], object]   # attempt number (1-based) -> message; same content each time
    first_sent: float
    last_sent: float = -math.inf
    attempts: int = 1
    deadline: float = math.inf
    target: Target | None = None
    mode: int | None = None
    ack_command: int | None = None   # COMMAND_ACK.command that answers it
    copies: int = 1                  # copies in its last transmission (acks it may still earn)
    seq: int | None = None           # MISSION_SET_CURRENT
    resolved_at: float | None = None
    result: str | None = None


class ReleasePhase(enum.Enum):
    NONE = "none"
    SET_CURRENT = "set-current"
    MODE = "mode"


# ------------------------------------------------------------------------------------------
# The controller
# ------------------------------------------------------------------------------------------
class GuidedController:
    """Holds one vehicle in GUIDED on a target, and hands it back to AUTO.

    Constructor: ``target_system``, ``target_component`` (1, the autopilot); ``form`` (a
    :class:`CommandForm` or its string); ``modes`` (:data:`ARDUPLANE_MODES`); ``retry``
    (:class:`RetryPolicy`); ``own_system``/``own_component`` (acks addressed to others are
    ignored); ``mode_grace`` (s to trust an accepted mode change while heartbeats sent before it
    still arrive); ``track_tolerance_deg`` (how close the track's course must come to the
    bearing of a position-target to count as following it).

    State: ``holding`` (we hold it, in GUIDED or on the way), ``releasing``, ``released`` (the
    last hand-back is confirmed), ``overridden`` (a mode we did not ask for, e.g. a failsafe RTL
    or the pilot: we stop commanding until it is back in AUTO or GUIDED), ``mode`` (last
    HEARTBEAT custom_mode), ``mission_current``, ``flying_target`` (the last target the vehicle
    acknowledged or was seen following), ``stats``, ``interventions``, ``handbacks``,
    ``handback_errors``; ``drain_events()`` returns operator-readable notes.
    """

    def __init__(self, target_system: int, target_component: int = 1, *,
                 form: CommandForm | str = CommandForm.GUIDED_ITEM,
                 modes: ModeTable = ARDUPLANE_MODES, retry: RetryPolicy = RetryPolicy(),
                 own_system: int = 255, own_component: int = 190,
                 mode_grace: float = 3.0, track_tolerance_deg: float = 45.0, pipeline: bool = False):
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.form = CommandForm(form)
        self.modes = modes
        self.retry = retry
        self.own_system = int(own_system)
        self.own_component = int(own_component)
        self.mode_grace = float(mode_grace)
        self.track_tolerance_deg = float(track_tolerance_deg)
        # pipeline: send the target right behind the mode command instead of after its ack.
        # ModeGuided::_enter aims the aircraft at its present position, so until the target
        # arrives it circles where it is: a round trip of circling on a slow link, in traffic.
        # Behind the mode command on the same link, the target lands a few milliseconds after
        # it; if the mode command is lost, the target earns MAV_MISSION_ERROR and is re-sent.
        self.pipeline = bool(pipeline)
        # copies of every transmission (copies_for_loss); the caller sets it from the link's loss
        self.copies = 1

        self.mode: int | None = None
        self.mode_time: float | None = None
        self.mission_current: int | None = None
        self.mission_current_time: float | None = None
        self.holding = False
        self.releasing = False
        self.released = False
        self.overridden = False
        self.legacy_set_mode = False
        self.want_target: Target | None = None
        self.flying_target: Target | None = None
        self.flying_target_time: float | None = None
        self.stats = CommandStats()
        self.interventions = 0
        self.handbacks = 0
        self.handback_errors: list[str] = []
        self.release_seq: int | None = None
        self.release_phase = ReleasePhase.NONE

        self._target_cmd: PendingCommand | None = None
        self._mode_cmd: PendingCommand | None = None
        self._current_cmd: PendingCommand | None = None
        self._mode_assumed: tuple[int, float] | None = None   # accepted by ack, not yet seen
        self._set_current_sent_at: float | None = None
        self._set_current_confirmed = False
        self._set_current_gave_up = False
        self._mode_auto_issued_at = -math.inf
        self._last_mode_result: str | None = None
        self._last_mode_result_failed = False
        self._last_mode_resolved_at = -math.inf
        self._pt_target: Target | None = None      # last point sent as position-target
        self._superseded_target: PendingCommand | None = None
        self._mode_doubted_at: float | None = None
        self._events: list[str] = []

    # -- the service's calls ------------------------------------------------------------------
    def steer(self, target: Target, now: float) -> list:
        """Hold the vehicle in GUIDED and send it ``target`` (an absolute point)."""
        if self.overridden:
            return []       # someone else (pilot, failsafe) has it; never fight them
        if self.mode is None or (self._mode_doubted_at is not None
                                 and (self.mode_time is None or self.mode_time <= self._mode_doubted_at)):
            self.want_target = target
            return []       # no heartbeat yet, or none since the vehicle refused: wait for one
        if not self._mode_is_ours(self.mode):
            # e.g. RTL, LOITER, MANUAL: not a mode this service puts aircraft in
            self.overridden = True
            self._event(f"in {self.modes.name_of(self.mode)}: not commanding")
            return []
        out: list = []
        if not self.holding:
            self.holding = True
            self.released = False
            self.interventions += 1
        # AUTO already asked for: whatever the last heartbeat says, the aircraft may be in AUTO
        # when the target lands, so GUIDED is asked for again ahead of it
        reassert = self.releasing and self.release_phase is ReleasePhase.MODE
        if self.releasing:
            self._abort_release("a new target arrived during the hand-back")
        self.want_target = target
        if self.form.needs_guided_mode and (reassert or not self.in_mode(self.modes.guided, now)):
            out += self._ensure_mode(self.modes.guided, now)
            if self.form is not CommandForm.POSITION_TARGET and not self.pipeline:
                # guided-item outside GUIDED earns MAV_MISSION_ERROR; it follows the mode ack
                return out
        out += self._send_target(now)
        return out

    def release(self, mission_seq: int, now: float) -> list:
        """Hand the vehicle back to AUTO at mission item ``mission_seq``."""
        if self.overridden or not (self.holding or self.releasing):
            return []
        if self.releasing and self.release_seq == int(mission_seq):
            return []
        if self.releasing:
            self._abort_release(f"hand-back re-targeted to item {int(mission_seq)}")
        if self._target_cmd is not None:
            self.stats.superseded += 1      # the hand-back supersedes the pending target...
            self._target_cmd = None
        if self._mode_cmd is not None and self._mode_cmd.mode == self.modes.guided:
            self.stats.superseded += 1      # ...and a GUIDED request still in flight
            self._mode_cmd = None
        self.want_target = None
        self.releasing = True
        self.release_seq = int(mission_seq)
        self.release_phase = ReleasePhase.SET_CURRENT
        self._set_current_confirmed = False
        self._set_current_gave_up = False
        self._last_mode_result_failed = False
        self._set_current_sent_at = now
        seq = self.release_seq
        self._current_cmd = PendingCommand(
            Kind.SET_CURRENT, f"MISSION_SET_CURRENT {seq}",
            lambda attempt: mavlink.MAVLink_mission_set_current_message(
                self.target_system, self.target_component, seq),
            first_sent=now, seq=seq)
        return self._issue(self._current_cmd, now)

    def on_message(self, msg, now: float) -> list:
        """Feed any message from the vehicle's link; returns messages to send."""
        if msg.get_srcSystem() != self.target_system or msg.get_srcComponent() != self.target_component:
            return []
        kind = msg.get_type()
        out: list = []
        if kind == "HEARTBEAT":
            out += self._on_heartbeat(msg, now)
        elif kind == "COMMAND_ACK":
            if self._addressed_to_us(msg):
                out += self._on_command_ack(msg, now)
        elif kind == "MISSION_ACK":
            if self._addressed_to_us(msg) and getattr(msg, "mission_type", MISSION) == MISSION:
                out += self._on_mission_ack(msg, now)
        elif kind == "MISSION_CURRENT":
            out += self._on_mission_current(msg, now)
        out += self._advance_release(now)
        return out

    def poll(self, now: float) -> list:
        """Retries due at ``now``, and the next step of a hand-back."""
        out: list = []
        for attr in ("_target_cmd", "_mode_cmd", "_current_cmd"):
            cmd = getattr(self, attr)
            if cmd is None or now < cmd.deadline:
                continue
            if cmd.attempts >= self.retry.max_attempts:
                self._resolve(attr, "TIMEOUT", now, ok=False)
                continue
            cmd.attempts += 1
            self.stats.retries += 1
            out += self._transmit(cmd, now)
        out += self._advance_release(now)
        return out

    def confirm_target(self, now: float) -> None:
        """The caller saw the vehicle follow the wanted target (the only ack position-target
        has); also usable for the other forms when an ack was lost but the track shows it."""
        if self.want_target is None or self.flying_target == self.want_target:
            return
        self.flying_target = self.want_target
        self.flying_target_time = now
        self.stats.acknowledged += 1
        self.stats.results["TRACK"] += 1
        self.stats.last_ack_time = now
        if self._target_cmd is not None and self._target_cmd.target == self.want_target:
            self._target_cmd = None     # the track shows it: no more retries needed

    def observe_track(self, lat: float, lon: float, course_deg: float, now: float) -> bool:
        """Confirm the wanted target if the track's course points at it; returns whether the
        vehicle is following it. For position-target this is the acknowledgement."""
        t = self.want_target
        if t is None or not self.holding:
            return False
        bearing = float(geo.bearing(lat, lon, t.lat, t.lon))
        if abs(float(geo.wrap180(course_deg - bearing))) > self.track_tolerance_deg:
            return False
        self.confirm_target(now)
        return True

    def observe_rtt(self, rtt: float) -> None:
        """A round trip measured elsewhere on this vehicle's link (TIMESYNC, say). Command
        acks carry no id, so when targets are superseded about once per round trip no ack
        is an unambiguous sample; this keeps the timeouts and the late-ack rule informed."""
        if not (rtt >= 0.0 and math.isfinite(rtt)):
            return
        self._add_rtt_sample(float(rtt), clean=True)

    def in_mode(self, wanted: int, now: float) -> bool:
        """The heartbeat shows it, or an ack accepted it recently enough that heartbeats sent
        before the change may still be in flight."""
        if self.modes.matches(self.mode, wanted):
            return True
        if self._mode_assumed is not None:
            mode, since = self._mode_assumed
            return mode == wanted and now - since <= self.mode_grace
        return False

    def drain_events(self) -> list[str]:
        events, self._events = self._events, []
        return events

    def summary(self) -> dict:
        return {
            **self.stats.as_dict(), "form": self.form.value, "holding": self.holding,
            "released": self.released, "overridden": self.overridden,
            "interventions": self.interventions, "handbacks": self.handbacks,
            "handback_errors": list(self.handback_errors),
            "mode": self.modes.name_of(self.mode), "legacy_set_mode": self.legacy_set_mode,
        }

    # -- targets ------------------------------------------------------------------------------
    def _send_target(self, now: float) -> list:
        t = self.want_target
        if t is None:
            return []
        if self.form is CommandForm.POSITION_TARGET:
            # no ack exists: re-send every tick; a new point is a new command
            if self._pt_target is None or self._pt_target.key != t.key:
                self.stats.sent += 1
                self._pt_target = t
            msg = encode_position_target(t, self.target_system, self.target_component, int(now * 1000))
            self.stats.transmissions += 1
            return [msg]
        pending = self._target_cmd
        if pending is not None and pending.target.key == t.key:
            return []       # in flight: its own retry schedule re-sends the same bytes
        if pending is None and self.flying_target is not None and self.flying_target.key == t.key:
            return []       # already acknowledged
        if pending is not None:
            self.stats.superseded += 1   # stale: dropped, never retried
            self._superseded_target = pending
        form, ts, tc = self.form, self.target_system, self.target_component
        if form is CommandForm.GUIDED_ITEM:
            cmd = PendingCommand(Kind.TARGET, "guided MISSION_ITEM_INT",
                                 lambda a, t=t: encode_guided_item(t, ts, tc), first_sent=now, target=t)
        else:
            cmd = PendingCommand(Kind.TARGET, "COMMAND_INT DO_REPOSITION",
                                 lambda a, t=t: encode_reposition(t, ts, tc), first_sent=now, target=t,
                                 ack_command=mavlink.MAV_CMD_DO_REPOSITION)
        self._target_cmd = cmd
        return self._issue(cmd, now)

    # -- modes --------------------------------------------------------------------------------
    def _ensure_mode(self, wanted: int, now: float) -> list:
        pending = self._mode_cmd
        if pending is not None and pending.mode == wanted:
            return []
        if pending is not None:
            self.stats.superseded += 1
        self._mode_cmd = self._mode_command(wanted, now)
        return self._issue(self._mode_cmd, now)

    def _mode_command(self, wanted: int, now: float) -> PendingCommand:
        ts, tc, name = self.target_system, self.target_component, self.modes.name_of(wanted)
        if self.legacy_set_mode:
            return PendingCommand(Kind.MODE, f"SET_MODE {name}",
                                  lambda a: encode_set_mode(wanted, ts), first_sent=now,
                                  mode=wanted, ack_command=mavlink.MAVLINK_MSG_ID_SET_MODE)
        # confirmation = 0 on the first transmission, 1, 2 ... on re-sends (command.md)
        return PendingCommand(Kind.MODE, f"DO_SET_MODE {name}",
                              lambda a: encode_do_set_mode(wanted, ts, tc, confirmation=a - 1),
                              first_sent=now, mode=wanted, ack_command=mavlink.MAV_CMD_DO_SET_MODE)

    # -- incoming -----------------------------------------------------------------------------
    def _on_heartbeat(self, msg, now: float) -> list:
        if msg.type == mavlink.MAV_TYPE_GCS:
            return []
        if not (msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return []
        previous = self.mode
        self.mode = int(msg.custom_mode)
        self.mode_time = now
        self._mode_doubted_at = None
        if self._mode_assumed is not None and self.modes.matches(self.mode, self._mode_assumed[0]):
            self._mode_assumed = None
        out: list = []
        cmd = self._mode_cmd
        if cmd is not None and self.modes.matches(self.mode, cmd.mode):
            self._resolve("_mode_cmd", "HEARTBEAT", now, ok=True)
            out += self._after_mode(cmd.mode, now)
        if not self._mode_is_ours(self.mode):
            if (self.holding or self.releasing) and not self.overridden:
                self._override(now, previous)
        elif self.overridden:
            self.overridden = False
            self._event(f"mode {self.modes.name_of(self.mode)}: commanding allowed again")
        return out

    def _on_command_ack(self, msg, now: float) -> list:
        command, result = int(msg.command), int(msg.result)
        name = command_result_name(result)
        for attr in ("_target_cmd", "_mode_cmd"):
            cmd = getattr(self, attr)
            if cmd is None or cmd.ack_command != command:
                continue
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                # command.md: keep waiting, with a much longer timeout, for the final result
                cmd.deadline = now + self.retry.cap * self.retry.max_attempts
                return []
            if (cmd.kind is Kind.MODE and result == mavlink.MAV_RESULT_UNSUPPORTED
                    and not self.legacy_set_mode):
                self.stats.results[name] += 1
                self.stats.fallbacks += 1
                self.legacy_set_mode = True
                self._event("DO_SET_MODE unsupported: falling back to the SET_MODE message")
                self._mode_cmd = self._mode_command(cmd.mode, now)
                return self._issue(self._mode_cmd, now)
            ok = result == mavlink.MAV_RESULT_ACCEPTED
            if cmd.kind is Kind.TARGET and self._early_for(cmd, now):
                self._late_ack(name, ok, now)
                return []
            self._resolve(attr, name, now, ok=ok)
            if cmd.kind is Kind.MODE and ok:
                self._mode_assumed = (cmd.mode, now)
                return self._after_mode(cmd.mode, now)
            return []
        return []

    def _on_mission_ack(self, msg, now: float) -> list:
        cmd = self._target_cmd
        if cmd is None or self.form is not CommandForm.GUIDED_ITEM:
            return []
        result = int(msg.type)
        ok = result == mavlink.MAV_MISSION_ACCEPTED
        if self._early_for(cmd, now):
            self._late_ack(mission_result_name(result), ok, now)
            return []
        self._resolve("_target_cmd", mission_result_name(result), now, ok=ok)
        if not ok and result == mavlink.MAV_MISSION_ERROR:
            # ArduPlane's answer outside GUIDED: whatever the last heartbeat said, it is not in
            # GUIDED now. It may be a pilot or a failsafe that took it, so send nothing until a
            # fresh HEARTBEAT says which mode it is in (steer then asks for GUIDED only from
            # AUTO or GUIDED).
            self._mode_assumed = None
            self._mode_doubted_at = now
        return []

    def _on_mission_current(self, msg, now: float) -> list:
        self.mission_current = int(msg.seq)
        self.mission_current_time = now
        cmd = self._current_cmd
        if cmd is not None and int(msg.seq) == cmd.seq:
            self._resolve("_current_cmd", "MISSION_CURRENT", now, ok=True)
        if (self.releasing and self._set_current_sent_at is not None
                and int(msg.seq) == self.release_seq):
            self._set_current_confirmed = True
        return []

    def _after_mode(self, mode: int, now: float) -> list:
        """A mode change just took: send what was waiting on it."""
        if (mode == self.modes.guided and self.holding and not self.releasing
                and self.want_target is not None):
            return self._send_target(now)
        return []

    # -- the hand-back ------------------------------------------------------------------------
    def _advance_release(self, now: float) -> list:
        if not self.releasing:
            return []
        out: list = []
        if self.release_phase is ReleasePhase.SET_CURRENT and self._current_cmd is None:
            if not self._set_current_confirmed:
                # never confirmed: go to AUTO anyway, an aircraft left in GUIDED loiters
                self._set_current_gave_up = True
                self._handback_error(f"MISSION_SET_CURRENT {self.release_seq} not confirmed")
            self.release_phase = ReleasePhase.MODE
            self._mode_auto_issued_at = now
            out += self._ensure_mode(self.modes.auto, now)
        if self.release_phase is not ReleasePhase.MODE:
            return out
        in_auto = self.modes.matches(self.mode, self.modes.auto)
        if (self._mode_cmd is None and not self.in_mode(self.modes.auto, now)
                and now - self._last_mode_resolved_at >= self.retry.cap):
            # refused, timed out, or accepted with no AUTO heartbeat since: keep asking (at
            # most once per backoff cap), an aircraft must not be left loitering in GUIDED
            why = self._last_mode_result if self._last_mode_result_failed else "no AUTO heartbeat"
            self._handback_error(f"AUTO not entered ({why}); asking again")
            self._last_mode_result_failed = False
            out += self._ensure_mode(self.modes.auto, now)
        seen_auto = (self._mode_cmd is None and in_auto and self.mode_time is not None
                     and self.mode_time >= self._mode_auto_issued_at)
        if seen_auto and (self._set_current_confirmed or self._set_current_gave_up):
            self.releasing = False
            self.holding = False
            self.released = True
            self.release_phase = ReleasePhase.NONE
            self.flying_target = None       # it flies its mission again
            self.handbacks += 1
            self._event(f"handed back to AUTO at item {self.release_seq}")
        return out

    def _handback_error(self, text: str) -> None:
        self.handback_errors.append(text)
        self._event("hand-back: " + text)

    def _mode_is_ours(self, mode: int | None) -> bool:
        return any(self.modes.matches(mode, m) for m in (self.modes.guided, self.modes.auto))

    def _abort_release(self, why: str) -> None:
        self.releasing = False
        self.release_phase = ReleasePhase.NONE
        self._set_current_confirmed = False
        if self._current_cmd is not None:
            self.stats.superseded += 1
            self._current_cmd = None
        if self._mode_cmd is not None and self._mode_cmd.mode == self.modes.auto:
            self.stats.superseded += 1
            self._mode_cmd = None
        self._event("hand-back abandoned: " + why)

    def _override(self, now: float, previous: int | None) -> None:
        self.overridden = True
        self.holding = False
        self.releasing = False
        self.release_phase = ReleasePhase.NONE
        for attr in ("_target_cmd", "_mode_cmd", "_current_cmd"):
            if getattr(self, attr) is not None:
                self.stats.superseded += 1
                setattr(self, attr, None)
        self.want_target = None
        self.flying_target = None
        self._mode_assumed = None
        self._event(f"mode changed to {self.modes.name_of(self.mode)} by someone else "
                    f"(was {self.modes.name_of(previous)}): no longer commanding")

    def _superseded_in_flight(self, now: float) -> PendingCommand | None:
        """The superseded target command, while an answer to it could still arrive."""
        old = self._superseded_target
        if old is None:
            return None
        horizon = max(2.0 * self.stats.srtt, self.retry.cap) if self.stats.srtt else 2.0 * self.retry.cap
        if now - old.last_sent > horizon:
            self._superseded_target = None
            return None
        return old

    def _early_for(self, cmd: PendingCommand, now: float) -> bool:
        """Whether an ack is too early to answer ``cmd``: acks carry no request id, but no
        answer comes back faster than the path's minimum round trip, so an ack inside that
        time, with a superseded command still in flight, answers the superseded one. Before
        any clean sample the smoothed estimate stands in; it may over-estimate, which errs on
        the safe side (we keep retrying the newer point and believe the older one)."""
        if self._superseded_in_flight(now) is None:
            return False
        bound = self.stats.rtt_min if self.stats.rtt_min is not None else self.stats.srtt
        if bound is None:
            return False
        return now - cmd.first_sent < 0.8 * bound

    def _late_ack(self, result: str, ok: bool, now: float) -> None:
        old = self._superseded_target
        # with copies (copies_for_loss) each copy that arrives earns its own ack: the second
        # must not pass for the newer command's answer, so the superseded command stays on
        # record until as many acks as copies have come (or it ages out)
        old.copies -= 1
        if old.copies <= 0:
            self._superseded_target = None
        self.stats.late_acks += 1
        self.stats.results[result] += 1
        if ok:
            # the aircraft is flying the older point until the newer one lands
            self.flying_target = old.target
            self.flying_target_time = now

    # -- bookkeeping --------------------------------------------------------------------------
    def _issue(self, cmd: PendingCommand, now: float) -> list:
        self.stats.sent += 1
        cmd.first_sent = now
        cmd.attempts = 1
        return self._transmit(cmd, now)

    def _transmit(self, cmd: PendingCommand, now: float) -> list:
        cmd.last_sent = now
        cmd.deadline = now + self.retry.timeout(cmd.attempts, self.stats.srtt)
        n = cmd.copies = max(1, int(self.copies))
        self.stats.transmissions += n
        msg = cmd.build(cmd.attempts)
        return [msg] * n

    def _resolve(self, attr: str, result: str, now: float, ok: bool) -> None:
        cmd: PendingCommand = getattr(self, attr)
        setattr(self, attr, None)
        cmd.result = result
        cmd.resolved_at = now
        self.stats.results[result] += 1
        if cmd.kind is Kind.MODE:
            self._last_mode_result = result
            self._last_mode_result_failed = not ok
            self._last_mode_resolved_at = now
        if ok:
            self.stats.acknowledged += 1
            self.stats.last_ack_time = now
            # Karn's rule: an ack after a re-send is ambiguous; only to bootstrap the first
            # estimate is it timed from the first send (an over-estimate at worst)
            # a clean sample also needs no superseded target whose ack looks the same
            ambiguous = cmd.kind is Kind.TARGET and self._superseded_in_flight(now) is not None
            clean = cmd.attempts == 1 and not ambiguous
            if clean or self.stats.srtt is None:
                self._add_rtt_sample(now - cmd.first_sent, clean=clean)
            if cmd.kind is Kind.TARGET:
                self.flying_target = cmd.target
                self.flying_target_time = now
        else:
            self.stats.failed += 1
            self._event(f"{cmd.label} failed: {result} after {cmd.attempts} attempt(s)")

    def _add_rtt_sample(self, rtt: float, clean: bool) -> None:
        self.stats.last_rtt = rtt
        s = self.stats.srtt
        self.stats.srtt = rtt if s is None else 0.875 * s + 0.125 * rtt    # RFC 6298 smoothing
        if clean:
            m = self.stats.rtt_min
            self.stats.rtt_min = rtt if m is None else min(m, rtt)

    def _addressed_to_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.own_system) and tc in (0, self.own_component)

    def _event(self, text: str) -> None:
        self._events.append(text)

