"""One robot geometry: built once from [robot], the same value in every consumer and the
simulated body."""

import dataclasses
import math

import numpy as np
import pytest

from navd import config as C
from navd.fuzzy import Avoider
from navd.grid import empty
from navd.localiser import Localiser
from navd.planner import PathPlanner
from navd.robot import PIONEER, RobotGeometry, RobotGeometryError
from services.sim.world import Pose, RobotSpec, World, WorldError


def test_the_papers_robot_is_the_default():
    assert (PIONEER.radius, PIONEER.safety, PIONEER.laser_offset) == (0.275, 0.07, 0.0)
    assert PIONEER.inflation == pytest.approx(0.345)
    assert dataclasses.asdict(C.from_dict({}).geometry()) == dataclasses.asdict(PIONEER)


def test_config_builds_it_from_the_robot_table():
    cfg = C.from_dict({"robot": {"radius": 0.33, "safety": 0.03, "laser_offset": 0.16, "v_max": 2.0,
                                 "a_max": 2.0}, "navigator": {"cruise_speed": 1.0}})
    g = cfg.geometry()
    assert isinstance(g, RobotGeometry)
    assert (g.radius, g.safety, g.laser_offset, g.v_max, g.a_max) == (0.33, 0.03, 0.16, 2.0, 2.0)


@pytest.mark.parametrize("kw, field", [({"radius": 0.0}, "radius"), ({"safety": -0.1}, "safety"),
                                       ({"laser_offset": 1.5}, "laser_offset"), ({"v_max": math.nan}, "v_max"),
                                       ({"alpha_max": math.inf}, "alpha_max")])
def test_a_geometry_no_robot_has_is_refused(kw, field):
    with pytest.raises(RobotGeometryError, match=field):
        RobotGeometry(**kw)
    with pytest.raises(WorldError, match=field):     # the simulated body, as the world's own error
        RobotSpec(**kw)


def test_every_consumer_takes_the_one_value():
    g = RobotGeometry(radius=0.2, safety=0.05, laser_offset=0.1)
    grid = empty(4.0, 4.0, 0.05)
    planner = PathPlanner(grid, geometry=g)
    assert planner.geometry is g
    assert (planner.cspace.robot_radius, planner.cspace.safety) == (0.2, 0.05)
    assert Avoider(geometry=g).window == pytest.approx(0.4)          # 2R
    assert Localiser(grid.occupied(), grid.resolution, grid.origin, geometry=g).laser_offset == 0.1
    tc = C.from_dict({}).controller.trajectory_config(g)
    assert (tc.radius, tc.safety) == (0.2, 0.05)


def test_the_simulated_body_is_a_robot_geometry():
    w = World(np.zeros((80, 80), bool), 0.05, (0.0, 0.0))
    g = RobotGeometry(radius=0.4)
    w.add_robot("r1", Pose(2.0, 2.0, 0.0), spec=g)     # any RobotGeometry, not a fixed 0.275 m disc
    assert w._robot("r1").spec.radius == 0.4
