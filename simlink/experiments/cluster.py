"""Experiments on a Dask cluster: ``simlink experiment --dask ADDRESS``.

Every run is one Dask task (runs.py's :class:`~simlink.experiments.runs.Run`), carried out by a worker
and handed back to the client as it finishes. ADDRESS is a scheduler's (``tcp://HOST:8786``,
started with ``dask scheduler``, workers with ``dask worker``), or ``local`` / ``local:N``: a
LocalCluster on this machine of N single-threaded worker processes (N = the number of cores
for plain ``local``).

* MAVLink runs are timing-sensitive: each holds one ``MAVLINK`` resource while it runs (a Dask
  worker resource), so a worker started with ``--resources MAVLINK=K`` runs at most K at once
  whatever its thread count. A LocalCluster's workers have MAVLINK=1 each. The run's fleet and
  service sit on the worker's loopback, on ports the worker picks (link_experiment.run_one).
* A worker lost mid-run: the scheduler gives its runs to another worker (up to its
  ``distributed.scheduler.allowed-failures``, 3 by default, per run); a run that raises is
  tried once more (``retries``: a MAVLink run can lose its port to another process between
  choosing it and binding it). runs.jsonl keeps one row per run whatever comes back twice.
* Every worker must run this package from the same source as the client: the client asks each
  worker for :func:`identity` before submitting anything, and every result carries its
  worker's source hash, so a worker that joins later from other source is caught too.
"""

from __future__ import annotations

import functools
from collections import Counter
import hashlib
import os
import platform
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from simlink.experiments.runs import Run, RunsFailed

ROOT = Path(__file__).resolve().parents[2]      # the folder holding groundstation/ and simlink/
PACKAGES = ("groundstation", "simlink")
MAVLINK_RESOURCE = "MAVLINK"
# a run that raised is tried once more (a worker lost mid-run is rescheduled by the scheduler
# without counting against this: distributed.scheduler.allowed-failures bounds that)
RETRIES = 1
# a remote scheduler with no workers yet: how long the client waits for the first to join
WORKER_WAIT_S = 60.0
INSTALL_HINT = "pip install 'uav-apf-groundstation[dask]'"


class ClusterError(ValueError):
    """A cluster this experiment cannot use (unreachable, no workers, other source): the CLI
    prints it as it prints any bad input."""


@functools.lru_cache(maxsize=1)
def identity() -> dict:
    """What this process runs: the package's version, a hash of its source (every .py file of
    groundstation/ and simlink/, by path and content), its git commit when it is a checkout,
    and the versions of what the results also depend on. Computed once per process, when
    first asked (a Dask worker: when it unpickles its first task, as it imports the package)."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            h.update(f.relative_to(ROOT).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    try:
        from importlib.metadata import version
        ver = version("uav-apf-groundstation")
    except Exception:                                         # noqa: BLE001 - run from a bare checkout
        ver = None
    commit = None
    if (ROOT / ".git").exists():
        try:
            commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                    text=True, timeout=10).stdout.strip() or None
        except (OSError, subprocess.SubprocessError):
            pass
    import numpy
    import pymavlink
    import scipy
    return dict(version=ver, source=h.hexdigest()[:16], commit=commit, python=platform.python_version(),
                numpy=numpy.__version__, scipy=scipy.__version__,
                pymavlink=getattr(pymavlink, "__version__", None), host=socket.gethostname(), path=str(ROOT))


def runtime() -> dict:
    """The libraries and the CPU a result was computed with (experiment.json's "runtime"): the
    many-aircraft dynamics are chaotic, and a last-bit difference in a library or in the SIMD
    path numpy dispatches to can turn a pass into a collision. The SIMD extensions are those
    numpy.show_runtime() reports (baseline, found, not found)."""
    import numpy
    import pymavlink
    import scipy
    out = dict(python=platform.python_version(), numpy=numpy.__version__, scipy=scipy.__version__,
               pymavlink=getattr(pymavlink, "__version__", None), machine=platform.machine())
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
        out["simd"] = {"baseline": list(__cpu_baseline__),
                       "found": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
                       "not_found": [f for f in __cpu_dispatch__ if not __cpu_features__.get(f)]}
    except ImportError:                                      # another numpy's layout: versions only
        out["simd"] = None
    return out


# what must match for the results to be the same code's: refused when they differ
MUST_MATCH = ("version", "source")
# what can change the last digits of a result: warned about
SHOULD_MATCH = ("python", "numpy", "scipy", "pymavlink")


def compare(mine: dict, reported: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(errors, warnings) for the identities the workers reported (worker address -> identity,
    or the exception a worker raised instead)."""
    errors, warnings = [], []
    for addr, theirs in sorted(reported.items()):
        if isinstance(theirs, BaseException):
            errors.append(f"{addr}: could not report its version ({type(theirs).__name__}: {theirs}); "
                          f"is this package installed there?")
            continue
        bad = [k for k in MUST_MATCH if theirs.get(k) != mine.get(k)]
        if bad:
            errors.append(f"{addr} ({theirs.get('host')}, {theirs.get('path')}): version {theirs.get('version')}, "
                          f"commit {theirs.get('commit')}, source {theirs.get('source')}")
        off = [f"{k} {theirs.get(k)} (here {mine.get(k)})" for k in SHOULD_MATCH if theirs.get(k) != mine.get(k)]
        if off:
            warnings.append(f"{addr}: {', '.join(off)}")
    return errors, warnings


def check_workers(client, mine: dict | None = None) -> int:
    """Refuse (ClusterError) unless every worker runs this package from the client's source;
    the number of workers checked."""
    mine = identity() if mine is None else mine
    reported = client.run(identity, on_error="return")
    errors, warnings = compare(mine, reported)
    for w in warnings:
        print(f"dask: warning: {w}: results may differ in their last digits", file=sys.stderr)
    if errors:
        raise ClusterError(
            f"{len(errors)} of {len(reported)} Dask worker(s) run other code than this client (version "
            f"{mine['version']}, commit {mine['commit']}, source {mine['source']} at {mine['path']}):\n  "
            + "\n  ".join(errors)
            + "\ninstall this package from the same commit on every worker (pip install -e . in a checkout "
              "of it) and restart them")
    return len(reported)


def parse_address(text: str) -> tuple[str, int | None]:
    """``local`` -> ("local", cores), ``local:N`` -> ("local", N), else a scheduler address."""
    text = text.strip()
    if text == "local" or text.startswith("local:"):
        n = text.partition(":")[2]
        if not n:
            return "local", max(1, os.cpu_count() or 1)
        if not n.isdigit() or int(n) < 1:
            raise ClusterError(f"--dask {text!r}: expected local:N with N a number of workers >= 1")
        return "local", int(n)
    if "://" not in text and ":" not in text:
        raise ClusterError(f"--dask {text!r}: expected a scheduler address (tcp://HOST:8786), local or local:N")
    return "scheduler", None


@contextmanager
def connect(address: str, quiet: bool = False) -> Iterator["DaskPool"]:
    """A :class:`DaskPool` on the cluster ADDRESS names, its workers checked; closed after."""
    kind, n = parse_address(address)
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError(f"--dask needs Dask's distributed scheduler: {INSTALL_HINT}") from None
    cluster = None
    try:
        if kind == "local":
            import logging
            # loopback only, any free ports (another cluster or experiment may hold 8786/8787);
            # single-threaded workers; MAVLINK=1: one timing-sensitive run per worker process
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   scheduler_port=0, dashboard_address="127.0.0.1:0",
                                   resources={MAVLINK_RESOURCE: 1}, silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            try:
                client = Client(address, timeout="20s")
            except OSError as exc:
                raise ClusterError(f"--dask {address}: no Dask scheduler reachable there ({exc}); start one "
                                   "with `dask scheduler`") from None
        try:
            if not client.scheduler_info().get("workers"):
                if not quiet:
                    print(f"dask: waiting up to {WORKER_WAIT_S:g} s for a worker to join {address}", flush=True)
                try:
                    client.wait_for_workers(1, timeout=WORKER_WAIT_S)
                except TimeoutError:
                    raise ClusterError(f"--dask {address}: no worker joined in {WORKER_WAIT_S:g} s; start one "
                                       f"with `dask worker {address} --nthreads 1`") from None
            workers = check_workers(client)
            pool = DaskPool(client)
            if not quiet:
                info = client.scheduler_info()["workers"]
                threads = sum(w.get("nthreads", 0) for w in info.values())
                slots = sum(w.get("resources", {}).get(MAVLINK_RESOURCE, 0) for w in info.values())
                print(f"dask: scheduler {client.scheduler.address}, {workers} worker(s), {threads} thread(s), "
                      f"{slots:g} {MAVLINK_RESOURCE} slot(s), same source {identity()['source']}; "
                      f"dashboard {client.dashboard_link}", flush=True)
            yield pool
            if not quiet and pool.timings:
                per = Counter(w for _, w, _, _ in pool.timings)
                print(f"dask: {len(pool.timings)} run(s) came back: "
                      + ", ".join(f"{n} from {w}" for w, n in sorted(per.items())), flush=True)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _task(fn, args: tuple) -> dict:
    """What a worker runs for one Run: its result, with the worker's source hash (checked by
    the client against its own) and where and how long it ran."""
    from distributed import get_worker
    worker = get_worker()
    free = dict(worker.state.available_resources)      # while this run holds its own
    t0 = time.monotonic()
    result = fn(*args)
    return dict(result=result, source=identity()["source"], host=socket.gethostname(),
                worker=worker.address, seconds=time.monotonic() - t0, resources_free=free)


class DaskPool:
    """Runs as Dask tasks, one each, results in the order they finish (``as_completed``)."""
    remote = True          # a worker may be another machine: runs ship their inputs, not paths

    def __init__(self, client):
        self.client = client
        self.source = identity()["source"]
        # (run, worker, seconds, the worker's resources left free while the run ran), as they came back
        self.timings: list[tuple[Run, str, float, dict]] = []

    def _slots(self) -> float:
        info = self.client.scheduler_info()["workers"]
        return sum(w.get("resources", {}).get(MAVLINK_RESOURCE, 0) for w in info.values())

    def map_unordered(self, runs: list[Run]) -> Iterator[tuple[Run, Any]]:
        from dask.base import tokenize
        from distributed import as_completed
        if any(r.resources for r in runs) and not self._slots():
            raise ClusterError(f"no Dask worker offers the {MAVLINK_RESOURCE} resource these runs need; start "
                               f"workers with `dask worker ADDRESS --nthreads 1 --resources {MAVLINK_RESOURCE}=K` "
                               f"(K: runs at once, as many as the worker's cores)")
        futures = {}
        for run in runs:
            # the key names the run for the dashboard; its token is the run's inputs and the source,
            # so two clients asking for the same run of the same code share one task
            fn_name = f"{getattr(run.fn, '__module__', '')}.{getattr(run.fn, '__qualname__', repr(run.fn))}"
            key = f"{run.prefix}-{tokenize(fn_name, repr(run.args), self.source)}"
            fut = self.client.submit(_task, run.fn, run.args, key=key, resources=run.resources, retries=RETRIES,
                                     priority=run.priority)
            futures[fut] = run
        failures = []
        try:
            # with_results: results are gathered in batches as they finish, not one round trip each
            for fut, out in as_completed(futures, with_results=True, raise_errors=False):
                run = futures[fut]
                if fut.status != "finished":
                    failures.append((run, fut.exception()))
                    continue
                fut.release()
                if out["source"] != self.source:
                    raise ClusterError(f"{run.label}: came back from {out['host']}, whose source is {out['source']}, "
                                       f"not this client's {self.source}: a worker from other source joined; "
                                       "stop it (results so far are kept)")
                self.timings.append((run, out["worker"], out["seconds"], out["resources_free"]))
                yield run, out["result"]
        finally:
            self.client.cancel([f for f in futures if not f.done()])
        if failures:
            raise RunsFailed(failures)
