"""`python -m app bench cell --quick`: it runs, and its agreement with coal is exact."""

from __future__ import annotations

import json

from app.__main__ import main


def test_the_cell_bench_reports_cost_and_agreement_with_coal(tmp_path, capsys):
    assert main(["bench", "cell", "--quick", "--out", str(tmp_path)]) == 0
    figures = json.loads((tmp_path / "cell.json").read_text())
    assert figures["obstacles"] == 30 and figures["pairs_checked"] == 4 * 30 + 3
    agreement = figures["coal_agreement"]
    assert agreement["apart"] > 100
    assert agreement["max_abs_error_m"] <= 1e-6
    assert agreement["penetration_disagreements"] == 0
    assert agreement["closest_pair_mismatches"] == 0
    assert set(figures["timing_us"]) == {"distance (one compiled call)",
                                         "distance, best of 3 passes per configuration",
                                         "closest (named pair, points)",
                                         "sweep (50 ms step at top speed)"}
    assert "Against coal on 300" in capsys.readouterr().out


def test_a_replay_runs_the_benchs_own_path_again(tmp_path, capsys, monkeypatch):
    """Two paths per mode through the bench's loop, then each again by its replay key: the
    closest pair the bench measured on each mode is the least of the replays' (so the replay
    draws the same paths from the seed and steps them on the same clock). The step's IK budget
    (wall-clock time) is raised to 1 s for both so that a loaded machine cannot make it bind: where a
    step runs out of it, its later solves get less and its refining ones are skipped, and the
    path differs. Under `make test`'s load the closest pair once came out 0.0222 against
    0.0213 m; quiet, no solve of these paths takes over 6 ms of the bench's 20."""
    from app.bench import cell_teleop
    from app.bench.cell_teleop import _teleop_part
    from app.cell import CellClearance, load_cell
    from app.robot import paper_robot

    monkeypatch.setattr(cell_teleop, "SOLVE_BUDGET", 1.0)
    robot = paper_robot()
    clearance = CellClearance(robot, load_cell("vessel"))
    part = _teleop_part(robot, clearance, 2, 7)
    for mode in ("rate", "absolute"):
        least = []
        for index in range(2):
            out = tmp_path / f"{mode}{index}"
            assert main(["bench", "cell", "--replay", f"7:2:{mode}:{index}", "--out",
                         str(out)]) == 0
            trace = json.loads((out / "cell-replay.json").read_text())
            assert len(trace) == 30
            least.append(min(s["distance"] for s in trace))
        assert min(least) == part[mode]["least"]
    capsys.readouterr()


def test_a_bad_replay_key_is_refused_naming_the_form(tmp_path, capsys):
    for key, says in (("7:2:rate", "SEED:PATHS:MODE:INDEX"), ("7:x:rate:0", "SEED:PATHS:MODE:INDEX"),
                      ("7:2:sideways:0", "the mode is one of"), ("7:2:rate:2", "[0, 2)")):
        assert main(["bench", "cell", "--replay", key, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert says in err and key in err, err
