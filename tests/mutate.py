"""Mutation testing of the service's core modules with cosmic-ray, within a time budget.

    ./run mutate [--budget SECONDS] [--sample N] [MODULE ...]      (MODULE: apf predict separation ...)

Each module is mutated in a scratch copy of the checkout (cosmic-ray rewrites the file on disk
for every mutant, so the working tree is never touched, even when the budget cuts a run short)
and judged by its own unit tests only. The budget is shared out: each module gets what is left
divided by the modules still to run, so a small module that finishes early leaves its time to
the next. A mutant counts as killed when its tests fail or time out (cosmic-ray's rule); the
score is killed / (killed + survived) over the mutants that ran. Surviving mutants are printed
with their diff: each one is a change to the code that no test noticed.

A whole module is hundreds to thousands of mutants at a few seconds each (about 13,000 over the
core), so `--sample N` runs N of each module's mutants drawn at random (seeded by `--seed` and the
module's name, so a run can be repeated). A random sample's score estimates the whole module's,
and its 95 % interval (Wilson's) is printed beside it; the first N in cosmic-ray's order would
score only the top of the file.

Not part of CI (./run test never runs it): it takes minutes per module, and its answer is a
list for a person to read, not a pass or fail.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COSMIC_RAY = str(Path(sys.executable).parent / "cosmic-ray")     # installed by the mutate extra

# module -> (its path under groundstation/, the layer folder it lives in; the unit tests that cover it)
MODULES = {
    # avoid/: the pure arrays
    "apf": ("avoid/apf", ["tests/test_apf.py", "tests/test_apf_reference.py", "tests/test_tuned.py",
                          "tests/test_three_d.py", "tests/test_envelope.py"]),
    "predict": ("avoid/predict", ["tests/test_predict.py"]),
    "separation": ("avoid/separation", ["tests/test_separation.py"]),
    "plan": ("avoid/plan", ["tests/test_plan.py", "tests/test_envelope.py", "tests/test_three_d.py"]),
    "envelope": ("avoid/envelope", ["tests/test_envelope.py"]),
    "alerts": ("avoid/alerts", ["tests/test_alerts.py"]),
    # mav/: the protocol machines
    "mission": ("mav/mission", ["tests/test_mission.py"]),
    "tracks": ("mav/tracks", ["tests/test_tracks.py"]),
    "commands": ("mav/commands", ["tests/test_commands.py"]),
    "handover": ("mav/handover", ["tests/test_handover.py"]),
    "channel": ("mav/channel", ["tests/test_handover.py"]),
    "peers": ("mav/peers", ["tests/test_peers.py", "tests/test_handover.py"]),
    "phase": ("mav/phase", ["tests/test_phase.py"]),
    "fence": ("mav/fence", ["tests/test_envelope.py", "tests/test_fake_fence.py"]),
    "signing": ("mav/signing", ["tests/test_signing.py", "tests/test_routing.py"]),
    "rtt": ("mav/rtt", ["tests/test_handover.py"]),
    # core/: the sans-IO station (its tests drive the whole station, so they are the slow ones)
    "routing": ("core/routing", ["tests/test_routing.py"]),
    "picture": ("core/picture", ["tests/test_tracks.py", "tests/test_three_d.py"]),
    "vehicle": ("core/vehicle", ["tests/test_phase.py", "tests/test_three_d.py", "tests/test_station.py"]),
    "acting": ("core/acting", ["tests/test_phase.py", "tests/test_envelope.py", "tests/test_station.py"]),
    "roles": ("core/roles", ["tests/test_station.py"]),
    "decisions": ("core/decisions", ["tests/test_station.py"]),
    "station": ("core/station", ["tests/test_routing.py", "tests/test_station.py"]),
}
# The mutants a read of the code found no test noticed, each as (what it breaks, the file, the
# text it replaces, the replacement, the tests that must catch it). `./run mutate --listed`
# applies each one to a scratch copy and runs its tests: every one must be killed. A text that
# is no longer in its file (once, exactly) is reported, so the table cannot go stale silently.
LISTED = [
    ("a pilot's mode change leaves our retries due (the service fights the pilot)",
     "groundstation/mav/handover.py",
     "    def _overridden(self, before: State, now: float, previous: int | None = None) -> list:\n"
     "        for kind in list(self.channel.pending):\n            self.channel.cancel(kind)\n",
     "    def _overridden(self, before: State, now: float, previous: int | None = None) -> list:\n",
     ["tests/test_handover.py::test_a_pilots_mode_change_cancels_every_retry_still_due"]),
    ("the hand-back check ignores the bearings the others are being steered on",
     "groundstation/avoid/plan.py",
     "coordinated.mission_separation(pic.fleet, bearing, repelled & controlled, pic.p,",
     "coordinated.mission_separation(pic.fleet, bearing, np.zeros_like(repelled), pic.p,",
     ["tests/test_plan.py::test_the_hand_back_test_takes_the_others_on_the_bearings_they_are_being_steered_on"]),
    ("a frame signed with another key, or replayed, is admitted",
     "groundstation/core/routing.py",
     "        if verdict is Verdict.BAD:\n",
     "        if False:\n",
     ["tests/test_routing.py::test_a_frame_signed_with_our_key_is_admitted_as_signed_one_with_another_key_never",
      "tests/test_routing.py::test_a_replayed_frame_is_rejected_and_moves_nothing"]),
    ("an unsigned frame in a signing aircraft's name is admitted",
     "groundstation/core/routing.py",
     "        if known is not None and known.signed:\n",
     "        if False:\n",
     ["tests/test_routing.py::test_an_unsigned_frame_in_the_name_of_a_signing_aircraft_is_someone_elses"]),
    ("a pair climbing and descending through each other is judged vertically clear",
     "groundstation/avoid/apf.py",
     "    crosses = np.sign(dz) != np.sign(end)\n",
     "    crosses = np.zeros(len(dz), bool)\n",
     ["tests/test_three_d.py::test_a_pair_climbing_and_descending_through_each_other_is_a_threat"]),
    ("a stale track is no longer widened in the picture",
     "groundstation/core/picture.py",
     "    pad = np.array([q[6] for q in pred])\n",
     "    pad = np.zeros(len(pred))\n",
     ["tests/test_tracks.py::test_a_stale_tracks_uncertainty_widens_what_it_is_avoided_by"]),
    ("a stale track's pad is ignored by the field",
     "groundstation/avoid/apf.py",
     "    d_safe = p.cpa_d_safe + fleet.pad[emit]\n",
     "    d_safe = p.cpa_d_safe\n",
     ["tests/test_tracks.py::test_a_stale_tracks_uncertainty_widens_what_it_is_avoided_by"]),
    ("targets mirrored behind the aircraft (same side, aft instead of ahead)",
     "groundstation/avoid/plan.py",
     "            tlat, tlon = geo.destination(pic.lat[k], pic.lon[k], b, dist[k])\n",
     "            tlat, tlon = geo.destination(pic.lat[k], pic.lon[k], 2.0 * float(pic.fleet.heading[k]) + 180.0 - b,"
     " dist[k])\n",
     ["tests/test_station.py::test_head_on_each_aircraft_is_steered_off_to_its_right_and_forward_and_they_pass",
      "tests/test_station.py::test_adsb_traffic_is_avoided_and_never_commanded"]),
]
COPY = ["groundstation", "simlink", "tests", "missions", "pyproject.toml"]


def scratch_copy(dest: Path) -> None:
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache"))
        else:
            shutil.copy2(src, dest / name)


def keep_sample(db: Path, name: str, n: int, seed: int) -> int:
    """Cut the session in `db` down to n of its mutants drawn at random; returns how many it had."""
    con = sqlite3.connect(db)
    try:
        # in the mutants' own order (cosmic-ray's job ids are random), so a seed draws the same
        # mutants of an unchanged module every time
        jobs = [r[0] for r in con.execute(
            "SELECT job_id FROM mutation_specs ORDER BY module_path, start_pos_row, start_pos_col, "
            "operator_name, occurrence")]
        keep = set(random.Random(f"{seed}:{name}").sample(jobs, min(n, len(jobs))))
        drop = [(j,) for j in jobs if j not in keep]
        con.executemany("DELETE FROM mutation_specs WHERE job_id = ?", drop)
        con.executemany("DELETE FROM work_items WHERE job_id = ?", drop)
        con.commit()
    finally:
        con.close()
    return len(jobs)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % score interval of k successes in n draws (Wilson), as fractions."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    mid = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, mid - half), min(1.0, mid + half)


def run_module(name: str, budget: float, work: Path, env: dict, sample: int | None = None,
               seed: int = 0) -> dict:
    path, tests = MODULES[name]
    module = f"groundstation/{path}.py"
    started = time.monotonic()
    pristine = (work / module).read_bytes()      # the scratch copy's, not the working tree's (it may change)
    # how long the tests take unmutated sets the per-mutant timeout (an infinite loop is a kill)
    t0 = time.monotonic()
    base = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                          cwd=work, env=env, capture_output=True, text=True)
    base_s = time.monotonic() - t0
    if base.returncode != 0:
        return {"module": name, "error": "its tests fail unmutated:\n" + base.stdout[-2000:]}
    cfg = work / f"cr-{name}.toml"
    db = work / f"cr-{name}.sqlite"
    cmd = " ".join([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests])
    cfg.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{module}"\n'
        f"timeout = {max(10.0, 5.0 * base_s):.1f}\n"
        "excluded-modules = []\n"
        f'test-command = "{cmd}"\n'
        "[cosmic-ray.distributor]\n"
        'name = "local"\n')
    subprocess.run([COSMIC_RAY, "init", str(cfg), str(db)], cwd=work, env=env,
                   check=True, capture_output=True)
    total = keep_sample(db, name, sample, seed) if sample else None
    left = budget - (time.monotonic() - started)
    proc = subprocess.Popen([COSMIC_RAY, "exec", str(cfg), str(db)], cwd=work, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    cut = False
    try:
        proc.wait(timeout=max(left, 1.0))
    except subprocess.TimeoutExpired:
        cut = True
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    finally:
        # a cut-short run may leave the last mutant applied: put the module back
        (work / module).write_bytes(pristine)
    dump = subprocess.run([COSMIC_RAY, "dump", str(db)], cwd=work, env=env,
                          capture_output=True, text=True, check=True)
    killed, survived, equivalent, incompetent, pending = 0, [], [], 0, 0
    for line in dump.stdout.splitlines():
        item, result = json.loads(line)
        if result is None:
            pending += 1
            continue
        outcome = result.get("test_outcome")
        if outcome == "survived":
            m = item["mutations"][0]
            s = {"line": m["start_pos"][0], "operator": m["operator_name"],
                 "occurrence": m["occurrence"], "diff": result.get("diff") or ""}
            (equivalent if in_annotation(s) else survived).append(s)
        elif outcome == "killed":
            killed += 1
        else:
            incompetent += 1
    ran = killed + len(survived)
    return {"module": name, "path": module, "total": total, "killed": killed, "survived": survived,
            "equivalent": len(equivalent),
            "incompetent": incompetent,
            "pending": pending, "score": (killed / ran) if ran else None, "cut": cut,
            "seconds": round(time.monotonic() - started, 1), "per_test_s": round(base_s, 2)}


def score_text(r: dict) -> str:
    """'85.0 % [72-93]': the share killed and, for a sample, its 95 % interval."""
    if r.get("score") is None:
        return "n/a"
    text = f"{100 * r['score']:.1f} %"
    if r.get("total") is not None:
        lo, hi = wilson(r["killed"], r["killed"] + len(r["survived"]))
        text += f" [{100 * lo:.0f}-{100 * hi:.0f}]"
    return text


def run_listed(work: Path, env: dict) -> list[dict]:
    """Apply each LISTED mutant to the scratch copy, run each of its tests alone, put it back."""
    out = []
    for what, path, old, new, tests in LISTED:
        f = work / path
        text = f.read_text()
        if text.count(old) != 1:
            out.append({"what": what, "path": path, "error": f"its text is in {path} {text.count(old)} times, not once"})
            continue
        f.write_text(text.replace(old, new))
        try:
            verdicts = {}
            for t in tests:
                r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", t],
                                   cwd=work, env=env, capture_output=True, text=True)
                verdicts[t] = "killed" if r.returncode == 1 else ("survived" if r.returncode == 0 else
                                                                   f"error (pytest exit {r.returncode})")
        finally:
            f.write_text(text)
        out.append({"what": what, "path": path, "tests": verdicts})
    return out


def in_annotation(s: dict) -> bool:
    """A mutant of the ``|`` in a type annotation (``float | None`` to ``float ^ None``): with
    ``from __future__ import annotations`` an annotation is never evaluated, so no test can
    tell; it is equivalent, and counted apart from the survivors."""
    if not s["operator"].startswith("core/ReplaceBinaryOperator_BitOr_"):
        return False
    old = [ln[1:] for ln in s["diff"].splitlines() if ln.startswith("-") and not ln.startswith("---")]
    return bool(old) and all(re.search(r"(def .*\(|->|^\s*\w+\s*:\s*[\w\[\]., ]+\|)", ln) for ln in old)


def changed_lines(diff: str) -> list[str]:
    return [ln for ln in diff.splitlines() if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]


def listed(env: dict) -> int:
    with tempfile.TemporaryDirectory(prefix="mutate-") as tmp:
        work = Path(tmp)
        scratch_copy(work)
        env["PYTHONPATH"] = str(work)
        results = run_listed(work, env)
    bad = 0
    for r in results:
        print(f"\n{r['what']} ({r['path']})")
        if "error" in r:
            bad += 1
            print(f"  ERROR: {r['error']}")
            continue
        for t, verdict in r["tests"].items():
            bad += verdict != "killed"
            print(f"  {verdict}: {t}")
    print(f"\n{len(results)} listed mutants: " + ("every one killed by each of its tests" if not bad
                                                  else f"{bad} not killed (or not applied)"))
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", default=list(MODULES), metavar="MODULE",
                    help=f"of: {', '.join(MODULES)} (default: all)")
    ap.add_argument("--budget", type=float, default=300.0, help="seconds for the whole run (default 300)")
    ap.add_argument("--sample", type=int, default=None, metavar="N",
                    help="run N of each module's mutants, drawn at random (default: all, in order)")
    ap.add_argument("--seed", type=int, default=0, help="the sample's seed (default 0)")
    ap.add_argument("--listed", action="store_true",
                    help="apply only the mutants a read of the code found (LISTED), each killed by a named test")
    ap.add_argument("--json", action="store_true", help="print the results as JSON too")
    args = ap.parse_args(argv)
    bad = [m for m in args.modules if m not in MODULES]
    if bad:
        ap.error(f"unknown module(s): {', '.join(bad)}")
    env = dict(os.environ)
    env.setdefault("UAV_SHARED_DIR", str(REPO.parent / "shared"))
    if args.listed:
        return listed(env)
    deadline = time.monotonic() + args.budget
    results = []
    with tempfile.TemporaryDirectory(prefix="mutate-") as tmp:
        work = Path(tmp)
        scratch_copy(work)
        # the scratch copy shadows the editable install (cwd first on sys.path)
        env["PYTHONPATH"] = str(work)
        for k, name in enumerate(args.modules):
            share = (deadline - time.monotonic()) / (len(args.modules) - k)
            if share < 5:
                results.append({"module": name, "error": "no budget left"})
                continue
            print(f"[mutate] {name}: up to {share:.0f} s", file=sys.stderr, flush=True)
            results.append(run_module(name, share, work, env, args.sample, args.seed))
    for r in results:
        if "error" in r:
            print(f"\n== {r['module']}: {r['error']}")
            continue
        ran = r["killed"] + len(r["survived"])
        sampled = "" if r["total"] is None else f"; {ran} drawn at random of the module's {r['total']}"
        print(f"\n== {r['path']}: score {score_text(r)} ({r['killed']} killed, {len(r['survived'])} survived, "
              f"{r['equivalent']} equivalent (annotations), "
              f"{r['incompetent']} incompetent; {r['pending']} not run{' - budget reached' if r['cut'] else ''}"
              f"{sampled}; {r['seconds']} s)")
        for s in r["survived"]:
            print(f"  survived: line {s['line']} {s['operator']} #{s['occurrence']}")
            for ln in changed_lines(s["diff"])[:4]:
                print(f"      {ln}")
    print("\nscores: " + ", ".join(
        f"{r['module']} {score_text(r)}" + (" (partial)" if r.get("cut") else "") for r in results))
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
