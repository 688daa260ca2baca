"""Giving an aircraft its signing key (or taking it away) over a trusted link: sans-IO.

``groundstation signing setup`` does what MAVProxy's ``signing setup PASSPHRASE`` does
(MAVProxy/modules/mavproxy_signing.py, ``SigningModule.cmd_signing_setup``): it sends
SETUP_SIGNING to the aircraft with the 32-byte key (the passphrase's SHA-256) and an
initial_timestamp of now, in MAVLink's 10 us units since 2015-01-01
(``get_signing_timestamp``). ``signing clear`` is MAVProxy's ``signing remove``
(``cmd_signing_remove``): an all-zero key with timestamp 0.

MAVLink has no acknowledgement for SETUP_SIGNING, and MAVProxy does not look for one. This
machine does: ArduPilot (libraries/GCS_MAVLink/GCS_Signing.cpp) answers the message only by
what it sends afterwards, so that is the proof:

* ``GCS_MAVLINK::handle_setup_signing`` stores the key and ``load_signing_key`` activates it at
  once on every link with MAVLINK_SIGNING_FLAG_SIGN_OUTGOING: from then on the aircraft's
  frames arrive signed with the key. A frame from the aircraft that verifies with the new key
  is the proof of a setup; an unsigned one, after a clear, the proof of the clear.
* It refuses while armed with the STATUSTEXT "ERROR: Won't setup signing when armed" (and says
  "ERROR: Failed to save signing key" when storage fails, "Signing is not enabled in this
  firmware" when built without signing): any of them fails the attempt at once, with its text.
* An unkeyed link accepts every frame, signed or not (the C library checks signatures only on a
  channel with ``signing`` set), so the first key may come unsigned, as MAVProxy sends it.
  Once a key is held, only a frame signed with it -- or any frame on channel 0, USB on a flight
  controller, SERIAL0 in SITL (``accept_unsigned_callback``) -- can change it: ``current_key``
  signs what we send.

The shell (``groundstation.tools.cli``) feeds every message from the link to :meth:`on_message` and
calls :meth:`poll`, sending what they return, until :attr:`done`; times are Unix seconds (the
signing clock).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.signing import Verdict, Verifier, frame_is_signed, timestamp_at

# What ArduPilot says when it will not take SETUP_SIGNING (GCS_Signing.cpp,
# GCS_MAVLINK::handle_setup_signing and its !AP_MAVLINK_SIGNING_ENABLED twin)
REFUSALS = ("Won't setup signing", "Failed to save signing key", "Signing is not enabled")


@dataclass(frozen=True)
class SetupTimes:
    listen_s: float = 5.0       # to hear the aircraft at all (it sends a HEARTBEAT every second)
    proof_s: float = 2.5        # after each SETUP_SIGNING, for a frame that proves it took
    attempts: int = 3           # SETUP_SIGNING sent at most this many times (it may be lost)


class State(enum.Enum):
    LISTENING = "listening"     # not heard from the aircraft yet
    SENT = "sent"               # SETUP_SIGNING sent, waiting for the proof
    DONE = "done"
    FAILED = "failed"


class Event(enum.Enum):
    HEARD = "heard"                 # a frame from the aircraft, not yet proof
    PROOF = "proof"                 # a frame that shows the key is in place (or gone)
    ALREADY = "already"             # heard before we sent: it already is as asked
    REFUSED = "refused"             # a STATUSTEXT refusing it
    TIMEOUT = "timeout"             # poll: this state's time is up, attempts left
    GIVE_UP = "give-up"             # poll: time up after the last attempt


TRANSITIONS: dict[tuple[State, Event], tuple[State, str]] = {
    (State.LISTENING, Event.HEARD): (State.SENT, "_send"),
    (State.LISTENING, Event.ALREADY): (State.DONE, "_already"),
    (State.LISTENING, Event.TIMEOUT): (State.FAILED, "_never_heard"),
    (State.SENT, Event.PROOF): (State.DONE, "_took"),
    (State.SENT, Event.REFUSED): (State.FAILED, "_refused"),
    (State.SENT, Event.TIMEOUT): (State.SENT, "_send"),
    (State.SENT, Event.GIVE_UP): (State.FAILED, "_gave_up"),
}


def setup_signing_message(target_system: int, target_component: int, key: bytes | None, now_unix: float):
    """SETUP_SIGNING as MAVProxy builds it: the key and now as initial_timestamp; ``key`` None
    is MAVProxy's ``signing remove``, 32 zero bytes and timestamp 0 (which ArduPilot's
    load_signing_key takes as "disable signing")."""
    if key is None:
        return mavlink.MAVLink_setup_signing_message(target_system, target_component, [0] * 32, 0)
    if len(key) != 32:
        raise ValueError("a MAVLink signing key is 32 bytes")
    return mavlink.MAVLink_setup_signing_message(target_system, target_component, list(key), timestamp_at(now_unix))


class Provisioner:
    """Set (``key``) or clear (``key`` None) one aircraft's signing key, and say whether it took.

    ``current_key``: the key the aircraft holds now, if any; it tells "still its old key" from
    "a key we do not know", and (in the shell) signs what we send so that a keyed aircraft
    listens. ``result`` is one line for the user; ``ok`` whether it took.
    """

    def __init__(self, sysid: int, key: bytes | None, now: float, *, compid: int = 1,
                 current_key: bytes | None = None, times: SetupTimes = SetupTimes()):
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid {sysid}: out of range 1..255")
        self.sysid, self.compid = int(sysid), int(compid)
        self.key, self.current_key, self.times = key, current_key, times
        self.clear = key is None
        self.new = Verifier(key) if key is not None else None
        self.old = Verifier(current_key) if current_key is not None else None
        self.state = State.LISTENING
        self.deadline = now + times.listen_s
        self.sent = 0
        self.heard_sysids: set[int] = set()
        self.seen = {"unsigned": 0, "new_key": 0, "old_key": 0, "unknown_key": 0}
        self.result = ""
        self.ok = False

    @property
    def done(self) -> bool:
        return self.state in (State.DONE, State.FAILED)

    # -- input ----------------------------------------------------------------------------
    def on_message(self, msg, now: float) -> list:
        """Every message from the link, with its frame (``msg.get_msgbuf()``)."""
        if self.done or msg.get_type() == "BAD_DATA":
            return []
        self.heard_sysids.add(msg.get_srcSystem())
        if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != self.compid:
            return []
        if msg.get_type() == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
            text = text.rstrip("\x00")
            if any(r in text for r in REFUSALS):
                return self._fire(Event.REFUSED, now, text=text)
        kind = self._classify(bytes(msg.get_msgbuf()), now)
        self.seen[kind] += 1
        if self.state is State.LISTENING:
            return self._fire(Event.ALREADY if self._as_asked(kind) else Event.HEARD, now, kind=kind)
        if self._as_asked(kind):
            return self._fire(Event.PROOF, now, kind=kind)
        return []

    def poll(self, now: float) -> list:
        if not self.done and now >= self.deadline:
            last = self.state is State.SENT and self.sent >= self.times.attempts
            return self._fire(Event.GIVE_UP if last else Event.TIMEOUT, now)
        return []

    def _classify(self, frame: bytes, now: float) -> str:
        if not frame_is_signed(frame):
            return "unsigned"
        # a verifier per key, each remembering its streams' timestamps: a replayed old frame is
        # no proof of anything
        if self.new is not None and self.new.check(frame, now) is Verdict.GOOD:
            return "new_key"
        if self.old is not None and self.old.check(frame, now) is Verdict.GOOD:
            return "old_key"
        return "unknown_key"

    def _as_asked(self, kind: str) -> bool:
        return kind == ("unsigned" if self.clear else "new_key")

    # -- the machine ----------------------------------------------------------------------
    def _fire(self, event: Event, now: float, **kw) -> list:
        entry = TRANSITIONS.get((self.state, event))
        if entry is None:
            return []
        self.state, action = entry
        return getattr(self, action)(now, **kw)

    def _send(self, now: float, kind: str = "") -> list:
        self.sent += 1
        self.deadline = now + self.times.proof_s
        return [setup_signing_message(self.sysid, self.compid, self.key, now)]

    def _gave_up(self, now: float) -> list:
        self.result = f"sysid {self.sysid}: SETUP_SIGNING sent {self.sent} times and it did not take: " + self._evidence()
        return []

    def _evidence(self) -> str:
        s = self.seen
        if self.clear:
            return (f"its frames are still signed ({s['old_key'] + s['new_key'] + s['unknown_key']} since), so it "
                    f"holds its key (armed, or our SETUP_SIGNING not signed with the key it holds: give it "
                    f"with --signing-key)")
        if s["old_key"]:
            return f"it still signs with the current key ({s['old_key']} frames)"
        if s["unknown_key"]:
            return (f"it signs with a key that is neither this one nor the current one ({s['unknown_key']} frames): "
                    f"it holds another key and ignores a SETUP_SIGNING not signed with it; give that one as "
                    f"--current-key FILE")
        return (f"its frames are still unsigned ({s['unsigned']} since the first SETUP_SIGNING): not "
                f"taken (signing disabled on that link, or the message lost)")

    def _already(self, now: float, kind: str) -> list:
        self.ok = True
        self.result = (f"sysid {self.sysid} does not sign: nothing to clear" if self.clear else
                       f"sysid {self.sysid} already signs with this key: nothing sent")
        return []

    def _never_heard(self, now: float) -> list:
        others = sorted(self.heard_sysids - {self.sysid})
        heard = f"heard sysids {', '.join(map(str, others))}" if others else "heard nothing"
        comp = f" component {self.compid}" if self.sysid in self.heard_sysids else ""
        self.result = f"no frame from sysid {self.sysid}{comp} in {self.times.listen_s:g} s ({heard})"
        return []

    def _took(self, now: float, kind: str) -> list:
        self.ok = True
        self.result = (f"sysid {self.sysid}: signing cleared (its frames now arrive unsigned)" if self.clear else
                       f"sysid {self.sysid}: key installed (its frames now arrive signed with it)")
        return []

    def _refused(self, now: float, text: str) -> list:
        self.result = f"sysid {self.sysid} refused SETUP_SIGNING: {text!r}"
        if "armed" in text:
            self.result += " (ArduPilot takes a key only while disarmed)"
        return []
