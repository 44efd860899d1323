"""Growing the map when the robot leaves it: grid padding, mapper and planner keep world positions."""
from __future__ import annotations

import math

import numpy as np
import pytest

from navd.grid import OCCUPIED, UNKNOWN, Grid, MapError, empty
from navd.mapper import MapperConfig, MapperError, ObjectMapper
from navd.planner import PathPlanner, PlanOk


def test_padding_keeps_the_world_in_place():
    g = Grid(np.zeros((4, 5), np.int8), 0.5, (1.0, 2.0))
    g.data[1, 2] = OCCUPIED
    p = g.padded(2, 3, 1, 0)
    assert p.shape == (7, 8) and p.origin == (-0.5, 1.0)
    assert p.cell_to_world(1 + 2, 2 + 3) == g.cell_to_world(1, 2)
    assert p.data[3, 5] == OCCUPIED and p.data[0, 0] == UNKNOWN
    assert g.growth_to_include(0.0, 2.0, 3.0, 4.0, 0.0) == (0, 2, 0, 0)     # x from 1.0 to 3.5 m
    assert g.growth_to_include(0.0, 2.0, 3.6, 4.0, 0.0) == (0, 2, 0, 1)
    assert g.growth_to_include(1.5, 2.5, 2.0, 3.0, 0.0) == (0, 0, 0, 0)
    with pytest.raises(MapError):
        g.padded(-1, 0, 0, 0)


def _scan_at(px, py, targets, n=181):
    """Ranges from (px, py, heading 0) to the nearest of some point targets per beam."""
    angles = np.linspace(-np.pi / 2, np.pi / 2, n)
    ranges = np.full(n, 8.0)
    for tx, ty in targets:
        a = np.arctan2(ty - py, tx - px)
        i = int(np.argmin(np.abs(angles - a)))
        ranges[i] = min(ranges[i], np.hypot(tx - px, ty - py))
    return ranges, angles


def test_mapper_grown_equals_mapper_built_big():
    cfg = MapperConfig.simulation()
    big = ObjectMapper((60, 60), 0.1, (-2.0, -2.0), np.zeros((60, 60), bool), cfg)
    small = ObjectMapper((30, 30), 0.1, (0.0, 0.0), np.zeros((30, 30), bool), cfg)
    inside = [(2.05, 1.05), (1.05, 2.55)]
    for k in range(12):
        r, a = _scan_at(0.5, 0.5, inside)
        big.update((0.5, 0.5, 0.0), r, a, 8.0, k)
        small.update((0.5, 0.5, 0.0), r, a, 8.0, k)
    small.grow(20, 20, 10, 10)
    assert small.shape == big.shape and small.origin == pytest.approx(big.origin)
    outside = inside + [(3.55, 0.55)]                   # beyond the old edge
    for k in range(12, 30):
        r, a = _scan_at(0.5, 0.5, outside)
        ub = big.update((0.5, 0.5, 0.0), r, a, 8.0, k)
        us = small.update((0.5, 0.5, 0.0), r, a, 8.0, k)
        assert np.array_equal(ub.added, us.added) and np.array_equal(ub.removed, us.removed)
    assert np.array_equal(big.objects, small.objects) and big.objects.any()
    assert np.array_equal(big.counts, small.counts)


def test_planner_grows_to_reach_a_goal_off_the_map():
    g = empty(5, 5, 0.1)
    p = PathPlanner(g)
    off = p.plan("g", (1.0, 1.0), (8.0, 1.0))
    assert off.kind == "goal_off_map"
    p.apply_objects(np.array([[10, 30]]), np.zeros((0, 2), int))          # an object at (3.05, 1.05)
    pads = p.growth_for([(1.0, 1.0), (8.0, 1.0)], margin=1.0, max_cells=10_000)
    assert pads == (0, 0, 0, 40)
    p.grow(*pads)
    assert p.grid.shape == (50, 90) and p.cspace.objects[10, 30]
    r = p.plan("g", (1.0, 1.0), (8.0, 1.0))
    assert isinstance(r, PlanOk) and np.allclose(r.waypoints[-1], (8.0, 1.0))
    assert p.growth_for([(100.0, 1.0)], margin=1.0, max_cells=10_000) is None   # too big: refused
    assert p.growth_for([(0.2, 0.2), (8.5, 4.8)], margin=2.0, max_cells=10_000) is None   # on the map: no growth


def test_cells_of_an_older_geometry_are_moved_not_lost():
    p = PathPlanner(empty(5, 5, 0.1))
    p.apply_objects(np.array([[10, 30]]), np.zeros((0, 2), int), version=0)
    p.grow(5, 7, 0, 0)
    assert p.version == 1 and p.cspace.objects[15, 37]
    # the mapper, still on version 0, reports the object gone: it must vanish from the grown grid
    p.apply_objects(np.zeros((0, 2), int), np.array([[10, 30]]), version=0)
    assert not p.cspace.objects.any()
    p.apply_objects(np.array([[1, 2]]), np.zeros((0, 2), int), version=1)
    assert p.cspace.objects[1, 2]
    with pytest.raises(ValueError):
        p.apply_objects(np.array([[1, 2]]), np.zeros((0, 2), int), version=3)


def test_an_update_that_grows_the_map_keeps_its_static_cells_and_its_announcement():
    """Exploration with drifting odometry: one update both grows the map (hits beyond its edge)
    and reports static cells on the old grid. Those were refused once the growth had happened, and
    the error lost the growth's announcement: the mapper and avoider waited for a geometry that
    never came, a second per scan in lockstep."""
    from navd import messages as m
    from navd.nodes.planner_node import PlannerNode
    core = PathPlanner(empty(5, 5, 0.1))
    node = PlannerNode(None, core)
    sent = []
    node._geometry_pub = type("P", (), {"put": lambda self, g: sent.append(g)})()
    upd = m.MapUpdate(stamp=1.0, version=0, added=[(10, 30)], static=[(10, 30)], off_map_hits=1,
                      off_map_box=(-0.5, 1.0, 0.2, 1.2))
    geometry, changed, _res, error, version = node._work_update(upd, None, False)
    assert geometry is not None and version == 1 and changed and error is None
    dy, dx = core.offsets[-1]
    assert dx > 0 and core.cspace.objects[10 + dy, 30 + dx] and node._static_layer()[10 + dy, 30 + dx]
    node._announce()
    assert [g.version for g in sent] == [1]
    # a bad update after a growth: the error reaches the node's boundary, the growth is announced
    bad = m.MapUpdate(stamp=2.0, version=7, static=[(1, 1)], off_map_hits=1, off_map_box=(-8.0, 1.0, -7.0, 1.2))
    with pytest.raises(ValueError, match="static cells"):
        node._work_update(bad, None, False)
    node._announce()
    assert [g.version for g in sent] == [1, 2] and core.version == 2


def test_laser_hits_seen_from_a_jumped_pose_do_not_grow_the_map():
    """One odometry outlier (780 m off): the hits seen from there are not mapped, and the planner says
    why; hits from a pose on the map grow it, at most 20 m (or max_goal_outside) beyond it at a time."""
    from navd import messages as m
    from navd.nodes.planner_node import PlannerNode
    core = PathPlanner(empty(10, 10, 0.1))
    node = PlannerNode(None, core, max_goal_outside=10.0)
    node._geometry_pub = type("P", (), {"put": lambda self, g: None})()
    jump = m.MapUpdate(stamp=1.0, version=0, off_map_hits=50, off_map_box=(781.0, 0.0, 789.0, 2.0))
    geometry, _changed, _res, error, version = node._work_update(jump, (782.0, 1.0), False)
    assert geometry is None and version == 0 and core.grid.shape == (100, 100)
    assert error is not None and "odometry jump" in error and "772.0 m beyond" in error
    near = m.MapUpdate(stamp=2.0, version=0, off_map_hits=5, off_map_box=(9.0, 2.0, 14.0, 3.0))
    geometry, _changed, _res, error, version = node._work_update(near, (9.5, 2.5), False)
    assert geometry is not None and error is None and core.grid.size_m[0] >= 14.0
    far = m.MapUpdate(stamp=3.0, version=1, off_map_hits=5, off_map_box=(10.0, 2.0, 400.0, 3.0))
    geometry, _changed, _res, error, version = node._work_update(far, (12.0, 2.5), False)
    assert geometry is not None and core.grid.size_m[0] <= 14.0 + 20.0 + 2 * node.grow_margin + 1.0


def test_the_planner_node_publishes_only_paths_its_schema_accepts():
    # A failure whose text or nearest free point no Path may carry (a map with a 1e300 m origin, 1e9 m
    # cells) must still reach the navigator with its reason: cut, the point left out, never refused.
    from navd import bus as B
    from navd import messages as m
    from navd import topics as T
    from navd.nodes.planner_node import path_message
    from navd.planner import PlanFailure
    far = Grid(np.zeros((4, 4), np.int8), 1e9, (1e300, 0.0))
    fail = PlanFailure("g" * 200, "start_blocked", f"start ({far.origin[0]:.2f}, 0.00) lies inside" + " x" * 900,
                       far.cell_to_world(0, 0))
    got = B.decode(T.PATH, B.encode(path_message(1.0, fail)))
    assert got.status == m.PathStatus.START_BLOCKED and got.nearest_free is None
    assert len(got.reason) == m.MAX_REASON and got.reason.startswith("start (1000") and got.reason.endswith("…")
    assert len(got.goal_id) == m.MAX_ID
    near = PlanFailure("g", "goal_blocked", "goal (5.00, 5.00) lies inside a wall", (5.5, 5.0))
    assert B.decode(T.PATH, B.encode(path_message(1.0, near))).nearest_free == (5.5, 5.0)    # in bounds: kept
    # an ok path's points beyond the world bound are clipped to it
    pts = np.array([[9999.0, 0.0], [10000.025, 0.0]])
    ok = PlanOk("g", pts.copy(), pts.copy(), 0.05, "goal")
    got = B.decode(T.PATH, B.encode(path_message(1.0, ok)))
    assert got.points[-1] == (m.WORLD_BOUND, 0.0) and got.waypoints[0] == (9999.0, 0.0)


def test_hits_just_beyond_a_wall_at_the_map_edge_are_the_walls_and_do_not_grow_it():
    # A closed room whose walls are the map's outermost cells: with range noise some returns pass
    # the one-cell wall and land a few mm beyond the map. They are the wall's, not the world beyond.
    from navd import messages as m
    from navd.laser import hits_outside
    from navd.nodes.common import AngleCache
    from navd.nodes.mapper_node import MapperNode
    from navd.scanfilter import wall_snap
    from services.sim.world import LaserSpec, Pose, World
    walls = np.zeros((60, 80), bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    om = ObjectMapper(walls.shape, 0.05, (0.0, 0.0), wall_snap(walls), MapperConfig.simulation())
    node = MapperNode(None, om)
    node._angles = AngleCache()
    sent: list[m.MapUpdate] = []
    node._pub = type("Pub", (), {"put": staticmethod(sent.append)})()
    through = 0
    for k in range(24):                  # the robot about the room, turned every way
        world = World(walls, 0.05, (0.0, 0.0), seed=k)
        world.add_robot("r", Pose(1.0 + 0.25 * (k % 8), 1.0 + 0.4 * (k % 3), 0.8 * k),
                        laser=LaserSpec(noise_std=0.02))
        angles = world.laser_angles("r")
        ranges = world.scan("r")
        pose = world.true_pose("r")
        scan = m.Scan(stamp=0.1 * k, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                      range_max=8.0, ranges=ranges.tolist())
        through += hits_outside((pose.x, pose.y, pose.theta), ranges, angles, 8.0, (0.0, 0.0), 0.05, walls.shape) \
            is not None
        node._scan(scan, m.Odom(stamp=0.1 * k, x=pose.x, y=pose.y, theta=pose.theta))
    assert through, "some returns did pass the wall (else this test shows nothing)"
    assert node.off_map_events == 0 and not any(u.off_map_box for u in sent)
    # what lies a cell or more beyond the wall, or beyond an edge cell that is no wall, still counts
    pose, a = (2.0, 1.5, 0.0), np.array([0.0])
    assert hits_outside(pose, np.array([2.03]), a, 8.0, (0.0, 0.0), 0.05, walls.shape, walls) is None
    assert hits_outside(pose, np.array([2.06]), a, 8.0, (0.0, 0.0), 0.05, walls.shape, walls) is not None
    open_east = walls.copy()
    open_east[:, -1] = False
    assert hits_outside(pose, np.array([2.03]), a, 8.0, (0.0, 0.0), 0.05, walls.shape, open_east) is not None


def test_readings_beyond_the_mappers_max_range_neither_map_nor_grow_the_map():
    # a forged (or through-a-window) scan of 999 m readings with range_max 1000: every bound of the
    # schema holds, and it grew a 10 m room to the 4e6-cell cap in two scans. [mapper] max_range
    # (20 m) makes such readings no returns for the map; a real hit 15 m off still grows it.
    from navd import messages as m
    from navd.nodes.common import AngleCache
    from navd.nodes.mapper_node import MapperNode
    walls = np.zeros((200, 200), bool)
    om = ObjectMapper(walls.shape, 0.05, (0.0, 0.0), walls, MapperConfig.simulation())
    node = MapperNode(None, om)
    node._angles = AngleCache()
    sent: list[m.MapUpdate] = []
    node._pub = type("Pub", (), {"put": staticmethod(sent.append)})()
    n = 4096
    odom = m.Odom(stamp=0.0, x=2.0, y=2.0, theta=0.0)
    for k in range(3):
        node._scan(m.Scan(stamp=0.1 * k, angle_min=-math.pi, angle_increment=2 * math.pi / n, range_max=1000.0,
                          ranges=[999.0] * n), odom)
    assert node.off_map_events == 0 and not any(u.off_map_box or u.added for u in sent)
    assert not om.objects.any()
    # a return 15 m off, within max_range, is the world beyond the map: it grows it
    node._scan(m.Scan(stamp=0.4, angle_min=0.0, angle_increment=0.01, range_max=1000.0, ranges=[15.0] * 3), odom)
    assert node.off_map_events == 1 and sent[-1].off_map_box is not None and sent[-1].off_map_box[2] > 16.9
    with pytest.raises(MapperError, match="max_range"):
        MapperConfig(max_range=0.0)


def test_off_map_hits_are_found_after_the_fleet_filter_left_out_a_peers_readings():
    # the filter drops the readings on a moving peer; the off-map check was then given the whole
    # scan's bearings for fewer readings (an IndexError: the scan's map update was lost)
    from navd import messages as m
    from navd.fleet import FleetConfig, FleetView, Peer
    from navd.nodes.common import AngleCache
    from navd.nodes.mapper_node import MapperNode
    om = ObjectMapper((100, 100), 0.05, (0.0, 0.0), np.zeros((100, 100), bool), MapperConfig.simulation())
    view = FleetView("r1", 0.275, FleetConfig(enabled=True), None)
    view.update_peer(Peer("r2", 3.0, 2.0, 0.0, v=0.3, radius=0.275, active=True, stamp=1.0,
                          path=np.array([[4.0, 2.0]])))
    node = MapperNode(None, om, fleet=view)
    node._angles = AngleCache()
    sent: list[m.MapUpdate] = []
    node._pub = type("Pub", (), {"put": staticmethod(sent.append)})()
    # the middle bearings hit the peer 1 m ahead; the others reach 6 m, past the 5 m map
    ranges = [6.0] * 8 + [0.73] * 5 + [6.0] * 8
    node._scan(m.Scan(stamp=1.0, angle_min=-0.5, angle_increment=0.05, range_max=8.0, ranges=ranges),
               m.Odom(stamp=1.0, x=2.0, y=2.0, theta=0.0))
    assert node.off_map_events == 1 and sent and sent[-1].off_map_box is not None
