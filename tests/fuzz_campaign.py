"""The long fuzz campaign (issue 14, part 3): 10^6 random inputs per target by default.

Not collected by pytest (the name does not match test_*.py): run it by hand,

    .venv/bin/python tests/fuzz_campaign.py                 # 10^6 per target (hours)
    .venv/bin/python tests/fuzz_campaign.py --n 20000       # a smaller campaign
    .venv/bin/python tests/fuzz_campaign.py --n 1000 --target station --target tlog

The targets and their properties are tests/fuzz_targets.py's, the ones the Hypothesis suites
check; the inputs here come from seeded ``random.Random`` generators (Hypothesis draws are too
slow for millions). Every input runs under a per-input time limit (SIGALRM): one that runs
over it is a hang. Per target it prints inputs tried, crashes (an exception or a broken
property) and hangs, and each distinct failure once, with the input that showed it. Exit
status 1 if anything failed.
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import signal
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import fuzz_targets  # noqa: E402


class Hang(BaseException):
    """Raised by the alarm: BaseException, so no ``except Exception`` in the code under test
    can swallow it."""


def _alarm(_sig, _frame):
    raise Hang()


def run_target(name: str, n: int, seed: int, limit: float, progress: bool) -> dict:
    gen, check = fuzz_targets.TARGETS[name]
    rng = random.Random(f"{seed}:{name}")
    failures: collections.Counter = collections.Counter()
    first: dict = {}
    hangs = crashes = 0
    t0 = time.monotonic()
    for i in range(n):
        x = gen(rng)
        signal.setitimer(signal.ITIMER_REAL, limit)
        try:
            check(x)
        except Hang:
            hangs += 1
            failures[("hang", f"over {limit} s")] += 1
            first.setdefault(("hang", f"over {limit} s"), x)
        except Exception as exc:        # a crash, or a property that did not hold
            crashes += 1
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            key = (type(exc).__name__, f"{str(exc)[:120]} at {os.path.basename(tb.filename)}:{tb.lineno}")
            failures[key] += 1
            first.setdefault(key, x)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        if progress and (i + 1) % max(1, n // 10) == 0:
            print(f"  {name}: {i + 1}/{n} ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    return {"target": name, "inputs": n, "crashes": crashes, "hangs": hangs,
            "seconds": time.monotonic() - t0, "failures": failures, "first": first}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000, help="inputs per target (default 10^6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=2.0, help="seconds per input before it is a hang")
    ap.add_argument("--target", action="append", choices=sorted(fuzz_targets.TARGETS),
                    help="only this target (repeatable); default every one")
    ap.add_argument("--progress", action="store_true")
    a = ap.parse_args(argv)
    signal.signal(signal.SIGALRM, _alarm)
    results = [run_target(t, a.n, a.seed, a.time_limit, a.progress) for t in (a.target or list(fuzz_targets.TARGETS))]
    print(f"{'target':<20} {'inputs':>9} {'crashes':>8} {'hangs':>6} {'seconds':>8}")
    for r in results:
        print(f"{r['target']:<20} {r['inputs']:>9} {r['crashes']:>8} {r['hangs']:>6} {r['seconds']:>8.1f}")
    for r in results:
        for key, count in r["failures"].most_common():
            print(f"\n{r['target']}: {count} x {key[0]}: {key[1]}\n  first input: {r['first'][key]!r}"[:2000])
    return 1 if any(r["crashes"] or r["hangs"] for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
