"""Issue 12's must-show on real ArduPlane SITL: N aircraft crossing one centre, with and without
the service at its defaults, scored by the original rules on a ground truth of our own.

    python -m tests.sitl_crossing --planes 4 --cruise 22 --seconds 180 [--no-service] [--json]
    python -m tests.sitl_crossing --planes 4 --layers 100,170 --service-arg=--resolve=both

The course: N aircraft at one altitude (100 m), homes on a circle of ``radius`` (350 m) round a
common centre at bearings 360 i / N, each taking off outward (its runway heading points away
from the centre) and then flying a waypoint over its own home (A, on its side), one on the far
side (B, the same distance beyond the centre) and DO_JUMP back to A: it crosses the centre on
every leg. Every aircraft flies the same distance at the same speed and all are armed within a
fraction of a second of each other, so they meet at the centre (for even N, opposite aircraft
meet head-on).

Ground truth: each aircraft's SERIAL0 connection (the launcher's, tests/sitl.py) is asked for
GLOBAL_POSITION_INT at 10 Hz by SET_MESSAGE_INTERVAL, which changes that port only; the
service's port (SERIAL1) keeps the aircraft's stock 1 Hz unless the service asks itself. Every
fix is logged as (wall time, time_boot_ms, lat, lon, relative alt, mode). Scoring: once per
second of wall time over the scored window (``seconds`` from the moment every aircraft is
airborne in AUTO), each aircraft's position interpolated to that second; a pair closer than 24 m
horizontally (WGS84 geodesic) is a conflict, closer than 12 m a potential collision (the
original evaluator's rules, groundstation/avoid/separation.py). Closest approach is also taken on a
10 Hz grid. Waypoints: MISSION_ITEM_REACHED messages per aircraft in the window (and
MISSION_CURRENT changes). Modes: the last HEARTBEAT of each aircraft, 10 s after the service
has handed back (or after the window without the service).

With the service: ``groundstation run --connect tcp:127.0.0.1:<5762+10N>`` per aircraft (SERIAL1)
at its defaults, plus ``--json --duration S --state F --status F``, started once all are
airborne; it hands back at --duration; its --json summary (the last JSON line of its stdout)
is parsed for interventions, commands, failures, telemetry_hz and performance.

Layers (issue 19, ``--layers 100,170``): aircraft i flies at layers[i % len(layers)], so with
four aircraft and two layers every crossing pair (neighbours, 90 deg apart) is in different layers
and each head-on pair (opposite) in one. All take off to the lowest layer and the others climb on
the leg to A (ArduPlane's altitude slope), so every aircraft still reaches the centre together.
Scored beside the 2-D counts: the 3-D ones (also within 24 m / 12 m vertically, the paper's radii
as cylinders: Params.h_conflict, h_collision), collisions and closest approach split into pairs
within a layer and between layers, and the service's interventions split the same way (its log
line "sysid I: intruder sysid J at ...", one per intervention).

Every process (SITL instances, the service) runs in its own process group and is stopped by
group whatever happens (context managers).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/, for sitl
import sitl                                                          # noqa: E402
from groundstation.avoid import geo  # noqa: E402
from groundstation.avoid.params import PAPER                              # noqa: E402
from groundstation.shell.processes import last_json                       # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SERVICE = REPO / ".venv" / "bin" / "groundstation"
CENTRE = (-35.363262, 149.165237)
ALT = 100.0
RADIUS = 350.0
D_CONFLICT, D_COLLISION = 24.0, 12.0            # the original evaluator's (separation.py)
H_CONFLICT, H_COLLISION = PAPER.h_conflict, PAPER.h_collision   # the 3-D cylinders' half-heights
TRUTH_HZ = 10.0
TAIL_S = 10.0                                   # logged after the service hands back
M = sitl.M


# ------------------------------------------------------------------------------------ course

def course(planes: int, radius: float = RADIUS, centre=CENTRE):
    """(homes, missions): homes on a circle round ``centre`` at bearings 360 i / planes, each
    facing outward; mission [A over its home, B opposite], looped by sitl.mission_items."""
    homes, missions = [], []
    for i in range(planes):
        b = 360.0 * i / planes
        a = sitl.offset(*centre, b, radius)
        far = sitl.offset(*centre, (b + 180.0) % 360, radius)
        homes.append(sitl.Home(a[0], a[1], 584.0, b))
        missions.append([a, far])
    return homes, missions


# ------------------------------------------------------------------------------- ground truth

@dataclass
class Truth:
    """What one aircraft's SERIAL0 connection told us."""
    sysid: int
    fixes: list = field(default_factory=list)        # (wall, time_boot_ms, lat, lon, rel_alt_m, mode)
    layer: float = ALT                               # the altitude its mission flies at
    reached: list = field(default_factory=list)      # (wall, seq) MISSION_ITEM_REACHED
    current: list = field(default_factory=list)      # (wall, seq) at each MISSION_CURRENT change
    modes: list = field(default_factory=list)        # (wall, custom_mode) at each change
    mode: int | None = None
    armed: bool | None = None

    def take(self, now: float, msg) -> None:
        t = msg.get_type()
        if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != 1:
            return
        if t == "HEARTBEAT":
            if msg.custom_mode != self.mode:
                self.modes.append((now, msg.custom_mode))
            self.mode = msg.custom_mode
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "GLOBAL_POSITION_INT":
            self.fixes.append((now, msg.time_boot_ms, msg.lat / 1e7, msg.lon / 1e7,
                               msg.relative_alt / 1000.0, self.mode))
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append((now, msg.seq))
        elif t == "MISSION_CURRENT":
            if not self.current or self.current[-1][1] != msg.seq:
                self.current.append((now, msg.seq))


def record(fleet: sitl.Sitl, truths: list[Truth], seconds: float, until=None) -> None:
    """Pump every SERIAL0 connection for ``seconds`` (or until ``until()`` is true), logging."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for ac, tr in zip(fleet, truths):
            for msg in ac.pump():
                tr.take(time.monotonic(), msg)
        if until is not None and until():
            return
        time.sleep(0.005)


def _track(tr: Truth, t: np.ndarray):
    f = np.array([(w, la, lo) for w, _, la, lo, _, _ in tr.fixes])
    return np.interp(t, f[:, 0], f[:, 1]), np.interp(t, f[:, 0], f[:, 2])


def _alt(tr: Truth, t: np.ndarray):
    # every home is at the same altitude (584 m), so heights above home compare as MSL would
    f = np.array([(w, a) for w, _, _, _, a, _ in tr.fixes])
    return np.interp(t, f[:, 0], f[:, 1])


def vertical(truths: list[Truth], t: np.ndarray) -> np.ndarray:
    """|vertical separation| of every pair at every time, (len(t), pairs), pairs as separations."""
    alts = [_alt(tr, t) for tr in truths]
    pairs = [(i, j) for i in range(len(truths)) for j in range(i + 1, len(truths))]
    return np.column_stack([np.abs(alts[i] - alts[j]) for i, j in pairs]) if pairs else np.zeros((len(t), 0))


def separations(truths: list[Truth], t: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Horizontal WGS84 distance of every pair at every time in ``t``: (len(t), pairs)."""
    tracks = [_track(tr, t) for tr in truths]
    pairs = [(i, j) for i in range(len(truths)) for j in range(i + 1, len(truths))]
    d = np.column_stack([geo.distance(tracks[i][0], tracks[i][1], tracks[j][0], tracks[j][1])
                         for i, j in pairs]) if pairs else np.zeros((len(t), 0))
    return d, pairs


def score(truths: list[Truth], t0: float, t1: float) -> dict:
    """The original rules once per second over [t0, t1], closest approach also at 10 Hz."""
    ticks = np.arange(t0, t1 + 1e-9, 1.0)
    d, pairs = separations(truths, ticks)
    fine = np.arange(t0, t1 + 1e-9, 1.0 / TRUTH_HZ)
    df, _ = separations(truths, fine)
    k = np.unravel_index(np.argmin(df), df.shape)
    k1 = np.unravel_index(np.argmin(d), d.shape)
    dz, dzf = vertical(truths, ticks), vertical(truths, fine)
    same = np.array([truths[i].layer == truths[j].layer for i, j in pairs], bool)
    d3 = np.hypot(df, dzf)
    k3 = np.unravel_index(np.argmin(d3), d3.shape)
    c3 = (d < D_COLLISION) & (dz < H_COLLISION)
    within = {
        # the 3-D counts (issue 19): also within the cylinders' half-heights
        "conflicts_3d": int(np.count_nonzero((d < D_CONFLICT) & (dz < H_CONFLICT))),
        "collisions_3d": int(np.count_nonzero(c3)),
        "closest_3d_m": round(float(d3[k3]), 1),
        "closest_3d_pair": [truths[pairs[k3[1]][0]].sysid, truths[pairs[k3[1]][1]].sysid],
        "collisions_3d_within_layer": int(np.count_nonzero(c3[:, same])),
        "collisions_3d_between_layers": int(np.count_nonzero(c3[:, ~same])),
        "collisions_within_layer": int(np.count_nonzero((d < D_COLLISION)[:, same])),
        "collisions_between_layers": int(np.count_nonzero((d < D_COLLISION)[:, ~same])),
        "closest_within_layer_m": round(float(df[:, same].min()), 1) if same.any() else None,
        "closest_between_layers_m": round(float(df[:, ~same].min()), 1) if (~same).any() else None,
        "vertical_between_layers_m": [round(float(dzf[:, ~same].min()), 1), round(float(dzf[:, ~same].max()), 1)]
        if (~same).any() else None,
    }
    return {**within,
        "conflicts": int(np.count_nonzero(d < D_CONFLICT)),
        "collisions": int(np.count_nonzero(d < D_COLLISION)),
        "closest_1hz_m": round(float(d[k1]), 1),
        "closest_m": round(float(df[k]), 1),
        "closest_pair": [truths[pairs[k[1]][0]].sysid, truths[pairs[k[1]][1]].sysid],
        "closest_at_s": round(float(fine[k[0]] - t0), 1),
        "collision_pairs": sorted({(truths[pairs[j][0]].sysid, truths[pairs[j][1]].sysid)
                                   for j in np.nonzero((d < D_COLLISION).any(axis=0))[0]}),
        # (s from t0, pairs) of each second with a collision: which of them are a launch's
        # takeoffs (the aircraft's takeoff_complete_s) and which come after
        "collision_seconds": [[round(float(ticks[r] - t0), 1), int(n)]
                              for r, n in enumerate(np.count_nonzero(d < D_COLLISION, axis=1)) if n],
    }


def realtime_ratio(tr: Truth, t0: float, t1: float) -> float | None:
    """SITL's time_boot_ms progress over wall time across [t0, t1]."""
    f = [(w, b) for w, b, *_ in tr.fixes if t0 <= w <= t1]
    if len(f) < 2 or f[-1][0] <= f[0][0]:
        return None
    return (f[-1][1] - f[0][1]) / 1000.0 / (f[-1][0] - f[0][0])


# ------------------------------------------------------------------------------------ launch

def prepare(ac: sitl.Aircraft, params: dict, mission_current_hz: float | None = 5.0) -> None:
    """One aircraft's ground truth on its SERIAL0 connection (GLOBAL_POSITION_INT at TRUTH_HZ,
    MISSION_CURRENT at ``mission_current_hz`` unless None, by SET_MESSAGE_INTERVAL: that port
    only), then its parameters."""
    ack = ac.set_message_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, TRUTH_HZ)
    if ack.result != M.MAV_RESULT_ACCEPTED:
        raise RuntimeError(f"sysid {ac.sysid}: SET_MESSAGE_INTERVAL refused ({ack.result})")
    if mission_current_hz is not None:
        ac.set_message_interval(M.MAVLINK_MSG_ID_MISSION_CURRENT, mission_current_hz)
    for name, value in params.items():
        ac.param_set(name, value)


def airborne_together(fleet: sitl.Sitl, missions, alt: float, cruise: float, truths: list[Truth],
                      timeout: float = 240.0, layers=None) -> None:
    """sitl.Sitl.airborne, except that every aircraft is set up and put in AUTO first and all
    are then armed back to back, so that they take off together; 10 Hz ground truth on SERIAL0
    from the moment the EKF is ready."""
    k = max(fleet.speedup, 1.0)
    fleet.wait_all(sitl._ekf_ready, 90.0 / min(k, 2.0) + 30, "EKF using GPS")
    cruises = cruise if isinstance(cruise, (list, tuple)) else [cruise]
    for k, (ac, wps) in enumerate(zip(fleet, missions)):
        # a mixed fleet: aircraft k cruises at cruises[k % len(cruises)]
        prepare(ac, {**fleet.params, "AIRSPEED_CRUISE": cruises[k % len(cruises)]}, mission_current_hz=None)
        items = sitl.mission_items(ac.home, wps, alt, loop=True)
        if layers:
            # take off to the lowest layer, fly the waypoints at its own (the takeoff item is 1)
            mine = layers[(ac.sysid - 1) % len(layers)]
            items = [it if it[0] <= 1 or it[2] != M.MAV_CMD_NAV_WAYPOINT else it[:11] + (float(mine),)
                     for it in items]
        ac.upload_mission(items)
        ac.set_mode(sitl.AUTO)
    for ac in fleet:
        ac.arm()
    end = time.monotonic() + timeout / k + 30
    while not all(sitl._at_altitude(ac, alt) for ac in fleet):
        if time.monotonic() > end:
            bad = [ac.sysid for ac in fleet if not sitl._at_altitude(ac, alt)]
            raise TimeoutError(f"sysids {bad}: not at {alt} m in AUTO")
        record(fleet, truths, 0.05)


@contextlib.contextmanager
def service_process(ports: list[int], duration: float, workdir: Path, extra: list[str] = ()):
    """``groundstation run`` on the given SERIAL1 ports at its defaults (+ ``extra``), in its own
    process group; stopped (SIGTERM, which hands back, then SIGKILL) whatever happens."""
    if not SERVICE.exists():
        raise RuntimeError(f"{SERVICE} missing: bootstrap the venv with ./run test first")
    args = [str(SERVICE), "run"]
    for p in ports:
        args += ["--connect", f"tcp:127.0.0.1:{p}"]
    args += ["--json", "--duration", f"{duration:g}", "--state", str(workdir / "state.json"),
             "--status", str(workdir / "status.json"), *extra]
    out = open(workdir / "service.out", "w")
    err = open(workdir / "service.err", "w")
    proc = subprocess.Popen(args, cwd=REPO, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                            start_new_session=True)
    out.close()
    err.close()
    proc.args_list = args
    try:
        yield proc
    finally:
        sitl._stop_group(proc, grace=10.0)


# --------------------------------------------------------------------------------------- run

def run(planes: int = 4, cruise: float = 22.0, seconds: float = 180.0, service: bool = True,
        speedup: float = 1.0, service_args: list[str] = (), radius: float = RADIUS,
        keep: bool = False, progress=print, layers: list[float] | None = None) -> dict:
    homes, missions = course(planes, radius)
    alt = min(layers) if layers else ALT
    truths = [Truth(i + 1, layer=layers[i % len(layers)] if layers else ALT) for i in range(planes)]
    work = Path(tempfile.mkdtemp(prefix="sitl-crossing-"))
    summary, svc_rc, svc_cmd, svc_err = None, None, None, ""
    wall0 = time.monotonic()
    with sitl.Sitl(homes, speedup=speedup) as fleet:
        progress(f"[crossing] {planes} SITL instances {[ac.instance for ac in fleet]}, waiting for EKF")
        airborne_together(fleet, missions, alt, cruise, truths, layers=layers)
        t0 = time.monotonic()
        progress(f"[crossing] all airborne after {t0 - wall0:.0f} s; scoring {seconds:g} s"
                 + (" under the service" if service else " with no service"))
        if service:
            ports = [ac.ports["tcp"][1] for ac in fleet]
            with service_process(ports, seconds, work, list(service_args)) as proc:
                svc_cmd = " ".join(proc.args_list)
                record(fleet, truths, seconds + 60.0 / speedup, until=lambda: proc.poll() is not None)
                if proc.poll() is None:
                    progress("[crossing] the service did not stop at --duration; SIGTERM")
            svc_rc = proc.returncode
            t_handback = time.monotonic()
            summary = last_json((work / "service.out").read_text(errors="replace"))
            svc_err = (work / "service.err").read_text(errors="replace")
            record(fleet, truths, max(t0 + seconds - time.monotonic(), 0) + TAIL_S)
        else:
            record(fleet, truths, seconds + TAIL_S)
            t_handback = t0 + seconds
        t_end = time.monotonic()
        wp_seqs = {2, 3}
    result = {
        "planes": planes, "cruise": cruise, "seconds": seconds, "speedup": speedup,
        "service": service, "radius_m": radius, "alt_m": alt, "layers": [tr.layer for tr in truths],
        "window": score(truths, t0, t0 + seconds),
        "after_window": score(truths, t0 + seconds, t_end) if t_end - (t0 + seconds) >= 1 else None,
        "waypoints": [sum(1 for w, s in tr.reached if t0 <= w <= t0 + seconds and s in wp_seqs)
                      for tr in truths],
        "mission_current_changes": [sum(1 for w, _ in tr.current if t0 < w <= t0 + seconds) for tr in truths],
        "modes_at_exit": [tr.mode for tr in truths],
        "armed_at_exit": [tr.armed for tr in truths],
        "all_auto_at_exit": all(tr.mode == sitl.AUTO for tr in truths),
        "guided_s": [round(_mode_seconds(tr, sitl.GUIDED, t0, t_end), 1) for tr in truths],
        "alt_range_per_aircraft_m": [_alt_range([tr], t0, t0 + seconds) for tr in truths],
        "alt_range_m": _alt_range(truths, t0, t0 + seconds),
        "truth_hz": [round(_rate(tr, t0, t0 + seconds), 2) for tr in truths],
        "sitl_realtime_ratio": [None if r is None else round(r, 3)
                                for r in (realtime_ratio(tr, t0, t_end) for tr in truths)],
        "airborne_after_s": round(t0 - wall0, 1),
        "tail_s": round(t_end - t_handback, 1),
        "service_cmd": svc_cmd, "service_rc": svc_rc,
        "service_summary": summary,
        "service_stderr_tail": svc_err.splitlines()[-5:] if svc_err else [],
    }
    if service:
        result["service_numbers"] = service_numbers(summary)
        # how many it still held when --duration ran out (the service's own log line)
        held = re.findall(r"handing (\d+) aircraft back to AUTO", svc_err)
        result["held_at_duration"] = int(held[-1]) if held else 0
        result["interventions_by_layer"] = interventions_by_layer(svc_err, {tr.sysid: tr.layer for tr in truths})
    if keep:
        (work / "truth.json").write_text(json.dumps([tr.__dict__ for tr in truths]))
        result["workdir"] = str(work)
    else:
        import shutil
        shutil.rmtree(work, ignore_errors=True)
    return result


def interventions_by_layer(log: str, layer: dict) -> dict:
    """The service's interventions (its "sysid I: intruder sysid J at" line, one per hold begun,
    station.GroundStation._announce)
    between aircraft of one layer and of different layers."""
    out = {"within_layer": 0, "between_layers": 0, "other": 0}
    # a track's name is "sysid N", or "sysid N on link L" past the first link (Track.name)
    for a, b in re.findall(r"sysid (\d+)(?: on link \d+)?: intruder sysid (\d+)(?: on link \d+)? at", log):
        la, lb = layer.get(int(a)), layer.get(int(b))
        key = "other" if la is None or lb is None else ("within_layer" if la == lb else "between_layers")
        out[key] += 1
    return out


def _mode_seconds(tr: Truth, mode: int, t0: float, t1: float) -> float:
    total, cur, since = 0.0, None, t0
    for w, m in tr.modes:
        if w > t1:
            break
        if w > t0 and cur == mode:
            total += w - max(since, t0)
        cur, since = m, max(w, t0)
    if cur == mode:
        total += t1 - since
    return total


def _alt_range(truths, t0, t1):
    alts = [a for tr in truths for w, _, _, _, a, _ in tr.fixes if t0 <= w <= t1]
    return [round(min(alts), 1), round(max(alts), 1)] if alts else None


def _rate(tr, t0, t1):
    return sum(1 for w, *_ in tr.fixes if t0 <= w <= t1) / (t1 - t0)


def service_numbers(summary: dict | None) -> dict | None:
    if not summary:
        return None
    ac = sorted(summary.get("aircraft", []), key=lambda a: a.get("sysid") or 0)
    return {
        "interventions": summary.get("interventions"),
        "commands_sent": sum(a.get("commands_sent") or 0 for a in ac),
        "commands_acknowledged": sum(a.get("commands_acknowledged") or 0 for a in ac),
        "commands_failed": sum(a.get("commands_failed") or 0 for a in ac),
        "handbacks": sum(a.get("handbacks") or 0 for a in ac),
        "held_at_exit": [a.get("sysid") for a in ac if a.get("held_at_exit")],
        "telemetry_hz": [a.get("telemetry_hz") for a in ac],
        "telemetry_asked": [a.get("telemetry_asked") for a in ac],
        "performance": [a.get("performance") for a in ac],
        "params_missing": [a.get("params_missing") for a in ac],
        "min_separation_m": [a.get("min_separation_m") for a in ac],
        "ticks": summary.get("ticks"), "missed_ticks": summary.get("missed_ticks"),
        "decision_ms_p99": summary.get("decision_ms_p99"),
    }


def table(r: dict) -> str:
    w = r["window"]
    rows = [
        ("run", f"{r['planes']} aircraft, {r['cruise']} m/s, {r['seconds']:g} s, speedup {r['speedup']:g}, "
                + ("service" if r["service"] else "no service")),
        ("conflicts (<24 m, per s)", w["conflicts"]),
        ("collisions (<12 m, per s)", w["collisions"]),
        ("closest approach 1 Hz / 10 Hz", f"{w['closest_1hz_m']} m / {w['closest_m']} m "
                                          f"(sysids {w['closest_pair']}, at {w['closest_at_s']} s)"),
        ("collision pairs", w["collision_pairs"]),
        ("3-D conflicts / collisions", f"{w['conflicts_3d']} / {w['collisions_3d']} (within {H_CONFLICT:g} / "
                                       f"{H_COLLISION:g} m vertically)"),
        ("closest approach 3-D", f"{w['closest_3d_m']} m (sysids {w['closest_3d_pair']})"),
        ("collisions 2-D within / between layers", f"{w['collisions_within_layer']} / {w['collisions_between_layers']}"),
        ("collisions 3-D within / between layers", f"{w['collisions_3d_within_layer']} / "
                                                   f"{w['collisions_3d_between_layers']}"),
        ("closest within / between layers", f"{w['closest_within_layer_m']} m / {w['closest_between_layers_m']} m "
                                            f"(vertical between layers {w['vertical_between_layers_m']} m)"),
        ("layers", r["layers"]),
        ("aircraft-seconds in GUIDED", round(sum(r["guided_s"]), 1)),
        ("waypoints reached", f"{sum(r['waypoints'])} {r['waypoints']}"),
        ("modes at exit", f"{r['modes_at_exit']} all AUTO: {r['all_auto_at_exit']}"),
        ("seconds in GUIDED", r["guided_s"]),
        ("altitude range", r["alt_range_m"]),
        ("ground-truth rate (Hz)", r["truth_hz"]),
        ("SITL time / wall time", r["sitl_realtime_ratio"]),
    ]
    if r.get("after_window"):
        a = r["after_window"]
        rows.append(("after the window", f"{a['conflicts']} conflicts, {a['collisions']} collisions, "
                                         f"closest {a['closest_m']} m"))
    s = r.get("service_numbers")
    if r["service"]:
        rows.append(("service exit code", r["service_rc"]))
        if s is None:
            rows.append(("service summary", "none (see stderr) " + " | ".join(r["service_stderr_tail"])))
        else:
            rows += [
                ("interventions", f"{s['interventions']} {r.get('interventions_by_layer')}"),
                ("commands sent / acked / failed", f"{s['commands_sent']} / {s['commands_acknowledged']} / "
                                                   f"{s['commands_failed']}"),
                ("handbacks; held at --duration; at exit", f"{s['handbacks']}; {r.get('held_at_duration')}; "
                                                           f"{s['held_at_exit']}"),
                ("service telemetry_hz", f"{s['telemetry_hz']} ({s['telemetry_asked']})"),
                ("service performance", json.dumps(s["performance"][0]) if s["performance"] else None),
                ("service ticks / missed, decision p99 ms", f"{s['ticks']} / {s['missed_ticks']}, "
                                                            f"{s['decision_ms_p99']}"),
            ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _speeds(text: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: m/s, or a comma-separated list of them") from None
    if not v or any(not 5.0 <= x <= 40.0 for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: each between 5 and 40 m/s")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.sitl_crossing", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planes", type=int, default=4)
    ap.add_argument("--cruise", type=_speeds, default=[22.0], metavar="MPS[,MPS...]",
                    help="AIRSPEED_CRUISE, m/s (stock 22); a list is a mixed fleet, aircraft k at the "
                         "k-th speed, cycled (e.g. 12,22)")
    ap.add_argument("--seconds", type=float, default=180.0, help="scored window after all are airborne")
    ap.add_argument("--no-service", action="store_true")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--radius", type=float, default=RADIUS)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object, last")
    ap.add_argument("--keep", action="store_true", help="keep the work dir (service output, truth)")
    ap.add_argument("--layers", default=None, metavar="M,M",
                    help="altitudes above home; aircraft i flies at layers[i %% n] (e.g. 100,170: every "
                         "crossing pair in different layers, every head-on pair in one)")
    ap.add_argument("--service-arg", action="append", default=[], metavar="ARG",
                    help="one more argument for groundstation run (repeatable)")
    a = ap.parse_args(argv)
    try:
        layers = [float(x) for x in a.layers.split(",")] if a.layers else None
    except ValueError:
        ap.error(f"--layers {a.layers!r}: give altitudes in metres, comma separated, e.g. 100,170")
    if layers and any(not 30 <= x <= 1000 for x in layers):
        ap.error(f"--layers {a.layers!r}: each altitude between 30 and 1000 m above home")
    return sitl.run_and_report(lambda progress: run(a.planes, a.cruise if len(a.cruise) > 1 else a.cruise[0], a.seconds,
                                                    not a.no_service, a.speedup, a.service_arg, a.radius, a.keep,
                                                    progress=progress, layers=layers), table, a.json)


if __name__ == "__main__":
    sys.exit(main())
