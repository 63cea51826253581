"""`python -m app bench`: the paper's tables, the TRAC-IK protocol and the speed targets.

Every error in the report is recomputed from FK of the returned joints (never the solver's own
figure), times include failures, and each figure is a median (or a percentile) over many runs,
because this machine is shared and noisy. Everything runs on one core, in this process.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app import ik
from app.ik import SolveOptions
from app.ik.base import Problem
from app.ik.dpso import DEFAULT_SETTINGS, DpsoSettings, solve_dpso
from app.pose import Target
from app.robot import Robot

TABLE3 = [((-1.99, 0.642, -3.14), (-2.35, -0.82, -1.74)),
          ((-0.6, 0.425, -2.84), (-1.43, 0.87, -3.03)),
          ((-0.002, 0.82, -10.0), (1.57, 1.57, 0.0)),
          ((1.62, 1.62, -5.0), (-1.57, 0.78, 0.78))]
PAPER_TABLE5 = [(0.000234, 0.0033, 29, 8, 0.21), (0.000202, 0.0056, 21, 12, 0.23),
                (0.000381, 0.0049, 23, 14, 0.2), (0.000493, 0.0009, 29, 9, 0.24)]
LOOSE = (0.005, 0.008)  # the paper's E_p, E_o
STRICT = (1e-4, 1e-3)  # TRAC-IK's protocol
TIGHT = (1e-6, 1e-6)


@dataclass
class Run:
    """Outcome of many solves of one method at one tolerance (errors checked by FK)."""

    label: str
    ok: np.ndarray
    ms: np.ndarray
    evaluations: np.ndarray | None = None  # None for third-party solvers (not reported)

    def row(self, *references: Run | None) -> list[str]:
        ratios = ["-" if r is None else f"{np.median(self.ms) / np.median(r.ms):.2f}x"
                  for r in references]
        return [self.label, f"{100 * self.ok.mean():.1f}", f"{np.median(self.ms):.3f}",
                f"{np.percentile(self.ms, 95):.3f}", f"{np.percentile(self.ms, 99):.3f}",
                "-" if self.evaluations is None else f"{np.median(self.evaluations):.0f}", *ratios]

    def figures(self) -> dict:
        return {"success_pct": 100 * float(self.ok.mean()), "median_ms": float(np.median(self.ms)),
                "p95_ms": float(np.percentile(self.ms, 95)),
                "p99_ms": float(np.percentile(self.ms, 99))}


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _within(robot: Robot, q: np.ndarray, target: Target, tol: tuple[float, float]) -> bool:
    pos, ori = target.errors(robot.fk(q))
    return bool(pos <= tol[0] and ori <= tol[1]) and bool(
        np.all(q >= robot.lower) and np.all(q <= robot.upper))


def random_targets(robot: Robot, n: int, seed: int = 2026) -> tuple[list[Target], np.ndarray]:
    """Reachable targets (FK of random joints inside the limits) and random start joints."""
    rng = np.random.default_rng(seed)
    T = robot.fk_batch(robot.random_joints(rng, n))
    return [Target.of_pose(t) for t in T], robot.random_joints(rng, n)


def run_method(robot: Robot, method: str, targets: list[Target], starts: np.ndarray,
               tol: tuple[float, float], label: str | None = None) -> Run:
    """Each target solved once, seeded by its index; `jacobian` starts from the random joints."""
    ok, ms, ev = [], [], []
    for i, target in enumerate(targets):
        seed_joints = starts[i] if method == "jacobian" else None
        opts = SolveOptions(tolerance_position=tol[0], tolerance_orientation=tol[1],
                            random_seed=i, seed_joints=seed_joints)
        res = ik.solve(robot, target, method, opts)
        ok.append(_within(robot, res.joints, target, tol))
        ms.append(res.solve_time_ms)
        ev.append(res.evaluations)
    return Run(label or method, np.array(ok), np.array(ms), np.array(ev))


def run_baseline(robot: Robot, baseline, targets: list[Target], starts: np.ndarray,
                 tol: tuple[float, float]) -> Run:
    ok, ms = [], []
    for target, start in zip(targets, starts, strict=True):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = target.rotation, target.position
        t0 = time.perf_counter()
        q = baseline.solve(T, start, False)
        ms.append(1000 * (time.perf_counter() - t0))
        ok.append(_within(robot, np.asarray(q, dtype=float), target, tol))
    return Run(baseline.name, np.array(ok), np.array(ms))


def table5(robot: Robot, runs: int) -> tuple[str, dict]:
    """Table 5 on Table 3's poses: medians over `runs` seeds, beside the paper's row."""
    rows, figures = [], {}
    for method in ("dpso-paper", "dpso"):
        for i, (position, rpy) in enumerate(TABLE3):
            target = Target.build(position, rpy)
            res = [ik.solve(robot, target, method, SolveOptions(random_seed=s))
                   for s in range(runs)]
            it1 = np.median([r.iterations.get("pso1", 0) for r in res])
            it2 = np.median([r.iterations.get("pso2", 0) for r in res])
            reached = 100 * np.mean([r.reached for r in res])
            paper = PAPER_TABLE5[i]
            rows.append([method, str(i + 1), f"{np.median([r.position_error for r in res]):.2e}",
                         f"{np.median([r.orientation_error for r in res]):.2e}", f"{it1:.0f}",
                         f"{it2:.0f}", f"{np.median([r.solve_time_ms for r in res]):.3f} ms",
                         f"{reached:.0f}",
                         f"{paper[0]:.6f} / {paper[1]:.4f} / {paper[2]} / {paper[3]} / {paper[4]} s"])
            figures[f"{method}/pose{i + 1}"] = {"reached_pct": reached}
    header = ["method", "pose", "E_p (m)", "E_o (rad)", "it_PSO1", "it_PSO2", "T_R", "reached %",
              "paper E_p / E_o / it1 / it2 / T_R"]
    return _table(header, rows), figures


def paper_comparisons(robot: Robot, runs: int, targets: list[Target], starts: np.ndarray
                      ) -> tuple[str, dict, dict]:
    """Fig. 2 vs 3 (average iterations on Table 3) and Section 5.1's accuracy comparison."""
    iters: dict[str, list[int]] = {"pso": [], "dpso-paper": []}
    histories: dict[str, list[list[float]]] = {"pso": [], "dpso-paper": []}
    for method in iters:
        for position, rpy in TABLE3:
            for s in range(runs):
                res = ik.solve(robot, Target.build(position, rpy), method,
                               SolveOptions(random_seed=s, record_history=True))
                iters[method].append(sum(res.iterations.values()))
                histories[method].append(res.history)
    jac = run_method(robot, "jacobian", targets, starts, LOOSE)
    dps = run_method(robot, "dpso", targets, starts, LOOSE)
    text = _table(["comparison", "measured", "paper"], [
        ["classical PSO, average iterations (Table 3 poses)", f"{np.mean(iters['pso']):.0f}", "75"],
        ["dpso-paper, average iterations PSO-1 + PSO-2", f"{np.mean(iters['dpso-paper']):.0f}", "32"],
        ["inverse-Jacobian accuracy (random targets, 5 mm / 0.008 rad)",
         f"{100 * jac.ok.mean():.1f} %", "55 %"],
        ["dpso accuracy (same targets)", f"{100 * dps.ok.mean():.1f} %", "99 %"],
    ])
    figures = {"pso_avg_iterations": float(np.mean(iters["pso"])),
               "dpso_paper_avg_iterations": float(np.mean(iters["dpso-paper"])),
               "jacobian_accuracy_pct": 100 * float(jac.ok.mean()),
               "dpso_accuracy_pct": 100 * float(dps.ok.mean())}
    return text, figures, histories


def convergence_plot(histories: dict[str, list[list[float]]], path: Path) -> str:
    """Figs. 2-3: best pos + ori error of the swarm per iteration, median over the runs."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "(matplotlib not installed: `pip install -e .[bench]` for the convergence plot)"
    fig, ax = plt.subplots(figsize=(7, 4))
    for method, runs in histories.items():
        length = max(len(h) for h in runs)
        padded = np.array([h + [h[-1]] * (length - len(h)) if h else [np.nan] * length
                           for h in runs])
        ax.semilogy(np.nanmedian(padded, axis=0), label=f"{method} (median of {len(runs)})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("best position error (m) + orientation error (rad)")
    ax.set_title("Convergence on Table 3 poses (cf. paper Figs. 2-3)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return f"![convergence]({path.name})"


def protocol(robot: Robot, targets: list[Target], starts: np.ndarray) -> tuple[str, dict]:
    """The TRAC-IK protocol for every method and every installed baseline."""
    from app.baselines import available_baselines

    rows, figures = [], {}
    for tol_name, tol in (("5 mm / 0.008 rad", LOOSE), ("1e-4 m / 1e-3 rad", STRICT),
                          ("1e-6 m / 1e-6 rad", TIGHT)):
        baselines = [run_baseline(robot, b, targets, starts, tol)
                     for b in available_baselines(robot, *tol)]
        rtb = next((b for b in baselines if "ik_LM" in b.label), None)
        tracik = next((b for b in baselines if "trac" in b.label), None)
        for run in [run_method(robot, m, targets, starts, tol) for m in sorted(ik.METHODS)] + baselines:
            rows.append([tol_name, *run.row(rtb, tracik)])
            figures[f"{run.label}@{tol_name}"] = run.figures()
    header = ["tolerance", "method", "success %", "median ms", "p95 ms", "p99 ms",
              "median evaluations", "time / rtb ik_LM", "time / TRAC-IK"]
    return _table(header, rows), figures


def ablation(robot: Robot, targets: list[Target]) -> tuple[str, dict]:
    """What each addition to the paper buys (the measurement dpso's docstring cites)."""
    variants = {
        "paper steps only: swarms, no polish": DpsoSettings(polish_iterations=0,
                                                            pso1_schedule=(100,),
                                                            pso2_schedule=(50,)),
        "one polish of PSO-1's best, no restarts": DpsoSettings(candidates=1),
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
    return _table(["tolerance", "variant", "success %", "median ms", "p95 ms", "p99 ms"],
                  rows), figures


def _run_settings(robot: Robot, targets: list[Target], tol: tuple[float, float],
                  settings: DpsoSettings, budget: float, label: str) -> Run:
    """dpso with other settings; budget 0 means exactly one round (no restarts)."""
    ok, ms = [], []
    for i, target in enumerate(targets):
        opts = SolveOptions(tolerance_position=tol[0], tolerance_orientation=tol[1], random_seed=i)
        problem = Problem(robot, target, opts)
        t0 = time.perf_counter()
        attempt = solve_dpso(problem, opts.rng(), t0 + budget, settings)
        ms.append(1000 * (time.perf_counter() - t0))
        ok.append(_within(robot, attempt.joints, target, tol))
    return Run(label, np.array(ok), np.array(ms))


def warm_start(robot: Robot, n: int) -> tuple[str, dict]:
    """Teleop's case: a target 5 mm from the seed's pose, same orientation."""
    rng = np.random.default_rng(7)
    ms, dev, ok = [], [], []
    for seed in robot.random_joints(rng, n):
        T = robot.fk(seed)
        step = rng.normal(size=3)
        target = Target(T[:3, 3] + 0.005 * step / np.linalg.norm(step), T[:3, :3].copy())
        res = ik.solve(robot, target, "dpso", SolveOptions(seed_joints=seed, random_seed=1))
        ms.append(res.solve_time_ms)
        dev.append(float(np.max(np.abs(res.joints - seed))))
        ok.append(_within(robot, res.joints, target, LOOSE))
    figures = {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
               "median_joint_change_rad": float(np.median(dev)),
               "p99_joint_change_rad": float(np.percentile(dev, 99)),
               "success_pct": 100 * float(np.mean(ok))}
    text = (f"{n} warm starts: reached {figures['success_pct']:.1f} %, median "
            f"{figures['median_ms']:.3f} ms, p99 {figures['p99_ms']:.3f} ms; largest joint change "
            f"median {figures['median_joint_change_rad']:.4f} rad, "
            f"p99 {figures['p99_joint_change_rad']:.4f} rad")
    return text, figures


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
    comp, fcomp, histories = _timed("comparisons", paper_comparisons, robot, runs, targets, starts)
    plot = convergence_plot(histories, out / "convergence.png")
    prot, fprot = _timed("protocol", protocol, robot, targets, starts)
    abl, fabl = _timed("ablation", ablation, robot, targets[: min(n, 300)])
    warm, fwarm = _timed("warm start", warm_start, robot, min(n, 500))
    fk, ffk = batched_fk(robot)
    report = "\n\n".join([
        f"# DPSO IK benchmark: {robot.name}, {n} random reachable targets",
        "## Table 5 on Table 3's poses (medians over "
        f"{runs} seeds; paper: MATLAB, one run)", t5,
        "## The paper's comparisons", comp, plot,
        "## TRAC-IK protocol (random reachable targets, random seeds, errors checked by FK; "
        "times include failures)", prot,
        "## dpso ablation (why each addition to the paper)", abl,
        "## Warm start (target 5 mm from the seed's pose)", warm,
        "## Batched forward kinematics", fk])
    print(report)
    (out / "report.md").write_text(report + "\n")
    (out / "figures.json").write_text(json.dumps(
        {"table5": f5, "comparisons": fcomp, "protocol": fprot, "ablation": fabl,
         "warm_start": fwarm, "fk": ffk}, indent=2))
    print(f"\n(report and plot written to {out}/)")
    return 0


def run_bench(args: argparse.Namespace, robot: Robot) -> int:
    if args.suite == "ik":
        return run_ik_bench(args, robot)
    from app.bench_teleop import run_teleop_bench

    return run_teleop_bench(args, robot)
