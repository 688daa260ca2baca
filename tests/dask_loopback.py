"""Issue 16 on a real cluster of separate processes (a script, not a test): ``dask scheduler``
and two ``dask worker`` processes on 127.0.0.1 (any free ports), a ``simlink experiment
--mavlink --dask`` sub-matrix through them, and one worker killed in the middle of a run.

    .venv/bin/python -m tests.dask_loopback [--latencies 0,250] [--losses 0,0.1] [--speed 20]
                                            [--duration 60] [--kill-after 2] [--out DIR]

Each worker runs in a session of its own (``start_new_session``), one thread, ``MAVLINK=1``.
Once ``--kill-after`` runs are in runs.jsonl and the victim (the second worker) is flying a run
(a fleet process in its session), its whole session is SIGKILLed: nanny, worker, and that run's
fleet and service, as when a machine is lost. The script then waits for the client and prints
what it saw: the run that was in flight on the victim, the client's exit code and its lines,
and runs.jsonl (every run of the matrix once, none twice). Everything it started is stopped,
even on failure.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
COURSE = REPO / "missions" / "demo_8_500m.course"


def _wait(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise TimeoutError(f"no {what} in {timeout:g} s")


def _session(pgid: int) -> list[tuple[int, list[str]]]:
    """(pid, argv) of every live process in the session ``pgid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if os.getsid(int(d.name)) != pgid:
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().rpartition(")")[2].split()[0]
        except (OSError, ProcessLookupError, IndexError):
            continue
        if state != "Z":                        # a zombie is dead, waiting only to be reaped
            out.append((int(d.name), [a.decode() for a in argv if a]))
    return out


def _flying(pgid: int) -> dict | None:
    """The run a worker's session is flying: its fleet's latency and loss, its service's
    compensation switch (None while it flies none)."""
    procs = _session(pgid)
    fleet = next((a for _, a in procs if "simlink.fleet_cli" in a), None)
    service = next((a for _, a in procs if "groundstation.tools.cli" in a), None)
    if not fleet or not service:
        return None
    return dict(course=Path(fleet[fleet.index("simlink.fleet_cli") + 1]).name,
                latency_ms=int(fleet[fleet.index("--latency-ms") + 1]), loss=float(fleet[fleet.index("--loss") + 1]),
                compensation="--no-compensation" not in service)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--latencies", default="0,250")
    ap.add_argument("--losses", default="0,0.1")
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--kill-after", type=int, default=2, help="runs kept before the victim is killed")
    ap.add_argument("--out", type=Path, default=None, help="results folder (default: a temporary one)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="dask-loopback-"))
    out = args.out or tmp / "out"
    courses = tmp / "courses"
    courses.mkdir()
    (courses / COURSE.name).write_text(COURSE.read_text())
    logs = tmp / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen] = []
    client = None

    def start(name, cmd):
        p = subprocess.Popen(cmd, cwd=REPO, stdout=open(logs / f"{name}.out", "w"), stderr=subprocess.STDOUT,
                             start_new_session=True)
        procs.append(p)
        return p

    try:
        sched_file = tmp / "scheduler.json"
        start("scheduler", [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                            "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)])
        _wait(lambda: sched_file.exists() and sched_file.stat().st_size, 60, "scheduler file")
        address = json.loads(sched_file.read_text())["address"]
        workers = [start(f"worker{i}", [str(BIN / "dask"), "worker", address, "--nthreads", "1",
                                        "--resources", "MAVLINK=1", "--host", "127.0.0.1", "--name", f"w{i}",
                                        "--dashboard-address", "127.0.0.1:0"])
                   for i in (1, 2)]
        from distributed import Client
        with Client(address, timeout="30s") as watcher:
            _wait(lambda: len(watcher.scheduler_info()["workers"]) == 2, 60, "two workers")
            names = {w["name"]: a for a, w in watcher.scheduler_info()["workers"].items()}
        print(f"scheduler {address}; workers {names}", flush=True)

        cmd = [str(BIN / "simlink"), "experiment", "--mavlink", "--dask", address, "--courses", str(courses),
               "--latencies", args.latencies, "--losses", args.losses, "--speed", f"{args.speed:g}",
               "--duration", f"{args.duration:g}", "--out", str(out), "--no-plots", "--no-progress"]
        print("client:", " ".join(cmd), flush=True)
        t0 = time.monotonic()
        client = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(client)
        runs = out / "runs.jsonl"

        def kept():
            return len(runs.read_text().splitlines()) if runs.exists() else 0

        victim = workers[1]
        in_flight = _wait(lambda: kept() >= args.kill_after and _flying(victim.pid), 600, "run on the victim")
        kept_then = kept()
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait()
        print(f"t={time.monotonic() - t0:.1f} s: killed worker w2's session (pid {victim.pid}) with {kept_then} "
              f"run(s) kept, while it flew {in_flight}", flush=True)
        time.sleep(1.0)
        left = _session(victim.pid)
        print(f"live processes left in its session 1 s later: {len(left)} {[a[:3] for _, a in left]}", flush=True)
        text, _ = client.communicate(timeout=1800)
        print(f"client exit code {client.returncode} after {time.monotonic() - t0:.1f} s; its output:")
        print("  " + text.rstrip().replace("\n", "\n  "))
        rows = [json.loads(line) for line in runs.read_text().splitlines()]
        keys = [(r["course"], r["latency_ms"], r["loss"], r["compensation"]) for r in rows]
        want = {(COURSE.name, int(lat), float(loss), comp) for lat in args.latencies.split(",")
                for loss in args.losses.split(",") for comp in (True, False)}
        print(f"runs.jsonl ({runs}): {len(rows)} lines, {len(set(keys))} distinct runs of {len(want)}; "
              f"missing {sorted(want - set(keys))}; twice {sorted(k for k in set(keys) if keys.count(k) > 1)}")
        for r in rows:
            print("  " + json.dumps(r))
        flown = (COURSE.name, in_flight["latency_ms"], in_flight["loss"], in_flight["compensation"])
        print(f"the run killed in flight {flown}: {keys.count(flown)} line(s)")
        ok = client.returncode == 0 and set(keys) == want and len(keys) == len(want)
        print("OK" if ok else "FAILED")
        return 0 if ok else 1
    finally:
        # the scheduler and workers lead sessions of their own (a worker's runs are in it too):
        # SIGTERM each whole session, then SIGKILL; the client is a plain child
        def signal_all(sig):
            for p in procs:
                if p.poll() is None:
                    try:
                        os.killpg(p.pid, sig) if p is not client else p.send_signal(sig)
                    except ProcessLookupError:
                        pass
        signal_all(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                signal_all(signal.SIGKILL)
                p.wait()
        print(f"(logs in {logs})")


if __name__ == "__main__":
    sys.exit(main())
