"""Replay recorded telemetry (.tlog): what happened in a flight, and what the APF would have done.

A .tlog is a sequence of records: an 8-byte big-endian timestamp (microseconds since the Unix
epoch) and one MAVLink frame (v1 0xFE or v2 0xFD, signed or not). We walk it record by record
and check each frame's length and checksum, so a truncated or corrupt log replays up to the
damage and then says at which byte and record it stopped, and why.

Each aircraft's track is rebuilt by the log's own time, never the wall clock: positions from
GLOBAL_POSITION_INT, interpolated to every whole second of the log (the original evaluator's
1 Hz step). Conflicts (< 24 m) and potential collisions (< 12 m) are counted per second by the
original rules; an encounter is a run of seconds a pair spends inside the conflict zone, with
its closest approach. Beside them, the 3-D counts (issue 19): the same, only when the pair is
also within ``h_conflict`` / ``h_collision`` vertically (GLOBAL_POSITION_INT ``alt``, MSL,
interpolated like the position); a flat log's 3-D counts are its 2-D ones. At each second the APF is run over the
reconstructed fleet, and the
advisories the service would have issued are listed.
"""

from __future__ import annotations

import math
import os
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.avoid import geo, policy, separation
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import PAPER, Params
from groundstation.mav.position import decode_global_position_int


@dataclass
class LogRead:
    records: list                       # (t_seconds, msg)
    frames: int = 0
    bytes_read: int = 0
    size: int = 0
    stopped: str | None = None          # why reading stopped early, with the byte offset
    unreadable: int = 0                 # whole frames pymavlink refused for other than a checksum


def _frame_length(buf: bytes, pos: int) -> int | None:
    """Length of the MAVLink frame starting at pos, or None if the magic byte is not one; -1
    when the log ends before the frame's length is known."""
    if pos >= len(buf):                 # a timestamp the log ends right after (fuzzing found it)
        return -1
    magic = buf[pos]
    if magic == 0xFD:                   # v2: 10-byte header, payload, crc, optional signature
        if pos + 3 > len(buf):
            return -1
        plen, incompat = buf[pos + 1], buf[pos + 2]
        return 12 + plen + (13 if incompat & 0x01 else 0)
    if magic == 0xFE:                   # v1: 6-byte header, payload, crc
        if pos + 2 > len(buf):
            return -1
        return 8 + buf[pos + 1]
    return None


def read_tlog(path: str) -> LogRead:
    with open(path, "rb") as fh:
        buf = fh.read()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = False
    out = LogRead(records=[], size=len(buf))
    pos, n = 0, 0
    prev_t = None
    while pos < len(buf):
        where = f"byte {pos} (record {n + 1})"
        if pos + 8 > len(buf):
            out.stopped = f"truncated at {where}: {len(buf) - pos} bytes where an 8-byte timestamp belongs"
            break
        (t_us,) = struct.unpack_from(">Q", buf, pos)
        t = t_us / 1e6
        if not (946684800.0 <= t <= 4102444800.0) or (prev_t is not None and t < prev_t - 3600):
            out.stopped = f"corrupt at {where}: timestamp {t_us} is not a time between 2000 and 2100"
            break
        flen = _frame_length(buf, pos + 8)
        if flen is None:
            out.stopped = f"corrupt at {where}: byte 0x{buf[pos + 8]:02X} where a MAVLink frame should start"
            break
        if flen < 0 or pos + 8 + flen > len(buf):
            out.stopped = f"truncated at {where}: the frame is cut off after {len(buf) - pos - 8} bytes"
            break
        frame = buf[pos + 8: pos + 8 + flen]
        try:
            msgs = parser.parse_buffer(frame) or []
        except mavlink.MAVError as exc:
            # a bad checksum of a message we know is damage; one of a dialect we don't is not
            text = str(exc)
            if "invalid MAVLink CRC" in text or "CRC" in text:
                out.stopped = f"corrupt at {where}: bad checksum ({text})"
                break
            msgs = []
        msgs = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if not msgs:
            out.unreadable += 1         # skipped, but counted: no frame vanishes unreported
        for m in msgs:
            out.records.append((t, m))
        out.frames += 1
        prev_t = t
        pos += 8 + flen
        n += 1
    out.bytes_read = pos
    return out


@dataclass
class Aircraft:
    sysid: int
    t: list = field(default_factory=list)
    lat: list = field(default_factory=list)
    lon: list = field(default_factory=list)
    heading: list = field(default_factory=list)
    alt_amsl: list = field(default_factory=list)            # m MSL (GLOBAL_POSITION_INT alt)
    components: set = field(default_factory=set)
    boot: list = field(default_factory=list)                # time_boot_ms of each fix, s
    rx: list = field(default_factory=list)                  # the log's timestamp of each fix
    mission_current: list = field(default_factory=list)     # (t, seq)
    alt: list = field(default_factory=list)                 # relative altitude of each fix, m
    speed: list = field(default_factory=list)               # ground speed of each fix, m/s
    modes: list = field(default_factory=list)               # (t, custom_mode, autopilot) per HEARTBEAT


def tracks(records, gcs_sysids=(255,)) -> dict[int, Aircraft]:
    """Aircraft by sysid: any system whose component 1 sends a non-GCS HEARTBEAT, with fixes."""
    craft: dict[int, Aircraft] = {}
    autopilots = set()
    for t, m in records:
        s = m.get_srcSystem()
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != mavlink.MAV_TYPE_GCS \
                and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            autopilots.add(s)
        if s in gcs_sysids:
            continue
        a = craft.setdefault(s, Aircraft(s))
        a.components.add(m.get_srcComponent())
        if kind == "GLOBAL_POSITION_INT":
            # the live tracks' decoder and rules (groundstation.mav.position): the same fixes are
            # refused, and an unknown hdg (UINT16_MAX) is never read as 655.35 deg
            pos = decode_global_position_int(m)
            if not pos:
                continue
            a.boot.append(pos.time_boot_s)
            a.rx.append(t)
            a.t.append(t)
            a.lat.append(pos.lat)
            a.lon.append(pos.lon)
            a.heading.append(pos.course(a.heading[-1] if a.heading else 0.0))
            a.alt_amsl.append(pos.alt_amsl)
            a.alt.append(pos.alt_rel)
            a.speed.append(math.hypot(pos.vn, pos.ve))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != mavlink.MAV_TYPE_GCS:
            a.modes.append((t, int(m.custom_mode), int(m.autopilot)))
        elif kind == "MISSION_CURRENT":
            a.mission_current.append((t, m.seq))
    out = {}
    for s, a in craft.items():
        if s not in autopilots or len(a.t) < 2:
            continue
        # The fix was taken at the sender's time_boot_ms: mapped onto the log's clock by the
        # smallest (log time - boot time) seen, it dates each fix without the link's delay and
        # jitter. Then keep fixes in that order, dropping duplicates and reordered late ones.
        boot, rx = np.array(a.boot), np.array(a.rx)
        offset = float(np.min(rx - boot))
        t_fix = boot + offset
        if np.any(np.abs(t_fix - rx) > 30.0):        # a reboot in the log: fall back to log time
            t_fix = rx
        order = np.argsort(t_fix, kind="stable")
        keep, last = [], -math.inf
        for k in order:
            if t_fix[k] > last:
                keep.append(k)
                last = t_fix[k]
        a.t = [float(t_fix[k]) for k in keep]
        a.lat = [a.lat[k] for k in keep]
        a.lon = [a.lon[k] for k in keep]
        a.heading = [a.heading[k] for k in keep]
        a.alt = [a.alt[k] for k in keep]
        a.alt_amsl = [a.alt_amsl[k] for k in keep]
        a.speed = [a.speed[k] for k in keep]
        if len(a.t) >= 2:
            out[s] = a
    return out


def _interp_heading(t, ts, hs):
    h = np.unwrap(np.radians(hs))
    return np.degrees(np.interp(t, ts, h)) % 360.0


@dataclass
class Report:
    aircraft: list
    duration_s: float
    conflicts: int
    collisions: int
    encounters: list
    advisories: list
    log: dict
    min_separation_m: float | None
    conflicts_3d: int = 0
    collisions_3d: int = 0

    def to_dict(self) -> dict:
        return {"aircraft": self.aircraft, "duration_s": self.duration_s, "conflicts": self.conflicts,
                "collisions": self.collisions, "conflicts_3d": self.conflicts_3d,
                "collisions_3d": self.collisions_3d, "encounters": self.encounters, "advisories": self.advisories,
                "min_separation_m": self.min_separation_m, "log": self.log}


def analyse(path: str, p: Params = PAPER, avoidance: str = "paper", step_s: float = 1.0) -> tuple[Report, dict]:
    lr = read_tlog(path)
    craft = tracks(lr.records)
    info = {"file": str(path), "size": lr.size, "frames": lr.frames, "messages": len(lr.records),
            "unreadable_frames": lr.unreadable,
            "bytes_read": lr.bytes_read, "complete": lr.stopped is None, "stopped": lr.stopped}
    ids = sorted(craft)
    if not ids:
        return Report([], 0.0, 0, 0, [], [], info, None), {}
    t0 = min(craft[s].t[0] for s in ids)
    t1 = max(craft[s].t[-1] for s in ids)
    # the grid is phased on the first fix: a fleet that reports on whole seconds of its own
    # clock is then sampled on those very seconds
    times = t0 + np.arange(0.0, t1 - t0 + 1e-3, step_s)   # 1 ms: timestamps are whole microseconds
    frame = geo.LocalFrame.around(np.concatenate([craft[s].lat for s in ids]), np.concatenate([craft[s].lon for s in ids]))
    conflicts = collisions = conflicts3 = collisions3 = 0
    open_enc: dict = {}
    encounters = []
    advisories = []
    min_sep = math.inf
    state: dict[int, tuple] = {}     # APFState.row() per sysid
    paths = {s: ([], []) for s in ids}
    # every track interpolated to the whole grid at once (np.interp does the same arithmetic
    # for one time or many), and which aircraft are live at each second
    LAT = np.empty((len(ids), len(times)))
    LON, HDG, ALT = np.empty_like(LAT), np.empty_like(LAT), np.empty_like(LAT)
    alive = np.empty(LAT.shape, dtype=bool)
    for k, s in enumerate(ids):
        a = craft[s]
        ts = np.asarray(a.t)
        LAT[k] = np.interp(times, ts, a.lat)
        LON[k] = np.interp(times, ts, a.lon)
        HDG[k] = _interp_heading(times, ts, a.heading)
        ALT[k] = np.interp(times, ts, a.alt_amsl)
        alive[k] = (a.t[0] <= times) & (times <= a.t[-1] + 2.0)
    for m, t in enumerate(times):
        idx = np.flatnonzero(alive[:, m])
        if not len(idx):
            continue
        live = [ids[k] for k in idx]
        lat, lon, hdg = LAT[idx, m], LON[idx, m], HDG[idx, m]
        x, y = frame.to_local(lat, lon)
        for k, s in enumerate(live):
            paths[s][0].append(x[k]), paths[s][1].append(y[k])
        enc = separation.close_pairs(lat, lon, x, y, p.d_conflict, p.d_collision, alt=ALT[idx, m],
                                     h_conflict=p.h_conflict, h_collision=p.h_collision)
        conflicts += enc.n_conflicts
        collisions += enc.n_collisions
        conflicts3 += enc.n_conflicts_3d
        collisions3 += enc.n_collisions_3d
        if len(live) > 1:
            min_sep = min(min_sep, float(np.min(separation.min_separation(x, y))))
        now_pairs = set()
        for i, j, d, dz in zip(enc.i, enc.j, enc.dist, enc.dz):
            key = (live[i], live[j])
            now_pairs.add(key)
            e = open_enc.get(key)
            if e is None:
                e = open_enc[key] = {"sysids": list(key), "start_s": round(t - t0, 1), "end_s": round(t - t0, 1),
                                     "closest_m": float(d), "closest_at_s": round(t - t0, 1), "seconds": 0,
                                     "collision": False, "collision_3d": False, "seconds_3d": 0,
                                     "vertical_at_closest_m": float(dz), "profile": []}
            e["profile"].append([round(float(t - t0), 1), round(float(d), 2)])
            e["end_s"] = round(t - t0, 1)
            e["seconds"] += 1
            if d < e["closest_m"]:
                e["closest_m"], e["closest_at_s"] = float(d), round(t - t0, 1)
                e["vertical_at_closest_m"] = float(dz)
            e["collision"] = e["collision"] or bool(d < p.d_collision)
            e["seconds_3d"] += int(dz < p.h_conflict)
            e["collision_3d"] = e["collision_3d"] or bool(d < p.d_collision and dz < p.h_collision)
        for key in list(open_enc):
            if key not in now_pairs:
                encounters.append(open_enc.pop(key))
        # what the service would have advised: the APF over the rebuilt fleet, no waypoints
        # known from telemetry alone, so attraction holds the present course
        wx = x + 1000.0 * np.sin(np.radians(hdg))
        wy = y + 1000.0 * np.cos(np.radians(hdg))
        # at their altitudes: a pair in different layers is not a threat (apf.vertical_threat)
        fleet = Fleet.make(x, y, hdg, wx, wy, z=ALT[idx, m])
        st = APFState.from_rows([state.get(s) for s in live])
        d = policy.step(fleet, st, p, avoidance)
        new_state = d.state()
        for k, s in enumerate(live):
            state[s] = new_state.row(k)
            if d.repelled[k]:
                j = int(d.threat[k])
                advisories.append({"t_s": round(t - t0, 1), "sysid": s, "intruder": live[j] if j >= 0 else None,
                                   "distance_m": None if j < 0 else round(float(d.threat_dist[k]), 1),
                                   "bearing": round(float(d.bearing[k]), 1), "turn": round(float(d.turn[k]), 1)})
    encounters += list(open_enc.values())
    for e in encounters:
        e["closest_m"] = round(e["closest_m"], 2)
        e["vertical_at_closest_m"] = round(e["vertical_at_closest_m"], 2)
        e["start_s"], e["end_s"], e["closest_at_s"] = float(e["start_s"]), float(e["end_s"]), float(e["closest_at_s"])
    encounters.sort(key=lambda e: (e["start_s"], e["sysids"]))
    aircraft = [{"sysid": s, "fixes": len(craft[s].t), "components": sorted(craft[s].components),
                 "first_s": round(craft[s].t[0] - t0, 2), "last_s": round(craft[s].t[-1] - t0, 2)} for s in ids]
    rep = Report(aircraft, round(float(t1 - t0), 2), conflicts, collisions, encounters, advisories, info,
                 None if math.isinf(min_sep) else round(min_sep, 2), conflicts3, collisions3)
    return rep, paths


def print_report(rep: Report, out=print, max_rows: int = 30) -> None:
    lg = rep.log
    out(f"{lg['file']}: {lg['frames']} frames, {len(rep.aircraft)} aircraft, {rep.duration_s:.0f} s of log time")
    if lg["stopped"]:
        out(f"  stopped early: {lg['stopped']} (replayed {lg['bytes_read']} of {lg['size']} bytes)")
    out(f"conflicts (< 24 m, per second): {rep.conflicts}   potential collisions (< 12 m): {rep.collisions}   "
        f"closest approach: {rep.min_separation_m if rep.min_separation_m is not None else '-'} m")
    out(f"3-D (also within {PAPER.h_conflict:g} m / {PAPER.h_collision:g} m vertically): conflicts {rep.conflicts_3d}   "
        f"potential collisions {rep.collisions_3d}")
    if rep.encounters:
        out(f"{'encounter':<14}{'from s':>8}{'to s':>8}{'closest m':>11}{'at s':>8}{'vert m':>8}  collision 2-D / 3-D")
        for e in rep.encounters[:max_rows]:
            out(f"{e['sysids'][0]:>4} - {e['sysids'][1]:<6}{e['start_s']:>8.0f}{e['end_s']:>8.0f}{e['closest_m']:>11.1f}"
                f"{e['closest_at_s']:>8.0f}{e['vertical_at_closest_m']:>8.1f}  {'yes' if e['collision'] else 'no'} / "
                f"{'yes' if e['collision_3d'] else 'no'}")
        if len(rep.encounters) > max_rows:
            out(f"  ... {len(rep.encounters) - max_rows} more (--json for all)")
    out(f"APF advisories: {len(rep.advisories)} (aircraft-seconds with a repulsive force acting)")
    for a in rep.advisories[:max_rows // 3]:
        out(f"  t={a['t_s']:>6.0f} s  sysid {a['sysid']}: intruder {a['intruder']} at {a['distance_m']} m -> "
            f"bearing {a['bearing']:.0f} (turn {a['turn']:+.1f})")


def plot(rep: Report, paths: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 7))
    for s, (x, y) in paths.items():
        ax.plot(x, y, lw=0.8, label=f"sysid {s}")
    for e in rep.encounters:
        a, b = e["sysids"]
        t = e["closest_at_s"]
        for s in (a, b):
            xs, ys = paths[s]
            k = min(int(t), len(xs) - 1)
            if k >= 0:
                ax.plot(xs[k], ys[k], "x" if e["collision"] else "o", color="red" if e["collision"] else "orange", ms=7)
    ax.set_aspect("equal")
    ax.set_xlabel("metres east")
    ax.set_ylabel("metres north")
    ax.set_title(f"{os.path.basename(rep.log['file'])}: {rep.conflicts} conflict-s, {rep.collisions} collisions "
                 f"(o closest approach, x collision)")
    if len(paths) <= 16:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def forward(path: str, url: str, speed: float, out=print, key: bytes | None = None) -> int:
    """Send the log onto a MAVLink link at ``speed`` times its own pace; with ``key``, every
    frame signed anew with it (signing.Resigner: fresh timestamps, never the recorded ones)."""
    from groundstation.shell.links import parse_url
    from groundstation.mav.signing import Resigner
    lr = read_tlog(path)
    link = parse_url(0, url)
    link.open()
    resigner = Resigner(key) if key is not None else None
    sent = unsignable = 0
    start = time.monotonic()
    t0 = lr.records[0][0] if lr.records else 0.0
    try:
        for t, m in lr.records:
            due = start + (t - t0) / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if resigner is None:
                frame = m.get_msgbuf()
            else:
                frame = resigner.frame(m, time.time())
                if frame is None:
                    unsignable += 1            # a message the dialect lacks: cannot be packed again
                    continue
            link.send(frame, None)
            sent += 1
    finally:
        link.close()
    out(f"forwarded {sent} messages to {url} at {speed:g}x" + (", signed" if resigner else "")
        + (f" ({unsignable} of unknown message types left out: they cannot be signed again)" if unsignable else "")
        + (f"; {lr.stopped}" if lr.stopped else ""))
    return 0


def frames(path: str, decision_log: list | None = None, p: Params = PAPER, step_s: float = 0.5) -> dict:
    """The recorded flight as the operator's page draws it (groundstation/shell/web.py, replay mode):
    a frame every ``step_s`` of log time, each shaped as the live service's snapshot
    (GroundStation.snapshot): every aircraft live then, interpolated, in the airspace's local
    frame, its mode from its last HEARTBEAT, its straight-on path over the avoidance horizon,
    and the alerts the live service's machines (groundstation.avoid.alerts) raise on it. Times are
    the log's (Unix seconds), as the decision log's are."""
    from groundstation.avoid import alerts
    from groundstation.mav.profiles import profile_for
    lr = read_tlog(path)
    craft = tracks(lr.records)
    ids = sorted(craft)
    out = {"file": str(path), "step_s": step_s, "frames": [], "decisions": list(decision_log or []),
           "duration_s": 0.0, "stopped": lr.stopped}
    if not ids:
        return out
    t0 = min(craft[s].t[0] for s in ids)
    t1 = max(craft[s].t[-1] for s in ids)
    out["duration_s"] = round(float(t1 - t0), 2)
    frame = geo.LocalFrame.around(np.concatenate([craft[s].lat for s in ids]), np.concatenate([craft[s].lon for s in ids]))
    board = alerts.AlertBoard(p)
    horizon = p.cpa_horizon
    for t in t0 + np.arange(0.0, t1 - t0 + 1e-3, step_s):
        live = [s for s in ids if craft[s].t[0] <= t <= craft[s].t[-1] + 2.0]
        rows = []
        for s in live:
            a = craft[s]
            ts = np.asarray(a.t)
            lat, lon = float(np.interp(t, ts, a.lat)), float(np.interp(t, ts, a.lon))
            hdg = float(_interp_heading(t, ts, a.heading))
            spd = float(np.interp(t, ts, a.speed))
            k = int(np.searchsorted(ts, t, side="right")) - 1
            seen = [mo for mo in a.modes if mo[0] <= t]
            mode = profile_for(seen[-1][2]).name_of(seen[-1][1]) if seen else "?"
            rows.append((s, lat, lon, hdg, spd, float(np.interp(t, ts, a.alt)), mode,
                         float(t - ts[max(k, 0)]) if k >= 0 else None))
        lat = np.array([r[1] for r in rows])
        lon = np.array([r[2] for r in rows])
        x, y = frame.to_local(lat, lon) if rows else (np.zeros(0), np.zeros(0))
        hdg = np.array([r[3] for r in rows])
        spd = np.array([r[4] for r in rows])
        measures = alerts.assess([r[0] for r in rows], x, y, hdg, spd, [r[5] for r in rows], p)
        active, _, _ = board.update(measures, float(t))
        aircraft = []
        for k, (s, la, lo, h, v, alt, mode, age) in enumerate(rows):
            e, n = math.sin(math.radians(h)), math.cos(math.radians(h))
            aircraft.append({"sysid": s, "link": 0, "name": f"sysid {s}", "cooperative": True, "lat": la, "lon": lo,
                             "alt": round(alt, 1), "heading": round(h, 1), "speed": round(v, 2),
                             "x": round(float(x[k]), 2), "y": round(float(y[k]), 2), "fix_time": None,
                             "age_s": None if age is None else round(age, 2), "lost": False,
                             "path": [[round(float(x[k] + e * v * q), 1), round(float(y[k] + n * v * q), 1)]
                                      for q in np.linspace(0.0, horizon, 7)],
                             "mode": mode, "held": mode == "GUIDED", "state": None, "target": None, "mission": [],
                             "rtt_s": None, "loss": None, "telemetry_hz": None})
        out["frames"].append({"time": round(float(t), 3), "t_s": round(float(t - t0), 2),
                              "frame": {"lat0": frame.lat0, "lon0": frame.lon0},
                              "zones": {"conflict_m": p.d_conflict, "collision_m": p.d_collision, "horizon_s": horizon},
                              "aircraft": aircraft, "alerts": [a.as_dict() for a in active], "links": []})
    return out


def print_decisions(records: list, t0: float | None, out=print, max_rows: int = 30) -> None:
    """The service's decisions beside the report: counts by kind, then the first ones."""
    from collections import Counter
    counts = Counter(r["kind"] for r in records)
    out(f"decisions: {len(records)} (" + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) + ")")
    for r in records[:max_rows]:
        at = f"{r['t'] - t0:>7.1f} s" if t0 is not None else f"{r.get('t_s', 0):>7.1f} s"
        why = f" from {r['intruders']}" if r.get("intruders") else ""
        rng = f" at {r['range_m']:.0f} m" if r.get("range_m") is not None else ""
        out(f"  {at}  sysid {r['aircraft']}: {r['kind']}{why}{rng}; {r.get('ack') or ''}")
    if len(records) > max_rows:
        out(f"  ... {len(records) - max_rows} more (--json for all)")
