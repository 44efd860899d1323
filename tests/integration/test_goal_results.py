"""Goals with results, the operator CLI, the JSON mirror, the driver contract and the Python client,
against a real daemon process (and the real simulator) over zenoh on 127.0.0.1."""
from __future__ import annotations

import asyncio
import collections
import json
import math
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, zenoh_config
from navd.client import NavClient
from navd.grid import load_map_yaml
from services.sim.service import WorldSpec, build_world
from tests.conftest import ROOT
from tests.integration.rig import DAEMON_NODES, MAPS, daemon_rig, start_daemon, start_sim, wait_alive, wait_state

pytestmark = pytest.mark.timeout(300)


def navctl(ep: str, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=str(ROOT))


def navctl_proc(ep: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "navd.navctl", "--connect", ep, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(ROOT))


async def read_until(proc: subprocess.Popen, needle: str, timeout: float = 60) -> str:
    """Lines of the process's stdout until one holds `needle`."""
    seen = []

    def read() -> None:
        for line in proc.stdout:
            seen.append(line)
            if needle in line:
                return
    await asyncio.wait_for(asyncio.to_thread(read), timeout)
    return "".join(seen)


@pytest.fixture
async def rig(tmp_path):
    async with daemon_rig(tmp_path, {"json_mirror"}) as (ep, bus, procs):
        yield tmp_path, ep, bus, procs


async def test_every_goal_gets_one_result_and_navctl_says_what_happened(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "2"))
    results = bus.subscribe(T.GOAL_RESULT)
    states = bus.subscribe(T.STATE, latest_only=False)
    errors = bus.subscribe(T.ERRORS)
    await wait_alive(bus, {"sim"})
    # a generic zenoh client: the JSON mirror, read with json.loads
    plain = zenoh.open(zenoh_config("client", [], [ep]))
    mirrored: dict[str, list] = collections.defaultdict(list)
    subs = [plain.declare_subscriber(T.json_key("r1", t),
                                     lambda s, n=t.name: mirrored[n].append((str(s.encoding), s.payload.to_bytes())))
            for t in (T.STATE, T.GOAL_RESULT, T.ERRORS)]
    try:
        ready = [str(r.ok.key_expr) for r in plain.liveliness().get(T.ready_key("r1"), timeout=5) if r.ok]
        assert ready == ["navd/r1/ready"]
        await asyncio.sleep(0.5)

        # inside the central block of open_room: refused, with the nearest free point
        r = await asyncio.to_thread(navctl, ep, "goal", "5.0", "5.0", "--id", "wall", "--wait")
        assert r.returncode == 1 and "wall: refused" in r.stderr and "nearest free" in r.stderr, r
        # a typo far beyond the map: refused, and the map does not grow
        before = await bus.query(T.MAP, timeout=5)
        r = await asyncio.to_thread(navctl, ep, "goal", "50", "5", "--id", "typo", "--wait")
        assert r.returncode == 1 and "typo: refused" in r.stderr and "max_goal_outside" in r.stderr, r
        after = await bus.query(T.MAP, timeout=5)
        assert (after.width, after.height, after.version) == (before.width, before.height, before.version)

        # a JSON goal that does not decode (out of bounds) but names its id: refused, and why
        earlier = results.drain()
        plain.put(T.GOAL.key("r1"), json.dumps({"id": "huge", "x": 1e9, "y": 0.0}),
                  encoding=zenoh.Encoding.APPLICATION_JSON)
        r = await results.next(timeout=10)
        assert (r.goal_id, r.outcome) == ("huge", "refused") and "goal" in r.reason and "x" in r.reason, r
        earlier.append(r)

        # a JSON goal without an id gets a unique one; a goal sent after it preempts it
        plain.put(T.GOAL.key("r1"), json.dumps({"x": 8.5, "y": 1.5}), encoding=zenoh.Encoding.APPLICATION_JSON)
        st = await wait_state(states, lambda s: s.goal_id is not None and s.goal_id.startswith("g-")
                              and s.state == "follow_path", 30)
        unnamed = st.goal_id
        assert re.fullmatch(r"g-[0-9a-f]{8}", unnamed)
        r = await asyncio.to_thread(navctl, ep, "goal", "2.0", "1.0", "--id", "near", "--wait")
        assert r.returncode == 0 and "near: reached" in r.stdout, r

        # nothing to cancel: one clear line, exit 1
        r = await asyncio.to_thread(navctl, ep, "cancel", "--id", "nope")
        assert r.returncode == 1 and "nothing cancelled" in r.stderr and "nope" in r.stderr, r
        r = await asyncio.to_thread(navctl, ep, "cancel")
        assert r.returncode == 1 and "no goal is active" in r.stderr, r

        # Ctrl-C on goal --wait cancels the goal it sent, exit 130
        p = navctl_proc(ep, "goal", "8.5", "1.0", "--id", "ctrlc", "--wait")
        await read_until(p, "accepted")
        p.send_signal(signal.SIGINT)
        out, err = await asyncio.to_thread(p.communicate, timeout=30)
        assert p.returncode == 130 and "ctrlc: cancelled" in err, (out, err)

        # ... unless --detach: the goal keeps going
        p = navctl_proc(ep, "goal", "8.5", "1.0", "--id", "detached", "--wait", "--detach")
        await read_until(p, "accepted")
        p.send_signal(signal.SIGINT)
        out, err = await asyncio.to_thread(p.communicate, timeout=30)
        assert p.returncode == 130 and "keeps going" in err, (out, err)
        st = await bus.query(T.STATE, timeout=5)
        assert st.goal_id == "detached" and st.outcome is None

        # estop says what it did; cancel says what it cancelled
        r = await asyncio.to_thread(navctl, ep, "estop")
        assert r.returncode == 0 and "ENGAGED" in r.stdout and "detached" in r.stdout, r
        r = await asyncio.to_thread(navctl, ep, "estop", "--release")
        assert r.returncode == 0 and "released" in r.stdout, r
        r = await asyncio.to_thread(navctl, ep, "cancel")
        assert r.returncode == 0 and "cancelled goal detached" in r.stdout, r
        # another goal preempts a running one: exit 3 for the one waited on
        p = navctl_proc(ep, "goal", "8.5", "1.0", "--id", "first", "--wait")
        await read_until(p, "accepted")
        bus.publish(T.GOAL, m.Goal(id="second", x=2.0, y=1.5))
        out, err = await asyncio.to_thread(p.communicate, timeout=30)
        assert p.returncode == 3 and "first: preempted" in err, (out, err)
        await wait_state(states, lambda s: s.goal_id == "second" and s.outcome is not None, 60)
        await asyncio.sleep(0.5)

        got = collections.Counter()
        outcome = {}
        for res in earlier + results.drain():
            got[res.goal_id] += 1
            outcome[res.goal_id] = res.outcome
        assert got == {k: 1 for k in ("wall", "typo", "huge", unnamed, "near", "ctrlc", "detached", "first",
                                      "second")}, got
        assert outcome == {"wall": "refused", "typo": "refused", "huge": "refused", unnamed: "preempted", "near": "reached",
                           "ctrlc": "cancelled", "detached": "cancelled", "first": "preempted", "second": "reached"}
        assert any(e.kind == "cancel_unmatched" and e.goal_id == "nope" for e in errors.drain())
        # the stored result is a query away
        r = await bus.query(T.GOAL_RESULT, timeout=5)
        assert r is not None and r.goal_id == "second"

        # the JSON mirror carried the same, as JSON
        res_json = [json.loads(p) for enc, p in mirrored["goal_result"]]
        assert all(enc.startswith("application/json") for enc, _ in mirrored["goal_result"])
        assert {d["goal_id"]: d["outcome"] for d in res_json} == {k: v.value for k, v in outcome.items()}
        assert all(isinstance(json.loads(p)["state"], str) for _, p in mirrored["state"])
        assert any(json.loads(p)["kind"] == "cancel_unmatched" for _, p in mirrored["errors"])
        replies = [r.ok for r in plain.get(T.json_key("r1", T.STATE), timeout=5) if r.ok]
        assert replies and json.loads(replies[0].payload.to_bytes())["goal_id"] == "second"
    finally:
        for s in subs:
            s.undeclare()
        plain.close()


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
async def test_cmd_vel_carries_its_scans_stamp_after_a_late_start_and_pauses(tmp_path, lockstep):
    """The driver contract, as a third-party driver sees it: wait for the ready token, publish odom
    then scan; every scan gets a cmd_vel stamped with the scan's stamp, even when the scans start
    2 s after READY and pause for 1.5 s (twice); no cmd_vel carries a stamp no scan had."""
    daemon, ep = start_daemon(tmp_path, planner={"lockstep": lockstep})
    bus = await Bus.open("drv", mode="peer", connect=[ep])
    try:
        up = asyncio.Event()
        bus.session.liveliness().declare_subscriber(
            T.ready_key("r1"), lambda s: bus.loop.call_soon_threadsafe(up.set), history=True)
        await asyncio.wait_for(up.wait(), 90)
        cmds = bus.subscribe(T.CMD_VEL, robot="r1", latest_only=False)
        plans = bus.subscribe(T.PLAN_REQUEST, robot="r1")
        errors = bus.subscribe(T.ERRORS, robot="r1")
        odom_pub, scan_pub = bus.publisher(T.ODOM, robot="r1"), bus.publisher(T.SCAN, robot="r1")
        await asyncio.sleep(2.0)                 # the scans start late
        bus.publisher(T.GOAL, robot="r1").put(m.Goal(id="g", x=3.0, y=1.0))
        await asyncio.sleep(0.2)
        early = cmds.drain()
        assert not early, f"{len(early)} commands before any scan (stamps {sorted({c.stamp for c in early})})"
        sent, answered, stray = [], {}, []
        pose = [1.0, 1.0]
        # what a laser at the start sees of the open room (its south wall 1 m to the right): the
        # robot drives along that wall, so the same readings serve the whole run (a laser with no
        # return at all where the map has walls would be a blind one, and stop the robot)
        g = load_map_yaml(MAPS / "open_room.yaml")
        world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                      start=(pose[0], pose[1], 0.0), seed=1))
        angles, ranges = world.laser_angles("r1"), world.scan("r1").tolist()
        for k in range(40):
            if k in (12, 26):
                await asyncio.sleep(1.5)          # the driver pauses
            t = round(0.1 * k, 3)
            odom_pub.put(m.Odom(stamp=t, x=pose[0], y=pose[1], theta=0.0))
            scan_pub.put(m.Scan(stamp=t, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                                range_max=8.0, ranges=ranges))
            sent.append(t)
            while True:                           # a lockstep driver waits for its scan's command
                c = await cmds.next(timeout=10)
                if c.stamp == t:
                    answered[t] = c
                    break
                stray.append(c.stamp)
            pose[0] += 0.1 * answered[t].v        # a crude base, so the goal is driven to
            await asyncio.sleep(0.05)
        assert set(answered) == set(sent)
        assert set(stray) <= set(sent), f"commands stamped with no scan's stamp: {sorted(set(stray) - set(sent))}"
        assert any(c.v > 0 for c in answered.values()), "the goal was driven to"
        reqs = plans.drain()
        assert reqs and all(r.stamp in sent for r in reqs) if lockstep else reqs
        assert not [e for e in errors.drain() if e.kind not in ("cancel_unmatched",)]
    finally:
        await bus.close()
        daemon.stop()
    if lockstep:
        assert "ran without its scan's map update" not in daemon.log.read_text()


async def test_python_client_against_the_simulator(rig):
    tmp, ep, bus, procs = rig
    procs.append(start_sim(tmp, ep, "--start", "1.0,1.0,0.0"))
    await wait_alive(bus, {"sim"})
    async with await NavClient.connect(ep, robot="r1") as nav:
        await nav.wait_ready(timeout=30)
        assert nav.ready
        errors = bus.subscribe(T.ERRORS, latest_only=False)
        # an id holding the query's own separators is still looked up as one id; a tolerance finer
        # than the base can hold (1 um) is taken as [navigator] min_goal_tolerance, and said
        odd = "a;b=c&d?e#f%20 g"
        gid = await nav.send_goal(3.5, 2.0, tolerance=1e-6, goal_id=odd)
        res = await nav.wait_result(gid, timeout=120)
        assert res.outcome == m.GoalOutcome.REACHED and res.goal_id == gid == odd
        assert math.hypot(res.x - 3.5, res.y - 2.0) < 0.3
        assert (await nav.result(gid)).outcome == "reached"
        assert await nav.result("a") is None
        said = [e for e in errors.drain() if e.kind == "adjusted"]
        assert said and said[0].goal_id == odd and "taken as 0.02 m" in said[0].detail, said
        res = await nav.go(5.0, 5.0, timeout=30)         # inside the central block
        assert res.outcome == "refused" and res.nearest_free is not None
        st = await nav.state()
        assert st.state == "stop" and st.outcome == "refused"
        async for st in nav.states():
            assert isinstance(st, m.State)
            break
        with pytest.raises(ValueError):
            await nav.send_goal(math.nan, 1.0)


async def test_navctl_map_files_keep_unknown_and_bad_paths_are_one_line(tmp_path):
    from navd.grid import UNKNOWN, load_map_yaml
    from PIL import Image
    # a 5 m prior in the 10 m open room: a goal beyond it (within max_goal_outside) grows the map,
    # and what it grew is unknown
    daemon, ep = start_daemon(tmp_path, map={"file": "", "width": 5.0, "height": 5.0, "resolution": 0.05})
    bus = await Bus.open("r1", mode="peer", connect=[ep])
    sim = None
    try:
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        sim = start_sim(tmp_path, ep, "--start", "1.0,1.0,0.0")
        await wait_alive(bus, {"sim"})
        results = bus.subscribe(T.GOAL_RESULT)
        await asyncio.sleep(0.3)
        bus.publish(T.GOAL, m.Goal(id="out", x=7.0, y=1.5))
        r = await results.next(timeout=120)
        assert r.goal_id == "out" and r.outcome == "reached", r
        sim.stop()                      # the map stands still from here
        await asyncio.sleep(1.5)
        snap = await bus.query(T.MAP, timeout=5)
        layers = np.frombuffer(snap.layers, np.uint8).reshape(snap.height, snap.width)
        assert snap.width > 100 and (layers == 6).any()

        yaml_out = tmp_path / "saved.yaml"
        res = await asyncio.to_thread(navctl, ep, "map", "--out", str(yaml_out))
        assert res.returncode == 0 and "saved.pgm" in res.stdout, res
        g = load_map_yaml(yaml_out)
        assert "mode: trinary" in yaml_out.read_text()
        assert g.shape == layers.shape and ((g.data == UNKNOWN) == (layers == 6)).all()
        assert 205 in np.asarray(Image.open(tmp_path / "saved.pgm"))

        png = tmp_path / "map.png"
        res = await asyncio.to_thread(navctl, ep, "map", "--out", str(png))
        assert res.returncode == 0, res
        img = np.asarray(Image.open(png).convert("RGB"))
        assert img.shape[0] > img.shape[1] * snap.height / snap.width + 40      # the legend below the map
        assert ((img == (20, 160, 60)).all(axis=2)).any()                         # the robot

        for bad in (tmp_path / "no" / "such" / "m.png", tmp_path):
            res = await asyncio.to_thread(navctl, ep, "map", "--out", str(bad))
            assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
            assert "cannot write" in res.stderr
        res = await asyncio.to_thread(subprocess.run, [sys.executable, "-m", "navd.navctl", "--connect", ep, "map"],
                                      capture_output=True, text=True, timeout=60, cwd=str(tmp_path))
        assert res.returncode == 0 and "no --out given" in res.stdout and (tmp_path / "map.png").exists()
    finally:
        await bus.close()
        if sim is not None:
            sim.stop()
        daemon.stop()


def test_versions_and_schema():
    for mod, name in (("navd.cli", "navd"), ("navd.navctl", "navctl"), ("services.sim.cli", "navd-sim")):
        r = subprocess.run([sys.executable, "-m", mod, "--version"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and re.fullmatch(rf"{name} \d+\.\d+\.\d+\S*", r.stdout.strip()), r
    r = subprocess.run([sys.executable, "-m", "navd.cli", "schema"], capture_output=True, text=True, timeout=60)
    doc = json.loads(r.stdout)
    assert set(doc["topics"]) == set(T.BY_NAME)
    assert doc["$defs"]["OutcomeName"]["enum"] == sorted(o.value for o in m.GoalOutcome)
    r = subprocess.run([sys.executable, "-m", "navd.cli", "schema", "goal_result"], capture_output=True, text=True,
                       timeout=60)
    one = json.loads(r.stdout)
    assert one["$defs"]["GoalResult"]["required"] == ["stamp", "goal_id", "outcome"]
    r = subprocess.run([sys.executable, "-m", "navd.cli", "schema", "nope"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "goal_result" in r.stderr


def test_scenario_keep_keeps_log_config_and_picture(tmp_path):
    keep = tmp_path / "kept"
    r = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario",
                        str(ROOT / "configs" / "scenarios" / "speed_03.toml"), "--keep", str(keep), "--json"],
                       capture_output=True, text=True, timeout=240, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["outcome"] == "reached"
    assert "navd ready" in (keep / "navd.log").read_text()
    assert "robot_name" in (keep / "navd.toml").read_text()
    assert (keep / "run.png").stat().st_size > 1000 and res["png"] == str(keep / "run.png")
    assert json.loads((keep / "result.json").read_text())["outcome"] == "reached"


async def test_a_goal_running_at_a_clean_stop_ends_aborted(tmp_path):
    """Without [state] dir nothing brings the goal back: its result is published at the stop."""
    daemon, ep = start_daemon(tmp_path)
    bus = await Bus.open("r1", mode="peer", connect=[ep])
    sim = None
    try:
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        sim = start_sim(tmp_path, ep, "--start", "1.0,1.0,0.0", "--realtime", "--speed-up", "1")
        await wait_alive(bus, {"sim"})
        results = bus.subscribe(T.GOAL_RESULT)
        states = bus.subscribe(T.STATE, latest_only=False)
        await asyncio.sleep(0.3)
        bus.publish(T.GOAL, m.Goal(id="long", x=9.0, y=1.0))
        await wait_state(states, lambda s: s.goal_id == "long" and s.state == "follow_path", 60)
        daemon.p.send_signal(signal.SIGTERM)
        r = await results.next(timeout=20)
        assert (r.goal_id, r.outcome, r.reason) == ("long", "aborted", "the daemon stopped")
    finally:
        await bus.close()
        if sim is not None:
            sim.stop()
        daemon.stop()
