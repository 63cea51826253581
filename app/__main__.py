"""Command line: `python -m app serve | solve | bench | urdf | foxglove-layout | replay | docs`
(installed: `dpso-teleop`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.errors import DpsoError
from app.robot import Robot, paper_robot


class CliError(Exception):
    """A bad argument: printed as one line on stderr, exit status 2."""


def load_robot(path: str | None) -> Robot:
    return paper_robot() if path is None else Robot.load(path)


def _floats(n: int, name: str):
    return {"nargs": n, "type": float, "metavar": name}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dpso-teleop", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    # Flags left out fall through to DPSO_ variables, then the --config file, then the defaults
    # (app/config.py; docs/settings.md).
    serve = sub.add_parser("serve", help="run the teleoperation station (REST, websocket, viser)")
    serve.add_argument("--config", metavar="FILE", help="TOML settings file")
    serve.add_argument("--host", help="default 127.0.0.1")
    serve.add_argument("--port", type=int, help="default 8000")
    serve.add_argument("--robot", help="robot JSON file (default: the paper's arm)")
    serve.add_argument("--operator-token", help="operator token (default: $DPSO_OPERATOR_TOKEN "
                                                "or a generated one, printed at start)")
    serve.add_argument("--workers", type=int, help="solver threads (default 2)")
    serve.add_argument("--state-dir",
                       help="where the safety state (e-stop, joints, mode) survives restarts and "
                            "operator sessions are recorded (default: ./dpso-state)")
    serve.add_argument("--observer-token", help="require this token from observers (default: "
                                                "$DPSO_OBSERVER_TOKEN, or none)")
    serve.add_argument("--allowed-origin", action="append", dest="allowed_origins",
                       metavar="ORIGIN", help="a browser origin allowed besides the station's "
                                              "own, e.g. https://control-room.example (repeatable)")
    serve.add_argument("--max-clients", type=int,
                       help="teleop websocket connections at most (default 256)")
    serve.add_argument("--cell", metavar="FILE|NAME",
                       help="the arm's cell: a cell file (JSON or TOML) or a shipped cell's name "
                            "(vessel); obstacles the arm keeps clear of (default: none)")
    serve.add_argument("--api-only", action="store_true", default=None,
                       help="REST IK only: no teleop session, no viser; stateless, for replicas")
    serve.add_argument("--no-access-log", dest="access_log", action="store_false", default=None,
                       help="no line on stdout per HTTP request (a proxy in front logs them)")

    urdf = sub.add_parser("urdf", help="print the arm's URDF (generated from its DH model)")
    urdf.add_argument("--robot", help="robot JSON file (default: the paper's arm)")
    urdf.add_argument("--out", help="write it to this file instead of stdout")

    fox = sub.add_parser("foxglove-layout", help="print a Foxglove layout for the recordings "
                                                 "(3D arm, target and cell; error, velocity "
                                                 "and status plots; raw states)")
    fox.add_argument("--robot", help="robot JSON file (default: the paper's arm)")
    fox.add_argument("--cell", metavar="FILE|NAME", help="the station's cell (a cell file or a "
                                                         "shipped cell's name): draw /cell")
    fox.add_argument("--out", help="write it to this file instead of stdout")

    replay = sub.add_parser("replay", help="play a recorded operator session in a 3D scene")
    replay.add_argument("file", help="an MCAP recording (GET /recordings/{id})")
    replay.add_argument("--host", default="127.0.0.1")
    replay.add_argument("--port", type=int, default=8080, help="viser's port (default 8080)")
    replay.add_argument("--robot", help="robot JSON file (default: the one in the recording)")

    solve = sub.add_parser("solve", help="solve one target, or a JSON-lines batch")
    solve.add_argument("--position", **_floats(3, "X"))
    orient = solve.add_mutually_exclusive_group()
    orient.add_argument("--rpy", **_floats(3, "A"))
    orient.add_argument("--quaternion", **_floats(4, "Q"))
    solve.add_argument("--method", default="dpso")
    solve.add_argument("--priority", choices=("pose", "position"),
                       help="pose (default): both errors alike; position: the position within "
                            "tolerance whenever reachable, then the orientation as close as the "
                            "arm allows there (exit status 0 when the position is reached)")
    solve.add_argument("--seed-joints", nargs="+", type=float, metavar="Q",
                       help="warm start: one value per joint of the robot")
    solve.add_argument("--random-seed", type=int)
    solve.add_argument("--tolerance", **_floats(2, "TOL"), help="position (m) orientation (rad)")
    solve.add_argument("--time-budget", type=float)
    solve.add_argument("--batch", help="JSON lines file of targets ('-' for stdin), solved over "
                                        "all cores; one JSON result per line, in order")
    solve.add_argument("--workers", type=int, help="threads for --batch (default: every core)")
    solve.add_argument("--json", action="store_true", help="print the result as JSON")
    solve.add_argument("--robot", help="robot JSON file (default: the paper's arm)")

    docs = sub.add_parser("docs", help="regenerate the reference pages generated from the code "
                                       "(docs/settings.md, docs/protocol.md)")
    docs.add_argument("--check", action="store_true",
                      help="change nothing; exit 1 naming each page that is out of date")
    docs.add_argument("--dir", help="the docs directory (default: the repository's docs/)")

    bench = sub.add_parser("bench", help="benchmarks: paper tables, TRAC-IK protocol, teleop")
    bench.add_argument("suite", nargs="?", default="ik",
                       choices=("ik", "teleop", "load", "faults", "soak", "observers", "motion",
                                "cell", "scale", "recording", "rest"))
    bench.add_argument("--quick", action="store_true", help="small run, under a minute")
    bench.add_argument("--out", default="bench-out", help="directory for the report and plots")
    bench.add_argument("--targets", type=int, help="random targets for the TRAC-IK protocol")
    bench.add_argument("--robot", help="robot JSON file (default: the paper's arm)")
    bench.add_argument("--minutes", type=float, default=10.0,
                       help="soak: how long to run (default 10; fractions for short runs)")
    bench.add_argument("--replicas", type=int, default=2,
                       help="scale: api-only replicas behind nginx (default 2)")
    bench.add_argument("--paths", type=int,
                       help="cell: random stick paths per mode (default 10000, --quick 16)")
    bench.add_argument("--replay", metavar="SEED:PATHS:MODE:INDEX",
                       help="cell: run one stick path again, step by step (a violation's key)")
    bench.add_argument("--jobs", type=int, default=1,
                       help="cell: processes sharing the stick paths (default 1)")
    bench.add_argument("--runs", type=int, default=5,
                       help="observers: how many times to run the swarm (default 5)")
    return parser


def _request_from_args(args: argparse.Namespace) -> dict:
    if args.position is None:
        raise CliError("--position X Y Z is required (or --batch FILE)")
    req: dict = {"position": args.position, "method": args.method}
    for key in ("rpy", "quaternion", "seed_joints", "random_seed", "time_budget", "priority"):
        if getattr(args, key) is not None:
            req[key] = getattr(args, key)
    if args.tolerance is not None:
        req["tolerance"] = {"position": args.tolerance[0], "orientation": args.tolerance[1]}
    return req


def _parse(robot: Robot, request: object) -> tuple:
    """Validate one request as REST does: (target, method, options); raises ValueError naming
    the problem (including seed_joints of the wrong length for this robot)."""
    from pydantic import ValidationError

    from app.server.rest import options_of
    from app.wire.rest import SolveRequest, describe_validation_error

    try:
        req = SolveRequest.model_validate(request)
    except ValidationError as exc:
        raise ValueError(describe_validation_error(exc)) from exc
    opts = options_of(req)
    if opts.seed_joints is not None:
        robot.check_joints(opts.seed_joints, "seed_joints")
    return req.target(), req.method, opts


def _solve_one(robot: Robot, request: object) -> dict:
    from app import ik

    return ik.solve(robot, *_parse(robot, request)).as_dict()


def run_solve(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    if args.batch is not None:
        stream = sys.stdin if args.batch == "-" else _open(args.batch)
        with stream:
            for row in _solve_batch(robot, stream.readlines(), args.workers):
                print(json.dumps(row))
        return 0
    try:
        result = _solve_one(robot, _request_from_args(args))
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    position = result["priority"] == "position"
    if args.json:
        print(json.dumps(result))
    else:
        status = "reached" if result["reached"] else (
            "position reached, orientation as close as the arm allows"
            if position and result["position_reached"] else "NOT reached")
        print(f"{status} by {result['method']} in {result['solve_time_ms']:.3f} ms: "
              f"joints {[round(v, 6) for v in result['joints']]}, position error "
              f"{result['position_error']:.3g} m, orientation error "
              f"{result['orientation_error']:.3g} rad")
    return 0 if result["position_reached" if position else "reached"] else 1


def _solve_batch(robot: Robot, lines: list[str], workers: int | None) -> list[dict]:
    """One output row per non-empty line, in order: the result, or an error naming the line.
    The valid lines are solved together by ik.solve_many, spread over the cores."""
    from app import ik

    rows: list[dict] = []
    jobs: list[tuple[int, tuple]] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            jobs.append((len(rows), _parse(robot, json.loads(line))))
            rows.append({})
        except json.JSONDecodeError as exc:
            rows.append({"error": f"line {number}: not JSON ({exc.msg})"})
        except ValueError as exc:
            rows.append({"error": f"line {number}: {exc}"})
    if jobs:
        targets, methods, opts = zip(*(job for _, job in jobs), strict=True)
        results = ik.solve_many(robot, targets, methods, opts, workers=workers)
        for (index, _), result in zip(jobs, results, strict=True):
            rows[index] = result.as_dict()
    return rows


def _open(path: str):
    try:
        return Path(path).open()
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror}") from exc


def run_serve(args: argparse.Namespace) -> int:
    from app.config import Settings
    from app.server.run import serve

    flags = {key: getattr(args, key) for key in (
        "host", "port", "robot", "operator_token", "workers", "state_dir", "observer_token",
        "allowed_origins", "max_clients", "api_only", "access_log", "cell")}
    settings = Settings.load(args.config, **flags)
    return serve(settings, load_robot(None if settings.robot is None else str(settings.robot)))


def _emit(text: str, out: str | None) -> int:
    """Print `text`, or write it to the file `out`."""
    if out is None:
        print(text)
    else:
        Path(out).write_text(text + "\n")
    return 0


def run_urdf(args: argparse.Namespace) -> int:
    from app.urdf import robot_urdf

    return _emit(robot_urdf(load_robot(args.robot)), args.out)


def run_foxglove_layout(args: argparse.Namespace) -> int:
    from app.cell import load_cell
    from app.foxglove_layout import layout

    cell = None if args.cell is None else load_cell(args.cell)
    return _emit(json.dumps(layout(load_robot(args.robot), cell), indent=2), args.out)


def run_docs(args: argparse.Namespace) -> int:
    from app import reference_docs

    docs = reference_docs.DOCS_DIR if args.dir is None else Path(args.dir)
    if args.check:
        stale = reference_docs.stale(docs)
        for path in stale:
            print(f"{path} is out of date: run `{reference_docs.COMMAND}`", file=sys.stderr)
        return 1 if stale else 0
    for path in reference_docs.write(docs):
        print(f"wrote {path}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    from app.recording import replay

    if not Path(args.file).is_file():
        raise CliError(f"no recording {args.file}")
    return replay(args.file, args.host, args.port, None if args.robot is None else
                  load_robot(args.robot))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "urdf":
            return run_urdf(args)
        if args.command == "foxglove-layout":
            return run_foxglove_layout(args)
        if args.command == "replay":
            return run_replay(args)
        if args.command == "docs":
            return run_docs(args)
        if args.command == "solve":
            return run_solve(args)
        if args.command == "bench" and args.suite == "faults":
            from app.bench.faults import run_fault_bench

            return run_fault_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "soak":
            from app.bench.soak import run_soak_bench

            if not args.minutes > 0:
                raise CliError("--minutes must be positive")
            return run_soak_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "motion":
            from app.bench.motion import run_motion_bench

            return run_motion_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "cell":
            from app.bench.cell import run_cell_bench

            return run_cell_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "scale":
            from app.bench.scale import run_scale_bench

            return run_scale_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "recording":
            from app.bench.recording import run_recording_bench

            return run_recording_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "rest":
            from app.bench.rest import run_rest_bench

            return run_rest_bench(args, load_robot(args.robot))
        if args.command == "bench" and args.suite == "observers":
            from app.bench.observers import run_observer_bench

            return run_observer_bench(args)
        if args.command == "bench":
            from app.bench.ik import run_bench

            return run_bench(args, load_robot(args.robot))
        return run_serve(args)
    except (CliError, DpsoError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
