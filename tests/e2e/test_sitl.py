"""Two real ArduPlane SITL aircraft (tests/sitl.py) on a crossing course at one altitude.

Skipped unless ARDUPLANE_SITL names a built ArduPlane SITL binary. A skeleton for tests of the
service against real autopilots: for now it checks what the service relies on, that both
aircraft are airborne in AUTO at the course altitude and stream positions that the service's own
decoder accepts, from component 1 of sysids 1 and 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/, for sitl
import sitl                                                            # noqa: E402
import sitl_crossing                                                   # noqa: E402
from groundstation.mav.position import decode_global_position_int          # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300),
              pytest.mark.skipif(sitl.missing() is not None, reason=sitl.missing() or "")]

ALT = 100.0
SPEEDUP = 2.0
BASE = (-35.363262, 149.165237)


def crossing():
    """A flies east from BASE, B north from 750 m east and 750 m south of it: their legs cross
    750 m east of BASE, each about 750 m from its home."""
    a_home = sitl.Home(*BASE, 584.0, 90.0)
    b_lat, b_lon = sitl.offset(*sitl.offset(*BASE, 90, 750), 180, 750)
    b_home = sitl.Home(b_lat, b_lon, 584.0, 0.0)
    a_wps = [sitl.offset(*BASE, 90, 1500), sitl.offset(*BASE, 90, 3000)]
    b_wps = [sitl.offset(b_lat, b_lon, 0, 1500), sitl.offset(b_lat, b_lon, 0, 3000)]
    return [a_home, b_home], [a_wps, b_wps]


def test_two_sitl_aircraft_on_a_crossing_course_are_airborne_and_stream_positions():
    homes, missions = crossing()
    with sitl.Sitl(homes, speedup=SPEEDUP) as fleet:
        assert [ac.sysid for ac in fleet] == [1, 2]
        assert len({ac.instance for ac in fleet}) == 2
        procs = [ac.proc for ac in fleet]
        fleet.airborne(missions, alt=ALT, cruise=22)
        for ac in fleet:
            ac.log.clear()
            ac.logging = True
        fleet.sleep(10 / SPEEDUP)                    # 10 s of SITL time
        for ac, home in zip(fleet, homes):
            msgs = [m for _, m in ac.log]
            hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
            gpis = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
            assert {(m.get_srcSystem(), m.get_srcComponent()) for m in hbs + gpis} == {(ac.sysid, 1)}
            assert hbs[-1].custom_mode == sitl.AUTO
            assert hbs[-1].base_mode & sitl.M.MAV_MODE_FLAG_SAFETY_ARMED
            assert len(gpis) >= 8                    # the default 1 Hz (SR/MAVn_POSITION 1)
            last = decode_global_position_int(gpis[-1])
            assert last, last
            assert abs(last.alt_rel - ALT) < 15
            assert last.ground_speed > 15
            # on its way out along its leg (east for A, north for B)
            assert sitl.distance(home.lat, home.lon, gpis[-1].lat / 1e7, gpis[-1].lon / 1e7) > 300
        # both heading for the same crossing point
        ca, cb = (decode_global_position_int(ac.gpi()).course() for ac in fleet)
        assert abs((ca - 90 + 180) % 360 - 180) < 30 and abs((cb + 180) % 360 - 180) < 30
    assert all(p.poll() is not None for p in procs)       # the context manager stopped them


# Measured under the service at its defaults (tests/sitl_crossing.py, 180 s at speedup 1): 0
# collisions in every run (4 and 8 aircraft at 22 and 12 m/s, and a mixed 12/22 fleet), against
# 15 to 112 with no service; so zero is asserted.
@pytest.mark.timeout(900)
@pytest.mark.parametrize("planes, cruise", [(4, 22.0), (8, 22.0), (8, [12.0, 22.0])],
                         ids=["4x22", "8x22", "8-mixed-12-22"])
def test_sitl_aircraft_crossing_under_the_service_at_its_defaults_never_collide_and_end_in_auto(planes, cruise):
    """Issue 12: real SITL ArduPlanes meeting at one centre, 120 s scored under ``groundstation
    run`` at its defaults (speedup 1: the service runs on wall time). No collision, and every
    aircraft back in AUTO 10 s after the service hands back."""
    r = sitl_crossing.run(planes=planes, cruise=cruise, seconds=120.0, service=True, speedup=1.0)
    print()
    print(sitl_crossing.table(r))
    w = r["window"]
    assert r["service_rc"] == 0, r["service_stderr_tail"]
    assert r["service_summary"] is not None, r["service_stderr_tail"]
    assert r["modes_at_exit"] == [sitl.AUTO] * planes, r["modes_at_exit"]
    assert all(r["armed_at_exit"])
    assert all(n > 0 for n in r["waypoints"]), r["waypoints"]
    assert w["collisions"] == 0, w
    # the hand-back at exit waited for clear air: nobody collides after the service is gone either
    assert r["after_window"] is None or r["after_window"]["collisions"] == 0, r["after_window"]
