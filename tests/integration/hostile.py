"""Hostile payloads for the attack tests and benchmarks/bench_hostile.py.

``schema_strategy(topic)`` is a hypothesis strategy built from the topic's message schema (msgspec
type info): every field with a value of the right type but extreme — NaN, ±inf, ±1e308, negative
and huge sizes, huge strings, far-future stamps, unknown enum values — so the payload is
well-formed msgpack/JSON and most of them pass the decoder's *type* check, testing the bounds.
``garbage(rng)`` is plain junk (random bytes, truncated msgpack, wrong JSON).
"""
from __future__ import annotations

import json
import random

import msgspec
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from navd import topics as T

EXTREME_FLOATS = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 1e12, -1e12, 1e4, -1e4, 0.0, -0.0,
                  5e-324, 1e-300, 3.0]
EXTREME_INTS = [0, 1, -1, -(2 ** 31), 2 ** 31, 2 ** 63 - 1, -(2 ** 63), 10 ** 6, 10 ** 9]
HUGE_TEXT = "x" * 5000

# The daemon listens on these; output topics are attacked too (a monitor or the mapper may listen).
ATTACKED = [t for t in T.ALL if t is not T.STATS]


def _floats() -> st.SearchStrategy:
    return st.sampled_from(EXTREME_FLOATS) | st.floats(allow_nan=True, allow_infinity=True)


def _for(info: msgspec.inspect.Type, depth: int = 0) -> st.SearchStrategy:
    I = msgspec.inspect
    if isinstance(info, I.FloatType):
        return _floats()
    if isinstance(info, I.IntType):
        return st.sampled_from(EXTREME_INTS) | st.integers(-(2 ** 63), 2 ** 63 - 1)
    if isinstance(info, I.BoolType):
        return st.booleans()
    if isinstance(info, I.StrType):
        return st.sampled_from(["", "ok", HUGE_TEXT, "\x00\ud7ff", "g1"]) | st.text(max_size=40)
    if isinstance(info, I.BytesType):
        return st.sampled_from([b"", b"\x00" * 7, b"\xff" * 5000]) | st.binary(max_size=64)
    if isinstance(info, I.NoneType):
        return st.none()
    if isinstance(info, I.LiteralType):
        return st.sampled_from(list(info.values)) | st.sampled_from(["", "bogus", HUGE_TEXT])
    if isinstance(info, I.EnumType):      # the closed sets (StrEnum): their values and anything else
        return st.sampled_from([e.value for e in info.cls]) | st.sampled_from(["", "bogus", HUGE_TEXT])
    if isinstance(info, I.UnionType):
        return st.one_of(*[_for(t, depth) for t in info.types])
    if isinstance(info, (I.ListType, I.VarTupleType)):
        item = _for(info.item_type, depth + 1)
        small = st.lists(item, max_size=4)
        # a huge array: the same element many times (cheap to build, expensive if not capped)
        huge = item.map(lambda v: [v] * 5000)
        return small if depth else (small | huge)
    if isinstance(info, I.TupleType):
        return st.tuples(*[_for(t, depth + 1) for t in info.item_types]).map(list) \
            | st.just([]) | st.just([1.0] * 7)
    if isinstance(info, I.DictType):
        return st.dictionaries(st.text(max_size=8), _for(info.value_type, depth + 1), max_size=3)
    if isinstance(info, I.StructType):
        return struct_strategy(info, depth + 1)
    return st.none()


def struct_strategy(info: msgspec.inspect.StructType, depth: int = 0) -> st.SearchStrategy:
    fields = {f.encode_name: _for(f.type, depth) for f in info.fields}
    required = {f.encode_name for f in info.fields if f.required}
    # a required field is usually present (else the message fails the type check, not a bound)
    return st.fixed_dictionaries({k: v for k, v in fields.items() if k in required},
                                 optional={k: v for k, v in fields.items() if k not in required})


def schema_strategy(topic: T.Topic) -> st.SearchStrategy:
    return struct_strategy(msgspec.inspect.type_info(topic.type))


def draw(strategy: st.SearchStrategy, n: int, seed: int = 0) -> list:
    """n examples of a strategy, outside any test (hypothesis runs a collecting test)."""
    out: list = []

    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate], derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(x):
        out.append(x)

    collect()
    return out


def payload(topic: T.Topic, obj: dict, rng: random.Random) -> tuple[bytes, str]:
    """Encode one drawn message: msgpack, or JSON on the topics that take JSON."""
    if topic.json and rng.random() < 0.5:
        return json.dumps(obj, default=repr).encode(), "application/json"
    return msgspec.msgpack.encode(obj), "application/msgpack"


def schema_suite(per_topic: int, seed: int = 0) -> list[tuple[T.Topic, bytes, str]]:
    """Schema-shaped extreme messages for every attacked topic, shuffled."""
    rng = random.Random(seed)
    out = []
    for topic in ATTACKED:
        for obj in draw(schema_strategy(topic), per_topic, seed):
            out.append((topic, *payload(topic, obj, rng)))
    rng.shuffle(out)
    return out


def garbage(rng: random.Random) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 2000))
    if kind == 1:
        return msgspec.msgpack.encode({"stamp": rng.random(), "x": [1] * rng.randrange(50)})[:rng.randrange(1, 30)]
    if kind == 2:
        return b'{"x": ' + str(rng.random()).encode() + b', "y": [' * rng.randrange(1, 30)
    return msgspec.msgpack.encode([rng.random() for _ in range(rng.randrange(1, 200))])
