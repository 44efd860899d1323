"""Planner node: plan requests and map updates -> PathPlanner (in a worker thread) -> path; publishes the learned map.

A plan with relaxation takes tens of milliseconds on a 500^2 grid; run on the event loop it would
hold up the scan -> cmd_vel cycle of every other node. So the core lives in one worker thread and
the loop only queues work and publishes results (the kernels release the GIL):

- the core is not thread-safe, so *everything* that reads or changes it (plans, map updates, map
  growth, map snapshots for the queryable and the map topic) runs in that one thread, in turn;
- map updates are applied in arrival order, between plans; a plan request waits for the updates
  queued before it, so it plans on the newest map;
- the newest plan request wins: a request still queued when a newer one arrives is dropped unrun,
  and a finished plan whose request is no longer the newest is not published (a newer plan is on
  its way). A map-triggered replan (``core.check``) yields to a request stamped after its update.

After every input it has handled the node publishes PlannerProgress. In lockstep
(``[planner] lockstep``) a request also waits for the map update of its own scan (the mapper sends
one per scan then), so the planner sees its inputs in stamp order, and the navigator holds a scan's
command until the progress covers that scan: plan arrival is decided by the lockstep, not by
thread timing.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import BOUNDARY_ERRORS, Bus
from navd.nodes.common import subscribe_pose
from navd.planner import PathPlanner, PlanFailure, PlanOk

log = logging.getLogger("navd.planner")


def _cut(text: str, limit: int) -> str:
    """`text` within `limit` characters, marked where it was cut."""
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _in_world(p: tuple[float, float]) -> bool:
    return all(math.isfinite(v) and abs(v) <= m.WORLD_BOUND for v in p)


def path_message(stamp: float, result: PlanOk | PlanFailure) -> m.Path:
    """The result as a Path its own schema accepts, whatever the map made of its numbers (a Path
    that does not decode never reaches the navigator, which then waits in plan_path): texts cut to
    their bounds, points clipped to the world, a nearest free point beyond it left out."""
    goal_id = _cut(result.goal_id, m.MAX_ID)
    reason = _cut(result.reason, m.MAX_REASON)
    goal = result.goal_xy if result.goal_xy is not None and _in_world(result.goal_xy) else None
    if isinstance(result, PlanOk):
        points = result.points
        if len(points) > m.MAX_POINTS:
            # the cell path is for pictures: thin it (keeping the end) so the message stays in bounds
            step = -(-len(points) // (m.MAX_POINTS - 1))
            points = np.concatenate([points[:-1:step], points[-1:]])
        wb = m.WORLD_BOUND
        return m.Path(stamp=stamp, goal_id=goal_id, status=m.PathStatus.OK, reason=reason,
                      waypoints=[tuple(p) for p in np.clip(result.waypoints, -wb, wb).tolist()],
                      points=[tuple(p) for p in np.clip(points, -wb, wb).tolist()], cost=float(result.cost),
                      goal=goal)
    nearest = result.nearest_free
    return m.Path(stamp=stamp, goal_id=goal_id, status=m.PathStatus(result.kind), reason=reason,
                  nearest_free=nearest if nearest is not None and _in_world(nearest) else None, goal=goal)


def _background_thread() -> None:
    """Run in the planner's worker: lower its CPU priority so a plan yields to the control path."""
    import os
    import threading
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10))
    except (OSError, AttributeError):
        pass


HITS_GROW_M = 20.0    # m beyond the map laser hits may grow it at a time (or planner.max_goal_outside, if more)


class PlannerNode:
    name = "planner"

    def __init__(self, bus: Bus, core: PathPlanner, map_rate_hz: float = 1.0,
                 pose_topic: T.Topic = T.ODOM, grow: bool = True, grow_margin: float = 2.0,
                 max_cells: int = 4_000_000, clear_radius: float = 1.0, lockstep: bool = False,
                 max_goal_outside: float = math.inf,
                 lockstep_wait_s: float = 1.0):
        self.clear_radius = clear_radius
        self.pose_topic = pose_topic
        self.grow, self.grow_margin, self.max_cells = grow, grow_margin, max_cells
        self.lockstep = lockstep
        self.max_goal_outside = max_goal_outside   # m beyond the known map a goal may lie (the map grows for it)
        self.lockstep_wait_s = lockstep_wait_s   # how long a request waits for its scan's map update

        self.bus = bus
        self.core = core                 # touched only in the worker thread once run() starts
        self.map_period = 1.0 / map_rate_hz
        self._dirty = True
        self._stamp = 0.0
        self._static = np.zeros(core.grid.shape, dtype=np.bool_)   # objects the mapper said are static (worker)
        # growths made in the worker and not yet announced: announced even when the work that grew
        # the map then failed (a lost announcement would leave the mapper and avoider on the old grid)
        self._grown: list[m.MapGeometry] = []
        self._pool: ThreadPoolExecutor | None = None
        self._updates: collections.deque[m.MapUpdate] = collections.deque()
        self._request: tuple[int, m.PlanRequest] | None = None   # the newest request not yet run
        self._request_since = 0.0             # wall time it started waiting (lockstep)
        self._seq = 0                         # arrival number of the newest request
        self._newest_stamp = -np.inf          # stamp of the newest request
        self._busy = False
        self._wake: asyncio.Event | None = None
        self.map_stamp: float | None = None
        self.request_stamp: float | None = None
        self.paths = 0
        self.version = core.version
        self.superseded = 0
        self.last_path: m.Path | None = None
        self.dropped = 0

    # -- in the worker thread ------------------------------------------------------------------
    def _grow_for(self, stamp: float, points: list[tuple[float, float]]) -> m.MapGeometry | None:
        """Grow the map to hold these points (plus the margin); the geometry to announce if it grew."""
        if not self.grow:
            return None
        pads = self.core.growth_for(points, self.grow_margin, self.max_cells)
        if pads is None:
            return None
        b, l, t, r = pads
        self._static = np.pad(self._static_layer(), ((b, t), (l, r)))
        self.core.grow(*pads)
        g = self.core.grid
        log.info("map grown by %s cells to %dx%d (version %d)", pads, g.width, g.height, self.core.version)
        geometry = m.MapGeometry(stamp=stamp, version=self.core.version, resolution=g.resolution,
                                 origin_x=g.origin[0], origin_y=g.origin[1], width=g.width, height=g.height, grow=pads)
        self._grown.append(geometry)
        return geometry

    def _work_update(self, upd: m.MapUpdate, pose: tuple[float, float] | None, check: bool):
        geometry = None
        error = None
        if upd.off_map_box is not None:
            b = upd.off_map_box
            pts = [(b[0], b[1]), (b[2], b[3])]
            lim = max(self.max_goal_outside, HITS_GROW_M)
            if math.isfinite(lim):
                # Laser hits grow the map at most this far beyond it at a time, seen from a pose within
                # it: one odometry outlier (a pose 780 m off) must not grow it for good by a factor of 95.
                far = self.core.distance_outside(*pose) if pose is not None else 0.0
                if far > lim:
                    error = (f"laser hits seen from ({pose[0]:.1f}, {pose[1]:.1f}), {far:.1f} m beyond the known "
                             f"map, are not mapped (an odometry jump?); the limit is {lim:g} m (20 m, or "
                             f"[planner] max_goal_outside if more)") if pose is not None else None
                    pts = []
                else:
                    g = self.core.grid
                    x0, y0 = g.origin
                    x1, y1 = x0 + g.size_m[0], y0 + g.size_m[1]
                    pts = [(min(max(x, x0 - lim), x1 + lim), min(max(y, y0 - lim), y1 + lim)) for x, y in pts]
            if pts:
                geometry = self._grow_for(upd.stamp, pts)
        # a ValueError (cells of an unknown geometry, ...) reaches the node's boundary: counted, reported
        change = self.core.apply_objects(np.asarray(upd.added, dtype=np.int64).reshape(-1, 2),
                                         np.asarray(upd.removed, dtype=np.int64).reshape(-1, 2),
                                         version=upd.version, stamp=upd.stamp)
        changed = change is not None and bool(len(change.newly_blocked) or len(change.newly_freed))
        changed |= self._mark_static(upd)
        held = self.core.holding
        res = self.core.check(pose) if check and pose is not None else None
        if self.core.holding and not held:
            log.info("path kept: a walker blocks it and the way round is long (the robot waits or follows)")
        elif held and not self.core.holding:
            log.info("hold for a walker over: %s", "a new plan" if res is not None else "the way cleared")
        return geometry, changed or geometry is not None, res, error, self.core.version

    def _static_layer(self) -> np.ndarray:
        """The static flags, on the core's grid (a restore may have regridded the core after this
        node was built: start again empty, the mapper reports its static objects anew)."""
        if self._static.shape != self.core.grid.shape:
            self._static = np.zeros(self.core.grid.shape, dtype=np.bool_)
        return self._static

    def _mark_static(self, upd: m.MapUpdate) -> bool:
        """Keep the static layer: removed cells stop being static, reported ones become so (cells of
        another geometry or off the grid are an error at the node's boundary, as in apply_objects)."""
        st = self._static_layer()
        if upd.removed:
            rm = np.asarray(upd.removed, dtype=np.int64).reshape(-1, 2)
            st[rm[:, 0], rm[:, 1]] = False       # apply_objects has checked them
        if not upd.static:
            return False
        cells = np.asarray(upd.static, dtype=np.int64).reshape(-1, 2)
        if 0 <= upd.version < self.core.version:
            # cells of the geometry the mapper was on: this very update may just have grown the map
            cells = cells + np.subtract(self.core.offsets[-1], self.core.offsets[upd.version])
        h, w = st.shape
        if upd.version > self.core.version or upd.version < 0 or (cells < 0).any() or (cells[:, 0] >= h).any() \
                or (cells[:, 1] >= w).any():
            raise ValueError(f"map_update: static cells off the {w}x{h} grid of version {self.core.version} "
                             f"(update of version {upd.version})")
        st[cells[:, 0], cells[:, 1]] = True
        return True

    def _work_request(self, req: m.PlanRequest):
        t0 = time.perf_counter()
        out = self.core.distance_outside(req.goal_x, req.goal_y)
        if out > self.max_goal_outside:
            # A typo (50, 5) for (5, 5) must not grow the map for good: refuse it, say why.
            g = self.core.grid
            x0, y0 = g.origin
            refused: PlanOk | PlanFailure = PlanFailure(req.goal_id, "goal_off_map",
                            f"goal ({req.goal_x:.2f}, {req.goal_y:.2f}) lies {out:.1f} m beyond the known map "
                            f"(x {x0:.2f}..{x0 + g.size_m[0]:.2f} m, y {y0:.2f}..{y0 + g.size_m[1]:.2f} m); "
                            f"the limit is [planner] max_goal_outside = {self.max_goal_outside:g} m")
            return None, refused, 1e3 * (time.perf_counter() - t0), self.core.version
        geometry = self._grow_for(req.stamp, [(req.start_x, req.start_y), (req.goal_x, req.goal_y)])
        if req.reason == m.PlanReason.CLEAR:     # the navigator's recovery; the mapper forgets the same cells
            if self.core.clear_objects_near((req.start_x, req.start_y), self.clear_radius):
                self._static = self._static_layer() & self.core.cspace.objects
                self._dirty = True
        res = self.core.plan(req.goal_id, (req.start_x, req.start_y), (req.goal_x, req.goal_y), reason=req.reason)
        return geometry, res, 1e3 * (time.perf_counter() - t0), self.core.version

    def snapshot(self, stamp: float | None = None) -> m.MapSnapshot:
        """The learned map; call it in the worker (or before run() starts)."""
        g = self.core.grid
        layers = self.core.cspace.layers().copy()
        layers[self._static_layer() & (layers == 3)] = 5
        # unknown (the prior's, or grown): 6, unless a wall, an object or a thickening lies there
        layers[g.unknown() & ((layers == 0) | ((layers == 1) & ~g.occupied()))] = 6
        return m.MapSnapshot(stamp=self._stamp if stamp is None else stamp, resolution=g.resolution,
                             origin_x=g.origin[0], origin_y=g.origin[1], width=g.width, height=g.height,
                             layers=layers.astype(np.uint8).tobytes(),
                             objects=int(self.core.cspace.objects.sum()), version=self.core.version)

    # -- on the loop ---------------------------------------------------------------------------
    async def _in_worker(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    async def snapshot_async(self) -> m.MapSnapshot:
        return await self._in_worker(self.snapshot, self._stamp)

    def pending(self) -> int:
        return len(self._updates) + (self._request is not None) + int(self._busy)

    def _progress(self) -> None:
        self._progress_pub.put(m.PlannerProgress(stamp=self._stamp, map_stamp=self.map_stamp,
                                                 request_stamp=self.request_stamp, paths=self.paths,
                                                 pending=self.pending(), version=self.version))

    def _publish_path(self, stamp: float, res: PlanOk | PlanFailure) -> None:
        msg = path_message(stamp, res)
        if msg.status == "ok":
            self.last_path = msg       # for the path queryable (navctl map draws it)
        self._path_pub.put(msg)
        self.paths += 1

    def _announce(self) -> None:
        """Publish the growths the worker made (in order), whatever became of the work after them."""
        grown, self._grown = self._grown, []
        for geometry in grown:
            self._dirty = True
            self._geometry_pub.put(geometry)

    async def _handle_update(self, upd: m.MapUpdate, odoms) -> None:
        if not (upd.added or upd.removed or upd.static or upd.off_map_box is not None or self.core.needs_time):
            # An empty update of a quiet scan (lockstep's, or a quiet map's): nothing for the core, no
            # trip to the worker, unless a decision of its waits for time to pass (a hold for a
            # walker, a squeeze until the objects it passes are old enough).
            self.map_stamp = upd.stamp if self.map_stamp is None else max(self.map_stamp, upd.stamp)
            return
        if self.lockstep:
            odom = await odoms.latest_at(upd.stamp, self.lockstep_wait_s)
        else:
            odom = odoms.latest()
        pose = None if odom is None else (odom.x, odom.y)
        # A request stamped after this update will replan anyway: its plan supersedes the check's.
        check = not (self._request is not None and self._request[1].stamp > upd.stamp)
        seq = self._seq
        try:
            _, changed, res, error, self.version = await self._in_worker(self._work_update, upd, pose, check)
        except BOUNDARY_ERRORS:
            # a bad update (reported at the node's boundary) is still one handled: lockstep must
            # not wait for it, and the geometry is what the core now holds
            self.version = self.core.version
            self.map_stamp = upd.stamp if self.map_stamp is None else max(self.map_stamp, upd.stamp)
            raise
        finally:
            self._announce()
        if error is not None:
            self.bus.report_error(self.name, "invalid", error)
        if changed:
            self._dirty = True
        if res is not None:
            if self._seq != seq and self._newest_stamp > upd.stamp:
                self.dropped += 1
            else:
                log.info("replan (%s) for %s: %s", getattr(res, "reason", ""), res.goal_id,
                         ("ok (narrow: reduced safety)" if res.narrow else "ok") if isinstance(res, PlanOk)
                         else res.kind)
                self._publish_path(upd.stamp, res)
        self.map_stamp = upd.stamp if self.map_stamp is None else max(self.map_stamp, upd.stamp)

    async def _handle_request(self, seq: int, req: m.PlanRequest) -> None:
        try:
            _, res, ms, self.version = await self._in_worker(self._work_request, req)
        except BOUNDARY_ERRORS as exc:
            # the navigator waits for an answer: give it a typed failure, not silence
            self._publish_path(req.stamp, PlanFailure(req.goal_id, "no_path",
                                                    f"planner error: {type(exc).__name__}: {exc}"[:m.MAX_REASON],
                                                    goal_xy=(req.goal_x, req.goal_y)))
            raise
        finally:
            self._announce()
        status = ("ok (narrow: reduced safety)" if res.narrow else "ok") if isinstance(res, PlanOk) else res.kind
        if seq != self._seq:
            self.dropped += 1
            log.info("plan %s for %s: %s in %.1f ms, dropped (a newer request came)", req.reason, req.goal_id,
                     status, ms)
        else:
            log.info("plan %s for %s: %s in %.1f ms", req.reason, req.goal_id, status, ms)
            self._publish_path(req.stamp, res)
        self.request_stamp = req.stamp if self.request_stamp is None else max(self.request_stamp, req.stamp)

    def _request_ready(self, req: m.PlanRequest) -> float:
        """Seconds the queued request must still wait for its scan's map update (0: run it now)."""
        if not self.lockstep or (self.map_stamp is not None and self.map_stamp >= req.stamp):
            return 0.0
        return max(0.0, self.lockstep_wait_s - (time.monotonic() - self._request_since))

    async def _serve(self, odoms) -> None:
        """The one consumer of the queues: one input at a time, updates first, in order."""
        wake = self._wake
        assert wake is not None           # made by run() before the tasks start
        while True:
            if self._updates:
                upd = self._updates.popleft()
                self._busy = True
                try:
                    with self.bus.boundary(T.MAP_UPDATE.name, self.name):
                        await self._handle_update(upd, odoms)
                finally:
                    self._busy = False
                self._progress()
                continue
            if self._request is not None:
                wait = self._request_ready(self._request[1])
                if wait > 0:
                    wake.clear()
                    try:
                        async with asyncio.timeout(wait):
                            await wake.wait()
                    except TimeoutError:
                        log.warning("plan request %.2f ran without its scan's map update", self._request[1].stamp)
                    continue
                seq, req = self._request
                self._request = None
                self._busy = True
                try:
                    with self.bus.boundary(T.PLAN_REQUEST.name, self.name):
                        await self._handle_request(seq, req)
                finally:
                    self._busy = False
                self._progress()
                continue
            wake.clear()
            await wake.wait()

    async def run(self, started: asyncio.Event) -> None:
        # The navigator's requests and the mapper's updates are this daemon's own: local, so no other
        # session's put of them (a forged update removing a box) reaches the planner, ACL or not.
        requests = self.bus.subscribe(T.PLAN_REQUEST, local=True)
        updates = self.bus.subscribe(T.MAP_UPDATE, local=True)
        odoms = subscribe_pose(self.bus, self.pose_topic)
        self._path_pub = self.bus.publisher(T.PATH)
        self._geometry_pub = self.bus.publisher(T.MAP_GEOMETRY)
        self._progress_pub = self.bus.publisher(T.PLANNER_PROGRESS)
        self._wake = wake = asyncio.Event()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navd-planner",
                                        initializer=_background_thread)
        self.bus.queryable(T.MAP, lambda params: self.snapshot_async())
        self.bus.queryable(T.PATH, lambda params: self.last_path)
        self.bus.declare_alive(self.name)

        async def take_requests():
            async for req in requests:
                self._stamp = max(self._stamp, req.stamp)
                self._seq += 1
                self._newest_stamp = max(self._newest_stamp, req.stamp)
                if self._request is not None:
                    self.superseded += 1
                else:
                    self._request_since = time.monotonic()
                self._request = (self._seq, req)
                wake.set()

        async def take_updates():
            async for upd in updates:
                self._stamp = max(self._stamp, upd.stamp)
                self._updates.append(upd)
                wake.set()

        async def publish_map():
            pub = self.bus.publisher(T.MAP)
            while True:
                if self._dirty:
                    self._dirty = False
                    pub.put(await self.snapshot_async())
                await asyncio.sleep(self.map_period)

        started.set()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(take_requests())
                tg.create_task(take_updates())
                tg.create_task(self._serve(odoms))
                tg.create_task(publish_map())
        finally:
            self._pool.shutdown(wait=False, cancel_futures=True)
