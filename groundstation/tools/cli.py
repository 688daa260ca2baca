"""``groundstation``: what a user runs against real aircraft.

  groundstation run --connect URL [--connect URL ...]   the live avoidance service
  groundstation demo                                    a simulated fleet under the service
  groundstation signing setup|clear --connect URL --sysid N   an aircraft's signing key
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from groundstation.avoid import policy
from groundstation.shell.course import CourseError
from groundstation.shell.links import PortInUse
from groundstation.shell.keyfile import read_key
from groundstation.avoid.params import PAPER

EPILOG = """examples:
  groundstation run --connect udpin:0.0.0.0:14550
      every aircraft that sends to UDP port 14550 (several SITL instances can share it)
  groundstation run --connect udpin:0.0.0.0:14550 --connect tcp:192.168.1.20:5760 --forward udpout:127.0.0.1:14560
      two links, and QGroundControl/MAVProxy on 14560 keep their picture
  groundstation run --connect /dev/ttyUSB0,57600 --policy steer --command reposition
  groundstation run --connect udpin:127.0.0.1:14550 --duration 120 --json --tlog flight.tlog
  groundstation run --connect udpin:0.0.0.0:14550 --web 127.0.0.1:8080 --decisions flight.jsonl
      the operator's page on http://127.0.0.1:8080/ (map, alerts, links, decisions), and every
      decision (intervention, new target, hand-back, lost track, refused or failed command) logged
  groundstation run --connect udpin:0.0.0.0:14550 --web 0.0.0.0:8080 --tiles 'http://tiles.local/{z}/{x}/{y}.png'
      the page over map tiles from a tile server of your own (the page itself needs no network)
  groundstation run --connect udpin:127.0.0.1:14550 --summary run.json --status status.json
      the summary rewritten atomically every tick: a kill -9 leaves the last whole one
  mavproxy.py --master=udpin:0.0.0.0:14550 --out=udpout:127.0.0.1:14551 --out=udpout:127.0.0.1:14552
  groundstation run --connect udpin:127.0.0.1:14551 --state /srv/apf/held.json
  groundstation run --connect udpin:127.0.0.1:14552 --state /srv/apf/held.json
      two services behind MAVProxy: the second stands by (it hears the first through the
      aircraft's answers to its TIMESYNC requests) and takes over 3 s after the first falls
      silent, from the journal they share
  groundstation run --connect udpin:0.0.0.0:14550 --resolve both --alt-floor 60 --alt-ceiling 150
      resolve by turning and by climbing or descending (one of a pair climbs, the other
      descends), never below 60 m nor above 150 m above home
  groundstation run --connect udpin:0.0.0.0:14550 --avoidance coordinated --tick-hz 4 --command-interval 1
      a joint plan per conflict cluster, decided on every 4 Hz fix, at most one new target per
      aircraft a second; a decision past half its tick's wall time leaves the rest to tuned

Altitude: a pair is a threat only if it is also within d_vertical (40 m, --param d_vertical=)
vertically, predicted at its vertical closure rate; aircraft stacked in layers further apart
are left alone.

The service discovers each aircraft by the HEARTBEAT of its component 1, keyed by (link,
sysid), downloads its mission (or takes it from --course), and each tick runs the APF over every
live track. With --policy intervene (the default) an aircraft flies its own mission in AUTO and
is taken into GUIDED only while another aircraft's field acts on it; it is handed back to AUTO
at the mission item it should be on once clear, and on exit (Ctrl-C, SIGTERM, --duration).
"""

BENCH_EPILOG = """examples:
  groundstation bench
      32, 128, 1024 and 10000 aircraft, the reference beside the vectorised step up to 1024
  groundstation bench --sizes 64,256 --repeats 5 --json
  groundstation bench --modes tuned,coordinated --sizes 32,128,1024
      each mode's step in the same run, and its cost as a multiple of the first mode's
"""

REPLAY_EPILOG = """examples:
  groundstation replay flight.tlog
      conflicts, encounters and what the APF (paper mode) would have advised; 3-D counts
      (also within 24 m / 12 m vertically) beside the 2-D ones, and each encounter's
      vertical separation at its closest approach
  groundstation replay flight.tlog --avoidance tuned --plot flight.png --json
  groundstation replay flight.tlog --forward udpout:127.0.0.1:14550 --speed 4
      send the log to a GCS or to groundstation run at four times its own pace
  groundstation replay flight.tlog --decisions flight.jsonl
      the report, and the service's decisions beside it
  groundstation replay flight.tlog --decisions flight.jsonl --web 127.0.0.1:8080
      the operator's page over the recorded flight, with a time slider, play and pause
  groundstation replay flight.tlog --forward udpout:127.0.0.1:14550 --signing-key fleet.key
      the same, every frame signed anew, for groundstation run --signing-key fleet.key --require-signing
"""

SIGNING_EPILOG = """examples:
  groundstation signing setup --connect tcp:127.0.0.1:5760 --sysid 1 --signing-key fleet.key
      key SITL's aircraft 1 over SERIAL0; exit 0 once its frames arrive signed with the key
  groundstation signing setup --connect /dev/ttyACM0,115200 --sysid 3 --signing-key new.key --current-key old.key
      change the key of an aircraft that holds old.key (a keyed aircraft listens only to frames
      signed with its key, except on channel 0, USB)
  groundstation signing clear --connect udpin:127.0.0.1:14551 --sysid 2 --signing-key fleet.key
      take the key away (MAVProxy's signing remove); exit 0 once its frames arrive unsigned

SETUP_SIGNING carries the key (the SHA-256 of the passphrase in FILE, as MAVProxy's signing
setup derives it) and now as initial timestamp (10 us units since 2015-01-01). MAVLink does not
acknowledge it: the command waits for the aircraft's own frames to show the key in place (or
gone), sends it again (3 times in all) while they do not, and exits 1 naming what it saw: no
such sysid, a refusal ("ERROR: Won't setup signing when armed": ArduPilot takes a key only while
disarmed), frames still unsigned, or signed with another key. Use a trusted link: the key
crosses it in clear.
"""

DEMO_EPILOG = """examples:
  groundstation demo
      the bundled 8-aircraft course for 120 s, without and with the service
  groundstation demo --duration 300 --avoidance paper --out results/demo_paper
  groundstation demo --course missions/matrix/apf_16_1000m_1.course --policy steer
  groundstation demo --web 0.0.0.0:8080
      the page for a browser on another machine (default: this machine only, 127.0.0.1:8080)
"""


def _bench_modes(text: str) -> tuple:
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in modes if m not in policy.MODES]
    if not modes or bad:
        raise argparse.ArgumentTypeError(f"unknown mode {', '.join(bad) or text!r}; choose from {', '.join(policy.MODES)}")
    return modes


def _copies(text: str) -> int:
    n = int(text)
    if not 1 <= n <= 10:
        raise argparse.ArgumentTypeError(f"{n}: copies must be 1 to 10")
    return n


def _add_run_args(r: argparse.ArgumentParser) -> None:
    r.add_argument("--connect", action="append", default=[], metavar="URL",
                   help="a MAVLink link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
                        "or a serial DEVICE,BAUD (repeatable)")
    r.add_argument("--avoidance", choices=policy.MODES, default="tuned",
                   help="APF mode, as in simlink score: tuned (default), coordinated (a joint manoeuvre per "
                        "conflict cluster, degraded to tuned past half a tick's wall time), paper (CSSE11-03 as "
                        "published), or none (monitor only, command nothing)")
    r.add_argument("--policy", choices=("intervene", "steer"), default="intervene",
                   help="intervene: GUIDED only while repelled (default); steer: every aircraft every tick")
    r.add_argument("--command", choices=("guided-item", "reposition", "position-target"), default=None,
                   help="how a target is sent: MISSION_ITEM_INT current=2 (ArduPlane), COMMAND_INT "
                        "DO_REPOSITION (ArduPlane, PX4), or SET_POSITION_TARGET_GLOBAL_INT (PX4 OFFBOARD). "
                        "Default: each autopilot's own (ArduPlane guided-item, PX4 reposition); a form an "
                        "autopilot does not steer by is replaced by its default, with a warning")
    r.add_argument("--telemetry-hz", type=float, default=4.0, metavar="HZ",
                   help="GLOBAL_POSITION_INT rate asked of every aircraft by SET_MESSAGE_INTERVAL, with "
                        "REQUEST_DATA_STREAM as fallback (default 4; ArduPlane sends 1 unasked; 0 asks nothing)")
    r.add_argument("--no-sizing", action="store_true",
                   help="fly every aircraft with the paper's Easystar constants instead of sizing the "
                        "warning horizon and the turn to each aircraft's parameters and speed")
    r.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing: FILE holds a passphrase, the key is its SHA-256 as MAVProxy's "
                        "signing setup derives it; everything sent is signed, badly signed frames are "
                        "dropped, and an aircraft that signs is never moved by an unsigned frame")
    r.add_argument("--require-signing", action="store_true",
                   help="with --signing-key: ignore (and count) every unsigned frame from the aircraft")
    r.add_argument("--standby", action="store_true",
                   help="start as the standby: track, predict and log, command nothing, and take over when "
                        "an active service it has heard has been silent 3 s (until it hears one it only "
                        "monitors). Without it, a service that hears an active one within 2 s of hearing "
                        "the first aircraft stands by on its own. Services hear each other by HEARTBEAT "
                        "through a router that forwards between endpoints (mavlink-router) and, behind "
                        "MAVProxy, by the aircraft's answers to each one's TIMESYNC requests")
    r.add_argument("--state", metavar="FILE", default=None,
                   help="the journal of the aircraft held, rewritten atomically at each change and read at "
                        "start, so that a restart after a crash hands back what the crashed run held "
                        "(default: one file per --connect set under ~/.local/state/groundstation)")
    r.add_argument("--resolve", choices=("horizontal", "vertical", "both"), default="horizontal",
                   help="how a threat is resolved: horizontal turns (the APF's bearing, at the aircraft's "
                        "altitude), vertical climbs or descends within the aircraft's TECS_CLMB_MAX/"
                        "TECS_SINK_MAX (PX4 FW_T_CLMB_MAX/FW_T_SINK_MAX) while keeping to its course, both "
                        "does the two; the higher of a pair climbs and the lower descends (ties by sysid), "
                        "and each returns to its mission altitude on hand-back (default horizontal)")
    r.add_argument("--adsb-own", type=_adsb_own, action="append", default=[], metavar="ICAO=SYSID",
                   help="this ICAO address (hex, e.g. A1B2C3) is our aircraft SYSID's own ADS-B report: never "
                        "avoided as traffic (repeatable; without it an own report is merged once its position "
                        "and velocity agree with one aircraft's for 3 s, or by the aircraft's ADSB_ICAO_ID)")
    r.add_argument("--alt-floor", type=float, default=None, metavar="M",
                   help="no target below M metres above home (default: each aircraft's lowest en-route "
                        "waypoint, else 50 m)")
    r.add_argument("--alt-ceiling", type=float, default=None, metavar="M",
                   help="no target above M metres above home (default: none; a fence's FENCE_ALT_MAX "
                        "bounds it too)")
    r.add_argument("--hold", type=float, default=3.0, metavar="S",
                   help="intervene: seconds an aircraft stays in GUIDED after the last repulsion (default 3)")
    r.add_argument("--tick-hz", type=float, default=1.0,
                   help="decisions per second (default 1, the paper's); up to the telemetry rate the aircraft "
                        "grant (--telemetry-hz): each decision sees the newest fixes")
    r.add_argument("--command-interval", type=float, default=1.0, metavar="S",
                   help="at most one new target per aircraft every S seconds, whatever --tick-hz (default 1): "
                        "faster decisions refine the next command without flooding the link or superseding a "
                        "command still on its way; the first command of an intervention goes at once")
    r.add_argument("--lookahead", type=float, default=15.0, metavar="S",
                   help="seconds of flight ahead of the aircraft to place each target (default 15: a target "
                        "within two loiter radii is circled, not flown to)")
    r.add_argument("--course", type=Path, help="take missions from a course file (sysid = plane ID + 1) "
                                               "instead of downloading them")
    r.add_argument("--sysid", type=int, default=255, help="our MAVLink system id (default 255)")
    r.add_argument("--compid", type=int, default=190, help="our component id (default 190, MAV_COMP_ID_MISSIONPLANNER)")
    r.add_argument("--forward", metavar="URL", help="forward all traffic both ways to a GCS")
    r.add_argument("--tlog", metavar="FILE", help="record everything in and out as a .tlog")
    r.add_argument("--status", metavar="FILE", help="keep the state of every track in this JSON file "
                                                    "(rewritten atomically every tick)")
    r.add_argument("--summary", metavar="FILE",
                   help="keep the --json summary in this file, rewritten atomically (temporary file, fsync, "
                        "rename) every tick and at exit, so that a kill -9 or a power cut leaves the last "
                        "whole one; its \"final\" is true only when the run ended normally")
    r.add_argument("--duration", type=float, metavar="S", help="stop after S seconds, handing every aircraft back")
    r.add_argument("--exit-grace", type=float, default=30.0, metavar="S",
                   help="on stop (--duration, Ctrl-C, SIGTERM), keep steering each held aircraft until its "
                        "encounter is over, for at most S seconds, taking nothing new; then hand back the rest "
                        "(default 30; 0: hand every aircraft back at once; a second Ctrl-C: at once)")
    r.add_argument("--web", metavar="HOST:PORT",
                   help="serve the operator's page here (port 0: any free one; the log says which): the live "
                        "map, alert levels, links and decisions, streamed over a WebSocket 5 times a second "
                        "while a page is open, and GET /api/state, /api/decisions?since=T for scripts")
    r.add_argument("--tiles", metavar="URL", help="with --web: draw over map tiles from this {z}/{x}/{y} URL")
    r.add_argument("--decisions", metavar="FILE.jsonl",
                   help="append one JSON line per decision: intervention, target change, hand-back, lost "
                        "track, refused or failed command, with the intruders, range, bearing, predicted miss "
                        "and time to it, the command form, the target sent and its acknowledgement")
    r.add_argument("--no-compensation", action="store_true", help="no prediction and no uncertainty widening")
    r.add_argument("--redundancy", type=_copies, metavar="N",
                   help="send every command transmission N times back to back (default: from each link's "
                        "measured loss, enough copies for 99%% delivery, at most 3; 1 below 5%% loss)")
    r.add_argument("--json", action="store_true", help="print the final summary as one JSON object")
    r.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override an APF constant by its paper name (repeatable)")
    r.add_argument("--sim-clock", metavar="SPEED[@ORIGIN]",
                   help="run on a simulated clock SPEED times real time, from ORIGIN (a CLOCK_MONOTONIC "
                        "reading shared with simlink fleet --clock-origin); for experiments, never for aircraft")
    r.add_argument("-q", "--quiet", action="store_true", help="warnings only")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="groundstation", description="APF collision avoidance for MAVLink fixed-wing fleets.",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command_name", metavar="COMMAND")
    r = sub.add_parser("run", help="the live avoidance service", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_run_args(r)
    b = sub.add_parser("bench", help="time the APF step against the per-pair reference",
                       description="Median APF step time for N aircraft at two densities, beside the O(n^2) "
                                   "reference measured in the same run, and the fitted scaling exponent.",
                       epilog=BENCH_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("--sizes", default="32,128,1024,10000", help="comma-separated N (default 32,128,1024,10000)")
    b.add_argument("--repeats", type=int, default=15)
    b.add_argument("--json", action="store_true", help="one JSON object per line")
    b.add_argument("--modes", default="paper", type=_bench_modes,
                   help=f"comma-separated avoidance modes to time, from {', '.join(policy.MODES)} (default paper; "
                        "the reference is timed beside paper only)")
    rp = sub.add_parser("replay", help="replay a .tlog: conflicts, encounters, APF advisories",
                        description="Rebuild every aircraft's track from a .tlog by the log's own time; report "
                                    "conflicts (< 24 m) and potential collisions (< 12 m) by the original rules, each "
                                    "encounter's closest approach, and the advisories the APF would have issued.",
                        epilog=REPLAY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("tlog", metavar="FILE.tlog")
    rp.add_argument("--json", action="store_true", help="one JSON object")
    rp.add_argument("--plot", metavar="FILE.png", help="the tracks with the encounters marked")
    rp.add_argument("--avoidance", choices=policy.MODES, default="paper")
    rp.add_argument("--forward", metavar="URL", help="re-emit the log onto a MAVLink link instead of analysing it")
    rp.add_argument("--speed", type=float, default=1.0, help="with --forward: times real time (default 1)")
    rp.add_argument("--decisions", metavar="FILE.jsonl", help="the service's decision log of the same flight "
                                                               "(groundstation run --decisions): shown with the log")
    rp.add_argument("--web", metavar="HOST:PORT", help="serve the operator's page over the log, with a time slider, "
                                                        "play and pause, until Ctrl-C")
    rp.add_argument("--tiles", metavar="URL", help="with --web: draw over map tiles from this {z}/{x}/{y} URL")
    rp.add_argument("--signing-key", metavar="FILE",
                    help="with --forward: sign every frame anew with the passphrase in FILE (its SHA-256, as "
                         "MAVProxy's), with fresh timestamps: the recorded signatures would be rejected as replays")
    sg = sub.add_parser("signing", help="give an aircraft its MAVLink 2 signing key, or take it away",
                        description="Send SETUP_SIGNING to one aircraft over a trusted link, as MAVProxy's signing "
                                    "setup (or signing remove) does, and confirm from its frames that it took.",
                        epilog=SIGNING_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sg.set_defaults(signing_parser=sg)
    sgs = sg.add_subparsers(dest="signing_action", metavar="ACTION")
    for action, text in (("setup", "install the key of --signing-key FILE"),
                         ("clear", "remove the key (an all-zero key, timestamp 0)")):
        a = sgs.add_parser(action, help=text, description=text, epilog=SIGNING_EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        a.add_argument("--connect", required=True, metavar="URL",
                       help="the link to the aircraft: udpin:HOST:PORT, tcp:HOST:PORT, udpout:, tcpin:, or DEVICE,BAUD")
        a.add_argument("--sysid", type=int, required=True, metavar="N", help="the aircraft's system id")
        a.add_argument("--compid", type=int, default=1, metavar="N",
                       help="its component (default 1, MAV_COMP_ID_AUTOPILOT1)")
        if action == "setup":
            a.add_argument("--signing-key", required=True, metavar="FILE", help="FILE holds the new passphrase")
            a.add_argument("--current-key", metavar="FILE",
                           help="the passphrase the aircraft holds now, if it holds one: signs the SETUP_SIGNING")
        else:
            a.add_argument("--signing-key", metavar="FILE",
                           help="the passphrase the aircraft holds: signs the SETUP_SIGNING (without it, it is "
                                "sent unsigned, which a keyed ArduPilot takes only on channel 0, USB or SITL's SERIAL0)")
        a.add_argument("--timeout", type=float, default=5.0, metavar="S",
                       help="seconds to wait to hear the aircraft at all (default 5)")
    d = sub.add_parser("demo", help="a simulated fleet under the live service, compared with no service",
                       description="Fly missions/demo_8_500m.course as fake ArduPlanes twice, without and with the "
                                   "service, and compare their ground truth.",
                       epilog=DEMO_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("--course", type=Path, default=None, help="course file (default: the bundled demo course)")
    d.add_argument("--duration", type=float, default=120.0, help="seconds of flight per run (default 120)")
    d.add_argument("--speed", type=float, default=1.0, help="simulated time per real second (default 1)")
    d.add_argument("--policy", choices=("intervene", "steer"), default="intervene")
    d.add_argument("--avoidance", choices=policy.MODES, default="tuned")
    d.add_argument("--out", type=Path, default=Path("results/demo"), help="where logs and truth files go")
    d.add_argument("--web", metavar="HOST:PORT", default="127.0.0.1:8080",
                   help="the operator's page of the run under the service (default 127.0.0.1:8080, or any free "
                        "port if that one is taken; the address is printed)")
    d.add_argument("--no-web", action="store_true", help="no page")
    return ap


def _adsb_own(text: str) -> tuple[int, int]:
    try:
        icao, sysid = text.split("=")
        pair = int(icao, 16), int(sysid)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give ICAO=SYSID, the address in hex (A1B2C3=4)") from None
    if not (0 < pair[0] <= 0xFFFFFF and 1 <= pair[1] <= 255):
        raise argparse.ArgumentTypeError(f"{text!r}: the address is 24 bits, the sysid 1..255")
    return pair


def setup_logging(quiet: bool) -> None:
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="%(asctime)s %(levelname).1s %(message)s", datefmt="%H:%M:%S", stream=sys.stderr)


def cmd_run(args) -> int:
    from groundstation.shell import course as course_mod
    from groundstation.shell.service import Service, ServiceConfig
    setup_logging(args.quiet)
    params = PAPER.with_overrides(args.param)
    course = course_mod.load(args.course) if args.course else None
    if args.command_interval < 0:
        raise ValueError(f"--command-interval {args.command_interval}: must not be negative")
    cfg = ServiceConfig(connect=args.connect, tick_hz=args.tick_hz, command_interval_s=args.command_interval,
                 avoidance=args.avoidance, policy=args.policy,
                 command=args.command, telemetry_hz=args.telemetry_hz, state=args.state,
                 size_to_aircraft=not args.no_sizing, standby=args.standby, require_signing=args.require_signing,
                 signing_key=read_key(args.signing_key) if args.signing_key else None, sysid=args.sysid,
                 compid=args.compid, course=course,
                 forward=args.forward, tlog=args.tlog, status=args.status, summary=args.summary, duration=args.duration,
                 exit_grace_s=args.exit_grace, web=args.web, tiles=args.tiles, decisions=args.decisions,
                 compensate=not args.no_compensation, lookahead_s=args.lookahead, hold_s=args.hold, params=params,
                 download_missions=course is None, redundancy=args.redundancy, resolve=args.resolve,
                 alt_floor=args.alt_floor, alt_ceiling=args.alt_ceiling,
                 adsb_own=dict(args.adsb_own) or None)
    from groundstation.shell.clock import parse as parse_clock
    svc = Service(cfg, parse_clock(args.sim_clock))
    svc.install_signals()
    summary = svc.run()
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print_summary(summary)
    return 0


def print_summary(s: dict) -> None:
    print(f"{s['duration_s']:.0f} s, {s['ticks']} ticks ({s['missed_ticks']} missed), avoidance {s['avoidance']}, "
          f"policy {s['policy']}, {s['interventions']} interventions")
    print(f"{'aircraft':<24} {'sent':>5} {'acked':>5} {'failed':>6} {'conflicts':>9} {'min sep m':>9} {'loss':>6}")
    for a in s["aircraft"]:
        ms = "-" if a["min_separation_m"] is None else f"{a['min_separation_m']:.1f}"
        print(f"{a['aircraft']:<24} {a['commands_sent']:>5} {a['commands_acknowledged']:>5} {a['commands_failed']:>6} "
              f"{a['conflicts_seen']:>9} {ms:>9} {a['packet_loss']*100:>5.1f}%")


def cmd_replay(args) -> int:
    from groundstation.tools import replay
    if not Path(args.tlog).is_file():
        raise FileNotFoundError(f"{args.tlog}: no such file")
    if args.signing_key and not args.forward:
        raise ValueError("--signing-key is for --forward (an analysis sends nothing)")
    if args.forward:
        return replay.forward(args.tlog, args.forward, args.speed,
                              key=read_key(args.signing_key) if args.signing_key else None)
    if args.tiles and not args.web:
        raise ValueError("--tiles needs --web")
    from groundstation.shell import decision_log as decisions
    if args.decisions and not Path(args.decisions).is_file():
        raise FileNotFoundError(f"{args.decisions}: no such file")
    logged = decisions.read(args.decisions) if args.decisions else None
    if args.web:
        return replay_web(args, logged)
    rep, paths = replay.analyse(args.tlog, PAPER, args.avoidance)
    if args.json:
        d = rep.to_dict()
        if logged is not None:
            d["decisions"] = logged
        print(json.dumps(d))
    else:
        replay.print_report(rep)
        if logged is not None:
            lr = replay.read_tlog(args.tlog)
            replay.print_decisions(logged, lr.records[0][0] if lr.records else None)
    if args.plot:
        replay.plot(rep, paths, args.plot)
        if not args.json:
            print(f"wrote {args.plot}")
    return 0


def replay_web(args, logged) -> int:
    """The operator's page over a recorded flight, until Ctrl-C or SIGTERM."""
    import signal
    import threading
    from groundstation.tools import replay
    from groundstation.shell.web import WebServer, parse_address
    parse_address(args.web)
    data = replay.frames(args.tlog, logged)
    if not data["frames"]:
        raise ValueError(f"{args.tlog}: no aircraft with positions in the log: nothing to show")
    server = WebServer(args.web, mode="replay", tiles=args.tiles, replay=data)
    server.start()
    print(f"replay of {args.tlog}: {len(data['frames'])} frames over {data['duration_s']:.0f} s, "
          f"{len(data['decisions'])} decisions; open {server.url}  (Ctrl-C to stop)", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    finally:
        server.stop()
def cmd_signing(args) -> int:
    """The shell of provision.Provisioner: one link, our frames packed (and signed with the
    aircraft's current key, when there is one), until the machine is done."""
    import selectors
    import time

    from groundstation.shell.links import LinkError, mavlink, parse_url
    from groundstation.mav.codec import pack_frame
    from groundstation.mav.provision import Provisioner, SetupTimes
    from groundstation.mav.signing import sign_outgoing
    if args.timeout <= 0:
        raise ValueError(f"--timeout {args.timeout}: must be positive")
    setup = args.signing_action == "setup"
    new = read_key(args.signing_key) if setup else None
    current = read_key(args.current_key) if setup and args.current_key else \
        (read_key(args.signing_key) if not setup and args.signing_key else None)
    link = parse_url(0, args.connect)
    try:
        link.open()
    except LinkError as exc:
        if isinstance(exc, PortInUse):
            raise
        print(f"groundstation signing {args.signing_action}: {exc}", file=sys.stderr)
        return 1
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if current is not None:
        sign_outgoing(mav, current, 0, time.time())
    prov = Provisioner(args.sysid, new, time.time(), compid=args.compid, current_key=current,
                       times=SetupTimes(listen_s=args.timeout))
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ)
    try:
        while not prov.done:
            sel.select(0.05)
            out = []
            for m, addr in link.read():
                if addr is not None and m.get_srcSystem() == args.sysid and m.get_srcComponent() == args.compid:
                    link.route[args.sysid] = addr        # a trusted link: reply where it speaks from
                out += prov.on_message(m, time.time())
            out += prov.poll(time.time())
            for msg in out:
                link.send(pack_frame(mav, msg), args.sysid)
                print(f"sent SETUP_SIGNING ({'clear' if new is None else 'key'}) to sysid {args.sysid} "
                      f"on {args.connect}", flush=True)
    finally:
        sel.close()
        link.close()
    if not prov.ok:
        print(f"groundstation signing {args.signing_action}: {prov.result}", file=sys.stderr)
        return 1
    print(prov.result)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.command_name:
        ap.print_help()
        return 2
    try:
        if args.command_name == "run":
            if not args.connect:
                ap.error("run: give at least one --connect URL")
            return cmd_run(args)
        if args.command_name == "bench":
            from groundstation.tools import bench
            bench.run([int(v) for v in args.sizes.split(",")], repeats=args.repeats, as_json=args.json,
                      modes=args.modes)
            return 0
        if args.command_name == "replay":
            return cmd_replay(args)
        if args.command_name == "demo":
            from groundstation.tools.demo import run_demo
            return run_demo(args)
        if args.command_name == "signing":
            if not args.signing_action:
                args.signing_parser.print_help()
                return 2
            return cmd_signing(args)
    except (CourseError, ValueError, FileNotFoundError) as exc:
        print(f"groundstation {args.command_name}: {exc}", file=sys.stderr)
        return 1
    except PortInUse as exc:
        print(f"groundstation {args.command_name}: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
