"""One test per rule of CSSE11-03 section 4.3, against geometry worked out by hand.

Frame: metres east (x) and north (y); bearings are compass degrees. The emitter U_k sits at
the origin heading north unless a test says otherwise.
"""

import math

import numpy as np
import pytest

from groundstation.avoid import apf
from groundstation.avoid.fleet import Fleet
from groundstation.avoid.params import PAPER as P

FAR = 5000.0


def fleet(*planes):
    """planes: (x, y, heading, wx, wy)."""
    a = np.array(planes, dtype=float)
    return Fleet.make(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4])


def rep(d: apf.Decision, row: int) -> float:
    return float(np.hypot(*d.f_rep[row]))


# --- 4.3.1 field extent -------------------------------------------------------------------
def test_field_is_longer_ahead_than_behind():
    assert apf.field_extent(0.0, P) == pytest.approx(5 * 11.176 * 2.0)        # 111.76 m
    assert apf.field_extent(180.0, P) == pytest.approx(5 * 11.176 * 1.25)     # 69.85 m
    assert apf.field_extent(90.0, P) == pytest.approx(5 * 11.176 * 1.625)


@pytest.mark.parametrize("y, inside", [(111.0, True), (112.5, False), (-69.0, True), (-70.5, False)])
def test_no_force_beyond_d_fmax(y, inside):
    # U_i straight ahead of (or behind) U_k, flying east to a waypoint far east
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, y, 90, FAR, y)), None, P)
    assert bool(d.n_emitters[1] == 1) is inside
    assert bool(rep(d, 1) > 0) is inside


# --- 4.3.1 failsafe ---------------------------------------------------------------------------
def test_failsafe_inside_27_94_m():
    assert P.d_failsafe == pytest.approx(27.94)
    # U_i 27 m ahead, flying the same way: failsafe 9999, felt from behind at half
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 27.0, 0, 0, FAR)), None, P)
    assert rep(d, 1) == pytest.approx(9999 * 0.5)
    # just outside it the force is linear: 80 * 1.5 * (111.76 - 28.5) / 20, felt at half
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 28.5, 0, 0, FAR)), None, P)
    assert rep(d, 1) == pytest.approx(80 * 1.5 * (111.76 - 28.5) / 20 * 0.5)


# --- 4.3.1 felt force -------------------------------------------------------------------------
def test_push_from_behind_is_felt_at_half():
    r = 80 * 1.5 * (111.76 - 50.0) / 20                                      # 370.56
    ahead = apf.step(fleet((0, 0, 0, 0, FAR), (0, 50, 0, 0, FAR)), None, P)   # U_k behind U_i
    facing = apf.step(fleet((0, 0, 0, 0, FAR), (0, 50, 180, 0, -FAR)), None, P)  # U_k ahead of U_i
    assert rep(ahead, 1) == pytest.approx(r * 0.5)
    assert rep(facing, 1) == pytest.approx(r * 1.0)


# --- 4.3.2 deadlock ---------------------------------------------------------------------------
def test_head_on_deadlock_turns_15_degrees_right():
    # head-on, each one's waypoint behind the other: attraction and repulsion cancel exactly
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 60, 180, 0, -FAR)), None, P)
    assert d.deadlock.tolist() == [True, True]
    assert d.turn.tolist() == pytest.approx([15.0, 15.0])
    assert d.bearing.tolist() == pytest.approx([15.0, 195.0])


def test_no_deadlock_when_not_exactly_opposed():
    # U_k's waypoint straight ahead (its own deadlock), U_i's off to the side: not U_i's
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 60, 180, 30, -FAR)), None, P)
    assert d.deadlock.tolist() == [True, False]


# --- 4.3.3 right-hand rule ----------------------------------------------------------------------
def test_traffic_from_the_right_makes_ui_pass_behind():
    # U_i at the origin flying north; U_k ahead-right at (60, 60) flying west, across U_i's path.
    # U_i is on U_k's left (theta = -45) and the raw repulsion points 225 deg (turn left, in
    # front of U_k); mirrored across U_i's bearing it points 135 deg, so U_i turns right.
    ui, uk = (0, 0, 0, 0, FAR), (60, 60, 270, -FAR, 60)
    d = apf.step(fleet(ui, uk), None, P)
    assert d.mirrored[0] == 1
    assert d.turn[0] == pytest.approx(22.5)
    # the mirrored force, by hand: r = 80 * (1.25 + 0.25 cos 45) * (d_fmax - 84.85) / 20
    dist = math.hypot(60, 60)
    dfmax = 55.88 * (1.625 + 0.375 * math.cos(math.radians(45)))
    s = 80 * (1.25 + 0.25 * math.cos(math.radians(45))) * (dfmax - dist) / 20 * (0.75 - 0.25 * math.cos(math.radians(-135)))
    assert d.f_rep[0] == pytest.approx([s * math.sin(math.radians(135)), s * math.cos(math.radians(135))])


def test_exception_a_waypoint_to_the_left_and_nearly_parallel():
    # U_k at (60, 30) flying north: U_i is behind-left of it (theta = -116.6 < -90)
    uk = (60, 30, 0, 60, FAR)
    left = apf.step(fleet((0, 0, 0, -FAR, 100), uk), None, P)      # U_i's waypoint to its left
    right = apf.step(fleet((0, 0, 0, FAR, 100), uk), None, P)      # ... to its right
    assert left.mirrored[0] == 0
    assert right.mirrored[0] == 1


def test_exception_b_passing_in_front_is_kept_when_safe():
    # U_i nearly dead ahead-left of U_k (theta = -6.3) flying east across its path: U_i reaches
    # the crossing (0, 90) after 10 m, U_k after 90 m: an 80 m lead, so no right turn is forced.
    safe = apf.step(fleet((0, 0, 0, 0, FAR), (-10, 90, 90, FAR, 90)), None, P)
    assert safe.mirrored[1] == 0
    # 10 m against 30 m: a 20 m lead is under d_front_margin (27.94 m): pass behind
    unsafe = apf.step(fleet((0, 0, 0, 0, FAR), (-10, 30, 90, FAR, 30)), None, P)
    assert unsafe.mirrored[1] == 1


def test_rule_does_not_apply_to_traffic_on_the_right_of_the_emitter():
    # mirror image of the first case: U_i on U_k's right (theta > 0): nothing is mirrored
    d = apf.step(fleet((0, 0, 0, 0, FAR), (-60, 60, 90, FAR, 60)), None, P)
    assert d.mirrored[0] == 0


# --- 4.3.4 priorities ---------------------------------------------------------------------------
def test_priority_aircraft_ignores_lower_priority():
    # U_i 30 m from its waypoint (priority); U_k 40 m behind it, far from its own
    d = apf.step(fleet((0, 40, 0, 0, 70), (0, 0, 0, 0, FAR)), None, P)
    assert d.priority.tolist() == [True, False]
    assert d.n_emitters[0] == 0          # ignores U_k
    assert d.n_emitters[1] == 1          # U_k still feels U_i


def test_priority_field_is_expanded_1_2_times():
    # U_k 120 m ahead of U_i: beyond 111.76 m, within 1.2 * 111.76 = 134.1 m
    with_pri = apf.step(fleet((0, 0, 0, 0, 30), (0, 120, 90, FAR, 120)), None, P)
    without = apf.step(fleet((0, 0, 0, 0, FAR), (0, 120, 90, FAR, 120)), None, P)
    assert with_pri.priority[0] and not without.priority[0]
    assert with_pri.n_emitters[1] == 1
    assert without.n_emitters[1] == 0


def test_higher_priority_is_felt_by_lower_priority():
    # both have priority; U_k (row 1) is closer to its waypoint, so U_i feels it and not back
    d = apf.step(fleet((0, 40, 0, 0, 80), (0, 0, 0, 0, 10)), None, P)
    assert d.priority.all()
    assert d.n_emitters[0] == 1
    assert d.n_emitters[1] == 0


# --- 4.3.5 looping ------------------------------------------------------------------------------
def test_loop_makes_waypoint_repulsive_until_beyond_d_loopmax():
    assert P.r_turn == pytest.approx(28.46, abs=0.01)
    assert P.d_loopmax == pytest.approx(2 * 28.4615 - 12, abs=0.01)
    # heading north, waypoint 20 m to the right: the loop centre (28.64 m at 101.25 deg) is
    # 9.8 m from it, inside r_unreachable (16.46 m): the waypoint repels, the aircraft turns left
    d = apf.step(fleet((0, 0, 0, 20, 0)), None, P)
    assert d.looping[0]
    assert d.turn[0] == pytest.approx(-22.5)
    # still within d_loopmax, no longer a max-rate turn: it stays repulsive
    d2 = apf.step(fleet((0, 0, 0, 5, 40)), d.state(), P)
    assert d2.looping[0]
    fresh = apf.step(fleet((0, 0, 0, 5, 40)), None, P)
    assert not fresh.looping[0]
    # beyond d_loopmax it is attractive again
    d3 = apf.step(fleet((0, 0, 0, 0, 46)), d2.state(), P)
    assert not d3.looping[0]
    assert d3.turn[0] == pytest.approx(0.0)


def test_no_loop_when_waypoint_is_reachable():
    # waypoint 40 m ahead-right: the turn asked is small, and the waypoint far from the centre
    d = apf.step(fleet((0, 0, 0, 10, 40)), None, P)
    assert not d.looping[0]


# --- 4.3.1 turn limit ---------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["none", "paper"])
def test_turn_is_clamped_to_22_5_degrees(mode):
    d = apf.step(fleet((0, 0, 0, 1000, -1000), (2000, 0, 0, 2000, FAR)), None, P, mode)
    assert d.turn[0] == pytest.approx(22.5)
    assert d.bearing[0] == pytest.approx(22.5)
    d = apf.step(fleet((0, 0, 10, -1000, 10)), None, P, mode)
    assert d.turn[0] == pytest.approx(-22.5)


def test_small_turn_snaps_onto_the_waypoint_bearing():
    d = apf.step(fleet((0, 0, 0, 100, 1000)), None, P, "none")
    assert d.bearing[0] == pytest.approx(math.degrees(math.atan2(100, 1000)))


def test_none_mode_ignores_traffic():
    d = apf.step(fleet((0, 0, 0, 0, FAR), (0, 20, 180, 0, -FAR)), None, P, "none")
    assert d.turn.tolist() == [0.0, 0.0]
    assert not d.repelled.any()


def test_traffic_that_is_not_controlled_emits_but_is_not_steered():
    f = fleet((0, 0, 0, 0, FAR), (0, 50, 180, 0, -FAR))
    f.controlled[1] = False
    d = apf.step(f, None, P)
    assert d.n_emitters[0] == 1 and d.n_emitters[1] == 0
    assert d.turn[1] == 0.0


def test_uncertainty_pad_widens_an_emitters_field():
    f = fleet((0, 0, 0, 0, FAR), (0, 120, 90, FAR, 120))
    assert apf.step(f, None, P).n_emitters[1] == 0
    f.pad[0] = 10.0
    assert apf.step(f, None, P).n_emitters[1] == 1


def test_unknown_mode_is_an_error():
    from groundstation.avoid import policy
    with pytest.raises(ValueError, match="unknown avoidance mode"):
        policy.step(fleet((0, 0, 0, 0, FAR)), None, P, "magic")
    with pytest.raises(ValueError, match="unknown field"):
        apf.step(fleet((0, 0, 0, 0, FAR)), None, P, "coordinated")     # policy.step dispatches it
