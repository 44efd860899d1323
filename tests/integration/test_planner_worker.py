"""The planner node plans in a worker thread: the loop keeps serving while a plan runs, the newest
request wins, map updates are applied between plans in order, and the core is only ever touched
from the worker. Checked by the order of events, over a real zenoh session on 127.0.0.1."""
from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.grid import empty
from navd.nodes.planner_node import PlannerNode
from navd.planner import PathPlanner
from navd.robot import RobotGeometry

pytestmark = pytest.mark.timeout(120)


class SlowCore(PathPlanner):
    """A core whose first plan blocks until the test lets it go, and which records who called it."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.entered = threading.Event()
        self.release = threading.Event()
        self.calls: list[str] = []
        self.threads: set[int] = set()

    def plan(self, goal_id, start_xy, goal_xy, reason="requested"):
        self.threads.add(threading.get_ident())
        self.calls.append(f"plan {goal_id}")
        if not self.entered.is_set():
            self.entered.set()
            assert self.release.wait(30), "the test never released the plan"
        return super().plan(goal_id, start_xy, goal_xy, reason)

    def apply_objects(self, added, removed, version=None, stamp=None):
        self.threads.add(threading.get_ident())
        self.calls.append(f"update {len(added)}")
        return super().apply_objects(added, removed, version, stamp)


async def until(pred, what: str, tries: int = 500) -> None:
    for _ in range(tries):
        if pred():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"not within {tries} polls: {what}")


def request(stamp: float, goal: tuple[float, float], gid: str = "g") -> m.PlanRequest:
    return m.PlanRequest(stamp=stamp, goal_id=gid, start_x=0.5, start_y=0.5, start_theta=0.0,
                         goal_x=goal[0], goal_y=goal[1], reason="goal")


@pytest.fixture
async def node():
    bus = await Bus.open("pw", mode="peer", listen=[loopback_endpoint()])
    core = SlowCore(empty(4.0, 4.0, 0.05), geometry=RobotGeometry(radius=0.2, safety=0.0))
    pn = PlannerNode(bus, core, map_rate_hz=50.0)
    started = asyncio.Event()
    task = asyncio.create_task(pn.run(started))
    await started.wait()
    try:
        yield bus, pn, core
    finally:
        core.release.set()
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await bus.close()


async def test_the_loop_keeps_serving_while_a_plan_runs(node):
    bus, pn, core = node
    paths = bus.subscribe(T.PATH)
    progress = bus.subscribe(T.PLANNER_PROGRESS)
    await asyncio.sleep(0.2)                      # let the subscriptions meet
    bus.publish(T.PLAN_REQUEST, request(1.0, (3.5, 3.5)))
    await until(core.entered.is_set, "the first plan starts")

    # The plan is blocked in the worker. The loop must still run: pings, a map query's queueing,
    # and the node taking in a map update and two newer requests.
    pings = 0
    for _ in range(20):
        await asyncio.sleep(0)
        pings += 1
    bus.publish(T.MAP_UPDATE, m.MapUpdate(stamp=1.05, added=[(40, 40), (40, 41)]))
    bus.publish(T.PLAN_REQUEST, request(1.1, (3.5, 0.5)))
    bus.publish(T.PLAN_REQUEST, request(1.2, (0.5, 3.5)))
    await until(lambda: len(pn._updates) == 1 and pn.superseded == 1, "the node takes in its inputs")
    assert pings == 20 and not core.release.is_set()
    assert core.calls == ["plan g"]               # nothing else touched the core meanwhile
    assert pn.pending() == 3                      # the running plan, one update, the newest request

    core.release.set()
    await until(lambda: pn.request_stamp == 1.2, "the newest request is planned")
    got = [await paths.next(timeout=10)]          # (it crosses zenoh: not there at once on a busy machine)
    await asyncio.sleep(0.3)
    got += paths.drain()                          # and nothing after it
    # The blocked plan's result is stale (newer requests came): dropped. The middle request was
    # superseded before it started. The update went in before the newest plan.
    assert [(p.status, p.waypoints[-1]) for p in got] == [("ok", (0.5, 3.5))]
    assert core.calls == ["plan g", "update 2", "plan g"]
    assert pn.dropped == 1 and pn.superseded == 1
    assert pn.paths == 1
    last = await progress.until(lambda: getattr(progress.latest(), "request_stamp", None) == 1.2, 5.0)
    assert last.map_stamp == 1.05 and last.paths == 1 and last.pending == 0

    snap = await bus.query(T.MAP, timeout=5.0)    # answered from the worker, with the update in
    layers = np.frombuffer(snap.layers, dtype=np.uint8).reshape(snap.height, snap.width)
    assert layers[40, 40] == 3
    assert len(core.threads) == 1 and threading.get_ident() not in core.threads


async def test_bad_map_update_is_reported_and_the_worker_goes_on(node):
    bus, pn, core = node
    core.entered.set()                            # no blocking in this test
    errors = bus.subscribe(T.ERRORS)
    paths = bus.subscribe(T.PATH)
    await asyncio.sleep(0.2)
    bus.publish(T.MAP_UPDATE, m.MapUpdate(stamp=1.0, version=7, added=[(1, 1)]))   # unknown geometry
    err = await errors.next(timeout=10)
    assert err.source == "map_update" and "geometry" in err.detail and err.kind == "ValueError"   # at the boundary
    bus.publish(T.PLAN_REQUEST, request(2.0, (3.5, 3.5)))
    p = await paths.next(timeout=10)
    assert p.status == "ok"
