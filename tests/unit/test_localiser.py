"""Particle-filter localiser: SE(2) algebra, likelihood field against brute force, motion model,
resampling, closed-loop tracking in the simulated office with drifting odometry, recovery,
determinism, bad input and a lost filter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd import localiser
from navd.grid import load_map_yaml
from navd.localiser import Estimate, Localiser, LocaliserConfig, LocaliserError, compose, inverse
from navd.robot import RobotGeometry
from services.sim.world import LaserSpec, OdomNoise, Pose, RobotSpec, World

ROOT = Path(__file__).resolve().parents[2]
OFFICE = ROOT / "configs" / "maps" / "demo_world.yaml"

RANGE_MAX = 8.0
ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 361)  # SICK LMS200, 0.5 deg
DRIFT = OdomNoise(trans_std_per_m=0.05, rot_std_per_rad=0.05, trans_scale=0.02, rot_scale=0.03)
START = Pose(1.0, 1.5, 0.0)
# ~32 m through the office: along the corridor and back, through the door, across the left room,
# through the doorway into the right room, up, down and back out.
ROUTE = [(8.5, 1.5), (4.0, 1.5), (4.0, 4.5), (5.0, 6.5), (8.0, 6.5), (8.0, 8.5), (8.5, 4.5), (7.5, 6.5),
         (5.0, 6.5)]


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    localiser.warm_up()


@pytest.fixture(scope="module")
def office():
    return load_map_yaml(OFFICE)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ------------------------------------------------------------------ SE(2)

coord = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)
poses = st.tuples(coord, coord, angle)


def close(a, b, tol=1e-9) -> bool:
    return abs(a[0] - b[0]) < tol and abs(a[1] - b[1]) < tol and abs(wrap(a[2] - b[2])) < tol


def matrix(p) -> np.ndarray:
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


@settings(max_examples=100, deadline=None)
@given(poses, poses, poses)
def test_se2_group_laws(a, b, c):
    ident = (0.0, 0.0, 0.0)
    assert close(compose(a, inverse(a)), ident, 1e-7)
    assert close(compose(inverse(a), a), ident, 1e-7)
    assert close(compose(ident, a), a) and close(compose(a, ident), a)
    assert close(inverse(inverse(a)), a, 1e-7)
    assert close(compose(compose(a, b), c), compose(a, compose(b, c)), 1e-7)
    assert close(inverse(compose(a, b)), compose(inverse(b), inverse(a)), 1e-7)
    # the same as homogeneous matrices
    m = matrix(a) @ matrix(b)
    ab = compose(a, b)
    assert np.allclose(matrix(ab), m, atol=1e-9)
    assert -math.pi <= ab[2] < math.pi


def test_compose_by_hand():
    # a robot at (1, 2) facing +y sees a point 1 m ahead and 0.5 m to its left at (0.5, 3)
    p = compose((1.0, 2.0, math.pi / 2), (1.0, 0.5, 0.0))
    assert close(p, (0.5, 3.0, math.pi / 2))


# ------------------------------------------------------------------ the likelihood field


def brute_face_distance(cells: np.ndarray, res: float, origin, x: float, y: float) -> float:
    """Exact distance from (x, y) to the union of the given map cells (squares)."""
    iy, ix = np.nonzero(cells)
    if iy.size == 0:
        return math.inf
    cx = origin[0] + (ix + 0.5) * res
    cy = origin[1] + (iy + 0.5) * res
    dx = np.maximum(np.abs(x - cx) - res / 2, 0.0)
    dy = np.maximum(np.abs(y - cy) - res / 2, 0.0)
    return float(np.hypot(dx, dy).min())


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.05, 0.1, 0.02]))
def test_field_is_the_distance_to_the_nearest_wall_face(seed, res):
    rng = np.random.default_rng(seed)
    walls = rng.random((9, 11)) < 0.2
    walls[4, 2:7] = True  # at least one wall run
    origin = (-0.3, 0.45)
    loc = Localiser(walls, res, origin, LocaliserConfig(particles=4))
    f = loc.field
    fres = loc.field_resolution
    assert f.shape == (walls.shape[0] * round(res / fres), walls.shape[1] * round(res / fres))
    # every fine cell centre: free cells measure to the walls, wall cells to the free space
    k = f.shape[0] // walls.shape[0]
    for iy in range(f.shape[0]):
        for ix in range(f.shape[1]):
            x = origin[0] + (ix + 0.5) * fres
            y = origin[1] + (iy + 0.5) * fres
            inside = walls[iy // k, ix // k]
            exact = brute_face_distance(~walls if inside else walls, res, origin, x, y)
            assert (f[iy, ix] < 0) == inside
            # the transform measures centre to centre less half a cell: exact along the axes,
            # at most (sqrt 2 - 1) / 2 of a fine cell long near corners
            assert exact - 1e-9 <= abs(f[iy, ix]) <= exact + 0.21 * fres + 1e-9


def test_field_without_walls_or_without_free_space():
    for walls in (np.zeros((5, 6), bool), np.ones((5, 6), bool)):
        loc = Localiser(walls, 0.1, (0.0, 0.0), LocaliserConfig(particles=4))
        assert np.isinf(loc.field).all()
        assert np.isinf(loc.distance(np.array([0.25]), np.array([0.25]))).all()


def brute_scan_loglik(loc: Localiser, pose, ranges, angles, range_max) -> float:
    """The measurement model written out once more, per beam, from the field and the config."""
    cfg = loc.cfg
    f, fres = loc.field, loc.field_resolution
    back = 0.5 * cfg.sigma_hit

    def cell(px, py):
        ix = math.floor((px - loc.origin[0]) / fres)
        iy = math.floor((py - loc.origin[1]) / fres)
        return (iy, ix) if 0 <= iy < f.shape[0] and 0 <= ix < f.shape[1] else None

    def logp(d):
        g = math.exp(-0.5 * (d / cfg.sigma_hit) ** 2) / (cfg.sigma_hit * math.sqrt(2 * math.pi))
        return math.log(cfg.z_hit * (g if math.isfinite(d) else 0.0) + cfg.z_rand / range_max)

    x, y, th = pose
    total = 0.0
    for r, a in zip(ranges, angles):
        if not (math.isfinite(r) and 0 < r < range_max):
            continue
        c = cell(x + r * math.cos(th + a), y + r * math.sin(th + a))
        if c is None:
            total += math.log(cfg.z_rand / range_max)
            continue
        v = logp(abs(f[c]))
        if r > back:
            q = cell(x + (r - back) * math.cos(th + a), y + (r - back) * math.sin(th + a))
            if q is not None and f[q] < 0:
                v = min(v, logp(back - f[q]))
        total += v
    return total


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_scan_likelihood_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    walls = rng.random((30, 40)) < 0.08
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    loc = Localiser(walls, 0.1, (1.0, -2.0), LocaliserConfig(particles=4))
    n = 12
    angles = np.sort(rng.uniform(-math.pi, math.pi, n))
    ranges = rng.uniform(0.02, 6.0, n)
    ranges[rng.random(n) < 0.2] = RANGE_MAX  # no returns
    ranges[0] = np.nan
    poses = np.column_stack([rng.uniform(0.5, 5.5, 6), rng.uniform(-2.5, 1.5, 6), rng.uniform(-4, 4, 6)])
    got = loc.scan_loglik(poses, ranges, angles, RANGE_MAX)
    want = [brute_scan_loglik(loc, p, ranges, angles, RANGE_MAX) for p in poses]
    assert np.allclose(got, want, atol=1e-4)  # float32 table


def test_thin_walls_do_not_alias(office):
    """A pose one wall-thickness too far (endpoints on the wall's back face) scores worse than
    the truth: the corridor wall of the office is 0.1 m thick."""
    loc = Localiser(office.occupied(), office.resolution, office.origin)
    w = World(office.occupied(), office.resolution, office.origin, seed=1)
    w.add_robot("r", Pose(8.3, 6.2, -math.pi / 2))  # facing the 0.1 m wall at y = 3.0..3.1
    ranges = w.scan("r")
    ys = np.linspace(-0.15, 0.15, 61)
    poses = np.column_stack([np.full_like(ys, 8.3), 6.2 + ys, np.full_like(ys, -math.pi / 2)])
    ll = loc.scan_loglik(poses, ranges, w.laser_angles("r"), RANGE_MAX)
    best = ys[np.argmax(ll)]
    assert abs(best) <= 0.01
    assert ll[np.argmin(np.abs(ys + 0.1))] < ll.max() - 5.0  # 0.1 m too far: through the wall


def test_likelihood_peaks_at_the_true_pose_with_a_laser_offset(office):
    off = 0.2
    loc = Localiser(office.occupied(), office.resolution, office.origin, geometry=RobotGeometry(laser_offset=off))
    w = World(office.occupied(), office.resolution, office.origin, seed=2)
    w.add_robot("r", Pose(7.6, 5.1, 2.3), spec=RobotSpec(laser_offset=off))
    ranges, angles = w.scan("r"), w.laser_angles("r")
    d = np.linspace(-0.1, 0.1, 9)
    gx, gy, gt = np.meshgrid(d, d, d / 2)
    poses = np.column_stack([7.6 + gx.ravel(), 5.1 + gy.ravel(), 2.3 + gt.ravel()])
    ll = loc.scan_loglik(poses, ranges, angles, RANGE_MAX)
    assert np.allclose(poses[np.argmax(ll)], (7.6, 5.1, 2.3), atol=1e-9)


# ------------------------------------------------------------------ motion, resampling, estimate


def open_room(**kw) -> Localiser:
    walls = np.zeros((100, 100), bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    return Localiser(walls, 0.1, (0.0, 0.0), LocaliserConfig(**kw))


NO_SCAN = (np.full(3, RANGE_MAX), np.array([-0.5, 0.0, 0.5]))  # all no-returns: motion only


@pytest.mark.parametrize("delta", [(0.3, 0.0, 0.0), (0.3, 0.05, 0.4), (-0.2, 0.01, -0.1), (0.0, 0.0, 1.2),
                                   (-0.15, -0.02, 2.0)])
def test_noise_free_motion_follows_odometry_exactly(delta):
    loc = open_room(alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0, particles=50)
    o0 = (2.0, 3.0, 0.7)
    loc.reset((5.0, 5.0, -1.0), std_xy=0.5, std_theta=0.5)
    loc.update(o0, *NO_SCAN, RANGE_MAX, 0.0)
    before = loc.particles.copy()
    o1 = compose(o0, delta)
    loc.update(o1, *NO_SCAN, RANGE_MAX, 0.1)
    for p, q in zip(before, loc.particles):
        assert close(compose(tuple(p), delta), tuple(q), 1e-9)


def test_motion_noise_follows_the_alphas():
    n = 20000
    loc = open_room(alpha1=0.0, alpha2=0.0, alpha3=0.04, alpha4=0.0, particles=n)
    loc.reset((5.0, 5.0, 0.0), 0.0, 0.0)
    loc.update((0.0, 0.0, 0.0), *NO_SCAN, RANGE_MAX, 0.0)
    loc.update((0.5, 0.0, 0.0), *NO_SCAN, RANGE_MAX, 0.1)
    p = loc.particles
    assert abs(np.std(p[:, 0]) - 0.2 * 0.5) < 0.005  # sqrt(alpha3) * trans
    assert np.allclose(p[:, 1], 5.0) and np.allclose(p[:, 2], 0.0)
    # reversing is a negative translation, not two half turns: the heading stays tight
    loc = open_room(particles=2000)
    loc.reset((5.0, 5.0, 0.0), 0.0, 0.0)
    loc.update((0.0, 0.0, 0.0), *NO_SCAN, RANGE_MAX, 0.0)
    loc.update((-0.2, 0.0, 0.0), *NO_SCAN, RANGE_MAX, 0.1)
    p = loc.particles
    assert abs(np.mean(p[:, 0]) - 4.8) < 0.01
    assert np.std(p[:, 2]) < 0.2 * math.sqrt(2 * loc.cfg.alpha2) + 0.01


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=60), st.floats(0, 1, exclude_max=True))
def test_systematic_resampling_keeps_each_share(raw, u):
    w = np.array(raw) + 1e-12
    w /= w.sum()
    idx = localiser._systematic(w, u)
    n = len(w)
    assert idx.shape == (n,) and np.all(np.diff(idx) >= 0) and idx.min() >= 0 and idx.max() < n
    counts = np.bincount(idx, minlength=n)
    # low variance: particle i is drawn floor(N w_i) or ceil(N w_i) times
    assert np.all(counts >= np.floor(n * w - 1e-9)) and np.all(counts <= np.ceil(n * w + 1e-9))


def test_estimate_is_the_weighted_mean_with_a_circular_heading():
    loc = open_room(particles=4000)
    loc.reset((5.0, 4.0, math.pi), std_xy=0.1, std_theta=0.05)  # headings straddle +-pi
    est = loc.update((0.0, 0.0, 0.0), *NO_SCAN, RANGE_MAX, 0.0)
    assert isinstance(est, Estimate) and not est.updated and not est.lost
    assert abs(est.x - 5.0) < 0.01 and abs(est.y - 4.0) < 0.01
    assert abs(wrap(est.theta - math.pi)) < 0.005
    assert est.cov.shape == (3, 3) and np.allclose(est.cov, est.cov.T)
    assert np.all(np.linalg.eigvalsh(est.cov) >= 0)
    assert np.allclose(np.sqrt(np.diag(est.cov)), (0.1, 0.1, 0.05), rtol=0.1)
    assert est.n_eff == pytest.approx(4000)
    with pytest.raises(ValueError):
        est.cov[0, 0] = 1.0


def test_correction_maps_odometry_onto_the_estimate():
    loc = open_room()
    loc.reset((5.0, 4.0, 1.0))
    odom = (2.0, -1.0, -0.5)
    est = loc.update(odom, *NO_SCAN, RANGE_MAX, 0.0)
    assert close(loc.correct(odom), est.pose, 1e-9)
    assert close(compose(est.correction, odom), est.pose, 1e-9)
    # between scans: odometry moved by delta, the corrected pose moves by the same delta
    delta = (0.3, 0.1, 0.2)
    assert close(loc.correct(compose(odom, delta)), compose(est.pose, delta), 1e-9)


def test_views_are_read_only():
    loc = open_room(particles=10)
    loc.reset((5.0, 5.0, 0.0))
    with pytest.raises(ValueError):
        loc.particles[0, 0] = 1.0
    with pytest.raises(ValueError):
        loc.weights[0] = 1.0
    with pytest.raises(ValueError):
        loc.field[0, 0] = 1.0


def test_measurement_runs_only_after_enough_motion(office):
    loc = Localiser(office.occupied(), office.resolution, office.origin)
    w = World(office.occupied(), office.resolution, office.origin, seed=3)
    w.add_robot("r", START)
    scan, ang = w.scan("r"), w.laser_angles("r")
    o = (START.x, START.y, START.theta)
    assert loc.update(o, scan, ang, RANGE_MAX, 0.0).updated  # first scan after a reset
    assert not loc.update(o, scan, ang, RANGE_MAX, 0.1).updated  # standing still
    assert not loc.update(compose(o, (0.04, 0.0, 0.04)), scan, ang, RANGE_MAX, 0.2).updated
    assert loc.update(compose(o, (0.06, 0.0, 0.0)), scan, ang, RANGE_MAX, 0.3).updated
    assert loc.update(compose(o, (0.06, 0.0, 0.12)), scan, ang, RANGE_MAX, 0.4).updated  # turned
    assert loc.updates == 3 and loc.last_stamp == 0.4


# ------------------------------------------------------------------ closed loop in the simulator


def drive(grid, cfg: LocaliserConfig, seed: int, start_error=(0.0, 0.0, 0.0), std=(None, None)):
    """Drive ROUTE on the true pose (a scripted path); feed the localiser the drifting odometry and
    the simulated LMS200. Rows: distance driven, localiser error, heading error, odometry error."""
    w = World(grid.occupied(), grid.resolution, grid.origin, seed=seed)
    w.add_robot("r", START, laser=LaserSpec(noise_std=0.01, dropout=0.01), odom_noise=DRIFT)
    loc = Localiser(grid.occupied(), grid.resolution, grid.origin, cfg)
    loc.reset((START.x + start_error[0], START.y + start_error[1], START.theta + start_error[2]), *std)
    ang = w.laser_angles("r")
    rows = []
    dist, prev, k = 0.0, START, 0
    while k < len(ROUTE):
        tp = w.true_pose("r")
        gx, gy = ROUTE[k]
        if math.hypot(gx - tp.x, gy - tp.y) < 0.15:
            k += 1
            continue
        err = wrap(math.atan2(gy - tp.y, gx - tp.x) - tp.theta)
        if abs(err) > 0.3:
            w.set_command("r", 0.0, max(-1.0, min(1.0, 2 * err)))
        else:
            w.set_command("r", 0.4, 2 * err)
        w.step(0.1)
        tp = w.true_pose("r")
        od, _, _ = w.odom("r")
        dist += math.hypot(tp.x - prev.x, tp.y - prev.y)
        prev = tp
        odom = (od.x, od.y, od.theta)
        est = loc.update(odom, w.scan("r"), ang, RANGE_MAX, w.time)
        assert np.isfinite([est.x, est.y, est.theta, est.n_eff]).all()
        assert close(loc.correct(odom), est.pose, 1e-9)
        rows.append((dist, math.hypot(est.x - tp.x, est.y - tp.y), abs(wrap(est.theta - tp.theta)),
                     math.hypot(od.x - tp.x, od.y - tp.y), est.lost))
    assert w.collisions("r") == 0
    return np.array(rows, dtype=float), loc


@pytest.mark.parametrize("seed", [0, 1])
def test_tracks_the_office_route_while_odometry_drifts(office, seed):
    rows, loc = drive(office, LocaliserConfig(seed=seed), seed)
    dist, err, head, odom_err, lost = rows.T
    settled = dist > 3.0
    print(f"\nseed {seed}: {dist[-1]:.1f} m, {len(rows)} scans, {loc.updates} updates; odometry error "
          f"end {odom_err[-1]:.3f} m max {odom_err.max():.3f} m; localiser after 3 m: max "
          f"{err[settled].max():.3f} m mean {err[settled].mean():.3f} m, heading max "
          f"{math.degrees(head[settled].max()):.2f} deg")
    assert dist[-1] > 28.0
    assert odom_err[-1] > 0.3  # raw odometry is off by the end...
    assert err[settled].max() < 0.1  # ... the localiser is not, at any scan
    assert head[settled].max() < math.radians(5.0)
    assert err[settled].mean() < 0.03
    assert not lost.any()


@pytest.mark.parametrize("start_error", [(0.3, 0.0, math.radians(10)), (-0.21, 0.21, math.radians(-10))])
def test_recovers_from_a_wrong_initial_pose(office, start_error):
    rows, _ = drive(office, LocaliserConfig(), 4, start_error=start_error)
    dist, err, head, _, _ = rows.T
    assert err[0] > 0.15  # it did start off
    later = dist > 4.0
    print(f"\nstart error {start_error}: first {err[0]:.3f} m, after 4 m max {err[later].max():.3f} m")
    assert err[later].max() < 0.1 and head[later].max() < math.radians(5.0)


def test_runs_are_deterministic_per_seed(office):
    a, la = drive(office, LocaliserConfig(seed=7), 5)
    b, lb = drive(office, LocaliserConfig(seed=7), 5)
    assert np.array_equal(a, b) and np.array_equal(la.particles, lb.particles)
    assert np.array_equal(la.weights, lb.weights)
    loc1 = Localiser(office.occupied(), office.resolution, office.origin, LocaliserConfig(seed=1))
    loc2 = Localiser(office.occupied(), office.resolution, office.origin, LocaliserConfig(seed=2))
    loc1.reset((1.0, 1.5, 0.0))
    loc2.reset((1.0, 1.5, 0.0))
    assert not np.array_equal(loc1.particles, loc2.particles)


# ------------------------------------------------------------------ a lost filter


def test_a_map_without_walls_explains_nothing_and_the_filter_keeps_odometry():
    # no walls at all: every return ends short of any mapped wall (there is none), so every scan is
    # occluded: no measurement, no lost, no recovery spread; odometry carries the particles
    loc = Localiser(np.zeros((50, 50), bool), 0.1, (0.0, 0.0), LocaliserConfig(particles=200))
    loc.reset((2.5, 2.5, 0.0))
    ranges = np.full(ANGLES.size, 2.0)
    for k in range(6):
        est = loc.update((0.1 * k, 0.0, 0.0), ranges, ANGLES, RANGE_MAX, 0.1 * k)
        assert not est.updated and not est.lost
        assert np.isfinite([est.x, est.y, est.theta, est.n_eff]).all() and np.isfinite(est.cov).all()
        assert np.isfinite(loc.particles).all() and loc.weights.sum() == pytest.approx(1.0)
    assert loc.lost_count == 0 and loc.occluded == 6
    assert abs(est.x - 3.0) < 0.1 and abs(est.y - 2.5) < 0.1     # 0.5 m of odometry from the reset


def test_lost_far_off_the_map_and_on_a_solid_map(office):
    # particles a million metres away: every endpoint is off the map (and no int overflow)
    loc = Localiser(office.occupied(), office.resolution, office.origin, LocaliserConfig(particles=100))
    loc.reset((1e6, -1e6, 0.0))
    w = World(office.occupied(), office.resolution, office.origin)
    w.add_robot("r", START)
    est = loc.update((0.0, 0.0, 0.0), w.scan("r"), w.laser_angles("r"), RANGE_MAX, 0.0)
    assert est.lost and np.isfinite([est.x, est.y, est.n_eff]).all()
    # a solid map (no free cell: the field is inf) has no face to check a beam against: occluded
    loc = Localiser(np.ones((20, 20), bool), 0.1, (0.0, 0.0), LocaliserConfig(particles=50))
    est = loc.update((1.0, 1.0, 0.0), np.full(5, 0.5), np.linspace(-1, 1, 5), RANGE_MAX, 0.0)
    assert not est.lost and loc.occluded == 1 and np.isfinite(loc.weights).all()


def test_lost_then_found_again(office):
    """Told it is 0.7 m and 30 deg from the truth with a tight spread, no particle explains the
    first scan: the filter reports lost, injects recovery particles and finds the robot again."""
    rows, loc = drive(office, LocaliserConfig(), 6, start_error=(0.5, 0.5, math.radians(30)))
    dist, err, _, _, lost = rows.T
    assert err[0] > 0.4 and lost[0]
    assert loc.lost_count >= 1
    assert err[dist > 3.0].max() < 0.1 and not lost[dist > 3.0].any()


def test_no_usable_return_skips_the_measurement():
    loc = open_room()
    loc.reset((5.0, 5.0, 0.0))
    r = np.array([np.nan, np.inf, 0.0, -1.0, RANGE_MAX, 9.0])
    est = loc.update((0.0, 0.0, 0.0), r, np.linspace(-1, 1, 6), RANGE_MAX, 0.0)
    assert not est.updated and not est.lost and np.isfinite(est.x)


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize("kw", [
    dict(particles=0), dict(particles=2.5), dict(particles=True), dict(beams=0), dict(sigma_hit=0.0),
    dict(sigma_hit=float("nan")), dict(z_hit=-0.1), dict(z_rand=0.0), dict(alpha1=-0.1),
    dict(alpha4=float("inf")), dict(update_min_d=-1.0), dict(update_min_a="x"), dict(resample_neff=1.5),
    dict(init_std_xy=-0.1), dict(power=0.0), dict(seed=-1), dict(seed=1.0), dict(enabled="yes"),
])
def test_bad_config_is_refused(kw):
    with pytest.raises(LocaliserError):
        LocaliserConfig(**kw)
    assert issubclass(LocaliserError, ValueError)


@pytest.mark.parametrize("walls, res, origin", [
    (np.zeros(5, bool), 0.1, (0, 0)), (np.zeros((0, 4), bool), 0.1, (0, 0)),
    (np.zeros((4, 4)), 0.1, (0, 0)), (np.full((4, 4), -1, np.int8), 0.1, (0, 0)),
    (np.zeros((4, 4), bool), 0.0, (0, 0)), (np.zeros((4, 4), bool), float("nan"), (0, 0)),
    (np.zeros((4, 4), bool), 0.1, (0,)), (np.zeros((4, 4), bool), 0.1, (0, float("inf"))),
    (np.zeros((4, 4), bool), 0.1, None),
])
def test_bad_map_is_refused(walls, res, origin):
    with pytest.raises(LocaliserError):
        Localiser(walls, res, origin)


def test_integer_walls_are_accepted():
    walls = np.zeros((10, 10), np.int8)
    walls[5, :] = 100
    loc = Localiser(walls, 0.1, (0.0, 0.0))
    assert (loc.field < 0).any()
    with pytest.raises(LocaliserError):
        Localiser(walls, 0.1, (0.0, 0.0), cfg="fast")  # type: ignore[arg-type]


def test_bad_update_input_is_refused_and_changes_nothing():
    loc = open_room(particles=20)
    loc.reset((5.0, 5.0, 0.0))
    ok_r, ok_a = np.full(5, 2.0), np.linspace(-1, 1, 5)
    loc.update((0.0, 0.0, 0.0), ok_r, ok_a, RANGE_MAX, 0.0)
    before = loc.particles.copy()
    bad = [
        ((0.0, 0.0), ok_r, ok_a, RANGE_MAX, 0.1),
        ((0.0, float("nan"), 0.0), ok_r, ok_a, RANGE_MAX, 0.1),
        ("pose", ok_r, ok_a, RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), ok_r, ok_a[:4], RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), ok_r.reshape(5, 1), ok_a, RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), np.array([]), np.array([]), RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), ok_r, np.array([0, 1, np.nan, 2, 3]), RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), np.array(["a"] * 5), ok_a, RANGE_MAX, 0.1),
        ((0.1, 0.0, 0.0), ok_r, ok_a, 0.0, 0.1),
        ((0.1, 0.0, 0.0), ok_r, ok_a, float("inf"), 0.1),
        ((0.1, 0.0, 0.0), ok_r, ok_a, RANGE_MAX, float("nan")),
        ((0.1, 0.0, 0.0), ok_r, ok_a, RANGE_MAX, None),
    ]
    for args in bad:
        with pytest.raises(LocaliserError):
            loc.update(*args)
    assert np.array_equal(loc.particles, before)
    with pytest.raises(LocaliserError):
        loc.reset((1.0, 2.0, 0.0), std_xy=-1.0)
    with pytest.raises(LocaliserError):
        loc.reset((1.0, 2.0))
    with pytest.raises(LocaliserError):
        loc.correct((1.0, float("inf"), 0.0))


def test_a_u_of_unmapped_crates_in_a_featureless_hall_is_not_lost():
    """A 30 m x 5 m hall (nothing along it to fix x) and a 3 m deep U of crates the map does not
    show. Driving into the U, every beam ends short of the mapped walls: that is occlusion, not a
    lost filter. Before, recovery particles spread metres along the hall and the estimate ran
    ~20 m down it (the robot 'reached' a goal it was 20 m from). Odometry is perfect here: the
    estimate must stay with it."""
    res = 0.05
    hall = np.zeros((100, 600), bool)
    hall[:3, :] = hall[-3:, :] = True
    hall[:, :3] = hall[:, -3:] = True
    truth = hall.copy()
    for x0, y0, x1, y1 in [(12.0, 1.4, 15.0, 1.6), (12.0, 3.4, 15.0, 3.6), (14.8, 1.4, 15.0, 3.6)]:
        truth[int(y0 / res):int(y1 / res), int(x0 / res):int(x1 / res)] = True
    w = World(truth, res, (0.0, 0.0), seed=3)
    w.add_robot("r", Pose(2.0, 2.5, 0.0), laser=LaserSpec(noise_std=0.01))
    loc = Localiser(hall, res, (0.0, 0.0), LocaliserConfig())
    loc.reset((2.0, 2.5, 0.0))
    ang = w.laser_angles("r")
    worst = 0.0
    turned = False
    for k in range(400):               # 0.5 m/s into the U, turn about near its end, out
        tp = w.true_pose("r")
        if not turned and tp.x < 13.5:        # 0.4 m to stop at a_max: ~0.6 m from the U's end
            w.set_command("r", 0.5, 0.0)
        else:
            turned = True
            err = wrap(math.pi - tp.theta)
            w.set_command("r", 0.5 if abs(err) < 0.2 else 0.0, max(-1.0, min(1.0, 2.0 * err)))
        w.step(0.1)
        tp = w.true_pose("r")
        od, _, _ = w.odom("r")
        est = loc.update((od.x, od.y, od.theta), w.scan("r"), ang, RANGE_MAX, w.time)
        assert not est.lost, f"lost at k={k}, truth ({tp.x:.2f}, {tp.y:.2f})"
        worst = max(worst, math.hypot(est.x - tp.x, est.y - tp.y))
    assert w.collisions("r") == 0
    assert loc.occluded > 20              # inside the U the map could check nothing
    assert worst < 0.3, worst
