"""The benchmark command runs end to end and writes its report (figures are not asserted for
speed: that is the benchmark's job on a quiet machine, not a test's)."""

import json
import subprocess
import sys


def test_ik_bench_quick_writes_report_and_plot(tmp_path):
    out = subprocess.run([sys.executable, "-m", "app", "bench", "--quick", "--targets", "8",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    report = (tmp_path / "report.md").read_text()
    for section in ("Table 5", "paper's comparisons", "TRAC-IK protocol", "ablation",
                    "Warm start", "Batched forward kinematics"):
        assert section in report
    figures = json.loads((tmp_path / "figures.json").read_text())
    assert figures["protocol"]["dpso@5 mm / 0.008 rad"]["success_pct"] == 100.0
    assert (tmp_path / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
