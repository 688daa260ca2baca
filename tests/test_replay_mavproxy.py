"""Replay of a .tlog written by MAVProxy as a router between a fleet and the service (issue 6).

tests/data/mavproxy_fleet.tlog was captured with MAVProxy 1.8.75 between ``simlink fleet``
(4 aircraft, tests/data/mavproxy_fleet.course, 25 s at real time, no avoidance) and
``groundstation run --avoidance none`` on MAVProxy's --out port; tests/data/README.md has the
commands. What is particular to MAVProxy's log, and is checked here:

* it logs both directions: besides the aircraft it holds MAVProxy's own messages (sysid 255,
  component 230: HEARTBEAT of a GCS, PARAM_REQUEST_LIST, REQUEST_DATA_STREAM, FTP) and what
  the GCS behind it sent and MAVProxy forwarded (255:190, the service's heartbeats, mission
  download and TIMESYNC); none of them is an aircraft;
* every record is stamped with MAVProxy's wall clock when it handled the packet, and the two
  low bits of the stamp carry the link number (0 for the master link, 3 for what MAVProxy
  itself sent): a few microseconds, nothing replay needs to undo;
* aircraft that report at the same instant are stamped a few milliseconds apart, so the
  first second of the replay grid (phased on the first fix) holds only the first aircraft.

The live test regenerates such a log with MAVProxy, which ``./run test`` installs (the peers
extra; also found as MAVPROXY=path/to/mavproxy.py, on PATH, or /tmp/mavproxy-venv/bin), and
is skipped only where it could not be installed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.tools import replay

from replay_truth import assert_replay_agrees_with_truth

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
LOG, COURSE, TRUTH = DATA / "mavproxy_fleet.tlog", DATA / "mavproxy_fleet.course", DATA / "mavproxy_fleet_truth.json"
MAVPROXY_SELF, SERVICE = (255, 230), (255, 190)


def assert_agrees_with_truth(rep, truth: dict) -> None:
    """The shared judgement (tests/replay_truth.py), without second 0: MAVProxy stamps the
    aircraft's first fixes a few ms apart, so the replay's second 0 holds only the first."""
    assert_replay_agrees_with_truth(rep, truth, first_s=1.0)


def raw_records(path: Path):
    """(timestamp in microseconds, sysid, compid) of every record, straight from the bytes."""
    buf = path.read_bytes()
    pos = 0
    out = []
    while pos < len(buf):
        (t_us,) = struct.unpack_from(">Q", buf, pos)
        n = replay._frame_length(buf, pos + 8)
        hdr = buf[pos + 8: pos + 8 + 10]
        out.append((t_us, hdr[5], hdr[6]) if hdr[0] == 0xFD else (t_us, hdr[3], hdr[4]))
        pos += 8 + n
    return out


def check_mavproxy_log(path: Path, truth: dict) -> replay.Report:
    rep, _ = replay.analyse(str(path))
    assert rep.log["complete"], rep.log["stopped"]
    assert [a["sysid"] for a in rep.aircraft] == truth["sysids"]
    assert all(a["components"] == [1] for a in rep.aircraft)
    sources = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in replay.read_tlog(str(path)).records}
    assert {MAVPROXY_SELF, SERVICE} <= sources, "MAVProxy's own and the GCS's messages are in the log"
    # what MAVProxy sent itself carries link number 3 in the timestamp's low bits
    assert all(t & 3 == 3 for t, s, c in raw_records(path) if (s, c) == MAVPROXY_SELF)
    assert rep.duration_s == pytest.approx(truth["duration_s"] - 0.25, abs=0.3)
    assert truth["conflicts"] > 0 and truth["collisions"] > 0, "the course must have encounters"
    assert_agrees_with_truth(rep, truth)
    return rep


# How far the replay's closest approach may be from the truth's. Both sample the same whole
# seconds (the truth every simulated second, the replay on a 1 Hz grid phased on the first fix),
# so what separates them is time, not space: the replay places each aircraft by MAVProxy's
# wall-clock stamp of its 4 Hz GLOBAL_POSITION_INT, which trails the fleet's simulated instant
# by a jitter of up to ~25 ms per aircraft in this log (stamp minus time_boot_ms), and the grid
# is phased on one aircraft's stamp. 45 ms of timing at the largest closing speed, head-on
# 2 x 11.176 m/s, is 1.0 m; a replay whose closest approach is off by a whole metre fails.
CLOSEST_TOL_M = 1.0


def truth_closest(truth: dict) -> list[tuple[list[int], float, float]]:
    """(sysids, t, dist) of each pair's closest second in the fleet's ground truth."""
    sysid = dict(zip(truth["plane_ids"], truth["sysids"]))
    best: dict = {}
    for e in truth["encounters"]:
        key = tuple(sorted((sysid[e["a"]], sysid[e["b"]])))
        if key not in best or e["dist"] < best[key][1]:
            best[key] = (e["t"], e["dist"])
    return sorted(([list(k), t, d] for k, (t, d) in best.items()), key=lambda r: r[1])


def test_committed_mavproxy_log_replays_to_its_truth():
    truth = json.loads(TRUTH.read_text())
    rep = check_mavproxy_log(LOG, truth)
    assert LOG.stat().st_size < 300_000
    want = truth_closest(truth)
    # the truth file's closest approaches: sysids 2-4 8.69 m at 8 s, 1-2 4.83 m at 18 s, 1-4
    # 18.88 m at 22 s (read from the file, not from the replay)
    assert [r[0] for r in want] == [[2, 4], [1, 2], [1, 4]]
    assert [(e["sysids"], e["closest_at_s"]) for e in rep.encounters] == [(k, t) for k, t, _ in want]
    for e, (k, t, d) in zip(rep.encounters, want):
        assert abs(e["closest_m"] - d) < CLOSEST_TOL_M, (k, e["closest_m"], d)
        assert e["collision"] == (d < 12.0)
    # every truth collision is a replay collision; of the truth's conflict-seconds, those within
    # a metre of 24 m may fall either side (replay_truth.SLACK)
    assert rep.collisions == sum(1 for e in truth["encounters"] if e["dist"] < 12.0)
    near = sum(1 for e in truth["encounters"] if 23.0 < e["dist"] < 25.0)
    assert abs(rep.conflicts - len(truth["encounters"])) <= near


def find_mavproxy() -> str | None:
    # the peers extra installs it beside the interpreter running the tests (./run test)
    beside = str(Path(sys.executable).parent / "mavproxy.py")
    for cand in (os.environ.get("MAVPROXY"), beside, shutil.which("mavproxy.py"), "/tmp/mavproxy-venv/bin/mavproxy.py"):
        if cand and os.path.isfile(cand) and os.access(cand, os.X_OK):
            return cand
    return None


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.mark.skipif(find_mavproxy() is None, reason="MAVProxy not installed: set MAVPROXY=path/to/mavproxy.py, "
                    "put mavproxy.py on PATH, or pip install MAVProxy into /tmp/mavproxy-venv")
def test_live_capture_through_mavproxy(tmp_path):
    """fleet -> MAVProxy (udpin master, writes the .tlog) -> groundstation run --avoidance none."""
    duration = 20
    master, gcs = free_udp_port(), free_udp_port()
    log, truth_path = tmp_path / "mavproxy.tlog", tmp_path / "truth.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: list[tuple[subprocess.Popen, object]] = []

    def start(name, args, **kw):
        out = open(tmp_path / f"{name}.out", "w")
        p = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path, env=env, **kw)
        procs.append((p, out))
        return p

    try:
        start("gcs", [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{gcs}",
                      "--avoidance", "none", "--duration", str(duration + 30), "-q"])
        (tmp_path / "state").mkdir()
        mp = start("mavproxy", [find_mavproxy(), f"--master=udpin:127.0.0.1:{master}", f"--out=udpout:127.0.0.1:{gcs}",
                                "--daemon", "--non-interactive", f"--state-basedir={tmp_path / 'state'}",
                                f"--logfile={log}"], stdin=subprocess.DEVNULL)
        end = time.monotonic() + 60
        while "Waiting for heartbeat" not in (tmp_path / "mavproxy.out").read_text():
            assert mp.poll() is None, (tmp_path / "mavproxy.out").read_text()
            assert time.monotonic() < end, "MAVProxy did not start listening in 60 s"
            time.sleep(0.2)
        time.sleep(1.0)     # the service too
        fleet = start("fleet", [sys.executable, "-m", "simlink.fleet_cli", str(COURSE), "--gcs",
                                f"udpout:127.0.0.1:{master}", "--bind", "127.0.0.1", "--duration", str(duration),
                                "--truth", str(truth_path), "--quiet"])
        assert fleet.wait(duration + 60) == 0, (tmp_path / "fleet.out").read_text()
        time.sleep(1.0)     # MAVProxy's log writer is a thread with a queue
        stop(mp, signal.SIGINT)
    finally:
        for p, out in reversed(procs):
            stop(p, signal.SIGINT if p.args[0] == find_mavproxy() else signal.SIGTERM)
            out.close()
    truth = json.loads(truth_path.read_text())
    assert log.stat().st_size < 300_000
    check_mavproxy_log(log, truth)
