"""Fail safe, against a running daemon over zenoh on 127.0.0.1: odometry that stops while the laser
goes on (the daemon must not drive on a frozen pose: a fault stops the robot, and clears when
odometry comes back); scan stamps that stand still; e-stop requests that are not clearly a release
engage; a target or path put by another session does not reach the controller."""
from __future__ import annotations

import asyncio
import json
import time

import msgspec
import pytest
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, zenoh_config
from navd.grid import load_map_yaml
from services.sim.service import WorldSpec, build_world
from tests.integration.rig import MAPS, daemon_rig, wait_state

pytestmark = pytest.mark.timeout(240)


class Robot:
    """The drivers' stand-in: a simulated robot in the open room publishing odometry and a scan at
    10 Hz real time, driven by the daemon's commands. `odom_on` / `frozen` (a stamp) alter what goes out."""

    def __init__(self, bus: Bus) -> None:
        g = load_map_yaml(MAPS / "open_room.yaml")
        self.world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                           start=(2.0, 5.0, 0.0), seed=1))
        self.angles = self.world.laser_angles("r1")
        self.odom_pub, self.scan_pub = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
        self.cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
        self.cmd = m.CmdVel(stamp=0.0, v=0.0, w=0.0)
        self.odom_on = True
        self.frozen: float | None = None
        self.replay = False                 # send the last scan (and odometry) again, unchanged
        self._last: tuple[m.Odom, m.Scan] | None = None

    @property
    def x(self) -> float:
        return self.world.true_pose("r1").x

    async def step(self) -> float:
        """One scan period; returns the stamp sent."""
        w = self.world
        t = w.time if self.frozen is None else self.frozen
        pose, v, om = w.odom("r1")
        odom = m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=om)
        scan = m.Scan(stamp=t, angle_min=float(self.angles[0]), angle_increment=float(self.angles[1] - self.angles[0]),
                      range_max=8.0, ranges=w.scan("r1").tolist())
        if self.replay and self._last is not None:
            odom, scan = self._last
        self._last = (odom, scan)
        if self.odom_on:
            self.odom_pub.put(odom)
        self.scan_pub.put(scan)
        await asyncio.sleep(0.1)
        for c in self.cmds.drain():
            self.cmd = c
        w.set_command("r1", self.cmd.v, self.cmd.w)
        w.step(0.1)
        return t

    async def set_off(self, bus: Bus, to_x: float = 2.6) -> None:
        """A goal across the room; back once the robot has driven past `to_x`."""
        for _ in range(10):
            await self.step()
        bus.publish(T.GOAL, m.Goal(id="g1", x=8.0, y=5.0))
        end = time.monotonic() + 60
        while self.x < to_x and time.monotonic() < end:
            await self.step()
        assert self.x >= to_x, "the robot never set off"


async def test_odometry_that_stops_while_scans_go_on_is_a_fault_that_stops_the_robot(tmp_path):
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        robot = Robot(bus)
        states = bus.subscribe(T.STATE, latest_only=False)
        await robot.set_off(bus)
        robot.odom_on = False
        stopped = time.monotonic()
        faulted = None
        while time.monotonic() - stopped < 6.0:
            await robot.step()
            for st in states.drain():
                if st.fault and "odometry" in st.fault and faulted is None:
                    faulted = time.monotonic() - stopped
        assert faulted is not None and faulted < 4.0, f"no odometry fault ({faulted})"
        assert robot.cmd.v == 0.0 and robot.cmd.w == 0.0, robot.cmd   # stopped, not driving on a frozen pose
        x_then = robot.x
        for _ in range(10):
            await robot.step()
        assert abs(robot.x - x_then) < 0.02                            # and it stays stopped
        robot.odom_on = True                                            # the base is back: the fault clears
        for _ in range(10):
            await robot.step()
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


@pytest.mark.parametrize("replay", [False, True], ids=["new_readings", "one_scan_replayed"])
async def test_scan_stamps_that_stand_still_are_a_fault_and_the_goal_still_ends(tmp_path, replay):
    """A sensor clock stuck at one value: the daemon's time would stand still with it (no deadline,
    no fault grace would ever run out). The robot is stopped, and the goal ends `fault`, saying the
    clock: with new readings under the stuck stamp (driven on until the frozen-clock watch stops the
    robot), and with one scan sent again and again (each dropped as a repeat: the laser is not silent,
    its scans are not new)."""
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        robot = Robot(bus)
        results = bus.subscribe(T.GOAL_RESULT, latest_only=False)
        await robot.set_off(bus)
        robot.frozen = robot.world.time                                 # the clock sticks from here on
        robot.replay = replay
        got: list = []
        for _ in range(300):                                            # 30 s at most
            await robot.step()
            got = [r for r in results.drain() if r.goal_id == "g1"]
            if got:
                break
        assert got and got[0].outcome == "fault" and "scan clock" in got[0].reason, got
        assert robot.cmd.v == 0.0


async def test_a_target_or_path_put_by_another_session_does_not_reach_the_controller(tmp_path):
    """The target and the path are the daemon's own (in process): a plain zenoh session's put of them,
    with access control off, neither switches the trajectory controller off nor steers it."""
    async with daemon_rig(tmp_path, bus={"acl": {"enabled": False}}) as (ep, bus, procs):
        plain = zenoh.open(zenoh_config("client", [], [ep]))
        try:
            robot = Robot(bus)
            answers = bus.subscribe(T.AVOIDANCE, latest_only=False)
            await robot.set_off(bus)
            for _ in range(100):                                        # until the controller drives
                got = answers.drain()
                if got and got[-1].active:
                    break
                await robot.step()
            t = robot.world.time
            for topic, obj in ((T.TARGET, {"stamp": t, "goal_id": "x", "x": 2.0, "y": 9.0}),
                               (T.PATH, {"stamp": t, "goal_id": "x", "status": "ok",
                                         "waypoints": [[2.0, 9.0]], "cost": 1.0})):
                plain.put(topic.key("r1"), msgspec.msgpack.encode(obj), encoding=zenoh.Encoding("application/msgpack"))
            after: list[m.Avoidance] = []
            for _ in range(100):
                await robot.step()
                after += answers.drain()
                if len(after) >= 20:
                    break
            assert len(after) >= 20 and all(a.active and a.ok for a in after), [(a.active, a.ok) for a in after]
        finally:
            plain.close()
