"""The trajectory-scoring controller (navd/dwa.py) in closed-loop kinematic rollouts.

The worlds are analytic (circles and wall segments) with a tiny ray-caster, so contact is judged
exactly, independently of the controller's own geometry.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from navd import dwa
from navd.dwa import ControlResult, TrajectoryConfig, TrajectoryController, TrajectoryInputError

ANGLES = np.radians(np.linspace(-90.0, 90.0, 361))
RANGE_MAX = 8.0


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    dwa.warm_up()


class World:
    """Circles (cx, cy, r) and wall segments (x1, y1, x2, y2) in the map frame."""

    def __init__(self, circles=(), segments=()):
        self.c = np.asarray(circles, dtype=float).reshape(-1, 3)
        self.s = np.asarray(segments, dtype=float).reshape(-1, 4)

    def scan(self, x, y, th, angles=ANGLES):
        d = np.stack((np.cos(th + angles), np.sin(th + angles)), axis=1)  # (n, 2)
        best = np.full(angles.shape, np.inf)
        if len(self.c):
            f = np.array([x, y])[None, :] - self.c[:, :2]              # (m, 2)
            b = d @ f.T                                              # (n, m)
            cc = (f * f).sum(1) - self.c[:, 2] ** 2                 # (m,)
            disc = b * b - cc[None, :]
            t = -b - np.sqrt(np.maximum(disc, 0.0))
            t = np.where((disc >= 0) & (t > 0), t, np.inf)
            best = np.minimum(best, t.min(1))
        if len(self.s):
            p = self.s[:, :2]
            e = self.s[:, 2:] - p                                    # (m, 2)
            o = np.array([x, y])
            den = d[:, 0:1] * e[None, :, 1] - d[:, 1:2] * e[None, :, 0]   # (n, m)
            w = p[None, :, :] - o[None, None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
                u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
            t = np.where((np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1), t, np.inf)
            best = np.minimum(best, t.min(1))
        best[best >= RANGE_MAX] = np.inf
        return best

    def clearance(self, x, y, radius):
        """Distance from a disc of radius at (x, y) to the nearest surface (< 0: contact)."""
        best = np.inf
        if len(self.c):
            best = min(best, float((np.hypot(self.c[:, 0] - x, self.c[:, 1] - y) - self.c[:, 2]).min()))
        if len(self.s):
            p = self.s[:, :2]
            e = self.s[:, 2:] - p
            t = np.clip(((x - p[:, 0]) * e[:, 0] + (y - p[:, 1]) * e[:, 1]) / np.maximum((e * e).sum(1), 1e-12), 0, 1)
            best = min(best, float(np.hypot(p[:, 0] + t * e[:, 0] - x, p[:, 1] + t * e[:, 1] - y).min()))
        return best - radius


def box(x0, y0, x1, y1):
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def to_robot(pts, x, y, th):
    d = np.asarray(pts, float) - (x, y)
    c, s = math.cos(th), math.sin(th)
    return np.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), axis=1)


def rollout(world, path, pose, cfg, steps, *, v0=0.0, w0=0.0, goal_tol=0.2, obstacles=None, substeps=8):
    """Drive the robot with the controller's commands (perfect tracking); returns the log."""
    ctl = TrajectoryController(cfg)
    x, y, th = pose
    v, w = v0, w0
    path = np.asarray(path, float)
    log = {"min_clear": math.inf, "results": [], "poses": [(x, y, th)], "reached": False}
    i0 = 0
    for _ in range(steps):
        # the navigator hands over the path from the nearest point on (here: a few points ahead)
        d = np.hypot(path[i0:i0 + 20, 0] - x, path[i0:i0 + 20, 1] - y)
        i0 += int(np.argmin(d))
        rest = path[i0:]
        goal_dist = float(np.hypot(*(path[i0] - (x, y))) + np.hypot(*np.diff(rest, axis=0).T).sum())
        if math.hypot(path[-1, 0] - x, path[-1, 1] - y) < goal_tol:
            log["reached"] = True
            break
        obs = obstacles(x, y, th) if obstacles else None
        res = ctl(world.scan(x, y, th), ANGLES, to_robot(rest, x, y, th), v, w, obstacles=obs,
                  goal_dist=goal_dist)
        log["results"].append(res)
        v, w = res.v, res.w
        h = cfg.dt / substeps
        for _ in range(substeps):
            if abs(w) > 1e-12:
                x += v / w * (math.sin(th + w * h) - math.sin(th))
                y -= v / w * (math.cos(th + w * h) - math.cos(th))
            else:
                x += v * h * math.cos(th)
                y += v * h * math.sin(th)
            th += w * h
            log["min_clear"] = min(log["min_clear"], world.clearance(x, y, cfg.radius))
        log["poses"].append((x, y, th))
    return log


# ---------------------------------------------------------------------------------------------


def test_straight_corridor_drives_at_v_max():
    cfg = TrajectoryConfig()
    world = World(segments=[(-1, 0.6, 20, 0.6), (-1, -0.6, 20, -0.6)])
    path = np.stack((np.linspace(0, 10, 201), np.zeros(201)), axis=1)
    res = TrajectoryController(cfg)(world.scan(0, 0, 0), ANGLES, path, cfg.v_max, 0.0)
    assert res.ok and res.reason == "ok"
    assert res.v == pytest.approx(cfg.v_max) and res.w == pytest.approx(0.0)
    assert res.clearance == pytest.approx(0.6 - cfg.radius, abs=1e-6)
    # from standstill it accelerates at a_max to v_max and stays centred
    log = rollout(world, path, (0.0, 0.0, 0.0), cfg, 40)
    vs = [r.v for r in log["results"]]
    assert vs[-1] == pytest.approx(cfg.v_max)
    assert max(abs(p[1]) for p in log["poses"]) < 0.01
    assert log["min_clear"] > 0.3


def test_wall_dead_ahead_stops_without_contact():
    cfg = TrajectoryConfig()
    world = World(segments=[(1.5, -3, 1.5, 3), (-1, 1.5, 1.5, 1.5), (-1, -1.5, 1.5, -1.5)])
    path = np.stack((np.linspace(0, 5, 101), np.zeros(101)), axis=1)
    log = rollout(world, path, (0.0, 0.0, 0.0), cfg, 150, v0=cfg.v_max)
    assert log["min_clear"] >= 0.0
    assert all(r.clearance >= 0 for r in log["results"] if r.ok)
    last = log["results"][-1]
    assert last.v == 0.0 and not last.ok and last.reason in ("stalled", "blocked")
    x = log["poses"][-1][0]
    assert 1.5 - cfg.radius - 0.1 < x < 1.5 - cfg.radius
    # it brakes in time: within 0.1 m of contact it is already slow
    near = [r.v for r, p in zip(log["results"], log["poses"]) if p[0] > 1.5 - cfg.radius - 0.1]
    assert near and max(near) < 0.1


@pytest.mark.parametrize("y0", [0.0, 0.04, -0.06])
def test_passes_a_gap_two_centimetres_wider_than_the_body(y0):
    cfg = TrajectoryConfig()
    half = cfg.radius + 0.01
    world = World(segments=box(2.0, half, 2.2, 3.0) + box(2.0, -3.0, 2.2, -half))
    path = np.stack((np.linspace(0, 4, 81), np.zeros(81)), axis=1)
    log = rollout(world, path, (0.0, y0, 0.0), cfg, 400)
    assert log["min_clear"] >= 0.0
    assert log["reached"], log["poses"][-1]
    in_gap = [r.v for r, p in zip(log["results"], log["poses"]) if 1.9 < p[0] < 2.2]
    assert in_gap and max(in_gap) < 0.7 * cfg.v_max  # slowed down in the gap


def _field(seed, fill=0.25, pitch=0.15, r=0.075, size=4.5, keep=0.06):
    """A BARN-like field of cylinders and a wiggly path with a corridor carved around it
    (cylinders within radius + keep of the path removed)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(0, size, pitch) + 1.0
    cx, cy = np.meshgrid(xs, xs - size / 2)
    occ = rng.random(cx.shape) < fill
    c = np.stack((cx[occ], cy[occ]), axis=1)
    t = np.linspace(0, 1, 300)
    amp, ph = rng.uniform(0.3, 0.9), rng.uniform(0, 2 * math.pi)
    px = -0.5 + t * (size + 2.0)
    py = amp * np.sin(2 * math.pi * t * rng.uniform(0.7, 1.6) + ph) - amp * math.sin(ph)
    path = np.stack((px, py), axis=1)
    dist = np.min(np.hypot(c[:, None, 0] - px[None, :], c[:, None, 1] - py[None, :]), axis=1)
    c = c[dist > 0.275 + r + keep]
    return World(circles=np.column_stack((c, np.full(len(c), r)))), path


@pytest.mark.parametrize("seed", range(4))
def test_dense_cylinder_field_no_contact_and_progress(seed):
    cfg = TrajectoryConfig()
    world, path = _field(seed)
    log = rollout(world, path, (path[0, 0], path[0, 1], math.atan2(*(path[5] - path[0])[::-1])), cfg, 600)
    assert log["min_clear"] >= 0.0
    assert all(r.clearance >= 0 for r in log["results"] if r.ok)
    assert log["reached"], log["poses"][-1]


@pytest.mark.parametrize("seed", range(3))
def test_uncarved_cylinder_field_never_touches(seed):
    """A straight path through an uncarved field: reaching is not promised, contact never."""
    cfg = TrajectoryConfig()
    rng = np.random.default_rng(100 + seed)
    pts = rng.uniform((0.8, -2.0), (4.5, 2.0), (60, 2))
    world = World(circles=np.column_stack((pts, np.full(60, 0.075))))
    path = np.array([[0.0, 0.0], [5.5, 0.0]])
    log = rollout(world, path, (0.0, 0.0, 0.0), cfg, 300)
    assert log["min_clear"] >= 0.0


def test_fast_robot_in_a_field_with_map_obstacles():
    cfg = TrajectoryConfig(radius=0.33, safety=0.03, v_max=2.0, w_max=3.0, a_max=2.0, alpha_max=6.0)
    world, path = _field(7, fill=0.2, keep=0.12)

    def mapped(x, y, th):  # the learned map: cylinder rims near the robot, as a mapper would hold them
        c = world.c
        near = c[np.hypot(c[:, 0] - x, c[:, 1] - y) < 4.0]
        a = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        rim = (near[:, None, :2] + 0.075 * np.stack((np.cos(a), np.sin(a)), axis=1)[None]).reshape(-1, 2)
        return to_robot(rim, x, y, th)

    log = rollout(world, path, (path[0, 0], path[0, 1], math.atan2(*(path[5] - path[0])[::-1])), cfg, 400,
                  obstacles=mapped)
    assert log["min_clear"] >= 0.0
    assert log["reached"], log["poses"][-1]


def test_dynamic_window_is_respected():
    cfg = TrajectoryConfig()
    rng = np.random.default_rng(3)
    ctl = TrajectoryController(cfg)
    world = World(circles=[(1.0, 0.3, 0.1), (1.4, -0.5, 0.2)])
    for _ in range(200):
        v0 = float(rng.uniform(0, cfg.v_max))
        w0 = float(rng.uniform(-cfg.w_max, cfg.w_max))
        path = np.array([[0.0, 0.0], [rng.uniform(0.5, 3), rng.uniform(-2, 2)]])
        res = ctl(world.scan(0, 0, 0), ANGLES, path, v0, w0)
        assert abs(res.w - w0) <= cfg.alpha_max * cfg.dt + 1e-9
        assert -cfg.w_max - 1e-12 <= res.w <= cfg.w_max + 1e-12
        if res.ok:
            assert abs(res.v - v0) <= cfg.a_max * cfg.dt + 1e-9
            assert cfg.v_min <= res.v <= cfg.v_max


def test_slows_down_near_the_goal():
    cfg = TrajectoryConfig()
    ctl = TrajectoryController(cfg)
    path = np.array([[0.0, 0.0], [0.1, 0.0]])
    res = ctl(np.full(361, np.inf), ANGLES, path, 0.1, 0.0, goal_dist=0.1)
    assert res.ok and res.v < 0.1


def test_blocked_rotates_toward_the_path_and_contact_stops():
    cfg = TrajectoryConfig()
    ctl = TrajectoryController(cfg)
    # boxed in: a ring of points just outside the body; the path is to the left
    a = np.linspace(-math.pi / 2, math.pi / 2, 361)
    res = ctl(np.full(361, cfg.radius + 0.003), a, np.array([[0.0, 0.0], [0.0, 2.0]]), 0.0, 0.0)
    assert not res.ok and res.reason == "blocked" and res.v == 0.0 and res.w > 0
    res = ctl(np.full(361, cfg.radius - 0.05), a, np.array([[0.0, 0.0], [0.0, -2.0]]), 0.0, 0.0)
    assert not res.ok and res.reason == "contact" and res.v == 0.0 and res.w == 0.0


def test_repeated_path_points_keep_the_path_direction():
    cfg = TrajectoryConfig()
    path = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [3.0, 3.0], [3.0, 3.0]])
    res = TrajectoryController(cfg)(np.full(361, np.inf), ANGLES, path, 0.2, 0.0)
    assert res.ok and res.w > 0.1  # turns left toward the 45-degree path
    same = TrajectoryController(cfg)(np.full(361, np.inf), ANGLES, np.array([[0.0, 0.0], [3.0, 3.0]]), 0.2, 0.0)
    assert (res.v, res.w) == pytest.approx((same.v, same.w))


def test_reverse_allowed_when_configured():
    cfg = TrajectoryConfig(v_min=-0.1)
    ctl = TrajectoryController(cfg)
    res = ctl(np.full(361, np.inf), ANGLES, np.array([[-2.0, 0.0]]), 0.0, 0.0)
    assert res.ok and -0.1 <= res.v <= 0.0


def test_bad_input_is_a_clear_error_or_ignored():
    ctl = TrajectoryController()
    path = np.array([[0.0, 0.0], [3.0, 0.0]])
    r = np.full(361, 2.0)
    r[::7] = np.nan
    r[::11] = -1.0
    r[::13] = np.inf
    res = ctl(r, ANGLES, path, 0.1, 0.0)
    assert isinstance(res, ControlResult) and res.ok and res.nearest == pytest.approx(2.0)
    obs = np.array([[np.nan, 1.0], [1.0, np.inf]])
    assert ctl(np.full(361, np.inf), ANGLES, path, 0.1, 0.0, obstacles=obs).ok
    for args, kw, what in [
        ((r[:10], ANGLES, path, 0.1, 0.0), {}, "equal length"),
        ((r, ANGLES, np.empty((0, 2)), 0.1, 0.0), {}, "path"),
        ((r, ANGLES, np.zeros(3), 0.1, 0.0), {}, "path"),
        ((r, ANGLES, [[0.0, np.nan]], 0.1, 0.0), {}, "non-finite"),
        ((r, ANGLES, path, float("nan"), 0.0), {}, "v_now"),
        ((r, ANGLES, path, 0.1, "fast"), {}, "w_now"),
        ((r, ANGLES, path, 0.1, 0.0), {"goal_dist": -1.0}, "goal_dist"),
        ((r, ANGLES, path, 0.1, 0.0), {"obstacles": np.zeros((3, 3))}, "obstacles"),
        ((["a"] * 361, ANGLES, path, 0.1, 0.0), {}, "ranges"),
    ]:
        with pytest.raises(TrajectoryInputError, match=what):
            ctl(*args, **kw)
    assert issubclass(TrajectoryInputError, ValueError)


@pytest.mark.parametrize("kw, field", [({"radius": 0}, "radius"), ({"v_min": 0.1}, "v_min"),
                                       ({"n_v": 2}, "n_v"), ({"narrow_speed": 0}, "narrow_speed"),
                                       ({"horizon_s": 0.05}, "horizon_s"), ({"w_path": -1}, "w_path"),
                                       ({"a_max": float("nan")}, "a_max"), ({"n_w": 2.5}, "n_w")])
def test_config_range_checks(kw, field):
    with pytest.raises(dwa.TrajectoryConfigError) as e:
        TrajectoryConfig(**kw)
    assert e.value.field == field and field in str(e.value)


def _arc_clearance_brute(scan, v, w, cfg):
    ok = np.isfinite(scan)
    pts = np.stack((scan[ok] * np.cos(ANGLES[ok]), scan[ok] * np.sin(ANGLES[ok])), axis=1)
    if not len(pts):
        return math.inf
    t = np.linspace(0, cfg.horizon_s, 1201)
    if abs(w) > 1e-9:
        cx, cy = v * np.sin(w * t) / w, v * (1 - np.cos(w * t)) / w
    else:
        cx, cy = v * t, 0 * t
    return float(np.hypot(cx[:, None] - pts[None, :, 0], cy[:, None] - pts[None, :, 1]).min() - cfg.radius)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), v0=st.floats(0.0, 0.3), w0=st.floats(-1.0, 1.0),
       gx=st.floats(-3, 3), gy=st.floats(-3, 3), n_obj=st.integers(0, 6))
def test_chosen_trajectory_is_clear_whenever_ok(seed, v0, w0, gx, gy, n_obj):
    rng = np.random.default_rng(seed)
    cfg = TrajectoryConfig()
    circles = np.column_stack((rng.uniform(-1.5, 1.5, (n_obj, 2)), rng.uniform(0.02, 0.3, n_obj)))
    circles = circles[np.hypot(circles[:, 0], circles[:, 1]) - circles[:, 2] > cfg.radius + 0.001]
    walls = [(-2, 1.0 + rng.uniform(0, 1), 3, 1.0 + rng.uniform(0, 1))] if rng.random() < 0.5 else []
    world = World(circles=circles, segments=walls)
    scan = world.scan(0, 0, 0)
    res = TrajectoryController(cfg)(scan, ANGLES, np.array([[0.0, 0.0], [gx, gy]]), v0, w0)
    if res.ok:
        assert res.clearance >= 0.0
        brute = _arc_clearance_brute(scan, res.v, res.w, cfg)
        if brute <= cfg.slow_clearance:  # points this near are always within the controller's reach
            assert res.clearance == pytest.approx(brute, abs=2e-3)
        else:
            assert res.clearance >= cfg.slow_clearance - 2e-3


# --- the [controller] config section ---------------------------------------------------------


def test_controller_section_defaults_and_derived_geometry():
    from navd import config as C
    from navd.robot import RobotGeometry
    # the controller's limits may not exceed the base's ([robot] is their one source)
    cfg = C.from_dict({"robot": {"radius": 0.33, "safety": 0.03, "v_max": 2.0, "a_max": 2.0},
                       "navigator": {"cruise_speed": 1.5},
                       "controller": {"kind": "dwa", "v_max": 2.0, "a_max": 2.0}})
    assert cfg.controller.kind == "dwa"
    tc = cfg.controller.trajectory_config(cfg.geometry())
    assert (tc.radius, tc.safety, tc.v_max, tc.a_max) == (0.33, 0.03, 2.0, 2.0)
    assert C.from_dict({}).controller.kind == "dwa"          # the default, from the benchmark
    default = C.from_dict({}).controller.trajectory_config(RobotGeometry())
    # left out, the limits follow [robot] (alpha_max: the Pioneer's exact 100 deg/s^2)
    assert default == dataclasses.replace(TrajectoryConfig(), alpha_max=C.from_dict({}).robot.alpha_max)


@pytest.mark.parametrize("text, key", [
    ("[controller]\nkind = 'mppi'\n", "controller.kind"),
    ("[controller]\nhorizon_s = -1.0\n", "controller.horizon_s"),
    ("[controller]\nn_w = 1\n", "controller.n_w"),
    ("[controller]\nn_v = 'many'\n", "controller.n_v"),
    ("[controller]\nv_min = 0.5\n", "controller.v_min"),
    ("[controller]\nnarrow_speed = 2.0\n", "controller.narrow_speed"),
    ("[controller]\nradius = 0.3\n", "controller.radius"),
])
def test_controller_section_bad_values_name_the_key(tmp_path, text, key):
    from navd import config as C
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(C.ConfigError) as e:
        C.load(f)
    assert "bad.toml" in str(e.value) and key in str(e.value)


# --- BARN worlds (development set: indices not a multiple of 6) ------------------------------


def _barn(i):
    from tests.conftest import DATA
    d = DATA / "barn"
    if not (d / "grid_files").is_dir():
        pytest.skip("BARN data absent (../shared/data/barn)")
    grid = np.load(d / "grid_files" / f"grid_{i}.npy")
    cells = np.load(d / "path_files" / f"path_{i}.npy").astype(float)
    r, c = np.nonzero(grid)
    cyl = np.column_stack((-4.425 + 0.15 * r, 5.175 + 0.15 * c, np.full(len(r), 0.075)))
    pts = np.column_stack((-4.425 + 0.15 * cells[:, 0], 5.175 + 0.15 * cells[:, 1]))
    pts = pts[np.r_[True, np.any(np.diff(pts, axis=0) != 0, axis=1)]]
    # from 1 m before the field to 1 m past it, densified to 5 cm
    pts = np.vstack((pts[0] - (0, 1.0), pts, pts[-1] + (0, 1.0)))
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate(([0], np.cumsum(seg)))
    t = np.linspace(0, s[-1], int(s[-1] / 0.05) + 1)
    path = np.column_stack((np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])))
    return World(circles=cyl), path


@pytest.mark.parametrize("index", [1, 97, 173, 251])
def test_barn_reference_paths_without_contact(index):
    """The paper's robot along BARN's reference path (clear of cylinders by 0.375 m), laser only."""
    cfg = TrajectoryConfig()
    world, path = _barn(index)
    heading = math.atan2(path[5, 1] - path[0, 1], path[5, 0] - path[0, 0])
    log = rollout(world, path, (path[0, 0], path[0, 1], heading), cfg, 600)
    assert log["min_clear"] >= 0.0
    assert log["reached"], log["poses"][-1]


@pytest.mark.parametrize("index", [29, 283])
def test_barn_fast_robot_with_map_points(index):
    """The issue's fast robot (r 0.33, 2 m/s) along BARN's reference path, laser + learned map."""
    cfg = TrajectoryConfig(radius=0.33, safety=0.03, v_max=2.0, w_max=3.0, a_max=2.0, alpha_max=6.0)
    world, path = _barn(index)

    def mapped(x, y, th):
        c = world.c[np.hypot(world.c[:, 0] - x, world.c[:, 1] - y) < 3.0]
        a = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        rim = (c[:, None, :2] + 0.075 * np.stack((np.cos(a), np.sin(a)), axis=1)[None]).reshape(-1, 2)
        return to_robot(rim, x, y, th)

    heading = math.atan2(path[5, 1] - path[0, 1], path[5, 0] - path[0, 0])
    log = rollout(world, path, (path[0, 0], path[0, 1], heading), cfg, 400, obstacles=mapped)
    assert log["min_clear"] >= 0.0
    assert log["reached"], log["poses"][-1]


# --- in navd-sim's world (grid walls, its laser, its acceleration-limited body) ----------------


@pytest.mark.parametrize("door_cells", [12, 17])  # 0.60 m (2R + 5 cm) and 0.85 m
def test_through_a_door_in_the_simulator_world(door_cells):
    from services.sim.world import Pose, World as SimWorld
    res_m = 0.05
    occ = np.zeros((120, 120), bool)              # 6 m x 6 m
    occ[:, 60:62] = True                          # a wall at x = 3.0 .. 3.1
    mid = 60
    occ[mid - door_cells // 2: mid - door_cells // 2 + door_cells, 60:62] = False
    door_y = (mid - door_cells // 2 + door_cells / 2) * res_m
    sim = SimWorld(occ, res_m, (0.0, 0.0))
    sim.add_robot("r", Pose(1.0, door_y - 0.8, 0.6))
    sim.add_person(4.2, door_y + 0.25)             # someone standing just past the door
    cfg = TrajectoryConfig()
    ctl = TrajectoryController(cfg)
    path = np.array([[1.0, door_y - 0.8], [2.4, door_y], [3.8, door_y], [5.2, door_y]])
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate(([0], np.cumsum(seg)))
    t = np.linspace(0, s[-1], 120)
    path = np.column_stack((np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])))
    angles = np.asarray(sim.laser_angles("r"))
    reached = False
    for _ in range(500):
        p = sim.true_pose("r")
        if math.hypot(path[-1, 0] - p.x, path[-1, 1] - p.y) < 0.2:
            reached = True
            break
        v_now, w_now = sim.true_velocity("r")
        res = ctl(sim.scan("r"), angles, to_robot(path, p.x, p.y, p.theta), v_now, w_now)
        sim.set_command("r", res.v, res.w)
        sim.step(cfg.dt)
    assert sim.collisions("r") == 0
    assert reached, sim.true_pose("r")


# A real stall (office seed 11, run 49, the fast robot): beside a wall end, 4.5 cm from the map's
# points behind it, on a path that leaves ahead for 0.15 m and bends back round behind the robot.
# Every arc lost progress and no turn gained heading, so it stood still for good ("ok", v = 0,
# w = -0.03). The way on lies behind its beam: it turns on the spot toward it.
HAIRPIN_PATH = np.array([
    (0.0, -0.01), (0.15, -0.01), (0.18, 0.04), (0.21, 0.09), (0.22, 0.16), (0.22, 0.22), (0.2, 0.28),
    (0.19, 0.33), (0.18, 0.39), (0.17, 0.44), (0.1, 0.55), (0.02, 0.63), (-0.02, 0.66), (-0.07, 0.67),
    (-0.12, 0.69), (-0.17, 0.71), (-0.23, 0.74), (-0.3, 0.75), (-0.36, 0.76), (-0.43, 0.75),
    (-0.5, 0.74), (-0.56, 0.72), (-0.62, 0.7), (-0.68, 0.68), (-0.73, 0.65), (-0.77, 0.61),
    (-0.81, 0.58), (-0.86, 0.54), (-0.89, 0.51), (-0.93, 0.47), (-0.97, 0.44), (-1.01, 0.41),
    (-1.05, 0.38), (-1.09, 0.34), (-1.13, 0.31), (-1.16, 0.28), (-1.2, 0.25), (-1.24, 0.21),
    (-1.28, 0.18), (-1.32, 0.15), (-1.35, 0.12), (-1.39, 0.08), (-1.43, 0.05)])
HAIRPIN_MAP = np.array([
    (-0.34, 0.16), (-0.37, 0.2), (-0.4, 0.24), (-0.38, 0.13), (-0.44, 0.2), (-0.42, 0.09),
    (-0.48, 0.17), (-0.52, 0.14), (-0.56, 0.11), (-0.53, -0.0), (-0.59, 0.07), (-0.63, 0.04),
    (-0.67, 0.01), (-0.71, -0.02), (-0.75, -0.06), (-0.78, -0.09)])


def test_turns_on_the_spot_toward_a_way_on_behind_it():
    cfg = TrajectoryConfig(radius=0.33, safety=0.03, v_max=1.5, w_max=3.0, a_max=2.0, alpha_max=6.0)
    ctl = TrajectoryController(cfg)
    res = ctl(np.full(361, 1.5), ANGLES, HAIRPIN_PATH, 0.0, -0.03, goal_dist=7.86, obstacles=HAIRPIN_MAP)
    assert res.ok and res.v == 0.0
    assert res.w == pytest.approx(-0.03 + cfg.alpha_max * cfg.dt)      # left, as fast as the window allows
    # moving too fast to stop now, it brakes along a scored arc instead
    fast = ctl(np.full(361, 1.5), ANGLES, HAIRPIN_PATH, 1.0, 0.0, goal_dist=7.86, obstacles=HAIRPIN_MAP)
    assert fast.v >= 1.0 - cfg.a_max * cfg.dt - 1e-9


def test_a_path_bending_back_behind_the_robot_is_driven_without_contact():
    cfg = TrajectoryConfig(radius=0.33, safety=0.03, v_max=1.5, w_max=3.0, a_max=2.0, alpha_max=6.0)
    world = World(segments=[(-0.37, 0.0, -0.37, -2.0), (0.6, -3.0, 0.6, 0.4)])
    corners = np.array([(0.0, 0.0), (0.15, 0.0), (0.22, 0.16), (0.18, 0.4), (0.0, 0.65), (-0.4, 0.75),
                        (-0.8, 0.8), (-1.5, 0.8), (-3.0, 0.8)])
    path = np.concatenate([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.05) + 1))[:-1]
                           for a, b in zip(corners[:-1], corners[1:])] + [corners[-1:]])
    log = rollout(world, path, (0.0, 0.0, 0.0), cfg, 100)
    assert log["reached"] and log["min_clear"] > 0.0
    first = log["results"][0]
    assert first.ok and first.v == 0.0 and first.w > 0.0      # it turns toward the way on first


@pytest.mark.parametrize("dist, off", [(0.28, 0.6), (0.28, 0.8), (0.28, 1.0), (0.282, 0.8), (0.29, 0.6)])
def test_blocked_by_a_corner_beside_it_turns_away_and_goes_round(dist, off):
    # Office seed 101, run 18: the robot came in beside a box, its corner just outside the margin
    # ahead-left; the way on (a 0.81 m gap between the box and a wall) lies left past the corner.
    # Every forward arc starts toward the corner, so none is admissible, and turning left toward the
    # carrot only pointed the body at it: it stood still. It must turn away, then go round; and once
    # a forward arc is free it must take it, not turn on the spot back toward the path into the
    # heading the corner shuts (the turn away and that turn back alternated at a standstill).
    cfg = TrajectoryConfig()
    th = 1.24
    cx, cy = dist * math.cos(th + off), dist * math.sin(th + off)     # the corner, 34-57 deg left
    world = World(segments=box(cx - 0.6, cy, cx, cy + 0.35) + [(cx + 0.81, -2.0, cx + 0.81, 3.0)])
    mid = cx + 0.405
    path = np.array([(0.0, 0.0), (mid, 0.3)] + [(mid, 0.3 + 0.1 * k) for k in range(1, 25)])
    first = TrajectoryController(cfg)(world.scan(0.0, 0.0, th), ANGLES, to_robot(path, 0.0, 0.0, th), 0.0, 0.0)
    assert first.w < 0                                                   # away from the corner
    log = rollout(world, path, (0.0, 0.0, th), cfg, 250)
    assert log["reached"] and log["min_clear"] > 0.0
    assert max_run(not r.ok for r in log["results"]) < 20   # scans in a row without a way forward


def test_a_map_point_inside_the_body_is_no_contact():
    # A learned cell's centre lies up to half a cell's diagonal into free space from the surface
    # it holds: beside a box 2 cm clear of the body, it can lie 1.5 cm inside it. The laser sees
    # the box clear, so the robot is not in contact: it turns away from the point and drives on.
    cfg = TrajectoryConfig()
    world = World(segments=[(-1.0, 0.295, 3.0, 0.295)])      # a box edge beside, 2 cm clear
    path = np.stack((np.linspace(0, 1.5, 31), np.zeros(31)), axis=1)
    cell = (0.05, 0.26)                                        # 1.5 cm inside the body, ahead-left
    res = TrajectoryController(cfg)(world.scan(0, 0, 0), ANGLES, path, 0.0, 0.0, obstacles=np.array([cell]))
    assert res.reason == "blocked" and res.v == 0.0 and res.w < 0      # not contact: it turns away
    assert res.nearest == pytest.approx(math.hypot(*cell))
    log = rollout(world, path, (0.0, 0.0, 0.0), cfg, 200, obstacles=lambda x, y, th: to_robot([cell], x, y, th))
    assert log["reached"] and log["min_clear"] > 0.0
    # a reading that near is contact, as before
    near = World(segments=[(-1.0, 0.26, 0.6, 0.26)]).scan(0, 0, 0)
    res = TrajectoryController(cfg)(near, ANGLES, path, 0.1, 0.0)
    assert not res.ok and res.reason == "contact" and res.v == 0.0 and res.w == 0.0


def max_run(flags) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best
