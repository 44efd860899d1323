"""`navd-sim bench SUITE`: the navigation benchmark over generated office worlds, the BARN worlds
and runs in real floor plans (services.sim.floorplans).

Every run is an ordinary scenario run (services.sim.scenario.run_scenario: the daemon as a child
process, the simulator in lockstep), so the benchmark measures the real daemon. Runs go to a pool
of worker processes (--jobs); each run picks its own free loopback port. Worlds are deterministic
for a seed: office run i of seed S is world `S * 100003 + i` of services.sim.officegen, and its
kind is fixed by i mod 10 (0-3 known map + unknown boxes, 4-6 the same with two walkers, 7-9
exploration from an empty map with the boxes still there).

Figures per suite: outcome rates (from the daemon's typed outcomes, plus the runner's collision
and time limit), path / optimal (metres driven over the octile length of the wavefront path in
the world's true c-space: obstacles thickened by the robot radius only), time / optimal (the
time taken over that length at the cruise speed), replans per metre driven, the BARN challenge
score at k = 2 and k = 4 (see services.sim.barn), and the wall time. Failed runs get a PNG and
a scenario TOML in --out that replays them with `navd-sim scenario`.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from services.sim import barn as B
from navd.errors import NavdValueError
from navd.robot import PIONEER

REPO = Path(__file__).resolve().parents[2]
BARN_DATA = REPO.parent / "shared" / "data" / "barn"
SUITES = ("office", "barn", "floorplan")
KINDS = ("known", "known", "known", "known", "walkers", "walkers", "walkers", "explore", "explore", "explore")
OUTCOME_CLASSES = ("reached", "collision", "timeout", "stuck", "unreachable", "other")
RUN_WALL_CAP_S = 900.0       # a run that hangs (a daemon that stops answering) ends as "other"
# --noise: an LMS200's range noise (its data sheet: +-15 mm systematic, 5 mm statistical in mm mode;
# 1 cm is taken) and a lost reading in 200, and a Pioneer's wheel odometry drifting (2 % of distance,
# 2 % of rotation, calibration off by 1 %); known-map runs turn the localiser on.
NOISE = {"laser": {"noise_std": 0.01, "dropout": 0.005},
         "odom": {"trans_std_per_m": 0.02, "rot_std_per_rad": 0.02, "rot_std_per_m": 0.01,
                  "trans_scale": 0.01, "rot_scale": 0.01}}

# The robots: the simulated body ([robot] of a scenario), the cruise speed and daemon overrides.
ROBOTS = {
    "paper": {"robot": {}, "speed": 0.3, "daemon": {}},
    # between the two: a compact base (r 0.22 m) at 0.7 m/s, to check nothing is tuned to one size
    "mid": {"robot": {"radius": 0.22, "v_max": 1.0, "w_max": 2.0, "a_max": 1.0, "alpha_max": 3.0},
            "speed": 0.7, "daemon": {"robot": {"safety": 0.05}, "navigator": {"max_turn_rate": 2.0}}},
    "fast": {"robot": {"radius": 0.33, "v_max": 2.0, "w_max": 3.0, "a_max": 2.0, "alpha_max": 6.0},
             "speed": 1.5, "daemon": {"robot": {"safety": 0.03}, "navigator": {"max_turn_rate": 3.0},
                                      "controller": {"horizon_s": 0.6}}},
}


class BenchError(NavdValueError):
    pass


@dataclass(frozen=True)
class Task:
    suite: str
    index: int                    # office: run number; barn: world index
    seed: int
    robot: str
    out: str
    time_limit: float | None = None   # override (tests)
    barn_data: str = ""
    world_seed: int = 0
    kind: str = ""
    controller: str = ""              # "" = the daemon's default; dwa | fuzzy to compare the two
    noise: bool = False               # the real sensors' noise (NOISE) instead of perfect ones
    plans: tuple[str, ...] = ()       # floorplan: the plans the seed picks among (empty: all of them)

    def daemon(self) -> dict:
        d = {k: dict(v) if isinstance(v, dict) else v for k, v in ROBOTS[self.robot]["daemon"].items()}
        if self.controller:
            d["controller"] = {**d.get("controller", {}), "kind": self.controller}
        if self.noise and self.kind != "explore" and self.suite != "barn":
            # drifting odometry against a prior map: the localiser's job (an exploration has no prior)
            d["localiser"] = {**d.get("localiser", {}), "enabled": True}
        return d

    def sensors(self) -> dict:
        """The scenario's laser and odom tables (empty: perfect sensors)."""
        return {k: dict(v) for k, v in NOISE.items()} if self.noise else {"laser": {}, "odom": {}}

    @property
    def name(self) -> str:
        if self.suite == "barn":
            return f"barn_{self.index:03d}"
        return f"{self.suite}_{self.index:04d}_{self.kind}"


def barn_folder() -> Path | None:
    return BARN_DATA if (BARN_DATA / "grid_files").is_dir() else None


def tasks(suite: str, *, runs: int | None = None, worlds: str | None = None, seed: int = 0, robot: str = "paper",
          controller: str = "", noise: bool = False, plans: tuple[str, ...] | None = None,
          out: str | Path = "out/bench", time_limit: float | None = None, barn_data: str | Path | None = None) -> list[Task]:
    if suite not in SUITES:
        raise BenchError(f"unknown suite {suite!r} (one of {', '.join(SUITES)})")
    if robot not in ROBOTS:
        raise BenchError(f"unknown robot {robot!r} (one of {', '.join(ROBOTS)})")
    if controller not in ("", "dwa", "fuzzy"):
        raise BenchError(f"unknown controller {controller!r} (dwa or fuzzy)")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise BenchError(f"--seed must be an integer >= 0, got {seed!r}")
    if time_limit is not None and not (math.isfinite(time_limit) and time_limit > 0):
        raise BenchError("the time limit must be a positive number of seconds")
    out = str(Path(out).resolve())
    if suite in ("office", "floorplan"):
        if worlds is not None:
            raise BenchError(f"--worlds is for the barn suite; the {suite} suite takes --runs N")
        n = 100 if runs is None else runs
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise BenchError(f"--runs must be a positive integer, got {runs!r}")
        if plans and suite != "floorplan":
            raise BenchError("--plans is for the floorplan suite")
        if suite == "floorplan":
            from services.sim import floorplans as F
            known = [p.name for p in F.PLANS]
            bad = [p for p in plans or () if p not in known]
            if bad or (plans is not None and not plans):
                raise BenchError(f"--plans: unknown floorplan {', '.join(map(repr, bad)) or '(none given)'} "
                                 f"(a comma list of {', '.join(known)})")
            if not F.data_present(names=tuple(plans or ())):
                raise BenchError("the floorplans are not present (expected ../shared/data/stage-bitmaps, "
                                 "../shared/data/ros-map-server-maps and ../shared/data/carmen-radish-corrected "
                                 "next to the repository)")
        return [Task(suite, i, seed, robot, out, time_limit, world_seed=seed * 100003 + i, kind=KINDS[i % 10],
                     controller=controller, noise=noise, plans=tuple(plans or ()))
                for i in range(n)]
    if plans:
        raise BenchError("--plans is for the floorplan suite")
    folder = Path(barn_data) if barn_data else barn_folder()
    if folder is None or not (folder / "grid_files").is_dir():
        raise BenchError("the BARN data is not present (expected ../shared/data/barn next to the repository; "
                         "see ../shared/data/barn/SOURCE.md)")
    idx = B.parse_worlds(worlds or "train")
    if runs is not None:
        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
            raise BenchError(f"--runs must be a positive integer, got {runs!r}")
        idx = idx[:runs]
    return [Task("barn", i, seed, robot, out, time_limit, barn_data=str(folder.resolve()), world_seed=seed, kind="barn",
                 controller=controller, noise=noise)
            for i in idx]


# -- building one run's scenario -------------------------------------------------------------------


def _save_world(grid, path: Path) -> str:
    from navd.grid import save_map_yaml
    if path.is_file() and path.with_suffix(".pgm").is_file():
        return str(path)          # the same world again (its files depend on the seed only)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.yaml")
    save_map_yaml(grid, tmp)
    # the YAML names its image; write both under their final names so they agree
    final_img = path.with_suffix(".pgm")
    os.replace(tmp.with_suffix(".pgm"), final_img)
    text = tmp.read_text().replace(tmp.with_suffix(".pgm").name, final_img.name)
    tmp.unlink()
    path.write_text(text)
    return str(path)


def build(task: Task):
    """(Scenario, facts) for one task: the world files are written under out/worlds."""
    from services.sim.scenario import Scenario
    preset = ROBOTS[task.robot]
    speed = preset["speed"]
    worlds = Path(task.out) / "worlds"
    if task.suite == "office":
        from services.sim import officegen as O
        # the world is made for this robot: open for its body plus its safety margin, and the
        # optimum is measured with its radius (not the paper robot's)
        radius = float(preset["robot"].get("radius", PIONEER.radius))
        safety = float(preset["daemon"].get("robot", {}).get("safety", PIONEER.safety))
        office = O.generate(task.world_seed, radius=radius, margin=safety)
        world = _save_world(office.prior(), worlds / f"office_{task.world_seed}.yaml")
        limit = task.time_limit or (2.5 * office.optimal_m / speed + 30.0)
        sc = Scenario(name=task.name, world=world, boxes=office.boxes, start=office.start, goal=office.goal,
                      empty_map=task.kind == "explore", walkers=2 if task.kind == "walkers" else 0,
                      seed=task.world_seed, speed=speed, time_limit=limit, robot=dict(preset["robot"]),
                      daemon=task.daemon(), **task.sensors(), base_dir=str(worlds))
        return sc, {"optimal_m": office.optimal_m, "optimal_safe_m": office.optimal_safe_m}
    if task.suite == "floorplan":
        from services.sim import floorplans as F
        radius = float(preset["robot"].get("radius", PIONEER.radius))
        safety = float(preset["daemon"].get("robot", {}).get("safety", PIONEER.safety))
        fr = F.generate(task.world_seed, radius=radius, margin=safety, plans=task.plans or None)
        world = _save_world(F.load(fr.plan), worlds / f"floorplan_{fr.plan}.yaml")
        limit = task.time_limit or (2.5 * fr.optimal_m / speed + 30.0)
        # the walkers start around the way (a plan can be 58 m across: anywhere, they would never meet)
        (sx, sy), (gx, gy) = fr.start[:2], fr.goal
        area = (min(sx, gx) - 1.5, min(sy, gy) - 1.5, max(sx, gx) + 1.5, max(sy, gy) + 1.5)
        sc = Scenario(name=task.name, world=world, boxes=fr.boxes, start=fr.start, goal=fr.goal,
                      empty_map=task.kind == "explore", walkers=2 if task.kind == "walkers" else 0,
                      walker_area=area if task.kind == "walkers" else (),
                      seed=task.world_seed, speed=speed, time_limit=limit, robot=dict(preset["robot"]),
                      daemon=task.daemon(), **task.sensors(), base_dir=str(worlds))
        return sc, {"optimal_m": fr.optimal_m, "optimal_safe_m": fr.optimal_safe_m, "plan": fr.plan}
    from navd.grid import empty
    bw = B.load(task.barn_data, task.index)
    x0, y0, x1, y1 = B.EXTENT
    world = _save_world(empty(x1 - x0, y1 - y0, 0.05, origin=(x0, y0)), worlds / "barn_field.yaml")
    radius = float(preset["robot"].get("radius", PIONEER.radius))
    sc = Scenario(name=task.name, world=world, people=bw.discs(), start=B.START, goal=B.GOAL, empty_map=True,
                  seed=task.world_seed, speed=speed, time_limit=task.time_limit or B.TIME_LIMIT,
                  success_radius=B.SUCCESS_RADIUS, robot=dict(preset["robot"]), daemon=task.daemon(), **task.sensors(),
                  base_dir=str(worlds))
    return sc, {"optimal_m": barn_optimal(bw, radius), "t_opt": bw.t_opt}


def barn_optimal(bw: B.BarnWorld, radius: float, resolution: float = 0.05) -> float:
    """Octile length (m) from the start to the success disc around the goal (where a run ends) in
    the true c-space: cell centres within radius + 0.075 m of a cylinder's centre are blocked."""
    from scipy.spatial import cKDTree

    from navd import wavefront
    x0, y0, x1, y1 = B.EXTENT
    nx, ny = int(round((x1 - x0) / resolution)), int(round((y1 - y0) / resolution))
    cx = x0 + (np.arange(nx) + 0.5) * resolution
    cy = y0 + (np.arange(ny) + 0.5) * resolution
    gx, gy = np.meshgrid(cx, cy)
    d, _ = cKDTree(bw.cylinders).query(np.stack([gx.ravel(), gy.ravel()], 1), distance_upper_bound=radius + 0.2)
    blocked = (d < radius + B.CYL_R).reshape(ny, nx)
    start = (int((B.START[1] - y0) / resolution), int((B.START[0] - x0) / resolution))
    field = wavefront.propagate(blocked, start, connectivity=8)
    near = np.hypot(gx - B.GOAL[0], gy - B.GOAL[1]) <= B.SUCCESS_RADIUS
    best = float(field[near].min()) if near.any() else math.inf
    return best * resolution


def scenario_toml(sc) -> str:
    from navd.config import to_toml
    d = {k: getattr(sc, k) for k in sc.__dataclass_fields__ if k != "base_dir"}
    d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v not in (None, (), {})}
    for k in ("boxes", "people"):
        if k in d:
            d[k] = [[float(v) for v in r] for r in d[k]]     # plain floats: numpy's would not print as TOML
    return to_toml(d)


# -- one run (in a worker process) -----------------------------------------------------------------


def classify(outcome: str | None) -> str:
    return outcome if outcome in OUTCOME_CLASSES[:-1] else "other"


def run_task(task: Task) -> dict:
    import logging
    import resource
    logging.basicConfig(level=logging.ERROR)
    from services.sim.scenario import run_scenario
    t0 = time.monotonic()
    # CPU seconds of this run (the simulator here and the daemon, a waited-for child): on a shared
    # machine the wall time says more about the neighbours than about navd.
    cpu0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    row: dict = {"name": task.name, "suite": task.suite, "index": task.index, "kind": task.kind,
                 "world_seed": task.world_seed, "robot": task.robot}
    try:
        sc, facts = build(task)
    except Exception as exc:      # a world that cannot be built is a result, not a crash of the suite
        row.update(outcome="other", reason=f"world not built: {exc}", wall_time_s=time.monotonic() - t0)
        return _finish(row)
    row.update(facts)
    row["build_s"] = round(time.monotonic() - t0, 3)
    fail_dir = Path(task.out) / "failures"
    png = str(fail_dir / f"{task.name}.png")

    async def go():
        async with asyncio.timeout(RUN_WALL_CAP_S):
            return await run_scenario(sc, png=png, draw_if=lambda o: o != "reached", keep_trajectory=True)

    try:
        res = asyncio.run(go())
    except TimeoutError:
        row.update(outcome="other", reason=f"the run took more than {RUN_WALL_CAP_S:g} s of wall time")
    except Exception as exc:
        row.update(outcome="other", reason=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
    else:
        row.update({k: v for k, v in res.as_dict().items()})
        row["speed"] = sc.speed
        if task.suite == "barn":
            t_clock = B.clock_start(res.trajectory or [], scan_period=sc.scan_period)
            ok = res.outcome == "reached"
            t = res.sim_time_s - t_clock if ok else math.nan
            row["barn_time_s"] = round(t, 3) if ok else None
            row["score_k2"] = B.score(ok, t, facts["t_opt"], 2.0)
            row["score_k4"] = B.score(ok, t, facts["t_opt"], 4.0)
    row["wall_time_s"] = round(time.monotonic() - t0, 3)
    cpu1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    row["cpu_s"] = round(sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in zip(cpu0, cpu1)), 3)
    if row.get("outcome") != "reached":
        fail_dir.mkdir(parents=True, exist_ok=True)
        (fail_dir / f"{task.name}.toml").write_text(
            f"# replay: navd-sim scenario {task.name}.toml\n" + scenario_toml(_relative(sc, fail_dir)))
    return _finish(row)


def _relative(sc, folder: Path):
    from dataclasses import replace
    return replace(sc, world=os.path.relpath(sc.world, folder))


def _finish(row: dict) -> dict:
    opt, driven = row.get("optimal_m"), row.get("path_length_m")
    reached = row.get("outcome") == "reached"
    row["class"] = classify(row.get("outcome"))
    row["path_ratio"] = round(driven / opt, 4) if reached and opt and driven is not None else None
    safe = row.get("optimal_safe_m")
    if safe is not None:
        # over the shortest path that keeps the daemon's safety margin (a gap only the bare body
        # passes is not one a robot keeping its margin takes)
        row["path_ratio_safe"] = (round(driven / safe, 4) if reached and driven is not None and math.isfinite(safe)
                                  else None)
        row["optimal_safe_m"] = round(safe, 3) if math.isfinite(safe) else None
    t = row.get("barn_time_s") if row.get("suite") == "barn" else row.get("sim_time_s")
    row["time_ratio"] = (round(t / (opt / row["speed"]), 4)
                         if reached and opt and t is not None and row.get("speed") else None)
    rep = row.get("replans")
    row["replans_per_m"] = round(rep / driven, 4) if rep is not None and driven else None
    if isinstance(opt, float):
        row["optimal_m"] = round(opt, 3) if math.isfinite(opt) else None
    return row


# -- the suite -------------------------------------------------------------------------------------


def _median(xs):
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 4) if xs else None


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return round(statistics.fmean(xs), 4) if xs else None


def summarise(suite: str, robot: str, rows: list[dict], wall_s: float, jobs: int) -> dict:
    n = len(rows)
    rates = {c: round(sum(r["class"] == c for r in rows) / n, 4) if n else 0.0 for c in OUTCOME_CLASSES}
    driven = sum(r.get("path_length_m") or 0.0 for r in rows)
    replans = sum(r.get("replans") or 0 for r in rows)
    s = {
        "suite": suite, "robot": robot, "runs": n, "jobs": jobs, "rates": rates,
        "counts": {c: sum(r["class"] == c for r in rows) for c in OUTCOME_CLASSES},
        "collisions": sum((r.get("collisions") or 0) > 0 or r.get("outcome") == "collision" for r in rows),
        "path_ratio": {"mean": _mean(r["path_ratio"] for r in rows), "median": _median(r["path_ratio"] for r in rows),
                       "max": max((r["path_ratio"] for r in rows if r["path_ratio"] is not None), default=None)},
        "time_ratio": {"mean": _mean(r["time_ratio"] for r in rows), "median": _median(r["time_ratio"] for r in rows)},
        "replans_per_m": round(replans / driven, 4) if driven > 0 else None,
        "replans_per_m_median": _median(r["replans_per_m"] for r in rows),
        "metres_driven": round(driven, 2),
        "wall_time_s": round(wall_s, 1),
        "run_wall_median_s": _median(r.get("wall_time_s") for r in rows),
        "run_cpu_median_s": _median(r.get("cpu_s") for r in rows),
        "cpu_total_s": round(sum(r.get("cpu_s") or 0.0 for r in rows), 1),
        "startup_median_s": _median(r.get("startup_s") for r in rows),
        "sim_time_median_s": _median(r.get("sim_time_s") for r in rows),
        "still_max_median_s": _median(r.get("still_max_s") for r in rows),
        "still_max_s": max((r["still_max_s"] for r in rows if r.get("still_max_s") is not None), default=None),
        "runs_still_over_5s": sum((r.get("still_max_s") or 0.0) > 5.0 for r in rows),
        "by_kind": {},
        "failures": [{k: r.get(k) for k in ("name", "outcome", "reason", "png", "sim_time_s")}
                     for r in rows if r["class"] != "reached"],
    }
    for kind in sorted({r["kind"] for r in rows}):
        rk = [r for r in rows if r["kind"] == kind]
        s["by_kind"][kind] = {"runs": len(rk), "reached": round(sum(r["class"] == "reached" for r in rk) / len(rk), 4),
                              "path_ratio_median": _median(r["path_ratio"] for r in rk),
                              "over_1.15": sum((r["path_ratio"] or 0) > 1.15 for r in rk)}
        if any(r.get("path_ratio_safe") is not None for r in rk):
            s["by_kind"][kind]["over_1.15_safe"] = sum((r.get("path_ratio_safe") or 0) > 1.15 for r in rk)
    plans = sorted({r["plan"] for r in rows if r.get("plan")})
    if plans:
        s["by_plan"] = {p: {"runs": sum(r.get("plan") == p for r in rows),
                            "reached": sum(r.get("plan") == p and r["class"] == "reached" for r in rows)}
                        for p in plans}
    s["path_over_1.15"] = sum((r["path_ratio"] or 0) > 1.15 for r in rows)
    if any(r.get("path_ratio_safe") is not None for r in rows):
        s["path_ratio_safe"] = {"mean": _mean(r.get("path_ratio_safe") for r in rows),
                                "median": _median(r.get("path_ratio_safe") for r in rows),
                                "max": max((r["path_ratio_safe"] for r in rows if r.get("path_ratio_safe") is not None),
                                           default=None)}
        s["path_over_1.15_safe"] = sum((r.get("path_ratio_safe") or 0) > 1.15 for r in rows)
    if suite == "barn":
        s["barn_score_k2"] = _mean(r.get("score_k2", 0.0) for r in rows)
        s["barn_score_k4"] = _mean(r.get("score_k4", 0.0) for r in rows)
        s["barn_time_mean_s"] = _mean(r.get("barn_time_s") for r in rows)
    s["per_run"] = sorted(rows, key=lambda r: r["index"])
    return s


def run_suite(task_list: list[Task], jobs: int = 1, progress=None) -> list[dict]:
    if jobs < 1:
        raise BenchError(f"--jobs must be >= 1, got {jobs}")
    if jobs == 1:
        rows = []
        for t in task_list:
            rows.append(run_task(t))
            if progress:
                progress(rows[-1], len(rows), len(task_list))
        return rows
    rows = []
    # spawn: a clean interpreter per worker, nothing of the parent's threads or sessions inherited
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as ex:
        futs = {ex.submit(run_task, t): t for t in task_list}
        for f in as_completed(futs):
            try:
                r = f.result()
            except Exception as exc:      # a worker died: record it and go on
                t = futs[f]
                r = _finish({"name": t.name, "suite": t.suite, "index": t.index, "kind": t.kind,
                             "outcome": "other", "reason": f"worker failed: {exc!r}"})
            rows.append(r)
            if progress:
                progress(r, len(rows), len(task_list))
    return rows


def _fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def report(s: dict) -> str:
    r = s["rates"]
    lines = [f"navd-sim bench {s['suite']} (robot {s['robot']}): {s['runs']} runs, --jobs {s['jobs']}",
             "  outcomes: " + "  ".join(f"{c} {r[c]:.1%}" for c in OUTCOME_CLASSES),
             f"  runs with a collision: {s['collisions']}",
             f"  path/optimal (reached): mean {_fmt(s['path_ratio']['mean'], '.3f')} median "
             f"{_fmt(s['path_ratio']['median'], '.3f')} max {_fmt(s['path_ratio']['max'], '.3f')}; "
             f"{s['path_over_1.15']} runs over 1.15",
             f"  time/optimal (reached): mean {_fmt(s['time_ratio']['mean'], '.2f')} median "
             f"{_fmt(s['time_ratio']['median'], '.2f')}",
             f"  replans per metre driven: {_fmt(s['replans_per_m'], '.3f')} (median per run "
             f"{_fmt(s['replans_per_m_median'], '.3f')}; {s['metres_driven']:.0f} m driven)",
             f"  longest spell standing still (turning on the spot counts): median per run "
             f"{_fmt(s['still_max_median_s'], '.1f')} s, max {_fmt(s['still_max_s'], '.1f')} s; "
             f"{s['runs_still_over_5s']} runs over 5 s"]
    if "path_ratio_safe" in s:
        ps = s["path_ratio_safe"]
        lines.append(f"  path/optimal keeping the safety margin: mean {_fmt(ps['mean'], '.3f')} median "
                     f"{_fmt(ps['median'], '.3f')} max {_fmt(ps['max'], '.3f')}; {s['path_over_1.15_safe']} runs over 1.15")
    if s["suite"] == "barn":
        lines.append(f"  BARN score: k=2 {_fmt(s['barn_score_k2'], '.4f')}  k=4 {_fmt(s['barn_score_k4'], '.4f')}  "
                     f"mean time of successes {_fmt(s['barn_time_mean_s'], '.1f')} s")
    if len(s["by_kind"]) > 1:
        lines.append("  reached by kind: " + "  ".join(f"{k} {v['reached']:.1%} of {v['runs']}"
                                                        for k, v in s["by_kind"].items()))
        lines.append("  path/optimal by kind (median; runs over 1.15, bare body / keeping the margin): " + "  ".join(
            f"{k} {_fmt(v['path_ratio_median'], '.3f')} ({v['over_1.15']}/{v.get('over_1.15_safe', '-')})"
            for k, v in s["by_kind"].items()))
    if s.get("by_plan"):
        lines.append("  reached by floorplan: " + "  ".join(f"{k} {v['reached']}/{v['runs']}"
                                                             for k, v in s["by_plan"].items()))
    lines.append(f"  wall time: {s['wall_time_s']:.0f} s total, per run median {_fmt(s['run_wall_median_s'], '.1f')} s "
                 f"(daemon start-up median {_fmt(s['startup_median_s'], '.1f')} s; simulated median "
                 f"{_fmt(s['sim_time_median_s'], '.1f')} s)")
    lines.append(f"  CPU: {s['cpu_total_s']:.0f} s total (simulator + daemon), per run median "
                 f"{_fmt(s['run_cpu_median_s'], '.1f')} s")
    for f in s["failures"][:40]:
        lines.append(f"  FAIL {f['name']}: {f['outcome']} ({f['reason']})" + (f" -> {f['png']}" if f.get("png") else ""))
    if len(s["failures"]) > 40:
        lines.append(f"  ... and {len(s['failures']) - 40} more (see the JSON)")
    return "\n".join(lines)


def main_bench(args) -> int:
    out = Path(args.out or f"out/bench-{args.suite}")
    try:
        tl = tasks(args.suite, runs=args.runs, worlds=args.worlds, seed=args.seed, robot=args.robot, out=out,
                   time_limit=args.time_limit, controller=args.controller or "",
                   noise=bool(getattr(args, "noise", False)),
                   plans=None if getattr(args, "plans", None) is None else
                   tuple(x.strip() for x in args.plans.split(",") if x.strip()))
    except (BenchError, B.BarnError) as exc:
        print(f"navd-sim bench: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def progress(r, k, n):
        print(f"[{k}/{n}] {r['name']}: {r.get('outcome')} sim {_fmt(r.get('sim_time_s'), '.1f')} s "
              f"wall {_fmt(r.get('wall_time_s'), '.1f')} s", file=sys.stderr, flush=True)

    rows = run_suite(tl, jobs=args.jobs, progress=None if args.quiet else progress)
    s = summarise(args.suite, args.robot, rows, time.monotonic() - t0, args.jobs)
    s["seed"] = args.seed
    s["noise"] = bool(getattr(args, "noise", False))
    if getattr(args, "plans", None):
        s["plans"] = args.plans
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    if args.json:
        print(json.dumps(s))
    else:
        print(report(s))
        print(f"  (JSON: {out / 'summary.json'})")
    return 0
