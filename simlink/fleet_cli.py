"""``simlink fleet COURSE --gcs URL``: every aircraft of a course as a fake autopilot on UDP.

``add_arguments(parser)`` and ``run(args) -> exit code`` are what ``simlink.cli`` wires in;
``python -m simlink.fleet_cli`` runs the same thing on its own. Errors a user can fix (a GCS
URL that cannot be opened, a port in use, a bad course file) are one line on stderr and exit
code 1 (2 for a bad option value), never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from groundstation.shell import course as course_mod
from groundstation.shell.course import CourseError
from groundstation.shell.keyfile import read_key

from simlink.fake.airframe import AIRFRAMES, ARDUPLANE_PARAM_NAMES, ARDUPLANE_PRESETS
from simlink.fake.autopilot import PERSONALITIES, Mode
from simlink.world.fleet import LAUNCHES, FleetConfig, FleetError, MavlinkFleet
from simlink.world.impair import Impairment

PROG = "simlink fleet"

EPILOG = """examples:
  simlink fleet missions/demo_8_500m.course --gcs udpout:127.0.0.1:14550
      eight fake ArduPlanes in AUTO, for groundstation run --connect udpin:127.0.0.1:14550
  simlink fleet missions/demo_8_500m.course --airframe easystar
      the paper's kinematic Easystars instead (constant speed, 22.5 deg/s turns at once)
  simlink fleet my.course --latency-ms 250 --loss 0.1 --seed 2 --truth truth.json --tlog fleet.tlog
      impaired links, the ground truth and a .tlog at exit
  simlink fleet my.course --speed 10 --clock-origin 12345.678 --duration 600 --json
      ten times real time on a clock shared with groundstation run --sim-clock 10@12345.678
  simlink fleet my.course --disarmed --gcs udpout:127.0.0.1:14551
      aircraft on the ground, to be keyed by groundstation signing setup --connect udpin:127.0.0.1:14551
  simlink fleet my.course --launch when-active --duration 600 --truth truth.json
      every aircraft waits on the ground until the service is active, then 600 s of flight scored
  simlink fleet my.course --airframe arduplane --preset sitl --set NAVL1_PERIOD=18 --set RLL2SRV_TCONST=0.4
      aircraft that fly as ArduPlane does (L1 navigation, rolling into turns) with SITL's
      parameters, two of them changed
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("course", metavar="COURSE", help="course file: each plane flies its own waypoints in AUTO")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550", metavar="URL",
                   help="where the GCS listens: udpout:HOST:PORT (default udpout:127.0.0.1:14550)")
    p.add_argument("--bind", default=None, metavar="HOST",
                   help="local address of the aircraft sockets (default 127.0.0.1 for a loopback GCS, else 0.0.0.0)")
    p.add_argument("--base-port", type=int, default=0, metavar="N",
                   help="aircraft k binds port N+k, as SITL instances do (default: ephemeral ports)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="GLOBAL_POSITION_INT and ATTITUDE rate until a GCS asks for another (default: the "
                        "personality's: ArduPlane's SRn_POSITION 1 Hz, PX4 4 Hz)")
    p.add_argument("--latency-ms", type=float, default=0.0, metavar="N", help="one-way delay, each direction")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="N", help="uniform +-N ms on the delay")
    p.add_argument("--loss", type=float, default=0.0, metavar="P", help="probability a packet is lost")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P", help="probability a packet is doubled")
    p.add_argument("--reorder", type=float, default=0.0, metavar="P", help="probability a packet is overtaken")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the impairment and the boot clocks")
    p.add_argument("--clock-origin", type=float, default=None, metavar="T",
                   help="start the simulated clock at this CLOCK_MONOTONIC reading, shared with "
                        "groundstation run --sim-clock SPEED@T (experiments)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="simulated seconds per real second (default 1: real time)")
    p.add_argument("--personality", choices=sorted(PERSONALITIES), default="arduplane",
                   help="mode numbers and accepted guided messages (default arduplane)")
    p.add_argument("--airframe", choices=sorted(AIRFRAMES), default="arduplane",
                   help="how each aircraft flies: arduplane (default), ArduPlane's L1 navigation over an "
                        "aircraft that rolls into its turns, calibrated against ArduPlane SITL; or easystar, "
                        "the paper's kinematic Easystar (11.176 m/s, 22.5 deg/s turns at once)")
    p.add_argument("--preset", choices=sorted(ARDUPLANE_PRESETS), default=None,
                   help="the arduplane airframe's parameters: easystar (the default: 12 m/s, 28.5 m loiter, "
                        "the size of the paper's aircraft, for which its courses are laid out), stock "
                        "(ArduPlane's defaults), sitl (SITL's plane: Tools/autotest/models/plane.parm, 22 m/s)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set_params",
                   help="an arduplane airframe parameter for every aircraft, over the preset (repeatable): "
                        + ", ".join(ARDUPLANE_PARAM_NAMES) + "; also settable per aircraft with PARAM_SET")
    p.add_argument("--start-mode", choices=[m.value for m in Mode], default="AUTO",
                   help="flight mode at start (default AUTO: each plane flies its mission)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--truth", default=None, metavar="FILE", help="write the ground truth as JSON at exit")
    p.add_argument("--tlog", default=None, metavar="FILE", help="record every frame in and out as a .tlog")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: FILE holds a passphrase, the key is its SHA-256 (as MAVProxy's "
                        "signing setup); every aircraft signs, and acts only on signed frames (RADIO_STATUS excepted)")
    p.add_argument("--disarmed", action="store_true",
                   help="start every aircraft disarmed, standing where the course starts it (as an ArduPlane on "
                        "the ground) until MAV_CMD_COMPONENT_ARM_DISARM arms it: ArduPilot takes SETUP_SIGNING "
                        "(groundstation signing setup) only while disarmed")
    p.add_argument("--launch", choices=LAUNCHES, default="now",
                   help="now: every aircraft flies from the start (the default). when-active: every aircraft "
                        "stands disarmed where the course starts it until each has heard an active "
                        "groundstation run (its HEARTBEAT) and that service has read its mission up to its "
                        "first waypoint (asked for the item after it, or closed the download with "
                        "MISSION_ACK), then all launch at once; --duration and the ground truth's score run "
                        "from the launch")
    p.add_argument("--launch-timeout", type=float, default=60.0, metavar="S",
                   help="with --launch when-active: launch anyway after S simulated seconds (default 60)")
    p.add_argument("--delete-on-collision", action="store_true",
                   help="delete both aircraft of a collision, as the original evaluator did")
    p.add_argument("--json", action="store_true", help="print the summary at exit as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no per-aircraft lines, only the final summary")


def _fail(message: str, code: int = 1) -> int:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)
    return code


def _config(args) -> FleetConfig:
    for name in ("loss", "duplicate", "reorder"):
        v = getattr(args, name)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"--{name} {v}: a probability in [0, 1]")
    for name in ("latency_ms", "jitter_ms"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must not be negative")
    if args.rate is not None and (args.rate <= 0 or args.rate > 50):
        raise ValueError(f"--rate {args.rate}: between 0 and 50 Hz")
    if args.speed <= 0:
        raise ValueError(f"--speed {args.speed}: must be positive")
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration {args.duration}: must be positive")
    if args.launch_timeout <= 0:
        raise ValueError(f"--launch-timeout {args.launch_timeout}: must be positive")
    if args.launch != "now" and args.disarmed:
        raise ValueError("--disarmed and --launch when-active: a gated fleet arms itself at the launch")
    if not 0 <= args.base_port <= 65535:
        raise ValueError(f"--base-port {args.base_port}: out of range")
    if args.airframe != "arduplane" and (args.preset is not None or args.set_params):
        raise ValueError("--preset and --set are for --airframe arduplane (the easystar flies the paper's kinematics)")
    overrides = {}
    for text in args.set_params:
        name, sep, value = text.partition("=")
        name = name.strip().upper()
        if not sep or name not in ARDUPLANE_PARAM_NAMES:
            raise ValueError(f"--set {text!r}: expected NAME=VALUE with NAME one of {', '.join(ARDUPLANE_PARAM_NAMES)}")
        try:
            overrides[name] = float(value)
        except ValueError:
            raise ValueError(f"--set {text!r}: {value!r} is not a number") from None
    imp = Impairment(latency_ms=args.latency_ms, jitter_ms=args.jitter_ms, loss=args.loss,
                     duplicate=args.duplicate, reorder=args.reorder)
    return FleetConfig(gcs=args.gcs, bind=args.bind, base_port=args.base_port, rate_hz=args.rate, impairment=imp,
                       seed=args.seed, speed=args.speed, clock_origin=args.clock_origin, personality=args.personality,
                       start_mode=args.start_mode,
                       airframe=args.airframe, airframe_params=overrides,
                       preset=args.preset or ("easystar" if args.airframe == "arduplane" else None),
                       delete_on_collision=args.delete_on_collision, duration=args.duration,
                       truth_path=args.truth, tlog_path=args.tlog, armed=not args.disarmed,
                       launch=args.launch, launch_timeout=args.launch_timeout,
                       signing_key=read_key(args.signing_key) if args.signing_key else None)


def run(args) -> int:
    try:
        cfg = _config(args)
    except ValueError as exc:
        return _fail(str(exc), 2)
    try:
        course = course_mod.load(args.course)
    except CourseError as exc:
        return _fail(str(exc))
    quiet = getattr(args, "quiet", False)
    try:
        fleet = MavlinkFleet(course, cfg, out=(lambda line: None) if quiet else None)
        fleet.open()
    except FleetError as exc:
        return _fail(str(exc))
    try:
        try:
            summary = fleet.run()
        except KeyboardInterrupt:                  # a second Ctrl-C before the handler was installed
            fleet.stop("SIGINT")
            summary = fleet.summary()
        if cfg.truth_path:
            try:
                fleet.write_truth(cfg.truth_path)
            except OSError as exc:
                return _fail(f"--truth {cfg.truth_path}: {exc.strerror or exc}")
    finally:
        fleet.close()
    try:
        if args.json:
            print(json.dumps(summary), flush=True)
        else:
            for line in fleet.summary_lines(summary):
                print(line, flush=True)
    except BrokenPipeError:                        # whoever read our output has gone: not an error
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Fly a course as fake ArduPlane autopilots on MAVLink/UDP.",
                                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return parser


def main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
