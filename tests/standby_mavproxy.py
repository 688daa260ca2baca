"""Issue 18's must-show behind MAVProxy: two services on two of its --outs, and a kill -9.

    .venv/bin/python tests/standby_mavproxy.py [--course FILE] [--seconds S] [--speed X]
                                               [--kill-holding N] [--kill-after S] [--baseline]
                                               [--json] [--keep DIR]
    flock /tmp/heavy.lock .venv/bin/python tests/standby_mavproxy.py --seconds 120 --baseline

What runs, all on 127.0.0.1 with ports picked free just before use, each process in its own
session and stopped (SIGTERM, then SIGKILL) whatever happens:

* ``simlink fleet COURSE --gcs udpout:127.0.0.1:M`` (the demo course: 8 fake ArduPlanes, each
  on its own socket), on a simulated clock shared with both services (``--speed``);
* ``mavproxy.py --master=udpin:127.0.0.1:M --out=udpout:127.0.0.1:A --out=udpout:127.0.0.1:B
  --daemon --non-interactive --logfile mavproxy.tlog``: the router;
* service 1, ``groundstation run --connect udpin:127.0.0.1:A``, started before the fleet;
* service 2, ``groundstation run --connect udpin:127.0.0.1:B``, started once service 1 is
  active. Both share one ``--state`` journal, and each keeps a --tlog, --status and --summary;
* with ``--baseline``, a second fleet on the same course and clock with no service at all: the
  course's own conflicts and collisions.

Service 1 is killed with SIGKILL as soon as it holds ``--kill-holding`` aircraft (and service 2
has stood by for 2 s, and ``--kill-after`` seconds of the shared clock have passed), or at 60 %
of the run if it never does. Service 2 runs on, and is stopped (SIGTERM, as an operator or
systemd stops it) 8 s of the shared clock before the fleet ends, handing back what it holds
while the fleet still flies (a --duration would count from its own start, which a busy machine
delays).

Figures, every one from a record of the run, not from a service's word about itself:

* ``both_commanded_ticks``: the (second of the shared clock, aircraft) pairs in which both
  services sent that aircraft a command, from each service's own tlog. A command is
  COMMAND_LONG, COMMAND_INT (modes, repositions, SET_MESSAGE_INTERVAL), MISSION_ITEM_INT,
  MISSION_SET_CURRENT, SET_MODE, SET_POSITION_TARGET_GLOBAL_INT or REQUEST_DATA_STREAM; the
  closest two commands to one aircraft from different services are given too.
* the take-over: service 2's first command after the kill, minus service 1's last sign of
  life as service 2 heard it (the last aircraft answer to service 1's TIMESYNC in service 2's
  tlog), minus the kill itself, and minus the last such answer in MAVProxy's own log.
* conflicts (< 24 m) and collisions (< 12 m) from the fleet's ground truth over the whole
  guarded run (the fleet's start to service 2's exit; the 8 s the fleet flies on after it are
  counted apart, as nobody's), and every aircraft's mode at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from groundstation.tools import replay  # noqa: E402
from groundstation.tools.demo import free_udp_port                       # noqa: E402
from groundstation.mav.peers import Beacon                             # noqa: E402
from groundstation.shell.processes import last_json                      # noqa: E402

sys.path.insert(0, str(REPO / "tests"))
from test_replay_mavproxy import find_mavproxy                     # noqa: E402,F401  (also sm.find_mavproxy)

DEMO = REPO / "missions" / "demo_8_500m.course"
COMMANDS = ("COMMAND_LONG", "COMMAND_INT", "MISSION_ITEM_INT", "MISSION_SET_CURRENT", "SET_MODE",
            "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM")
GCS = (255, 190)                 # both services' MAVLink identity (the default)




class Procs:
    """Every child in its own session; stopped by its own process group, SIGTERM then SIGKILL."""

    def __init__(self, workdir: Path):
        self.workdir, self.procs = workdir, {}

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        out = open(self.workdir / f"{name}.out", "w")
        err = open(self.workdir / f"{name}.err", "w")
        p = subprocess.Popen(args, stdout=out, stderr=err, stdin=subprocess.DEVNULL, cwd=self.workdir,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
        self.procs[name] = (p, out, err)
        return p

    def text(self, name: str, stream: str = "err") -> str:
        return (self.workdir / f"{name}.{stream}").read_text()

    def stop(self, name: str, sig=signal.SIGTERM, timeout: float = 15.0) -> None:
        p, out, err = self.procs[name]
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        out.close()
        err.close()

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            p, out, err = self.procs[name]
            if not out.closed:
                self.stop(name)


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def wait_for(what: str, predicate, timeout: float, alive=()) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        for p in alive:
            if p.poll() is not None:
                raise RuntimeError(f"{what}: {p.args[:3]} exited with {p.returncode}")
        if time.monotonic() > end:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def commands(tlog: Path, to_sim) -> list[tuple[float, int, str]]:
    """(shared-clock time, target sysid, type) of every command the service sent, from its tlog."""
    out = []
    for t, m in replay.read_tlog(str(tlog)).records:
        if (m.get_srcSystem(), m.get_srcComponent()) == GCS and m.get_type() in COMMANDS:
            out.append((to_sim(t), int(m.target_system), m.get_type()))
    return out


def answers_to(tlog: Path, nonce: int, to_sim) -> list[float]:
    """Times at which the aircraft's answers to the TIMESYNC requests of the service with
    ``nonce`` were recorded in ``tlog``."""
    out = []
    for t, m in replay.read_tlog(str(tlog)).records:
        if m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.get_srcComponent() == 1:
            b = Beacon.decode(m.ts1)
            if b is not None and b.nonce == nonce:
                out.append(to_sim(t))
    return out


def run(course: Path = DEMO, seconds: float = 90.0, speed: float = 1.0, kill_holding: int = 1,
        baseline: bool = False, workdir: Path | None = None, kill_after: float = 0.0) -> dict:
    mavproxy = find_mavproxy()
    if mavproxy is None:
        raise RuntimeError("MAVProxy not found: ./run test installs it (the peers extra), or set MAVPROXY")
    work = Path(workdir or tempfile.mkdtemp(prefix="standby-mavproxy-"))
    work.mkdir(parents=True, exist_ok=True)
    (work / "mavproxy-state").mkdir(exist_ok=True)
    master, port = free_udp_port(), {1: free_udp_port(), 2: free_udp_port()}
    origin = time.monotonic() + 1.0
    wall_at_origin = time.time() + (origin - time.monotonic())

    def sim_now() -> float:
        return (time.monotonic() - origin) * speed

    def to_sim(unix_t: float) -> float:
        # a service's tlog stamp under --sim-clock: wall time at the origin plus simulated seconds
        return unix_t - wall_at_origin

    procs = Procs(work)
    clock = ["--sim-clock", f"{speed}@{origin}"]
    files = {k: {f: work / f"gs{k}.{f}" for f in ("tlog", "status.json", "summary.json")} for k in (1, 2)}

    def service(k: int, duration: float) -> subprocess.Popen:
        return procs.start(f"gs{k}", [sys.executable, "-m", "groundstation.tools.cli", "run", "--json",
                                      "--connect", f"udpin:127.0.0.1:{port[k]}", "--state", str(work / "held.json"),
                                      "--tlog", str(files[k]["tlog"]), "--status", str(files[k]["status.json"]),
                                      "--summary", str(files[k]["summary.json"]), "--duration", f"{duration:.1f}",
                                      # its hand-back waits for clear air at most 5 s: inside the 8 s the fleet flies on
                                      "--exit-grace", "5", *clock])

    def status(k: int) -> dict:
        return read_json(files[k]["status.json"]) or {}

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)        # the baseline fleet's GCS: nobody
    sink.bind(("127.0.0.1", 0))
    out: dict = {"course": str(course), "seconds": seconds, "speed": speed, "workdir": str(work)}
    try:
        mp = procs.start("mavproxy", [mavproxy, f"--master=udpin:127.0.0.1:{master}",
                                      f"--out=udpout:127.0.0.1:{port[1]}", f"--out=udpout:127.0.0.1:{port[2]}",
                                      "--daemon", "--non-interactive", f"--state-basedir={work / 'mavproxy-state'}",
                                      f"--logfile={work / 'mavproxy.tlog'}"])
        wait_for("MAVProxy to listen", lambda: "Waiting for heartbeat" in procs.text("mavproxy", "out"), 60, [mp])
        gs1 = service(1, seconds)
        wait_for("service 1 to open its link", lambda: " open" in procs.text("gs1"), 30, [gs1])
        while time.monotonic() < origin:
            time.sleep(0.01)
        fleet_args = ["--bind", "127.0.0.1", "--duration", f"{seconds:.1f}", "--clock-origin", f"{origin}",
                      "--speed", f"{speed}", "--quiet", "--json"]
        fleet = procs.start("fleet", [sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs",
                                      f"udpout:127.0.0.1:{master}", "--truth", str(work / "truth.json"), *fleet_args])
        if baseline:
            procs.start("baseline", [sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs",
                                     f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                                     "--truth", str(work / "baseline.json"), *fleet_args])
        wait_for("service 1 to go active", lambda: status(1).get("role") == "active", 30 / speed + 10, [gs1, fleet])
        t2 = sim_now()
        gs2 = service(2, seconds - t2)             # a backstop: it is stopped 8 s before the fleet ends
        wait_for("service 2 to stand by", lambda: status(2).get("role") == "standby", 30 / speed + 10, [gs2, gs1])
        standby_at = sim_now()
        out["service2_started_s"], out["service2_standby_s"] = round(t2, 2), round(standby_at, 2)

        def held1():
            return [t["sysid"] for t in status(1).get("tracks", []) if (t.get("guided") or {}).get("state") == "holding"]
        give_up = max(0.6 * seconds, kill_after + 10.0)
        earliest = max(standby_at + 2.0, kill_after)
        while sim_now() < give_up and not (sim_now() > earliest and len(held1()) >= kill_holding):
            if gs1.poll() is not None or gs2.poll() is not None:
                raise RuntimeError("a service exited early:\n" + procs.text("gs1")[-2000:] + procs.text("gs2")[-2000:])
            time.sleep(0.05)
        out["held_at_kill"] = held1()
        out["service2_role_at_kill"] = status(2).get("role")
        killed_at = sim_now()
        os.killpg(gs1.pid, signal.SIGKILL)                          # kill -9: no hand-back, no last word
        killed_wall = time.time()
        gs1.wait(5)
        out["killed_at_s"] = round(killed_at, 3)
        while sim_now() < seconds - 8.0 and gs2.poll() is None:
            time.sleep(0.05)
        gs2.send_signal(signal.SIGTERM)
        gs2.wait(60)
        end2 = sim_now()                                            # service 2's exit, on the shared clock
        fleet.wait(seconds / speed + 60)
        if baseline:
            procs.procs["baseline"][0].wait(60)
        time.sleep(1.0)                                             # MAVProxy's log writer is a thread with a queue
        procs.stop("mavproxy", signal.SIGINT)
    finally:
        procs.stop_all()
        sink.close()

    s1 = read_json(files[1]["summary.json"])                       # the last one it wrote before the kill
    s2 = last_json(procs.text("gs2", "out"))
    truth = json.loads((work / "truth.json").read_text())
    guarded = [e for e in truth["encounters"] if e["t"] <= end2]
    nonce1, nonce2 = s1["nonce"], s2["nonce"]
    c1, c2 = commands(files[1]["tlog"], to_sim), commands(files[2]["tlog"], to_sim)
    bins1 = {(math.floor(t), s) for t, s, _ in c1}
    bins2 = {(math.floor(t), s) for t, s, _ in c2}
    both = sorted(bins1 & bins2)
    closest = min((abs(ta - tb) for ta, sa, _ in c1 for tb, sb, _ in c2 if sa == sb), default=None)
    first2 = min((t for t, _, _ in c2), default=None)
    heard1 = answers_to(files[2]["tlog"], nonce1, to_sim)
    last_sign = max((t for t in heard1 if t <= killed_at + 1.0), default=None)
    mp_log = work / "mavproxy.tlog"
    mp_heard = answers_to(mp_log, nonce1, lambda u: (u - wall_at_origin) * speed) if mp_log.exists() else []
    mp_last = max(mp_heard, default=None)
    # service 2's first command as MAVProxy forwarded it (after the kill, only service 2 is left)
    mp_first = min((t for t, _, _ in commands(mp_log, lambda u: (u - wall_at_origin) * speed) if t > killed_at),
                   default=None) if mp_log.exists() else None
    out.update({
        "nonces": [nonce1, nonce2],
        "roles": {"service1_last": s1["role"], "service2_changes": s2["role_changes"], "service2_end": s2["role"]},
        "commands": [len(c1), len(c2)],
        "service2_commands_before_kill": sum(1 for t, _, _ in c2 if t < killed_at),
        "service1_commands_after_kill": sum(1 for t, _, _ in c1 if t > killed_at),
        "both_commanded_ticks": len(both), "both_commanded": both[:20],
        "closest_commands_to_one_aircraft_from_both_s": None if closest is None else round(closest, 3),
        "service1_last_sign_heard_by_service2_s": None if last_sign is None else round(last_sign, 3),
        "service2_first_command_s": None if first2 is None else round(first2, 3),
        "takeover_after_last_sign_s": None if None in (first2, last_sign) else round(first2 - last_sign, 3),
        "takeover_after_kill_s": None if first2 is None else round(first2 - killed_at, 3),
        "mavproxy_log": {"last_answer_to_service1_s": None if mp_last is None else round(mp_last, 3),
                         "first_command_after_kill_s": None if mp_first is None else round(mp_first, 3),
                         "takeover_after_last_sign_s": None if None in (mp_first, mp_last) else round(mp_first - mp_last, 3)},
        "service2_exit_s": round(end2, 2),
        "truth": {"conflicts": len(guarded), "collisions": sum(e["collision"] for e in guarded),
                  "collisions_after_service2_exit": sum(e["collision"] for e in truth["encounters"] if e["t"] > end2),
                  "encounters_under_12m": [e for e in guarded if e["collision"]],
                  "final_modes": truth["positions"][-1]["mode"]},
        "service2": {"interventions": s2["interventions"],
                     "held_at_exit": [a["sysid"] for a in s2["aircraft"] if a["held_at_exit"]],
                     "handbacks": sum(a["handbacks"] for a in s2["aircraft"]), "aircraft": len(s2["aircraft"])},
        "service1": {"interventions": s1["interventions"], "ticks": s1["ticks"]},
        "killed_wall": killed_wall,
    })
    if baseline:
        b = json.loads((work / "baseline.json").read_text())
        same = [e for e in b["encounters"] if e["t"] <= end2]
        out["baseline"] = {"conflicts": len(same), "collisions": sum(e["collision"] for e in same)}
    return out


def report(r: dict) -> str:
    lines = [f"course {r['course']}, {r['seconds']:.0f} s at speed {r['speed']:g}; files in {r['workdir']}",
             f"service 2 started at {r['service2_started_s']} s, standing by at {r['service2_standby_s']} s "
             f"(nonces: service 1 {r['nonces'][0]}, service 2 {r['nonces'][1]})",
             f"kill -9 of service 1 at {r['killed_at_s']} s, holding {r['held_at_kill']}; "
             f"service 2 was {r['service2_role_at_kill']}",
             f"commands sent: service 1 {r['commands'][0]}, service 2 {r['commands'][1]} "
             f"({r['service2_commands_before_kill']} of them before the kill)",
             f"ticks in which both commanded the same aircraft: {r['both_commanded_ticks']}; closest two commands "
             f"to one aircraft from both: {r['closest_commands_to_one_aircraft_from_both_s']} s",
             f"service 1's last sign of life heard by service 2 at {r['service1_last_sign_heard_by_service2_s']} s; "
             f"service 2's first command at {r['service2_first_command_s']} s: "
             f"{r['takeover_after_last_sign_s']} s after it, {r['takeover_after_kill_s']} s after the kill",
             f"MAVProxy's log: last answer to service 1 at {r['mavproxy_log']['last_answer_to_service1_s']} s, first "
             f"command after the kill at {r['mavproxy_log']['first_command_after_kill_s']} s: "
             f"{r['mavproxy_log']['takeover_after_last_sign_s']} s",
             f"fleet truth, the whole guarded run (to service 2's exit at {r['service2_exit_s']} s): "
             f"{r['truth']['conflicts']} conflict-seconds, {r['truth']['collisions']} collisions "
             f"({r['truth']['collisions_after_service2_exit']} in the unguarded seconds after); "
             f"final modes {r['truth']['final_modes']}",
             f"service 2: {r['service2']['interventions']} interventions, {r['service2']['handbacks']} hand-backs, "
             f"held at exit {r['service2']['held_at_exit']}; role changes {r['roles']['service2_changes']}"]
    if "baseline" in r:
        lines.append(f"the same course with no service: {r['baseline']['conflicts']} conflict-seconds, "
                     f"{r['baseline']['collisions']} collisions")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--course", type=Path, default=DEMO, help="course file (default: the demo course, 8 aircraft)")
    ap.add_argument("--seconds", type=float, default=90.0, help="simulated seconds the fleet flies (default 90)")
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per real second (default 1)")
    ap.add_argument("--kill-holding", type=int, default=1, metavar="N",
                    help="kill service 1 once it holds N aircraft (default 1)")
    ap.add_argument("--kill-after", type=float, default=0.0, metavar="S",
                    help="and not before S seconds of the shared clock (default 0: the first hold)")
    ap.add_argument("--baseline", action="store_true", help="also fly the course with no service, for its collisions")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="keep every log, tlog and truth file in DIR")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = ap.parse_args(argv)
    if args.seconds < 30:
        ap.error("--seconds: at least 30 (service 2 must stand by, service 1 must hold, service 2 must take over)")
    if not 0 <= args.kill_after < args.seconds - 20:
        ap.error("--kill-after: from 0 to 20 s before the end of the run (the standby must take over in it)")
    r = run(args.course, args.seconds, args.speed, args.kill_holding, args.baseline, args.keep, args.kill_after)
    print(json.dumps(r) if args.json else report(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
