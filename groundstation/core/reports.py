"""What the core reports of itself, read-only: the status file, the operator's snapshot, the
exit summary's per-aircraft rows. Plain data, built from the station's state at ``now``."""

from __future__ import annotations

import math

import numpy as np

from groundstation.avoid import geo, predict
from groundstation.core.picture import local
from groundstation.core.vehicle import Vehicle, known_goal
from groundstation.mav.handover import State


def vehicle_status(gs, v: Vehicle, now: float) -> dict:
    return {**v.track.status(now, gs.cfg.lost_timeout), "autopilot": v.profile.name, "phase": v.phase.value,
            "min_separation_m": None if math.isinf(v.min_sep) else round(v.min_sep, 1),
            "mission_items": len(v.place.items or []), "mission_current": v.place.reported,
            "mission_expected": v.place.expected, "guided": v.guided.summary(),
            "telemetry": v.telemetry.summary(), "performance": v.params.perf.as_dict()}


def status(gs, now: float) -> dict:
    return {"uptime_s": round(now - (gs.started if gs.started is not None else now), 2),
            "ticks": gs.ticks, "interventions": gs.interventions, "role": gs.role.value,
            "nonce": gs.nonce, "peers": gs.roles.presence.status(now), "role_changes": gs.role_changes,
            "signing_rejected": dict(gs.rejected), "route_alerts": gs.router.route_alerts,
            "sized": {"cpa_horizon": round(gs.sized_params.cpa_horizon, 2),
                      "dtheta_max": round(gs.sized_params.dtheta_max, 2)},
            "tracks": [vehicle_status(gs, v, now) for v in gs.vehicles.values()]
            + [t.status(now, gs.cfg.lost_timeout) for t in gs.traffic.values()]}


def snapshot(gs, now: float, recent: int = 50) -> dict:
    """The operator's picture at ``now`` (groundstation.shell.web serves it): every aircraft with
    its fix, mode, target, mission legs ahead and predicted path over the avoidance horizon,
    all also in the airspace's local frame (metres east/north of ``frame``); the alerts in
    force; the recent decisions. Plain data: the shell hands a copy to the web thread."""
    frame = gs.frame
    horizon = float(gs.sized_params.cpa_horizon)
    craft = []
    rows = [(v, v.track) for v in gs.vehicles.values() if v.track.fix is not None]
    rows += [(None, t) for t in gs.traffic.values() if t.fix is not None]
    if frame is None and rows:
        frame = geo.LocalFrame.around(np.array([t.fix.lat for _, t in rows]), np.array([t.fix.lon for _, t in rows]))
    if rows:
        lat = np.array([t.fix.lat for _, t in rows])
        lon = np.array([t.fix.lon for _, t in rows])
        x, y = frame.to_local(lat, lon)
        hdg = np.array([t.fix.heading for _, t in rows])
        spd = np.array([math.hypot(t.fix.vn, t.fix.ve) for _, t in rows])
        goals = [None if v is None else known_goal(v, v.steering_for(), now) for v, _ in rows]
        gx, gy = local(frame, goals)
        steps = 6
        path = [(x.copy(), y.copy())]
        px, py, ph = x.copy(), y.copy(), hdg.copy()
        for _ in range(steps):
            px, py, ph = predict.toward_goals(px, py, ph, spd, gx, gy, np.full(len(rows), horizon / steps), gs.p)
            path.append((px, py))
    for k, (v, t) in enumerate(rows):
        f = t.fix
        st = t.status(now, gs.cfg.lost_timeout)
        e = {"sysid": t.sysid, "link": t.link, "name": t.name, "cooperative": t.cooperative,
             "lat": f.lat, "lon": f.lon, "alt": round(f.alt, 1), "heading": round(f.heading, 1),
             "speed": round(float(spd[k]), 2), "x": round(float(x[k]), 2), "y": round(float(y[k]), 2),
             "fix_time": round(f.t + gs.unix_offset, 3), "age_s": st["age_s"], "lost": st["lost"],
             "path": [[round(float(px_[k]), 1), round(float(py_[k]), 1)] for px_, py_ in path],
             "loss": st["packet_loss"], "rtt_s": st["rtt_s"]}
        if v is None:
            e.update(mode="ADS-B", held=False, target=None, telemetry_hz=None, mission=[], state=None, phase=None)
        else:
            g = v.guided
            tgt = (g.want_target or g.flying_target) if g.holding else None
            if tgt is not None:
                tx, ty = frame.to_local(np.array([tgt.lat]), np.array([tgt.lon]))
                tgt = {"lat": tgt.lat, "lon": tgt.lon, "alt": tgt.alt, "x": round(float(tx[0]), 1),
                       "y": round(float(ty[0]), 1),
                       "acknowledged": g.flying_target is not None and g.flying_target == g.want_target}
            ahead = [it for it in (v.place.items or []) if v.place.expected is None or it[0] >= v.place.expected][:3]
            if ahead:
                mx, my = frame.to_local(np.array([it[1] for it in ahead]), np.array([it[2] for it in ahead]))
                mission = [[int(it[0]), round(float(a), 1), round(float(b), 1)] for it, a, b in zip(ahead, mx, my)]
            else:
                mission = []
            mode = "lost" if st["lost"] else ("held" if g.state is State.HELD_ELSEWHERE or g.overridden
                                              else g.modes.name())
            e.update(mode=mode, held=g.holding, state=g.state.value, target=tgt, phase=v.phase.value,
                     telemetry_hz=v.telemetry.summary()["measured_hz"], mission=mission)
        craft.append(e)
    return {"time": round(now + gs.unix_offset, 3), "uptime_s": round(now - (gs.started if gs.started is not None else now), 2),
            "fences": fences(gs),
            "role": gs.role.value, "avoidance": gs.cfg.avoidance, "policy": gs.cfg.policy,
            "frame": None if frame is None else {"lat0": frame.lat0, "lon0": frame.lon0},
            "zones": {"conflict_m": gs.p.d_conflict, "collision_m": gs.p.d_collision, "horizon_s": round(horizon, 2)},
            "aircraft": craft, "alerts": [a.as_dict() for a in gs.alerting.alerts],
            "decisions": list(gs.book.recent)[-recent:], "interventions": gs.interventions}


def fences(gs) -> list[dict]:
    """Every fence zone the aircraft carry, each once (a fleet usually shares one), in the core's
    local metres: polygons as points, circles as centre and radius; with the margin kept inside."""
    out, seen = [], set()
    for v in gs.vehicles.values():
        env = v.envelope
        if env is None or not env.horizontal:
            continue
        for kind, polys in (("inclusion", env.inclusion), ("exclusion", env.exclusion)):
            for poly in polys:
                pts = [[round(float(a), 1), round(float(b), 1)] for a, b in poly]
                key = (kind, tuple(map(tuple, pts)))
                if key not in seen:
                    seen.add(key)
                    out.append({"kind": kind, "points": pts, "margin_m": env.margin})
        for kind, circles in (("inclusion", env.inclusion_circles), ("exclusion", env.exclusion_circles)):
            for cx, cy, r in circles:
                key = (kind, round(float(cx), 1), round(float(cy), 1), round(float(r), 1))
                if key not in seen:
                    seen.add(key)
                    out.append({"kind": kind, "circle": list(key[1:]), "margin_m": env.margin})
    return out


def aircraft_summary(gs) -> list[dict]:
    out = []
    for v in gs.vehicles.values():
        g = v.guided.summary()
        out.append({
            "aircraft": v.track.name, "link": v.link, "sysid": v.sysid, "seen": v.seen,
            "autopilot": v.profile.name, "form": v.form.value, "state": g["state"],
            "commands_sent": g["sent"], "commands_acknowledged": g["acknowledged"], "commands_failed": g["failed"],
            "transmissions": g["transmissions"], "copies": v.guided.copies,
            "targets_held_back": v.targets_held_back,
            "interventions": g["interventions"], "handbacks": g["handbacks"], "held_at_exit": v.guided.holding,
            "conflicts_seen": v.conflicts,
            "min_separation_m": None if math.isinf(v.min_sep) else round(v.min_sep, 1),
            "packet_loss": round(v.track.loss.fraction, 4),
            "worst_fix_delay_s": round(v.track.worst_delay, 3),
            "clock_offset_s": None if v.track.clock.offset is None else round(v.track.clock.offset, 4),
            "rtt_s": None if v.rtt.srtt is None else round(v.rtt.srtt, 4),
            "invalid_positions": v.track.invalid, "signed": v.signed,
            "source": None if v.source is None else str(v.source), "rival_source": None if v.rival is None else str(v.rival),
            "telemetry_hz": v.telemetry.summary()["measured_hz"], "telemetry_asked": v.telemetry.state.value,
            "performance": v.params.perf.as_dict(), "params_missing": list(v.params.missing),
        })
    return out
