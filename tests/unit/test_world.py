"""The simulator's pure world: kinematics, laser, odometry, walkers, collisions, clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sim.world import (
    LaserSpec,
    OdomNoise,
    PlacementError,
    Pose,
    RobotSpec,
    World,
    WorldError,
    arc_step,
)

RES = 0.05
R = 0.275
FAST = RobotSpec(a_max=1e6, alpha_max=1e6)  # commands take effect at once


def empty(w_m: float = 10.0, h_m: float = 10.0, res: float = RES) -> np.ndarray:
    return np.zeros((round(h_m / res), round(w_m / res)), dtype=bool)


def wall_column(x: float, w_m: float = 10.0, h_m: float = 10.0, res: float = RES) -> np.ndarray:
    occ = empty(w_m, h_m, res)
    occ[:, int(round(x / res))] = True
    return occ


def room(w_m: float, h_m: float, res: float = RES) -> np.ndarray:
    occ = empty(w_m, h_m, res)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return occ


def brute_wall_distance(occ: np.ndarray, res: float, origin: tuple[float, float], x: float, y: float) -> float:
    """Independent exact point-to-squares distance over every occupied cell."""
    iy, ix = np.nonzero(occ)
    if iy.size == 0:
        return math.inf
    cx = origin[0] + (ix + 0.5) * res
    cy = origin[1] + (iy + 0.5) * res
    dx = np.maximum(np.abs(x - cx) - res / 2, 0.0)
    dy = np.maximum(np.abs(y - cy) - res / 2, 0.0)
    return float(np.hypot(dx, dy).min())


# ------------------------------------------------------------------ kinematics


def test_straight_line_with_acceleration_ramp():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(1.0, 5.0, 0.0))
    w.set_command("r1", 0.5, 0.0)
    dt, x = 0.1, 1.0
    for k in range(1, 31):
        w.step(dt)
        v_expected = min(0.5, 0.3 * dt * k)  # a_max = 0.3 m/s^2 from rest
        x += v_expected * dt
        v, om = w.true_velocity("r1")
        assert v == pytest.approx(v_expected, abs=1e-12)
        assert om == 0.0
        p = w.true_pose("r1")
        assert p.x == pytest.approx(x, abs=1e-9)
        assert p.y == pytest.approx(5.0, abs=1e-12) and p.theta == pytest.approx(0.0, abs=1e-12)
    assert w.time == pytest.approx(3.0)


def test_braking_ramp_and_reverse():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(5.0, 5.0, 0.0))
    w.set_command("r1", 0.6, 0.0)
    for _ in range(30):
        w.step(0.1)
    assert w.true_velocity("r1")[0] == pytest.approx(0.6)
    w.set_command("r1", -0.3, 0.0)
    seen = []
    for _ in range(40):
        w.step(0.1)
        seen.append(w.true_velocity("r1")[0])
    diffs = np.diff([0.6] + seen)
    assert np.all(diffs >= -0.03 - 1e-12) and np.all(diffs <= 1e-12)
    assert seen[-1] == pytest.approx(-0.3)
    assert seen.index(min(seen)) == 29  # (0.6 + 0.3) / 0.03 = 30 steps


def test_arc_radius_is_v_over_w():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(5.0, 5.0, 0.0), spec=FAST)
    v, om = 0.3, 0.5
    w.set_command("r1", v, om)
    centre = (5.0, 5.0 + v / om)
    for k in range(1, 80):
        w.step(0.1)
        p = w.true_pose("r1")
        assert math.hypot(p.x - centre[0], p.y - centre[1]) == pytest.approx(v / om, abs=1e-9)
        expect = (om * 0.1 * k + math.pi) % (2 * math.pi) - math.pi
        assert math.remainder(p.theta - expect, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_clockwise_turn_with_negative_rate():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(5.0, 5.0, 0.0), spec=FAST)
    w.set_command("r1", 0.2, -0.4)
    w.step(0.5)
    p = w.true_pose("r1")
    assert p.theta < 0 and p.y < 5.0  # turning right from +x goes to -y


def test_arc_step_matches_many_small_steps():
    x, y, th = arc_step(1.0, 2.0, 0.3, 1.2, 0.9)
    xs, ys, ts = 1.0, 2.0, 0.3
    n = 20000
    for _ in range(n):
        xs, ys, ts = arc_step(xs, ys, ts, 1.2 / n, 0.0)
        ts += 0.9 / n
    assert (x, y) == pytest.approx((xs, ys), abs=1e-4)
    assert th == pytest.approx(0.3 + 0.9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-5, 5), st.floats(0.01, 0.3)), min_size=1, max_size=25))
def test_limits_respected(cmds):
    spec = RobotSpec()
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(5.0, 5.0, 0.0), spec=spec)
    v0, w0 = 0.0, 0.0
    for v, om, dt in cmds:
        w.set_command("r1", v, om)
        w.step(dt)
        v1, w1 = w.true_velocity("r1")
        assert abs(v1) <= spec.v_max + 1e-12 and abs(w1) <= spec.w_max + 1e-12
        assert abs(v1 - v0) <= spec.a_max * dt + 1e-12
        assert abs(w1 - w0) <= spec.alpha_max * dt + 1e-12
        v0, w0 = v1, w1


# ------------------------------------------------------------------ laser


def test_laser_angles_order():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("a", Pose(5.0, 5.0, 0.0))
    w.add_robot("b", Pose(2.0, 2.0, 0.0), laser=LaserSpec(readings=181))
    a = w.laser_angles("a")
    assert a.shape == (361,) and a[0] == pytest.approx(-math.pi / 2) and a[-1] == pytest.approx(math.pi / 2)
    assert np.all(np.diff(a) > 0) and np.diff(a) == pytest.approx(math.radians(0.5))
    assert np.diff(w.laser_angles("b")) == pytest.approx(math.radians(1.0))


def test_index_zero_is_the_right_side():
    occ = empty()
    occ[int(4.0 / RES), :] = True  # a wall along y = 4.0..4.05, below (to the right of) the robot
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("r1", Pose(5.0, 5.0, 0.0))
    s = w.scan("r1")
    assert s[0] == pytest.approx(5.0 - 4.05, abs=1e-9)
    assert s[-1] == 8.0


@pytest.mark.parametrize("offset", [0.0, 0.3])
@pytest.mark.parametrize("theta", [0.0, math.pi])
def test_laser_against_wall_is_analytic(offset, theta):
    # 20 m x 20 m grid; a wall filling column x in [15, 15.05) (theta 0) or [4.95, 5) (theta pi)
    occ = empty(20.0, 20.0)
    if theta == 0.0:
        occ[:, int(round(15.0 / RES))] = True
        gap = 15.0 - 10.0 - offset
    else:
        occ[:, int(round(4.95 / RES))] = True
        gap = 10.0 - 5.0 - offset
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("r1", Pose(10.0, 10.0, theta), spec=RobotSpec(laser_offset=offset))
    a = w.laser_angles("r1")
    c = np.cos(a)
    expect = np.where(c * 8.0 >= gap, gap / np.maximum(c, 1e-12), 8.0)
    np.testing.assert_allclose(w.scan("r1"), expect, atol=1e-9)


def test_laser_against_disc_is_analytic():
    w = World(empty(20.0, 20.0), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(10.0, 10.0, 0.0))
    w.add_person(13.0, 10.0, radius=0.2)
    a = w.laser_angles("r1")
    s = w.scan("r1")
    perp = 3.0 * np.abs(np.sin(a))
    hit = (perp < 0.2) & (np.cos(a) > 0)
    expect = np.full(a.shape, 8.0)
    expect[hit] = 3.0 * np.cos(a[hit]) - np.sqrt(0.04 - perp[hit] ** 2)
    np.testing.assert_allclose(s, expect, atol=1e-9)
    assert s[180] == pytest.approx(2.8)
    assert hit.sum() >= 7


def test_other_robots_are_seen():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(3.0, 5.0, 0.0))
    w.add_robot("r2", Pose(6.0, 5.0, math.pi))
    assert w.scan("r1")[180] == pytest.approx(3.0 - R)
    assert w.scan("r2")[180] == pytest.approx(3.0 - R)


def test_leaving_the_grid_reads_range_max_and_entering_it_hits():
    occ = empty(4.0, 4.0)
    occ[:, int(round(2.0 / RES))] = True
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("out", Pose(-3.0, 2.0, 0.0))  # off the map, looking at it
    s = w.scan("out")
    assert s[180] == pytest.approx(5.0, abs=1e-9)
    assert s[0] == 8.0 and s[-1] == 8.0


def test_random_grids_first_hit_is_exact():
    """The DDA hit point lies on an occupied cell, and no point of the beam before it is in one."""
    rng = np.random.default_rng(7)
    res = 0.1
    occ = rng.random((60, 70)) < 0.08
    origin = (-1.3, 0.7)
    w = World(occ, res, origin, seed=3)
    free_cells = np.argwhere(~occ)
    tested = 0
    for iy, ix in free_cells[rng.choice(len(free_cells), 40, replace=False)]:
        x = origin[0] + (ix + rng.uniform(0.2, 0.8)) * res
        y = origin[1] + (iy + rng.uniform(0.2, 0.8)) * res
        name = f"p{tested}"
        try:
            w.add_robot(name, Pose(x, y, rng.uniform(-math.pi, math.pi)), spec=RobotSpec(radius=0.01),
                        laser=LaserSpec(range_max=5.0))
        except PlacementError:
            continue  # another probe robot is already there
        tested += 1
        lp = w.laser_pose(name)
        ang = w.laser_angles(name) + lp.theta
        ranges = w.scan(name)
        for a, r in zip(ang, ranges):
            d = np.array([math.cos(a), math.sin(a)])
            t = np.arange(0.0, r - 1e-7, 0.002)
            pts = np.array([lp.x, lp.y]) + t[:, None] * d
            cix = np.floor((pts[:, 0] - origin[0]) / res).astype(int)
            ciy = np.floor((pts[:, 1] - origin[1]) / res).astype(int)
            inside = (cix >= 0) & (cix < occ.shape[1]) & (ciy >= 0) & (ciy < occ.shape[0])
            assert not occ[ciy[inside], cix[inside]].any()
            # other probe robots are discs of 0.01 m: the hit is on a wall or on one of them
            if r < 5.0:
                hx, hy = lp.x + r * d[0], lp.y + r * d[1]
                gap_wall = brute_wall_distance(occ, res, origin, hx, hy)
                gap_disc = min((math.hypot(hx - q.x, hy - q.y) - 0.01
                                for q in (w.true_pose(n) for n in w.robots() if n != name)), default=math.inf)
                assert min(gap_wall, abs(gap_disc)) < 1e-7
    assert tested >= 30


def test_noise_and_dropout_statistics():
    occ = room(6.0, 6.0)
    ref = World(occ, RES, (0.0, 0.0))
    ref.add_robot("r1", Pose(3.0, 3.0, 0.3))
    clean = ref.scan("r1")
    assert np.all(clean < 8.0)
    sigma = 0.05
    w = World(occ, RES, (0.0, 0.0), seed=11)
    w.add_robot("r1", Pose(3.0, 3.0, 0.3), laser=LaserSpec(noise_std=sigma))
    res = np.concatenate([w.scan("r1") - clean for _ in range(100)])
    n = res.size
    assert abs(res.mean()) < 4 * sigma / math.sqrt(n)
    assert res.std() == pytest.approx(sigma, rel=0.03)
    p = 0.2
    w2 = World(occ, RES, (0.0, 0.0), seed=12)
    w2.add_robot("r1", Pose(3.0, 3.0, 0.3), laser=LaserSpec(dropout=p))
    scans = np.concatenate([w2.scan("r1") for _ in range(100)])
    lost = scans == 8.0
    assert abs(lost.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)
    np.testing.assert_array_equal(scans[~lost], np.tile(clean, 100)[~lost])  # no noise configured


# ------------------------------------------------------------------ odometry


def test_perfect_odometry_tracks_truth():
    w = World(wall_column(5.0), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.2))
    for k in range(120):
        w.set_command("r1", 0.6, 0.3 * math.sin(0.1 * k))
        w.step(0.1)
        p, v, om = w.odom("r1")
        t = w.true_pose("r1")
        assert (p.x, p.y) == pytest.approx((t.x, t.y), abs=1e-9)
        assert math.remainder(p.theta - t.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert w.collisions("r1") == 1  # the odometry stopped with the robot


def test_odometry_scale_errors():
    w = World(empty(20.0, 20.0), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 10.0, 0.0), odom_noise=OdomNoise(trans_scale=0.1))
    w.add_robot("r2", Pose(10.0, 10.0, 0.0), odom_noise=OdomNoise(rot_scale=0.2))
    w.set_command("r1", 0.5, 0.0)
    w.set_command("r2", 0.0, 0.5)
    for _ in range(20):
        w.step(0.1)
        t1, (o1, v1, _) = w.true_pose("r1"), w.odom("r1")
        assert o1.x - 2.0 == pytest.approx(1.1 * (t1.x - 2.0), abs=1e-9)
        assert v1 == pytest.approx(1.1 * w.true_velocity("r1")[0])
    assert w.odom("r2")[0].theta == pytest.approx(1.2 * w.true_pose("r2").theta, abs=1e-9)


def test_odometry_random_drift_grows_with_distance():
    errs_x, errs_t, dist = [], [], None
    for seed in range(150):
        w = World(empty(), RES, (0.0, 0.0), seed=seed)
        w.add_robot("r1", Pose(1.0, 5.0, 0.0), odom_noise=OdomNoise(trans_std_per_m=0.05, rot_std_per_m=0.02))
        w.set_command("r1", 0.5, 0.0)
        for _ in range(28):
            w.step(0.1)
        t = w.true_pose("r1")
        o = w.odom("r1")[0]
        dist = t.x - 1.0
        errs_x.append(o.x - t.x)
        errs_t.append(o.theta - t.theta)
    assert dist == pytest.approx(1.008, abs=1e-9)  # 0.3 m/s^2 ramp to 0.5 m/s, then cruise
    assert np.std(errs_x) == pytest.approx(0.05 * math.sqrt(dist), rel=0.2)
    assert np.std(errs_t) == pytest.approx(0.02 * math.sqrt(dist), rel=0.2)


# ------------------------------------------------------------------ collisions and clearance


def test_collision_with_wall_stops_at_contact():
    occ = wall_column(5.0)
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.0))
    w.set_command("r1", 0.75, 0.0)
    for _ in range(100):
        w.step(0.1)
    p = w.true_pose("r1")
    assert 5.0 - R - 1e-3 <= p.x <= 5.0 - R
    assert brute_wall_distance(occ, RES, (0, 0), p.x, p.y) >= R
    assert w.in_contact("r1") and w.collisions("r1") == 1
    assert 0.0 <= w.clearance("r1") < 1e-3
    assert w.true_velocity("r1") == (0.0, 0.0)
    w.set_command("r1", -0.3, 0.0)
    for _ in range(5):
        w.step(0.1)
    assert not w.in_contact("r1") and w.collisions("r1") == 1
    w.set_command("r1", 0.5, 0.0)
    for _ in range(40):
        w.step(0.1)
    assert w.in_contact("r1") and w.collisions("r1") == 2


def test_turning_in_contact_is_allowed():
    w = World(wall_column(5.0), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(4.0, 5.0, 0.0))
    w.set_command("r1", 0.75, 0.0)
    for _ in range(50):
        w.step(0.1)
    assert w.in_contact("r1")
    x0 = w.true_pose("r1").x
    w.set_command("r1", 0.0, 1.0)
    for _ in range(20):
        w.step(0.1)
    p = w.true_pose("r1")
    assert p.x == x0 and p.theta > 1.5  # turned in place, not blocked
    assert w.true_velocity("r1")[1] == pytest.approx(1.0)
    w.set_command("r1", 0.3, 0.0)
    for _ in range(10):
        w.step(0.1)
    assert not w.in_contact("r1") and w.collisions("r1") == 1


def test_collision_with_wall_corner_is_exact():
    occ = empty()
    occ[100:120, 100:120] = True  # block [5, 6] x [5, 6]
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("r1", Pose(3.0, 3.0, math.pi / 4))
    w.set_command("r1", 0.5, 0.0)
    for _ in range(100):
        w.step(0.1)
    p = w.true_pose("r1")
    d = brute_wall_distance(occ, RES, (0, 0), p.x, p.y)
    assert R <= d <= R + 1e-3
    assert math.hypot(5.0 - p.x, 5.0 - p.y) == pytest.approx(R, abs=1e-3)
    assert w.collisions("r1") == 1


@pytest.mark.parametrize("kind", ["person", "walker"])
def test_collision_with_bodies(kind):
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.0))
    if kind == "person":
        w.add_person(4.0, 5.0, radius=0.2)
        r = 0.2
    else:
        w.add_walker(Pose(4.0, 5.0, math.pi), radius=0.25, speed=0.0)
        r = 0.25
    w.set_command("r1", 0.75, 0.0)
    for _ in range(60):
        w.step(0.1)
    p = w.true_pose("r1")
    assert R + r <= 4.0 - p.x <= R + r + 1e-3
    assert w.collisions("r1") == 1 and w.in_contact("r1")


def test_robots_collide_with_each_other():
    w = World(empty(), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.0))
    w.add_robot("r2", Pose(5.0, 5.0, math.pi))
    for n in ("r1", "r2"):
        w.set_command(n, 0.5, 0.0)
    for _ in range(100):
        w.step(0.1)
    a, b = w.true_pose("r1"), w.true_pose("r2")
    assert 2 * R <= b.x - a.x <= 2 * R + 2e-3
    assert w.collisions("r1") == 1 and w.collisions("r2") == 1


def test_clearance_exact():
    occ = wall_column(5.0)
    w = World(occ, RES, (0.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.0))
    assert w.clearance("r1") == pytest.approx(3.0 - R, abs=1e-9)  # beyond the first search box
    w.add_person(2.0, 6.0, radius=0.2)
    assert w.clearance("r1") == pytest.approx(1.0 - R - 0.2, abs=1e-9)
    blk = empty()
    blk[100:120, 100:120] = True
    w2 = World(blk, RES, (0.0, 0.0))
    w2.add_robot("r1", Pose(4.0, 4.0, 0.0))
    assert w2.clearance("r1") == pytest.approx(math.sqrt(2) - R, abs=1e-9)
    w3 = World(empty(), RES, (0.0, 0.0))
    w3.add_robot("r1", Pose(4.0, 4.0, 0.0))
    assert w3.clearance("r1") == math.inf


@settings(max_examples=60, deadline=None)
@given(st.floats(0.5, 9.5), st.floats(0.5, 9.5))
def test_clearance_matches_brute_force(x, y):
    rng = np.random.default_rng(5)
    occ = rng.random((100, 100)) < 0.01
    origin = (0.0, 0.0)
    w = World(occ, 0.1, origin)
    try:
        w.add_robot("r1", Pose(x, y, 0.0), spec=RobotSpec(radius=0.05))
    except PlacementError:
        assert brute_wall_distance(occ, 0.1, origin, x, y) < 0.05
        return
    assert w.clearance("r1") == pytest.approx(brute_wall_distance(occ, 0.1, origin, x, y) - 0.05, abs=1e-9)


# ------------------------------------------------------------------ walkers


def test_a_walker_leaves_a_pocket_whose_way_out_is_tighter_than_its_margin():
    """A walker placed at random can start in a pocket whose way out is tighter than its disc plus
    the margin it keeps when it picks a heading. It used to stay there for good, jittering on the
    spot (in TurtleBot3's world, by the goal, keeping the robot out for the whole run)."""
    occ = room(6.0, 6.0)
    # a pocket 0.9 m across inside (walls 2 cells thick) whose opening, in its top wall, is 0.6 m:
    # less than the disc (0.5 m) plus its margin each side (0.7 m)
    occ[40:62, 40:42] = True
    occ[40:62, 60:62] = True
    occ[40:42, 40:62] = True
    occ[60:62, 40:45] = True
    occ[60:62, 57:62] = True
    w = World(occ, RES, (0.0, 0.0), seed=5)
    i = w.add_walker(Pose(2.55, 2.5, 0.3), radius=0.25, speed=0.3)
    out = False
    for _ in range(1200):                    # 120 s
        w.step(0.1)
        x, y = w.objects()[i][:2]
        assert brute_wall_distance(occ, RES, (0, 0), x, y) >= 0.25 - 1e-9
        if y > 3.6:
            out = True
            break
    assert out


def test_walkers_never_enter_walls_or_bodies():
    occ = room(10.0, 10.0)
    occ[60:80, 30:50] = True  # boxes
    occ[20:30, 120:170] = True
    occ[120:200, 100] = True  # a thin wall
    w = World(occ, RES, (0.0, 0.0), seed=2024)
    w.add_robot("r1", Pose(5.0, 5.0, 0.0))
    w.add_person(7.5, 7.5)
    ids = [w.add_walker(w.random_free_pose(), radius=0.25, speed=0.3) for _ in range(3)]
    assert ids == [1, 2, 3]
    iy, ix = np.nonzero(occ)
    cx, cy = (ix + 0.5) * RES, (iy + 0.5) * RES
    rob = w.true_pose("r1")
    start = [(o[0], o[1]) for o in w.objects()]
    travelled = np.zeros(3)
    prev = np.array([(o[0], o[1]) for o in w.objects()[1:]])
    for _ in range(3000):
        w.step(0.1)
        objs = w.objects()
        pos = np.array([(o[0], o[1]) for o in objs])
        rad = np.array([o[2] for o in objs])
        for k in range(1, 4):
            x, y = pos[k]
            dx = np.maximum(np.abs(x - cx) - RES / 2, 0.0)
            dy = np.maximum(np.abs(y - cy) - RES / 2, 0.0)
            assert np.hypot(dx, dy).min() >= rad[k] - 1e-12
            assert math.hypot(x - rob.x, y - rob.y) >= rad[k] + R - 1e-12
            for j in range(len(objs)):
                if j != k:
                    assert math.hypot(*(pos[k] - pos[j])) >= rad[k] + rad[j] - 1e-12
            assert rad[k] <= x <= 10.0 - rad[k] and rad[k] <= y <= 10.0 - rad[k]
        travelled += np.hypot(*(pos[1:] - prev).T)
        prev = pos[1:]
    assert [o[3] for o in w.objects()] == ["person", "walker", "walker", "walker"]
    assert w.objects()[0][:2] == start[0]  # people stand still
    assert np.all(travelled > 30.0)  # they wander rather than get stuck (max 90 m)
    assert w.collisions("r1") == 0


def test_random_free_pose_is_free_and_seeded():
    occ = room(10.0, 10.0)
    occ[60:140, 60:140] = True
    poses = []
    for _ in range(2):
        w = World(occ, RES, (0.0, 0.0), seed=9)
        w.add_robot("r1", Pose(1.0, 1.0, 0.0))
        poses.append([w.random_free_pose(radius=0.25, margin=0.1, min_robot_distance=2.0) for _ in range(20)])
    assert poses[0] == poses[1]
    for p in poses[0]:
        assert brute_wall_distance(occ, RES, (0, 0), p.x, p.y) >= 0.35
        assert math.hypot(p.x - 1.0, p.y - 1.0) >= 2.0
    with pytest.raises(PlacementError):
        World(np.ones((20, 20), bool), RES, (0, 0)).random_free_pose(max_tries=50)
    # within an area (clipped to the map), still clear of the walls
    w = World(occ, RES, (0.0, 0.0), seed=4)
    for p in [w.random_free_pose(area=(7.0, -3.0, 12.0, 2.5)) for _ in range(20)]:
        assert 7.0 <= p.x <= 10.0 and 0.0 <= p.y <= 2.5
        assert brute_wall_distance(occ, RES, (0, 0), p.x, p.y) >= 0.35
    with pytest.raises(PlacementError, match="area"):
        w.random_free_pose(area=(20.0, 20.0, 21.0, 21.0))


# ------------------------------------------------------------------ determinism and errors


def _run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    occ = room(8.0, 8.0)
    occ[50:70, 50:70] = True
    w = World(occ, RES, (0.0, 0.0), seed=seed)
    w.add_robot("r1", Pose(1.5, 1.5, 0.0), laser=LaserSpec(noise_std=0.02, dropout=0.05),
                odom_noise=OdomNoise(trans_std_per_m=0.02, rot_std_per_rad=0.02, rot_std_per_m=0.01))
    for _ in range(2):
        w.add_walker(w.random_free_pose())
    w.add_person(6.0, 6.0)
    scans, odo, objs = [], [], []
    for k in range(150):
        w.set_command("r1", 0.4, 0.5 * math.sin(0.05 * k))
        w.step(0.1)
        scans.append(w.scan("r1"))
        p = w.odom("r1")[0]
        odo.append((p.x, p.y, p.theta))
        objs.append([o[:3] for o in w.objects()])
    return np.array(scans), np.array(odo), np.array(objs)


def test_determinism_per_seed():
    a, b, c = _run(5), _run(5), _run(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[2], c[2])


def test_bad_input_is_a_clear_value_error():
    with pytest.raises(WorldError, match="2-D"):
        World(np.zeros(5, bool), RES, (0, 0))
    with pytest.raises(WorldError, match="resolution"):
        World(empty(), 0.0, (0, 0))
    with pytest.raises(WorldError, match="dtype"):
        World(np.zeros((4, 4)), RES, (0, 0))
    with pytest.raises(WorldError, match="unknown"):
        World(np.full((4, 4), -1, np.int8), RES, (0, 0))
    assert World(np.array([[0, 100]], np.int8), RES, (0, 0)).occupied.tolist() == [[False, True]]
    with pytest.raises(WorldError, match="origin"):
        World(empty(), RES, (0.0,))
    w = World(wall_column(5.0), RES, (0, 0))
    with pytest.raises(PlacementError, match="overlaps"):
        w.add_robot("r1", Pose(4.9, 5.0, 0.0))
    w.add_robot("r1", Pose(2.0, 5.0, 0.0))
    with pytest.raises(WorldError, match="already"):
        w.add_robot("r1", Pose(3.0, 3.0, 0.0))
    with pytest.raises(WorldError, match="no robot"):
        w.scan("nope")
    with pytest.raises(WorldError, match="dt"):
        w.step(0.0)
    with pytest.raises(WorldError, match="finite"):
        w.set_command("r1", float("nan"), 0.0)
    with pytest.raises(PlacementError):
        w.add_person(2.1, 5.0)
    with pytest.raises(PlacementError):
        w.add_walker(Pose(5.0, 2.0, 0.0))
    with pytest.raises(WorldError, match="readings"):
        LaserSpec(readings=1)
    with pytest.raises(WorldError, match="dropout"):
        LaserSpec(dropout=1.5)
    with pytest.raises(WorldError, match="radius"):
        RobotSpec(radius=0.0)
    with pytest.raises(WorldError, match="trans_std_per_m"):
        OdomNoise(trans_std_per_m=-0.1)
    assert issubclass(WorldError, ValueError) and issubclass(PlacementError, WorldError)
