"""The real P2OS and LMS200 drivers against the simulator's byte-level devices on ptys.

Every wait is bounded (``until``); nothing asserts on how long something took, only on what
happened and in which order.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from drivers.lms200.driver import LMS200Config, LMS200Driver
from drivers.lms200 import telegrams as tg
from drivers.p2os.driver import P2OSConfig, P2OSDriver
from drivers.p2os.packets import Cmd, Command
from services.sim.devices import FunctionLaser, KinematicBody, SimulatedLMS200, SimulatedPioneer

pytestmark = pytest.mark.timeout(30)


async def until(pred, timeout: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


class Recorder:
    def __init__(self) -> None:
        self.odom = []
        self.scans = []
        self.faults = []
        self.info = []

    def on_odom(self, o) -> None:
        self.odom.append(o)

    def on_scan(self, ranges, angle_min, inc, range_max, stamp) -> None:
        self.scans.append((ranges, angle_min, inc, range_max, stamp))

    def on_fault(self, code, detail, active) -> None:
        self.faults.append((code, active))

    def on_info(self, info) -> None:
        self.info.append(info)

    def active(self, code: str) -> bool:
        return (code, True) in self.faults

    def cleared(self, code: str) -> bool:
        return (code, False) in self.faults


class Base:
    """A simulated Pioneer, a driver on its pty and the task running the driver."""

    def __init__(self, tmp_path, device_kw=None, **cfg) -> None:
        self.body = KinematicBody(time.monotonic)
        self.model = cfg.pop("robot_model", "p2dx")
        kw = {"model": "p2dx" if self.model == "auto" else self.model, **(device_kw or {})}
        self.robot = SimulatedPioneer(self.body, link=tmp_path / "p2os", **kw)
        self.rec = Recorder()
        self.cfg = P2OSConfig(port=str(tmp_path / "p2os"), robot_model=self.model, **cfg)
        self.driver = P2OSDriver(self.cfg, on_odom=self.rec.on_odom, on_fault=self.rec.on_fault,
                                 on_info=self.rec.on_info)
        self.task: asyncio.Task | None = None

    async def __aenter__(self):
        await self.robot.start()
        self.task = asyncio.create_task(self.driver.run())
        await until(lambda: self.driver.connected and self.rec.odom, what="P2OS connection")
        return self

    async def __aexit__(self, *exc) -> None:
        await self.driver.close()
        if self.task is not None:
            await asyncio.wait_for(self.task, 5)
        await self.robot.close()

    def cmds(self, since: float = -math.inf) -> list[Command]:
        return self.robot.commands_since(since)

    async def drive(self, v: float, w: float, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.driver.set_command(v, w, time.monotonic())
            await asyncio.sleep(0.05)

    async def settle(self) -> None:
        """Stop and wait until the odometry reports the robot at rest, two SIPs in a row."""
        self.driver.set_command(0.0, 0.0, time.monotonic())
        await until(lambda: self.body.v == 0 and self.body.w == 0, what="robot stopped")
        n = len(self.rec.odom)
        await until(lambda: len(self.rec.odom) >= n + 2, what="fresh odometry")


# ---- P2OS -----------------------------------------------------------------------------------

async def test_p2os_handshake(tmp_path):
    async with Base(tmp_path) as b:
        info = b.rec.info[0]
        assert (info.name, info.robot_class, info.subclass) == ("navd-sim", "Pioneer", "p2dx")
        seq = [c.cmd for c in b.cmds()][:7]
        assert seq[:3] == [Cmd.SYNC0, Cmd.SYNC1, Cmd.SYNC2]
        assert seq[3:5] == [Cmd.OPEN, Cmd.SETO]
        assert Command(Cmd.ENABLE, 1) in b.cmds()
        await until(lambda: b.robot.motors_enabled and b.rec.odom[-1].motors_enabled,
                    what="motors enabled in the SIP flags")
        assert b.rec.odom[-1].battery_v == pytest.approx(12.5)
        assert not b.rec.faults


@pytest.mark.parametrize("model, use_vel2", [("p2dx", False), ("p3dx", True)])
async def test_p2os_odometry_follows_a_known_arc(tmp_path, model, use_vel2):
    async with Base(tmp_path, robot_model=model, use_vel2=use_vel2) as b:
        await b.drive(0.3, 0.4, 1.5)
        moving = [o for o in b.rec.odom if o.v > 0.1]
        await b.settle()
        # the odometry the driver publishes is the robot's true pose (within one encoder tick
        # and one heading unit), in metres and radians
        x, y, th, _, _ = b.body.odometry()
        o = b.rec.odom[-1]
        assert o.x == pytest.approx(x, abs=2e-3)
        assert o.y == pytest.approx(y, abs=2e-3)
        assert o.theta == pytest.approx(th, abs=2e-3)
        # the arc: every reported pose lies on the circle the commanded (v, w) describe
        v_cmd, w_cmd = [c[1:] for c in b.body.commands if c[1] > 0 and c[2] > 0][-1]
        r = v_cmd / w_cmd
        for p in moving:
            assert math.hypot(p.x, p.y - r) == pytest.approx(abs(r), abs=5e-3)
        assert x > 0.3 and y > 0.05  # it went forward and turned left
        # velocities converted back from the wheel speeds
        assert moving[-1].v == pytest.approx(v_cmd, abs=0.02)
        assert moving[-1].w == pytest.approx(w_cmd, abs=0.02)
        # the command as quantised on the wire: 1 mm/s and 1 deg/s (VEL, RVEL), or 20 mm/s
        # per wheel (VEL2), i.e. 0.056 rad/s in turn rate on these robots
        tol_v, tol_w = (0.011, 0.057) if use_vel2 else (0.001, 0.009)
        assert v_cmd == pytest.approx(0.3, abs=tol_v) and w_cmd == pytest.approx(0.4, abs=tol_w)


async def test_p2os_command_watchdog(tmp_path):
    async with Base(tmp_path, watchdog_s=0.5) as b:
        t_cmd = time.monotonic()
        b.driver.set_command(0.2, 0.0, t_cmd)
        await until(lambda: b.body.v > 0, what="robot moving")
        # no further commands: the driver itself must stop the robot
        await until(lambda: b.body.v == 0, timeout=3, what="watchdog stop")
        stops = [(t, c) for (t, c) in b.robot.stats.commands
                 if t > t_cmd and c == Command(Cmd.VEL, 0)]
        assert stops and stops[0][0] - t_cmd >= 0.5  # not before the watchdog period
        assert b.driver.stats.watchdog_trips == 1
        # a fresh command moves it again
        b.driver.set_command(0.2, 0.0, time.monotonic())
        await until(lambda: b.body.v > 0, what="robot moving again")


async def test_p2os_estop(tmp_path):
    async with Base(tmp_path) as b:
        await b.drive(0.2, 0.0, 0.3)
        t = time.monotonic()
        b.driver.set_estop(True)
        await until(lambda: not b.robot.motors_enabled and b.body.v == 0, what="estop")
        assert Command(Cmd.E_STOP) in b.cmds(t) and Command(Cmd.ENABLE, 0) in b.cmds(t)
        assert b.driver.set_command(0.3, 0.0, time.monotonic()) is False
        await asyncio.sleep(0.3)
        assert b.body.v == 0 and not b.robot.motors_enabled
        assert b.rec.odom[-1].motors_enabled is False
        b.driver.set_estop(False)
        await until(lambda: b.robot.motors_enabled, what="motors re-enabled")
        await asyncio.sleep(0.2)
        assert b.body.v == 0  # release does not resume the old command
        b.driver.set_command(0.2, 0.0, time.monotonic())
        await until(lambda: b.body.v > 0, what="moving after release")


async def test_p2os_unplug_and_replug(tmp_path):
    async with Base(tmp_path) as b:
        await b.drive(0.3, 0.0, 0.5)
        await b.settle()
        before = b.rec.odom[-1]
        b.robot.unplug()
        await until(lambda: b.rec.active("disconnected"), what="disconnected fault")
        assert not b.driver.connected
        # the driver keeps retrying a port whose device node is gone
        await until(lambda: b.rec.active("port_unavailable"), what="port_unavailable fault")
        b.robot.replug(power_cycle=True)
        n = len(b.rec.odom)
        await until(lambda: b.driver.connected and len(b.rec.odom) > n + 1, what="resumed")
        assert b.rec.faults[-1][1] is False  # last transition: recovered
        after = b.rec.odom[-1]
        # the power-cycled robot restarted its odometry; the driver keeps it continuous
        assert (after.x, after.y) == pytest.approx((before.x, before.y), abs=2e-3)
        await b.drive(0.2, 0.0, 0.3)
        assert b.body.v > 0


async def test_p2os_replug_without_power_cycle_resets_stale_session(tmp_path):
    async with Base(tmp_path) as b:
        b.robot.unplug()
        await until(lambda: b.rec.active("disconnected"), what="disconnected fault")
        b.robot.replug(power_cycle=False)  # the robot still thinks the old client is there
        await until(lambda: b.driver.stats.connects >= 2, what="reconnected")
        assert b.driver.stats.session_resets >= 1
        assert Command(Cmd.CLOSE) in b.cmds()


async def test_p2os_silent_device_faults_and_recovers(tmp_path):
    async with Base(tmp_path, silence_s=0.5) as b:
        b.robot.set_muted(True)
        await until(lambda: b.rec.active("silent"), what="silent fault")
        b.robot.set_muted(False)
        n = b.driver.stats.connects
        await until(lambda: b.driver.stats.connects > n and b.driver.fault is None,
                    what="recovered")


async def test_p2os_line_that_echoes_is_no_response_not_a_robot(tmp_path, caplog):
    # A TX-RX loopback (or a device that echoes) passed the handshake on its echoed SYNC2 and the
    # driver said "connected", then "silent", then "recovered", every 1.5 s
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    loop = asyncio.get_running_loop()

    def echo() -> None:
        try:
            os.write(master, os.read(master, 4096))
        except OSError:
            pass

    loop.add_reader(master, echo)
    rec = Recorder()
    d = P2OSDriver(P2OSConfig(port=os.ttyname(slave), handshake_timeout_s=0.5, reconnect_s=0.2),
                   on_odom=rec.on_odom, on_fault=rec.on_fault, on_info=rec.on_info)
    task = asyncio.create_task(d.run())
    try:
        await until(lambda: rec.active("no_response"), what="no_response fault")
        await asyncio.sleep(1.0)                 # a few more attempts
        assert d.proto.echoes >= 1 and d.stats.connects == 0 and not rec.info
        assert rec.faults == [("no_response", True)]      # no "recovered", no flapping
        assert any("echoes" in r.getMessage() for r in caplog.records)
    finally:
        await d.close()
        await asyncio.wait_for(task, 5)
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)


async def test_p2os_handshake_without_sips_stays_silent_and_never_says_recovered(tmp_path):
    # the fault clears on the first SIP of a session, not on its handshake
    body = KinematicBody(time.monotonic)
    robot = SimulatedPioneer(body, link=tmp_path / "p2os", autostream=False)
    rec = Recorder()
    d = P2OSDriver(P2OSConfig(port=str(tmp_path / "p2os"), silence_s=0.3, reconnect_s=0.1),
                   on_odom=rec.on_odom, on_fault=rec.on_fault, on_info=rec.on_info)
    await robot.start()
    task = asyncio.create_task(d.run())
    try:
        await until(lambda: d.stats.connects >= 3, what="three handshakes")
        assert rec.faults == [("silent", True)] and not rec.odom
        robot.autostream = True                  # the robot starts streaming
        await until(lambda: rec.odom and d.fault is None, what="recovered on the first SIP")
        assert rec.faults == [("silent", True), ("silent", False)]
    finally:
        await d.close()
        await asyncio.wait_for(task, 5)
        await robot.close()


async def test_p2os_garbage_is_resynchronised_and_counted(tmp_path):
    async with Base(tmp_path) as b:
        stats = b.driver.decoder_stats
        g0, e0 = stats.garbage_bytes, stats.errors()
        n = len(b.rec.odom)
        b.robot.inject(b"\x13\x37\xfa\xfb\x20garbage\xfa\xfb\x05\x01\x02\x03\x04\x05" * 3)
        await until(lambda: len(b.rec.odom) > n + 3, what="odometry after garbage")
        assert stats.garbage_bytes > g0 and stats.errors() > e0
        assert not b.rec.faults and b.driver.connected


async def test_p2os_close_stops_and_disables_motors(tmp_path):
    b = Base(tmp_path)
    await b.__aenter__()
    try:
        await b.drive(0.3, 0.2, 0.3)
        t = time.monotonic()
        await b.driver.close()
        await asyncio.wait_for(b.task, 5)
        await until(lambda: Command(Cmd.CLOSE) in b.cmds(t), what="CLOSE at the robot")
        tail = b.cmds(t)
        assert tail[-4:] == [Command(Cmd.VEL, 0), Command(Cmd.RVEL, 0), Command(Cmd.ENABLE, 0),
                             Command(Cmd.CLOSE)]
        assert b.body.v == 0 and b.body.w == 0 and not b.robot.motors_enabled
        assert b.robot.state == "wait_sync0"
    finally:
        await b.robot.close()


async def test_p2os_cancellation_stops_the_motors(tmp_path):
    b = Base(tmp_path)
    await b.__aenter__()
    try:
        await b.drive(0.3, 0.0, 0.3)
        b.task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await b.task
        await until(lambda: b.cmds() and b.cmds()[-1] == Command(Cmd.CLOSE), what="CLOSE")
        assert b.body.v == 0 and not b.robot.motors_enabled
        assert b.cmds()[-4:-1] == [Command(Cmd.VEL, 0), Command(Cmd.RVEL, 0),
                                   Command(Cmd.ENABLE, 0)]
    finally:
        await b.robot.close()


# ---- issue 8: the drivers' findings, shown by the pty devices ---------------------------------

async def test_p2os_factors_come_from_the_sync2_reply(tmp_path, caplog):
    # a P3-DX SH (DistConvFactor 1.0) with the default robot_model = "auto"
    async with Base(tmp_path, robot_model="auto",
                    device_kw={"model": "p3dx-sh", "subclass": "P3DX-SH"}) as b:
        assert b.rec.info[0].model == "p3dx-sh" and b.rec.info[0].subclass == "P3DX-SH"
        await b.drive(0.4, 0.0, 1.5)
        await b.settle()
        x = b.body.odometry()[0]
        assert x > 0.4
        assert b.rec.odom[-1].x == pytest.approx(x, abs=2e-3)  # P2DX factors: 16 % short
    assert "warning" not in {r.levelname.lower() for r in caplog.records
                             if r.name.startswith("navd.drivers.p2os")}


async def test_p2os_configured_model_overrides_with_a_warning(tmp_path, caplog):
    async with Base(tmp_path, robot_model="p2dx",
                    device_kw={"model": "p3dx-sh", "subclass": "P3DX-SH"}) as b:
        await b.drive(0.4, 0.0, 1.0)
        await b.settle()
        x = b.body.odometry()[0]
        assert b.rec.info[0].model == "p2dx"
        assert b.rec.odom[-1].x == pytest.approx(0.84 * x, abs=3e-3)  # as configured
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("P3DX-SH" in w and "robot_model = 'p2dx'" in w for w in warned), warned


async def test_p2os_sip_sent_before_seto_is_not_published(tmp_path):
    b = Base(tmp_path, device_kw={"model": "p3dx-sh", "stale_sips_after_seto": 1},
             robot_model="p3dx-sh")
    await b.robot.start()
    # the robot was pushed since power-on: its counters say (0.3, -0.2, 2.901 rad) until SETO
    b.body.x, b.body.y, b.body.theta = 0.3, -0.2, 2.901
    jumps = []
    b.driver.on_odom_jump = lambda d, dth: jumps.append(d)
    b.task = asyncio.create_task(b.driver.run())
    try:
        await until(lambda: b.driver.connected and len(b.rec.odom) >= 3, what="odometry")
        assert b.driver.stats.odometry_jumps == 1  # the SIP after SETO, 0.36 m away
        assert jumps == [pytest.approx(math.hypot(0.3, 0.2), abs=2e-3)]
        for o in b.rec.odom:
            assert (o.x, o.y, o.theta) == (pytest.approx(0.0, abs=2e-3),
                                           pytest.approx(0.0, abs=2e-3),
                                           pytest.approx(0.0, abs=2e-3))
        await b.drive(0.2, 0.0, 0.5)
        await b.settle()
        x, y, _, _, _ = b.body.odometry()
        # the SETO frame: x along the heading the robot had then
        assert b.rec.odom[-1].x == pytest.approx(math.hypot(x - 0.3, y + 0.2), abs=3e-3)
        assert b.rec.odom[-1].y == pytest.approx(0.0, abs=3e-3)
    finally:
        await b.__aexit__(None, None, None)


STOP_TAIL = [Command(Cmd.VEL, 0), Command(Cmd.RVEL, 0), Command(Cmd.ENABLE, 0), Command(Cmd.CLOSE)]


async def test_p2os_cancellation_that_meets_a_finished_wait_still_stops_and_closes(tmp_path):
    """CPython issue 86296: on 3.11, a wait_for whose inner wait completes in the same loop step
    as the cancellation returns normally, and the driver loop ran on. Wake the link and cancel
    at once, a few times over, each time on a fresh session."""
    b = Base(tmp_path)
    await b.robot.start()
    try:
        for i in range(4):
            b.task = asyncio.create_task(b.driver.run())
            await until(lambda: b.driver.connected and b.robot.motors_enabled, what="connected")
            b.driver.set_command(0.2, 0.1, time.monotonic())
            await until(lambda: b.body.v > 0, what="moving")
            t = time.monotonic()
            b.driver._link.wake()  # the receive's wait completes ...
            b.task.cancel()  # ... in the same step as the cancellation
            done, _ = await asyncio.wait({b.task}, timeout=3.0)
            assert done, f"run() swallowed the cancellation (round {i})"
            assert b.task.cancelled()
            # the tail is written when the task is cancelled; the pty device reads it a moment later
            await until(lambda: b.cmds(t)[-4:] == STOP_TAIL and not b.robot.motors_enabled, what="the stop tail")  # noqa: B023 - awaited here
            assert b.body.v == 0 and not b.robot.motors_enabled and b.robot.state == "wait_sync0"
    finally:
        if b.task is not None and not b.task.done():
            b.task.cancel()
        await b.robot.close()


async def test_lms_cancellation_that_meets_a_finished_wait_parks_the_laser(tmp_path):
    lz = Laser(tmp_path)
    await lz.device.start()
    try:
        for i in range(4):
            lz.task = asyncio.create_task(lz.driver.run())
            await until(lambda: lz.driver.streaming and lz.device.streaming, what="streaming")
            await lz.scans(1)
            assert lz.device.baud == 38400
            lz.driver._link.wake()
            lz.task.cancel()
            done, _ = await asyncio.wait({lz.task}, timeout=3.0)
            assert done, f"run() swallowed the cancellation (round {i})"
            assert (lz.device.mode, lz.device.baud) == (tg.Mode.REQUEST_ONLY, 9600)
    finally:
        if lz.task is not None and not lz.task.done():
            lz.task.cancel()
        await lz.device.close()


async def test_lms_left_in_request_mode_at_9600_after_close(tmp_path):
    async with Laser(tmp_path) as lz:
        await lz.scans(2)
        assert lz.device.streaming and lz.device.baud == 38400
        t = time.monotonic()
        await lz.driver.close()
        async with asyncio.timeout(5):
            await lz.task
        lz.task = None
        # sicktoolbox's order: stop the stream, then the rate back to the power-up 9600
        sent = [(c, d) for (rt, c, d) in lz.device.stats.requests if rt >= t]
        assert sent == [(0x20, b"\x25"), (0x20, b"\x42")]
        assert (lz.device.mode, lz.device.baud) == (tg.Mode.REQUEST_ONLY, 9600)
        # the next program finds it at once at 9600, without a power cycle
        garbled = lz.device.garbled_rx
        rec = Recorder()
        driver = LMS200Driver(LMS200Config(port=lz.cfg.port, baud=38400), on_scan=rec.on_scan)
        task = asyncio.create_task(driver.run())
        try:
            await until(lambda: len(rec.scans) >= 1, what="scans from the next driver")
            assert lz.device.garbled_rx == garbled  # its first probe at 9600 was understood
        finally:
            await driver.close()
            async with asyncio.timeout(5):
                await task


# ---- LMS200 ---------------------------------------------------------------------------------

def ramp(angles: np.ndarray) -> np.ndarray:
    return 2.0 + angles  # range encodes the beam angle: 0.43 m at the right, 3.57 m at the left


class Laser:
    def __init__(self, tmp_path, device_kw=None, **cfg) -> None:
        self.device = SimulatedLMS200(FunctionLaser(ramp), link=tmp_path / "lms",
                                      **(device_kw or {}))
        self.rec = Recorder()
        self.cfg = LMS200Config(port=str(tmp_path / "lms"), **cfg)
        self.driver = LMS200Driver(self.cfg, on_scan=self.rec.on_scan,
                                   on_fault=self.rec.on_fault, on_info=self.rec.on_info)
        self.task: asyncio.Task | None = None

    async def __aenter__(self):
        await self.device.start()
        self.task = asyncio.create_task(self.driver.run())
        return self

    async def __aexit__(self, *exc) -> None:
        await self.driver.close()
        if self.task is not None:
            await asyncio.wait_for(self.task, 5)
        await self.device.close()

    async def scans(self, k: int, timeout: float = 5.0) -> None:
        n = len(self.rec.scans)
        await until(lambda: len(self.rec.scans) >= n + k, timeout, what=f"{k} scans")


@pytest.mark.parametrize("angle, res, n", [(180, 0.5, 361), (180, 1.0, 181), (100, 0.25, 401)])
async def test_lms_start_up_and_scan_angles(tmp_path, angle, res, n):
    async with Laser(tmp_path, angle_range_deg=angle, resolution_deg=res) as lz:
        await lz.scans(2)
        ranges, amin, inc, rmax, _ = lz.rec.scans[-1]
        assert ranges.shape == (n,)
        assert amin == pytest.approx(-math.radians(angle / 2))
        assert inc == pytest.approx(math.radians(res))
        angles = amin + inc * np.arange(n)
        # 0 straight ahead, CCW positive: each beam's range is what the world put at its angle
        np.testing.assert_allclose(ranges, ramp(angles), atol=1e-3)
        assert rmax == pytest.approx(8.183)
        info = lz.rec.info[-1]
        assert info.baud == 38400 and info.units_rewritten  # the sim ships in cm
        assert lz.device.baud == 38400 and lz.device.units == tg.UNITS_MM
        assert not lz.rec.faults


async def test_lms_found_streaming_at_another_rate(tmp_path):
    lz = Laser(tmp_path, baud=500000)
    await lz.__aenter__()
    try:
        await lz.scans(1)
        await lz.driver.close()
        await asyncio.wait_for(lz.task, 5)
        # a clean exit parks the laser at 9600, in request mode ...
        assert (lz.device.baud, lz.device.mode) == (9600, tg.Mode.REQUEST_ONLY)
        # ... a crashed client (kill -9) leaves it streaming at its rate, kept with power
        lz.device.baud = 500000
        lz.device.mode = tg.Mode.CONTINUOUS_ALL
        rec = Recorder()
        driver = LMS200Driver(LMS200Config(port=lz.cfg.port, baud=38400), on_scan=rec.on_scan,
                              on_fault=rec.on_fault, on_info=rec.on_info)
        task = asyncio.create_task(driver.run())
        try:
            await until(lambda: len(rec.scans) >= 2, what="scans from the second driver")
            assert lz.device.baud == 38400 and lz.device.stats.baud_changes == 3  # +1: parking
            assert lz.device.garbled_rx > 0  # the 9600 probe was noise to the laser
            assert lz.device.stats.config_writes == 1  # units already mm: no second write
            assert not rec.info[-1].units_rewritten
        finally:
            await driver.close()
            await asyncio.wait_for(task, 5)
    finally:
        await lz.device.close()


async def test_lms_stale_stream_faults_and_reinitialises(tmp_path):
    async with Laser(tmp_path, stale_timeout_s=0.5) as lz:
        await lz.scans(2)
        lz.device.set_muted(True)
        await until(lambda: lz.rec.active("stale"), what="stale fault")
        lz.device.set_muted(False)
        await lz.scans(2)
        assert lz.rec.cleared("stale") and lz.driver.fault is None
        assert lz.driver.stats.configured >= 2


async def test_lms_unplug_and_replug_power_cycled(tmp_path):
    async with Laser(tmp_path, device_kw={"power_up_delay_s": 0.5}) as lz:
        await lz.scans(2)
        lz.device.unplug()
        await until(lambda: lz.rec.active("disconnected"), what="disconnected fault")
        lz.device.replug(power_cycle=True)  # back at 9600, silent while booting
        await lz.scans(2, timeout=8)
        assert lz.driver.fault is None and lz.device.baud == 38400
        assert lz.driver.stats.configured >= 2 and lz.rec.cleared("disconnected")


async def test_lms_replug_without_power_cycle_keeps_rate(tmp_path):
    async with Laser(tmp_path) as lz:
        await lz.scans(1)
        lz.device.unplug()
        await until(lambda: lz.rec.active("disconnected"), what="disconnected fault")
        lz.device.replug(power_cycle=False)  # still streaming at 38400
        await lz.scans(2)
        assert lz.device.stats.baud_changes == 1  # found at 38400 again, no switch needed


async def test_lms_power_up_delay_reports_no_response_then_streams(tmp_path):
    async with Laser(tmp_path, probe_timeout_s=0.2, device_kw={"power_up_delay_s": 1.5}) as lz:
        await until(lambda: lz.rec.active("no_response"), what="no_response during boot")
        await lz.scans(1, timeout=8)
        assert lz.rec.cleared("no_response")


async def test_lms_garbage_mid_stream(tmp_path):
    async with Laser(tmp_path) as lz:
        await lz.scans(1)
        e0 = lz.driver.decoder_stats.errors() + lz.driver.decoder_stats.garbage_bytes
        lz.device.inject(b"\x02\x80\xff\x03" + bytes(range(256)))  # a header claiming 1023 bytes
        await lz.scans(3)
        assert lz.driver.decoder_stats.errors() + lz.driver.decoder_stats.garbage_bytes > e0
        assert not lz.rec.faults
        ranges = lz.rec.scans[-1][0]
        assert ranges.shape == (361,) and np.all(np.isfinite(ranges))
