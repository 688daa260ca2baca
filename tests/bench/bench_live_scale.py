"""Benchmark (a script, not a test): the live service with hundreds of aircraft on two links.

    .venv/bin/python tests/bench/bench_live_scale.py [--planes 500] [--links 2] [--seconds 60]
                                                     [--field 4000] [--profile FILE]

Each link is one ``simlink fleet`` process with planes/links aircraft (sysids 1..n, at most
254 a link), all in one airspace, reporting GLOBAL_POSITION_INT at 4 Hz, into its own
``udpin`` port of one ``groundstation run`` at 1 Hz. At the end it prints, from the service's
own summary and the processes' /proc entries:

* ticks, missed or late ticks;
* decision latency, from the last telemetry received before a tick to its commands sent, p50
  and p99, and the APF tick's own compute time;
* telemetry dropped on the way in: the fleets' GLOBAL_POSITION_INT sent against the service's
  count by MAVLink sequence numbers (loopback loses nothing, so a gap is the receive path);
* CPU of each process.

With --profile FILE the service runs under cProfile, and the top of its profile is printed
(where parsing is the bottleneck, it shows as pymavlink's parse_char/decode).
"""

from __future__ import annotations

import argparse
import os
import pstats
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from groundstation.shell import course as course_mod  # noqa: E402
from groundstation.shell.processes import last_json, stop_all  # noqa: E402


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planes", type=int, default=500)
    ap.add_argument("--links", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--field", type=float, default=4000.0, help="side of the square airspace, m")
    ap.add_argument("--policy", default="intervene")
    ap.add_argument("--profile", help="run the service under cProfile, write the profile here")
    args = ap.parse_args()
    per = -(-args.planes // args.links)
    if per > 254:
        ap.error(f"{per} aircraft a link: at most 254 sysids fit one link")
    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    ports = [free_port() for _ in range(args.links)]
    courses = []
    for k in range(args.links):
        n = min(per, args.planes - k * per)
        c = course_mod.generate(n, args.field, seed=1000 + k, waypoints=50, min_start_spacing_m=36.0)
        path = tmp / f"link{k}.course"
        course_mod.save(c, path)
        courses.append(path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    svc_cmd = [sys.executable] + (["-m", "cProfile", "-o", args.profile] if args.profile else [])
    svc_cmd += ["-m", "groundstation.tools.cli", "run", "--json", "-q", "--duration", f"{args.seconds + 5:g}",
                "--policy", args.policy]
    for p in ports:
        svc_cmd += ["--connect", f"udpin:127.0.0.1:{p}"]
    out = open(tmp / "service.json", "w")
    err = open(tmp / "service.log", "w")
    svc = subprocess.Popen(svc_cmd, cwd=REPO, env=env, stdout=out, stderr=err)
    time.sleep(1.5)
    fleets = []
    for k, (path, port) in enumerate(zip(courses, ports)):
        fleets.append(subprocess.Popen(
            [sys.executable, "-m", "simlink.fleet_cli", str(path), "--gcs", f"udpout:127.0.0.1:{port}",
             "--duration", f"{args.seconds + 3:g}", "--json", "--quiet", "--seed", str(k)],
            cwd=REPO, env=env, stdout=open(tmp / f"fleet{k}.json", "w"), stderr=open(tmp / f"fleet{k}.log", "w")))
    t0 = time.monotonic()
    cpu0 = {"service": cpu_seconds(svc.pid), **{f"fleet{k}": cpu_seconds(f.pid) for k, f in enumerate(fleets)}}
    cpu1 = dict(cpu0)
    while svc.poll() is None and time.monotonic() - t0 < args.seconds + 60:
        for name, pid in [("service", svc.pid)] + [(f"fleet{k}", f.pid) for k, f in enumerate(fleets)]:
            c = cpu_seconds(pid)
            if c == c:
                cpu1[name] = c
        time.sleep(0.5)
    wall = time.monotonic() - t0
    for f in fleets:
        try:
            f.wait(30)
        except subprocess.TimeoutExpired:
            f.kill()
    stop_all([svc], grace=10.0)
    out.close()
    err.close()
    s = last_json((tmp / "service.json").read_text())
    if s is None:
        print((tmp / "service.log").read_text()[-3000:])
        return 1
    fleet_sum = [last_json((tmp / f"fleet{k}.json").read_text()) for k in range(len(fleets))]
    seen = [a for a in s["aircraft"] if a["seen"]]
    loss = [a["packet_loss"] for a in s["aircraft"]]
    print(f"{args.planes} aircraft on {args.links} links ({per} a link), 4 Hz, {args.seconds:.0f} s, field {args.field:.0f} m; "
          f"files in {tmp}")
    print(f"aircraft discovered: {len(seen)} of {args.planes}")
    print(f"ticks: {s['ticks']}, missed or late: {s['missed_ticks']}")
    print(f"decision latency (last telemetry -> commands sent): p50 {s['decision_latency_ms_p50']} ms, "
          f"p99 {s['decision_latency_ms_p99']} ms; tick compute p50 {s['decision_ms_p50']} ms, p99 {s['decision_ms_p99']} ms")
    print(f"telemetry lost on the way in (MAVLink sequence gaps, loopback): mean {100 * sum(loss) / max(1, len(loss)):.3f} %, "
          f"worst {100 * max(loss or [0]):.3f} %")
    skipped = sum(p["skipped_telemetry"] for f in fleet_sum for p in f["per_plane"])
    print(f"fleet telemetry skipped by the fleets themselves (their loop behind): {skipped}")
    for name in cpu0:
        used = cpu1[name] - cpu0[name]
        print(f"CPU {name}: {used:.1f} s over {wall:.1f} s ({100 * used / wall:.0f} % of one core)")
    print(f"interventions: {s['interventions']}")
    if args.profile:
        print(f"--- service profile ({args.profile}), top 15 by cumulative time")
        pstats.Stats(args.profile).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
