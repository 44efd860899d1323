"""Foxglove live view, MCAP recording and replay against the real components: the daemon and the
simulator as processes, `navctl foxglove` / `navctl record` as processes, a WebSocket client on
127.0.0.1, the lockstep scenario runner with --record, and a fresh daemon fed a recording."""
from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from navd import config as C
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, decode
from tests.conftest import ROOT, free_port
from tests.integration.rig import DAEMON_NODES, Proc, start_daemon, start_sim, wait_alive, wait_state

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")

pytestmark = pytest.mark.timeout(300)


def channels_of(path: Path) -> dict[str, tuple[str, str, int]]:
    """topic -> (message encoding, schema name, message count)"""
    with open(path, "rb") as f:
        s = mcap_reader.make_reader(f).get_summary()
    return {c.topic: (c.message_encoding, s.schemas[c.schema_id].name if c.schema_id else "",
                      s.statistics.channel_message_counts.get(cid, 0)) for cid, c in s.channels.items()}


def first_plan(path: Path, goal_id: str) -> m.Path:
    with open(path, "rb") as f:
        for _s, _ch, msg in mcap_reader.make_reader(f).iter_messages(topics=["navd/r1/path"], log_time_order=True):
            p = decode(T.PATH, msg.data)
            if p.goal_id == goal_id and p.status == "ok":
                return p
    raise AssertionError("no plan in the recording")


# -- recording a lockstep scenario, replaying it into a fresh daemon ---------------------------------


async def test_record_a_scenario_and_replay_it_into_a_fresh_daemon(tmp_path):
    from navd.foxglove_bridge import replay
    from services.sim import scenario as S
    sc = replace(S.load_scenario(S.SCENARIOS / "speed_03.toml"), time_limit=4.0)
    rec = tmp_path / "run.mcap"
    res = await S.run_scenario(sc, record=str(rec))
    assert res.outcome == "timeout"             # the 4 s limit: a short run is enough here
    ch = channels_of(rec)
    # every navd topic as sent, with its schema, and the Foxglove channels beside them
    for name, tp in (("scan", "Scan"), ("odom", "Odom"), ("cmd_vel", "CmdVel"), ("path", "Path"), ("goal", "Goal")):
        enc, schema, n = ch[f"navd/r1/{name}"]
        assert (enc, schema) == ("msgpack", f"navd.{tp}") and n > 0, name
    assert ch["navd/r1/scan"][2] >= 40                         # 4 s at 10 Hz
    for topic, schema in (("/scan", "foxglove.LaserScan"), ("/tf", "foxglove.FrameTransforms"),
                          ("/path", "foxglove.PosesInFrame"), ("/map", "foxglove.Grid"), ("/state", "navd.State")):
        assert ch[topic][1] == schema and ch[topic][2] > 0, topic
    # at simulated time: a scan is logged at the simulated time it was received, its own stamp or a
    # step or few later (zenoh may hand a sample to the recorder's callback after the world's next
    # steps: seen 3 under a loaded machine); wall-clock stamps would be decades off
    with open(rec, "rb") as f:
        for _s, _c, msg in mcap_reader.make_reader(f).iter_messages(topics=["navd/r1/scan"]):
            lag = msg.log_time / 1e9 - decode(T.SCAN, msg.data).stamp
            assert -1e-6 < lag <= 5 * sc.scan_period + 1e-6
    recorded = first_plan(rec, "scenario")
    # a recorder killed mid-run leaves no summary and a chunk half written: the chunks written
    # whole before the cut still read, in order (the recorder writes 128 KiB chunks)
    from navd.foxglove_bridge import read_recording
    whole, cut = read_recording(rec, ("scan", "odom"))
    assert cut is None and len(whole) > 80
    data = rec.read_bytes()
    cut_file = tmp_path / "cut.mcap"
    cut_file.write_bytes(data[: len(data) * 2 // 3])
    part, cut = read_recording(cut_file, ("scan", "odom"))
    assert cut is not None and cut.startswith("cut off"), cut
    assert 0 < len(part) < len(whole) and part == whole[: len(part)], (len(part), len(whole), len(data))
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    from mcap.exceptions import McapError
    with pytest.raises(McapError, match="invalid magic"):
        read_recording(tmp_path / "junk.mcap", ("scan",))

    # a fresh daemon with the same config, fed the recorded scans, odometry and goal
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world = S.load_world(sc)
    cfg = S.daemon_config(sc, world, endpoint, tmp_path, lockstep=False)
    (tmp_path / "navd.toml").write_text(C.to_toml(cfg))
    daemon = Proc(["-m", "navd.cli", "run", "--config", str(tmp_path / "navd.toml")], tmp_path / "navd.log")
    bus = None
    try:
        bus = await Bus.open("r1", mode="client", connect=[endpoint])
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        paths = bus.subscribe(T.PATH)
        await asyncio.sleep(0.3)
        fig = await replay(bus, "r1", rec, speed=1.0, names=("scan", "odom", "goal"), end_s=2.0)
        assert fig["sent"] > 30 and fig["refused"] == 0
        p = await paths.next(timeout=20.0)
        while p.goal_id != "scenario":
            p = await paths.next(timeout=20.0)
        assert p.status == "ok", p
        assert np.allclose(p.waypoints, recorded.waypoints, atol=1e-9), (p.waypoints, recorded.waypoints)
        assert p.cost == pytest.approx(recorded.cost)
        # navctl replay of the cut recording says so, and replays what was written whole
        r = await asyncio.to_thread(subprocess.run, [sys.executable, "-m", "navd.navctl", "--connect", endpoint,
                                                     "replay", str(cut_file), "--speed", "0"],
                                    capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert r.returncode == 0 and "the recording was cut off" in r.stderr and \
            f"replaying the {len(part)} messages" in r.stderr and f"{len(part)} messages" in r.stdout, r
    finally:
        if bus is not None:
            await bus.close()
        daemon.stop()


# -- the live view and navctl record on a running robot ----------------------------------------------


def navctl(*args: str, log: Path) -> Proc:
    return Proc(["-m", "navd.navctl", *args], log)


async def ws_connect(websockets, port: int, viewer: Proc):
    """A WebSocket client of the viewer on 127.0.0.1:port, once its process has started up."""
    for _ in range(100):
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
        except OSError:
            assert viewer.alive(), viewer.text()
            await asyncio.sleep(0.2)
    raise AssertionError(f"no viewer on port {port}: {viewer.text()}")


async def ws_messages(ws, n_channels_needed: set[str], timeout: float = 30.0) -> dict[str, dict]:
    """Read the server's advertisements until every channel in `n_channels_needed` is there."""
    chans: dict[str, dict] = {}
    async with asyncio.timeout(timeout):
        while not n_channels_needed <= set(chans):
            msg = await ws.recv()
            if isinstance(msg, str):
                j = json.loads(msg)
                if j.get("op") == "advertise":
                    chans.update({c["topic"]: c for c in j["channels"]})
    return chans


async def test_live_view_channels_goal_from_foxglove_and_navctl_record(tmp_path):
    websockets = pytest.importorskip("websockets")
    daemon, ep = start_daemon(tmp_path)
    sim = start_sim(tmp_path, ep, "--start", "1.0,1.0,0.0")
    port = free_port()
    out = tmp_path / "live.mcap"
    recorder = view = plain = hup = None
    bus = await Bus.open("r1", mode="client", connect=[ep])
    try:
        await wait_alive(bus, DAEMON_NODES | {"sim"}, proc=daemon)
        view = navctl("--connect", ep, "foxglove", "--goals", "--port", str(port), "--duration", "120",
                      log=tmp_path / "fox.log")
        goals = bus.subscribe(T.GOAL)
        states = bus.subscribe(T.STATE, latest_only=False)
        recorder = navctl("--connect", ep, "record", "--out", str(out), "--duration", "8", log=tmp_path / "rec.log")
        # one until told to stop: the terminal it runs in closes (SIGHUP)
        hup = navctl("--connect", ep, "record", "--out", str(tmp_path / "hup.mcap"), log=tmp_path / "hup.log")
        ws = await ws_connect(websockets, port, view)
        async with ws:
            info = json.loads(await ws.recv())
            assert info["op"] == "serverInfo" and "clientPublish" in info["capabilities"]
            chans = await ws_messages(ws, {"/scan", "/tf", "/odom", "/state", "/map", "/robot_description"})
            assert chans["/scan"]["schemaName"] == "foxglove.LaserScan"
            assert chans["/map"]["schemaName"] == "foxglove.Grid"
            assert chans["/state"]["encoding"] == "json" and chans["/state"]["schemaName"] == "navd.State"
            # subscribe to the scan and the map: binary message data comes for both (the map, which
            # only changes now and then, is repeated for a client that subscribes late)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": chans["/scan"]["id"]},
                                                                           {"id": 2, "channelId": chans["/map"]["id"]}]}))
            got: set[int] = set()
            async with asyncio.timeout(20):
                while got != {1, 2}:
                    msg = await ws.recv()
                    if isinstance(msg, bytes) and msg[0] == 1:
                        got.add(struct.unpack_from("<I", msg, 1)[0])
            # a goal from Foxglove (the 3D panel's pose tool) reaches the robot's goal topic
            await ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 5, "topic": "/goal", "encoding": "json", "schemaName": "geometry_msgs/PoseStamped"}]}))
            await asyncio.sleep(0.3)
            pose = {"header": {"frame_id": "map"}, "pose": {"position": {"x": 3.0, "y": 1.0, "z": 0.0},
                                                              "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}
            await ws.send(b"\x01" + struct.pack("<I", 5) + json.dumps(pose).encode())
            g = await goals.next(timeout=10.0)
            assert g.id.startswith("fox-") and (g.x, g.y) == (3.0, 1.0)
            await wait_state(states, lambda st: st.goal_id == g.id, 20.0, "the Foxglove goal taken")
        assert await asyncio.to_thread(recorder.p.wait, 60) == 0, recorder.text()
        ch = channels_of(out)
        assert ch["navd/r1/scan"][0] == "msgpack" and ch["navd/r1/scan"][2] > 10
        assert ch["/scan"][1] == "foxglove.LaserScan" and ch["/tf"][2] > 10
        assert "MB ->" in recorder.text()
        hup.p.send_signal(signal.SIGHUP)
        assert await asyncio.to_thread(hup.p.wait, 30) == 0, hup.text()
        assert channels_of(tmp_path / "hup.mcap")["navd/r1/scan"][2] > 10     # a whole file: its summary
        assert daemon.alive() and view.alive()
        # by default a viewer takes no goals: it does not offer client publishing (a web page open in
        # the operator's browser could otherwise open ws://127.0.0.1 and send the robot goals)
        port2 = free_port()
        plain = navctl("--connect", ep, "foxglove", "--port", str(port2), "--duration", "60",
                       log=tmp_path / "fox2.log")
        ws2 = await ws_connect(websockets, port2, plain)
        async with ws2:
            info = json.loads(await ws2.recv())
            assert info["op"] == "serverInfo" and "clientPublish" not in info["capabilities"]
        assert "goals from Foxglove off" in plain.text()
    finally:
        await bus.close()
        for p in (recorder, hup, view, plain, sim, daemon):
            if p is not None:
                p.stop()


def test_navctl_foxglove_record_replay_bad_arguments(tmp_path):
    def run(*a):
        return subprocess.run([sys.executable, "-m", "navd.navctl", *a], capture_output=True, text=True, timeout=60,
                              cwd=str(ROOT))
    r = run("record", "--out", str(tmp_path / "missing" / "x.mcap"))
    assert r.returncode == 2 and "no folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "x.mcap").write_bytes(b"")
    r = run("record", "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "exists" in r.stderr
    r = run("replay", str(tmp_path / "none.mcap"))
    assert r.returncode == 2 and "no file" in r.stderr
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    r = run("replay", str(tmp_path / "junk.mcap"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run("foxglove", "--port", "70000")
    assert r.returncode == 2 and "not a port" in r.stderr


async def test_localised_run_publishes_map_to_odom_and_poses_in_map(tmp_path):
    """REP 105 with the localiser on: odometry in odom, pose in map, and pose = (map -> odom) o odom."""
    from navd import frames as F
    from services.sim import scenario as S
    sc = replace(S.load_scenario(S.SCENARIOS / "odometry_drift_localised.toml"), time_limit=6.0)
    rec = tmp_path / "loc.mcap"
    await S.run_scenario(sc, record=str(rec))
    got: dict[str, list] = {"odom": [], "pose": [], "tf": [], "robot_description": []}
    with open(rec, "rb") as f:
        for _s, ch, msg in mcap_reader.make_reader(f).iter_messages(log_time_order=True):
            if ch.topic.startswith("navd/r1/") and ch.topic[8:] in ("odom", "pose", "tf"):
                got[ch.topic[8:]].append(decode(T.BY_NAME[ch.topic[8:]], msg.data))
            elif ch.topic == "/robot_description":
                got["robot_description"].append(json.loads(msg.data))
    assert got["odom"] and got["pose"] and got["tf"]
    assert all((o.frame_id, o.child_frame_id) == ("odom", "base_link") for o in got["odom"])
    assert all((p.frame_id, p.child_frame_id) == ("map", "base_link") for p in got["pose"])
    assert all([(t.parent, t.child) for t in x.transforms] == [("map", "odom")] for x in got["tf"])
    assert got["robot_description"][0]["localiser"] is True
    assert {(t["parent"], t["child"]) for t in got["robot_description"][0]["transforms"]} == {("base_link", "laser")}
    # the drift is corrected: some correction is not the identity, and every pose is correction o odom
    assert any(abs(x.transforms[0].x) + abs(x.transforms[0].y) + abs(x.transforms[0].theta) > 1e-4 for x in got["tf"])
    odom_at = {o.stamp: o for o in got["odom"]}
    corr = sorted((x.stamp, x.transforms[0]) for x in got["tf"])
    checked = 0
    for p in got["pose"]:
        o = odom_at.get(p.stamp)
        before = [t for s, t in corr if s < p.stamp]     # odometry k is corrected with the scans up to k-1
        if o is None or not before:
            continue
        c = before[-1]
        x, y, th = F.compose((c.x, c.y, c.theta), (o.x, o.y, o.theta))
        assert (x, y) == pytest.approx((p.x, p.y), abs=1e-6) and F.wrap(th - p.theta) == pytest.approx(0, abs=1e-6)
        checked += 1
    assert checked > 20
