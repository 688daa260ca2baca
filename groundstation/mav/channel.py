"""The command channel to one vehicle: pending commands, retries, acks, copies. Sans-IO.

One :class:`CommandChannel` holds at most one pending command of each :class:`Kind` (a
target, a mode change, a MISSION_SET_CURRENT). ``issue`` sends a command (superseding a
pending one of its kind, which is then never retried), ``poll`` re-sends what is due and
reports what ran out of attempts, and ``on_command_ack`` / ``on_mission_ack`` match an ack to
the command it answers. What the answers *mean* (enter GUIDED, fall back to SET_MODE, hand
back) is the hand-over's business (:mod:`groundstation.mav.handover`), not this module's.

Retries follow the command protocol (mavlink-devguide services/command.md): exponential
backoff, bounded attempts, COMMAND_LONG re-sends with ``confirmation`` incremented (the
command's ``build(attempt)`` does that), MAV_RESULT_IN_PROGRESS extends the wait. Every
transmission goes out as ``copies`` back-to-back copies (``commands.copies_for_loss``).

Acks carry no request id. An ack that comes back sooner than the path's minimum round trip,
while a superseded target is still in flight, answers the superseded target (the *late-ack
rule*); with copies, that superseded target is kept for as many late acks as it had copies.
Round trips are sampled into the vehicle's one :class:`~groundstation.mav.rtt.RttEstimator`.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.commands import RetryPolicy, Target, command_result_name
from groundstation.mav.mission import addressed_to, mission_result_name
from groundstation.mav.rtt import RttEstimator


class Kind(enum.Enum):
    TARGET = "target"
    MODE = "mode"
    SET_CURRENT = "set-current"
    INTERVAL = "interval"          # MAV_CMD_SET_MESSAGE_INTERVAL (groundstation.mav.telemetry)


@dataclass
class PendingCommand:
    """One command awaiting its acknowledgement."""

    kind: Kind
    label: str
    build: Callable[[int], object]   # attempt number (1-based) -> message; same content each time
    target: Target | None = None
    mode: int | None = None
    ack_command: int | None = None   # COMMAND_ACK.command that answers it (None: MISSION_ACK)
    seq: int | None = None           # MISSION_SET_CURRENT
    first_sent: float = 0.0
    last_sent: float = -math.inf
    attempts: int = 1
    deadline: float = math.inf
    copies: int = 1                  # copies in its last transmission (acks it may still earn)


@dataclass
class CommandStats:
    """What the summary reports per aircraft. ``sent`` counts distinct commands (a retry is
    not a new command); ``transmissions`` counts every message, retries and copies included."""

    sent: int = 0
    acknowledged: int = 0
    failed: int = 0
    transmissions: int = 0
    retries: int = 0
    superseded: int = 0
    late_acks: int = 0      # acks credited to a superseded command (the late-ack rule)
    fallbacks: int = 0
    results: Counter = field(default_factory=Counter)
    last_ack_time: float | None = None

    def as_dict(self) -> dict:
        return {"sent": self.sent, "acknowledged": self.acknowledged, "failed": self.failed,
                "transmissions": self.transmissions, "retries": self.retries,
                "superseded": self.superseded, "late_acks": self.late_acks,
                "fallbacks": self.fallbacks, "results": dict(self.results),
                "last_ack_time": self.last_ack_time}


@dataclass(frozen=True)
class Answer:
    """What an incoming ack (or a time-out) did to a pending command."""

    cmd: PendingCommand
    result: str              # MAV_RESULT / MAV_MISSION_RESULT name, "TIMEOUT", "HEARTBEAT"...
    ok: bool
    code: int | None = None  # the raw result number, when the vehicle sent one
    late: bool = False       # credited to the superseded target, not the pending one


class CommandChannel:
    def __init__(self, target_system: int, target_component: int, *, retry: RetryPolicy,
                 rtt: RttEstimator, own_system: int, own_component: int):
        self.target_system, self.target_component = int(target_system), int(target_component)
        self.own_system, self.own_component = int(own_system), int(own_component)
        self.retry = retry
        self.rtt = rtt
        self.copies = 1
        self.stats = CommandStats()
        self.pending: dict[Kind, PendingCommand] = {}
        self._superseded_target: PendingCommand | None = None

    # -- sending ------------------------------------------------------------------------------
    def issue(self, cmd: PendingCommand, now: float) -> list:
        old = self.pending.get(cmd.kind)
        if old is not None:
            self.stats.superseded += 1         # stale: dropped, never retried
            if old.kind is Kind.TARGET:
                self._superseded_target = old
        self.pending[cmd.kind] = cmd
        self.stats.sent += 1
        cmd.first_sent, cmd.attempts = now, 1
        return self._transmit(cmd, now)

    def cancel(self, kind: Kind, mode: int | None = None) -> None:
        """Drop a pending command (of that mode only, if given): it is never retried."""
        cmd = self.pending.get(kind)
        if cmd is not None and (mode is None or cmd.mode == mode):
            del self.pending[kind]
            self.stats.superseded += 1

    def get(self, kind: Kind) -> PendingCommand | None:
        return self.pending.get(kind)

    def seen_done(self, kind: Kind, how: str, now: float) -> None:
        """The pending command of ``kind`` is seen carried out without an ack (a position
        target the track turns to): counted acknowledged by ``how``, and never retried. Not a
        superseding: the command did its work."""
        self.stats.acknowledged += 1
        self.stats.results[how] += 1
        self.stats.last_ack_time = now
        self.pending.pop(kind, None)

    def fell_back(self) -> None:
        """The last failure was an autopilot asking for another form of the same request
        (DO_SET_MODE unsupported: the SET_MODE message): a fallback, not a failure."""
        self.stats.failed -= 1
        self.stats.fallbacks += 1

    def sent_unacknowledged(self, new: bool) -> None:
        """A message with no ack at all went out (SET_POSITION_TARGET_GLOBAL_INT): one more
        transmission, and one more command when ``new`` (a new point)."""
        if new:
            self.stats.sent += 1
        self.stats.transmissions += 1

    def poll(self, now: float) -> tuple[list, list[Answer]]:
        """Re-send what is due; commands out of attempts are answered TIMEOUT."""
        out, answers = [], []
        for kind, cmd in list(self.pending.items()):
            if now < cmd.deadline:
                continue
            if cmd.attempts >= self.retry.max_attempts:
                answers.append(self.resolve(kind, "TIMEOUT", now, ok=False))
                continue
            cmd.attempts += 1
            self.stats.retries += 1
            out += self._transmit(cmd, now)
        return out, answers

    def _transmit(self, cmd: PendingCommand, now: float) -> list:
        cmd.last_sent = now
        cmd.deadline = now + self.retry.timeout(cmd.attempts, self.rtt.srtt)
        n = cmd.copies = max(1, int(self.copies))
        self.stats.transmissions += n
        return [cmd.build(cmd.attempts)] * n

    # -- answers ------------------------------------------------------------------------------
    def on_command_ack(self, msg, now: float) -> Answer | None:
        if not addressed_to(msg, self.own_system, self.own_component):
            return None
        command, code = int(msg.command), int(msg.result)
        for kind, cmd in list(self.pending.items()):
            if cmd.ack_command is None or cmd.ack_command != command:
                continue
            if code == mavlink.MAV_RESULT_IN_PROGRESS:
                # command.md: keep waiting, with a much longer timeout, for the final result
                cmd.deadline = now + self.retry.cap * self.retry.max_attempts
                return None
            return self._answer(kind, command_result_name(code), code == mavlink.MAV_RESULT_ACCEPTED, code, now)
        return None

    def on_mission_ack(self, msg, now: float) -> Answer | None:
        """MISSION_ACK answers a guided MISSION_ITEM_INT (current=2), ArduPilot's guided form."""
        if not addressed_to(msg, self.own_system, self.own_component):
            return None
        if getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION) != mavlink.MAV_MISSION_TYPE_MISSION:
            return None
        cmd = self.pending.get(Kind.TARGET)
        if cmd is None or cmd.ack_command is not None:
            return None
        code = int(msg.type)
        return self._answer(Kind.TARGET, mission_result_name(code), code == mavlink.MAV_MISSION_ACCEPTED, code, now)

    def _answer(self, kind: Kind, result: str, ok: bool, code: int, now: float) -> Answer:
        cmd = self.pending[kind]
        if kind is Kind.TARGET and self._early_for(cmd, now):
            return self._late_ack(result, ok, code)
        return self.resolve(kind, result, now, ok=ok, code=code)

    def resolve(self, kind: Kind, result: str, now: float, ok: bool, code: int | None = None) -> Answer:
        """The pending command of ``kind`` is answered (by an ack, a heartbeat, the track)."""
        cmd = self.pending.pop(kind)
        self.stats.results[result] += 1
        if ok:
            self.stats.acknowledged += 1
            self.stats.last_ack_time = now
            # Karn's rule: a reply after a re-send is ambiguous, and so is a target's ack while
            # a superseded target's answer could still arrive; either only seeds an empty estimate
            ambiguous = kind is Kind.TARGET and self._superseded_in_flight(now) is not None
            self.rtt.sample(now - cmd.first_sent, clean=cmd.attempts == 1 and not ambiguous)
        else:
            self.stats.failed += 1
        return Answer(cmd, result, ok, code)

    # -- the late-ack rule --------------------------------------------------------------------
    def _superseded_in_flight(self, now: float) -> PendingCommand | None:
        """The superseded target command, while an answer to it could still arrive."""
        old = self._superseded_target
        if old is None:
            return None
        srtt = self.rtt.srtt
        horizon = max(2.0 * srtt, self.retry.cap) if srtt else 2.0 * self.retry.cap
        if now - old.last_sent > horizon:
            self._superseded_target = None
            return None
        return old

    def _early_for(self, cmd: PendingCommand, now: float) -> bool:
        """No answer comes back faster than the path's minimum round trip: an ack inside that
        time, with a superseded command still in flight, answers the superseded one. Before
        any clean sample the smoothed estimate stands in; it may over-estimate, which errs on
        the safe side (we keep retrying the newer point and believe the older one)."""
        if self._superseded_in_flight(now) is None:
            return False
        bound = self.rtt.rtt_min if self.rtt.rtt_min is not None else self.rtt.srtt
        return bound is not None and now - cmd.first_sent < 0.8 * bound

    def _late_ack(self, result: str, ok: bool, code: int) -> Answer:
        old = self._superseded_target
        # with copies each copy that arrives earns its own ack: the second must not pass for
        # the newer command's answer, so the superseded one stays on record for all of them
        old.copies -= 1
        if old.copies <= 0:
            self._superseded_target = None
        self.stats.late_acks += 1
        self.stats.results[result] += 1
        return Answer(old, result, ok, code, late=True)
