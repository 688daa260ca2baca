"""Benchmark (a script, not a test): in-process runs per hour through Dask with 1 and 2 workers,
measured in one invocation, and what that predicts for 10 and 100 workers.

    .venv/bin/python tests/bench/bench_dask_scaling.py [--courses DIR] [--modes none,paper,tuned]
                                                       [--noop 400]

For each N in (1, 2) a LocalCluster of N single-threaded worker processes flies the whole
matrix (every course of --courses under every mode) through ``experiment.run_matrix`` into a
fresh results folder, as ``simlink experiment --dask local:N`` does; the wall time counts from
the first submit to the last row kept (the cluster's start-up is printed apart). Then --noop
runs that do nothing go through the same path (submit, worker, result, runs.jsonl) on the
2-worker cluster: their rate is the per-run cost of Dask and the client together.

The prediction for N workers takes the 1-worker run's per-run times (each run's own seconds on
its worker) and the no-op cost, and assumes: every worker a core of its own as fast as one of
this machine's (no other load), runs started in submit order (longest first) on the first free
worker, and the client and scheduler handling one run per no-op cost, one at a time. For one
matrix that is its makespan (the tail of the longest runs); for a long sweep the steady rate,
N / (mean run time) capped by 1 / no-op cost; and the same on machines like this one, two
workers each, each worker as fast as the 2-worker run's (ratio / 2).
"""

from __future__ import annotations

import argparse
import heapq
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from groundstation.avoid.params import PAPER  # noqa: E402
from simlink.experiments import cluster, experiment  # noqa: E402
from simlink.experiments.runs import Run, RunLog, carry_out  # noqa: E402


@dataclass
class Nothing:
    i: int


def nothing(i: int) -> Nothing:
    return Nothing(i)


def makespan(durations: list[float], workers: int, per_run: float) -> float:
    """Runs in the given order onto the first free of ``workers``; the client and scheduler
    hand out one run per ``per_run`` seconds."""
    free = [0.0] * workers
    heapq.heapify(free)
    clock, end = 0.0, 0.0
    for d in durations:
        clock += per_run
        start = max(heapq.heappop(free), clock)
        heapq.heappush(free, start + d)
        end = max(end, start + d)
    return end


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--courses", type=Path, default=REPO / "missions" / "matrix")
    ap.add_argument("--modes", default="none,paper,tuned")
    ap.add_argument("--noop", type=int, default=400, help="no-op runs for the per-run cost (default 400)")
    args = ap.parse_args(argv)
    paths = experiment.course_files(args.courses)
    modes = args.modes.split(",")
    n_runs = len(paths) * len(modes)
    rate, times = {}, {}
    tmp = Path(tempfile.mkdtemp(prefix="dask-scaling-"))
    for n in (1, 2):
        t0 = time.monotonic()
        with cluster.connect(f"local:{n}", quiet=True) as pool:
            up = time.monotonic() - t0
            t1 = time.monotonic()
            rows = experiment.run_matrix(paths, modes, PAPER, progress=False, where=pool, out=tmp / f"w{n}")
            wall = time.monotonic() - t1
            assert len(rows) == n_runs
            times[n] = {r.key: s for r, _, s, _ in pool.timings}
            rate[n] = n_runs / wall * 3600
            busy = sum(times[n].values())
            print(f"{n} worker(s): {n_runs} runs in {wall:.1f} s = {rate[n]:.0f} runs/hour "
                  f"(cluster up in {up:.1f} s; run time summed over workers {busy:.1f} s, "
                  f"{busy / wall / n:.0%} of {n} worker(s) busy)", flush=True)
            if n == 2:
                runs = [Run((i,), tmp / "noop", nothing, (i,), label=f"noop {i}") for i in range(args.noop)]
                log = RunLog(tmp / "noop", lambda d: Nothing(**d), lambda r: (r.i,), {"noop": True})
                t2 = time.monotonic()
                carry_out(runs, {tmp / "noop": log}, pool, progress=False)
                noop = (time.monotonic() - t2) / args.noop
                print(f"no-op runs through the same path: {args.noop} in {noop * args.noop:.2f} s = "
                      f"{noop * 1e3:.2f} ms per run", flush=True)
    print(f"ratio, 2 workers / 1: {rate[2] / rate[1]:.2f}")
    one = times[1]
    order = sorted(one.values(), reverse=True)       # longest first, as the runs are submitted
    mean = sum(order) / len(order)
    print(f"prediction (1-worker run times: mean {mean:.2f} s, longest {order[0]:.2f} s, total {sum(order):.1f} s):")
    eff = rate[2] / rate[1] / 2
    for n in (1, 2, 10, 100):
        span = makespan(order, n, noop)
        steady = min(n / mean, 1 / noop) * 3600
        shared = min(n * eff / mean, 1 / noop) * 3600
        print(f"  {n:>3} workers: this matrix in {span:.1f} s = {n_runs / span * 3600:.0f} runs/hour; "
              f"a long sweep {steady:.0f} runs/hour ({steady / (3600 / mean):.1f} x one worker), "
              f"{shared:.0f} runs/hour ({shared / (3600 / mean):.1f} x) on machines like this one "
              f"(two workers each at the measured {eff:.0%} per worker)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
