"""One active service per airspace, and what it takes over (groundstation.mav.peers decides the
role; this module does what a role change means for the aircraft).

A standby that becomes active adopts every aircraft the service it replaces held (by that
one's journal, or found in the hold mode); a service restarting on its own journal takes back
what it held; one that lets go never fights the other. :class:`Held` is the journal's record
of one held aircraft is ``groundstation.core.output``'s.
"""

from __future__ import annotations

import logging
import math
import random

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.core.output import Held, Send
from groundstation.mav.commands import Target
from groundstation.mav.handover import State
from groundstation.mav.peers import Action, Beacon, Presence, Role

log = logging.getLogger("groundstation")

class Roles:
    """The service's role and its consequences for ``vehicles`` (the core's own dict)."""

    def __init__(self, cfg, links: int, vehicles: dict, inherited: list | None = None):
        self.cfg, self.links, self.vehicles = cfg, int(links), vehicles
        self.inherited = {(h.link, h.sysid): h for h in (inherited or [])}
        # a service restarting on a journal of its own was the active one when it died: it takes
        # its aircraft back at once rather than listening first (if a standby took over meanwhile,
        # both are active for a moment and the nonce decides)
        role = Role.STANDBY if cfg.standby else (Role.ACTIVE if self.inherited else Role.LISTENING)
        self.nonce = cfg.nonce if cfg.nonce is not None else random.SystemRandom().randrange(1, 0xFFFF)
        self.presence = Presence(self.nonce, role, cfg.peer_listen_s, cfg.peer_timeout_s)
        self.aircraft_since: float | None = None     # the first aircraft heartbeat (peers.py: the listening window)
        self.next_beacon = -math.inf
        self.read_journal: str | None = None          # what the shell must read (Output.read_journal)
        self.tick_soon = False
        self.let_go: list = []                        # vehicles let go, for the core's event log

    @property
    def role(self) -> Role:
        return self.presence.role

    @property
    def commanding(self) -> bool:
        return self.role in (Role.ACTIVE, Role.STOPPING)

    def update(self, now: float, started: float | None) -> None:
        """At every poll, not only at ticks: a standby takes over within a poll of the active
        one's timeout, and its first command follows at once (tick_soon)."""
        if started is not None:
            self.apply(self.presence.update(now, started, self.aircraft_since), now)

    def heard(self, nonce: int, role, how: str, now: float) -> None:
        """Another service's HEARTBEAT or TIMESYNC answer."""
        self.apply(self.presence.heard(nonce, role, how, now), now)

    def stop(self, now: float) -> None:
        self.apply(self.presence.stop(now), now)

    def apply(self, changes, now: float) -> None:
        for c in changes:
            (log.warning if c.after is Role.STANDBY else log.info)("%s", c.why)
            if c.action is Action.TAKE_OVER or c.action is Action.ADOPT:
                self.take_over([], now)           # by the aircraft's modes; the shell adds the journal's targets
                self.read_journal = "take-over"
            elif c.action is Action.ADOPT_JOURNAL:
                self.read_journal = "journal"
            elif c.action is Action.LET_GO:
                for v in self.vehicles.values():
                    if v.guided.holding:
                        v.guided.let_go(now)      # the other service commands it now: never fight it
                        self.let_go.append(v)

    def beacon(self, now: float) -> list[Send]:
        """TIMESYNC requests, ``beacon_hz`` a second, to every aircraft on every link: their
        answers give our round trip and, behind MAVProxy, tell the other services we are here."""
        if self.cfg.beacon_hz <= 0 or now < self.next_beacon:
            return []
        self.next_beacon = now + 1.0 / self.cfg.beacon_hz
        ts1 = Beacon.at(self.nonce, self.role, now).ts1()
        return [Send(i, None, mavlink.MAVLink_timesync_message(0, ts1)) for i in range(self.links)]

    def take_over(self, inherited: list, now: float, by_modes: bool = True) -> None:
        """A standby became active: every aircraft held by the service it replaces (the shared
        journal's, or, without one, any found in its hold mode) is adopted, so the next tick hands
        it back or keeps it held. ``by_modes`` False: only the journal's (a service that became
        active after listening never takes an aircraft someone else holds on its mode alone)."""
        journaled = {(h.link, h.sysid): h for h in inherited}
        for key, v in self.vehicles.items():
            h = journaled.pop(key, None)
            if h is None and not by_modes:
                continue
            target = Target(*h.target) if h is not None and h.target else v.guided.flying_target
            if v.adopted and v.guided.state is State.HOLDING:
                if target is not None and v.guided.flying_target is None:
                    v.guided.learn_target(target)     # the journal knows what it was flying
                continue
            # while we stood by, nothing of ours put anything in GUIDED: an aircraft in its hold
            # mode now is the replaced service's (held elsewhere, or seen entering it from AUTO)
            if v.guided.state not in (State.FREE, State.HELD_ELSEWHERE) or not v.guided.modes.shows(v.guided.guided_mode):
                continue
            v.guided.adopt(target, now)
            v.adopted, v.last_repelled = True, -math.inf
            if h is not None and v.place.expected is None:
                v.place.expected = h.resume_seq
            log.warning("%s: held by the service we replace (%s); adopted", v.track.name,
                        "its journal says so" if h is not None else f"found in {v.guided.modes.name()}")
        self.inherited.update(journaled)
        self.tick_soon = True

    def first_heartbeat(self, v, now: float) -> None:
        """The vehicle's first heartbeat: was it left in GUIDED, and by whom?"""
        h = self.inherited.pop((v.link, v.sysid), None)
        in_hold = v.guided.modes.shows(v.guided.guided_mode)
        if h is not None:
            if in_hold:
                target = Target(*h.target) if h.target else None
                v.guided.adopt(target, now)
                v.adopted = True
                v.last_repelled = -math.inf          # handed back at the next tick unless repelled
                if v.place.expected is None:
                    v.place.expected = h.resume_seq
                log.warning("%s: left in %s by this service's previous run (journal, %s); adopted: "
                            "handing it back at item %d unless it is still repelled",
                            v.track.name, v.guided.modes.name(), h.state, v.place.resume_seq)
            else:
                log.warning("%s: held by the previous run (journal) but now in %s: nothing to hand back",
                            v.track.name, v.guided.modes.name())
        elif in_hold:
            v.guided.found_held(now)
            log.warning("%s: found in %s and no journal of ours says why: held by someone else; "
                        "not commanding it until it is back in AUTO", v.track.name, v.guided.modes.name())

    def held_records(self, now: float) -> list[Held]:
        """What the journal must say now: every aircraft this service holds, and, until they are
        heard, those a previous run held."""
        out = []
        for v in self.vehicles.values():
            g = v.guided
            if not g.holding:
                continue
            t = g.flying_target or g.want_target
            out.append(Held(v.link, v.sysid, g.state.value, (t.lat, t.lon, t.alt) if t else None,
                            v.place.resume_seq, round(now, 3)))
        out += [h for k, h in self.inherited.items() if k not in self.vehicles]
        return out
