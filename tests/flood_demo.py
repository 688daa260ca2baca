"""The flood must-show of issue 14, as a script: the demo course under ``groundstation run`` while
one source floods the service's udpin port with 50,000 frames a second.

    .venv/bin/python tests/flood_demo.py                       # 120 s, flood 50,000 frames/s
    .venv/bin/python tests/flood_demo.py --baseline            # the same run without the flood first
    .venv/bin/python tests/flood_demo.py --duration 60 --rate 20000 --garbage 1.0 --json

Run it alone (``flock /tmp/heavy.lock ...``): it measures CPU and rates on a shared machine.

Three processes on 127.0.0.1, all stopped at exit whatever happens: ``groundstation run
--connect udpin:127.0.0.1:PORT`` at its defaults (tuned APF, intervene, 4 Hz asked), ``simlink
fleet`` flying the course (missions/demo_8_500m.course, as ``groundstation demo``, seed 1) to
that port, and the flooder, one UDP socket sending to the same port from 1 s before the fleet
starts until after the service ends. The flooder is paced: every millisecond it tops its count
up to RATE x elapsed, one frame per datagram. Its frames are a mix: a fraction ``--garbage``
(default 0.5) are random bytes (20-60 of them, so some begin with a MAVLink magic byte), the
rest valid MAVLink 2 frames of sysid 99, component 1, alternately HEARTBEAT (an ArduPlane in
AUTO) and GLOBAL_POSITION_INT 50 km south of the course: a rogue "aircraft" the service does
discover and track, with its sequence numbers and boot clock advancing as a real one's.

Reported (a table, or --json): frames the flooder sent and its achieved rate; per real
aircraft the telemetry rate the service measured (its summary's ``telemetry_hz`` at the end,
and the minimum and median of the same figure in its ``--status`` file, sampled every second
from 15 s in, once the 4 Hz request has been granted), the worst fix age seen, the packet loss
by sequence numbers; the collisions and conflicts of the fleet's ground truth; the service's
CPU (utime + stime from /proc/PID/stat, from the fleet's start to the service's last second,
over that wall time: 100 % is one core); what the link dropped and counted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from groundstation.shell import course as course_mod  # noqa: E402  (sets MAVLINK20 for mavutil)
from groundstation.tools.demo import free_udp_port            # noqa: E402
from groundstation.shell.processes import last_json           # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

DEMO = REPO / "missions" / "demo_8_500m.course"
ROGUE_SYSID = 99
WARMUP_S = 15.0


# ------------------------------------------------------------------------------------ flooder

def flood_pool(garbage: float, seed: int, lat0: float, lon0: float, n: int = 4096) -> list[bytes]:
    """``n`` datagrams of one frame each: ``garbage`` of them random bytes, the rest valid frames
    of ROGUE_SYSID (HEARTBEAT and GLOBAL_POSITION_INT in turn, 50 km south of the course)."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=ROGUE_SYSID, srcComponent=1)
    out, valid = [], 0
    for _ in range(n):
        if rng.random() < garbage:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(20, 60))))
            continue
        if valid % 2 == 0:
            m = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10, 4, 3)
        else:
            m = mavlink.MAVLink_global_position_int_message(10 * valid, int((lat0 - 0.45) * 1e7), int(lon0 * 1e7),
                                                            100_000, 100_000, 1100, 0, 0, 18000)
        out.append(bytes(m.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
        valid += 1
    return out


def run_flooder(port: int, rate: float, garbage: float, seed: int, lat0: float, lon0: float) -> None:
    """Paced: the count is topped up to rate x elapsed every millisecond; until SIGTERM. Prints
    one JSON line (sent, seconds) at the end."""
    pool = flood_pool(garbage, seed, lat0, lon0)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    print("ready", flush=True)
    start = time.monotonic()
    sent = errors = 0
    k = 0
    while not stop:
        due = int(rate * (time.monotonic() - start))
        while sent < due:
            try:
                s.sendto(pool[k], ("127.0.0.1", port))
            except OSError:
                errors += 1                  # ICMP unreachable before the service listens, ENOBUFS
            sent += 1
            k = (k + 1) % len(pool)
        time.sleep(0.001)
    print(json.dumps({"sent": sent, "seconds": round(time.monotonic() - start, 3), "send_errors": errors}), flush=True)


# --------------------------------------------------------------------------------------- runs


def cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stop_proc(p: subprocess.Popen, sig=signal.SIGTERM, grace: float = 15.0) -> None:
    if p.poll() is None:
        p.send_signal(sig)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def run_once(course: Path, duration: float, rate: float, garbage: float, workdir: Path, seed: int = 1,
             service_args: tuple = (), say=print, warmup_s: float = WARMUP_S) -> dict:
    """One run: service, fleet, and (rate > 0) the flooder. Returns the measurements."""
    workdir.mkdir(parents=True, exist_ok=True)
    crs = course_mod.load(course)
    lat0, lon0 = crs.routes[crs.plane_ids[0]].start[:2]
    port = free_udp_port()
    status, truth = workdir / "status.json", workdir / "truth.json"
    for f in (status, truth):
        if f.exists():
            f.unlink()
    procs: list[subprocess.Popen] = []
    files = []

    def start(name, args, **kw):
        out, err = open(workdir / f"{name}.out", "w"), open(workdir / f"{name}.err", "w")
        files.extend([out, err])
        p = subprocess.Popen(args, cwd=REPO, stdout=out if "stdout" not in kw else kw.pop("stdout"), stderr=err, **kw)
        procs.append(p)
        return p

    flood_result = None
    samples: dict[int, list[float]] = {}
    worst_age: dict[int, float] = {}
    try:
        svc = start("service", [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                                "--duration", f"{duration:g}", "--json", "--status", str(status),
                                "--state", str(workdir / "journal.json"), *service_args])
        end = time.monotonic() + 30
        while not any(ln.endswith(" open") for ln in (workdir / "service.err").read_text().splitlines()):
            if svc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"the service did not open its link:\n{(workdir / 'service.err').read_text()[-2000:]}")
            time.sleep(0.05)
        flooder = None
        if rate > 0:
            flooder = start("flooder", [sys.executable, __file__, "--flooder", str(port), str(rate), str(garbage),
                                        str(seed), str(lat0), str(lon0)], stdout=subprocess.PIPE, text=True)
            if flooder.stdout.readline().strip() != "ready":
                raise RuntimeError("the flooder did not start")
            time.sleep(1.0)
        t0 = time.monotonic()
        fleet = start("fleet", [sys.executable, "-m", "simlink.cli", "fleet", str(course), "--gcs",
                                f"udpout:127.0.0.1:{port}", "--duration", f"{duration + 2:g}", "--truth", str(truth),
                                "--seed", str(seed), "--quiet", "--json"])
        cpu0, cpu_t0 = cpu_seconds(svc.pid), time.monotonic()
        cpu1, cpu_t1 = cpu0, cpu_t0
        next_report = t0 + 30
        while svc.poll() is None:
            time.sleep(1.0)
            c = cpu_seconds(svc.pid)
            if c is not None:
                cpu1, cpu_t1 = c, time.monotonic()
            try:
                st = json.loads(status.read_text())
            except (OSError, ValueError):
                continue
            if time.monotonic() - t0 >= warmup_s:
                for tr in st.get("tracks", []):
                    hz = (tr.get("telemetry") or {}).get("measured_hz")
                    if "guided" in tr and hz is not None:
                        samples.setdefault(tr["sysid"], []).append(hz)
                    if "guided" in tr and tr.get("age_s") is not None:
                        worst_age[tr["sysid"]] = max(worst_age.get(tr["sysid"], 0.0), tr["age_s"])
            if time.monotonic() >= next_report:
                next_report += 30
                say(f"  [{time.monotonic() - t0:4.0f} s] {len(st.get('tracks', []))} tracks")
        fleet.wait(60)
        if flooder is not None:
            flooder.send_signal(signal.SIGTERM)
            line = flooder.stdout.readline()
            flood_result = json.loads(line) if line.strip() else None
    finally:
        for p in reversed(procs):
            stop_proc(p)
        for f in files:
            f.close()
    summary = last_json((workdir / "service.out").read_text())
    if summary is None:
        raise RuntimeError(f"no service summary:\n{(workdir / 'service.err').read_text()[-3000:]}")
    t = json.loads(truth.read_text())
    real = {pid + 1 for pid in crs.plane_ids}
    aircraft = []
    for a in sorted(summary["aircraft"], key=lambda a: a["sysid"]):
        if a["sysid"] not in real:
            continue
        s = samples.get(a["sysid"], [])
        aircraft.append({"sysid": a["sysid"], "telemetry_hz_end": a["telemetry_hz"],
                         "telemetry_hz_min": min(s) if s else None,
                         "telemetry_hz_median": round(statistics.median(s), 2) if s else None,
                         "worst_fix_age_s": worst_age.get(a["sysid"]), "worst_fix_delay_s": a["worst_fix_delay_s"],
                         "packet_loss": a["packet_loss"],
                         "commands_sent": a["commands_sent"], "commands_acknowledged": a["commands_acknowledged"]})
    link = summary["links"][0]
    return {
        "rate_asked": rate, "garbage_fraction": garbage if rate > 0 else None, "duration_s": duration,
        "flood": flood_result,
        "flood_rate_achieved": round(flood_result["sent"] / flood_result["seconds"]) if flood_result else 0,
        "aircraft": aircraft, "aircraft_known": len(aircraft), "aircraft_in_course": len(real),
        "rogue_tracked": any(a["sysid"] == ROGUE_SYSID for a in summary["aircraft"]),
        "collisions": t["collisions"], "conflicts": t["conflicts"], "waypoints": t["waypoints"],
        "service_cpu_pct": round(100.0 * (cpu1 - cpu0) / (cpu_t1 - cpu_t0), 1) if cpu0 is not None and cpu_t1 > cpu_t0 else None,
        "service_cpu_window_s": round(cpu_t1 - cpu_t0, 1),
        "link": {k: link[k] for k in ("messages", "bad", "datagrams", "dropped", "dropped_bytes", "dropped_sources",
                                      "kernel_dropped")},
        "missed_ticks": summary["missed_ticks"], "ticks": summary["ticks"],
        "decision_latency_ms_p99": summary["decision_latency_ms_p99"], "interventions": summary["interventions"],
        "workdir": str(workdir),
    }


def print_table(runs: list[tuple[str, dict]]) -> None:
    print()
    head = f"{'':<30}" + "".join(f"{name:>16}" for name, _ in runs)
    print(head)

    def row(label, f):
        print(f"{label:<30}" + "".join(f"{f(r):>16}" for _, r in runs))
    row("flood frames/s asked", lambda r: f"{r['rate_asked']:,.0f}")
    row("flood frames/s achieved", lambda r: f"{r['flood_rate_achieved']:,}")
    row("flood frames sent", lambda r: f"{r['flood']['sent']:,}" if r["flood"] else "0")
    row("service CPU (% of a core)", lambda r: f"{r['service_cpu_pct']}")
    row("collisions (ground truth)", lambda r: str(r["collisions"]))
    row("conflicts (ground truth)", lambda r: str(r["conflicts"]))
    row("waypoints reached", lambda r: str(r["waypoints"]))
    row("aircraft known / in course", lambda r: f"{r['aircraft_known']} / {r['aircraft_in_course']}")
    row("interventions", lambda r: str(r["interventions"]))
    row("missed ticks", lambda r: str(r["missed_ticks"]))
    row("decision latency p99 ms", lambda r: str(r["decision_latency_ms_p99"]))
    row("link messages parsed", lambda r: f"{r['link']['messages']:,}")
    row("link bad (counted)", lambda r: f"{r['link']['bad']:,}")
    row("link datagrams dropped", lambda r: f"{r['link']['dropped']:,}")
    row("dropped by the kernel", lambda r: "-" if r["link"]["kernel_dropped"] is None else f"{r['link']['kernel_dropped']:,}")
    row("rogue sysid 99 tracked", lambda r: "yes" if r["rogue_tracked"] else "no")
    print()
    print("telemetry the service measured per aircraft (Hz; 4 asked): end of run / min / median over the run "
          f"from {WARMUP_S:g} s; worst fix age s; packet loss")
    sysids = sorted({a["sysid"] for _, r in runs for a in r["aircraft"]})
    print(f"{'sysid':<8}" + "".join(f"{name:>40}" for name, _ in runs))
    for s in sysids:
        cells = []
        for _, r in runs:
            a = next((a for a in r["aircraft"] if a["sysid"] == s), None)
            if a is None:
                cells.append("not known")
                continue
            fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
            cells.append(f"{fmt(a['telemetry_hz_end'])} / {fmt(a['telemetry_hz_min'])} / {fmt(a['telemetry_hz_median'])}"
                         f"  {fmt(a['worst_fix_age_s'])}  {a['packet_loss'] * 100:.1f}%")
        print(f"{s:<8}" + "".join(f"{c:>40}" for c in cells))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--flooder"]:
        port, rate, garbage, seed, lat0, lon0 = argv[1:7]
        run_flooder(int(port), float(rate), float(garbage), int(seed), float(lat0), float(lon0))
        return 0
    ap = argparse.ArgumentParser(prog="tests/flood_demo.py", description=__doc__.split("\n\n")[0],
                                 epilog="examples:\n  .venv/bin/python tests/flood_demo.py --baseline\n"
                                        "  flock /tmp/heavy.lock .venv/bin/python tests/flood_demo.py "
                                        "--duration 120 --rate 50000\n"
                                        "  .venv/bin/python tests/flood_demo.py --rate 50000 --garbage 1.0 --json",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--course", type=Path, default=DEMO, help="course file (default: the demo's, 8 aircraft)")
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of flight (default 120, as the demo)")
    ap.add_argument("--rate", type=float, default=50_000.0, help="flood frames per second (default 50,000)")
    ap.add_argument("--garbage", type=float, default=0.5, help="fraction of the flood that is random bytes (default 0.5)")
    ap.add_argument("--baseline", action="store_true", help="run the same without the flood first")
    ap.add_argument("--out", type=Path, default=None, help="where the runs' files go (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object")
    args = ap.parse_args(argv)
    if not 0.0 <= args.garbage <= 1.0:
        ap.error("--garbage is a fraction in [0, 1]")
    if args.rate < 0 or args.duration < WARMUP_S + 5:
        ap.error(f"--rate must not be negative and --duration at least {WARMUP_S + 5:g} s")
    out = args.out or Path(tempfile.mkdtemp(prefix="flood-demo-"))
    runs = []
    if args.baseline:
        print(f"baseline: {args.course.name}, {args.duration:g} s, no flood", flush=True)
        runs.append(("no flood", run_once(args.course, args.duration, 0.0, args.garbage, out / "baseline")))
    print(f"flood: {args.course.name}, {args.duration:g} s, {args.rate:,.0f} frames/s from one source "
          f"({args.garbage:.0%} random bytes, the rest valid frames of sysid {ROGUE_SYSID})", flush=True)
    runs.append((f"flood {args.rate / 1000:g}k/s", run_once(args.course, args.duration, args.rate, args.garbage, out / "flood")))
    if args.json:
        print(json.dumps(dict(runs)))
    else:
        print_table(runs)
        print(f"\nfiles: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
