"""Attack tests (issue 8): extreme but well-formed messages, poisoned stamps, a restarted simulator and
a garbage flood against a running daemon over real zenoh on 127.0.0.1. The daemon must keep running and
still reach a goal afterwards."""
from __future__ import annotations

import asyncio
import json
import random
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from navd import bus as B
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, zenoh_config
from tests.integration import hostile as H
from tests.integration.rig import Proc, daemon_rig, start_sim, wait_alive, wait_state

pytestmark = pytest.mark.timeout(300)

MSGPACK = zenoh.Encoding("application/msgpack")
JSONENC = zenoh.Encoding.APPLICATION_JSON


@pytest.fixture
async def rig(tmp_path):
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        plain = zenoh.open(zenoh_config("client", [], [ep]))     # a plain zenoh user, as an attacker is
        try:
            yield tmp_path, ep, bus, plain, procs
        finally:
            plain.close()


def put(plain, topic: T.Topic, obj, as_json: bool = False) -> None:
    if as_json:
        plain.put(topic.key("r1"), json.dumps(obj), encoding=JSONENC)
    else:
        plain.put(topic.key("r1"), msgspec.msgpack.encode(obj), encoding=MSGPACK)


async def stats(bus: Bus) -> m.Stats:
    st = await bus.query(T.STATS, timeout=3.0)
    assert st is not None, "the stats queryable did not answer"
    return st


async def reach(bus: Bus, states, gid: str, x: float, y: float, timeout: float = 150.0) -> m.State:
    bus.publish(T.GOAL, m.Goal(id=gid, x=x, y=y))
    st = await wait_state(states, lambda s: s.goal_id == gid and s.outcome is not None, timeout, f"outcome of {gid}")
    assert st.outcome == "reached", st
    return st


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


# -- 1. the reproductions, and values that pass the schema but fail deeper --------------

async def test_reproductions_do_not_stop_the_daemon(rig):
    tmp, ep, bus, plain, procs = rig
    daemon = procs[0]
    errors = bus.subscribe(T.ERRORS)
    await asyncio.sleep(0.3)
    put(plain, T.GOAL, {"x": 1e308, "y": 1}, as_json=True)
    put(plain, T.PLAN_REQUEST, dict(stamp=1.0, goal_id="p", start_x=1.0, start_y=1.0, start_theta=0.0,
                                    goal_x=1e308, goal_y=1.0))
    for v in (float("nan"), float("inf"), float("-inf"), 1e308):
        put(plain, T.MAP_UPDATE, {"stamp": 1.0, "off_map_hits": 3, "off_map_box": [0.0, 0.0, v, 1.0]})
    put(plain, T.MAP_GEOMETRY, dict(stamp=1.0, version=1, resolution=0.05, origin_x=0.0, origin_y=0.0,
                                    width=200, height=200, grow=[-1, 0, 0, 0]))
    put(plain, T.SCAN, dict(stamp=1.0, angle_min=-1.5, angle_increment=1e308, range_max=8.0, ranges=[1.0] * 361))
    # schema-valid, but wrong deeper down: cells of a geometry the planner never had, a growth
    # by a million cells a side that does not lead to the grid it announces; both must be caught
    # at the node boundary
    put(plain, T.MAP_UPDATE, {"stamp": 1.0, "version": 7, "added": [[1, 1]]})
    put(plain, T.MAP_GEOMETRY, dict(stamp=1.0, version=1, resolution=0.05, origin_x=0.0, origin_y=0.0,
                                    width=200, height=200, grow=[10 ** 6] * 4))
    first = await errors.next(timeout=5)
    assert first.kind in ("invalid", "ValueError")
    await asyncio.sleep(1.5)
    assert daemon.alive(), daemon.text()[-3000:]
    s = await stats(bus)
    assert s.rejected["goal"]["invalid"] >= 1
    assert s.rejected["scan"]["invalid"] >= 1
    # plan requests, map updates and the map's geometry are the daemon's own (its nodes' in-process
    # subscriptions): another session's puts of them, well formed or not, are not listened to at all
    # (a forged update "removing" a learned box sent the next plan through it)
    for own in ("plan_request", "map_update", "map_geometry"):
        assert own not in s.rejected, s.rejected

    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    states = bus.subscribe(T.STATE, latest_only=False)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    # odom is a stream read at each scan (the newest sample wins): send it while the robot drives
    bus.publish(T.GOAL, m.Goal(id="after", x=3.0, y=2.0))
    try:
        await wait_state(states, lambda s: s.goal_id == "after" and s.state == "follow_path", 60, "follow_path")
    except AssertionError:
        print(daemon.text()[-6000:])
        raise
    for _ in range(30):
        put(plain, T.ODOM, dict(stamp=1.0, x=1e308, y=1.0, theta=0.0))
        await asyncio.sleep(0.02)
    st = await wait_state(states, lambda s: s.goal_id == "after" and s.outcome is not None, 150, "outcome")
    assert st.outcome == "reached", st
    s = await stats(bus)
    assert not any(own in s.rejected for own in ("plan_request", "map_update", "map_geometry")), s.rejected
    assert "Traceback" not in daemon.text()
    assert daemon.alive()
    # the same counts in `navctl status --json`
    out = await asyncio.to_thread(subprocess.run, [sys.executable, "-m", "navd.navctl", "--connect", ep,
                                                   "status", "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["stats"]["rejected"]["goal"]["invalid"] >= 1


# -- 2. poisoned stamps ------------------------------------------------------------------------

async def test_a_poisoned_stamp_neither_ends_the_goal_nor_stalls_the_next(rig):
    tmp, ep, bus, plain, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    states = bus.subscribe(T.STATE, latest_only=False)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    bus.publish(T.GOAL, m.Goal(id="g1", x=3.5, y=2.0))
    await wait_state(states, lambda s: s.goal_id == "g1" and s.state == "follow_path", 60, "follow_path")
    ranges = [8.0] * 361
    for _ in range(2):
        put(plain, T.SCAN, dict(stamp=1e12, angle_min=-1.5707963, angle_increment=0.0087266, range_max=8.0,
                                ranges=ranges))
        put(plain, T.AVOIDANCE, dict(stamp=1e12, v=0.0, w=0.0, active=False, nearest=8.0))
        await asyncio.sleep(0.05)
    st = await wait_state(states, lambda s: s.goal_id == "g1" and s.outcome is not None, 150, "outcome")
    assert st.outcome == "reached", st          # not "timeout"
    await reach(bus, states, "g2", 2.0, 3.0)   # and the next goal is not stuck in prepare_map


# -- 3. a restarted simulator: its clock starts at 0 again ----------------------------------------

async def test_a_goal_after_a_simulator_restart_moves_within_3_s(rig):
    tmp, ep, bus, plain, procs = rig
    sim = start_sim(tmp, ep, "--start", "1.0,1.0,0.0", name="sim1")
    procs.append(sim)
    states = bus.subscribe(T.STATE, latest_only=False)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    first = await reach(bus, states, "before", 3.5, 2.0)
    assert first.stamp > 5.0, "the old simulator ran long enough for its clock to matter"
    sim.stop()
    await asyncio.sleep(1.5)                     # the daemon notices the silence (scan_timeout_s = 1)
    scans = bus.subscribe(T.SCAN, latest_only=False)
    cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
    procs.append(start_sim(tmp, ep, "--start", "3.5,2.0,0.0", name="sim2"))
    scan = await scans.next(timeout=60)
    t_wall = time.monotonic()
    assert scan.stamp < first.stamp, "the new simulator's clock started again"
    bus.publish(T.GOAL, m.Goal(id="after", x=1.5, y=2.0))
    end = time.monotonic() + 60
    moving = None
    while moving is None and time.monotonic() < end:
        c = await cmds.next(timeout=max(0.05, end - time.monotonic()))
        if c.stamp >= scan.stamp and (abs(c.v) > 0.02 or abs(c.w) > 0.05):
            moving = c
    assert moving is not None, "the robot never moved after the restart"
    wall = time.monotonic() - t_wall
    print(f"first new scan at {scan.stamp:.2f} s, old clock {first.stamp:.2f} s; motion {moving.stamp - scan.stamp:.2f} s (simulated) / {wall:.2f} s (wall, indicative) "
          f"after the restarted simulator's first scan")
    assert moving.stamp - scan.stamp <= 3.0
    st = await wait_state(states, lambda s: s.goal_id == "after" and s.outcome is not None, 150, "outcome")
    assert st.outcome == "reached", st
    s = await stats(bus)
    assert s.clock_rebases.get("navigator/scan", 0) >= 1


# -- 4. schema-shaped extremes on every topic, then a goal ----------------------------------------

N_SUITE = 2000


async def test_schema_valid_extremes_on_every_topic_then_a_goal_is_reached(rig):
    tmp, ep, bus, plain, procs = rig
    daemon = procs[0]
    suite = H.schema_suite(per_topic=N_SUITE // len(H.ATTACKED) + 1, seed=8)[:N_SUITE]
    faulty_devices = set()
    for i, (topic, data, enc) in enumerate(suite):
        plain.put(topic.key("r1"), data, encoding=zenoh.Encoding(enc))
        if topic is T.DEVICE:
            try:
                d = B.decode(T.DEVICE, data, enc)
                if not d.ok:
                    faulty_devices.add(d.device)
            except B.DecodeError:
                pass
        if i % 50 == 49:
            await asyncio.sleep(0.02)            # bounded rate: an attack, not a load test
        if i % 500 == 499:
            assert daemon.alive(), daemon.text()[-4000:]
    await asyncio.sleep(2.0)
    assert daemon.alive(), daemon.text()[-4000:]
    s = await stats(bus)
    print("rejected:", s.rejected)
    # the daemon subscribes to about half the topics, and reads streams at the newest sample only
    assert sum(sum(k.values()) for k in s.rejected.values()) > N_SUITE // 5

    # well-formed commands among them are obeyed (estop, device faults): undo them as an operator would
    bus.publish(T.CANCEL, m.Cancel())
    bus.publish(T.ESTOP, m.Estop(engage=False))
    for d in faulty_devices:
        bus.publish(T.DEVICE, m.DeviceStatus(stamp=0.0, device=d, ok=True))
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    states = bus.subscribe(T.STATE, latest_only=False)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.5)
    await reach(bus, states, "after-attack", 3.0, 2.0)
    assert daemon.alive()


# -- 5. garbage flood: memory stays bounded --------------------------------------------------------

async def flood(plain, n: int, seed: int) -> None:
    rng = random.Random(seed)
    topics = [t for t in T.ALL if t is not T.STATS]
    for i in range(n):
        t = topics[i % len(topics)]
        plain.put(t.key("r1"), H.garbage(rng), encoding=MSGPACK if rng.random() < 0.7 else JSONENC)
        if i % 100 == 99:
            await asyncio.sleep(0.01)


async def settle(bus: Bus, total: int, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = await stats(bus)
        # streams keep only their newest sample, so not every payload is seen: wait until it is quiet
        n1 = sum(sum(k.values()) for k in s.rejected.values())
        await asyncio.sleep(0.5)
        s = await stats(bus)
        if sum(sum(k.values()) for k in s.rejected.values()) == n1:
            return


async def test_garbage_flood_keeps_memory_bounded(rig):
    tmp, ep, bus, plain, procs = rig
    daemon: Proc = procs[0]
    await flood(plain, 1000, seed=1)            # first-use allocations (decoders, log records)
    await settle(bus, 1000)
    before = rss_kb(daemon.p.pid)
    await flood(plain, 10_000, seed=2)
    await settle(bus, 11_000)
    after = rss_kb(daemon.p.pid)
    print(f"daemon RSS {before / 1024:.1f} MB -> {after / 1024:.1f} MB after 10 000 garbage payloads")
    assert daemon.alive()
    assert after - before <= 20 * 1024, (before, after)
