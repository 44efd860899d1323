"""`navd-sim bench` end to end on a few short runs, so the benchmark code keeps working: the real
daemon per run, the JSON carries every figure (success rates are the benchmark's business, not
this test's)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import data_path

pytestmark = [pytest.mark.timeout(400), pytest.mark.scenario, pytest.mark.slow]

FIELDS = ("suite", "robot", "runs", "jobs", "rates", "counts", "collisions", "path_ratio", "time_ratio",
          "replans_per_m", "wall_time_s", "run_wall_median_s", "run_cpu_median_s", "startup_median_s",
          "failures", "per_run", "still_max_median_s", "still_max_s", "runs_still_over_5s")
RUN_FIELDS = ("name", "outcome", "class", "reason", "sim_time_s", "wall_time_s", "cpu_s", "path_length_m",
              "optimal_m", "path_ratio", "time_ratio", "replans", "replans_per_m", "collisions", "still_max_s")


def bench(*args, out) -> dict:
    p = subprocess.run([sys.executable, "-m", "services.sim.cli", "bench", *args, "--json", "--quiet",
                        "--out", str(out)], capture_output=True, text=True, timeout=380)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert json.loads((out / "summary.json").read_text())["runs"] == s["runs"]
    for k in FIELDS:
        assert k in s, k
    assert set(s["rates"]) == {"reached", "collision", "timeout", "stuck", "unreachable", "other"}
    assert sum(s["counts"].values()) == s["runs"] == len(s["per_run"])
    for r in s["per_run"]:
        for k in RUN_FIELDS:
            assert k in r, (k, r)
        assert r["class"] != "other" or "world not built" not in (r["reason"] or ""), r
    for f in s["failures"]:       # each failure leaves a replayable scenario (and a picture when drawn)
        assert (out / "failures" / f"{f['name']}.toml").is_file()
    return s


def test_bench_office_two_runs(tmp_path):
    s = bench("office", "--runs", "2", "--jobs", "2", "--time-limit", "15", out=tmp_path)
    assert s["suite"] == "office" and s["runs"] == 2 and s["jobs"] == 2
    assert {r["kind"] for r in s["per_run"]} == {"known"}
    assert all(r["optimal_m"] > 0 for r in s["per_run"])


def test_bench_barn_one_world(tmp_path):
    data_path("barn")
    s = bench("barn", "--worlds", "1", "--time-limit", "12", out=tmp_path)
    assert s["runs"] == 1 and "barn_score_k2" in s and "barn_score_k4" in s
    r = s["per_run"][0]
    assert r["name"] == "barn_001" and "score_k2" in r and r["t_opt"] > 5.0
    assert 0.0 <= s["barn_score_k2"] <= 0.5


def test_bench_bad_arguments_exit_2(tmp_path):
    for args in (["office", "--worlds", "test"], ["barn", "--worlds", "x"], ["office", "--runs", "0"]):
        p = subprocess.run([sys.executable, "-m", "services.sim.cli", "bench", *args, "--out", str(tmp_path)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and p.stderr.strip(), (args, p.stderr)
