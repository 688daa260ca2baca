"""Turn figures from the recordings: time to turn 90 (and 180) degrees, turn radius, peak roll.

    .venv/bin/python tests/data/sitl/analyze.py [tests/data/sitl]

Per recording: the initial course is the mean course before the command (t < 0); the course
change is unwrapped from it, signed (+ right). ``t90``/``t180``: first time the change reaches
90/180 degrees in the direction of the first turn. Radius: ``r_fit`` is a least-squares circle
(Kasa) through the positions while the change is between 15 and 75 degrees (the steady part
of the first turn), ``advance``/``transfer`` the displacement along/across the initial course
from the command to the 90-degree point (both R for a circle entered at once), ``r_rate`` is ground speed / turn rate
at the fastest 1 s of that turn;
``r_bank`` = V^2 / (g tan(peak roll)) for comparison.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np


def load(path: Path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def local_xy(lat, lon, lat0, lon0):
    r = 6378137.0
    return (np.radians(lon - lon0) * r * math.cos(math.radians(lat0)), np.radians(lat - lat0) * r)


def circle_fit(x, y) -> float:
    a = np.c_[2 * x, 2 * y, np.ones_like(x)]
    b = x ** 2 + y ** 2
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return float(math.sqrt(c + cx ** 2 + cy ** 2))


def turn_figures(d: dict) -> dict:
    t, crs = d["t_s"], d["course_deg"]
    pre = t < 0
    c0 = math.degrees(math.atan2(np.sin(np.radians(crs[pre])).mean(), np.cos(np.radians(crs[pre])).mean()))
    change = np.degrees(np.unwrap(np.radians(crs - c0)))
    change -= np.round(change[pre].mean() / 360) * 360
    post = t >= 0
    first = change[post][np.argmax(np.abs(change[post]) > 10)]
    sign = 1 if first > 0 else -1
    s = sign * change
    out = {"initial_course": round(c0 % 360, 1), "direction": "right" if sign > 0 else "left"}
    for a in (90, 180):
        hit = np.nonzero(post & (s >= a))[0]
        out[f"t{a}"] = round(float(t[hit[0]]), 2) if len(hit) else None
    t10 = np.nonzero(post & (s >= 10))[0]
    out["t10"] = round(float(t[t10[0]]), 2) if len(t10) else None
    # the steady part of the first turn: before the change first leaves 15..75 going up
    end = np.nonzero(post & (s >= 75))[0]
    if len(end):
        seg = post & (s >= 15) & (np.arange(len(t)) < end[0])
        x, y = local_xy(d["lat"][seg], d["lon"][seg], d["lat"][0], d["lon"][0])
        out["r_fit_m"] = round(circle_fit(x, y), 1) if seg.sum() >= 5 else None
        # turn rate over 1 s windows (10 samples) in the first 90 degrees
        idx = np.nonzero(post & (np.arange(len(t)) <= end[0]))[0]
        rates = [(s[j + 10] - s[j]) / (t[j + 10] - t[j]) for j in idx if j + 10 < len(t)]
        w = max(rates)
        v = float(np.median(d["ground_speed_mps"][post][:int(10 * (out["t90"] or 10))]))
        out["max_rate_dps"] = round(float(w), 1)
        out["r_rate_m"] = round(v / math.radians(w), 1)
        out["v_mps"] = round(v, 2)
    if out["t90"] is not None:
        # advance (along the initial course) and transfer (across it, + toward the turn) from the
        # command to the moment the course is 90 deg off: both equal R for an instant circle
        k = np.nonzero(post & (s >= 90))[0][0]
        k0 = np.nonzero(post)[0][0]
        x, y = local_xy(d["lat"][[k0, k]], d["lon"][[k0, k]], d["lat"][k0], d["lon"][k0])
        ux, uy = math.sin(math.radians(c0)), math.cos(math.radians(c0))
        out["advance_m"] = round(float(x[1] * ux + y[1] * uy), 1)
        out["transfer_m"] = round(float(sign * (x[1] * uy - y[1] * ux)), 1)
    roll = d["roll_deg"][post & (t <= (out["t90"] or 10) + 1)]
    peak = float(roll[np.argmax(np.abs(roll))])
    out["peak_roll_deg"] = round(peak, 1)
    if "v_mps" in out:
        out["r_bank_m"] = round(out["v_mps"] ** 2 / (9.80665 * math.tan(math.radians(abs(peak)))), 1)
    alt = d["rel_alt_m"][post]
    out["alt_range_m"] = [round(float(alt.min()), 1), round(float(alt.max()), 1)]
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else Path(__file__).resolve().parent
    for p in sorted(root.glob("*.csv")):
        print(p.stem, turn_figures(load(p)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
