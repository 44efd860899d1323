"""navd.scanfilter.BlindWatch: a laser that returns nothing where the given map has walls is blind
(a dead or covered LMS200 sends all no-returns, which no single scan's bounds tell from open space)."""
from __future__ import annotations

import numpy as np

from navd.scanfilter import BlindWatch
from services.sim.service import WorldSpec, build_world

RES = 0.05


def _room(walls: bool = True):
    occ = np.zeros((120, 120), dtype=bool)          # 6 m x 6 m
    if walls:
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    world = build_world(WorldSpec(occupied=occ, resolution=RES, origin=(0.0, 0.0), start=(3.0, 3.0, 0.3), seed=1))
    return occ, world


def _update(bw, occ, world, ranges):
    pose = world.odom("r1")[0]
    return bw.update(occ, RES, (0.0, 0.0), (pose.x, pose.y, pose.theta), np.asarray(ranges),
                     world.laser_angles("r1"), 8.0)


def test_a_laser_that_sees_the_walls_is_not_blind():
    occ, world = _room()
    bw = BlindWatch()
    assert all(_update(bw, occ, world, world.scan("r1")) is None for _ in range(20))


def test_a_laser_with_no_return_where_walls_are_is_blind_within_a_few_scans_and_recovers():
    occ, world = _room()
    bw = BlindWatch()
    for _ in range(10):
        _update(bw, occ, world, world.scan("r1"))
    dead = np.full(len(world.laser_angles("r1")), 8.0)
    whys = [_update(bw, occ, world, dead) for _ in range(12)]
    assert whys[-1] is not None and "looks blind" in whys[-1]
    assert whys.index(next(w for w in whys if w is not None)) <= 10
    back = [_update(bw, occ, world, world.scan("r1")) for _ in range(3)]
    assert back[-1] is None


def test_something_in_front_of_the_walls_or_no_walls_at_all_is_not_blindness():
    occ, world = _room()
    bw = BlindWatch()
    near = np.full(len(world.laser_angles("r1")), 0.5)     # a person, a box: returns, nearer
    assert all(_update(bw, occ, world, near) is None for _ in range(20))
    occ2, world2 = _room(walls=False)                        # an exploration: the map expects nothing
    bw2 = BlindWatch()
    dead = np.full(len(world2.laser_angles("r1")), 8.0)
    assert all(_update(bw2, occ2, world2, dead) is None for _ in range(20))
