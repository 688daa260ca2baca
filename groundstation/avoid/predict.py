"""Where an aircraft will be: the airframe's own kinematics toward the goal it is flying to.

An aircraft we command is not a ballistic object: in GUIDED it turns at most dtheta_max a
second toward the target it acknowledged, then flies straight at it; in AUTO it does the same
toward its mission waypoint. Extrapolating its last turn rate instead overshoots whenever it
is about to roll out, and on a slow link (half a second of telemetry age plus half a second
until a command lands) that overshoot is tens of degrees, which the APF then answers with a
turn the other way: an oscillation the link's delay sustains. So the prediction flies the
turn-limited model toward the known goal, array-at-a-time, in short steps.

Live, an ArduPlane does not turn at once either: its L1 controller turns it at a rate that
falls with the heading error, and its bank lags the demand (params.py ``nav_gain``,
``roll_tc``; set by performance.sized). ``lagged_turn`` flies that law; with ``nav_gain`` 0
(the 1 Hz world) every function here is the turn at once it always was.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.avoid.geo import compass, wrap180
from groundstation.avoid.params import Params

GRAVITY = 9.80665


def toward_goals(x, y, heading, speed, gx, gy, dt, p: Params, step: float = 0.1):
    """Fly each row for ``dt[k]`` seconds toward (gx, gy) at its speed, turning at most
    ``dtheta_max`` a second (live, by ``turn_substep``'s law from wings level). Returns (x, y,
    heading) at the end. Rows with no goal (nan) fly straight."""
    return toward_goals_turning(x, y, heading, np.zeros(len(np.atleast_1d(x))), speed, gx, gy, dt, p, step)[:3]


def toward_goals_turning(x, y, heading, rate, speed, gx, gy, dt, p: Params, step: float = 0.1):
    """``toward_goals`` from a present turn rate ``rate`` (deg/s; used by the live law only):
    returns (x, y, heading, rate) at the end."""
    x, y, h = np.array(x, float), np.array(y, float), np.array(heading, float)
    rate = np.array(rate, float)
    speed, dt = np.asarray(speed, float), np.asarray(dt, float)
    gx, gy = np.asarray(gx, float), np.asarray(gy, float)
    has = np.isfinite(gx) & np.isfinite(gy)
    left = np.clip(dt, 0.0, None).copy()
    lagged = p.nav_gain > 0
    step = min(step, p.turn_sub_dt) if lagged else step
    for _ in range(int(np.ceil(float(np.max(left, initial=0.0)) / step))):
        d = np.minimum(left, step)
        want = np.where(has, compass(np.where(has, gx, 0.0) - x, np.where(has, gy, 0.0) - y), h)
        if lagged:
            # a row without a goal holds its heading: wings levelled by the same law
            dh, rate = turn_substep(wrap180(want - h), rate, d, p, speed)
            rad = np.radians(h + 0.5 * dh)
            h = np.mod(h + dh, 360.0)
        else:
            h = np.mod(h + np.clip(wrap180(want - h), -p.dtheta_max * d, p.dtheta_max * d), 360.0)
            rad = np.radians(h)
        x = x + speed * d * np.sin(rad)
        y = y + speed * d * np.cos(rad)
        left = left - d
    return x, y, h, rate


def rate_change_limit(rate, speed, p: Params):
    """deg/s^2: the fastest the turn rate ``rate`` (deg/s) can change at ``speed`` (m/s) when
    the bank's own rate is limited to ``roll_rate_max`` (AP_RollController::_get_rate_out
    constrains the desired roll rate to RLL2SRV_RMAX). The turn rate is nav_turn_eff g tan(bank)
    / v, so its change is nav_turn_eff g / v sec^2(bank) times the bank's. inf where there is no
    limit."""
    if p.roll_rate_max <= 0:
        return np.inf
    g = GRAVITY * p.nav_turn_eff
    v = np.maximum(np.asarray(speed, float), 1.0)
    tan_bank = np.radians(rate) * v / g
    return g / v * (1.0 + tan_bank * tan_bank) * p.roll_rate_max


def turn_substep(e, rate, ds, p: Params, speed=None):
    """One sub-step of ``ds`` s of the live airframe's turn toward a heading error ``e`` (deg,
    wrapped) from a turn rate ``rate`` (deg/s): the rate demanded is nav_gain sin(e) (e clipped
    to +-90 deg, as AP_L1_Control clips Nu), capped at dtheta_max; the rate follows it with the
    first-order lag roll_tc, solved exactly with the demand held over the sub-step; and, given
    the ``speed``, it changes no faster than the bank's rate limit allows (``rate_change_limit``,
    taken at the sub-step's start: then the change is linear and its integral half of it).
    Returns (the heading change, the new rate). Floats and arrays alike."""
    demand = np.sin(np.radians(np.minimum(np.maximum(e, -90.0), 90.0))) * math.degrees(p.nav_gain)
    demand = np.minimum(np.maximum(demand, -p.dtheta_max), p.dtheta_max)
    if p.roll_tc > 0:
        a = 1.0 - np.exp(-np.asarray(ds, float) / p.roll_tc)
        step = (demand - rate) * a
        # the rate's integral over the sub-step: the lag's exact solution
        dh = demand * ds - step * p.roll_tc
    else:
        step = demand - rate
        dh = demand * ds
    if p.roll_rate_max > 0 and speed is not None:
        lim = rate_change_limit(rate, speed, p) * ds
        capped = np.abs(step) > lim
        step = np.minimum(np.maximum(step, -lim), lim)
        dh = np.where(capped, rate * ds + 0.5 * step * ds, dh)
    return dh, rate + step


def lagged_turn(x, y, h, rate, want, speed, dt, p: Params):
    """Fly ``dt`` s toward the bearing ``want`` under the live airframe's turn
    (``turn_substep``), in turn_sub_dt sub-steps, each along its mean heading. Returns
    (x, y, heading, rate)."""
    n_sub = max(1, int(math.ceil(dt / p.turn_sub_dt - 1e-9)))
    ds = dt / n_sub
    d = speed * ds
    for _ in range(n_sub):
        dh, rate = turn_substep(np.remainder(want - h + 180.0, 360.0) - 180.0, rate, ds, p, speed)
        rad = np.radians(h + 0.5 * dh)
        x = x + d * np.sin(rad)
        y = y + d * np.cos(rad)
        h = np.remainder(h + dh, 360.0)
    return x, y, h, rate
