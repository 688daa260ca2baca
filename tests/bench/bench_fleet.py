"""Benchmark (a script, not a test): `simlink fleet` with 32 aircraft at 4 Hz on loopback.

    .venv/bin/python tests/bench/bench_fleet.py [--planes 32] [--rate 4] [--seconds 60] [--speed 1]

A UDP socket plays the GCS. For every aircraft it counts GLOBAL_POSITION_INT received over the
measuring window (after a short warm-up), and compares the aircraft's own clock (time_boot_ms)
with the receiver's monotonic clock: drift is (elapsed time_boot_ms / speed - elapsed wall) over
elapsed wall, in parts per million (the slope of a least-squares line through every fix, so the
jitter of single packets does not count), and lag is how far each fix arrives after its time
stamp, less the smallest such delay seen for that aircraft (the fleet's scheduling lateness plus
loopback delivery).
The fleet process's CPU time comes from its /proc entry.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from groundstation.shell import course as course_mod  # noqa: E402  (groundstation sets MAVLINK20)
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=32)
    ap.add_argument("--field", type=float, default=1000.0)
    ap.add_argument("--rate", type=float, default=4.0)
    ap.add_argument("--seconds", type=float, default=60.0, help="measuring window, wall seconds")
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--speed", type=float, default=1.0)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    course_path = tmp / "bench.course"
    course_mod.save(course_mod.generate(args.planes, args.field, seed=1), course_path)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "simlink.fleet_cli", str(course_path), "--gcs",
                             f"udpout:127.0.0.1:{port}", "--bind", "127.0.0.1", "--rate", str(args.rate),
                             "--speed", str(args.speed), "--quiet"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parsers: dict = {}
    fixes: dict[int, list[tuple[float, float]]] = {}   # sysid -> [(receive time, time_boot_ms / 1000)]
    try:
        t_begin = time.monotonic()
        t_start = t_begin + args.warmup
        t_end = t_start + args.seconds
        cpu0 = None
        sock.settimeout(0.5)
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            if cpu0 is None and now >= t_start:
                cpu0 = cpu_seconds(proc.pid)
            try:
                data, addr = sock.recvfrom(65535)
            except socket.timeout:
                continue
            t = time.monotonic()
            if t < t_start:
                continue
            parser = parsers.setdefault(addr, mavlink.MAVLink(None))
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() != "GLOBAL_POSITION_INT":
                    continue
                fixes.setdefault(msg.get_srcSystem(), []).append((t, msg.time_boot_ms / 1000.0))
        cpu = cpu_seconds(proc.pid) - (cpu0 or 0.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        sock.close()

    window = args.seconds
    counts = {s: len(f) for s, f in fixes.items()}
    rates = [counts.get(s, 0) / window for s in range(1, args.planes + 1)]
    drifts, lags = [], []
    for f in fixes.values():
        if len(f) < 3:
            continue
        recv = [t for t, _ in f]
        stamp = [b / args.speed for _, b in f]
        slope, _ = statistics.linear_regression(recv, stamp)
        drifts.append((slope - 1.0) * 1e6)
        offsets = [t - b for t, b in zip(recv, stamp)]
        lo = min(offsets)
        lags += [o - lo for o in offsets]
    print(f"simlink fleet: {args.planes} aircraft, GLOBAL_POSITION_INT at {args.rate:g} Hz, speed {args.speed:g}, "
          f"{window:.0f} s measured on loopback")
    print(f"  aircraft heard: {len(counts)}/{args.planes}")
    print(f"  GLOBAL_POSITION_INT per aircraft: mean {statistics.mean(rates):.3f} Hz, min {min(rates):.3f}, "
          f"max {max(rates):.3f} (expected {args.rate:g})")
    print(f"  total received: {sum(counts.values())} ({sum(counts.values()) / window:.1f}/s)")
    print(f"  clock drift (aircraft time_boot_ms vs receiver): mean {statistics.mean(drifts):+.1f} ppm, "
          f"worst {max(drifts, key=abs):+.1f} ppm")
    if lags:
        lags.sort()
        print(f"  delivery lag beyond each aircraft's smallest: median {lags[len(lags) // 2] * 1000:.2f} ms, "
              f"p99 {lags[int(len(lags) * 0.99)] * 1000:.2f} ms, max {lags[-1] * 1000:.2f} ms")
    print(f"  fleet CPU: {cpu:.2f} s over {window:.0f} s ({100 * cpu / window:.1f} % of one core)")
    tail = [line for line in out.strip().splitlines() if line.startswith("fleet:")]
    if tail:
        print(f"  fleet's own summary: {tail[-1]}")
    if err.strip():
        print(err.strip(), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
