"""Localiser node (the paper's future work): odometry + scans -> particle filter -> pose.

Every odometry message is republished on the pose topic, corrected by the filter's latest
map<-odom transform (a few microseconds); every scan updates the filter. The other nodes read
`pose` instead of `odom` when the localiser is on, so they see the corrected pose one scan late
at worst (the correction changes slowly).

In lockstep the two streams are interleaved by stamp, not by arrival (zenoh does not keep the
order across keys): odometry k is corrected with the transform of scans up to k-1, scan k then
updates the filter with odometry k, and odometry k+1 waits for that update. So the poses are a
function of the sensor data alone.
"""
from __future__ import annotations

import asyncio
import logging

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.frames import map_to_odom
from navd.localiser import Localiser
from navd.nodes.common import AngleCache

log = logging.getLogger("navd.localiser")


class LocaliserNode:
    name = "localiser"

    def __init__(self, bus: Bus, loc: Localiser, lockstep: bool = False, lockstep_wait_s: float = 1.0):
        self.bus = bus
        self.loc = loc
        self.lost_reported = False
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self._odom_stamp: float | None = None     # newest odometry corrected and published
        self._scan_stamp: float | None = None     # newest scan the filter has taken

    async def _wait(self, cv: asyncio.Condition, ready, what: str) -> None:
        try:
            async with asyncio.timeout(self.lockstep_wait_s):
                async with cv:
                    await cv.wait_for(ready)
        except TimeoutError:
            log.warning("lockstep: %s did not come within %.1f s", what, self.lockstep_wait_s)

    async def run(self, started: asyncio.Event) -> None:
        odoms = self.bus.subscribe(T.ODOM, latest_only=False)
        scans = self.bus.subscribe(T.SCAN)
        pub = self.bus.publisher(T.POSE)
        tf_pub = self.bus.publisher(T.TF)
        angles = AngleCache()
        last: list[m.Odom] = []
        cv = asyncio.Condition()
        self.bus.declare_alive(self.name)

        async def notify():
            async with cv:
                cv.notify_all()

        def correct_one(o: m.Odom) -> None:
            last[:] = [o]
            x, y, th = self.loc.correct((o.x, o.y, o.theta))
            pub.put(m.Odom(stamp=o.stamp, x=x, y=y, theta=th, v=o.v, w=o.w, frame_id=m.MAP_FRAME,
                           child_frame_id=o.child_frame_id))

        def update_one(s: m.Scan) -> None:
            if not last:
                return
            o = last[0]
            est = self.loc.update((o.x, o.y, o.theta), np.asarray(s.ranges, dtype=np.float64), angles(s),
                                  s.range_max, s.stamp)
            tf_pub.put(map_to_odom(self.loc.correction, s.stamp))     # REP 105: map -> odom
            if est.lost and not self.lost_reported:
                self.lost_reported = True
                log.warning("localiser lost its pose; re-seeding around the estimate")
                self.bus.report_error(self.name, "lost", "the particle filter lost the robot's pose")
            elif not est.lost:
                self.lost_reported = False

        async def correct():
            async for o in odoms:
                prev = self._odom_stamp
                if self.lockstep and prev is not None:
                    await self._wait(cv, lambda: self._scan_stamp is not None and self._scan_stamp >= prev,  # noqa: B023 - awaited in this iteration
                                     f"the scan of t={prev:.2f}")
                with self.bus.boundary(T.ODOM.name, self.name):
                    correct_one(o)
                self._odom_stamp = o.stamp
                await notify()

        async def update():
            async for s in scans:
                if self.lockstep:
                    await self._wait(cv, lambda: self._odom_stamp is not None and self._odom_stamp >= s.stamp,  # noqa: B023 - awaited in this iteration
                                     f"the odometry of t={s.stamp:.2f}")
                with self.bus.boundary(T.SCAN.name, self.name):
                    update_one(s)
                self._scan_stamp = s.stamp
                await notify()

        started.set()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(correct())
            tg.create_task(update())
