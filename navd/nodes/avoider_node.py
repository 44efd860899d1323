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
import time

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.fleet import FleetView
from navd.laser import coverage_problem, laser_pose
from navd.local import LocalAnswer, LocalControl, PathWindow
from navd.navigator import GIVE_WAY
from navd.scanfilter import BlindWatch
from navd.nodes.common import AngleCache, LockstepBarrier, subscribe_pose


def path_window(p: m.Path) -> PathWindow | None:
    w = PathWindow.from_points(p.points, p.waypoints, p.goal_id)
    if w is not None:
        w.source = p
    return w


LATE_SCAN_S = 0.5   # s: a scan at most this much older than the newest one driven on is late (dropped);
                    # further back it is a restarted source (navd.clock re-bases it), driven on


class _Log:
    """Messages of one topic in arrival order not yet taken; ``base`` of them have been taken
    since the node started (lockstep pairs by count: the navigator says how many it had sent)."""

    def __init__(self) -> None:
        self.items: list = []
        self.base = 0


class AvoiderNode:
    name = "avoider"

    def __init__(self, bus: Bus, local: LocalControl, pose_topic: T.Topic[m.Odom] = T.ODOM, *,
                 lockstep: bool = False, lockstep_wait_s: float = 1.0, sink=None, on_late=None,
                 fleet: FleetView | None = None, min_fov: float = math.radians(90.0)):
        # sink(avoidance, odom, problem): awaited with each scan's answer before it is published
        # (the navigator node, in process: the command then leaves without another bus hop);
        # problem: why the scan cannot be driven on (navd.laser.coverage_problem), or None;
        # on_late(stamp, driven): told of each scan dropped as late (the navigator's silence reason)
        self.sink = sink
        self.on_late = on_late
        self.min_fov = min_fov
        self._blind = BlindWatch()          # no returns where the given map has walls: a blind laser
        self._blind_verdict: str | None = None
        self.fleet = fleet          # navd.fleet.FleetView (the fleet hook below), or None: a robot alone
        self.pose_topic = pose_topic
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self.bus = bus
        self.local = local
        self.known_walls = local.known_walls
        self.controller = local.controller
        self._path: PathWindow | None = None
        self._map_stamp = -math.inf          # newest map update taken (lockstep pairing)
        self._held_updates: list[m.MapUpdate] = []   # lockstep: updates of a scan not yet due
        self._future: list[m.MapUpdate] = []         # updates of a geometry not yet announced
        self._targets_log, self._paths_log = _Log(), _Log()   # lockstep: messages in arrival order
        self._target: m.Target | None = None
        self._driven: float | None = None    # the stamp of the newest scan driven on
        self._driven_ranges: list[float] | None = None   # and its readings
        # what is late is judged from here: the newest stamp driven on, but in real time no further
        # ahead than the wall clock has gone since the one before (a scan stamped 0.45 s ahead must
        # not make the laser's next four late)
        self._late_ref: tuple[float, float] | None = None   # (stamp, wall)
        self.late_scans = 0

    def _follow_map(self, geometry, updates, given: list | None = None) -> None:
        """Keep the known-object filter in step with what the mapper reported (see scanfilter)."""
        kw = self.known_walls
        assert kw is not None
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
        assert kw is not None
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
        if p is not None and p.status == "ok" and (self._path is None or self._path.source is not p):
            w = path_window(p)
            if w is not None:
                self._path = w

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN, first=True)       # the control path: woken before the mapper
        odoms = subscribe_pose(self.bus, self.pose_topic, first=True)
        # Queued, not latest-only: in lockstep the count of targets received is what is waited for.
        # The target and the path are the daemon's own (the navigator's, the planner's, this process):
        # local, so no other session's put of them can steer the controller, ACL or not.
        targets = self.bus.subscribe(T.TARGET, latest_only=False, local=True)
        updates = self.bus.subscribe(T.MAP_UPDATE, local=True)          # the mapper's, in this process
        geometry = self.bus.subscribe(T.MAP_GEOMETRY, local=True)      # the planner's
        paths = self.bus.subscribe(T.PATH, local=True)
        barrier = LockstepBarrier(self.bus, self.lockstep, self.lockstep_wait_s)
        pub = self.bus.publisher(T.AVOIDANCE)
        angles = AngleCache()
        self.bus.declare_alive(self.name)
        started.set()
        async for scan in scans:
            if self._late(scan):
                continue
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
            a = None
            # the blind watch's verdict is of the scans before this one: it runs after the command is out
            cover = coverage_problem(scan.angle_min, scan.angle_increment, len(scan.ranges), self.min_fov)
            problem = cover or self._blind_verdict
            if problem is not None:
                # blind where the robot goes: no controller answers it, the robot stops (a laser fault)
                self.bus.report_error(T.SCAN.name, "invalid", f"scan not driven on: {problem}")
                with self.bus.boundary(T.SCAN.name, self.name):
                    self._keep_up(geometry, updates, paths)
                a = m.Avoidance(stamp=scan.stamp, v=0.0, w=0.0, active=True, nearest=0.0, ok=False,
                                controller=m.ControllerKind.DWA if self.controller is not None
                                else m.ControllerKind.FUZZY, reason=m.AvoidReason.BAD_SCAN)
            else:
                with self.bus.boundary(T.SCAN.name, self.name):
                    a = self._scan(scan, odom, targets, angles, geometry, updates, paths)
            if a is None:
                continue
            self._drove(scan, time.monotonic())
            if self.sink is not None:
                await self.sink(a, odom, problem)
            pub.put(a)                # for monitors and recordings, after the command is out
            kw = self.known_walls
            if cover is None and kw is not None and odom is not None:
                self._blind_verdict = self._blind.update(
                    kw.walls, kw.resolution, kw.origin,
                    laser_pose((odom.x, odom.y, odom.theta), self.local.geometry.laser_offset),
                    np.asarray(scan.ranges, dtype=np.float64), angles(scan), scan.range_max)

    def _drove(self, scan: m.Scan, wall: float) -> None:
        self._driven, self._driven_ranges = scan.stamp, scan.ranges
        ref = self._late_ref
        if self.lockstep or ref is None or scan.stamp < ref[0]:
            self._late_ref = (scan.stamp, wall)
        else:
            # no further ahead than the wall clock went (a reference a little behind the stream only
            # lets through a scan within that jitter of the newest: a repeat is still caught below)
            self._late_ref = (min(scan.stamp, ref[0] + max(0.0, wall - ref[1])), wall)

    def _late(self, scan: m.Scan) -> bool:
        """A scan not newer than the one driven on (a late or repeated delivery: a second route, a
        replay) would steer by what the laser saw before: dropped, counted and said on errors. A
        scan with the same stamp but other readings is new, its clock standing still: driven on
        (the navigator's frozen-clock watch stops the robot if the clock stays stuck). In real time
        a stamp that ran ahead of the wall clock counts only as far as the wall clock went."""
        last, stamp = self._driven, scan.stamp
        if last is None or self._late_ref is None:
            return False
        if stamp == last:
            if scan.ranges != self._driven_ranges:
                return False
        elif not (last - LATE_SCAN_S <= stamp < self._late_ref[0]):
            # further back than LATE_SCAN_S below the newest is a restarted source, as before;
            # above the reference, the stream caught up with a stamp that ran ahead
            return False
        self.late_scans += 1
        self.bus.report_error(T.SCAN.name, "late", f"scan t={stamp:.3f} is not newer than the scan t={last:.3f} "
                              f"already driven on: dropped (a late or repeated delivery)")
        if self.on_late is not None:
            self.on_late(stamp, last)
        return True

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
        assert kw is not None
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                for g in geometry.drain():
                    self._apply_geometry(g)
                while kw.version < need:
                    self._apply_geometry(await geometry.next())
        except TimeoutError:
            pass
        self._follow_map(geometry, None, now)

    def _keep_up(self, geometry, updates, paths) -> None:
        """Take the map updates and paths that came since the last scan (each scan, answered or not)."""
        if self.lockstep:             # the barrier has taken exactly what the previous tick saw
            if self.known_walls is None:
                updates.drain(), geometry.drain()
        elif self.known_walls is not None:
            self._follow_map(geometry, updates)
        else:
            updates.drain(), geometry.drain()
        if self.controller is not None and not self.lockstep:
            self._take_paths(paths)

    def _scan(self, scan: m.Scan, odom, targets, angles: AngleCache, geometry, updates, paths) -> m.Avoidance:
        self._keep_up(geometry, updates, paths)
        t = self._target if self.lockstep else targets.latest()
        pose = (odom.x, odom.y, odom.theta) if odom is not None else None
        target = None if t is None else (t.goal_id, t.x, t.y)
        extra = None
        if self.fleet is not None and self.controller is not None and pose is not None and t is not None \
                and self._path is not None and self._path.goal_id == t.goal_id:
            # The fleet hook (navd.fleet): give way in a narrow passage, and keep clear of the
            # other robots' discs (beside and behind too, where the laser does not look).
            wait, extra = self._fleet(pose, scan.stamp)
            if wait is not None:
                return m.Avoidance(stamp=scan.stamp, v=0.0, w=0.0, active=True, nearest=math.inf,
                                   controller=m.ControllerKind.DWA, ok=True, reason=m.AvoidReason(GIVE_WAY))
        r = self.local.step(scan.ranges, angles(scan), pose, odom.v if odom is not None else 0.0,
                            odom.w if odom is not None else 0.0, target, self._path, extra_obstacles=extra)
        return to_message(scan.stamp, r)

    # -- fleet hook (navd.fleet) ----------------------------------------------------------------
    def _fleet(self, pose: tuple[float, float, float], stamp: float) -> tuple[str | None, np.ndarray]:
        """(the robot given way to, or None; the other robots' outline points in the robot frame)."""
        view = self.fleet
        assert view is not None
        adv = view.decide(pose, view.path, view.active, stamp)
        if adv.wait:
            return adv.waiting_for, np.zeros((0, 2))
        return None, view.obstacles(pose, self.local.reach + 1.0)


def to_message(stamp: float, r: LocalAnswer) -> m.Avoidance:
    return m.Avoidance(stamp=stamp, v=r.v, w=r.w, active=r.active, nearest=r.nearest, v_limit=r.v_limit,
                       controller=m.ControllerKind(r.controller), ok=r.ok, reason=m.AvoidReason(r.reason),
                       rules=[m.Rule(distance=f.distance, angle=f.angle, speed=f.speed, turn=f.turn,
                                     strength=float(f.strength)) for f in r.rules[:8]])
