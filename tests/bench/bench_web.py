"""Benchmark (a script, not a test): what the operator's page costs, and how fresh it is.

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_web.py [--planes 32] [--seconds 30]

One ``simlink fleet`` of N aircraft (a generated course, 4 Hz GLOBAL_POSITION_INT) into one
``groundstation run`` at real time, three times:

* ``no-web``: the service as it is without --web;
* ``web``: with --web, nobody connected;
* ``web+page``: with --web and Debian's headless chromium showing the page.

For each it prints the service's CPU (user+system seconds per second of the window, from
/proc, after a warm-up), and for ``web+page`` the page's own measure of freshness: the age of
every drawn position against its fix's time (the service's estimate of when the aircraft took
it, from time_boot_ms), p50 and p99, and the snapshots the page drew a second. Ratios, not
asserts: this machine is shared.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from groundstation.shell import course as course_mod  # noqa: E402
from groundstation.shell.processes import stop_all  # noqa: E402


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1500,900"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=shutil.which("chromedriver")), options=opts)


def run(variant: str, course: Path, seconds: float, warmup: float, work: Path) -> dict:
    port = free_port()
    err = open(work / f"{variant}.err", "w+")
    args = [sys.executable, "-m", "groundstation.tools.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
            "--duration", str(warmup + seconds + 20), "--json"]
    if variant != "no-web":
        args += ["--web", "127.0.0.1:0"]
    svc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
    procs = [svc]
    driver = None
    try:
        end = time.monotonic() + 20
        while " open" not in Path(err.name).read_text():
            assert time.monotonic() < end and svc.poll() is None, Path(err.name).read_text()
            time.sleep(0.05)
        fleet = subprocess.Popen([sys.executable, "-m", "simlink.fleet_cli", str(course), "--gcs",
                                  f"udpout:127.0.0.1:{port}", "--bind", "127.0.0.1",
                                  "--duration", str(warmup + seconds + 25), "--quiet"], cwd=REPO,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(fleet)
        if variant == "web+page":
            url = re.search(r"operator's page on (\S+)", Path(err.name).read_text()).group(1)
            driver = browser()
            driver.get(url)
        time.sleep(warmup)
        if driver:
            driver.execute_script("window.gs.ages = []; window.gs.draws = 0;")
        c0, t0 = cpu_seconds(svc.pid), time.monotonic()
        time.sleep(seconds)
        c1, t1 = cpu_seconds(svc.pid), time.monotonic()
        out = {"variant": variant, "service_cpu": (c1 - c0) / (t1 - t0)}
        if driver:
            ages, draws = driver.execute_script("return [window.gs.ages, window.gs.draws, window.gs.drawn]")[:2]
            a = np.array(ages)
            out.update(drawn=driver.execute_script("return window.gs.drawn"), draws_hz=draws / (t1 - t0),
                       age_p50=float(np.percentile(a, 50)), age_p99=float(np.percentile(a, 99)), ages=len(a))
        return out
    finally:
        if driver:
            driver.quit()
        stop_all(procs, grace=10.0)
        err.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planes", type=int, default=32)
    ap.add_argument("--field", type=float, default=3000.0, help="side of the square airspace, m")
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window per variant")
    ap.add_argument("--warmup", type=float, default=10.0)
    ap.add_argument("--variants", default="no-web,web,web+page")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-web-"))
    course = work / "fleet.course"
    course_mod.save(course_mod.generate(a.planes, a.field, seed=3), course)
    results = [run(v, course, a.seconds, a.warmup, work) for v in a.variants.split(",")]
    base = results[0]["service_cpu"]
    print(f"{a.planes} aircraft, {a.seconds:.0f} s measured after {a.warmup:.0f} s, real time, 4 Hz telemetry")
    for r in results:
        line = (f"  {r['variant']:<9} service CPU {r['service_cpu'] * 100:5.1f}% of a core "
                f"({r['service_cpu'] / base:4.2f}x no-web)")
        if "age_p50" in r:
            line += (f"; page drew {r['drawn']} aircraft, {r['draws_hz']:.1f} snapshots/s, position age "
                     f"p50 {r['age_p50'] * 1000:.0f} ms, p99 {r['age_p99'] * 1000:.0f} ms ({r['ages']} drawn positions)")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
