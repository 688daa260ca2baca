"""Which frames the core admits, and which address it trusts for each aircraft.

Signing first: with a key, a frame signed with it is admitted as signed; a bad signature, a
replay or a stale timestamp never is; an unsigned frame is refused under ``require_signing``,
or in the name of an aircraft that has signed (ArduPilot's GCS_Signing: an aircraft that signs
signs everything). Then the route: on a link with many peers (a udpin port), an aircraft's
replies go to the one address the core trusts for it; the route moves only for a source that
proves itself (:meth:`Router.another_source`). Every route the core sets leaves it in
``Output.routes``; the shell's link keeps its copy from those alone.
"""

from __future__ import annotations

import logging

from groundstation.core.output import Send
from groundstation.mav.codec import statustext
from groundstation.mav.signing import Verdict, Verifier

log = logging.getLogger("groundstation")


class Router:
    """``unix_offset``: the core's now + this = Unix time (signing timestamps)."""

    def __init__(self, cfg, unix_offset: float = 0.0):
        self.cfg, self.unix_offset = cfg, float(unix_offset)
        self.verifier = Verifier(cfg.signing_key) if cfg.signing_key else None
        self.rejected = {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}
        self.route_alerts = 0
        self.changed: dict = {}          # (link, sysid) -> source, since the last drain

    def drain(self) -> dict:
        out, self.changed = self.changed, {}
        return out

    def admit(self, known, msg, now: float) -> tuple[bool, bool]:
        """(admitted, signed with our key) for a frame in the name of ``known`` (a Vehicle, or
        None). Without a key everything is admitted, unsigned."""
        if self.verifier is None:
            return True, False
        verdict = self.verifier.check(msg.get_msgbuf(), now + self.unix_offset)
        if verdict is Verdict.BAD:
            self.rejected["bad"] += 1             # wrong key, replayed, or stale: never taken
            return False, False
        if verdict is Verdict.GOOD:
            return True, True
        if self.cfg.require_signing:
            self.rejected["unsigned"] += 1
            return False, False
        if known is not None and known.signed:
            # an aircraft that signs signs everything (ArduPilot's GCS_Signing): an unsigned
            # frame in its name is someone else's, and moves nothing of it
            self.rejected["unsigned_from_signed"] += 1
            return False, False
        return True, False

    def route(self, v, source, now: float | None = None) -> None:
        """Trust ``source`` for ``v`` from now on."""
        v.source = source
        if now is not None:
            v.source_seen_at = now
        if source is not None:
            self.changed[(v.link, v.sysid)] = source

    def another_source(self, v, source, msg, signed: bool, now: float) -> tuple[bool, list]:
        """A frame in v's name from another address than its route. The route moves only for a
        source that proves itself: a frame signed with our key, or, without signing, a stream
        that continues the aircraft's own (the next MAVLink sequence number from its autopilot,
        with the old address silent for ``route_quiet_s``: a radio that rebound its port), never
        for a lone HEARTBEAT. Anything else is two sources claiming one sysid: it is reported,
        the frame is dropped, and the aircraft is not commanded while the doubt lasts."""
        last = v.track.loss.last.get(msg.get_srcComponent())
        continues = last is not None and msg.get_seq() == (last + 1) % 256
        if signed or (continues and now - v.source_seen_at >= self.cfg.route_quiet_s):
            log.warning("%s: moved from %s to %s (%s)", v.track.name, v.source, source,
                        "signed" if signed else "its stream continues")
            self.route(v, source, now)
            return True, []
        v.route_doubt_at = now
        self.route_alerts += 1
        if v.rival != source or now - v.rival_reported_at > 10.0:
            v.rival, v.rival_reported_at = source, now
            log.warning("%s: two sources claim it: %s (trusted) and %s; not commanding it while in doubt",
                        v.track.name, v.source, source)
            return False, [Send(v.link, v.sysid, statustext(f"APF: 2 sources claim sysid {v.sysid}"))]
        return False, []
