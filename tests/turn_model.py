"""The service's own model of an ArduPlane's turn against real ArduPlane SITL: each GUIDED
recording of tests/data/sitl/ (a target 15 s of flight away at 90 or 180 deg right of the
track) replayed through ``predict.toward_goals_turning`` with the parameters
``mav.performance.sized`` gives SITL's plane (its parameters as read back into the sidecar).

    python -m tests.turn_model [--gain-scale K]

The fake ArduPlane is held to these recordings (tests/test_calibration.py); this shows how far
the service's prediction, which the fence check and the coordinated rollouts fly, is from them:
the worst and mean distance from SITL's track over the first 20 s, and the largest excursion
across the original track (the swing a reversal near a fence must have room for). ``K`` scales
the model's L1 gain (``Performance.nav_gain``), for a fit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))            # tests/
from test_calibration import WINDOW_S, load, state_at_zero          # noqa: E402
from groundstation.avoid import geo                                  # noqa: E402
from groundstation.avoid.params import PAPER                         # noqa: E402
from groundstation.avoid.predict import toward_goals_turning         # noqa: E402
from groundstation.mav.performance import Performance, sized         # noqa: E402

NAMES = ("guided_90_22", "guided_180_22", "guided_90_12", "guided_180_12")
# the recordings' sidecars do not read RLL2SRV_RMAX back; SITL's Tools/autotest/models/plane.parm
# sets it to 90 deg/s (the bank's rate limit, AP_RollController::_get_rate_out)
PLANE_PARM_RLL2SRV_RMAX = 90.0


def compare(name: str, gain_scale: float = 1.0) -> dict:
    rec, side = load(name)
    lat0, lon0, course0, _, speed0 = state_at_zero(rec)
    read = side["params_read_back"]

    def value(n):
        return float(read[n]["value"]) if read.get(n) else None
    perf = Performance(cruise_mps=speed0, bank_limit_deg=value("ROLL_LIMIT_DEG"),
                       loiter_radius_m=value("WP_LOITER_RAD"), nav_period_s=value("NAVL1_PERIOD"),
                       nav_damping=value("NAVL1_DAMPING"), roll_tc_s=value("RLL2SRV_TCONST"),
                       roll_rate_max_dps=value("RLL2SRV_RMAX") or PLANE_PARM_RLL2SRV_RMAX)
    p = sized(PAPER, [perf])
    p = p.replace(nav_gain=p.nav_gain * gain_scale)
    frame = geo.LocalFrame(lat0, lon0)
    tx, ty = frame.to_local(np.array([side["target"]["lat"]]), np.array([side["target"]["lon"]]))
    keep = (rec["t_s"] >= 0.0) & (rec["t_s"] <= WINDOW_S)
    sx, sy = frame.to_local(rec["lat"][keep], rec["lon"][keep])
    times = rec["t_s"][keep]
    x, y, h, r = np.zeros(1), np.zeros(1), np.array([course0]), np.zeros(1)
    px, py, last = [], [], 0.0
    for t in times:
        if t > last:
            x, y, h, r = toward_goals_turning(x, y, h, r, np.array([speed0]), tx, ty, t - last, p)
        last = t
        px.append(float(x[0]))
        py.append(float(y[0]))
    dev = np.hypot(np.array(px) - sx, np.array(py) - sy)
    # across the original track: the component perpendicular to course0
    c = np.radians(course0)
    across = (lambda ex, ny: np.abs(np.asarray(ex) * np.cos(c) - np.asarray(ny) * np.sin(c)))
    k = int(np.argmax(dev))
    return {"name": name, "nav_gain": round(p.nav_gain, 3), "dtheta_max": round(p.dtheta_max, 1),
            "worst_m": round(float(dev[k]), 1), "worst_at_s": round(float(times[k]), 1),
            "mean_m": round(float(dev.mean()), 1),
            "swing_sitl_m": round(float(across(sx, sy).max()), 1), "swing_model_m": round(float(across(px, py).max()), 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.turn_model", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gain-scale", type=float, default=1.0, metavar="K", help="the L1 gain times K (default 1)")
    a = ap.parse_args(argv)
    for name in NAMES:
        r = compare(name, a.gain_scale)
        print(f"{r['name']}: nav_gain {r['nav_gain']}, cap {r['dtheta_max']} deg/s: worst {r['worst_m']} m "
              f"at {r['worst_at_s']} s, mean {r['mean_m']} m; swing across the track SITL {r['swing_sitl_m']} m, "
              f"model {r['swing_model_m']} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
