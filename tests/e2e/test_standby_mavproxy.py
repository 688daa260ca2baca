"""Issue 18 behind MAVProxy: two services on two of its --outs, the first killed with SIGKILL.

tests/standby_mavproxy.py does the run (MAVProxy, the demo course's 8 fake ArduPlanes, two
``groundstation run``, on loopback with free ports, every process stopped whatever happens)
and measures it from the records: each service's tlog, MAVProxy's own log, the fleet's truth.
Here it runs for 40 simulated seconds at twice real time; the script runs longer ones
(``flock /tmp/heavy.lock .venv/bin/python tests/standby_mavproxy.py --seconds 120 --baseline``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import standby_mavproxy as sm                                     # noqa: E402


@pytest.mark.e2e
@pytest.mark.skipif(sm.find_mavproxy() is None, reason="MAVProxy not installed: ./run test installs it (the "
                    "peers extra); or set MAVPROXY=path/to/mavproxy.py")
def test_two_services_behind_mavproxy_one_commands_and_the_standby_takes_over_within_3_5_s(tmp_path):
    r = sm.run(seconds=40.0, speed=2.0, kill_holding=1, workdir=tmp_path)
    print(sm.report(r))
    # the later one stood by, and service 1 was killed mid-intervention
    assert r["service2_role_at_kill"] == "standby" and r["held_at_kill"], r
    assert r["roles"]["service1_last"] == "active"
    assert [c[1] for c in r["roles"]["service2_changes"]] in (["standby", "active"], ["standby", "active", "stopping"])
    # exactly one commands: the standby sent nothing before the kill, and no second of the run
    # saw both command one aircraft
    assert r["service2_commands_before_kill"] == 0 and r["commands"][0] > 0
    assert r["both_commanded_ticks"] == 0, r["both_commanded"]
    # the standby's first command came 3 to 3.5 s after the last sign of life it heard (the
    # aircraft's last answer to service 1's TIMESYNC), by its own log and by MAVProxy's
    assert 2.9 <= r["takeover_after_last_sign_s"] <= 3.5, r
    assert r["mavproxy_log"]["takeover_after_last_sign_s"] <= 3.5, r["mavproxy_log"]
    # nobody collided while guarded, and every aircraft was handed back
    assert r["truth"]["collisions"] == 0, r["truth"]["encounters_under_12m"]
    assert r["truth"]["final_modes"] == ["AUTO"] * 8 and r["service2"]["held_at_exit"] == []
    assert r["service2"]["aircraft"] == 8
