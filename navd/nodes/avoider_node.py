"""Avoider node: scan + pose + the navigator's target (+ the path) -> the local controller -> avoidance.

One message per scan. The local controller is a seam with two implementations, chosen by
``[controller] kind``: the paper's fuzzy avoider (navd.fuzzy; it only avoids, the navigator's pure
pursuit follows the path) or the trajectory-scoring controller (navd.dwa), which follows the path
and avoids in one: it gets the remaining path in the robot frame and all readings, and its (v, w)
is what the navigator drives while following.
"""
from __future__ import annotations

import asyncio
import math

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd import guard
from navd.dwa import TrajectoryController
from navd.fuzzy import Avoider
from navd.navigator import GIVE_WAY
from navd.nodes.common import AngleCache, LockstepBarrier
from navd.scanfilter import KnownWalls, recentre


def to_robot_frame(pose: tuple[float, float, float], x: float, y: float) -> tuple[float, float]:
    dx, dy = x - pose[0], y - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (c * dx + s * dy, -s * dx + c * dy)


class PathWindow:
    """The latest path of a goal, and the stretch of it ahead of the robot in the robot frame."""

    def __init__(self, points: np.ndarray, goal_id: str):
        self.goal_id = goal_id
        self.points = points
        seg = np.hypot(*np.diff(points, axis=0).T) if len(points) > 1 else np.zeros(0)
        self.tail = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])   # length from each point to the end
        self.index = 0
        self.message: m.Path | None = None

    @classmethod
    def from_message(cls, p: m.Path) -> "PathWindow | None":
        pts = np.asarray(p.points if p.points else p.waypoints, dtype=np.float64).reshape(-1, 2)
        if p.waypoints:
            pts = np.vstack([pts, np.asarray(p.waypoints[-1:], dtype=np.float64)])   # end on the goal itself
        if len(pts) == 0 or not np.isfinite(pts).all():
            return None
        w = cls(pts, p.goal_id)
        w.message = p
        return w

    def ahead(self, pose: tuple[float, float, float], reach: float) -> tuple[np.ndarray, float]:
        """(K, 2) path points from the robot's nearest one onward, `reach` m of them, in the robot
        frame; and the path length left from there (plus the robot's distance to it)."""
        pts = self.points
        lo = self.index
        hi = min(len(pts), lo + 400)          # the robot moves forward along the path; search ahead
        d = np.hypot(pts[lo:hi, 0] - pose[0], pts[lo:hi, 1] - pose[1])
        i = lo + int(np.argmin(d))
        if d.min() > 1.0:                     # far from where we were: search the whole path
            dd = np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1])
            i = int(np.argmin(dd))
        self.index = i
        end = int(np.searchsorted(-self.tail, -(self.tail[i] - reach), side="right"))
        seg = pts[i:max(end, i + 1) + 1]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = seg[:, 0] - pose[0], seg[:, 1] - pose[1]
        local = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)
        return local, float(self.tail[i] + math.hypot(pts[i, 0] - pose[0], pts[i, 1] - pose[1]))


class _Log:
    """Messages of one topic in arrival order not yet taken; ``base`` of them have been taken
    since the node started (lockstep pairs by count: the navigator says how many it had sent)."""

    def __init__(self) -> None:
        self.items: list = []
        self.base = 0


class AvoiderNode:
    name = "avoider"

    def __init__(self, bus: Bus, avoider: Avoider, known_walls: KnownWalls | None = None,
                 guard_cfg: guard.GuardConfig = guard.GuardConfig(), robot_radius: float = 0.275,
                 pose_topic: T.Topic = T.ODOM, laser_offset: float = 0.0,
                 controller: TrajectoryController | None = None, lockstep: bool = False,
                 lockstep_wait_s: float = 1.0, fleet=None):
        self.fleet = fleet          # navd.fleet.FleetView (the fleet hook below), or None: a robot alone
        self.pose_topic = pose_topic
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self.laser_offset = laser_offset
        self.guard_cfg = guard_cfg
        self.robot_radius = robot_radius
        self.bus = bus
        self.avoider = avoider
        self.known_walls = known_walls
        self.controller = controller
        self._path: PathWindow | None = None
        self._map_stamp = -math.inf          # newest map update taken (lockstep pairing)
        self._held_updates: list[m.MapUpdate] = []   # lockstep: updates of a scan not yet due
        self._future: list[m.MapUpdate] = []         # updates of a geometry not yet announced
        self._targets_log, self._paths_log = _Log(), _Log()   # lockstep: messages in arrival order
        self._target: m.Target | None = None
        if controller is not None:
            c = controller.cfg
            self._reach = c.v_max * c.horizon_s + c.lookahead + 2.0 * c.radius + 0.5

    def _follow_map(self, geometry, updates, given: list | None = None) -> None:
        """Keep the known-object filter in step with what the mapper reported (see scanfilter)."""
        kw = self.known_walls
        for g in geometry.drain():
            self._apply_geometry(g)
        ahead = []
        for u in self._future + (given or []) + (updates.drain() if updates is not None else []):
            if u.version > kw.version:
                ahead.append(u)       # its geometry has not arrived yet (zenoh keeps no order across keys)
                continue
            self._map_stamp = max(self._map_stamp, u.stamp)
            try:
                kw.update_objects(u.added, u.removed, u.version)
            except ValueError as exc:
                self.bus.report_error(self.name, "invalid", f"map_update: {exc}")
        if len(ahead) > 4096:         # a geometry that never comes (a forged version): bounded
            self.bus.report_error(self.name, "invalid", f"map_update: {len(ahead) - 4096} updates of an "
                                  f"unknown geometry dropped")
            ahead = ahead[-4096:]
        self._future = ahead

    def _apply_geometry(self, g: m.MapGeometry) -> None:
        kw = self.known_walls
        h, w = kw.walls.shape
        b, l, t, r = g.grow
        # only a growth that leads exactly to the announced grid, one a snapshot can hold (as
        # the mapper checks): a forged geometry must not make this node allocate terabytes
        if g.version == kw.version + 1 and (h + b + t, w + l + r) == (g.height, g.width) \
                and g.width * g.height <= m.MAX_LAYERS:
            kw.grow(*g.grow)
        elif g.version > kw.version:
            self.bus.report_error(self.name, "invalid", f"map_geometry v{g.version} {g.width}x{g.height} "
                                  f"(grow {g.grow}) does not follow v{kw.version} {w}x{h}")

    def _take_paths(self, paths) -> None:
        for p in paths.drain():
            self._take_path(p)

    def _take_path(self, p: m.Path | None) -> None:
        if p is not None and p.status == "ok" and (self._path is None or self._path.message is not p):
            w = PathWindow.from_message(p)
            if w is not None:
                self._path = w

    def _trajectory(self, scan: m.Scan, odom: m.Odom | None, target: m.Target | None, ranges: np.ndarray,
                    angs: np.ndarray, v_limit: float) -> m.Avoidance:
        """The trajectory controller's command along the current goal's path (inactive without one)."""
        path = self._path
        pose = (odom.x, odom.y, odom.theta) if odom is not None else None
        if pose is None or target is None or path is None or path.goal_id != target.goal_id:
            return m.Avoidance(stamp=scan.stamp, v=0.0, w=0.0, active=False, nearest=math.inf, v_limit=v_limit,
                               controller="dwa", ok=False)
        local, left = path.ahead(pose, self._reach)
        obstacles = None
        if self.known_walls is not None:
            # the map covers what the laser (looking ahead) does not: the sides and behind
            c = self.controller.cfg
            obstacles = self.known_walls.points_near(pose, c.radius + max(c.safety, c.slow_clearance) + 0.3,
                                                     math.radians(85.0))
        if self.fleet is not None:
            # The fleet hook (navd.fleet): give way in a narrow passage, and keep clear of the
            # other robots' discs (beside and behind too, where the laser does not look).
            wait, extra = self._fleet(pose, scan.stamp)
            if wait is not None:
                return m.Avoidance(stamp=scan.stamp, v=0.0, w=0.0, active=True, nearest=math.inf, v_limit=v_limit,
                                   controller="dwa", ok=True, reason=GIVE_WAY)
            if len(extra):
                obstacles = extra if obstacles is None or not len(obstacles) else np.vstack([obstacles, extra])
        r = self.controller(ranges, angs, local, odom.v, odom.w, goal_dist=left, obstacles=obstacles)
        return m.Avoidance(stamp=scan.stamp, v=max(0.0, float(r.v)), w=float(r.w), active=True,
                           nearest=float(r.nearest), v_limit=v_limit, controller="dwa", ok=bool(r.ok),
                           reason=r.reason)

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN)
        odoms = self.bus.subscribe(self.pose_topic)
        # Queued, not latest-only: in lockstep the count of targets received is what is waited for.
        targets = self.bus.subscribe(T.TARGET, latest_only=False)
        updates = self.bus.subscribe(T.MAP_UPDATE)
        geometry = self.bus.subscribe(T.MAP_GEOMETRY)
        paths = self.bus.subscribe(T.PATH)
        barrier = LockstepBarrier(self.bus, self.lockstep, self.lockstep_wait_s)
        pub = self.bus.publisher(T.AVOIDANCE)
        angles = AngleCache()
        self.bus.declare_alive(self.name)
        started.set()
        async for scan in scans:
            odom = None
            if self.lockstep:
                # the pose of this scan's instant, and the target, path and map updates the previous
                # scan's command left
                done = await barrier.before(scan.stamp)
                if done is not None:
                    # exactly the n-th target and path the navigator had sent / taken by then: later
                    # ones (a replan the planner sends meanwhile) belong to the next tick
                    got = await self._upto(targets, self._targets_log, done.targets)
                    self._target = got[-1] if got else self._target
                    if self.controller is not None:
                        for p in await self._upto(paths, self._paths_log, done.paths):
                            self._take_path(p)
                    if self.known_walls is not None:
                        await self._map_until(geometry, updates, done.stamp, done.version)
                odom = await odoms.latest_at(scan.stamp, self.lockstep_wait_s)
            else:
                odom = odoms.latest()
            with self.bus.boundary(T.SCAN.name, self.name):
                self._scan(scan, odom, targets, pub, angles, geometry, updates, paths)

    async def _upto(self, sub, log: "_Log", n: int) -> list:
        """Lockstep: the messages of `sub` numbered (since start) up to n not yet taken, waiting a
        bounded time for the n-th; later ones stay for the next scan."""
        log.items.extend(sub.drain())
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                while log.base + len(log.items) < n:
                    log.items.append(await sub.next())
        except TimeoutError:
            pass
        k = max(0, min(n - log.base, len(log.items)))
        out, log.items = log.items[:k], log.items[k:]
        log.base += k
        return out

    async def _map_until(self, geometry, updates, stamp: float, version: int) -> None:
        """Lockstep: take the map updates up to the one of scan `stamp` (bounded wait), and no
        later one: the mapper may already be sending the current scan's, which the navigator's
        tick for it has not seen either."""
        self._held_updates.extend(updates.drain())
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                while not any(u.stamp >= stamp for u in self._held_updates) and self._map_stamp < stamp:
                    self._held_updates.append(await updates.next())
        except TimeoutError:
            pass
        now = [u for u in self._held_updates if u.stamp <= stamp]
        self._held_updates = [u for u in self._held_updates if u.stamp > stamp]
        # the geometry those updates (and the previous tick) were on, before they are applied
        need = max([version] + [u.version for u in now])
        kw = self.known_walls
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                for g in geometry.drain():
                    self._apply_geometry(g)
                while kw.version < need:
                    self._apply_geometry(await geometry.next())
        except TimeoutError:
            pass
        self._follow_map(geometry, None, now)

    def _scan(self, scan: m.Scan, odom, targets, pub, angles: AngleCache, geometry, updates, paths) -> None:
        if self.lockstep:             # the barrier has taken exactly what the previous tick saw
            if self.known_walls is None:
                updates.drain(), geometry.drain()
        elif self.known_walls is not None:
            self._follow_map(geometry, updates)
        else:
            updates.drain(), geometry.drain()
        target = self._target if self.lockstep else targets.latest()
        pose = (odom.x, odom.y, odom.theta) if odom is not None else None
        ranges, angs = recentre(scan.ranges, angles(scan), self.laser_offset)   # about the robot's centre
        if self.controller is not None:
            # The trajectory controller only commands arcs along which the true body can brake to
            # a stop before any reading: it is its own guard. The straight-corridor guard (wider
            # than the body, blind to curvature) would stop it in every gap it threads.
            if not self.lockstep:
                self._take_paths(paths)
            pub.put(self._trajectory(scan, odom, target, ranges, angs, math.inf))
            return
        v_limit = guard.limit(ranges, angs, self.robot_radius, self.guard_cfg)   # every reading counts
        if pose is not None and target is not None:
            wp = to_robot_frame(pose, target.x, target.y)
        else:
            wp = (1.0, 0.0)        # no goal: straight ahead
        if self.known_walls is not None and pose is not None:
            expected = self.known_walls.expected(pose, ranges, angs)
            expected &= ~guard.in_way(ranges, angs, self.robot_radius, self.guard_cfg, self.avoider.cfg.v_max)
            ranges = np.where(expected, np.inf, ranges)
        r = self.avoider(ranges, angs, wp)
        pub.put(m.Avoidance(stamp=scan.stamp, v=float(r.v), w=float(r.w), active=bool(r.active),
                            nearest=float(r.nearest), v_limit=v_limit,
                            rules=[m.Rule(distance=f.distance, angle=f.angle, speed=f.speed, turn=f.turn,
                                          strength=float(f.strength)) for f in r.rules[:8]]))

    # -- fleet hook (navd.fleet) ----------------------------------------------------------------
    def _fleet(self, pose: tuple[float, float, float], stamp: float) -> tuple[str | None, np.ndarray]:
        """(the robot given way to, or None; the other robots' outline points in the robot frame)."""
        view = self.fleet
        adv = view.decide(pose, view.path, view.active, stamp)
        if adv.wait:
            return adv.waiting_for, np.zeros((0, 2))
        return None, view.obstacles(pose, self._reach + 1.0)
