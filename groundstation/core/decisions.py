"""The decision book: every decision the core takes about an aircraft, and why, with no I/O.

A decision is one of :data:`KINDS`: an intervention (an aircraft taken into GUIDED), a change
of target while it is held, a hand-back to AUTO, a lost track, or a command refused or failed.
:class:`DecisionBook` builds the records (:func:`record`), keeps the recent ones for the
operator's page, and holds a target's or a hand-back's record until its answer is known; the
new ones leave the core in its :class:`~groundstation.core.output.Output`, and the shell's
``groundstation.shell.decision_log`` writes them.
"""

from __future__ import annotations

from collections import deque

from groundstation.avoid import geo
from groundstation.mav.commands import CommandForm
from groundstation.mav.handover import State

INTERVENTION = "intervention"
TARGET_CHANGE = "target-change"
HAND_BACK = "hand-back"
LOST_TRACK = "lost-track"
REFUSED = "refused"
FAILED = "failed"
KINDS = (INTERVENTION, TARGET_CHANGE, HAND_BACK, LOST_TRACK, REFUSED, FAILED)

FIELDS = ("t", "t_s", "kind", "aircraft", "link", "intruders", "range_m", "bearing_deg", "miss_m", "t_cpa_s",
          "avoidance", "form", "target", "ack", "detail")


def record(**kw) -> dict:
    """A record with every field, in :data:`FIELDS` order; unknown names are an error."""
    unknown = set(kw) - set(FIELDS)
    if unknown:
        raise ValueError(f"decision record: unknown field(s) {sorted(unknown)}")
    if kw.get("kind") not in KINDS:
        raise ValueError(f"decision record: kind {kw.get('kind')!r} is not one of {', '.join(KINDS)}")
    # rounded here, once, so that the file, the API and the page carry the same numbers
    return {f: _round(kw.get(f)) for f in FIELDS}


def _round(v):
    if isinstance(v, float):
        return round(v, 7) if abs(v) < 1000 else round(v, 3)      # a Unix time to the millisecond
    return v


class DecisionBook:
    """``unix_offset``: the core's now + this = Unix time (a record's ``t``)."""

    def __init__(self, cfg, unix_offset: float = 0.0):
        self.cfg, self.unix_offset = cfg, float(unix_offset)
        self.started: float | None = None
        self.recent: deque[dict] = deque(maxlen=1000)     # for the page
        self.new: list[dict] = []                          # not yet handed to the shell
        self.awaiting: dict[tuple[int, int], tuple[dict, object, float]] = {}   # a target or hand-back's answer

    def drain(self) -> list[dict]:
        out, self.new = self.new, []
        return out

    def decide(self, now: float, kind: str, v, awaiting=None, **fields) -> dict:
        started = self.started if self.started is not None else now
        r = record(t=now + self.unix_offset, t_s=round(now - started, 3), kind=kind, aircraft=v.sysid, link=v.link,
                   avoidance=f"{self.cfg.avoidance}/{self.cfg.policy}", form=v.form.value, **fields)
        if awaiting is None:
            self.recent.append(r)
            self.new.append(r)
        else:
            if v.track.key in self.awaiting:
                self.emit(v.track.key, "superseded")
            self.awaiting[v.track.key] = (r, awaiting, now)
        return r

    def emit(self, key, ack: str) -> None:
        r, _, _ = self.awaiting.pop(key)
        r["ack"] = ack
        self.recent.append(r)
        self.new.append(r)

    def target(self, v, k: int, d, tracks, target, fleet, alerts, measures, now: float, kind: str,
               sent_bearing: float | None = None) -> None:
        """A target sent to ``v`` (row ``k`` of decision ``d``): who it avoids, and how close.
        ``sent_bearing``: the bearing from the fix to the target sent; said where it is not the
        decision's (the fence's rules turned it: avoid.plan.plan)."""
        turned = sent_bearing is not None and abs(float(geo.wrap180(sent_bearing - d.bearing[k]))) > 1.0
        j = int(d.threat[k])
        me = v.sysid
        intruders = [tracks[j].sysid] if j >= 0 else []
        intruders += [q for a in alerts if me in a.pair for q in a.pair if q != me and q not in intruders]
        m = measures.get(tuple(sorted((me, intruders[0])))) if intruders else None
        brg = float(geo.compass(fleet.x[j] - fleet.x[k], fleet.y[j] - fleet.y[k])) if j >= 0 else None
        self.decide(now, kind, v, awaiting=("target", target, v.guided.handbacks), intruders=intruders,
                    range_m=None if j < 0 else round(float(d.threat_dist[k]), 1),
                    bearing_deg=None if brg is None else round(brg, 1),
                    miss_m=None if m is None else round(m.miss_m, 1), t_cpa_s=None if m is None else round(m.t_cpa_s, 1),
                    target={"lat": round(target.lat, 7), "lon": round(target.lon, 7), "alt": round(target.alt, 1)},
                    detail=f"APF bearing {d.bearing[k]:.0f}, turn {d.turn[k]:+.1f}"
                    + (f", sent on {sent_bearing:.0f} (the fence's rules)" if turned else "")
                    + ("" if j >= 0 else " (steer policy)" if self.cfg.policy == "steer"
                       else f" (no force this tick: held for {self.cfg.hold_s:.0f} s after the last)"))

    def handback(self, v, seq: int, now: float, why: str) -> None:
        self.decide(now, HAND_BACK, v, awaiting=("handback", seq, v.guided.handbacks),
                    target={"mission_item": int(seq)}, detail=why)

    def failures(self, v, now: float) -> None:
        """The refusals and failures ``v``'s hand-over machine reports, each a decision."""
        for kind, what, result, attempts in v.guided.drain_failures():
            ack = f"{result}" + (f" after {attempts} attempt(s)" if attempts else "")
            pending = self.awaiting.get(v.track.key)
            if kind == "failed" and pending is not None and pending[1][0] == "target" and "MODE" not in what:
                self.emit(v.track.key, "failed: " + ack)       # the target command it awaited
            self.decide(now, kind=REFUSED if kind == "refused" else FAILED, v=v, ack=ack, detail=what)

    def resolve(self, vehicles: dict, now: float) -> None:
        """A target's or a hand-back's answer, written into its decision once known."""
        acks = {CommandForm.GUIDED_ITEM: "MISSION_ACK", CommandForm.REPOSITION: "COMMAND_ACK",
                CommandForm.POSITION_TARGET: "the track turning to it"}
        for key, (r, (what, arg, handbacks), t0) in list(self.awaiting.items()):
            g = vehicles[key].guided
            if what == "target":
                if g.flying_target == arg and g.flying_target_time is not None:
                    self.emit(key, f"accepted ({acks.get(g.form, 'ack')}) after {max(0.0, g.flying_target_time - t0):.2f} s")
                elif g.want_target != arg:
                    self.emit(key, "superseded" if g.state is State.HOLDING or g.releasing
                              else f"not flown: {g.state.value}")
            else:
                if g.handbacks > handbacks:
                    self.emit(key, f"AUTO seen after {now - t0:.2f} s")
                elif g.state is State.HOLDING:
                    self.emit(key, "abandoned: steered again")
                elif g.state is State.OVERRIDDEN:
                    self.emit(key, f"overridden: {g.modes.name()}")
            if key in self.awaiting and now - t0 > self.cfg.decision_answer_s:
                self.emit(key, f"no answer in {self.cfg.decision_answer_s:.0f} s")

    def lost_tracks(self, vehicles, now: float) -> None:
        """A track newly lost (no position for ``lost_timeout``), once per loss."""
        for v in vehicles:
            if v.track.fix is None:
                continue
            lost = v.track.is_lost(now, self.cfg.lost_timeout)
            if lost and not v.lost_reported:
                f = v.track.fix
                self.decide(now, LOST_TRACK, v, target=None, ack=None,
                            detail=f"no position for {v.track.age(now):.1f} s; last at {f.lat:.6f},{f.lon:.6f}; "
                                   f"avoided at its prediction for {self.cfg.forget_after:.0f} s"
                                   + ("; held: not commanded while lost" if v.guided.holding else ""))
            v.lost_reported = lost
