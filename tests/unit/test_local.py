"""The per-scan control step (navd.local.LocalControl), as the avoider node and the benchmarks call it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navd import guard
from navd.dwa import TrajectoryConfig, TrajectoryController
from navd.fuzzy import Avoider
from navd.local import LocalAnswer, LocalControl, PathWindow, to_robot_frame
from navd.navigator import AvoidInput
from navd.robot import RobotGeometry
from navd.scanfilter import KnownWalls, wall_snap

ANGLES = np.radians(np.linspace(-90.0, 90.0, 181))
RES = 0.05


def wall_grid(x_wall: float, size: int = 120) -> np.ndarray:
    """A wall across the grid at x = x_wall m (cells of RES, origin 0)."""
    g = np.zeros((size, size), bool)
    g[:, int(x_wall / RES)] = True
    return g


def scan_of_wall(pose, x_wall: float) -> np.ndarray:
    """Ranges from `pose` (laser at the centre) to a wall at x = x_wall, 8 m where it is not seen."""
    t = pose[2] + ANGLES
    c = np.cos(t)
    with np.errstate(divide="ignore"):
        r = np.where(c > 1e-6, (x_wall - pose[0]) / c, np.inf)
    return np.where(r < 8.0, r, 8.0)


def test_wall_snap_is_one_cell():
    w = np.zeros((5, 5), bool)
    w[2, 2] = True
    snapped = wall_snap(w)
    assert snapped.sum() == 9 and snapped[1:4, 1:4].all()
    assert not wall_snap(np.zeros((3, 3), bool)).any()


def test_fuzzy_ignores_a_known_wall_beside_the_robot_and_the_guard_counts_every_reading():
    pose = (2.0, 3.0, 0.0)
    y_wall = 3.45                                              # a corridor wall 0.45 m to the left, in the prior
    t = pose[2] + ANGLES
    s = np.sin(t)
    with np.errstate(divide="ignore"):
        ranges = np.where(s > 1e-6, (y_wall - pose[1]) / s, np.inf)
    ranges = np.where(ranges < 8.0, ranges, 8.0)
    walls = np.zeros((120, 120), bool)
    walls[int(y_wall / RES), :] = True
    known = KnownWalls(walls, RES, (0.0, 0.0), keep_within=0.31)
    target = ("g", 4.0, 3.0)
    a_blind = LocalControl(Avoider()).step(ranges, ANGLES, pose, target=target)
    a_known = LocalControl(Avoider(), known_walls=known).step(ranges, ANGLES, pose, target=target)
    assert a_blind.active and not a_known.active               # the known wall is not an obstacle to avoid
    # the guard counts every reading: the same cap with and without the filter
    assert a_known.v_limit == pytest.approx(a_blind.v_limit)
    assert a_known.v_limit == pytest.approx(guard.limit(ranges, ANGLES, 0.275, guard.GuardConfig()))
    assert isinstance(a_known, AvoidInput) and a_known.controller == "fuzzy"


def test_a_known_wall_in_the_robots_way_is_still_avoided():
    pose = (2.0, 3.0, 0.0)
    ranges = scan_of_wall(pose, 2.5)                           # a prior wall 0.5 m ahead: in the way
    known = KnownWalls(wall_grid(2.5), RES, (0.0, 0.0), keep_within=0.31)
    a = LocalControl(Avoider(), known_walls=known).step(ranges, ANGLES, pose, target=("g", 4.0, 3.0))
    assert a.active and a.nearest == pytest.approx(0.5)


def test_readings_are_recentred_by_the_laser_offset():
    pose = (2.0, 3.0, 0.0)
    ranges = np.full(ANGLES.shape, 8.0)
    ranges[90] = 0.25                                          # straight ahead of the laser
    plain = LocalControl(Avoider()).step(ranges, ANGLES, pose, target=("g", 4.0, 3.0))
    ahead = LocalControl(Avoider(), RobotGeometry(laser_offset=0.2)).step(ranges, ANGLES, pose,
                                                                          target=("g", 4.0, 3.0))
    assert plain.nearest == pytest.approx(0.25) and ahead.nearest == pytest.approx(0.45)


def test_trajectory_controller_follows_the_path_of_the_target_goal_only():
    pose = (1.0, 1.0, 0.0)
    ranges = np.full(ANGLES.shape, 8.0)
    ctl = LocalControl(Avoider(), controller=TrajectoryController(TrajectoryConfig()))
    path = PathWindow.from_points([(1.0 + 0.1 * k, 1.0) for k in range(30)], [(4.0, 1.0)], "g")
    a = ctl.step(ranges, ANGLES, pose, 0.2, 0.0, ("g", 4.0, 1.0), path)
    assert a.active and a.ok and a.controller == "dwa" and a.v > 0.1 and abs(a.w) < 0.2
    assert a.v_limit == math.inf                               # its own guard
    other = ctl.step(ranges, ANGLES, pose, 0.2, 0.0, ("h", 4.0, 1.0), path)   # a path of another goal
    assert not other.active and not other.ok and other.v == 0.0
    assert not ctl.step(ranges, ANGLES, None, target=("g", 4.0, 1.0), path=path).active   # no pose yet
    # inactive, the navigator's follower drives: the guard's cap on every reading still holds it (a
    # forged target or path of another goal, where the bus is open, must not mean driving blind)
    assert other.v_limit > 1.0                                  # nothing near ahead
    near = np.where(np.abs(ANGLES) < 0.2, 0.45, 8.0)            # someone 0.45 m ahead
    off = ctl.step(near, ANGLES, pose, 0.2, 0.0, ("h", 4.0, 1.0), path)
    assert not off.active and off.v_limit < 0.3 and abs(off.nearest - 0.45) < 1e-9   # stops in time
    assert off.v_limit == guard.limit(near, ANGLES, 0.275, guard.GuardConfig())


def test_trajectory_controller_brakes_for_a_wall_across_the_path():
    pose = (1.0, 1.0, 0.0)
    ctl = LocalControl(Avoider(), controller=TrajectoryController(TrajectoryConfig()))
    path = PathWindow.from_points([(1.0 + 0.1 * k, 1.0) for k in range(30)], [(4.0, 1.0)], "g")
    free = ctl.step(np.full(ANGLES.shape, 8.0), ANGLES, pose, 0.3, 0.0, ("g", 4.0, 1.0), path)
    walled = ctl.step(scan_of_wall(pose, 1.45), ANGLES, pose, 0.3, 0.0, ("g", 4.0, 1.0), path)
    assert walled.v < free.v and walled.nearest == pytest.approx(0.45, abs=1e-6)


def test_answer_and_frames():
    assert to_robot_frame((1.0, 1.0, math.pi / 2), 1.0, 2.0) == pytest.approx((1.0, 0.0))
    a = LocalAnswer(v=0.1, w=0.0, active=False, nearest=math.inf)
    assert isinstance(a, AvoidInput) and a.ok and a.v_limit == math.inf
    assert PathWindow.from_points([], [], "g") is None
    assert PathWindow.from_points([(0.0, 0.0), (math.nan, 1.0)], [(1.0, 1.0)], "g") is None


def _ahead_reference(w: PathWindow, pose, reach):
    """The vectorised numpy form the kernel replaced (the index it moves to, too)."""
    pts, lo = w.points, w.index
    hi = min(len(pts), lo + 400)
    d = np.hypot(pts[lo:hi, 0] - pose[0], pts[lo:hi, 1] - pose[1])
    i = lo + int(np.argmin(d))
    if d.min() > 1.0:
        i = int(np.argmin(np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1])))
    end = int(np.searchsorted(-w.tail, -(w.tail[i] - reach), side="right"))
    seg = pts[i:max(end, i + 1) + 1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = seg[:, 0] - pose[0], seg[:, 1] - pose[1]
    return (np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1),
            float(w.tail[i] + math.hypot(pts[i, 0] - pose[0], pts[i, 1] - pose[1])), i)


def test_path_window_kernel_matches_the_numpy_form_along_random_paths():
    rng = np.random.default_rng(3)
    for _ in range(60):
        n = int(rng.integers(1, 900))
        pts = np.cumsum(rng.normal(0.0, 0.03, (n, 2)), axis=0) + rng.uniform(-2, 2, 2)
        a, b = PathWindow(pts.copy(), "g"), PathWindow(pts.copy(), "g")
        for _ in range(15):                  # a robot near the path, and now and then far off it
            k = int(rng.integers(0, n))
            pose = (float(pts[k, 0] + rng.normal(0, 0.3 if rng.random() < 0.8 else 3.0)),
                    float(pts[k, 1] + rng.normal(0, 0.3)), float(rng.uniform(-4, 4)))
            reach = float(rng.uniform(0.0, 4.0))
            want, left_want, i = _ahead_reference(b, pose, reach)
            b.index = i
            got, left = a.ahead(pose, reach)
            assert a.index == b.index
            assert left == pytest.approx(left_want, abs=1e-12)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_path_window_keeps_its_place_for_a_pose_that_is_not_finite():
    w = PathWindow(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), "g")
    w.ahead((1.9, 0.0, 0.0), 1.0)
    pts, left = w.ahead((math.nan, 0.0, 0.0), 1.0)
    assert w.index == 2 and len(pts) == 1 and math.isnan(left)
