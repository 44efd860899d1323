"""Daemon and simulator as separate processes over real zenoh on 127.0.0.1: goals, cancel, estop, faults."""
from __future__ import annotations

import asyncio
import json

import pytest
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import zenoh_config
from tests.integration.rig import daemon_rig, start_sim, wait_alive, wait_state

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
async def rig(tmp_path):
    async with daemon_rig(tmp_path) as (ep, bus, procs):
        yield tmp_path, ep, bus, procs


async def test_reaches_goal_in_lockstep(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    states = bus.subscribe(T.STATE, latest_only=False)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    bus.publish(T.GOAL, m.Goal(id="g1", x=3.5, y=2.0))
    st = await wait_state(states, lambda s: s.goal_id == "g1" and s.outcome is not None, 120, "outcome")
    assert st.outcome == "reached", st
    assert abs(st.x - 3.5) < 0.2 and abs(st.y - 2.0) < 0.2


async def test_json_goal_from_plain_zenoh_and_goal_in_wall_refused(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    states = bus.subscribe(T.STATE, latest_only=False)
    errors = bus.subscribe(T.ERRORS)
    await wait_alive(bus, {"sim"})
    plain = zenoh.open(zenoh_config("client", [], [ep]))
    try:
        await asyncio.sleep(0.3)
        # inside the central block of open_room (4.5..5.5 m): must be refused with a reason
        plain.put("navd/r1/goal", json.dumps({"id": "wall", "x": 5.0, "y": 5.0}),
                  encoding=zenoh.Encoding.APPLICATION_JSON)
        st = await wait_state(states, lambda s: s.goal_id == "wall" and s.outcome is not None, 30)
        assert st.outcome == "refused" and "goal" in st.reason and "nearest free" in st.reason
        err = await errors.next(timeout=5)
        assert err.goal_id == "wall"
        # garbage on the goal topic: counted and reported, the daemon keeps going
        plain.put("navd/r1/goal", b"\x00\x01 not a goal")
        err = await errors.next(timeout=5)
        assert err.kind in ("decode", "invalid") and err.source == "goal"
        plain.put("navd/r1/goal", json.dumps({"id": "ok", "x": 2.5, "y": 1.5}),
                  encoding=zenoh.Encoding.APPLICATION_JSON)
        st = await wait_state(states, lambda s: s.goal_id == "ok" and s.outcome is not None, 120)
        assert st.outcome == "reached"
    finally:
        plain.close()


def answered_after(cmds, stamp):
    """The commands that answer scans later than `stamp`.

    zenoh-python runs each subscriber's callbacks on its own thread, so a command published before
    a state message can reach this process after it: what was in flight when the state said
    "estop" or "cancelled" is not what the robot was told after it.
    """
    return [c for c in cmds if c.stamp > stamp]


async def test_cancel_and_estop_stop_the_robot(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "4"))
    states = bus.subscribe(T.STATE, latest_only=False)
    cmds = bus.subscribe(T.CMD_VEL)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    bus.publish(T.GOAL, m.Goal(id="far", x=9.0, y=1.0))
    await wait_state(states, lambda s: s.goal_id == "far" and s.state == "follow_path", 30)
    await asyncio.sleep(1.0)
    assert any(c.v > 0.05 for c in cmds.drain()), "the robot should be driving"

    bus.publish(T.ESTOP, m.Estop(engage=True))
    st = await wait_state(states, lambda s: s.estop, 10, "estop")
    await asyncio.sleep(1.0)
    held = answered_after(cmds.drain(), st.stamp)
    assert len(held) >= 5 and all(c.v == 0.0 and c.w == 0.0 for c in held), held
    bus.publish(T.ESTOP, m.Estop(engage=False))
    await wait_state(states, lambda s: not s.estop and s.state == "follow_path", 20, "release")
    await asyncio.sleep(1.0)
    assert any(c.v > 0.05 for c in cmds.drain()), "released: driving again"

    bus.publish(T.CANCEL, m.Cancel(id="far"))
    st = await wait_state(states, lambda s: s.goal_id == "far" and s.outcome is not None, 10)
    assert st.outcome == "cancelled"
    await asyncio.sleep(1.0)
    after = answered_after(cmds.drain(), st.stamp)
    assert len(after) >= 5 and all(c.v == 0.0 and c.w == 0.0 for c in after), after


async def test_simulator_death_is_a_fault_and_recovery_resumes(rig):
    tmp, ep, bus, procs = rig
    sim = start_sim(tmp, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "4")
    procs.append(sim)
    states = bus.subscribe(T.STATE, latest_only=False)
    cmds = bus.subscribe(T.CMD_VEL)
    await wait_alive(bus, {"sim"})
    await asyncio.sleep(0.3)
    bus.publish(T.GOAL, m.Goal(id="g", x=9.0, y=1.0))
    await wait_state(states, lambda s: s.goal_id == "g" and s.state == "follow_path", 30)
    await asyncio.sleep(0.5)
    sim.kill()
    st = await wait_state(states, lambda s: s.fault is not None, 10, "fault")
    assert "scan" in st.fault
    await asyncio.sleep(0.3)
    stop = cmds.drain()
    assert stop and stop[-1].v == 0.0 and stop[-1].w == 0.0, "the last command after the fault is a stop"
    # the simulator comes back: the fault clears and the goal goes on
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "4", name="sim2"))
    st = await wait_state(states, lambda s: s.fault is None and s.goal_id == "g" and s.state == "follow_path"
                          and s.outcome is None, 60, "recovery")
    await asyncio.sleep(1.0)
    assert any(c.v > 0.05 for c in cmds.drain())


def _navctl(ep, *args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, *args],
                          capture_output=True, text=True, timeout=60)


async def test_navctl_against_a_running_daemon(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "2"))
    await wait_alive(bus, {"sim"})
    refused = await asyncio.to_thread(_navctl, ep, "goal", "5.0", "5.0")
    assert refused.returncode == 1 and "refused" in refused.stderr and "nearest free" in refused.stderr
    ok = await asyncio.to_thread(_navctl, ep, "goal", "8.0", "1.5", "--id", "cli")
    assert ok.returncode == 0 and "accepted" in ok.stdout, ok.stderr
    st = await asyncio.to_thread(_navctl, ep, "status")
    assert st.returncode == 0 and "goal=cli" in st.stdout
    assert (await asyncio.to_thread(_navctl, ep, "estop")).returncode == 0
    st = await asyncio.to_thread(_navctl, ep, "status", "--json")
    assert json.loads(st.stdout)["estop"] is True
    assert (await asyncio.to_thread(_navctl, ep, "estop", "--release")).returncode == 0
    assert (await asyncio.to_thread(_navctl, ep, "cancel")).returncode == 0
    out = tmp / "map.png"
    mp = await asyncio.to_thread(_navctl, ep, "map", "--out", str(out))
    assert mp.returncode == 0 and out.stat().st_size > 100
    w = await asyncio.to_thread(_navctl, ep, "watch", "--count", "2", "--duration", "10")
    assert w.returncode == 0 and w.stdout.count("state=") == 2


def test_navctl_without_a_daemon_says_so(tmp_path):
    from tests.conftest import free_port
    out = _navctl(f"tcp/127.0.0.1:{free_port()}", "--connect-timeout", "0.5", "status")
    assert out.returncode == 1 and "cannot reach robot r1" in out.stderr and "Traceback" not in out.stderr
