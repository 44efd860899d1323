"""JSON mirror: the low-rate topics a person or a generic tool reads, as JSON, on keys of their own.

The wire is msgpack (compact, fast), which zenoh-cli and other generic clients show as bytes. This
node subscribes to the topics of ``topics.JSON_MIRRORED`` (state, goal_result, errors, device) and
publishes each message again, unchanged in content, as JSON (``application/json``) under
``navd/<robot>/json/<name>``; each such key is also a queryable answering the newest message, so
``z_get`` / ``session.get`` works without waiting for the next sample. Encoding is msgspec's (the
schema of ``navd schema``); non-finite numbers become null as JSON has no inf.
"""
from __future__ import annotations

import asyncio
import json
import logging

import msgspec
import zenoh

from navd import topics as T
from navd.bus import JSON, Bus

log = logging.getLogger("navd.json")


class JsonMirrorNode:
    name = "json_mirror"

    def __init__(self, bus: Bus, topics: tuple[T.Topic, ...] = T.JSON_MIRRORED, hold: asyncio.Event | None = None):
        self.bus = bus
        self.topics = topics
        self.hold = hold        # topics but state wait for it (the navigator's restore reports, see there)
        self.latest: dict[str, bytes] = {}
        self.sent = 0
        self._decl: list = []

    def _queryable(self, topic: T.Topic, key: str) -> None:
        def handle(q: zenoh.Query) -> None:     # zenoh thread: only reads a bytes value
            try:
                value = self.latest.get(topic.name)
                if value is None:
                    q.reply_err(json.dumps({"error": f"no {topic.name} yet"}), encoding=zenoh.Encoding(JSON))
                else:
                    q.reply(key, value, encoding=zenoh.Encoding(JSON))
            except Exception as exc:  # never let a query kill the thread
                log.warning("query on %s failed: %s", key, exc)
            finally:
                q.drop()
        self._decl.append(self.bus.session.declare_queryable(key, handle))

    async def _mirror(self, topic: T.Topic) -> None:
        key = T.json_key(self.bus.robot, topic)
        cc = zenoh.CongestionControl.BLOCK if topic.reliable else zenoh.CongestionControl.DROP
        pub = self.bus.session.declare_publisher(key, encoding=zenoh.Encoding(JSON), congestion_control=cc)
        self._decl.append(pub)
        self._queryable(topic, key)
        if self.hold is not None and topic is not T.STATE:
            await self.hold.wait()
        sub = self.bus.subscribe(topic, latest_only=False)
        async for msg in sub:
            payload = msgspec.json.encode(msg)
            self.latest[topic.name] = payload
            pub.put(payload)
            self.sent += 1

    async def run(self, started: asyncio.Event) -> None:
        self.bus.declare_alive(self.name)
        try:
            async with asyncio.TaskGroup() as tg:
                for t in self.topics:
                    tg.create_task(self._mirror(t))
                await asyncio.sleep(0)
                started.set()
        finally:
            for d in self._decl:
                try:
                    d.undeclare()
                except Exception:
                    pass
