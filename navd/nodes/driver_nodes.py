"""Driver nodes: the P2OS base and the LMS200 laser as tasks of the daemon, publishing what the
simulator publishes (odom, scan) and obeying cmd_vel / estop. The drivers own the serial ports
and their safety logic (command watchdog, stop + motors off on exit); these nodes only translate.

Without a localiser the odometry frame is the map frame shifted by [drivers] initial_pose: the
pose at which the robot was switched on (the paper's robot starts from a known pose too).
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

from drivers.lms200.driver import LMS200Config, LMS200Driver
from drivers.p2os.driver import DriverError, P2OSConfig, P2OSDriver
from navd import messages as m
from navd import topics as T
from navd.bus import Bus

log = logging.getLogger("navd.drivers")


def compose(origin: tuple[float, float, float], x: float, y: float, th: float) -> tuple[float, float, float]:
    c, s = math.cos(origin[2]), math.sin(origin[2])
    t = math.atan2(math.sin(origin[2] + th), math.cos(origin[2] + th))
    return (origin[0] + c * x - s * y, origin[1] + s * x + c * y, t)


class P2OSNode:
    name = "p2os"

    def __init__(self, bus: Bus, cfg: P2OSConfig, initial_pose: tuple[float, float, float]):
        self.bus = bus
        self.cfg = cfg
        self.origin = initial_pose
        self.driver = P2OSDriver(cfg, on_odom=self._odom, on_fault=self._fault, on_info=self._info,
                                 on_odom_jump=self._jump)
        self.rejected_commands = 0

    def _odom(self, o) -> None:
        x, y, th = compose(self.origin, o.x, o.y, o.theta)
        self._pub.put(m.Odom(stamp=o.stamp, x=x, y=y, theta=th, v=o.v, w=o.w))

    def _fault(self, code: str, detail: str, active: bool) -> None:
        (log.warning if active else log.info)("p2os %s: %s", code, detail)
        self._dev.put(m.DeviceStatus(stamp=time.monotonic(), device="p2os", ok=not active,
                                     reason=f"{code}: {detail}" if active else ""))

    def _info(self, info: Any) -> None:
        log.info("p2os robot: %s", info)

    def _jump(self, distance: float, dheading: float) -> None:
        # The driver counted and logged it and published nothing; tell whoever watches errors.
        self._err.put(m.Error(stamp=time.monotonic(), source="p2os", kind="odometry_jump",
                              detail=f"a SIP jumped {distance:.3f} m / {dheading:.3f} rad from "
                                     "the previous one; not published"))

    async def run(self, started: asyncio.Event) -> None:
        self._pub = self.bus.publisher(T.ODOM)
        self._dev = self.bus.publisher(T.DEVICE)
        self._err = self.bus.publisher(T.ERRORS)
        # The navigator's commands, in process: a cmd_vel put by any other session never reaches the
        # base (the bus ACL keeps foreign ones off the daemon as well). The estop comes over the bus,
        # where only operators and the estop role may put it.
        cmds = self.bus.subscribe(T.CMD_VEL, local=True)
        estops = self.bus.subscribe(T.ESTOP)
        self.bus.declare_alive(self.name)

        async def obey():
            async for c in cmds:
                try:
                    self.driver.set_command(c.v, c.w, time.monotonic())
                except DriverError as exc:   # a bad command never moves the robot nor ends the node
                    self.rejected_commands += 1
                    if self.rejected_commands == 1:
                        log.warning("p2os: cmd_vel refused: %s", exc)

        async def hold():
            async for e in estops:
                self.driver.set_estop(e.engage)

        started.set()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.driver.run())
            tg.create_task(obey())
            tg.create_task(hold())

    async def close(self) -> None:
        await self.driver.close()


class LMS200Node:
    name = "lms200"

    def __init__(self, bus: Bus, cfg: LMS200Config):
        self.bus = bus
        self.driver = LMS200Driver(cfg, on_scan=self._scan, on_fault=self._fault)

    def _scan(self, ranges, angle_min: float, angle_increment: float, range_max: float, stamp: float) -> None:
        self._pub.put(m.Scan(stamp=stamp, angle_min=float(angle_min), angle_increment=float(angle_increment),
                             range_max=float(range_max), ranges=[float(r) for r in ranges]))

    def _fault(self, code: str, detail: str, active: bool) -> None:
        (log.warning if active else log.info)("lms200 %s: %s", code, detail)
        self._dev.put(m.DeviceStatus(stamp=time.monotonic(), device="lms200", ok=not active,
                                     reason=f"{code}: {detail}" if active else ""))

    async def run(self, started: asyncio.Event) -> None:
        self._pub = self.bus.publisher(T.SCAN)
        self._dev = self.bus.publisher(T.DEVICE)
        self.bus.declare_alive(self.name)
        started.set()
        await self.driver.run()

    async def close(self) -> None:
        await self.driver.close()


def make_driver_nodes(cfg, bus: Bus) -> list:
    sec = cfg.drivers
    nodes: list = []
    if sec.p2os is not None:
        nodes.append(P2OSNode(bus, sec.p2os, sec.initial_pose))
    if sec.lms200 is not None:
        nodes.append(LMS200Node(bus, sec.lms200))
    return nodes
