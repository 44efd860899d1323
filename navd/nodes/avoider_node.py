"""Avoider node: scan + odometry + the navigator's target -> fuzzy avoider -> avoidance (one per scan)."""
from __future__ import annotations

import asyncio
import math

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd import guard
from navd.fuzzy import Avoider
from navd.nodes.common import AngleCache
from navd.scanfilter import KnownWalls, recentre


def to_robot_frame(pose: tuple[float, float, float], x: float, y: float) -> tuple[float, float]:
    dx, dy = x - pose[0], y - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (c * dx + s * dy, -s * dx + c * dy)


class AvoiderNode:
    name = "avoider"

    def __init__(self, bus: Bus, avoider: Avoider, known_walls: KnownWalls | None = None,
                 guard_cfg: guard.GuardConfig = guard.GuardConfig(), robot_radius: float = 0.275,
                 pose_topic: T.Topic = T.ODOM, laser_offset: float = 0.0):
        self.pose_topic = pose_topic
        self.laser_offset = laser_offset
        self.guard_cfg = guard_cfg
        self.robot_radius = robot_radius
        self.bus = bus
        self.avoider = avoider
        self.known_walls = known_walls

    def _follow_map(self, geometry, updates) -> None:
        """Keep the known-object filter in step with what the mapper reported (see scanfilter)."""
        kw = self.known_walls
        for g in geometry.drain():
            if g.version == kw.version + 1:
                kw.grow(*g.grow)
        for u in updates.drain():
            try:
                kw.update_objects(u.added, u.removed, u.version)
            except ValueError as exc:
                self.bus.report_error(self.name, "invalid", f"map_update: {exc}")

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN)
        odoms = self.bus.subscribe(self.pose_topic)
        targets = self.bus.subscribe(T.TARGET, latest_only=True)
        updates = self.bus.subscribe(T.MAP_UPDATE)
        geometry = self.bus.subscribe(T.MAP_GEOMETRY)
        pub = self.bus.publisher(T.AVOIDANCE)
        angles = AngleCache()
        self.bus.declare_alive(self.name)
        started.set()
        async for scan in scans:
            if self.known_walls is not None:
                self._follow_map(geometry, updates)
            odom = odoms.latest()
            target = targets.latest()
            pose = (odom.x, odom.y, odom.theta) if odom is not None else None
            if pose is not None and target is not None:
                wp = to_robot_frame(pose, target.x, target.y)
            else:
                wp = (1.0, 0.0)        # no goal: straight ahead
            ranges, angs = recentre(scan.ranges, angles(scan), self.laser_offset)   # about the robot's centre
            v_limit = guard.limit(ranges, angs, self.robot_radius, self.guard_cfg)   # every reading counts
            if self.known_walls is not None and pose is not None:
                expected = self.known_walls.expected(pose, ranges, angs)
                expected &= ~guard.in_way(ranges, angs, self.robot_radius, self.guard_cfg, self.avoider.cfg.v_max)
                ranges = np.where(expected, np.inf, ranges)
            r = self.avoider(ranges, angs, wp)
            pub.put(m.Avoidance(stamp=scan.stamp, v=float(r.v), w=float(r.w), active=bool(r.active),
                                nearest=float(r.nearest), v_limit=v_limit,
                                rules=[m.Rule(distance=f.distance, angle=f.angle, speed=f.speed, turn=f.turn,
                                              strength=float(f.strength)) for f in r.rules[:8]]))
