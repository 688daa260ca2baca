"""One active service per airspace (issue 18): which service commands, as a sans-IO machine.

Every service says what it is and who it is (a random nonce) in two places, because routers
differ in what they let one ground station hear of another:

* its HEARTBEAT, once a tick: system_status MAV_STATE_BOOT (listening), MAV_STATE_ACTIVE or
  MAV_STATE_STANDBY, and ``APF_MARK | nonce`` in custom_mode, which a GCS heartbeat leaves
  unused. A router that forwards between its endpoints (mavlink-router) carries it to the
  other services.
* the ``ts1`` of its TIMESYNC requests, ``beacon_hz`` a second (see :class:`Beacon`). MAVProxy
  forwards a GCS's messages only to the aircraft (mavproxy.py ``process_mavlink`` writes them
  to ``mpstate.master(target_sysid)``, or to the one ``mavfwd_link``; no setting forwards one
  ``--out`` to another), so two services on two of its ``--out``s never hear each other's
  HEARTBEAT. But ArduPilot answers every TIMESYNC request with ``ts1`` copied back unchanged,
  broadcast on the channel it came in on with no target (GCS_MAVLINK::handle_timesync:
  ``rsync.ts1 = tsync.ts1; mavlink_msg_timesync_send(chan, rsync.tc1, rsync.ts1)``; ArduPlane
  4.7's TIMESYNC has no target fields), and MAVProxy copies every message of its master to
  every ``--out`` (mavproxy_link.py ``master_callback``). So each aircraft's answer to one
  service's request reaches every service behind the same MAVProxy, and ``ts1`` says whose
  request it answers and in what role: the other service's presence, heard through the
  aircraft. ArduPilot tags its own requests the same way (GCS_MAVLINK::timesync_timestamp_ns
  adds its sysid "to ensure we only consider responses to our own timesync request
  messages"); our tag also keeps a peer's answers out of our round-trip estimate.

The machine: :class:`Role`, changed only through :data:`TRANSITIONS`.

* LISTENING: just started, commands nothing. It becomes ACTIVE after ``listen_s`` in which it
  heard aircraft and no claimant (below). Behind MAVProxy a peer is heard only through an
  aircraft, so the window runs from the first aircraft heard, not from start: two services
  started before any aircraft would otherwise both go active unheard.
* A *claimant* is a peer we defer to: an active one, or a listening one with a lower nonce (it
  will be active first: two services started together settle without both commanding).
* STANDBY: tracks, predicts and logs, commands nothing; becomes ACTIVE when no claimant has
  been heard for ``timeout_s`` (its first command follows at once), taking over what the one
  it replaces held. A forced standby (``--standby``) starts here and takes over only from an
  active service it has heard; until it hears one it is a monitor.
* ACTIVE: commands. Two active services (a restart on its journal while a standby took over,
  two standbys taking over together) settle on the lower nonce: the other lets go of what it
  holds, and the one that stays adopts those aircraft when the other stops being active.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

APF_MARK = 0x4150 << 16        # "AP" in the high half of a GCS HEARTBEAT's custom_mode


class Role(enum.Enum):
    LISTENING = "listening"     # just started: commands nothing until it knows there is no claimant
    ACTIVE = "active"
    STANDBY = "standby"
    # asked to stop (Ctrl-C, SIGTERM, --duration): still commanding what it holds until each is
    # clear, taking nothing new (station.GroundStation.stop); to its peers it is still active, so
    # that no standby takes over an aircraft it is still steering
    STOPPING = "stopping"


class Event(enum.Enum):
    QUIET = "quiet"                        # listened listen_s with aircraft in hearing, no claimant
    ACTIVE_PEER = "active-peer"            # an active peer whose nonce is higher than ours
    SENIOR_ACTIVE = "senior-active"        # an active peer whose nonce is lower
    SENIOR_LISTENER = "senior-listener"    # a listening peer whose nonce is lower
    PEER_STOPPED = "peer-stopped"          # an active peer now stands by, or has been silent timeout_s
    GONE = "gone"                          # no claimant heard for timeout_s
    STOP = "stop"                          # we were asked to stop


class Action(enum.Enum):
    NONE = "none"
    TAKE_OVER = "take-over"        # adopt what the service we replace held (journal, modes)
    LET_GO = "let-go"              # stop commanding what we hold: the other service has it now
    ADOPT = "adopt"                # a peer stopped being active: adopt what it left held
    ADOPT_JOURNAL = "adopt-journal"   # active after listening: take back what a gone writer's journal says


# (role, event) -> (next role, action). A pair not here changes nothing (a standby hearing an
# active peer only notes the time; an active one hearing a higher nonce stays, the other yields).
TRANSITIONS: dict[tuple[Role, Event], tuple[Role, Action]] = {
    # a shared journal found at start whose writer was running (journal.py) is re-read: if that
    # writer has gone since, what it held is ours to hand back
    (Role.LISTENING, Event.QUIET): (Role.ACTIVE, Action.ADOPT_JOURNAL),
    (Role.LISTENING, Event.ACTIVE_PEER): (Role.STANDBY, Action.NONE),
    (Role.LISTENING, Event.SENIOR_ACTIVE): (Role.STANDBY, Action.NONE),
    (Role.LISTENING, Event.SENIOR_LISTENER): (Role.STANDBY, Action.NONE),
    (Role.ACTIVE, Event.SENIOR_ACTIVE): (Role.STANDBY, Action.LET_GO),
    (Role.ACTIVE, Event.PEER_STOPPED): (Role.ACTIVE, Action.ADOPT),
    (Role.STANDBY, Event.GONE): (Role.ACTIVE, Action.TAKE_OVER),
    (Role.ACTIVE, Event.STOP): (Role.STOPPING, Action.NONE),
}

WHY = {
    Event.QUIET: "no other active service heard: active",
    Event.ACTIVE_PEER: "another service is active: standing by",
    Event.SENIOR_ACTIVE: "another active service has the lower nonce: standing by",
    Event.SENIOR_LISTENER: "another service starting with us has the lower nonce: standing by",
    Event.PEER_STOPPED: "the other active service stopped commanding: adopting what it left held",
    Event.GONE: "taking over",
    Event.STOP: "stopping: handing each held aircraft back when it is clear",
}

# HEARTBEAT system_status per role, and back
STATUS_OF = {Role.LISTENING: mavlink.MAV_STATE_BOOT, Role.ACTIVE: mavlink.MAV_STATE_ACTIVE,
             Role.STANDBY: mavlink.MAV_STATE_STANDBY, Role.STOPPING: mavlink.MAV_STATE_ACTIVE}
ROLE_OF_STATUS = {v: k for k, v in STATUS_OF.items() if k is not Role.STOPPING}


@dataclass(frozen=True)
class Beacon:
    """What we put in a TIMESYNC request's ts1, and read back from every answer.

    Bits 62-50: TS_MARK (bit 62 set: as nanoseconds that is after 2116, so no clock in ns or
    us, Unix or since boot, that another sender puts there can carry it); 49-48: the role;
    47-32: the nonce; 31-0: our clock in microseconds, modulo 2**32 (71 minutes: far beyond any
    round trip). The responder only copies ts1 back, so its layout is ours to choose."""

    nonce: int
    role: Role
    t_us: int

    TS_MARK = 0x1A50
    ROLE_CODE = {Role.LISTENING: 0, Role.ACTIVE: 1, Role.STANDBY: 2, Role.STOPPING: 1}
    CODE_ROLE = {0: Role.LISTENING, 1: Role.ACTIVE, 2: Role.STANDBY}

    @classmethod
    def at(cls, nonce: int, role: Role, now: float) -> "Beacon":
        return cls(int(nonce) & 0xFFFF, role, int(round(now * 1e6)) & 0xFFFFFFFF)

    def ts1(self) -> int:
        return (self.TS_MARK << 50) | (self.ROLE_CODE[self.role] << 48) | (self.nonce << 32) | self.t_us

    @classmethod
    def decode(cls, ts1: int) -> "Beacon | None":
        if ts1 < 0 or ts1 >> 50 != cls.TS_MARK:
            return None
        role = cls.CODE_ROLE.get((ts1 >> 48) & 3)
        return None if role is None else cls((ts1 >> 32) & 0xFFFF, role, ts1 & 0xFFFFFFFF)

    def age(self, now: float) -> float:
        """Seconds since this beacon was sent, on the sender's clock (ours, for our own)."""
        return ((int(round(now * 1e6)) - self.t_us) & 0xFFFFFFFF) / 1e6


def heartbeat_message(role: Role = Role.ACTIVE, nonce: int = 0):
    """Ours: a GCS (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID), as heartbeat.md asks of a GCS; its
    system_status says our role, and custom_mode carries APF_MARK and our nonce."""
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0,
                                             APF_MARK | (int(nonce) & 0xFFFF), STATUS_OF[role], 3)


def is_peer_heartbeat(msg) -> bool:
    return (msg.get_type() == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS
            and msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID and (msg.custom_mode & 0xFFFF0000) == APF_MARK)


def heartbeat_sign(msg) -> tuple[int, Role] | None:
    """(nonce, role) of a peer's HEARTBEAT, or None if its status is none of ours."""
    role = ROLE_OF_STATUS.get(msg.system_status)
    return None if role is None else (msg.custom_mode & 0xFFFF, role)


@dataclass
class Peer:
    role: Role
    via: str            # "heartbeat" or "timesync" (an aircraft's answer to the peer's request)
    at: float           # when we last heard it


@dataclass(frozen=True)
class Change:
    before: Role
    event: Event
    after: Role
    action: Action
    why: str


class Presence:
    """The role machine of one service. ``heard`` takes each sign of a peer; ``update`` the
    time; both return the :class:`Change` s fired, for the core to act on and log."""

    MAX_PEERS = 16

    def __init__(self, nonce: int, role: Role, listen_s: float, timeout_s: float):
        self.nonce = int(nonce)
        self.role = role
        self.listen_s, self.timeout_s = float(listen_s), float(timeout_s)
        self.claimant_at = -math.inf       # last sign of a peer we defer to
        self.claimant: int | None = None
        self.peers: dict[int, Peer] = {}
        self.changes: list[tuple[float, str]] = []
        self.transitions: list[tuple[Role, Event, Role]] = []

    def heard(self, nonce: int, role: Role, via: str, now: float) -> list[Change]:
        nonce = int(nonce)
        if nonce == self.nonce:
            return []                                # our own, looped back by a router
        prev = self.peers.get(nonce)
        self.peers[nonce] = Peer(role, via, now)
        if len(self.peers) > self.MAX_PEERS:
            del self.peers[min(self.peers, key=lambda k: self.peers[k].at)]
        event = None
        if role is Role.ACTIVE:
            event = Event.SENIOR_ACTIVE if nonce < self.nonce else Event.ACTIVE_PEER
        elif role is Role.LISTENING and nonce < self.nonce:
            event = Event.SENIOR_LISTENER
        elif prev is not None and prev.role is Role.ACTIVE:
            event = Event.PEER_STOPPED                # it stands by now
        if event in (Event.SENIOR_ACTIVE, Event.ACTIVE_PEER, Event.SENIOR_LISTENER):
            self.claimant_at, self.claimant = now, nonce
        return self._fire(event, now, f"nonce {nonce}, heard by {via}") if event else []

    def update(self, now: float, started: float, aircraft_since: float | None) -> list[Change]:
        out: list[Change] = []
        for nonce, p in list(self.peers.items()):
            if p.role is Role.ACTIVE and now - p.at >= self.timeout_s:
                del self.peers[nonce]
                out += self._fire(Event.PEER_STOPPED, now, f"nonce {nonce} silent {now - p.at:.1f} s")
        if (self.role is Role.LISTENING and aircraft_since is not None
                and now - max(started, aircraft_since) >= self.listen_s):
            out += self._fire(Event.QUIET, now, "")
        # a standby that never heard a claimant (a forced one, alone) has no one to replace
        if self.role is Role.STANDBY and self.claimant is not None and now - self.claimant_at >= self.timeout_s:
            out += self._fire(Event.GONE, now, f"the service we stood by for (nonce {self.claimant}) "
                                               f"is silent {now - self.claimant_at:.1f} s")
        return out

    def stop(self, now: float) -> list[Change]:
        return self._fire(Event.STOP, now, "")

    def _fire(self, event: Event, now: float, detail: str) -> list[Change]:
        entry = TRANSITIONS.get((self.role, event))
        if entry is None:
            return []
        after, action = entry
        before, self.role = self.role, after
        self.transitions.append((before, event, after))
        if before is not after:
            self.changes.append((round(now, 3), after.value))
        if len(self.transitions) > 64:
            del self.transitions[:-32]
        return [Change(before, event, after, action, f"{WHY[event]} ({detail})" if detail else WHY[event])]

    def status(self, now: float) -> list[dict]:
        return [{"nonce": n, "role": p.role.value, "via": p.via, "age_s": round(now - p.at, 2)}
                for n, p in sorted(self.peers.items())]
