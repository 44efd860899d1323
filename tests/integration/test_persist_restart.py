"""kill -9 of a daemon that learned objects: the restarted daemon has them back, and the goal it died on
ends as `aborted` without the robot moving (issue 8, item 4)."""
from __future__ import annotations

import asyncio

import pytest

from navd import persist as P
from tests.integration.persist_rig import kill9_round

pytestmark = pytest.mark.timeout(300)


async def test_kill9_restores_learned_objects_and_aborts_the_goal(tmp_path):
    r = await kill9_round(tmp_path)
    assert r.learned >= 15                  # (polled at >= 20; a scan or two may pass before the kill)
    assert r.fraction >= 0.95, f"{r.restored} of {r.learned} object cells back"
    st = r.state_after
    assert st.goal_id == "g-persist" and st.outcome == "aborted" and st.reason == P.ABORT_REASON, st
    assert st.state == "stop"
    assert r.aborted_error is not None and r.aborted_error.goal_id == "g-persist"
    assert r.aborted_error.detail == P.ABORT_REASON
    res = r.aborted_result
    assert res is not None and (res.goal_id, res.outcome, res.reason) == ("g-persist", "aborted", P.ABORT_REASON)
    assert r.commands_after and all(c.v == 0.0 and c.w == 0.0 for c in r.commands_after)
    assert r.moved_m < 1e-6
    assert r.next_goal_state in ("follow_path", "reached")


async def test_corrupt_file_is_ignored_and_a_clean_stop_saves(tmp_path):
    import numpy as np

    from navd import messages as m
    from navd import topics as T
    from tests.integration.persist_rig import GOAL, _client, _poll_map, write_scenario
    from tests.integration.rig import DAEMON_NODES, Proc, start_daemon, wait_alive

    state = tmp_path / "state"
    state.mkdir()
    (state / P.FILE_NAME).write_bytes(b"\x00garbage from a power cut" * 7)
    # no periodic save within the test: what is in the file at the end was written on stop
    daemon, ep = start_daemon(tmp_path, state={"dir": str(state), "save_period_s": 3600.0})
    sim = Proc(["-m", "services.sim.cli", "serve", str(write_scenario(tmp_path)), "--connect", ep,
                "--realtime", "--speed-up", "2"], tmp_path / "sim.log")
    bus = await _client(ep, daemon)
    try:
        await wait_alive(bus, DAEMON_NODES | {"sim"}, proc=daemon)
        ignored = [ln for ln in daemon.text().splitlines() if "ignored" in ln]
        assert len(ignored) == 1 and "not a navd state file" in ignored[0] and "empty learned map" in ignored[0]
        assert (state / (P.FILE_NAME + ".rejected")).exists()
        bus.publish(T.GOAL, m.Goal(id="g-stop", x=GOAL[0], y=GOAL[1]))
        snap = await _poll_map(bus, lambda s: s.objects >= 10, 60)
        assert snap.objects >= 10
    finally:
        await bus.close()
        assert daemon.stop() == 0
        sim.stop()
    saved = P.read(state / P.FILE_NAME)
    cells, counts, _ = saved.arrays()
    assert len(cells) >= 10 and np.all(counts > 0)
    assert saved.goal is not None and saved.goal.goal_id == "g-stop"


async def test_an_engaged_estop_and_a_new_goal_survive_kill9_without_waiting_for_a_save_period(tmp_path):
    """The e-stop is engaged and a goal sent, then the daemon is killed at once: both were saved
    when they happened (no periodic save within the test), so the restarted daemon comes up
    engaged, reports the goal `aborted`, and a new goal does not move the robot until a release."""
    from navd import messages as m
    from navd import topics as T
    from tests.integration.persist_rig import _client
    from tests.integration.rig import DAEMON_NODES, Proc, start_daemon, start_sim, wait_alive, wait_state

    state = tmp_path / "state"
    daemon, ep = start_daemon(tmp_path, state={"dir": str(state), "save_period_s": 3600.0})
    procs = [daemon]
    bus = await _client(ep, daemon)
    try:
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        states = bus.subscribe(T.STATE, latest_only=False)
        bus.publish(T.ESTOP, m.Estop(engage=True))
        bus.publish(T.GOAL, m.Goal(id="g-held", x=3.0, y=1.0))
        await wait_state(states, lambda s: s.estop and s.goal_id == "g-held", 30, "engaged, goal held")
        await asyncio.sleep(1.0)                      # well within a prompt save, far from the period
        daemon.kill()
        daemon2 = Proc(["-m", "navd.cli", "run", "--config", str(tmp_path / "navd.toml")], tmp_path / "navd2.log")
        procs.append(daemon2)
        await wait_alive(bus, DAEMON_NODES, proc=daemon2)
        results = bus.subscribe(T.GOAL_RESULT)
        st = await bus.query(T.STATE, timeout=5.0)
        assert st is not None and st.estop, st
        assert "engaged when the daemon last stopped" in daemon2.text()
        res = await results.next(timeout=15)
        assert (res.goal_id, res.outcome) == ("g-held", "aborted")
        cmds = bus.subscribe(T.CMD_VEL, latest_only=False)
        procs.append(start_sim(tmp_path, ep, "--realtime", "--start", "1.0,1.0,0.0"))
        await wait_alive(bus, {"sim"}, proc=procs[-1])
        bus.publish(T.GOAL, m.Goal(id="g-after", x=3.0, y=1.0))
        await asyncio.sleep(3.0)
        sent = cmds.drain()
        assert sent and all(c.v == 0.0 and c.w == 0.0 for c in sent)   # held: nobody released it
        bus.publish(T.ESTOP, m.Estop(engage=False))
        await wait_state(states, lambda s: not s.estop and s.goal_id == "g-after" and s.state == "follow_path",
                         30, "released, driving")
    finally:
        await bus.close()
        for p in reversed(procs):
            p.stop()
