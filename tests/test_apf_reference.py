"""The vectorised APF against the plain per-pair reference, on random fleets (issues 7, 13).

Both modes with an APF: ``paper`` (CSSE11-03 4.3) and ``tuned`` (the service's default), the
tuned one with each of its switches flipped, on many random fleets, some with uncertainty
pads and per-aircraft speeds.
"""

import numpy as np
import pytest

from groundstation.avoid import apf, reference
from groundstation.avoid.fleet import APFState, Fleet
from groundstation.avoid.params import PAPER as P


def random_fleet(rng, n, side, near_wp_fraction=0.3, pad=False, speed=False):
    x, y = rng.uniform(0, side, n), rng.uniform(0, side, n)
    h = rng.uniform(0, 360, n)
    # some waypoints far, some within d_priority or the loop zone, to exercise every rule
    r = np.where(rng.random(n) < near_wp_fraction, rng.uniform(5, 60, n), rng.uniform(60, 800, n))
    a = rng.uniform(0, 2 * np.pi, n)
    wx, wy = x + r * np.sin(a), y + r * np.cos(a)
    ctrl = rng.random(n) > 0.1
    f = Fleet.make(x, y, h, wx, wy, controlled=ctrl, pad=rng.uniform(0, 15, n) if pad else None,
                   speed=rng.uniform(6.0, 18.0, n) if speed else None)
    return f


def assert_agree(f, looping, p, mode):
    d = apf.step(f, APFState(looping=looping.copy()), p, mode)
    rb, rt, rf, rl = reference.step(f, APFState(looping=looping.copy()), p, mode)
    np.testing.assert_allclose(d.f_rep, np.array(rf).reshape(-1, 2), rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(d.turn, np.array(rt), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.mod(d.bearing - np.array(rb) + 180, 360) - 180, 0, atol=1e-9)
    assert d.looping.tolist() == rl
    return d


@pytest.mark.parametrize("seed, n, side, pad", [(1, 8, 300, False), (2, 32, 500, False), (3, 64, 400, True),
                                                 (4, 120, 1000, False), (5, 40, 150, True)])
@pytest.mark.parametrize("mode", ["paper", "tuned"])
def test_vectorised_agrees_with_reference(seed, n, side, pad, mode):
    rng = np.random.default_rng(seed)
    # the tuned fields act on threats only (closing, a small predicted miss): a denser sky
    f = random_fleet(rng, n, side * (0.5 if mode == "tuned" else 1.0), pad=pad)
    d = assert_agree(f, rng.random(n) < 0.2, P, mode)
    assert d.n_emitters.sum() > 0            # the fleets are dense enough to be a test


@pytest.mark.parametrize("mode", ["paper", "tuned"])
def test_many_random_fleets(mode):
    acting = 0
    for seed in range(60):
        rng = np.random.default_rng(1000 + seed)
        n = int(rng.integers(2, 50))
        f = random_fleet(rng, n, float(rng.uniform(80, 600)), pad=seed % 2 == 0, speed=seed % 3 == 0)
        acting += int(assert_agree(f, rng.random(n) < 0.2, P, mode).n_emitters.sum())
    assert acting > 100


# every switch of the tuned policy away from its default, and its constants moved
TUNED_VARIANTS = [
    {"tuned_cpa": False}, {"tuned_tlos": False}, {"tuned_reciprocal": False},
    {"tuned_rhr": True}, {"tuned_rhr": True, "rhr_stand_on": 0.5, "rhr_t_tie": 6.0},
    {"tuned_closing": True}, {"tuned_priority": False}, {"tuned_loop_straight": False},
    {"cpa_d_bias": 0.0}, {"cpa_d_bias": 30.0}, {"cpa_urgency_exp": 2.0, "cpa_horizon": 6.0, "cpa_d_safe": 60.0},
    {"tuned_cpa": False, "tuned_reciprocal": False, "tuned_priority": False},
]


@pytest.mark.parametrize("changes", TUNED_VARIANTS, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
def test_tuned_switches_agree_with_reference(changes):
    p = P.replace(**changes)
    for seed in range(12):
        rng = np.random.default_rng(2000 + seed)
        n = int(rng.integers(4, 40))
        f = random_fleet(rng, n, float(rng.uniform(80, 400)), pad=seed % 2 == 0, speed=seed % 3 == 0)
        assert_agree(f, rng.random(n) < 0.2, p, "tuned")


def test_tuned_head_on_turns_both_right():
    # the head-on bias in the reference: dead ahead of each other, no miss -> both to their right
    f = Fleet.make([0.0, 0.0], [0.0, 60.0], [0.0, 180.0], [0.0, 0.0], [1000.0, -1000.0])
    d = assert_agree(f, np.zeros(2, bool), P, "tuned")
    assert d.turn[0] > 0 and d.turn[1] > 0


def test_none_mode_agrees_with_reference():
    rng = np.random.default_rng(9)
    f = random_fleet(rng, 30, 500)
    d = apf.step(f, None, P, "none")
    rb, rt, _, _ = reference.step(f, None, P, "none")
    np.testing.assert_allclose(d.turn, rt, atol=1e-9)
