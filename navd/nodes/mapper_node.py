"""Mapper node: scan + pose -> ObjectMapper -> map_update (object cells added / removed).

Cells are sent as indices of the grid of geometry `version`; when the planner grows the map it
announces the new geometry and the mapper grows the same way, so indices stay in step.
"""
from __future__ import annotations

import asyncio
import logging

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.mapper import ObjectMapper
from navd.nodes.common import AngleCache
from navd.scanfilter import hits_outside, laser_pose

log = logging.getLogger("navd.mapper")


class MapperNode:
    name = "mapper"

    def __init__(self, bus: Bus, mapper: ObjectMapper, pose_topic: T.Topic = T.ODOM, laser_offset: float = 0.0,
                 clear_radius: float = 1.0):
        self.clear_radius = clear_radius
        self.pose_topic = pose_topic
        self.laser_offset = laser_offset
        self.bus = bus
        self.mapper = mapper
        self.version = 0
        self.off_map_events = 0
        self.scan_period: float | None = None    # smoothed seconds between scans (for ageing on restore)
        self._last_stamp: float | None = None

    def _regrid(self, g: m.MapGeometry) -> None:
        if g.version <= self.version:
            return
        self.mapper.grow(*g.grow)
        self.version = g.version
        log.info("map grown to %dx%d cells (version %d)", g.width, g.height, g.version)

    def _track_period(self, stamp: float) -> None:
        last, self._last_stamp = self._last_stamp, stamp
        if last is None:
            return
        dt = stamp - last
        if 0.0 < dt < 10.0:                  # a restarted source or a gap says nothing of the rate
            self.scan_period = dt if self.scan_period is None else 0.95 * self.scan_period + 0.05 * dt

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN)
        odoms = self.bus.subscribe(self.pose_topic)
        geometry = self.bus.subscribe(T.MAP_GEOMETRY)
        requests = self.bus.subscribe(T.PLAN_REQUEST)
        pub = self.bus.publisher(T.MAP_UPDATE)
        angles = AngleCache()
        self.bus.declare_alive(self.name)
        started.set()
        async for scan in scans:
            for g in geometry.drain():
                self._regrid(g)
            self._track_period(scan.stamp)
            for req in requests.drain():
                if req.reason == "clear":   # the navigator's recovery: forget what is near the robot
                    upd = self.mapper.clear_near(req.start_x, req.start_y, self.clear_radius)
                    log.info("recovery: %d object cells near (%.2f, %.2f) forgotten", len(upd.removed),
                             req.start_x, req.start_y)
                    if len(upd.removed):
                        pub.put(m.MapUpdate(stamp=scan.stamp, version=self.version, added=[],
                                            removed=[tuple(c) for c in upd.removed.tolist()]))
            odom = odoms.latest()
            if odom is None:
                continue
            pose = laser_pose((odom.x, odom.y, odom.theta), self.laser_offset)
            ranges = np.asarray(scan.ranges, dtype=np.float64)
            upd = self.mapper.update(pose, ranges, angles(scan), scan.range_max, scan.stamp)
            box = None
            if upd.off_map_hits:
                if self.off_map_events == 0:
                    log.warning("laser hits beyond the map edge (robot near or outside the map)")
                self.off_map_events += 1
                mp = self.mapper
                box = hits_outside(pose, ranges, angles(scan), scan.range_max, mp.origin, mp.resolution, mp.shape)
            if len(upd.added) or len(upd.removed) or box is not None:
                pub.put(m.MapUpdate(stamp=scan.stamp, version=self.version,
                                    added=[tuple(c) for c in upd.added.tolist()],
                                    removed=[tuple(c) for c in upd.removed.tolist()],
                                    off_map_hits=int(upd.off_map_hits), off_map_box=box))
