"""Fail safe, against a running daemon over zenoh on 127.0.0.1: odometry that stops while the laser
goes on (the daemon must not drive on a frozen pose: a fault stops the robot, and clears when
odometry comes back); e-stop requests that are not clearly a release engage."""
from __future__ import annotations

import asyncio
import json
import time

import msgspec
import pytest
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import zenoh_config
from navd.grid import load_map_yaml
from services.sim.service import WorldSpec, build_world
from tests.integration.rig import MAPS, daemon_rig, wait_state

pytestmark = pytest.mark.timeout(240)


async def test_odometry_that_stops_while_scans_go_on_is_a_fault_that_stops_the_robot(tmp_path):
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        g = load_map_yaml(MAPS / "open_room.yaml")
        world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                      start=(2.0, 5.0, 0.0), seed=1))
        angles = world.laser_angles("r1")
        odom_pub, scan_pub = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
        cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
        states = bus.subscribe(T.STATE, latest_only=False)
        cmd = m.CmdVel(stamp=0.0, v=0.0, w=0.0)
        odom_on = True

        async def step() -> None:
            nonlocal cmd
            t = world.time
            pose, v, w = world.odom("r1")
            if odom_on:
                odom_pub.put(m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=w))
            scan_pub.put(m.Scan(stamp=t, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                                range_max=8.0, ranges=world.scan("r1").tolist()))
            await asyncio.sleep(0.1)                              # 10 Hz, real time
            for c in cmds.drain():
                cmd = c
            world.set_command("r1", cmd.v, cmd.w)
            world.step(0.1)

        for _ in range(10):
            await step()
        bus.publish(T.GOAL, m.Goal(id="g1", x=8.0, y=5.0))
        end = time.monotonic() + 60
        while world.true_pose("r1").x < 2.6 and time.monotonic() < end:
            await step()
        assert world.true_pose("r1").x >= 2.6, "the robot never set off"
        odom_on = False
        stopped = time.monotonic()
        faulted = None
        while time.monotonic() - stopped < 6.0:
            await step()
            for st in states.drain():
                if st.fault and "odometry" in st.fault and faulted is None:
                    faulted = time.monotonic() - stopped
        assert faulted is not None and faulted < 4.0, f"no odometry fault ({faulted})"
        assert cmd.v == 0.0 and cmd.w == 0.0, cmd              # stopped, not driving on a frozen pose
        x_then = world.true_pose("r1").x
        for _ in range(10):
            await step()
        assert abs(world.true_pose("r1").x - x_then) < 0.02     # and it stays stopped
        odom_on = True                                           # the base is back: the fault clears
        for _ in range(10):
            await step()
        st = await wait_state(states, lambda s: not (s.fault and "odometry" in s.fault), 10, "fault cleared")
        assert st.fault is None or "odometry" not in st.fault


async def test_an_estop_request_that_is_not_clearly_a_release_engages(tmp_path):
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        plain = zenoh.open(zenoh_config("client", [], [ep]))     # a generic tool, as an operator may use
        states = bus.subscribe(T.STATE, latest_only=False)
        errors = bus.subscribe(T.ERRORS, latest_only=False)
        try:
            await asyncio.sleep(0.3)
            for bad in ({"engage": 1}, {"engage": "true"}, {}, {"engage": None}, {"engage": True, "why": "x"}):
                plain.put(T.ESTOP.key("r1"), json.dumps(bad), encoding=zenoh.Encoding.APPLICATION_JSON)
                await wait_state(states, lambda s: s.estop, 10, f"estop engaged by {bad}")
                plain.put(T.ESTOP.key("r1"), json.dumps({"engage": False}), encoding=zenoh.Encoding.APPLICATION_JSON)
                await wait_state(states, lambda s: not s.estop, 10, "released")
            plain.put(T.ESTOP.key("r1"), b"\xc1 garbage", encoding=zenoh.Encoding("application/msgpack"))
            await wait_state(states, lambda s: s.estop, 10, "estop engaged by garbage")
            said = [e for e in errors.drain() if e.source == "estop"]
            assert said and all("taken as Estop(engage=True)" in e.detail for e in said), said
        finally:
            plain.close()


async def test_scan_stamps_that_stand_still_are_a_fault_and_the_goal_still_ends(tmp_path):
    """A sensor clock stuck at one value: the daemon's time would stand still with it (no deadline,
    no fault grace would ever run out). The robot is stopped, and the goal ends `fault`."""
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        g = load_map_yaml(MAPS / "open_room.yaml")
        world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                      start=(2.0, 5.0, 0.0), seed=1))
        angles = world.laser_angles("r1")
        odom_pub, scan_pub = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
        cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
        results = bus.subscribe(T.GOAL_RESULT, latest_only=False)
        cmd = m.CmdVel(stamp=0.0, v=0.0, w=0.0)
        frozen: float | None = None
        for k in range(400):                                       # 40 s at most, real time
            t = world.time if frozen is None else frozen
            pose, v, w = world.odom("r1")
            odom_pub.put(m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=w))
            scan_pub.put(m.Scan(stamp=t, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                                range_max=8.0, ranges=world.scan("r1").tolist()))
            await asyncio.sleep(0.1)
            for c in cmds.drain():
                cmd = c
            world.set_command("r1", cmd.v, cmd.w)
            world.step(0.1)
            if k == 10:
                bus.publish(T.GOAL, m.Goal(id="g1", x=8.0, y=5.0))
            if frozen is None and world.true_pose("r1").x > 2.6:
                frozen = world.time                                # the clock sticks from here on
            got = [r for r in results.drain() if r.goal_id == "g1"]
            if got:
                break
        assert frozen is not None, "the robot never set off"
        assert got and got[0].outcome == "fault" and "scan clock" in got[0].reason, got
        assert cmd.v == 0.0


async def test_a_target_or_path_put_by_another_session_does_not_reach_the_controller(tmp_path):
    """The target and the path are the daemon's own (in process): a plain zenoh session's put of them,
    with access control off, neither switches the trajectory controller off nor steers it."""
    async with daemon_rig(tmp_path, bus={"acl": {"enabled": False}}) as (ep, bus, procs):
        plain = zenoh.open(zenoh_config("client", [], [ep]))
        try:
            g = load_map_yaml(MAPS / "open_room.yaml")
            world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                          start=(2.0, 5.0, 0.0), seed=1))
            angles = world.laser_angles("r1")
            odom_pub, scan_pub = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
            cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
            answers = bus.subscribe(T.AVOIDANCE, latest_only=False)
            cmd = m.CmdVel(stamp=0.0, v=0.0, w=0.0)
            forged_at = None
            after: list[m.Avoidance] = []
            for k in range(300):                                   # 30 s at most, real time
                t = world.time
                pose, v, w = world.odom("r1")
                odom_pub.put(m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=w))
                scan_pub.put(m.Scan(stamp=t, angle_min=float(angles[0]),
                                    angle_increment=float(angles[1] - angles[0]), range_max=8.0,
                                    ranges=world.scan("r1").tolist()))
                await asyncio.sleep(0.1)
                for c in cmds.drain():
                    cmd = c
                world.set_command("r1", cmd.v, cmd.w)
                world.step(0.1)
                if k == 10:
                    bus.publish(T.GOAL, m.Goal(id="g1", x=8.0, y=5.0))
                got = answers.drain()
                if forged_at is None and world.true_pose("r1").x > 2.6 and got and got[-1].active:
                    forged_at = k
                    for topic, obj in ((T.TARGET, {"stamp": t, "goal_id": "x", "x": 2.0, "y": 9.0}),
                                       (T.PATH, {"stamp": t, "goal_id": "x", "status": "ok",
                                                 "waypoints": [[2.0, 9.0]], "cost": 1.0})):
                        plain.put(topic.key("r1"), msgspec.msgpack.encode(obj),
                                  encoding=zenoh.Encoding("application/msgpack"))
                elif forged_at is not None:
                    after += got
                    if len(after) >= 20:
                        break
            assert forged_at is not None, "the robot never set off"
            assert len(after) >= 20 and all(a.active and a.ok for a in after), [(a.active, a.ok) for a in after]
        finally:
            plain.close()
