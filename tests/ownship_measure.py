"""Own-ship ADS-B on a real course: each fleet aircraft's own ADS-B report mirrored back to the
service, late, as an ADS-B-in receiver aboard it would report it (AP_ADSB sends every vehicle it
hears as ADSB_VEHICLE, its own transponder's included when the receiver hears it), against the
same run with no reports. Fake aircraft (simlink.fake) under the service's core, in simulated
time (the World of tests/test_station.py: a perfect link, the core's decisions in no time).

    python -m tests.ownship_measure [COURSE ...] [--seconds 50] [--delay 0.3] [--json]

The default courses are the original 4-aircraft ones (../shared/courses/au2011/final_4_*).
Per course and per aircraft, interventions (guided takes) and the guided targets sent
(MISSION_ITEM_INT), in four runs:

- ``none``: no reports;
- ``merged``: the reports, the service's own-ship rule as it ships (position and velocity
  agreement held over ``adsb_own_s``: groundstation.core.ownship);
- ``named``: the reports, each ICAO address named to the service (``--adsb-own ICAO=SYSID``);
- ``ghost``: the reports, the rule switched off (no report is ever near enough its aircraft to
  agree, ``adsb_own_m`` < 0): every report is foreign traffic, as before the rule.

And, per run, the alerts that named an aircraft and its own report (there must be none but in
``ghost``), and the closest approach between aircraft.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/
from shared_data import AU2011                                       # noqa: E402
from test_station import World                                       # noqa: E402
from groundstation.avoid import geo                                  # noqa: E402
from groundstation.shell import course as course_mod                 # noqa: E402
from groundstation.shell.service import ServiceConfig                # noqa: E402
from simlink.fake.autopilot import Autopilot                         # noqa: E402

RUNS = ("none", "merged", "named", "ghost")


def icao(sysid: int) -> int:
    return 0xA00000 + sysid


def mirror_tap(delay: float):
    """A World.lose hook: each GLOBAL_POSITION_INT an aircraft sends comes back ``delay`` s
    later as that aircraft's own ADSB_VEHICLE. The receiver is aboard, so the report is sent by
    the aircraft's own autopilot (AP_ADSB's reports go out through GCS_MAVLINK as any of its
    messages): packed in its own stream, its sequence numbers following its others'."""
    queue: list = []

    def tap(w, sysid, m):
        if m.get_type() == "GLOBAL_POSITION_INT":
            hdg = math.degrees(math.atan2(m.vy, m.vx)) % 360.0
            adsb = mavlink.MAVLink_adsb_vehicle_message(
                icao(sysid), m.lat, m.lon, mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, m.alt, int(hdg * 100),
                int(math.hypot(m.vx, m.vy)), 0, b"OWN%d" % sysid, mavlink.ADSB_EMITTER_TYPE_LIGHT, 0, 0x1F, 0)
            queue.append((w.now + delay, sysid, adsb))
        while queue and queue[0][0] <= w.now:
            _, s, adsb = queue.pop(0)
            w.down[s].send(w.pack[s].pack(adsb), w.now)
        return False
    return tap


def config(run: str, sysids) -> ServiceConfig:
    extra = {"named": {"adsb_own": {icao(s): s for s in sysids}}, "ghost": {"adsb_own_m": -1.0}}.get(run, {})
    return ServiceConfig(connect=["sim"], download_missions=True, **extra)


def fly(planes: list[Autopilot], run: str, seconds: float, delay: float) -> dict:
    sysids = [p.sysid for p in planes]
    w = World(planes, config(run, sysids))
    if run != "none":
        w.lose = mirror_tap(delay)
    own = {tuple(sorted((s, icao(s)))) for s in sysids}
    state = {"own_alerts": 0, "closest": math.inf}

    def each_tick(w):
        state["own_alerts"] += sum(1 for a in w.gs.alerting.alerts if a.pair in own)
        for i, a in enumerate(planes):
            for b in planes[i + 1:]:
                state["closest"] = min(state["closest"], float(geo.distance(a.lat, a.lon, b.lat, b.lon)))
    w.run(seconds, each_tick=each_tick)
    return {"interventions": {s: w.vehicle(s).guided.interventions for s in sysids},
            "targets": {s: len(w.sent_to(s, "MISSION_ITEM_INT")) for s in sysids},
            "own_alerts": state["own_alerts"], "closest_m": round(state["closest"], 1),
            "merged": {f"{k:06X}": why for k, (_, why) in w.gs.ownship.merged.items()}}


def planes_of(path: Path) -> list[Autopilot]:
    c = course_mod.load(path)
    return [Autopilot(pid + 1, c.routes[pid].start, c.routes[pid].waypoints, 0.0, geod=geo.WGS84)
            for pid in c.plane_ids]


def measure(paths, seconds: float, delay: float) -> dict:
    return {p.name: {run: fly(planes_of(p), run, seconds, delay) for run in RUNS} for p in paths}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example: python -m tests.ownship_measure --seconds 50")
    ap.add_argument("courses", nargs="*", type=Path)
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--delay", type=float, default=0.3, help="how late each report comes back (s)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    paths = a.courses or sorted(AU2011.glob("final_4_*.course"))
    if not paths:
        ap.error(f"no courses given and none at {AU2011}")
    out = measure(paths, a.seconds, a.delay)
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"per aircraft over {a.seconds:g} s, own ADS-B mirrored {a.delay:g} s late: interventions, targets sent "
          "(alerts naming an aircraft and its own report; closest m)")
    print(f"{'course':<22}" + "".join(f"{r:>34}" for r in RUNS))
    for name, runs in out.items():
        cells = [f"{'/'.join(str(v) for v in r['interventions'].values())}, "
                 f"{'/'.join(str(v) for v in r['targets'].values())} ({r['own_alerts']}; {r['closest_m']})"
                 for r in runs.values()]
        print(f"{name:<22}" + "".join(f"{c:>34}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
