"""Signed end to end through MAVProxy (issue 14): ``simlink fleet --signing-key F`` -> MAVProxy
holding the same passphrase, set by its own ``signing setup PASSPHRASE`` -> ``groundstation run
--signing-key F --require-signing`` on MAVProxy's --out.

What MAVProxy does here (MAVProxy 1.8.75, mavproxy.py and modules/mavproxy_signing.py):

* ``signing setup`` sends SETUP_SIGNING to its target (at start-up, before any aircraft is
  heard, that goes nowhere; the fleet holds the key already) and then, as ``signing key``,
  keys every master link (``setup_signing_link``: sign outgoing, accept unsigned only RADIO and
  RADIO_STATUS), so it checks the aircraft's signatures and signs its own frames;
* it forwards what the aircraft send to --out as received (``get_msgbuf``), signatures included,
  and what comes from --out to the master as received too when it is signed. An UNSIGNED frame
  from --out it packs again and signs with its own key, under its own ids (``process_mavlink``:
  setting ``mavfwd_signing``, on by default). With that setting on, whoever reaches MAVProxy's
  --out port commands the signed fleet: measured with an unkeyed service (this file's
  run_chain, mavproxy_cmds=[]), 0 of its frames refused and 13 guided targets taken by each
  aircraft. So MAVProxy is set up here as ``signing setup PASSPHRASE; set mavfwd_signing 0``:
  only frames the service itself signed reach the aircraft.
* a MAVProxy keyed with another passphrase still carried the signed traffic both ways
  (measured: 7 guided targets per aircraft, the service's rejections 0); the aircraft refused
  only MAVProxy's own frames. Its key is for its own frames, not a filter of the others'.

Skipped when MAVProxy is not installed (the peers extra of ./run test). Ports are picked free on
127.0.0.1 just before use; every process is stopped at teardown, even on failure.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.shell.processes import last_json

from .conftest import REPO, free_udp_port, write_course

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/, for the finder
from test_replay_mavproxy import find_mavproxy, stop                   # noqa: E402

# one word: MAVProxy's ``signing setup`` takes its first argument as the passphrase, so a
# passphrase with a space would key MAVProxy with its first word only
PASS = "through-mavproxy"
FLIGHT_S = 8


def run_chain(tmp_path, service_keyed: bool, mavproxy_cmds: list[str], mavproxy_pass: str = PASS) -> tuple[dict, dict, str]:
    """The fleet (keyed), MAVProxy (``signing setup PASS`` plus ``mavproxy_cmds``) and the service
    (keyed or not) for FLIGHT_S s; returns (service summary, fleet summary, MAVProxy's output)."""
    key = tmp_path / "key"
    key.write_text(PASS + "\n")
    course = write_course(tmp_path / "two.course", 2, 500, seed=7)
    master, out_port = free_udp_port(), free_udp_port()
    procs: list[tuple[subprocess.Popen, object]] = []

    def start(name, args, **kw):
        fh = open(tmp_path / f"{name}.out", "w")
        p = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT if name == "mavproxy" else open(
            tmp_path / f"{name}.err", "w"), cwd=REPO, **kw)
        procs.append((p, fh))
        return p

    sign = ["--signing-key", str(key), "--require-signing"] if service_keyed else []
    try:
        (tmp_path / "state").mkdir()
        cmds = ";".join([f"signing setup {mavproxy_pass}"] + mavproxy_cmds)
        mp = start("mavproxy", [find_mavproxy(), f"--master=udpin:127.0.0.1:{master}", f"--out=udpout:127.0.0.1:{out_port}",
                                "--daemon", "--non-interactive", f"--state-basedir={tmp_path / 'state'}",
                                "--cmd", cmds], stdin=subprocess.DEVNULL)
        end = time.monotonic() + 60
        while "Setup signing key" not in (tmp_path / "mavproxy.out").read_text():
            assert mp.poll() is None, (tmp_path / "mavproxy.out").read_text()
            assert time.monotonic() < end, "MAVProxy never said 'Setup signing key' in 60 s"
            time.sleep(0.1)
        svc = start("gs", [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{out_port}",
                           "--policy", "steer", "--course", str(course), "--duration", str(FLIGHT_S), "--json",
                           "--state", str(tmp_path / "journal.json"), *sign])
        fleet = start("fleet", [sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs",
                                f"udpout:127.0.0.1:{master}", "--bind", "127.0.0.1", "--duration", str(FLIGHT_S + 30),
                                "--signing-key", str(key), "--json", "--quiet", "--tlog", str(tmp_path / "fleet.tlog")])
        assert svc.wait(FLIGHT_S + 40) == 0, (tmp_path / "gs.err").read_text()[-3000:]
        # the fleet flies on until the service has handed its aircraft back (its --duration is
        # a safety net: the service spends its first seconds listening for peers), then stops
        time.sleep(1.0)
        fleet.send_signal(signal.SIGTERM)
        assert fleet.wait(30) == 0, (tmp_path / "fleet.err").read_text()[-3000:]
    finally:
        for p, fh in reversed(procs):
            stop(p, signal.SIGINT if p.args[0] == find_mavproxy() else signal.SIGTERM)
            fh.close()
    service = last_json((tmp_path / "gs.out").read_text())
    fleet_summary = last_json((tmp_path / "fleet.out").read_text())
    assert service is not None and fleet_summary is not None
    return service, fleet_summary, (tmp_path / "mavproxy.out").read_text()


def rejected_by_aircraft(fleet: dict) -> tuple[int, int]:
    per = fleet["per_plane"]
    return (sum(a.get("unsigned_rejected", 0) for a in per), sum(a.get("badsig_rejected", 0) for a in per))


pytestmark = [pytest.mark.e2e,
              pytest.mark.skipif(find_mavproxy() is None, reason="MAVProxy not installed: set MAVPROXY=path/to/mavproxy.py, "
                                 "put mavproxy.py on PATH, or pip install MAVProxy into /tmp/mavproxy-venv")]


def test_a_signed_fleet_through_mavproxy_is_commanded_by_the_signed_service(tmp_path):
    s, f, mp = run_chain(tmp_path, service_keyed=True, mavproxy_cmds=["set mavfwd_signing 0"])
    print("\nservice:", json.dumps({a["aircraft"]: [a["commands_sent"], a["commands_acknowledged"]] for a in s["aircraft"]}),
          "signing_rejected", s["signing_rejected"], "; aircraft rejected (unsigned, bad):", rejected_by_aircraft(f),
          "; guided targets taken:", [p["guided_targets"] for p in f["per_plane"]])
    assert sorted(a["sysid"] for a in s["aircraft"]) == [1, 2]
    assert all(a["signed"] for a in s["aircraft"]) and all(p["signed"] for p in f["per_plane"])
    # every aircraft commanded, and acknowledging: the service's signed frames crossed MAVProxy,
    # and each aircraft took guided targets (the fleet's own count, not the service's word)
    assert all(a["commands_acknowledged"] >= 3 for a in s["aircraft"]), s["aircraft"]
    assert all(p["guided_targets"] >= 3 for p in f["per_plane"]), f["per_plane"]
    # not one frame the service received was refused for its signature, nor one of its own
    # frames by the aircraft
    assert s["signing_rejected"] == {"unsigned": 0, "bad": 0, "unsigned_from_signed": 0}
    assert rejected_by_aircraft(f) == (0, 0)


def test_without_the_key_the_services_commands_are_refused(tmp_path):
    """An unkeyed service behind the keyed MAVProxy, with MAVProxy's re-signing of unsigned
    --out traffic off: it hears the aircraft (their frames are signed; it checks nothing) and
    commands them, and the aircraft act on none of it: no guided target taken, no mode change,
    every one of its frames counted unsigned. (The service's own "acknowledged" is no witness
    here: it also counts an aircraft seen flying the target's way, and in steer the target lies
    ahead on the aircraft's own leg: Handover.confirm_target.)"""
    s, f, mp = run_chain(tmp_path, service_keyed=False, mavproxy_cmds=["set mavfwd_signing 0"])
    unsigned, bad = rejected_by_aircraft(f)
    print("\nservice:", json.dumps({a["aircraft"]: [a["commands_sent"], a["commands_acknowledged"]] for a in s["aircraft"]}),
          "; aircraft rejected (unsigned, bad):", (unsigned, bad), "; guided targets taken:",
          [p["guided_targets"] for p in f["per_plane"]])
    assert sorted(a["sysid"] for a in s["aircraft"]) == [1, 2]
    assert all(a["commands_sent"] >= 3 for a in s["aircraft"])
    assert all(p["guided_targets"] == 0 and p["mode"] == "AUTO" for p in f["per_plane"]), f["per_plane"]
    assert unsigned >= 10 * len(f["per_plane"])
