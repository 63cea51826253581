"""The station benchmarks run end to end against a real station process (figures are the
benchmarks' job, not the tests'; the behaviours they rely on are asserted here)."""

import json
import subprocess
import sys

import pytest

# Real station processes, several minutes of benchmark phases: the slow tier (`make test-slow`).
pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _bench(suite, out, timeout=600):
    return subprocess.run([sys.executable, "-m", "app", "bench", suite, "--quick", "--out",
                           str(out)], capture_output=True, text=True, timeout=timeout)


def test_teleop_bench_runs_its_phases_back_to_back_three_times(tmp_path):
    for run in range(3):
        out = _bench("teleop", tmp_path / str(run))
        assert out.returncode == 0, out.stderr[-2000:]
        figures = json.loads((tmp_path / str(run) / "teleop.json").read_text())
        assert figures["stream_60hz"]["received"] > 0 and figures["ramp"]


def test_fault_bench_quick(tmp_path):
    out = _bench("faults", tmp_path, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    f = json.loads((tmp_path / "faults.json").read_text())
    for stop in ("release", "estop"):
        # the first state after it holds: a release begins a controlled stop ("stopping")
        assert f[stop]["moving_after"] == 0 and f[stop]["status"] in ("deadman_released", "estop",
                                                                      "stopping")
    assert f["restart"]["latched_after_restart"] and f["restart"]["joints_moved"] == 0
    assert f["restart"]["corrupt_file_latched"]
    assert f["malformed"]["errors"] == f["malformed"]["frames"]
    assert f["tracebacks_in_log"] == 0
    assert "| fault | figure |" in (tmp_path / "faults.md").read_text()
