"""The wire schema bounds every field where it is decoded (issue 8, part 1)."""
from __future__ import annotations

import json
import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd import bus as B
from navd import messages as m
from navd import topics as T

BIG = 1e308
NAN, INF = math.nan, math.inf


def enc(obj) -> bytes:
    return msgspec.msgpack.encode(obj)


def scan(**kw):
    d = dict(stamp=1.0, angle_min=-math.pi / 2, angle_increment=math.pi / 360, range_max=8.0, ranges=[1.0] * 361)
    d.update(kw)
    return d


def rejected(topic: T.Topic, obj, encoding: str = B.MSGPACK) -> B.DecodeError:
    payload = json.dumps(obj).encode() if encoding == B.JSON else enc(obj)
    with pytest.raises(B.DecodeError) as e:
        B.decode(topic, payload, encoding)
    assert e.value.kind == "invalid", e.value
    return e.value


# -- the reproductions: each used to kill the daemon, each is now refused at decode ------

def test_goal_far_away_is_refused_json_and_msgpack():
    assert "x" in rejected(T.GOAL, {"x": BIG, "y": 1.0}, B.JSON).detail
    rejected(T.GOAL, {"x": 1.0, "y": -BIG})
    rejected(T.GOAL, {"x": m.WORLD_BOUND * 1.01, "y": 0.0})
    assert B.decode(T.GOAL, json.dumps({"x": m.WORLD_BOUND, "y": 0}).encode(), B.JSON).x == m.WORLD_BOUND


def test_plan_request_goal_far_away_is_refused():
    ok = dict(stamp=1.0, goal_id="g", start_x=1.0, start_y=1.0, start_theta=0.0, goal_x=2.0, goal_y=2.0)
    B.decode(T.PLAN_REQUEST, enc(ok))
    rejected(T.PLAN_REQUEST, {**ok, "goal_x": BIG})
    rejected(T.PLAN_REQUEST, {**ok, "start_y": NAN})


@pytest.mark.parametrize("v", [NAN, INF, -INF, BIG, -BIG])
def test_map_update_off_map_box_must_be_finite_and_in_the_world(v):
    rejected(T.MAP_UPDATE, {"stamp": 1.0, "off_map_box": [0.0, 0.0, v, 1.0]})


def test_map_update_box_must_be_ordered_and_cells_capped():
    rejected(T.MAP_UPDATE, {"stamp": 1.0, "off_map_box": [2.0, 0.0, 1.0, 1.0]})
    rejected(T.MAP_UPDATE, {"stamp": 1.0, "added": [[-1, 0]]})
    rejected(T.MAP_UPDATE, {"stamp": 1.0, "removed": [[0, 0]] * (m.MAX_POINTS + 1)})


def test_map_geometry_negative_growth_is_refused():
    ok = dict(stamp=1.0, version=1, resolution=0.05, origin_x=0.0, origin_y=0.0, width=10, height=10)
    B.decode(T.MAP_GEOMETRY, enc({**ok, "grow": [1, 0, 0, 0]}))
    rejected(T.MAP_GEOMETRY, {**ok, "grow": [-1, 0, 0, 0]})
    rejected(T.MAP_GEOMETRY, {**ok, "width": 0})
    rejected(T.MAP_GEOMETRY, {**ok, "resolution": 0.0})


def test_scan_bad_geometry_is_refused():
    B.decode(T.SCAN, enc(scan()))
    rejected(T.SCAN, scan(angle_increment=BIG))
    rejected(T.SCAN, scan(angle_increment=NAN))
    rejected(T.SCAN, scan(angle_min=INF))
    rejected(T.SCAN, scan(range_max=0.0))
    rejected(T.SCAN, scan(ranges=[]))
    rejected(T.SCAN, scan(ranges=[1.0] * (m.MAX_RANGES + 1)))
    rejected(T.SCAN, scan(ranges=[1.0, NAN]))
    rejected(T.SCAN, scan(ranges=[1.0, -0.5]))
    # more than one turn of readings
    rejected(T.SCAN, scan(angle_increment=math.pi / 2, ranges=[1.0] * 10))
    # +inf is a reading with no return
    assert B.decode(T.SCAN, enc(scan(ranges=[INF, 1.0]))).ranges[0] == INF


def test_odom_far_away_is_refused():
    rejected(T.ODOM, {"stamp": 1.0, "x": BIG, "y": 0.0, "theta": 0.0})
    rejected(T.ODOM, {"stamp": 1.0, "x": 0.0, "y": 0.0, "theta": NAN})
    rejected(T.ODOM, {"stamp": 1.0, "x": 0.0, "y": 0.0, "theta": 0.0, "v": BIG})


def test_strings_are_capped():
    rejected(T.GOAL, {"id": "g" * (m.MAX_ID + 1), "x": 1.0, "y": 1.0})
    rejected(T.CANCEL, {"id": "c" * (m.MAX_ID + 1)})
    rejected(T.DEVICE, {"stamp": 1.0, "device": "d", "ok": False, "reason": "r" * (m.MAX_REASON + 1)})
    B.decode(T.GOAL, enc({"id": "g" * m.MAX_ID, "x": 1.0, "y": 1.0}))


def test_enum_like_strings_are_checked():
    rejected(T.PATH, {"stamp": 1.0, "goal_id": "g", "status": "maybe"})
    rejected(T.STATE, {"stamp": 1.0, "state": "flying"})
    rejected(T.STATE, {"stamp": 1.0, "state": "stop", "outcome": "won"})


def test_stamps_must_be_finite():
    rejected(T.CMD_VEL, {"stamp": NAN, "v": 0.0, "w": 0.0})
    rejected(T.CMD_VEL, {"stamp": INF, "v": 0.0, "w": 0.0})
    # far ahead is not the schema's business: the clock tracker judges it (navd.clock)
    B.decode(T.CMD_VEL, enc({"stamp": 1e12, "v": 0.0, "w": 0.0}))


def test_ground_truth_default_clearance_inf_decodes():
    # the old allow-list named `min_clearance`, so the simulator's own default failed to decode
    gt = m.GroundTruth(stamp=1.0, x=1.0, y=2.0, theta=0.0)
    assert gt.clearance == INF
    assert B.decode(T.TRUTH, B.encode(gt)) == gt


def test_outputs_with_inf_decode():
    p = m.Path(stamp=1.0, goal_id="g", status="no_path", reason="walls")
    assert B.decode(T.PATH, B.encode(p)).cost == INF
    a = m.Avoidance(stamp=1.0, v=0.1, w=0.0, active=False, nearest=INF)
    assert B.decode(T.AVOIDANCE, B.encode(a)) == a
    s = m.State(stamp=1.0, state="follow_path", eta=INF, distance_remaining=INF)
    assert B.decode(T.STATE, B.encode(s)).eta == INF


def test_validate_checks_bounds_of_a_built_message():
    m.Goal(x=1.0, y=2.0).validate()
    with pytest.raises(ValueError, match="x"):
        m.Goal(x=BIG, y=2.0).validate()
    with pytest.raises(ValueError, match="tolerance"):
        m.Goal(x=1.0, y=2.0, tolerance=-1.0).validate()


def test_stats_roundtrip():
    s = m.Stats(stamp=1.0, rejected={"goal": {"invalid": 3}}, clock_rebases={"avoidance": 1})
    assert B.decode(T.STATS, B.encode(s)) == s


# -- every schema: any payload decodes to a message or a DecodeError, never anything else -------

_extreme_floats = st.sampled_from([NAN, INF, -INF, BIG, -BIG, 0.0, -0.0, 1e12, -1.0, 5e-324])
_any = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2**63, max_value=2**64 - 1) | _extreme_floats
    | st.floats(allow_nan=True) | st.text(max_size=20) | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=6)


@pytest.mark.parametrize("topic", T.ALL, ids=[t.name for t in T.ALL])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_any_payload_decodes_or_is_refused_with_a_reason(topic, data):
    fields = topic.type.__struct_fields__
    obj = data.draw(st.dictionaries(st.sampled_from(fields) | st.text(max_size=8), _any, max_size=len(fields) + 1))
    try:
        msg = B.decode(topic, enc(obj))
    except B.DecodeError as exc:
        assert exc.kind in ("decode", "invalid") and exc.detail
        return
    assert isinstance(msg, topic.type)
