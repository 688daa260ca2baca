"""Fit the fake's takeoff (simlink.fake.takeoff.TakeoffFit) to the SITL recording takeoff_22.

    .venv/bin/python tests/data/sitl/fit_takeoff.py

Least squares (Nelder-Mead) over the recording's first 20 s of the along-track distance and the
altitude, of the takeoff model alone (TakeoffRun, flown straight on the runway heading; after
completion the settling speed and the dying climb, without the fake's TECS, which the
calibration test adds). Prints the constants to put in TakeoffFit.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from simlink.fake.takeoff import TakeoffFit, TakeoffRun

DATA = Path(__file__).resolve().parent
FIELDS = ("speed", "tau", "rotate_speed", "climb_deg", "rotate_tau", "settle_hold_s", "settle_tau", "overshoot_tau")


def main() -> None:
    rows = list(csv.DictReader(open(DATA / "takeoff_22.csv")))
    t = np.array([float(r["t_s"]) for r in rows])
    lat, lon = np.array([float(r["lat"]) for r in rows]), np.array([float(r["lon"]) for r in rows])
    alt = np.array([float(r["rel_alt_m"]) for r in rows])
    along = np.hypot((lat - lat[0]) * 111320.0, (lon - lon[0]) * 111320.0 * math.cos(math.radians(lat[0])))
    cruise = float(np.mean(np.array([float(r["ground_speed_mps"]) for r in rows])[(t >= 25) & (t <= 40)]))
    window = (t >= 0.0) & (t <= 20.0)
    dt = 0.05

    def fly(x):
        run = TakeoffRun(TakeoffFit(**dict(zip(FIELDS, x))), 100.0, cruise)
        ts = np.arange(0.0, 20.0 + dt, dt)
        s = a = 0.0
        out_s, out_a = [], []
        for _ in ts:
            v, vz = run.step(dt, a)
            s, a = s + v * dt, max(a + vz * dt, 0.0)
            out_s.append(s)
            out_a.append(a)
        return np.interp(t[window], ts + dt, out_s), np.interp(t[window], ts + dt, out_a)

    def cost(x):
        if min(x) <= 0:
            return 1e12
        s, a = fly(x)
        return float(np.sum((s - along[window]) ** 2 + (a - alt[window]) ** 2))

    x0 = [getattr(TakeoffFit(), f) for f in FIELDS]
    r = minimize(cost, x0, method="Nelder-Mead", options=dict(maxiter=4000, xatol=1e-3, fatol=1e-3))
    s, a = fly(r.x)
    print("cost", round(r.fun, 1), "worst along-track", round(float(np.max(np.abs(s - along[window]))), 1),
          "m, worst altitude", round(float(np.max(np.abs(a - alt[window]))), 1), "m")
    for f, v in zip(FIELDS, r.x):
        print(f"{f} = {v:.3g}")


if __name__ == "__main__":
    main()
