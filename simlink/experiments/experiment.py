"""Course matrices: every course under every avoidance mode, tables per cell, and plots.

A cell is (planes, field size), as in the paper's section 4.4 and SPEC.md's table. Sums over a
cell's courses are what the original team published; the path ratio of a cell is pooled (the
distance flown over the straight legs achieved, summed over its courses), as the original
evaluator pools it over planes.
"""

from __future__ import annotations

import csv
import json
import os
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.shell import course as course_mod
from groundstation.avoid.params import PAPER, Params

from simlink.experiments import published
from simlink.world import sim


def field_size(c: course_mod.Course) -> int:
    """The field size from the course's name (``final_16_1000m_2``), else from its extent."""
    m = re.search(r"_(\d+)m(?:_|$)", c.name)
    if m:
        return int(m.group(1))
    frame = c.frame()
    pts = np.vstack([c.starts()] + [c.routes[p].waypoints for p in c.plane_ids])
    e, n = frame.to_local(pts[:, 0], pts[:, 1])
    span = max(np.ptp(e), np.ptp(n))
    return 500 if span <= 600 else 1000 if span <= 1200 else int(round(span, -2))


@dataclass
class Row:
    course: str
    planes: int
    field: int
    avoidance: str
    waypoints: int
    conflicts: int
    collisions: int
    dead: int
    path_ratio: float
    distance: float
    min_travel: float
    takes: int = 0                 # interventions begun, and of them the needless (simlink.world.sim;
    needless: int | None = None    # None: not counted, see --interventions)


def _fly(job) -> Row:
    """One (course, mode, ghost) run; module-level so a process pool or a Dask worker can call it.

    The course travels as its file's name and text, not a path: a worker on another machine
    has the package, not the course folder.
    """
    name, text, mode, ghost, params, interventions = job
    c = course_mod.parse(text, name)
    r = sim.score(c, mode, params, ghost=ghost, interventions=interventions)
    return Row(c.name, r.planes, field_size(c), r.avoidance, r.waypoints, r.conflicts, r.collisions,
               r.dead, r.path_ratio, sum(p.distance for p in r.per_plane),
               sum(p.min_travel for p in r.per_plane), r.takes, r.needless)


def default_workers() -> int:
    """Two processes at most: the runs are independent, and the matrix is a few minutes' work."""
    return max(1, min(2, os.cpu_count() or 1))


def row_key(r: Row) -> tuple:
    """A run's identity in its results folder (runs.jsonl): the course and the mode flown."""
    return (r.course, r.avoidance)


def settings(params: Params) -> dict:
    """What an in-process run's result depends on besides its course and mode (experiment.json)."""
    from simlink.experiments.cluster import identity
    return {"experiment": "in-process", "duration_s": sim.DURATION_S, "params": params.as_dict(),
            "source": identity()["source"]}


def run_matrix(paths: list[Path], modes: list[str], params: Params = PAPER, progress: bool = True,
               ghost_bound: bool = False, workers: int | None = None, where=None,
               out: Path | None = None, jitter: tuple[float, int, int] | None = None,
               interventions: bool = False) -> list[Row]:
    """Every course under every mode (and, with ``ghost_bound``, "none" with collisions ignored).

    Rows come back in job order whatever the number of workers or where they ran, so results
    are identical with one process, two, or a Dask cluster. ``where``: a runs.Local or a
    cluster.DaskPool (default: ``workers`` local processes). ``out``: keep each run in
    out/runs.jsonl as it finishes and resume from it. ``jitter`` (sigma m, copies, seed): fly
    that many perturbed copies of every course instead (simlink.experiments.ensemble).
    """
    return run_sweep(paths, modes, [(out, params)], progress, ghost_bound, workers, where, jitter, interventions)[0]


def course_texts(paths: list[Path], jitter: tuple[float, int, int] | None = None) -> dict[str, str]:
    """Every course to fly, by file name, as text (a worker on another machine has the package,
    not the folder): each file as it is, or its ``jitter`` copies (sigma m, copies, seed), each
    named for its copy. Every file is read and checked before anything flies."""
    from simlink.experiments import ensemble
    texts = {}
    for p in paths:
        c = course_mod.load(p)
        if jitter is None:
            texts[Path(p).name] = Path(p).read_text(encoding="utf-8")
            continue
        sigma, k, seed = jitter
        for cc in ensemble.copies(c, sigma, k, seed):
            texts[cc.name + ".course"] = course_mod.dumps(cc)
    return texts


def run_sweep(paths: list[Path], modes: list[str], points: list[tuple[Path | None, Params]],
              progress: bool = True, ghost_bound: bool = False, workers: int | None = None,
              where=None, jitter: tuple[float, int, int] | None = None,
              interventions: bool = False) -> list[list[Row]]:
    """The matrix once per (results folder, parameter object), every run of every point one task
    in one pool; the rows of each point in job order."""
    from simlink.experiments.runs import Local, Run, RunLog, carry_out
    texts = course_texts(paths, jitter)
    if where is None:
        where = Local(default_workers() if workers is None else workers)
    logs, runs, order = {}, [], []
    for folder, params in points:
        logs[folder] = RunLog(folder, lambda d: Row(**d), row_key, {**settings(params), "interventions": interventions})
        jobs = [(name, m, False) for name in texts for m in modes]
        if ghost_bound:
            jobs += [(name, "none", True) for name in texts]
        keys = []
        for name, m, ghost in jobs:
            planes = len(course_mod.parse(texts[name], name))
            key = (Path(name).stem, m + ("-ghost" if ghost else ""))
            keys.append(key)
            job = (name, texts[name], m, ghost, params, interventions)
            runs.append(Run(key, folder, _fly, (job,), label=f"{key[0]} {key[1]}", prefix="fly", priority=planes))
        order.append((folder, keys))
    rows = carry_out(runs, logs, where, progress=progress, desc="courses")
    return [[rows[(folder, k)] for k in keys] for folder, keys in order]


def cells(rows: list[Row]) -> dict[tuple[str, int, int], dict]:
    """Sums per (avoidance, planes, field)."""
    acc: dict = defaultdict(lambda: dict(courses=0, waypoints=0, conflicts=0, collisions=0, dead=0,
                                         distance=0.0, min_travel=0.0))
    for r in rows:
        a = acc[(r.avoidance, r.planes, r.field)]
        a["courses"] += 1
        for k in ("waypoints", "conflicts", "collisions", "dead", "distance", "min_travel"):
            a[k] += getattr(r, k)
    for a in acc.values():
        a["path_ratio"] = a["distance"] / a["min_travel"] if a["min_travel"] else float("nan")
    return dict(acc)


MODE_ORDER = ("none", "paper", "tuned", "coordinated")
GHOST_LABEL = "ghost (none, collisions ignored)"


def mode_key(m: str):
    """none, paper, tuned, coordinated first (the issue's side-by-side order), then anything else (ghost)."""
    return (MODE_ORDER.index(m) if m in MODE_ORDER else len(MODE_ORDER), m)


def table(rows: list[Row], with_published: bool = True) -> str:
    """The per-cell table in SPEC.md's layout: waypoints / conflicts / collisions."""
    sums = cells(rows)
    modes = sorted({k[0] for k in sums}, key=mode_key)
    keys = sorted({(k[1], k[2]) for k in sums})
    head = ["planes / field"] + modes
    if with_published:
        head += ["published none", "published APF"]
    lines = [head]
    total = {m: np.zeros(3, int) for m in modes}
    pub_tot = {"none": np.zeros(3, int), "apf": np.zeros(3, int)}
    for cell in keys:
        line = [f"{cell[0]} / {cell[1]} m"]
        for m in modes:
            s = sums.get((m,) + cell)
            if s is None:
                line.append("-")
                continue
            v = np.array([s["waypoints"], s["conflicts"], s["collisions"]])
            total[m] += v
            line.append(f"{v[0]} / {v[1]} / {v[2]}")
        if with_published:
            for name, src in (("none", published.NO_AVOIDANCE), ("apf", published.THEIR_APF)):
                if cell in src:
                    pub_tot[name] += src[cell]
                    line.append(" / ".join(map(str, src[cell])))
                else:
                    line.append("-")
        lines.append(line)
    line = ["total"] + [" / ".join(map(str, total[m])) for m in modes]
    if with_published:
        line += [" / ".join(map(str, pub_tot["none"])), " / ".join(map(str, pub_tot["apf"]))]
    lines.append(line)
    return markdown_table(lines)


def markdown_table(lines: list[list[str]]) -> str:
    """Rows of cells (the first the header) as a Markdown table, each column padded to its widest."""
    widths = [max(len(r[i]) for r in lines) for i in range(len(lines[0]))]
    out = []
    for k, r in enumerate(lines):
        out.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")
        if k == 0:
            out.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(out)


def write_results(rows: list[Row], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with open(out / "results.json", "w") as fh:
        json.dump({"runs": [r.__dict__ for r in rows],
                   "cells": [dict(avoidance=k[0], planes=k[1], field=k[2], **v) for k, v in sorted(cells(rows).items())]},
                  fh, indent=1)
    written.append(out / "results.json")
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(Row.__dataclass_fields__))
        w.writeheader()
        for r in rows:
            w.writerow(r.__dict__)
    written.append(out / "results.csv")
    (out / "table.md").write_text(table(rows) + "\n")
    written.append(out / "table.md")
    return written


def plot(rows: list[Row], out: Path, reference: bool | None = None) -> list[Path]:
    """The paper's figures 16-19: conflicts, collisions, path ratio, waypoints, per cell.

    One bar per mode, side by side in the order none / paper / tuned (then the ghost run, if
    flown, on the waypoints figure). ``reference``: also draw the original team's published APF as a hatched bar;
    by default only when every course is one of theirs (``final_*``), since their numbers are
    sums over their courses and mean nothing beside ours on other courses. They published no
    path ratio, so that figure has no reference bar.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if reference is None:
        reference = bool(rows) and all(r.course.startswith("final_") for r in rows)
    sums = cells(rows)
    modes = sorted({k[0] for k in sums}, key=mode_key)
    keys = sorted({(k[1], k[2]) for k in sums}, key=lambda c: (c[1], c[0]))
    labels = [f"{p}\n{f} m" for p, f in keys]
    figs = [("conflicts", 1, "Conflicts (pairs closer than 24 m, per second)", "fig16_conflicts.png"),
            ("collisions", 2, "Potential collisions (closer than 12 m)", "fig17_collisions.png"),
            ("path_ratio", None, "Distance flown / straight legs achieved", "fig18_path_ratio.png"),
            ("waypoints", 0, "Waypoints reached", "fig19_waypoints.png")]
    written = []
    x = np.arange(len(keys))
    for key, pub_index, title, name in figs:
        # The ghost run's conflicts and collisions count aircraft flying through each other:
        # thousands, which would flatten every other bar. It bounds waypoints, so it is drawn
        # only there.
        shown = [m for m in modes if key == "waypoints" or not m.endswith("-ghost")]
        series = [(GHOST_LABEL if m == "none-ghost" else m,
                   [sums.get((m,) + c, {}).get(key, np.nan) for c in keys], {}) for m in shown]
        if reference and pub_index is not None:
            series.append(("their APF (published)",
                           [published.THEIR_APF[c][pub_index] if c in published.THEIR_APF else np.nan for c in keys],
                           dict(hatch="//", edgecolor="black", facecolor="white")))
        width = 0.8 / max(1, len(series))
        fig, ax = plt.subplots(figsize=(10, 4.4))
        for k, (label, vals, style) in enumerate(series):
            ax.bar(x + (k - (len(series) - 1) / 2) * width, vals, width, label=label, **style)
        ax.set_xticks(x, labels)
        ax.set_xlabel("planes / field size")
        ax.set_title(title + " — summed over each cell's courses" if key != "path_ratio" else title)
        ax.legend(fontsize="small")
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written


def course_files(directory: Path) -> list[Path]:
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a directory of course files")
    paths = sorted(Path(directory).glob("*.course"))
    if not paths:
        raise FileNotFoundError(f"{directory}: no *.course files")
    return paths


def default_courses() -> Path:
    """``missions/matrix`` beside the package when run from a checkout."""
    here = Path(__file__).resolve().parents[2] / "missions" / "matrix"
    return here if here.is_dir() else Path(os.getcwd()) / "missions" / "matrix"
