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
