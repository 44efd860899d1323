"""The topic table and the wire: every topic's message round-trips through the bus's codec,
closed sets are StrEnums encoded as their plain strings, non-finite values pass only where the
field's type allows them."""

import math

import msgspec
import pytest

from navd import bus, messages as m, topics as T

SAMPLES: dict[str, m.Msg] = {
    "scan": m.Scan(stamp=1.0, angle_min=-math.pi / 2, angle_increment=math.pi / 360, range_max=8.0,
                   ranges=[1.0, math.inf, 8.0]),
    "odom": m.Odom(stamp=1.0, x=1.5, y=-2.0, theta=0.3, v=0.2, w=-0.1),
    "pose": m.Odom(stamp=1.0, x=1.5, y=-2.0, theta=0.3),
    "cmd_vel": m.CmdVel(stamp=1.0, v=0.3, w=0.1),
    "goal": m.Goal(id="g1", x=8.5, y=8.8, theta=1.0, tolerance=0.2),
    "cancel": m.Cancel(id="g1"),
    "estop": m.Estop(engage=True),
    "plan_request": m.PlanRequest(stamp=1.0, goal_id="g1", start_x=0.0, start_y=0.0, start_theta=0.0,
                                  goal_x=1.0, goal_y=1.0, reason=m.PlanReason.CLEAR),
    "path": m.Path(stamp=1.0, goal_id="g1", status=m.PathStatus.NO_PATH, reason="walled in",
                   nearest_free=(1.0, 2.0)),
    "map_update": m.MapUpdate(stamp=1.0, version=2, added=[(1, 2)], removed=[(3, 4)], static=[(1, 2)], off_map_hits=1,
                              off_map_box=(-1.0, -1.0, 11.0, 0.5)),
    "map_geometry": m.MapGeometry(stamp=1.0, version=1, resolution=0.05, origin_x=-1.0, origin_y=0.0,
                                  width=220, height=200, grow=(0, 20, 0, 0)),
    "map": m.MapSnapshot(stamp=1.0, resolution=0.1, origin_x=0.0, origin_y=0.0, width=2, height=3,
                         layers=bytes([0, 1, 2, 3, 4, 5]), objects=1, version=3),
    "avoidance": m.Avoidance(stamp=1.0, v=0.1, w=0.5, active=True, nearest=math.inf,
                             rules=[m.Rule(distance="near", angle="ze", speed="slow", turn="left", strength=0.5)],
                             controller=m.ControllerKind.DWA, ok=False, reason=m.AvoidReason.STALLED),
    "target": m.Target(stamp=1.0, goal_id="g1", x=2.0, y=3.0),
    "state": m.State(stamp=1.0, state=m.NavStateName.STOP, goal_id="g1", outcome=m.OutcomeName.STUCK,
                     reason="no progress", distance_remaining=math.inf, eta=math.inf, replans=3,
                     target=(1.0, 2.0)),
    "device": m.DeviceStatus(stamp=1.0, device="p2os", ok=False, reason="silent"),
    "errors": m.Error(stamp=1.0, source="goal", kind=m.ErrorKind.INVALID, detail="x out of bounds"),
    "planner_progress": m.PlannerProgress(stamp=1.0, map_stamp=0.9, request_stamp=None, paths=2),
    "tick_done": m.TickDone(stamp=1.0, targets=4, version=1, paths=2),
    "truth": m.GroundTruth(stamp=0, x=0, y=0, theta=0),           # clearance = inf by default
    "stats": m.Stats(stamp=1.0, rejected={"goal": {"invalid": 3}}, clock_rebases={"scan": 1}),
    "goal_result": m.GoalResult(stamp=1.0, goal_id="g1", outcome=m.GoalOutcome.REFUSED, reason="inside a wall",
                                nearest_free=(1.0, 2.0), x=0.5, y=0.5),
    "fleet": m.FleetStatus(stamp=1.0, robot="r2", x=1.0, y=2.0, theta=0.5, v=0.3, state=m.NavStateName.FOLLOW_PATH,
                           goal_id="g1", goal=(5.0, 5.0), path=[(1.5, 2.0), (2.0, 2.0)], waiting=True,
                           waiting_for="r1", yields=1),
    "tf": m.Transforms(stamp=1.0, transforms=[m.Transform(parent="map", child="odom", x=0.1, y=-0.2, theta=0.01)]),
    "robot_description": m.RobotDescription(stamp=1.0, transforms=[m.Transform(parent="base_link", child="laser",
                                                                                x=0.1)],
                                            radius=0.275, safety=0.07, laser_offset=0.1, avoid_window=0.55),
}


def test_every_topic_has_a_sample_of_its_type():
    assert set(SAMPLES) == set(T.BY_NAME)
    for name, msg in SAMPLES.items():
        assert isinstance(msg, T.BY_NAME[name].type)


@pytest.mark.parametrize("topic", T.ALL, ids=lambda t: t.name)
def test_every_topic_round_trips(topic):
    msg = SAMPLES[topic.name]
    msg.validate()
    back = bus.decode(topic, bus.encode(msg))
    assert back == msg and type(back) is type(msg)
    if topic.json:
        assert bus.decode(topic, msgspec.json.encode(msg), bus.JSON) == msg


def test_ground_truth_with_its_default_infinite_clearance_decodes():
    back = bus.decode(T.TRUTH, bus.encode(m.GroundTruth(stamp=0, x=0, y=0, theta=0)))
    assert back.clearance == math.inf


def test_enums_are_their_strings_on_the_wire():
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES["path"]))
    assert raw["status"] == "no_path" and type(raw["status"]) is str
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES["state"]))
    assert (raw["state"], raw["outcome"]) == ("stop", "stuck")
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES["avoidance"]))
    assert (raw["controller"], raw["reason"]) == ("dwa", "stalled")
    assert msgspec.msgpack.decode(bus.encode(SAMPLES["plan_request"]))["reason"] == "clear"
    # the same bytes as a plain string gave before the enums
    assert bus.encode(SAMPLES["errors"]) == bus.encode(m.Error(stamp=1.0, source="goal", kind="invalid",
                                                               detail="x out of bounds"))
    # a str-valued enum compares (and formats) as its string
    assert m.PathStatus.OK == "ok" and f"{m.NavStateName.FOLLOW_PATH}" == "follow_path"


def test_a_value_outside_a_closed_set_is_refused_naming_the_field():
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES["path"]))
    raw["status"] = "lost_in_space"
    with pytest.raises(bus.DecodeError, match="status"):
        bus.decode(T.PATH, msgspec.msgpack.encode(raw))
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES["plan_request"]))
    raw["reason"] = "because"
    with pytest.raises(bus.DecodeError, match="reason"):
        bus.decode(T.PLAN_REQUEST, msgspec.msgpack.encode(raw))


@pytest.mark.parametrize("topic, field", [(T.ODOM, "x"), (T.CMD_VEL, "v"), (T.GOAL, "x"), (T.TARGET, "y"),
                                          (T.TRUTH, "x"), (T.SCAN, "range_max")])
def test_finite_fields_refuse_infinity_and_nan(topic, field):
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES[topic.name]))
    for bad in (math.inf, math.nan):
        raw[field] = bad
        with pytest.raises(bus.DecodeError, match=field):
            bus.decode(topic, msgspec.msgpack.encode(raw))


@pytest.mark.parametrize("topic, field", [(T.PATH, "cost"), (T.AVOIDANCE, "nearest"), (T.AVOIDANCE, "v_limit"),
                                          (T.TRUTH, "clearance")])
def test_distance_fields_allow_infinity_but_not_nan(topic, field):
    raw = msgspec.msgpack.decode(bus.encode(SAMPLES[topic.name]))
    raw[field] = math.inf
    assert getattr(bus.decode(topic, msgspec.msgpack.encode(raw)), field) == math.inf
    raw[field] = math.nan
    with pytest.raises(bus.DecodeError, match=field):
        bus.decode(topic, msgspec.msgpack.encode(raw))


def test_enum_values_follow_the_cores():
    from navd import navigator, wavefront
    assert {p.value for p in navigator.Phase} == {s.value for s in m.NavStateName}
    assert {o.value for o in navigator.OutcomeKind} == {o.value for o in m.OutcomeName}
    assert {k.value for k in wavefront.FailureKind} | {"ok"} == {s.value for s in m.PathStatus}


def test_every_plan_reason_the_navigator_sends_is_in_the_closed_set():
    # the navigator core names its reasons as strings; each must decode at the planner
    import ast
    from pathlib import Path
    import navd.navigator
    tree = ast.parse(Path(navd.navigator.__file__).read_text())
    sent = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "_request":
            sent |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
        if isinstance(node, ast.keyword) and node.arg == "plan_reason" and isinstance(node.value, ast.Constant):
            if node.value.value is not None:
                sent.add(node.value.value)
    assert {"goal", "clear", "recovery", "avoided", "resume"} <= sent
    assert sent <= {r.value for r in m.PlanReason}
