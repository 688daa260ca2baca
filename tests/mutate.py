"""Mutation testing of the service's core modules with cosmic-ray, within a time budget.

    ./run mutate [--budget SECONDS] [MODULE ...]      (MODULE: apf predict separation ...)

Each module is mutated in a scratch copy of the checkout (cosmic-ray rewrites the file on disk
for every mutant, so the working tree is never touched, even when the budget cuts a run short)
and judged by its own unit tests only. The budget is shared out: each module gets what is left
divided by the modules still to run, so a small module that finishes early leaves its time to
the next. A mutant counts as killed when its tests fail or time out (cosmic-ray's rule); the
score is killed / (killed + survived) over the mutants that ran. Surviving mutants are printed
with their diff: each one is a change to the code that no test noticed.

Not part of CI (./run test never runs it): it takes minutes per module, and its answer is a
list for a person to read, not a pass or fail.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COSMIC_RAY = str(Path(sys.executable).parent / "cosmic-ray")     # installed by the mutate extra

# module -> the unit tests that cover it
MODULES = {
    "apf": ["tests/test_apf.py", "tests/test_apf_reference.py", "tests/test_tuned.py"],
    "predict": ["tests/test_predict.py"],
    "separation": ["tests/test_separation.py"],
    "mission": ["tests/test_mission.py"],
    "tracks": ["tests/test_tracks.py"],
    "commands": ["tests/test_commands.py"],
    "handover": ["tests/test_handover.py"],
    "channel": ["tests/test_handover.py"],
    "peers": ["tests/test_peers.py", "tests/test_station.py"],
}
# module -> its path under groundstation/ (the layer folder it lives in)
MODULE_PATH = {"apf": "avoid/apf", "predict": "avoid/predict", "separation": "avoid/separation",
               **{m: f"mav/{m}" for m in ("mission", "tracks", "commands", "handover", "channel", "peers")}}
COPY = ["groundstation", "simlink", "tests", "missions", "pyproject.toml"]


def scratch_copy(dest: Path) -> None:
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache"))
        else:
            shutil.copy2(src, dest / name)


def run_module(name: str, budget: float, work: Path, env: dict) -> dict:
    module = f"groundstation/{MODULE_PATH[name]}.py"
    tests = MODULES[name]
    started = time.monotonic()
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
        shutil.copy2(REPO / module, work / module)
    dump = subprocess.run([COSMIC_RAY, "dump", str(db)], cwd=work, env=env,
                          capture_output=True, text=True, check=True)
    killed, survived, incompetent, pending = 0, [], 0, 0
    for line in dump.stdout.splitlines():
        item, result = json.loads(line)
        if result is None:
            pending += 1
            continue
        outcome = result.get("test_outcome")
        if outcome == "survived":
            m = item["mutations"][0]
            survived.append({"line": m["start_pos"][0], "operator": m["operator_name"],
                             "occurrence": m["occurrence"], "diff": result.get("diff") or ""})
        elif outcome == "killed":
            killed += 1
        else:
            incompetent += 1
    ran = killed + len(survived)
    return {"module": name, "killed": killed, "survived": survived, "incompetent": incompetent,
            "pending": pending, "score": (killed / ran) if ran else None, "cut": cut,
            "seconds": round(time.monotonic() - started, 1), "per_test_s": round(base_s, 2)}


def changed_lines(diff: str) -> list[str]:
    return [ln for ln in diff.splitlines() if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", default=list(MODULES), metavar="MODULE",
                    help=f"of: {', '.join(MODULES)} (default: all)")
    ap.add_argument("--budget", type=float, default=300.0, help="seconds for the whole run (default 300)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON too")
    args = ap.parse_args(argv)
    bad = [m for m in args.modules if m not in MODULES]
    if bad:
        ap.error(f"unknown module(s): {', '.join(bad)}")
    env = dict(os.environ)
    env.setdefault("UAV_SHARED_DIR", str(REPO.parent / "shared"))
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
            results.append(run_module(name, share, work, env))
    for r in results:
        if "error" in r:
            print(f"\n== {r['module']}: {r['error']}")
            continue
        score = "n/a" if r["score"] is None else f"{100 * r['score']:.1f} %"
        print(f"\n== groundstation/{r['module']}.py: score {score} ({r['killed']} killed, {len(r['survived'])} survived, "
              f"{r['incompetent']} incompetent; {r['pending']} not run{' - budget reached' if r['cut'] else ''}; "
              f"{r['seconds']} s)")
        for s in r["survived"]:
            print(f"  survived: line {s['line']} {s['operator']} #{s['occurrence']}")
            for ln in changed_lines(s["diff"])[:4]:
                print(f"      {ln}")
    print("\nscores: " + ", ".join(
        f"{r['module']} {'n/a' if r.get('score') is None else format(100 * r['score'], '.1f') + ' %'}"
        + (" (partial)" if r.get("cut") else "") for r in results))
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
