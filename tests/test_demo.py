"""The demo's progress thread reads the service's published status, never its live state (issue 13)."""

import json
from types import SimpleNamespace

from groundstation.tools import demo
from groundstation.shell.service import Service, ServiceConfig


class OnceEvent:
    """stop.wait(): not yet the first time (one progress line), then stop."""

    def __init__(self):
        self.calls = 0

    def wait(self, _timeout):
        self.calls += 1
        return self.calls > 1


class Mutating:
    """A vehicle whose every attribute read lets the service loop add another aircraft, as the
    loop does between two bytecodes of a thread iterating the dict."""

    def __init__(self, vehicles):
        self._vehicles = vehicles

    def __getattr__(self, name):
        self._vehicles[(0, len(self._vehicles) + 1)] = Mutating(self._vehicles)
        return SimpleNamespace(holding=False, summary=lambda: {})


def status(tracks):
    return {"time": 0.0, "uptime_s": 10.0, "ticks": 10, "tracks": tracks, "links": []}


def test_progress_survives_the_loop_changing_the_vehicles(tmp_path):
    path = tmp_path / "status.json"
    path.write_text(json.dumps(status([
        {"sysid": 1, "guided": {"holding": True, "interventions": 2}, "min_separation_m": 31.5},
        {"sysid": 2, "guided": {"holding": False, "interventions": 1}},
        {"sysid": 99, "name": "ADS-B traffic"}])))
    vehicles = {}
    vehicles[(0, 1)] = Mutating(vehicles)
    svc = SimpleNamespace(cfg=SimpleNamespace(status=str(path)), vehicles=vehicles, interventions_log=[])
    lines = []
    # iterating svc.vehicles here raised "dictionary changed size during iteration"
    demo._progress(svc, OnceEvent(), 120.0, lines.append)
    assert len(lines) == 1
    assert "2 aircraft, 1 in GUIDED, 3 interventions, closest approach so far 32 m" in lines[0]
    assert len(vehicles) == 1                     # the live service was never read


def test_progress_before_the_first_status(tmp_path):
    svc = SimpleNamespace(cfg=SimpleNamespace(status=str(tmp_path / "none.json")), vehicles={})
    lines = []
    demo._progress(svc, OnceEvent(), 120.0, lines.append)
    assert "waiting" in lines[0]
    (tmp_path / "half.json").write_text('{"tracks": [')           # never seen (os.replace), but harmless
    assert demo.read_status(tmp_path / "half.json") is None


def test_progress_line_prefers_the_services_count():
    st = status([{"sysid": 1, "guided": {"holding": False, "interventions": 1}}])
    assert "1 interventions" in demo.progress_line(st, 5.0, 60.0)
    assert "4 interventions" in demo.progress_line({**st, "interventions": 4}, 5.0, 60.0)


def test_progress_line_reads_what_the_service_writes(tmp_path):
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], status=str(tmp_path / "s.json")))   # never opened
    svc.started = 0.0
    svc.write_status(1.0)
    line = demo.progress_line(demo.read_status(tmp_path / "s.json"), 1.0, 60.0)
    assert "0 aircraft, 0 in GUIDED, 0 interventions, closest approach so far -" in line


def test_the_demo_scores_only_its_own_duration_of_a_fleet_that_flew_on():
    from groundstation.tools.demo import within
    truth = {"encounters": [{"t": 10.0, "collision": False}, {"t": 20.0, "collision": True},
                            {"t": 130.0, "collision": True}],
             "per_plane": [{"reached_at": [5.0, 119.0, 121.0]}, {"reached_at": [140.0]}],
             "positions": [{"t": 0.0, "mode": ["AUTO", "AUTO"]}, {"t": 145.0, "mode": ["AUTO", "GUIDED"]}],
             "conflicts": 3, "collisions": 2, "waypoints": 4}
    w = within(truth, 120.0)
    assert (w["waypoints"], w["conflicts"], w["collisions"]) == (2, 2, 1)
    assert w["final_modes"] == ["AUTO", "GUIDED"]
