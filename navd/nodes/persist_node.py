"""State keeper: restores the learned map at start, saves it every few seconds and on stop.

Restore runs inside Daemon.build, before any node starts: the planner grows to the saved geometry
first (so saved cell indices mean the same cells), then the mapper takes the counts and the
planner's c-space takes the resulting objects; the mapper node is told the planner's geometry
version so its map updates stay in step. A bad or foreign file is one log line, set aside as
``*.rejected`` for a post-mortem, and the daemon starts with an empty learned map.

Saving: the sparse copy of the counts is taken on the event loop (consistent with the scan being
served, a few milliseconds even for millions of cells), encoding and the fsync'ed write run in a
worker thread, so the control loop only pays for the copy. Nothing is written while nothing has
changed (no scan, no goal change), which spares the robot's flash.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from pathlib import Path

import numpy as np

from navd import persist as P
from navd.grid import Grid

log = logging.getLogger("navd.state")


class StateKeeper:
    name = "state"

    def __init__(self, directory: Path, period_s: float, prior: Grid, mapper_node, planner_node, navigator_node):
        self.dir = Path(directory)
        self.path = self.dir / P.FILE_NAME
        self.period_s = period_s
        self.prior = prior
        self.fp = P.fingerprint(prior.data, prior.resolution, prior.origin)
        self.mapper_node = mapper_node
        self.planner_node = planner_node
        self.navigator_node = navigator_node
        self.restored_cells = 0
        self.saves = 0
        self.last_save_ms: tuple[float, float] | None = None   # (on the loop, in the thread)
        self._lock = threading.Lock()
        self._seq = 0
        self._written = 0
        self._last_key: tuple | None = None
        self._failing = False

    # -- restore -------------------------------------------------------------------------------
    def restore(self, age_on_restore: bool, now: float | None = None) -> P.GoalRecord | None:
        """Load the saved state into the planner and mapper; returns the goal that was active."""
        now = time.time() if now is None else now
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            log.error("state dir %s cannot be created (%s): the learned map will not be kept", self.dir,
                      exc.strerror)
        try:
            snap = P.read(self.path)
            if snap is None:
                log.info("no saved state in %s: starting with an empty learned map", self.dir)
                return None
            pads = P.growth_from_prior(snap, self.fp, self.prior.shape, self.prior.source)
        except P.PersistError as exc:
            self._reject(str(exc))
            return None
        mn, core = self.mapper_node, self.planner_node.core
        om = mn.mapper
        if any(pads):
            core.grow(*pads)
            om.grow(*pads)
        cells, counts, static = snap.arrays()
        try:
            om.import_counts(cells, counts, static)
        except ValueError as exc:              # geometry passed the checks but still does not fit
            self._reject(str(exc))
            return None
        aged = ""
        if age_on_restore:
            n = P.scans_away(snap, now)
            gone = len(om.age(n).removed)
            aged = f", aged by {n} scans for {max(0.0, now - snap.saved_at):.0f} s away ({gone} objects gone)"
        mn.version = core.version
        mn.scan_period = snap.scan_period
        objects = np.argwhere(om.objects)
        core.apply_objects(objects, np.zeros((0, 2), dtype=np.int64), version=core.version)
        self.restored_cells = len(objects)
        log.info("restored the learned map from %s: %d object cells (%d counted), grid %dx%d (grown by %s)%s",
                 self.path, len(objects), len(cells), om.shape[1], om.shape[0], pads, aged)
        self._last_key = None if snap.goal is not None else (om.scans, mn.version, None)
        return snap.goal

    def _reject(self, why: str) -> None:
        aside = self.path.with_name(self.path.name + ".rejected")
        try:
            self.path.replace(aside)
            kept = f"; kept as {aside.name}"
        except OSError:
            kept = ""
        log.error("saved state %s ignored: %s%s; starting with an empty learned map", self.path, why, kept)

    # -- save ----------------------------------------------------------------------------------
    def _growth(self) -> tuple[int, int, int, int]:
        om, pr = self.mapper_node.mapper, self.prior
        res = pr.resolution
        left = int(round((pr.origin[0] - om.origin[0]) / res))
        bottom = int(round((pr.origin[1] - om.origin[1]) / res))
        h, w = om.shape
        return (bottom, left, h - pr.height - bottom, w - pr.width - left)

    def capture(self, now: float | None = None) -> P.Snapshot:
        """The current state (on the event loop: a consistent copy between two scans)."""
        mn = self.mapper_node
        om = mn.mapper
        cells, counts, static = om.export_counts()
        h, w = om.shape
        return P.Snapshot(saved_at=time.time() if now is None else now, prior=self.fp,
                          prior_source=self.prior.source, resolution=om.resolution, prior_width=self.prior.width,
                          prior_height=self.prior.height, grow=self._growth(), width=w, height=h,
                          cells=P.pack(cells), counts=P.pack(counts), static=P.pack(static), scans=om.scans,
                          scan_period=mn.scan_period, goal=self.navigator_node.goal_record())

    def _key(self) -> tuple:
        mn = self.mapper_node
        return (mn.mapper.scans, mn.version, self.navigator_node.goal_record())

    def _write(self, seq: int, snap: P.Snapshot) -> float:
        t0 = time.perf_counter()
        data = P.encode(snap)
        with self._lock:
            if seq > self._written:          # a slow periodic write never replaces the final one
                P.write_atomic(self.path, data)
                self._written = seq
        return 1e3 * (time.perf_counter() - t0)

    def _prepare(self) -> tuple[int, P.Snapshot, float] | None:
        key = self._key()
        if key == self._last_key:
            return None
        t0 = time.perf_counter()
        snap = self.capture()
        self._seq += 1
        self._last_key = key
        return self._seq, snap, 1e3 * (time.perf_counter() - t0)

    def _done(self, loop_ms: float, thread_ms: float, n: int) -> None:
        self.saves += 1
        self.last_save_ms = (loop_ms, thread_ms)
        if self._failing:
            self._failing = False
            log.info("saving the learned map works again")
        level = logging.INFO if self.saves == 1 else logging.DEBUG
        log.log(level, "saved the learned map (%d counted cells): %.2f ms on the loop, %.2f ms in the writer",
                n, loop_ms, thread_ms)

    def _failed(self, exc: Exception) -> None:
        self._last_key = None                  # try again next period
        if not self._failing:
            self._failing = True
            log.error("cannot save the learned map to %s: %s (will keep trying)", self.path, exc)

    async def save(self) -> None:
        prep = self._prepare()
        if prep is None:
            return
        seq, snap, loop_ms = prep
        try:
            thread_ms = await asyncio.to_thread(self._write, seq, snap)
        except Exception as exc:               # a full disk must not end the daemon
            self._failed(exc)
            return
        self._done(loop_ms, thread_ms, len(snap.cells) // 4)

    def save_now(self) -> None:
        """Blocking save, for the way out."""
        prep = self._prepare()
        if prep is None:
            return
        seq, snap, loop_ms = prep
        try:
            thread_ms = self._write(seq, snap)
        except Exception as exc:
            self._failed(exc)
            return
        self._done(loop_ms, thread_ms, len(snap.cells) // 4)

    async def run(self, started: asyncio.Event) -> None:
        started.set()
        await self.save()        # at once: a restored goal must not be aborted a second time
        while True:
            await asyncio.sleep(self.period_s)
            await self.save()
