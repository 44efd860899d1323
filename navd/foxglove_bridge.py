"""The I/O around navd.foxglove_conv: a tap on a robot's zenoh topics that logs Foxglove channels
(and, for recordings, every navd topic as sent) into a foxglove-sdk context, whose sinks are a
WebSocket server (`navctl foxglove`) or an MCAP file (`navctl record`, `navd-sim scenario
--record`); and the replay of a recording's sensor topics (`navctl replay`).

Zenoh hands samples over on its own threads; the tap only queues them (with the time they came,
from the caller's clock: the wall clock live, the simulated clock in a lockstep scenario) and one
worker thread decodes, converts and logs, so a slow conversion never holds up zenoh's threads.

Recordings: the Foxglove channels of foxglove_conv, plus one channel per navd key
(``navd/<robot>/<topic>``) with message encoding ``msgpack``, the payload bytes exactly as the
sender published them (a JSON goal, cancel or estop is stored re-encoded as msgpack), and a
``jsonschema`` schema named ``navd.<Type>`` generated from navd/messages.py.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from foxglove.websocket import ServerListener

import msgspec
import zenoh

from navd import bus as B
from navd import foxglove_conv as FC
from navd import messages as m
from navd import topics as T

log = logging.getLogger("navd.foxglove")

RAW_ENCODING = "msgpack"
MAX_QUEUE = 50_000          # samples waiting for the tap's worker
RAW_NOTE = ("navd message as sent on the zenoh key (msgpack of the Struct named by the schema, "
            "navd/messages.py); JSON-sent goals/cancels/estops re-encoded as msgpack")
# Topics a viewer does not need live (lockstep bookkeeping, per-scan plan traffic): recorded raw only.
# Channels a viewer connecting late should still see: the live view repeats their newest message
# when a client subscribes to one (the map topic itself only carries changes).
LATCHED = ("/map", "/objects", "/robot_description", "/path", "/waypoints", "/markers")
NOT_CONVERTED = {"plan_request", "map_update", "map_geometry", "planner_progress", "tick_done", "cmd_vel", "stats"}


def _typed_channel(schema: str, topic: str, ctx):
    import foxglove.channels as CH
    return getattr(CH, f"{schema}Channel")(topic, context=ctx)


class Tap:
    """Subscribe to one robot's topics (with `raw`, all of `navd/<robot>/**`); log the Foxglove
    channels (and with `raw`, every navd topic as sent) into the foxglove context `ctx`. `clock()`
    gives the log time in nanoseconds. At most MAX_QUEUE samples wait for the worker; beyond that
    new ones are dropped and counted (a viewer or recorder that cannot keep up must not eat memory)."""

    def __init__(self, session: zenoh.Session, robot: str, ctx, *, raw: bool = False,
                 clock: Callable[[], int] | None = None, describe: bool = True, latch: bool = False):
        import foxglove
        self._fox = foxglove
        self.session, self.robot, self.ctx, self.raw = session, robot, ctx, raw
        self.clock = clock or time.time_ns
        self.latch = latch              # live: a viewer subscribing late gets the newest map, plan, robot
        self._latched: dict[str, FC.Out] = {}
        self.conv = FC.Converter(goal_result="goal_result" in T.BY_NAME)
        self._channels: dict[str, Any] = {}
        self._raw_channels: dict[str, Any] = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.rejected = 0
        self.dropped = 0
        self._prefix = f"{T.PREFIX}/{robot}/"
        self._worker = threading.Thread(target=self._work, name="foxglove-tap", daemon=True)
        self._worker.start()
        if raw:         # a recording takes everything
            self._subs = [session.declare_subscriber(f"{T.PREFIX}/{robot}/**", self._on_sample)]
        else:           # the live view only what it shows: the daemon sends a viewer nothing else
            self._subs = [session.declare_subscriber(t.key(robot), self._on_sample)
                          for t in T.ALL if t.name not in NOT_CONVERTED]
        self._describer = None
        if describe:
            self._describer = threading.Thread(target=self._describe, name="foxglove-describe", daemon=True)
            self._describer.start()

    # zenoh's thread: queue only
    def _on_sample(self, s: zenoh.Sample) -> None:
        if self._closed.is_set():
            return
        if self._q.qsize() >= MAX_QUEUE:
            self.dropped += 1
            return
        self._q.put((str(s.key_expr), s.payload.to_bytes(), str(s.encoding), self.clock()))

    def _query(self, topic: T.Topic, timeout: float = 1.0):
        for r in self.session.get(topic.key(self.robot), timeout=timeout):
            if r.ok is not None:
                return B.decode(topic, r.ok.payload.to_bytes(), str(r.ok.encoding))
        return None

    def _describe(self) -> None:
        """Ask the daemon's robot_description until it answers (an older daemon never does), and its
        map once (the map topic only carries changes)."""
        have_desc = have_map = False
        while not self._closed.is_set():
            for topic, have in ((T.ROBOT_DESCRIPTION, have_desc), (T.MAP, have_map)):
                if have:
                    continue
                try:
                    value = self._query(topic)
                except Exception as exc:       # a closing session, an old daemon: keep the defaults
                    log.debug("%s: %s", topic.name, exc)
                    value = None
                if value is not None:
                    self._q.put(("description" if topic is T.ROBOT_DESCRIPTION else "query:" + topic.name,
                                 value, "", self.clock()))
                    if topic is T.ROBOT_DESCRIPTION:
                        have_desc = True
                    else:
                        have_map = True
            if have_desc and have_map:
                return
            self._closed.wait(2.0)

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            key, payload, enc, t_ns = item
            if key == "flush":
                payload.set()
                continue
            try:
                with self._lock:
                    if key == "description":
                        self._log(self.conv.set_description(payload), t_ns)
                    elif key.startswith("query:"):
                        self._log(self.conv.feed(key[6:], payload), t_ns)
                    elif key == "repeat":
                        if payload in self._latched:
                            self._log([self._latched[payload]], t_ns)
                    else:
                        self._handle(key, payload, enc, t_ns)
            except Exception as exc:   # a viewer must not die of one odd message
                self.rejected += 1
                log.warning("foxglove: %s: %s: %s", key, type(exc).__name__, exc)

    def _handle(self, key: str, payload: bytes, enc: str, t_ns: int) -> None:
        if not key.startswith(self._prefix):
            return
        name = key[len(self._prefix):]
        topic = T.BY_NAME.get(name)
        if topic is None:           # liveliness tokens, keys this version does not know
            return
        is_json = topic.json and (enc.startswith(B.JSON) or enc.startswith("text/") or payload[:1] in (b"{", b" ", b"\n"))
        msg = None
        if name not in NOT_CONVERTED or (self.raw and is_json):
            try:
                msg = B.decode(topic, payload, enc)
            except B.DecodeError as exc:
                self.rejected += 1
                log.debug("foxglove: %s", exc.detail)
                if self.raw and not is_json:          # recorded as sent, refused on replay
                    self._raw_channel(key, topic).log(payload, log_time=t_ns)
                return
        self.counts[name] = self.counts.get(name, 0) + 1
        if self.raw:
            # a JSON-sent command is stored re-encoded as msgpack (it was decoded above)
            self._raw_channel(key, topic).log(B.encode(msg) if is_json and msg is not None else payload, log_time=t_ns)
        if msg is not None and name not in NOT_CONVERTED:
            self._log(self.conv.feed(name, msg), t_ns)

    def _raw_channel(self, key: str, topic: T.Topic):
        ch = self._raw_channels.get(key)
        if ch is None:
            schema = self._fox.Schema(name=f"navd.{topic.type.__name__}", encoding="jsonschema",
                                      data=msgspec.json.encode(msgspec.json.schema(topic.type)))
            ch = self._raw_channels[key] = self._fox.Channel(
                key, message_encoding=RAW_ENCODING, schema=schema, context=self.ctx,
                metadata={"navd_topic": topic.name, "navd_type": topic.type.__name__, "note": RAW_NOTE})
        return ch

    def _log(self, outs: list[FC.Out], t_ns: int) -> None:
        for o in outs:
            if self.latch and o.channel in LATCHED:
                self._latched[o.channel] = o
            ch = self._channels.get(o.channel)
            if ch is None:
                if o.schema.startswith("json:"):
                    tp = getattr(m, o.schema[5:])
                    schema = self._fox.Schema(name=f"navd.{tp.__name__}", encoding="jsonschema",
                                              data=msgspec.json.encode(msgspec.json.schema(tp)))
                    ch = self._fox.Channel(o.channel, message_encoding="json", schema=schema, context=self.ctx)
                else:
                    ch = _typed_channel(o.schema, o.channel, self.ctx)
                self._channels[o.channel] = ch
            if o.schema.startswith("json:"):
                ch.log(o.data, log_time=t_ns)
            else:
                ch.log(FC.build(o.schema, o.data), log_time=t_ns)

    def repeat(self, channel: str) -> None:
        """Log the newest message of a latched channel again (a client just subscribed to it)."""
        self._q.put(("repeat", channel, "", self.clock()))

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until everything queued so far has been logged."""
        done = threading.Event()
        self._q.put(("flush", done, "", 0))
        done.wait(timeout)

    def close(self, timeout: float = 5.0) -> None:
        if self._closed.is_set():
            return
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._closed.set()
        self._q.put(None)
        self._worker.join(timeout)


# -- the live view ----------------------------------------------------------------------------------


KEEP = 64                      # the newest goals sent and refusals kept for a look
MAX_CLIENT_CHANNELS = 1024     # client-advertised channels over all clients


class Listener:
    """foxglove-sdk ServerListener: a client subscribing to a latched channel gets its newest
    message again; goals a Foxglove user publishes (a client channel whose topic ends in "goal",
    JSON) go to the robot's goal topic (publish_goal None: refused, read-only)."""

    def __init__(self, publish_goal: Callable[[m.Goal], None] | None, map_from_odom: Callable[[], tuple],
                 on_subscribe: Callable[[str], None] | None = None):
        self._publish = publish_goal
        self._on_subscribe = on_subscribe
        self._map_from_odom = map_from_odom
        self._channels: dict[tuple[int, int], str] = {}
        # bounded: a client flooding the server (goals, junk, advertisements) costs no memory
        self.sent: collections.deque[m.Goal] = collections.deque(maxlen=KEEP)
        self.refused: collections.deque[str] = collections.deque(maxlen=KEEP)
        self.n_sent = self.n_refused = 0

    def _refuse(self, why: str) -> None:
        self.refused.append(why)
        self.n_refused += 1
        if self.n_refused <= 20 or self.n_refused % 1000 == 0:
            log.warning("foxglove client message refused (%d so far): %s", self.n_refused, why)

    def on_subscribe(self, client, channel) -> None:
        if self._on_subscribe is not None and channel.topic in LATCHED:
            self._on_subscribe(channel.topic)

    def on_client_advertise(self, client, channel) -> None:
        if len(self._channels) >= MAX_CLIENT_CHANNELS and (client.id, channel.id) not in self._channels:
            self._refuse(f"client {client.id} advertises {channel.topic!r}: over {MAX_CLIENT_CHANNELS} client "
                         f"channels open")
            return
        self._channels[(client.id, channel.id)] = channel.topic
        log.info("foxglove client %d advertises %s (%s)", client.id, channel.topic, channel.encoding)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self._channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        topic = self._channels.get((client.id, client_channel_id), "")
        if self._publish is None:
            self._refuse(f"{topic}: read-only viewer (navctl foxglove --goals takes goals)")
            return
        if not topic.rstrip("/").endswith("goal"):
            self._refuse(f"{topic}: not a goal topic")
            return
        try:
            goal = FC.goal_from_client(bytes(data), self._map_from_odom(), f"fox-{uuid.uuid4().hex[:8]}")
        except FC.GoalInputError as exc:
            self._refuse(f"goal on {topic}: {exc}")
            return
        self._publish(goal)
        self.sent.append(goal)
        self.n_sent += 1
        log.info("foxglove goal %s -> (%.2f, %.2f)", goal.id, goal.x, goal.y)


async def serve(bus: B.Bus, robot: str, host: str, port: int, allow_goals: bool = False,
                stop: asyncio.Event | None = None, ready: Callable[[int], None] | None = None) -> int:
    """Run a Foxglove WebSocket server on host:port for `robot` until `stop` (or Ctrl-C)."""
    import foxglove
    from foxglove.websocket import Capability
    ctx = foxglove.Context()
    tap = Tap(bus.session, robot, ctx, latch=True)
    goal_pub = bus.publisher(T.GOAL, robot)
    listener = Listener(goal_pub.put if allow_goals else None, tap.conv.odom_pose, tap.repeat)
    server = foxglove.start_server(name=f"navd {robot}", host=host, port=port, context=ctx,
                                   capabilities=[Capability.ClientPublish] if allow_goals else [],
                                   supported_encodings=["json"] if allow_goals else None,
                                   server_listener=cast("ServerListener", listener))
    print(f"navctl foxglove: robot {robot}: open ws://{host}:{server.port} in Foxglove "
          f"(Open connection > Foxglove WebSocket); layout configs/foxglove/navd-layout.json; "
          f"goals from Foxglove {'on' if allow_goals else 'off'}", flush=True)
    if ready is not None:
        ready(server.port)
    stop = stop or asyncio.Event()
    try:
        await stop.wait()
    finally:
        tap.close()
        server.stop()
    return 0


# -- recording --------------------------------------------------------------------------------------


CHUNK_BYTES = 128 * 1024


class Recorder:
    """An MCAP file of a robot's stream: the Foxglove channels and every navd topic as sent."""

    def __init__(self, session: zenoh.Session, robot: str, path: str | Path, clock: Callable[[], int] | None = None,
                 overwrite: bool = False):
        import foxglove
        self.path = Path(path)
        self.ctx = foxglove.Context()
        # Chunks of 128 KiB (the writer's default is 1 MiB, some 20 s of a robot's stream): a recorder
        # that is killed loses at most the chunk it was writing (read_recording reads the rest)
        opts = foxglove.mcap.MCAPWriteOptions(chunk_size=CHUNK_BYTES)
        self.writer = foxglove.open_mcap(str(self.path), allow_overwrite=overwrite, context=self.ctx,
                                         writer_options=opts)
        self.tap = Tap(session, robot, self.ctx, raw=True, clock=clock)

    def close(self) -> None:
        self.tap.flush()
        self.tap.close()
        self.writer.close()


def check_out_path(path: str) -> str | None:
    """None when `path` can be written, else a one-line reason."""
    p = Path(path)
    if p.is_dir():
        return f"{path} is a folder"
    if not p.parent.is_dir():
        return f"no folder {p.parent} for {path}"
    return None


# -- replay ------------------------------------------------------------------------------------------

SENSOR_TOPICS = ("scan", "odom")


def read_raw(path: str | Path, names: tuple[str, ...]) -> list[tuple[int, str, bytes]]:
    """(log_time ns, topic name, msgpack payload) of the recorded navd topics `names`, in time order
    (of a recording that was cut off, what was written before the cut: see read_recording)."""
    return read_recording(path, names)[0]


def _wanted(channel, names: tuple[str, ...]) -> str | None:
    if channel.message_encoding != RAW_ENCODING or not channel.topic.startswith(T.PREFIX + "/"):
        return None
    name = channel.topic.split("/", 2)[-1]
    return name if name in names else None


def read_recording(path: str | Path, names: tuple[str, ...]) -> tuple[list[tuple[int, str, bytes]], str | None]:
    """read_raw's messages and, for a recording that was cut off (the recorder killed, the disk
    full, the power gone: no summary, a chunk half written), a one-line note of where; the chunks
    written whole before the cut are read in order. Raises for a file that is no MCAP at all."""
    from mcap.reader import make_reader
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    out = []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                name = _wanted(channel, names)
                if name is not None:
                    out.append((message.log_time, name, bytes(message.data)))
        return out, None
    except Exception as whole:       # no footer or summary: read on from the start until the cut
        out, channels, n_records = [], {}, 0
        with open(path, "rb") as f:
            try:
                for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                    n_records += 1
                    if isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        name = _wanted(channels[rec.channel_id], names)
                        if name is not None:
                            out.append((rec.log_time, name, bytes(rec.data)))
                cut = f"left without a readable summary ({type(whole).__name__}: {whole})"
            except Exception as exc:
                if n_records == 0:
                    raise whole from None      # not an MCAP file (or not even its header)
                cut = f"cut off ({type(exc).__name__}: {exc})"
        out.sort(key=lambda r: r[0])
        return out, cut


async def replay(bus: B.Bus, robot: str, path: str | Path, speed: float = 1.0,
                 names: tuple[str, ...] = SENSOR_TOPICS, start_s: float = 0.0, end_s: float = float("inf"),
                 on_message: Callable[[str, Any], None] | None = None, msgs: list | None = None) -> dict:
    """Publish the recorded topics `names` to `robot` again, at `speed` x the recorded pace (0: as
    fast as they go). Every payload is decoded (validated) before it is sent. Returns figures.
    `msgs`: read_raw(path, names) already read."""
    msgs = read_raw(path, names) if msgs is None else msgs
    if not msgs:
        raise ValueError(f"{path}: no recorded navd topics {', '.join(names)} (not a navd recording?)")
    t0 = msgs[0][0]
    pubs = {n: bus.publisher(T.BY_NAME[n], robot) for n in names}
    wall0 = time.perf_counter()
    sent = 0
    bad = 0
    for t_ns, name, data in msgs:
        rel = (t_ns - t0) / 1e9
        if rel < start_s:
            continue
        if rel > end_s:
            break
        if speed > 0:
            due = wall0 + (rel - start_s) / speed
            wait = due - time.perf_counter()
            if wait > 0:
                await asyncio.sleep(wait)
        try:
            msg = B.decode(T.BY_NAME[name], data)
        except B.DecodeError as exc:
            bad += 1
            log.warning("replay: %s", exc.detail)
            continue
        pubs[name].put(msg)
        sent += 1
        if on_message is not None:
            on_message(name, msg)
        if speed <= 0 and sent % 200 == 0:
            await asyncio.sleep(0)
    wall = time.perf_counter() - wall0
    span = (msgs[-1][0] - t0) / 1e9
    return {"sent": sent, "refused": bad, "recorded_s": span, "wall_s": wall}
