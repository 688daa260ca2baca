"""A landing through crossing traffic on real ArduPlane SITL under the service at its defaults
(tests/sitl_landing.py): the landing aircraft is an obstacle with right of way.

Skipped unless ARDUPLANE_SITL names a built ArduPlane SITL binary. Four aircraft cross one centre
while a fifth, in its landing sequence from its takeoff on (DO_LAND_START), flies its approach
over the same centre at their height and lands beyond it. With no service all five meet there
(docs/results.md). Asserted:

- the lander is never commanded (no intervention, no target), and the service saw it landing;
- no aircraft comes within 24 m of it while it is airborne (horizontally, 10 Hz truth);
- it lands and disarms, and every aircraft ends in AUTO.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/
import sitl                                                            # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600), pytest.mark.xdist_group("busy"),
              pytest.mark.skipif(sitl.missing() is not None, reason=sitl.missing() or "")]

AUTO = 10


def test_a_landing_through_crossing_traffic_is_never_commanded_and_kept_clear_of():
    import sitl_landing
    r = sitl_landing.run(seconds=90.0, progress=lambda *a: None)
    assert r["lander_commanded"] == 0 and r["interventions"][r["lander"]] == 0, r["lander_decisions"]
    assert "landing" in [p["phase"] for p in r["lander_phases"]], r["lander_phases"]
    sep = r["lander_sep"]
    assert sep["airborne_s"] > 30.0, sep
    assert sep["closest_m"] >= 24.0, sep
    assert r["lander_landed_disarmed"], r["lander_modes"]
    assert set(r["modes_at_exit"]) == {AUTO}, r["modes_at_exit"]
