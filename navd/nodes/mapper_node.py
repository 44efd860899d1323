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
from navd.nodes.common import AngleCache, LockstepBarrier
from navd.scanfilter import hits_outside, laser_pose

log = logging.getLogger("navd.mapper")


class MapperNode:
    name = "mapper"

    def __init__(self, bus: Bus, mapper: ObjectMapper, pose_topic: T.Topic = T.ODOM, laser_offset: float = 0.0,
                 lockstep: bool = False, lockstep_wait_s: float = 1.0):
        self.pose_topic = pose_topic
        # In lockstep every scan gets a map update, empty or not, so the planner can acknowledge
        # each scan and the navigator knows when the map the scan caused is in.
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self.laser_offset = laser_offset
        self.bus = bus
        self.mapper = mapper
        self.version = 0
        self.off_map_events = 0

    def _regrid(self, g: m.MapGeometry) -> None:
        if g.version <= self.version:
            return
        self.mapper.grow(*g.grow)
        self.version = g.version
        log.info("map grown to %dx%d cells (version %d)", g.width, g.height, g.version)

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN)
        odoms = self.bus.subscribe(self.pose_topic)
        geometry = self.bus.subscribe(T.MAP_GEOMETRY)
        pub = self.bus.publisher(T.MAP_UPDATE)
        angles = AngleCache()
        barrier = LockstepBarrier(self.bus, self.lockstep, self.lockstep_wait_s)
        self.bus.declare_alive(self.name)
        started.set()
        async for scan in scans:
            if self.lockstep:
                done = await barrier.before(scan.stamp)
                for g in geometry.drain():
                    self._regrid(g)
                if done is not None and done.version > self.version:
                    await self._catch_up(geometry, done.version)
                odom = await odoms.latest_at(scan.stamp, self.lockstep_wait_s)
            else:
                for g in geometry.drain():
                    self._regrid(g)
                odom = odoms.latest()
            if odom is None:
                if self.lockstep:
                    pub.put(m.MapUpdate(stamp=scan.stamp, version=self.version))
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
            if len(upd.added) or len(upd.removed) or box is not None or self.lockstep:
                pub.put(m.MapUpdate(stamp=scan.stamp, version=self.version,
                                    added=[tuple(c) for c in upd.added.tolist()],
                                    removed=[tuple(c) for c in upd.removed.tolist()],
                                    off_map_hits=int(upd.off_map_hits), off_map_box=box))

    async def _catch_up(self, geometry, version: int) -> None:
        """Apply the planner's growth up to `version` before this scan (lockstep; bounded wait)."""
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                while self.version < version:
                    self._regrid(await geometry.next())
        except TimeoutError:
            log.warning("map geometry %d did not arrive; the scan uses version %d", version, self.version)
