"""State keeper: restores the learned map at start, saves it every few seconds and on stop.

Restore runs inside Daemon.build, before any node starts: the planner grows to the saved geometry
first (so saved cell indices mean the same cells), then the mapper takes the counts and the
planner's c-space takes the resulting objects; the mapper node is told the planner's geometry
version so its map updates stay in step. A bad or foreign file is one log line, set aside as
``*.rejected`` for a post-mortem, and the daemon starts with an empty learned map.

The e-stop comes back too: a daemon that died (or was stopped) with the e-stop engaged starts
engaged, even when the learned map in the file is refused (a foreign prior map): only a release
moves the robot again.

Saving: a raw copy of the counts and static flags is taken on the event loop (consistent: between
two scans; a memory copy, about 2 ms for the 4 M-cell maximum, microseconds for a 200 x 200 map);
the sparse form, encoding and the fsync'ed write run in a worker thread, so the control loop only
pays for the copy. Nothing is written while nothing has
changed (no scan, no goal change), which spares the robot's flash. A goal that starts or ends and
an e-stop engaged or released are saved at once (within PROMPT_SAVE_S, which gathers a burst into
one write), not at the next period, so a daemon killed after that neither loses a goal nor
reports an ended one a second time (killed within that moment, it still may).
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
from navd.mapper import sparse

log = logging.getLogger("navd.state")

PROMPT_SAVE_S = 0.1     # s: a goal or e-stop change is saved this soon (a burst of them: one write)


class StateKeeper:
    name = "state"

    def __init__(self, directory: Path, period_s: float, prior: Grid, mapper_node, planner_node, navigator_node,
                 bus=None):
        self.bus = bus                     # a save that fails is said on its errors topic
        self.dir = Path(directory)
        self.path = self.dir / P.FILE_NAME
        self.period_s = period_s
        self.prior = prior
        self.fp = P.fingerprint(prior.data, prior.resolution, prior.origin)
        self.mapper_node = mapper_node
        self.planner_node = planner_node
        self.navigator_node = navigator_node
        self.restored_cells = 0
        self.restored_estop = False        # the saved e-stop (restore): the daemon starts engaged
        self.saves = 0
        self.last_save_ms: tuple[float, float] | None = None   # (on the loop, in the thread)
        self._lock = threading.Lock()
        self._seq = 0
        self._written = 0
        self._last_key: tuple | None = None
        self._failing = False
        self._failed_kept: tuple | None = None   # the goal and e-stop of the last failure reported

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
            # read and checked: its e-stop holds even if its map is refused below (safety first)
            self.restored_estop = snap.estop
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
        self._last_key = None if snap.goal is not None else (om.scans, mn.version, None, snap.estop)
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
        """The current state (on the event loop: a consistent view between two scans)."""
        return self._snapshot(*self._copy(now))

    def _copy(self, now: float | None = None) -> tuple:
        """What must be read on the event loop: raw copies, no per-cell work."""
        mn = self.mapper_node
        om = mn.mapper
        q, static = om.copy_counts()
        meta = dict(saved_at=time.time() if now is None else now, resolution=om.resolution, grow=self._growth(),
                    width=om.shape[1], height=om.shape[0], scans=om.scans, scan_period=mn.scan_period,
                    goal=self.navigator_node.goal_record(), estop=self.navigator_node.estopped)
        return q, static, meta

    def _snapshot(self, q: np.ndarray, static: np.ndarray, meta: dict) -> P.Snapshot:
        """The rest, safe in the writer thread: it touches only the copies."""
        cells, counts, st = sparse(q, static)
        return P.Snapshot(prior=self.fp, prior_source=self.prior.source, prior_width=self.prior.width,
                          prior_height=self.prior.height, cells=P.pack(cells), counts=P.pack(counts),
                          static=P.pack(st), **meta)

    def _key(self) -> tuple:
        mn, nn = self.mapper_node, self.navigator_node
        g = nn.goal_record()
        # the goal without its state: follow_path <-> avoid_obstacles is not worth a write of its own
        goal = None if g is None else (g.goal_id, g.x, g.y, g.theta, g.tolerance, g.stamp)
        return (mn.mapper.scans, mn.version, goal, nn.estopped)

    def _write(self, seq: int, copied: tuple) -> tuple[float, int]:
        t0 = time.perf_counter()
        snap = self._snapshot(*copied)
        data = P.encode(snap)
        with self._lock:
            if seq > self._written:          # a slow periodic write never replaces the final one
                if not self.dir.is_dir():
                    # removed while running (a clean-up, an operator): made again, or nothing is kept
                    self.dir.mkdir(parents=True, exist_ok=True)
                    log.warning("state dir %s was gone: made it again", self.dir)
                P.write_atomic(self.path, data)
                self._written = seq
        return 1e3 * (time.perf_counter() - t0), len(snap.cells) // 4

    def _prepare(self) -> tuple[int, tuple, float] | None:
        key = self._key()
        if key == self._last_key:
            return None
        t0 = time.perf_counter()
        copied = self._copy()
        self._seq += 1
        self._last_key = key
        return self._seq, copied, 1e3 * (time.perf_counter() - t0)

    def _done(self, loop_ms: float, thread_ms: float, n: int) -> None:
        self.saves += 1
        self.last_save_ms = (loop_ms, thread_ms)
        if self._failing:
            self._failing = False
            self._failed_kept = None
            log.info("saving the learned map works again")
        level = logging.INFO if self.saves == 1 else logging.DEBUG
        log.log(level, "saved the learned map (%d counted cells): %.2f ms on the loop, %.2f ms in the writer",
                n, loop_ms, thread_ms)

    def _failed(self, exc: Exception) -> None:
        """A save that failed: logged once per spell of failures; said on `errors` at its start and
        again whenever what failed to be kept changes (a goal, the e-stop), so an operator learns
        that an e-stop engaged now would not survive a restart."""
        self._last_key = None                  # try again next period
        nn = self.navigator_node
        kept = (nn.estopped, nn.goal_record())
        if not self._failing:
            self._failing = True
            log.error("cannot save the learned map to %s: %s (will keep trying)", self.path, exc)
        if self.bus is not None and kept != self._failed_kept:
            what = "the e-stop (engaged), " if kept[0] else ""
            what += f"goal {kept[1].goal_id}, " if kept[1] is not None else ""
            self.bus.report_error(self.name, "save_failed", f"cannot save the state to {self.path}: {exc}; "
                                  f"{what}the learned map would not survive a restart (will keep trying)")
        self._failed_kept = kept

    async def save(self) -> None:
        prep = self._prepare()
        if prep is None:
            return
        seq, copied, loop_ms = prep
        try:
            thread_ms, n = await asyncio.to_thread(self._write, seq, copied)
        except Exception as exc:               # a full disk must not end the daemon
            self._failed(exc)
            return
        self._done(loop_ms, thread_ms, n)

    def save_now(self) -> None:
        """Blocking save, for the way out."""
        prep = self._prepare()
        if prep is None:
            return
        seq, copied, loop_ms = prep
        try:
            thread_ms, n = self._write(seq, copied)
        except Exception as exc:
            self._failed(exc)
            return
        self._done(loop_ms, thread_ms, n)

    async def run(self, started: asyncio.Event) -> None:
        started.set()
        await self.save()        # at once: a restored goal must not be aborted a second time
        due = self.navigator_node.persist_due
        while True:
            try:
                async with asyncio.timeout(self.period_s):
                    await due.wait()                   # a goal began or ended, the e-stop changed
                await asyncio.sleep(PROMPT_SAVE_S)
            except TimeoutError:
                pass
            due.clear()
            await self.save()
