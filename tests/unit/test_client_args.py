"""navd.client.NavClient refuses what it cannot act on before it touches the bus: a robot name
that is not one (a wildcard would put the goal on every robot), and timeouts that are not a
finite number of seconds >= 0 (or None, where that means no limit)."""
from __future__ import annotations

import math

import pytest

from navd import client as C
from navd.client import NavClient

pytestmark = pytest.mark.timeout(20)   # before the fix, wait_result(timeout=nan) never returned


class _Sub:
    def drain(self):
        return []

    async def next(self, timeout=None):
        raise TimeoutError


class _Bus:
    """Just enough of navd.bus.Bus for NavClient's own checks; anything else is a failure."""
    robot = "r1"

    def __init__(self):
        self.queries: list = []
        self.published: list = []

    def subscribe(self, topic, **kw):
        return _Sub()

    async def query(self, topic, timeout=2.0, robot=None):
        self.queries.append(timeout)
        return None

    def publish(self, topic, msg):
        self.published.append(msg)


@pytest.mark.parametrize("robot, said", [
    ("*", "not '*'"),
    ("**", "not '*'"),
    ("r*", "not '*'"),
    ("a/b", "not '/'"),
    ("", "a non-empty name"),
    ("r1/goal", "not '/'"),
    ("x" * 65, "at most 64 characters"),
])
async def test_connect_refuses_a_name_that_is_not_a_robots(monkeypatch, robot, said):
    async def no_bus(*a, **kw):
        raise AssertionError("Bus.open was called with a bad robot name")
    monkeypatch.setattr(C.Bus, "open", no_bus)
    with pytest.raises(ValueError, match="a robot's name is") as e:
        await NavClient.connect("tcp/127.0.0.1:1", robot=robot)
    assert said in str(e.value) and repr(robot) in str(e.value)


@pytest.mark.parametrize("bad", [math.nan, -1.0, math.inf, -math.inf, True, "5"])
async def test_timeouts_must_be_finite_seconds(bad):
    nav = NavClient(_Bus())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"NavClient.wait_result: timeout must be a finite number of seconds "
                                         r">= 0 or None \(no limit\)"):
        await nav.wait_result("g", timeout=bad)
    with pytest.raises(ValueError, match=r"NavClient.state: timeout must be a finite number of seconds >= 0, "):
        await nav.state(timeout=bad)
    with pytest.raises(ValueError, match="NavClient.result: timeout"):
        await nav.result("g", timeout=bad)
    with pytest.raises(ValueError, match="NavClient.wait_ready: timeout"):
        await nav.wait_ready(timeout=bad)
    with pytest.raises(ValueError, match="NavClient.go: timeout"):
        await nav.go(1.0, 1.0, timeout=bad)
    assert nav.bus.published == [] and nav.bus.queries == []   # nothing sent, nothing asked


async def test_state_takes_none_only_as_no_limit_where_that_is_meant():
    nav = NavClient(_Bus())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="NavClient.state: timeout"):
        await nav.state(timeout=None)  # type: ignore[arg-type]
    assert await nav.state(timeout=0) is None and nav.bus.queries == [0.0]
    nav.result = _no_result  # type: ignore[method-assign]   # the daemon knows no such goal
    with pytest.raises(TimeoutError, match="no result for goal g within 0 s"):
        await nav.wait_result("g", timeout=0)


async def _no_result(goal_id, timeout=2.0):
    return None
