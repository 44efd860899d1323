"""The avoider node's view of the path for the trajectory controller (navd.local.PathWindow, made by navd.nodes.avoider_node.path_window)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navd import messages as m
from navd.nodes.avoider_node import path_window


def _path(points, waypoints, goal_id="g"):
    return m.Path(stamp=0.0, goal_id=goal_id, status="ok", waypoints=waypoints, points=points, cost=1.0)


def test_window_ends_on_the_goal_and_is_in_the_robot_frame():
    pts = [(x * 0.1, 0.0) for x in range(31)]                       # 0 .. 3 m along x
    w = path_window(_path(pts, [(1.5, 0.0), (3.2, 0.0)]))
    assert w is not None and tuple(w.points[-1]) == (3.2, 0.0)      # the exact goal appended
    local, left = w.ahead((1.0, 0.1, math.pi / 2), reach=0.5)      # facing +y, 0.1 m left of the path
    # the robot's nearest point is (1.0, 0); ahead along the path is to the robot's right (-y local)
    assert local[0] == pytest.approx((-0.1, 0.0), abs=1e-9)
    assert np.all(np.diff(local[:, 1]) < 0) and len(local) <= 8
    assert left == pytest.approx(2.2 + 0.1, abs=1e-9)              # 2.2 m of path + 0.1 m to reach it


def test_window_follows_the_robot_and_refinds_it_after_a_jump():
    pts = [(x * 0.1, 0.0) for x in range(101)]
    w = path_window(_path(pts, [(10.0, 0.0)]))
    w.ahead((2.0, 0.0, 0.0), 1.0)
    assert w.index == 20
    w.ahead((9.0, 0.0, 0.0), 1.0)          # beyond the forward search: the whole path is searched
    assert w.index == 90
    assert path_window(_path([], [])) is None            # nothing to follow
