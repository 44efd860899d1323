"""Fleet scenarios: several robots in one simulated world, one navd daemon process each, all meeting
at one zenoh router process.

A scenario with a ``[[robots]]`` array of tables is a fleet scenario. Every top-level key of a
single-robot scenario is the fleet's default; each robot's table names the robot (``name``) and may
set ``start``, ``goal``, ``speed``, ``robot``, ``daemon`` (merged over the top-level ``daemon``),
``goal_tolerance``, ``success_radius``, ``laser``, ``laser_offset``, ``odom`` and ``expect``.

The runner starts ``navd router`` on a free loopback port, one ``navd run`` per robot (a zenoh
client of the router, ``robot_name`` = its name, ``[fleet] enabled``), joins the router itself as
the simulator, hosts every robot in one :class:`~services.sim.world.World` (each sees the others
in its laser as discs; a robot-robot contact is a collision for both) and steps it in lockstep
over the whole fleet (:class:`~services.sim.service.FleetSim`). It sends each robot its goal and
runs until every robot has an outcome or the time limit. The JSON is
``{"outcome", "reason", "sim_time_s", "wall_time_s", "robots": {name: the single-robot fields}}``;
``outcome`` is "reached" only when every robot reached its goal.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from navd import config as C
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.grid import Grid, MapError
from services.sim import scenario as S
from services.sim.service import FleetSim, add_boxes
from services.sim.world import LaserSpec, OdomNoise, Pose, World

log = logging.getLogger("navd.fleet_scenario")

# What a robot's table may set (the rest is the fleet's).
ROBOT_TABLE_KEYS = ("name", "start", "goal", "speed", "robot", "daemon", "goal_tolerance", "success_radius",
                    "laser", "laser_offset", "odom", "expect", "devices")


@dataclass(frozen=True)
class FleetScenario:
    base: S.Scenario                                 # the fleet's defaults (start/goal unused)
    robots: tuple[tuple[str, S.Scenario], ...]       # (name, that robot as a single-robot scenario)
    source: str = ""

    @property
    def name(self) -> str:
        return self.base.name


def load_fleet(p: Path, data: dict) -> FleetScenario:
    rows = data.pop("robots")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise S.ScenarioError(f"{p}: robots must be an array of tables ([[robots]]), at least one")
    data.setdefault("start", [1.0, 1.0, 0.0])
    data.setdefault("goal", [9.0, 9.0])
    base = _scenario(p, data, str(p))
    if base.devices != "topics":
        raise S.ScenarioError(f"{p}: a fleet runs on the topic-level devices only (devices = \"topics\")")
    robots = []
    for k, row in enumerate(rows):
        where = f"{p}: robots[{k}]"
        bad = sorted(set(row) - set(ROBOT_TABLE_KEYS))
        if bad:
            raise S.ScenarioError(f"{where}: unknown key(s) {', '.join(bad)} (known: {', '.join(ROBOT_TABLE_KEYS)})")
        name = row.get("name")
        if not isinstance(name, str) or not name or "/" in name or "*" in name or len(name) > 64:
            raise S.ScenarioError(f"{where}: name must be a non-empty string without '/' or '*', got {name!r}")
        if any(n == name for n, _ in robots):
            raise S.ScenarioError(f"{where}: robot {name!r} named twice")
        for req in ("start", "goal"):
            if req not in row:
                raise S.ScenarioError(f"{where}: robot {name!r} needs a {req}")
        own = {k2: v for k2, v in row.items() if k2 != "name"}
        if "daemon" in own:
            if not isinstance(own["daemon"], dict):
                raise S.ScenarioError(f"{where}: daemon must be a table")
            own["daemon"] = C.deep_merge(data.get("daemon", {}), own["daemon"])
        sc = _scenario(p, {**data, **own}, where)
        if sc.devices != "topics":
            raise S.ScenarioError(f"{where}: a fleet runs on the topic-level devices only")
        robots.append((name, sc))
    return FleetScenario(base=base, robots=tuple(robots), source=str(p))


def _scenario(p: Path, data: dict, where: str) -> S.Scenario:
    return S.from_table(p, data, where)


def apply_flags(fs: FleetScenario, args) -> FleetScenario:
    """The command-line flags that make sense for a fleet (seed, walkers, time limit)."""
    ch = {k: getattr(args, k) for k in ("walkers", "seed", "time_limit") if getattr(args, k, None) is not None}
    for k in ("world", "map", "empty_map", "start", "goal", "speed", "devices"):
        if getattr(args, k, None):
            raise S.ScenarioError(f"--{k.replace('_', '-')} does not apply to a fleet scenario: set it per robot "
                                  "in the file")
    if not ch:
        return fs
    return replace(fs, base=replace(fs.base, **ch), robots=tuple((n, replace(sc, **ch)) for n, sc in fs.robots))


# -- the run -----------------------------------------------------------------------------------


@dataclass
class FleetResult:
    outcome: str
    reason: str | None
    sim_time_s: float
    wall_time_s: float
    robots: dict[str, S.Result]
    png: str | None = None
    startup_s: float = math.nan
    router_stats: dict | None = field(default=None, repr=False)
    daemon_cpu_s: dict[str, float] = field(default_factory=dict, repr=False)   # CPU seconds while driving
    giving_way: dict[str, dict] = field(default_factory=dict)    # per robot: give_way_episodes, give_way_s
    drive_wall_s: float = math.nan      # wall seconds from the first step to the last (daemon CPU over it)

    def as_dict(self) -> dict:
        d = {"outcome": self.outcome, "reason": self.reason,
             "sim_time_s": round(self.sim_time_s, 3), "wall_time_s": round(self.wall_time_s, 3),
             "startup_s": None if not math.isfinite(self.startup_s) else round(self.startup_s, 3),
             "robots": {n: r.as_dict() for n, r in self.robots.items()}}
        for n, r in d["robots"].items():
            r.pop("startup_s", None)
            r.update(self.giving_way.get(n, {}))
        if self.png is not None:
            d["png"] = self.png
        return d


def fleet_daemon_config(name: str, sc: S.Scenario, world: Grid, router: str, workdir: Path, lockstep: bool) -> dict:
    """One robot's daemon config: the single-robot one, as a client of the router, fleet on."""
    cfg = S.daemon_config(sc, world, router, workdir, lockstep=lockstep)
    fleet = {"robot_name": name, "bus": {"mode": "client", "listen": [], "connect": [router]},
             "fleet": {"enabled": True}}
    cfg = C.deep_merge(cfg, fleet)
    return C.deep_merge(cfg, {k: v for k, v in sc.daemon.items() if k in ("fleet",)})


def _spawn(args: list[str], logf, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "navd.cli", *args], stdout=logf, stderr=subprocess.STDOUT,
                            cwd=str(cwd), env={**os.environ, "PYTHONUNBUFFERED": "1"})


async def _stop(proc: subprocess.Popen | None, wait_s: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        await asyncio.to_thread(proc.wait, wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        await asyncio.to_thread(proc.wait, 5)


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a live process (Linux /proc), in seconds; nan elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


async def run_fleet(fs: FleetScenario, png: str | None = None, lockstep: bool = True, speedup: float = 5.0,
                    log_dir: Path | None = None, count_traffic: bool = False, progress=None,
                    on_start=None) -> FleetResult:
    """One fleet run. ``count_traffic``: the router counts the navd/** samples through it (its
    running totals in ``FleetResult.router_stats`` and, for a benchmark, in the file
    ``on_start(bus, sim, procs, traffic_file)`` is told of when the drive starts)."""
    t_wall = time.monotonic()
    sc0 = fs.base
    world_grid = S.load_world(sc0)
    names = [n for n, _ in fs.robots]
    with tempfile.TemporaryDirectory(prefix="navd-fleet-") as tmp:
        workdir = Path(tmp)
        logs = log_dir or workdir
        logs.mkdir(parents=True, exist_ok=True)
        router_ep = loopback_endpoint()
        procs: dict[str, subprocess.Popen] = {}
        files = []
        router = None
        counts = workdir / "router-traffic.json"
        try:
            for name, sc in fs.robots:
                rdir = workdir / name
                rdir.mkdir()
                cfg = fleet_daemon_config(name, sc, world_grid, router_ep, rdir, lockstep)
                (rdir / "navd.toml").write_text(C.to_toml(cfg))
                try:
                    C.load(rdir / "navd.toml")
                except C.ConfigError as exc:
                    raise S.ScenarioError(f"robot {name}: [daemon] overrides: {str(exc).split(': ', 1)[-1]}") from None
            rlog = open(logs / "router.log", "w")
            files.append(rlog)
            router = _spawn(["router", "--listen", router_ep] + (["--count", str(counts)] if count_traffic else []),
                            rlog, workdir)
            for name, _ in fs.robots:
                f = open(logs / f"{name}.log", "w")
                files.append(f)
                procs[name] = _spawn(["run", "--config", str(workdir / name / "navd.toml")], f, workdir / name)
            world = build_fleet_world(fs, world_grid)
            res = await _drive(fs, world, world_grid, router_ep, procs, router, png, lockstep, speedup, t_wall,
                               progress, on_start, counts if count_traffic else None)
            return res
        except S.ScenarioError as exc:
            for f in files:
                f.flush()
            tails = []
            for name in names:
                lp = logs / f"{name}.log"
                if lp.exists():
                    tail = "\n".join(lp.read_text(errors="replace").splitlines()[-6:])
                    tails.append(f"--- {name} log (last lines) ---\n{tail}")
            raise S.ScenarioError("\n".join([str(exc), *tails])) from None
        finally:
            await asyncio.gather(*(_stop(p) for p in procs.values()))
            await _stop(router)
            for f in files:
                f.close()
            if count_traffic and counts.exists():
                try:
                    stats = json.loads(counts.read_text())
                except ValueError:
                    stats = None
                if "res" in locals():
                    res.router_stats = stats


def build_fleet_world(fs: FleetScenario, world_grid: Grid) -> World:
    sc0 = fs.base
    occ = world_grid.occupied()
    if sc0.boxes:
        occ = add_boxes(occ, world_grid.resolution, world_grid.origin, sc0.boxes)
    w = World(occ, world_grid.resolution, world_grid.origin, seed=sc0.seed)
    for name, sc in fs.robots:
        try:
            w.add_robot(name, Pose(*sc.start), spec=S.robot_spec(sc), laser=LaserSpec(**sc.laser),
                        odom_noise=OdomNoise(**sc.odom))
        except ValueError as exc:
            raise S.ScenarioError(f"robot {name}: {exc}") from None
    for row in sc0.people:
        w.add_person(*row)
    for _ in range(sc0.walkers):
        w.add_walker(w.random_free_pose(radius=0.25, min_robot_distance=1.5), speed=sc0.walker_speed)
    return w


async def _wait_fleet_alive(bus: Bus, procs: dict, timeout: float, sharing: dict[str, bool]) -> None:
    wants = {n: {"navigator", "planner", "mapper", "avoider"} | ({"fleet"} if sharing.get(n, True) else set())
             for n in procs}
    alive: dict[str, set[str]] = {n: set() for n in procs}
    ev = asyncio.Event()

    def watcher(name: str):
        def on(node: str, up: bool) -> None:
            (alive[name].add if up else alive[name].discard)(node)
            if all(wants[n] <= a for n, a in alive.items()):
                ev.set()
        return on

    for name in procs:
        bus.watch_alive(watcher(name), robot=name)
    deadline = time.monotonic() + timeout
    while not ev.is_set():
        for name, p in procs.items():
            if p.poll() is not None:
                raise S.ScenarioError(f"the daemon of {name} exited with status {p.returncode} before it was ready")
        if time.monotonic() > deadline:
            late = sorted(n for n, a in alive.items() if not wants[n] <= a)
            raise S.ScenarioError(f"the daemons of {', '.join(late)} were not ready within {timeout:.0f} s")
        try:
            async with asyncio.timeout(0.2):
                await ev.wait()
        except TimeoutError:
            pass


async def _drive(fs: FleetScenario, world: World, world_grid: Grid, router_ep: str, procs: dict, router,
                 png, lockstep, speedup, t_wall, progress, on_start=None, counts=None) -> FleetResult:
    bus = await Bus.open("sim", mode="client", connect=[router_ep])
    try:
        sharing = {n: bool(sc.daemon.get("fleet", {}).get("enabled", True)) for n, sc in fs.robots}
        await _wait_fleet_alive(bus, procs, timeout=180, sharing=sharing)
        startup = time.monotonic() - t_wall
        robots = dict(fs.robots)
        states = {n: bus.subscribe(T.STATE, robot=n, latest_only=False) for n in robots}
        paths = {n: bus.subscribe(T.PATH, robot=n) for n in robots}
        plans: dict[str, list[np.ndarray]] = {n: [] for n in robots}
        statuses = bus.subscribe(T.FLEET, robot="*", latest_only=False)
        give_way_s = {n: 0.0 for n in robots}
        yields = {n: 0 for n in robots}
        status_stamp: dict[str, float] = {}
        sim = FleetSim(bus, world, list(robots), scan_period=fs.base.scan_period, lockstep=lockstep,
                       speedup=speedup, range_max=S.world_laser_max(fs.base))
        goal_id = "scenario"
        final: dict[str, tuple[str, str | None]] = {}
        last: dict[str, m.State] = {}

        def consume() -> None:
            for n in robots:
                for st in states[n].drain():
                    last[n] = st
                    if st.goal_id == goal_id and st.outcome is not None and n not in final:
                        final[n] = (st.outcome, st.reason)
                for p in paths[n].drain():
                    if p.status == "ok" and p.goal_id == goal_id and p.points:
                        plans[n].append(np.asarray(p.points, dtype=np.float64))
            for fs_ in statuses.drain():
                n = fs_.robot
                if n not in robots:
                    continue
                prev = status_stamp.get(n)
                if fs_.waiting and prev is not None and fs_.stamp > prev:
                    give_way_s[n] += fs_.stamp - prev
                status_stamp[n] = fs_.stamp
                yields[n] = max(yields[n], fs_.yields)

        if on_start is not None:
            on_start(bus, sim, procs, counts)
        cpu0 = {n: _cpu_seconds(p.pid) for n, p in procs.items()}
        t_drive = time.monotonic()
        for _ in range(3):
            await sim.step_once()
        await asyncio.sleep(0.05)
        for n, sc in robots.items():
            bus.publisher(T.GOAL, robot=n).put(m.Goal(id=goal_id, x=sc.goal[0], y=sc.goal[1],
                                                      tolerance=sc.goal_tolerance))
        try:
            async with asyncio.timeout(15.0):
                while not all(n in last and last[n].goal_id == goal_id for n in robots):
                    consume()
                    await asyncio.sleep(0.01)
        except TimeoutError:
            missing = sorted(n for n in robots if n not in last or last[n].goal_id != goal_id)
            raise S.ScenarioError(f"the daemons of {', '.join(missing)} did not take the goal within 15 s") from None
        limit = fs.base.time_limit
        last_print = -1e9
        while True:
            await sim.step_once()
            consume()
            for n, sc in robots.items():
                if n in final:
                    continue
                if world.collisions(n) > 0:
                    final[n] = ("collision", "the robot touched an obstacle or another robot")
                elif sc.success_radius > 0:
                    tp = world.true_pose(n)
                    if math.hypot(tp.x - sc.goal[0], tp.y - sc.goal[1]) <= sc.success_radius:
                        final[n] = ("reached", f"within {sc.success_radius:g} m of the goal (the scenario's rule)")
                if n not in final and procs[n].poll() is not None:
                    final[n] = ("fault", f"the daemon exited with status {procs[n].returncode}")
            if len(final) == len(robots):
                break
            if world.time >= limit:
                for n in robots:
                    final.setdefault(n, ("timeout", f"scenario time limit {limit:g} s"))
                break
            if progress is not None and time.monotonic() - last_print >= 1.0:
                last_print = time.monotonic()
                progress(world.time, dict(last), dict(final))
        consume()
        drive_s = time.monotonic() - t_drive
        cpu = {n: _cpu_seconds(p.pid) - cpu0[n] for n, p in procs.items()}
        results: dict[str, S.Result] = {}
        giving_way: dict[str, dict] = {}
        for n, sc in robots.items():
            try:
                st = await bus.query(T.STATE, timeout=3.0, robot=n)
            except Exception as exc:
                log.warning("no final state of %s: %s", n, exc)
                st = None
            st = st or last.get(n)
            rec = sim.rec[n]
            tp = world.true_pose(n)
            outcome, reason = final[n]
            results[n] = S.Result(outcome=outcome, reason=reason, sim_time_s=world.time,
                                  wall_time_s=time.monotonic() - t_wall, path_length_m=rec.path_length,
                                  min_clearance_m=rec.min_clearance, collisions=world.collisions(n),
                                  replans=st.replans if st else 0,
                                  avoidance_episodes=st.avoidance_episodes if st else 0,
                                  goal_error_m=math.hypot(tp.x - sc.goal[0], tp.y - sc.goal[1]),
                                  recording=rec, startup_s=startup)
            giving_way[n] = {"give_way_episodes": yields[n], "give_way_s": round(give_way_s[n], 2)}
        outs = [r.outcome for r in results.values()]
        if all(o == "reached" for o in outs):
            outcome, reason = "reached", None
        else:
            bad = [(n, r) for n, r in results.items() if r.outcome != "reached"]
            worst = next((x for x in bad if x[1].outcome == "collision"), bad[0])
            outcome = worst[1].outcome
            reason = "; ".join(f"{n}: {r.outcome}" + (f" ({r.reason})" if r.reason else "") for n, r in bad)
        res = FleetResult(outcome=outcome, reason=reason, sim_time_s=world.time,
                          wall_time_s=time.monotonic() - t_wall, robots=results, startup_s=startup,
                          giving_way=giving_way, daemon_cpu_s=cpu, drive_wall_s=drive_s)
        if png:
            res.png = str(draw_fleet(png, fs, world_grid, sim, plans, outcome))
        return res
    finally:
        await bus.close()


def draw_fleet(png: str, fs: FleetScenario, world_grid: Grid, sim: FleetSim, plans: dict, outcome: str) -> Path:
    from services.sim.render import render_run
    sc0 = fs.base
    true_occ = add_boxes(world_grid.occupied(), world_grid.resolution, world_grid.origin, sc0.boxes) \
        if sc0.boxes else world_grid.occupied()
    discs = [row for row in sc0.people if len(row) == 3]
    if discs:
        true_occ = S.add_discs(true_occ, world_grid.resolution, world_grid.origin, discs)
    prior = None
    if not sc0.empty_map:
        from navd.grid import load_any
        pg = load_any(sc0.path(sc0.map), resolution=sc0.world_resolution or world_grid.resolution) \
            if sc0.map else world_grid
        if pg.occupied().shape == true_occ.shape:
            prior = pg.occupied()
    walkers = []
    if fs.robots:
        walkers = [np.asarray(v) for v in sim.rec[fs.robots[0][0]].walkers.values()]
    robots = [(n, np.asarray(sim.rec[n].trajectory) if sim.rec[n].trajectory else None, sc.start[:2], sc.goal)
              for n, sc in fs.robots]
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    return render_run(png, true_world=true_occ, resolution=world_grid.resolution, origin=world_grid.origin,
                      prior_walls=prior, walkers=walkers, robots=robots,
                      title=f"{fs.name}: {outcome} ({len(fs.robots)} robots)")


def main(fs: FleetScenario, args) -> int:
    try:
        fs = apply_flags(fs, args)
        res = asyncio.run(run_fleet(fs, png=args.png, lockstep=not args.realtime, speedup=args.speed_up,
                                    log_dir=Path(args.daemon_log).parent / "fleet-logs"
                                    if getattr(args, "daemon_log", None) else None))
    except (S.ScenarioError, MapError, C.ConfigError) as exc:
        print(f"navd-sim scenario: {exc}", file=sys.stderr)
        return 2
    d = res.as_dict()
    if args.json:
        print(json.dumps(d))
    else:
        print(f"outcome={d['outcome']} reason={d['reason']} sim_time_s={d['sim_time_s']} wall_time_s={d['wall_time_s']}")
        for n, r in d["robots"].items():
            print(f"  {n}: " + " ".join(f"{k}={v}" for k, v in r.items()))
    return 0
