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


def test_a_scan_stamped_ahead_of_the_wall_clock_does_not_make_the_lasers_next_scans_late():
    # a forged scan stamped 0.45 s ahead of the real stream: before, the real scans of the next
    # 0.45 s were all dropped as late (the robot steered by the forged ones alone, or stood still)
    from navd import fuzzy
    from navd.local import LocalControl
    from navd.nodes.avoider_node import AvoiderNode
    said: list[str] = []
    bus = type("Bus", (), {"report_error": staticmethod(lambda src, kind, detail, **kw: said.append(kind))})()
    node = AvoiderNode(bus, LocalControl(fuzzy.Avoider()))

    def scan(t, r=8.0):
        return m.Scan(stamp=t, angle_min=-1.0, angle_increment=0.01, range_max=8.0, ranges=[r] * 200)

    taken = []
    for t, wall, r in ((1.0, 100.0, 8.0), (1.1, 100.1, 7.9), (1.55, 100.15, 1.0),   # the forged one
                       (1.2, 100.2, 7.8), (1.3, 100.3, 7.7),                          # the laser goes on
                       (1.25, 100.35, 7.0), (1.3, 100.4, 7.7)):                       # late, repeated
        s = scan(t, r)
        if not node._late(s):
            node._drove(s, wall)
            taken.append(t)
    assert taken == [1.0, 1.1, 1.55, 1.2, 1.3]
    assert said == ["late", "late"] and node.late_scans == 2
    # a simulator whose stamps run faster than the wall (lockstep, with a real-time daemon) leaves
    # the reference behind; when it restarts, its first scans are a new source, not late
    fast = AvoiderNode(bus, LocalControl(fuzzy.Avoider()))
    for k in range(80):
        fast._drove(scan(0.1 * k), 200.0 + 0.003 * k)
    assert fast._late_ref[0] < 0.5 and not fast._late(scan(0.05)) and not fast._late(scan(0.3))
    # in lockstep the stamps are the simulator's and the reference is the newest stamp
    lock = AvoiderNode(bus, LocalControl(fuzzy.Avoider()), lockstep=True)
    lock._drove(scan(5.0), 0.0)
    assert lock._late(scan(4.9)) and not lock._late(scan(5.1))
