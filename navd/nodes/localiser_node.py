"""Localiser node (the paper's future work): odometry + scans -> particle filter -> pose.

Every odometry message is republished on the pose topic, corrected by the filter's latest
map<-odom transform (a few microseconds); every scan updates the filter. The other nodes read
`pose` instead of `odom` when the localiser is on, so they see the corrected pose one scan late
at worst (the correction changes slowly).
"""
from __future__ import annotations

import asyncio
import logging

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.localiser import Localiser
from navd.nodes.common import AngleCache

log = logging.getLogger("navd.localiser")


class LocaliserNode:
    name = "localiser"

    def __init__(self, bus: Bus, loc: Localiser):
        self.bus = bus
        self.loc = loc
        self.lost_reported = False

    async def run(self, started: asyncio.Event) -> None:
        odoms = self.bus.subscribe(T.ODOM, latest_only=False)
        scans = self.bus.subscribe(T.SCAN)
        pub = self.bus.publisher(T.POSE)
        angles = AngleCache()
        last: list[m.Odom] = []
        self.bus.declare_alive(self.name)

        def correct_one(o: m.Odom) -> None:
            last[:] = [o]
            x, y, th = self.loc.correct((o.x, o.y, o.theta))
            pub.put(m.Odom(stamp=o.stamp, x=x, y=y, theta=th, v=o.v, w=o.w))

        def update_one(s: m.Scan) -> None:
            if not last:
                return
            o = last[0]
            est = self.loc.update((o.x, o.y, o.theta), np.asarray(s.ranges, dtype=np.float64), angles(s),
                                  s.range_max, s.stamp)
            if est.lost and not self.lost_reported:
                self.lost_reported = True
                log.warning("localiser lost its pose; re-seeding around the estimate")
                self.bus.report_error(self.name, "lost", "the particle filter lost the robot's pose")
            elif not est.lost:
                self.lost_reported = False

        async def correct():
            async for o in odoms:
                with self.bus.boundary(T.ODOM.name, self.name):
                    correct_one(o)

        async def update():
            async for s in scans:
                with self.bus.boundary(T.SCAN.name, self.name):
                    update_one(s)

        started.set()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(correct())
            tg.create_task(update())
