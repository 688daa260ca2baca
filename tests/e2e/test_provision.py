"""``groundstation signing setup/clear`` over loopback (issue 14): against ``simlink fleet`` and,
when ARDUPLANE_SITL is set, against a real ArduPlane SITL (skipped otherwise, with the reason).

Every process binds 127.0.0.1 only; the fleet's port is picked free just before use and every
process is stopped at teardown, even on failure. The aircraft's frames are checked on a socket
of the test's own, with the test's own Verifier: the command's word is not taken for it.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.signing import Verdict, Verifier, frame_is_signed, key_from_passphrase

from .conftest import REPO, free_udp_port, write_course

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/, for sitl
import sitl                                                            # noqa: E402

PASS = "provisioned passphrase"


def signing(action, url, sysid, *extra, timeout=30):
    return subprocess.run([sys.executable, "-m", "groundstation.tools.cli", "signing", action, "--connect", url,
                           "--sysid", str(sysid), *map(str, extra)], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def frames_on(port: int, seconds: float) -> dict[int, list[bytes]]:
    """Every frame the fleet sends to ``port`` for ``seconds``, by sysid."""
    got: dict[int, list[bytes]] = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        parsers: dict = {}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            s.settimeout(max(end - time.monotonic(), 0.001))
            try:
                data, addr = s.recvfrom(65535)
            except socket.timeout:
                break
            for m in parsers.setdefault(addr, mavlink.MAVLink(None)).parse_buffer(data) or []:
                got.setdefault(m.get_srcSystem(), []).append(bytes(m.get_msgbuf()))
    return got


@pytest.mark.e2e
def test_signing_setup_and_clear_a_disarmed_fleet_aircraft(tmp_path, start_fleet):
    key, other = tmp_path / "key", tmp_path / "other"
    key.write_text(PASS + "\n")
    other.write_text("not the fleet's\n")
    port = free_udp_port()
    course = write_course(tmp_path / "two.course", 2, 500, seed=4)
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--disarmed", "--duration", 60)
    url = f"udpin:127.0.0.1:{port}"

    r = signing("setup", url, 1, "--signing-key", key)
    assert r.returncode == 0, r.stderr
    assert "sysid 1: key installed" in r.stdout and "sent SETUP_SIGNING (key)" in r.stdout

    # our own look: sysid 1 now signs with the passphrase's key, sysid 2 still does not sign
    got = frames_on(port, 2.5)
    v = Verifier(key_from_passphrase(PASS))
    assert got[1] and all(v.check(f, time.time()) is Verdict.GOOD for f in got[1])
    assert got[2] and not any(frame_is_signed(f) for f in got[2])

    r = signing("setup", url, 1, "--signing-key", key)               # again: nothing to do
    assert r.returncode == 0 and "already signs with this key: nothing sent" in r.stdout, r.stderr

    r = signing("setup", url, 9, "--signing-key", key, "--timeout", 2)
    assert r.returncode == 1 and "no frame from sysid 9 in 2 s (heard sysids 1, 2)" in r.stderr, r.stderr

    r = signing("clear", url, 1, "--signing-key", key)
    assert r.returncode == 0 and "sysid 1: signing cleared" in r.stdout, r.stderr
    got = frames_on(port, 1.5)
    assert got[1] and not any(frame_is_signed(f) for f in got[1])
    assert fp.proc.poll() is None


@pytest.mark.e2e
def test_signing_setup_on_an_armed_fleet_aircraft_fails_with_its_refusal(tmp_path, start_fleet):
    key = tmp_path / "key"
    key.write_text(PASS)
    port = free_udp_port()
    start_fleet(write_course(tmp_path / "one.course", 1, 500, seed=4), f"udpout:127.0.0.1:{port}", "--duration", 30)
    r = signing("setup", f"udpin:127.0.0.1:{port}", 1, "--signing-key", key)
    assert r.returncode == 1, r.stdout
    assert "sysid 1 refused SETUP_SIGNING: \"ERROR: Won't setup signing when armed\"" in r.stderr, r.stderr


def test_bad_input_is_a_clear_error(tmp_path):
    r = signing("setup", "udpin:127.0.0.1:1", 1, "--signing-key", tmp_path / "missing")
    assert r.returncode == 1 and "no such file" in r.stderr.lower() and "Traceback" not in r.stderr
    (tmp_path / "empty").write_text("\n")
    r = signing("setup", "udpin:127.0.0.1:1", 1, "--signing-key", tmp_path / "empty")
    assert r.returncode == 1 and "empty" in r.stderr and "Traceback" not in r.stderr
    r = signing("setup", "tcp:127.0.0.1:1", 1, "--signing-key", tmp_path / "empty")
    assert r.returncode == 1 and "Traceback" not in r.stderr


@pytest.mark.e2e
@pytest.mark.skipif(sitl.missing() is not None, reason=str(sitl.missing()))
def test_signing_setup_and_clear_on_arduplane_sitl(tmp_path):
    """A real ArduPlane, disarmed at boot. The command talks to SERIAL1 (channel 1, TCP
    5762+10N), where GCS_Signing's rules hold in full; the launcher's own connection stays on
    SERIAL0 (channel 0, which accept_unsigned_callback always trusts)."""
    key = tmp_path / "key"
    key.write_text(PASS)
    k = key_from_passphrase(PASS)
    with sitl.Sitl([sitl.Home(-35.363261, 149.165230, 584, 0)]) as fleet:
        ac = fleet[0]
        serial1 = f"tcp:127.0.0.1:{ac.ports['tcp'][1]}"
        r = signing("setup", serial1, 1, "--signing-key", key, timeout=60)
        assert r.returncode == 0 and "sysid 1: key installed" in r.stdout, r.stdout + r.stderr
        # on SERIAL0 too, everything now comes signed with it (load_signing_key on every link):
        # from its first signed frame on (what was queued before the key took comes first)
        v = Verifier(k)
        ac.logging, ac.log = True, []
        fleet.sleep(2.0)
        frames = [bytes(m.get_msgbuf()) for _, m in ac.log if m.get_srcSystem() == 1]
        after = frames[next(i for i, f in enumerate(frames) if frame_is_signed(f)):]
        assert len(after) >= 20 and all(v.check(f, time.time()) is Verdict.GOOD for f in after)
        r = signing("clear", serial1, 1, "--signing-key", key, timeout=60)
        assert r.returncode == 0 and "signing cleared" in r.stdout, r.stdout + r.stderr
        ac.log = []
        fleet.sleep(2.0)
        frames = [bytes(m.get_msgbuf()) for _, m in ac.log if m.get_srcSystem() == 1]
        after = frames[next(i for i, f in enumerate(frames) if not frame_is_signed(f)):]
        assert len(after) >= 20 and not any(frame_is_signed(f) for f in after)
