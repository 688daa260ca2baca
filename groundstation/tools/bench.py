"""``groundstation bench``: the APF step's cost against the per-pair reference, measured here.

Fleets of N aircraft at two densities: the paper's stressful 8 aircraft per 500 m square, and
an average spacing of 1000 m. Each figure is the median of repeated steps; the reference
(``groundstation.avoid.reference``, O(n^2) Python) is timed in the same run for N up to 1024, and
the ratio is reference / vectorised. The scaling exponent is the slope of log(step time)
against log(N).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from groundstation.avoid import policy, reference
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import PAPER

DENSITIES = {"8per500m": lambda n: 500.0 * math.sqrt(n / 8.0), "1000m": lambda n: 1000.0 * math.sqrt(n)}


def fleet_of(n: int, side: float, seed: int = 0) -> Fleet:
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, side, n), rng.uniform(0, side, n)
    r, a = rng.uniform(5, 500, n), rng.uniform(0, 2 * np.pi, n)
    return Fleet.make(x, y, rng.uniform(0, 360, n), x + r * np.sin(a), y + r * np.cos(a))


def median_time(fn, repeats: int, budget_s: float) -> tuple[float, int]:
    times = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget_s and len(times) >= 3:
            break
    return float(np.median(times)) * 1000.0, len(times)


def run(sizes=(32, 128, 1024, 10000), reference_max: int = 1024, repeats: int = 15, as_json: bool = False,
        out=print, modes=("paper",)) -> list[dict]:
    """Each mode's step at each size and density, timed in the same run. The O(n^2) reference
    is timed beside the paper mode only (it is the paper's field); with several modes each
    row also gives its time as a ratio to the first mode's."""
    rows = []
    for density, side_of in DENSITIES.items():
        for n in sizes:
            f = fleet_of(n, side_of(n), seed=n)
            state = APFState.empty(n)
            first_ms = None
            for mode in modes:
                step_ms, reps = median_time(lambda: policy.step(f, state, PAPER, mode), repeats, 10.0)
                first_ms = step_ms if first_ms is None else first_ms
                ref_ms = None
                if mode == "paper" and n <= reference_max:
                    ref_ms, _ = median_time(lambda: reference.step(f, state, PAPER, "paper"), max(3, repeats // 5), 20.0)
                d = policy.step(f, state, PAPER, mode)
                pairs = int(d.n_emitters.sum())
                row = {"n": n, "density": density, "mode": mode, "step_ms": round(step_ms, 4),
                       "reference_ms": None if ref_ms is None else round(ref_ms, 3),
                       "ratio": None if ref_ms is None else round(ref_ms / step_ms, 1),
                       "vs_first_mode": round(step_ms / first_ms, 2),
                       "acting_pairs": pairs, "repeats": reps}
                extra = ""
                if d.cluster is not None:
                    row["clusters"] = int(len(np.unique(d.cluster[d.cluster >= 0])))
                    row["in_clusters"] = int(np.count_nonzero(d.cluster >= 0))
                    row["degraded"] = int(np.count_nonzero(d.degraded))
                    extra = f", {row['clusters']} clusters of {row['in_clusters']} aircraft, {row['degraded']} degraded to tuned"
                rows.append(row)
                if as_json:
                    out(json.dumps(row))
                else:
                    ref = "-" if ref_ms is None else f"{ref_ms:10.2f}"
                    ratio = "-" if ref_ms is None else f"{ref_ms / step_ms:8.1f}x"
                    rel = f"  {step_ms / first_ms:6.2f}x {modes[0]}" if len(modes) > 1 else ""
                    out(f"{density:>9} N={n:>6} {mode:>11}  step {step_ms:9.3f} ms{rel}  reference {ref:>10} ms  "
                        f"{ratio:>9}  ({pairs} acting pairs{extra}, median of {reps})")
        for mode in modes:
            sub = [r for r in rows if r["density"] == density and r["mode"] == mode]
            if len(sub) < 2:
                continue
            slope = float(np.polyfit(np.log([r["n"] for r in sub]), np.log([r["step_ms"] for r in sub]), 1)[0])
            fit = {"density": density, "mode": mode, "scaling_exponent": round(slope, 3)}
            out(json.dumps(fit) if as_json else f"{density:>9} {mode} scaling exponent over N: {slope:.2f}")
    return rows
