"""Mapper node: scan + pose -> ObjectMapper -> map_update (object cells added / removed).

Cells are sent as indices of the grid of geometry `version`; when the planner grows the map it
announces the new geometry and the mapper grows the same way, so indices stay in step.
"""
from __future__ import annotations

import asyncio
import math
import logging
import time

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.clock import SourceClock
from navd.mapper import ObjectMapper
from navd.robot import PIONEER, RobotGeometry
from navd.nodes.common import AngleCache, LockstepBarrier, subscribe_pose
from navd.laser import coverage_problem, hits_outside, laser_pose
from navd.fleet import FleetView

log = logging.getLogger("navd.mapper")


STATIC_PERIOD_S = 1.0     # scan time between reports of objects that became static
QUIET_UPDATE_S = 0.5      # scan time after which a quiet map still sends an (empty) update: the
                          # planner's time goes on (a hold for a walker is judged again, navd.planner)


class MapperNode:
    name = "mapper"

    def __init__(self, bus: Bus, mapper: ObjectMapper, pose_topic: T.Topic[m.Odom] = T.ODOM,
                 geometry: RobotGeometry = PIONEER, *,
                 clear_radius: float = 1.0, lockstep: bool = False, lockstep_wait_s: float = 1.0,
                 fleet: FleetView | None = None):
        self.clear_radius = clear_radius
        self.fleet = fleet          # navd.fleet.FleetView, or None: a robot alone
        self._before_parked: dict[tuple[float, float, float], np.ndarray] = {}   # spot -> objects there on parking
        self.pose_topic = pose_topic
        # In lockstep every scan gets a map update, empty or not, so the planner can acknowledge
        # each scan and the navigator knows when the map the scan caused is in.
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self._last_put = -math.inf     # scan time of the last update sent
        self.laser_offset = geometry.laser_offset     # hits are cast from the laser, not the centre
        self.bus = bus
        self.mapper = mapper
        self.version = 0
        self.off_map_events = 0
        self.scan_period: float | None = None    # smoothed seconds between scans (for ageing on restore)
        self._last_stamp: float | None = None
        self._clock = SourceClock("scan")
        self._clock_logged: set[str] = set()
        self._static_said = np.zeros(mapper.shape, dtype=np.bool_)   # static objects the planner was told of
        self._static_due = -np.inf

    def _regrid(self, g: m.MapGeometry) -> None:
        if g.version <= self.version:
            return
        # only a growth that leads exactly to the announced grid (and one a snapshot can hold):
        # a forged geometry must not make the mapper allocate terabytes
        h, w = self.mapper.shape
        b, l, t, r = g.grow
        if (h + b + t, w + l + r) != (g.height, g.width) or g.width * g.height > m.MAX_LAYERS \
                or g.version != self.version + 1:
            raise ValueError(f"map_geometry v{g.version} {g.width}x{g.height} (grow {g.grow}) does not follow "
                             f"the mapper's v{self.version} {w}x{h}")
        self.mapper.grow(*g.grow)
        self._static_said = np.pad(self._static_said, ((b, t), (l, r)))
        self.version = g.version
        log.info("map grown to %dx%d cells (version %d)", g.width, g.height, g.version)

    def _track_period(self, stamp: float) -> None:
        last, self._last_stamp = self._last_stamp, stamp
        if last is None:
            return
        dt = stamp - last
        if 0.0 < dt < 10.0:                  # a restarted source or a gap says nothing of the rate
            self.scan_period = dt if self.scan_period is None else 0.95 * self.scan_period + 0.05 * dt

    def _time(self, stamp: float) -> float:
        """The scan's stamp on the daemon's timeline, so a restarted sensor does not stop ageing and
        one stamp far ahead does not age every object away."""
        r = self._clock.map(stamp, time.monotonic())
        if r.event in ("restart", "jump"):
            self.bus.clock_rebases[f"{self.name}/{T.SCAN.name}"] += 1
            if r.event not in self._clock_logged:
                self._clock_logged.add(r.event)
                log.warning("scan clock %s at stamp %.3f: re-based", "went back" if r.event == "restart"
                            else "jumped ahead", stamp)
        return r.time

    async def run(self, started: asyncio.Event) -> None:
        scans = self.bus.subscribe(T.SCAN)
        odoms = subscribe_pose(self.bus, self.pose_topic)
        geometry = self.bus.subscribe(T.MAP_GEOMETRY, local=True)      # the planner's, in this process
        requests = self.bus.subscribe(T.PLAN_REQUEST, local=True)      # the navigator's
        self._pub = self.bus.publisher(T.MAP_UPDATE)
        self._angles = AngleCache()
        barrier = LockstepBarrier(self.bus, self.lockstep, self.lockstep_wait_s)
        self.bus.declare_alive(self.name)
        started.set()

        def regrid_one(g: m.MapGeometry) -> None:
            with self.bus.boundary(T.MAP_GEOMETRY.name, self.name):
                self._regrid(g)

        async def regrid():
            # its own loop in real time, not drained between scans: with no valid scan coming a
            # reliable inbox would otherwise only grow (in lockstep every scan drains it)
            async for g in geometry:
                regrid_one(g)

        async def serve_scans():
            async for scan in scans:
                if self.lockstep:
                    done = await barrier.before(scan.stamp)
                    for g in geometry.drain():
                        regrid_one(g)
                    if done is not None and done.version > self.version:
                        await self._catch_up(geometry, done.version)
                    odom = await odoms.latest_at(scan.stamp, self.lockstep_wait_s)
                else:
                    for g in geometry.drain():     # a growth announced just before this scan comes first
                        regrid_one(g)
                    odom = odoms.latest()
                self._track_period(scan.stamp)
                for req in requests.drain():
                    if req.reason == m.PlanReason.CLEAR:   # the navigator's recovery: forget what is near the robot
                        with self.bus.boundary(T.PLAN_REQUEST.name, self.name):
                            self._clear(req, scan.stamp)
                with self.bus.boundary(T.SCAN.name, self.name):
                    self._scan(scan, odom)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(serve_scans())
            if not self.lockstep:
                tg.create_task(regrid())

    async def _catch_up(self, geometry, version: int) -> None:
        """Apply the planner's growth up to `version` before this scan (lockstep; bounded wait)."""
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                while self.version < version:
                    self._regrid(await geometry.next())
        except TimeoutError:
            log.warning("map geometry %d did not arrive; the scan uses version %d", version, self.version)

    def _clear(self, req: m.PlanRequest, stamp: float) -> None:
        upd = self.mapper.clear_near(req.start_x, req.start_y, self.clear_radius)
        log.info("recovery: %d object cells near (%.2f, %.2f) forgotten", len(upd.removed), req.start_x, req.start_y)
        removed = upd.removed.tolist()
        for i in range(0, len(removed), m.MAX_POINTS):
            self._pub.put(m.MapUpdate(stamp=self._time(stamp), version=self.version, added=[],
                                      removed=[tuple(c) for c in removed[i:i + m.MAX_POINTS]]))

    def _newly_static(self, now: float) -> np.ndarray:
        """Object cells that became static since the last report, once per STATIC_PERIOD_S of scan
        time (a whole-grid comparison; the planner only draws them)."""
        if now < self._static_due:
            return np.zeros((0, 2), np.int64)
        self._static_due = now + STATIC_PERIOD_S
        if self._static_said.shape != self.mapper.shape:   # restored onto a grown grid (navd.nodes.persist_node)
            self._static_said = np.zeros(self.mapper.shape, dtype=np.bool_)
        # said becomes the static mask: gone ones (cleared, removed) may be said again later
        return self.mapper.newly_static(self._static_said)

    def _scan(self, scan: m.Scan, odom: m.Odom | None) -> None:
        now = self._time(scan.stamp)
        # readings without distinct bearings (all at one angle) say nothing of where things are
        # (the avoider reports the scan and stops the robot)
        if odom is None or coverage_problem(scan.angle_min, scan.angle_increment, len(scan.ranges), 0.0):
            if self.lockstep:        # one update per scan, even an empty one (the planner counts them)
                self._pub.put(m.MapUpdate(stamp=now, version=self.version))
            return
        angles = self._angles
        pose = laser_pose((odom.x, odom.y, odom.theta), self.laser_offset)
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        angs = angles(scan)
        rmax = self.mapper.range_max(scan.range_max)       # [mapper] max_range caps what the scan says
        if self.fleet is not None:
            ranges, angs = self._fleet_filter(pose, ranges, angs, rmax, now)
        upd = self.mapper.update(pose, ranges, angs, rmax, now)
        box = None
        if upd.off_map_hits:
            mp = self.mapper
            # hits just beyond a wall at the map's edge are the wall's: they neither warn nor grow the map
            box = hits_outside(pose, ranges, angs, rmax, mp.origin, mp.resolution, mp.shape,
                               walls=mp.walls)
        if box is not None:
            if self.off_map_events == 0:
                log.warning("laser hits beyond the map edge (robot near or outside the map)")
            self.off_map_events += 1
            # the schema bounds the world; the planner can grow at most that far anyway
            wb = m.WORLD_BOUND
            x0, y0, x1, y1 = (min(wb, max(-wb, v)) for v in box)
            box = (x0, y0, x1, y1)
        static = self._newly_static(now)
        if len(upd.added) or len(upd.removed) or len(static) or box is not None or self.lockstep \
                or not now - self._last_put < QUIET_UPDATE_S:
            self._last_put = now
            # in pieces the schema accepts (ageing may free a great many cells at once)
            n = m.MAX_POINTS
            added, removed, static = upd.added.tolist(), upd.removed.tolist(), static.tolist()
            for i in range(0, max(len(added), len(removed), len(static), 1), n):
                self._pub.put(m.MapUpdate(stamp=now, version=self.version,
                                          added=[tuple(c) for c in added[i:i + n]],
                                          removed=[tuple(c) for c in removed[i:i + n]],
                                          static=[tuple(c) for c in static[i:i + n]],
                                          off_map_hits=int(upd.off_map_hits) if i == 0 else 0,
                                          off_map_box=box if i == 0 else None))

    # -- fleet (navd.fleet) ---------------------------------------------------------------------
    def _fleet_filter(self, pose, ranges: np.ndarray, angs: np.ndarray, range_max: float, now: float):
        """Leave out the readings on moving robots of the fleet (they are not the map's), and
        forget the objects where a standing robot stood once it has left."""
        from navd.fleet import hit_mask
        view = self.fleet
        assert view is not None
        before = self._before_parked
        for spot in view.parked_spots():
            # what is mapped where a peer parks is not its body: kept when it leaves (two forged
            # statuses, parked on a box then gone, had erased the box, static cells and all)
            if len(before) >= 256:
                del before[next(iter(before))]
            before[spot] = self.mapper.objects_near(*spot)
        for spot in view.left_spots():
            x, y, r = spot
            upd = self.mapper.clear_near(x, y, r, keep=before.pop(spot, None))
            removed = upd.removed.tolist()
            for i in range(0, len(removed), m.MAX_POINTS):
                self._pub.put(m.MapUpdate(stamp=now, version=self.version, added=[],
                                          removed=[tuple(c) for c in removed[i:i + m.MAX_POINTS]]))
        mask = hit_mask(pose, ranges, angs, range_max, view.mask_discs())
        if mask.any():
            keep = ~mask
            return ranges[keep], angs[keep]
        return ranges, angs
