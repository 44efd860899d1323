"""Scenarios over the byte-level devices: the daemon runs its real P2OS and LMS200 drivers against
a simulated Pioneer and a simulated LMS200 on pseudo-terminals, moved by the same World.

Lockstep over bytes: each step the rig makes the Pioneer send one SIP and the laser one
measurement telegram, waits until the daemon has answered that scan (one more cmd_vel on the
bus) and until the Pioneer has received the velocity the command asked for (or a short grace),
then steps the physics by one scan period.
"""
from __future__ import annotations

import asyncio
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from navd import topics as T
from navd.bus import Bus
from services.sim.devices import SimulatedLMS200, SimulatedPioneer
from services.sim.service import Recording, record_step
from services.sim.world import World


class _WorldBase:
    def __init__(self, world: World, robot: str):
        self.world, self.robot = world, robot

    def set_wheel_command(self, v: float, w: float) -> None:
        self.world.set_command(self.robot, v, w)

    def odometry(self):
        pose, v, w = self.world.odom(self.robot)
        return pose.x, pose.y, pose.theta, v, w


class _WorldLaser:
    def __init__(self, world: World, robot: str, range_max: float):
        self.world, self.robot, self.range_max = world, robot, range_max

    def scan(self, n_readings: int) -> np.ndarray:
        r = np.asarray(self.world.scan(self.robot), dtype=np.float64)
        if len(r) != n_readings:
            raise ValueError(f"the world's laser has {len(r)} readings, the LMS200 asks for {n_readings}")
        return np.where(r >= self.range_max - 1e-9, np.inf, r)     # no echo, as the real laser says


class SerialRig:
    def __init__(self, robot: str = "r1", scan_period: float = 0.1, range_max: float = 8.0,
                 grace_s: float = 0.05, wait_s: float = 5.0):
        self.robot = robot
        self.scan_period = scan_period
        self.range_max = range_max
        self.grace_s = grace_s
        self.wait_s = wait_s
        self.rec = Recording()
        self._tmp = tempfile.TemporaryDirectory(prefix="navd-pty-")
        self.pioneer: SimulatedPioneer | None = None
        self.laser: SimulatedLMS200 | None = None
        self._cmds = None
        self._seen = 0

    async def start(self, world: World) -> dict:
        """Open the devices; returns the daemon config overrides that point its drivers at them."""
        self.world = world
        d = Path(self._tmp.name)
        self.pioneer = SimulatedPioneer(_WorldBase(world, self.robot), link=d / "pioneer", autostream=False)
        self.laser = SimulatedLMS200(_WorldLaser(world, self.robot, self.range_max), link=d / "lms200",
                                     autostream=False)
        await self.pioneer.start()
        await self.laser.start()
        p = world.true_pose(self.robot)
        return {"drivers": {"enabled": True, "initial_pose": [p.x, p.y, p.theta],
                            "p2os": {"port": str(d / "pioneer"), "min_cmd_interval_s": 0.001},
                            "lms200": {"port": str(d / "lms200"), "baud": 38400, "resolution_deg": 0.5}},
                # In lockstep the scan stream pauses while the simulator waits; not a stale laser.
                "monitor": {"scan_timeout_s": 5.0}}

    def attach(self, bus: Bus) -> None:
        self._cmds = bus.subscribe(T.CMD_VEL)

    async def ready(self, timeout: float = 60.0) -> None:
        """Wait until both drivers have finished their start-up handshakes."""
        end = time.monotonic() + timeout
        while not (self.pioneer.connected and self.laser.streaming):
            if time.monotonic() > end:
                raise TimeoutError("the drivers did not connect to the pty devices")
            await asyncio.sleep(0.05)

    async def step_once(self) -> None:
        if self._cmds is None:
            raise RuntimeError("attach(bus) first")
        self.pioneer.send_sip()
        self.laser.send_scan()
        # one cmd_vel per scan: wait for the daemon's answer to this one
        end = time.monotonic() + self.wait_s
        got = None
        while got is None and time.monotonic() < end:
            try:
                got = await self._cmds.next(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
        if got is not None:
            want = (got.v, got.w)
            grace = time.monotonic() + self.grace_s
            while time.monotonic() < grace:
                sp = self.pioneer.setpoint
                if math.isclose(sp[0], want[0], abs_tol=2e-3) and math.isclose(sp[1], want[1], abs_tol=2e-2):
                    break
                await asyncio.sleep(0.002)
        else:
            self.rec.missed_commands += 1
        for _ in range(2):
            self.world.step(self.scan_period / 2)
        record_step(self.world, self.robot, self.rec)

    async def stop(self) -> None:
        for dev in (self.pioneer, self.laser):
            if dev is not None:
                await dev.close()
        self._tmp.cleanup()


# --------------------------------------------------------------------------------------------
# the daemon as its own process on pty devices, for shutdown tests and benchmarks


class _Parked:
    """What the devices saw of one shutdown."""

    def __init__(self, rc: int | None, exit_s: float, hung: bool, base_tail: list, base_ok: bool,
                 laser_mode: int, laser_baud: int, laser_ok: bool, log_tail: str):
        self.rc, self.exit_s, self.hung = rc, exit_s, hung
        self.base_tail, self.base_ok = base_tail, base_ok
        self.laser_mode, self.laser_baud, self.laser_ok = laser_mode, laser_baud, laser_ok
        self.log_tail = log_tail

    @property
    def ok(self) -> bool:
        return self.rc == 0 and not self.hung and self.base_ok and self.laser_ok


class DeviceDaemon:
    """`navd run` as a child process with both drivers on a simulated Pioneer and LMS200 (free
    running, on ptys in this process), so that a shutdown can be watched from the devices' side:
    what the base received last and in which mode and at which rate the laser was left."""

    def __init__(self, workdir: Path, *, map_file: Path, hang_s: float = 2.0, kill_s: float = 10.0,
                 ready_s: float = 90.0, extra: dict | None = None):
        from services.sim.devices import FunctionLaser, KinematicBody
        self.workdir = Path(workdir)
        self.map_file = Path(map_file)
        self.hang_s, self.kill_s, self.ready_s = hang_s, kill_s, ready_s
        self.extra = extra or {}
        self.body = KinematicBody(time.monotonic)
        self.pioneer = SimulatedPioneer(self.body, link=self.workdir / "pioneer")
        self.laser = SimulatedLMS200(FunctionLaser(lambda a: 3.0 + 0.0 * a), link=self.workdir / "lms200")
        self.proc: asyncio.subprocess.Process | None = None
        self._log = None

    def config(self) -> dict:
        from navd import config as C
        from navd.bus import loopback_endpoint
        base = {"robot_name": "r1",
                "bus": {"mode": "peer", "listen": [loopback_endpoint()], "connect": [],
                        "multicast_scouting": False},
                "map": {"file": str(self.map_file)},
                "drivers": {"enabled": True, "initial_pose": [1.0, 1.0, 0.0],
                            "p2os": {"port": str(self.workdir / "pioneer")},
                            "lms200": {"port": str(self.workdir / "lms200"), "baud": 38400}}}
        return C.deep_merge(base, self.extra)

    async def start(self) -> None:
        import os
        import sys
        from navd import config as C
        await self.pioneer.start()
        await self.laser.start()
        cfg_path = self.workdir / "navd.toml"
        cfg_path.write_text(C.to_toml(self.config()))
        self._log = open(self.workdir / "navd.log", "wb")
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "navd.cli", "run", "--config", str(cfg_path),
            stdout=self._log, stderr=asyncio.subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def log_text(self) -> str:
        if self._log is not None:
            self._log.flush()
        try:
            return (self.workdir / "navd.log").read_text(errors="replace")
        except FileNotFoundError:
            return ""

    async def ready(self) -> None:
        """Both drivers have finished their handshakes and the daemon said READY."""
        end = time.monotonic() + self.ready_s
        while not (self.pioneer.connected and self.pioneer.motors_enabled and self.laser.streaming
                   and "navd ready" in self.log_text()):
            if self.proc.returncode is not None:
                raise RuntimeError(f"the daemon exited ({self.proc.returncode}) before it was ready:\n"
                                   + self.log_text()[-2000:])
            if time.monotonic() > end:
                raise TimeoutError("the daemon or its drivers were not ready in time:\n" + self.log_text()[-2000:])
            await asyncio.sleep(0.05)

    async def sigterm(self) -> _Parked:
        """SIGTERM, then wait for the exit (killing it after ``kill_s``); what the devices saw."""
        import signal
        from drivers.lms200.telegrams import Mode
        t_sig = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            async with asyncio.timeout(self.kill_s):
                await self.proc.wait()
        except TimeoutError:
            self.proc.kill()
            await self.proc.wait()
        exit_s = time.monotonic() - t_sig
        tail = self.pioneer.commands_since(t_sig)[-4:]
        from drivers.p2os.packets import Cmd, Command
        want = [Command(Cmd.VEL, 0), Command(Cmd.RVEL, 0), Command(Cmd.ENABLE, 0), Command(Cmd.CLOSE)]
        return _Parked(self.proc.returncode, exit_s, exit_s > self.hang_s, tail, tail == want,
                       self.laser.mode, self.laser.baud,
                       self.laser.mode == Mode.REQUEST_ONLY and self.laser.baud == 9600,
                       self.log_text()[-1500:])

    async def close(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()
            await self.proc.wait()
        for dev in (self.pioneer, self.laser):
            await dev.close()
        if self._log is not None:
            self._log.close()
