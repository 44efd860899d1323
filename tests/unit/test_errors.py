"""One error root: every error navd defines is a NavdError and still a ValueError."""

import importlib
import inspect

import numpy as np
import pytest

from navd import validate as V
from navd.errors import NavdError, NavdValueError

MODULES = [
    "navd.bus", "navd.config", "navd.cspace", "navd.dwa", "navd.fuzzy", "navd.grid", "navd.localiser",
    "navd.mapper", "navd.navigator", "navd.persist", "navd.steps",
    "drivers.lms200.protocol", "drivers.lms200.telegrams", "drivers.p2os.packets", "drivers.p2os.protocol",
    "drivers.p2os.driver",
    "services.sim.world", "services.sim.barn", "services.sim.render", "services.sim.bench",
    "services.sim.scenario", "services.sim.officegen",
]


def _errors():
    for name in MODULES:
        mod = importlib.import_module(name)
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ == name and issubclass(cls, Exception):
                yield cls


def test_every_error_has_the_one_root_and_stays_a_value_error():
    found = list(_errors())
    assert len(found) >= 20
    for cls in found:
        assert issubclass(cls, NavdError), cls
        assert issubclass(cls, ValueError), cls


def test_plan_failure_is_a_result_not_an_exception():
    from navd.planner import PlanFailure
    assert not issubclass(PlanFailure, BaseException)


@pytest.mark.parametrize("check, bad, why", [
    (V.finite, float("nan"), "finite"), (V.finite, "x", "a number"), (V.finite, True, "a number"),
    (V.positive, 0.0, "> 0"), (V.non_negative, -1e-9, ">= 0"), (V.positive, float("inf"), "finite"),
])
def test_validators_name_the_argument_and_raise_the_callers_error(check, bad, why):
    class MyError(NavdValueError):
        pass
    with pytest.raises(MyError, match=f"speed must .*{why}"):
        check("speed", bad, MyError)
    with pytest.raises(NavdValueError):
        check("speed", bad)


def test_validators_return_floats_and_readonly_views():
    assert V.finite("x", np.float32(1.5)) == 1.5 and type(V.finite("x", 2)) is float
    assert V.positive("x", 3) == 3.0 and V.non_negative("x", 0) == 0.0
    a = np.zeros(3)
    v = V.readonly(a)
    with pytest.raises(ValueError):
        v[0] = 1.0
    a[0] = 2.0
    assert v[0] == 2.0
