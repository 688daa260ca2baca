"""The operator's alerts at each decision (groundstation.avoid.alerts grades them), and what a
forwarded GCS is told of them: STATUSTEXT on every edge, COLLISION about each of our aircraft in
a pair once a decision."""

from __future__ import annotations

import logging

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import alerts as alerts_mod
from groundstation.core.output import FORWARD, Send
from groundstation.mav.codec import collision_message, statustext

log = logging.getLogger("groundstation")


class Alerting:
    def __init__(self, p):
        self.p = p
        self.board = alerts_mod.AlertBoard(p)
        self.alerts: list[alerts_mod.Alert] = []
        self.measures: dict[tuple[int, int], alerts_mod.Measure] = {}

    def assess(self, d, pic, tracks, vehicles, ours: set, now: float) -> list[Send]:
        """This decision's pair measures, the alert machines, and what a forwarded GCS is told."""
        f = pic.fleet
        sysids = [t.sysid for t in tracks]
        commanding = set()
        for k, v in enumerate(vehicles):
            j = int(d.threat[k])
            if v is not None and j >= 0 and v.guided.holding and not v.guided.releasing:
                commanding.add(tuple(sorted((sysids[k], sysids[j]))))
        speed = f.speed if f.speed is not None else np.full(len(f), self.p.d_onesec)
        alt = [t.fix.alt for t in tracks]
        measures = alerts_mod.assess(sysids, f.x, f.y, f.heading, speed, alt, self.p, commanding)
        adsb = {t.sysid for t in tracks if not t.cooperative}
        return self.update(measures, adsb, ours, now)

    def update(self, measures, adsb: set, ours: set, now: float) -> list[Send]:
        self.measures = {m.pair: m for m in measures}
        self.alerts, edges, cleared = self.board.update(measures, now)
        out: list[Send] = []
        for a in edges:
            i, j = a.pair
            if a.level is alerts_mod.Level.NONE:
                text, sev = f"APF alert clear {i}-{j}", mavlink.MAV_SEVERITY_INFO
            else:
                text = (f"APF {a.level.name.lower()} {i}-{j}: miss {a.miss_m:.0f}m in {a.t_cpa_s:.0f}s, "
                        f"{a.range_m:.0f}m")
                sev = {alerts_mod.Level.ADVISORY: mavlink.MAV_SEVERITY_NOTICE,
                       alerts_mod.Level.WARNING: mavlink.MAV_SEVERITY_WARNING}.get(a.level, mavlink.MAV_SEVERITY_CRITICAL)
            log.info("alert %s: %s", a.edge.value, text)
            out.append(Send(FORWARD, None, statustext(text, sev)))
        # COLLISION once a decision (AP_Avoidance::handle_threat_gcs_notify: once a second while a
        # threat lasts, and a cleared one, at threat level NONE, for a few seconds after), about
        # each of our aircraft in the pair, from that aircraft's system id: a GCS shows COLLISION
        # on the vehicle that sent it, and has no other field to say which aircraft is threatened
        reports = [(a.pair, a.level, a.commanding, a.t_cpa_s, a.alt_delta_m, a.miss_m) for a in self.alerts]
        reports += [(m.pair, alerts_mod.Level.NONE, False, m.t_cpa_s, m.alt_delta_m, m.miss_m) for m in cleared]
        for pair, level, cmd, t_cpa, dalt, miss in reports:
            for me, other in (pair, pair[::-1]):
                if me in ours and me not in adsb:
                    out.append(Send(FORWARD, None, collision_message(other, level, cmd, t_cpa, dalt, miss,
                                                                    adsb=other in adsb), source=me))
        return out
