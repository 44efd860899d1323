"""The zenoh bus: one session per process, typed publish/subscribe from navd.topics, queries, liveliness.

Zenoh runs callbacks on its own threads. A process has one zenoh subscriber per key, whatever the
number of its subscriptions to it: the callback only appends the raw payload to each subscription's
inbox (a deque; ``maxlen=1`` for stream topics so a slow consumer keeps the newest sample) and wakes
the asyncio loop once per burst with call_soon_threadsafe, the control path's subscriptions first.
Decoding and validation happen on the loop.
A payload that does not decode or validate is counted, logged once per (topic, kind), published on
the errors topic (so the sender can learn why), and dropped; the subscriber keeps running.

Reliable topics (commands, goals, plans) publish with CongestionControl.BLOCK: zenoh's default DROP
loses messages even on loopback when a consumer is slow.
"""

from __future__ import annotations

import asyncio
import collections
import inspect
import json
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, Generic, TypeVar, cast
from urllib.parse import quote, unquote

import msgspec
import zenoh

from navd import files
from navd import messages as m
from navd import topics as T
from navd.errors import NavdValueError

log = logging.getLogger("navd.bus")

M = TypeVar("M", bound=m.Msg)

# A reliable topic's inbox holds this many samples at most: far more than any consumer falls behind
# in normal work (one scan's traffic is a handful), little enough that a flood cannot exhaust memory.
RELIABLE_INBOX = 4096
# A queryable hands at most this many queries to the loop at a time; more wait for none (a flood of
# gets, each an encoded map snapshot, must not queue without bound)
MAX_QUERIES_WAITING = 64

MSGPACK = "application/msgpack"
JSON = "application/json"


def zenoh_config(mode: str, listen: list[str], connect: list[str], multicast: bool = False,
                 extra: dict | None = None) -> zenoh.Config:
    """A zenoh config that never relies on zenoh's network defaults (which listen on every
    interface and scout by multicast)."""
    conf: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": bool(multicast)}, "gossip": {"enabled": mode != "client"}},
    }
    if mode == "client":
        # Survive a restarting peer: keep retrying, quickly, instead of failing at open.
        conf["connect"]["timeout_ms"] = 10000
        conf["connect"]["retry"] = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
        conf["scouting"].pop("gossip")
    if extra:
        _merge(conf, extra)
    return zenoh.Config.from_json5(json.dumps(conf))


def _merge(dst: dict, src: dict) -> None:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], v)
        else:
            dst[k] = v


class DecodeError(NavdValueError):
    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


_decoders: dict[type, msgspec.msgpack.Decoder] = {}
_json_decoders: dict[type, msgspec.json.Decoder] = {}
def _enc_hook(obj: Any) -> Any:
    # numpy scalars (np.float64 is a float subclass msgspec refuses) leave as plain Python numbers.
    item = getattr(obj, "item", None)
    if item is not None and getattr(obj, "shape", None) == ():
        return item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_encoder = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


def encode(msg: msgspec.Struct) -> bytes:
    return _encoder.encode(msg)


def decode(topic: T.Topic[M], payload: bytes, encoding: str = MSGPACK) -> M:
    """Payload -> validated message of the topic's type, or DecodeError saying why."""
    as_json = topic.json and (encoding.startswith(JSON) or encoding.startswith("text/")
                              or payload[:1] in (b"{", b" ", b"\n"))
    try:
        dec: msgspec.json.Decoder[Any] | msgspec.msgpack.Decoder[Any]
        if as_json:
            dec = _json_decoders.get(topic.type) or _json_decoders.setdefault(topic.type, msgspec.json.Decoder(topic.type))
        else:
            dec = _decoders.get(topic.type) or _decoders.setdefault(topic.type, msgspec.msgpack.Decoder(topic.type))
        msg: M = dec.decode(payload)
    except msgspec.ValidationError as exc:
        raise DecodeError("invalid", f"{topic.name}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise DecodeError("decode", f"{topic.name}: not a {'JSON' if as_json else 'msgpack'} {topic.type.__name__} ({exc})") from None
    try:
        msg._check()       # the bounds were the decoder's; the cross-field rules are the type's
    except ValueError as exc:
        raise DecodeError("invalid", f"{topic.name}: {exc}") from None
    return msg


class Subscription(Generic[M]):
    """Samples of one topic, decoded on the asyncio loop. Iterate with ``async for``."""

    def __init__(self, bus: Bus, topic: T.Topic[M], robot: str, maxlen: int | None, local: bool = False,
                 first: bool = False, remote: bool = False):
        self.bus, self.topic, self.robot = bus, topic, robot
        self._loop = bus.loop
        self._inbox: collections.deque = collections.deque(maxlen=maxlen)
        self._event = asyncio.Event()
        self._closed = False
        self.received = 0
        self.rejected = 0
        self.overflowed = 0
        self._overflow_seen = 0
        self._last: M | None = None
        self._fan: _Fan | None = None
        # what a payload that does not decode stands for, if anything (an e-stop: engage); None: dropped
        self.invalid: Callable[[], M] | None = None
        # (message, the key it came on) -> why it is refused, or None: for a wildcard subscription whose
        # messages name their sender (a fleet status must come on its own robot's key)
        self.key_check: Callable[[M, str], str | None] | None = None
        # the payloads an overflow dropped, for a consumer that answers each message (goals: a result
        # for every goal), at most `keep_dropped(n)` of them; None: not kept
        self.dropped: collections.deque | None = None
        self._key = topic.key(robot)
        if local:
            # Fed only by this Bus's own Publisher of the key, never by zenoh: what no other process can put.
            bus._local.setdefault(topic.key(robot), []).append(self)
        else:
            # remote: only what other sessions put (zenoh's allowed_origin), not this Bus's own
            self._fan = bus._fan(topic.key(robot), remote)
            self._fan.add(self, first)

    def _push(self, payload: bytes, encoding: str, key: str = "") -> bool:
        """Queue a payload (any thread); True when the loop must be woken (the inbox was empty)."""
        if self._closed:
            return False
        if self._inbox.maxlen is not None and self._inbox.maxlen > 1 and len(self._inbox) >= self._inbox.maxlen:
            try:                       # the oldest goes: a flood must not grow memory without bound
                old = self._inbox.popleft()   # (the loop may take it first: then that one is not dropped)
            except IndexError:
                old = None
            if old is not None:
                self.overflowed += 1
                if self.dropped is not None:
                    self.dropped.append(old)
        self._inbox.append((payload, encoding, key))
        return len(self._inbox) == 1

    def keep_dropped(self, n: int) -> None:
        """Keep the last ``n`` payloads an overflow drops (see :meth:`take_dropped`)."""
        self.dropped = collections.deque(self.dropped or (), maxlen=n)

    def take_dropped(self) -> list[tuple[bytes, str, str]]:
        """The (payload, encoding, key) an overflow dropped since the last call (loop thread)."""
        out: list[tuple[bytes, str, str]] = []
        while self.dropped:
            out.append(self.dropped.popleft())
        return out

    def _push_local(self, payload: bytes, encoding: str) -> None:
        if self._push(payload, encoding, self._key):
            try:
                self._loop.call_soon_threadsafe(self._event.set)
            except RuntimeError:  # loop already closed: the process is ending
                pass

    def _decode(self, payload: bytes, encoding: str, key: str = "") -> M | None:
        if self.overflowed != self._overflow_seen:
            n, self._overflow_seen = self.overflowed - self._overflow_seen, self.overflowed
            self.bus.errors[(self.topic.name, "overflow")] += n - 1     # report_error counts one more
            self.bus.report_error(self.topic.name, "overflow",
                                  f"{self.topic.name}: inbox full ({self._inbox.maxlen}); {n} oldest dropped")
        try:
            msg = decode(self.topic, payload, encoding)
        except DecodeError as exc:
            self.rejected += 1
            if self.invalid is not None:
                stand_in = self.invalid()
                self.bus.report_error(self.topic.name, exc.kind, f"{exc.detail}; taken as {stand_in!r}")
                return stand_in
            self.bus.report_error(self.topic.name, exc.kind, exc.detail)
            return None
        if self.key_check is not None:
            why = self.key_check(msg, key)
            if why is not None:
                self.rejected += 1
                self.bus.report_error(self.topic.name, "invalid", why)
                return None
        self.received += 1
        return msg

    async def __aiter__(self) -> AsyncIterator[M]:
        while not self._closed:
            if not self._inbox:
                await self._event.wait()
            self._event.clear()
            while self._inbox:
                msg = self._decode(*self._inbox.popleft())
                if msg is not None:
                    yield msg

    async def next(self, timeout: float | None = None) -> M | None:
        """The next message (waits). Raises TimeoutError."""
        async with asyncio.timeout(timeout):
            async for msg in self:
                return msg
        return None      # closed

    def drain(self) -> list[M]:
        """Everything queued now, decoded, without waiting."""
        out: list[M] = []
        while self._inbox:
            msg = self._decode(*self._inbox.popleft())
            if msg is not None:
                out.append(msg)
        self._event.clear()
        return out

    def latest(self) -> M | None:
        """The newest message seen so far (drains the inbox), or None."""
        msgs = self.drain()
        if msgs:
            self._last = msgs[-1]
        return self._last

    async def until(self, ready: Callable[[], bool], timeout: float) -> M | None:
        """Keep the newest message until `ready()` holds, waiting at most `timeout` s; the newest."""
        self.latest()
        if ready():
            return self._last
        try:
            async with asyncio.timeout(timeout):
                while not self._closed:
                    self._event.clear()
                    await self._event.wait()
                    self.latest()
                    if ready():
                        break
        except TimeoutError:
            pass
        return self._last

    async def latest_at(self, stamp: float, timeout: float) -> M | None:
        """The newest message, waiting at most `timeout` s for one stamped `stamp` or later (then
        the newest anyway). Zenoh does not keep the order of samples across keys, so a lockstep
        node pairs a scan with the pose of the same instant by stamp, not by arrival."""
        return await self.until(lambda: self._last is not None and cast(Any, self._last).stamp >= stamp, timeout)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._event.set()
            if self._fan is not None:
                self._fan.remove(self)


class _Fan:
    """The one zenoh subscriber of a key in a Bus, feeding every Subscription of that key.

    A sample crosses from zenoh's thread once (one GIL hand-off, one wake-up of the loop), and the
    subscriptions are woken in order: those declared ``first`` (the control path: the avoider's
    scans and poses) before the rest, so a scan's command is not queued behind the mapper's work
    on the same scan, whatever order zenoh would have called separate subscribers in."""

    def __init__(self, bus: Bus, key: str, remote: bool = False):
        self.bus, self.key, self.remote = bus, key, remote
        self.subs: tuple[Subscription[Any], ...] = ()
        self._n_first = 0
        origin = zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY
        self._zsub: zenoh.Subscriber | None = bus.session.declare_subscriber(key, self._on_sample,
                                                                             allowed_origin=origin)

    def add(self, sub: Subscription[Any], first: bool) -> None:
        subs = list(self.subs)
        if first:
            subs.insert(self._n_first, sub)
            self._n_first += 1
        else:
            subs.append(sub)
        self.subs = tuple(subs)          # replaced, never mutated: zenoh's thread iterates it

    def remove(self, sub: Subscription[Any]) -> None:
        if sub in self.subs:
            i = self.subs.index(sub)
            self._n_first -= i < self._n_first
            self.subs = tuple(s for s in self.subs if s is not sub)
        if not self.subs:
            if self.bus._fans.get((self.key, self.remote)) is self:
                del self.bus._fans[(self.key, self.remote)]
            try:
                if self._zsub is not None:
                    self._zsub.undeclare()
            except Exception:  # session already closed
                pass
            self._zsub = None

    def _on_sample(self, sample: zenoh.Sample) -> None:  # zenoh thread
        payload, encoding = sample.payload.to_bytes(), str(sample.encoding)
        subs = self.subs
        key = str(sample.key_expr) if any(s.key_check is not None for s in subs) else ""
        wake = [s._event for s in subs if s._push(payload, encoding, key)]
        if wake:
            try:
                self.bus.loop.call_soon_threadsafe(_set_all, wake)
            except RuntimeError:  # loop already closed: the process is ending
                pass


def _set_all(events: list[asyncio.Event]) -> None:
    for e in events:
        e.set()


class Publisher(Generic[M]):
    def __init__(self, bus: Bus, topic: T.Topic[M], robot: str):
        self.topic = topic
        cc = zenoh.CongestionControl.BLOCK if topic.reliable else zenoh.CongestionControl.DROP
        self._pub = bus.session.declare_publisher(topic.key(robot), encoding=zenoh.Encoding(MSGPACK),
                                                  congestion_control=cc)
        self.sent = 0
        self._locals = bus._local.setdefault(topic.key(robot), [])     # subscribe(local=True) of this Bus

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.topic.type):
            raise TypeError(f"topic {self.topic.name} carries {self.topic.type.__name__}, not {type(msg).__name__}")
        payload = _encoder.encode(msg)
        self._pub.put(payload)
        self.sent += 1
        for sub in self._locals:
            sub._push_local(payload, MSGPACK)

    def matching(self) -> bool:
        return bool(self._pub.matching_status.matching)  # type: ignore[attr-defined]  # the stub says bool

    def close(self) -> None:
        try:
            self._pub.undeclare()
        except Exception:
            pass


class Bus:
    """One zenoh session of a process, bound to a robot name."""

    def __init__(self, session: zenoh.Session, robot: str):
        self.session = session
        self.robot = robot
        self.loop = asyncio.get_running_loop()
        self._subs: list[Subscription[Any]] = []
        self._pubs: dict[tuple[str, str], Publisher[Any]] = {}
        self._others: list[Any] = []
        self._local: dict[str, list[Subscription]] = {}
        self._fans: dict[tuple[str, bool], _Fan] = {}
        self._tasks: set[asyncio.Task] = set()
        self.errors: collections.Counter = collections.Counter()
        self.clock_rebases: collections.Counter = collections.Counter()
        self._logged: set[tuple[str, str]] = set()
        self._err_times: collections.deque = collections.deque(maxlen=20)
        self._closed = False

    @classmethod
    async def open(cls, robot: str, mode: str = "peer", listen: list[str] | None = None,
                   connect: list[str] | None = None, multicast: bool = False, extra: dict | None = None) -> Bus:
        conf = zenoh_config(mode, list(listen or []), list(connect or []), multicast, extra)
        session = await asyncio.to_thread(zenoh.open, conf)
        return cls(session, robot)

    def publisher(self, topic: T.Topic[M], robot: str | None = None) -> Publisher[M]:
        key = (topic.name, robot or self.robot)
        pub: Publisher[M] | None = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = Publisher(self, topic, robot or self.robot)
        return pub

    def publish(self, topic: T.Topic[M], msg: M) -> None:
        self.publisher(topic).put(msg)

    def _fan(self, key: str, remote: bool = False) -> _Fan:
        fan = self._fans.get((key, remote))
        if fan is None:
            fan = self._fans[(key, remote)] = _Fan(self, key, remote)
        return fan

    def subscribe(self, topic: T.Topic[M], robot: str | None = None, latest_only: bool | None = None,
                  local: bool = False, first: bool = False, remote: bool = False) -> Subscription[M]:
        """`local`: only what this process's own publisher of the topic puts (e.g. the in-process base
        driver's cmd_vel: no sample from another session, whatever the ACL, can move the base).
        `remote`: only what other sessions put (the complement of `local`).
        `first`: woken before this process's other subscriptions of the key (the control path)."""
        if latest_only is None:
            latest_only = not topic.reliable
        sub = Subscription(self, topic, robot or self.robot, maxlen=1 if latest_only else RELIABLE_INBOX,
                           local=local, first=first, remote=remote)
        self._subs.append(sub)
        return sub

    def queryable(self, topic: T.Topic[M], answer: Callable[[dict[str, str]], Any]) -> None:
        """Answer zenoh queries on a topic's key with the current value (or an error reply);
        `answer` may return an awaitable of the value."""
        key = topic.key(self.robot)
        loop = self.loop
        lock = threading.Lock()
        waiting = [0]       # queries handed to the loop and not yet answered (a flood is answered by none)

        def done() -> None:
            with lock:
                waiting[0] -= 1

        def reply(q: zenoh.Query, value: msgspec.Struct | None) -> None:
            if value is None:
                q.reply_err(json.dumps({"error": f"no {topic.name} yet"}), encoding=zenoh.Encoding(JSON))
            else:
                q.reply(key, _encoder.encode(value), encoding=zenoh.Encoding(MSGPACK))

        async def reply_later(q: zenoh.Query, pending) -> None:
            try:
                reply(q, await pending)
            except Exception as exc:
                log.warning("query on %s failed: %s", key, exc)
            finally:
                q.drop()
                done()

        def handle(q: zenoh.Query) -> None:
            later = False
            try:
                # values come percent-encoded from Bus.query (an id may hold ';' or '='); a raw
                # zenoh user's plain value has no '%' and reads the same
                value = answer({unquote(k): unquote(v)
                                for k, v in q.parameters})  # type: ignore[attr-defined]  # iterable of pairs
                if inspect.isawaitable(value):
                    # The answer needs the owner's worker (e.g. the planner's): reply when it is ready,
                    # without holding up the loop.
                    task = loop.create_task(reply_later(q, value))
                    self._tasks.add(task)
                    task.add_done_callback(self._tasks.discard)
                    later = True
                    return
                reply(q, value)
            except Exception as exc:  # never let a query kill the loop
                log.warning("query on %s failed: %s", key, exc)
            finally:
                if not later:
                    q.drop()
                    done()

        def on_query(q: zenoh.Query) -> None:          # zenoh's thread
            with lock:
                if waiting[0] >= MAX_QUERIES_WAITING:
                    self.errors[(topic.name, "query_flood")] += 1
                    q.drop()                           # unanswered: the querier's get times out
                    return
                waiting[0] += 1
            try:
                loop.call_soon_threadsafe(handle, q)
            except RuntimeError:                       # the loop has closed
                q.drop()

        self._others.append(self.session.declare_queryable(key, on_query))

    async def query(self, topic: T.Topic[M], timeout: float = 2.0, robot: str | None = None,
                    params: dict[str, str] | None = None) -> M | None:
        """Ask the topic's queryable for its current value; None when nobody answers. The first
        reply that decodes is the answer: one that does not (a forged or foreign queryable) is
        skipped and counted; only when every reply fails is that a DecodeError. ``params`` (e.g.
        ``{"id": goal_id}``) go percent-encoded, so a value holding ';', '=' or '?' stays one value."""
        loop = self.loop
        done = loop.create_future()
        replies: list = []

        def on_reply(r):
            loop.call_soon_threadsafe(replies.append, r)

        def on_done():
            loop.call_soon_threadsafe(lambda: None if done.done() else done.set_result(None))

        # every reply (no consolidation: one per key would let a foreign queryable's hide the real one)
        selector = topic.key(robot or self.robot)
        if params:
            selector += "?" + ";".join(f"{quote(k, safe='')}={quote(v, safe='')}" for k, v in params.items())
        self.session.get(selector, zenoh.handlers.Callback(on_reply, on_done), timeout=timeout,
                         consolidation=zenoh.ConsolidationMode.NONE)
        await done
        bad: DecodeError | None = None
        for r in replies:
            if r.ok is not None:
                try:
                    return decode(topic, r.ok.payload.to_bytes(), str(r.ok.encoding))
                except DecodeError as exc:
                    self.errors[(topic.name, "reply")] += 1
                    bad = bad or exc
        if bad is not None:
            raise DecodeError(bad.kind, f"the answer to a query of {topic.key(robot or self.robot)} does not "
                                        f"decode: {bad.detail}")
        return None

    def declare_alive(self, node: str) -> None:
        self._others.append(self.session.liveliness().declare_token(T.alive_key(self.robot, node)))

    async def held_elsewhere(self, key: str, timeout: float = 1.0) -> bool:
        """Whether some session on the network (this one holds none yet) has the liveliness token `key`."""
        def get() -> bool:
            return any(r.ok is not None for r in self.session.liveliness().get(key, timeout=timeout))
        return await asyncio.to_thread(get)

    def watch_alive(self, callback: Callable[[str, bool], None], robot: str | None = None) -> None:
        """callback(node, alive) on the loop when a node's liveliness token appears or vanishes."""
        loop = self.loop
        prefix = T.alive_key(robot or self.robot, "")

        def on_sample(s: zenoh.Sample) -> None:
            node = str(s.key_expr)[len(prefix):]
            alive = s.kind == zenoh.SampleKind.PUT
            try:
                loop.call_soon_threadsafe(callback, node, alive)
            except RuntimeError:
                pass

        self._others.append(self.session.liveliness().declare_subscriber(
            T.alive_pattern(robot or self.robot), on_sample, history=True))

    def report_error(self, source: str, kind: str, detail: str, goal_id: str | None = None) -> None:
        """Count, log once per (source, kind), and publish a bounded stream of Error messages."""
        self.errors[(source, kind)] += 1
        if (source, kind) not in self._logged:
            self._logged.add((source, kind))
            log.warning("rejected input on %s (%s): %s", source, kind, detail)
        now = time.monotonic()
        # At most 20 error messages per second: garbage floods must not become error floods.
        if len(self._err_times) == self._err_times.maxlen and now - self._err_times[0] < 1.0:
            return
        self._err_times.append(now)
        if self._closed:
            return
        try:
            self.publisher(T.ERRORS).put(m.Error(stamp=now, source=source, kind=kind, detail=detail[:500],
                                                 goal_id=goal_id))
        except Exception as exc:
            log.debug("could not publish error: %s", exc)

    def boundary(self, source: str, node: str = "") -> _Boundary:
        """``with bus.boundary(topic, node):`` around the handling of one message: a value that
        passed the schema but fails deeper (a core's ValueError, an overflow, a bad index) is
        reported on `errors`, counted per (source, exception kind), logged once per kind with its
        traceback, and swallowed, so the node's loop serves the next message."""
        return _Boundary(self, source, node)

    def stats(self) -> m.Stats:
        """The rejection and clock counts, as the stats queryable answers them."""
        rejected: dict[str, dict[str, int]] = {}
        for (source, kind), n in list(self.errors.items()):   # (zenoh threads count too)
            rejected.setdefault(source[:m.MAX_ID], {})[kind[:m.MAX_LABEL]] = min(n, 2**31 - 1)
        return m.Stats(stamp=time.monotonic(), rejected=rejected,
                       clock_rebases={k[:m.MAX_ID]: min(n, 2**31 - 1) for k, n in self.clock_rebases.items()})

    def serve_stats(self) -> None:
        self.queryable(T.STATS, lambda params: self.stats())

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            s.close()
        for o in self._others:
            try:
                o.undeclare()
            except Exception:
                pass
        for p in self._pubs.values():
            p.close()
        await asyncio.to_thread(self.session.close)


# What a core raises for a value it cannot use; anything else (TypeError, AttributeError, ...) is a
# bug in navd and still ends the daemon, so systemd restarts it and the bug is seen.
BOUNDARY_ERRORS: tuple[type[BaseException], ...] = (ValueError, ArithmeticError, IndexError)


class _Boundary:
    __slots__ = ("bus", "source", "node")

    def __init__(self, bus: Bus, source: str, node: str):
        self.bus, self.source, self.node = bus, source, node

    def __enter__(self) -> _Boundary:
        return self

    def __exit__(self, tp, exc, tb) -> bool:
        if exc is None or not isinstance(exc, BOUNDARY_ERRORS):
            return False
        kind = tp.__name__
        if (self.source, kind) not in self.bus._logged:
            log.error("%s: one %s message failed with %s (the node goes on; logged once per kind)",
                      self.node or "node", self.source, kind, exc_info=exc)
            self.bus._logged.add((self.source, kind))
        where = f"{self.node}: " if self.node else ""
        self.bus.report_error(self.source, kind, f"{where}{kind}: {exc}")
        return True


def loopback_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 with a port the kernel just found free (tests, scenarios)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def merge_config(a: dict, b: dict) -> dict:
    """`a` with `b` merged in, table by table (zenoh config parts)."""
    out = json.loads(json.dumps(a))
    _merge(out, b)
    return out


class CredentialError(NavdValueError):
    """A --user / --password-file that cannot be used (said in one line)."""


def client_auth(user: str | None, password_file: str | None) -> dict:
    """The zenoh config part that logs a client in with usrpwd (the password read from a file, so it
    never shows in a process list); {} without a user. Raises CredentialError saying why."""
    if not user:
        if password_file:
            raise CredentialError("--password-file needs --user")
        return {}
    if not password_file:
        raise CredentialError(f"--user {user} needs --password-file FILE")
    try:
        lines = files.read_text(password_file).splitlines()
    except files.FileReadError as exc:
        raise CredentialError(f"cannot read password file {password_file} ({exc})") from None
    password = lines[0].strip() if lines else ""
    if not password:
        raise CredentialError(f"password file {password_file} is empty")
    return {"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}


def refusal(endpoint: str, user: str | None = None, tls: bool = False) -> str:
    """Why a client's open of `endpoint` failed, in one line: zenoh says only "Unable to connect",
    so look whether anything listens there at all."""
    import socket
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return f"cannot open a session at {endpoint}"
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=1.0):
            pass
    except OSError:
        return f"nothing listens at {endpoint}: is the daemon running and listening there?"
    if user:
        why = f"wrong user or password for {user!r}"
    else:
        why = "it requires a user and password (--user NAME --password-file FILE)"
    if proto == "tls" or tls:
        why += ", or the TLS handshake failed (--tls-ca, and --tls-cert/--tls-key for mTLS)"
    return f"the daemon at {endpoint} refused the session: {why}"
