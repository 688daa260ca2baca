"""Ensembles (simlink score/experiment --jitter SIGMA --copies K): perturbed copies of every
course, and the spread per cell across the copies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from groundstation.avoid import geo
from groundstation.avoid.params import PAPER
from groundstation.shell import course as course_mod
from simlink import cli
from simlink.experiments import ensemble, experiment
from simlink.world import sim

HOLDOUT = Path(__file__).resolve().parents[1] / "missions" / "holdout17"


def _offsets(a: course_mod.Course, b: course_mod.Course) -> np.ndarray:
    s = geo.sphere(geo.ORIGINAL_EARTH_RADIUS)
    return np.array([float(geo.distance(a.routes[p].start[0], a.routes[p].start[1],
                                        b.routes[p].start[0], b.routes[p].start[1], s)) for p in a.plane_ids])


def test_a_copy_moves_only_the_starts_by_about_sigma_and_is_the_same_every_time():
    c = course_mod.load(sorted(HOLDOUT.glob("*_32_*.course"))[0])
    one, again, other = ensemble.jittered(c, 5.0, 0, 1), ensemble.jittered(c, 5.0, 0, 1), ensemble.jittered(c, 5.0, 0, 2)
    assert [one.routes[p].start for p in c.plane_ids] == [again.routes[p].start for p in c.plane_ids]
    assert [one.routes[p].start for p in c.plane_ids] != [other.routes[p].start for p in c.plane_ids]
    assert ensemble.jittered(c, 5.0, 1, 1).routes[0].start != one.routes[0].start          # the seed counts
    for p in c.plane_ids:
        assert np.array_equal(one.routes[p].waypoints, c.routes[p].waypoints)
        assert one.routes[p].start[2] == c.routes[p].start[2]
    d = _offsets(c, one)
    # the distance of a 2-D normal offset of sigma 5 m: Rayleigh, mean 5 * sqrt(pi / 2) = 6.3 m
    assert 4.0 < d.mean() < 8.5 and d.min() > 0.0, d
    assert ensemble.base_and_copy(one.name) == (c.name, 1) and ensemble.base_and_copy(c.name) == (c.name, None)


def test_a_copy_survives_the_course_file_it_travels_as():
    c = course_mod.load(sorted(HOLDOUT.glob("*_8_*.course"))[0])
    texts = experiment.course_texts([sorted(HOLDOUT.glob("*_8_*.course"))[0]], (1.0, 3, 7))
    assert sorted(texts) == [f"{c.name}~j1s7c{k}.course" for k in range(3)]
    back = course_mod.parse(texts[f"{c.name}~j1s7c2.course"], f"{c.name}~j1s7c2.course")
    want = ensemble.jittered(c, 1.0, 7, 2)
    assert back.name == want.name
    # the file keeps 6 decimals of a degree: 0.1 m
    assert _offsets(back, want).max() < 0.2


def test_the_ensemble_table_is_each_copys_sum_over_the_courses_spread_over_the_copies(capsys):
    paths = sorted(HOLDOUT.glob("*_4_500m_*.course"))[:2]
    assert cli.main(["score", *map(str, paths), "--avoidance", "none", "--jitter", "3", "--copies", "3", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 6
    # each copy flown here by the 1 Hz world: the same figures, per copy
    sums = []
    for k in range(3):
        per = [sim.score(ensemble.jittered(course_mod.load(p), 3.0, 0, k), "none", PAPER) for p in paths]
        sums.append([sum(r.waypoints for r in per), sum(r.conflicts for r in per), sum(r.collisions for r in per)])
        for p, r in zip(paths, per):
            got = next(x for x in rows if x["course"] == f"{Path(p).stem}~j3s0c{k}")
            assert (got["waypoints"], got["conflicts"], got["collisions"]) == (r.waypoints, r.conflicts, r.collisions)
    sums = np.array(sums)
    table = ensemble.table([experiment.Row(**r) for r in rows])
    total = next(line for line in table.splitlines() if line.startswith("| total"))
    for i in range(3):
        assert ensemble.spread(sums[:, i]) in total, (total, sums)
    assert len({tuple(s) for s in sums}) > 1 or sums[:, 1].max() == 0, "the copies should differ somewhere"
    assert ensemble.spread(np.array([19266.0, 19462.0, 19300.0, 19293.0])) == "19330.2 [19266-19462]"
    assert ensemble.spread(np.array([0.0, 0.0])) == "0 [0-0]"


def test_bad_jitter_is_a_clear_error(capsys, tmp_path):
    path = sorted(HOLDOUT.glob("*_4_500m_*.course"))[0]
    assert cli.main(["score", str(path), "--jitter", "-1"]) == 1
    assert "--jitter must be a positive" in capsys.readouterr().err
    assert cli.main(["score", str(path), "--jitter", "1", "--duration", "100"]) == 1
    assert "no --duration" in capsys.readouterr().err
