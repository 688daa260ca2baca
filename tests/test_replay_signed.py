"""``groundstation replay --forward URL --signing-key FILE`` (issue 14): the re-emitted frames are
signed anew, with fresh timestamps. A keyed receiver (the service's own Verifier, and the
service itself under --require-signing) accepts them and rejects the unsigned version; the
signed frames captured once and sent again are rejected as replays.

The log is tests/data/mavproxy_fleet.tlog (four aircraft through MAVProxy, 25 s; see
tests/data/README.md). Sockets bind 127.0.0.1 port 0 only; the replay subprocess is stopped
even when a test fails.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.tools.replay import read_tlog
from groundstation.shell.service import Service, ServiceConfig
from groundstation.mav.signing import Resigner, Verdict, Verifier, frame_is_signed, key_from_passphrase

REPO = Path(__file__).resolve().parents[1]
LOG = REPO / "tests" / "data" / "mavproxy_fleet.tlog"
PASS = "replayed passphrase"
KEY = key_from_passphrase(PASS)


def test_resigned_frames_verify_keep_their_identity_and_replays_of_them_do_not():
    records = read_tlog(str(LOG)).records
    # (what each record is, taken before signing: packing a message again rewrites its header)
    originals = [bytes(m.get_msgbuf()) for _, m in records]
    ids = [(m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq(), m.to_dict()) for _, m in records]
    assert len(records) > 1000 and not any(frame_is_signed(f) for f in originals)
    r, v = Resigner(KEY), Verifier(KEY)
    now = time.time()
    frames = [r.frame(m, now + 0.001 * k) for k, (_, m) in enumerate(records)]
    assert all(v.check(f, now + 1) is Verdict.GOOD for f in frames)
    back = [mavlink.MAVLink(None).parse_buffer(f)[0] for f in frames]
    assert [(b.get_type(), b.get_srcSystem(), b.get_srcComponent(), b.get_seq(), b.to_dict()) for b in back] == ids
    assert {i[1] for i in ids} >= {1, 2, 3, 4}
    # the same signed frames again: every one a replay
    assert all(v.check(f, now + 2) is Verdict.BAD for f in frames)
    # the log as recorded: unsigned, which a keyed receiver does not take as signed
    assert all(Verifier(KEY).check(f, now) is Verdict.UNSIGNED for f in originals)


def test_an_unknown_message_cannot_be_signed_again_and_says_so():
    unknown = mavlink.MAVLink_unknown(60000, b"\x01\x02")
    assert Resigner(KEY).frame(unknown, time.time()) is None


def replay_into_service(tmp_path, signed: bool, require: bool = True):
    """The log forwarded at 50x into an in-process service keyed with KEY (--require-signing)."""
    key_file = tmp_path / "key"
    key_file.write_text(PASS)
    svc = Service(ServiceConfig(connect=["udpin:127.0.0.1:0"], signing_key=KEY, require_signing=require, avoidance="none",
                         telemetry_hz=0.0, journal=False, download_missions=False))
    proc = None
    try:
        svc.open_links()
        port = svc.links[0].bound_port
        args = [sys.executable, "-m", "groundstation.tools.cli", "replay", str(LOG), "--forward",
                f"udpout:127.0.0.1:{port}", "--speed", "50"] + (["--signing-key", str(key_file)] if signed else [])
        proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < end:
            svc._pump(0.05)
        for _ in range(20):
            svc._pump(0.02)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        return svc, out
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5)
        svc.close()


def test_a_keyed_service_takes_the_signed_replay_and_ignores_the_unsigned_one(tmp_path):
    n = len(read_tlog(str(LOG)).records)
    svc, out = replay_into_service(tmp_path, signed=True)
    assert f"forwarded {n} messages" in out and "signed" in out
    core = svc.core
    aircraft = sorted(v.sysid for v in core.vehicles.values())
    assert aircraft == [1, 2, 3, 4] and all(v.signed for v in core.vehicles.values())
    assert core.rejected == {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}, core.rejected
    assert svc.links[0].messages == n
    svc, out = replay_into_service(tmp_path, signed=False)
    assert f"forwarded {n} messages" in out and "signed" not in out
    assert svc.core.vehicles == {} and svc.core.rejected["unsigned"] == n


def test_signing_key_without_forward_is_refused(tmp_path):
    (tmp_path / "key").write_text(PASS)
    r = subprocess.run([sys.executable, "-m", "groundstation.tools.cli", "replay", str(LOG), "--signing-key",
                        str(tmp_path / "key")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "--signing-key is for --forward" in r.stderr
