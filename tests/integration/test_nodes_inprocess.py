"""Nodes in process on one loopback zenoh session: the mapper and planner nodes as the daemon builds
them (navd.app's cores), fed scans and odometry the way a driver would, read back over the bus.

The mapper tells the planner which learned objects became static (map_update.static, about once a
second of scan time); the planner draws them as layer 5 of the map snapshot. No in-process call
between the two nodes carries it.
"""
from __future__ import annotations

import asyncio
import math

import numpy as np

from navd import mapper
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.grid import empty
from navd.nodes.mapper_node import MapperNode
from navd.nodes.planner_node import PlannerNode
from navd.planner import PathPlanner
from navd.scanfilter import wall_snap

ANGLES = np.radians(np.linspace(-90.0, 90.0, 181))


def box_scan(pose, box) -> list[float]:
    """Ranges from `pose` to an axis-aligned box (x0, y0, x1, y1): a small exact ray cast."""
    x0, y0, x1, y1 = box
    out = []
    for a in pose[2] + ANGLES:
        c, s = math.cos(a), math.sin(a)
        best = 8.0
        lx = sorted(((x0 - pose[0]) / c, (x1 - pose[0]) / c)) if abs(c) > 1e-12 else [-math.inf, math.inf]
        ly = sorted(((y0 - pose[1]) / s, (y1 - pose[1]) / s)) if abs(s) > 1e-12 else [-math.inf, math.inf]
        enter, leave = max(lx[0], ly[0]), min(lx[1], ly[1])
        if 0 < enter <= leave:
            best = min(best, enter)
        out.append(best)
    return out


async def test_static_objects_reach_the_planners_map_by_message():
    ep = loopback_endpoint()
    bus = await Bus.open("r1", listen=[ep])
    client = await Bus.open("r1", connect=[ep])
    try:
        prior = empty(6.0, 6.0, 0.05)
        core = PathPlanner(prior)
        cfg = mapper.MapperConfig.simulation(static_threshold=14.0)   # full count (2 x threshold), as shipped
        om = mapper.ObjectMapper(prior.shape, prior.resolution, prior.origin, wall_snap(core.cspace.walls), cfg)
        nodes = [PlannerNode(bus, core, map_rate_hz=5.0), MapperNode(bus, om)]
        async with asyncio.TaskGroup() as tg:
            tasks = []
            for n in nodes:
                started = asyncio.Event()
                tasks.append(tg.create_task(n.run(started)))
                await started.wait()
            updates = client.subscribe(T.MAP_UPDATE, latest_only=False)
            await asyncio.sleep(0.3)
            pose = (1.0, 3.0, 0.0)
            ranges = box_scan(pose, (2.0, 2.8, 2.4, 3.2))
            assert abs(min(ranges) - 1.0) < 1e-9
            odom, scan = client.publisher(T.ODOM), client.publisher(T.SCAN)
            static_said: list = []
            for k in range(80):                        # 8 s of scans at 10 Hz: counts reach the cap
                t = 0.1 * (k + 1)
                odom.put(m.Odom(stamp=t, x=pose[0], y=pose[1], theta=pose[2]))
                await asyncio.sleep(0.01)
                scan.put(m.Scan(stamp=t, angle_min=float(ANGLES[0]), angle_increment=float(ANGLES[1] - ANGLES[0]),
                                range_max=8.0, ranges=ranges))
                await asyncio.sleep(0.03)
                static_said += [c for u in updates.drain() for c in u.static]
            assert static_said, "the mapper never said an object became static"
            assert om.static_mask().any()
            # the planner's snapshot, over the bus: the static cells are layer 5
            snap = None
            for _ in range(50):
                snap = await client.query(T.MAP, timeout=2.0)
                if snap is not None and 5 in np.frombuffer(snap.layers, np.uint8):
                    break
                await asyncio.sleep(0.1)
            assert snap is not None
            layers = np.frombuffer(snap.layers, np.uint8).reshape(snap.height, snap.width)
            static_cells = set(map(tuple, np.argwhere(layers == 5).tolist()))
            assert static_cells == set(map(tuple, np.argwhere(om.static_mask()).tolist()))
            assert set(map(tuple, static_said)) >= static_cells
            for t in tasks:
                t.cancel()
    except* asyncio.CancelledError:
        pass
    finally:
        await client.close()
        await bus.close()


async def test_a_quiet_map_still_sends_an_update_every_half_second_of_scan_time():
    """Nothing changes (no returns): the mapper sends an empty update each 0.5 s of scan time, so
    the planner's time goes on (a hold for a walker ends when due, navd.planner)."""
    ep = loopback_endpoint()
    bus = await Bus.open("r1", listen=[ep])
    client = await Bus.open("r1", connect=[ep])
    try:
        prior = empty(6.0, 6.0, 0.05)
        om = mapper.ObjectMapper(prior.shape, prior.resolution, prior.origin, np.zeros(prior.shape, bool),
                                 mapper.MapperConfig.simulation())
        node = MapperNode(bus, om)
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            task = tg.create_task(node.run(started))
            await started.wait()
            updates = client.subscribe(T.MAP_UPDATE, latest_only=False)
            await asyncio.sleep(0.3)
            odom, scan = client.publisher(T.ODOM), client.publisher(T.SCAN)
            got: list = []
            for k in range(31):                        # 3 s of scan time
                t = 0.1 * (k + 1)
                odom.put(m.Odom(stamp=t, x=3.0, y=3.0, theta=0.0))
                await asyncio.sleep(0.01)
                scan.put(m.Scan(stamp=t, angle_min=float(ANGLES[0]), angle_increment=float(ANGLES[1] - ANGLES[0]),
                                range_max=8.0, ranges=[8.0] * len(ANGLES)))
                await asyncio.sleep(0.03)
                got += updates.drain()
            await asyncio.sleep(0.2)
            got += updates.drain()
            assert all(not (u.added or u.removed or u.static) for u in got)
            stamps = [u.stamp for u in got]
            assert len(stamps) >= 5, stamps
            assert all(0.5 - 1e-6 <= b - a <= 0.6 + 1e-6 for a, b in zip(stamps, stamps[1:])), stamps
            task.cancel()
    except* asyncio.CancelledError:
        pass
    finally:
        await client.close()
        await bus.close()


async def test_the_avoider_drops_a_scan_not_newer_than_the_one_it_drove_on():
    """A late or repeated scan (a second route, a replay 0.4 s old) would steer by what the laser saw
    before: the avoider answers each scan once, in stamp order, and says the late one on errors. A
    source whose clock went back further than LATE_SCAN_S (a restarted simulator) is driven on."""
    from navd import fuzzy
    from navd.local import LocalControl
    from navd.nodes.avoider_node import AvoiderNode

    ep = loopback_endpoint()
    bus = await Bus.open("r1", listen=[ep])
    client = await Bus.open("r1", connect=[ep])
    answered: list[float] = []

    async def sink(a, odom, problem):
        answered.append(a.stamp)

    told: list[tuple[float, float]] = []
    try:
        node = AvoiderNode(bus, LocalControl(fuzzy.Avoider()), sink=sink, on_late=lambda t, d: told.append((t, d)))
        errors = client.subscribe(T.ERRORS, latest_only=False)
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            task = tg.create_task(node.run(started))
            await started.wait()
            await asyncio.sleep(0.3)
            odom, scan = client.publisher(T.ODOM), client.publisher(T.SCAN)
            ranges = [8.0] * len(ANGLES)
            # 0.8 late, 1.2 again (the same readings), 1.3 with new readings (a clock standing
            # still: driven on), then a restart
            for t, r in ((1.0, 8.0), (1.1, 8.0), (1.2, 8.0), (0.8, 8.0), (1.2, 8.0), (1.3, 8.0), (1.3, 7.5),
                         (0.05, 8.0), (0.15, 8.0)):
                odom.put(m.Odom(stamp=t, x=1.0, y=1.0, theta=0.0))
                scan.put(m.Scan(stamp=t, angle_min=float(ANGLES[0]),
                                angle_increment=float(ANGLES[1] - ANGLES[0]), range_max=8.0, ranges=[r] * len(ranges)))
                await asyncio.sleep(0.1)
            for _ in range(20):
                if len(answered) >= 7:
                    break
                await asyncio.sleep(0.05)
            task.cancel()
        assert answered == [1.0, 1.1, 1.2, 1.3, 1.3, 0.05, 0.15]
        assert node.late_scans == 2 and told == [(0.8, 1.2), (1.2, 1.2)]
        said = [e for e in errors.drain() if e.kind == "late"]
        assert said and "t=0.800 is not newer than the scan t=1.200" in said[0].detail
    finally:
        await client.close()
        await bus.close()
