"""Fleet node: this robot's status out on ``navd/<robot>/fleet``, every robot's in (``navd/*/fleet``),
into the :class:`navd.fleet.FleetView` the mapper and avoider nodes read (see navd.fleet).

Only with ``[fleet] enabled``. The pose is the one the other nodes use (odom, or the localiser's
pose); the path ahead is the current goal's path from the robot's nearest point on, thinned.
"""
from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np

from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from navd.fleet import FleetView, Peer, thin_path
from navd.nodes.common import subscribe_pose

log = logging.getLogger("navd.fleet")

_ACTIVE = ("prepare_map", "plan_path", "follow_path", "avoid_obstacles", "recovery")


class FleetNode:
    name = "fleet"

    def __init__(self, bus: Bus, view: FleetView, pose_topic: T.Topic = T.ODOM):
        self.bus, self.view, self.pose_topic = bus, view, pose_topic
        self.cfg = view.cfg
        self._path: np.ndarray | None = None
        self._path_goal: str | None = None
        self._state: m.State | None = None
        self._last_pub = -math.inf
        self.sent = 0
        self._logged_wait: str | None = None

    def _key_check(self, st: m.FleetStatus, key: str) -> str | None:
        """A status speaks for the robot whose key it came on, and for a body this fleet can have."""
        if key != T.FLEET.key(st.robot):
            return f"a fleet status naming robot {st.robot!r} came on {key!r}: a robot speaks only for itself; refused"
        if st.radius > self.cfg.max_peer_radius:
            return (f"fleet status of {st.robot!r}: radius {st.radius:g} m is over [fleet] max_peer_radius "
                    f"({self.cfg.max_peer_radius:g} m); refused")
        return None

    def _take(self, st: m.FleetStatus) -> None:
        if st.robot == self.bus.robot:
            return
        self.view.update_peer(Peer(
            name=st.robot, x=st.x, y=st.y, theta=st.theta, v=st.v, radius=st.radius,
            path=np.asarray(st.path, dtype=np.float64).reshape(-1, 2), active=st.state in _ACTIVE,
            waiting=st.waiting, waiting_for=st.waiting_for, stamp=st.stamp, seen=time.monotonic()))

    def _status(self, odom: m.Odom) -> m.FleetStatus:
        st = self._state
        view = self.view
        active = st is not None and st.state in _ACTIVE and st.goal_id is not None \
            and self._path is not None and self._path_goal == st.goal_id
        own = self._path
        path = thin_path(own, (odom.x, odom.y), self.cfg.horizon_m, self.cfg.path_step_m) \
            if active and own is not None else np.zeros((0, 2))
        view.path, view.active = path, bool(active)
        adv = view.advice
        for why in view.started:
            log.info("%s", why)
        view.started.clear()
        if adv.waiting_for != self._logged_wait:
            if not adv.wait:
                log.info("no longer giving way to %s", self._logged_wait)
            self._logged_wait = adv.waiting_for
        return m.FleetStatus(stamp=odom.stamp, robot=self.bus.robot[:m.MAX_ID], x=odom.x, y=odom.y,
                             theta=odom.theta, v=odom.v, radius=view.radius,
                             state=m.NavStateName(st.state) if st is not None else m.NavStateName.INITIALISE,
                             goal_id=st.goal_id if st is not None else None,
                             goal=(float(own[-1, 0]), float(own[-1, 1])) if active and own is not None else None,
                             path=[(float(a), float(b)) for a, b in path[:256]],
                             waiting=adv.wait, waiting_for=adv.waiting_for, yields=view.yields)

    async def run(self, started: asyncio.Event) -> None:
        poses = subscribe_pose(self.bus, self.pose_topic)
        paths = self.bus.subscribe(T.PATH, local=True)                 # this robot's own, in this process
        states = self.bus.subscribe(T.STATE, latest_only=False, local=True)
        fleet = self.bus.subscribe(T.FLEET, robot="*", latest_only=False)
        fleet.key_check = self._key_check
        pub = self.bus.publisher(T.FLEET)
        self.bus.declare_alive(self.name)
        started.set()

        async def peers() -> None:
            async for st in fleet:
                with self.bus.boundary(T.FLEET.name, self.name):
                    self._take(st)

        async def own() -> None:
            async for odom in poses:
                with self.bus.boundary(self.pose_topic.name, self.name):
                    for p in paths.drain():
                        if p.status == "ok" and (p.points or p.waypoints):
                            self._path = np.asarray(p.points or p.waypoints, dtype=np.float64).reshape(-1, 2)
                            self._path_goal = p.goal_id
                    for s in states.drain():
                        self._state = s
                    self.view.expire(time.monotonic())
                    if odom.stamp - self._last_pub >= self.cfg.publish_period_s or odom.stamp < self._last_pub:
                        self._last_pub = odom.stamp
                        pub.put(self._status(odom))
                        self.sent += 1

        async with asyncio.TaskGroup() as tg:
            tg.create_task(peers())
            tg.create_task(own())
