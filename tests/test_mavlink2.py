"""MAVLink 2 is set once, in groundstation/__init__.py, before anything imports pymavlink (issue 13).

pymavlink's mavutil chooses the wire protocol when it is imported, from the MAVLINK20
environment variable. Each case runs in a fresh interpreter whose environment has no
MAVLINK20, imports one module of ours first (as a user's program or a command would), then
packs a HEARTBEAT with a connection mavutil opened: it must be a MAVLink 2 frame (0xFD).
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

PROBE = """
import {module}
from pymavlink import mavutil
conn = mavutil.mavlink_connection("udpout:127.0.0.1:9", source_system=255, source_component=190)
frame = conn.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(conn.mav)
print(mavutil.mavlink.WIRE_PROTOCOL_VERSION, hex(frame[0]))
"""


# groundstation.mav.commands is the case that was broken: it imports mavutil and set nothing
@pytest.mark.parametrize("module", ["groundstation", "groundstation.mav.commands", "groundstation.shell.links",
                                    "simlink", "simlink.fake.autopilot", "simlink.world.fleet"])
def test_mavutil_packs_mavlink2_without_the_env_var(module):
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK09", "MAVLINK_DIALECT")}
    env["PYTHONPATH"] = str(REPO)
    out = subprocess.run([sys.executable, "-c", PROBE.format(module=module)], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2.0", "0xfd"], (module, out.stdout)


def test_set_in_one_place_only():
    hits = [str(p.relative_to(REPO)) for d in ("groundstation", "simlink", "tests") for p in (REPO / d).rglob("*.py")
            if 'environ.setdefault("MAVLINK' + '20"' in p.read_text()]
    assert hits == ["groundstation/__init__.py"]
