"""Experiments on a Dask cluster (issue 16): a LocalCluster of two single-threaded worker
processes on loopback (any free ports), a small matrix through it, against the same runs here.

What must hold: the rows are the local run's, exactly; both workers took runs; each run is kept
once in runs.jsonl and a second pass resumes without flying anything; the client refuses a
worker from other source; a sweep writes one folder and table per point. The MAVLink test
(e2e: fleet and service processes on the worker's loopback) checks that a run's files come back
from the worker and that it held the MAVLINK resource.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="the dask extra is not installed (pip install -e '.[dask]')")

from groundstation.avoid.params import PAPER                      # noqa: E402
from simlink import cli  # noqa: E402
from simlink.experiments import cluster, experiment, link_experiment  # noqa: E402
from simlink.experiments.runs import Local, Run, RunLog, RunsFailed, carry_out, parse_sweeps, sweep_points  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MATRIX = REPO / "missions" / "matrix"
COURSES = [MATRIX / "apf_4_500m_1.course", MATRIX / "apf_8_500m_1.course"]


@pytest.fixture(scope="module")
def pool():
    """One LocalCluster of two workers for the module, closed even when a test fails."""
    with cluster.connect("local:2", quiet=True) as p:
        yield p


def test_a_matrix_through_two_dask_workers_is_the_local_matrix_and_resumes(pool, tmp_path):
    modes = ["none", "tuned"]
    here = experiment.run_matrix(COURSES, modes, PAPER, progress=False, where=Local(1))
    there = experiment.run_matrix(COURSES, modes, PAPER, progress=False, where=pool, out=tmp_path)
    assert there == here                                   # every field
    assert [(r.course, r.avoidance) for r in there] == [(c.stem, m) for c in COURSES for m in modes]  # run order
    assert len({w for _, w, _, _ in pool.timings}) == 2, pool.timings   # both workers flew runs
    assert all(free == {"MAVLINK": 1} for *_, free in pool.timings)    # in-process runs hold no slot
    lines = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert sorted((d["course"], d["avoidance"]) for d in map(json.loads, lines)) == \
        sorted((r.course, r.avoidance) for r in here)       # one line per run, none twice
    pool.timings.clear()
    again = experiment.run_matrix(COURSES, modes, PAPER, progress=False, where=pool, out=tmp_path)
    assert again == here and pool.timings == []             # resumed: nothing flew
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == len(lines)


def test_the_client_refuses_workers_running_other_source(pool):
    mine = dict(cluster.identity(), source="0" * 16)
    with pytest.raises(cluster.ClusterError, match=r"(?s)2 of 2 Dask worker\(s\) run other code.*same commit"):
        cluster.check_workers(pool.client, mine)
    assert cluster.check_workers(pool.client) == 2          # the real identity matches


def test_a_worker_that_cannot_report_is_named():
    errors, _ = cluster.compare(cluster.identity(), {"tcp://10.0.0.9:4000": ModuleNotFoundError("simlink")})
    assert errors and "tcp://10.0.0.9:4000" in errors[0] and "installed" in errors[0]


def test_a_sweep_on_dask_writes_one_folder_and_table_per_point(tmp_path, capsys):
    courses = tmp_path / "courses"                          # one small course: two points, two runs
    courses.mkdir()
    (courses / COURSES[1].name).write_text(COURSES[1].read_text())
    out = tmp_path / "sweep"
    code = cli.main(["experiment", "--courses", str(courses), "--modes", "paper", "--no-plots", "--no-progress",
                     "--dask", "local:2", "--sweep", "alpha=4,8", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "dashboard http://127.0.0.1:" in text
    assert "== alpha=4 ==" in text and "== alpha=8 ==" in text
    tables = set()
    for value in ("4", "8"):
        rows = json.loads((out / f"alpha={value}" / "results.json").read_text())["runs"]
        want = experiment.run_matrix(COURSES[1:], ["paper"], PAPER.with_overrides([f"alpha={value}"]),
                                     progress=False, where=Local(1))
        assert [experiment.Row(**r) for r in rows] == want
        tables.add((out / f"alpha={value}" / "table.md").read_text())
    assert len(tables) == 2                                 # the swept value reached the runs (paper
    #                                                         mode on this course: 137 / 15 / 1 at 4, 100 / 0 / 0 at 8)


def test_sweeps_are_checked_and_crossed():
    assert sweep_points(parse_sweeps(["alpha=4,6", "gamma=1,2"])) == [
        ["alpha=4", "gamma=1"], ["alpha=4", "gamma=2"], ["alpha=6", "gamma=1"], ["alpha=6", "gamma=2"]]
    assert sweep_points([]) == [[]]
    for bad, why in (("alpha", "NAME=V1"), ("nosuch=1,2", "NAME one of"), ("alpha=x", "not a float"),
                     ("alpha=1,1", "twice")):
        with pytest.raises(ValueError, match=why):
            parse_sweeps([bad])
    with pytest.raises(ValueError, match="swept twice"):
        parse_sweeps(["alpha=1", "alpha=2"])


def _row_key(r):
    return (r.course, r.avoidance)


def test_runs_jsonl_keeps_one_row_per_run_and_survives_a_cut_line(tmp_path):
    rows = experiment.run_matrix(COURSES[:1], ["none"], PAPER, progress=False, where=Local(1))
    log = RunLog(tmp_path, lambda d: experiment.Row(**d), _row_key, {"a": 1})
    assert log.append(rows[0]) and not log.append(rows[0])     # a run that came back twice
    path = tmp_path / "runs.jsonl"
    assert len(path.read_text().splitlines()) == 1
    with open(path, "a") as fh:
        fh.write('{"course": "cut off mid-wri')                  # interrupted while writing
    log = RunLog(tmp_path, lambda d: experiment.Row(**d), _row_key, {"a": 1})
    assert list(log.done.values()) == rows and path.read_text().endswith("\n")
    # other settings: the old runs are set aside, not mixed in
    log = RunLog(tmp_path, lambda d: experiment.Row(**d), _row_key, {"a": 2})
    assert log.done == {} and not path.exists() and len(list(tmp_path.glob("runs-*.jsonl"))) == 1


def test_experiment_json_records_the_libraries_and_cpu_and_another_machine_resumes(tmp_path, monkeypatch):
    import numpy
    from simlink.experiments import cluster
    rows = experiment.run_matrix(COURSES[:1], ["none"], PAPER, progress=False, where=Local(1))
    log = RunLog(tmp_path, lambda d: experiment.Row(**d), _row_key, {"a": 1})
    log.append(rows[0])
    rt = json.loads((tmp_path / "experiment.json").read_text())["runtime"]
    assert len(rt) == 1 and rt[0]["numpy"] == numpy.__version__ and rt[0]["simd"]["baseline"]
    # another machine's libraries: the runs are resumed (not set aside) and both are recorded
    other = {**cluster.runtime(), "numpy": "0.0-other"}
    monkeypatch.setattr(cluster, "runtime", lambda: other)
    log = RunLog(tmp_path, lambda d: experiment.Row(**d), _row_key, {"a": 1})
    assert list(log.done.values()) == rows
    rt = json.loads((tmp_path / "experiment.json").read_text())["runtime"]
    assert [r["numpy"] for r in rt] == [numpy.__version__, "0.0-other"]


def _boom(x):
    if x == 2:
        raise OSError("no port")
    return x


@pytest.mark.parametrize("where", ["here", "dask"])
def test_a_failed_run_is_reported_and_the_others_are_kept(where, request):
    pool = Local(2) if where == "here" else request.getfixturevalue("pool")
    runs = [Run((x,), None, _boom, (x,), label=f"run {x}") for x in range(4)]
    got = []
    with pytest.raises(RunsFailed, match="run 2: OSError: no port"):
        for run, result in pool.map_unordered(runs):
            got.append(result)
    assert sorted(got) == [0, 1, 3]


@pytest.mark.e2e
def test_a_mavlink_run_on_dask_holds_a_slot_and_brings_its_files_back(pool, tmp_path):
    course = REPO / "missions" / "demo_8_500m.course"
    pool.timings.clear()
    rows = link_experiment.matrix([(course, 8, 500)], [0], [0.0], tmp_path, speed=10.0, duration=40.0,
                                  progress=False, compensation=(True,), where=pool)
    (r,) = rows
    assert (r.course, r.compensation) == (course.name, True)
    assert [free for *_, free in pool.timings] == [{"MAVLINK": 0}]    # its worker's one slot, held
    d = tmp_path / "runs" / link_experiment.run_tag(course.stem, 0, 0.0, True)
    truth = json.loads((d / "truth.json").read_text())                 # the worker's files, here
    assert truth["waypoints"] == r.waypoints
    assert all(p["distance_m"] > 0 for p in truth["per_plane"])        # the fleet flew
    assert r.rtt_s is not None and r.commands_sent > 0, (d / "service.out").read_text()[-2000:]
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == 1


@dataclass
class Done:
    x: int
    pid: int


def _held(x: int, flags: str) -> Done:
    """A run that says it started (its worker's pid) and waits for the test's go."""
    import os
    import time
    Path(flags, f"started-{x}-{os.getpid()}").touch()
    while not Path(flags, "go").exists():
        time.sleep(0.05)
    return Done(x, os.getpid())


def test_a_worker_killed_mid_run_loses_no_run_and_counts_none_twice(tmp_path):
    import os
    import signal
    import time
    flags = tmp_path / "flags"
    flags.mkdir()
    runs = [Run((x,), tmp_path, _held, (x, str(flags)), label=f"run {x}") for x in range(4)]
    log = RunLog(tmp_path, lambda d: Done(**d), lambda r: (r.x,), {"test": "kill"})
    with cluster.connect("local:2", quiet=True) as pool:
        def kill_one_then_go():
            deadline = time.monotonic() + 30
            while not list(flags.glob("started-*")) and time.monotonic() < deadline:
                time.sleep(0.05)
            victim = int(sorted(flags.glob("started-*"))[0].name.split("-")[2])
            os.kill(victim, signal.SIGKILL)             # its run is in the middle
            time.sleep(0.5)
            (flags / "go").touch()
            return victim

        import threading
        killed = []
        t = threading.Thread(target=lambda: killed.append(kill_one_then_go()))
        t.start()
        rows = carry_out(runs, {tmp_path: log}, pool, progress=False)
        t.join()
    (victim,) = killed
    assert sorted(r.x for r in rows.values()) == [0, 1, 2, 3]
    assert victim not in {r.pid for r in rows.values()}     # the killed run finished elsewhere
    started = {int(p.name.split("-")[1]) for p in flags.glob("started-*") if p.name.endswith(f"-{victim}")}
    assert started                                           # and it had started on the victim
    lines = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert sorted(d["x"] for d in lines) == [0, 1, 2, 3]     # once each


def test_bad_dask_addresses_and_flags_are_clear_errors(tmp_path, capsys):
    assert cluster.parse_address("local:3") == ("local", 3)
    assert cluster.parse_address("tcp://10.0.0.5:8786") == ("scheduler", None)
    for bad in ("local:0", "local:two", "nowhere"):
        with pytest.raises(cluster.ClusterError, match="--dask"):
            cluster.parse_address(bad)
    args = ["experiment", "--courses", str(MATRIX), "--no-plots", "--no-progress", "--out", str(tmp_path)]
    assert cli.main(args + ["--dask", "local:0"]) == 1
    assert "expected local:N" in capsys.readouterr().err
    assert cli.main(args + ["--dask", "local:2", "--jobs", "2"]) == 1
    assert "MAVLINK resource" in capsys.readouterr().err
    assert cli.main(args + ["--sweep", "alpha=4,x"]) == 1
    assert "--sweep 'alpha=x'" in capsys.readouterr().err
    assert not (tmp_path / "runs.jsonl").exists()                 # nothing flew
