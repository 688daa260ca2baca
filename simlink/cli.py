"""``simlink``: the simulated world.

  simlink score COURSE... [--avoidance MODE] [--json]     fly courses in-process, 1 Hz, scored
  simlink experiment --courses DIR --out DIR              every course under every mode: tables, plots
  simlink course generate --planes N --field M --seed S -o FILE
  simlink fleet COURSE --gcs URL                          fake ArduPlane autopilots on MAVLink
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from groundstation.avoid import policy
from groundstation.shell.course import CourseError
from groundstation.avoid.params import PAPER

from simlink.experiments import experiment
from simlink.world import sim
from simlink.experiments.runs import RunsFailed

EPILOG = """examples:
  simlink score ../shared/courses/au2011/final_8_500m_1.course --avoidance none
  simlink score missions/*.course --avoidance paper --json
  simlink experiment --courses ../shared/courses/au2011 --out results/au2011
  simlink course generate --planes 16 --field 1000 --seed 3 -o my.course
  simlink fleet missions/demo_8_500m.course --gcs udpout:127.0.0.1:14550

Scoring follows the original AU_UAV_ROS evaluator: 1 Hz, 600 s, conflict < 24 m (per pair per
second), collision < 12 m (both deleted), waypoint reached < 12 m, start position free.
"""

SCORE_EPILOG = """examples:
  simlink score ../shared/courses/au2011/final_8_500m_1.course --avoidance none
  simlink score missions/matrix/*.course --avoidance tuned --json
  simlink score my.course --avoidance paper --ghost --param alpha=6
  simlink score ../shared/courses/au2011/*.course --avoidance tuned --jitter 1 --copies 4
      an ensemble: 4 copies of every course, each start moved about 1 m, the spread per cell
"""

EXPERIMENT_EPILOG = """examples:
  simlink experiment --courses ../shared/courses/au2011 --out results/au2011 --ghost-bound
      the original courses under every mode, beside the published numbers
  simlink experiment --modes paper,tuned --no-plots
      the project's 24-course matrix (missions/)
  simlink experiment --courses missions/holdout17 --modes tuned,coordinated --jitter 1 --copies 4 --out results/ens
      an ensemble per mode: every cell as the mean and the least and most over 4 jittered copies
  simlink experiment --mavlink --out results/links
      latency x loss over UDP, the service against simlink fleet
  simlink experiment --mavlink --latencies 0,500 --losses 0.1 --duration 120 --jobs 1
  simlink experiment --mavlink --avoidance coordinated --latencies 500,1000 --losses 0.3 --out results/coord
      the same loop with the service deciding by the coordinated mode
  simlink experiment --mavlink --launch now --latencies 500 --losses 0.3 --out results/launch-now
      the aircraft fly from the fleet's start, before the service can have heard them (by default
      each waits on the ground until the service is active and has read its first waypoint,
      then all launch together)
  simlink experiment --courses ../shared/courses/au2011 --dask local:2 --out results/au2011
      the same runs as Dask tasks on a LocalCluster of two single-threaded worker processes
  simlink experiment --mavlink --dask tcp://10.0.0.5:8786 --out results/links
      on a cluster started with `dask scheduler` and `dask worker ... --resources MAVLINK=2`
  simlink experiment --modes paper,tuned --sweep alpha=4,6,8 --sweep gamma=0.5,1 --out results/sweep
      the cross product (6 points), one results folder and table per point: results/sweep/alpha=4,gamma=0.5/ ...

Each finished run is kept in its folder's runs.jsonl: running the same command again (here or on
any cluster) resumes, flying only the runs not yet kept. After a change of settings or of the
package's source, the old runs are set aside and every run flies again.
"""

COURSE_EPILOG = """examples:
  simlink course generate --planes 16 --field 1000 --seed 3 -o my.course
  simlink course check ../shared/courses/au2011/*.course
"""

GENERATE_EPILOG = """examples:
  simlink course generate --planes 16 --field 1000 --seed 3 -o my.course
  simlink course generate --planes 32 --field 500 --seed 7 --waypoints 20 -o dense.course
"""

CHECK_EPILOG = """examples:
  simlink course check my.course
  simlink course check ../shared/courses/au2011/*.course missions/matrix/*.course
"""


def _param_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param", action="append", metavar="NAME=VALUE", default=[],
                   help="override an APF constant by its paper name, e.g. --param alpha=6 (repeatable)")


def _ensemble_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jitter", type=float, default=None, metavar="SIGMA",
                   help="fly an ensemble instead: --copies perturbed copies of every course, each aircraft's start "
                        "moved by a normal offset of SIGMA metres east and north (seeded: the same copies everywhere); "
                        "reported per cell as the mean and the least and most over the copies")
    p.add_argument("--copies", type=int, default=4, metavar="K", help="--jitter: copies of every course (default 4)")
    p.add_argument("--jitter-seed", type=int, default=0, metavar="N", help="--jitter: the copies' seed (default 0)")
    p.add_argument("--interventions", action="store_true",
                   help="also count needless interventions: at every take, the pair flown on a minute unaided; "
                        "a take is needless if they would have kept 24 m apart (several times slower)")


INTERVENTIONS_HEADER = "interventions: takes / needless (simlink.world.sim), mean [least-most] over the copies"


def _jitter(args) -> tuple[float, int, int] | None:
    if args.jitter is None:
        return None
    if not args.jitter > 0 or args.copies < 1:
        raise ValueError("--jitter must be a positive number of metres and --copies at least 1")
    return (args.jitter, args.copies, args.jitter_seed)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="simlink", description="The simulated world for the APF ground station.",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("score", help="fly course files in the 1 Hz simulator and score them",
                       description="Fly each course for 600 s at 1 Hz under an avoidance mode; one result per course.",
                       epilog=SCORE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("courses", nargs="+", type=Path, metavar="COURSE")
    s.add_argument("--avoidance", choices=policy.MODES, default="paper")
    s.add_argument("--duration", type=int, default=sim.DURATION_S, help="seconds (default 600)")
    s.add_argument("--ghost", action="store_true", help="ignore collisions (the ghost upper bound)")
    s.add_argument("--json", action="store_true", help="one JSON object per line")
    _ensemble_args(s)
    _param_args(s)

    e = sub.add_parser("experiment", help="every course in a folder under every avoidance mode",
                       description="Run every course under every mode; print the per-cell table beside the "
                                   "original team's published numbers; write JSON, CSV and the paper's figures 16-19.",
                       epilog=EXPERIMENT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("--courses", type=Path, default=None, help="folder of *.course files (default: missions/)")
    e.add_argument("--out", type=Path, default=Path("results/experiment"), help="output folder")
    e.add_argument("--modes", default=",".join(policy.MODES), help=f"comma-separated (default {','.join(policy.MODES)})")
    e.add_argument("--ghost-bound", action="store_true", help="also fly with collisions ignored (upper bound)")
    e.add_argument("--mavlink", action="store_true",
                   help="instead: the full loop over UDP loopback (simlink fleet with impaired links under "
                        "groundstation run), latency x loss x compensation; default courses: the three 16-plane "
                        "1000 m and three 8-plane 500 m courses of missions/matrix")
    e.add_argument("--avoidance", choices=policy.MODES, default=None,
                   help="--mavlink: the service's avoidance mode (default tuned; in-process runs take --modes)")
    e.add_argument("--launch", choices=("when-active", "now"), default="when-active",
                   help="--mavlink: when-active (default): the fleet's aircraft wait on the ground until each "
                        "has heard the service active and the service has read its mission up to its first "
                        "waypoint, then all fly the course, scored from then; now: they fly from the fleet's "
                        "start, before the service can have heard them")
    e.add_argument("--compensation", choices=("both", "on", "off"), default="both",
                   help="--mavlink: the service's link compensation in each cell: both (default), on, off")
    e.add_argument("--link-seed", type=int, default=1, metavar="N",
                   help="--mavlink: seed of the links' losses and delays and the aircraft's boot clocks (default 1): "
                        "another seed is another draw of the same cell")
    e.add_argument("--tick-hz", type=float, default=None, metavar="HZ",
                   help="--mavlink: the service's decisions per second (groundstation run --tick-hz; default 1)")
    e.add_argument("--latencies", default="0,250,500,1000", help="--mavlink: one-way ms (default 0,250,500,1000)")
    e.add_argument("--losses", default="0,0.1,0.3", help="--mavlink: packet loss (default 0,0.1,0.3)")
    e.add_argument("--speed", type=float, default=10.0, help="--mavlink: simulated seconds per real second (default 10)")
    e.add_argument("--duration", type=float, default=600.0, help="--mavlink: simulated seconds per run (default 600)")
    e.add_argument("--jobs", type=int, default=None,
                   help="without --dask: runs side by side on this machine (default 2: in-process, processes; "
                        "--mavlink, runs of two processes each)")
    e.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run every run as a task on a Dask cluster: a scheduler's address (tcp://HOST:8786), "
                        "or local / local:N for a LocalCluster of N single-threaded worker processes on this "
                        "machine (N: its cores); every worker must run this package from the same source")
    e.add_argument("--sweep", action="append", metavar="NAME=V1,V2,...", default=[],
                   help="run the matrix once per value of an APF constant (a --param NAME), repeatable: the "
                        "cross product; one results folder and table per point under --out")
    e.add_argument("--no-plots", action="store_true")
    e.add_argument("--no-progress", action="store_true")
    _ensemble_args(e)
    _param_args(e)

    c = sub.add_parser("course", help="course files", epilog=COURSE_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    csub = c.add_subparsers(dest="course_command", metavar="ACTION")
    g = csub.add_parser("generate", help="a random course with the original generator's settings",
                        epilog=GENERATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    g.add_argument("--planes", type=int, required=True, choices=[4, 8, 16, 32])
    g.add_argument("--field", type=int, required=True, choices=[500, 1000], help="field side, metres")
    g.add_argument("--seed", type=int, required=True)
    g.add_argument("--waypoints", type=int, default=50)
    g.add_argument("-o", "--output", type=Path, required=True)
    chk = csub.add_parser("check", help="read course files and report what they hold, or the first error",
                          epilog=CHECK_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    chk.add_argument("courses", nargs="+", type=Path)

    f = sub.add_parser("fleet", help="fly a course as fake ArduPlane autopilots on MAVLink",
                       description="Every aircraft of a course as its own MAVLink endpoint (own UDP socket).",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    try:
        from simlink import fleet_cli
    except ImportError:  # pragma: no cover - while the fleet is being built
        fleet_cli = None
    if fleet_cli is not None:
        fleet_cli.add_arguments(f)
        f.epilog = fleet_cli.EPILOG
    f.set_defaults(fleet_cli=fleet_cli)
    return ap


def cmd_score(args) -> int:
    params = PAPER.with_overrides(args.param)
    jitter = _jitter(args)
    if jitter is not None:
        return _score_ensemble(args, params, jitter)
    from groundstation.shell import course
    courses = [course.load(p) for p in args.courses]     # all read and checked before flying
    for c, path in zip(courses, args.courses):
        r = sim.score(c, args.avoidance, params, duration=args.duration, ghost=args.ghost, interventions=args.interventions)
        out = r.summary()
        out["course"] = path.name
        if args.json:
            print(json.dumps(out), flush=True)
        else:
            print(f"{path.name}: {r.planes} planes, {args.avoidance}: waypoints {r.waypoints}, conflicts {r.conflicts}, "
                  f"collisions {r.collisions}, dead {r.dead}, path ratio {r.path_ratio:.4f}", flush=True)
    return 0


def _score_ensemble(args, params, jitter) -> int:
    """simlink score --jitter: every copy of every course flown (two processes), then the
    ensemble's table."""
    from simlink.experiments import ensemble
    if args.duration != sim.DURATION_S or args.ghost:
        raise ValueError("--jitter scores the full 600 s with collisions counted (no --duration, no --ghost)")
    rows = experiment.run_matrix(args.courses, [args.avoidance], params, progress=not args.json, jitter=jitter,
                                 interventions=args.interventions)
    for r in rows:
        if args.json:
            print(json.dumps(r.__dict__), flush=True)
    sigma, k, seed = jitter
    to = sys.stderr if args.json else sys.stdout          # --json: stdout holds the rows only
    print(f"{len(args.courses)} courses x {k} copies (starts jittered by {sigma:g} m, seed {seed}), {args.avoidance}: "
          "waypoints / conflicts / collisions per cell, mean [least-most] over the copies", file=to)
    scores, took = ensemble.tables(rows, args.interventions)
    print(scores, file=to)
    print(INTERVENTIONS_HEADER, file=to)
    print(took, file=to)
    return 0


def _where(args):
    """Where the runs go: a Dask cluster's pool (--dask), else None (this machine, as before)."""
    from contextlib import nullcontext
    if args.dask is None:
        return nullcontext(None)
    if args.jobs is not None:
        raise ValueError("--jobs is for runs on this machine; on Dask each worker's MAVLINK resource "
                         "(dask worker --resources MAVLINK=K) says how many MAVLink runs it takes at once")
    from simlink.experiments import cluster
    return cluster.connect(args.dask)


def _points(args) -> list[list[str]]:
    """The sweep's points as NAME=VALUE lists (one empty point without --sweep)."""
    from simlink.experiments.runs import parse_sweeps, sweep_points
    base = PAPER.with_overrides(args.param)        # a bad --param fails here, before anything flies
    return sweep_points(parse_sweeps(args.sweep, base))


def _point_header(point: list[str]) -> str:
    return f"\n== {', '.join(point)} ==" if point else ""


def cmd_mavlink_experiment(args) -> int:
    from simlink.experiments import link_experiment
    from simlink.experiments.runs import point_folder
    if args.courses:
        paths = experiment.course_files(args.courses)
    else:
        root = experiment.default_courses()
        paths = sorted(root.glob("apf_16_1000m_*.course")) + sorted(root.glob("apf_8_500m_*.course"))
    from groundstation.shell import course as course_mod
    courses = []
    for p in paths:
        c = course_mod.load(p)
        courses.append((p, len(c), experiment.field_size(c)))
    lat = [int(v) for v in args.latencies.split(",")]
    loss = [float(v) for v in args.losses.split(",")]
    points = _points(args)
    # --param and the sweep's values reach the service: the APF runs there, not here
    rate = [] if args.tick_hz is None else ["--tick-hz", f"{args.tick_hz:g}"]
    service = [(point_folder(args.out, pt), rate + [a for kv in args.param + pt for a in ("--param", kv)])
               for pt in points]
    with _where(args) as where:
        results = link_experiment.sweep(courses, lat, loss, service, args.speed, args.duration,
                                        progress=not args.no_progress, jobs_at_once=args.jobs or 2, where=where,
                                        avoidance=args.avoidance or "tuned", launch=args.launch, seed=args.link_seed,
                                        compensation={"both": (True, False), "on": (True,), "off": (False,)}[args.compensation])
    for pt, (folder, _), rows in zip(points, service, results):
        text = link_experiment.table(rows)
        if pt:
            print(_point_header(pt))
        print(text)
        (folder / "link_table.md").write_text(text)
        if not args.no_plots:
            link_experiment.plot(rows, folder / "link_collisions.png")
        print(f"wrote {folder}/link_results.csv, link_table.md, runs.jsonl" + ("" if args.no_plots else ", link_collisions.png"))
    return 0


def cmd_experiment(args) -> int:
    if args.mavlink:
        return cmd_mavlink_experiment(args)
    if args.tick_hz is not None:
        raise ValueError("--tick-hz is for --mavlink runs (the in-process world decides once a simulated second)")
    if args.avoidance is not None:
        raise ValueError("--avoidance is for --mavlink runs (one service, one mode); in-process runs take "
                         f"--modes {args.avoidance}")
    from simlink.experiments.runs import point_folder
    points = _points(args)
    folder = args.courses or experiment.default_courses()
    paths = experiment.course_files(folder)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:
        if m not in policy.MODES:
            raise ValueError(f"--modes: unknown mode {m!r}; choose from {', '.join(policy.MODES)}")
    sweep = [(point_folder(args.out, pt), PAPER.with_overrides(args.param + pt)) for pt in points]
    jitter = _jitter(args)
    with _where(args) as where:
        results = experiment.run_sweep(paths, modes, sweep, progress=not args.no_progress, ghost_bound=args.ghost_bound,
                                       workers=args.jobs, where=where, jitter=jitter, interventions=args.interventions)
    for pt, (out, _), rows in zip(points, sweep, results):
        compare = jitter is None and all(r.course.startswith("final_") for r in rows)
        if pt:
            print(_point_header(pt))
        written = []
        if jitter is None:
            print(f"{len(paths)} courses from {folder}: waypoints / conflicts / collisions, summed per cell"
                  + (f" ({', '.join(pt)})" if pt else ""))
            print(experiment.table(rows, with_published=compare))
        else:
            from simlink.experiments import ensemble
            text, took = ensemble.tables(rows, args.interventions)
            print(f"{len(paths)} courses from {folder} x {jitter[1]} copies (starts jittered by {jitter[0]:g} m, seed "
                  f"{jitter[2]}): waypoints / conflicts / collisions per cell, mean [least-most] over the copies"
                  + (f" ({', '.join(pt)})" if pt else ""))
            print(text)
            print(INTERVENTIONS_HEADER)
            print(took)
            out.mkdir(parents=True, exist_ok=True)
            (out / "ensemble.md").write_text(text + "\n\ninterventions: takes / needless\n\n" + took + "\n")
            written.append(out / "ensemble.md")
        written += experiment.write_results(rows, out)
        if not args.no_plots:
            written += experiment.plot(rows, out)
        print("wrote " + ", ".join(str(p) for p in written))
    return 0


def cmd_course(args) -> int:
    from groundstation.shell import course
    if args.course_command == "generate":
        c = course.generate(args.planes, args.field, args.seed, waypoints=args.waypoints,
                            name=args.output.stem)
        settings = {"Number of planes": args.planes, "Field size": f"{args.field} meters by {args.field} meters",
                    "Waypoints per plane": args.waypoints, "North-west corner": f"{course.NW_CORNER}",
                    "Altitude range": "400 - 400", "Seed": args.seed}
        course.save(c, args.output, settings)
        print(f"wrote {args.output}: {args.planes} planes, {args.waypoints} waypoints each, {args.field} m field, "
              f"seed {args.seed}")
        return 0
    if args.course_command == "check":
        for p in args.courses:
            c = course.load(p)
            n = sum(r.n_waypoints for r in c.routes.values())
            print(f"{p}: {len(c)} planes, {n} waypoints")
        return 0
    print("usage: simlink course {generate,check} ...", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.command:
        ap.print_help()
        return 2
    try:
        if args.command == "score":
            return cmd_score(args)
        if args.command == "experiment":
            return cmd_experiment(args)
        if args.command == "course":
            return cmd_course(args)
        if args.command == "fleet":
            if args.fleet_cli is None:
                print("simlink fleet: not available in this build", file=sys.stderr)
                return 2
            return args.fleet_cli.run(args)
    except (CourseError, ValueError, FileNotFoundError, RunsFailed) as exc:
        print(f"simlink {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
