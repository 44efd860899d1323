"""The one task tree of the daemon: build the cores from config, start the nodes in order, READY, stop clean.

Start-up does every slow thing before the first node runs: load the prior map, thicken it, and
compile (or load from numba's cache) every kernel, so the first scan is served at full speed.
Nodes start one after another (each sets its `started` event once its subscriptions exist), then
systemd hears READY=1. A node that raises ends the whole tree; on any exit the robot is commanded
to stop first, and the process exits non-zero after a crash so systemd restarts it.

Shutdown is bounded: the drivers stop their devices as their tasks end (base: zero velocity,
ENABLE 0, CLOSE; laser: request mode at 9600 Bd), their close() is awaited concurrently within
DRIVER_CLOSE_S and the bus within BUS_CLOSE_S. No wait here is an ``asyncio.wait_for``, which on
Python 3.11 can swallow a cancellation (CPython issue 86296) and so leave a task running that the
tree then waits for. Should the tree wedge all the same, a stop signal also arms a guard thread
that ends the process EXIT_GUARD_S after it, so systemd never has to escalate to SIGKILL.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import os
import signal
import socket
import sys
import threading
import time

import numpy as np

from navd import config as C
from navd import cspace, dwa, fuzzy, guard, local, localiser, mapper, relax, scanfilter, wavefront
from navd.bus import Bus
from navd.grid import Grid, MapError, empty, load_any
from navd import topics as T
from navd.localiser import Localiser
from navd.nodes.avoider_node import AvoiderNode
from navd.nodes.json_mirror_node import JsonMirrorNode
from navd.nodes.localiser_node import LocaliserNode
from navd.nodes.mapper_node import MapperNode
from navd.nodes.navigator_node import NavigatorNode
from navd.nodes.persist_node import StateKeeper
from navd.nodes.planner_node import PlannerNode
from navd.planner import PathPlanner
from navd.robot import RobotGeometry
from navd.scanfilter import KnownWalls, wall_snap
from navd.local import LocalControl

log = logging.getLogger("navd")
GIL_SWITCH_S = 0.0005
OTHER_DAEMON_LEASE_S = 12.0   # s: zenoh's default lease (10 s) and a margin; see _another_daemon

DRIVER_CLOSE_S = 1.5   # all drivers' close(), concurrently (each bounds itself below this)
BUS_CLOSE_S = 1.0
EXIT_GUARD_S = 3.0     # a stop signal to process exit, whatever happens (see _ExitGuard)


def sd_notify(state: str) -> bool:
    """Tell systemd (Type=notify) about READY / WATCHDOG / STOPPING; a no-op outside systemd."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.connect(addr)
            s.sendall(state.encode())
        return True
    except OSError as exc:
        log.warning("sd_notify failed: %s", exc)
        return False


def load_prior(cfg: C.Config) -> Grid:
    mc = cfg.map
    if not mc.file:
        return empty(mc.width, mc.height, mc.resolution, origin=mc.origin)
    grid = load_any(cfg.path(mc.file), resolution=mc.resolution)
    if mc.origin != (0.0, 0.0) and not mc.file.endswith((".yaml", ".yml")):
        grid = Grid(grid.data, grid.resolution, mc.origin, grid.source)
    C.check_map(grid)          # a map file's own values, in the bounds of the [map] keys
    return grid


def warm_up() -> float:
    """Compile (or load) every numba kernel; returns the seconds it took."""
    t0 = time.perf_counter()
    wavefront.warm_up()
    cspace.warm_up()
    relax.warm_up()
    mapper.warm_up()
    guard.warm_up()
    scanfilter.warm_up()
    localiser.warm_up()
    dwa.warm_up()
    local.warm_up()
    return time.perf_counter() - t0


class Daemon:
    def __init__(self, cfg: C.Config):
        self.cfg = cfg
        self.nodes: list = []
        self.navigator: NavigatorNode | None = None
        self.drivers: list = []
        self.keeper: StateKeeper | None = None
        self.geometry: RobotGeometry | None = None

    def build(self, bus: Bus) -> None:
        cfg = self.cfg
        prior = load_prior(cfg)
        log.info("prior map %s: %dx%d cells at %.3f m", prior.source or "empty", prior.width, prior.height,
                 prior.resolution)
        # The robot's geometry and limits, built once: every consumer gets this one value.
        rb = self.geometry = cfg.geometry()
        log.info("robot: radius %.3f m, safety %.3f m, v_max %.2f m/s, w_max %.2f rad/s, a_max %.2f m/s^2; "
                 "cruise %.2f m/s", rb.radius, rb.safety, rb.v_max, rb.w_max, rb.a_max, cfg.navigator.cruise_speed)
        core = PathPlanner(prior, geometry=rb,
                           connectivity=cfg.planner.connectivity, min_step=cfg.planner.min_step,
                           hysteresis=cfg.planner.hysteresis, unknown_is_free=cfg.map.unknown_is_free,
                           check_cheaper=cfg.planner.check_cheaper, relax=cfg.relax,
                           narrow_safety=cfg.planner.narrow_safety if cfg.planner.narrow_retry else None,
                           narrow_trim_cells=cfg.planner.narrow_trim_cells,
                           squeeze_ratio=cfg.planner.squeeze_ratio or None, squeeze_slack=cfg.planner.squeeze_slack,
                           squeeze_age=cfg.planner.squeeze_age, walker_hold=cfg.planner.walker_hold)
        # Hits within one cell of a prior wall are the wall's, so the given walls never grow a fringe
        # of learned "objects" (the same rule as the scan filter's).
        om = mapper.ObjectMapper(prior.shape, prior.resolution, prior.origin, wall_snap(core.cspace.walls), cfg.mapper)
        pose = T.POSE if cfg.localiser.enabled else T.ODOM
        lockstep = cfg.planner.lockstep
        self.navigator = NavigatorNode(bus, cfg.navigator, cfg.monitor.state_rate_hz, cfg.monitor.scan_timeout_s,
                                       pose_topic=pose, lockstep=lockstep, limits=(rb.v_max, rb.w_max))
        self.drivers = build_drivers(cfg, bus)
        loc_nodes = []
        if cfg.localiser.enabled:
            loc_nodes = [LocaliserNode(bus, Localiser(prior.occupied(), prior.resolution, prior.origin, cfg.localiser,
                                                      geometry=rb),
                                       lockstep=lockstep)]
        fleet_view, fleet_nodes = None, []
        if cfg.fleet.enabled:
            from navd.fleet import FleetView, PassageWidth
            from navd.nodes.fleet_node import FleetNode
            fleet_view = FleetView(cfg.robot_name, rb.radius, cfg.fleet,
                                   PassageWidth(prior.occupied(), prior.resolution, prior.origin,
                                                reach=cfg.fleet.narrow_width))
            fleet_nodes = [FleetNode(bus, fleet_view, pose)]
        mapper_node = MapperNode(bus, om, pose, rb,
                                 clear_radius=cfg.navigator.recovery_clear_radius, lockstep=lockstep,
                                 fleet=fleet_view)
        planner_node = PlannerNode(bus, core, cfg.monitor.map_rate_hz, pose_topic=pose,
                                   grow=cfg.map.grow, grow_margin=cfg.map.grow_margin, max_cells=cfg.map.max_cells,
                                   clear_radius=cfg.navigator.recovery_clear_radius, lockstep=lockstep,
                                   max_goal_outside=cfg.planner.max_goal_outside)
        if cfg.state.dir:
            self.keeper = StateKeeper(cfg.path(cfg.state.dir), cfg.state.save_period_s, prior, mapper_node,
                                      planner_node, self.navigator, bus=bus)
            self.navigator.restored_goal = self.keeper.restore(cfg.state.age_on_restore)
            self.navigator.restored_estop = self.keeper.restored_estop
        known = None
        if cfg.scan_filter.ignore_known_walls or cfg.controller.kind == "dwa":
            # Built after a restore, on the geometry the planner has now, knowing the restored objects.
            keep = cfg.scan_filter.keep_within or (rb.radius + rb.safety / 2)
            known = KnownWalls(core.cspace.walls, core.grid.resolution, core.grid.origin, keep_within=keep,
                               objects=cfg.scan_filter.ignore_known_objects, offsets=core.offsets)
            known.update_objects(np.argwhere(core.cspace.objects), np.zeros((0, 2), np.int64), core.version)
        # The navigator starts before the avoider, which hands it each scan's answer in process; the
        # avoider subscribes to scans before the mapper, so a scan wakes the control path first.
        self.nodes = [*self.drivers, *loc_nodes, planner_node, self.navigator,
                      AvoiderNode(bus, LocalControl(fuzzy.Avoider(cfg.avoider, rb), rb, guard_cfg=cfg.guard,
                                                    known_walls=known, controller=make_controller(cfg, rb)),
                                  pose, lockstep=lockstep, sink=self.navigator.on_avoidance,
                                  on_late=self.navigator.on_late_scan, fleet=fleet_view,
                                  min_fov=math.radians(cfg.monitor.min_scan_fov_deg)),
                      mapper_node, *fleet_nodes, JsonMirrorNode(bus, hold=self.navigator.restore_reported)]


def make_controller(cfg: C.Config, geometry: RobotGeometry | None = None) -> dwa.TrajectoryController | None:
    """The trajectory-scoring local controller when [controller] kind = "dwa" (else the fuzzy
    avoider alone). Its limits default from [robot] and the navigator's cruise speed (navd.config)."""
    if cfg.controller.kind != "dwa":
        return None
    return dwa.TrajectoryController(cfg.controller.trajectory_config(geometry or cfg.geometry()))


def build_drivers(cfg: C.Config, bus: Bus) -> list:
    """Driver nodes named in [drivers] (none when the simulator provides scan and odom)."""
    if not cfg.drivers.enabled:
        return []
    from navd.nodes.driver_nodes import make_driver_nodes
    return make_driver_nodes(cfg, bus)


async def _another_daemon(bus: Bus, robot: str) -> str | None:
    """The key of another daemon's liveliness token for `robot`, if one holds it. A daemon that died
    without closing its session (a power cut, a dropped link) leaves its token until zenoh's lease
    runs out: a token is only taken as a live daemon if it is still there after that long."""
    key = T.alive_key(robot, "daemon")
    end = time.monotonic() + OTHER_DAEMON_LEASE_S
    while await bus.held_elsewhere(key):
        if time.monotonic() >= end:
            return key
        log.warning("robot %s: another daemon's token %s is on the network; waiting up to %.0f s for it "
                    "to go (a daemon that just died)", robot, key, end - time.monotonic())
        await asyncio.sleep(1.0)
    return None


async def run(cfg: C.Config, stop: asyncio.Event | None = None) -> int:
    """Run the daemon until `stop` is set or SIGINT/SIGTERM/SIGHUP; returns the exit status."""
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    guard = _ExitGuard(EXIT_GUARD_S)

    def on_signal(sig: signal.Signals) -> None:
        if sig == signal.SIGHUP:       # the default would kill the process with the last command standing
            log.warning("SIGHUP (the terminal closed, or kill -HUP; navd has no reload): stopping the robot and "
                        "exiting as on SIGTERM")
        stop.set()
        guard.arm()

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            loop.add_signal_handler(sig, on_signal, sig)
        except (NotImplementedError, RuntimeError):  # not the main thread
            pass
    took = warm_up()
    log.info("kernels ready in %.2f s", took)
    # The planner's worker thread shares the GIL with the loop. Its kernels release it, but the
    # Python between them (relaxation, path glue) holds it; a holder is made to yield after the
    # switch interval, so a shorter one (default 5 ms) bounds what a scan waits behind a plan.
    sys.setswitchinterval(GIL_SWITCH_S)
    bus = await Bus.open(cfg.robot_name, mode=cfg.bus.mode, listen=cfg.bus.listen, connect=cfg.bus.connect,
                         multicast=cfg.bus.multicast_scouting, extra=cfg.zenoh_extra())
    other = await _another_daemon(bus, cfg.robot_name)
    if other:
        log.error("another navd daemon is running for robot %s on this zenoh network (%s): not starting a "
                  "second one, which would command the robot and answer every goal too; stop it, or give this "
                  "one another robot_name", cfg.robot_name, other)
        await bus.close()
        return 2
    daemon = Daemon(cfg)
    status = 0
    try:
        daemon.build(bus)
        # the static frames and the body, for viewers (navctl foxglove) on other machines
        from navd.frames import description_from_config
        bus.queryable(T.ROBOT_DESCRIPTION, lambda params: description_from_config(cfg, time.monotonic()))
        bus.declare_alive("daemon")
        async with asyncio.TaskGroup() as tg:
            for node in daemon.nodes:
                started = asyncio.Event()
                task = tg.create_task(node.run(started), name=node.name)
                waiter = asyncio.ensure_future(started.wait())
                await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
                waiter.cancel()
                if task.done():
                    break            # the TaskGroup re-raises the node's error
                log.info("node %s started", node.name)
            # Everything built so far lives as long as the process: out of the collector's sight,
            # so a full collection never has to walk the maps, kernels and modules mid-scan.
            gc.collect()
            gc.freeze()
            sd_notify("READY=1")
            # the same on the bus, for drivers and operators: a liveliness token while the daemon runs
            _ready = bus.session.liveliness().declare_token(T.ready_key(cfg.robot_name))   # held while running
            log.info("navd ready: robot %s, listening on %s", cfg.robot_name, ", ".join(cfg.bus.listen) or "-")
            tg.create_task(_watchdog_pinger(lambda: ScanPulse(bus, cfg.monitor.scan_timeout_s)), name="sd-watchdog")
            if daemon.keeper is not None:
                tg.create_task(daemon.keeper.run(asyncio.Event()), name="state-keeper")
            await stop.wait()
            raise _Stop()
    except* _Stop:
        log.info("shutting down")
    except* (MapError, C.ConfigError) as bad:
        for e in bad.exceptions:
            log.error("%s", e)
        status = 2
    except* Exception as eg:
        for err in eg.exceptions:
            log.error("node crashed: %r", err, exc_info=err)
        status = 1
    finally:
        sd_notify("STOPPING=1")
        if daemon.navigator is not None:
            daemon.navigator.stop_motion()
            daemon.navigator.end_on_stop(persisted=daemon.keeper is not None)
        if daemon.keeper is not None:
            daemon.keeper.save_now()          # after a crash too: what was learned is still good
        await close_drivers(daemon.drivers, DRIVER_CLOSE_S)
        await asyncio.sleep(0.05)   # let the stop command leave before the session closes
        try:
            async with asyncio.timeout(BUS_CLOSE_S):
                await bus.close()
        except TimeoutError:
            log.warning("the zenoh session did not close within %.1f s", BUS_CLOSE_S)
    guard.disarm()   # shut down in time; an in-process caller (a test) lives on
    return status


async def close_drivers(drivers: list, bound_s: float) -> None:
    """close() every driver node at once, all within `bound_s`; a failure is logged, not raised."""
    if not drivers:
        return
    tasks = [asyncio.ensure_future(d.close()) for d in drivers]
    try:
        async with asyncio.timeout(bound_s):
            # shielded: a second cancellation must not cut a device's stop sequence short
            await asyncio.shield(asyncio.gather(*tasks, return_exceptions=True))
    except TimeoutError:
        pass
    for d, t in zip(drivers, tasks):
        name = getattr(d, "name", d)
        if not t.done():
            log.warning("driver %s did not close within %.1f s", name, bound_s)
        elif not t.cancelled() and t.exception() is not None:
            log.warning("driver %s did not close cleanly: %r", name, t.exception())


def exit_now(status: int) -> None:
    """End the process now that run() has shut down in order: logs flushed, no interpreter
    teardown. That teardown (freeing numba, scipy and zenoh's native state) took 1.7-4.9 s of
    wall time on a loaded 2-core machine, more than the whole bounded shutdown may."""
    logging.shutdown()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


class _ExitGuard:
    """Ends the process `bound_s` after a stop signal unless it has exited by then.

    A daemon thread, so it holds nothing up and dies with a normal exit, and it needs nothing
    from the event loop, so a wedged task cannot hold it off. The motors are not its concern:
    each driver writes its stop synchronously the moment its task is cancelled, and the base's
    own watchdog stops the drives 2 s after the last packet in any case.
    """

    def __init__(self, bound_s: float):
        self.bound_s = bound_s
        self._armed = False
        self._disarmed = threading.Event()

    def arm(self) -> None:
        if self._armed or self._disarmed.is_set():
            return
        self._armed = True
        threading.Thread(target=self._wait, name="navd-exit-guard", daemon=True).start()

    def disarm(self) -> None:
        self._disarmed.set()

    def _wait(self) -> None:
        if self._disarmed.wait(self.bound_s):
            return
        try:
            os.write(2, f"navd: shutdown did not finish within {self.bound_s:g} s of the stop "
                        "signal; exiting\n".encode())
        finally:
            os._exit(1)


class _Stop(Exception):
    pass


WATCHDOG_START_GRACE_S = 60.0   # from READY to the first scan (the laser's baud switch, a simulator starting)


class ScanPulse:
    """Whether scans flow: a raw subscriber (no decode) notes when the newest scan arrived."""

    def __init__(self, bus: Bus, scan_timeout_s: float, start_grace_s: float | None = None):
        self.stale_s = max(2.0, 2 * scan_timeout_s)
        self.start = time.monotonic()
        self.start_grace_s = WATCHDOG_START_GRACE_S if start_grace_s is None else start_grace_s
        self.last: float | None = None
        self.count = 0
        bus._others.append(bus.session.declare_subscriber(T.SCAN.key(bus.robot), self._on_scan))

    def _on_scan(self, _sample) -> None:     # zenoh thread; a float store is atomic
        self.last = time.monotonic()
        self.count += 1

    def fresh(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        if self.last is None:
            return now - self.start <= self.start_grace_s
        return now - self.last <= self.stale_s


async def _watchdog_pinger(make_pulse) -> None:
    """WATCHDOG=1 only while the loop runs this task (a wedged loop pings nothing) and scans flow:
    systemd restarts a daemon whose sensor stream has stopped for WatchdogSec as well."""
    usec = os.environ.get("WATCHDOG_USEC")
    if not usec:
        return
    pulse = make_pulse()
    period = max(0.05, int(usec) / 2e6)
    silent = False
    while True:
        if pulse.fresh():
            sd_notify("WATCHDOG=1")
            if silent:
                log.info("scans flow again: pinging the watchdog")
            silent = False
        elif not silent:
            silent = True
            log.error("no scan for %.1f s: not pinging the systemd watchdog (it restarts navd)", pulse.stale_s)
        await asyncio.sleep(period)
