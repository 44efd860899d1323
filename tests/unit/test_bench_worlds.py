"""The benchmark's worlds and figures: generated offices, BARN geometry and score, one robot's
limits from a scenario's [robot] table to both the simulated body and the daemon."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from navd import config as C
from services.sim import barn as B
from services.sim import officegen as O
from services.sim import scenario as S
from services.sim.service import WorldSpec, build_world
from tests.conftest import data_path


# -- one robot ---------------------------------------------------------------------------------


def test_scenario_robot_table_sets_the_body_and_the_daemon(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('name = "r"\nspeed = 0.5\n[robot]\nradius = 0.33\nv_max = 1.0\na_max = 0.8\n')
    sc = S.load_scenario(f)
    body = S.robot_spec(sc)
    assert body.radius == 0.33 and body.v_max == 1.0 and body.a_max == 0.8
    assert body.w_max == pytest.approx(math.radians(100))          # the Pioneer's where not given
    world = build_world(WorldSpec(occupied=np.zeros((40, 40), bool), resolution=0.1, origin=(0.0, 0.0),
                                  start=(2.0, 2.0, 0.0), robot=body))
    assert world._robot("r1").spec.radius == 0.33
    grid = S.load_world(sc)
    cfg = C.from_dict(S.daemon_config(sc, grid, "tcp/127.0.0.1:7447", tmp_path))
    assert cfg.robot.radius == 0.33
    assert dataclasses.asdict(cfg.geometry()) == dataclasses.asdict(body)   # the daemon's geometry is the body's
    assert cfg.robot.v_max == 1.0 and cfg.guard.brake_decel == 0.8
    assert cfg.navigator.cruise_speed == 0.5 and cfg.robot.safety == 0.07


def test_scenario_robot_table_refuses_bad_keys_and_speeds(tmp_path):
    for text, word in (('[robot]\nradius = -1\n', "robot.radius"), ('[robot]\ncolour = 1\n', "colour"),
                       ('speed = 1.0\n', "v_max"), ('people = [[1, 2, -0.1]]\n', "people"),
                       ('walker_area = [3, 3, 1, 5]\n', "walker_area"), ('walker_area = [1, 2]\n', "walker_area")):
        f = tmp_path / "bad.toml"
        f.write_text(text)
        with pytest.raises(S.ScenarioError, match=word):
            S.load_scenario(f)


def test_daemon_limits_are_the_one_source():
    cfg = C.from_dict({})
    assert (cfg.robot.v_max, cfg.robot.a_max) == (0.75, 0.3)          # the Pioneer, as the simulator's body
    assert cfg.avoider.v_max == cfg.navigator.cruise_speed == 0.3      # the paper's avoider unchanged
    assert cfg.avoider.w_max == cfg.navigator.max_turn_rate == 1.0
    assert cfg.guard.brake_decel == cfg.robot.a_max
    fast = C.from_dict({"robot": {"v_max": 2.0, "w_max": 0.8, "a_max": 2.0}, "navigator": {"cruise_speed": 1.5}})
    assert fast.navigator.max_turn_rate == 0.8 and fast.avoider.w_max == 0.8     # capped by w_max
    assert fast.avoider.v_max == 1.5 and fast.guard.brake_decel == 2.0
    assert (fast.controller.v_max, fast.controller.w_max, fast.controller.a_max) == (1.5, 0.8, 2.0)
    assert cfg.controller.alpha_max == cfg.robot.alpha_max
    assert C.from_dict({"guard": {"brake_decel": 0.2}}).guard.brake_decel == 0.2  # given: kept
    for data, key in (({"navigator": {"cruise_speed": 0.8}}, "navigator.cruise_speed"),
                      ({"robot": {"w_max": 0.5}, "navigator": {"max_turn_rate": 0.9}}, "navigator.max_turn_rate"),
                      ({"avoider": {"v_max": 0.9}}, "avoider.v_max"),
                      ({"controller": {"alpha_max": 9.0}}, "controller.alpha_max"),
                      ({"robot": {"a_max": 0}}, "robot.a_max")):
        with pytest.raises(C.ConfigError, match=key):
            C.from_dict(data)
    C.from_dict(C.to_dict(fast))       # a derived config loads again


def test_static_discs_of_any_radius():
    world = build_world(WorldSpec(occupied=np.zeros((40, 40), bool), resolution=0.1, origin=(0.0, 0.0),
                                  start=(1.0, 2.0, 0.0), people=((2.0, 2.0, 0.075), (3.0, 3.0))))
    assert [o[2] for o in world.objects()] == [0.075, 0.2]
    r = world.scan("r1")
    ahead = world.laser_angles("r1")
    assert r[np.argmin(np.abs(ahead))] == pytest.approx(1.0 - 0.075, abs=1e-9)


# -- office worlds -----------------------------------------------------------------------------


def test_office_worlds_are_deterministic_and_connected():
    a, b = O.generate(3), O.generate(3)
    assert a == b
    assert O.generate(4) != a
    for o in (a, O.generate(11)):
        prior, truth = o.prior().occupied(), o.truth()
        assert prior.shape == (200, 200) and (truth & ~prior).any()        # boxes are not in the prior
        assert not (prior & ~truth).any()
        assert math.isfinite(o.optimal_m) and o.optimal_m > math.dist(o.start[:2], o.goal) - 1e-9
        # start and goal are in different rooms
        rooms = [i for i, r in enumerate(o.rooms) for p in (o.start[:2],) if r[0] <= p[0] <= r[2] and r[1] <= p[1] <= r[3]]
        goals = [i for i, r in enumerate(o.rooms) if r[0] <= o.goal[0] <= r[2] and r[1] <= o.goal[1] <= r[3]]
        assert rooms and goals and set(rooms).isdisjoint(goals)
        # connected for the daemon's default thickening too
        blocked = O.true_blocked(truth, 0.345)
        assert math.isfinite(O.octile_length(blocked, o.start[:2], o.goal, O.RESOLUTION))


def test_office_seed_is_checked():
    with pytest.raises(O.OfficeError):
        O.generate(-1)


# -- real floorplans ---------------------------------------------------------------------------


def _floorplan_data() -> None:
    for d in ("stage-bitmaps", "ros-map-server-maps", "carmen-radish-corrected"):
        data_path(d)


def test_floorplans_load_at_their_metric_scale_walled_around():
    _floorplan_data()
    from navd.grid import OCCUPIED
    from services.sim import floorplans as F
    # the free space's extent (m) at the plan's scale: Stage's floorplan sizes, the maps' resolution
    sizes = {"cave": (16.0, 16.0), "autolab": (20.0, 20.0), "hospital_section": (40.0, 18.0),
             "willow": (57.0, 47.0), "turtlebot3": (6.0, 6.0), "fr079": (45.0, 17.0), "intel": (34.0, 35.0)}
    for name, (w, h) in sizes.items():
        g = F.load(name)
        ny, nx = g.data.shape
        assert abs(nx * F.RESOLUTION - w) < 0.15 * w and abs(ny * F.RESOLUTION - h) < 0.15 * h, (name, g.data.shape)
        occ = g.data == OCCUPIED
        assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
        assert 0.0 < occ.mean() < 0.97 and (~occ).sum() > 2000      # room to drive
    # a ROS map's unknown (the outside) is no free space: TurtleBot3's 19 m map holds a 6 m hexagon
    tb = F.load("turtlebot3")
    assert tb.data.shape[0] * F.RESOLUTION < 7.0
    with pytest.raises(F.FloorplanError):
        F.load("atlantis")


def test_a_building_is_mapped_from_its_real_scans():
    """Freiburg 079 and the Intel lab are built from their CARMEN logs: the robot's own track lies in
    free space, the scans end on walls, and what was never seen is no floor."""
    _floorplan_data()
    from services.sim import floorplans as F
    for name, log in (("fr079", "freiburg-079-corrected.log.gz"), ("intel", "intel-corrected.log.gz")):
        path = F.DATA / "carmen-radish-corrected" / log
        scans = F.read_carmen(path)
        px = F.carmen_pixels(path)
        poses = np.array([s[:3] for s in scans])
        # the grid's frame: the poses' minimum less the pad
        x0, y0 = poses[:, 0].min() - F.CARMEN_TRACE_M - 1.0, poses[:, 1].min() - F.CARMEN_TRACE_M - 1.0
        cx = np.floor((poses[:, 0] - x0) / F.RESOLUTION).astype(int)
        cy = np.floor((poses[:, 1] - y0) / F.RESOLUTION).astype(int)
        assert (~px[cy, cx]).mean() > 0.97, name          # where the robot drove is floor
        n = len(scans[0][3])
        ang = np.deg2rad(-90.0 + 180.0 * np.arange(n) / n)
        near_wall, total = 0, 0
        grown = ndimage.binary_dilation(px, iterations=1)
        for x, y, th, r in scans[:: max(1, len(scans) // 200)]:
            ok = (r > 0) & (r < F.CARMEN_TRACE_M)
            ex = np.floor((x + r[ok] * np.cos(th + ang[ok]) - x0) / F.RESOLUTION).astype(int)
            ey = np.floor((y + r[ok] * np.sin(th + ang[ok]) - y0) / F.RESOLUTION).astype(int)
            near_wall += int(grown[ey, ex].sum())
            total += int(ok.sum())
        assert near_wall / total > 0.9, (name, near_wall / total)   # a scan ends on a wall
        assert px[0].all() and px[-1].all() and px[:, 0].all() and px[:, -1].all()   # the unseen outside
    with pytest.raises(F.FloorplanError):
        F.read_carmen(F.DATA / "stage-bitmaps" / "SOURCE.md")


def test_floorplan_runs_are_deterministic_connected_and_boxes_keep_the_way_open():
    _floorplan_data()
    from navd.grid import OCCUPIED
    from services.sim import floorplans as F
    from services.sim.service import add_boxes
    a = F.generate(7)
    assert a == F.generate(7) and a != F.generate(8)
    seen = set()
    for seed in range(0, 30, 3):
        r = F.generate(seed)
        seen.add(r.plan)
        prior = F.load(r.plan).data == OCCUPIED
        truth = add_boxes(prior, F.RESOLUTION, (0.0, 0.0), r.boxes)
        safe = O.octile_length(O.true_blocked(truth, 0.345, F.RESOLUTION), r.start[:2], r.goal, F.RESOLUTION)
        bare = O.octile_length(O.true_blocked(truth, 0.275, F.RESOLUTION), r.start[:2], r.goal, F.RESOLUTION)
        assert safe == pytest.approx(r.optimal_safe_m) and bare == pytest.approx(r.optimal_m)
        assert F.MIN_M - 0.5 <= r.optimal_m <= safe <= F.MAX_M + 2.0     # boxes may lengthen the way
        assert r.optimal_m >= math.dist(r.start[:2], r.goal) - 1e-9
        for x0, y0, x1, y1 in r.boxes:       # off start and goal
            for p in (r.start[:2], r.goal):
                assert not (x0 - 0.3 < p[0] < x1 + 0.3 and y0 - 0.3 < p[1] < y1 + 0.3)
    assert len(seen) >= 3
    with pytest.raises(F.FloorplanError):
        F.generate(-1)


def test_floorplan_bench_builds_a_replayable_scenario(tmp_path):
    _floorplan_data()
    from services.sim import bench
    from services.sim import floorplans as F
    t = bench.tasks("floorplan", runs=10, seed=3, out=tmp_path)
    assert [x.kind for x in t].count("explore") == 3 and t[0].name == "floorplan_0000_known"
    sc, facts = bench.build(t[7])
    want = F.generate(t[7].world_seed)
    assert sc.empty_map and facts["plan"] == want.plan and facts["optimal_m"] == want.optimal_m
    assert sc.start == want.start and sc.boxes == want.boxes and Path(sc.world).is_file()
    walk, _ = bench.build(t[4])                 # walkers start around the way, not anywhere in the plan
    w4 = F.generate(t[4].world_seed)
    assert walk.walkers == 2 and walk.walker_area[0] == min(w4.start[0], w4.goal[0]) - 1.5
    f = tmp_path / "replay.toml"
    f.write_text(bench.scenario_toml(dataclasses.replace(sc, world=str(Path(sc.world).resolve()))))
    assert S.load_scenario(f).boxes == sc.boxes
    assert all(type(v) is float for b in sc.boxes for v in b) and all(type(v) is float for v in sc.start)


def test_floorplan_plans_choose_what_a_seed_picks_among(tmp_path):
    _floorplan_data()
    from services.sim import bench
    from services.sim import floorplans as F
    six = ("cave", "autolab", "hospital_section", "uoa_robotics_lab", "willow", "turtlebot3")
    t = bench.tasks("floorplan", runs=12, seed=5, out=tmp_path, plans=("intel", "cave"))
    assert {F.generate(x.world_seed, plans=x.plans).plan for x in t} == {"intel", "cave"}
    sc, facts = bench.build(t[3])
    assert facts["plan"] in ("intel", "cave") and Path(sc.world).is_file()
    # the six plans before the two buildings came: their runs, seed for seed (seed 1 run 0 as
    # measured then: the hospital section, 4.453 m)
    assert all(F.generate(s, plans=six).plan in six for s in range(10))
    old = F.generate(1 * 100003 + 0, plans=six)
    assert old.plan == "hospital_section" and old.optimal_m == pytest.approx(4.453, abs=1e-3)
    for bad in (("atlantis",), ()):
        with pytest.raises(bench.BenchError, match="--plans"):
            bench.tasks("floorplan", runs=2, seed=0, out=tmp_path, plans=bad)
    with pytest.raises(bench.BenchError, match="--plans"):
        bench.tasks("office", runs=2, seed=0, out=tmp_path, plans=("cave",))


# -- BARN --------------------------------------------------------------------------------------


def test_barn_world_geometry_and_optimal_time():
    folder = data_path("barn")
    w0 = B.load(folder, 0)
    assert len(w0.cylinders) == 209                     # as in the challenge's world_0.world
    assert w0.path_length == pytest.approx(13.5923, abs=1e-4) and w0.t_opt == pytest.approx(6.7961, abs=1e-4)
    assert B.load(folder, 150).path_length == pytest.approx(10.8989, abs=1e-4)
    xs, ys = w0.cylinders.T
    assert xs.min() == pytest.approx(-4.425) and xs.max() == pytest.approx(-0.075) and ys.max() < 9.6
    with pytest.raises(B.BarnError):
        B.load(folder, 300)


def test_barn_score_clock_and_world_lists():
    assert B.score(True, 5.0, 6.0, 2.0) == pytest.approx(0.5)          # faster than 2 T_opt: the best
    assert B.score(True, 100.0, 6.0) == pytest.approx(0.125)
    assert B.score(True, 18.0, 6.0, 2.0) == pytest.approx(1 / 3) and B.score(True, 18.0, 6.0, 4.0) == 0.25
    assert B.score(False, 10.0, 6.0) == 0.0
    assert B.clock_start([(-2.25, 3.0), (-2.25, 3.05), (-2.25, 3.2)]) == pytest.approx(0.3)
    train, test = B.parse_worlds("train"), B.parse_worlds("test")
    assert len(train) == 250 and len(test) == 50 and not set(train) & set(test) and test[-1] == 294
    assert B.parse_worlds("1,2,10-12") == [1, 2, 10, 11, 12]
    for bad in ("x", "5-2", "300", ""):
        with pytest.raises(B.BarnError):
            B.parse_worlds(bad)


def test_barn_scenario_is_discs_on_an_empty_map(tmp_path):
    data_path("barn")
    from services.sim import bench
    t = bench.tasks("barn", worlds="1", out=tmp_path)[0]
    sc, facts = bench.build(t)
    assert sc.empty_map and sc.success_radius == 1.0 and sc.time_limit == 100.0
    assert len(sc.people) == len(B.load(t.barn_data, 1).cylinders) and all(len(p) == 3 for p in sc.people)
    assert 9.0 < facts["optimal_m"] < 12.0 and facts["t_opt"] > 5.0
    assert Path(sc.world).is_file()
    # the replay file loads as a scenario
    f = tmp_path / "replay.toml"
    f.write_text(bench.scenario_toml(dataclasses.replace(sc, world=str(Path(sc.world).resolve()))))
    assert S.load_scenario(f).people == sc.people


def test_bench_tasks_are_checked(tmp_path):
    from services.sim import bench
    with pytest.raises(bench.BenchError, match="not present"):
        bench.tasks("barn", out=tmp_path, barn_data=tmp_path)
    for kw in ({"runs": 0}, {"worlds": "train"}, {"robot": "huge"}, {"seed": -1}):
        with pytest.raises(bench.BenchError):
            bench.tasks("office", out=tmp_path, **kw)
    t = bench.tasks("office", runs=20, seed=2, out=tmp_path)
    assert [x.kind for x in t[:10]].count("known") == 4 and t[7].kind == "explore" and t[5].world_seed == 2 * 100003 + 5


def test_noise_gives_real_sensors_and_the_localiser_where_there_is_a_prior(tmp_path):
    from services.sim import bench
    plain = bench.tasks("office", runs=10, seed=4, out=tmp_path)
    noisy = bench.tasks("office", runs=10, seed=4, out=tmp_path, noise=True)
    sc0, _ = bench.build(plain[0])
    sc, _ = bench.build(noisy[0])
    assert sc0.laser == {} and sc0.odom == {} and "localiser" not in sc0.daemon
    assert sc.laser["noise_std"] > 0 and sc.odom["trans_std_per_m"] > 0 and sc.daemon["localiser"]["enabled"]
    explore, _ = bench.build(noisy[7])
    assert explore.empty_map and explore.laser["noise_std"] > 0 and "localiser" not in explore.daemon
    S.check(sc)                               # a valid scenario: the simulator takes these tables
    build_world(WorldSpec(occupied=np.zeros((40, 40), bool), resolution=0.05, origin=(0.0, 0.0),
                          start=(1.0, 1.0, 0.0), laser=S.LaserSpec(**sc.laser), odom_noise=S.OdomNoise(**sc.odom)))


def test_office_bench_makes_each_world_for_the_robot_that_runs_it(tmp_path):
    from services.sim import bench as Bm
    fast = Bm.tasks("office", runs=1, seed=11, robot="fast", out=str(tmp_path))[0]
    paper = Bm.tasks("office", runs=1, seed=11, robot="paper", out=str(tmp_path))[0]
    _, facts_fast = Bm.build(fast)
    _, facts_paper = Bm.build(paper)
    want_fast = O.generate(fast.world_seed, radius=0.33, margin=0.03)
    want_paper = O.generate(paper.world_seed)                       # the paper robot: the defaults
    assert facts_fast == {"optimal_m": want_fast.optimal_m, "optimal_safe_m": want_fast.optimal_safe_m}
    assert facts_paper == {"optimal_m": want_paper.optimal_m, "optimal_safe_m": want_paper.optimal_safe_m}
    assert facts_fast["optimal_m"] != facts_paper["optimal_m"]


def test_longest_still_spell_counts_consecutive_still_periods():
    # 3 periods moving, 4 standing (one of them a 1 mm creep), 1 moving, 2 standing
    xs = [0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.301, 0.301, 0.4, 0.4, 0.4]
    traj = [(x, 1.0) for x in xs]
    assert S.longest_still(traj, 0.1) == pytest.approx(0.4)
    assert S.longest_still(traj[:4], 0.1) == 0.0
    assert S.longest_still([], 0.1) == 0.0 and S.longest_still([(0.0, 0.0)], 0.1) == 0.0
    # standing still from the first period to the last
    assert S.longest_still([(2.0, 3.0)] * 51, 0.2) == pytest.approx(10.0)
