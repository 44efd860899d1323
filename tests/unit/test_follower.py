"""The path follower on its own (navd/follower.py) and the laser geometry (navd/laser.py), split
out of the navigator and the scan filter: the same functions the navigator and nodes use."""

import math

import numpy as np
import pytest

from navd import follower, laser, navigator, scanfilter
from navd.navigator import NavigatorConfig

CFG = NavigatorConfig()
WPS = ((1.0, 0.0), (2.0, 0.0), (2.0, 2.0))


def test_the_navigator_follows_with_the_follower():
    tails = follower.tails(WPS)
    assert tails == pytest.approx((3.0, 2.0, 0.0))
    for pose in [(0.0, 0.0, 0.0), (1.1, 0.2, 0.3), (2.0, 1.0, math.pi / 2), (0.0, 0.0, math.pi)]:
        v, w, idx, remaining = follower.step(pose, WPS, 0, CFG, tails)
        assert navigator.follow(pose, np.array(WPS), 0, CFG) == (v, w, idx)
        assert 0.0 <= v <= CFG.cruise_speed and abs(w) <= CFG.max_turn_rate
        assert remaining >= 0.0
    assert navigator.path_length is follower.path_length
    assert follower.path_length(WPS, (0.0, 0.0)) == pytest.approx(4.0)


def test_turns_in_place_when_the_carrot_is_behind():
    v, w, _, _ = follower.step((0.0, 0.0, math.pi), WPS, 0, CFG, follower.tails(WPS))
    assert v == 0.0 and abs(w) == CFG.max_turn_rate


def test_wrap_and_clamp():
    assert follower.wrap(3 * math.pi) == pytest.approx(-math.pi)
    assert follower.clamp(5.0, -1.0, 1.0) == 1.0 and follower.clamp(-5.0, -1.0, 1.0) == -1.0


def test_laser_geometry_is_one_module_reexported_by_the_scan_filter():
    assert scanfilter.recentre is laser.recentre and scanfilter.laser_pose is laser.laser_pose
    x, y, th = laser.laser_pose((1.0, 2.0, math.pi / 2), 0.16)
    assert (x, y, th) == pytest.approx((1.0, 2.16, math.pi / 2))
    r, a = laser.recentre(np.array([1.0, np.inf]), np.array([0.0, 0.5]), 0.16)
    assert r[0] == pytest.approx(1.16) and a[0] == 0.0 and r[1] == np.inf and a[1] == 0.5
