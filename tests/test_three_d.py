"""Issue 19: altitude. Vertical separation decides threats, the 3-D counts, and vertical resolution
(the APF's gate, the core's plan, the fake's climb, the replay's and the fleet's counts)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from groundstation.avoid import geo, policy, separation
from groundstation.tools import replay
from groundstation.avoid.fleet import Fleet
from groundstation.shell.links import TlogWriter, mavlink
from groundstation.avoid.params import PAPER
from groundstation.shell.service import ServiceConfig
from groundstation.mav.tracks import Track
from simlink.fake.autopilot import Autopilot

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_station import LAT0, LON0, World, east, wp          # noqa: E402

P = PAPER


# --- the APF's vertical gate ------------------------------------------------------------------
def head_on_fleet(z=None, vz=None, z_plan=None):
    # 80 m apart head-on at 11 m/s: a threat to the tuned field in the flat world
    return Fleet.make([0.0, 80.0], [0.0, 0.0], [90.0, 270.0], [1000.0, -1000.0], [0.0, 0.0], z=z, vz=vz,
                      z_plan=z_plan)


def test_a_pair_far_apart_vertically_is_no_threat():
    assert policy.step(head_on_fleet(), None, P, "tuned").repelled.all()                  # flat: a threat
    assert policy.step(head_on_fleet(z=[100.0, 100.0]), None, P, "tuned").repelled.all()  # one layer: too
    assert not policy.step(head_on_fleet(z=[100.0, 170.0]), None, P, "tuned").repelled.any()   # 70 m: not
    assert not policy.step(head_on_fleet(z=[100.0, 170.0]), None, P, "paper").repelled.any()
    assert policy.step(head_on_fleet(z=[100.0, 100.0]), None, P, "coordinated").repelled.all()
    assert not policy.step(head_on_fleet(z=[100.0, 170.0]), None, P, "coordinated").repelled.any()
    # just inside and just outside d_vertical
    assert policy.step(head_on_fleet(z=[100.0, 100.0 + P.d_vertical - 1]), None, P, "tuned").repelled.all()
    assert not policy.step(head_on_fleet(z=[100.0, 100.0 + P.d_vertical + 1]), None, P, "tuned").repelled.any()


def test_the_vertical_threshold_grows_with_the_closure_rate():
    # 60 m apart: clear when both hold altitude, a threat when closing at 10 m/s over the horizon
    assert not policy.step(head_on_fleet(z=[100.0, 160.0]), None, P, "tuned").repelled.any()
    assert policy.step(head_on_fleet(z=[100.0, 160.0], vz=[5.0, -5.0]), None, P, "tuned").repelled.all()
    # opening at the same rate: no threat
    assert not policy.step(head_on_fleet(z=[100.0, 160.0], vz=[-5.0, 5.0]), None, P, "tuned").repelled.any()


def test_a_pair_climbing_and_descending_through_each_other_is_a_threat():
    """100 m apart, closing at 20 m/s over a 12 s horizon: at the end they are 140 m apart the
    other way round, farther than now, but they pass through one level on the way."""
    p = P.replace(cpa_horizon=12.0)
    assert policy.step(head_on_fleet(z=[100.0, 200.0], vz=[10.0, -10.0]), None, p, "tuned").repelled.all()
    # the same separation and rate, opening: no threat
    assert not policy.step(head_on_fleet(z=[100.0, 200.0], vz=[-10.0, 10.0]), None, p, "tuned").repelled.any()


def test_separation_we_gave_does_not_end_the_encounter():
    # 50 m apart now only because they were sent up and down: their mission altitudes are one
    assert not policy.step(head_on_fleet(z=[75.0, 125.0]), None, P, "tuned").repelled.any()
    assert policy.step(head_on_fleet(z=[75.0, 125.0], z_plan=[100.0, 100.0]), None, P, "tuned").repelled.all()


def test_tracks_carry_altitude_and_vertical_speed():
    t = Track(0, 1)
    msg = mavlink.MAVLink_global_position_int_message(1000, int(LAT0 * 1e7), int(LON0 * 1e7), 300000, 100000,
                                                      1100, 0, -250, 9000)        # climbing 2.5 m/s
    assert t.on_global_position_int(msg, 10.0)
    assert t.fix.alt == 100.0 and t.fix.alt_amsl == 300.0 and t.fix.vz == 2.5
    z, vz, pad = t.predicted_alt(12.0, P)
    assert z == pytest.approx(305.0) and vz == 2.5 and pad == pytest.approx(2.0 * P.vz_max)
    assert t.predicted_alt(12.0, P, compensate=False) == (300.0, 2.5, 0.0)


# --- the 3-D counts ---------------------------------------------------------------------------
def test_three_d_counts_need_vertical_closeness_too():
    lat = np.array([LAT0, LAT0, LAT0])
    lon = np.array([LON0, LON0 + 5e-5, LON0 + 1e-4])       # ~4.5 m apart in a row
    x, y = np.array([0.0, 4.5, 9.1]), np.zeros(3)
    enc = separation.close_pairs(lat, lon, x, y, P.d_conflict, P.d_collision, alt=[100.0, 108.0, 170.0],
                                 h_conflict=P.h_conflict, h_collision=P.h_collision)
    assert enc.n_conflicts == 3 and enc.n_collisions == 3          # 2-D: every pair
    assert enc.n_conflicts_3d == 1 and enc.n_collisions_3d == 1    # 3-D: only the 8 m pair
    flat = separation.close_pairs(lat, lon, x, y, P.d_conflict, P.d_collision)
    assert flat.n_conflicts_3d == flat.n_conflicts == 3            # no altitudes: the flat world


def write_layered_log(path, seconds=30, rate=4, vertical=70.0):
    """Two aircraft crossing head-on over one point, ``vertical`` metres apart."""
    mavs = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)}
    clock = type("C", (), {"t": 1_800_000_000.0, "__call__": lambda self: self.t})()
    fh = TlogWriter(str(path), clock=clock, append=False)
    try:
        for k in range(seconds * rate + 1):
            t = k / rate
            clock.t = 1_800_000_000.0 + t
            for s in (1, 2):
                if k % rate == 0:
                    fh.write(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING,
                                                               mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10,
                                                               mavlink.MAV_STATE_ACTIVE, 3).pack(mavs[s]))
                d = -165.0 + 11.0 * t if s == 1 else 165.0 - 11.0 * t       # meet at t = 15
                lat, lon = geo.destination(LAT0, LON0, 90.0 if d >= 0 else 270.0, abs(d))
                rel = 100.0 + (vertical if s == 2 else 0.0)
                fh.write(mavlink.MAVLink_global_position_int_message(
                    int(t * 1000), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), int((500 + rel) * 1000),
                    int(rel * 1000), 0, (1100 if s == 1 else -1100), 0, (9000 if s == 1 else 27000)).pack(mavs[s]))
    finally:
        fh.close()
    return path


def test_replay_of_a_layered_log_counts_3d_beside_2d(tmp_path):
    rep, _ = replay.analyse(str(write_layered_log(tmp_path / "layers.tlog")))
    assert rep.collisions >= 1 and rep.conflicts >= 2              # through each other, seen from above
    assert rep.conflicts_3d == 0 and rep.collisions_3d == 0        # 70 m apart
    assert rep.advisories == []                                    # and the APF would have advised nothing
    e = rep.encounters[0]
    assert e["collision"] and not e["collision_3d"] and e["vertical_at_closest_m"] == pytest.approx(70.0, abs=0.1)
    same, _ = replay.analyse(str(write_layered_log(tmp_path / "one.tlog", vertical=0.0)))
    assert same.collisions_3d == same.collisions >= 1 and same.advisories


# --- in the core, against the fake ArduPlane --------------------------------------------------
def head_on(alt_b=100.0, gap=1400.0):
    kw = dict(airframe="arduplane")
    a = Autopilot(1, (LAT0, LON0, 100.0), [wp(gap), wp(gap + 600.0), wp(gap + 1200.0)], 0.0, heading=90.0, **kw)
    b = Autopilot(2, (*east(gap), alt_b), [wp(0.0, alt_b), wp(-600.0, alt_b), wp(-1200.0, alt_b)], 0.0,
                  heading=270.0, **kw)
    return a, b


def fly(resolve, alt_b=100.0, seconds=70.0, **cfg):
    a, b = head_on(alt_b)
    w = World([a, b], ServiceConfig(connect=["sim"], download_missions=True, resolve=resolve, **cfg))
    rec = []
    w.run(seconds, each_tick=lambda w: rec.append((float(geo.distance(a.lat, a.lon, b.lat, b.lon)),
                                                   a.alt_rel, b.alt_rel)))
    return w, a, b, np.array(rec)


def test_aircraft_in_different_layers_are_left_alone():
    w, a, b, rec = fly("both", alt_b=170.0)
    assert rec[:, 0].min() < 12.0                  # they pass right over each other
    assert w.gs.interventions == 0 and not w.sent_to(1, "MISSION_ITEM_INT") and not w.sent_to(2, "MISSION_ITEM_INT")


@pytest.mark.parametrize("resolve", ["vertical", "both"])
def test_one_climbs_the_other_descends_and_both_return_to_their_mission_altitude(resolve):
    # a floor below the mission's altitude (by default it is the mission's lowest en-route
    # waypoint, 100 m here, and nobody descends: the next test)
    w, a, b, rec = fly(resolve, alt_floor=40.0)
    k = int(np.argmin(rec[:, 0]))
    # a tie at 100 m: the higher sysid (2) climbs, 1 descends
    assert rec[k, 2] - 100.0 > 10.0 and 100.0 - rec[k, 1] > 10.0, rec[k]
    assert rec[k, 2] - rec[k, 1] >= P.h_conflict                    # no 3-D conflict at the closest point
    ta = [m.z for _, m in w.sent_to(1, "MISSION_ITEM_INT")]
    tb = [m.z for _, m in w.sent_to(2, "MISSION_ITEM_INT")]
    assert ta and tb and max(ta) <= 100.0 and min(tb) >= 100.0
    assert min(ta) >= 100.0 - P.resolve_dz - 1e-6 and max(tb) <= 100.0 + P.resolve_dz + 1e-6
    # every target led at most resolve_lead_s of the 5 m/s limits ahead of the altitude
    assert max(abs(z - 100.0) for z in ta + tb) <= P.resolve_dz
    assert w.gs.interventions >= 2 and not w.vehicle(1).guided.holding and not w.vehicle(2).guided.holding
    # every hold names its intruder, also one begun on the climb's longer horizon
    assert all(e["why"].startswith("intruder sysid") for e in w.gs.interventions_log), list(w.gs.interventions_log)
    assert rec[-1, 1] == pytest.approx(100.0, abs=2.0) and rec[-1, 2] == pytest.approx(100.0, abs=2.0)
    if resolve == "vertical":
        assert rec[k, 0] < 24.0                 # it kept to its course: the miss is all vertical


@pytest.mark.parametrize("resolve", ["vertical", "both"])
def test_no_target_below_the_lowest_en_route_waypoint_by_default(resolve):
    """The default floor is the aircraft's lowest en-route mission altitude: the lower of the
    pair holds its altitude, the higher climbs, and they still pass apart in three dimensions."""
    w, a, b, rec = fly(resolve)
    z = [m.z for s in (1, 2) for _, m in w.sent_to(s, "MISSION_ITEM_INT")]
    assert z and min(z) >= 100.0 and max(z) > 110.0, sorted(set(z))
    k = int(np.argmin(rec[:, 0]))
    assert rec[k, 0] >= P.d_conflict or abs(rec[k, 2] - rec[k, 1]) >= P.h_collision, rec[k]


def test_horizontal_keeps_the_altitude():
    w, a, b, rec = fly("horizontal")
    assert w.gs.interventions >= 2
    assert {m.z for _, m in w.sent_to(1, "MISSION_ITEM_INT") + w.sent_to(2, "MISSION_ITEM_INT")} == {100.0}
    assert np.abs(rec[:, 1:] - 100.0).max() < 1.0


def test_the_floor_and_ceiling_bound_the_targets():
    w, a, b, rec = fly("both", alt_floor=95.0, alt_ceiling=108.0)
    z = [m.z for s in (1, 2) for _, m in w.sent_to(s, "MISSION_ITEM_INT")]
    assert z and min(z) >= 95.0 and max(z) <= 108.0
    assert rec[:, 1:].min() > 93.0 and rec[:, 1:].max() < 110.0


def test_bad_resolve_options_are_clear_errors():
    with pytest.raises(ValueError, match="--resolve"):
        ServiceConfig(connect=["sim"], resolve="up").check()
    with pytest.raises(ValueError, match="--alt-floor"):
        ServiceConfig(connect=["sim"], alt_floor=150.0, alt_ceiling=100.0).check()


# --- the fake's height channel ------------------------------------------------------------------
def test_the_fake_climbs_at_most_at_tecs_clmb_max_and_the_easystar_flies_level():
    from simlink.fake.airframe import ArduPlane, Easystar
    m = ArduPlane(P, {"TECS_CLMB_MAX": 3.0})
    alt, rates = 100.0, []
    for _ in range(int(40 / 0.05)):
        alt, vz = m.climb(alt, 150.0, 0.05)
        rates.append(vz)
    assert max(rates) <= 3.0 + 1e-9 and max(rates) > 2.9 and alt == pytest.approx(150.0, abs=0.5)
    assert Easystar(P).climb(100.0, 150.0, 0.05) == (100.0, 0.0)


def test_a_mission_in_msl_is_read_above_home():
    from types import SimpleNamespace as NS

    from groundstation.core.vehicle import alt_above_home as _alt_above_home
    fix = NS(alt=100.0, alt_amsl=684.0)                    # home at 584 m MSL
    assert _alt_above_home(NS(frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, alt=120.0), fix) == 120.0
    assert _alt_above_home(NS(frame=mavlink.MAV_FRAME_GLOBAL_INT, alt=704.0), fix) == 120.0
    assert _alt_above_home(NS(frame=mavlink.MAV_FRAME_GLOBAL_INT, alt=704.0), None) is None
    assert _alt_above_home(NS(frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, alt=50.0), fix) is None
