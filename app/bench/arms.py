"""Other arms: roboticstoolbox's standard DH models, exported to the project's JSON and loaded
back as a new user would, solved by every method beside rtb's ik_LM on the same targets."""

from __future__ import annotations

import json
from pathlib import Path

from app import ik
from app.bench.baselines import available_baselines, rtb_model_dicts
from app.bench.common import LOOSE, TIGHT, Run, random_targets, run_baseline, run_method, table
from app.robot import Robot

# The swarm-only methods miss at a tight tolerance and then spend their whole budget: they run
# at the paper's tolerance only.
SWARM_ONLY = ("dpso-paper", "pso")


def other_arms(n: int, out: Path) -> tuple[str, dict]:
    """Every method and every installed baseline on each model; '' when rtb is missing."""
    try:
        models = rtb_model_dicts()
    except ImportError:
        return "(roboticstoolbox not installed: `pip install -e .[bench]` for this section)", {}
    folder = out / "arms"
    folder.mkdir(parents=True, exist_ok=True)
    rows, figures = [], {}
    for name, data in models.items():
        path = folder / f"{name}.json"
        path.write_text(json.dumps(data, indent=1))
        robot = Robot.load(path)
        targets, starts = random_targets(robot, n)
        for tol_name, tol in (("5 mm / 0.008 rad", LOOSE), ("1e-6 m / 1e-6 rad", TIGHT)):
            baselines = [run_baseline(robot, b, targets, starts, tol)
                         for b in available_baselines(robot, *tol)]
            rtb = next((b for b in baselines if "ik_LM" in b.label), None)
            methods = [m for m in sorted(ik.METHODS) if tol == LOOSE or m not in SWARM_ONLY]
            runs: list[Run] = [run_method(robot, m, targets, starts, tol) for m in methods]
            for run in runs + baselines:
                rows.append([f"{name} ({robot.dof} joints)", tol_name, *run.row(rtb)[:5],
                             run.row(rtb)[-1]])
                figures[f"{name}/{run.label}@{tol_name}"] = run.figures()
    header = ["arm", "tolerance", "method", "success %", "median ms", "p95 ms", "p99 ms",
              "time / rtb ik_LM"]
    note = (f"{n} random reachable targets per arm, random starts; the models' JSON files are in "
            f"`{folder}`. `{'`, `'.join(SWARM_ONLY)}` run at the paper's tolerance only.\n\n")
    return note + table(header, rows), figures
