"""The navigator node's own bookkeeping, without a bus (a stand-in records what it reports)."""
from __future__ import annotations

import collections
import contextlib

from navd import messages as m
from navd import navigator as nav
from navd import topics as T
from navd.nodes.navigator_node import (DEVICE_TABLE, LASER_VIEW, MAX_DEVICES, ODOMETRY, ODOMETRY_JUMP, ODOMETRY_SPEED,
                                       SCAN_CLOCK, NavigatorNode)


class _Bus:
    def __init__(self) -> None:
        self.reported: list[tuple[str, str, str]] = []
        self.errors: collections.Counter = collections.Counter()
        self.clock_rebases: collections.Counter = collections.Counter()

    def report_error(self, source: str, kind: str, detail: str, goal_id: str | None = None) -> None:
        self.reported.append((source, kind, detail))

    def boundary(self, source: str, node: str = ""):
        return contextlib.nullcontext()     # errors raise: a test sees them


def test_device_faults_under_ever_new_names_stay_bounded_and_still_hold_the_robot():
    bus = _Bus()
    node = NavigatorNode(bus, nav.NavigatorConfig())      # type: ignore[arg-type]  # the stand-in
    sent: list[m.CmdVel] = []
    node._cmd = type("P", (), {"put": lambda self, c: sent.append(c)})()   # type: ignore[assignment]
    for k in range(5 * MAX_DEVICES):
        node._device(m.DeviceStatus(stamp=float(k), device=f"dev{k}", ok=False, reason="forged"), local=False)
    assert len(node._device_faults) == MAX_DEVICES + 1          # the 32 kept, and the full table
    assert DEVICE_TABLE in node._device_faults and len(node._refused_devices) == 4 * MAX_DEVICES
    assert node.s.fault is not None and sent and sent[-1].v == 0.0   # in fault: the robot is held
    assert sum("more than" in d for _, _, d in bus.reported) == 4 * MAX_DEVICES
    for k in range(MAX_DEVICES):                           # each kept name's ok clears its own ...
        node._device(m.DeviceStatus(stamp=1e3 + k, device=f"dev{k}", ok=True), local=False)
    assert list(node._device_faults) == [DEVICE_TABLE] and node.s.fault is not None   # ... the rest still hold
    for k in range(MAX_DEVICES, 5 * MAX_DEVICES):
        node._device(m.DeviceStatus(stamp=2e3 + k, device=f"dev{k}", ok=True), local=False)
    assert not node._device_faults and node.s.fault is None


def test_another_sessions_ok_does_not_clear_the_daemons_own_driver_fault():
    bus = _Bus()
    node = NavigatorNode(bus, nav.NavigatorConfig())      # type: ignore[arg-type]
    node._cmd = type("P", (), {"put": lambda self, c: None})()   # type: ignore[assignment]
    node._device(m.DeviceStatus(stamp=1.0, device="p2os", ok=False, reason="port gone"), local=True)
    node._device(m.DeviceStatus(stamp=2.0, device="p2os", ok=True), local=False)          # a forged ok
    assert node.s.fault is not None and "port gone" in node.s.fault
    assert any("only it can clear it" in d for _, _, d in bus.reported)
    node._device(m.DeviceStatus(stamp=3.0, device="p2os", ok=False, reason="forged"), local=False)
    node._device(m.DeviceStatus(stamp=4.0, device="p2os", ok=True), local=True)            # the driver's own
    assert node.s.fault is not None and "forged" in node.s.fault     # the remote one is its own fault
    node._device(m.DeviceStatus(stamp=5.0, device="p2os", ok=True), local=False)
    assert node.s.fault is None and not node._device_faults


def _ticking(pose_topic=None):
    node = NavigatorNode(_Bus(), nav.NavigatorConfig(), **({} if pose_topic is None else  # type: ignore[arg-type]
                                                           {"pose_topic": pose_topic}))
    sent: list[m.CmdVel] = []
    node._cmd = type("P", (), {"put": lambda self, c: sent.append(c)})()   # type: ignore[assignment]
    return node, sent


def _tick(node, t: float, x: float, theta: float = 0.0, problem: str | None = None) -> None:
    a = m.Avoidance(stamp=t, v=0.2, w=0.0, active=False, nearest=float("inf"))
    node._tick(a, m.Odom(stamp=t, x=x, y=0.0, theta=theta, v=0.2), problem)


def test_odometry_faster_than_the_robot_holds_it_until_odometry_is_steady_again():
    node, sent = _ticking()
    for k in range(5):
        _tick(node, 0.1 * k, 0.05 * k)                  # 0.5 m/s: the base can (v_max 0.75)
    assert node.s.fault is None
    _tick(node, 0.5, 5.2)                               # 5 m in 0.1 s
    assert ODOMETRY_JUMP in node._device_faults and node.s.fault is not None
    assert "5.00 m" in node._device_faults[ODOMETRY_JUMP] and sent[-1].v == 0.0
    for k in range(1, 10):                              # steady, but not yet for SENSOR_GRACE_S
        _tick(node, 0.5 + 0.1 * k, 5.2 + 0.05 * k)
    assert ODOMETRY_JUMP in node._device_faults
    _tick(node, 1.5, 5.7)
    assert ODOMETRY_JUMP not in node._device_faults and node.s.fault is None
    _tick(node, 1.6, 5.7, theta=3.0)                    # half a turn in 0.1 s: a jump too
    assert ODOMETRY_JUMP in node._device_faults


def test_the_localisers_pose_may_jump_when_it_corrects():
    node, _ = _ticking(T.POSE)
    _tick(node, 0.0, 0.0)
    _tick(node, 0.1, 3.0)
    assert ODOMETRY_JUMP not in node._device_faults and node.s.fault is None


def test_a_scan_that_does_not_look_where_the_robot_goes_is_a_laser_fault_while_it_lasts():
    node, sent = _ticking()
    _tick(node, 0.0, 0.0)
    _tick(node, 0.1, 0.02, problem="the scan looks from 0.0 to 0.0 deg (1 readings)")
    assert node.s.fault is not None and "1 readings" in node._device_faults[LASER_VIEW] and sent[-1].v == 0.0
    _tick(node, 0.2, 0.04)
    assert LASER_VIEW not in node._device_faults and node.s.fault is None


class _Sub:
    def __init__(self, *items) -> None:
        self.items = list(items)

    def __aiter__(self):
        return self

    async def __anext__(self):
        if not self.items:
            raise StopAsyncIteration
        return self.items.pop(0)

    def take_dropped(self) -> list:
        return []


class _Pub:
    def __init__(self) -> None:
        self.sent: list = []

    def put(self, msg) -> None:
        self.sent.append(msg)


async def test_a_cancel_that_overtakes_its_goal_still_cancels_it():
    # zenoh orders messages within a key: a cancel sent right after its goal can come first
    bus = _Bus()
    node = NavigatorNode(bus, nav.NavigatorConfig())      # type: ignore[arg-type]  # the stand-in
    node._cmd, node._result_pub, node._state_pub = _Pub(), _Pub(), _Pub()   # type: ignore[assignment]
    node._apply(nav.MapReady(stamp=0.0))
    await node._cancels(_Sub(m.Cancel(id="c1")))
    assert any(k == "cancel_unmatched" and "cancelled if it comes" in d for _, k, d in bus.reported)
    await node._goals(_Sub(m.Goal(id="c1", x=1.0, y=1.0), m.Goal(id="c2", x=2.0, y=1.0)))
    results = [(r.goal_id, r.outcome) for r in node._result_pub.sent]
    assert ("c1", m.GoalOutcome.CANCELLED) in results
    assert node.s.goal is not None and node.s.goal.goal_id == "c2" and nav.is_active(node.s)   # not touched
    # a cancel of a goal that has ended already is late, not early: a new goal of that id goes on
    await node._cancels(_Sub(m.Cancel(id="c1")))
    await node._goals(_Sub(m.Goal(id="c1", x=1.0, y=2.0)))
    assert nav.is_active(node.s) and node.s.goal.goal_id == "c1"


def test_a_restarted_scan_source_is_not_a_stuck_clock_but_a_repeated_stamp_is():
    node, _ = _ticking()
    for k in range(5):
        _tick(node, 0.1 * k, 0.0)
    node._newest_raw_wall -= 5.0          # the simulator was away 5 s (the watchdog's business) ...
    _tick(node, 0.0, 0.0)                 # ... and counts up again from its own 0
    assert SCAN_CLOCK not in node._device_faults
    node._newest_raw_wall -= 5.0          # the same stamp for 5 s while scans go on: stuck
    _tick(node, 0.0, 0.0)
    assert SCAN_CLOCK in node._device_faults
    _tick(node, 0.1, 0.0)
    assert SCAN_CLOCK not in node._device_faults


def test_scan_stamps_that_go_back_again_and_again_are_a_scan_clock_fault_not_restarts():
    # a clock running backwards: the scans between are dropped as late by the avoider, and every
    # ~0.5 s one is far enough back to count as a restarted source; nothing was named, and the
    # robot crept on re-based stamps
    from navd.nodes import navigator_node as N

    node, sent = _ticking()
    for k in range(5):
        _tick(node, 10.0 + 0.1 * k, 0.0)
    _tick(node, 1.0, 0.0)                       # one restart (a simulator started again): no fault
    for k in range(5):
        _tick(node, 1.1 + 0.1 * k, 0.0)
    assert SCAN_CLOCK not in node._device_faults
    _tick(node, 0.9, 0.0)
    assert SCAN_CLOCK not in node._device_faults   # two in 10 s: could still be restarts
    _tick(node, 0.3, 0.0)                       # the third
    assert SCAN_CLOCK in node._device_faults and "went back 3 times" in node._device_faults[SCAN_CLOCK]
    assert node.s.fault is not None and sent[-1].v == 0.0
    for k in range(5):                          # forward again: held ...
        _tick(node, 0.4 + 0.1 * k, 0.0)
    assert SCAN_CLOCK in node._device_faults
    node._went_back = type(node._went_back)((w - N.BACK_WINDOW_S - 1 for w in node._went_back),
                                            maxlen=N.BACK_COUNT)
    _tick(node, 1.0, 0.0)                       # ... until BACK_WINDOW_S without going back
    assert SCAN_CLOCK not in node._device_faults and node.s.fault is None


def test_scans_with_no_odometry_ever_end_the_goal_as_a_fault_and_say_why():
    node, sent = _ticking()
    node._result_pub, node._state_pub, node._targ, node._plan_req = _Pub(), _Pub(), _Pub(), _Pub()   # type: ignore[assignment]
    node._apply(nav.MapReady(stamp=0.0))
    node._apply(nav.GoalReceived(stamp=0.0, goal_id="g", x=3.0, y=0.0))
    a = m.Avoidance(stamp=0.0, v=0.0, w=0.0, active=False, nearest=float("inf"))
    node._tick(a, None)
    assert ODOMETRY not in node._device_faults           # the first scan may overtake the first pose
    node._no_odom_since -= 5.0                            # 5 s of scans and never a pose
    for k in range(1, 3):
        node._tick(m.Avoidance(stamp=0.1 * k, v=0.0, w=0.0, active=False, nearest=float("inf")), None)
    assert ODOMETRY in node._device_faults and node.s.fault is not None
    assert any(src == "odom" and kind == m.ErrorKind.MISSING for src, kind, _ in node.bus.reported)
    for k in range(3, 120):                               # 12 s of scans: past the fault grace (10 s)
        n = len(sent)
        node._tick(m.Avoidance(stamp=0.1 * k, v=0.0, w=0.0, active=False, nearest=float("inf")), None)
        assert len(sent) == n + 1 and sent[-1].v == 0.0   # one command per scan, a stop
    assert node.s.outcome is not None and node.s.outcome.kind is nav.OutcomeKind.FAULT   # the grace ran out
    assert [r.outcome for r in node._result_pub.sent] == [m.GoalOutcome.FAULT]
    _tick(node, 12.0, 0.0)                                # odometry at last: the fault clears
    assert ODOMETRY not in node._device_faults


def test_odometry_reporting_a_velocity_the_base_cannot_have_is_a_fault_while_it_lasts():
    node, sent = _ticking()
    _tick(node, 0.0, 0.0)
    node._tick(m.Avoidance(stamp=0.1, v=0.2, w=0.0, active=False, nearest=float("inf")),
               m.Odom(stamp=0.1, x=0.0, y=0.0, theta=0.0, v=30.0, w=50.0))
    assert ODOMETRY_SPEED in node._device_faults and node.s.fault is not None and sent[-1].v == 0.0
    assert any(k == "invalid" and "v=30" in d for _, k, d in node.bus.reported)
    _tick(node, 0.2, 0.0)
    assert ODOMETRY_SPEED not in node._device_faults and node.s.fault is None


def test_every_command_is_held_to_the_bases_limits():
    node, sent = _ticking()
    node.limits = (0.5, 1.0)
    node._put_cmd(m.CmdVel(stamp=0.0, v=-5.0, w=3.0))
    node._put_cmd(m.CmdVel(stamp=0.1, v=0.3, w=-0.2))
    assert [(c.v, c.w) for c in sent] == [(-0.5, 1.0), (0.3, -0.2)]


def test_a_silent_laser_fault_says_what_the_devices_said_of_it():
    node, _ = _ticking()
    assert node._silence_reason(3.04) == "no laser scan for 3.0 s"
    node._device(m.DeviceStatus(stamp=1.0, device="lms200", ok=False,
                                reason="bad_telegrams: 3 telegrams in a row refused"))
    assert node._silence_reason(3.04) == ("no laser scan for 3.0 s "
                                          "(lms200: bad_telegrams: 3 telegrams in a row refused)")
    assert node.s.fault is not None and "bad_telegrams" in node.s.fault


def test_a_laser_whose_scans_are_all_dropped_as_late_is_not_called_silent():
    node, _ = _ticking()
    node.on_late_scan(4.2, 4.2)                     # the avoider dropped a repeat of the scan t=4.2
    why = node._silence_reason(3.04)
    assert why.startswith("no new laser scan for 3.0 s (scan clock: scans come, but none newer than t=4.200"), why


class _Pub:
    def __init__(self) -> None:
        self.sent: list = []

    def put(self, msg) -> None:
        self.sent.append(msg)

    def matching(self) -> bool:
        return True


def test_a_malformed_goal_naming_an_active_or_ended_goal_leaves_its_one_result_alone():
    bus = _Bus()
    node = NavigatorNode(bus, nav.NavigatorConfig())      # type: ignore[arg-type]
    node._cmd, node._state_pub, node._targ, node._plan_req = _Pub(), _Pub(), _Pub(), _Pub()  # type: ignore[assignment]
    results = node._result_pub = _Pub()                   # type: ignore[assignment]
    node._apply(nav.MapReady(stamp=0.0))
    node._apply(nav.GoalReceived(stamp=1.0, goal_id="g1", x=1.0, y=1.0))
    node._check_bad_goal(b'{"id":"g1","x":1e9,"y":0}', "application/json")    # a re-aim with a typo
    assert results.sent == [] and nav.is_active(node.s)
    assert any("'g1' is active" in d for _, _, d in bus.reported)
    node._apply(nav.CancelReceived(stamp=2.0, goal_id="g1"))
    assert [r.outcome for r in results.sent] == [m.GoalOutcome.CANCELLED]
    node._check_bad_goal(b'{"id":"g1"}', "application/json")                  # after it ended
    assert len(results.sent) == 1 and node.result_answer({"id": "g1"}).outcome is m.GoalOutcome.CANCELLED
    assert any("'g1' has ended" in d for _, _, d in bus.reported)
    node._check_bad_goal(b'{"id":"g2","x":1e9,"y":0}', "application/json")    # a new id: refused, as before
    assert [r.goal_id for r in results.sent] == ["g1", "g2"] and results.sent[-1].outcome is m.GoalOutcome.REFUSED


def test_goals_an_overflowing_inbox_dropped_each_get_their_one_result():
    # a flood of goals faster than the loop takes them: the inbox keeps the newest 4096 and the
    # ones it pushed out used to get no result at all (their senders waited for ever)
    import asyncio
    import threading

    from navd import bus as B
    from navd.bus import RELIABLE_INBOX, Subscription

    async def main():
        b = type("B", (), {"loop": asyncio.get_running_loop(), "_fan": lambda *a: type("F", (), {"add": lambda *a: None})(),
                           "errors": __import__("collections").Counter(), "report_error": lambda *a, **k: None,
                           "boundary": lambda self, *a: contextlib.nullcontext()})()
        sub = Subscription(b, T.GOAL, "r1", maxlen=RELIABLE_INBOX)
        node, _ = _ticking()
        results: list[m.GoalResult] = []
        node._result_pub = type("P", (), {"put": lambda self, r: results.append(r)})()   # type: ignore[assignment]
        node._publish_target = lambda: None              # type: ignore[method-assign]
        node._publish_state = lambda: None               # type: ignore[method-assign]
        node._plan_req = type("P", (), {"put": lambda self, r: None})()   # type: ignore[assignment]
        n = RELIABLE_INBOX + 25

        def flood():                                     # zenoh's thread, while the loop is busy
            for k in range(n):
                sub._push(B.encode(m.Goal(id=f"g{k}", x=1.0, y=1.0)), B.MSGPACK)
        sub.keep_dropped(RELIABLE_INBOX)
        t = threading.Thread(target=flood)
        t.start()
        t.join()
        sub._event.set()
        task = asyncio.ensure_future(node._goals(sub))
        for _ in range(3000):                            # 30 s at most
            await asyncio.sleep(0.01)
            if not sub._inbox:
                break
        await asyncio.sleep(0.05)
        if task.done():
            task.result()                                # an error in the goal task shows here
        task.cancel()
        return results, sub

    results, sub = asyncio.run(main())
    dropped = [r for r in results if r.reason.startswith("dropped")]
    assert sub.overflowed == 25 and [r.goal_id for r in dropped] == [f"g{k}" for k in range(25)]
    assert all(r.outcome == m.GoalOutcome.REFUSED for r in dropped)
    ids = [r.goal_id for r in results]
    # one result each: the dropped refused, the others preempted by the next; the last is active
    assert len(ids) == len(set(ids)) and set(ids) == {f"g{k}" for k in range(RELIABLE_INBOX + 24)}


def test_the_raw_goal_watch_keeps_at_most_an_inbox_of_payloads_waiting_for_the_loop():
    # every goal sample is also handed to the loop to answer a malformed one with a result; a flood
    # faster than the loop queued a callback (and its payload) per sample without bound
    import asyncio

    from navd.bus import RELIABLE_INBOX

    async def main():
        got = {}
        bus = _Bus()
        bus.loop = asyncio.get_running_loop()            # type: ignore[attr-defined]
        bus.robot = "r1"                                 # type: ignore[attr-defined]
        bus.session = type("S", (), {"declare_subscriber": lambda self, key, cb: got.setdefault("cb", cb)})()  # type: ignore[attr-defined]
        node = NavigatorNode(bus, nav.NavigatorConfig())  # type: ignore[arg-type]
        node._watch_bad_goals()
        sample = type("Sa", (), {"payload": type("P", (), {"to_bytes": lambda self: b"\xc1 junk"})(),
                                 "encoding": "application/msgpack"})()
        for _ in range(RELIABLE_INBOX + 900):            # the loop does not run meanwhile
            got["cb"](sample)
        held = (node._bad_waiting, node._bad_skipped)
        await asyncio.sleep(0.1)                          # the loop takes them
        return held, node._bad_waiting, bus.errors[(T.GOAL.name, "watch_flood")]

    (waiting, skipped), after, counted = asyncio.run(main())
    assert (waiting, skipped) == (RELIABLE_INBOX, 900) and after == 0
    assert counted == 900                                 # in the stats (navctl status --json)
