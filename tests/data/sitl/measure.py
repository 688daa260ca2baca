"""Measure what real ArduPlane SITL answers to the requests the ground station relies on.

    ARDUPLANE_SITL=/path/to/arduplane .venv/bin/python tests/data/sitl/measure.py [--speedup 2]

Prints (nothing is written): GLOBAL_POSITION_INT's default rate on SERIAL0/1/2; the answer to
MAV_CMD_SET_MESSAGE_INTERVAL(GLOBAL_POSITION_INT, 4 Hz) and the rate after it; the answer to
REQUEST_DATA_STREAM(MAV_DATA_STREAM_POSITION, 4 Hz) and the rate after it; PARAM_VALUE for a list of
names; and, airborne in GUIDED, what SET_POSITION_TARGET_GLOBAL_INT does (lateral move or
altitude only). Rates are per second of SITL time (time_boot_ms).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))          # tests/
import sitl                                                            # noqa: E402
from sitl import GUIDED, GCS_COMPID, GCS_SYSID, Home, M, Sitl, distance, offset  # noqa: E402
from pymavlink import mavutil                                          # noqa: E402

HOME = Home(-35.363262, 149.165237, 584.0, 0.0)
NAMES = ["AIRSPEED_CRUISE", "TRIM_ARSPD_CM", "ROLL_LIMIT_DEG", "LIM_ROLL_CD", "NAVL1_PERIOD",
         "NAVL1_DAMPING", "WP_LOITER_RAD", "PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "LIM_PITCH_MAX",
         "ARMING_CHECK", "SR0_POSITION", "MAV1_POSITION"]


class Side:
    """A second pymavlink connection to another serial port of the same SITL."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=GCS_SYSID,
                                               source_component=GCS_COMPID - 1, autoreconnect=False)
        self.log = []

    def pump(self):
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            if m.get_type() != "BAD_DATA":
                self.log.append(m)


def rate(msgs, kind="GLOBAL_POSITION_INT"):
    ts = sorted({m.time_boot_ms for m in msgs if m.get_type() == kind})
    if len(ts) < 2:
        return 0.0, len(ts)
    return (len(ts) - 1) / ((ts[-1] - ts[0]) / 1000), len(ts)


def window(fleet, sides, sim_s):
    """Pump SERIAL0 (logging) and the side connections for sim_s seconds of SITL time."""
    ac = fleet[0]
    ac.log.clear()
    ac.logging = True
    for s in sides:
        s.log.clear()
    end = time.monotonic() + sim_s / fleet.speedup
    while time.monotonic() < end:
        ac.pump()
        for s in sides:
            s.pump()
        time.sleep(0.005)
    ac.logging = False
    return [m for _, m in ac.log], [list(s.log) for s in sides]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speedup", type=float, default=2.0)
    a = ap.parse_args(argv)
    with Sitl([HOME], speedup=a.speedup) as fleet:
        ac = fleet[0]
        fleet.wait_all(sitl._ekf_ready, 90, "EKF")
        s1 = Side(ac.ports["tcp"][1])
        s2 = Side(ac.ports["tcp"][2])
        s0, (l1, l2) = window(fleet, [s1, s2], 20)
        print("HEARTBEAT/GLOBAL_POSITION_INT source components on SERIAL0:",
              sorted({(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in s0
                      if m.get_type() in ("HEARTBEAT", "GLOBAL_POSITION_INT")}))
        for name, log in (("SERIAL0", s0), ("SERIAL1", l1), ("SERIAL2", l2)):
            print(f"default GLOBAL_POSITION_INT on {name}: {rate(log)[0]:.2f} Hz ({rate(log)[1]} msgs); "
                  f"ATTITUDE {rate(log, 'ATTITUDE')[0]:.2f} Hz; "
                  f"HEARTBEAT {len([m for m in log if m.get_type() == 'HEARTBEAT'])}/20 s")

        ack = ac.set_message_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 4)
        print("SET_MESSAGE_INTERVAL(33, 250000 us) on SERIAL0 ->", ack.to_dict())
        ac.last.pop("MESSAGE_INTERVAL", None)
        gack = ac.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        mi = ac.last.get("MESSAGE_INTERVAL") or ac.wait(lambda m: m.get_type() == "MESSAGE_INTERVAL", 3, "MESSAGE_INTERVAL")
        print("GET_MESSAGE_INTERVAL ->", gack.result, mi.to_dict())
        s0, (l1, l2) = window(fleet, [s1, s2], 10)
        print(f"after it: SERIAL0 {rate(s0)[0]:.2f} Hz, SERIAL1 {rate(l1)[0]:.2f} Hz, SERIAL2 {rate(l2)[0]:.2f} Hz")

        # REQUEST_DATA_STREAM on SERIAL1 (no interval override there)
        s1.conn.mav.request_data_stream_send(ac.sysid, 1, M.MAV_DATA_STREAM_POSITION, 4, 1)
        _ = time.monotonic()
        s0, (l1, l2) = window(fleet, [s1, s2], 10)
        kinds = sorted({m.get_type() for m in l1} - {m.get_type() for m in l2})
        print("REQUEST_DATA_STREAM(POSITION, 4 Hz, start) on SERIAL1 -> message types on SERIAL1 not on SERIAL2:",
              kinds, [m.to_dict() for m in l1 if m.get_type() in ("COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE")][:5])
        print(f"after it: SERIAL1 {rate(l1)[0]:.2f} Hz (LOCAL_POSITION_NED {rate(l1, 'LOCAL_POSITION_NED')[0]:.2f}), "
              f"SERIAL0 {rate(s0)[0]:.2f} Hz, SERIAL2 {rate(l2)[0]:.2f} Hz")
        pv = ac.param_get("MAV2_POSITION")
        print("MAV2_POSITION after it:", None if pv is None else pv.to_dict())
        # ... and on SERIAL0, where SET_MESSAGE_INTERVAL has set an override
        ac.conn.mav.request_data_stream_send(ac.sysid, 1, M.MAV_DATA_STREAM_POSITION, 2, 1)
        s0, _ = window(fleet, [], 10)
        print(f"REQUEST_DATA_STREAM(POSITION, 2 Hz) on SERIAL0 after the 4 Hz interval: SERIAL0 {rate(s0)[0]:.2f} Hz")
        s1.conn.close()
        s2.conn.close()

        for name in NAMES:
            ac.log.clear()
            ac.logging = True
            pv = ac.param_get(name, timeout=2, retries=1)
            ac.logging = False
            print(f"PARAM_REQUEST_READ {name!r} ->",
                  pv.to_dict() if pv is not None else
                  "no PARAM_VALUE in 2 s; other replies: " +
                  str([m.to_dict() for _, m in ac.log if m.get_type() in ("STATUSTEXT", "COMMAND_ACK", "PARAM_ERROR")][:2]))

        # SET_POSITION_TARGET_GLOBAL_INT in GUIDED
        north = offset(HOME.lat, HOME.lon, 0, 2500)
        south = offset(HOME.lat, HOME.lon, 180, 2500)
        fleet.airborne([[north, south]], alt=100, cruise=22)
        ac.set_message_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10)
        fleet.sleep(15 / fleet.speedup)
        ac.set_mode(GUIDED)
        g = ac.gpi()
        entry = (g.lat / 1e7, g.lon / 1e7)
        crs = math.degrees(math.atan2(g.vy, g.vx)) % 360
        tgt = offset(*entry, crs + 90, 800)
        print(f"GUIDED entered at {entry}, course {crs:.0f}; SET_POSITION_TARGET_GLOBAL_INT to {tgt} "
              f"(800 m, 90 deg right), alt 130 m rel, type_mask position only, 2 Hz for 60 s")
        mask = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        ac.log.clear()
        ac.logging = True
        end = time.monotonic() + 60 / fleet.speedup
        nxt = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= nxt:
                nxt = time.monotonic() + 0.5 / fleet.speedup
                ac.conn.mav.set_position_target_global_int_send(
                    0, ac.sysid, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
                    int(tgt[0] * 1e7), int(tgt[1] * 1e7), 130.0, 0, 0, 0, 0, 0, 0, 0, 0)
            ac.pump()
            time.sleep(0.005)
        ac.logging = False
        gp = [m for _, m in ac.log if m.get_type() == "GLOBAL_POSITION_INT"]
        lats = [m.lat / 1e7 for m in gp[-200:]]
        lons = [m.lon / 1e7 for m in gp[-200:]]
        centre = (sum(lats) / len(lats), sum(lons) / len(lons))
        dmin = min(distance(m.lat / 1e7, m.lon / 1e7, *tgt) for m in gp)
        far = max(distance(m.lat / 1e7, m.lon / 1e7, *entry) for m in gp)
        print(f"after 60 s: mean position of the last 20 s is {distance(*centre, *entry):.0f} m from the entry "
              f"point and {distance(*centre, *tgt):.0f} m from the target; closest approach to the target "
              f"{dmin:.0f} m; farthest from entry {far:.0f} m")
        print(f"relative altitude: start {gp[0].relative_alt / 1000:.1f} m, end {gp[-1].relative_alt / 1000:.1f} m")
        replies = sorted({(m.get_type(), getattr(m, 'text', '')) for _, m in ac.log
                          if m.get_type() in ("COMMAND_ACK", "STATUSTEXT", "MISSION_ACK")})
        print("replies during it:", replies)
        nco = [m for _, m in ac.log if m.get_type() == "NAV_CONTROLLER_OUTPUT"]
        if nco:
            print("NAV_CONTROLLER_OUTPUT wp_dist first/last:", nco[0].wp_dist, nco[-1].wp_dist)
        ptg = [m for _, m in ac.log if m.get_type() == "POSITION_TARGET_GLOBAL_INT"]
        if ptg:
            print("POSITION_TARGET_GLOBAL_INT last:", ptg[-1].to_dict())
    return 0


if __name__ == "__main__":
    sys.exit(main())
