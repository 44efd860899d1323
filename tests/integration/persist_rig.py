"""One kill -9 round: learn objects, kill the daemon hard, start it again, see what came back.

Shared by tests/integration/test_persist_restart.py (which asserts) and benchmarks/bench_persist.py
(which prints the figures).
"""
from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navd import config as C
from navd import messages as m
from navd import persist as P
from navd import topics as T
from navd.bus import Bus
from tests.integration.rig import DAEMON_NODES, MAPS, Proc, start_daemon, wait_alive, wait_state

# Boxes the prior map does not have, on either side of the way from (1, 1) to the goal.
BOXES = [[2.4, 1.0, 2.8, 1.4], [1.0, 2.4, 1.4, 2.8]]
START = (1.0, 1.0, 0.7854)
GOAL = (8.6, 8.6)


@dataclass
class Round:
    learned: int            # object cells in the map just before kill -9
    restored: int           # of those, object cells in the map of the restarted daemon
    state_after: m.State    # the restarted daemon's state (query)
    aborted_error: m.Error | None
    commands_after: list    # cmd_vel of the restarted daemon with the simulator running again
    moved_m: float          # how far the simulated robot moved after the restart
    save_ms: str            # the daemon's own log line about its first save
    next_goal_state: str    # a new goal after the restart: the state it reached ("follow_path")
    aborted_result: m.GoalResult | None = None   # the goal_result of the goal the daemon died on

    @property
    def fraction(self) -> float:
        return self.restored / self.learned if self.learned else float("nan")


def write_scenario(tmp: Path) -> Path:
    p = tmp / "boxes.toml"
    p.write_text(C.to_toml({"name": "persist", "world": str(MAPS / "open_room.yaml"), "boxes": BOXES,
                            "start": list(START), "goal": list(GOAL)}))
    return p


def _objects(snap: m.MapSnapshot) -> set[tuple[int, int]]:
    layers = np.frombuffer(snap.layers, dtype=np.uint8).reshape(snap.height, snap.width)
    return set(map(tuple, np.argwhere((layers == 3) | (layers == 5)).tolist()))


async def _poll_map(bus: Bus, pred, timeout: float) -> m.MapSnapshot:
    end = time.monotonic() + timeout
    snap = None
    while time.monotonic() < end:
        snap = await bus.query(T.MAP, timeout=2.0)
        if snap is not None and pred(snap):
            return snap
        await asyncio.sleep(0.2)
    raise AssertionError(f"map condition not met within {timeout} s (last: {snap and snap.objects} objects)")


async def _client(ep: str, proc: Proc, timeout: float = 90.0) -> Bus:
    """A client session (it rides over daemon restarts); the daemon may take a while to listen."""
    import zenoh
    end = time.monotonic() + timeout
    while True:
        try:
            return await Bus.open("r1", mode="client", connect=[ep])
        except zenoh.ZError:
            if not proc.alive() or time.monotonic() > end:
                raise AssertionError(f"daemon not reachable at {ep}:\n{proc.text()[-3000:]}") from None
            await asyncio.sleep(0.5)


async def kill9_round(tmp: Path, min_cells: int = 20, save_period_s: float = 0.5) -> Round:
    state_dir = tmp / "state"
    scenario = write_scenario(tmp)
    daemon, ep = start_daemon(tmp, state={"dir": str(state_dir), "save_period_s": save_period_s})
    procs = [daemon]

    def sim(name: str) -> Proc:
        # real time x 2, so the robot is still on its way when the map has enough objects to judge
        p = Proc(["-m", "services.sim.cli", "serve", str(scenario), "--connect", ep, "--realtime", "--speed-up", "2"],
                 tmp / f"{name}.log")
        procs.append(p)
        return p

    bus = await _client(ep, daemon)
    try:
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        states = bus.subscribe(T.STATE, latest_only=False)
        sim1 = sim("sim1")
        await wait_alive(bus, {"sim"}, proc=sim1)
        await asyncio.sleep(0.3)
        bus.publish(T.GOAL, m.Goal(id="g-persist", x=GOAL[0], y=GOAL[1]))
        await wait_state(states, lambda s: s.goal_id == "g-persist" and s.state == "follow_path", 60, "driving")
        await _poll_map(bus, lambda s: s.objects >= min_cells, 60)
        sim1.kill()                    # hold the world still; the goal stays active (fault grace)
        await asyncio.sleep(max(1.5, 3 * save_period_s))
        before = await bus.query(T.MAP, timeout=2.0)
        st = await bus.query(T.STATE, timeout=2.0)
        assert st is not None and st.goal_id == "g-persist" and st.outcome is None, st
        daemon.kill()                  # SIGKILL: no clean stop, no final save
        assert (state_dir / P.FILE_NAME).exists()
    finally:
        await bus.close()

    daemon2 = Proc(["-m", "navd.cli", "run", "--config", str(tmp / "navd.toml")], tmp / "navd2.log")
    procs.append(daemon2)
    bus = await _client(ep, daemon2)
    try:
        errors = bus.subscribe(T.ERRORS)
        results = bus.subscribe(T.GOAL_RESULT)
        await wait_alive(bus, DAEMON_NODES, proc=daemon2)
        after = await bus.query(T.MAP, timeout=2.0)
        assert (after.width, after.height, after.origin_x, after.origin_y) == \
            (before.width, before.height, before.origin_x, before.origin_y)
        learned, back = _objects(before), _objects(after)
        state_after = await bus.query(T.STATE, timeout=2.0)
        err = None
        end = time.monotonic() + 15
        while err is None and time.monotonic() < end:
            try:
                e = await errors.next(timeout=max(0.1, end - time.monotonic()))
            except TimeoutError:
                break
            if e.kind == "aborted":
                err = e
        try:
            result = await results.next(timeout=10)
        except TimeoutError:
            result = None
        # the simulator comes back where the robot was left: nothing may move it
        truth = bus.subscribe(T.TRUTH)
        cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
        sim2 = sim("sim2")
        await wait_alive(bus, {"sim"}, proc=sim2)
        first = await truth.next(timeout=10)
        await asyncio.sleep(2.0)
        last = truth.latest() or first
        commands = cmds.drain()
        moved = float(np.hypot(last.x - first.x, last.y - first.y))
        line = next((ln for ln in daemon2.text().splitlines() if "saved the learned map" in ln), "")
        # an operator's next goal is served as usual
        states = bus.subscribe(T.STATE, latest_only=False)
        bus.publish(T.GOAL, m.Goal(id="g-next", x=3.0, y=1.0))
        nxt = await wait_state(states, lambda s: s.goal_id == "g-next" and s.state in ("follow_path", "stop"),
                               30, "the next goal")
        return Round(learned=len(learned), restored=len(learned & back), state_after=state_after,
                     aborted_error=err, commands_after=commands, moved_m=moved, save_ms=line,
                     next_goal_state=nxt.state if nxt.outcome is None else nxt.outcome, aborted_result=result)
    finally:
        await bus.close()
        for p in reversed(procs):
            p.stop()
