"""The live service against simlink fleets over UDP loopback (issue 4).

Every process binds 127.0.0.1; the service's ports are picked free just before use and the
aircraft use ephemeral ports. Every process is stopped at teardown, even on failure.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from groundstation.shell.links import mavlink
from groundstation.mav.codec import pack_frame
from groundstation.shell.processes import last_json

from .conftest import REPO, free_udp_port, shared_clock, write_course

DEMO = REPO / "missions" / "demo_8_500m.course"


class ServiceProcess:
    def __init__(self, args, workdir: Path):
        self.out_path, self.err_path = workdir / "gs.out", workdir / "gs.err"
        self._out, self._err = open(self.out_path, "w"), open(self.err_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "groundstation.tools.cli", "run", "--json", *map(str, args)],
                                     cwd=REPO, stdout=self._out, stderr=self._err)

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        finally:
            self.stop()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._out.close()
        self._err.close()

    def wait_listening(self, links: int = 1, timeout: float = 20.0) -> None:
        """Until the service says its links are open (it logs "... open" as each one is), so
        that nothing the aircraft send first is lost; not a fixed sleep."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            opened = [ln for ln in self.err_path.read_text().splitlines() if ln.endswith(" open")]
            if len(opened) >= links or self.proc.poll() is not None:
                return
            time.sleep(0.02)
        raise AssertionError(f"the service never opened its links:\n{self.log[-2000:]}")

    def summary(self) -> dict:
        s = last_json(self.out_path.read_text())
        assert s is not None, f"no summary; stderr:\n{self.err_path.read_text()[-3000:]}"
        return s

    @property
    def log(self) -> str:
        return self.err_path.read_text()


@pytest.fixture
def start_service(tmp_path):
    procs = []

    def start(*args):
        d = tmp_path / f"gs{len(procs)}"
        d.mkdir()
        sp = ServiceProcess(args, d)
        procs.append(sp)
        return sp
    try:
        yield start
    finally:
        for sp in procs:
            sp.stop()


def final_modes(truth: dict) -> list[str]:
    return truth["positions"][-1]["mode"]


@pytest.mark.alone
@pytest.mark.e2e
@pytest.mark.parametrize("personality, form", [("arduplane", None), ("px4", "reposition"), ("px4", "position-target")])
def test_service_keeps_an_8_aircraft_500m_fleet_apart(tmp_path, gcs, start_fleet, start_service, personality, form):
    """70 simulated seconds of the demo course, flown twice at once: without the service it has
    collisions, under it none, and every aircraft it took into GUIDED is back in AUTO at the end.

    Service and fleets share one simulated clock at four times real time (--sim-clock and
    --clock-origin), so every link delay, timeout and tick keeps its simulated length while the
    test takes a quarter as long; `groundstation demo` flies the same course at real time."""
    port = free_udp_port()
    clock, fclock = shared_clock(4.0)
    # PX4 both ways it can be steered: DO_REPOSITION (AUTO_LOITER) and an OFFBOARD setpoint stream
    # --exit-grace 5: the hand-back waits for clear air at most 5 s, well inside the fleets' last 10
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 72, "--exit-grace", 5, *clock,
                        *(("--command", form) if form else ()))
    svc.wait_listening()                              # listening before the aircraft speak
    with_truth, without_truth = tmp_path / "with.json", tmp_path / "without.json"
    fclock = (*fclock, "--personality", personality)
    # the fleets outlive the service's whole exit (72 s, 5 s of grace, 10 s to confirm what it
    # then hands back at once) by 5 s: the hand-back must find them flying
    f_with = start_fleet(DEMO, f"udpout:127.0.0.1:{port}", "--duration", 92, "--truth", with_truth, "--json", *fclock)
    f_without = start_fleet(DEMO, gcs.url, "--duration", 92, "--truth", without_truth, *fclock)
    assert svc.wait(100) == 0, svc.log[-3000:]
    assert f_with.wait(30) == 0 and f_without.wait(30) == 0
    s = svc.summary()
    without, with_ = json.loads(without_truth.read_text()), json.loads(with_truth.read_text())
    assert without["collisions"] >= 1, "the course must have a collision without the service"
    # the fleets fly on after the service has handed them back: score its 72 s only (to its
    # stop, on the shared clock: a service slow to start, on a busy machine, stops later)
    stopping = next(t for t, role in s["role_changes"] if role == "stopping")
    guarded = [e for e in with_["encounters"] if e["t"] <= stopping]
    fleet = last_json(f_with.stdout)
    # PX4's setpoint stream must never have lapsed for COM_OF_LOSS_T: a lapse drops the aircraft
    # into Hold, a manoeuvre the service did not plan
    assert sum(p["offboard_losses"] for p in fleet["per_plane"]) == 0, (fleet["per_plane"], svc.log[-3000:])
    assert not any(e["collision"] for e in guarded), (f"with the service: {guarded}", s["aircraft"], svc.log[-3000:])
    assert len(s["aircraft"]) == 8 and all(a["seen"] for a in s["aircraft"])
    assert {a["form"] for a in s["aircraft"]} == {form or "guided-item"}
    assert s["interventions"] > 0
    assert all(not a["held_at_exit"] for a in s["aircraft"]), (s["exit"], [a for a in s["aircraft"] if a["held_at_exit"]])
    assert s["exit"]["wait_s"] <= 5.5 + 1.0, s["exit"]
    assert sum(a["handbacks"] for a in s["aircraft"]) >= sum(a["interventions"] for a in s["aircraft"]) - 0
    assert all(m == "AUTO" for m in final_modes(with_)), final_modes(with_)
    assert sum(a["commands_failed"] for a in s["aircraft"]) == 0


@pytest.mark.e2e
def test_one_udpin_port_many_aircraft_each_command_reaches_only_its_own(tmp_path, start_fleet, start_service):
    course = write_course(tmp_path / "three.course", 3, 500, seed=5)
    port = free_udp_port()
    sclock, fclock = shared_clock(3.0)
    # (simulated seconds: at 3x a fleet's start, a second or two of wall time, costs 3-6 of them)
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 16, "--policy", "steer", *sclock)
    svc.wait_listening()
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 60, "--json", *fclock)
    assert svc.wait(40) == 0, svc.log[-3000:]
    assert fp.finish() == 0
    s = svc.summary()
    fleet = last_json(fp.stdout)
    assert {a["sysid"] for a in s["aircraft"]} == {1, 2, 3}
    assert len({p["port"] for p in fleet["per_plane"]}) == 3          # three sockets, one port of ours
    for p in fleet["per_plane"]:
        assert p["guided_targets"] > 0, p                              # commanded...
        assert p["ignored"] == 0, p                                    # ...and never sent another's


@pytest.mark.e2e
def test_two_links_each_carrying_sysid_1(tmp_path, start_fleet, start_service):
    one = write_course(tmp_path / "one.course", 1, 500, seed=3)
    pa, pb = free_udp_port(), free_udp_port()
    sclock, fclock = shared_clock(3.0)
    svc = start_service("--connect", f"udpin:127.0.0.1:{pa}", "--connect", f"udpin:127.0.0.1:{pb}",
                        "--duration", 14, "--policy", "steer", *sclock)
    svc.wait_listening()
    fa = start_fleet(one, f"udpout:127.0.0.1:{pa}", "--duration", 60, *fclock)
    fb = start_fleet(one, f"udpout:127.0.0.1:{pb}", "--duration", 60, *fclock)
    assert svc.wait(40) == 0, svc.log[-3000:]
    fa.finish(), fb.stop()
    s = svc.summary()
    keys = sorted((a["link"], a["sysid"]) for a in s["aircraft"])
    assert keys == [(0, 1), (1, 1)]
    for a in s["aircraft"]:
        assert a["seen"] and a["commands_acknowledged"] > 0, a


class GarbageSender(threading.Thread):
    """Random bytes, and frames with impossible positions, at the service's port."""

    def __init__(self, port: int, seconds: float):
        super().__init__(daemon=True)
        self.port, self.seconds = port, seconds

    def run(self):
        import random
        rnd = random.Random(7)
        mav = mavlink.MAVLink(None, srcSystem=99, srcComponent=1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            end = time.monotonic() + self.seconds
            while time.monotonic() < end:
                s.sendto(bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300))), ("127.0.0.1", self.port))
                hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                       0, 10, mavlink.MAV_STATE_ACTIVE, 3)
                bad = mavlink.MAVLink_global_position_int_message(0, 2**31 - 1, 2**31 - 1, 0, 0, 0, 0, 0, 0)
                worse = mavlink.MAVLink_global_position_int_message(0, 1_000_000_000, 0, 0, 0, 0, 0, 0, 0)
                s.sendto(hb.pack(mav) + bad.pack(mav) + worse.pack(mav), ("127.0.0.1", self.port))
                time.sleep(0.05)


@pytest.mark.e2e
def test_garbage_bytes_and_impossible_values_are_counted_and_ignored(tmp_path, start_fleet, start_service):
    course = write_course(tmp_path / "two.course", 2, 500, seed=11)
    port = free_udp_port()
    sclock, fclock = shared_clock(3.0)
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 14, *sclock)
    svc.wait_listening()
    junk = GarbageSender(port, 3.0)                      # wall seconds: most of the service's 14 / 3
    junk.start()
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 60, *fclock)
    assert svc.wait(40) == 0, svc.log[-3000:]
    fp.finish()
    s = svc.summary()
    real = [a for a in s["aircraft"] if a["sysid"] in (1, 2)]
    assert len(real) == 2 and all(a["seen"] for a in real)
    assert s["garbled_bytes_events"] > 0
    assert s["invalid_positions"] > 0
    # the junk's HEARTBEATs (component 1, fixed wing, ArduPilot) make sysid 99 an aircraft: it
    # must be listed, or the check below would pass over an empty list
    ghost = [a for a in s["aircraft"] if a["sysid"] == 99]
    assert len(ghost) == 1, s["aircraft"]
    assert ghost[0]["commands_sent"] == 0                      # never commanded on bad positions


@pytest.mark.e2e
def test_sigterm_hands_every_held_aircraft_back_to_auto(tmp_path, start_fleet, start_service):
    course = write_course(tmp_path / "three.course", 3, 500, seed=5)
    port = free_udp_port()
    status = tmp_path / "status.json"
    sclock, fclock = shared_clock(3.0)
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--policy", "steer", "--status", status, *sclock)
    svc.wait_listening()
    truth = tmp_path / "truth.json"
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 90, "--truth", truth, *fclock)
    # SIGTERM once the service holds all three (its own status says so), however long that takes
    end = time.monotonic() + 15
    while time.monotonic() < end:
        st = json.loads(status.read_text()) if status.exists() else {"tracks": []}
        held = [t for t in st["tracks"] if t.get("guided", {}).get("state") == "holding"]
        if len(held) == 3:
            break
        time.sleep(0.1)
    assert len(held) == 3, st["tracks"]
    svc.proc.send_signal(signal.SIGTERM)
    assert svc.proc.wait(15) == 0, svc.log[-3000:]
    s = svc.summary()
    # all three aircraft, or all() below holds over whatever subset was discovered
    assert sorted(a["sysid"] for a in s["aircraft"]) == [1, 2, 3], s["aircraft"]
    assert all(a["interventions"] > 0 for a in s["aircraft"])
    assert all(not a["held_at_exit"] for a in s["aircraft"]), (s["exit"], [a for a in s["aircraft"] if a["held_at_exit"]])
    fp.finish()
    t = json.loads(truth.read_text())
    assert final_modes(t) == ["AUTO"] * 3, final_modes(t)


class FlakyTcpVehicle(threading.Thread):
    """A MAVLink vehicle behind a TCP server (as SITL on 5760) that hangs up, then comes back."""

    def __init__(self, up_for: float, down_for: float):
        super().__init__(daemon=True)
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.up_for, self.down_for = up_for, down_for
        self.sessions = 0
        self.stop = threading.Event()

    def run(self):
        mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
        first = True
        while not self.stop.is_set():
            self.srv.settimeout(1.0)
            try:
                conn, _ = self.srv.accept()
            except socket.timeout:
                continue
            self.sessions += 1
            end = time.monotonic() + (self.up_for if first else 1e9)
            first = False
            with conn:
                while time.monotonic() < end and not self.stop.is_set():
                    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING,
                                                           mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10,
                                                           mavlink.MAV_STATE_ACTIVE, 3)
                    try:
                        conn.sendall(hb.pack(mav))
                    except OSError:
                        break
                    time.sleep(0.2)
            if self.sessions == 1:
                self.stop.wait(self.down_for)
        self.srv.close()


@pytest.mark.e2e
def test_a_link_that_dies_is_reported_and_retried_and_the_others_carry_on(tmp_path, start_fleet, start_service):
    vehicle = FlakyTcpVehicle(up_for=3.0, down_for=2.0)
    vehicle.start()
    course = write_course(tmp_path / "two.course", 2, 500, seed=11)
    port = free_udp_port()
    try:
        svc = start_service("--connect", f"tcp:127.0.0.1:{vehicle.port}", "--connect", f"udpin:127.0.0.1:{port}",
                            "--duration", 14)
        svc.wait_listening(links=2)
        fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 15)
        assert svc.wait(40) == 0, svc.log[-3000:]
        fp.wait(20)
    finally:
        vehicle.stop.set()
    s = svc.summary()
    assert any("died" in e for e in s["link_events"]), s["link_events"]
    assert vehicle.sessions >= 2, "the service did not reconnect"
    assert s["links"][0]["up"], s["links"][0]
    udp = [a for a in s["aircraft"] if a["link"] == 1]
    assert len(udp) == 2 and all(a["seen"] for a in udp)


@pytest.mark.alone
@pytest.mark.e2e
# ArduPlane 4.7 takes only the altitude of SET_POSITION_TARGET_GLOBAL_INT
# (GCS_MAVLINK_Plane::handle_set_position_target_global_int): position-target is PX4's, in OFFBOARD.
# PX4 refuses OFFBOARD before a setpoint stream is live; the service sends its first setpoint
# ahead of the mode request, so no DO_SET_MODE is refused.
@pytest.mark.parametrize("form, personality, mode, refused", [("reposition", "arduplane", "GUIDED", 0),
                                                              ("position-target", "px4", "OFFBOARD", 0),
                                                              ("guided-item", "arduplane", "GUIDED", 0)])
def test_every_command_form_steers_the_aircraft(tmp_path, start_fleet, start_service, form, personality, mode,
                                                refused):
    course = write_course(tmp_path / "two.course", 2, 500, seed=11)
    port = free_udp_port()
    sclock, fclock = shared_clock(3.0)
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 14, "--policy", "steer",
                        "--command", form, *sclock)
    svc.wait_listening()
    truth = tmp_path / "truth.json"
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 60, "--json", "--truth", truth,
                     "--personality", personality, *fclock)
    assert svc.wait(40) == 0, svc.log[-3000:]
    assert fp.finish() == 0
    s = svc.summary()
    fleet = last_json(fp.stdout)
    for a in s["aircraft"]:
        assert a["commands_sent"] >= 5 and a["commands_acknowledged"] >= 3 and a["commands_failed"] == refused, a
    for p in fleet["per_plane"]:
        assert p["guided_targets"] >= 5, p
    # judged on the fleet's own per-second truth, not on a window of wall-clock seconds: each
    # aircraft went into the hold mode once, stayed there while steered (most of the service's
    # 14 s), and was handed back to its mission at the service's exit
    snaps = json.loads(truth.read_text())["positions"]
    for k in range(len(snaps[0]["mode"])):
        seq = "".join("G" if snap["mode"][k] == mode else ("A" if snap["mode"][k] == "AUTO" else "?") for snap in snaps)
        runs = [r for r in seq.split("A") if r]
        assert len(runs) == 1 and set(runs[0]) == {"G"} and len(runs[0]) >= 6 and seq.endswith("A"), (k, seq)


@pytest.mark.e2e
def test_forward_tlog_and_status_keep_a_gcs_in_the_picture(tmp_path, gcs, start_fleet, start_service):
    """--forward: a GCS behind the service hears the aircraft and can talk to them; --tlog
    records both directions; --status keeps every track's state."""
    from groundstation.tools import replay
    course = write_course(tmp_path / "two.course", 2, 500, seed=11)
    port = free_udp_port()
    tlog, status = tmp_path / "svc.tlog", tmp_path / "status.json"
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 7, "--forward", gcs.url,
                        "--tlog", tlog, "--status", status)
    svc.wait_listening()
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 9)
    gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2, timeout=10)
    # the GCS asks aircraft 2 for its AUTOPILOT_VERSION through the service
    req = mavlink.MAVLink_command_long_message(2, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                               mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    gcs.send(2, req)
    got = gcs.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION" and m.get_srcSystem() == 2, timeout=5)
    assert got is not None
    end = time.monotonic() + 5
    while True:                                        # rewritten at every tick
        st = json.loads(status.read_text())
        if {t["sysid"] for t in st["tracks"]} == {1, 2} or time.monotonic() > end:
            break
        time.sleep(0.3)
    assert {t["sysid"] for t in st["tracks"]} == {1, 2}
    assert all(t["age_s"] is not None and t["age_s"] < 2 for t in st["tracks"])
    assert svc.wait(40) == 0, svc.log[-3000:]
    fp.wait(20)
    rec = replay.read_tlog(str(tlog))
    assert rec.stopped is None
    sources = {m.get_srcSystem() for _, m in rec.records}
    assert {1, 2, 255} <= sources                      # the aircraft, and what the service sent


@pytest.mark.e2e
def test_a_second_service_on_the_same_port_refuses_to_start(tmp_path, start_service):
    port = free_udp_port()
    first = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 20)
    first.wait_listening()
    second = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 20)
    assert second.proc.wait(20) == 3
    err = second.log.strip().splitlines()[-1]
    assert f"UDP port {port} is already in use" in err and "one active service per airspace" in err, err
    assert first.proc.poll() is None                 # the first one is untouched


@pytest.mark.e2e
def test_kill_9_mid_intervention_then_restart_hands_every_held_aircraft_back(tmp_path, start_fleet, start_service):
    """Steer policy holds all three; kill -9; 5 s of outage; a restart on the same journal hands
    each back to AUTO, judged on the fleet's own clock and truth: one whose air is clear within 2 s
    of hearing it, and every one by the restart's own exit (the hand-back waits for clear air, and
    where the three are at the restart depends on how fast the machine is)."""
    course = write_course(tmp_path / "three.course", 3, 500, seed=5)
    port = free_udp_port()
    state, status = tmp_path / "held.json", tmp_path / "status.json"
    speed, origin = 1.0, time.monotonic()
    clock = ("--sim-clock", f"{speed}@{origin}")
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--policy", "steer", "--state", state,
                        "--status", status, "--tlog", tmp_path / "a.tlog", *clock)
    svc.wait_listening()
    truth, fleet_tlog = tmp_path / "truth.json", tmp_path / "fleet.tlog"
    # 60 s: it is stopped (SIGTERM) once the restarted service has exited; on a busy machine
    # the kill, the outage and the restart's start and exit take more than 30 s of it
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 60, "--truth", truth,
                     "--clock-origin", origin, "--speed", speed, "--tlog", fleet_tlog)
    end = time.monotonic() + 15
    held = []
    while time.monotonic() < end and len(held) < 3:
        if state.exists():
            held = json.loads(state.read_text())["held"]
        time.sleep(0.1)
    assert len(held) == 3, held
    svc.proc.kill()                                   # kill -9: no hand-back, the journal stays
    killed_at = time.monotonic() - origin             # the shared clock's reading, at speed 1
    killed_unix = time.time()
    svc.proc.wait(5)
    assert len(json.loads(state.read_text())["held"]) == 3
    time.sleep(5.0)                                   # the outage: they circle in GUIDED
    restart = start_service("--connect", f"udpin:127.0.0.1:{port}", "--state", state, "--duration", 6, *clock)
    restart.wait_listening()                          # timed from its link opening: its imports are no hand-back
    restarted_at = time.monotonic() - origin
    assert restart.wait(40) == 0, restart.log[-3000:]
    exited_at = time.monotonic() - origin
    time.sleep(1.5)                                   # the truth samples once a second: one more after the exit
    assert fp.stop() == 0                             # SIGTERM: the fleet writes its truth and exits
    s = restart.summary()
    snaps = json.loads(truth.read_text())["positions"]
    delays = []
    for k in range(3):
        guided = [p["t"] for p in snaps if p["mode"][k] == "GUIDED" and p["t"] > killed_at]
        back = [p["t"] for p in snaps if p["mode"][k] == "AUTO" and p["t"] > restarted_at]
        assert guided and back, (k, guided, back)
        # orphaned from the kill until the restart, then back in AUTO (+1 s of truth sampling)
        print(f"aircraft {k + 1}: orphaned in GUIDED {back[0] - killed_at:.1f} s, back in AUTO "
              f"{back[0] - restarted_at:.1f} s after the restart")
        assert back[0] <= exited_at + 1.0, (k, back[0], exited_at)
        delays.append(back[0] - restarted_at)
    # one whose air is clear goes back at once: within 2 s (+1 s of truth sampling) of the restart
    assert min(delays) <= 3.0, (delays, restart.log[-2000:])
    assert all(not a["held_at_exit"] for a in s["aircraft"]) and json.loads(state.read_text())["held"] == []
    assert "adopted" in restart.log
    # the tlog of the killed run reads to its last complete frame
    from groundstation.tools import replay
    rec = replay.read_tlog(str(tmp_path / "a.tlog"))
    assert len(rec.records) > 100
    # frames lost to the kill: at most one tick's worth (the tlog is flushed every tick). Its
    # stamps are Unix time on the service's clock (Clock.unix: at speed 1, wall time), so the
    # gap from the last record to the kill is what was lost
    last = max(t for t, _ in rec.records)
    lost_s = killed_unix - last
    print(f"tlog: {len(rec.records)} frames, stopped={rec.stopped!r}, last frame {lost_s:.2f} s before the kill")
    assert lost_s <= 1.0 + 0.25
    # and counted against what the fleet sent (its own log, the same clock): the aircraft's
    # frames up to the kill that the killed run's log does not hold, at most one tick's worth
    aircraft = {1, 2, 3}
    sent = [t for t, m in replay.read_tlog(str(fleet_tlog)).records
            if m.get_srcSystem() in aircraft and m.get_srcComponent() == 1]
    before_kill = [t for t in sent if t <= killed_unix]
    got = sum(1 for _, m in rec.records if m.get_srcSystem() in aircraft and m.get_srcComponent() == 1)
    per_second = len(before_kill) / (before_kill[-1] - before_kill[0])
    print(f"tlog: the fleet sent {len(before_kill)} frames before the kill, the killed run's log holds {got}: "
          f"{len(before_kill) - got} lost ({per_second:.0f} a second: one tick's worth)")
    assert 0 <= len(before_kill) - got <= per_second * 1.0 * 1.25


@pytest.mark.e2e
def test_kill_9_leaves_the_last_summary_whole_and_current(tmp_path, start_fleet, start_service):
    """--summary is rewritten atomically every tick: after a kill -9 mid-intervention it is a
    complete JSON object, not final, at most a tick old, and says the aircraft were held."""
    course = write_course(tmp_path / "two.course", 2, 500, seed=11)
    port = free_udp_port()
    summary = tmp_path / "summary.json"
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--policy", "steer", "--summary", summary,
                        "--state", tmp_path / "held.json")
    svc.wait_listening()
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 30)
    end = time.monotonic() + 20
    s = {}
    while time.monotonic() < end:
        try:
            s = json.loads(summary.read_text())
        except (FileNotFoundError, json.JSONDecodeError) as exc:
            assert not isinstance(exc, json.JSONDecodeError), "a torn summary"
            s = {}
        if s.get("ticks", 0) >= 5 and sum(a["held_at_exit"] for a in s.get("aircraft", [])) == 2:
            break
        time.sleep(0.1)
    assert s.get("ticks", 0) >= 5 and len(s["aircraft"]) == 2, s
    time.sleep(0.37)                                      # somewhere between two ticks
    killed_at = time.time()
    svc.proc.kill()
    svc.proc.wait(5)
    last = json.loads(summary.read_text())
    age = killed_at - summary.stat().st_mtime
    fp.stop()
    print(f"summary after kill -9: {last['ticks']} ticks, written {age:.2f} s before the kill")
    assert last["final"] is False and last["role"] == "active"
    assert last["ticks"] >= s["ticks"] and all(a["held_at_exit"] for a in last["aircraft"])
    assert {a["sysid"] for a in last["aircraft"]} == {1, 2}
    assert age <= 1.0 + 0.25                              # rewritten every tick (1 Hz)


@pytest.mark.e2e
@pytest.mark.parametrize("signed", [False, True])
def test_a_rogue_claiming_sysid_1_gets_nothing_meant_for_it(tmp_path, start_fleet, start_service, signed):
    """The attack of issue 14: a second socket sends HEARTBEATs as sysid 1, 5 a second. It must
    receive no frame addressed to sysid 1; aircraft 1 goes on being commanded."""
    course = write_course(tmp_path / "four.course", 4, 500, seed=3)
    port = free_udp_port()
    key = tmp_path / "key"
    key.write_text("a fleet passphrase\n")
    sign = ("--signing-key", key) if signed else ()
    # one simulated clock at 3x; the rogue below keeps wall time. The service runs until the attack
    # is over and is then stopped (SIGTERM): a --duration would count from its own start, and on a
    # busy machine the fleet's start can take most of it (--duration 90 is only a backstop)
    sclock, fclock = shared_clock(3.0)
    svc = start_service("--connect", f"udpin:127.0.0.1:{port}", "--duration", 90, "--policy", "steer", *sign, *sclock)
    svc.wait_listening()
    fp = start_fleet(course, f"udpout:127.0.0.1:{port}", "--duration", 90, *sign, *fclock)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rogue.bind(("127.0.0.1", 0))
    rogue.settimeout(0.05)
    mav, parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None)
    meant_for_1, total = [], 0
    try:
        # the real aircraft 1 is known first: the attack of the issue comes after it (a rogue
        # heard before any aircraft is indistinguishable from one without signing). Waited for
        # in the service's log, not slept: a fleet's start takes wall time at any clock speed
        end = time.monotonic() + 30.0
        while "discovered sysid 1 " not in svc.log:
            assert time.monotonic() < end, f"aircraft 1 never discovered:\n{svc.log[-2000:]}"
            time.sleep(0.05)
        time.sleep(0.3)                                  # its mission download under way
        end = time.monotonic() + 5.0                     # 15 s simulated of attack
        next_hb = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_hb:
                hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 4, 3)
                rogue.sendto(pack_frame(mav, hb), ("127.0.0.1", port))
                next_hb = time.monotonic() + 0.2 / 3.0   # 5 a simulated second
            try:
                data = rogue.recv(65536)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                total += 1
                if getattr(m, "target_system", 0) == 1:
                    meant_for_1.append(m.get_type())
    finally:
        rogue.close()
    svc.proc.send_signal(signal.SIGTERM)
    assert svc.wait(40) == 0, svc.log[-3000:]
    fp.finish()
    s = svc.summary()
    a1 = [a for a in s["aircraft"] if a["sysid"] == 1]
    assert meant_for_1 == [], meant_for_1
    assert len(a1) == 1
    if signed:
        # the rogue's frames are unsigned: dropped before they can cast any doubt, and
        # aircraft 1 is commanded through the attack as before
        assert s["signing_rejected"]["unsigned_from_signed"] >= 50 and a1[0]["commands_acknowledged"] >= 10, a1
    else:
        # without signing the service cannot tell which is real: it says so, keeps the route
        # it had, and commands aircraft 1 no more while two sources claim it
        assert "two sources claim it" in svc.log and a1[0]["commands_sent"] < 10, a1
