"""Frames and the navd -> Foxglove conversion (navd/frames.py, navd/foxglove_conv.py)."""
from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from navd import bus as B
from navd import foxglove_conv as FC
from navd import frames as F
from navd import messages as m
from navd import topics as T

pytest.importorskip("foxglove")


def scan(stamp=1.0, ranges=(1.0, 8.0, 2.0)):
    return m.Scan(stamp=stamp, angle_min=-0.5, angle_increment=0.5, range_max=8.0, ranges=list(ranges))


# -- frames ---------------------------------------------------------------------------------------


def test_every_pose_scan_and_path_says_its_frame():
    assert scan().frame_id == "laser"
    o = m.Odom(stamp=0.0, x=0, y=0, theta=0)
    assert (o.frame_id, o.child_frame_id) == ("odom", "base_link")
    for msg in (m.Path(stamp=0, goal_id="g"), m.State(stamp=0, state="stop"), m.Target(stamp=0, goal_id=None, x=0, y=0),
                m.GroundTruth(stamp=0, x=0, y=0, theta=0),
                m.MapSnapshot(stamp=0, resolution=1, origin_x=0, origin_y=0, width=1, height=1, layers=b"\0")):
        assert msg.frame_id == "map", msg


def test_an_old_sender_without_frames_still_decodes():
    old = msgspec.msgpack.encode({"stamp": 1.0, "x": 1.0, "y": 2.0, "theta": 0.5})
    o = B.decode(T.ODOM, old)
    assert o.frame_id == "odom" and o.x == 1.0
    old_scan = msgspec.msgpack.encode({"stamp": 1.0, "angle_min": 0.0, "angle_increment": 0.1, "range_max": 8.0,
                                       "ranges": [1.0]})
    assert B.decode(T.SCAN, old_scan).frame_id == "laser"


def test_compose_and_inverse():
    a = (1.0, 2.0, 0.7)
    b = (0.3, -0.4, -1.2)
    c = F.compose(a, b)
    back = F.compose(F.inverse(a), c)
    assert np.allclose(back, b)
    assert np.allclose(F.compose(a, F.inverse(a)), (0, 0, 0), atol=1e-12)


def test_robot_description_static_frames():
    d = F.robot_description(0.3, 0.05, 0.16, 0.6, localiser=False, stamp=1.0)
    pairs = {(t.parent, t.child): t for t in d.transforms}
    assert pairs[("base_link", "laser")].x == pytest.approx(0.16)
    assert ("map", "odom") in pairs and pairs[("map", "odom")].x == 0.0     # no localiser: identity
    d2 = F.robot_description(0.3, 0.05, 0.16, 0.6, localiser=True, stamp=1.0)
    assert ("map", "odom") not in {(t.parent, t.child) for t in d2.transforms}   # the localiser's, on tf
    assert B.decode(T.ROBOT_DESCRIPTION, B.encode(d)) == d


def test_description_from_the_shipped_config():
    from navd import config as C
    from tests.conftest import ROOT
    cfg = C.load(ROOT / "configs" / "sim.toml")
    d = F.description_from_config(cfg, 0.0)
    assert d.radius == cfg.robot.radius and d.avoid_window == pytest.approx(cfg.avoider.window_factor * cfg.robot.radius)
    assert d.laser_offset == cfg.robot.laser_offset


# -- conversion -----------------------------------------------------------------------------------


def test_scan_in_the_laser_frame_no_return_as_nan():
    (o,) = FC.Converter().feed("scan", scan(stamp=12.25))
    d = o.data
    assert (o.channel, o.schema, d["frame_id"]) == ("/scan", "LaserScan", "laser")
    assert d["timestamp"] == {"sec": 12, "nsec": 250_000_000}
    assert d["start_angle"] == -0.5 and d["end_angle"] == pytest.approx(0.5)
    assert d["ranges"][0] == 1.0 and math.isnan(d["ranges"][1]) and d["ranges"][2] == 2.0


def test_odometry_gives_the_whole_tree():
    c = FC.Converter(F.robot_description(0.275, 0.07, 0.16, 0.55, False, 0.0))
    outs = c.feed("odom", m.Odom(stamp=2.0, x=1.0, y=2.0, theta=math.pi / 2))
    tf = next(o for o in outs if o.channel == "/tf").data["transforms"]
    edges = [(t["parent_frame_id"], t["child_frame_id"]) for t in tf]
    assert edges == [("map", "odom"), ("odom", "base_link"), ("base_link", "laser")]
    ob = tf[1]
    assert ob["translation"]["x"] == 1.0 and ob["rotation"]["z"] == pytest.approx(math.sin(math.pi / 4))
    assert tf[2]["translation"]["x"] == pytest.approx(0.16)
    # the localiser's correction replaces the identity
    c.feed("tf", m.Transforms(stamp=2.0, transforms=[m.Transform(parent="map", child="odom", x=0.5, theta=0.1)]))
    tf = next(o for o in c.feed("odom", m.Odom(stamp=2.1, x=1, y=2, theta=0)) if o.channel == "/tf").data["transforms"]
    assert tf[0]["translation"]["x"] == 0.5
    assert c.odom_pose() == (0.5, 0.0, 0.1)


def test_path_and_waypoints_as_poses_in_map():
    p = m.Path(stamp=1.0, goal_id="g", waypoints=[(0, 0), (1, 0), (1, 1)], points=[(0, 0), (0.5, 0), (1, 0)])
    path, wps = FC.Converter().feed("path", p)
    assert path.channel == "/path" and path.data["frame_id"] == "map" and len(path.data["poses"]) == 3
    q = wps.data["poses"][1]["orientation"]           # (1, 0) heads to (1, 1): +90 degrees
    assert FC.yaw(q) == pytest.approx(math.pi / 2)
    failed = FC.Converter().feed("path", m.Path(stamp=1.0, goal_id="g", status="no_path", reason="walled in"))
    assert [o.data["poses"] for o in failed] == [[], []]      # the old plan disappears


def snapshot(layers: np.ndarray, ox=0.0, oy=0.0, stamp=1.0):
    h, w = layers.shape
    return m.MapSnapshot(stamp=stamp, resolution=0.1, origin_x=ox, origin_y=oy, width=w, height=h,
                         layers=layers.astype(np.uint8).tobytes())


def cells(out: FC.Out) -> np.ndarray:
    d = out.data
    h = len(d["data"]) // d["row_stride"]
    return np.frombuffer(d["data"], np.uint8).reshape(h, d["column_count"], 5)


def test_map_layers_readable_and_objects_that_aged_away():
    c = FC.Converter()
    lay = np.zeros((3, 4), np.uint8)
    lay[0, 0], lay[0, 1], lay[1, 1], lay[1, 2], lay[2, 3] = 1, 2, 3, 5, 4
    grid, objs = c.feed("map", snapshot(lay))
    assert grid.schema == "Grid" and grid.data["frame_id"] == "map"
    assert [f["name"] for f in grid.data["fields"]] == ["red", "green", "blue", "alpha", "layer"]
    px = cells(grid)
    assert tuple(px[0, 0, :4]) == tuple(FC.PALETTE[FC.WALL]) and px[1, 1, 4] == FC.OBJECT and px[1, 2, 4] == FC.STATIC
    assert len(objs.data["entities"][0]["cubes"]) == 2
    lay2 = lay.copy()
    lay2[1, 1] = 0                      # the recent object aged away
    grid2, objs2 = c.feed("map", snapshot(lay2, stamp=2.0))
    assert cells(grid2)[1, 1, 4] == FC.AGED and tuple(cells(grid2)[1, 1, :4]) == tuple(FC.PALETTE[FC.AGED])
    assert len(objs2.data["entities"][0]["cubes"]) == 1
    # the map grows by one column on the left: what aged away stays where it was in the world
    grown = np.zeros((3, 5), np.uint8)
    grown[:, 1:] = lay2
    grid3, _ = c.feed("map", snapshot(grown, ox=-0.1, stamp=3.0))
    assert cells(grid3)[1, 2, 4] == FC.AGED


def test_avoidance_window_and_rules():
    d = F.robot_description(0.3, 0.07, 0.0, 0.6, False, 0.0)
    c = FC.Converter(d)
    a = m.Avoidance(stamp=1.0, v=0.1, w=-0.4, active=True, nearest=0.35,
                    rules=[m.Rule(distance="ZE", angle="PS", speed="ZE", turn="NS", strength=0.8)])
    scene, rules = c.feed("avoidance", a)
    ent = scene.data["entities"][0]
    assert ent["frame_id"] == "base_link" and ent["frame_locked"]
    r = max(math.hypot(p["x"], p["y"]) for p in ent["lines"][0]["points"])
    assert r == pytest.approx(0.6)
    assert "ZE/PS -> v ZE, w NS (0.80)" in ent["texts"][0]["text"]
    assert rules.schema == "json:Avoidance" and msgspec.json.decode(rules.data)["rules"][0]["strength"] == 0.8


def test_state_as_json_with_infinities_as_null():
    (o,) = FC.Converter().feed("state", m.State(stamp=1.0, state="follow_path", eta=math.inf, goal_id="g"))
    assert o.channel == "/state" and msgspec.json.decode(o.data)["eta"] is None


def test_every_output_builds_and_encodes():
    c = FC.Converter()
    lay = np.zeros((2, 2), np.uint8)
    lay[0, 0] = 3
    msgs = [("scan", scan()), ("odom", m.Odom(stamp=1, x=0, y=0, theta=0)),
            ("pose", m.Odom(stamp=1, x=0, y=0, theta=0, frame_id="map")),
            ("path", m.Path(stamp=1, goal_id="g", waypoints=[(0, 0), (1, 1)], points=[(0, 0), (1, 1)])),
            ("map", snapshot(lay)), ("goal", m.Goal(id="g", x=1, y=1, theta=0.3)),
            ("target", m.Target(stamp=1, goal_id="g", x=1, y=1)),
            ("avoidance", m.Avoidance(stamp=1, v=0, w=0, active=False, nearest=math.inf)),
            ("truth", m.GroundTruth(stamp=1, x=0, y=0, theta=0)),
            ("tf", m.Transforms(stamp=1, transforms=[m.Transform(parent="map", child="odom")])),
            ("errors", m.Error(stamp=1, source="goal", kind="invalid", detail="x")),
            ("device", m.DeviceStatus(stamp=1, device="sim", ok=True))]
    seen = set()
    for name, msg in msgs:
        for o in c.feed(name, msg):
            seen.add(o.channel)
            if not o.schema.startswith("json:"):
                assert len(FC.build(o.schema, o.data).encode()) > 0, o.channel
    assert {"/scan", "/tf", "/odom", "/pose", "/path", "/waypoints", "/map", "/objects", "/markers", "/avoidance",
            "/avoidance_rules", "/truth", "/errors", "/device", "/goal"} <= seen


# -- goals from Foxglove ----------------------------------------------------------------------------


def test_goal_from_the_publish_panel_and_the_3d_panel():
    g = FC.goal_from_client(b'{"x": 2.5, "y": 3.0, "tolerance": 0.2}', (0, 0, 0), "fox-1")
    assert (g.id, g.x, g.y, g.tolerance) == ("fox-1", 2.5, 3.0, 0.2)
    stamped = (b'{"header": {"frame_id": "map"}, "pose": {"position": {"x": 1, "y": 2, "z": 0},'
               b' "orientation": {"x": 0, "y": 0, "z": 0.7071068, "w": 0.7071068}}}')
    g = FC.goal_from_client(stamped, (0, 0, 0), "fox-2")
    assert (g.x, g.y) == (1.0, 2.0) and g.theta == pytest.approx(math.pi / 2)
    in_odom = b'{"frame_id": "odom", "pose": {"position": {"x": 1, "y": 0}}}'
    g = FC.goal_from_client(in_odom, (0.5, 0.0, math.pi / 2), "fox-3")
    assert (g.x, g.y) == pytest.approx((0.5, 1.0)) and g.theta is None


@pytest.mark.parametrize("payload", [b"not json", b"[1, 2]", b'{"x": 1}', b'{"x": 1e9, "y": 0}',
                                     b'{"frame_id": "laser", "pose": {"position": {"x": 1, "y": 0}}}',
                                     b'{"pose": {"position": {"x": "a", "y": 0}}}',
                                     # wrong JSON types where objects go (they raised AttributeError,
                                     # past the bridge's refusal: not counted, not explained)
                                     b'{"pose": {"position": {"x": 1, "y": 1}, "orientation": [0, 0, 0, 1]}}',
                                     b'{"header": "map", "pose": {"position": {"x": 1, "y": 1}}}',
                                     b'{"frame_id": 7, "pose": {"position": {"x": 1, "y": 1}}}',
                                     b'{"pose": {"position": {"x": 1, "y": 1}, "orientation": {"w": "x"}}}',
                                     b'{"pose": {"position": {"x": 1' + b'0' * 400 + b', "y": 1}}}'])
def test_bad_goals_from_foxglove_are_refused_with_a_reason(payload):
    with pytest.raises(FC.GoalInputError) as e:
        FC.goal_from_client(payload, (0, 0, 0), "fox")
    assert str(e.value)


def test_a_client_flooding_the_bridge_costs_no_memory():
    from types import SimpleNamespace as NS
    from navd.foxglove_bridge import KEEP, MAX_CLIENT_CHANNELS, Listener
    sent: list = []
    lis = Listener(sent.append, lambda: (0.0, 0.0, 0.0))
    client = NS(id=7)
    for i in range(MAX_CLIENT_CHANNELS + 500):           # advertisements without end
        lis.on_client_advertise(client, NS(id=i, topic=f"/r{i}/goal", encoding="json"))
    assert len(lis._channels) == MAX_CLIENT_CHANNELS and lis.n_refused == 500
    for _ in range(5000):                                # junk on an advertised goal channel
        lis.on_message_data(client, 0, b"not json")
    lis.on_message_data(client, 1, b'{"x": 1.0, "y": 2.0}')
    assert lis.n_refused == 5500 and len(lis.refused) == KEEP and "goal on /r0/goal" in lis.refused[-1]
    assert [(g.x, g.y) for g in sent] == [(1.0, 2.0)] and lis.n_sent == 1
    lis.on_message_data(client, MAX_CLIENT_CHANNELS + 3, b'{"x": 1.0, "y": 2.0}')   # never advertised
    assert lis.n_sent == 1 and "not a goal topic" in lis.refused[-1]
    ro = Listener(None, lambda: (0.0, 0.0, 0.0))
    ro.on_client_advertise(client, NS(id=1, topic="/goal", encoding="json"))
    ro.on_message_data(client, 1, b'{"x": 1.0, "y": 2.0}')
    assert ro.n_sent == 0 and "read-only viewer" in ro.refused[-1]


def test_the_shipped_layout_uses_only_channels_the_bridge_logs():
    import json
    import re
    from tests.conftest import ROOT
    layout = json.loads((ROOT / "configs" / "foxglove" / "navd-layout.json").read_text())
    text = json.dumps(layout["configById"])
    used = set(re.findall(r'"(/[a-z_]+)', text)) | {p.split(".")[0] for p in re.findall(r'"(/[a-z_]+\.[a-z_.]+)"', text)}
    used -= {"/clicked_point", "/initialpose"}        # the 3D panel's other publish tools, unused
    assert used and used <= set(FC.CHANNELS), used - set(FC.CHANNELS)
    assert layout["configById"]["3D!navd-map"]["publish"]["poseTopic"] == "/goal"
    assert "/goal" in {o.channel for o in FC.Converter().feed("goal", m.Goal(id="g", x=0, y=0))}


def test_the_conversion_is_pure():
    import subprocess
    import sys
    code = ("import sys, navd.frames, navd.foxglove_conv; "
            "bad = [m for m in ('zenoh', 'asyncio', 'serial') if m in sys.modules]; assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
