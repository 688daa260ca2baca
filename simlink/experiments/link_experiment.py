"""The full loop over UDP loopback, under impaired links: ``simlink experiment --mavlink``.

For each course, latency, loss and compensation setting, a ``simlink fleet`` process flies the
course with its links impaired (both directions, seeded), and a ``groundstation run`` process
keeps it apart. Both run on one simulated clock (``--clock-origin`` / ``--sim-clock``) at
``speed`` times real time: every link delay, timeout and tick keeps its simulated length, so a
600 s course costs 600 / speed seconds. The fleet's ground truth scores each run by the
original rules; the service's summary gives its view of the links (loss, round trip).
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from groundstation.shell.processes import last_json, stop_all

REPO = Path(__file__).resolve().parents[2]
LAUNCH_TIMEOUT_S = 120.0        # simulated seconds a gated fleet waits for the service (then flies anyway)


@dataclass
class LinkRun:
    course: str
    planes: int
    field: int
    latency_ms: int
    loss: float
    compensation: bool
    waypoints: int
    conflicts: int
    collisions: int
    interventions: int
    commands_sent: int
    commands_failed: int
    packet_loss_seen: float
    rtt_s: float | None
    missed_ticks: int
    wall_s: float
    speed: float
    conflicts_3d: int = 0        # the fleet's ground truth, also within h_conflict / h_collision vertically
    collisions_3d: int = 0
    launched_at: float | None = None    # the fleet's launch, simulated s since the clock's origin (truth.json)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def service_summary(run_dir: Path) -> dict | None:
    """The service's ``--json`` summary of one run (None if it printed none)."""
    return last_json((run_dir / "service.out").read_text())


def run_tag(course_stem: str, latency_ms: int, loss: float, compensation: bool) -> str:
    """A run's folder under out/runs/."""
    return f"{course_stem}_lat{latency_ms}_loss{int(loss * 100)}_{'comp' if compensation else 'nocomp'}"


def run_one(course: Path, planes: int, field: int, latency_ms: int, loss: float, compensation: bool,
            out: Path, speed: float = 20.0, duration: float = 600.0, seed: int = 1,
            avoidance: str = "tuned", policy: str = "intervene", extra_service_args=(),
            launch: str = "when-active") -> LinkRun:
    d = out / "runs" / run_tag(course.stem, latency_ms, loss, compensation)
    d.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    origin = time.monotonic()
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    lead = 2.0 * speed          # simulated seconds of head start for the service to listen
    # launch "when-active": the fleet's aircraft stand disarmed where the course starts them until
    # every one has heard the service active (simlink.world.fleet.MavlinkFleet._launch_gate), then fly
    # `duration` from that instant; the service outlives them and is stopped once they land.
    # "now": they fly from the fleet's start, `duration + lead` in all, as before the gate.
    gated = launch == "when-active"
    fleet_s = duration if gated else duration + lead
    service_s = duration + lead + LAUNCH_TIMEOUT_S + 10.0 if gated else duration + lead
    gs = [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
          "--sim-clock", f"{speed}@{origin}", "--duration", f"{service_s:g}", "--json", "-q",
          "--avoidance", avoidance, "--policy", policy, *extra_service_args]
    if not compensation:
        gs.append("--no-compensation")
    jitter = latency_ms // 5
    fleet = [sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs", f"udpout:127.0.0.1:{port}",
             "--clock-origin", f"{origin}", "--speed", f"{speed}", "--duration", f"{fleet_s:g}",
             "--launch", launch, "--launch-timeout", f"{LAUNCH_TIMEOUT_S:g}",
             "--latency-ms", str(latency_ms), "--jitter-ms", str(jitter), "--loss", str(loss),
             "--seed", str(seed), "--truth", str(d / "truth.json"), "--json", "--quiet"]
    t0 = time.monotonic()
    with open(d / "service.out", "w") as so, open(d / "service.err", "w") as se:
        svc = subprocess.Popen(gs, cwd=REPO, env=env, stdout=so, stderr=se)
        time.sleep(1.0)
        with open(d / "fleet.out", "w") as fo, open(d / "fleet.err", "w") as fe:
            fl = subprocess.Popen(fleet, cwd=REPO, env=env, stdout=fo, stderr=fe)
            try:
                limit = (fleet_s + (LAUNCH_TIMEOUT_S if gated else 0.0)) / speed + 60
                fl.wait(limit)
                if gated:
                    stop_all((svc,), grace=30.0)    # SIGTERM: its summary is printed as at --duration
                else:
                    svc.wait(30)
            finally:
                stop_all((fl, svc), grace=10.0)
    wall = time.monotonic() - t0
    truth = json.loads((d / "truth.json").read_text())
    summary = service_summary(d) or {"aircraft": [], "interventions": 0, "missed_ticks": -1}
    ac = summary["aircraft"]
    rtts = [a["rtt_s"] for a in ac if a.get("rtt_s") is not None]
    return LinkRun(course.name, planes, field, latency_ms, loss, compensation,
                   truth["waypoints"], truth["conflicts"], truth["collisions"], summary["interventions"],
                   sum(a["commands_sent"] for a in ac), sum(a["commands_failed"] for a in ac),
                   round(sum(a["packet_loss"] for a in ac) / max(1, len(ac)), 4),
                   round(sum(rtts) / len(rtts), 3) if rtts else None, summary.get("missed_ticks", -1),
                   round(wall, 1), speed, truth.get("conflicts_3d", truth["conflicts"]),
                   truth.get("collisions_3d", truth["collisions"]), truth.get("launched_at"))


# a run's own files shipped back from a Dask worker: the service's and fleet's output and the truth
RUN_FILES = ("service.out", "service.err", "fleet.out", "fleet.err", "truth.json")


def run_shipped(course_name: str, course_text: str, planes: int, field: int, latency_ms: int, loss: float,
                compensation: bool, speed: float, duration: float, kw: dict) -> tuple[LinkRun, dict]:
    """run_one on a Dask worker: the course arrives as text, the run's folder is the worker's
    own temporary one, and its files go back with the result (the client keeps them under
    out/runs/ as a local run would). Ports are chosen here, on the worker's loopback."""
    import shutil
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="simlink-run-"))
    try:
        course = tmp / course_name
        course.write_text(course_text, encoding="utf-8")
        row = run_one(course, planes, field, latency_ms, loss, compensation, tmp, speed, duration, **kw)
        d = tmp / "runs" / run_tag(course.stem, latency_ms, loss, compensation)
        files = {n: (d / n).read_bytes() for n in RUN_FILES if (d / n).exists()}
        return row, files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _keep_files(folder: Path, tag: str, result: tuple[LinkRun, dict]) -> LinkRun:
    """On the client: a shipped run's files into folder/runs/TAG; its row."""
    row, files = result
    d = folder / "runs" / tag
    d.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (d / name).write_bytes(data)
    return row


def row_key(r: LinkRun) -> tuple:
    """A run's identity in its results folder (runs.jsonl)."""
    return (r.course, r.latency_ms, r.loss, r.compensation)


def settings(speed: float, duration: float, kw: dict) -> dict:
    """What a MAVLink run's result depends on besides its key (experiment.json)."""
    from simlink.experiments.cluster import identity
    return {"experiment": "mavlink", "speed": speed, "duration_s": duration, "seed": kw.get("seed", 1),
            "avoidance": kw.get("avoidance", "tuned"), "policy": kw.get("policy", "intervene"),
            "service_args": list(kw.get("extra_service_args", ())), "launch": kw.get("launch", "when-active"),
            "source": identity()["source"]}


def matrix(courses: list[tuple[Path, int, int]], latencies, losses, out: Path, speed: float, duration: float,
           progress: bool = True, compensation=(True, False), jobs_at_once: int = 1, where=None,
           **kw) -> list[LinkRun]:
    """Every (latency, loss, compensation, course) run, kept in out/runs.jsonl as each
    finishes (an interrupted matrix resumes), the rows in run order; link_results.csv."""
    return sweep(courses, latencies, losses, [(out, list(kw.pop("extra_service_args", ())))], speed, duration,
                 progress, compensation, jobs_at_once, where, **kw)[0]


def sweep(courses: list[tuple[Path, int, int]], latencies, losses, points: list[tuple[Path, list[str]]],
          speed: float, duration: float, progress: bool = True, compensation=(True, False),
          jobs_at_once: int = 1, where=None, **kw) -> list[list[LinkRun]]:
    """The matrix once per (results folder, service arguments): a sweep's points, every run of
    every point one task in one pool. ``where``: runs.Local threads (``jobs_at_once`` runs side
    by side, the default) or a cluster.DaskPool (each run holds one MAVLINK resource)."""
    from functools import partial

    from simlink.experiments.cluster import MAVLINK_RESOURCE
    from simlink.experiments.runs import Local, Run, RunLog, carry_out
    # each run is two processes at well under a core each: `jobs` runs side by side
    where = Local(jobs_at_once, threads=True) if where is None else where
    jobs = list(itertools.product(latencies, losses, compensation, courses))
    logs, runs, order = {}, [], []
    for folder, service_args in points:
        folder.mkdir(parents=True, exist_ok=True)
        run_kw = dict(kw, extra_service_args=list(service_args))
        logs[folder] = RunLog(folder, lambda d: LinkRun(**d), row_key, settings(speed, duration, run_kw))
        keys = []
        for lat, loss, comp, (course, planes, field) in jobs:
            key = (course.name, lat, loss, comp)
            keys.append(key)
            label = f"{course.stem} {lat} ms {loss:.0%} {'comp' if comp else 'nocomp'}"
            if where.remote:
                runs.append(Run(key, folder, run_shipped,
                                (course.name, course.read_text(encoding="utf-8"), planes, field, lat, loss, comp,
                                 speed, duration, run_kw),
                                label=label, prefix="mavlink", resources={MAVLINK_RESOURCE: 1},
                                finish=partial(_keep_files, folder, run_tag(course.stem, lat, loss, comp))))
            else:
                runs.append(Run(key, folder, partial(run_one, **run_kw),
                                (course, planes, field, lat, loss, comp, folder, speed, duration), label=label))
        order.append((folder, keys))
    done = carry_out(runs, logs, where, progress=progress, desc="mavlink runs")
    out = []
    for folder, keys in order:
        rows = [done[(folder, k)] for k in keys]
        with open(folder / "link_results.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(LinkRun.__dataclass_fields__))
            w.writeheader()
            for r in rows:
                w.writerow(asdict(r))
        out.append(rows)
    return out


def table(rows: list[LinkRun]) -> str:
    """Sums over each cell's courses: waypoints / conflicts / collisions (3-D conflicts / collisions
    beside them, issue 19), compensation on | off."""
    cells = sorted({(r.planes, r.field) for r in rows})
    lines = []
    for planes, field in cells:
        lines.append(f"{planes} planes / {field} m (sum of {len({r.course for r in rows if r.planes == planes})} courses): "
                     "waypoints / conflicts / collisions (3-D: conflicts / collisions)")
        lines.append("| latency | loss | compensation on | compensation off |")
        lines.append("|---|---|---|---|")
        for lat in sorted({r.latency_ms for r in rows}):
            for loss in sorted({r.loss for r in rows}):
                cell = []
                for comp in (True, False):
                    sel = [r for r in rows if (r.planes, r.field, r.latency_ms, r.loss, r.compensation) ==
                           (planes, field, lat, loss, comp)]
                    if not sel:
                        cell.append("-")
                        continue
                    cell.append(f"{sum(r.waypoints for r in sel)} / {sum(r.conflicts for r in sel)} / "
                                f"{sum(r.collisions for r in sel)} (3-D: {sum(r.conflicts_3d for r in sel)} / "
                                f"{sum(r.collisions_3d for r in sel)})")
                lines.append(f"| {lat} ms | {loss:.0%} | {cell[0]} | {cell[1]} |")
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[LinkRun], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cells = sorted({(r.planes, r.field) for r in rows})
    fig, axes = plt.subplots(1, len(cells), figsize=(6 * len(cells), 4.2), squeeze=False)
    for ax, (planes, field) in zip(axes[0], cells):
        for loss in sorted({r.loss for r in rows}):
            for comp, style in ((True, "-"), (False, "--")):
                lats = sorted({r.latency_ms for r in rows})
                ys = [sum(r.collisions for r in rows if (r.planes, r.field, r.latency_ms, r.loss, r.compensation) ==
                          (planes, field, lat, loss, comp)) for lat in lats]
                ax.plot(lats, ys, style, marker="o", label=f"loss {loss:.0%}, compensation {'on' if comp else 'off'}")
        ax.set_title(f"{planes} planes, {field} m field: potential collisions (sum of 3 courses)")
        ax.set_xlabel("one-way latency, ms")
        ax.set_ylabel("collisions (< 12 m, per second)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
