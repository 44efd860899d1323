"""Deterministic lockstep: the same scenario and seed give the same run, bit for bit.

Two walkers cross the robot's path (Fig. 15), so the run has avoidance and replans whose arrival
against the scans used to be decided by the scheduler. The daemon runs as its own process each
time; the simulator's Recording (true trajectory, walkers, clearance), the outcome and the
replans must be identical."""
from __future__ import annotations

from dataclasses import replace

import pytest

from services.sim.scenario import SCENARIOS, load_scenario, run_scenario

pytestmark = [pytest.mark.timeout(300), pytest.mark.scenario, pytest.mark.slow]


@pytest.mark.parametrize("controller", ["dwa", "fuzzy"])
async def test_same_scenario_same_seed_same_run(controller):
    # 45 s simulated is enough for the first plan, avoidance of a walker and several replans; both
    # local controllers (the trajectory controller, the default, and the paper's fuzzy avoider).
    sc = load_scenario(SCENARIOS / "walkers_crossing.toml")
    sc = replace(sc, time_limit=45.0, daemon={**sc.daemon, "controller": {"kind": controller}})
    runs = [await run_scenario(sc, lockstep=True) for _ in range(2)]
    a, b = runs
    assert a.replans >= 1, a
    assert a.recording.missed_commands == 0, a
    assert (a.outcome, a.reason, a.replans, a.avoidance_episodes) == (b.outcome, b.reason, b.replans,
                                                                       b.avoidance_episodes)
    assert a.recording.steps == b.recording.steps
    assert a.recording.trajectory == b.recording.trajectory          # exact floats, every step
    assert a.recording.walkers == b.recording.walkers
    assert a.recording.min_clearance == b.recording.min_clearance
    assert a.path_length_m == b.path_length_m
