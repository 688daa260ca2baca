"""Prediction toward a known goal with the airframe's turn limit.

The expected end points are hand-worked circle geometry, not the predictor's output: turning
at omega = dtheta_max (rad/s) at speed v traces a circle of radius R = v / omega; after turning
dpsi the aircraft is a chord 2 R sin(dpsi / 2) from where it started, along the bearing
heading0 + dpsi / 2.
"""

import math

import numpy as np
import pytest

from groundstation.avoid import predict
from groundstation.avoid.params import PAPER as P

V = 11.176                                   # Easystar cruise, m/s (25 mph)
OMEGA = math.radians(P.dtheta_max)           # rad/s
R = V / OMEGA                                # turn radius, 28.46 m at 22.5 deg/s


def arc_end(dpsi_deg):
    """(east, north) after turning right by dpsi from heading north at the origin."""
    dpsi = math.radians(dpsi_deg)
    chord = 2 * R * math.sin(dpsi / 2)
    return chord * math.sin(dpsi / 2), chord * math.cos(dpsi / 2)


def fly(*args, step=None):
    kw = {} if step is None else {"step": step}
    return predict.toward_goals(*args, P, **kw)


@pytest.mark.parametrize("step, tol", [
    # with a 1 ms step the Euler integration is the circle to within centimetres
    (0.001, 0.02),
    # the default 0.1 s step turns before it moves, so each step flies the heading half a step
    # (1.125 deg) ahead of the arc's: over the 21.8 m chord that is 21.8 * sin(1.125 deg) =
    # 0.43 m of lateral error, hence 0.5 m
    (None, 0.5),
])
@pytest.mark.parametrize("side", [+1, -1])
def test_two_seconds_of_turning_ends_on_the_circle(step, tol, side):
    # heading north, goal due east (or west) far away: 2 s at 22.5 deg/s turns 45 deg, not 90
    x, y, h = fly([0.0], [0.0], [0.0], [V], [side * 5000.0], [0.0], [2.0], step=step)
    ex, ey = arc_end(2.0 * P.dtheta_max)
    ex *= side                                   # a left turn is the mirror image
    assert h[0] == pytest.approx(45.0 if side > 0 else 315.0, abs=1e-6)
    assert math.hypot(x[0] - ex, y[0] - ey) < tol, ((x[0], y[0]), (ex, ey))
    # the distance from the start is the chord 2 R sin(22.5 deg) = 21.78 m; a slower aircraft
    # (or one that does not move while turning) ends short of it
    assert math.hypot(x[0], y[0]) == pytest.approx(2 * R * math.sin(math.radians(22.5)), abs=tol)


# at the default step the quarter circle's 40.2 m chord is flown 1.125 deg ahead of the arc:
# 40.2 * sin(1.125 deg) = 0.79 m, hence 0.9 m
@pytest.mark.parametrize("step, tol", [(0.001, 0.03), (None, 0.9)])
def test_turn_completes_then_flies_straight_at_the_goal(step, tol):
    # the goal is due east of where the quarter circle ends, (R, R): 4 s turn 90 deg to face
    # it, the fifth second flies V metres straight east. From (1000, -500): only offsets count
    x0, y0 = 1000.0, -500.0
    x, y, h = fly([x0], [y0], [0.0], [V], [x0 + 5000.0], [y0 + R], [5.0], step=step)
    assert h[0] == pytest.approx(90.0, abs=0.5)
    assert math.hypot(x[0] - (x0 + R + V), y[0] - (y0 + R)) < tol, ((x[0], y[0]), (x0 + R + V, y0 + R))


def test_a_turn_across_north_wraps_the_heading():
    # heading 350, goal at bearing 30 far away: one second turns 22.5 deg to 12.5, and the
    # aircraft flies the chord on the mean heading 350 + 11.25 = 1.25 deg
    gx, gy = 5000 * math.sin(math.radians(30)), 5000 * math.cos(math.radians(30))
    x, y, h = fly([0.0], [0.0], [350.0], [V], [gx], [gy], [1.0], step=0.001)
    assert h[0] == pytest.approx(12.5, abs=1e-6)
    chord = 2 * R * math.sin(math.radians(22.5) / 2)
    assert x[0] == pytest.approx(chord * math.sin(math.radians(1.25)), abs=0.01)
    assert y[0] == pytest.approx(chord * math.cos(math.radians(1.25)), abs=0.01)


def test_a_time_that_is_not_a_whole_number_of_steps_is_flown_exactly():
    # 0.25 s is two and a half default steps: 2.5 m at 10 m/s straight at a goal ahead, not 3
    x, y, h = fly([0.0], [0.0], [0.0], [10.0], [0.0], [1000.0], [0.25])
    assert (x[0], y[0], h[0]) == pytest.approx((0.0, 2.5, 0.0), abs=1e-9)


def test_half_a_goal_is_no_goal_and_negative_time_stays():
    # a goal with one coordinate missing is no goal: straight on, heading kept
    x, y, h = fly([0.0, 0.0], [0.0, 0.0], [90.0, 90.0], [10.0, 10.0], [np.nan, 0.0], [1000.0, np.nan], [1.0, 1.0])
    assert x.tolist() == pytest.approx([10.0, 10.0]) and y.tolist() == pytest.approx([0.0, 0.0], abs=1e-9)
    assert h.tolist() == [90.0, 90.0]
    x, y, h = fly([3.0], [4.0], [10.0], [10.0], [100.0], [100.0], [-1.0])
    assert (x[0], y[0], h[0]) == (3.0, 4.0, 10.0)


def test_no_goal_flies_straight_and_zero_dt_stays():
    x, y, h = predict.toward_goals([0.0, 3.0], [0.0, 4.0], [90.0, 10.0], [10.0, 10.0],
                                   [np.nan, 100.0], [np.nan, 100.0], [1.0, 0.0], P)
    assert (x[0], y[0], h[0]) == pytest.approx((10.0, 0.0, 90.0), abs=1e-6)
    assert (x[1], y[1], h[1]) == (3.0, 4.0, 10.0)


def test_the_goal_is_taken_relative_to_the_aircraft():
    # from (1000, 0) heading east, a goal 1000 m due north: a 90 deg left turn, done in 4 s at
    # (1000 + R, R); the goal is then atan(R / (1000 - R)) = 1.7 deg west of north, flown at
    # for the last 2 s
    x, y, h = fly([1000.0], [0.0], [90.0], [V], [1000.0], [1000.0], [6.0], step=0.001)
    off = math.atan2(R, 1000.0 - R)
    assert h[0] == pytest.approx(360.0 - math.degrees(off), abs=0.2)
    assert x[0] == pytest.approx(1000.0 + R - 2 * V * math.sin(off), abs=0.1)
    assert y[0] == pytest.approx(R + 2 * V * math.cos(off), abs=0.1)


def test_rows_with_negative_time_stay_put_beside_rows_that_fly():
    x, y, h = fly([0.0, 5.0], [0.0, 5.0], [0.0, 0.0], [10.0, 10.0], [0.0, 5.0], [1000.0, 1000.0], [1.0, -0.5])
    assert (x[0], y[0]) == pytest.approx((0.0, 10.0), abs=1e-9)
    assert (x[1], y[1], h[1]) == (5.0, 5.0, 0.0)


# --- the live airframe's lagged turn (nav_gain, roll_tc): against the ODE integrated finely ------
# sub-steps of 10 ms: the model's only approximation (the demand held over a sub-step) made small,
# so that what is compared is the law and its exact solution, not the step size (0.25 s live)
LIVE = P.replace(nav_gain=0.6, roll_tc=0.5, dtheta_max=25.0, turn_sub_dt=0.01)


def ode(x, y, h, rate, want, speed, seconds, p, dt=1e-4):
    """The law turn_substep solves, integrated by a small explicit step and nothing of the code
    under test: the rate demanded is nav_gain sin(error) (the error clipped to +-90 deg), capped
    at dtheta_max, and the rate follows it with the lag roll_tc; the aircraft flies its heading."""
    for _ in range(int(round(seconds / dt))):
        e = (want - h + 180.0) % 360.0 - 180.0
        demand = math.degrees(p.nav_gain) * math.sin(math.radians(max(-90.0, min(90.0, e))))
        demand = max(-p.dtheta_max, min(p.dtheta_max, demand))
        rate += (demand - rate) / p.roll_tc * dt
        h += rate * dt
        x += speed * dt * math.sin(math.radians(h))
        y += speed * dt * math.cos(math.radians(h))
    return x, y, h % 360.0, rate


@pytest.mark.parametrize("h0, rate0, want", [(0.0, 0.0, 90.0), (10.0, 15.0, 300.0), (350.0, -5.0, 20.0),
                                              (180.0, 0.0, 175.0)])
def test_the_lagged_turn_flies_its_law_as_the_ode_does(h0, rate0, want):
    """From a heading and a turn already under way, three seconds toward a bearing: the lagged
    turn (each sub-step the lag's exact solution, flown along its mean heading) lands within
    5 cm and a tenth of a degree of the ODE's, with the ODE's rate."""
    got = predict.lagged_turn(np.array([5.0]), np.array([-3.0]), np.array([h0]), np.array([rate0]),
                              np.array([want]), 22.0, 3.0, LIVE)
    x, y, h, rate = ode(5.0, -3.0, h0, rate0, want, 22.0, 3.0, LIVE)
    assert float(got[0][0]) == pytest.approx(x, abs=0.05) and float(got[1][0]) == pytest.approx(y, abs=0.05)
    assert abs((float(got[2][0]) - h + 180.0) % 360.0 - 180.0) < 0.1
    assert float(got[3][0]) == pytest.approx(rate, abs=0.1)


def test_one_sub_step_is_the_lags_exact_solution():
    """With the demand held (a heading error far beyond 90 deg: the demand sits at its cap), the
    rate after ds is D + (r0 - D) exp(-ds / roll_tc), and the heading change its integral,
    D ds - (D - r0) roll_tc (1 - exp(-ds / roll_tc))."""
    d_cap = min(math.degrees(LIVE.nav_gain), LIVE.dtheta_max)
    for r0, ds in ((0.0, 0.25), (10.0, 0.1), (-20.0, 0.5)):
        dh, rate = predict.turn_substep(170.0, r0, ds, LIVE)
        k = math.exp(-ds / LIVE.roll_tc)
        assert rate == pytest.approx(d_cap + (r0 - d_cap) * k, rel=1e-9)
        assert dh == pytest.approx(d_cap * ds - (d_cap - r0) * LIVE.roll_tc * (1.0 - k), rel=1e-9)
    # without a lag the rate is the demand at once
    assert predict.turn_substep(170.0, 5.0, 0.2, LIVE.replace(roll_tc=0.0)) == pytest.approx((0.2 * d_cap, d_cap))


def test_toward_goals_live_follows_the_same_law():
    """toward_goals_turning under the live law: toward a goal far to the east, from north, the
    ODE flown toward that goal's bearing (it barely changes over 2 s from 5 km) ends in the same
    place."""
    got = predict.toward_goals_turning(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.array([22.0]),
                                       np.array([5000.0]), np.array([0.0]), np.array([2.0]), LIVE)
    x, y, h, _ = ode(0.0, 0.0, 0.0, 0.0, 90.0, 22.0, 2.0, LIVE)
    assert float(got[0][0]) == pytest.approx(x, abs=0.3) and float(got[1][0]) == pytest.approx(y, abs=0.3)
    assert abs(float(got[2][0]) - h) < 0.5


def test_a_bank_reversal_takes_the_time_the_bank_rate_limit_gives():
    """ArduPlane's roll controller limits the bank's own rate (RLL2SRV_RMAX, 90 deg/s on SITL's
    plane.parm: AP_RollController::_get_rate_out). An aircraft turning left at its cap, told to
    turn hard right, rolls from the bank its rate needs to the opposite one no faster than that:
    the time its turn rate takes from -cap to +0.95 cap is the bank's swing over the limit, taken
    here from the bank angle (atan(omega v / (eff g))) and not from the code's own formula. With
    no limit the lag alone reverses it more than twice as fast."""
    p = LIVE.replace(nav_gain=2.0, roll_tc=0.05, dtheta_max=30.0, roll_rate_max=90.0)
    v, g = 22.0, predict.GRAVITY * p.nav_turn_eff

    def bank(rate):
        return math.degrees(math.atan(math.radians(rate) * v / g))

    def reversal_s(q, ds=0.001):
        rate, t = -q.dtheta_max, 0.0
        while rate < 0.95 * q.dtheta_max:
            _, rate = predict.turn_substep(90.0, rate, ds, q, v)
            t += ds
        return t
    want = (bank(0.95 * p.dtheta_max) - bank(-p.dtheta_max)) / p.roll_rate_max
    assert reversal_s(p) == pytest.approx(want, rel=0.05)
    assert reversal_s(p.replace(roll_rate_max=0.0)) < 0.5 * want
