"""Planner node: plan requests and map updates -> PathPlanner -> path; publishes the learned map."""
from __future__ import annotations

import asyncio
import logging
import time

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.planner import PathPlanner, PlanError, PlanOk

log = logging.getLogger("navd.planner")


def path_message(stamp: float, result: PlanOk | PlanError) -> m.Path:
    if isinstance(result, PlanOk):
        return m.Path(stamp=stamp, goal_id=result.goal_id, status="ok", reason=result.reason,
                      waypoints=[tuple(p) for p in result.waypoints.tolist()],
                      points=[tuple(p) for p in result.points.tolist()], cost=float(result.cost))
    return m.Path(stamp=stamp, goal_id=result.goal_id, status=result.kind, reason=result.reason,
                  nearest_free=result.nearest_free)


class PlannerNode:
    name = "planner"

    def __init__(self, bus: Bus, core: PathPlanner, map_rate_hz: float = 1.0, static_mask=None,
                 pose_topic: T.Topic = T.ODOM, grow: bool = True, grow_margin: float = 2.0,
                 max_cells: int = 4_000_000, clear_radius: float = 1.0):
        self.clear_radius = clear_radius
        self.pose_topic = pose_topic
        self.grow, self.grow_margin, self.max_cells = grow, grow_margin, max_cells

        self.bus = bus
        self.core = core
        self.map_period = 1.0 / map_rate_hz
        self._dirty = True
        self._stamp = 0.0
        self._static_mask = static_mask        # callable -> bool array of static objects, or None

    def snapshot(self) -> m.MapSnapshot:
        g = self.core.grid
        layers = self.core.cspace.layers().copy()
        if self._static_mask is not None:
            st = self._static_mask()
            if st is not None and st.shape == layers.shape:   # (the mapper may not have grown yet)
                layers[st & (layers == 3)] = 5
        return m.MapSnapshot(stamp=self._stamp, resolution=g.resolution, origin_x=g.origin[0], origin_y=g.origin[1],
                             width=g.width, height=g.height, layers=layers.astype(np.uint8).tobytes(),
                             objects=int(self.core.cspace.objects.sum()), version=self.core.version)

    def _maybe_grow(self, stamp: float, points: list[tuple[float, float]]) -> bool:
        """Grow the map to hold these points (plus the margin) and tell the mapper; True if it grew."""
        if not self.grow:
            return False
        pads = self.core.growth_for(points, self.grow_margin, self.max_cells)
        if pads is None:
            return False
        self.core.grow(*pads)
        self._dirty = True
        g = self.core.grid
        log.info("map grown by %s cells to %dx%d (version %d)", pads, g.width, g.height, self.core.version)
        self._geometry.put(m.MapGeometry(stamp=stamp, version=self.core.version, resolution=g.resolution,
                                         origin_x=g.origin[0], origin_y=g.origin[1], width=g.width,
                                         height=g.height, grow=pads))
        return True

    async def run(self, started: asyncio.Event) -> None:
        requests = self.bus.subscribe(T.PLAN_REQUEST)
        updates = self.bus.subscribe(T.MAP_UPDATE)
        odoms = self.bus.subscribe(self.pose_topic)
        path_pub = self.bus.publisher(T.PATH)
        self._geometry = self.bus.publisher(T.MAP_GEOMETRY)
        self.bus.queryable(T.MAP, lambda params: self.snapshot())
        self.bus.declare_alive(self.name)

        async def serve_requests():
            async for req in requests:
                self._stamp = max(self._stamp, req.stamp)
                t0 = time.perf_counter()
                self._maybe_grow(req.stamp, [(req.start_x, req.start_y), (req.goal_x, req.goal_y)])
                if req.reason == "clear":     # recovery: the mapper forgets the same cells
                    n = self.core.clear_objects_near((req.start_x, req.start_y), self.clear_radius)
                    self._dirty = self._dirty or n > 0
                res = self.core.plan(req.goal_id, (req.start_x, req.start_y), (req.goal_x, req.goal_y),
                                     reason=req.reason)
                log.info("plan %s for %s: %s in %.1f ms", req.reason, req.goal_id,
                         ("ok (narrow: reduced safety)" if res.narrow else "ok") if isinstance(res, PlanOk) else res.kind,
                         1e3 * (time.perf_counter() - t0))
                path_pub.put(path_message(req.stamp, res))

        async def serve_updates():
            async for upd in updates:
                self._stamp = max(self._stamp, upd.stamp)
                if upd.off_map_box is not None:
                    b = upd.off_map_box
                    self._maybe_grow(upd.stamp, [(b[0], b[1]), (b[2], b[3])])
                try:
                    change = self.core.apply_objects(np.asarray(upd.added, dtype=np.int64).reshape(-1, 2),
                                                     np.asarray(upd.removed, dtype=np.int64).reshape(-1, 2),
                                                     version=upd.version)
                except ValueError as exc:
                    self.bus.report_error(self.name, "invalid", f"map_update: {exc}")
                    continue
                if change is not None and (len(change.newly_blocked) or len(change.newly_freed)):
                    self._dirty = True
                odom = odoms.latest()
                if odom is None:
                    continue
                res = self.core.check((odom.x, odom.y))
                if res is not None:
                    log.info("replan (%s) for %s: %s", getattr(res, "reason", ""), res.goal_id,
                             "ok" if isinstance(res, PlanOk) else res.kind)
                    path_pub.put(path_message(upd.stamp, res))

        async def publish_map():
            pub = self.bus.publisher(T.MAP)
            while True:
                if self._dirty:
                    self._dirty = False
                    pub.put(self.snapshot())
                await asyncio.sleep(self.map_period)

        started.set()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(serve_requests())
            tg.create_task(serve_updates())
            tg.create_task(publish_map())
