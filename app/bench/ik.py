"""`python -m app bench`: the paper's tables, the TRAC-IK protocol and the speed targets.

Every error in the report is recomputed from FK of the returned joints (never the solver's own
figure), times include failures, and each figure is a median (or a percentile) over many runs,
because this machine is shared and noisy: compare ratios measured in the same run. Everything
runs on one core in this process, except the batch throughput figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app import dh_kernels, ik
from app.bench.arms import other_arms
from app.bench.common import (
    LOOSE,
    RUN_HEADER,
    TIGHT,
    TOLERANCES,
    Run,
    options,
    random_targets,
    run_baseline,
    run_method,
    table,
    within,
)
from app.bench.paper import convergence_plot, paper_comparisons, table5, verdict
from app.bench.priority import position_priority
from app.bench.warm import warm_start
from app.ik import dpso, dpso_solve_kernel
from app.ik.base import Problem, SolveOptions
from app.ik.dpso import DEFAULT_SETTINGS, DpsoSettings, solve_dpso
from app.ik.lm import ROTATION_VECTOR, damped_least_squares
from app.pose import Target
from app.robot import Robot

KERNEL_SAMPLES = 2000


def protocol(robot: Robot, targets: list[Target], starts: np.ndarray) -> tuple[str, dict]:
    """The TRAC-IK protocol for every method and every installed baseline."""
    from app.bench.baselines import available_baselines

    rows, figures = [], {}
    for tol_name, tol in TOLERANCES.items():
        baselines = [run_baseline(robot, b, targets, starts, tol)
                     for b in available_baselines(robot, *tol)]
        rtb = next((b for b in baselines if "ik_LM" in b.label), None)
        tracik = next((b for b in baselines if "trac" in b.label), None)
        for run in [run_method(robot, m, targets, starts, tol) for m in sorted(ik.METHODS)] + baselines:
            rows.append([tol_name, *run.row(rtb, tracik)])
            figures[f"{run.label}@{tol_name}"] = run.figures()
    header = ["tolerance", *RUN_HEADER, "time / rtb ik_LM", "time / TRAC-IK"]
    return table(header, rows), figures


def arithmetic_floor(robot: Robot, targets: list[Target]) -> tuple[str, dict]:
    """How far dpso at 1e-6 is from the arithmetic it does: each solve's FK evaluations and LM
    steps priced at the compiled kernels' own cost per unit, measured here in the same run;
    for the whole `ik.solve` call and for its compiled solve alone (the same solves, timed
    inside the plain kernel: `dpso_plain_solve_many`'s own clock per target)."""
    fk_us, lm_us = _kernel_costs(robot, targets[0])
    opts = [options(TIGHT, i) for i in range(len(targets))]
    spent, floor = [], []
    for target, o in zip(targets, opts, strict=True):
        res = ik.solve(robot, target, "dpso", o)
        steps = res.iterations.get("polish", 0) + res.iterations.get("local", 0)
        spent.append(res.solve_time_ms * 1000.0)
        floor.append((res.evaluations - steps) * fk_us + steps * lm_us)
    args = dpso.plain_arguments(robot, targets, opts)
    dpso_solve_kernel.dpso_plain_solve_many(*args)
    compiled = 1e6 * args[-2][:, robot.dof + dpso_solve_kernel.SECONDS]
    f = {"fk_us": fk_us, "lm_step_us": lm_us, "median_floor_us": float(np.median(floor)),
         "median_solve_us": float(np.median(spent)),
         "median_ratio_to_floor": float(np.median(np.array(spent) / np.array(floor))),
         "median_compiled_us": float(np.median(compiled)),
         "median_compiled_ratio_to_floor": float(np.median(compiled / np.array(floor)))}
    text = (f"Compiled costs here: {fk_us:.3f} us per FK evaluation, {lm_us:.3f} us per LM step. "
            f"dpso at 1e-6: median solve {f['median_solve_us']:.1f} us against a median "
            f"{f['median_floor_us']:.1f} us of that arithmetic (its evaluations and steps at those "
            f"prices): {f['median_ratio_to_floor']:.2f}x the floor. The compiled solve alone "
            f"(the same solves, timed inside the kernel) takes {f['median_compiled_us']:.1f} us, "
            f"{f['median_compiled_ratio_to_floor']:.2f}x: the rest is the Python call around it "
            "(its arguments, numba's dispatch, the result).")
    return text, f


def _kernel_costs(robot: Robot, target: Target) -> tuple[float, float]:
    """Median us per FK evaluation (48-particle batches, position error only, as PSO-1 ranks)
    and per LM step (20-step runs), each batch and run from configurations of its own: a solve
    never evaluates one twice, and the same 48 evaluated again and again cost a quarter less
    (measured in a compiled loop: 0.141 against 0.186 us an FK; the branch predictor learns
    the trigonometry's paths for them)."""
    rng = np.random.default_rng(11)
    batches = KERNEL_SAMPLES // 48 + 5
    swarms = robot.random_joints(rng, 48 * batches).reshape(batches, 48, robot.dof)
    pos, ori = np.empty(48), np.empty(48)
    goal, model = target.goal, robot.model
    fk, lm = [], []
    for X, q in zip(swarms, robot.random_joints(rng, batches), strict=True):
        t0 = time.perf_counter()
        dh_kernels.evaluate(X, model, goal, False, pos, ori)
        fk.append((time.perf_counter() - t0) / 48)
        t0 = time.perf_counter()
        damped_least_squares(q, model, goal, True, 0.0, 0.0, 20, 0.1, 1.0, ROTATION_VECTOR, -1,
                             math.inf)
        lm.append((time.perf_counter() - t0) / 20)
    return 1e6 * float(np.median(fk)), 1e6 * float(np.median(lm))


def batch_throughput(robot: Robot, targets: list[Target]) -> tuple[str, dict]:
    """ik.solve_many on one thread and on every core, and a plain loop of ik.solve (medians of
    3 runs, alternated), with the CPU time the process got per wall second (os.times): on a
    shared machine it says how many cores were really free for the threads; each solve's own
    time (solve_time_ms, median) on one thread and on every core; and the same solves with no
    Python between them (the plain kernel, one call per thread for its share of the targets):
    the speed-up the hardware itself gives compiled code on every core, the ceiling for
    solve_many's (on a shared host the cores slow each other)."""
    opts = [options(TIGHT, i) for i in range(len(targets))]
    cores = os.cpu_count() or 1
    runs: dict[str, list[tuple[float, float]]] = {"loop": [], "one": [], "all": []}
    latency: dict[str, list[float]] = {"loop": [], "one": [], "all": []}
    compiled: dict[str, list[float]] = {"one": [], "all": []}
    for _ in range(3):
        for name, solve in (("loop", lambda: [ik.solve(robot, t, "dpso", o)
                                              for t, o in zip(targets, opts, strict=True)]),
                            ("one", lambda: ik.solve_many(robot, targets, "dpso", opts, workers=1)),
                            ("all", lambda: ik.solve_many(robot, targets, "dpso", opts,
                                                          workers=cores))):
            c0, t0 = os.times(), time.perf_counter()
            results = solve()
            wall, c1 = time.perf_counter() - t0, os.times()
            runs[name].append((wall, (c1.user - c0.user + c1.system - c0.system) / wall))
            latency[name] += [r.solve_time_ms for r in results]
        for name, threads in (("one", 1), ("all", cores)):
            compiled[name].append(_compiled_wall(robot, targets, opts, threads))
    n = len(targets)
    f = {f"{name}_targets_per_s": n / float(np.median([w for w, _ in v])) for name, v in runs.items()}
    f.update({f"{name}_cpu_per_wall": float(np.median([c for _, c in v]))
              for name, v in runs.items()})
    f["threads"] = cores
    f["speedup_over_one_thread"] = f["all_targets_per_s"] / f["one_targets_per_s"]
    f.update({f"{name}_median_solve_ms": float(np.median(v)) for name, v in latency.items()})
    f["latency_over_one_thread"] = f["all_median_solve_ms"] / f["one_median_solve_ms"]
    f["compiled_speedup"] = float(np.median(compiled["one"]) / np.median(compiled["all"]))
    f["share_of_compiled_speedup"] = f["speedup_over_one_thread"] / f["compiled_speedup"]
    text = (f"{n} targets at 1e-6: plain loop of `ik.solve` {f['loop_targets_per_s']:.0f} "
            f"targets/s, `ik.solve_many` on one thread {f['one_targets_per_s']:.0f}, on {cores} "
            f"threads {f['all_targets_per_s']:.0f} ({f['speedup_over_one_thread']:.2f}x one "
            f"thread), using {f['all_cpu_per_wall']:.2f} cores' worth of CPU per wall second "
            f"against {f['one_cpu_per_wall']:.2f} on one thread ({cores} would mean every core was "
            "free for it; the machine is shared); each solve's own time, median: "
            f"{1000 * f['one_median_solve_ms']:.1f} us on one thread, "
            f"{1000 * f['all_median_solve_ms']:.1f} us on {cores} "
            f"({f['latency_over_one_thread']:.2f}x). The same solves with no Python between "
            f"them run {f['compiled_speedup']:.2f}x faster on {cores} threads than on one: "
            f"what this host's cores give compiled code now; solve_many gets "
            f"{f['share_of_compiled_speedup']:.0%} of it")
    return text, f


def _compiled_wall(robot: Robot, targets: list[Target], opts: list[SolveOptions],
                   threads: int) -> float:
    """Wall seconds of the plain kernel solving the targets on `threads` threads, each in one
    call for its contiguous share (the arguments built before the clock starts)."""
    size = -(-len(targets) // threads)
    shares = [dpso.plain_arguments(robot, targets[i:i + size], opts[i:i + size])
              for i in range(0, len(targets), size)]
    workers = [threading.Thread(target=dpso_solve_kernel.dpso_plain_solve_many, args=args)
               for args in shares[1:]]
    start = time.perf_counter()
    for worker in workers:
        worker.start()
    dpso_solve_kernel.dpso_plain_solve_many(*shares[0])
    for worker in workers:
        worker.join()
    return time.perf_counter() - start


def ablation(robot: Robot, targets: list[Target]) -> tuple[str, dict]:
    """What each addition to the paper buys (the measurement dpso's docstring cites)."""
    variants = {
        "paper steps only: swarms, no polish": DpsoSettings(polish_iterations=0,
                                                            pso1_schedule=(100,),
                                                            pso2_schedule=(50,)),
        "one polish of PSO-1's best, no restarts": DpsoSettings(candidates=1, polish_check_at=-1,
                                                                rank_particles=48),
        "before: 3 candidates, no give-up, swarm every round": DpsoSettings(
            candidates=3, polish_check_at=-1, pso1_schedule=(0, 2, 4, 8),
            pso2_schedule=(0, 1, 2, 4), rank_particles=48),
        "default without the give-up": DpsoSettings(polish_check_at=-1),
        "default ranking eq. 13's 48 particles": DpsoSettings(rank_particles=48),
        "polish, no swarm iterations": DpsoSettings(pso1_schedule=(0,), pso2_schedule=(0,)),
        "dpso default": DEFAULT_SETTINGS,
    }
    rows, figures = [], {}
    for label, settings in variants.items():
        for tol in (LOOSE, TIGHT):
            single_round = label.startswith("one polish") or label.startswith("paper")
            run = _run_settings(robot, targets, tol, settings, 0.0 if single_round else 0.25,
                                label)
            rows.append([f"{tol[0]:g} m / {tol[1]:g} rad", *run.row()[:5]])
            figures[f"{label}@{tol[0]:g}"] = run.figures()
    return table(["tolerance", "variant", "success %", "median ms", "p95 ms", "p99 ms"],
                 rows), figures


def _run_settings(robot: Robot, targets: list[Target], tol: tuple[float, float],
                  settings: DpsoSettings, budget: float, label: str) -> Run:
    """dpso with other settings; budget 0 means exactly one round (no restarts)."""
    ok, ms = [], []
    for i, target in enumerate(targets):
        opts = options(tol, i)
        problem = Problem(robot, target, opts)
        t0 = time.perf_counter()
        attempt = solve_dpso(problem, opts.random_state(), t0 + budget, settings)
        ms.append(1000 * (time.perf_counter() - t0))
        ok.append(within(robot, attempt.joints, target, tol))
    return Run(label, np.array(ok), np.array(ms))


def batched_fk(robot: Robot) -> tuple[str, dict]:
    rng = np.random.default_rng(3)
    out = {}
    for batch in (1, 48, 1000):
        Q = robot.random_joints(rng, batch)
        robot.fk_batch(Q)
        reps = max(20, 20000 // batch)
        samples = []
        for _ in range(15):
            t0 = time.perf_counter()
            for _ in range(reps):
                robot.fk_batch(Q)
            samples.append((time.perf_counter() - t0) / reps / batch * 1e6)
        out[batch] = float(np.median(samples))
    text = ", ".join(f"batch {b}: {us:.3f} us per configuration" for b, us in out.items())
    return text, {f"fk_us_per_config_batch_{b}": us for b, us in out.items()}


def _timed(label: str, fn: Callable, *args):
    t0 = time.perf_counter()
    result = fn(*args)
    print(f"  [{label}: {time.perf_counter() - t0:.1f} s]", flush=True)
    return result


def run_ik_bench(args: argparse.Namespace, robot: Robot) -> int:
    n = args.targets or (60 if args.quick else 1000)
    runs = 3 if args.quick else 10
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ik.warm_up()
    targets, starts = random_targets(robot, n)
    print(f"# DPSO IK benchmark ({robot.name}, {n} random targets, one core)\n", flush=True)
    t5, f5 = _timed("table 5", table5, robot, runs)
    comp, fcomp, histories = _timed("comparisons", paper_comparisons, robot, runs,
                                    targets[: min(n, 300)], starts)
    plot = convergence_plot(histories, out / "convergence.png")
    prot, fprot = _timed("protocol", protocol, robot, targets, starts)
    floor, ffloor = _timed("floor", arithmetic_floor, robot, targets)
    abl, fabl = _timed("ablation", ablation, robot, targets[: min(n, 300)])
    warm, fwarm = _timed("warm start", warm_start, robot, min(n, 500))
    prio, fprio = _timed("position priority", position_priority, robot, args.quick)
    batch, fbatch = _timed("batch", batch_throughput, robot, targets)
    arms, farms = _timed("other arms", other_arms, 10 if args.quick else 100, out)
    fk, ffk = batched_fk(robot)
    report = "\n\n".join([
        f"# DPSO IK benchmark: {robot.name}, {n} random reachable targets",
        "## Table 5 on Table 3's poses (medians over "
        f"{runs} seeds; paper: MATLAB, one run)", t5,
        "## The paper's comparisons", comp, plot, verdict(f5, fcomp),
        "## TRAC-IK protocol (random reachable targets, random seeds, errors checked by FK; "
        "times are whole calls and include failures)", prot,
        "## Distance from the arithmetic floor", floor,
        "## dpso ablation (why each addition to the paper)", abl,
        "## Warm start (target 5 mm / 0.005 rad from the seed's pose)", warm,
        "## Position priority (the operator's square: position first, orientation as close as "
        "the arm allows)", prio,
        "## Batch throughput (all cores)", batch,
        "## Other arms (roboticstoolbox's DH models, loaded from JSON)", arms,
        "## Batched forward kinematics", fk])
    print(report)
    (out / "report.md").write_text(report + "\n")
    (out / "figures.json").write_text(json.dumps(
        {"table5": f5, "comparisons": fcomp, "protocol": fprot, "floor": ffloor,
         "ablation": fabl, "warm_start": fwarm, "position_priority": fprio, "batch": fbatch,
         "other_arms": farms, "fk": ffk},
        indent=2))
    print(f"\n(report and plot written to {out}/)")
    return 0


def run_bench(args: argparse.Namespace, robot: Robot) -> int:
    if args.suite == "ik":
        return run_ik_bench(args, robot)
    from app.bench.teleop import run_teleop_bench

    return run_teleop_bench(args, robot)
