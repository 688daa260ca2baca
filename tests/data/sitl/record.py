"""Record real ArduPlane SITL's response to guided targets and to a mission leg change.

    ARDUPLANE_SITL=/path/to/build/sitl/bin/arduplane .venv/bin/python tests/data/sitl/record.py \
        [--speedup 2] [--speeds 22 12] [--out tests/data/sitl]

One aircraft (tests/sitl.py), home at CMAC (-35.363262, 149.165237, 584 m), takes off north to
100 m and flies a 5 km north-south racetrack (waypoints 2.5 km north and south of home, DO_JUMP
forever). For each AIRSPEED_CRUISE in --speeds, from level cruise on a straight leg:

- guided_90_<v>:  DO_SET_MODE GUIDED, then MISSION_ITEM_INT current=2 (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  100 m) to the point v*15 m away at 90 deg right of the ground track;
- guided_180_<v>: the same at 180 deg (straight behind);
- guided_climb_<v> (issue 19): the guided item straight ahead, v*60 m away, 50 m above (150 m)
                  the cruise altitude;
- leg_90_<v>:     in AUTO, items 5 and 6 rewritten (MISSION_WRITE_PARTIAL_LIST) to a waypoint v*15 m
                  at 90 deg right of the leg and one 3 km further on, then MISSION_SET_CURRENT 5.

- takeoff_<v> (--takeoff): from the ground, the mission's NAV_TAKEOFF (param1 pitch 15, 100 m
                  relative) in AUTO, from the arming command on: the ground roll, the rotation
                  and the climb until "Takeoff complete" and past it (TAKEOFF_S of SITL time);

each recorded for 30 s of SITL time (from 2 s before the command) at 10 Hz: GLOBAL_POSITION_INT
and ATTITUDE asked at 10 Hz with MAV_CMD_SET_MESSAGE_INTERVAL. Times are the aircraft's
time_boot_ms (simulated time), so the speedup changes only the wall time. Writes <name>.csv and
<name>.json per recording.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))          # tests/
import sitl                                                            # noqa: E402
from sitl import AUTO, GUIDED, Home, M, Sitl, bearing, distance, offset, waypoint   # noqa: E402

HOME = Home(-35.363262, 149.165237, 584.0, 0.0)
ALT = 100.0
LEG_M = 2500.0
RECORD_S = 30.0
PRE_S = 2.0
TAKEOFF_S = 40.0
PARAMS_READ = ["AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX", "ARSPD_USE", "ROLL_LIMIT_DEG",
               "NAVL1_PERIOD", "NAVL1_DAMPING", "NAVL1_XTRACK_I", "WP_LOITER_RAD", "WP_RADIUS",
               "PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "TRIM_THROTTLE", "THR_MAX", "RLL2SRV_TCONST",
               "TECS_SPDWEIGHT", "SIM_SPEEDUP", "SIM_WIND_SPD", "MAV1_POSITION", "MAV1_EXTRA1",
               "TECS_CLMB_MAX", "TECS_SINK_MAX", "TECS_TIME_CONST", "TECS_HDEM_TCONST", "ALT_SLOPE_MIN",
               "CLIMB_SLOPE_HGT"]


def course_of(gpi) -> float:
    return math.degrees(math.atan2(gpi.vy, gpi.vx)) % 360


def speed_of(gpi) -> float:
    return math.hypot(gpi.vx, gpi.vy) / 100


def angdiff(a, b) -> float:
    return (a - b + 180) % 360 - 180


class Recorder:
    def __init__(self, fleet: Sitl, out: Path, version: dict):
        self.f = fleet
        self.ac = fleet[0]
        self.out = out
        self.version = version
        self.north = offset(HOME.lat, HOME.lon, 0, LEG_M)
        self.south = offset(HOME.lat, HOME.lon, 180, LEG_M)

    # ---- the aircraft's clock

    def boot_ms_now(self) -> float:
        """The aircraft's time_boot_ms now: its latest 10 Hz message plus the wall time since, x speedup."""
        best = None
        for _, msg in reversed(self.ac.log[-50:]):
            if hasattr(msg, "time_boot_ms"):
                best = msg
                break
        if best is None:
            return self.ac.gpi().time_boot_ms
        age = time.monotonic() - next(t for t, m in reversed(self.ac.log) if m is best)
        return best.time_boot_ms + age * 1000 * self.f.speedup

    def logged_until(self, t0: float, seconds: float) -> list:
        """Pump until the aircraft's clock passes t0 + ``seconds`` (time_boot_ms, SITL time),
        then stop logging: every message logged."""
        ac = self.ac
        end_wall = time.monotonic() + (seconds + 5) / self.f.speedup + 10
        while time.monotonic() < end_wall:
            ac.pump()
            gg = ac.gpi()
            if gg is not None and gg.time_boot_ms >= t0 + seconds * 1000:
                break
            time.sleep(0.01)
        ac.logging = False
        return [m for _, m in ac.log]

    def sim_sleep(self, s: float) -> None:
        self.f.sleep(s / self.f.speedup)

    # ---- flying

    def rejoin(self, cruise: float) -> int:
        """AUTO toward the farther racetrack waypoint, then wait for level cruise on that leg."""
        ac = self.ac
        if ac.mode() != AUTO:
            ac.set_mode(AUTO)
        g = ac.gpi()
        dn = distance(g.lat / 1e7, g.lon / 1e7, *self.north)
        ds = distance(g.lat / 1e7, g.lon / 1e7, *self.south)
        seq, wp = (2, self.north) if dn > ds else (3, self.south)
        ac.conn.mav.mission_set_current_send(ac.sysid, 1, seq)
        ac.wait(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == seq, 10, f"MISSION_CURRENT {seq}")
        self.wait_level(cruise, wp)
        return seq

    def wait_level(self, cruise: float, wp, hold_s: float = 8.0, timeout_s: float = 300.0) -> None:
        """Until, for ``hold_s`` of SITL time: |roll| < 2 deg, altitude 100 +- 3 m, ground speed
        within 2 m/s of the cruise airspeed, ground track within 3 deg of the bearing to ``wp``,
        and ``wp`` still more than max(800 m, 45 s of flight) away."""
        ac = self.ac
        since = None
        end = time.monotonic() + timeout_s / self.f.speedup
        while time.monotonic() < end:
            ac.pump()
            g, a = ac.gpi(), ac.last.get("ATTITUDE")
            if g is None or a is None:
                time.sleep(0.02)
                continue
            lat, lon = g.lat / 1e7, g.lon / 1e7
            ok = (abs(math.degrees(a.roll)) < 2 and abs(g.relative_alt / 1000 - ALT) < 3
                  and abs(speed_of(g) - cruise) < 2
                  and abs(angdiff(course_of(g), bearing(lat, lon, *wp))) < 3
                  and distance(lat, lon, *wp) > max(800, 45 * cruise))
            if not ok:
                since = None
            elif since is None:
                since = g.time_boot_ms
            elif g.time_boot_ms - since >= hold_s * 1000:
                return
            time.sleep(0.02)
        raise TimeoutError("never level on the leg")

    def partial_write(self, items: list) -> None:
        ac = self.ac
        first, last = items[0][0], items[-1][0]
        ac.conn.mav.mission_write_partial_list_send(ac.sysid, 1, first, last, M.MAV_MISSION_TYPE_MISSION)
        by_seq = {it[0]: it for it in items}
        end = time.monotonic() + 10
        while time.monotonic() < end:
            for msg in ac.pump():
                if msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and msg.seq in by_seq:
                    ac.conn.mav.mission_item_int_send(ac.sysid, 1, *by_seq[msg.seq], M.MAV_MISSION_TYPE_MISSION)
                elif msg.get_type() == "MISSION_ACK":
                    if msg.type != M.MAV_MISSION_ACCEPTED:
                        raise RuntimeError(f"partial write refused: {msg.type}")
                    return
            time.sleep(0.005)
        raise TimeoutError("partial write timed out")

    def record(self, name: str, cruise: float, kind: str, angle: float, dalt: float = 0.0) -> None:
        ac = self.ac
        seq = self.rejoin(cruise)
        leg_wp = self.north if seq == 2 else self.south
        # a height change needs a target far enough that it is not reached (and loitered) first
        dist = cruise * (60 if dalt else 15)
        talt = ALT + dalt
        info = {"name": name, "kind": kind, "angle_deg_right_of_track": angle,
                "airspeed_cruise_set": cruise, "target_distance_m": dist, "target_rel_alt_m": talt}
        extra = {}
        ac.log.clear()
        ac.logging = True
        self.sim_sleep(PRE_S + 0.3)          # the 2 s before the command, still level
        if kind == "guided":
            ack = ac.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
            extra["do_set_mode_ack"] = ack.result
            g = ac.gpi()
            crs = course_of(g)
            tlat, tlon = offset(g.lat / 1e7, g.lon / 1e7, crs + angle, dist)
            t0 = self.boot_ms_now()
            ac.conn.mav.mission_item_int_send(
                ac.sysid, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 1,
                0, 0, 0, 0, int(round(tlat * 1e7)), int(round(tlon * 1e7)), talt, M.MAV_MISSION_TYPE_MISSION)
            info["command"] = ("MAV_CMD_DO_SET_MODE(1, 15=GUIDED) then MISSION_ITEM_INT(seq 0, "
                               "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD_NAV_WAYPOINT, current=2, "
                               f"autocontinue=1, x={int(round(tlat * 1e7))}, y={int(round(tlon * 1e7))}, z={talt})")
        else:
            # the point, from where the aircraft will be 2 s (SITL time) from now on its leg
            g = ac.gpi()
            crs = bearing(g.lat / 1e7, g.lon / 1e7, *leg_wp)
            ahead = speed_of(g) * 2.0
            plat, plon = offset(g.lat / 1e7, g.lon / 1e7, crs, ahead)
            tlat, tlon = offset(plat, plon, crs + angle, dist)
            t2lat, t2lon = offset(tlat, tlon, crs + angle, 3000.0)
            self.partial_write([waypoint(5, tlat, tlon, ALT), waypoint(6, t2lat, t2lon, ALT)])
            # wait until the aircraft is abeam the point (along-track progress past P)
            start = (g.lat / 1e7, g.lon / 1e7)
            while True:
                ac.pump()
                h = ac.gpi()
                d = distance(*start, h.lat / 1e7, h.lon / 1e7)
                if d >= ahead - speed_of(h) * 0.05:
                    break
                time.sleep(0.002)
            g = h
            t0 = self.boot_ms_now()
            ac.conn.mav.mission_set_current_send(ac.sysid, 1, 5)
            info["command"] = ("in AUTO on the leg: MISSION_WRITE_PARTIAL_LIST 5..6 (item 5 the "
                               "target, item 6 3 km beyond it on the same bearing), then MISSION_SET_CURRENT(5)")
            extra["leg_bearing_deg"] = crs
        # the 30 s of SITL time, from PRE_S before the command
        log = self.logged_until(t0, RECORD_S)
        msgs = [m for m in log if m.get_type() in ("GLOBAL_POSITION_INT", "ATTITUDE")]
        replies = [m.to_dict() for m in log if m.get_type() in ("MISSION_ACK", "MISSION_CURRENT", "STATUSTEXT", "COMMAND_ACK")]
        seen = set()
        replies_short = []
        for r in replies:           # the first of each distinct reply, not the 1 Hz MISSION_CURRENT stream
            key = (r["mavpackettype"], r.get("seq"), r.get("type"), r.get("text"), r.get("result"))
            if key not in seen:
                seen.add(key)
                replies_short.append(r)
        self.write(name, msgs, t0, g, crs, tlat, tlon, info, extra, replies_short, talt)

    def write(self, name, msgs, t0, g, crs, tlat, tlon, info, extra, replies, talt=ALT, until=RECORD_S):
        atts = [m for m in msgs if m.get_type() == "ATTITUDE"]
        rows = []
        seen_t = set()
        for m in msgs:
            if m.get_type() != "GLOBAL_POSITION_INT" or m.time_boot_ms in seen_t:
                continue
            t = (m.time_boot_ms - t0) / 1000
            if t < -PRE_S or t > until:
                continue
            seen_t.add(m.time_boot_ms)
            a = min(atts, key=lambda x: abs(x.time_boot_ms - m.time_boot_ms))
            rows.append([f"{t:.3f}", f"{m.lat / 1e7:.7f}", f"{m.lon / 1e7:.7f}", f"{m.relative_alt / 1000:.2f}",
                         f"{speed_of(m):.2f}", f"{course_of(m):.1f}", f"{math.degrees(a.roll):.1f}"])
        rows.sort(key=lambda r: float(r[0]))
        with open(self.out / f"{name}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "lat", "lon", "rel_alt_m", "ground_speed_mps", "course_deg", "roll_deg"])
            w.writerows(rows)
        params = {}
        for p in PARAMS_READ:
            pv = self.ac.param_get(p, timeout=2, retries=2)
            params[p] = None if pv is None else {"value": pv.param_value, "param_type": pv.param_type}
        side = {
            **info,
            "t0_time_boot_ms": round(t0),
            "t0_note": "time_boot_ms when the command was sent, estimated from the latest 10 Hz message "
                       "plus the wall time since it arrived times the speedup (good to ~0.1 s)",
            "start_fix": {"time_boot_ms": g.time_boot_ms, "lat": g.lat / 1e7, "lon": g.lon / 1e7,
                          "relative_alt_m": g.relative_alt / 1000, "hdg_deg": g.hdg / 100,
                          "ground_course_deg": round(course_of(g), 2), "ground_speed_mps": round(speed_of(g), 2)},
            "track_used_deg": round(crs, 2),
            "target": {"lat": tlat, "lon": tlon, "rel_alt_m": talt,
                       "distance_from_start_fix_m": round(distance(g.lat / 1e7, g.lon / 1e7, tlat, tlon), 1),
                       "bearing_from_start_fix_deg": round(bearing(g.lat / 1e7, g.lon / 1e7, tlat, tlon), 2)},
            **extra,
            "replies": replies,
            "sitl": {**self.version, "speedup": self.f.speedup, "home": vars(HOME)},
            "params_read_back": params,
            "csv_columns": "t_s since the command (SITL time); lat, lon deg; rel_alt_m (relative_alt); "
                           "ground_speed_mps = hypot(vx, vy); course_deg = atan2(vy, vx); roll_deg from the "
                           "nearest ATTITUDE",
        }
        (self.out / f"{name}.json").write_text(json.dumps(side, indent=1) + "\n")
        print(f"wrote {name}: {len(rows)} rows", flush=True)


def record_takeoff(fleet: Sitl, out: Path, version: dict, cruise: float) -> None:
    """takeoff_<cruise>: armed in AUTO on the runway (facing HOME.heading), its NAV_TAKEOFF flown
    from the arming command on, GLOBAL_POSITION_INT and ATTITUDE at 10 Hz (asked before arming)."""
    ac = fleet[0]
    for name, value in {**sitl.BASE_PARAMS, "AIRSPEED_CRUISE": cruise}.items():
        ac.param_set(name, value)
    north = offset(HOME.lat, HOME.lon, 0, LEG_M)
    ac.upload_mission(sitl.mission_items(HOME, [north], ALT, loop=True))
    for i in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE):
        ac.set_message_interval(i, 10)
    ac.set_mode(AUTO)
    rec = Recorder(fleet, out, version)
    ac.log.clear()
    ac.logging = True
    fleet.sleep(PRE_S / fleet.speedup + 0.3)
    g = ac.gpi()
    t0 = rec.boot_ms_now()
    ack = ac.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    log = rec.logged_until(t0, TAKEOFF_S)
    msgs = [m for m in log if m.get_type() in ("GLOBAL_POSITION_INT", "ATTITUDE")]
    replies, seen = [], set()
    for m in log:
        if m.get_type() in ("MISSION_CURRENT", "STATUSTEXT", "COMMAND_ACK"):
            r = m.to_dict()
            key = (r["mavpackettype"], r.get("seq"), r.get("text"), r.get("result"))
            if key not in seen:
                seen.add(key)
                # when it came, on the aircraft's clock (the latest 10 Hz message before it)
                before = [x.time_boot_ms for x in log[:log.index(m)] if hasattr(x, "time_boot_ms")]
                r["t_s"] = round((before[-1] - t0) / 1000, 2) if before else None
                replies.append(r)
    info = {"name": f"takeoff_{cruise:g}", "kind": "takeoff", "airspeed_cruise_set": cruise,
            "command": "in AUTO on the ground, current item 1 = MAV_CMD_NAV_TAKEOFF (param1 15 deg, 100 m "
                       "relative, at home), then a waypoint 2.5 km north: MAV_CMD_COMPONENT_ARM_DISARM(1)",
            "arm_ack": ack.result, "runway_heading_deg": HOME.heading}
    rec.write(info["name"], msgs, t0, g, HOME.heading, HOME.lat, HOME.lon, info, {}, replies, ALT, until=TAKEOFF_S)


def version_of(ac) -> dict:
    ac.last.pop("AUTOPILOT_VERSION", None)
    ac.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = ac.last.get("AUTOPILOT_VERSION") or ac.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION", 5, "AUTOPILOT_VERSION")
    v = av.flight_sw_version
    out = {"flight_sw_version": f"{v >> 24 & 255}.{v >> 16 & 255}.{v >> 8 & 255} (type {v & 255})",
           "flight_custom_version": bytes(av.flight_custom_version).rstrip(b"\0").decode(errors="replace")}
    strings = subprocess.run(["strings", str(sitl.binary())], capture_output=True, text=True).stdout
    banner = sorted({s for s in strings.splitlines() if s.startswith("ArduPlane V")})
    out["binary_banner"] = banner
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--speeds", type=float, nargs="+", default=[22.0, 12.0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    ap.add_argument("--only", nargs="*", help="kinds to record: guided_90 guided_180 leg_90 guided_climb")
    ap.add_argument("--takeoff", action="store_true", help="record only the takeoff, at the first of --speeds")
    a = ap.parse_args(argv)
    if a.takeoff:
        with Sitl([HOME], speedup=a.speedup) as fleet:
            fleet.wait_all(sitl._ekf_ready, 90, "EKF")
            a.out.mkdir(parents=True, exist_ok=True)
            record_takeoff(fleet, a.out, version_of(fleet[0]), a.speeds[0])
        return 0
    kinds = [("guided_90", "guided", 90.0, 0.0), ("guided_180", "guided", 180.0, 0.0), ("leg_90", "leg", 90.0, 0.0),
             ("guided_climb", "guided", 0.0, 50.0)]
    if a.only:
        kinds = [k for k in kinds if k[0] in a.only]
    with Sitl([HOME], speedup=a.speedup) as fleet:
        ac = fleet[0]
        north, south = offset(HOME.lat, HOME.lon, 0, LEG_M), offset(HOME.lat, HOME.lon, 180, LEG_M)
        # the racetrack (items 2, 3, DO_JUMP 4) and two spare items 5, 6 for the leg change
        items = sitl.mission_items(HOME, [north, south], ALT, loop=True)
        items += [waypoint(5, *south, ALT), waypoint(6, *south, ALT)]
        fleet.wait_all(sitl._ekf_ready, 90, "EKF")
        version = version_of(ac)
        print("version", version, flush=True)
        for name, value in {**sitl.BASE_PARAMS, "AIRSPEED_CRUISE": a.speeds[0]}.items():
            ac.param_set(name, value)
        ac.upload_mission(items)
        ac.set_mode(AUTO)
        ac.arm()
        fleet.wait_all(lambda x: sitl._at_altitude(x, ALT), 240 / a.speedup + 30, "altitude")
        acks = {n: ac.set_message_interval(i, 10).result for n, i in
                (("GLOBAL_POSITION_INT", M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), ("ATTITUDE", M.MAVLINK_MSG_ID_ATTITUDE))}
        print("SET_MESSAGE_INTERVAL acks", acks, flush=True)
        rec = Recorder(fleet, a.out, version)
        a.out.mkdir(parents=True, exist_ok=True)
        for v in a.speeds:
            ac.param_set("AIRSPEED_CRUISE", v)
            for kind_name, kind, angle, dalt in kinds:
                rec.record(f"{kind_name}_{v:g}", v, kind, angle, dalt)
    return 0


if __name__ == "__main__":
    sys.exit(main())
