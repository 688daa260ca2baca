"""A .tlog recorded by ``simlink fleet`` replays to the conflicts and collisions of its truth."""

import json

import pytest

from groundstation.tools import replay
from replay_truth import assert_replay_agrees_with_truth

from .conftest import REPO


def test_fleet_log_replays_to_its_ground_truth(tmp_path, gcs, start_fleet):
    course = REPO / "missions" / "demo_8_500m.course"
    truth_path, log_path = tmp_path / "truth.json", tmp_path / "fleet.tlog"
    fp = start_fleet(course, gcs.url, "--duration", 60, "--speed", 10, "--truth", truth_path, "--tlog", log_path)
    gcs.poll(1.0)                       # nobody answers: every aircraft flies its mission in AUTO
    assert fp.wait(30) == 0, fp.stderr
    truth = json.loads(truth_path.read_text())
    rep, _ = replay.analyse(str(log_path))
    assert rep.log["complete"], rep.log["stopped"]
    assert len(rep.aircraft) == 8
    assert truth["conflicts"] > 0 and truth["collisions"] > 0, "the demo course must have encounters"
    assert_replay_agrees_with_truth(rep, truth)


def _layered_course(path, vertical: float):
    """Two Easystars head-on over one point (plane 0 flying east, plane 1 west), ``vertical`` m
    apart: they meet after about 22 s."""
    from groundstation.avoid import geo
    lat0, lon0 = 32.6045, -85.4880

    def east(m):
        la, lo = geo.destination(lat0, lon0, 90.0 if m >= 0 else 270.0, abs(m))
        return float(la), float(lo)
    alt0, alt1 = 400.0, 400.0 + vertical
    lines = ["#Plane ID\tLatitude\tLongitude\tAltitude", "#Starting waypoints",
             "0\t%.6f\t%.6f\t%.1f" % (*east(-250.0), alt0), "1\t%.6f\t%.6f\t%.1f" % (*east(250.0), alt1), "#Plane ID: 0"]
    lines += ["0\t%.6f\t%.6f\t%.1f" % (*east(m), alt0) for m in (250.0, 600.0)]
    lines += ["#Plane ID: 1"] + ["1\t%.6f\t%.6f\t%.1f" % (*east(m), alt1) for m in (-250.0, -600.0)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.xdist_group("busy")
def test_a_layered_fleet_counts_no_3d_collision_and_its_log_replays_to_that(tmp_path, gcs, start_fleet):
    """Issue 19: the fleet's ground truth and the replay of its log count 3-D beside 2-D."""
    for vertical, collides_3d in ((70.0, False), (0.0, True)):
        course = _layered_course(tmp_path / f"layers{vertical:g}.course", vertical)
        truth_path, log_path = tmp_path / f"truth{vertical:g}.json", tmp_path / f"fleet{vertical:g}.tlog"
        # the kinematic Easystar, which flies level at its course altitude (the fleet's default is arduplane)
        fp = start_fleet(course, gcs.url, "--duration", 40, "--speed", 10, "--truth", truth_path, "--tlog", log_path,
                         "--airframe", "easystar")
        gcs.poll(1.0)
        assert fp.wait(30) == 0, fp.stderr
        truth = json.loads(truth_path.read_text())
        rep, _ = replay.analyse(str(log_path))
        assert truth["collisions"] >= 1 and rep.collisions >= 1          # over one point, seen from above
        assert (truth["collisions_3d"] >= 1) is collides_3d and (rep.collisions_3d >= 1) is collides_3d
        assert truth["conflicts_3d"] == (truth["conflicts"] if collides_3d else 0)
        assert abs(rep.conflicts_3d - truth["conflicts_3d"]) <= 2
