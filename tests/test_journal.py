"""The journal of held aircraft: atomic, strict, and a crash never leaves a torn record; and the
other outputs that must survive a kill -9 (one atomic writer for all, the tlog flushed every tick)."""

from __future__ import annotations

import json
import os

import pytest

from groundstation.shell import journal
from groundstation.shell.journal import Held, JournalError

H1 = Held(0, 1, "holding", (-35.36, 149.16, 100.0), 3, 12.5)
H2 = Held(1, 7, "returning", None, 1, 13.0)


def test_what_is_written_is_read_back(tmp_path):
    p = tmp_path / "j.json"
    journal.write(p, [H1, H2], {"pid": 1})
    assert journal.read(p) == [H1, H2]
    assert [f.name for f in tmp_path.iterdir()] == ["j.json"]               # no temporary left behind
    assert journal.read(tmp_path / "none.json") == []


def test_a_crash_mid_write_leaves_the_previous_record(tmp_path, monkeypatch):
    p = tmp_path / "j.json"
    journal.write(p, [H1])

    def crash(*a):
        raise OSError("power cut")             # after the temporary file, before the rename
    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        journal.write(p, [H1, H2])
    monkeypatch.undo()
    assert journal.read(p) == [H1]            # the old record, whole


@pytest.mark.parametrize("content, says", [
    (b"", "empty"), (b"   \n", "empty"), (b'{"version": 1, "held": [', "torn"),
    (b"\x00\xff\xfe garbage", "torn or garbage"), (b"[]", "not a version 1"),
    (b'{"version": 2, "held": []}', "not a version 1"),
    (b'{"version": 1, "held": [{"link": 0}]}', "entry 0"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 0, "state": "holding", "target": null, "resume_seq": 1}]}', "sysid"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 1, "state": "flying", "target": null, "resume_seq": 1}]}', "state"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 1, "state": "holding", "target": [91, 0, 0], "resume_seq": 1}]}', "target"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 1, "state": "holding", "target": [1, 2, NaN], "resume_seq": 1}]}', "target"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 1, "state": "holding", "target": null, "resume_seq": true}]}', "resume_seq"),
    (b'{"version": 1, "held": [{"link": 0, "sysid": 1, "state": "holding", "target": null, "resume_seq": 1},'
     b' {"link": 0, "sysid": 1, "state": "holding", "target": null, "resume_seq": 2}]}', "twice"),
])
def test_a_bad_journal_is_a_clear_error_never_a_wrong_hand_back(tmp_path, content, says):
    p = tmp_path / "j.json"
    p.write_bytes(content)
    with pytest.raises(JournalError, match=says) as e:
        journal.read(p)
    assert str(p) in str(e.value)


def test_every_truncation_of_a_good_journal_is_refused_or_whole(tmp_path):
    p = tmp_path / "j.json"
    journal.write(p, [H1, H2])
    good = p.read_bytes()
    for n in range(len(good)):
        p.write_bytes(good[:n])
        try:
            got = journal.read(p)
        except JournalError:
            continue
        assert got == [H1, H2], n              # a prefix that parses must be the whole record


def test_the_default_journal_is_one_per_link_set(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    a = journal.default_path(["udpin:0.0.0.0:14550", "tcp:1.2.3.4:5760"])
    assert a == journal.default_path(["tcp:1.2.3.4:5760", "udpin:0.0.0.0:14550"])
    assert a != journal.default_path(["udpin:0.0.0.0:14551"])
    assert a.parent == tmp_path / "groundstation"


def test_the_service_sets_a_bad_journal_aside_and_starts_holding_nothing(tmp_path):
    from groundstation.shell.service import Service, ServiceConfig
    p = tmp_path / "j.json"
    p.write_text('{"version": 1, "held": [')
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], state=str(p)))
    assert svc.core.roles.inherited == {} and (tmp_path / "j.json.bad").exists() and not p.exists()
    svc.close()
    p.write_text(json.dumps({"version": 1, "held": [H1.as_dict()]}))
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], state=str(p)))
    assert list(svc.core.roles.inherited) == [(0, 1)]
    svc.close()


def test_a_kill_9_at_any_moment_of_a_rewrite_loop_leaves_a_whole_file(tmp_path):
    """write_atomic (the journal's, the status file's and the summary's writer) in a tight loop
    in a child process, killed by SIGKILL at ten different moments: each time the file is the
    whole of one of the versions written, never empty, torn or mixed."""
    import random
    import signal
    import subprocess
    import sys
    import time
    p = tmp_path / "s.json"
    loop = ("import json, sys\nfrom groundstation.shell.journal import write_atomic\ni = 0\n"
            "while True:\n    i += 1\n    write_atomic(sys.argv[1], json.dumps({'i': i, 'pad': [i] * 5000}))\n")
    rnd = random.Random(3)
    for trial in range(10):
        child = subprocess.Popen([sys.executable, "-c", loop, str(p)])
        try:
            end = time.monotonic() + 5.0
            while not p.exists() and time.monotonic() < end:
                time.sleep(0.005)
            time.sleep(rnd.uniform(0.0, 0.15))
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(5)
        data = json.loads(p.read_text())
        assert data["pad"] == [data["i"]] * 5000, trial


def test_a_journal_kept_by_a_running_service_is_its_own_and_a_dead_one_s_is_ours(tmp_path):
    """A shared --state: started beside a live writer, a service listens and inherits nothing;
    after the writer is gone (a crash), the same file is a restart's, taken back at once."""
    import subprocess
    import sys
    from groundstation.shell.service import Service, ServiceConfig
    p = tmp_path / "j.json"
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        meta = {**journal.writer_meta(), "pid": writer.pid, "started": journal.process_started(writer.pid)}
        assert journal.writer_running(meta)
        assert not journal.writer_running(journal.writer_meta())                 # ourselves
        assert not journal.writer_running({**meta, "started": "1"})              # the pid, reused
        assert not journal.writer_running({**meta, "host": "elsewhere"})
        journal.write(p, [H1], meta)
        svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], state=str(p)))
        assert svc.core.roles.inherited == {} and svc.core.role.value == "listening"
        svc.close()
    finally:
        writer.kill()
        writer.wait(5)
    assert not journal.writer_running(meta)
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], state=str(p)))
    assert list(svc.core.roles.inherited) == [(0, 1)] and svc.core.role.value == "active"
    svc.close()
    assert journal.read_meta(tmp_path / "none.json") == {} and journal.read_meta(tmp_path / "j.json")["pid"] == writer.pid


def test_two_writers_sharing_one_file_never_rename_each_other_s_temporary_away(tmp_path):
    """Two services on one --state, both active for a moment: each rewrites the file in a loop
    for a second and a half; neither fails, and the file is always one of theirs, whole."""
    import subprocess
    import sys
    p = tmp_path / "shared.json"
    loop = ("import json, sys, time\nfrom groundstation.shell.journal import write_atomic\nend = time.monotonic() + 1.5\n"
            "while time.monotonic() < end:\n    write_atomic(sys.argv[1], json.dumps({'who': sys.argv[2], 'pad': [1] * 2000}))\n")
    writers = [subprocess.Popen([sys.executable, "-c", loop, str(p), who], stderr=subprocess.PIPE, text=True)
               for who in ("a", "b")]
    errors = [w.communicate(timeout=30)[1] for w in writers]
    assert [w.returncode for w in writers] == [0, 0], errors
    assert json.loads(p.read_text())["who"] in ("a", "b")
    assert [f.name for f in tmp_path.iterdir()] == ["shared.json"]


def test_after_every_tick_the_tlog_on_disk_holds_every_frame_so_far(tmp_path):
    """The tlog is flushed at every tick: a kill -9 loses at most what came after the last one
    (the e2e kill test counts that against the fleet's own log; this one cannot miss a writer
    that relies on its buffer, whatever the traffic)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    from groundstation.tools import replay
    from groundstation.mav.codec import pack_frame
    from groundstation.shell.service import Service, ServiceConfig
    tlog = tmp_path / "run.tlog"
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], tlog=str(tlog), journal=False))
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parse = mavlink.MAVLink(None)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 4, 3)
    svc.started = 0.0
    svc.core.start(0.0)
    for k in range(1, 6):
        for _ in range(3):
            svc.on_message(svc.links[0], parse.parse_buffer(pack_frame(ap, hb))[0], float(k))
        svc.tick(float(k))
        on_disk = replay.read_tlog(str(tlog))
        assert on_disk.stopped is None and len(on_disk.records) == svc.tlog.frames >= 3 * k, k
    svc.close()
