"""The bus over real zenoh sessions on 127.0.0.1 (multicast off, free ports)."""
from __future__ import annotations

import asyncio
import json

import pytest
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, DecodeError, zenoh_config
from tests.conftest import free_port


async def _pair():
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = await Bus.open("r1", mode="peer", listen=[ep])
    b = await Bus.open("r1", mode="client", connect=[ep])
    await asyncio.sleep(0.3)
    return ep, a, b


async def test_typed_roundtrip_and_own_session_delivery():
    ep, a, b = await _pair()
    try:
        sub_remote = b.subscribe(T.CMD_VEL)
        sub_local = a.subscribe(T.CMD_VEL)
        await asyncio.sleep(0.2)
        a.publish(T.CMD_VEL, m.CmdVel(stamp=1.0, v=0.2, w=-0.1))
        got = await sub_remote.next(timeout=3)
        assert got == m.CmdVel(stamp=1.0, v=0.2, w=-0.1)
        assert (await sub_local.next(timeout=3)).v == 0.2     # zenoh delivers a session's own puts
    finally:
        await b.close()
        await a.close()


async def test_json_goal_from_plain_zenoh_session_is_accepted():
    ep, a, _b = await _pair()
    await _b.close()
    plain = zenoh.open(zenoh_config("client", [], [ep]))
    try:
        sub = a.subscribe(T.GOAL)
        await asyncio.sleep(0.3)
        plain.put("navd/r1/goal", json.dumps({"id": "g7", "x": 1.5, "y": -2.0}),
                  encoding=zenoh.Encoding.APPLICATION_JSON)
        goal = await sub.next(timeout=3)
        assert goal == m.Goal(id="g7", x=1.5, y=-2.0)
    finally:
        plain.close()
        await a.close()


async def test_bad_payloads_are_reported_not_fatal():
    ep, a, b = await _pair()
    try:
        sub = a.subscribe(T.GOAL)
        errs = b.subscribe(T.ERRORS)
        await asyncio.sleep(0.3)
        raw = b.session.declare_publisher("navd/r1/goal")
        raw.put(b"\xc1\xff garbage")
        raw.put(json.dumps({"x": "one", "y": 2}))
        raw.put(json.dumps({"x": float("nan"), "y": 2}).replace("NaN", "1e999"))
        raw.put(json.dumps({"x": 1, "y": 2, "colour": "red"}))
        b.publish(T.GOAL, m.Goal(id="ok", x=1.0, y=2.0))
        goal = await sub.next(timeout=3)
        assert goal.id == "ok"
        kinds = []
        for _ in range(4):
            e = await errs.next(timeout=3)
            kinds.append(e.kind)
        assert kinds.count("decode") == 1 and kinds.count("invalid") == 3
        assert sub.rejected == 4 and sub.received == 1
    finally:
        await b.close()
        await a.close()


async def test_stream_topics_keep_latest_only():
    ep, a, b = await _pair()
    try:
        sub = a.subscribe(T.ODOM)
        await asyncio.sleep(0.2)
        for i in range(50):
            b.publish(T.ODOM, m.Odom(stamp=float(i), x=0, y=0, theta=0))
        await asyncio.sleep(0.5)
        got = sub.drain()
        assert got and got[-1].stamp == 49.0 and len(got) == 1
    finally:
        await b.close()
        await a.close()


async def test_query_and_liveliness():
    ep, a, b = await _pair()
    try:
        a.queryable(T.STATE, lambda params: m.State(stamp=3.0, state="stop"))
        seen = []
        b.watch_alive(lambda node, alive: seen.append((node, alive)))
        a.declare_alive("navigator")
        await asyncio.sleep(0.3)
        st = await b.query(T.STATE, timeout=2)
        assert st.state == "stop"
        assert ("navigator", True) in seen
    finally:
        await a.close()
        await asyncio.sleep(0.3)
        assert ("navigator", False) in seen
        await b.close()


async def test_a_query_skips_a_reply_that_does_not_decode_and_says_when_none_does():
    ep, a, b = await _pair()
    try:
        junk = b"\xc1 not msgpack"
        forger = a.session.declare_queryable(T.STATE.key("r1"), lambda q: q.reply(q.key_expr, junk))
        await asyncio.sleep(0.3)
        with pytest.raises(DecodeError, match="navd/r1/state does not decode"):
            await b.query(T.STATE, timeout=1)
        a.queryable(T.STATE, lambda params: m.State(stamp=3.0, state="stop"))
        await asyncio.sleep(0.3)
        for _ in range(3):                  # whichever reply comes first, the readable one is the answer
            st = await b.query(T.STATE, timeout=1)
            assert st is not None and st.state == "stop"
        assert b.errors[("state", "reply")] >= 1        # counted (replies after the answer are not read)
        forger.undeclare()
    finally:
        await a.close()
        await b.close()


async def test_one_zenoh_subscriber_per_key_wakes_the_control_path_first():
    ep, a, b = await _pair()
    try:
        order: list[str] = []

        async def consume(name: str, sub) -> None:
            async for s in sub:
                order.append(f"{name}:{s.stamp:g}")

        mapper = a.subscribe(T.SCAN)                       # declared first, as a node might be
        avoider = a.subscribe(T.SCAN, first=True)          # the control path
        other = a.subscribe(T.SCAN)
        assert len(a._fans) == 1 and a._fans[(T.SCAN.key("r1"), False)].subs == (avoider, mapper, other)
        tasks = [asyncio.create_task(consume(n, s)) for n, s in (("mapper", mapper), ("other", other),
                                                              ("avoider", avoider))]
        await asyncio.sleep(0.3)
        pub = b.publisher(T.SCAN)
        for k in range(1, 4):
            pub.put(m.Scan(stamp=float(k), angle_min=-1.0, angle_increment=0.1, range_max=8.0, ranges=[1.0] * 21))
            for _ in range(50):
                if sum(o.endswith(f":{k}") for o in order) == 3:
                    break
                await asyncio.sleep(0.02)
        assert order == [f"{n}:{k}" for k in (1, 2, 3) for n in ("avoider", "mapper", "other")]
        # closing one subscription leaves the others fed; the last one out undeclares the key
        other.close()
        pub.put(m.Scan(stamp=4.0, angle_min=-1.0, angle_increment=0.1, range_max=8.0, ranges=[1.0] * 21))
        for _ in range(50):
            if "mapper:4" in order:
                break
            await asyncio.sleep(0.02)
        assert order[-2:] == ["avoider:4", "mapper:4"]
        mapper.close()
        avoider.close()
        assert not a._fans
        again = a.subscribe(T.SCAN)
        await asyncio.sleep(0.3)
        pub.put(m.Scan(stamp=5.0, angle_min=-1.0, angle_increment=0.1, range_max=8.0, ranges=[1.0] * 21))
        assert (await again.next(timeout=3)).stamp == 5.0
        for t in tasks:
            t.cancel()
    finally:
        await b.close()
        await a.close()


async def test_a_flood_of_queries_waits_for_none_beyond_a_bound_and_the_queryable_goes_on():
    # each get used to queue a loop callback (and, for an answer that waits on a worker, a task);
    # a flood faster than the answers grew both without bound
    from navd.bus import MAX_QUERIES_WAITING
    ep, a, b = await _pair()
    release = asyncio.Event()
    asked = 0

    async def slow():
        await release.wait()
        return m.State(stamp=3.0, state="stop")

    def answer(params):
        nonlocal asked
        asked += 1
        return slow()

    try:
        a.queryable(T.STATE, answer)
        await asyncio.sleep(0.3)
        gets = [b.session.get(T.STATE.key("r1"), timeout=5.0) for _ in range(4 * MAX_QUERIES_WAITING)]
        for _ in range(100):
            await asyncio.sleep(0.05)
            if a.errors[(T.STATE.name, "query_flood")] >= 3 * MAX_QUERIES_WAITING:
                break
        assert asked == MAX_QUERIES_WAITING
        assert a.errors[(T.STATE.name, "query_flood")] == 3 * MAX_QUERIES_WAITING
        release.set()
        await asyncio.sleep(0.3)
        answered = sum(1 for g in gets for r in g if r.ok is not None)
        assert answered == MAX_QUERIES_WAITING
        st = await b.query(T.STATE, timeout=2)          # the flood is over: answered again
        assert st is not None and st.state == "stop"
    finally:
        await a.close()
        await b.close()


async def test_the_nodes_take_the_localisers_pose_from_this_process_only():
    # With the localiser on, the nodes steer and map by `pose`; a forged one from another session
    # (no ACL) turned the robot off its path and grew the map from a made-up position. The base's
    # `odom` comes from a driver or simulator in another session, so it stays remote-capable.
    from navd.nodes.common import subscribe_pose

    ep, a, b = await _pair()
    try:
        pose, odom = subscribe_pose(a, T.POSE), subscribe_pose(a, T.ODOM)
        await asyncio.sleep(0.3)
        b.publish(T.POSE, m.Odom(stamp=1.0, x=9.0, y=9.0, theta=3.0))      # the forgery
        b.publish(T.ODOM, m.Odom(stamp=1.0, x=1.0, y=1.0, theta=0.0))      # the simulator's odometry
        assert (await odom.next(timeout=3)).x == 1.0
        await asyncio.sleep(0.3)
        assert pose.latest() is None
        a.publish(T.POSE, m.Odom(stamp=1.1, x=1.05, y=1.0, theta=0.0))     # the daemon's localiser
        assert (await pose.next(timeout=3)).x == 1.05
    finally:
        await b.close()
        await a.close()
