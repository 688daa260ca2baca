"""The coordinated mode (groundstation/avoid/coordinated.py), checked against its oracle.

Frame: metres east (x) and north (y); bearings are compass degrees; speed d_onesec = 11.176
m/s unless a fleet says otherwise. ``oracle_min_separation`` replays a plan one aircraft and one
sub-step at a time in plain Python; the tests hold the vectorised planner to it.
"""

import math


import numpy as np
import pytest

from groundstation.avoid import apf, coordinated, policy, predict
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import PAPER as P

FAR = 5000.0
V = P.d_onesec


def fleet(*planes, controlled=None, pad=None, speed=None):
    """planes: (x, y, heading, wx, wy)."""
    a = np.array(planes, dtype=float)
    return Fleet.make(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], controlled=controlled, pad=pad, speed=speed)


def random_fleet(n, side, seed, wp_far=400.0):
    rng = np.random.default_rng(seed)
    x, y, h = rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(0, 360, n)
    a = rng.uniform(0, 2 * np.pi, n)
    return Fleet.make(x, y, h, x + wp_far * np.sin(a), y + wp_far * np.cos(a))


def fly(f: Fleet, bearing, p=P) -> Fleet:
    """One second of the 1 Hz world (simlink.fake.airframe.step): snap onto the bearing within the
    turn limit, then fly d_onesec."""
    h = np.mod(f.heading + np.clip(apf.wrap180(np.asarray(bearing) - f.heading), -p.dtheta_max, p.dtheta_max), 360)
    b = np.radians(h)
    return Fleet(f.x + p.d_onesec * np.sin(b), f.y + p.d_onesec * np.cos(b), h, f.wx, f.wy, f.controlled, f.pad,
                 f.speed)


def closed_loop(f: Fleet, seconds: int, mode="coordinated", p=P):
    """Fly ``seconds`` under ``mode``; returns the smallest separation seen, the conflicts
    counted as the original evaluator does (every pair under 24 m, every second) and the fleet."""
    state, seen, conflicts = None, math.inf, 0
    for _ in range(seconds):
        d = policy.step(f, state, p, mode)
        state = d.state()
        f = fly(f, d.bearing, p)
        dist = np.hypot(f.x[:, None] - f.x[None, :], f.y[:, None] - f.y[None, :])
        dist = dist[np.triu_indices(len(f), 1)]
        seen = min(seen, float(dist.min()))
        conflicts += int(np.count_nonzero(dist < p.d_conflict))
    return seen, conflicts, f


def test_registered_wherever_avoidance_is():
    from groundstation.shell.service import ServiceConfig
    assert "coordinated" in policy.MODES
    ServiceConfig(connect=["udpin:127.0.0.1:1"], avoidance="coordinated").check()
    d = policy.step(fleet((0, 0, 0, 0, FAR), (0, 200, 180, 0, -FAR)), None, P, "coordinated")
    assert d.target is not None and d.min_sep is not None


def test_head_on_pair_resolved_by_the_plan_and_the_oracle_agrees():
    # A at the origin north, B 250 m north heading south, waypoints far behind each other:
    # straight on they meet in 11.2 s, inside the 12 s horizon
    f = fleet((0, 0, 0, 0, FAR), (0, 250, 180, 0, -FAR))
    nominal, _ = coordinated.oracle_min_separation(f, [math.nan, math.nan], [0.0, 0.0], P)
    assert nominal < P.d_collision
    d = policy.step(f, None, P, "coordinated")
    assert (d.cluster >= 0).all() and not d.degraded.any()
    assert np.isfinite(d.target).any()                           # someone manoeuvres
    worst, per_row = coordinated.oracle_min_separation(f, d.target, d.hold, P)
    assert worst >= P.coord_d_safe
    assert d.min_sep == pytest.approx(per_row, abs=0.3)
    # and flown in closed loop, the pair never comes within the conflict zone
    seen, _, _ = closed_loop(f, 40)
    assert seen >= P.d_conflict


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_reported_separation_is_the_oracles(seed):
    # 14 aircraft in 500 m: clusters, exhaustive and best-response searches alike
    f = random_fleet(14, 500.0, seed)
    d = policy.step(f, None, P, "coordinated")
    hold = np.where(np.isfinite(d.target), d.hold, 0.0)
    _, per_row = coordinated.oracle_min_separation(f, d.target, hold, P)
    fin = np.isfinite(d.min_sep)
    assert fin.any()
    assert d.min_sep[fin] == pytest.approx(per_row[fin], abs=0.3)
    # a row with no pair in reach cannot come within the safe distance of anyone
    assert (per_row[~fin] >= P.coord_d_safe).all()


def test_deterministic():
    f = random_fleet(24, 500.0, 7)
    a = policy.step(f, None, P, "coordinated")
    b = policy.step(f, None, P, "coordinated")
    assert a.bearing.tolist() == b.bearing.tolist()
    np.testing.assert_array_equal(a.target, b.target)
    np.testing.assert_array_equal(a.cluster, b.cluster)


@pytest.mark.parametrize("dtheta", [22.5, 9.0])
def test_turn_limit_is_each_aircrafts(dtheta):
    p = P.replace(dtheta_max=dtheta)
    for seed in range(3):
        f = random_fleet(20, 400.0, seed)
        d = policy.step(f, None, p, "coordinated")
        assert np.all(np.abs(d.turn) <= dtheta + 1e-9)
        assert np.allclose(np.mod(f.heading + d.turn, 360.0), d.bearing)


def test_budget_exhausted_degrades_to_tuned():
    f = random_fleet(20, 400.0, 5)
    tuned = policy.step(f, None, P, "tuned")
    d = policy.step(f, None, P.replace(coord_budget=0.0), "coordinated")
    clustered = d.cluster >= 0
    assert clustered.any()
    assert (d.degraded == clustered).all()
    np.testing.assert_allclose(d.bearing[clustered], tuned.bearing[clustered])
    # with the budget, the same clusters are solved, not degraded
    full = policy.step(f, None, P, "coordinated")
    assert not full.degraded.any()


def test_an_aircraft_standing_in_the_path_is_kept_clear_of():
    # B stands still (on the ground, not commanded) 150 m north of A, which flies at it: a
    # standing aircraft is a point, not an undefined prediction (its progress once divided by 0)
    with np.errstate(all="raise"):
        f = fleet((0, 0, 0, 0, FAR), (0, 150, 180, 0, -FAR), controlled=[True, False], speed=[12.0, 0.0])
        d = policy.step(f, None, P, "coordinated")
    assert d.cluster[0] >= 0 and d.turn[1] == 0.0
    assert abs(d.turn[0]) > 0 or np.isfinite(d.target[0])
    assert np.isfinite(d.min_sep[0])


def test_a_passed_wall_clock_deadline_degrades_to_tuned_and_says_so():
    f = random_fleet(20, 400.0, 5)
    tuned = policy.step(f, None, P, "tuned")
    late = policy.step(f, None, P, "coordinated", expired=lambda: True)
    clustered = late.cluster >= 0
    assert clustered.any() and late.timed_out
    assert (late.degraded == clustered).all()
    np.testing.assert_allclose(late.bearing[clustered], tuned.bearing[clustered])
    # a deadline not reached changes nothing: the same decision as none at all
    ample = policy.step(f, None, P, "coordinated", expired=lambda: False)
    free = policy.step(f, None, P, "coordinated")
    assert not ample.timed_out and not ample.degraded.any()
    np.testing.assert_array_equal(ample.bearing, free.bearing)
    # the work budget's degradation is not a time-out
    assert not policy.step(f, None, P.replace(coord_budget=0.0), "coordinated").timed_out


def test_an_aircraft_we_cannot_command_is_predicted_and_kept_clear_of():
    # B is traffic (or a lost track) flying straight south at A: it is never commanded,
    # A alone must open the miss, and B's uncertainty pad widens what A keeps
    for pad in (0.0, 15.0):
        f = fleet((0, 0, 0, 0, FAR), (0, 250, 180, 0, -FAR), controlled=[True, False], pad=[0.0, pad])
        d = policy.step(f, None, P, "coordinated")
        assert d.turn[1] == 0.0 and np.isnan(d.target[1])
        worst, _ = coordinated.oracle_min_separation(f, d.target, d.hold, P)
        assert worst >= P.coord_d_safe + pad - 0.5


def test_stability_keeps_last_decisions_side():
    # exactly symmetric head-on: left and right cost the same but for the stability term,
    # so last decision's side decides, whichever it was
    f = fleet((0, 0, 0, 0, FAR), (0, 250, 180, 0, -FAR))
    first = policy.step(f, None, P, "coordinated")
    k = int(np.flatnonzero(np.isfinite(first.target))[0])
    side = np.sign(apf.wrap180(first.target[k] - f.heading[k]))
    for want in (side, -side):
        st = APFState.empty(2)
        st.target[k] = np.mod(f.heading[k] + want * 45.0, 360.0)
        st.hold[k] = np.inf
        d = policy.step(f, st, P, "coordinated")
        assert np.sign(d.turn[k]) == want


def test_lost_command_variant_is_planned_for():
    # B 77.2 m from A at bearing 049, flying 286 across A's nose; A's last command was 344.3,
    # B's 278.8. If the next command is lost, each keeps its last one for coord_t_lost s. Found
    # by a search over random encounters (measured: planned without the lost-command cost,
    # the lost case closes to 20.7 m; with it, 32.0 m).
    d0, brg, hb = 77.2, math.radians(49.0), 286.0
    xb, yb = d0 * math.sin(brg), d0 * math.cos(brg)
    hr = math.radians(hb)
    f = fleet((0, 0, 0, 0, FAR), (xb, yb, hb, xb + FAR * math.sin(hr), yb + FAR * math.cos(hr)))
    pre = np.array([344.3, 278.8])
    st = APFState.empty(2)
    st.commanded[:] = pre
    worst = {}
    for w in (0.0, P.coord_w_lost):
        p = P.replace(coord_w_lost=w)
        d = policy.step(f, st, p, "coordinated")
        worst[w], _ = coordinated.oracle_min_separation(f, d.target, d.hold, p, pre=pre, pre_s=P.coord_t_lost)
    assert worst[0.0] < P.d_conflict                     # the encounter is one where it matters
    assert worst[P.coord_w_lost] >= P.d_conflict


@pytest.mark.parametrize("gap,turn", [(30.0, 90.0), (60.0, 90.0), (60.0, 45.0)])
def test_a_lost_first_command_is_planned_as_the_mission_flown_on(gap, turn):
    # a launched pair (issue 17, apf_8_500m_2's 4 and 5): side by side ``gap`` m apart, both
    # heading north at 12 m/s, wings level, their first waypoints turning them ``turn`` deg
    # into each other; the live turn law, and a lost command in force for 2.5 s (coord_t_lost
    # plus a 500 ms link's reaction). Neither was ever commanded, so an aircraft whose first
    # command is lost stays in AUTO and turns on into the other: the plan must hold if either
    # one's is. (Measured, planned as if a lost command held the heading: 9.3, 2.2 and 15.7 m.)
    p = LIVE.replace(coord_t_lost=2.5)
    ha, hb = math.radians(turn), math.radians(-turn)
    f = fleet((0, 0, 0, 300 * math.sin(ha), 300 * math.cos(ha)),
              (gap, 0, 0, gap + 300 * math.sin(hb), 300 * math.cos(hb)), speed=[12.0, 12.0])
    d = policy.step(f, APFState.empty(2), p, "coordinated")
    t, h = d.target, d.hold
    assert np.all(np.isfinite(t)) and np.all(h >= p.coord_t_lost)     # both steered off their mission
    worst = min(coordinated.oracle_min_separation(f, t, h, p, pre=pre, pre_s=p.coord_t_lost)[0]
                for pre in (np.array([np.nan, t[1]]), np.array([t[0], np.nan])))
    assert worst >= P.d_conflict
    # the rollout flies a never-commanded row's lost command as the oracle does: to its waypoint
    x, y, _, _ = coordinated.rollout(f, t[:, None], h[:, None], p, pre=np.array([np.nan, t[1]]), pre_s=2.5)
    xn, yn, _, _ = coordinated.rollout(f, np.full((2, 1), np.nan), np.zeros((2, 1)), p)
    k = int(round(2.5 / p.coord_dt))
    assert (x[0, 0, k], y[0, 0, k]) == pytest.approx((xn[0, 0, k], yn[0, 0, k]))


def test_step_cost_zones():
    p = P
    ramp = lambda d: p.coord_w_sep * ((p.coord_d_safe - d) / p.coord_d_safe) ** 2
    d = np.array([5.0, 20.0, 30.0, p.coord_d_safe, 60.0])
    want = [p.coord_w_collision + p.coord_w_conflict + ramp(5.0), p.coord_w_conflict + ramp(20.0), ramp(30.0), 0, 0]
    assert coordinated.step_cost(d, 0.0, p) == pytest.approx(want)
    # a pad moves every zone out by itself
    assert coordinated.step_cost(d + 10.0, 10.0, p) == pytest.approx(want)


@pytest.mark.parametrize("continuous", [True, False])
def test_pruned_trajectory_cost_equals_the_full_sum(continuous):
    # fast pairs that cross between the samples: the pruned sum must still see every step
    p = P.replace(coord_continuous=continuous)
    rng = np.random.default_rng(3)
    e, n_k = 400, 12
    t = np.arange(n_k + 1)[None, :]
    va, vb = rng.uniform(5, 25, (e, 1)), rng.uniform(5, 25, (e, 1))
    ha, hb = rng.uniform(0, 2 * np.pi, (e, 1)), rng.uniform(0, 2 * np.pi, (e, 1))
    ax, ay = rng.uniform(-150, 150, (e, 1)) + va * np.sin(ha) * t, rng.uniform(-150, 150, (e, 1)) + va * np.cos(ha) * t
    bx, by = vb * np.sin(hb) * t, vb * np.cos(hb) * t
    pad = rng.uniform(0, 10, e)
    full = coordinated.step_cost(coordinated.step_separation(ax, ay, bx, by, continuous), pad[:, None], p).sum(-1)
    got = coordinated.trajectory_cost(ax, ay, bx, by, pad, (va + vb)[:, 0], p)
    assert np.count_nonzero(full) > 20
    assert got == pytest.approx(full)


def test_dense_closed_loop_has_no_collision_and_fewer_conflicts_than_tuned():
    # 16 aircraft on a 60 m grid, each flying to the point mirrored through the centre: all
    # of them cross the middle within a few seconds of each other. Flown 60 s by each mode
    # (measured: tuned closes to 8.8 m with 28 conflicts, coordinated keeps 27.3 m, none).
    gx, gy = np.meshgrid(np.arange(4) * 60.0, np.arange(4) * 60.0)
    x, y = gx.ravel(), gy.ravel()
    cx, cy = x.mean(), y.mean()
    wx, wy = 2 * cx - x + 1e-3, 2 * cy - y
    h = np.degrees(np.arctan2(wx - x, wy - y)) % 360
    f = Fleet.make(x, y, h, wx + (wx - x) * 3, wy + (wy - y) * 3)
    seen_t, conflicts_t, _ = closed_loop(f, 60, "tuned")
    seen_c, conflicts_c, _ = closed_loop(f, 60, "coordinated")
    print(f"tuned: closest {seen_t:.1f} m, {conflicts_t} conflicts; coordinated: {seen_c:.1f} m, {conflicts_c}")
    assert seen_c >= P.d_conflict
    assert conflicts_c < conflicts_t


# ------------------------------------------------------------------------------------------
# in the live core (groundstation.core.station) with fake ArduPlanes on simulated links
# ------------------------------------------------------------------------------------------
def test_the_service_flies_coordinated_head_on_apart():
    from groundstation.avoid import geo
    from groundstation.shell.service import ServiceConfig
    from test_station import World, head_on
    a, b = head_on()
    w = World([a, b], cfg=ServiceConfig(connect=["sim"], avoidance="coordinated"))
    closest = []
    w.run(60.0, each_tick=lambda w: closest.append(float(geo.distance(a.lat, a.lon, b.lat, b.lon))))
    assert w.sent_to(1, "MISSION_ITEM_INT") or w.sent_to(2, "MISSION_ITEM_INT")
    assert min(closest) > P.d_conflict, min(closest)
    # the core kept each track's last choice for the stability term
    assert all(len(v) == 4 for v in w.gs.apf_state.values())


def test_the_service_keeps_four_sized_22_mps_arduplanes_apart_coordinated():
    from groundstation.avoid import geo
    from groundstation.shell.service import ServiceConfig
    from test_station import World, crossing
    planes = crossing(4, "sitl")
    w = World(planes, cfg=ServiceConfig(connect=["sim"], avoidance="coordinated"))
    closest = []
    w.run(100.0, each_tick=lambda w: closest.append(min(
        float(geo.distance(a.lat, a.lon, b.lat, b.lon)) for i, a in enumerate(planes) for b in planes[i + 1:])))
    assert min(closest) > P.d_conflict, min(closest)


# -- the live airframe's turn (nav_gain, roll_tc) -----------------------------------
# The Easystar preset of the fake ArduPlane (simlink/fake/airframe.py): NAVL1_PERIOD 17, DAMPING 0.75,
# RLL2SRV_TCONST 0.5, 12 m/s, 45 deg bank (46.8 deg/s, capped by sizing at 45)
LIVE = P.replace(nav_gain=4.0 * math.pi * 0.75 / 17.0, roll_tc=0.5, dtheta_max=45.0)


@pytest.mark.parametrize("seed,roll_rate", [(1, 0.0), (2, 0.0), (3, 0.0), (1, 20.0), (2, 20.0)])
def test_lagged_rollout_is_the_oracles(seed, roll_rate):
    # the planner's closed-form sub-steps against the oracle's own Euler integration of the
    # same turn law, every row's closest approach, each aircraft already in a turn; with a bank
    # rate limit (roll_rate_max) too
    live = LIVE.replace(roll_rate_max=roll_rate)
    f = random_fleet(10, 350.0, seed)
    rate = np.random.default_rng(seed).uniform(-25.0, 25.0, 10)
    f = Fleet.make(f.x, f.y, f.heading, f.wx, f.wy, speed=np.full(10, 12.0), turn_rate=rate)
    d = policy.step(f, None, live, "coordinated")
    hold = np.where(np.isfinite(d.target), d.hold, 0.0)
    _, per_row = coordinated.oracle_min_separation(f, d.target, hold, live, substeps=100)
    fin = np.isfinite(d.min_sep)
    assert fin.any() and (d.cluster >= 0).any()
    # the planner measures between its 1 s points along chords; the oracle along the arcs: each
    # aircraft's arc bows at most its sagitta off the chord (at the fastest turn, dtheta_max)
    w = math.radians(LIVE.dtheta_max)
    sagitta = 12.0 / w * (1.0 - math.cos(w * LIVE.coord_dt / 2.0))
    assert d.min_sep[fin] == pytest.approx(per_row[fin], abs=2.0 * sagitta + 0.3)
    if roll_rate > 0:
        # and the bank rate limit is not a rounding either
        _, free = coordinated.oracle_min_separation(f, d.target, hold, live.replace(roll_rate_max=0.0), substeps=100)
        assert np.max(np.abs(free[fin] - per_row[fin])) > 2.0 * sagitta + 0.3
    # and the lag is not a rounding: the same plans flown turning at once come out elsewhere
    _, at_once = coordinated.oracle_min_separation(f, d.target, hold, live.replace(nav_gain=0.0))
    assert np.max(np.abs(at_once[fin] - per_row[fin])) > 3.0


def test_lagged_turn_follows_the_fake_arduplane():
    # one aircraft given a bearing 45 / 90 deg off: the planner's heading each second beside
    # the fake ArduPlane's (simlink.fake.airframe.ArduPlane, Easystar preset) flying to a guided
    # point 15 s ahead on that bearing, from wings level
    from groundstation.avoid import geo
    from simlink.fake import airframe
    for off in (45.0, 90.0):
        f = fleet((0, 0, 0, 0, FAR), speed=[12.0])
        _, _, h, _ = coordinated.rollout(f, np.array([[off]]), np.array([[np.inf]]), LIVE.replace(coord_horizon=4.0))
        plane = airframe.make("arduplane", P, preset="easystar")
        lat, lon, hd = 35.0, -117.0, 0.0
        tl, tn = geo.destination(lat, lon, off, 12.0 * 15.0, geo.WGS84)
        seen = []
        for k in range(80):
            lat, lon, hd, _ = plane.step(lat, lon, hd, airframe.Circle(float(tl), float(tn), None, None), 0.05,
                                         geo.WGS84)
            if (k + 1) % 20 == 0:
                seen.append(float(apf.wrap180(hd)))
        planned = apf.wrap180(h[0, 0, 1:])
        assert np.max(np.abs(planned - np.array(seen))) < 0.12 * off
        # the 1 Hz world's turn would be there after one second
        _, _, h0, _ = coordinated.rollout(f, np.array([[off]]), np.array([[np.inf]]),
                                          LIVE.replace(nav_gain=0.0, coord_horizon=4.0))
        assert h0[0, 0, 1] == pytest.approx(min(off, LIVE.dtheta_max)) and seen[0] < 0.4 * off


def test_a_head_on_pair_planned_with_the_lag_stays_clear_under_it():
    # head-on at 12 m/s, 300 m apart: planned as if turning at once, the plan replayed under
    # the live turn closes further than planned; planned with the lag, it keeps coord_d_safe
    f = fleet((0, 0, 0, 0, FAR), (0, 300, 180, 0, -FAR), speed=[12.0, 12.0])
    d = policy.step(f, None, LIVE, "coordinated")
    worst, per_row = coordinated.oracle_min_separation(f, d.target, d.hold, LIVE)
    assert worst >= LIVE.coord_d_safe - 1.0
    assert d.min_sep == pytest.approx(per_row, abs=1.0)
    # live, the target bearing itself is sent, not the first second's heading
    k = np.flatnonzero(np.isfinite(d.target))
    assert len(k) and np.allclose(d.bearing[k], d.target[k])


def test_sized_gives_the_slowest_aircrafts_turn_law():
    from groundstation.mav.performance import Performance, sized
    a = Performance(cruise_mps=12.0, bank_limit_deg=45.0, nav_period_s=17.0, nav_damping=0.75, roll_tc_s=0.5)
    b = Performance(cruise_mps=22.0, bank_limit_deg=65.0, nav_period_s=15.0, nav_damping=0.75, roll_tc_s=0.25)
    p = sized(P, [a, b])
    assert p.nav_gain == pytest.approx(4 * math.pi * 0.75 / 17.0 * P.nav_turn_eff)
    assert sized(P.replace(nav_turn_eff=1.0), [a, b]).nav_gain == pytest.approx(4 * math.pi * 0.75 / 17.0)
    assert p.roll_tc == 0.5
    # the least bank rate limit (RLL2SRV_RMAX); one of 0 has none, and none known is none
    a.roll_rate_max_dps, b.roll_rate_max_dps = 0.0, 90.0
    assert sized(P, [a, b]).roll_rate_max == 90.0
    b.roll_rate_max_dps = None
    assert sized(P, [a, b]).roll_rate_max == P.roll_rate_max == 0.0
    # the kinematic Easystar reports no guidance period: the 1 Hz world's turn stays
    e = Performance(cruise_mps=11.176, bank_limit_deg=41.0)
    assert sized(P, [e]).nav_gain == 0.0


@pytest.mark.parametrize("given,sent", [(["--avoidance", "coordinated"], "coordinated"), ([], "tuned")])
def test_mavlink_experiment_passes_its_avoidance_to_the_service(monkeypatch, tmp_path, given, sent):
    # the matrix itself is not flown here (simlink.experiments.link_experiment.sweep is): only what it is asked
    from simlink import cli
    from simlink.experiments import link_experiment
    seen = {}

    def sweep(courses, lat, loss, points, speed, duration, **kw):
        seen.update(kw, courses=courses)
        return [[] for _ in points]

    monkeypatch.setattr(link_experiment, "sweep", sweep)
    assert cli.main(["experiment", "--mavlink", *given, "--latencies", "500", "--losses", "0.3", "--no-plots",
                     "--no-progress", "--out", str(tmp_path)]) == 0
    assert seen["avoidance"] == sent and len(seen["courses"]) == 6


def test_avoidance_without_mavlink_is_a_clear_error(capsys):
    from simlink import cli
    assert cli.main(["experiment", "--avoidance", "coordinated", "--no-plots"]) != 0
    assert "--avoidance is for --mavlink" in capsys.readouterr().err


def test_the_live_picture_widens_the_plan_by_the_link_and_predicts_the_lagged_turn():
    # two tracks 12 m/s north, the first seen turning right at 20 deg/s toward a goal due east
    from groundstation.avoid import geo
    from groundstation.core import picture as station
    from groundstation.mav.tracks import Fix, Track
    frame = geo.LocalFrame(35.0, -117.0)
    tracks = []
    for k, (x, rate) in enumerate(((0.0, 20.0), (300.0, 0.0))):
        t = Track(0, k + 1)
        lat, lon = frame.to_geo(np.array([x]), np.array([0.0]))
        t._set_fix(Fix(9.5, 9.5, float(lat[0]), float(lon[0]), 100.0, 12.0, 0.0, -10.0 * (rate > 0)))
        t._set_fix(Fix(10.0, 10.0, float(lat[0]), float(lon[0]), 100.0, 12.0, 0.0, 0.0))
        tracks.append(t)
    assert tracks[0].turn_rate == pytest.approx(20.0)
    east = frame.to_geo(np.array([5000.0]), np.array([0.0]))
    goals = [(float(east[0][0]), float(east[1][0])), None]
    p = LIVE.replace(coord_d_safe=34.0)
    pic = station.picture(tracks, [None, None], goals, np.array([True, True]), frame, 11.0, p, True,
                          "coordinated", rtt=1.0, loss=0.3)
    react = 1.0 * (1 + 2 * 0.3)
    assert pic.p.coord_d_safe == pytest.approx(34.0 + LIVE.coord_react_margin * react * 12.0)
    # the hand-back's separation grows by as much, in either mode (it stays the wider)
    grown = LIVE.handback_d_safe + LIVE.coord_react_margin * react * 12.0
    assert pic.p.handback_d_safe == pytest.approx(grown)
    tuned = station.picture(tracks, [None, None], goals, np.array([True, True]), frame, 11.0, p, True,
                            "tuned", rtt=1.0, loss=0.3)
    assert tuned.p.handback_d_safe == pytest.approx(grown) and tuned.p.coord_d_safe == 34.0
    # one second on toward the goal 90 deg right, from a 20 deg/s turn, by the lagged law
    _, _, want_h, want_r = predict.toward_goals_turning(np.zeros(1), np.zeros(1), np.zeros(1), np.array([20.0]),
                                                        np.array([12.0]), np.array([5000.0]), np.zeros(1),
                                                        np.ones(1), p)
    assert pic.fleet.heading[0] == pytest.approx(want_h[0], abs=0.5)
    assert pic.fleet.turn_rate[0] == pytest.approx(want_r[0], abs=0.5)
    assert 20.0 < pic.fleet.heading[0] < 45.0          # neither the at-once 45 nor wings level
    flat = station.picture(tracks, [None, None], goals, np.array([True, True]), frame, 11.0, p, False,
                           "coordinated", rtt=1.0, loss=0.3)
    assert flat.p.coord_d_safe == 34.0 and flat.p.handback_d_safe == LIVE.handback_d_safe


# ------------------------------------------------------------------------------------------
# the hand-back's test: the mission flown from here, against everyone's predicted flight
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mission_separation_is_the_oracles_with_everyone_on_their_missions(seed):
    f = random_fleet(10, 400.0, seed)
    p = P.replace(handback_horizon=20.0)
    got = coordinated.mission_separation(f, f.heading, np.zeros(10, bool), p)
    nan = np.full(10, np.nan)
    _, per_row = coordinated.oracle_min_separation(f, nan, np.zeros(10), p, horizon=20.0)
    fin = np.isfinite(got)
    assert fin.any()
    assert got[fin] == pytest.approx(per_row[fin], abs=0.3)
    assert (per_row[~fin] >= p.handback_d_safe).all()


def test_mission_separation_asked_of_some_rows_is_the_whole_fleets_for_them():
    f = random_fleet(60, 1500.0, 4)
    d = policy.step(f, None, P, "tuned")
    whole = coordinated.mission_separation(f, d.bearing, d.repelled, P)
    ask = np.zeros(60, bool)
    ask[::7] = True
    part = coordinated.mission_separation(f, d.bearing, d.repelled, P, rows=ask)
    assert np.isfinite(whole[ask]).any()
    assert np.array_equal(part[ask], whole[ask]) and np.isinf(part[~ask]).all()


def crossing_after_the_turn(b_start_y):
    """A (row 0) flies north with its waypoint 400 m east: its mission turns it right across the
    track of B (row 1), 200 m east, flying north too. B starting at y = -184 m reaches the
    crossing when A does; nothing acts on either now (parallel, 272 m apart)."""
    return fleet((0.0, 0.0, 0.0, 400.0, 0.0), (200.0, b_start_y, 0.0, 200.0, 5000.0))


def test_mission_separation_sees_the_turn_into_the_other_that_the_field_does_not():
    p = P.replace(handback_horizon=25.0)
    f = crossing_after_the_turn(-184.0)
    d = policy.step(f, None, p, "tuned")
    assert not d.repelled.any()                      # the field sees nothing: parallel tracks
    got = coordinated.mission_separation(f, d.bearing, d.repelled, p)
    _, truth = coordinated.oracle_min_separation(f, np.full(2, np.nan), np.zeros(2), p, horizon=25.0)
    assert truth[0] < p.d_conflict                   # A's mission really flies it into B
    assert got[0] == pytest.approx(truth[0], abs=0.3)
    # B far behind: the same mission is clear
    far = crossing_after_the_turn(-2000.0)
    assert coordinated.mission_separation(far, far.heading, np.zeros(2, bool), p)[0] >= p.handback_d_safe


def test_mission_separation_takes_a_manoeuvring_aircraft_on_its_commanded_bearing():
    # B's own mission (due north, 350 m east) clears A's turn east; B commanded north-west on
    # bearing 330 flies into it
    p = P.replace(handback_horizon=25.0)
    f = fleet((0.0, 0.0, 0.0, 400.0, 0.0), (350.0, -200.0, 0.0, 350.0, 5000.0))
    free = coordinated.mission_separation(f, np.array([0.0, 0.0]), np.zeros(2, bool), p)
    turned = coordinated.mission_separation(f, np.array([0.0, 330.0]), np.array([False, True]), p)
    target = np.array([np.nan, 330.0])
    _, truth = coordinated.oracle_min_separation(f, target, np.array([0.0, np.inf]), p, horizon=25.0)
    assert free[0] >= p.handback_d_safe
    assert turned[0] == pytest.approx(min(free[0], truth[0]), abs=0.3)
    assert turned[0] < p.d_collision < p.handback_d_safe <= free[0]


def test_an_aircraft_circling_its_home_is_predicted_round_its_circle():
    """An aircraft in RTL circles home (Plane::do_RTL: WP_LOITER_RAD, clockwise unless
    negative). Predicted flying to the point, it was flown through home and straight on, 976 m
    off after a minute; with its loiter radius it stays near the circle, turning the right way."""
    from groundstation.avoid.geo import wrap180
    p = P.replace(nav_gain=0.465, roll_tc=0.25, dtheta_max=45.0, coord_horizon=60.0)
    for radius, sense in ((80.0, 1.0), (-80.0, -1.0)):
        f = Fleet.make([300.0], [0.0], [0.0], [0.0], [0.0], controlled=[False], speed=[22.0], turn_rate=[0.0],
                       loiter=[radius])
        x, y, h, _ = coordinated.rollout(f, np.full((1, 1), np.nan), np.zeros((1, 1)), p)
        d = np.hypot(x[0, 0], y[0, 0])[30:]
        assert 0.9 * 80.0 <= d.min() and d.max() <= 1.5 * 80.0, (d.min(), d.max())
        assert (sense * wrap180(np.diff(h[0, 0, 30:])) > 0).all()
    f = Fleet.make([300.0], [0.0], [0.0], [0.0], [0.0], controlled=[False], speed=[22.0], turn_rate=[0.0])
    x, y, _, _ = coordinated.rollout(f, np.full((1, 1), np.nan), np.zeros((1, 1)), p)
    assert np.hypot(x[0, 0, -1], y[0, 0, -1]) > 500.0
