"""The operator's alerts (groundstation/avoid/alerts.py): levels, hysteresis, dwell; the decision log's
records; the core's COLLISION and STATUSTEXT for a forwarded GCS."""

from __future__ import annotations

import json

import pytest

from groundstation.shell import decision_log as decisions
from groundstation.avoid.alerts import TRANSITIONS, AlertBoard, Edge, Level, Measure, PairAlert, assess, raw_level, thresholds
from groundstation.avoid.params import PAPER

P = PAPER


def m(range_m, t_cpa, miss, speed=11.176, commanding=False):
    return Measure((1, 2), range_m, t_cpa, miss, 0.0, speed, commanding)


def test_levels_from_miss_and_time():
    assert raw_level(m(500, 30, 5), P) is Level.NONE            # too far off in time
    assert raw_level(m(300, 15, 40), P) is Level.ADVISORY        # near miss within 20 s
    assert raw_level(m(200, 8, 10), P) is Level.WARNING          # inside the conflict zone within 10 s
    assert raw_level(m(200, 8, 10, commanding=True), P) is Level.RESOLUTION
    assert raw_level(m(20, 0, 20), P) is Level.WARNING           # inside it now, opening
    assert raw_level(m(300, 15, 200, commanding=True), P) is Level.NONE   # commanding alone is no alert


def test_thresholds_scale_with_speed():
    slow, fast = thresholds(P, 11.176), thresholds(P, 22.0)
    assert slow[Level.WARNING][0] == P.alert_warning_miss_m          # the floor: the conflict zone
    assert fast[Level.WARNING][0] == pytest.approx(2.0 * 22.0)       # seconds of flight beyond it
    assert fast[Level.ADVISORY][0] == pytest.approx(4.0 * 22.0)
    # a 30 m miss: nothing to the Easystar's warning, a warning at 22 m/s
    assert raw_level(m(200, 8, 30), P) is Level.ADVISORY
    assert raw_level(m(200, 8, 30, speed=22.0), P) is Level.WARNING


def test_escalates_at_once_and_steps_down_only_after_the_dwell():
    a = PairAlert((1, 2))
    assert a.update(m(300, 15, 40), 0.0, P) == (Edge.START, Level.ADVISORY)
    assert a.update(m(200, 8, 10), 1.0, P) == (Edge.ESCALATE, Level.WARNING)
    # the geometry clears at once; the alert holds for the dwell, then eases a level at a time
    clear = m(400, 0, 400)
    assert a.update(clear, 2.0, P) == (Edge.KEEP, Level.WARNING)
    assert a.update(clear, 4.0, P) == (Edge.KEEP, Level.WARNING)
    assert a.update(clear, 5.0, P) == (Edge.EASE, Level.ADVISORY)
    assert a.update(clear, 6.0, P) == (Edge.KEEP, Level.ADVISORY)
    assert a.update(clear, 8.5, P) == (Edge.CLEAR, Level.NONE)


def test_hysteresis_holds_a_level_just_outside_its_threshold():
    a = PairAlert((1, 2))
    a.update(m(200, 8, 10), 0.0, P)
    # a miss of 27 m is outside the 24 m warning, inside 24 * 1.25: held however long
    for t in range(1, 20):
        assert a.update(m(150, 6, 27), float(t), P) == (Edge.KEEP, Level.WARNING)
    assert a.update(m(150, 6, 31), 20.0, P)[0] is Edge.KEEP      # below now: the dwell starts
    assert a.update(m(150, 6, 31), 23.0, P) == (Edge.EASE, Level.ADVISORY)


def test_a_flickering_geometry_does_not_flicker_the_alert():
    a = PairAlert((1, 2))
    edges = [a.update(m(200, 8, 10) if t % 2 == 0 else m(400, 0, 400), float(t), P)[0] for t in range(20)]
    assert edges[0] is Edge.START
    assert all(e is Edge.KEEP for e in edges[1:])


def test_the_table_has_no_edge_up_from_none_but_start():
    assert {e for (lv, _), e in TRANSITIONS.items() if lv is Level.NONE} == {Edge.START}
    # only the lowest alert clears; higher ones ease, and nothing steps down without the dwell
    assert {lv for (lv, ev), e in TRANSITIONS.items() if e is Edge.CLEAR} == {Level.ADVISORY}
    assert all(ev.value != "lower" for (_, ev) in TRANSITIONS)


def test_board_reports_cleared_pairs_for_a_while():
    b = AlertBoard(P)
    active, edges, cleared = b.update([m(200, 8, 10)], 0.0)
    assert [a.level for a in active] == [Level.WARNING] and [e.edge for e in edges] == [Edge.START]
    t = 0.0
    while b.pairs:
        t += 1.0
        active, edges, cleared = b.update([], t)
        assert t < 20
    assert edges[-1].edge is Edge.CLEAR and cleared and not active
    _, _, cleared = b.update([], t + P.alert_cleared_report_s + 0.5)
    assert not cleared


def test_assess_head_on():
    # two aircraft 400 m apart head on at 11 m/s: CPA in 400 / 22.35 s, miss 0
    ms = assess([1, 2], [0.0, 0.0], [0.0, 400.0], [0.0, 180.0], [11.176, 11.176], [400.0, 410.0], P)
    assert len(ms) == 1
    (x,) = ms
    assert x.pair == (1, 2) and x.miss_m == pytest.approx(0.0, abs=1e-6)
    assert x.t_cpa_s == pytest.approx(400.0 / 22.352) and x.alt_delta_m == 10.0
    # diverging: CPA now, at the present range
    ms = assess([1, 2], [0.0, 0.0], [0.0, 100.0], [180.0, 0.0], [11.176, 11.176], [400.0, 400.0], P)
    assert ms[0].t_cpa_s == 0.0 and ms[0].miss_m == pytest.approx(100.0)


def test_decision_records_and_log(tmp_path):
    with pytest.raises(ValueError):
        decisions.record(kind="nonsense", t=1.0)
    with pytest.raises(ValueError):
        decisions.record(kind=decisions.INTERVENTION, t=1.0, colour="red")
    r = decisions.record(kind=decisions.INTERVENTION, t=1.0, aircraft=3, intruders=[7], ack="accepted")
    assert list(r) == list(decisions.FIELDS) and r["range_m"] is None
    path = tmp_path / "d.jsonl"
    w = decisions.Writer(path)
    w.write([r, decisions.record(kind=decisions.HAND_BACK, t=2.0, aircraft=3)])
    w.close()
    with open(path, "a") as fh:
        fh.write('{"t": 3.0, "kind": "interv')           # cut short by a crash: skipped
    got = decisions.read(path)
    assert [g["kind"] for g in got] == ["intervention", "hand-back"] and got[0]["intruders"] == [7]
    path.write_text(json.dumps({"t": 1}) + "\n" + json.dumps(r) + "\n")
    with pytest.raises(decisions.DecisionLogError, match=":1:"):
        decisions.read(path)


# ------------------------------------------------------------------------------------------
# the core: a head-on pair against simlink's autopilots (tests/test_station.py's World)
# ------------------------------------------------------------------------------------------
def test_head_on_pair_alerts_escalate_resolve_and_clear_with_collision_and_decisions():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    from groundstation.core.output import FORWARD
    from test_station import World, head_on

    class Watched(World):
        forward: list = []

        def _to_planes(self, sends):
            self.forward += [(self.now, s) for s in sends if s.link == FORWARD]
            super()._to_planes([s for s in sends if s.link != FORWARD])

    a, b = head_on()
    w = Watched([a, b])
    w.forward = []
    levels = []
    w.run(90.0, each_tick=lambda w: levels.append(w.gs.alerting.alerts[0].level.name if w.gs.alerting.alerts else "NONE"))
    # the alert starts as an advisory, escalates through a warning to the resolution while the
    # service steers them apart, then eases and clears: each level in one run, in that order
    runs = [lv for k, lv in enumerate(levels) if k == 0 or levels[k - 1] != lv]
    assert runs == ["NONE", "ADVISORY", "WARNING", "RESOLUTION", "WARNING", "ADVISORY", "NONE"], runs
    col = [(t, s) for t, s in w.forward if s.msg.get_type() == "COLLISION"]
    assert {s.source for _, s in col} == {1, 2}
    assert all(s.msg.id == 3 - s.source for _, s in col)                   # the threat is the other one
    assert all(s.msg.src == mavlink.MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT for _, s in col)
    tl = [s.msg.threat_level for _, s in col if s.source == 1]
    assert mavlink.MAV_COLLISION_THREAT_LEVEL_LOW in tl and mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH in tl
    assert tl[-1] == mavlink.MAV_COLLISION_THREAT_LEVEL_NONE               # the cleared report
    assert any(s.msg.action == mavlink.MAV_COLLISION_ACTION_MOVE_HORIZONTALLY for _, s in col)
    texts = [s.msg.text for _, s in w.forward if s.msg.get_type() == "STATUSTEXT"]
    assert texts[0].startswith("APF advisory 1-2") and texts[-1] == "APF alert clear 1-2", texts
    # the decision log: each aircraft's intervention, acknowledged, then its hand-back, seen done
    d = list(w.gs.book.recent)
    for sysid in (1, 2):
        mine = [r for r in d if r["aircraft"] == sysid]
        first = mine[0]
        assert first["kind"] == "intervention" and first["intruders"] == [3 - sysid]
        assert first["ack"].startswith("accepted (MISSION_ACK)") and first["form"] == "guided-item"
        assert first["range_m"] > 0 and first["miss_m"] is not None and first["t_cpa_s"] is not None
        assert first["target"]["lat"] and first["avoidance"] == "tuned/intervene"
        assert mine[-1]["kind"] == "hand-back" and mine[-1]["ack"].startswith("AUTO seen")
        assert mine[-1]["detail"].endswith("its mission predicted 40 m clear for 20 s")   # no link delay here
        assert any(r["kind"] == "target-change" for r in mine)


def test_a_lost_track_is_a_decision_once():
    from test_station import World, head_on

    a, b = head_on(gap=3000.0)
    w = World([a, b])
    w.run(5.0)
    assert not [r for r in w.gs.book.recent if r["kind"] == "lost-track"]
    del w.planes[2]                     # sysid 2 falls silent
    w.run(8.0)
    lost = [r for r in w.gs.book.recent if r["kind"] == "lost-track"]
    assert [r["aircraft"] for r in lost] == [2], lost
    assert lost[0]["detail"].startswith("no position for") and lost[0]["t"] > 4.5 + w.cfg.lost_timeout
