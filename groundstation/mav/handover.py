"""The GUIDED/AUTO hand-over of one vehicle: an explicit state machine. Sans-IO.

A :class:`Handover` takes ``steer(target, now)``, ``release(mission_seq, now)``,
``on_message(msg, now)`` and ``poll(now)``; each returns the MAVLink messages to send. It
owns no socket and no clock. Three concerns are kept apart:

* the command channel (:mod:`groundstation.mav.channel`): retries, acks, copies, RTT floors;
* the mode tracker (:class:`groundstation.mav.profiles.ModeTracker`): what the heartbeats say;
* the hand-over policy, here: one :class:`State`, changed only through :data:`TRANSITIONS`.

States::

    FREE ──steer──▶ HOLDING ──release──▶ SETTING_CURRENT ──confirmed / gave up──▶ RETURNING
      ▲                ▲  ◀────steer─────────┘  ◀─────────────steer────────────────┘   │
      │                                                                              │
      └──────────────────────────────── AUTO seen ◀──────────────────────────────────┘
    HOLDING, SETTING_CURRENT, RETURNING ──someone else's mode──▶ OVERRIDDEN ──AUTO/GUIDED──▶ FREE
    FREE ──adopt (our journal)──▶ HOLDING        FREE ──found in GUIDED──▶ HELD_ELSEWHERE ──AUTO──▶ FREE
    HOLDING, SETTING_CURRENT, RETURNING ──let go (another service commands now)──▶ FREE

* HOLDING: the vehicle is ours, in GUIDED (or on its way there) flying ``want_target``.
* SETTING_CURRENT: hand-back, step one: MISSION_SET_CURRENT(seq) while still in GUIDED.
  ArduPlane's ModeAuto::_exit stops the mission when it leaves AUTO, and AP_Mission::
  set_current_cmd on a stopped mission loads the item "so that if the user resumes the
  mission it will begin at the specified index"; ModeAuto's entry then resumes it (MIS_RESTART
  0). ArduPlane echoes MISSION_SET_CURRENT with MISSION_CURRENT(seq) (GCS_MAVLINK::
  handle_mission_set_current), which confirms the step; if its retries run out, the machine
  goes on to AUTO anyway and reports it, since an aircraft left in GUIDED loiters.
* RETURNING: step two: DO_SET_MODE AUTO, confirmed by a HEARTBEAT in AUTO received after the
  request went out; until then AUTO is asked for again, at most once per backoff cap.
* OVERRIDDEN: a mode this service never asks for (a failsafe RTL, the pilot's MANUAL): the
  machine sends nothing until a heartbeat shows AUTO or GUIDED again.
* HELD_ELSEWHERE: first heard in GUIDED with no journal of ours saying we put it there (a
  pilot's GCS, another service): never taken over silently; nothing is sent until it is seen
  back in AUTO. A journal entry instead *adopts* it: HOLDING on its last target, so that the
  service hands it back (or keeps it, if it is still repelled) as if it had never stopped.
* let go: two services were active at once and this one yields (groundstation.mav.peers): every
  pending command is dropped and nothing more is sent; the service that stays adopts the
  aircraft.

Mode changes are COMMAND_LONG MAV_CMD_DO_SET_MODE; on MAV_RESULT_UNSUPPORTED the machine falls
back, for good, to the legacy SET_MODE message, which ArduPilot acknowledges with a COMMAND_ACK
whose ``command`` is 11, SET_MODE's message id (GCS_MAVLINK::handle_set_mode). Re-sending a
mode the vehicle is in is harmless: Plane::set_mode returns at once "if we are already in the
correct mode". Nothing is commanded before the first HEARTBEAT, nor after a MAV_MISSION_ERROR
until a fresh heartbeat says which mode the vehicle is in (it may be a pilot who just took it).

Size: over the 400-line class limit on purpose: the transition table names the machine's own
action methods, and each action reads and writes the machine's state; split across classes the
table would no longer be readable in one place, which is the point of having one.
"""

from __future__ import annotations

import enum
import math
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo
from groundstation.mav.profiles import ARDUPLANE, AutopilotProfile, ModeTracker
from groundstation.mav.channel import Answer, CommandChannel, Kind, PendingCommand
from groundstation.mav.commands import CommandForm, RetryPolicy, Target
from groundstation.mav.codec import (encode_do_set_mode, encode_guided_item, encode_position_target,
                                     encode_reposition, encode_set_mode)
from groundstation.mav.mission import set_current_message
from groundstation.mav.rtt import RttEstimator


class State(enum.Enum):
    FREE = "free"
    HOLDING = "holding"
    SETTING_CURRENT = "setting-current"
    RETURNING = "returning"
    OVERRIDDEN = "overridden"
    HELD_ELSEWHERE = "held-elsewhere"


class Event(enum.Enum):
    STEER = "steer"                        # the service wants the vehicle on a target
    REFUSED_MODE = "refused-mode"          # ...but it is in a mode we do not command from
    RELEASE = "release"                    # the service hands it back at a mission item
    CURRENT_SET = "current-set"            # MISSION_CURRENT echoed the hand-back's item
    CURRENT_GAVE_UP = "current-gave-up"    # MISSION_SET_CURRENT ran out of attempts
    AUTO_SEEN = "auto-seen"                # a heartbeat in AUTO after the AUTO request
    FOREIGN_MODE = "foreign-mode"          # a heartbeat in a mode we never ask for
    OURS_MODE = "ours-mode"                # a heartbeat in AUTO or GUIDED again
    ADOPT = "adopt"                        # our journal says a previous run of ours holds it
    FOUND_HELD = "found-held"              # first heard in GUIDED, and no journal of ours says why
    IN_AUTO = "in-auto"                    # a heartbeat in AUTO, whatever we asked
    LET_GO = "let-go"                      # another service commands it now (groundstation.mav.peers)


HELD = (State.HOLDING, State.SETTING_CURRENT, State.RETURNING)

# (state, event) -> (next state, action). A pair that is not here is an event that means
# nothing in that state and changes nothing: it is the table, not a set of flags, that says
# which combinations exist.
TRANSITIONS: dict[tuple[State, Event], tuple[State, str]] = {
    (State.FREE, Event.STEER): (State.HOLDING, "_take"),
    (State.HOLDING, Event.STEER): (State.HOLDING, "_retarget"),
    (State.SETTING_CURRENT, Event.STEER): (State.HOLDING, "_abandon_and_retarget"),
    (State.RETURNING, Event.STEER): (State.HOLDING, "_reassert_and_retarget"),
    (State.FREE, Event.REFUSED_MODE): (State.OVERRIDDEN, "_note_refused"),
    (State.HOLDING, Event.RELEASE): (State.SETTING_CURRENT, "_set_current"),
    (State.SETTING_CURRENT, Event.RELEASE): (State.SETTING_CURRENT, "_reset_current"),
    (State.RETURNING, Event.RELEASE): (State.SETTING_CURRENT, "_reset_current"),
    (State.SETTING_CURRENT, Event.CURRENT_SET): (State.RETURNING, "_ask_auto"),
    (State.SETTING_CURRENT, Event.CURRENT_GAVE_UP): (State.RETURNING, "_ask_auto_unconfirmed"),
    (State.RETURNING, Event.AUTO_SEEN): (State.FREE, "_handed_back"),
    (State.HOLDING, Event.FOREIGN_MODE): (State.OVERRIDDEN, "_overridden"),
    (State.SETTING_CURRENT, Event.FOREIGN_MODE): (State.OVERRIDDEN, "_overridden"),
    (State.RETURNING, Event.FOREIGN_MODE): (State.OVERRIDDEN, "_overridden"),
    (State.OVERRIDDEN, Event.OURS_MODE): (State.FREE, "_allowed_again"),
    (State.FREE, Event.ADOPT): (State.HOLDING, "_adopted"),
    # a standby taking over from the service it saw holding the aircraft
    (State.HELD_ELSEWHERE, Event.ADOPT): (State.HOLDING, "_adopted"),
    (State.FREE, Event.FOUND_HELD): (State.HELD_ELSEWHERE, "_note_held_elsewhere"),
    (State.HELD_ELSEWHERE, Event.IN_AUTO): (State.FREE, "_allowed_again"),
    (State.HOLDING, Event.LET_GO): (State.FREE, "_let_go"),
    (State.SETTING_CURRENT, Event.LET_GO): (State.FREE, "_let_go"),
    (State.RETURNING, Event.LET_GO): (State.FREE, "_let_go"),
}


class Handover:
    """Holds one vehicle in GUIDED on a target, and hands it back to AUTO.

    ``profile`` is the autopilot's table (:data:`~groundstation.mav.profiles.ARDUPLANE`);
    ``form`` the command form (its default if None); ``rtt`` the vehicle's one round-trip
    estimate; ``pipeline`` sends the target right behind the mode command instead of after its
    ack: ModeGuided::_enter aims the aircraft at its present position, so until the target
    arrives it circles where it is, a round trip of circling on a slow link, in traffic.
    ``track_tolerance_deg`` is how close the course must come to a position-target's bearing
    to count as following it (that form has no ack).
    """

    def __init__(self, target_system: int, target_component: int = 1, *,
                 profile: AutopilotProfile = ARDUPLANE, form: CommandForm | str | None = None,
                 retry: RetryPolicy = RetryPolicy(), rtt: RttEstimator | None = None,
                 own_system: int = 255, own_component: int = 190, mode_grace: float = 3.0,
                 track_tolerance_deg: float = 45.0, pipeline: bool = False):
        self.target_system, self.target_component = int(target_system), int(target_component)
        self.profile = profile
        self.form = CommandForm(form) if form is not None else profile.default_form
        self.retry = retry
        self.rtt = rtt if rtt is not None else RttEstimator()
        self.channel = CommandChannel(target_system, target_component, retry=retry, rtt=self.rtt,
                                      own_system=own_system, own_component=own_component)
        self.modes = ModeTracker(profile, mode_grace)
        self.track_tolerance_deg = float(track_tolerance_deg)
        self.pipeline = bool(pipeline)
        self.legacy_set_mode = False

        self.state = State.FREE
        self.want_target: Target | None = None      # HOLDING: what we want it to fly
        self.flying_target: Target | None = None    # what it acknowledged (or was seen following)
        self.flying_target_time: float | None = None
        self.release_seq: int | None = None         # SETTING_CURRENT, RETURNING
        self.interventions = 0
        self.handbacks = 0
        self.handback_errors: list[str] = []
        self._auto_asked_at = -math.inf             # RETURNING: when AUTO was last requested
        self._mode_answered_at = -math.inf
        self._mode_refusal: str | None = None       # the last mode command's failure, if any
        self._pt_target: Target | None = None       # last point sent as position-target
        self._pt_sent_at = -math.inf
        # this hold's new targets, oldest first, as (first sent, target): what believed_target
        # takes the aircraft to fly once one has had a one-way delay to arrive (a failed one is
        # dropped)
        self._sent_targets: list[tuple[float, Target]] = []
        self._events: list[str] = []
        # refused and failed commands, for the decision log: (kind, what, result, attempts)
        self._failures: list[tuple[str, str, str, int]] = []
        self.transitions: list[tuple[State, Event, State]] = []

    # -- derived state, for the service and its reports ----------------------------------------
    @property
    def guided_mode(self) -> int:
        return self.profile.guided(self.form)

    @property
    def holding(self) -> bool:
        return self.state in HELD

    @property
    def releasing(self) -> bool:
        return self.state in (State.SETTING_CURRENT, State.RETURNING)

    @property
    def released(self) -> bool:
        return self.state is State.FREE and self.handbacks > 0

    @property
    def overridden(self) -> bool:
        return self.state is State.OVERRIDDEN

    @property
    def stats(self):
        return self.channel.stats

    @property
    def copies(self) -> int:
        return self.channel.copies

    @copies.setter
    def copies(self, n: int) -> None:
        self.channel.copies = int(n)

    @property
    def mode(self) -> int | None:
        return self.modes.mode

    def in_mode(self, wanted: int, now: float) -> bool:
        return self.modes.in_mode(wanted, now)

    # -- the service's calls ------------------------------------------------------------------
    def steer(self, target: Target, now: float) -> list:
        """Hold the vehicle in GUIDED and send it ``target`` (an absolute point)."""
        if self.state in (State.OVERRIDDEN, State.HELD_ELSEWHERE):
            return []       # someone else (pilot, failsafe, another GCS) has it; never fight them
        if not self.modes.known:
            self.want_target = target
            return []       # no heartbeat yet, or none since the vehicle refused: wait for one
        if self.modes.mode not in self.profile.ours(self.form):
            return self._fire(Event.REFUSED_MODE, now)
        return self._fire(Event.STEER, now, target=target)

    def adopt(self, target: Target | None, now: float) -> list:
        """A previous run of this service held the vehicle (its journal says so) and it is
        still in GUIDED: hold it again, on the target it was flying."""
        return self._fire(Event.ADOPT, now, target=target)

    def found_held(self, now: float) -> list:
        """First heard in GUIDED with nothing of ours to explain it: someone else holds it."""
        return self._fire(Event.FOUND_HELD, now)

    def let_go(self, now: float) -> list:
        """Another service commands the vehicle now: drop everything pending, send nothing more."""
        return self._fire(Event.LET_GO, now)

    def release(self, mission_seq: int, now: float) -> list:
        """Hand the vehicle back to AUTO at mission item ``mission_seq``."""
        if self.releasing and self.release_seq == int(mission_seq):
            return []
        return self._fire(Event.RELEASE, now, seq=int(mission_seq))

    def on_message(self, msg, now: float) -> list:
        """Feed any message from the vehicle's link; returns messages to send."""
        if msg.get_srcSystem() != self.target_system or msg.get_srcComponent() != self.target_component:
            return []
        kind = msg.get_type()
        out: list = []
        if kind == "HEARTBEAT":
            out += self._on_heartbeat(msg, now)
        elif kind == "COMMAND_ACK":
            answer = self.channel.on_command_ack(msg, now)
            if answer is not None:
                out += self._on_answer(answer, now)
        elif kind == "MISSION_ACK" and self.form is CommandForm.GUIDED_ITEM:
            answer = self.channel.on_mission_ack(msg, now)
            if answer is not None:
                out += self._on_answer(answer, now)
        elif kind == "MISSION_CURRENT":
            out += self._on_mission_current(msg, now)
        out += self._returning(now)
        return out

    def poll(self, now: float) -> list:
        """Retries due at ``now``, the setpoint stream, and the next step of a hand-back."""
        out, answers = self.channel.poll(now)
        hz = self.profile.setpoint_hz
        if (self.form is CommandForm.POSITION_TARGET and hz > 0 and self.state is State.HOLDING
                and self.want_target is not None and now - self._pt_sent_at >= 1.0 / hz):
            out += self._send_target(now)
        for a in answers:
            out += self._on_answer(a, now)
        out += self._returning(now)
        return out

    def observe_track(self, lat: float, lon: float, course_deg: float, now: float) -> bool:
        """Confirm the wanted target if the track's course points at it; returns whether the
        vehicle is following it. For position-target this is the acknowledgement."""
        t = self.want_target
        if t is None or self.state is not State.HOLDING:
            return False
        bearing = float(geo.bearing(lat, lon, t.lat, t.lon))
        if abs(float(geo.wrap180(course_deg - bearing))) > self.track_tolerance_deg:
            return False
        self.confirm_target(now)
        return True

    def believed_target(self, now: float) -> Target | None:
        """The target the aircraft is taken to fly, for its prediction: the newest one sent in
        this hold that has had one one-way delay (half the smoothed round trip) to arrive, or
        the one it acknowledged (or was seen following) if that is newer; a command that failed
        is never believed.

        PX4 flies each SET_POSITION_TARGET_GLOBAL_INT setpoint on arrival
        (MavlinkReceiver::handle_message_set_position_target_global_int publishes it as the
        offboard setpoint at once), and ArduPlane each guided MISSION_ITEM_INT or DO_REPOSITION
        (GCS_MAVLINK_Plane::handle_guided_request sets guided_WP_loc before it answers), so the
        answer, a further one-way delay behind and on a lossy link a retry or more, tells the
        prediction only later what the aircraft has been flying since. Waiting for it predicted
        the old target (or, at the start of a hold, the mission's turn) all through a round trip
        of the turn toward the new one, and the next decision answered a turn the aircraft was
        no longer making (issue 17: a launched pair 27 m apart sent into each other on the
        second decision). The command goes in copies on a lossy link (copies_for_loss: at 30 %
        three, all three lost 3 % of the time), and a lost one is found by its retry."""
        if self.state is not State.HOLDING:
            return self.flying_target
        owd = 0.5 * (self.rtt.srtt or 0.0)
        flying = self.flying_target.key if self.flying_target is not None else None
        for at, t in reversed(self._sent_targets):
            if now - at >= owd or t.key == flying:
                return t
        return self.flying_target

    def learn_target(self, target: Target) -> None:
        """What an adopted aircraft is flying, learnt after the adoption (a journal read late):
        known, though not acknowledged to us, so no time of acknowledgement."""
        self.flying_target = target

    def confirm_target(self, now: float) -> None:
        """The vehicle was seen to follow the wanted target (the only ack position-target has;
        for the other forms it also stands in for a lost ack)."""
        if self.want_target is None or self.flying_target == self.want_target:
            return
        self._flying(self.want_target, now)
        pending = self.channel.get(Kind.TARGET)
        if pending is not None and pending.target == self.want_target:
            self.channel.seen_done(Kind.TARGET, "TRACK", now)    # the track shows it: no more retries
        else:
            self.channel.seen_done(None, "TRACK", now)

    def observe_rtt(self, rtt: float) -> None:
        """A round trip measured elsewhere on this vehicle's link (TIMESYNC, say)."""
        self.rtt.sample(rtt, clean=True)

    def drain_events(self) -> list[str]:
        events, self._events = self._events, []
        return events

    def drain_failures(self) -> list[tuple[str, str, str, int]]:
        """Commands refused (not sent: the vehicle is in a mode we do not command from) or
        failed (answered with an error, or unanswered after every retry) since the last call."""
        out, self._failures = self._failures, []
        return out

    def summary(self) -> dict:
        return {**self.channel.stats.as_dict(), "form": self.form.value, "state": self.state.value,
                "holding": self.holding, "released": self.released, "overridden": self.overridden,
                "interventions": self.interventions, "handbacks": self.handbacks,
                "handback_errors": list(self.handback_errors), "mode": self.modes.name(),
                "legacy_set_mode": self.legacy_set_mode, "srtt": self.rtt.srtt, "rtt_min": self.rtt.rtt_min}

    # -- the machine --------------------------------------------------------------------------
    def _fire(self, event: Event, now: float, **kw) -> list:
        entry = TRANSITIONS.get((self.state, event))
        if entry is None:
            return []
        nxt, action = entry
        before, self.state = self.state, nxt
        self.transitions.append((before, event, nxt))
        if len(self.transitions) > 64:
            del self.transitions[:-32]
        return getattr(self, action)(before, now, **kw)

    # FREE -> HOLDING
    def _take(self, before: State, now: float, target: Target) -> list:
        self.interventions += 1
        self._sent_targets.clear()
        return self._hold(target, now, reassert=False)

    # HOLDING -> HOLDING
    def _retarget(self, before: State, now: float, target: Target) -> list:
        return self._hold(target, now, reassert=False)

    # SETTING_CURRENT -> HOLDING
    def _abandon_and_retarget(self, before: State, now: float, target: Target) -> list:
        self._drop_handback("a new target arrived during the hand-back")
        return self._hold(target, now, reassert=False)

    # RETURNING -> HOLDING: AUTO was already asked for; whatever the last heartbeat says, the
    # aircraft may be in AUTO when the target lands, so GUIDED is asked for again ahead of it
    def _reassert_and_retarget(self, before: State, now: float, target: Target) -> list:
        self._drop_handback("a new target arrived during the hand-back")
        return self._hold(target, now, reassert=True)

    def _hold(self, target: Target, now: float, reassert: bool) -> list:
        self.want_target = target
        out: list = []
        streamed = self.form is CommandForm.POSITION_TARGET and self.profile.setpoint_hz > 0
        if streamed:
            # the stream first: PX4 enters OFFBOARD only with setpoints already arriving
            out += self._send_target(now)
        if self.form.needs_guided_mode and (reassert or not self.modes.in_mode(self.guided_mode, now)):
            out += self._ensure_mode(self.guided_mode, now)
            if self.form is not CommandForm.POSITION_TARGET and not self.pipeline:
                return out   # guided-item outside GUIDED earns MAV_MISSION_ERROR: it follows the ack
        return out if streamed else out + self._send_target(now)

    # FREE -> OVERRIDDEN
    def _note_refused(self, before: State, now: float) -> list:
        self._event(f"in {self.modes.name()}: not commanding")
        self._failures.append(("refused", "steer", f"in {self.modes.name()}", 0))
        return []

    # HOLDING / SETTING_CURRENT / RETURNING -> SETTING_CURRENT
    def _set_current(self, before: State, now: float, seq: int) -> list:
        self.channel.cancel(Kind.TARGET)                         # the hand-back supersedes it...
        self.channel.cancel(Kind.MODE, mode=self.guided_mode)   # ...and a GUIDED request in flight
        self.want_target = None
        self.release_seq = seq
        self._mode_refusal = None
        ts, tc = self.target_system, self.target_component
        cmd = PendingCommand(Kind.SET_CURRENT, f"MISSION_SET_CURRENT {seq}",
                             lambda attempt: set_current_message(ts, tc, seq), seq=seq)
        return self.channel.issue(cmd, now)

    def _reset_current(self, before: State, now: float, seq: int) -> list:
        self._drop_handback(f"hand-back re-targeted to item {seq}")
        return self._set_current(before, now, seq)

    # SETTING_CURRENT -> RETURNING
    def _ask_auto(self, before: State, now: float) -> list:
        self._auto_asked_at = now
        return self._ensure_mode(self.profile.auto, now)

    def _ask_auto_unconfirmed(self, before: State, now: float) -> list:
        self._handback_error(f"MISSION_SET_CURRENT {self.release_seq} not confirmed")
        return self._ask_auto(before, now)

    # RETURNING -> FREE
    def _handed_back(self, before: State, now: float) -> list:
        self.flying_target = None       # it flies its mission again
        self.handbacks += 1
        self._event(f"handed back to AUTO at item {self.release_seq}")
        return []

    # any held state -> OVERRIDDEN
    def _overridden(self, before: State, now: float, previous: int | None = None) -> list:
        for kind in list(self.channel.pending):
            self.channel.cancel(kind)
        self.want_target = self.flying_target = None
        self.modes.forget_assumed()
        self._event(f"mode changed to {self.modes.name()} by someone else "
                    f"(was {self.profile.name_of(previous)}): no longer commanding")
        return []

    # any held state -> FREE: another service has it
    def _let_go(self, before: State, now: float) -> list:
        for kind in list(self.channel.pending):
            self.channel.cancel(kind)
        self.want_target = self.flying_target = None
        self._event(f"let go in {self.modes.name()} (was {before.value}): another service commands it now")
        return []

    # FREE -> HOLDING, from the journal
    def _adopted(self, before: State, now: float, target: Target | None) -> list:
        self.want_target = target
        self._flying(target, now)
        self._sent_targets.clear()
        self._event("adopted: held by a previous run of ours (journal) or by the service we replace")
        return []

    # FREE -> HELD_ELSEWHERE
    def _note_held_elsewhere(self, before: State, now: float) -> list:
        self._event(f"found in {self.modes.name()} and no journal of ours says why: held by someone "
                    "else; not commanding it until it is back in AUTO")
        return []

    # OVERRIDDEN -> FREE, HELD_ELSEWHERE -> FREE
    def _allowed_again(self, before: State, now: float) -> list:
        self._event(f"mode {self.modes.name()}: commanding allowed again")
        return []

    # -- what the vehicle says ----------------------------------------------------------------
    def _on_heartbeat(self, msg, now: float) -> list:
        previous = self.modes.mode
        if not self.modes.on_heartbeat(msg, now):
            return []
        out: list = []
        cmd = self.channel.get(Kind.MODE)
        if cmd is not None and self.modes.shows(cmd.mode):
            self.channel.resolve(Kind.MODE, "HEARTBEAT", now, ok=True)
            self._mode_answered(ok=True, result="HEARTBEAT", now=now)
            out += self._after_mode(cmd.mode, now)
        if self.modes.shows(self.profile.auto):
            out += self._fire(Event.IN_AUTO, now)
        if self.modes.mode in self.profile.ours(self.form):
            out += self._fire(Event.OURS_MODE, now)
        else:
            out += self._fire(Event.FOREIGN_MODE, now, previous=previous)
        return out

    def _on_mission_current(self, msg, now: float) -> list:
        seq = int(msg.seq)
        # MISSION_CURRENT streams at 1 Hz whatever we sent: only the hand-back's own item
        # confirms MISSION_SET_CURRENT (GCS_MAVLINK::handle_mission_set_current echoes it)
        if self.state is not State.SETTING_CURRENT or seq != self.release_seq:
            return []
        if self.channel.get(Kind.SET_CURRENT) is not None:
            self.channel.resolve(Kind.SET_CURRENT, "MISSION_CURRENT", now, ok=True)
        return self._fire(Event.CURRENT_SET, now)

    def _on_answer(self, a: Answer, now: float) -> list:
        kind = a.cmd.kind
        if a.late:
            if a.ok:      # the aircraft is flying the older point until the newer one lands
                self._flying(a.cmd.target, now)
            return []
        if (kind is Kind.MODE and a.code == mavlink.MAV_RESULT_UNSUPPORTED and not self.legacy_set_mode):
            self.channel.fell_back()      # not a failure: the other way of asking
            self.legacy_set_mode = True
            self._event("DO_SET_MODE unsupported: falling back to the SET_MODE message")
            return self.channel.issue(self._mode_command(a.cmd.mode), now)
        if not a.ok:
            self._event(f"{a.cmd.label} failed: {a.result} after {a.cmd.attempts} attempt(s)")
            self._failures.append(("failed", a.cmd.label, str(a.result), int(a.cmd.attempts)))
        if kind is Kind.TARGET:
            if a.ok:
                self._flying(a.cmd.target, now)
                return []
            self._sent_targets = [(at, t) for at, t in self._sent_targets if t.key != a.cmd.target.key]
            if a.cmd.ack_command is None and a.code == mavlink.MAV_MISSION_ERROR:
                # ArduPlane's answer outside GUIDED (GCS_MAVLINK::handle_mission_item, when
                # handle_guided_request refuses): whatever the last heartbeat said, it is not in
                # GUIDED now, and it may be a pilot or a failsafe that took it: send nothing
                # until a fresh HEARTBEAT says which mode it is in
                self.modes.doubt(now)
            return []
        if kind is Kind.MODE:
            self._mode_answered(a.ok, a.result, now)
            if a.ok:
                self.modes.assume(a.cmd.mode, now)
                return self._after_mode(a.cmd.mode, now)
            return []
        # SET_CURRENT ran out of attempts: go on to AUTO unconfirmed
        return [] if a.ok else self._fire(Event.CURRENT_GAVE_UP, now)

    def _after_mode(self, mode: int, now: float) -> list:
        """A mode change just took: send what was waiting on it."""
        if mode == self.guided_mode and self.state is State.HOLDING and self.want_target is not None:
            return self._send_target(now)
        return []

    def _returning(self, now: float) -> list:
        """RETURNING: ask for AUTO again when it was refused or never showed; finish when a
        heartbeat shows AUTO after the request."""
        if self.state is not State.RETURNING or self.channel.get(Kind.MODE) is not None:
            return []
        auto = self.profile.auto
        if self.modes.shows(auto) and self.modes.mode_time is not None and self.modes.mode_time >= self._auto_asked_at:
            return self._fire(Event.AUTO_SEEN, now)
        if not self.modes.in_mode(auto, now) and now - self._mode_answered_at >= self.retry.cap:
            # refused, timed out, or accepted with no AUTO heartbeat since: keep asking (at
            # most once per backoff cap), an aircraft must not be left loitering in GUIDED
            self._handback_error(f"AUTO not entered ({self._mode_refusal or 'no AUTO heartbeat'}); asking again")
            self._mode_refusal = None
            return self._ensure_mode(auto, now)
        return []

    # -- sending ------------------------------------------------------------------------------
    def _send_target(self, now: float) -> list:
        t = self.want_target
        if t is None:
            return []
        ts, tc = self.target_system, self.target_component
        if self.form is CommandForm.POSITION_TARGET:
            # no ack exists: re-sent on every steer; a new point is a new command
            new = self._pt_target is None or self._pt_target.key != t.key
            self.channel.sent_unacknowledged(new)
            if new:
                self._pt_target = t
                self._sent(t, now)
            self._pt_sent_at = now
            return [encode_position_target(t, ts, tc, int(now * 1000))]
        pending = self.channel.get(Kind.TARGET)
        if pending is not None and pending.target.key == t.key:
            return []       # in flight: its own retry schedule re-sends the same bytes
        if pending is None and self.flying_target is not None and self.flying_target.key == t.key:
            return []       # already acknowledged
        if self.form is CommandForm.GUIDED_ITEM:
            cmd = PendingCommand(Kind.TARGET, "guided MISSION_ITEM_INT",
                                 lambda a, t=t: encode_guided_item(t, ts, tc), target=t)
        else:
            cmd = PendingCommand(Kind.TARGET, "COMMAND_INT DO_REPOSITION",
                                 lambda a, t=t: encode_reposition(t, ts, tc), target=t,
                                 ack_command=mavlink.MAV_CMD_DO_REPOSITION)
        self._sent(t, now)
        return self.channel.issue(cmd, now)

    def _sent(self, target: Target, now: float) -> None:
        self._sent_targets.append((now, target))
        if len(self._sent_targets) > 8:
            del self._sent_targets[:-4]

    def _ensure_mode(self, wanted: int, now: float) -> list:
        pending = self.channel.get(Kind.MODE)
        if pending is not None and pending.mode == wanted:
            return []
        if wanted == self.profile.auto:
            self._auto_asked_at = now
        return self.channel.issue(self._mode_command(wanted), now)

    def _mode_command(self, wanted: int) -> PendingCommand:
        ts, tc, name = self.target_system, self.target_component, self.profile.name_of(wanted)
        if self.legacy_set_mode:
            return PendingCommand(Kind.MODE, f"SET_MODE {name}", lambda a: encode_set_mode(wanted, ts),
                                  mode=wanted, ack_command=mavlink.MAVLINK_MSG_ID_SET_MODE)
        # confirmation = 0 on the first transmission, 1, 2 ... on re-sends (command.md)
        params = self.profile.set_mode_params(wanted)
        build: Callable[[int], object] = lambda a: encode_do_set_mode(wanted, ts, tc, a - 1, params)
        return PendingCommand(Kind.MODE, f"DO_SET_MODE {name}", build, mode=wanted,
                              ack_command=mavlink.MAV_CMD_DO_SET_MODE)

    # -- bookkeeping --------------------------------------------------------------------------
    def _mode_answered(self, ok: bool, result: str, now: float) -> None:
        self._mode_answered_at = now
        self._mode_refusal = None if ok else result

    def _flying(self, target: Target | None, now: float) -> None:
        self.flying_target, self.flying_target_time = target, now

    def _drop_handback(self, why: str) -> None:
        self.channel.cancel(Kind.SET_CURRENT)
        self.channel.cancel(Kind.MODE, mode=self.profile.auto)
        self._event("hand-back abandoned: " + why)

    def _handback_error(self, text: str) -> None:
        self.handback_errors.append(text)
        if len(self.handback_errors) > 32:
            del self.handback_errors[:-16]
        self._event("hand-back: " + text)

    def _event(self, text: str) -> None:
        self._events.append(text)
