import math

import numpy as np
import pytest

from navd.scanfilter import KnownWalls


def _room():
    walls = np.zeros((100, 100), bool)
    walls[:, 60] = True            # a wall at x = 6.0-6.1 m (0.1 m cells)
    return KnownWalls(walls, 0.1, (0.0, 0.0), keep_within=0.31)


def test_readings_on_known_walls_are_expected_unless_close():
    kw = _room()
    angles = np.array([0.0, 0.0, math.pi / 2])
    # robot at x = 5.5 facing the wall: it is 0.5 m away -> expected; a box at 0.3 m is not on the wall
    exp = kw.expected((5.5, 5.0, 0.0), np.array([0.5, 0.3, 2.0]), angles)
    assert exp.tolist() == [True, False, False]
    # the same wall 0.25 m away is inside keep_within: a threat, not expected
    assert kw.expected((5.75, 5.0, 0.0), np.array([0.25]), np.array([0.0])).tolist() == [False]


def test_no_returns_and_off_map_are_not_expected():
    kw = _room()
    exp = kw.expected((5.5, 5.0, 0.0), np.array([np.inf, np.nan, 50.0]), np.zeros(3))
    assert not exp.any()


def test_recentre_a_laser_mounted_ahead():
    from navd.scanfilter import recentre
    r, a = recentre(np.array([1.0, 1.0, np.inf]), np.array([0.0, math.pi / 2, 0.3]), 0.2)
    assert r[0] == pytest.approx(1.2) and a[0] == pytest.approx(0.0)
    assert r[1] == pytest.approx(math.hypot(0.2, 1.0)) and a[1] == pytest.approx(math.atan2(1.0, 0.2))
    assert np.isinf(r[2]) and a[2] == 0.3
    same = recentre(np.array([2.0]), np.array([0.1]), 0.0)
    assert same[0][0] == 2.0 and same[1][0] == 0.1


def test_laser_pose_ahead_of_the_centre():
    from navd.scanfilter import laser_pose
    assert laser_pose((1.0, 2.0, math.pi / 2), 0.2) == pytest.approx((1.0, 2.2, math.pi / 2))
    assert laser_pose((1.0, 2.0, 0.3), 0.0) == (1.0, 2.0, 0.3)


def test_learned_objects_are_expected_once_reported_and_no_longer_after_removal():
    kw = KnownWalls(np.zeros((40, 40), bool), 0.1, (0.0, 0.0), keep_within=0.3)
    pose, r, a = (1.05, 2.05, 0.0), np.array([1.0]), np.array([0.0])      # a hit at (2.05, 2.05): cell (20, 20)
    assert not kw.expected(pose, r, a)[0]
    kw.update_objects([(20, 21)], [])                                        # a neighbour: within the one-cell snap
    assert kw.expected(pose, r, a)[0]
    assert not kw.expected(pose, np.array([0.25]), a)[0]                     # ... unless nearer than keep_within
    kw.update_objects([], [(20, 21), (5, 5)])                                 # removing one never added: no effect
    assert not kw.expected(pose, r, a)[0] and kw.cover.min() == 0
    KnownWalls(np.zeros((4, 4), bool), 0.1, (0.0, 0.0), 0.3, objects=False).update_objects([(1, 1)], [])


def test_learned_objects_follow_map_growth_and_old_versions_shift():
    kw = KnownWalls(np.zeros((20, 20), bool), 0.1, (0.0, 0.0), keep_within=0.3)
    kw.grow(5, 3, 0, 0)                                   # 5 rows below, 3 columns left
    assert kw.version == 1 and kw.walls.shape == (25, 23) and kw.origin == pytest.approx((-0.3, -0.5))
    kw.update_objects([(10, 10)], [], version=0)          # a cell of the old geometry ...
    assert kw.objects[15, 13]                             # ... lands where it is now
    with pytest.raises(ValueError):
        kw.update_objects([(1, 1)], [], version=2)


def test_points_near_gives_walls_and_objects_beside_and_behind_only():
    walls = np.zeros((40, 40), bool)
    walls[20, 25] = True                                  # 0.5 m ahead of the robot at (2.05, 2.05)
    walls[20, 15] = True                                  # 0.5 m behind
    kw = KnownWalls(walls, 0.1, (0.0, 0.0), keep_within=0.3)
    kw.update_objects([(25, 20)], [])                     # 0.5 m to the left (an object)
    pts = kw.points_near((2.05, 2.05, 0.0), 1.0, math.radians(85.0))
    got = {(round(x, 2), round(y, 2)) for x, y in pts}
    assert got == {(-0.5, 0.0), (0.0, 0.5)}               # the one ahead is the laser's business
    assert len(kw.points_near((2.05, 2.05, 0.0), 0.3, 0.0)) == 0


def _points_near_reference(kw, pose, reach, min_bearing):
    """The vectorised numpy form the kernel replaced: same cells, same order."""
    res = kw.resolution
    h, w = kw.walls.shape
    cx, cy, rc = (pose[0] - kw.origin[0]) / res, (pose[1] - kw.origin[1]) / res, reach / res
    y0, y1 = max(0, int(cy - rc) - 1), min(h, int(cy + rc) + 2)
    x0, x1 = max(0, int(cx - rc) - 1), min(w, int(cx + rc) + 2)
    if y0 >= y1 or x0 >= x1:
        return np.zeros((0, 2))
    iy, ix = np.nonzero(kw.walls[y0:y1, x0:x1] | kw.objects[y0:y1, x0:x1])
    dx = kw.origin[0] + (ix + x0 + 0.5) * res - pose[0]
    dy = kw.origin[1] + (iy + y0 + 0.5) * res - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    d = np.hypot(lx, ly)
    keep = (d <= reach) & (np.abs(np.arctan2(ly, lx)) >= min_bearing) & (d > 0)
    return np.stack([lx[keep], ly[keep]], axis=1)


def test_points_near_kernel_matches_the_numpy_form_on_random_maps():
    rng = np.random.default_rng(7)
    for _ in range(200):
        walls = rng.random((30, 40)) < 0.15
        kw = KnownWalls(walls, 0.05, (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1))), keep_within=0.1)
        kw.update_objects(np.argwhere(rng.random((30, 40)) < 0.05), [])
        pose = (float(rng.uniform(-1.5, 3.5)), float(rng.uniform(-1.5, 2.5)), float(rng.uniform(-4, 4)))
        reach, bearing = float(rng.uniform(0.0, 1.2)), float(rng.uniform(0.0, 3.2))
        got = kw.points_near(pose, reach, bearing)
        want = _points_near_reference(kw, pose, reach, bearing)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
