"""The planning service's pure core: typed failures in metres, incremental map changes, replan rules."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from navd.grid import FREE, OCCUPIED, Grid, empty
from navd.planner import PathPlanner, PlanFailure, PlanOk, exit_cell
from navd.relax import Clearance, RelaxConfig, relax, waypoints


def room(res=0.1) -> Grid:
    g = empty(10, 10, res)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    n = int(5 / res)
    g.data[:, n] = OCCUPIED                  # a wall at x = 5 m ...
    g.data[int(4 / res):int(5 / res), n] = FREE   # ... with a 1 m door at y 4-5
    return g


@pytest.mark.parametrize("relaxed", [False, True])
def test_plan_through_the_door(relaxed):
    p = PathPlanner(room(), relax=RelaxConfig(enabled=relaxed))
    r = p.plan("g", (2.0, 2.0), (8.0, 2.0))
    assert isinstance(r, PlanOk)
    assert np.allclose(r.waypoints[-1], (8.0, 2.0))
    # the path must pass the door: some point with x ~ 5 and y in the door
    pts = r.points
    door = pts[np.abs(pts[:, 0] - 5.0) < 0.1]
    assert len(door) and np.all((door[:, 1] > 4.0) & (door[:, 1] < 5.0))
    # every leg between waypoints stays out of the c-space
    legs = np.vstack([[2.0, 2.0], r.waypoints])
    for a, b in zip(legs[:-1], legs[1:]):
        for t in np.linspace(0, 1, 50):
            x, y = a + t * (b - a)
            cell = p.grid.world_to_cell(x, y)
            if relaxed:
                assert not p.cspace.blocked[cell], (a, b, t)
    assert r.cost > 6.0


def test_typed_failures_in_metres():
    p = PathPlanner(room())
    assert p.plan("g", (-1.0, 2.0), (8.0, 2.0)).kind == "start_off_map"
    assert p.plan("g", (2.0, 2.0), (18.0, 2.0)).kind == "goal_off_map"
    e = p.plan("g", (2.0, 2.0), (5.0, 2.0))
    assert isinstance(e, PlanFailure) and e.kind == "goal_blocked" and "wall" in e.reason
    assert e.nearest_free is not None and abs(e.nearest_free[0] - 5.0) > 0.3
    e = p.plan("g", (5.05, 2.0), (8.0, 2.0))
    assert e.kind == "start_blocked" and e.nearest_free is not None
    g = room()
    g.data[int(4 / 0.1):int(5 / 0.1), 50] = OCCUPIED     # close the door
    e = PathPlanner(g).plan("g", (2.0, 2.0), (8.0, 2.0))
    assert e.kind == "no_path"


def test_a_goal_in_a_wall_gets_a_nearest_free_point_on_the_robots_side():
    # a closed room inside a larger free map: a goal on its wall must not suggest a point outside,
    # which the robot can never reach, however near to the goal it is
    g = empty(12, 12, 0.1)
    g.data[20, 20:102] = g.data[100, 20:102] = OCCUPIED       # a room 2..10 m
    g.data[20:101, 20] = OCCUPIED
    g.data[20:101, 100:102] = OCCUPIED                          # the east wall 2 cells thick
    p = PathPlanner(g)
    e = p.plan("g", (5.0, 5.0), (10.15, 6.0))                  # in its outer cell: outside is nearer
    assert isinstance(e, PlanFailure) and e.kind == "goal_blocked" and e.nearest_free is not None
    x, y = e.nearest_free
    assert 2.0 < x < 10.0 and 2.0 < y < 10.0, e.nearest_free
    assert abs(y - 6.0) < 0.2 and x > 9.0                       # the nearest point inside the room
    assert isinstance(p.plan("g", (5.0, 5.0), (x, y)), PlanOk)   # and one that can be reached


def test_a_first_plan_leaves_a_walls_thickening_unless_the_body_is_in_the_wall():
    # A robot 1.5 cm clear of a wall (x 0..0.1 m) stands in its thickening (0.275 + 0.07 m): a goal's
    # first plan leaves it, away from the wall, instead of start_blocked for every goal for good.
    g = empty(6, 6, 0.05)
    g.data[:, :2] = OCCUPIED
    p = PathPlanner(g)
    start = (0.39, 3.0)
    assert p.cspace.wall_zone[g.world_to_cell(*start)]
    for goal in [(2.0, 3.0), (0.8, 3.0), (3.0, 5.0)]:
        r = p.plan("g", start, goal, reason="goal")
        assert isinstance(r, PlanOk), r
        assert np.allclose(r.points[0], g.cell_to_world(*g.world_to_cell(*start)))
        assert r.points[1][0] > r.points[0][0], "the first step leaves the wall, never deeper in"
        assert not p.cspace.walls[tuple(np.asarray([g.world_to_cell(x, y) for x, y in r.points]).T)].any()
    # the body itself 1.5 cm into the wall (x 0.36: its edge at 0.085): refused, with where to go
    e = p.plan("g", (0.36, 3.0), (2.0, 3.0), reason="goal")
    assert isinstance(e, PlanFailure) and e.kind == "start_blocked" and "body into a wall" in e.reason
    assert e.nearest_free is not None and e.nearest_free[0] > 0.4
    # under way (a replan), the same start leaves as before
    assert isinstance(p.plan("g", (0.36, 3.0), (2.0, 3.0), reason="blocked"), PlanOk)


def test_blocked_path_replans_and_hysteresis_keeps_the_current_one():
    p = PathPlanner(room(), relax=RelaxConfig(enabled=False), hysteresis=0.8)
    first = p.plan("g", (2.0, 4.5), (8.0, 4.5))
    assert isinstance(first, PlanOk)
    assert p.check((2.0, 4.5)) is None                    # nothing changed
    # an object appears on the path, right in front of the robot
    box = np.array([[iy, ix] for iy in range(43, 48) for ix in range(30, 33)])
    p.apply_objects(box, np.zeros((0, 2), int))
    assert p.path_blocked((2.0, 4.5))
    new = p.check((2.0, 4.5))
    assert isinstance(new, PlanOk) and new.reason == "blocked"
    assert not p.path_blocked((2.0, 4.5))
    # it vanishes: the detour is only a little longer than the straight line, so it is kept
    p.apply_objects(np.zeros((0, 2), int), box)
    assert p.check((2.0, 4.5)) is None


def test_replan_from_inside_object_thickening_starts_at_nearest_free():
    p = PathPlanner(room())
    p.plan("g", (2.0, 2.0), (8.0, 2.0))
    p.apply_objects(np.array([[20, 23]]), np.zeros((0, 2), int))      # an object 0.25 m from the robot
    r = p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="avoided")
    assert isinstance(r, PlanOk)
    assert np.allclose(r.points[0], (2.05, 2.05))                     # the robot's own cell first
    # It leaves the thickening where the way on is shortest, not by the nearest free cell: that one
    # lies west, behind the robot, and the path from it would turn on itself and come back past
    # the robot (the local controller would then face both ways at once).
    assert r.points[1][0] >= 2.05 and r.points[1][1] > 2.05
    away = np.hypot(*(r.points - r.points[0]).T)
    assert np.all(np.diff(away[:6]) > 0), "the path moves away from the start from its first step"
    assert r.cost < 8.2                # the nearest free cell's way: 8.22 m


def test_the_way_out_of_the_thickening_skips_a_dead_pocket_and_never_crosses_a_wall():
    # exit_cell on a hand-made field: the start (5, 5) is blocked; the nearest free cell (5, 3)
    # is a pocket with no way to the goal (field inf), so leaving by it would end no_path.
    field = np.full((11, 11), np.inf)
    field[5, 3] = np.inf                       # free, but walled off from the goal
    field[5, 8] = 4.0                          # 3 cells east, the way on
    field[8, 5] = 6.0                          # 3 cells north, a longer way on
    cs = SimpleNamespace(walls=np.zeros((11, 11), bool), objects=np.zeros((11, 11), bool), radius_cells=3.0)
    assert exit_cell(field, cs, (5, 5), (5, 3)) == (5, 8)
    cs.walls[5, 7] = True                      # a wall cell between the robot and that one
    assert exit_cell(field, cs, (5, 5), (5, 3)) == (8, 5)
    cs.objects[7, 5] = True                    # and an object toward the other: nothing else is open
    assert exit_cell(field, cs, (5, 5), (5, 3)) == (5, 3)      # the nearest free cell, as before
    # No wall cell in the way, but the way east passes nearer an object (at (3, 8): 2 cells from
    # (5, 7)) than the start is (3.6 cells): that cuts through the thickening, so north it is.
    cs = SimpleNamespace(walls=np.zeros((11, 11), bool), objects=np.zeros((11, 11), bool), radius_cells=3.0)
    cs.objects[3, 8] = True
    assert exit_cell(field, cs, (5, 5), (5, 3)) == (8, 5)

def test_relax_moves_away_never_closer():
    g = room(0.05)
    p = PathPlanner(g)
    blocked = p.cspace.blocked
    cl = Clearance(blocked)
    r = p.plan("g", (2.0, 2.0), (8.0, 7.0))
    cells = np.asarray([g.world_to_cell(x, y) for x, y in r.points])
    relaxed = relax(cells, cl, g.resolution, RelaxConfig())
    before, after = cl.sample(cells.astype(float)), cl.sample(relaxed)
    comfort = RelaxConfig().comfort / g.resolution
    assert np.all(after >= np.minimum(before, comfort) - 1e-6)
    assert after.mean() > before.mean()
    wps, poly = waypoints(cells, blocked, g.resolution, g.origin)
    assert len(wps) < len(cells) / 5 and np.allclose(wps[-1], poly[-1])


def test_incremental_value_reads_the_field_in_place():
    from navd.wavefront import IncrementalPlanner
    g = room()
    inc = IncrementalPlanner(g.occupied(), (20, 80))
    for cell in [(20, 80), (20, 20), (0, 0), (45, 50)]:
        assert inc.value(cell) == inc.field[cell]
    with pytest.raises(ValueError):
        inc.value((500, 0))


def test_replan_to_a_goal_covered_by_an_object_approaches_it():
    p = PathPlanner(room())
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0)), PlanOk)
    p.apply_objects(np.array([[20, 80]]), np.zeros((0, 2), int))        # something stands on the goal
    first = p.plan("g2", (2.0, 2.0), (8.0, 2.0), reason="goal")
    assert isinstance(first, PlanFailure) and first.kind == "goal_blocked" and "object" in first.reason
    again = p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="blocked")
    assert isinstance(again, PlanOk)
    assert np.allclose(again.waypoints[-1], (8.0, 2.0))                  # still aims at the goal itself
    end = again.points[-1]
    assert 0.2 < np.hypot(end[0] - 8.0, end[1] - 2.0) < 0.6             # the path stops outside the object zone


def gap_room(gap: float, res=0.02) -> Grid:
    """A 4 m x 4 m room split at x = 2 m by a wall with one gap of `gap` m centred at y = 2."""
    g = empty(4, 4, res)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    n = int(2 / res)
    g.data[:, n:n + 5] = OCCUPIED
    lo, hi = int(round((2 - gap / 2) / res)), int(round((2 + gap / 2) / res))
    g.data[lo:hi, n:n + 5] = FREE
    return g


@pytest.mark.parametrize("relaxed", [False, True])
def test_narrow_retry_takes_a_gap_the_safety_margin_closes(relaxed):
    # 0.62 m: closed by 2 (R + 0.07) = 0.69, open to 2 (R + 0.01) = 0.57
    g = gap_room(0.62)
    plain = PathPlanner(g, relax=RelaxConfig(enabled=relaxed))
    r = plain.plan("g", (1.0, 2.0), (3.0, 2.0), reason="goal")
    assert isinstance(r, PlanFailure) and r.kind == "no_path"
    p = PathPlanner(g, relax=RelaxConfig(enabled=relaxed), narrow_safety=0.01)
    r = p.plan("g", (1.0, 2.0), (3.0, 2.0), reason="goal")
    assert isinstance(r, PlanOk) and r.narrow and p.narrow_mode
    # the narrow path is not "blocked" by the normal c-space it crosses
    assert not p.path_blocked((1.0, 2.0)) and p.check((1.0, 2.0)) is None
    assert p.cspace.blocked[p.grid.world_to_cell(2.05, 2.0)]      # (it does cross it)
    # an object in the gap closes the narrow c-space too: blocked, and no path at all
    gy, gx = p.grid.world_to_cell(2.05, 2.0)
    p.apply_objects(np.array([[gy, gx]]), np.zeros((0, 2), np.int64))
    assert p.path_blocked((1.0, 2.0))
    r = p.check((1.0, 2.0))
    assert isinstance(r, PlanFailure) and r.kind == "no_path" and not p.narrow_mode


def test_a_narrow_gap_tried_its_tries_for_a_goal_is_closed_and_another_is_tried():
    # Two gaps the margin closes, one a little nearer. A narrow retry's gap the body does not pass
    # (a door as wide as the robot: the margin is measured between cell centres) was planned again
    # after every recovery until the goal's deadline (helper: 0.55 m door, paper robot, timeout at
    # 170 s). Tried NARROW_TRIES times for one goal, the gap is closed: the next try is the other.
    from navd.planner import NARROW_TRIES
    g = empty(4, 4, 0.02)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    g.data[:, 100:105] = OCCUPIED                                   # the wall at x = 2 m
    g.data[int(1.69 / 0.02):int(2.31 / 0.02), 100:105] = FREE       # a 0.62 m gap at y = 2
    g.data[int(3.09 / 0.02):int(3.71 / 0.02), 100:105] = FREE       # another at y = 3.4
    p = PathPlanner(g, narrow_safety=0.01)
    start, goal = (1.0, 2.0), (3.0, 2.0)

    def crossing(r) -> float:       # the y where the path crosses the wall
        pts = r.points
        return float(pts[np.argmin(np.abs(pts[:, 0] - 2.05)), 1])

    for k in range(NARROW_TRIES):
        r = p.plan("g", start, goal, reason="goal" if k == 0 else "recovery")
        assert isinstance(r, PlanOk) and r.narrow and abs(crossing(r) - 2.0) < 0.2
        for _ in range(3):          # the planner's own replans of the path followed are no tries
            assert isinstance(p.plan("g", start, goal, reason="blocked"), PlanOk)
    r = p.plan("g", start, goal, reason="recovery")               # the third try: the other gap
    assert isinstance(r, PlanOk) and r.narrow and abs(crossing(r) - 3.4) < 0.2
    for _ in range(NARROW_TRIES - 1):
        assert isinstance(p.plan("g", start, goal, reason="escape"), PlanOk)
    r = p.plan("g", start, goal, reason="recovery")
    assert isinstance(r, PlanFailure) and r.kind == "no_path"
    assert f"tried {NARROW_TRIES} times each: the body does not pass" in r.reason and "(2.05, 2.0" in r.reason and "3.3" in r.reason
    # a new goal tries them again
    r = p.plan("g2", start, (3.0, 2.1), reason="goal")
    assert isinstance(r, PlanOk) and r.narrow and abs(crossing(r) - 2.0) < 0.2


def test_narrow_retry_still_refuses_a_gap_the_body_cannot_pass():
    p = PathPlanner(gap_room(0.50), narrow_safety=0.01)
    r = p.plan("g", (1.0, 2.0), (3.0, 2.0), reason="goal")
    assert isinstance(r, PlanFailure) and r.kind == "no_path"


def test_narrow_retry_trims_learned_objects_by_a_cell_not_walls():
    # a 4 m room split at x = 2 m by a *learned* wall (objects) with a gap of 10 free cells (0.5 m)
    # at 5 cm: the narrow c-space (R + 0.01 = 5.7 cells, 5 cells along an axis) closes it, the
    # same trimmed by a cell (4.7: 4 cells along an axis) leaves 2 cells open.
    g = empty(4, 4, 0.05)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    gap = set(range(35, 45))
    cells = np.array([(iy, 40) for iy in range(1, 79) if iy not in gap])
    none = np.zeros((0, 2), np.int64)
    for trim, found in ((0, False), (1, True)):
        p = PathPlanner(g, narrow_safety=0.01, narrow_trim_cells=trim)
        p.apply_objects(cells, none)
        r = p.plan("g", (1.0, 2.0), (3.0, 2.0), reason="goal")
        if found:
            assert isinstance(r, PlanOk) and r.narrow
            ys = r.points[np.abs(r.points[:, 0] - 2.025) < 0.03][:, 1]
            assert len(ys) and np.all(np.abs(ys - 2.0) < 0.06)     # through the middle of the gap
        else:
            assert isinstance(r, PlanFailure) and r.kind == "no_path"
    # the same gap in a wall of the given map is not trimmed: no path
    w = empty(4, 4, 0.05)
    w.data[0, :] = w.data[-1, :] = w.data[:, 0] = w.data[:, -1] = OCCUPIED
    w.data[[iy for iy in range(1, 79) if iy not in gap], 40] = OCCUPIED
    r = PathPlanner(w, narrow_safety=0.01, narrow_trim_cells=1).plan("g", (1.0, 2.0), (3.0, 2.0), reason="goal")
    assert isinstance(r, PlanFailure) and r.kind == "no_path"
    with pytest.raises(ValueError, match="narrow_trim_cells"):
        PathPlanner(g, narrow_safety=0.01, narrow_trim_cells=-1)


def test_full_margin_path_preferred_when_there_is_one():
    p = PathPlanner(room(), narrow_safety=0.01)
    r = p.plan("g", (2.0, 2.0), (8.0, 2.0))
    assert isinstance(r, PlanOk) and not r.narrow and not p.narrow_mode


def test_clear_objects_near_drops_learned_objects_and_reopens_the_path():
    p = PathPlanner(room())
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0)), PlanOk)
    # objects fill the door: no path
    door = [(iy, 50) for iy in range(40, 50)]
    p.apply_objects(np.array(door), np.zeros((0, 2), np.int64))
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="blocked"), PlanFailure)
    assert p.clear_objects_near((9.0, 9.0), 0.5) == 0               # none there
    assert p.clear_objects_near((5.05, 4.5), 1.0) == len(door)     # all of them
    assert not p.cspace.objects.any()
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="clear"), PlanOk)


def test_a_no_path_says_whether_the_walls_or_the_learned_objects_close_the_way():
    p = PathPlanner(room())
    door = [(iy, 50) for iy in range(40, 50)]
    p.apply_objects(np.array(door), np.zeros((0, 2), np.int64))     # objects fill the door
    e = p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="blocked")
    assert isinstance(e, PlanFailure) and e.kind == "no_path"
    assert e.reason.endswith("the map's walls leave a way, objects the robot has seen close it"), e.reason
    g = room()
    g.data[int(4 / 0.1):int(5 / 0.1), 50] = OCCUPIED                # the door walled up in the map
    q = PathPlanner(g)
    q.apply_objects(np.array([[20, 20]]), np.zeros((0, 2), np.int64))
    e = q.plan("g", (2.0, 2.0), (8.0, 2.0))
    assert e.kind == "no_path" and "walls leave a way" not in e.reason, e.reason


def test_a_failed_replan_leaves_no_path_to_check_so_updates_do_not_replan_every_scan():
    p = PathPlanner(room())
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0)), PlanOk)
    door = [(iy, 50) for iy in range(40, 50)]
    p.apply_objects(np.array(door), np.zeros((0, 2), np.int64))
    r = p.check((2.0, 2.0))                        # blocked: replanned, and no way round
    assert isinstance(r, PlanFailure) and r.kind == "no_path"
    p.apply_objects(np.array([[10, 10]]), np.zeros((0, 2), np.int64))
    assert p.check((2.0, 2.0)) is None             # the navigator recovers and asks; no storm
    p.apply_objects(np.zeros((0, 2), np.int64), np.array(door))
    assert p.check((2.0, 2.0)) is None
    assert isinstance(p.plan("g", (2.0, 2.0), (8.0, 2.0), reason="recovery"), PlanOk)   # asked: a way again
    assert p.check((2.0, 2.0)) is None


def test_clearance_field_is_scipys_exact_euclidean_distance_transform():
    """navd.relax computes the clearance field without the GIL; it must equal scipy's EDT."""
    from scipy import ndimage
    from navd import relax as R
    rng = np.random.default_rng(3)
    for shape, p in [((1, 1), 1.0), ((1, 9), 0.3), ((11, 1), 0.3), ((37, 53), 0.05), ((120, 90), 0.3), ((64, 64), 0.002)]:
        b = rng.random(shape) < p
        b.flat[0] = True
        d = R.distance_field(b)
        assert np.allclose(d, ndimage.distance_transform_edt(~b), rtol=0, atol=1e-9), shape
        if min(shape) > 1:
            gy, gx = R._gradient(d)
            ey, ex = np.gradient(d)
            assert np.allclose(gy, ey) and np.allclose(gx, ex)


def _split_room(learned: bool, gap: float = 0.62, res: float = 0.02):
    """A 6 m x 4 m room split at x = 2 m by a wall from y = 0 up to 3.2 m with one gap of `gap` m
    centred at y = 1 (the short way) and a wide way round above it; the wall is the given map's or
    learned objects. Returns (planner, the wall's cells)."""
    g = empty(6, 4, res)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    n, top = int(2 / res), int(3.2 / res)
    lo, hi = int(round((1 - gap / 2) / res)), int(round((1 + gap / 2) / res))
    cells = np.array([(iy, ix) for iy in range(1, top) if not lo <= iy < hi for ix in range(n, n + 5)])
    if not learned:
        g.data[cells[:, 0], cells[:, 1]] = OCCUPIED
    return g, cells


def test_a_squeeze_past_learned_objects_saves_the_long_way_round():
    """0.62 m: closed by the full margin (0.69), open to the body + 1 cm (0.57). Learned, the gap is
    taken when the way round is 40 % + 2 m longer; a wall of the given map keeps its margin."""
    none = np.zeros((0, 2), np.int64)
    g, cells = _split_room(learned=True)
    plain = PathPlanner(g, narrow_safety=0.01)
    plain.apply_objects(cells, none)
    long = plain.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(long, PlanOk) and not long.narrow and long.cost > 6.0       # up and round the wall
    p = PathPlanner(g, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_slack=2.0)
    p.apply_objects(cells, none)
    r = p.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and r.narrow and p.narrow_mode and r.cost < 2.5
    assert np.all(r.points[:, 1] < 1.5)                                            # through the gap
    assert not p.path_blocked((1.0, 1.0)) and p.check((1.0, 1.0)) is None
    # something freed far away: the full margin's way is still the long one, the squeeze stays
    p.apply_objects(none, cells[-1:])
    assert p.check((1.0, 1.0)) is None and p.narrow_mode
    # a goal where the way round is not much longer: the full margin
    r = p.plan("g2", (1.8, 3.5), (2.5, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and not r.narrow and not p.narrow_mode
    # the same gap in the given map's wall: its margin is kept, the long way round (Fig. 12)
    w, _ = _split_room(learned=False)
    q = PathPlanner(w, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_slack=2.0)
    r = q.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and not r.narrow and r.cost > 6.0 and not q.narrow_mode
    # and the path kept is the full margin's, followed and checked as such
    assert not q.path_blocked((1.0, 1.0)) and np.allclose(r.points[-1], q.grid.cell_to_world(*q._cells[-1]))
    with pytest.raises(ValueError, match="squeeze_ratio"):
        PathPlanner(g, narrow_safety=0.01, squeeze_ratio=0.5)


def test_a_squeeze_waits_until_the_objects_it_passes_have_stood_a_while():
    """Objects just reported (a person in the doorway, most likely) are not brushed past: the long
    way round, then the squeeze once they have stood squeeze_age seconds."""
    none = np.zeros((0, 2), np.int64)
    g, cells = _split_room(learned=True)
    p = PathPlanner(g, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_slack=2.0, squeeze_age=2.0)
    p.apply_objects(cells, none, stamp=10.0)
    r = p.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and not r.narrow and r.cost > 6.0
    assert p.needs_time         # a quiet map's empty updates must still reach check() (the planner node)
    assert p.check((1.0, 1.0)) is None                       # not yet
    p.apply_objects(none, none, stamp=11.0)
    assert p.check((1.0, 1.0)) is None
    p.apply_objects(none, none, stamp=12.0)                  # they have stood 2 s: looked at again
    r = p.check((1.0, 1.0))
    assert isinstance(r, PlanOk) and r.narrow and r.reason == "cheaper" and r.cost < 2.5
    assert not p.needs_time
    # objects far from the gap may be young: they do not narrow it
    q = PathPlanner(g, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_slack=2.0, squeeze_age=2.0)
    q.apply_objects(cells, none, stamp=0.0)
    q.apply_objects(np.array([[180, 250]]), none, stamp=5.0)   # (5.0 m, 3.6 m): far away
    r = q.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and r.narrow
    # taken anew at one place: twice; the third time (the robot came back from it) the long way round
    for k in range(3):
        r = q.plan("g", (1.0, 1.0), (3.0, 1.0), reason="recovery")
        assert isinstance(r, PlanOk) and r.narrow == (k < 1), k       # (the first plan above was one)
        if k == 0:      # the planner's own replans of the squeeze being followed do not count
            assert all(q.plan("g", (1.0, 1.0), (3.0, 1.0), reason="blocked").narrow for _ in range(3))
    assert r.cost > 6.0 and not q.narrow_mode
    r = q.plan("g3", (1.0, 1.0), (3.0, 1.0), reason="goal")                 # a new goal: tried again
    assert isinstance(r, PlanOk) and r.narrow
    with pytest.raises(ValueError, match="squeeze_age"):
        PathPlanner(g, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_age=-1.0)


def _disc_cells(x: float, y: float, r: float = 0.2, res: float = 0.02) -> np.ndarray:
    """The cells whose centres lie within r of (x, y): a walker's footprint as the mapper reports it."""
    n = int(math.ceil(r / res)) + 1
    cy, cx = int(y / res), int(x / res)
    return np.array([(iy, ix) for iy in range(cy - n, cy + n + 1) for ix in range(cx - n, cx + n + 1)
                     if math.hypot((ix + 0.5) * res - x, (iy + 0.5) * res - y) <= r], dtype=np.int64)


def _walker_room(hold: float = 8.0) -> PathPlanner:
    """The split room with a 1 m gap (open to the full margin) and the short way through it planned
    from (0.5, 1) to (4.5, 1); the way round above the wall is the long way (7 m: over 1.4 x 4 + 0.5)."""
    g, _ = _split_room(learned=False, gap=1.0)
    p = PathPlanner(g, narrow_safety=0.01, squeeze_ratio=1.4, squeeze_slack=0.5, squeeze_age=2.0, walker_hold=hold)
    p.apply_objects(np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), stamp=10.0)
    r = p.plan("g", (0.5, 1.0), (4.5, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and r.cost < 4.5
    return p


def test_a_walker_on_the_short_way_is_waited_for_not_gone_round():
    """A person (a compact blob of new learned objects) stepping into the doorway the path goes
    through, when the way round is long: the path is kept (the controller stops before the person
    or follows), and goes on when the person has walked off; the long way only when the person
    stays there, after the patience."""
    none = np.zeros((0, 2), np.int64)
    p = _walker_room()
    at = (0.5, 1.0)
    w1 = _disc_cells(2.05, 1.0)
    p.apply_objects(w1, none, stamp=10.5)
    assert p.path_blocked(at) and p.check(at) is None and p.holding and p.holds == 1 and p.needs_time
    w2 = _disc_cells(2.1, 1.05)                  # it walks on: cells reported gone and new ones
    p.apply_objects(w2, w1, stamp=12.0)
    assert p.check(at) is None and p.holding
    p.apply_objects(none, w2, stamp=13.0)         # out of the doorway: the path goes on
    assert p.check(at) is None and not p.holding
    # one that steps to and fro in the doorway and never lets the robot by: the long way after 8 s
    # without progress (its moves keep it a walker: new cells, and cells gone around it)
    p.apply_objects(w1, none, stamp=14.0)
    assert p.check(at) is None and p.holding
    t, cur = 14.0, w1
    while t < 21.5:
        t += 0.5
        nxt = _disc_cells(2.05 + 0.04 * ((t * 2) % 2), 1.0)
        p.apply_objects(nxt, cur, stamp=t)
        cur = nxt
        assert p.check(at) is None and p.holding, t
    p.apply_objects(none, none, stamp=22.1)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "blocked" and r.cost > 6.0 and not p.holding
    # it leaves: the short way again; back at the same place, it is gone round at once this time
    p.apply_objects(none, cur, stamp=23.0)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "cheaper" and r.cost < 4.5
    p.apply_objects(w1, none, stamp=24.0)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "blocked" and r.cost > 6.0 and not p.holding
    # progress along the path gives the hold its patience again (following a walker down a corridor)
    q = _walker_room()
    q.apply_objects(w1, none, stamp=10.5)
    assert q.check((0.5, 1.0)) is None and q.holding
    cur = w1
    for k, (t, x) in enumerate(((14.0, 0.8), (18.0, 1.1), (22.0, 1.3), (25.5, 1.65), (30.0, 1.7))):
        nxt = _disc_cells(2.05 + 0.02 * (k % 2), 1.0)
        q.apply_objects(nxt, cur, stamp=t)
        cur = nxt
        assert q.check((x, 1.0)) is None and q.holding, t


def test_a_thing_that_stands_still_or_is_wide_is_gone_round_as_before():
    none = np.zeros((0, 2), np.int64)
    at = (0.5, 1.0)
    # a box (compact, but nothing around it changes): held only while all of it is new (1 s)
    p = _walker_room()
    p.apply_objects(_disc_cells(2.05, 1.0), none, stamp=10.5)
    assert p.check(at) is None and p.holding
    p.apply_objects(none, none, stamp=12.6)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "blocked" and r.cost > 6.0 and not p.holding
    # a wall across the way (wider than a person or two): the long way at once
    p = _walker_room()
    wall = np.array([(iy, ix) for iy in range(1, 100) for ix in range(150, 153)], dtype=np.int64)
    p.apply_objects(wall, none, stamp=10.5)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "blocked" and not p.holding
    # the hold off (walker_hold = 0): the long way at once, as before
    p = _walker_room(hold=0.0)
    p.apply_objects(_disc_cells(2.05, 1.0), none, stamp=10.5)
    assert isinstance(p.check(at), PlanOk) and not p.holding
    # a way round that is not long: taken at once (a walker in a wide hall is simply gone round)
    g = empty(6, 4, 0.02)
    g.data[0, :] = g.data[-1, :] = g.data[:, 0] = g.data[:, -1] = OCCUPIED
    p = PathPlanner(g, squeeze_ratio=1.4, walker_hold=8.0)
    assert isinstance(p.plan("g", (1.0, 2.0), (4.5, 2.0), reason="goal"), PlanOk)
    p.apply_objects(_disc_cells(3.0, 2.0), none, stamp=1.0)
    r = p.check((1.0, 2.0))
    assert isinstance(r, PlanOk) and r.reason == "blocked" and r.cost < 4.5 and not p.holding
    # exploring (a given map without a single wall says nothing of where is free): what appears in
    # the way is most likely the world being found: gone round at once
    _, split = _split_room(learned=True, gap=1.0)
    p = PathPlanner(empty(6, 4, 0.02), squeeze_ratio=1.4, squeeze_slack=0.5, walker_hold=8.0)
    p.apply_objects(split, none, stamp=0.0)
    assert isinstance(p.plan("g", (0.5, 1.0), (4.5, 1.0), reason="goal"), PlanOk)
    p.apply_objects(_disc_cells(2.05, 1.0), none, stamp=10.5)
    r = p.check(at)
    assert isinstance(r, PlanOk) and r.reason == "blocked" and r.cost > 6.0 and not p.holding
    with pytest.raises(ValueError, match="walker_hold"):
        PathPlanner(g, walker_hold=-1.0)


def test_a_squeeze_between_a_learned_box_and_a_given_wall_is_taken():
    """A box (learned) standing in a doorway of the given map narrows it below the full margin: the
    squeeze passes closer than the margin to the wall's end too, since the box narrows the gap there
    as well. A gap between given walls alone keeps the operator's margin (the paper's Fig. 12; the
    test above)."""
    none = np.zeros((0, 2), np.int64)
    g, _ = _split_room(learned=False, gap=1.0)        # the doorway: y 0.5 .. 1.5 at x = 2 m
    box = np.array([(iy, ix) for iy in range(25, 47) for ix in range(100, 105)], dtype=np.int64)   # y 0.5 .. 0.94
    p = PathPlanner(g, narrow_safety=0.01, narrow_trim_cells=1, squeeze_ratio=1.4, squeeze_slack=2.0)
    p.apply_objects(box, none, stamp=0.0)
    p.apply_objects(none, none, stamp=10.0)           # it has stood a while
    r = p.plan("g", (1.0, 1.0), (3.0, 1.0), reason="goal")
    assert isinstance(r, PlanOk) and r.narrow and r.cost < 2.6, (type(r).__name__, getattr(r, "cost", None))
    iy, ix = p._cells[:, 0], p._cells[:, 1]
    assert p.cspace.wall_zone[iy, ix].any()            # it does come closer than the margin to the wall
