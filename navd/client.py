"""A small Python client for a running navd: connect, send a goal, await its result, stream state.

Use it from your own asyncio code without reading the daemon::

    import asyncio
    from navd.client import NavClient

    async def main():
        async with await NavClient.connect("tcp/127.0.0.1:7447", robot="r1") as nav:
            await nav.wait_ready(timeout=30)
            goal_id = await nav.send_goal(3.5, 2.0)
            result = await nav.wait_result(goal_id, timeout=120)
            print(result.outcome.value, result.reason)      # "reached", "refused", ...

    asyncio.run(main())

Everything it returns is a :mod:`navd.messages` Struct (``GoalResult``, ``State``); ``outcome`` is a
``GoalOutcome`` (a ``str`` enum, so ``result.outcome == "reached"`` works). The client opens one
zenoh session in client mode to the daemon's endpoint (loopback by default; multicast scouting off)
and uses only the public topics of :mod:`navd.topics`: goal, cancel, estop, goal_result, state
and the daemon's ``ready`` liveliness token.
"""
from __future__ import annotations

import asyncio
import math
import time
import uuid
from collections.abc import AsyncIterator

import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def _check_robot(robot: object) -> str:
    """The robot's name, checked as navctl --robot and robot_name are: it is a chunk of every key
    the client puts, so '*' or '**' would reach every robot on the network."""
    why = T.robot_name_problem(robot)
    if why is not None or not isinstance(robot, str):
        raise ValueError(f"NavClient: robot {robot!r}: a robot's name is {why}")
    return robot


def _seconds(what: str, timeout: object, none_ok: bool = False) -> float:
    """A timeout in seconds: a finite number >= 0. nan never times out and inf never ends, so
    neither is a timeout; ValueError naming the method otherwise."""
    if (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
            or not math.isfinite(timeout) or timeout < 0):
        allowed = "a finite number of seconds >= 0" + (" or None (no limit)" if none_ok else "")
        raise ValueError(f"NavClient.{what}: timeout must be {allowed}, got {timeout!r}")
    return float(timeout)


def _limit(what: str, timeout: object) -> float | None:
    """A timeout that may also be None (no limit)."""
    return None if timeout is None else _seconds(what, timeout, none_ok=True)


class NavClient:
    """One connection to one robot's daemon. Create it with ``await NavClient.connect(...)``."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self.robot = bus.robot
        self._results = bus.subscribe(T.GOAL_RESULT)
        self._seen: dict[str, m.GoalResult] = {}
        self._ready = asyncio.Event()
        self._token: zenoh.Subscriber[None] | None = None

    @classmethod
    async def connect(cls, endpoint: str = DEFAULT_ENDPOINT, robot: str = "r1",
                      extra: dict | None = None) -> "NavClient":
        """Open a zenoh client session to the daemon's endpoint (e.g. tcp/127.0.0.1:7447).
        ``extra``: zenoh config to merge (TLS, say: {"transport": {"link": {"tls": {...}}}}).
        ValueError for a robot name that is not one (a wildcard, a '/', empty)."""
        bus = await Bus.open(_check_robot(robot), mode="client", connect=[endpoint], extra=extra)
        client = cls(bus)
        client._watch_ready()
        await asyncio.sleep(0.2)         # let the subscriptions' routes settle before the first put
        return client

    def _watch_ready(self) -> None:
        loop = self.bus.loop

        def on_sample(s: zenoh.Sample) -> None:        # zenoh thread
            up = s.kind == zenoh.SampleKind.PUT
            loop.call_soon_threadsafe(self._ready.set if up else self._ready.clear)

        self._token = self.bus.session.liveliness().declare_subscriber(T.ready_key(self.robot), on_sample,
                                                                       history=True)

    async def __aenter__(self) -> "NavClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None
        await self.bus.close()

    # -- the daemon ------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """True while the daemon announces readiness (its ``ready`` liveliness token)."""
        return self._ready.is_set()

    async def wait_ready(self, timeout: float | None = 30.0) -> None:
        """Wait until the daemon is up and every node has started; TimeoutError otherwise
        (``timeout`` None: no limit)."""
        async with asyncio.timeout(_limit("wait_ready", timeout)):
            await self._ready.wait()

    async def state(self, timeout: float = 2.0) -> m.State | None:
        """The navigator's current state (a query), or None when the daemon does not answer."""
        return await self.bus.query(T.STATE, timeout=_seconds("state", timeout))

    async def states(self) -> AsyncIterator[m.State]:
        """Every state message as it comes (>= 2 Hz, and on each transition)."""
        sub = self.bus.subscribe(T.STATE, latest_only=False)
        try:
            async for st in sub:
                yield st
        finally:
            sub.close()

    # -- goals -----------------------------------------------------------------------------------
    async def send_goal(self, x: float, y: float, theta: float | None = None, tolerance: float | None = None,
                        goal_id: str | None = None) -> str:
        """Publish a goal (map frame, metres; theta in rad); returns its id (a fresh one if none).
        ValueError for values no robot should act on (the daemon would refuse them too)."""
        gid = goal_id or f"c-{uuid.uuid4().hex[:8]}"
        goal = m.Goal(id=gid, x=float(x), y=float(y), theta=theta, tolerance=tolerance)
        goal.validate()
        self.bus.publish(T.GOAL, goal)
        return gid

    async def wait_result(self, goal_id: str, timeout: float | None = None) -> m.GoalResult:
        """The goal's one GoalResult (reached, refused, unreachable, timeout, stuck, cancelled,
        preempted, fault, aborted). TimeoutError if none comes within ``timeout`` seconds (None:
        no limit); ValueError for a timeout that is not a finite number >= 0 or None."""
        timeout = _limit("wait_result", timeout)
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            for got in self._results.drain():
                self._seen[got.goal_id] = got
            if goal_id in self._seen:
                return self._seen.pop(goal_id)
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                # a last look: the daemon keeps recent results for its goal_result queryable
                last = await self.result(goal_id, timeout=1.0)
                if last is not None:
                    return last
                raise TimeoutError(f"no result for goal {goal_id} within {timeout:g} s")
            try:
                nxt = await self._results.next(timeout=left)
            except TimeoutError:
                continue
            if nxt is not None:
                self._seen[nxt.goal_id] = nxt

    async def result(self, goal_id: str, timeout: float = 2.0) -> m.GoalResult | None:
        """The daemon's stored result of a goal that has ended (None: unknown or still running)."""
        timeout = _seconds("result", timeout)
        r = await self.bus.query(T.GOAL_RESULT, timeout=timeout, params={"id": goal_id})
        return r if r is not None and r.goal_id == goal_id else None

    async def go(self, x: float, y: float, timeout: float | None = None, **kw) -> m.GoalResult:
        """send_goal, then wait_result (the timeout is checked before the goal is sent)."""
        _limit("go", timeout)
        return await self.wait_result(await self.send_goal(x, y, **kw), timeout=timeout)

    async def cancel(self, goal_id: str | None = None) -> None:
        """Cancel that goal (or whatever goal is active). It ends with outcome cancelled; a cancel
        that matches nothing is answered on the errors topic (kind cancel_unmatched)."""
        self.bus.publish(T.CANCEL, m.Cancel(id=goal_id))

    async def estop(self, engage: bool = True) -> None:
        """Engage (or release) the emergency stop."""
        self.bus.publish(T.ESTOP, m.Estop(engage=engage))

