"""Small pieces the nodes share."""
from __future__ import annotations

import numpy as np

from navd import messages as m


def subscribe_pose(bus, topic, **kw):
    """The pose a node steers or maps by: the base's `odom` from a driver or simulator (any session
    the ACL lets write it), or the localiser's `pose`, which only this process writes (a topic with
    no outside writers): taken from this process alone, so another session's put of it is never
    the robot's pose, ACL or not."""
    return bus.subscribe(topic, local=not topic.writers, **kw)


class AngleCache:
    """Laser angles for a scan layout, computed once per (n, angle_min, increment)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._angles = np.zeros(0)

    def __call__(self, scan: m.Scan) -> np.ndarray:
        key = (len(scan.ranges), scan.angle_min, scan.angle_increment)
        if key != self._key:
            self._key = key
            self._angles = scan.angle_min + np.arange(key[0], dtype=np.float64) * scan.angle_increment
        return self._angles


class LockstepBarrier:
    """Lockstep only: before a node handles scan k it waits until the navigator has sent the command
    for scan k-1 (TickDone). Everything scan k-1 caused (plans, targets, map growth) has then been
    published, so the node sees it whatever order zenoh delivers topics in. Bounded by `timeout`
    wall seconds, so a missing navigator slows the run down but never stops it."""

    def __init__(self, bus, enabled: bool, timeout: float = 1.0):
        from navd import topics as T    # (keeps this module importable without a bus)
        self.enabled = enabled
        self.timeout = timeout
        self.sub = bus.subscribe(T.TICK_DONE, local=True) if enabled else None   # the navigator's, in process
        self._prev: float | None = None
        self.late = 0

    async def before(self, stamp: float) -> m.TickDone | None:
        """Wait for the previous scan's TickDone; returns it (None when off or none came)."""
        if not self.enabled:
            return None
        prev, self._prev = self._prev, stamp
        assert self.sub is not None       # enabled
        if prev is None:
            return self.sub.latest()
        done = await self.sub.latest_at(prev, self.timeout)
        if done is None or done.stamp < prev:
            self.late += 1
            return None
        return done
