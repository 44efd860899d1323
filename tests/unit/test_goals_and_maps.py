"""Pure pieces of issue 12 items 4-8: results and outcomes, map pictures and files, argument parsing,
plan reports in the input's units, the goal bound beyond the map."""
from __future__ import annotations

import json
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from navd import messages as m
from navd import navctl
from navd.cli import join_negative_values
from navd.grid import FREE, OCCUPIED, UNKNOWN, Grid, load_map_yaml, save_map_yaml
from navd.mapimage import LAYER_NAMES, PALETTE, render, to_grid
from navd.planner import PathPlanner
from tests.conftest import ROOT


def snapshot(layers: np.ndarray, res: float = 0.1, origin=(-1.0, 2.0)) -> m.MapSnapshot:
    return m.MapSnapshot(stamp=0.0, resolution=res, origin_x=origin[0], origin_y=origin[1], width=layers.shape[1],
                         height=layers.shape[0], layers=layers.astype(np.uint8).tobytes())


def test_goal_result_encodes_its_outcome_as_a_string_and_refuses_others():
    r = m.GoalResult(stamp=1.0, goal_id="g", outcome=m.GoalOutcome.PREEMPTED, reason="preempted by goal h")
    assert json.loads(msgspec.json.encode(r))["outcome"] == "preempted"
    back = msgspec.msgpack.decode(msgspec.msgpack.encode(r), type=m.GoalResult)
    assert back == r and back.outcome == "preempted"
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(b'{"stamp": 1, "goal_id": "g", "outcome": "won"}', type=m.GoalResult)
    # every outcome the navigator core can give has a GoalOutcome of the same name
    from navd.navigator import OutcomeKind
    assert {k.value for k in OutcomeKind} <= {o.value for o in m.GoalOutcome}


def test_exit_codes():
    assert navctl.exit_code(m.GoalOutcome.REACHED) == 0
    assert navctl.exit_code(m.GoalOutcome.CANCELLED) == navctl.exit_code(m.GoalOutcome.PREEMPTED) == 3
    assert {navctl.exit_code(o) for o in m.GoalOutcome} == {0, 1, 3}


def test_snapshot_to_map_files_keeps_unknown(tmp_path):
    layers = np.zeros((20, 30), np.uint8)
    layers[:, :5] = 6          # unknown
    layers[3, 10:20] = 1       # wall
    layers[4, 10:20] = 2       # thickening: free for a map file
    layers[8, 8] = 3
    layers[9, 9] = 5
    g = to_grid(snapshot(layers))
    assert (g.data[layers == 6] == UNKNOWN).all() and (g.data[np.isin(layers, (1, 3, 5))] == OCCUPIED).all()
    assert (g.data[np.isin(layers, (0, 2, 4))] == FREE).all()
    back = load_map_yaml(save_map_yaml(g, tmp_path / "m.yaml"))
    assert np.array_equal(back.data, g.data) and back.origin == (-1.0, 2.0) and back.resolution == 0.1


def test_picture_has_legend_robot_and_path():
    layers = np.zeros((50, 80), np.uint8)
    layers[10, :] = 1
    layers[30:33, 40:43] = 3
    layers[40:, :] = 6
    snap = snapshot(layers)
    img = np.asarray(render(snap, pose=(2.0, 4.5, 0.5), path=[(0.0, 4.0), (2.0, 4.5), (5.0, 5.0)],
                            target=(5.0, 5.0), title="r1"))
    scale = int(np.ceil(600 / 80))
    assert img.shape[1] == 80 * scale and img.shape[0] > 50 * scale        # map scaled up, legend below
    legend = img[50 * scale:]
    for colour in PALETTE:          # every layer's swatch is in the legend
        assert (legend == colour).all(axis=2).any()
    top = img[:50 * scale]
    assert (top == (20, 160, 60)).all(axis=2).any() and (top == (30, 120, 220)).all(axis=2).any()
    assert len(LAYER_NAMES) == len(PALETTE)


def test_negative_values_join_their_option():
    assert join_negative_values(["plan", "--start", "-1.5,1.5", "--goal", "-2,-3"], ("--start", "--goal")) == \
        ["plan", "--start=-1.5,1.5", "--goal=-2,-3"]
    assert join_negative_values(["--start", "--json"], ("--start",)) == ["--start", "--json"]
    assert join_negative_values(["--goal", "-.5,1"], ("--goal",)) == ["--goal=-.5,1"]


def test_plan_reports_in_metres_and_parses_negative_coordinates(tmp_path):
    # a 4 m x 4 m map whose origin is (-2, -2): negative coordinates are on it
    data = np.full((40, 40), FREE, np.int8)
    data[:, 20] = OCCUPIED
    yaml = save_map_yaml(Grid(data, 0.1, (-2.0, -2.0)), tmp_path / "neg.yaml")

    def plan(*a):
        return subprocess.run([sys.executable, "-m", "navd.cli", "plan", "--map", str(yaml), *a, "--json"],
                              capture_output=True, text=True, timeout=120, cwd=str(ROOT))
    r = plan("--start", "-1.5,1.5", "--goal", "-1.5,-1.5")
    assert r.returncode == 0 and json.loads(r.stdout)["cost"] == pytest.approx(3.0, abs=0.15), r.stderr
    r = json.loads(plan("--start", "-1.5,1.5", "--goal", "0.05,0.05").stdout)
    assert r["reason"].startswith("goal_blocked: goal (0.05, 0.05) m is inside an obstacle; nearest free point (")
    r = json.loads(plan("--start", "-1.5,1.5", "--goal", "1.5,1.5").stdout)
    assert r["reason"] == "no_path: goal (1.5, 1.5) m is not reachable from start (-1.5, 1.5) m"


def test_distance_beyond_the_map():
    p = PathPlanner(Grid(np.zeros((50, 100), np.int8), 0.1, (0.0, 0.0)))   # 10 m x 5 m
    assert p.distance_outside(5.0, 2.0) == 0.0
    assert p.distance_outside(50.0, 5.0) == pytest.approx(40.0)
    assert p.distance_outside(-3.0, 9.0) == pytest.approx(5.0)
    assert p.distance_outside(float("nan"), 1.0) == float("inf")
