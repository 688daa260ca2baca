"""Converging takeoffs under a fence, on real ArduPlane SITL: N aircraft take off together from
an au2011 course's start positions toward the field's centre, inside a polygon inclusion
fence, with and without the service at its defaults.

    python -m tests.sitl_launch --planes 12 --seconds 150 [--no-service] [--json]
    python -m tests.sitl_launch --planes 4 --seconds 60 --keep         # a quick look

The course: the first N planes of a course file (default au2011/final_16_500m_1.course, read
by groundstation.shell.course.load). Each aircraft's home is its plane's start record, 584 m
AMSL (as tests/sitl_crossing.py), its runway heading (Home.heading) the bearing from its start
to the field's centre, the mean of every start in the file. Its mission (sitl.mission_items,
adapted): home, NAV_TAKEOFF (param1 pitch 15, 100 m relative; placed 300 m out toward the
centre, although ArduPlane ignores a takeoff item's position: Plane::do_takeoff holds the
ground course it has at speed), then the plane's course waypoints at 100 m relative, and
DO_JUMP back to the first waypoint forever.

The fence: one inclusion polygon, the bounding box of every start and waypoint in the course
file widened by --fence-margin metres (default 40), four MAV_CMD_NAV_FENCE_POLYGON_VERTEX_
INCLUSION items (param1 = 4, frame GLOBAL) uploaded by the mission protocol with mission_type
MAV_MISSION_TYPE_FENCE and read back by MISSION_REQUEST_LIST of that type. Parameters
FENCE_TYPE 4 (polygon), FENCE_ACTION 1 (RTL), FENCE_ENABLE 0 and FENCE_AUTOENABLE 0 (so that
nothing enables it at arming or at takeoff completion: AC_Fence::auto_enable_fence_on_arming,
auto_enable_fence_after_takeoff). On ArduPlane 4.7 the polygon lives in the fence storage
(AC_PolyFence_loader); FENCE_TOTAL is the old point protocol's count and is not used.
FENCE_OPTIONS keeps Plane's default 1 (no mode change out of the fence's RTL until the breach
clears). MAV_CMD_DO_FENCE_ENABLE(1) is refused (MAV_RESULT_FAILED) unless a polygon is
loaded (GCS_MAVLINK::handle_command_do_fence_enable, AC_Fence::present).

The run: every aircraft set up and put in AUTO; with the service (default), ``groundstation
run`` at its defaults on every SERIAL1 (plus --json, --state, --status, --summary, --decisions,
and a long --duration: it is stopped by SIGTERM, which hands back, when the window ends) is
started and given until it lists every aircraft with its mission; then all are armed back to
back. Once every aircraft is above 60 m relative (10 Hz ground truth on SERIAL0, as
sitl_crossing) the fence is enabled on each (DO_FENCE_ENABLE on SERIAL0), and the window of
--seconds (150) starts at the last acknowledgement. Scored by sitl_crossing.score (the
original rules: per second, <24 m a conflict, <12 m a collision; closest also at 10 Hz).

Reported: the score; per aircraft its fence RTLs (HEARTBEAT changes to RTL=11 after its fence
enable) and every STATUSTEXT naming the fence, with times from the window's start; its
"Takeoff complete" STATUSTEXT and when MISSION_CURRENT left the takeoff item; with the
service, from its decision log the lowest target altitude sent (intervention / target-change
records, target.alt, m above home) and any aircraft commanded before its takeoff completed;
the service's summary numbers and what its stderr log says of phases and GUIDED targets; the
modes at exit; SITL time over wall time (below 1 the instances did not keep real time).

Every process (SITL instances, the service) runs in its own process group and is stopped by
group whatever happens (sitl.Sitl, sitl_crossing.service_process).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import re
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/, for sitl
import sitl                                                          # noqa: E402
import sitl_crossing as sx                                           # noqa: E402
from sitl_crossing import Truth, record, score, service_process     # noqa: E402
from shared_data import AU2011                                       # noqa: E402
from groundstation.shell import course as course_mod                 # noqa: E402
from groundstation.shell import decision_log                         # noqa: E402
from groundstation.shell.processes import last_json                  # noqa: E402

M = sitl.M
COURSE = AU2011 / "final_16_500m_1.course"       # ../shared beside the checkout (UAV_SHARED_DIR)
HOME_ALT = 584.0
ALT = 100.0
TAKEOFF_PITCH = 15.0
TAKEOFF_DIST = 300.0
ENABLE_ALT = 60.0
TAIL_S = 10.0
SERVICE_DURATION = 3600.0          # stopped by SIGTERM at the window's end instead
FENCE_PARAMS = {"FENCE_ENABLE": 0, "FENCE_TYPE": 4, "FENCE_ACTION": 1, "FENCE_AUTOENABLE": 0}


# ------------------------------------------------------------------------------------ course

def layout(path: Path, planes: int, margin: float, alt: float = ALT, takeoff_dist: float = TAKEOFF_DIST,
           pitch: float = TAKEOFF_PITCH):
    """(plane ids, homes, mission items per aircraft, fence vertices, centre, bbox)."""
    c = course_mod.load(path)
    ids = c.plane_ids[:planes]
    if len(ids) < planes:
        raise SystemExit(f"{path} has {len(c)} planes, {planes} asked")
    starts = c.starts()
    centre = (float(starts[:, 0].mean()), float(starts[:, 1].mean()))
    pts = [r.start[:2] for r in c.routes.values()] + [tuple(w[:2]) for r in c.routes.values() for w in r.waypoints]
    lat0, lat1 = float(min(p[0] for p in pts)), float(max(p[0] for p in pts))
    lon0, lon1 = float(min(p[1] for p in pts)), float(max(p[1] for p in pts))
    mlat, mlon = (lat0 + lat1) / 2, (lon0 + lon1) / 2
    south = sitl.offset(lat0, mlon, 180.0, margin)[0]
    north = sitl.offset(lat1, mlon, 0.0, margin)[0]
    west = sitl.offset(mlat, lon0, 270.0, margin)[1]
    east = sitl.offset(mlat, lon1, 90.0, margin)[1]
    fence = [(south, west), (north, west), (north, east), (south, east)]
    homes, missions = [], []
    for pid in ids:
        r = c.routes[pid]
        lat, lon = r.start[0], r.start[1]
        hdg = sitl.bearing(lat, lon, *centre)
        home = sitl.Home(lat, lon, HOME_ALT, round(hdg, 1))
        items = sitl.mission_items(home, [tuple(w[:2]) for w in r.waypoints], alt, takeoff_pitch=pitch, loop=True)
        # mission_items puts its NAV_TAKEOFF (seq 1) over home: move it out toward the centre
        assert items[1][2] == M.MAV_CMD_NAV_TAKEOFF
        tlat, tlon = sitl.offset(lat, lon, home.heading, takeoff_dist)
        items[1] = sitl.waypoint(1, tlat, tlon, alt, M.MAV_CMD_NAV_TAKEOFF, p1=pitch)
        homes.append(home)
        missions.append(items)
    bbox = {"lat": [lat0, lat1], "lon": [lon0, lon1],
            "size_m": [round(sitl.distance(lat0, mlon, lat1, mlon)), round(sitl.distance(mlat, lon0, mlat, lon1))]}
    return ids, homes, missions, fence, centre, bbox


# ----------------------------------------------------------------------------- ground truth

class LaunchTruth(Truth):
    """sitl_crossing's Truth, and the STATUSTEXTs of the aircraft (wall, text)."""

    def __init__(self, sysid: int):
        super().__init__(sysid)
        self.texts: list = []

    def take(self, now: float, msg) -> None:
        super().take(now, msg)
        if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == 1:
            self.texts.append((now, msg.text))


@contextlib.contextmanager
def captured(fleet: sitl.Sitl, truths):
    """Everything the aircraft's helpers (command_long, wait) read in the block, into the truth:
    Aircraft.pump logs while ``logging``; record() is not called inside."""
    for ac in fleet:
        ac.log.clear()
        ac.logging = True
    try:
        yield
    finally:
        for ac, tr in zip(fleet, truths):
            ac.logging = False
            for now, msg in ac.log:
                tr.take(now, msg)
            ac.log.clear()


# ------------------------------------------------------------------------------------ fence

def fence_items(vertices) -> list[tuple]:
    n = len(vertices)
    return [(seq, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, float(n), 0, 0, 0,
             int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0) for seq, (lat, lon) in enumerate(vertices)]


def upload_fence(ac: sitl.Aircraft, items, timeout: float = 20.0) -> None:
    """The mission protocol with mission_type FENCE (sitl.Aircraft.upload_mission's, for the
    other type)."""
    F = M.MAV_MISSION_TYPE_FENCE
    ac.conn.mav.mission_count_send(ac.sysid, 1, len(items), F)
    end = time.monotonic() + timeout
    last_req = time.monotonic()
    while time.monotonic() < end:
        for msg in ac.pump():
            t = msg.get_type()
            if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and msg.mission_type == F:
                last_req = time.monotonic()
                ac.conn.mav.mission_item_int_send(ac.sysid, 1, *items[msg.seq], F)
            elif t == "MISSION_ACK" and msg.mission_type == F:
                if msg.type != M.MAV_MISSION_ACCEPTED:
                    raise RuntimeError(f"sysid {ac.sysid}: fence refused ({msg.type})")
                return
        if time.monotonic() - last_req > 3.0:
            last_req = time.monotonic()
            ac.conn.mav.mission_count_send(ac.sysid, 1, len(items), F)
        time.sleep(0.005)
    raise TimeoutError(f"sysid {ac.sysid}: fence upload timed out")


def download_fence(ac: sitl.Aircraft, timeout: float = 20.0) -> list:
    """MISSION_REQUEST_LIST of type FENCE, then MISSION_REQUEST_INT for each item in turn: the
    MISSION_ITEM_INTs it holds (acknowledged at the end, as the protocol wants)."""
    F = M.MAV_MISSION_TYPE_FENCE
    end = time.monotonic() + timeout
    count, got, asked = None, {}, -1e9
    while time.monotonic() < end:
        for msg in ac.pump():
            t = msg.get_type()
            if t == "MISSION_COUNT" and msg.mission_type == F and count is None:
                count, asked = msg.count, -1e9
            elif t == "MISSION_ITEM_INT" and msg.mission_type == F:
                if msg.seq not in got:
                    asked = -1e9                        # ask for the next at once
                got[msg.seq] = msg
        if count is not None and len(got) >= count:
            ac.conn.mav.mission_ack_send(ac.sysid, 1, M.MAV_MISSION_ACCEPTED, F)
            return [got[i] for i in range(count)]
        if time.monotonic() - asked > 1.0:              # first ask, or lost: ask (again)
            asked = time.monotonic()
            if count is None:
                ac.conn.mav.mission_request_list_send(ac.sysid, 1, F)
            else:
                ac.conn.mav.mission_request_int_send(ac.sysid, 1, min(set(range(count)) - set(got)), F)
        time.sleep(0.005)
    raise TimeoutError(f"sysid {ac.sysid}: fence download timed out")


def fence_matches(got, items) -> bool:
    return len(got) == len(items) and all(
        g.command == it[2] and g.x == it[9] and g.y == it[10] and int(g.param1) == int(it[5])
        for g, it in zip(got, items))


# --------------------------------------------------------------------------------------- run

def _service_sees_all(status_file: Path, n: int) -> bool:
    """Its --status file lists ``n`` aircraft, each with its mission downloaded (its
    ``mission_items`` counts the waypoints it flies, not home, the takeoff and the jump)."""
    try:
        st = json.loads(status_file.read_text())
    except (OSError, ValueError):
        return False
    ready = [t for t in st.get("tracks", []) if t.get("mission_items")]
    return len(ready) >= n


def _above(truths, alt):
    return all(tr.fixes and tr.fixes[-1][4] > alt for tr in truths)


def run(planes: int = 12, seconds: float = 150.0, service: bool = True, margin: float = 40.0,
        course_path: Path = COURSE, cruise: float = 22.0, enable_alt: float = ENABLE_ALT,
        climb_timeout: float = 180.0, service_args: list[str] = (), keep: bool = False, progress=print) -> dict:
    ids, homes, missions, fence, centre, bbox = layout(course_path, planes, margin)
    items_f = fence_items(fence)
    truths = [LaunchTruth(i + 1) for i in range(planes)]
    work = Path(tempfile.mkdtemp(prefix="sitl-launch-"))
    decisions_file, summary_file = work / "decisions.jsonl", work / "summary.json"
    wall0 = time.monotonic()
    unix = time.time() - time.monotonic()          # monotonic + unix = Unix time
    notes: list[str] = []
    summary = svc_rc = svc_cmd = None
    svc_err = ""
    fence_ok, enable_acks, t_enable = [], [], {}
    with sitl.Sitl(homes) as fleet:
        progress(f"[launch] {planes} SITL instances {[ac.instance for ac in fleet]}, waiting for EKF")
        fleet.wait_all(sitl._ekf_ready, 120.0, "EKF using GPS")
        for ac, items in zip(fleet, missions):
            sx.prepare(ac, {**fleet.params, "AIRSPEED_CRUISE": cruise, **FENCE_PARAMS})
            ac.upload_mission(items)
            upload_fence(ac, items_f)
            ok = fence_matches(download_fence(ac), items_f)
            fence_ok.append(ok)
            if not ok:
                notes.append(f"sysid {ac.sysid}: fence read back differs from the upload")
            ac.set_mode(sitl.AUTO)
        progress(f"[launch] set up after {time.monotonic() - wall0:.0f} s; fence read back "
                 f"{'identical' if all(fence_ok) else fence_ok} on every aircraft")
        with contextlib.ExitStack() as stack:
            proc = None
            if service:
                ports = [ac.ports["tcp"][1] for ac in fleet]
                proc = stack.enter_context(service_process(
                    ports, SERVICE_DURATION, work,
                    ["--decisions", str(decisions_file), "--summary", str(summary_file), *service_args]))
                svc_cmd = " ".join(proc.args_list)
                t_s = time.monotonic()
                record(fleet, truths, 90.0, until=lambda: proc.poll() is not None or
                       _service_sees_all(work / "status.json", planes))
                if proc.poll() is not None:
                    raise RuntimeError(f"the service exited ({proc.returncode}) before arming:\n"
                                       + (work / "service.err").read_text(errors="replace")[-2000:])
                if not _service_sees_all(work / "status.json", planes):
                    notes.append("the service did not list every aircraft with its mission within 90 s; armed anyway")
                progress(f"[launch] service up, sees the fleet after {time.monotonic() - t_s:.1f} s")
            else:
                record(fleet, truths, 2.0)
            with captured(fleet, truths):
                t_arm0 = time.monotonic()
                for ac in fleet:
                    ac.arm()
                t_arm1 = time.monotonic()
            progress(f"[launch] armed {planes} in {t_arm1 - t_arm0:.2f} s; waiting for all above {enable_alt:g} m")
            record(fleet, truths, climb_timeout, until=lambda: _above(truths, enable_alt))
            low = [tr.sysid for tr in truths if not _above([tr], enable_alt)]
            if low:
                notes.append(f"sysids {low} not above {enable_alt:g} m {climb_timeout:g} s after arming; "
                             "fence enabled anyway")
            alt_at_enable = [round(tr.fixes[-1][4], 1) if tr.fixes else None for tr in truths]
            with captured(fleet, truths):
                for ac, tr in zip(fleet, truths):
                    ack = ac.command_long(M.MAV_CMD_DO_FENCE_ENABLE, 1)
                    enable_acks.append(int(ack.result))
                    t_enable[tr.sysid] = time.monotonic()
            t0 = time.monotonic()
            progress(f"[launch] fence enabled {t0 - t_arm0:.1f} s after arming (acks {enable_acks}); "
                     f"scoring {seconds:g} s" + (" under the service" if service else " with no service"))
            record(fleet, truths, seconds, until=(lambda: proc.poll() is not None) if proc else None)
            t1 = time.monotonic()
            if proc is not None:
                if proc.poll() is not None:
                    notes.append(f"the service exited early ({proc.returncode}) at {t1 - t0:.0f} s of the window")
                else:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGTERM)     # hands back (exit grace at its default)
                    record(fleet, truths, 60.0, until=lambda: proc.poll() is not None)
                    if proc.poll() is None:
                        notes.append("the service did not exit within 60 s of SIGTERM; killed")
        # (the service is stopped here, whatever happened)
        if service:
            svc_rc = proc.returncode
            summary = last_json((work / "service.out").read_text(errors="replace"))
            if summary is None and summary_file.exists():
                with contextlib.suppress(ValueError):
                    summary = json.loads(summary_file.read_text())
                    notes.append("service summary from --summary (no --json line on stdout)")
            svc_err = (work / "service.err").read_text(errors="replace")
        t_handback = time.monotonic()
        record(fleet, truths, TAIL_S)
        t_end = time.monotonic()
    wall = time.monotonic() - wall0
    rel = lambda w: round(w - t0, 1)                                     # noqa: E731
    result = {
        "planes": planes, "plane_ids": ids, "seconds": seconds, "service": service, "cruise": cruise,
        "course": str(course_path), "centre": [round(centre[0], 7), round(centre[1], 7)],
        "fence": {"margin_m": margin, "vertices": [[round(a, 7), round(b, 7)] for a, b in fence],
                  "course_bbox": bbox, "read_back_identical": fence_ok, "enable_acks": enable_acks},
        "homes": [{"sysid": i + 1, "plane": p, "lat": h.lat, "lon": h.lon, "heading": h.heading}
                  for i, (p, h) in enumerate(zip(ids, homes))],
        "armed_in_s": round(t_arm1 - t_arm0, 2),
        "fence_enabled_after_arming_s": round(t0 - t_arm0, 1),
        "alt_at_enable_m": alt_at_enable,
        "window": score(truths, t0, t0 + seconds),
        "after_window": score(truths, t0 + seconds, t_end) if t_end - (t0 + seconds) >= 1 else None,
        "since_arming": score(truths, t_arm1, t0) if t0 - t_arm1 >= 1 else None,
        "aircraft": [],
        "modes_at_exit": [tr.mode for tr in truths],
        "armed_at_exit": [tr.armed for tr in truths],
        "alt_range_m": sx._alt_range(truths, t0, t0 + seconds),
        "truth_hz": [round(sx._rate(tr, t0, t0 + seconds), 2) for tr in truths],
        "sitl_realtime_ratio": [None if r is None else round(r, 3)
                                for r in (sx.realtime_ratio(tr, t_arm1, t_end) for tr in truths)],
        "tail_s": round(t_end - t_handback, 1),
        "wall_s": round(wall, 1),
        "notes": notes,
    }
    for tr in truths:
        te = t_enable.get(tr.sysid, t0)
        rtl = [w for w, m in tr.modes if m == sitl.RTL and w >= te]
        toc = [w for w, txt in tr.texts if txt.startswith("Takeoff complete")]
        left = [w for w, s in tr.current if s > 1 and w >= t_arm0]
        result["aircraft"].append({
            "sysid": tr.sysid,
            "rtl_in_window": sum(1 for w in rtl if w <= t0 + seconds),
            "rtl_total": len(rtl),
            "rtl_at_s": [rel(w) for w in rtl],
            "fence_texts": [[rel(w), txt] for w, txt in tr.texts if "fence" in txt.lower()],
            "takeoff_complete_s": rel(toc[0]) if toc else None,
            "takeoff_complete_text": next((txt for _, txt in tr.texts if txt.startswith("Takeoff complete")), None),
            "left_takeoff_item_s": rel(left[0]) if left else None,
            "modes": [[rel(w), m] for w, m in tr.modes if w >= t_arm0],
            "guided_s": round(sx._mode_seconds(tr, sitl.GUIDED, t_arm0, t_end), 1),
            "mode_at_exit": tr.mode,
        })
    if service:
        result.update(service_report(decisions_file, svc_err, summary, truths, result["aircraft"], t0, unix,
                                     t_arm0))
        result["service_cmd"], result["service_rc"] = svc_cmd, svc_rc
    if keep:
        (work / "truth.json").write_text(json.dumps([tr.__dict__ for tr in truths], default=str))
        (work / "result.json").write_text(json.dumps(result, default=str))
        result["workdir"] = str(work)
    else:
        shutil.rmtree(work, ignore_errors=True)
    return result


def service_report(decisions_file: Path, err: str, summary, truths, per_ac, t0: float, unix: float,
                   t_arm0: float) -> dict:
    rel_unix = lambda t: round(t - unix - t0, 1)                       # noqa: E731  a Unix time -> window s
    try:
        recs = decision_log.read(decisions_file) if decisions_file.exists() else []
    except decision_log.DecisionLogError as e:
        recs = []
        err += f"\n(decision log unreadable: {e})"
    kinds: dict[str, int] = {}
    for r in recs:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    cmds = [r for r in recs if r["kind"] in ("intervention", "target-change") and r.get("target")
            and r["target"].get("alt") is not None]
    low = min(cmds, key=lambda r: r["target"]["alt"]) if cmds else None
    early = []
    for tr, a in zip(truths, per_ac):
        mine = [r for r in recs if r["aircraft"] == tr.sysid and r["kind"] == "intervention"]
        first = min((r["t"] for r in mine), default=None)
        a["first_intervention_s"] = None if first is None else rel_unix(first)
        a["interventions"] = len(mine)
        a["lowest_target_alt_m"] = min((r["target"]["alt"] for r in cmds if r["aircraft"] == tr.sysid), default=None)
        if first is None:
            continue
        f = rel_unix(first)
        before_text = a["takeoff_complete_s"] is None or f < a["takeoff_complete_s"]
        before_item = a["left_takeoff_item_s"] is None or f < a["left_takeoff_item_s"]
        if before_text or before_item:
            early.append({"sysid": tr.sysid, "first_intervention_s": f,
                          "takeoff_complete_s": a["takeoff_complete_s"], "left_takeoff_item_s": a["left_takeoff_item_s"],
                          "before_takeoff_complete_text": before_text, "before_leaving_takeoff_item": before_item})
    return {
        "decisions": {"records": len(recs), "kinds": kinds},
        "lowest_target_alt_m": None if low is None else low["target"]["alt"],
        "lowest_target": None if low is None else {"aircraft": low["aircraft"], "kind": low["kind"],
                                                   "at_s": rel_unix(low["t"]), "target": low["target"],
                                                   "intruders": low.get("intruders"), "detail": low.get("detail")},
        "commanded_before_takeoff_complete": early,
        "service_numbers": sx.service_numbers(summary),
        "service_log": service_log(err, t0, unix),
    }


_GUIDED = re.compile(r"^(\d\d:\d\d:\d\d) \w (sysid \d+)[^:]*: (.*?): GUIDED (\S+) to ([-\d.]+),([-\d.]+) at (-?\d+) m")
_PHASE = re.compile(r"^(\d\d:\d\d:\d\d) \w (sysid \d+)[^:]*: (ground|takeoff|en-route|landing|foreign) \(was ([\w-]+)\)")
_BACK = re.compile(r"^(\d\d:\d\d:\d\d) \w (sysid \d+)[^:]*clear: handing back to AUTO at mission item (\d+)")


def service_log(err: str, t0: float, unix: float) -> dict:
    """What the service's stderr says: its GUIDED targets (and their altitudes), its phase
    changes, its hand-backs; log times (HH:MM:SS, local) as seconds from the window's start."""
    day = datetime.datetime.fromtimestamp(t0 + unix)

    def at(hms: str):
        h, m, s = map(int, hms.split(":"))
        return round(day.replace(hour=h, minute=m, second=s, microsecond=0).timestamp() - (t0 + unix), 0)

    guided, phases, backs = [], [], []
    for line in err.splitlines():
        if (g := _GUIDED.match(line)):
            guided.append({"at_s": at(g[1]), "aircraft": g[2], "why": g[3], "alt_m": int(g[7])})
        elif (p := _PHASE.match(line)):
            phases.append({"at_s": at(p[1]), "aircraft": p[2], "phase": p[3], "was": p[4]})
        elif (b := _BACK.match(line)):
            backs.append({"at_s": at(b[1]), "aircraft": b[2], "item": int(b[3])})
    warnings = [line for line in err.splitlines() if re.match(r"^\d\d:\d\d:\d\d [WE] ", line)]
    return {
        "guided_lines": len(guided),
        "guided_lowest_alt_m": min((g["alt_m"] for g in guided), default=None),
        "guided_first": guided[:8],
        "phase_changes": len(phases),
        "phase_changes_list": phases,
        "handbacks": len(backs),
        "handback_items": sorted({b["item"] for b in backs}),
        "warnings": len(warnings),
        "warnings_first": warnings[:10],
        "lines": len(err.splitlines()),
    }


# ------------------------------------------------------------------------------------ report

def table(r: dict) -> str:
    w = r["window"]
    rows = [
        ("run", f"{r['planes']} aircraft (course planes {r['plane_ids'][0]}..{r['plane_ids'][-1]}), "
                f"{r['seconds']:g} s from the fence enable, " + ("service" if r["service"] else "no service")),
        ("fence", f"{r['fence']['course_bbox']['size_m']} m course box + {r['fence']['margin_m']:g} m; read back "
                  f"identical {all(r['fence']['read_back_identical'])}; enable acks {r['fence']['enable_acks']}"),
        ("armed in / fence enabled after arming", f"{r['armed_in_s']} s / {r['fence_enabled_after_arming_s']} s "
                                                  f"(alt at enable {r['alt_at_enable_m']})"),
        ("conflicts (<24 m, per s)", w["conflicts"]),
        ("collisions (<12 m, per s)", w["collisions"]),
        ("closest approach 1 Hz / 10 Hz", f"{w['closest_1hz_m']} m / {w['closest_m']} m "
                                          f"(sysids {w['closest_pair']}, at {w['closest_at_s']} s)"),
        ("collision pairs", w["collision_pairs"]),
        ("3-D conflicts / collisions", f"{w['conflicts_3d']} / {w['collisions_3d']}"),
    ]
    if r.get("since_arming"):
        s = r["since_arming"]
        rows.append(("arming to fence enable", f"{s['conflicts']} conflicts, {s['collisions']} collisions, "
                                               f"closest {s['closest_m']} m {s['closest_pair']}"))
    if r.get("after_window"):
        a = r["after_window"]
        rows.append(("after the window", f"{a['conflicts']} conflicts, {a['collisions']} collisions, "
                                         f"closest {a['closest_m']} m"))
    ac = r["aircraft"]
    rows += [
        ("fence RTLs in window / total", f"{sum(a['rtl_in_window'] for a in ac)} / {sum(a['rtl_total'] for a in ac)} "
                                         f"{[a['rtl_in_window'] for a in ac]}"),
        ("aircraft sent to RTL", sum(1 for a in ac if a["rtl_total"])),
        ("modes at exit", r["modes_at_exit"]),
        ("altitude range in window", r["alt_range_m"]),
        ("ground-truth rate (Hz)", r["truth_hz"]),
        ("SITL time / wall time", r["sitl_realtime_ratio"]),
        ("wall time", f"{r['wall_s']} s"),
    ]
    if r["service"]:
        s = r.get("service_numbers")
        lg = r["service_log"]
        rows += [
            ("service exit code", r.get("service_rc")),
            ("decision records", f"{r['decisions']['records']} {r['decisions']['kinds']}"),
            ("lowest target altitude sent", f"{r['lowest_target_alt_m']} m "
                                            + (f"(sysid {r['lowest_target']['aircraft']}, {r['lowest_target']['kind']} "
                                               f"at {r['lowest_target']['at_s']} s)" if r["lowest_target"] else "")),
            ("commanded before takeoff complete", [e["sysid"] for e in r["commanded_before_takeoff_complete"]]
             or "none"),
            ("service log: GUIDED lines / lowest at", f"{lg['guided_lines']} / {lg['guided_lowest_alt_m']} m"),
            ("service log: phase changes / hand-backs", f"{lg['phase_changes']} / {lg['handbacks']} "
                                                        f"(items {lg['handback_items']}); warnings {lg['warnings']}"),
        ]
        if s is None:
            rows.append(("service summary", "none (see its stderr)"))
        else:
            rows += [
                ("interventions", s["interventions"]),
                ("commands sent / acked / failed", f"{s['commands_sent']} / {s['commands_acknowledged']} / "
                                                   f"{s['commands_failed']}"),
                ("handbacks; held at exit", f"{s['handbacks']}; {s['held_at_exit']}"),
                ("service ticks / missed, decision p99 ms", f"{s['ticks']} / {s['missed_ticks']}, "
                                                            f"{s['decision_ms_p99']}"),
                ("service telemetry_hz", s["telemetry_hz"]),
            ]
    for n in r["notes"]:
        rows.append(("note", n))
    width = max(len(k) for k, _ in rows)
    out = [f"{k:<{width}}  {v}" for k, v in rows]
    out.append("")
    hdr = "sysid plane  hdg  takeoff-done  left-item  first-cmd  cmds  low-alt  RTL(win/all) first-RTL  fence texts  exit-mode"
    out.append(hdr)
    for a, h in zip(ac, r["homes"]):
        ft = a["fence_texts"]
        out.append(f"{a['sysid']:>5} {h['plane']:>5} {h['heading']:>4.0f}  {_s(a['takeoff_complete_s']):>12}  "
                   f"{_s(a['left_takeoff_item_s']):>9}  {_s(a.get('first_intervention_s')):>9}  "
                   f"{_s(a.get('interventions')):>4}  {_s(a.get('lowest_target_alt_m')):>7}  "
                   f"{a['rtl_in_window']:>4}/{a['rtl_total']:<4}   {_s(a['rtl_at_s'][0] if a['rtl_at_s'] else None):>9}  "
                   f"{len(ft):>3} {('first ' + repr(ft[0][1]) + ' at ' + str(ft[0][0])) if ft else '':<0}  "
                   f"{a['mode_at_exit']}")
    out.append("(times in s from the fence enable, negative before it)")
    return "\n".join(out)


def _s(v) -> str:
    return "-" if v is None else str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.sitl_launch", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planes", type=int, default=12, help="the first N planes of the course (default 12)")
    ap.add_argument("--seconds", type=float, default=150.0, help="scored window from the fence enable (default 150)")
    ap.add_argument("--service", action=argparse.BooleanOptionalAction, default=True,
                    help="run groundstation run at its defaults on every SERIAL1, started before arming (default on)")
    ap.add_argument("--fence-margin", type=float, default=40.0, metavar="M",
                    help="metres added to every side of the course's bounding box (default 40)")
    ap.add_argument("--course", type=Path, default=COURSE, help=f"course file (default {COURSE})")
    ap.add_argument("--cruise", type=float, default=22.0, help="AIRSPEED_CRUISE, m/s (stock 22)")
    ap.add_argument("--enable-alt", type=float, default=ENABLE_ALT,
                    help="enable the fence once every aircraft is above this, m relative (default 60)")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object, last")
    ap.add_argument("--keep", action="store_true", help="keep the work dir (service output, decisions, truth)")
    ap.add_argument("--service-arg", action="append", default=[], metavar="ARG",
                    help="one more argument for groundstation run (repeatable)")
    a = ap.parse_args(argv)
    if a.planes < 2:
        ap.error("--planes: at least 2")
    return sitl.run_and_report(lambda progress: run(a.planes, a.seconds, a.service, a.fence_margin, a.course, a.cruise,
                                                    a.enable_alt, service_args=a.service_arg, keep=a.keep,
                                                    progress=progress), table, a.json)


if __name__ == "__main__":
    sys.exit(main())
