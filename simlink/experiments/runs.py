"""How an experiment's runs are carried out and kept: one task per run, results as they finish,
each appended once to its results folder's ``runs.jsonl``, so an interrupted experiment resumes.

The experiments (experiment.py in-process, link_experiment.py over MAVLink) describe their runs
as :class:`Run` s and say where to carry them out: here (:class:`Local`: one process, a process
pool or threads) or on a Dask cluster (cluster.py's ``DaskPool``). Both hand back results in
the order they finish; the experiment puts its rows back in run order, so the tables and
results files do not depend on where or how fast the runs went.

A results folder also holds ``experiment.json``: the settings its runs were made with (the
parameter object, durations, speed, and the hash of the package's source). Only runs made with
the same settings are resumed: after a change of settings or code the old runs are set aside
(renamed, not deleted) and every run flies again, so no table mixes two versions.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from groundstation.avoid.params import PAPER, Params

RUNS_FILE = "runs.jsonl"
MANIFEST_FILE = "experiment.json"


@dataclass(frozen=True)
class Run:
    """One run: ``fn(*args)`` returns its row (or what ``finish`` turns into its row)."""
    key: tuple                      # the run's identity in its folder: runs.jsonl keeps one row per key
    folder: Path                    # its results folder (one per sweep point)
    fn: Callable                    # module-level: a process pool or a Dask worker imports it by name
    args: tuple
    label: str                      # for the progress bar and errors
    prefix: str = "run"             # the Dask task's name prefix (the dashboard groups by it)
    priority: int = 0               # higher first (long runs first shortens the tail)
    resources: dict | None = None   # Dask resources one run holds while it runs (MAVLink runs: MAVLINK=1)
    finish: Callable | None = field(default=None, compare=False)   # on the client: result -> row


class RunsFailed(RuntimeError):
    """Some runs raised; the others finished and are kept, so running again retries only these."""

    def __init__(self, failures: list[tuple[Run, BaseException]]):
        self.failures = failures
        lines = [f"{len(failures)} run(s) failed (the others are kept in {RUNS_FILE}; run the same "
                 "command again to retry only these):"]
        lines += [f"  {run.label}: {type(exc).__name__}: {exc}" for run, exc in failures[:20]]
        if len(failures) > 20:
            lines.append(f"  ... and {len(failures) - 20} more")
        super().__init__("\n".join(lines))


class Local:
    """Runs on this machine: in this process (``workers=1``), or a pool of processes or threads.

    MAVLink runs use threads (each run is two child processes; the thread only waits on them);
    in-process runs use processes (each run is numpy work that holds the GIL).
    """
    remote = False

    def __init__(self, workers: int = 1, threads: bool = False):
        self.workers, self.threads = max(1, int(workers)), threads

    def map_unordered(self, runs: list[Run]) -> Iterator[tuple[Run, Any]]:
        failures: list[tuple[Run, BaseException]] = []
        if self.workers == 1 or len(runs) <= 1:
            for run in runs:
                try:
                    result = run.fn(*run.args)
                except Exception as exc:          # noqa: BLE001 - reported with the run, the rest go on
                    failures.append((run, exc))
                    continue
                yield run, result
        else:
            pool = (ThreadPoolExecutor if self.threads else ProcessPoolExecutor)(self.workers)
            try:
                pending = {pool.submit(run.fn, *run.args): run for run in runs}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        run = pending.pop(fut)
                        exc = fut.exception()
                        if exc is not None:
                            failures.append((run, exc))
                        else:
                            yield run, fut.result()
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
        if failures:
            raise RunsFailed(failures)


class RunLog:
    """One results folder's ``runs.jsonl``: a line per finished run, never two for one key."""

    def __init__(self, folder: Path | None, decode: Callable[[dict], Any], key_of: Callable[[Any], tuple],
                 config: dict):
        """``folder`` None: kept in memory only (nothing to resume)."""
        self.decode, self.key_of = decode, key_of
        self.done: dict[tuple, Any] = {}
        self.folder = self.path = None
        if folder is None:
            return
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / RUNS_FILE
        self._check_manifest(config)
        if self.path.exists():
            self._load()

    def _check_manifest(self, config: dict) -> None:
        config = json.loads(json.dumps(config))           # as it reads back: tuples become lists
        # the libraries and CPU (cluster.runtime) are recorded, not compared: another machine
        # resumes the folder (cluster.identity's SHOULD_MATCH warns where they differ); each
        # distinct one that wrote runs here is kept
        from simlink.experiments.cluster import runtime
        mine = json.loads(json.dumps(runtime()))
        record = {**config, "runtime": [mine]}
        manifest = self.folder / MANIFEST_FILE
        if manifest.exists():
            old = json.loads(manifest.read_text())
            seen = old.pop("runtime", [])
            if old == config:
                if mine not in seen:
                    manifest.write_text(json.dumps({**config, "runtime": seen + [mine]}, indent=1, sort_keys=True) + "\n")
                return
            # other settings or other code: those runs are not this experiment's. They are set
            # aside, not mixed in (and not lost), and every run flies again.
            diffs = [f"{k} {old.get(k)!r} -> {config.get(k)!r}" for k in sorted(set(old) | set(config))
                     if old.get(k) != config.get(k)]
            stamp = time.strftime("%Y%m%d-%H%M%S")
            if self.path.exists():
                self.path.rename(self.folder / f"runs-{stamp}.jsonl")
            manifest.rename(self.folder / f"experiment-{stamp}.json")
            print(f"{self.folder}: its runs were made with other settings ({'; '.join(diffs)[:400]}); "
                  f"set aside as runs-{stamp}.jsonl, starting over", file=sys.stderr)
        # a folder from before the manifest (runs.jsonl alone) is resumed as it was then
        manifest.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")

    def _load(self) -> None:
        text = self.path.read_text()
        if text and not text.endswith("\n"):
            # interrupted mid-line: the partial row is dropped (that run flies again), and cut off
            # so that the next row does not join it
            text = text[: text.rfind("\n") + 1]
            self.path.write_text(text)
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = self.decode(json.loads(line))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{self.path}:{n}: not a run of this experiment ({exc}); "
                                 f"delete the line or the file to fly it again") from None
            self.done.setdefault(self.key_of(row), row)

    def append(self, row: Any) -> bool:
        """Keep ``row`` unless its run is already kept (a run retried after a lost worker can
        come back twice); True if it was written."""
        key = self.key_of(row)
        if key in self.done:
            return False
        if self.path is not None:
            with open(self.path, "a") as fh:
                fh.write(json.dumps(asdict(row)) + "\n")
        self.done[key] = row
        return True


def carry_out(runs: list[Run], logs: dict[Path, RunLog], where, progress: bool = True,
              desc: str = "runs") -> dict[tuple[Path, tuple], Any]:
    """Every run not already in its folder's log, where ``where`` says; rows by (folder, key).

    Each result is appended to its log as it comes back, so whatever finished before an
    interruption or a failure is kept.
    """
    keys = {(r.folder, r.key) for r in runs}
    if len(keys) != len(runs):
        raise ValueError("two runs with one key in one folder")   # a bug in the caller, not bad input
    todo = sorted((r for r in runs if r.key not in logs[r.folder].done), key=lambda r: -r.priority)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(runs), initial=len(runs) - len(todo), unit="run", desc=desc)
    try:
        for run, result in where.map_unordered(todo):
            row = run.finish(result) if run.finish else result
            if logs[run.folder].key_of(row) != run.key:
                raise RuntimeError(f"{run.label}: the run came back as {logs[run.folder].key_of(row)}")
            logs[run.folder].append(row)
            if bar:
                bar.set_postfix_str(run.label, refresh=False)
                bar.update()
    finally:
        if bar:
            bar.close()
    return {(r.folder, r.key): logs[r.folder].done[r.key] for r in runs}


# --- parameter sweeps ------------------------------------------------------------------------

def parse_sweeps(texts: list[str], base: Params = PAPER) -> list[tuple[str, list[str]]]:
    """``--sweep NAME=V1,V2,...`` (repeatable) as [(NAME, [V1, V2, ...])], every value checked
    against the parameter object now, before anything flies."""
    out: list[tuple[str, list[str]]] = []
    for text in texts:
        name, sep, values = text.partition("=")
        name = name.strip()
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not vals:
            raise ValueError(f"--sweep {text!r}: expected NAME=V1,V2,... (e.g. --sweep alpha=4,6,8)")
        if name in (n for n, _ in out):
            raise ValueError(f"--sweep {text!r}: {name} is swept twice; give all its values in one --sweep")
        for v in vals:
            try:
                base.with_overrides([f"{name}={v}"])
            except ValueError as exc:
                raise ValueError(str(exc).replace("--param", "--sweep", 1)) from None
        if len(set(vals)) != len(vals):
            raise ValueError(f"--sweep {text!r}: a value given twice")
        out.append((name, vals))
    return out


def sweep_points(sweeps: list[tuple[str, list[str]]]) -> list[list[str]]:
    """The cross product as lists of NAME=VALUE (one empty list when nothing is swept)."""
    if not sweeps:
        return [[]]
    names = [n for n, _ in sweeps]
    return [[f"{n}={v}" for n, v in zip(names, combo)] for combo in itertools.product(*(v for _, v in sweeps))]


def point_folder(out: Path, point: list[str]) -> Path:
    """A sweep point's results folder under ``out`` (``out/alpha=6,beta=2``); ``out`` itself
    when nothing is swept."""
    return out / ",".join(point) if point else out
