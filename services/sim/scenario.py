"""Scenarios: the simulator and the daemon as separate processes on one private zenoh network.

The runner starts `navd run` as a child process (a zenoh peer listening on a free loopback port),
joins it as a client, runs the simulated world in lockstep (or real time x a factor), sends the
goal as an operator would, waits for the outcome, then draws the run and prints one JSON object.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from navd import config as C
from navd import files
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.grid import Grid, MapError, load_any
from services.sim.service import Recording, SimService, WorldSpec, add_boxes, build_world
from services.sim.world import LaserSpec, OdomNoise, RobotSpec
from navd.errors import NavdValueError

log = logging.getLogger("navd.scenario")

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "configs" / "scenarios"
OUTCOMES = ("reached", "unreachable", "timeout", "cancelled", "fault", "collision", "stuck", "aborted",
            "refused", "preempted")
# A scenario's [robot] table: the simulated body and the daemon's geometry and limits together.
ROBOT_KEYS = ("radius", "v_max", "w_max", "a_max", "alpha_max")


class ScenarioError(NavdValueError):
    pass


@dataclass(frozen=True)
class Scenario:
    name: str = "scenario"
    world: str = ""                   # true environment: map_server YAML or image (+ world_resolution)
    world_resolution: float | None = None
    map: str = ""                     # prior map (YAML); "" with empty_map = false -> the world itself
    empty_map: bool = False
    boxes: tuple = ()                 # true obstacles absent from the prior map: (x0, y0, x1, y1)
    people: tuple = ()                # people standing still: (x, y) or (x, y, radius); any static disc
    start: tuple[float, float, float] = (1.0, 1.0, 0.0)
    goal: tuple[float, float] = (9.0, 9.0)
    walkers: int = 0
    walker_speed: float = 0.3
    walker_area: tuple = ()           # x0, y0, x1, y1 (m): where the walkers start; () = anywhere free
    seed: int = 0
    speed: float = 0.3                           # cruise speed (m/s)
    robot: dict = field(default_factory=dict)    # radius, v_max, w_max, a_max, alpha_max (RobotSpec defaults)
    goal_tolerance: float | None = None          # sent with the goal (m); None = the daemon's default
    success_radius: float = 0.0                  # > 0: the run is "reached" once the true centre is this close
    time_limit: float = 180.0
    scan_period: float = 0.1
    laser_offset: float = 0.0                    # m the laser sits ahead of the robot's centre
    laser: dict = field(default_factory=dict)
    odom: dict = field(default_factory=dict)
    daemon: dict = field(default_factory=dict)   # overrides merged into the daemon's config
    expect: tuple[str, ...] = ()                 # outcomes the test suite accepts
    base_dir: str = "."
    devices: str = "topics"                      # topics | serial

    def path(self, p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else Path(self.base_dir) / q


_KEYS = {f for f in Scenario.__dataclass_fields__ if f not in ("base_dir",)}


def load_scenario(path: str | Path | None) -> Scenario:
    if path is None:
        return Scenario(base_dir=str(REPO))
    p = Path(path)
    try:
        data = tomllib.loads(files.read_text(p))
    except files.FileReadError as exc:
        raise ScenarioError(f"{p}: cannot read scenario ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ScenarioError(f"{p}: not valid TOML (arrays or tables nested too deeply)") from None
    if "robots" in data:               # [[robots]]: a fleet (services/sim/fleet.py)
        from services.sim.fleet import load_fleet
        return load_fleet(p, data)
    bad = sorted(set(data) - _KEYS)
    if bad:
        raise ScenarioError(f"{p}: unknown key(s) {', '.join(bad)} (known: {', '.join(sorted(_KEYS))})")
    return from_table(p, data, str(p))


def from_table(p: Path, data: dict, where: str) -> Scenario:
    """A Scenario from one scenario table (the file's top level, or one of a fleet's [[robots]]
    merged with it: services/sim/fleet.py); relative paths are the file's; checked."""
    conv: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("boxes", "people"):
            try:
                v = tuple(tuple(float(x) for x in row) for row in v)
            except (TypeError, ValueError):
                raise ScenarioError(f"{where}: {k} must be a list of lists of numbers") from None
        elif k in ("start", "goal", "walker_area"):
            try:
                v = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ScenarioError(f"{where}: {k} must be a list of numbers") from None
        elif k == "expect":
            v = tuple(v)
        elif k in ("robot", "laser", "odom", "daemon") and not isinstance(v, dict):
            raise ScenarioError(f"{where}: {k} must be a table")
        conv[k] = v
    try:
        sc = Scenario(**conv, base_dir=str(p.resolve().parent))
    except TypeError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    check(sc, where)
    return sc


def check(sc: Scenario, where: str = "scenario") -> None:
    if len(sc.start) != 3:
        raise ScenarioError(f"{where}: start must be X,Y,THETA")
    if len(sc.goal) != 2:
        raise ScenarioError(f"{where}: goal must be X,Y")
    if not all(math.isfinite(v) for v in (*sc.start, *sc.goal)):
        raise ScenarioError(f"{where}: start and goal must be finite")
    if not (sc.speed > 0 and sc.time_limit > 0 and sc.scan_period > 0):
        raise ScenarioError(f"{where}: speed, time_limit and scan_period must be positive")
    if sc.walkers < 0 or sc.seed < 0:
        raise ScenarioError(f"{where}: walkers and seed must be >= 0")
    if sc.walker_area and (len(sc.walker_area) != 4 or not all(math.isfinite(v) for v in sc.walker_area)
                           or not (sc.walker_area[0] < sc.walker_area[2] and sc.walker_area[1] < sc.walker_area[3])):
        raise ScenarioError(f"{where}: walker_area must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1, "
                            f"got {list(sc.walker_area)}")
    for o in sc.expect:
        if o not in OUTCOMES:
            raise ScenarioError(f"{where}: expect has unknown outcome {o!r} (one of {', '.join(OUTCOMES)})")
    if sc.devices not in ("topics", "serial"):
        raise ScenarioError(f"{where}: devices must be 'topics' or 'serial'")
    bad = sorted(set(sc.robot) - set(ROBOT_KEYS))
    if bad:
        raise ScenarioError(f"{where}: [robot] has unknown key(s) {', '.join(bad)} (known: {', '.join(ROBOT_KEYS)})")
    for k, v in sc.robot.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise ScenarioError(f"{where}: robot.{k} must be a positive number, got {v!r}")
    if sc.speed > robot_spec(sc).v_max + 1e-12:
        raise ScenarioError(f"{where}: speed {sc.speed:g} m/s exceeds the robot's v_max {robot_spec(sc).v_max:g} m/s")
    for row in sc.people:
        if len(row) not in (2, 3) or (len(row) == 3 and not row[2] > 0):
            raise ScenarioError(f"{where}: each of people must be [x, y] or [x, y, radius > 0], got {list(row)}")
    if sc.goal_tolerance is not None and not (math.isfinite(sc.goal_tolerance) and sc.goal_tolerance > 0):
        raise ScenarioError(f"{where}: goal_tolerance must be a positive number of metres")
    if not (math.isfinite(sc.success_radius) and sc.success_radius >= 0):
        raise ScenarioError(f"{where}: success_radius must be a number of metres >= 0")


def robot_spec(sc: Scenario) -> RobotSpec:
    """The simulated body: the scenario's [robot] over the Pioneer defaults, and its laser mounting."""
    return RobotSpec(**{k: float(v) for k, v in sc.robot.items()}, laser_offset=sc.laser_offset)


def default_world() -> str:
    return str(REPO / "configs" / "maps" / "demo_world.yaml")


def load_world(sc: Scenario) -> Grid:
    src = sc.world or default_world()
    return load_any(sc.path(src) if sc.world else Path(src), resolution=sc.world_resolution)


def daemon_config(sc: Scenario, world: Grid, endpoint: str, workdir: Path, lockstep: bool = False) -> dict:
    """The daemon config for this run (written as TOML for the child process). `lockstep`: the
    simulator waits for each command, and the daemon makes plan arrival a function of the scans."""
    body = robot_spec(sc)
    if sc.empty_map:
        mp = {"file": "", "resolution": world.resolution, "width": world.size_m[0], "height": world.size_m[1],
              "origin": list(world.origin)}
    elif sc.map:
        mp = {"file": str(sc.path(sc.map).resolve())}
        if not sc.map.endswith((".yaml", ".yml", ".map")):
            mp["resolution"] = sc.world_resolution or world.resolution    # a plain image needs its scale
    else:
        mp = {"file": str(Path(world.source).resolve())} if world.source.endswith((".yaml", ".yml")) else {}
        if not mp:
            from navd.grid import save_map_yaml
            mp = {"file": str(save_map_yaml(world, workdir / "prior.yaml"))}
    base = {
        "robot_name": "r1",
        "bus": {"mode": "peer", "listen": [endpoint], "connect": [], "multicast_scouting": False},
        "map": mp,
        # The paper's simulation figures: threshold 7, ageing 0.14.
        # Objects seen at full count are static (the paper's future work): in an exploration the
        # walls found stay found instead of ageing away and re-opening paths through them. Only
        # what the laser sees empty ages: a box behind the robot does not age away and re-open
        # the way it closed. A static object the laser then sees empty 30 scans, never hit between
        # (a walker that stood still, and walked on), ages again.
        "mapper": {"threshold": 7.0, "ageing": 0.14, "static_threshold": 14.0, "age_in_view_only": True,
                   "static_release_scans": 30},
        "navigator": {"cruise_speed": sc.speed},
        "planner": {"lockstep": bool(lockstep)},
        "robot": {**{k: getattr(body, k) for k in ROBOT_KEYS}, "laser_offset": sc.laser_offset},
        "avoider": {"v_max": sc.speed},
        "monitor": {"scan_timeout_s": 3.0},
        "state": {"dir": str(workdir / "state")},     # kept with the run, gone with its temp dir
        "log": {"level": "INFO"},
    }
    return C.deep_merge(base, sc.daemon)


STILL_STEP_M = 0.002     # moved less than this in one scan period: standing still (0.02 m/s)


def longest_still(trajectory, period: float, eps: float = STILL_STEP_M) -> float:
    """Seconds of the longest run of scan periods in which the robot's true position moved less
    than eps each (a turn on the spot counts as standing still; so do a wait and the start-up)."""
    best = run = 0
    for (x0, y0), (x1, y1) in zip(trajectory, trajectory[1:]):
        if math.hypot(x1 - x0, y1 - y0) < eps:
            run += 1
            best = max(best, run)
        else:
            run = 0
    return best * period


@dataclass
class Result:
    outcome: str
    reason: str | None
    sim_time_s: float
    wall_time_s: float
    path_length_m: float
    min_clearance_m: float
    collisions: int
    replans: int
    avoidance_episodes: int
    goal_error_m: float = math.nan      # true distance from the robot to the goal at the end
    png: str | None = None
    recording: Recording | None = field(default=None, repr=False)   # the simulator's, for comparing runs
    startup_s: float = math.nan         # wall seconds from the daemon's spawn to all its nodes alive
    trajectory: list | None = field(default=None, repr=False)   # true (x, y) per scan period, if asked
    still_max_s: float = math.nan       # the longest spell standing still (turning on the spot included)

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("recording", None)
        d.pop("trajectory")
        if d["png"] is None:
            d.pop("png")
        for k in ("sim_time_s", "wall_time_s", "path_length_m", "min_clearance_m", "goal_error_m", "startup_s",
                  "still_max_s"):
            v = d[k]
            d[k] = None if not math.isfinite(v) else round(v, 3)
        return d


async def run_scenario(sc: Scenario, png: str | None = None, lockstep: bool = True, speedup: float = 5.0,
                       progress=None, daemon_log: Path | None = None, draw_if=None,
                       keep_trajectory: bool = False, record: str | None = None, keep: Path | None = None) -> Result:
    """One run. ``draw_if(outcome)`` (when given) decides whether ``png`` is drawn at all, so a
    benchmark can picture only its failures; ``keep_trajectory`` returns the true track.

    ``keep``: the run's folder instead of a temporary one, kept after the run (failed or not):
    the daemon's config (navd.toml), log (navd.log) and state, the picture (run.png unless ``png``
    says otherwise), and whatever else the run writes into its folder (a recording, say)."""
    check(sc)
    t_wall = time.monotonic()
    world_grid = load_world(sc)
    if keep is not None:
        try:
            Path(keep).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ScenarioError(f"--keep {keep}: cannot create the folder ({exc.strerror or exc})") from None
        png = png or str(Path(keep) / "run.png")
        # a folder kept before is overwritten: its learned state must not seed this run
        shutil.rmtree(Path(keep) / "state", ignore_errors=True)
    with (contextlib.nullcontext(str(keep)) if keep is not None
          else tempfile.TemporaryDirectory(prefix="navd-scenario-")) as tmp:
        workdir = Path(tmp).resolve()
        endpoint = loopback_endpoint()
        # Over the byte-level devices the drivers stamp with their own clocks: no stamp-paired lockstep.
        cfg = daemon_config(sc, world_grid, endpoint, workdir, lockstep=lockstep and sc.devices == "topics")
        (workdir / "navd.toml").write_text(C.to_toml(cfg))
        try:
            C.load(workdir / "navd.toml")      # refuse a bad [daemon] override here, with its key
        except C.ConfigError as exc:
            raise ScenarioError(f"[daemon] overrides: {str(exc).split(': ', 1)[-1]}") from None
        log_path = daemon_log or (workdir / "navd.log")
        devices = None
        if sc.devices == "serial":
            from services.sim import serial_rig
            devices = serial_rig.SerialRig()
        logf = open(log_path, "w")
        proc = None
        try:
            spec = WorldSpec(occupied=world_grid.occupied(), resolution=world_grid.resolution,
                             origin=world_grid.origin, start=tuple(sc.start), walkers=sc.walkers,
                             people=tuple(sc.people), boxes=tuple(sc.boxes), seed=sc.seed,
                             laser=LaserSpec(**sc.laser), odom_noise=OdomNoise(**sc.odom),
                             walker_speed=sc.walker_speed, walker_area=tuple(sc.walker_area), robot=robot_spec(sc))
            world = build_world(spec)
            if devices is not None:
                cfg = C.deep_merge(cfg, await devices.start(world))
                (workdir / "navd.toml").write_text(C.to_toml(cfg))
            proc = subprocess.Popen([sys.executable, "-m", "navd.cli", "run", "--config", str(workdir / "navd.toml")],
                                    stdout=logf, stderr=subprocess.STDOUT, cwd=str(workdir),
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
            try:
                return await _drive(sc, world, world_grid, endpoint, proc, png, lockstep, speedup, progress,
                                    t_wall, devices, draw_if, keep_trajectory, record)
            except ScenarioError as exc:
                logf.flush()
                tail = "\n".join(Path(log_path).read_text(errors="replace").splitlines()[-12:])
                raise ScenarioError(f"{exc}\n--- daemon log (last lines) ---\n{tail}") from None
        finally:
            if devices is not None:
                await devices.stop()
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    await asyncio.to_thread(proc.wait, 10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    await asyncio.to_thread(proc.wait, 5)
            logf.close()


async def _wait_alive(bus: Bus, proc, nodes: set[str], timeout: float) -> None:
    alive: set[str] = set()
    ev = asyncio.Event()

    def on(node: str, up: bool) -> None:
        (alive.add if up else alive.discard)(node)
        if nodes <= alive:
            ev.set()

    bus.watch_alive(on)
    deadline = time.monotonic() + timeout
    while not ev.is_set():
        if proc.poll() is not None:
            raise ScenarioError(f"the daemon exited with status {proc.returncode} before it was ready")
        if time.monotonic() > deadline:
            raise ScenarioError(f"the daemon was not ready within {timeout:.0f} s")
        try:
            async with asyncio.timeout(0.2):
                await ev.wait()
        except TimeoutError:
            pass


async def _drive(sc, world, world_grid, endpoint, proc, png, lockstep, speedup, progress, t_wall,
                 devices, draw_if=None, keep_trajectory=False, record=None) -> Result:
    # A peer keeps retrying while the daemon starts; zenoh's default retry (1 s, doubling) would add
    # up to seconds to every run after the daemon is listening.
    bus = await Bus.open("r1", mode="peer", connect=[endpoint],
                         extra={"connect": {"retry": {"period_init_ms": 50, "period_max_ms": 100,
                                                      "period_increase_factor": 1.5}}})
    recorder = None
    try:
        nodes = {"navigator", "planner", "mapper", "avoider"}
        if devices is not None:
            nodes |= {"p2os", "lms200"}
            devices.attach(bus)
        await _wait_alive(bus, proc, nodes, timeout=120)
        startup = time.monotonic() - t_wall
        if devices is not None:
            await devices.ready()
        states = bus.subscribe(T.STATE, latest_only=False)
        paths = bus.subscribe(T.PATH)
        updates = bus.subscribe(T.MAP_UPDATE)
        geometry = bus.subscribe(T.MAP_GEOMETRY)
        seen: set[tuple[float, float]] = set()   # world centre of every object cell the mapper reported
        first = await bus.query(T.MAP, timeout=5.0)
        grids = {0: (first.resolution, first.origin_x, first.origin_y)} if first is not None else {}
        sim = None
        if devices is None:
            sim = SimService(bus, world, scan_period=sc.scan_period, lockstep=lockstep, speedup=speedup,
                             range_max=world_laser_max(sc))
        goal_id = "scenario"
        final: m.State | None = None
        last: m.State | None = None
        plans: list[np.ndarray] = []
        last_print = -1e9

        def consume() -> None:
            nonlocal final, last
            for st in states.drain():
                last = st
                if st.goal_id == goal_id and st.outcome is not None and final is None:
                    final = st
            for p in paths.drain():
                if p.status == "ok" and p.goal_id == goal_id and p.points:
                    plans.append(np.asarray(p.points, dtype=np.float64))
            for g in geometry.drain():
                grids[g.version] = (g.resolution, g.origin_x, g.origin_y)
            for u in updates.drain():
                if u.version in grids and u.added:
                    res, ox, oy = grids[u.version]
                    seen.update((ox + (ix + 0.5) * res, oy + (iy + 0.5) * res) for iy, ix in u.added)

        if record:
            # every topic and the Foxglove channels, stamped with simulated time (navd/foxglove_bridge.py)
            from navd.foxglove_bridge import Recorder
            recorder = Recorder(bus.session, "r1", record, clock=lambda: int(world.time * 1e9), overwrite=True)
        step = devices.step_once if devices is not None else sim.step_once
        rec = devices.rec if devices is not None else sim.rec
        for _ in range(3):                       # odometry and scans flowing before the goal
            await step()
        await asyncio.sleep(0.05)     # the goal subscription is matched long before; a margin only
        bus.publish(T.GOAL, m.Goal(id=goal_id, x=sc.goal[0], y=sc.goal[1], tolerance=sc.goal_tolerance))
        # The goal must be in before the next scan, or the scan it starts on would depend on timing.
        try:
            async with asyncio.timeout(10.0):
                while last is None or last.goal_id != goal_id:
                    last = await states.next()
                    if last.goal_id == goal_id and last.outcome is not None:
                        final = last
        except TimeoutError:
            raise ScenarioError("the daemon did not take the goal within 10 s") from None
        outcome = reason = None
        while True:
            await step()
            consume()
            if final is not None:
                outcome, reason = final.outcome, final.reason
                break
            if world.collisions("r1") > 0:
                outcome, reason = "collision", "the robot touched an obstacle"
                break
            if sc.success_radius > 0:
                tp = world.true_pose("r1")
                if math.hypot(tp.x - sc.goal[0], tp.y - sc.goal[1]) <= sc.success_radius:
                    outcome, reason = "reached", f"within {sc.success_radius:g} m of the goal (the scenario's rule)"
                    break
            if world.time >= sc.time_limit:
                outcome, reason = "timeout", f"scenario time limit {sc.time_limit:g} s"
                break
            if proc.poll() is not None:
                outcome, reason = "fault", f"the daemon exited with status {proc.returncode}"
                break
            if progress is not None and time.monotonic() - last_print >= 1.0 and last is not None:
                last_print = time.monotonic()
                progress(world.time, last)
        # A last look at what the daemon learned, for the picture.
        want_png = bool(png) and (draw_if is None or draw_if(outcome))
        snapshot = None
        if want_png:
            try:
                snapshot = await bus.query(T.MAP, timeout=3.0)
            except Exception as exc:
                log.warning("no map snapshot: %s", exc)
        consume()
        st = final
        if st is None:
            # No outcome (the run's own limit, a collision): ask the navigator for its state now,
            # while the simulator stands still; the last state *message* may be up to a timer
            # period old, which made the replan count of a lockstep run vary with timing.
            try:
                st = await bus.query(T.STATE, timeout=3.0)
            except Exception as exc:
                log.warning("no final state: %s", exc)
            st = st or last
        # A daemon's outcome ends the run at the scan it was decided on (its state's stamp), not when
        # the runner heard of it: the state message can come a scan or two after that scan's command
        # (zenoh hands each topic over on its own thread), which made the time of the same run vary.
        t_end = world.time
        if final is not None and math.isfinite(final.stamp) and 0.0 <= final.stamp <= world.time:
            t_end = final.stamp
        res = Result(outcome=outcome, reason=reason, sim_time_s=t_end, wall_time_s=time.monotonic() - t_wall,
                     path_length_m=rec.path_length, min_clearance_m=rec.min_clearance,
                     collisions=world.collisions("r1"), replans=st.replans if st else 0,
                     avoidance_episodes=st.avoidance_episodes if st else 0,
                     goal_error_m=math.hypot(world.true_pose("r1").x - sc.goal[0], world.true_pose("r1").y - sc.goal[1]),
                     recording=rec, startup_s=startup,
                     trajectory=list(rec.trajectory) if keep_trajectory else None,
                     still_max_s=longest_still(rec.trajectory, sc.scan_period))
        if want_png:
            res.png = str(draw(png, sc, world, world_grid, snapshot, plans, rec, outcome, seen))
        return res
    finally:
        if recorder is not None:
            await asyncio.sleep(0.1)       # the run's last messages
            await asyncio.to_thread(recorder.close)
        await bus.close()


def add_discs(occupied: np.ndarray, resolution: float, origin: tuple[float, float], discs) -> np.ndarray:
    """Static discs (x, y, r) painted into a copy of a grid: cells whose centre lies inside (pictures only)."""
    occ = occupied.copy()
    ny, nx = occ.shape
    for x, y, r in discs:
        ix0, ix1 = int((x - r - origin[0]) / resolution) - 1, int((x + r - origin[0]) / resolution) + 2
        iy0, iy1 = int((y - r - origin[1]) / resolution) - 1, int((y + r - origin[1]) / resolution) + 2
        ix0, iy0, ix1, iy1 = max(ix0, 0), max(iy0, 0), min(ix1, nx), min(iy1, ny)
        if ix0 >= ix1 or iy0 >= iy1:
            continue
        cx = origin[0] + (np.arange(ix0, ix1) + 0.5) * resolution
        cy = origin[1] + (np.arange(iy0, iy1) + 0.5) * resolution
        inside = (cx[None, :] - x) ** 2 + (cy[:, None] - y) ** 2 <= r * r
        occ[iy0:iy1, ix0:ix1] |= inside
    return occ


def world_laser_max(sc: Scenario) -> float:
    return float(LaserSpec(**sc.laser).range_max)


def draw(png: str, sc: Scenario, world, world_grid: Grid, snapshot: m.MapSnapshot | None, plans, rec, outcome,
         seen: set | None = None) -> Path:
    """The paper's kind of figure: recent objects are those the daemon holds at the end; aged
    ones were mapped during the run and have aged away (or are static, layer 5)."""
    from services.sim.render import render_run
    layers = recent = aged = None
    grid_res = grid_origin = None
    if snapshot is not None:
        layers = np.frombuffer(snapshot.layers, dtype=np.uint8).reshape(snapshot.height, snapshot.width).copy()
        recent = (layers == 3) | (layers == 5)
        aged = np.zeros_like(recent)
        if seen:
            xy = np.asarray(sorted(seen), dtype=np.float64).reshape(-1, 2)
            ix = np.floor((xy[:, 0] - snapshot.origin_x) / snapshot.resolution).astype(np.int64)
            iy = np.floor((xy[:, 1] - snapshot.origin_y) / snapshot.resolution).astype(np.int64)
            ok = (iy >= 0) & (iy < snapshot.height) & (ix >= 0) & (ix < snapshot.width)
            aged[iy[ok], ix[ok]] = True
        aged &= ~recent
        layers[layers == 5] = 3
        layers[layers == 6] = 0          # unknown: the picture shows the true world there
        layers[layers == 6] = 0          # unknown: the picture shows the true world there
        grid_res, grid_origin = snapshot.resolution, (snapshot.origin_x, snapshot.origin_y)
    prior = None
    if not sc.empty_map:
        pg = (load_any(sc.path(sc.map), resolution=sc.world_resolution or world_grid.resolution)
              if sc.map else world_grid)
        prior = pg.occupied()
        if snapshot is not None and prior.shape != (snapshot.height, snapshot.width):
            # the daemon grew its map: place the prior where it lies on the grown grid
            dy = int(round((pg.origin[1] - snapshot.origin_y) / snapshot.resolution))
            dx = int(round((pg.origin[0] - snapshot.origin_x) / snapshot.resolution))
            grown = np.zeros((snapshot.height, snapshot.width), dtype=bool)
            grown[dy:dy + prior.shape[0], dx:dx + prior.shape[1]] = prior
            prior = grown
    true_occ = add_boxes(world_grid.occupied(), world_grid.resolution, world_grid.origin, sc.boxes) \
        if sc.boxes else world_grid.occupied()
    discs = [row for row in sc.people if len(row) == 3]
    if discs:
        true_occ = add_discs(true_occ, world_grid.resolution, world_grid.origin, discs)
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    return render_run(png, true_world=true_occ, resolution=world_grid.resolution, origin=world_grid.origin,
                      prior_walls=prior, layers=layers, objects_recent=recent, objects_aged=aged,
                      paths=plans[-6:], trajectory=np.asarray(rec.trajectory) if rec.trajectory else None,
                      walkers=[np.asarray(v) for v in rec.walkers.values()], start=sc.start[:2], goal=sc.goal,
                      title=f"{sc.name}: {outcome}", grid_resolution=grid_res, grid_origin=grid_origin)


# -- the demo ----------------------------------------------------------------------------------


def demo_scenario() -> Scenario:
    return load_scenario(SCENARIOS / "demo.toml")


def demo(out: str = "out/demo.png", speedup: float = 5.0, lockstep: bool = False) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
    sc = demo_scenario()
    print(f"navd demo: {sc.name}")
    print(f"  world {Path(sc.world).name}, start ({sc.start[0]:.1f}, {sc.start[1]:.1f}), goal "
          f"({sc.goal[0]:.1f}, {sc.goal[1]:.1f}), {sc.walkers} walkers, "
          + ("lockstep" if lockstep else f"real time x {speedup:g}"))
    print("  starting the daemon (the first run compiles the planner kernels, ~30 s)...", flush=True)

    def progress(t: float, st: m.State) -> None:
        dist = f"{st.distance_remaining:5.2f} m" if st.distance_remaining is not None else "   -   "
        eta = f"{st.eta:5.1f} s" if st.eta is not None else "  -  "
        print(f"  t={t:6.1f} s  state={st.state:<16} remaining={dist}  eta={eta}  "
              f"replans={st.replans} avoidance={st.avoidance_episodes}", flush=True)

    try:
        res = asyncio.run(run_scenario(sc, png=out, lockstep=lockstep, speedup=speedup, progress=progress))
    except (ScenarioError, MapError, C.ConfigError) as exc:
        print(f"navd demo: {exc}", file=sys.stderr)
        return 1
    print(f"  outcome: {res.outcome}" + (f" ({res.reason})" if res.reason else ""))
    start = res.startup_s if math.isfinite(res.startup_s) else 0.0
    print(f"  simulated {res.sim_time_s:.1f} s in {res.wall_time_s - start:.1f} s of wall time, after "
          f"{start:.1f} s of daemon start-up; drove {res.path_length_m:.2f} m; "
          f"min clearance {res.min_clearance_m:.2f} m; collisions {res.collisions}; replans {res.replans}; "
          f"avoidance episodes {res.avoidance_episodes}")
    print(f"  picture: {Path(res.png).resolve() if res.png else '(none)'}")
    return 0 if res.outcome == "reached" else 1


# -- the command line --------------------------------------------------------------------------


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ScenarioError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise ScenarioError(f"{what} must be {n} comma-separated numbers, got {text!r}")
    return vals


def apply_flags(sc: Scenario, args) -> Scenario:
    cwd = Path.cwd()
    ch: dict[str, Any] = {}
    if args.world:
        ch["world"] = str((cwd / args.world).resolve())
    if getattr(args, "world_resolution", None) is not None:
        ch["world_resolution"] = args.world_resolution
    if args.map:
        ch["map"] = str((cwd / args.map).resolve())
        ch["empty_map"] = False
    if args.empty_map:
        ch["empty_map"] = True
    if args.start:
        ch["start"] = _floats(args.start, 3, "--start")
    if args.goal:
        ch["goal"] = _floats(args.goal, 2, "--goal")
    for k in ("walkers", "seed", "speed", "time_limit"):
        v = getattr(args, k)
        if v is not None:
            ch[k] = v
    if args.devices:
        ch["devices"] = args.devices
    sc = replace(sc, **ch)
    check(sc, "arguments")
    return sc


def main_scenario(args) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        sc = load_scenario(args.file)
        if not isinstance(sc, Scenario):       # a fleet scenario ([[robots]])
            from services.sim import fleet
            return fleet.main(sc, args)
        sc = apply_flags(sc, args)
        load_world(sc)
        if getattr(args, "record", None):
            from navd.foxglove_bridge import check_out_path
            why = check_out_path(args.record)
            if why:
                raise ScenarioError(f"--record: {why}")
    except (ScenarioError, MapError) as exc:
        print(f"navd-sim scenario: {exc}", file=sys.stderr)
        return 2
    keep = Path(args.keep) if getattr(args, "keep", None) else None
    try:
        log_file = Path(args.daemon_log) if getattr(args, "daemon_log", None) else None
        res = asyncio.run(run_scenario(sc, png=args.png, lockstep=not args.realtime, speedup=args.speed_up,
                                       daemon_log=log_file, record=getattr(args, "record", None), keep=keep))
    except (ScenarioError, MapError, C.ConfigError) as exc:
        print(f"navd-sim scenario: {exc}", file=sys.stderr)
        if keep is not None and keep.is_dir():
            print(f"navd-sim scenario: the run's files (navd.log, navd.toml, ...) are in {keep}", file=sys.stderr)
        return 2
    if keep is not None:
        (keep / "result.json").write_text(json.dumps(res.as_dict()) + "\n")
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        d = res.as_dict()
        print(" ".join(f"{k}={v}" for k, v in d.items()))
    return 0
