"""A landing through crossing traffic on real ArduPlane SITL, with and without the service at its
defaults: the landing aircraft is never commanded, and the others keep clear of it.

    python -m tests.sitl_landing [--no-service] [--seconds 120] [--json]

The course: tests/sitl_crossing.py's four crossing aircraft (sysids 1 to 4, homes 350 m from a
common centre at 0, 90, 180 and 270 deg, legs through the centre at 100 m, looped) and a fifth
(sysid 5), the lander, whose home is 350 m out at 45 deg. Its mission: NAV_TAKEOFF to 100 m,
DO_LAND_START, a waypoint over its home (A), an approach waypoint over the centre at 100 m,
NAV_LAND 500 m beyond it at 225 deg: from its takeoff on, it is in its landing sequence, as an
aircraft joining the circuit to land is. Every aircraft flies the same distance from A to the centre
at the same speed, so the lander crosses the centre, in its landing sequence and at the others'
height, as they do.

ArduPlane's own avoidance takes no action in a landing sequence (``Plane::avoid_adsb_handle``,
``AP_Mission::get_in_landing_sequence_flag``, set when DO_LAND_START starts); the service's
phase of flight (groundstation.mav.phase) reads it the same way, so the lander is an obstacle
with right of way: never commanded, avoided by the others.

Scored as tests/sitl_crossing.py scores (10 Hz truth on SERIAL0, the original rules once per
second, closest at 10 Hz), over ``seconds`` from the moment all are airborne, and besides: the
lander's own closest approach to any other aircraft (horizontal and 3-D) while it is airborne in
its landing, its conflicts, and the service's decisions about it (none may be an intervention).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/
import sitl                                                          # noqa: E402
import sitl_crossing as sx                                           # noqa: E402
from sitl_launch import service_log                                  # noqa: E402
from groundstation.shell import decision_log                         # noqa: E402
from groundstation.shell.processes import last_json                  # noqa: E402

M = sitl.M
LANDER_BEARING = 45.0
LAND_BEYOND_M = 500.0
CRUISE = 22.0
CROSSING = 4


def course(radius: float = sx.RADIUS, centre=sx.CENTRE, alt: float = sx.ALT):
    """(homes, item lists): the crossing four, then the lander's landing mission."""
    homes, legs = sx.course(CROSSING, radius, centre)
    missions = [sitl.mission_items(h, wps, alt, loop=True) for h, wps in zip(homes, legs)]
    a = sitl.offset(*centre, LANDER_BEARING, radius)
    home = sitl.Home(a[0], a[1], 584.0, LANDER_BEARING)
    land = sitl.offset(*centre, (LANDER_BEARING + 180.0) % 360.0, LAND_BEYOND_M)
    items = sitl.mission_items(home, [], alt, loop=False)
    items.append((len(items), M.MAV_FRAME_MISSION, M.MAV_CMD_DO_LAND_START, 0, 1, 0, 0, 0, 0, 0, 0, 0.0))
    items.append(sitl.waypoint(len(items), *a, alt))
    items.append(sitl.waypoint(len(items), *centre, alt))
    items.append(sitl.waypoint(len(items), *land, 0.0, M.MAV_CMD_NAV_LAND))
    return homes + [home], missions + [items]


def lander_report(truths, lander: int, t0: float, t1: float) -> dict:
    """The lander's separation from every other aircraft while it is airborne (above 2 m) in
    the window: closest horizontal and 3-D, conflicts (< 24 m horizontally, once a second)."""
    tr = truths[lander - 1]
    fine = np.arange(t0, t1 + 1e-9, 1.0 / sx.TRUTH_HZ)
    alt = sx._alt(tr, fine)
    air = alt > 2.0
    if not air.any():
        return {"airborne_s": 0.0}
    la, lo = sx._track(tr, fine)
    h, d3, who = [], [], []
    for other in truths:
        if other.sysid == lander:
            continue
        ola, olo = sx._track(other, fine)
        d = sx.geo.distance(la, lo, ola, olo)
        h.append(np.where(air, d, np.inf))
        d3.append(np.where(air, np.hypot(d, alt - sx._alt(other, fine)), np.inf))
        who.append(other.sysid)
    h, d3 = np.array(h), np.array(d3)
    kh, k3 = np.unravel_index(np.argmin(h), h.shape), np.unravel_index(np.argmin(d3), d3.shape)
    per_s = h[:, ::int(sx.TRUTH_HZ)]
    return {"airborne_s": round(float(air.sum()) / sx.TRUTH_HZ, 1),
            "closest_m": round(float(h[kh]), 1), "closest_to": who[kh[0]], "closest_at_s": round(float(fine[kh[1]] - t0), 1),
            "closest_3d_m": round(float(d3[k3]), 1), "closest_3d_to": who[k3[0]],
            "conflicts": int(np.count_nonzero(per_s < sx.D_CONFLICT)),
            "collisions": int(np.count_nonzero(per_s < sx.D_COLLISION))}


def run(seconds: float = 120.0, service: bool = True, service_args=(), keep: bool = False, progress=print) -> dict:
    homes, missions = course()
    n = len(homes)
    lander = n
    truths = [sx.Truth(i + 1) for i in range(n)]
    work = Path(tempfile.mkdtemp(prefix="sitl-landing-"))
    decisions_file = work / "decisions.jsonl"
    summary = svc_err = None
    wall0 = time.monotonic()
    unix = time.time() - time.monotonic()
    with sitl.Sitl(homes) as fleet:
        progress(f"[landing] {n} SITL instances {[ac.instance for ac in fleet]}, waiting for EKF")
        fleet.wait_all(sitl._ekf_ready, 120.0, "EKF using GPS")
        for ac, items in zip(fleet, missions):
            sx.prepare(ac, {**fleet.params, "AIRSPEED_CRUISE": CRUISE})
            ac.upload_mission(items)
            ac.set_mode(sitl.AUTO)
        for ac in fleet:
            ac.arm()
        end = time.monotonic() + 240.0
        while not all(sitl._at_altitude(ac, sx.ALT) for ac in fleet):
            if time.monotonic() > end:
                raise TimeoutError(f"not all at {sx.ALT} m in AUTO: "
                                   f"{[ac.sysid for ac in fleet if not sitl._at_altitude(ac, sx.ALT)]}")
            sx.record(fleet, truths, 0.05)
        t0 = time.monotonic()
        progress(f"[landing] all airborne after {t0 - wall0:.0f} s; scoring {seconds:g} s"
                 + (" under the service" if service else " with no service"))
        if service:
            ports = [ac.ports["tcp"][1] for ac in fleet]
            with sx.service_process(ports, seconds, work, ["--decisions", str(decisions_file), *service_args]) as proc:
                sx.record(fleet, truths, seconds + 60.0, until=lambda: proc.poll() is not None)
            summary = last_json((work / "service.out").read_text(errors="replace"))
            svc_err = (work / "service.err").read_text(errors="replace")
            sx.record(fleet, truths, max(t0 + seconds - time.monotonic(), 0) + sx.TAIL_S)
        else:
            sx.record(fleet, truths, seconds + sx.TAIL_S)
        t_end = time.monotonic()
    t1 = t0 + seconds
    lt = truths[lander - 1]
    result = {
        "seconds": seconds, "service": service, "lander": lander,
        "window": sx.score(truths, t0, t1),
        "crossing_only": sx.score(truths[:CROSSING], t0, t1),
        "lander_sep": lander_report(truths, lander, t0, t1),
        "lander_modes": [[round(w - t0, 1), m] for w, m in lt.modes],
        "lander_current": [[round(w - t0, 1), s] for w, s in lt.current],
        "lander_landed_disarmed": lt.armed is False,
        "modes_at_exit": [tr.mode for tr in truths],
        "tail_s": round(t_end - t1, 1),
        "wall_s": round(time.monotonic() - wall0, 1),
    }
    if service:
        recs = decision_log.read(decisions_file) if decisions_file.exists() else []
        mine = [r for r in recs if r["aircraft"] == lander]
        result["lander_decisions"] = {k: sum(1 for r in mine if r["kind"] == k) for k in sorted({r["kind"] for r in mine})}
        result["lander_commanded"] = sum(1 for r in mine if r["kind"] in ("intervention", "target-change"))
        result["interventions"] = {s: sum(1 for r in recs if r["aircraft"] == s and r["kind"] == "intervention")
                                   for s in range(1, n + 1)}
        log = service_log(svc_err or "", t0, unix)
        result["lander_phases"] = [p for p in log["phase_changes_list"] if p["aircraft"] == f"sysid {lander}"]
        result["service_numbers"] = sx.service_numbers(summary)
        result["warnings_first"] = log["warnings_first"]
    if keep:
        (work / "truth.json").write_text(json.dumps([tr.__dict__ for tr in truths], default=str))
        result["workdir"] = str(work)
    else:
        shutil.rmtree(work, ignore_errors=True)
    return result


def table(r: dict) -> str:
    w, ls = r["window"], r["lander_sep"]
    lines = [f"{'service' if r['service'] else 'no service'}: {r['seconds']:g} s scored",
             f"  all five: conflicts {w['conflicts']}, collisions {w['collisions']}, closest {w['closest_m']} m "
             f"(pair {w['closest_pair']}); 3-D closest {w['closest_3d_m']} m",
             f"  the lander (sysid {r['lander']}), airborne {ls.get('airborne_s')} s of the window: closest "
             f"{ls.get('closest_m')} m to sysid {ls.get('closest_to')} at {ls.get('closest_at_s')} s, 3-D "
             f"{ls.get('closest_3d_m')} m; conflicts {ls.get('conflicts')}, collisions {ls.get('collisions')}",
             f"  lander modes {r['lander_modes']}, items {r['lander_current']}, landed and disarmed: "
             f"{r['lander_landed_disarmed']}"]
    if r["service"]:
        lines.append(f"  lander commanded {r['lander_commanded']} times (decisions {r['lander_decisions']}, "
                     f"phases {[(p['at_s'], p['phase']) for p in r['lander_phases']]}); interventions {r['interventions']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="examples:\n  python -m tests.sitl_landing\n  python -m tests.sitl_landing --no-service")
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--no-service", action="store_true")
    ap.add_argument("--service-arg", action="append", default=[])
    ap.add_argument("--keep", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    return sitl.run_and_report(lambda progress: run(a.seconds, not a.no_service, a.service_arg, a.keep, progress),
                               table, a.json)


if __name__ == "__main__":
    raise SystemExit(main())
