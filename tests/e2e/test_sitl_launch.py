"""Converging takeoffs under a fence on real ArduPlane SITL, under the service at its defaults
(tests/sitl_launch.py): what the service promises an aircraft on its takeoff and in its fence.

Skipped unless ARDUPLANE_SITL names a built ArduPlane SITL binary. Four aircraft of
``final_16_500m_1`` take off together toward the field's centre inside the course's bounding box
widened by 40 m (FENCE_ACTION RTL, enabled once all are above 60 m), 60 s scored after that. It
asserts the service's promises, not the separation (the separation of this launch is measured by
``python -m tests.sitl_launch`` and reported in docs/results.md):

- no command to an aircraft before its takeoff completes (ArduPlane's "Takeoff complete");
- no guided target below 50 m above home;
- no aircraft breaches its fence while the service holds it (an RTL straight out of GUIDED);
- every aircraft in AUTO, or in its fence's RTL, at the end: the service handed back all it took.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/
import sitl                                                            # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600), pytest.mark.xdist_group("busy"),
              pytest.mark.skipif(sitl.missing() is not None, reason=sitl.missing() or "")]

AUTO, RTL, GUIDED = 10, 11, 15


def test_converging_takeoffs_under_a_fence_are_never_commanded_on_their_takeoff_nor_out_of_the_fence():
    import sitl_launch
    from shared_data import au2011_or_skip
    au2011_or_skip()
    r = sitl_launch.run(planes=4, seconds=60.0, progress=lambda *a: None)
    assert r["service_rc"] == 0
    assert all(a["takeoff_complete_s"] is not None for a in r["aircraft"]), r["aircraft"]
    assert r["commanded_before_takeoff_complete"] == [], r["commanded_before_takeoff_complete"]
    assert r["lowest_target_alt_m"] is None or r["lowest_target_alt_m"] >= 50.0, r["lowest_target"]
    for a in r["aircraft"]:
        changes = [m for _, m in a["modes"]]
        held_breach = [k for k in range(1, len(changes)) if changes[k] == RTL and changes[k - 1] == GUIDED]
        assert not held_breach, (a["sysid"], a["modes"], a["fence_texts"])
    assert set(r["modes_at_exit"]) <= {AUTO, RTL}, r["modes_at_exit"]
