import math

import numpy as np
import pytest

from navd.guard import GuardConfig, free_run, limit, speed_limit


def test_free_run_of_a_wall_ahead_and_beside():
    angles = np.radians(np.arange(-90, 91, 1.0))
    # a wall 1 m ahead, perpendicular to the heading: ranges 1/cos(a)
    with np.errstate(divide="ignore"):
        ranges = np.where(np.abs(angles) < math.radians(80), 1.0 / np.cos(angles), np.inf)
    assert free_run(ranges, angles, 0.3) == pytest.approx(0.7, abs=1e-9)   # the disc front touches first
    # a single post 1 m ahead and 0.2 m to the left
    r, a = math.hypot(1.0, 0.2), math.atan2(0.2, 1.0)
    assert free_run(np.array([r]), np.array([a]), 0.3) == pytest.approx(1.0 - math.sqrt(0.09 - 0.04))
    # beside the corridor or behind: nothing limits
    assert free_run(np.array([1.0, 2.0]), np.array([math.pi / 2, math.pi]), 0.3) == math.inf


def test_speed_limit_stops_in_the_free_run():
    cfg = GuardConfig(brake_decel=0.3, latency=0.15)
    for d in (0.0, 0.05, 0.2, 1.0, 3.0):
        v = speed_limit(d, cfg)
        assert v * cfg.latency + v * v / (2 * cfg.brake_decel) == pytest.approx(d, abs=1e-9)
    assert speed_limit(0.0, cfg) == 0.0
    assert math.isinf(limit(np.array([0.1]), np.array([0.0]), 0.275, GuardConfig(enabled=False)))


def test_bad_guard_config():
    with pytest.raises(ValueError):
        GuardConfig(brake_decel=0.0)
    with pytest.raises(ValueError):
        GuardConfig(margin=-1)


def test_in_way_marks_exactly_what_the_guard_brakes_for():
    from navd.guard import in_way
    cfg = GuardConfig(margin=0.05, brake_decel=0.3, latency=0.15)
    r = np.array([0.4, 0.4, 2.0, 0.4, np.inf])
    a = np.array([0.0, math.radians(80), 0.0, math.radians(-5), 0.0])
    got = in_way(r, a, 0.275, cfg, speed=0.3)
    # ahead and near: yes; beside (outside the corridor): no; ahead but far beyond stopping: no; no return: no
    assert got.tolist() == [True, False, False, True, False]
    # at rest the stopping distance is the margin alone: 0.4 m (0.075 m of run) is no longer in the way,
    # 0.36 m (0.035 m of run) still is
    assert in_way(np.array([0.4, 0.36]), np.zeros(2), 0.275, cfg, speed=0.0).tolist() == [False, True]
