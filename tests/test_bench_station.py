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


def test_scale_bench_routes_through_nginx_and_survives_a_killed_replica(tmp_path):
    """docker/nginx.conf, rendered for loopback, in front of real replicas and the station
    (CI installs nginx): every /solve answered while a replica dies, the station's routes
    reach the station."""
    from app.bench.scale import NGINX_CONF, render

    conf = render(NGINX_CONF.read_text(), [1001, 1002], 1003, 1004, tmp_path)
    assert "server 127.0.0.1:1001" in conf and "server 127.0.0.1:1002" in conf
    assert "api:8000" not in conf and "listen 127.0.0.1:1004;" in conf
    out = _bench("scale", tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    f = json.loads((tmp_path / "scale.json").read_text())
    for run in ("direct", "nginx", "failover"):  # answered, or shed with a 503 (a full queue)
        assert f[run]["codes"].get("200", 0) > 0 and set(f[run]["codes"]) <= {"200", "503"}
    assert f["failover"]["replica_killed"]
    assert f["through_nginx_role"] == "station"


def test_rest_bench_splits_a_solve_and_loads_a_replica(tmp_path):
    out = _bench("rest", tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    f = json.loads((tmp_path / "rest.json").read_text())
    assert all(us > 0 for us in f["split"].values())
    seq = f["sequential"]  # the two counted passes over the 100 quick targets, all answered
    assert seq["requests"] == 200 and seq["round_trip_median_ms"] > seq["solve_median_ms"] > 0
    many = f["clients"]
    assert many["codes"].get("200", 0) > 0 and set(many["codes"]) <= {"200", "503"}
    assert many["server_cpu_s"] > 0
    assert "requests/s per server core" in (tmp_path / "rest.md").read_text()
    batch = f["batch"]  # the quick targets in one batch, each answered 200 (else the bench fails)
    assert batch["targets"] == 100 and batch["fewest_reached"] >= 95
    assert batch["one_core_solve_ms"] > 0 < batch["every_core_solve_ms"]
