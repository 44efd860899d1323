"""Every scenario in configs/scenarios/ end to end in lockstep: simulator and daemon as separate
processes, the outcome the paper's experiment calls for, and no collisions."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from services.sim.scenario import SCENARIOS, load_scenario

pytestmark = [pytest.mark.timeout(400), pytest.mark.scenario, pytest.mark.slow]

# fleet scenarios ([[robots]]) have their own test (tests/integration/test_fleet.py)
FILES = sorted(p for p in SCENARIOS.glob("*.toml") if "[[robots]]" not in p.read_text())


def run(path, *flags) -> dict:
    out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", str(path), "--json", *flags],
                         capture_output=True, text=True, timeout=380)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


_results: dict[str, dict] = {}


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_scenario_outcome(path, tmp_path):
    sc = load_scenario(path)
    res = run(path, "--png", str(tmp_path / "run.png"))
    _results[path.stem] = res
    assert res["outcome"] in sc.expect, res
    assert res["collisions"] == 0, res
    assert (tmp_path / "run.png").stat().st_size > 1000
    if "reached" in sc.expect:
        assert res["min_clearance_m"] > 0.0
        if not sc.odom:   # perfect odometry: "reached" must be true in the world, not just believed
            assert res["goal_error_m"] <= 0.2, res
    else:   # a typed failure within the time limit, never an endless loop
        assert res["sim_time_s"] <= sc.time_limit + 1e-6


def test_safety_distance_decides_the_gap():
    """Figs. 11-12: with 0.05 m the robot takes the gap; with 0.15 m the thickening closes it."""
    near = _results.get("narrow_gap_safety_005") or run(SCENARIOS / "narrow_gap_safety_005.toml")
    far = _results.get("narrow_gap_safety_015") or run(SCENARIOS / "narrow_gap_safety_015.toml")
    assert near["outcome"] == far["outcome"] == "reached"
    assert far["path_length_m"] > 1.8 * near["path_length_m"], (near, far)


def test_bad_arguments_exit_2(tmp_path):
    for flags in (["--start", "1,2"], ["--goal", "x,y"], ["--world", str(tmp_path / "none.yaml")]):
        out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", *flags, "--json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and out.stderr.strip(), (flags, out.stderr)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ncolour = "red"\n')
    out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "colour" in out.stderr


def test_scenario_over_the_pty_devices():
    """The daemon's real P2OS and LMS200 drivers, against the byte-level simulated devices."""
    res = run(SCENARIOS / "speed_03.toml", "--devices", "serial")
    assert res["outcome"] == "reached" and res["collisions"] == 0, res


def test_scenario_in_a_stage_floorplan_png(tmp_path):
    """A plain PNG world (Player/Stage's cave, 16 m across), the prior map being the world itself."""
    from tests.conftest import data_path
    cave = data_path("stage-bitmaps", "cave.png")
    out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", "--json", "--world", str(cave),
                          "--world-resolution", str(16 / 500), "--map", str(cave),
                          "--start", "2,2,0", "--goal", "14,14", "--png", str(tmp_path / "cave.png")],
                         capture_output=True, text=True, timeout=380)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["outcome"] == "reached" and res["collisions"] == 0, res


def test_static_objects_end_the_surrounded_goal_with_a_proof():
    """The paper's cure for continuous backtracking: with static objects the ring stays mapped and
    the planner answers no_path, instead of the robot circling until a replan or time limit."""
    res = _results.get("surrounded_destination_static") or run(SCENARIOS / "surrounded_destination_static.toml")
    assert res["outcome"] == "unreachable" and res["reason"].startswith("no_path"), res


def test_localiser_keeps_the_robot_where_it_believes_it_is(tmp_path):
    """Drifting odometry: with the particle filter the robot ends at the goal in truth; the same
    run without it ends where the drifted odometry says the goal is."""
    on = _results.get("odometry_drift_localised") or run(SCENARIOS / "odometry_drift_localised.toml")
    text = (SCENARIOS / "odometry_drift_localised.toml").read_text()
    off_file = tmp_path / "off.toml"
    off_file.write_text(text.replace("../maps/", str(SCENARIOS.parent / "maps") + "/")
                        .replace("localiser = { enabled = true }", "localiser = { enabled = false }"))
    off = run(off_file)
    assert on["outcome"] == "reached" and on["goal_error_m"] < 0.25, on
    assert off["goal_error_m"] > on["goal_error_m"] + 0.1, (on, off)
