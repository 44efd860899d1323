"""The simulated-driver service: a World on the bus, publishing what the drivers publish (odom, scan)
and obeying cmd_vel.

Time: in *lockstep* the loop publishes odom + scan stamped t, waits for the command stamped t (the
daemon answers every scan with exactly one), applies it and steps the physics by one scan period.
Runs are deterministic for a seed and many times faster than real time. In *real time* (x a
factor) it paces itself with the wall clock and uses the newest command, as hardware would; a
command older than `cmd_timeout` simulated seconds is replaced by zero (the base's watchdog).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from services.sim.world import LaserSpec, OdomNoise, Pose, RobotSpec, World

log = logging.getLogger("navd.sim")


@dataclass
class Recording:
    """What happened, for the scenario's JSON and picture."""
    trajectory: list[tuple[float, float]] = field(default_factory=list)
    walkers: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    min_clearance: float = math.inf
    path_length: float = 0.0
    steps: int = 0
    missed_commands: int = 0
    refused_commands: int = 0      # stamped after the newest scan: no daemon answers a scan not yet sent


def record_step(w: World, robot: str, rec: Recording) -> None:
    """Append the true pose, walkers and clearance after one step."""
    p = w.true_pose(robot)
    if rec.trajectory:
        lx, ly = rec.trajectory[-1]
        rec.path_length += math.hypot(p.x - lx, p.y - ly)
    rec.trajectory.append((p.x, p.y))
    for i, o in enumerate(w.objects()):
        if o[3] == "walker":
            rec.walkers.setdefault(i, []).append((o[0], o[1]))
    rec.min_clearance = min(rec.min_clearance, float(w.clearance(robot)))
    rec.steps += 1


class SimService:
    def __init__(self, bus: Bus, world: World, robot: str = "r1", scan_period: float = 0.1,
                 lockstep: bool = True, speedup: float = 1.0, cmd_timeout: float = 0.5,
                 lockstep_wait_s: float = 5.0, substeps: int = 2, publish_truth: bool = True,
                 range_max: float = 8.0):
        self.bus, self.world, self.robot = bus, world, robot
        self.scan_period = scan_period
        self.lockstep = lockstep
        self.speedup = speedup
        self.cmd_timeout = cmd_timeout
        self.lockstep_wait_s = lockstep_wait_s
        self.substeps = max(1, substeps)
        self.publish_truth = publish_truth
        self.rec = Recording()
        self._cmd = (0.0, 0.0)
        self._cmd_stamp = -math.inf
        self._sensed = -math.inf       # stamp of the newest scan out
        self._angles = world.laser_angles(robot)
        self.range_max = float(range_max)
        self._started = False

    def _open(self) -> None:
        b = self.bus
        self._odom_pub = b.publisher(T.ODOM)
        self._scan_pub = b.publisher(T.SCAN)
        self._truth_pub = b.publisher(T.TRUTH)
        self._cmds = b.subscribe(T.CMD_VEL)
        b.declare_alive("sim")
        self._started = True

    def publish_sensors(self) -> float:
        w = self.world
        t = w.time
        self._sensed = t
        pose, v, om = w.odom(self.robot)
        self._odom_pub.put(m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=om))
        ranges = w.scan(self.robot)
        self._scan_pub.put(m.Scan(stamp=t, angle_min=float(self._angles[0]),
                                  angle_increment=float(self._angles[1] - self._angles[0]),
                                  range_max=self.range_max, ranges=ranges.tolist()))
        if self.publish_truth:
            tp = w.true_pose(self.robot)
            self._truth_pub.put(m.GroundTruth(stamp=t, x=tp.x, y=tp.y, theta=tp.theta,
                                              objects=[(o[0], o[1], o[2]) for o in w.objects()],
                                              collisions=w.collisions(self.robot), in_contact=w.in_contact(self.robot),
                                              clearance=float(w.clearance(self.robot))))
        return t

    async def _await_command(self, t: float) -> None:
        deadline = time.monotonic() + self.lockstep_wait_s
        while True:
            for c in self._cmds.drain():
                self._take(c)
            if self._cmd_stamp >= t - 1e-9:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                self.rec.missed_commands += 1
                if self.rec.missed_commands == 1:
                    log.warning("no command for scan t=%.2f within %.1f s; holding still", t, self.lockstep_wait_s)
                return
            try:
                c = await self._cmds.next(timeout=left)
            except TimeoutError:
                continue
            self._take(c)

    def _take(self, c: m.CmdVel) -> None:
        # The daemon stamps each command with the scan it answers, so a stamp beyond the newest scan
        # is not its (e.g. one stamped 1e9 would otherwise outrank every later real command).
        if c.stamp > self._sensed + 1e-9:
            self.rec.refused_commands += 1
            if self.rec.refused_commands == 1:
                log.warning("cmd_vel stamped %.3f, after the newest scan (%.3f): not the daemon's; ignored",
                            c.stamp, self._sensed)
            return
        if c.stamp >= self._cmd_stamp:
            self._cmd = (c.v, c.w)
            self._cmd_stamp = c.stamp

    def _record(self) -> None:
        record_step(self.world, self.robot, self.rec)

    async def step_once(self) -> None:
        """One scan period: sensors out, command in, physics forward."""
        if not self._started:
            self._open()
        t0 = time.monotonic()
        t = self.publish_sensors()
        if self.lockstep:
            await self._await_command(t)
        else:
            for c in self._cmds.drain():
                self._take(c)
        v, w = self._cmd
        if t - self._cmd_stamp > self.cmd_timeout:
            v, w = 0.0, 0.0          # the base's own command watchdog
        self.world.set_command(self.robot, v, w)
        dt = self.scan_period / self.substeps
        for _ in range(self.substeps):
            self.world.step(dt)
        self._record()
        if not self.lockstep:
            pause = self.scan_period / self.speedup - (time.monotonic() - t0)
            if pause > 0:
                await asyncio.sleep(pause)

    async def run(self, stop: asyncio.Event | None = None, time_limit: float = math.inf,
                  until=None) -> None:
        """Step until `stop` is set, `until()` is true, or simulated time reaches time_limit."""
        while self.world.time < time_limit and not (stop is not None and stop.is_set()):
            await self.step_once()
            if until is not None and until():
                return
            await asyncio.sleep(0)


# -- building a world from a description ------------------------------------------------------


@dataclass(frozen=True)
class WorldSpec:
    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float]
    start: tuple[float, float, float]
    walkers: int = 0
    people: tuple[tuple[float, ...], ...] = ()                 # (x, y) or (x, y, radius)
    boxes: tuple[tuple[float, float, float, float], ...] = ()   # extra true obstacles x0, y0, x1, y1 (m)
    seed: int = 0
    laser: LaserSpec = LaserSpec()
    odom_noise: OdomNoise = OdomNoise()
    robot: RobotSpec = RobotSpec()
    walker_speed: float = 0.3
    walker_area: tuple[float, ...] = ()                        # x0, y0, x1, y1: where walkers start; () anywhere


def add_boxes(occupied: np.ndarray, resolution: float, origin: tuple[float, float],
              boxes) -> np.ndarray:
    occ = occupied.copy()
    for x0, y0, x1, y1 in boxes:
        ix0 = int(math.floor((min(x0, x1) - origin[0]) / resolution))
        ix1 = int(math.ceil((max(x0, x1) - origin[0]) / resolution))
        iy0 = int(math.floor((min(y0, y1) - origin[1]) / resolution))
        iy1 = int(math.ceil((max(y0, y1) - origin[1]) / resolution))
        occ[max(iy0, 0):max(iy1, 0), max(ix0, 0):max(ix1, 0)] = True
    return occ


def build_world(spec: WorldSpec, robot: str = "r1") -> World:
    occ = add_boxes(spec.occupied, spec.resolution, spec.origin, spec.boxes) if spec.boxes else spec.occupied
    w = World(occ, spec.resolution, spec.origin, seed=spec.seed)
    w.add_robot(robot, Pose(*spec.start), spec=spec.robot, laser=spec.laser, odom_noise=spec.odom_noise)
    for row in spec.people:
        w.add_person(*row)        # (x, y) or (x, y, radius)
    for _ in range(spec.walkers):
        w.add_walker(w.random_free_pose(radius=0.25, min_robot_distance=1.5,
                                        area=tuple(spec.walker_area) if spec.walker_area else None),
                     speed=spec.walker_speed)
    return w


# -- many robots in one world ------------------------------------------------------------------


class FleetSim:
    """Every robot of one World on the bus: each gets its own odom, scan and truth under its own
    name and obeys its own cmd_vel. In lockstep a step publishes every robot's sensors stamped t,
    waits until *every* robot's daemon has answered with its command for t (each bounded by
    ``lockstep_wait_s``), then applies them all and steps the physics once: lockstep covers the
    fleet. In real time each robot uses its newest command, as in :class:`SimService`."""

    def __init__(self, bus: Bus, world: World, robots: list[str] | None = None, scan_period: float = 0.1,
                 lockstep: bool = True, speedup: float = 1.0, cmd_timeout: float = 0.5,
                 lockstep_wait_s: float = 5.0, substeps: int = 2, publish_truth: bool = True,
                 range_max: float = 8.0):
        self.bus, self.world = bus, world
        self.robots = list(robots if robots is not None else world.robots())
        self.scan_period, self.lockstep, self.speedup = scan_period, lockstep, speedup
        self.cmd_timeout, self.lockstep_wait_s = cmd_timeout, lockstep_wait_s
        self.substeps = max(1, substeps)
        self.publish_truth = publish_truth
        self.range_max = float(range_max)
        self.rec = {r: Recording() for r in self.robots}
        self.on_scan = None          # on_scan(robot, stamp) right after a scan is out (benchmarks time it)
        self._cmd = {r: (0.0, 0.0) for r in self.robots}
        self._cmd_stamp = {r: -math.inf for r in self.robots}
        self._started = False

    def _open(self) -> None:
        b = self.bus
        self._pubs = {r: (b.publisher(T.ODOM, robot=r), b.publisher(T.SCAN, robot=r), b.publisher(T.TRUTH, robot=r))
                      for r in self.robots}
        self._cmds = {r: b.subscribe(T.CMD_VEL, robot=r) for r in self.robots}
        b.declare_alive("sim")
        self._started = True

    def publish_sensors(self) -> float:
        w = self.world
        t = w.time
        objects = [(o[0], o[1], o[2]) for o in w.objects()]
        for r in self.robots:
            odom_pub, scan_pub, truth_pub = self._pubs[r]
            pose, v, om = w.odom(r)
            odom_pub.put(m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=om))
            angles = w.laser_angles(r)
            scan_pub.put(m.Scan(stamp=t, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                                range_max=self.range_max, ranges=w.scan(r).tolist()))
            if self.on_scan is not None:
                self.on_scan(r, t)
            if self.publish_truth:
                tp = w.true_pose(r)
                truth_pub.put(m.GroundTruth(stamp=t, x=tp.x, y=tp.y, theta=tp.theta, objects=objects,
                                            collisions=w.collisions(r), in_contact=w.in_contact(r),
                                            clearance=float(w.clearance(r))))
        return t

    def _take(self, r: str, c: m.CmdVel) -> None:
        if c.stamp >= self._cmd_stamp[r]:
            self._cmd[r] = (c.v, c.w)
            self._cmd_stamp[r] = c.stamp

    async def _await_commands(self, t: float) -> None:
        deadline = time.monotonic() + self.lockstep_wait_s
        for r in self.robots:
            sub = self._cmds[r]
            while True:
                for c in sub.drain():
                    self._take(r, c)
                if self._cmd_stamp[r] >= t - 1e-9:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    rec = self.rec[r]
                    rec.missed_commands += 1
                    if rec.missed_commands == 1:
                        log.warning("robot %s: no command for scan t=%.2f within %.1f s; holding still",
                                    r, t, self.lockstep_wait_s)
                    break
                try:
                    self._take(r, await sub.next(timeout=left))
                except TimeoutError:
                    continue

    async def step_once(self) -> None:
        if not self._started:
            self._open()
        t0 = time.monotonic()
        t = self.publish_sensors()
        if self.lockstep:
            await self._await_commands(t)
        else:
            for r in self.robots:
                for c in self._cmds[r].drain():
                    self._take(r, c)
        for r in self.robots:
            v, w = self._cmd[r]
            if t - self._cmd_stamp[r] > self.cmd_timeout:
                v, w = 0.0, 0.0          # each base's own command watchdog
            self.world.set_command(r, v, w)
        dt = self.scan_period / self.substeps
        for _ in range(self.substeps):
            self.world.step(dt)
        for r in self.robots:
            record_step(self.world, r, self.rec[r])
        if not self.lockstep:
            pause = self.scan_period / self.speedup - (time.monotonic() - t0)
            if pause > 0:
                await asyncio.sleep(pause)
