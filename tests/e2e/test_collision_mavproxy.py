"""MAVProxy, a GCS nobody here wrote, receives our alerts through --forward (issue 15).

fleet (8 aircraft, a forced head-on pair) -> groundstation run --forward udpout -> MAVProxy
(--master udpin, writing its own .tlog). MAVProxy decodes what its master sends and logs it;
its log must hold MAVLink COLLISION (247) about each aircraft of the pair, sent in that
aircraft's name, naming the other as the threat, from GLOBAL_POSITION_INT data, at a rising
threat level and cleared (NONE) at the end; and our STATUSTEXT alerts. Loopback only, free
ports, every process stopped even on failure; skips without MAVProxy (the peers extra has it).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.tools.replay import read_tlog

from .conftest import REPO, free_udp_port
from .test_web import HEAD_ON, head_on_course

sys.path.insert(0, str(REPO / "tests"))
from test_replay_mavproxy import find_mavproxy  # noqa: E402


def stop(proc, sig=signal.SIGTERM):
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.mark.e2e
# a live service at 4x beside a fleet: beside three other workers on 2 cores it once missed the
# pair's resolution, so it runs alone
@pytest.mark.alone
@pytest.mark.skipif(find_mavproxy() is None, reason="MAVProxy not installed: set MAVPROXY=path/to/mavproxy.py, "
                    "put mavproxy.py on PATH, or install the peers extra")
def test_mavproxy_logs_our_collision_messages_through_forward(tmp_path):
    course = head_on_course(tmp_path / "head_on.course")
    port, gcs = free_udp_port(), free_udp_port()
    log = tmp_path / "mavproxy.tlog"
    speed, origin = 4.0, time.monotonic()
    procs = []

    def start(name, args, cwd=tmp_path, **kw):
        out = open(tmp_path / f"{name}.out", "w")
        p = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=cwd, **kw)
        procs.append((p, out))
        return p

    try:
        (tmp_path / "state").mkdir()
        mp = start("mavproxy", [find_mavproxy(), f"--master=udpin:127.0.0.1:{gcs}", "--daemon", "--non-interactive",
                                f"--state-basedir={tmp_path / 'state'}", f"--logfile={log}"], stdin=subprocess.DEVNULL)
        end = time.monotonic() + 60
        while "Waiting for heartbeat" not in (tmp_path / "mavproxy.out").read_text():
            assert mp.poll() is None, (tmp_path / "mavproxy.out").read_text()
            assert time.monotonic() < end, "MAVProxy did not start listening in 60 s"
            time.sleep(0.1)
        svc = start("gs", [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                           "--forward", f"udpout:127.0.0.1:{gcs}", "--duration", "60",
                           "--sim-clock", f"{speed}@{origin}"], cwd=REPO)
        end = time.monotonic() + 20
        while " open" not in (tmp_path / "gs.out").read_text():
            assert svc.poll() is None and time.monotonic() < end, (tmp_path / "gs.out").read_text()
            time.sleep(0.05)
        start("fleet", [sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs", f"udpout:127.0.0.1:{port}",
                        "--bind", "127.0.0.1", "--duration", "62", "--clock-origin", str(origin), "--speed", str(speed),
                        "--quiet"], cwd=REPO)
        # until our log says the pair's alert cleared, then a second more for the cleared reports
        end = time.monotonic() + 40
        clear = f"alert clear: APF alert clear {HEAD_ON[0]}-{HEAD_ON[1]}"
        while clear not in (tmp_path / "gs.out").read_text():
            assert svc.poll() is None and time.monotonic() < end, (tmp_path / "gs.out").read_text()[-3000:]
            time.sleep(0.1)
        time.sleep(1.5)
        stop(mp, signal.SIGINT)
    finally:
        for p, out in reversed(procs):
            stop(p, signal.SIGINT if p.args[0] == find_mavproxy() else signal.SIGTERM)
            out.close()
    got = [(t, m) for t, m in read_tlog(str(log)).records]
    col = [m for _, m in got if m.get_type() == "COLLISION"]
    assert col, "MAVProxy logged no COLLISION"
    for me in HEAD_ON:
        mine = [m for m in col if m.get_srcSystem() == me]
        other = HEAD_ON[1] if me == HEAD_ON[0] else HEAD_ON[0]
        assert mine, f"no COLLISION about sysid {me}"
        assert {m.id for m in mine} == {other}
        assert {m.src for m in mine} == {mavlink.MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT}
        levels = [m.threat_level for m in mine]
        assert levels[0] == mavlink.MAV_COLLISION_THREAT_LEVEL_LOW
        assert mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH in levels
        assert levels[-1] == mavlink.MAV_COLLISION_THREAT_LEVEL_NONE
        assert any(m.action == mavlink.MAV_COLLISION_ACTION_MOVE_HORIZONTALLY for m in mine)
        assert min(m.horizontal_minimum_delta for m in mine) < 24.0
        assert all(m.time_to_minimum_delta >= 0 for m in mine)
    texts = [m.text for _, m in got if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == 255]
    assert any(t.startswith(f"APF advisory {HEAD_ON[0]}-{HEAD_ON[1]}") for t in texts), texts
    assert f"APF alert clear {HEAD_ON[0]}-{HEAD_ON[1]}" in texts
