"""Per-scan work of the daemon, cores only (no bus): mapper update, the local control step
(navd.local.LocalControl: re-centring, guard, known-map filter, the fuzzy avoider or the trajectory
controller, exactly as the avoider node calls it), navigator step, and the planner's map-update +
path check. The cores are built from the shipped simulator config (configs/sim.toml) as the
daemon builds them (the mapper's one-cell wall snap, the robot geometry with its laser offset).
The design's budget: all work for one scan well under 1 ms besides planning.

    .venv/bin/python benchmarks/bench_scan_pipeline.py [--controller dwa|fuzzy]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from navd import config as C
from navd import mapper, navigator as nav
from navd.app import make_controller, warm_up
from navd.fuzzy import Avoider
from navd.grid import load_map_yaml
from navd.local import LocalControl, PathWindow
from navd.planner import PathPlanner
from navd.relax import RelaxConfig
from navd.scanfilter import KnownWalls, wall_snap
from services.sim.world import Pose, World

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", choices=("dwa", "fuzzy"), default=None,
                    help="the local controller (default: the shipped config's)")
    a = ap.parse_args()
    over = {"controller": {"kind": a.controller}} if a.controller else None
    cfg = C.load(ROOT / "configs" / "sim.toml", over)
    rb = cfg.geometry()
    warm_up()
    print(f"controller {cfg.controller.kind}, robot radius {rb.radius} m, laser offset {rb.laser_offset} m")
    for name in ("demo_world.yaml", "office_500.yaml"):
        g = load_map_yaml(ROOT / "configs" / "maps" / name)
        world = World(g.occupied(), g.resolution, g.origin, seed=1)
        world.add_robot("r1", Pose(1.0, 1.5, 0.0))
        for _ in range(2):
            world.add_walker(world.random_free_pose(min_robot_distance=1.5))
        core = PathPlanner(g, geometry=rb, relax=RelaxConfig())
        om = mapper.ObjectMapper(g.shape, g.resolution, g.origin, wall_snap(core.cspace.walls), cfg.mapper)
        kw = KnownWalls(core.cspace.walls, g.resolution, g.origin, keep_within=rb.radius + rb.safety / 2,
                        offsets=core.offsets)
        local = LocalControl(Avoider(cfg.avoider, rb), rb, guard_cfg=cfg.guard, known_walls=kw,
                             controller=make_controller(cfg, rb))
        ncfg = cfg.navigator
        s = nav.initial_state()
        s, _ = nav.step(s, nav.MapReady(stamp=0.0), ncfg)
        s, _ = nav.step(s, nav.GoalReceived(stamp=0.0, goal_id="g", x=8.5, y=8.8), ncfg)
        angles = world.laser_angles("r1")
        t_plan = []
        times = {k: [] for k in ("mapper", "local control", "navigator", "planner update+check", "total")}
        plan = None
        window: PathWindow | None = None
        for k in range(400):
            stamp = 0.1 * (k + 1)
            pose, v_now, w_now = world.odom("r1")
            p = (pose.x, pose.y, pose.theta)
            ranges = world.scan("r1")
            t0 = time.perf_counter()
            # the mapper casts from the laser (as the mapper node does)
            lx, ly = p[0] + rb.laser_offset * np.cos(p[2]), p[1] + rb.laser_offset * np.sin(p[2])
            upd = om.update((lx, ly, p[2]), ranges, angles, 8.0, stamp)
            kw.update_objects(upd.added, upd.removed, core.version)
            t1 = time.perf_counter()
            tgt = nav.target(s)
            ans = local.step(ranges, angles, p, v_now, w_now, None if tgt is None else ("g", tgt[0], tgt[1]), window)
            t2 = time.perf_counter()
            s, eff = nav.step(s, nav.Tick(stamp=stamp, pose=p, avoid=ans), ncfg)
            t3 = time.perf_counter()
            # as the planner node does: only a scan that changed the map reaches the planner
            changed = core.apply_objects(upd.added, upd.removed) if (len(upd.added) or len(upd.removed)) else None
            replan = core.check(p[:2]) if plan is not None and changed is not None else None
            t4 = time.perf_counter()
            for e in eff:
                if isinstance(e, nav.Command):
                    world.set_command("r1", e.v, e.w)
                elif isinstance(e, nav.RequestPlan):
                    q0 = time.perf_counter()
                    plan = core.plan("g", e.start[:2], e.goal, reason=e.reason)
                    t_plan.append(time.perf_counter() - q0)
                    if hasattr(plan, "waypoints"):
                        window = PathWindow.from_points(plan.points, plan.waypoints, "g")
                        s, _ = nav.step(s, nav.PlanReady(stamp=stamp, goal_id="g", waypoints=plan.waypoints,
                                                         cost=plan.cost, reason=e.reason), ncfg)
            if replan is not None and hasattr(replan, "waypoints"):
                window = PathWindow.from_points(replan.points, replan.waypoints, "g")
                s, _ = nav.step(s, nav.PlanReady(stamp=stamp, goal_id="g", waypoints=replan.waypoints,
                                                 cost=replan.cost, reason=replan.reason), ncfg)
            world.step(0.1)
            for key, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                times[key].append(dt)
            if s.outcome is not None:
                break
        print(f"{name} ({g.width}x{g.height}), {len(times['total'])} scans, outcome {s.outcome}")
        for key, v in times.items():
            print(f"  {key:<22} median {1e6 * statistics.median(v):8.1f} us   p95 {1e6 * np.percentile(v, 95):8.1f} us")
        if t_plan:
            print(f"  {'plan (with relaxation)':<22} median {1e3 * statistics.median(t_plan):8.2f} ms over {len(t_plan)} plans")


if __name__ == "__main__":
    main()
