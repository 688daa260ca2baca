"""The converging launch of tests/sitl_launch.py in the fake world: the same course, homes,
missions and fence, flown by fake ArduPlanes (the ``sitl`` preset, with its takeoff calibrated
against SITL: simlink.fake.takeoff) under the service's core, in simulated time.

    python -m tests.launch_fake --planes 12 [--no-service] [--avoidance coordinated] [--json]
        [--course FILE] [--latency-ms MS]

What SITL takes minutes of real time for runs here in seconds, so an avoidance change can be
tried on the launch before it is flown on SITL. The fakes fly no wind and the link is perfect
(no delay, no loss; the core's decisions take no simulated time); where SITL and the fakes
differ, SITL is the truth.

The run: every aircraft on its runway (home = the course's start, facing the field's centre),
disarmed, its mission (home, NAV_TAKEOFF 300 m toward the centre at 100 m, param1 15 deg, its
course waypoints at 100 m, DO_JUMP) and fence (sitl_launch.layout, FENCE_TYPE 4, FENCE_ACTION 1)
loaded; the core given 15 s to read them; all armed at once; the fence enabled on every aircraft
once all are above 60 m (as sitl_launch does with DO_FENCE_ENABLE); then ``--seconds`` scored by
the original rules (per whole second, < 24 m a conflict, < 12 m a collision; the closest at the
decision rate).

Reported: the window's and the takeoffs' (arming to the fence's enable) conflicts and
collisions, the closest approach; per aircraft when its takeoff completed (its mission left the
takeoff item), the commands sent to it before that, the lowest target altitude, its fence
breaches and the mode it breached in.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/
from sitl_launch import COURSE, ENABLE_ALT, fence_items, layout      # noqa: E402
from test_station import World                                       # noqa: E402
from groundstation.avoid import geo                                  # noqa: E402
from groundstation.shell.service import ServiceConfig                # noqa: E402
from simlink.fake.autopilot import Autopilot, Mode                   # noqa: E402
from simlink.fake.mission_server import Item                         # noqa: E402
from simlink.world.impair import Impairment                          # noqa: E402

READ_S = 15.0
CLIMB_S = 20.0
COMMANDS = ("MISSION_ITEM_INT", "COMMAND_LONG", "COMMAND_INT", "MISSION_SET_CURRENT", "SET_POSITION_TARGET_GLOBAL_INT")


def fleet(planes: int, margin: float, course: Path = COURSE) -> list[Autopilot]:
    """The fake aircraft of the launch, on their runways, disarmed, mission and fence loaded."""
    _, homes, missions, fence, _, _ = layout(course, planes, margin)
    zone = [Item(*t) for t in fence_items(fence)]
    out = []
    for k, (home, items) in enumerate(zip(homes, missions)):
        ap = Autopilot(k + 1, (home.lat, home.lon, 0.0), [], 0.0, heading=home.heading, airframe="arduplane",
                       preset="sitl", armed=False, home_amsl=home.alt_amsl)
        ap.mission.load([Item(*t) for t in items])
        ap.set_mode(Mode.AUTO, 0.0)
        ap.fence.server.items = list(zone)
        ap.params.update({"FENCE_TYPE": 4.0, "FENCE_ACTION": 1.0, "FENCE_ENABLE": 0.0})
        out.append(ap)
    return out


def is_command(msg) -> bool:
    """What commands an aircraft (a stream rate or a parameter asked is not)."""
    if msg.get_type() not in COMMANDS:
        return False
    return not (msg.get_type() == "COMMAND_LONG" and msg.command in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                                     mavlink.MAV_CMD_REQUEST_MESSAGE))


def run(planes: int = 12, seconds: float = 150.0, service: bool = True, avoidance: str = "tuned",
        margin: float = 40.0, course: Path = COURSE, latency_ms: float = 0.0, late: bool = False) -> dict:
    aps = fleet(planes, margin, course)
    cfg = ServiceConfig(connect=["sim"], download_missions=True, avoidance=avoidance if service else "none")
    w = World(aps, cfg, impairment=Impairment(latency_ms=latency_ms))
    w.late_every_other = late
    w.run(READ_S)
    for ap in aps:
        ap.armed = True
    t_arm = w.now
    samples, modes = [], {ap.sysid: [] for ap in aps}
    done: dict[int, float] = {}
    state = {"enable": None}

    def tick(w):
        samples.append((w.now, np.array([a.lat for a in aps]), np.array([a.lon for a in aps])))
        for a in aps:
            if not modes[a.sysid] or modes[a.sysid][-1][1] != a.mode.name:
                modes[a.sysid].append((round(w.now - t_arm, 2), a.mode.name))
            if a.sysid not in done and a.current_seq is not None and a.current_seq > 1:
                done[a.sysid] = w.now
        if state["enable"] is None and all(a.alt_rel > ENABLE_ALT for a in aps):
            for a in aps:
                a.fence.do_fence_enable(1.0)
            state["enable"] = w.now
    w.run(CLIMB_S + seconds, each_tick=tick)
    te = state["enable"]
    ii, jj = np.triu_indices(len(aps), 1)
    counts = {"window": [0, 0], "takeoffs": [0, 0]}
    collided_at = []                   # (s from the fence enable, pairs) of each collision second
    closest = np.inf
    for t, lat, lon in samples:
        d = geo.distance(lat[ii], lon[ii], lat[jj], lon[jj])
        part = "window" if te is not None and te <= t <= te + seconds else ("takeoffs" if te is None or t < te else None)
        if part == "window":
            closest = min(closest, float(d.min()))
        if part and abs(t - round(t)) < 1e-6:
            counts[part][0] += int((d < 24.0).sum())
            counts[part][1] += int((d < 12.0).sum())
            if part == "window" and (d < 12.0).any():
                collided_at.append((round(t - te, 1), int((d < 12.0).sum())))
    aircraft = []
    for a in aps:
        sent = [(t, m) for t, s, m in w.sent if s == a.sysid and is_command(m)]
        t_done = done.get(a.sysid)
        early = [round(t - t_arm, 2) for t, _ in sent if t_done is None or t < t_done]
        targets = [m.z for _, m in sent if m.get_type() == "MISSION_ITEM_INT" and m.current == 2]
        seq = modes[a.sysid]
        breached_in = [seq[k - 1][1] for k in range(1, len(seq)) if seq[k][1] == "RTL"]
        aircraft.append({"sysid": a.sysid, "takeoff_complete_s": None if t_done is None else round(t_done - t_arm, 2),
                         "commands_before_takeoff_complete": early, "lowest_target_alt_m": min(targets, default=None),
                         "fence_breaches": a.fence.breaches, "breached_in": breached_in, "modes": seq})
    return {"planes": planes, "seconds": seconds, "service": service, "avoidance": avoidance if service else None,
            "fence_enabled_after_arming_s": None if te is None else round(te - t_arm, 2),
            "window": {"conflicts": counts["window"][0], "collisions": counts["window"][1],
                       "closest_m": round(closest, 1), "collision_seconds": collided_at},
            "takeoffs": {"conflicts": counts["takeoffs"][0], "collisions": counts["takeoffs"][1]},
            "interventions": w.gs.interventions, "aircraft": aircraft}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.launch_fake", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planes", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=150.0, help="scored window from the fence enable (default 150)")
    ap.add_argument("--service", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--avoidance", default="tuned", choices=["none", "paper", "tuned", "coordinated"])
    ap.add_argument("--fence-margin", type=float, default=40.0, metavar="M")
    ap.add_argument("--course", type=Path, default=COURSE, help=f"course file (default {COURSE})")
    ap.add_argument("--latency-ms", type=float, default=0.0, metavar="MS",
                    help="one-way link delay, each way (default 0: a perfect link)")
    ap.add_argument("--late", action="store_true", help="every other decision a step (50 ms) late, as a loaded service's")
    ap.add_argument("--json", action="store_true", help="the whole result as JSON")
    a = ap.parse_args(argv)
    r = run(a.planes, a.seconds, a.service, a.avoidance, a.fence_margin, a.course, latency_ms=a.latency_ms, late=a.late)
    if a.json:
        print(json.dumps(r))
        return 0
    who = f"service: {r['avoidance']}" if r["service"] else "no service"
    print(f"{r['planes']} fake aircraft, {r['seconds']:g} s from the fence enable "
          f"({r['fence_enabled_after_arming_s']} s after arming), {who}")
    print(f"window: {r['window']['conflicts']} conflicts, {r['window']['collisions']} collisions, "
          f"closest {r['window']['closest_m']} m; takeoffs: {r['takeoffs']['conflicts']} / {r['takeoffs']['collisions']}")
    print(f"collisions at (s from the fence enable, pairs): {r['window']['collision_seconds']}")
    print(f"fence breaches: {[(x['sysid'], x['breached_in']) for x in r['aircraft'] if x['fence_breaches']]}; "
          f"commanded before takeoff complete: {[x['sysid'] for x in r['aircraft'] if x['commands_before_takeoff_complete']]}; "
          f"interventions {r['interventions']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
