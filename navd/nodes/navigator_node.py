"""Navigator node: operator input, paths, avoidance and odometry -> the pure state machine -> cmd_vel.

The control loop is driven by the avoider's per-scan output, handed over in process
(``on_avoidance``; the ``avoidance`` topic is only a copy for monitors): each one becomes one Tick
and exactly one velocity command stamped with that scan's time. A wall-clock watchdog (the only clock here)
turns a silent sensor stream into a Fault, so the robot is commanded to stop when the laser or the
simulator vanishes, and into FaultCleared when scans come back.

Lockstep (``[planner] lockstep``, under a simulator that waits for each command): the command of a
scan is held until the planner's progress covers that scan (its map update and any plan request
the Tick made) and every path that caused has been applied; then TickDone goes out and the
command. The simulator's next scan therefore meets a navigator, avoider and mapper that have seen
all of it, so a run is a function of the scenario and seed. The hold is bounded by the
navigator's plan_timeout_s. In real time nothing waits.
"""
from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import math
import threading
import time
import uuid

import numpy as np

from navd import messages as m
from navd import navigator as nav
from navd import persist as P
from navd import topics as T
from navd.bus import RELIABLE_INBOX, Bus, DecodeError, Publisher, Subscription, decode, finite_or_none
from navd.clock import SourceClock

log = logging.getLogger("navd.navigator")

RESULTS_KEPT = 64          # goal results the goal_result queryable can still answer
ODOMETRY = "odometry"      # the fault's device name when odometry stops while scans go on
SCAN_CLOCK = "scan clock"  # the fault's device name when scan stamps stand still while scans go on
BACK_WINDOW_S = 10.0       # wall s: scan stamps going back this many times within it is no restart
BACK_COUNT = 3             # but a clock running backwards (or two drivers on one robot): a scan clock fault
LASER_VIEW = "laser view"  # ... when scans do not look where the robot goes (navd.laser.coverage_problem)
ODOMETRY_JUMP = "odometry jump"   # ... when odometry moves faster than the robot can
ODOMETRY_SPEED = "odometry speed"  # ... when odometry reports a velocity the robot cannot have
JUMP_SLACK_M = 0.2         # m of odometry step allowed beyond twice what v_max covers between two messages
JUMP_SLACK_RAD = 0.5       # rad, the same for the heading and w_max
EARLY_CANCEL_S = 1.0       # a cancel for an id not seen yet cancels its goal if that comes this soon after
EARLY_CANCELS = 64         # at most this many such cancels remembered (the oldest go)
MAX_DEVICES = 32           # remote device names in fault at once (more: DEVICE_TABLE holds the robot)
MAX_REFUSED = 1024         # names of remote faults beyond MAX_DEVICES still waited for (more: until a restart)
DEVICE_TABLE = "device table"   # the fault's name while remote device faults could not all be kept
REMOTE = "remote"          # a device status from another session (the in-process drivers' are local)
SENSOR_GRACE_S = 1.0       # s of wall clock at least before either fault (odometry may come at 10 Hz)


def goal_id_of(payload: bytes) -> str | None:
    """The id in a goal payload that did not decode as a Goal (JSON or msgpack map), if any."""
    import json

    import msgspec
    obj = None
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        try:
            obj = msgspec.msgpack.decode(payload)
        except (msgspec.DecodeError, ValueError):
            return None
    gid = obj.get("id") if isinstance(obj, dict) else None
    return gid if isinstance(gid, str) and 0 < len(gid) <= m.MAX_ID else None


def new_goal_id() -> str:
    """A fresh goal id for a goal sent without one: unique, unlike a counter that restarts."""
    return f"g-{uuid.uuid4().hex[:8]}"


class NavigatorNode:
    name = "navigator"

    def __init__(self, bus: Bus, cfg: nav.NavigatorConfig, state_rate_hz: float = 2.0,
                 scan_timeout_s: float = 1.0, pose_topic: T.Topic = T.ODOM, lockstep: bool = False,
                 lockstep_wait_s: float = 1.0, limits: tuple[float, float] = (0.75, math.radians(100.0))):
        self.pose_topic = pose_topic
        self.limits = limits               # the base's (v_max m/s, w_max rad/s): odometry faster is a jump
        self._jumped_at: float | None = None   # odometry stamp of the last jump, while its fault holds
        self.lockstep, self.lockstep_wait_s = lockstep, lockstep_wait_s
        self._deferred: list[m.CmdVel] | None = None   # a Tick's commands while it is being held
        self._cmd: Publisher[m.CmdVel] | None = None    # publishers, made by run()
        self._cmds_sent = 0
        self._targets_sent = 0
        self._paths_in = 0
        self._last_request: float | None = None       # stamp of the newest plan request sent
        self._progress: m.PlannerProgress | None = None
        self._sync = asyncio.Event()
        self._holding = False
        self.hold_timeouts = 0
        self.bus = bus
        self.cfg = cfg
        self.s = nav.initial_state()
        self.state_period = 1.0 / state_rate_hz
        self.scan_timeout_s = scan_timeout_s
        self._results: collections.OrderedDict[str, m.GoalResult] = collections.OrderedDict()   # newest last
        self._early_cancels: collections.OrderedDict[str, float] = collections.OrderedDict()  # id -> when
        self._mute = False               # no cmd_vel: no scan has come yet, so none can be answered
        self._nearest_free: tuple[str, tuple[float, float]] | None = None   # (goal id, point) of the last failed plan
        self._last_stamp = 0.0           # the daemon's timeline (navd.clock): what the core sees
        self._scan_stamp = 0.0
        self._cmd_stamp = 0.0            # the scan's own stamp: commands answer the scan they were made for
        self._clock = SourceClock("scan")
        self._clock_logged: set[str] = set()
        self._last_scan_wall = time.monotonic()
        self._request_wall = time.monotonic()   # when the last plan request went out
        self._bad_lock = threading.Lock()        # the raw goal watch (_watch_bad_goals): payloads waiting
        self._bad_waiting = 0                    # for the loop, and those skipped as a flood
        self._bad_skipped = 0
        self._late_scan: tuple[float, float, float] | None = None   # (wall, stamp, driven) of the last dropped as late
        self._watchdog_fault = False
        # sensor checks and the in-process drivers by name (ODOMETRY, "p2os", ...); a device of another
        # session by (REMOTE, name): another session's ok never clears a fault of the daemon's own drivers
        self._device_faults: dict[str | tuple[str, str], str] = {}
        self._refused_devices: dict[str, None] = {}   # remote faults past MAX_DEVICES, oldest first
        self._refused_lost = False        # more than MAX_REFUSED of those: DEVICE_TABLE holds until a restart
        self._odom_seen: m.Odom | None = None     # the last odometry message ticked with, and when
        self._odom_wall = time.monotonic()        # (wall clock) a new one came: a stuck pose is a fault
        self._no_odom_since: float | None = None  # (wall clock) scans without any pose yet since then
        self._went_back: collections.deque = collections.deque(maxlen=BACK_COUNT)   # wall times stamps went back
        self._newest_raw = -math.inf              # the last scan stamp as sent, and when (wall clock) one
        self._newest_raw_wall = time.monotonic()  # last moved on from its predecessor: standing still is a fault
        self._tick_wall = time.monotonic()
        self._pose: tuple[float, float, float] | None = None
        self._target: tuple[float, float] | None = None
        self.commands = 0
        self.restored_goal: P.GoalRecord | None = None   # set before run: the goal the last run died on
        self.restored_estop = False        # set before run: the last run stopped with the e-stop engaged
        self.persist_due = asyncio.Event()  # set when what the state keeper saves changes (goal, e-stop)
        # Set once the restored goal's result and error are out (at once when there is none): the
        # JSON mirror subscribes to errors and goal_result only then, or its own subscription
        # would count as the listener those reports wait for.
        self.restore_reported = asyncio.Event()

    # -- plumbing ------------------------------------------------------------------------------
    def _kept(self) -> tuple:
        """What the state keeper saves of the navigator (navd.nodes.persist_node)."""
        s = self.s
        return (s.estopped, s.goal if nav.is_active(s) else None)

    @property
    def estopped(self) -> bool:
        return self.s.estopped

    def _apply(self, ev) -> None:
        before = (self.s.state, self.s.outcome)
        kept = self._kept()
        try:
            self.s, effects = nav.step(self.s, ev, self.cfg)
        except nav.InvalidEvent as exc:
            self.bus.report_error(self.name, "invalid", str(exc))
            effects = exc.effects          # a bad Tick still gets its one (zero) command
            if isinstance(ev, nav.GoalReceived) and isinstance(ev.goal_id, str):
                self._publish_result(ev.goal_id, m.GoalOutcome.REFUSED, str(exc))
        for eff in effects:
            if isinstance(eff, nav.Command):
                if self._mute:
                    continue
                if log.isEnabledFor(logging.DEBUG):
                    log.debug("cmd v=%.3f w=%.3f", eff.v, eff.w)
                cmd = m.CmdVel(stamp=self._cmd_stamp, v=float(eff.v), w=float(eff.w))
                if self._deferred is not None:
                    self._deferred.append(cmd)
                else:
                    self._put_cmd(cmd)
            elif isinstance(eff, nav.RequestPlan):
                self._last_request = self._last_stamp
                self._request_wall = time.monotonic()
                self._plan_req.put(m.PlanRequest(stamp=self._last_stamp, goal_id=eff.goal_id,
                                                 start_x=eff.start[0], start_y=eff.start[1], start_theta=eff.start[2],
                                                 goal_x=eff.goal[0], goal_y=eff.goal[1], reason=m.PlanReason(eff.reason)))
            elif isinstance(eff, nav.Finished):
                o = eff.outcome
                log.info("goal %s finished: %s%s", eff.goal_id, o.kind.value, f" ({o.reason})" if o.reason else "")
                if o.kind in (nav.OutcomeKind.UNREACHABLE, nav.OutcomeKind.TIMEOUT, nav.OutcomeKind.FAULT,
                              nav.OutcomeKind.REFUSED):
                    # the operator who sent the goal learns why it failed, on the errors topic too
                    self.bus.report_error(self.name, o.kind.value, o.reason or o.kind.value, goal_id=eff.goal_id)
                nf = None
                if self._nearest_free is not None and self._nearest_free[0] == eff.goal_id and \
                        o.kind in (nav.OutcomeKind.REFUSED, nav.OutcomeKind.UNREACHABLE):
                    nf = self._nearest_free[1]
                self._publish_result(eff.goal_id, m.GoalOutcome(o.kind.value), o.reason or "", nf)
        self._publish_target()
        if (self.s.state, self.s.outcome) != before:
            if self.s.state is nav.Phase.RECOVERY:
                log.info("state %s: %s", self.s.state.value, nav.summary(self.s, self.cfg).reason)
            else:
                log.info("state %s", self.s.state.value)
            self._publish_state()
        if self._kept() != kept:
            self.persist_due.set()

    def _publish_result(self, goal_id: str, outcome: m.GoalOutcome, reason: str,
                        nearest_free: tuple[float, float] | None = None) -> None:
        """The goal's one result (goal_result topic; kept for the goal_result queryable)."""
        pose = self._pose
        r = m.GoalResult(stamp=self._last_stamp, goal_id=goal_id[:m.MAX_ID], outcome=outcome,
                         reason=reason[:m.MAX_REASON], nearest_free=nearest_free,
                         x=None if pose is None else float(pose[0]), y=None if pose is None else float(pose[1]))
        log.info("goal %s result: %s%s", goal_id, outcome.value, f" ({reason})" if reason else "")
        self._results.pop(r.goal_id, None)
        self._results[r.goal_id] = r
        while len(self._results) > RESULTS_KEPT:
            self._results.popitem(last=False)
        self._result_pub.put(r)

    def result_answer(self, params: dict) -> m.GoalResult | None:
        """The goal_result queryable: the result of goal ?id=..., or the newest one."""
        gid = params.get("id")
        if gid:
            return self._results.get(gid)
        return next(reversed(self._results.values()), None)

    def _put_cmd(self, cmd: m.CmdVel) -> None:
        assert self._cmd is not None, "run() makes the publisher before anything commands"
        v_max, w_max = self.limits
        if not (-v_max <= cmd.v <= v_max and -w_max <= cmd.w <= w_max):
            # The base's limits bound every command, whatever a config or a controller asked for
            # (config.check holds the navigator's speeds to them; this is the last word).
            cmd = m.CmdVel(stamp=cmd.stamp, v=min(v_max, max(-v_max, cmd.v)), w=min(w_max, max(-w_max, cmd.w)))
        self._cmd.put(cmd)
        self._cmds_sent += 1
        self.commands += 1

    def _publish_target(self) -> None:
        t = nav.target(self.s)
        target = None if t is None else (float(t[0]), float(t[1]))
        if target is not None and target != self._target:
            self._targ.put(m.Target(stamp=self._last_stamp, goal_id=self.s.goal.goal_id if self.s.goal else None,
                                    x=target[0], y=target[1]))
            self._targets_sent += 1
        self._target = target

    def state_message(self) -> m.State:
        d = nav.summary(self.s, self.cfg)
        x, y, theta = self._pose if self._pose is not None else (d.x, d.y, d.theta)
        fault = d.fault
        if fault is None and self._device_faults:
            fault = next(iter(self._device_faults.values()))

        def clip(text: str | None) -> str | None:      # within the schema, so every monitor can decode it
            return None if text is None else text[:m.MAX_REASON]

        return m.State(stamp=self._last_stamp, state=m.NavStateName(d.state), goal_id=d.goal_id,
                       outcome=None if d.outcome is None else m.OutcomeName(d.outcome),
                       reason=clip(d.reason), distance_remaining=finite_or_none(d.distance_remaining),
                       elapsed=finite_or_none(d.elapsed), eta=finite_or_none(d.eta), replans=d.replans,
                       avoidance_episodes=d.avoidance_episodes, x=x, y=y, theta=theta, target=d.target,
                       estop=d.estop, fault=clip(fault))

    def _publish_state(self) -> None:
        self._state_pub.put(self.state_message())

    # -- inputs --------------------------------------------------------------------------------
    def _stamp(self, stamp: float | None = None) -> float:
        if stamp is not None and math.isfinite(stamp):
            self._last_stamp = max(self._last_stamp, stamp)
        return self._last_stamp

    def _map_scan_stamp(self, stamp: float) -> tuple[float, bool]:
        """The avoidance (scan) stamp on the daemon's timeline; a restarted or jumping source is
        re-based (logged once per kind), a lone stamp out of step does not move time at all."""
        r = self._clock.map(stamp, time.monotonic())
        if r.event in ("restart", "jump"):
            self.bus.clock_rebases[f"{self.name}/{T.SCAN.name}"] += 1
            if r.event not in self._clock_logged:
                self._clock_logged.add(r.event)
                log.warning("scan clock %s (stamp %.3f after %.3f): re-based onto the daemon's timeline",
                            "went back: the sensor source restarted" if r.event == "restart" else "jumped ahead",
                            stamp, self._scan_stamp)
        elif not r.accepted and "reject" not in self._clock_logged:
            self._clock_logged.add("reject")
            log.warning("scan stamp %.6g is out of step with its source's clock: not used as time", stamp)
        return r.time, r.accepted

    async def _goals(self, sub):
        async for g in sub:
            for payload, _enc, _key in sub.take_dropped():
                # a flood filled the inbox: the goals it pushed out each get their one result
                gid = goal_id_of(payload)
                if gid is not None and gid not in self._results and not (
                        self.s.goal is not None and self.s.goal.goal_id == gid):
                    self._publish_result(gid, m.GoalOutcome.REFUSED,
                                         f"dropped: goals came faster than the navigator takes them (more than "
                                         f"{RELIABLE_INBOX} waiting); send it again")
            with self.bus.boundary(T.GOAL.name, self.name):
                gid = g.id or new_goal_id()
                log.info("goal %s: (%.2f, %.2f)", gid, g.x, g.y)
                floor = self.cfg.min_goal_tolerance
                if g.tolerance is not None and g.tolerance < floor:
                    self.bus.report_error(T.GOAL.name, "adjusted", f"goal {gid!r}: tolerance {g.tolerance:g} m is "
                                          f"finer than the base can hold: taken as {floor:g} m "
                                          f"([navigator] min_goal_tolerance)", goal_id=gid)
                self._apply(nav.GoalReceived(stamp=self._stamp(), goal_id=gid, x=g.x, y=g.y, theta=g.theta,
                                             tolerance=g.tolerance))
                early = self._early_cancels.pop(gid, None)
                if early is not None and time.monotonic() - early <= EARLY_CANCEL_S:
                    # zenoh keeps order within a key, not across goal and cancel: a cancel sent
                    # right after its goal can come first
                    log.info("goal %s: cancelled by the cancel that came %.3f s before it", gid,
                             time.monotonic() - early)
                    self._apply(nav.CancelReceived(stamp=self._stamp(), goal_id=gid))

    def _watch_bad_goals(self) -> None:
        """A goal that does not decode (a value out of bounds, a wrong type) is answered on errors by
        the bus; if it names a new id, its sender also gets that goal's result: refused, and why (an id
        that is active or has ended keeps its one result: see _bad_goal)."""
        loop = self.bus.loop
        lock = self._bad_lock

        def on_sample(sample) -> None:       # zenoh thread: hand the bytes to the loop
            with lock:                       # at most RELIABLE_INBOX waiting: a flood costs no memory
                if self._bad_waiting >= RELIABLE_INBOX:
                    self._bad_skipped += 1
                    self.bus.errors[(T.GOAL.name, "watch_flood")] += 1    # stats shows it
                    return
                self._bad_waiting += 1
            try:
                loop.call_soon_threadsafe(self._bad_goal, sample.payload.to_bytes(), str(sample.encoding))
            except RuntimeError:             # the loop has closed: the process is ending
                pass

        self._raw_goals = self.bus.session.declare_subscriber(T.GOAL.key(self.bus.robot), on_sample)

    def _bad_goal(self, payload: bytes, encoding: str) -> None:
        with self._bad_lock:
            self._bad_waiting -= 1
        self._check_bad_goal(payload, encoding)

    def _check_bad_goal(self, payload: bytes, encoding: str) -> None:
        try:
            decode(T.GOAL, payload, encoding)
            return                           # a good goal: the goal task serves it
        except DecodeError as exc:
            detail = exc.detail
        gid = goal_id_of(payload)
        if gid is None:
            return
        active = nav.is_active(self.s) and self.s.goal is not None and self.s.goal.goal_id == gid
        if active or gid in self._results:
            # That goal has (or will have) its one result: a malformed message must not add another
            # nor replace it. Its sender learns on errors, with the id, that it was not taken.
            what = "is active" if active else "has ended"
            self.bus.report_error(T.GOAL.name, "invalid", f"goal {gid!r} {what}: this malformed goal message "
                                  f"for it was ignored ({detail})", goal_id=gid)
            return
        self._publish_result(gid, m.GoalOutcome.REFUSED, detail)

    async def _cancels(self, sub):
        async for c in sub:
            with self.bus.boundary(T.CANCEL.name, self.name):
                active = self.s.goal.goal_id if nav.is_active(self.s) and self.s.goal is not None else None
                self._apply(nav.CancelReceived(stamp=self._stamp(), goal_id=c.id or None))
                if active is None or nav.is_active(self.s):
                    # Nothing matched: say so to whoever cancelled (a matched cancel is answered by
                    # the goal's result, outcome cancelled). An id never seen may be a goal still on
                    # its way: remembered briefly, it cancels that goal when it comes.
                    what = f"no goal {c.id!r} is active" if c.id else "no goal is active"
                    if c.id and c.id != active and c.id not in self._results:
                        self._early_cancels[c.id] = time.monotonic()
                        self._early_cancels.move_to_end(c.id)
                        while len(self._early_cancels) > EARLY_CANCELS:
                            self._early_cancels.popitem(last=False)
                        what += f" (it is cancelled if it comes within {EARLY_CANCEL_S:g} s)"
                    self.bus.report_error(self.name, "cancel_unmatched",
                                          what + (f" (active: {active})" if active else ""), goal_id=c.id or None)

    async def _estops(self, sub):
        async for e in sub:
            with self.bus.boundary(T.ESTOP.name, self.name):
                log.warning("estop %s", "ENGAGED" if e.engage else "released")
                self._apply(nav.EstopReceived(stamp=self._stamp(), engaged=e.engage))

    async def _paths(self, sub):
        async for p in sub:
            with self.bus.boundary(T.PATH.name, self.name):
                self._path(p)
            self._paths_in += 1
            self._sync.set()

    def _path(self, p: m.Path) -> None:
        if p.status != "ok" and p.nearest_free is not None:
            self._nearest_free = (p.goal_id, (float(p.nearest_free[0]), float(p.nearest_free[1])))
        if p.status == "ok":
            self._apply(nav.PlanReady(stamp=self._stamp(), goal_id=p.goal_id,
                                      waypoints=np.asarray(p.waypoints, dtype=np.float64).reshape(-1, 2),
                                      cost=p.cost, reason=p.reason, goal=p.goal))
        else:
            reason = p.reason
            if p.nearest_free is not None:
                reason += f"; nearest free point ({p.nearest_free[0]:.2f}, {p.nearest_free[1]:.2f})"
            self._apply(nav.PlanFailed(stamp=self._stamp(), goal_id=p.goal_id, kind=p.status, reason=reason,
                                       goal=p.goal))

    async def _planner_progress(self, sub):
        async for p in sub:
            self._progress = p
            self._sync.set()

    def _covered(self, stamp: float) -> bool:
        """Has the planner handled everything scan `stamp` caused, and have its paths been applied?"""
        p = self._progress
        if p is None or p.map_stamp is None or p.map_stamp < stamp:
            return False
        if self._last_request is not None and (p.request_stamp is None or p.request_stamp < self._last_request):
            return False
        return self._paths_in >= p.paths

    async def _hold(self, stamp: float) -> None:
        self._holding = True
        try:
            async with asyncio.timeout(self.cfg.plan_timeout_s):
                while not self._covered(stamp):
                    self._sync.clear()
                    await self._sync.wait()
        except TimeoutError:
            self.hold_timeouts += 1
            if self.hold_timeouts == 1:
                log.warning("lockstep: the planner did not acknowledge scan t=%.2f within %g s; going on",
                            stamp, self.cfg.plan_timeout_s)
        finally:
            self._holding = False
            self._last_scan_wall = time.monotonic()

    async def _devices(self, sub, local: bool):
        async for d in sub:
            with self.bus.boundary(T.DEVICE.name, self.name):
                self._device(d, local)

    def on_late_scan(self, stamp: float, driven: float) -> None:
        """The avoider dropped a scan as late (not newer than the one driven on): kept for the
        watchdog, whose silence is then not a silent laser but a clock that stands still or a replay."""
        self._late_scan = (time.monotonic(), stamp, driven)

    def _silence_reason(self, silent: float) -> str:
        """The watchdog's fault: the silence, and what the devices said of it (a laser driver that
        refuses its telegrams, a port gone), so a goal ended by it says the cause, not only the symptom."""
        said = "; ".join(self._device_faults.values())
        late = self._late_scan
        coming = late is not None and time.monotonic() - late[0] < min(1.0, silent)
        if coming and SCAN_CLOCK not in self._device_faults:
            assert late is not None
            said = (f"{SCAN_CLOCK}: scans come, but none newer than t={late[2]:.3f} (the last t={late[1]:.3f}): "
                    f"late or repeated, dropped; a sensor clock standing still?") + (f"; {said}" if said else "")
        return f"no {'new ' if coming else ''}laser scan for {silent:.1f} s" + (f" ({said[:300]})" if said else "")

    def _device(self, d: m.DeviceStatus, local: bool = True) -> None:
        """A device's status: from this process's own drivers (`local`) or from another session. A
        fault is held by (origin, device) and cleared only by an ok from the same origin, so a remote
        "p2os ok" cannot release the base driver's fault (it is refused on errors). Remote faults past
        MAX_DEVICES are not dropped: DEVICE_TABLE holds the robot until each of them has said ok."""
        key: str | tuple[str, str] = d.device if local else (REMOTE, d.device)
        if not d.ok:
            if not local and key not in self._device_faults and \
                    sum(isinstance(k, tuple) for k in self._device_faults) >= MAX_DEVICES:
                self._table_full(d.device)
                return
            self._device_faults[key] = f"{d.device}: {d.reason}"
            self._apply(nav.Fault(stamp=self._stamp(), reason=f"{d.device}: {d.reason}"))
            return
        if self._device_faults.pop(key, None) is not None:
            if not self._device_faults and not self._watchdog_fault:
                self._apply(nav.FaultCleared(stamp=self._stamp()))
            return
        if not local and self._refused_devices.pop(d.device, "absent") is None:
            if not self._refused_devices and not self._refused_lost:
                self._sensor_fault(DEVICE_TABLE, None, self._stamp())
            return
        if not local and d.device in self._device_faults:
            self.bus.report_error(self.name, "invalid", f"device {d.device!r} ok from another session: the "
                                  f"fault is the daemon's own driver's, and only it can clear it; the fault holds")

    def _table_full(self, device: str) -> None:
        """A remote device fault past MAX_DEVICES: remembered by name (bounded) and held as one fault."""
        if len(self._refused_devices) < MAX_REFUSED:
            self._refused_devices[device] = None
            until = "each of them says ok"
        else:
            self._refused_lost = True
            until = "the daemon restarts (too many to remember)"
        why = f"more than {MAX_DEVICES} devices in fault at once (the last: {device!r}): stopping until {until}"
        self.bus.report_error(self.name, "invalid", f"device {device!r}: {why}")
        if DEVICE_TABLE in self._device_faults:
            self._device_faults[DEVICE_TABLE] = f"{DEVICE_TABLE}: {why}"
        self._sensor_fault(DEVICE_TABLE, why, self._stamp())

    async def on_avoidance(self, a: m.Avoidance, odom: m.Odom | None, problem: str | None = None) -> None:
        """The local controller's answer to one scan (and the pose it used): one Tick, its command.

        Called in process by the avoider node, so a scan's command leaves after one bus hop in and
        one out, and nobody else's "avoidance" on the bus can drive the robot. In real time nothing
        here waits; in lockstep the command is held until the planner has caught up (see the
        module's docstring).
        """
        if self._cmd is None:            # not started yet: nobody to command
            return
        self._last_scan_wall = time.monotonic()
        if not self.lockstep:
            with self.bus.boundary(T.AVOIDANCE.name, self.name):
                self._tick(a, odom, problem)
            return
        self._deferred = []            # only this Tick's own commands: no await until it is taken back
        try:
            with self.bus.boundary(T.AVOIDANCE.name, self.name):
                self._tick(a, odom, problem)
        finally:
            cmds, self._deferred = self._deferred, None
        sent = self._cmds_sent
        await self._hold(a.stamp)
        p = self._progress
        self._tick_done.put(m.TickDone(stamp=a.stamp, targets=self._targets_sent,
                                       version=p.version if p is not None else 0, paths=self._paths_in))
        # An estop, fault or cancel handled during the hold has commanded since: that is newer.
        if self._cmds_sent == sent:
            for c in cmds:
                self._put_cmd(c)

    def _tick(self, a: m.Avoidance, odom: m.Odom | None, problem: str | None = None) -> None:
        # staleness is the receive clock's business (the watchdog); the stamp only orders events
        self._last_scan_wall = time.monotonic()
        now, accepted = self._map_scan_stamp(a.stamp)
        if self._watchdog_fault and now < self._last_stamp:
            # The silence was carried on the wall clock (below): the scans go on from there, so the
            # timeline neither stands still until their stamps catch up nor runs ahead of them.
            self._clock.continue_from(self._last_stamp)
            now = self._last_stamp
        now = self._frozen_clock_watch(a.stamp, now)
        # The command answers this scan in the scan's own clock (a lockstep simulator waits for it),
        # but never with a stamp from the future: a poisoned one would make a base or simulator
        # ignore every later command as older.
        if accepted or (self._clock.last_stamp is not None and a.stamp <= self._clock.last_stamp):
            self._cmd_stamp = a.stamp
        self._stamp(now)
        self._scan_stamp = now
        if self._watchdog_fault:
            self._watchdog_fault = False
            log.info("scans are back")
            if not self._device_faults:
                self._apply(nav.FaultCleared(stamp=self._last_stamp))
        if odom is None:
            # No pose yet (the first scan can overtake the first odometry): nothing to tick, but the
            # scan still gets its one command, a stop, so a lockstep driver is never left waiting.
            self._no_odometry_watch()
            cmd = m.CmdVel(stamp=self._cmd_stamp, v=0.0, w=0.0)
            if self._deferred is not None:
                self._deferred.append(cmd)
            else:
                self._put_cmd(cmd)
            return
        self._odometry_watch(odom)
        self._sensor_fault(LASER_VIEW, None if problem is None else f"{problem}: stopping", self._last_stamp)
        self._pose = (odom.x, odom.y, odom.theta)
        self._apply(nav.Tick(stamp=self._last_stamp, pose=self._pose, avoid=a,
                             plan_wait_wall=None if self.lockstep else time.monotonic() - self._request_wall))
        if log.isEnabledFor(logging.DEBUG):
            log.debug("tick %.2f pose (%.2f, %.2f, %.2f) avoid v=%.2f w=%.2f active=%s nearest=%.2f "
                      "v_limit=%.2f %s -> %s wp %d", a.stamp, *self._pose, a.v, a.w, a.active, a.nearest,
                      a.v_limit if a.v_limit is not None else -1, a.reason, self.s.state.value, self.s.wp_index)

    def _sensor_fault(self, name: str, why: str | None, stamp: float) -> None:
        """Hold (`why`) or clear (None) the fault of one sensor check by name, with the device faults:
        the robot moves again only when none is left."""
        if why is None:
            if self._device_faults.pop(name, None) is not None:
                log.info("%s: back to normal", name)
                if not self._device_faults and not self._watchdog_fault:
                    self._apply(nav.FaultCleared(stamp=stamp))
        elif name not in self._device_faults:
            log.warning("%s: %s", name, why)
            self._device_faults[name] = f"{name}: {why}"
            self._apply(nav.Fault(stamp=stamp, reason=f"{name}: {why}"))

    def _frozen_clock_watch(self, stamp: float, now: float) -> float:
        """Scans whose stamps stand still (a sensor clock stuck) would stop the daemon's time: no
        deadline, no fault grace, no recovery would ever end. After scan_timeout_s (wall clock, at
        least 1 s; real time only) of scans without a newer stamp, a fault stops the robot and the
        timeline is carried on the wall clock, so the goal still ends; both until stamps move again."""
        wall = time.monotonic()
        last_wall, self._tick_wall = self._tick_wall, wall
        prev, self._newest_raw = self._newest_raw, stamp
        # moving: any other stamp than the last (one going back is a restarted source, counting up
        # again from its own 0, however long it was away: the silence was the watchdog's business)
        if stamp < prev and not self.lockstep:
            self._went_back.append(wall)
        backs = sum(wall - w <= BACK_WINDOW_S for w in self._went_back)
        if backs >= BACK_COUNT:
            # a restart goes back once and counts up again; a clock that runs backwards (the scans
            # between dropped as late) goes back again and again: stopped, and the timeline carried
            # on the wall clock, so the goal ends (fault) instead of creeping on re-based stamps
            self._newest_raw_wall = wall
            if stamp > prev:          # going forward again: held until BACK_WINDOW_S without going back
                carried = now
            else:
                carried = max(now, self._last_stamp) + max(0.0, wall - last_wall)
                self._clock.continue_from(carried)
            self._sensor_fault(SCAN_CLOCK, f"scan stamps went back {backs} times in {BACK_WINDOW_S:.0f} s (a "
                                           f"sensor clock running backwards, or two drivers for one robot?): "
                                           f"stopping", carried)
            return carried
        if stamp != prev or self.lockstep:
            self._newest_raw_wall = wall
            self._sensor_fault(SCAN_CLOCK, None, max(now, self._last_stamp))
            return now
        still = wall - self._newest_raw_wall
        if still <= max(self.scan_timeout_s, SENSOR_GRACE_S):
            return now
        carried = max(now, self._last_stamp) + max(0.0, wall - last_wall)
        self._clock.continue_from(carried)
        self._sensor_fault(SCAN_CLOCK, f"scan stamps stand still at {stamp:.3f} for {still:.1f} s while scans "
                                       f"go on: stopping", carried)
        return carried

    def _no_odometry_watch(self) -> None:
        """Scans that come while no pose has ever come (a driver that sends no odometry, or only
        odometry that is refused): after scan_timeout_s (wall clock, at least SENSOR_GRACE_S; real
        time only) an odometry fault, said again with every scan so the goal's fault grace runs out
        and it ends `fault` rather than waiting in prepare_map for good."""
        if self.lockstep:
            return
        now = time.monotonic()
        if self._no_odom_since is None:
            self._no_odom_since = now
        silent = now - self._no_odom_since
        if silent <= max(self.scan_timeout_s, SENSOR_GRACE_S):
            return
        why = f"no {self.pose_topic.name} message for {silent:.1f} s while scans go on: stopping"
        if ODOMETRY not in self._device_faults:
            self.bus.report_error(self.pose_topic.name, m.ErrorKind.MISSING.value, why)
            self._sensor_fault(ODOMETRY, why, self._last_stamp)
            return
        self._mute = True             # the scan's one command is the caller's stop
        try:
            self._apply(nav.Fault(stamp=self._last_stamp, reason=self._device_faults[ODOMETRY]))
        finally:
            self._mute = False

    def _odometry_watch(self, odom: m.Odom) -> None:
        """Scans that go on while odometry stops (a dead base link, a driver hung) would drive the
        robot on a frozen pose: after scan_timeout_s (wall clock, real time only: in lockstep each scan
        comes with its pose) without a new odometry message, a fault stops it until one comes."""
        now = time.monotonic()
        if odom is not self._odom_seen:
            prev, prev_wall = self._odom_seen, self._odom_wall
            self._odom_seen, self._odom_wall = odom, now
            self._sensor_fault(ODOMETRY, None, self._last_stamp)
            self._speed_watch(odom)
            if self.pose_topic is T.ODOM and prev is not None:
                self._jump_watch(prev, odom, now - prev_wall)
            return
        silent = now - self._odom_wall
        if not self.lockstep and silent > max(self.scan_timeout_s, SENSOR_GRACE_S):
            self._sensor_fault(ODOMETRY, f"no new odometry for {silent:.1f} s while scans go on: stopping",
                               self._last_stamp)

    def _speed_watch(self, odom: m.Odom) -> None:
        """Odometry whose velocities the base cannot have (twice its limits and more; within the
        message's bounds) is a fault: the controller plans from the velocity it is told, and would
        hold the robot where it stands. Cleared by the next plausible message."""
        v_max, w_max = self.limits
        if abs(odom.v) > 2.0 * v_max + JUMP_SLACK_M or abs(odom.w) > 2.0 * w_max + JUMP_SLACK_RAD:
            if ODOMETRY_SPEED not in self._device_faults:
                self.bus.report_error(self.pose_topic.name, m.ErrorKind.INVALID.value,
                                      f"velocity v={odom.v:g} m/s, w={odom.w:g} rad/s beyond the robot's "
                                      f"(v_max {v_max:.3g} m/s, w_max {w_max:.3g} rad/s)")
            self._sensor_fault(ODOMETRY_SPEED, f"it reports v={odom.v:.2f} m/s, w={odom.w:.2f} rad/s, more than "
                                               f"the robot can (v_max {v_max:.3g}, w_max {w_max:.3g}): stopping",
                               self._last_stamp)
        elif ODOMETRY_SPEED in self._device_faults:
            self._sensor_fault(ODOMETRY_SPEED, None, self._last_stamp)

    def _jump_watch(self, prev: m.Odom, odom: m.Odom, wall_dt: float) -> None:
        """Odometry that moves farther between two messages than the base can (a driver's reset, a
        glitch, a forged pose) is a fault: the robot stops, the goal holds. The new pose is taken as
        the robot's once odometry has been steady for SENSOR_GRACE_S of its stamps; the goal then
        resumes from there (or ends `fault` if that takes longer than navigator.fault_grace_s).
        Only for raw odometry: the localiser's pose may jump when it corrects."""
        dt = odom.stamp - prev.stamp
        if not 0.0 < dt <= 2.0:        # stamps re-based or paused: the wall clock's gap, bounded
            dt = min(2.0, max(0.1, wall_dt))
        step = math.hypot(odom.x - prev.x, odom.y - prev.y)
        turn = abs(math.remainder(odom.theta - prev.theta, math.tau))
        v_max, w_max = self.limits
        if step > 2.0 * v_max * dt + JUMP_SLACK_M or turn > 2.0 * w_max * dt + JUMP_SLACK_RAD:
            self._jumped_at = odom.stamp
            self._sensor_fault(ODOMETRY_JUMP, f"the pose moved {step:.2f} m and {turn:.2f} rad in {dt:.2f} s, "
                                              f"more than the robot can (v_max {v_max:.3g} m/s, w_max {w_max:.3g} "
                                              f"rad/s): stopping", self._last_stamp)
        elif self._jumped_at is not None and (odom.stamp - self._jumped_at >= SENSOR_GRACE_S
                                              or odom.stamp < self._jumped_at):
            self._jumped_at = None
            self._sensor_fault(ODOMETRY_JUMP, None, self._last_stamp)

    async def _watchdog(self):
        resent = 0.0
        while True:
            await asyncio.sleep(min(0.1, self.scan_timeout_s / 4))
            silent = time.monotonic() - self._last_scan_wall
            if silent <= self.scan_timeout_s or self._holding:   # a lockstep hold is not a silent laser
                continue
            if self.lockstep and self.commands == 0:
                # A lockstep simulator sends its first scan when its run starts: silence until then is
                # not a fault, and a fault would carry wall time into the run's message time.
                continue
            # With no scans, message time stands still; in real time let the wall clock carry it so
            # that the navigator's fault grace can run out and end the goal. In lockstep time is the
            # simulator's: a paused simulator pauses it (and the planner pairs requests by stamp
            # with the scans' map updates, which a carried stamp would never meet).
            stamp = self._last_stamp if self.lockstep else self._scan_stamp + silent
            if not self._watchdog_fault:
                self._watchdog_fault = True
                log.warning("no laser scan for %.1f s: stopping", silent)
            elif silent - resent < 0.5:
                continue
            resent = silent
            # Before the first scan there is no scan to answer (and navd has commanded nothing):
            # the fault shows in the state, but no cmd_vel goes out with a stamp no scan had.
            self._mute = self._clock.last_stamp is None
            try:
                self._apply(nav.Fault(stamp=self._stamp(stamp), reason=self._silence_reason(silent)))
            finally:
                muted, self._mute = self._mute, False
            if not muted and self._cmd is not None:
                # The state machine commands zero on a fault; say it again for a base that missed it
                # (not counted: a repeat of the fault's own command).
                self._cmd.put(m.CmdVel(stamp=self._cmd_stamp, v=0.0, w=0.0))

    async def _state_timer(self):
        while True:
            await asyncio.sleep(self.state_period)
            self._publish_state()

    def goal_record(self) -> P.GoalRecord | None:
        """The goal being pursued, as the state keeper saves it (None when idle)."""
        if not nav.is_active(self.s):
            return None
        g = self.s.goal
        if g is None:
            return None
        return P.GoalRecord(goal_id=g.goal_id, x=g.x, y=g.y, theta=g.theta, tolerance=g.tolerance,
                            state=self.s.state.value, stamp=g.stamp)

    async def _publish_abort_result(self, rec: P.GoalRecord) -> None:
        # As for errors below: wait (bounded) for a listener, so the result is not put into the void.
        for _ in range(100):
            if self._result_pub.matching():
                break
            await asyncio.sleep(0.1)
        self._publish_result(rec.goal_id, m.GoalOutcome.ABORTED, P.ABORT_REASON)

    def _abort_restored(self, rec: P.GoalRecord) -> None:
        """The goal the previous run died on ends as `aborted` and is not resumed: the robot may have
        been moved since, and an operator should decide. Its result stays in the state until the next goal."""
        log.warning("goal %s was active (%s) when the daemon stopped: aborted (%s); not resumed",
                    rec.goal_id, rec.state or "?", P.ABORT_REASON)
        tol = rec.tolerance if rec.tolerance is not None and rec.tolerance > 0 else self.cfg.goal_tolerance
        goal = nav.ActiveGoal(rec.goal_id, rec.x, rec.y, rec.theta, tol, 0.0)
        self.s = dataclasses.replace(self.s, state=nav.Phase.STOP, goal=goal,
                                     outcome=nav.Outcome(nav.OutcomeKind.ABORTED, P.ABORT_REASON))
        self._publish_state()

    async def _report_abort(self, rec: P.GoalRecord) -> None:
        # The operator's session reconnects after the restart: wait (bounded) until someone listens
        # on errors, so the result is not published into the void.
        pub = self.bus.publisher(T.ERRORS)
        for _ in range(100):
            if pub.matching():
                break
            await asyncio.sleep(0.1)
        self.bus.report_error(self.name, nav.OutcomeKind.ABORTED.value, P.ABORT_REASON, goal_id=rec.goal_id)

    def end_on_stop(self, persisted: bool) -> None:
        """Called by the app on the way out: a goal still active ends as aborted now, unless the
        state keeper saved it (then the restarted daemon reports it, once)."""
        if persisted or not nav.is_active(self.s) or self.s.goal is None:
            return
        try:
            self._publish_result(self.s.goal.goal_id, m.GoalOutcome.ABORTED, "the daemon stopped")
        except Exception as exc:
            log.warning("could not publish the goal's result: %s", exc)

    def stop_motion(self) -> None:
        """Called by the app on the way out: command zero velocity (a no-op before run() started)."""
        if self._cmd is None:
            return
        try:
            self._cmd.put(m.CmdVel(stamp=self._cmd_stamp, v=0.0, w=0.0))
        except Exception as exc:
            log.warning("could not command stop: %s", exc)

    async def run(self, started: asyncio.Event) -> None:
        b = self.bus
        self._cmd = b.publisher(T.CMD_VEL)
        self._tick_done = b.publisher(T.TICK_DONE)
        self._plan_req = b.publisher(T.PLAN_REQUEST)
        self._state_pub = b.publisher(T.STATE)
        self._targ = b.publisher(T.TARGET)
        self._result_pub = b.publisher(T.GOAL_RESULT)
        subs = dict(goal=b.subscribe(T.GOAL), cancel=b.subscribe(T.CANCEL), estop=b.subscribe(T.ESTOP),
                    path=b.subscribe(T.PATH, local=True),    # the planner's, in this process: nobody else's
                    device=b.subscribe(T.DEVICE, local=True),            # the in-process drivers'
                    remote_device=b.subscribe(T.DEVICE, remote=True),    # any other session's
                    progress=b.subscribe(T.PLANNER_PROGRESS, local=True))
        # fail safe: an e-stop request that is not clearly one (a wrong type, a missing or extra field,
        # garbage) engages; only a well-formed {"engage": false} releases
        estops = subs["estop"]
        assert isinstance(estops, Subscription)
        estops.invalid = lambda: m.Estop(engage=True)
        goals = subs["goal"]
        assert isinstance(goals, Subscription)
        goals.keep_dropped(RELIABLE_INBOX)     # goals a flood pushes out still get their result
        b.queryable(T.STATE, lambda params: self.state_message())
        b.queryable(T.GOAL_RESULT, self.result_answer)
        self._watch_bad_goals()
        b.serve_stats()
        b.declare_alive(self.name)
        self._last_scan_wall = time.monotonic()
        self._apply(nav.MapReady(stamp=0.0))
        rec = self.restored_goal
        if rec is not None:
            self._abort_restored(rec)
        if self.restored_estop:
            # engaged when the last run stopped (or died): nobody has released it since
            log.warning("estop ENGAGED: it was engaged when the daemon last stopped; release it to move")
            self._apply(nav.EstopReceived(stamp=0.0, engaged=True))
            self.bus.report_error(self.name, "estop_restored", "the e-stop was engaged when the daemon last "
                                  "stopped: it stays engaged until released")
        started.set()
        async with asyncio.TaskGroup() as tg:
            if rec is not None:
                async def report(rec=rec):
                    await asyncio.gather(self._report_abort(rec), self._publish_abort_result(rec))
                    self.restore_reported.set()
                tg.create_task(report())
            else:
                self.restore_reported.set()
            tg.create_task(self._goals(subs["goal"]))
            tg.create_task(self._cancels(subs["cancel"]))
            tg.create_task(self._estops(subs["estop"]))
            tg.create_task(self._paths(subs["path"]))
            tg.create_task(self._planner_progress(subs["progress"]))
            tg.create_task(self._devices(subs["device"], local=True))
            tg.create_task(self._devices(subs["remote_device"], local=False))
            tg.create_task(self._watchdog())
            tg.create_task(self._state_timer())
