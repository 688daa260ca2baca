"""Guided command forms, the target point, the retry policy, and copies for a lossy link.

The encoders of these forms are :mod:`groundstation.mav.codec`'s.

The machines that send these live elsewhere: :mod:`groundstation.mav.channel` (retries and acks),
:mod:`groundstation.mav.handover` (the GUIDED/AUTO hand-over) and :mod:`groundstation.mav.profiles`
(which autopilot takes which form, and its mode numbers).

Three command forms carry a target point (lat, lon, alt above home), because autopilots differ:

- ``guided-item``: MISSION_ITEM_INT with current=2 in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT. ArduPilot
  (GCS_MAVLINK::handle_mission_item) treats current==2 as "a guided mode waypoint and not for the
  mission" and answers MISSION_ACK: ACCEPTED, or MAV_MISSION_ERROR when
  ``control_mode->handle_guided_request`` refuses, i.e. outside GUIDED. So this form needs the
  vehicle in GUIDED first.
- ``reposition``: COMMAND_INT MAV_CMD_DO_REPOSITION with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE.
  ArduPlane (GCS_MAVLINK_Plane::handle_command_int_do_reposition) switches to GUIDED itself when
  the flag is set, converts the point to an absolute altitude and answers COMMAND_ACK; PX4
  enters AUTO_LOITER at the point, and answers UNSUPPORTED without the flag.
- ``position-target``: SET_POSITION_TARGET_GLOBAL_INT, position-only type_mask. It has no
  acknowledgement at all: it counts as acknowledged only when the track turns toward it.
  ArduPlane's handle_set_position_target_global_int honours only the altitude (and only in
  GUIDED); this form is for PX4 OFFBOARD.

Mode changes use COMMAND_LONG MAV_CMD_DO_SET_MODE (base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
the autopilot's custom mode), or the legacy SET_MODE message for autopilots that refuse it.
Retries follow mavlink-devguide services/command.md: COMMAND_LONG re-sends increment
``confirmation``; COMMAND_INT and MISSION_ITEM_INT have no such field and are re-sent
byte-for-byte. Every target is an absolute point, so a duplicate changes nothing.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink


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
