"""The plan step (groundstation.avoid.plan): decisions to steer and release actions."""

import numpy as np

from groundstation.avoid import geo

LAT0, LON0 = -35.36, 149.16


def two_aircraft(x, y, wx, p=None):
    """Two controlled aircraft at the paper's speed flying north (waypoints at (wx, 3000)), their
    picture, and the APF's decision with nothing acting ("none")."""
    from groundstation.avoid import apf
    from groundstation.avoid.fleet import Fleet
    from groundstation.avoid.params import PAPER
    from groundstation.avoid.plan import Picture
    p = PAPER if p is None else p
    frame = geo.LocalFrame(LAT0, LON0)
    v = 11.176
    f = Fleet.make(np.array(x, float), np.array(y, float), np.array([0.0, 0.0]), np.array(wx, float),
                   np.array([3000.0, 3000.0]), controlled=np.array([True, True]), speed=np.array([v, v]))
    lat, lon = frame.to_geo(f.x, f.y)
    pic = Picture(f, p, np.asarray(lat), np.asarray(lon), np.array([v, v]), np.array([100.0, 100.0]))
    return pic, apf.step(f, None, PAPER, "none")


def test_the_hand_back_test_takes_the_others_on_the_bearings_they_are_being_steered_on():
    """A, clear of every field for the hold time, would be released; but B, being steered west
    this decision (its mission runs north, clear of A's), crosses A's mission ahead: A is kept."""
    from groundstation.avoid.plan import Steer, plan
    pic, d = two_aircraft([0.0, 200.0], [0.0, 200.0], [0.0, 200.0])
    d.bearing[1] = 270.0
    d.n_emitters[1] = 1                    # B repelled (by a third aircraft) and steered west
    _, acts = plan(d, pic, np.array([True, True]), np.array([True, True]), np.array([0.0, 0.0]), [1, 1],
                   [100.0, 100.0], now=100.0, policy="intervene", hold_s=3.0, lookahead_s=15.0)
    assert [type(a) for a in acts if a.row == 0] == [Steer]


def test_a_held_aircraft_whose_mission_leaves_its_fence_is_not_handed_back():
    """Two aircraft far apart, nothing repels either: each would be handed back. The one whose
    mission, flown from here, is predicted to leave its fence (``mission_exits``) is kept and
    steered; the other goes back."""
    from groundstation.avoid.params import PAPER
    from groundstation.avoid.plan import Release, Steer, plan
    pic, d = two_aircraft([0.0, 5000.0], [0.0, 0.0], [0.0, 5000.0], PAPER.replace(handback_horizon=0.0))

    def acts(exits):
        _, out = plan(d, pic, np.array([True, True]), np.array([True, True]), np.array([0.0, 0.0]), [1, 1],
                      [100.0, 100.0], now=100.0, policy="intervene", hold_s=3.0, lookahead_s=15.0,
                      check_mission=False,
                      mission_exits=None if exits is None else (lambda rows: exits))
        return {a.row: type(a) for a in out}
    assert acts(None) == {0: Release, 1: Release}
    assert acts(np.array([True, False])) == {0: Steer, 1: Release}
