"""The tuned policy's rules, against geometry worked out by hand, and a scored regression.

Frame: metres east (x) and north (y); bearings are compass degrees; speed d_onesec = 11.176
m/s for everyone. The tuned defaults: a pair is a threat when its predicted miss is under
cpa_d_safe = 44 m and the range will fall under 44 m within cpa_horizon = 3 s.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.avoid import apf
from groundstation.shell import course
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import PAPER as P
from simlink.world import sim

FAR = 5000.0
V = P.d_onesec
MATRIX = Path(__file__).resolve().parents[1] / "missions" / "matrix"


def fleet(*planes):
    """planes: (x, y, heading, wx, wy)."""
    a = np.array(planes, dtype=float)
    return Fleet.make(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4])


def miss(xa, ya, ha, xb, yb, hb):
    """Closest-approach distance of two aircraft flying straight at V."""
    r = np.array([xa - xb, ya - yb])
    v = V * np.array([math.sin(math.radians(ha)) - math.sin(math.radians(hb)),
                      math.cos(math.radians(ha)) - math.cos(math.radians(hb))])
    t = max(0.0, -r @ v / (v @ v))
    return float(np.hypot(*(r + v * t)))


def fly(f: Fleet, bearing: np.ndarray) -> Fleet:
    """One second on the commanded bearings (the simulator snaps onto a bearing within 22.5 deg)."""
    b = np.radians(bearing)
    return Fleet.make(f.x + V * np.sin(b), f.y + V * np.cos(b), bearing, f.wx, f.wy)


def test_head_on_pair_both_turn_right():
    # A at the origin heading north, B 100 m north heading south, each waypoint far behind the
    # other: closing at 2V = 22.35 m/s, miss 0. The range reaches 44 m after (100-44)/22.35 =
    # 2.505 s < 3 s: a threat, urgency 1 - 2.505/3 = 0.165, force 2000 * 0.165 = 330, more than
    # the attraction of 100.
    # Miss 0 < cpa_d_bias: no side to choose by, so each is pushed to its own right.
    f = fleet((0, 0, 0, 0, FAR), (0, 100, 180, 0, -FAR))
    d = apf.step(f, None, P, "tuned")
    assert d.n_emitters.tolist() == [1, 1]
    assert np.hypot(*d.f_rep[0]) == pytest.approx(2000 * (1 - (100 - 44) / (2 * V) / 3))
    assert d.f_rep[0][0] > 0 and abs(d.f_rep[0][1]) < 1e-6      # A pushed east, its right
    assert d.f_rep[1][0] < 0 and abs(d.f_rep[1][1]) < 1e-6      # B pushed west, its right
    assert d.turn.tolist() == [pytest.approx(22.5), pytest.approx(22.5)]
    # and their paths now pass apart: both swung right, so they no longer meet nose to nose
    g = fly(f, d.bearing)
    assert miss(g.x[0], g.y[0], g.heading[0], g.x[1], g.y[1], g.heading[1]) > 10.0


def test_head_on_too_far_feels_nothing():
    # 200 m apart: the range reaches 44 m in (200-44)/22.35 = 7 s, beyond the 3 s horizon
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 200, 180, 0, -FAR)), None, P, "tuned")
    assert d.n_emitters.tolist() == [0, 0]
    assert d.turn.tolist() == [0.0, 0.0]


def test_crossing_pair_widens_its_miss():
    # A (0, -40) heading north, B (50, 0) heading west: relative velocity (V, V), range
    # (-50, -40); CPA after 90/(2V) = 4.03 s with a miss of (-5, 5), 7.07 m. The range falls to
    # 44 m after 1.28 s (< 3 s): a threat. Both are pushed along the miss vector, A to the
    # north-west and B to the south-east: each turns left in its own frame (reciprocity: both
    # turn the same way), and the predicted miss widens.
    f = fleet((0, -40, 0, 0, FAR), (50, 0, 270, -FAR, 0))
    before = miss(0, -40, 0, 50, 0, 270)
    assert before == pytest.approx(5 * math.sqrt(2), rel=1e-6)
    d = apf.step(f, None, P, "tuned")
    assert d.n_emitters.tolist() == [1, 1]
    ua = d.f_rep[0] / np.hypot(*d.f_rep[0])
    assert ua == pytest.approx([-math.sqrt(0.5), math.sqrt(0.5)])          # along the miss vector
    assert d.f_rep[1] == pytest.approx(-d.f_rep[0])                        # equal and opposite
    assert d.turn[0] < 0 and d.turn[1] < 0
    g = fly(f, d.bearing)
    after = miss(g.x[0], g.y[0], g.heading[0], g.x[1], g.y[1], g.heading[1])
    straight = fly(f, f.heading)
    assert miss(straight.x[0], straight.y[0], 0, straight.x[1], straight.y[1], 270) == pytest.approx(before)
    assert after > before + 10.0


def test_an_aircraft_that_will_not_turn_pushes_twice_as_hard():
    """The crossing above with B not ours to command (ADS-B traffic, or one landing): A alone
    must open the miss both would have shared, so B's push on A is tuned_unyielding (2) times
    what it is when B turns too, along the same line; B is given no turn."""
    planes = ((0, -40, 0, 0, FAR), (50, 0, 270, -FAR, 0))
    both = apf.step(fleet(*planes), None, P, "tuned")
    a = np.array(planes, dtype=float)
    alone = apf.step(Fleet.make(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], controlled=[True, False]),
                     None, P, "tuned")
    assert alone.f_rep[0] == pytest.approx(P.tuned_unyielding * both.f_rep[0])
    assert P.tuned_unyielding == 2.0
    assert alone.turn[1] == 0.0
    # (B's own push on a controlled receiver is unchanged by A's being controlled)
    flip = apf.step(Fleet.make(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], controlled=[False, True]),
                    None, P, "tuned")
    assert flip.f_rep[1] == pytest.approx(P.tuned_unyielding * both.f_rep[1])


def test_diverging_pair_feels_nothing():
    # B 30 m behind A, flying the other way: the range opens at 2V; nothing to resolve, even
    # though 30 m is well inside cpa_d_safe (but outside d_failsafe = 27.94 m)
    f = fleet((0, 0, 0, 0, FAR), (0, -30, 180, 0, -FAR))
    d = apf.step(f, None, P, "tuned")
    assert d.n_emitters.tolist() == [0, 0]
    assert np.all(d.f_rep == 0)
    assert d.turn.tolist() == [0.0, 0.0]


def test_failsafe_applies_even_when_diverging():
    # 20 m apart (< d_failsafe) and opening: the failsafe force still pushes them apart
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, -20, 180, 0, -FAR)), None, P, "tuned")
    assert d.n_emitters.tolist() == [1, 1]
    assert np.hypot(*d.f_rep[0]) >= P.f_failsafe * 0.5


def test_loop_fix_flies_straight_and_keeps_the_waypoint():
    # Waypoint (20, 5): 20.6 m away at 76 deg right of the nose. The 1 Hz loop's centre lies
    # 28.64 m off at 101.25 deg, (28.09, -5.59); the waypoint is 13.3 m from it, inside
    # r_unreachable = 16.46 m: a maximum-rate right turn circles it without reaching it.
    f = fleet((0, 0, 0, 20, 5))
    cx, cy = P.r_hexadecagon * math.sin(math.radians(101.25)), P.r_hexadecagon * math.cos(math.radians(101.25))
    assert math.hypot(20 - cx, 5 - cy) < P.r_unreachable
    paper = apf.step(f, None, P, "paper")
    assert paper.looping[0]                                   # the paper makes it repulsive
    d = apf.step(f, None, P, "tuned")
    assert not d.looping[0]
    assert d.turn[0] == 0.0                                   # straight on, not away
    # flown on, the tuned aircraft reaches it; it never treats it as repulsive
    state, g = None, f
    for t in range(40):
        d = apf.step(g, state, P, "tuned")
        state = d.state()
        g = fly(g, d.bearing)
        if math.hypot(g.x[0] - 20, g.y[0] - 5) < P.d_thres:
            break
    else:
        pytest.fail("tuned loop fix never reached the waypoint")
    assert t < 25


def test_tuned_leaves_paper_and_none_alone():
    # the tuned fields are read only in tuned mode
    f = fleet((0, 0, 0, 0, FAR), (0, 100, 180, 0, -FAR), (30, 40, 250, -FAR, 0))
    a = apf.step(f, None, P, "paper")
    b = apf.step(f, None, P.replace(cpa_d_safe=80, q_cpa=1, tuned_tlos=False, tuned_priority=False), "paper")
    assert np.array_equal(a.bearing, b.bearing)


@pytest.mark.parametrize("name", ["apf_4_500m_1", "apf_8_1000m_1"])
def test_tuned_scores_small_matrix_courses_without_collisions(name):
    c = course.load(MATRIX / f"{name}.course")
    r = sim.score(c, "tuned", P)
    assert r.collisions == 0
    assert r.dead == 0
    none = sim.score(c, "none", P, ghost=True)
    # avoidance must not stall the fleet: measured, tuned reaches 89 of the baseline's 90
    # (apf_4_500m_1) and 102 of 103 (apf_8_1000m_1), 99 %; 96 % leaves a margin of about two
    # waypoints over what was measured, where 80 % let a fifth of the fleet's progress go
    assert r.waypoints >= 0.96 * none.waypoints, (r.waypoints, none.waypoints)


def test_two_aircraft_equally_near_their_waypoints_are_ordered_by_row_one_halving_the_others_push():
    """Priority (4.3.4, tuned_priority): a head-on pair, each 30 m from its own waypoint (both
    within d_priority) at exactly the same distance. The order is strict, ties by row: row 0
    ranks higher, so it halves what row 1 pushes it by, and row 1 feels row 0's push whole;
    the mirror-image geometry pushes both alike otherwise (with priority off, equal pushes)."""
    f = fleet((0.0, 0.0, 90.0, 30.0, 5.0), (60.0, 0.0, 270.0, 30.0, -5.0))
    d = apf.step(f, None, P, "tuned")
    push = np.hypot(d.f_rep[:, 0], d.f_rep[:, 1])
    assert d.priority.all() and push[1] > 0
    assert push[0] == pytest.approx(0.5 * push[1], rel=1e-9)
    off = apf.step(f, None, P.replace(tuned_priority=False), "tuned")
    both = np.hypot(off.f_rep[:, 0], off.f_rep[:, 1])
    assert both[0] == pytest.approx(both[1], rel=1e-9) == pytest.approx(push[1], rel=1e-9)
