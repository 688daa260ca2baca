"""``groundstation demo``: the main job. A simulated fleet under the live service, compared.

Two ``simlink fleet`` processes fly the same course from the same start, at the same time, on
loopback: one with nobody listening (each aircraft flies its own mission in AUTO), one under
this service in-process. At the end the two ground truths (simlink's own count of waypoints,
conflicts and potential collisions by the original rules) are printed side by side.

The fleets are separate processes started by command line, so ``groundstation`` never
imports ``simlink``: the demo talks to it only over MAVLink, as it would to real aircraft.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from groundstation.shell import course as course_mod
from groundstation.avoid.params import PAPER
from groundstation.shell.processes import stop_all
from groundstation.shell.service import Service, ServiceConfig

log = logging.getLogger("groundstation")


DEMO_WEB = "127.0.0.1:8080"      # the demo's page, on by default (--no-web turns it off)


def port_free(address: str) -> bool:
    host, _, port = address.rpartition(":")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, int(port)))
        except OSError:
            return False
    return True


def bundled_course() -> Path:
    here = Path(__file__).resolve().parents[2] / "missions" / "demo_8_500m.course"
    if not here.is_file():
        raise FileNotFoundError(f"{here}: the bundled demo course is missing; give --course FILE")
    return here


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fleet_command(course: Path, port: int, duration: float, truth: Path, seed: int = 1) -> list[str]:
    return [sys.executable, "-m", "simlink.cli", "fleet", str(course), "--gcs", f"udpout:127.0.0.1:{port}",
            "--duration", f"{duration:g}", "--truth", str(truth), "--seed", str(seed), "--quiet"]


def progress_line(status: dict | None, elapsed: float, duration: float) -> str:
    """One progress line from the service's ``--status`` snapshot (Service.write_status).

    Only the snapshot, never the live service: the service's loop adds vehicles and changes
    their state while this runs in another thread. Entries with a "guided" machine are our
    aircraft (the rest is ADS-B traffic); "interventions" (top level) and "min_separation_m" (per
    aircraft) are used when the status has them.
    """
    head = f"  [{elapsed:4.0f}/{duration:.0f} s] "
    if not status:
        return head + "waiting for the service's first status"
    ours = [e for e in status.get("tracks", []) if "guided" in e]
    held = sum(1 for e in ours if e["guided"].get("holding"))
    # the service's own count when its status carries one, else the guided machines' sum
    interventions = status.get("interventions", sum(int(e["guided"].get("interventions", 0)) for e in ours))
    seps = [e["min_separation_m"] for e in ours if e.get("min_separation_m") is not None]
    ms = f"{min(seps):.0f} m" if seps else "-"
    return (f"{head}{len(ours)} aircraft, {held} in GUIDED, {interventions} interventions, "
            f"closest approach so far {ms}")


def read_status(path) -> dict | None:
    """The status file, or None before the first one. The service replaces it atomically
    (os.replace), so a read sees one whole snapshot."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _progress(svc: Service, stop: threading.Event, duration: float, out) -> None:
    start = time.monotonic()
    while not stop.wait(10.0):
        status = read_status(svc.cfg.status) if svc.cfg.status else None
        out(progress_line(status, time.monotonic() - start, duration))


EXIT_GRACE_S = 15.0
TAIL_S = EXIT_GRACE_S + 10.0


def within(truth: dict, duration: float) -> dict:
    """The fleet's ground truth scored over its first ``duration`` seconds (it flew longer: the
    service's hand-back), and the modes at its end."""
    enc = [e for e in truth["encounters"] if e["t"] <= duration]
    return {**truth, "encounters": enc, "conflicts": len(enc), "collisions": sum(1 for e in enc if e["collision"]),
            "waypoints": sum(1 for p in truth["per_plane"] for t in p["reached_at"] if t <= duration),
            "final_modes": truth["positions"][-1]["mode"] if truth.get("positions") else []}


def run_demo(args) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname).1s %(message)s", datefmt="%H:%M:%S")
    course_path = Path(args.course) if args.course else bundled_course()
    course = course_mod.load(course_path)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    duration = float(args.duration)
    say = lambda s: print(s, flush=True)  # noqa: E731
    say(f"demo: {course_path.name}, {len(course)} aircraft, {duration:.0f} s, flown twice at once on loopback:")
    say("  A) no service: every aircraft flies its mission in AUTO")
    say(f"  B) under groundstation run --avoidance {args.avoidance} --policy {args.policy}")

    port_a, port_b = free_udp_port(), free_udp_port()
    truth_a, truth_b = out_dir / "truth_no_service.json", out_dir / "truth_with_service.json"
    for t in (truth_a, truth_b):
        if t.exists():
            t.unlink()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2]) + os.pathsep + env.get("PYTHONPATH", "")
    web = None if getattr(args, "no_web", False) else getattr(args, "web", DEMO_WEB)
    if web and web.endswith(":8080") and not port_free(web):
        web = web.rsplit(":", 1)[0] + ":0"        # 8080 taken: any free port (printed below)
    # the service stops at `duration` and hands each aircraft back once it is clear (at most
    # EXIT_GRACE_S); the fleets fly TAIL_S longer so that the hand-back finds them flying, and the
    # table scores the first `duration` seconds only
    cfg = ServiceConfig(connect=[f"udpin:127.0.0.1:{port_b}"], avoidance=args.avoidance, policy=args.policy,
                 duration=duration - 1.0, exit_grace_s=EXIT_GRACE_S, params=PAPER, tlog=str(out_dir / "service.tlog"),
                 status=str(out_dir / "status.json"), web=web, decisions=str(out_dir / "decisions.jsonl"))
    for old in ("service.tlog", "decisions.jsonl"):
        if (out_dir / old).exists():
            (out_dir / old).unlink()
    svc = Service(cfg)
    procs = []
    stop = threading.Event()
    try:
        # the service listens before the fleet starts, so nothing of B is flown unseen
        svc.open_links()
        if svc.web is not None:
            say(f"  the operator's page (B, live): {svc.web.url}")
        procs.append(subprocess.Popen(fleet_command(course_path, port_a, duration + TAIL_S, truth_a), env=env,
                                      stdout=subprocess.DEVNULL, stderr=open(out_dir / "fleet_no_service.log", "w")))
        procs.append(subprocess.Popen(fleet_command(course_path, port_b, duration + TAIL_S, truth_b), env=env,
                                      stdout=subprocess.DEVNULL, stderr=open(out_dir / "fleet_with_service.log", "w")))
        threading.Thread(target=_progress, args=(svc, stop, duration, say), daemon=True).start()
        svc.install_signals()
        summary = svc.run()
        stop.set()
        for p in procs:
            p.wait(timeout=duration + TAIL_S + 30)
    finally:
        stop.set()
        stop_all(procs, grace=5.0)
    for p, name in zip(procs, ("A", "B")):
        if p.returncode not in (0, None):
            say(f"fleet {name} exited with {p.returncode}; see {out_dir}/fleet_*.log")
            return 1
    a, b = (within(json.loads(t.read_text()), duration) for t in (truth_a, truth_b))
    (out_dir / "service_summary.json").write_text(json.dumps(summary, indent=1))
    say("")
    say(f"ground truth after {duration:.0f} s (simlink, original rules: conflict < 24 m, collision < 12 m, per second)")
    say(f"  {'':<22}{'no service':>12}{'with service':>14}")
    for key in ("waypoints", "conflicts", "collisions"):
        say(f"  {key:<22}{a[key]:>12}{b[key]:>14}")
    lost = {k for e in a["encounters"] if e["collision"] for k in (e["a"], e["b"])}
    if lost:
        say(f"  (collisions are recorded, not enacted: with no service {len(lost)} of {len(course)} aircraft would "
            f"have been lost, and the waypoints they reached after that with them)")
    held = sum(1 for x in summary["aircraft"] if x["held_at_exit"])
    sent = sum(x["commands_sent"] for x in summary["aircraft"])
    acked = sum(x["commands_acknowledged"] for x in summary["aircraft"])
    ex = summary.get("exit") or {}
    say(f"service: {summary['interventions']} interventions, {sent} commands sent, {acked} acknowledged, "
        f"{summary['missed_ticks']} missed ticks")
    say(f"at its stop: {ex.get('held_at_stop', 0)} aircraft held, {ex.get('released_when_clear', 0)} handed back "
        f"once clear (in {ex.get('wait_s', 0.0):g} s), {ex.get('released_at_once', 0)} at the {EXIT_GRACE_S:g} s bound; "
        f"{held} still in GUIDED at exit; modes at the fleet's end: {', '.join(b['final_modes'])}")
    say(f"files: {out_dir}/ (truth_*.json, service.tlog, decisions.jsonl, status.json, service_summary.json)")
    say(f"  replay B with its decisions: groundstation replay {out_dir}/service.tlog --decisions "
        f"{out_dir}/decisions.jsonl --web 127.0.0.1:8080")
    return 0
