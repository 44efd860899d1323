"""Tests for navd.navigator: every transition and outcome, the follower, a closed loop."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd.navigator import (ZERO, CancelReceived, Command, EstopReceived, Fault, FaultCleared, Finished,
                            GoalReceived, InvalidEvent, MapReady, NavigatorConfig, NavigatorError,
                            Outcome, OutcomeKind, PlanFailed, PlanReady, RequestPlan,
                            Phase, Tick, eta, follow, initial_state, is_active, path_length, step,
                            summary, target)

CFG = NavigatorConfig()
# The paper's cycle, without the anti-thrash hysteresis: avoidance on the first disagreeing scan,
# and a replan every time it ends.
PAPER = NavigatorConfig(avoid_enter_scans=1, rejoin_distance=0.0, min_replan_interval_s=0.0)
L_PATH = [(2.0, 0.0), (4.0, 0.0), (4.0, 2.0), (4.0, 4.0)]


@dataclass(frozen=True)
class Avoid:
    """The avoider's answer as data (the fields of navd.fuzzy.AvoidResult)."""
    v: float
    w: float
    active: bool
    nearest: float = 0.4
    rules: tuple = ()
    v_limit: float = math.inf
    controller: str = "fuzzy"
    ok: bool = True


QUIET = Avoid(0.3, 0.0, False, math.inf)


def commands(effects):
    return [e for e in effects if isinstance(e, Command)]


def only(effects, kind):
    found = [e for e in effects if isinstance(e, kind)]
    assert len(found) == 1, effects
    return found[0]


def run(s, events, cfg=CFG):
    out = []
    for ev in events:
        s, eff = step(s, ev, cfg)
        if isinstance(ev, Tick):
            assert len(commands(eff)) == 1, (ev, eff)
        else:
            assert len(commands(eff)) <= 1, (ev, eff)
        out.extend(eff)
    return s, out


def following(cfg=CFG, wps=L_PATH, pose=(0.0, 0.0, 0.0), t=1.0, theta=None, tol=None, cost=None):
    """A navigator that has a goal at wps[-1] and is following wps from pose at time t."""
    s, eff = run(initial_state(), [MapReady(t - 1.0),
                                   GoalReceived(t - 0.5, "g1", wps[-1][0], wps[-1][1], theta, tol),
                                   Tick(t, pose, QUIET)], cfg)
    req = only(eff, RequestPlan)
    assert req.start == pose and req.reason == "goal"
    c = path_length(wps, pose) if cost is None else cost
    s, _ = run(s, [PlanReady(t, "g1", np.array(wps), c, "requested")], cfg)
    assert s.state is Phase.FOLLOW_PATH
    return s


# -- start-up and planning --------------------------------------------------------------------


def test_initial_and_idle_ticks_command_zero():
    s = initial_state()
    assert s.state is Phase.INITIALISE and not is_active(s)
    s, eff = step(s, Tick(0.0, (0, 0, 0), QUIET), CFG)
    assert eff == (ZERO,) and s.state is Phase.INITIALISE
    s, eff = step(s, MapReady(0.1), CFG)
    assert eff == () and s.state is Phase.STOP and s.map_ready and s.outcome is None
    s, eff = step(s, Tick(0.2, (0, 0, 0), None), CFG)
    assert eff == (ZERO,)


def test_goal_before_map_is_queued_then_planned_from_tick_pose():
    s, eff = run(initial_state(), [GoalReceived(0.0, "g1", 3.0, 1.0)])
    assert s.state is Phase.PREPARE_MAP and is_active(s) and eff == []
    s, eff = run(s, [Tick(0.1, (0, 0, 0), QUIET)])
    assert eff == [ZERO] and s.state is Phase.PREPARE_MAP        # still no map: nothing asked
    s, eff = run(s, [MapReady(0.2)])
    assert s.state is Phase.PREPARE_MAP and eff == []
    s, eff = run(s, [Tick(0.3, (0.5, 0.25, 0.1), QUIET)])
    assert eff == [ZERO, RequestPlan("g1", (0.5, 0.25, 0.1), (3.0, 1.0), "goal")]
    assert s.state is Phase.PLAN_PATH and s.plan_requested_at == 0.3


def test_plan_ready_starts_following_and_sets_deadline():
    s = following(cost=10.0, t=2.0)
    # cost 10 m beats the 8 m polyline: 2 + 3 * 10 / 0.3 + 20 = 122 s; cap doubles the budget
    assert s.deadline == pytest.approx(2.0 + 3.0 * 10.0 / 0.3 + 20.0)
    assert s.deadline_cap == pytest.approx(2.0 + 2 * (3.0 * 10.0 / 0.3 + 20.0))
    assert s.replans == 0 and s.wp_index == 0 and s.waypoints[-1] == (4.0, 4.0)
    assert s.distance_remaining == pytest.approx(8.0)
    s2 = following(cost=1.0, t=2.0)                              # cost below the polyline
    assert s2.deadline == pytest.approx(2.0 + 3.0 * 8.0 / 0.3 + 20.0)


def test_plan_last_waypoint_snapped_to_goal_or_goal_appended():
    s, _ = run(initial_state(), [MapReady(0), GoalReceived(0, "g", 2.02, 1.03), Tick(0.1, (0, 0, 0))])
    s1, _ = step(s, PlanReady(0.2, "g", np.array([[1.0, 1.0], [2.05, 1.05]]), 2.3), CFG)
    assert s1.waypoints == ((1.0, 1.0), (2.02, 1.03))            # a cell centre near the goal
    s2, _ = step(s, PlanReady(0.2, "g", np.array([[1.0, 1.0]]), 2.3), CFG)
    assert s2.waypoints == ((1.0, 1.0), (2.02, 1.03))            # ended short: goal appended


def test_plans_for_other_or_stale_goal_ids_are_ignored():
    s, _ = run(initial_state(), [MapReady(0), GoalReceived(5.0, "g2", 3, 0), Tick(5.1, (0, 0, 0))])
    for ev in (PlanReady(5.2, "g1", np.array([[3.0, 0.0]]), 3.0),      # another goal
               PlanReady(4.9, "g2", np.array([[3.0, 0.0]]), 3.0),      # stamped before the goal
               PlanFailed(5.2, "g1", "no_path", "walls"),
               PlanFailed(4.0, "g2", "no_path", "old answer")):
        s2, eff = step(s, ev, CFG)
        assert s2 is s and eff == ()
    s3, eff = step(s, PlanReady(5.2, "g2", np.array([[3.0, 0.0]]), 3.0), CFG)
    assert s3.state is Phase.FOLLOW_PATH and eff == ()


def test_plan_failed_is_unreachable_with_reason():
    s, _ = run(initial_state(), [MapReady(0), GoalReceived(1, "g", 3, 0), Tick(1.1, (0, 0, 0))])
    s1, eff = step(s, PlanFailed(1.2, "g", "no_path", "walled in"), CFG)
    assert eff == (ZERO, Finished("g", Outcome(OutcomeKind.UNREACHABLE, "no_path: walled in")))
    # the goal's own fault before any path: refused
    s, eff = step(s, PlanFailed(1.2, "g", "goal_blocked", "goal inside an obstacle"), CFG)
    assert eff == (ZERO, Finished("g", Outcome(OutcomeKind.REFUSED,
                                               "goal_blocked: goal inside an obstacle")))
    assert s.state is Phase.STOP and not is_active(s)
    s, eff = step(s, Tick(1.3, (0, 0, 0)), CFG)
    assert eff == (ZERO,)
    # a goal whose first plan found no way ends at once, but one under way does not: see below


def test_no_path_under_way_runs_the_recoveries_before_unreachable():
    """A walker in a doorway closes the only way mid-goal: back off, re-scan, forget what is near,
    wait for it to pass, planning again after each; unreachable only once they are spent."""
    s = following()
    s, eff = run(s, [Tick(1.5 + 0.1 * k, (0.05 * k, 0.0, 0.0), QUIET) for k in range(8)])   # a trail
    s, eff = step(s, PlanFailed(2.5, "g1", "no_path", "closed"), CFG)
    assert is_active(s) and s.state is Phase.RECOVERY and s.recovery == "backoff"
    assert commands(eff) == [ZERO]                          # it stops; the next scan's Tick moves
    s, eff = step(s, Tick(2.55, (0.35, 0.0, 0.0), QUIET), CFG)
    assert commands(eff)[0].v < 0
    s2, eff = step(s, PlanFailed(2.6, "g1", "no_path", "closed"), CFG)       # the planner again, mid-recovery
    assert s2 is s and eff == ()
    t, pose = 2.6, (0.35, 0.0, 0.0)
    while s.state is Phase.RECOVERY:                       # back along the trail, then ask
        t += 0.1
        pose = (pose[0] - 0.01, 0.0, 0.0)
        s, eff = step(s, Tick(t, pose, QUIET), CFG)
    assert only(eff, RequestPlan).reason == "recovery" and s.state is Phase.PLAN_PATH
    s, eff = step(s, PlanFailed(t, "g1", "no_path", "closed"), CFG)
    assert s.state is Phase.RECOVERY and s.recovery == "rotate"
    while s.state is Phase.RECOVERY:
        t += 0.1
        pose = (pose[0], 0.0, pose[2] + 0.2)
        s, eff = step(s, Tick(t, pose, QUIET), CFG)
    s, eff = step(s, PlanFailed(t, "g1", "no_path", "closed"), CFG)
    assert only(eff, RequestPlan).reason == "clear"
    # it cleared: the plan that comes now is followed, and the ladder is where it was
    s_ok, _ = step(s, PlanReady(t, "g1", np.array(L_PATH), 8.0, "clear"), CFG)
    assert s_ok.state is Phase.FOLLOW_PATH and is_active(s_ok)
    s, eff = step(s, PlanFailed(t, "g1", "no_path", "closed"), CFG)
    assert s.state is Phase.RECOVERY and s.recovery == "wait" and commands(eff) == [ZERO]
    t0 = t
    while s.state is Phase.RECOVERY:
        t += 0.1
        s, eff = step(s, Tick(t, pose, QUIET), CFG)
    assert t - t0 >= CFG.recovery_wait_s - 1e-9
    s, eff = step(s, PlanFailed(t, "g1", "no_path", "closed"), CFG)
    assert eff[1] == Finished("g1", Outcome(OutcomeKind.UNREACHABLE,
                                            "no_path: closed (after the recoveries: backoff, rotate, clear, wait)"))
    assert not is_active(s)
    # no recoveries configured: unreachable at once, as the paper's navigator did
    none = NavigatorConfig(recoveries=())
    s, eff = step(following(none), PlanFailed(3.0, "g1", "no_path", ""), none)
    assert eff[1] == Finished("g1", Outcome(OutcomeKind.UNREACHABLE, "no_path"))


def test_planner_silence_is_retried_then_a_fault():
    cfg = NavigatorConfig(plan_timeout_s=1.0, plan_retries=1)
    s, eff = run(initial_state(), [MapReady(0), GoalReceived(0, "g", 3, 0), Tick(0.0, (0, 0, 0))], cfg)
    assert len([e for e in eff if isinstance(e, RequestPlan)]) == 1
    s, eff = run(s, [Tick(0.5, (0, 0, 0)), Tick(1.0, (0, 0, 0))], cfg)
    assert eff == [ZERO, ZERO]
    s, eff = run(s, [Tick(1.1, (0, 0, 0))], cfg)
    assert only(eff, RequestPlan).reason == "goal" and s.plan_attempts == 2
    s, eff = run(s, [Tick(2.2, (0, 0, 0))], cfg)
    fin = only(eff, Finished)
    assert fin.outcome.kind is OutcomeKind.FAULT and "planner" in fin.outcome.reason
    assert s.state is Phase.STOP


def test_a_driver_clock_faster_than_the_wall_does_not_time_a_plan_out():
    # a lockstep simulator with a real-time daemon: 8 s of scans go by in 0.3 s of wall time while
    # the planner works; the plan is not late until the wall clock says so too
    cfg = NavigatorConfig(plan_timeout_s=5.0, plan_retries=0)
    s, eff = run(initial_state(), [MapReady(0), GoalReceived(0, "g", 3, 0), Tick(0.0, (0, 0, 0))], cfg)
    assert len([e for e in eff if isinstance(e, RequestPlan)]) == 1
    s, eff = run(s, [Tick(8.0, (0, 0, 0), plan_wait_wall=0.3)], cfg)
    assert eff == [ZERO] and s.state is Phase.PLAN_PATH
    s, eff = run(s, [Tick(9.0, (0, 0, 0), plan_wait_wall=5.5)], cfg)
    assert only(eff, Finished).outcome.kind is OutcomeKind.FAULT


# -- following and reaching -------------------------------------------------------------------


def test_reached_without_theta():
    s = following()
    s, eff = run(s, [Tick(2.0, (1.0, 0.0, 0.0), QUIET)])
    c = only(eff, Command)
    assert c.v > 0 and s.state is Phase.FOLLOW_PATH
    s, eff = run(s, [Tick(3.0, (4.0, 3.9, math.pi / 2), QUIET)])
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.REACHED))]
    assert s.state is Phase.STOP and s.distance_remaining == 0.0
    assert summary(s, CFG).outcome == "reached"


def test_reached_with_theta_turns_in_place_then_finishes():
    s = following(theta=math.pi)          # arrive heading north, must face west (CCW turn)
    s, eff = run(s, [Tick(3.0, (4.0, 3.95, math.pi / 2), QUIET)])
    c = only(eff, Command)
    assert c.v == 0.0 and 0 < c.w <= CFG.max_turn_rate and s.aligning
    assert s.state is Phase.FOLLOW_PATH
    # keeps aligning even if odometry drifts the position out of tolerance
    s, eff = run(s, [Tick(3.1, (4.0, 3.7, 2.5), QUIET)])
    assert only(eff, Command).v == 0.0 and s.aligning
    s, eff = run(s, [Tick(3.2, (4.0, 3.7, math.pi - 0.05), QUIET)])
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.REACHED))]
    # clockwise when that is shorter
    s = following(theta=0.0)
    s, eff = run(s, [Tick(3.0, (4.0, 3.95, math.pi / 2), QUIET)])
    assert only(eff, Command).w < 0


def test_goal_tolerance_of_the_goal_is_used():
    s = following(tol=0.5)
    s, eff = run(s, [Tick(3.0, (4.0, 3.6, math.pi / 2), QUIET)])
    assert only(eff, Finished).outcome.kind is OutcomeKind.REACHED


def test_a_tolerance_finer_than_the_base_can_hold_is_raised_to_the_floor():
    s, _ = step(initial_state(), GoalReceived(0.1, "g", 4, 4, None, 1e-9), CFG)
    assert s.goal.tolerance == CFG.min_goal_tolerance == 0.02
    s, _ = step(initial_state(), GoalReceived(0.1, "g", 4, 4, None, 0.05), CFG)
    assert s.goal.tolerance == 0.05
    with pytest.raises(NavigatorError, match="min_goal_tolerance must not exceed goal_tolerance"):
        NavigatorConfig(goal_tolerance=0.1, min_goal_tolerance=0.2)


def test_one_command_per_tick_in_every_state():
    seen = set()
    s = initial_state()
    evs = [Tick(0.0, (0, 0, 0)), GoalReceived(0.1, "g", 4, 4), Tick(0.2, (0, 0, 0)), MapReady(0.3),
           Tick(0.4, (0, 0, 0)), Tick(0.5, (0, 0, 0)), PlanReady(0.5, "g", np.array(L_PATH), 8.0),
           Tick(0.6, (0, 0, 0), QUIET), Tick(0.7, (0.05, 0, 0), Avoid(0.1, 0.8, True)),
           Tick(0.8, (0.05, 0, 0), Avoid(0.1, 0.8, True)), EstopReceived(0.85, True),
           Tick(0.9, (0.05, 0, 0)), EstopReceived(0.95, False), Tick(1.0, (0.05, 0, 0)),
           Fault(1.05, "stale laser"), Tick(1.1, (0.05, 0, 0)), FaultCleared(1.15),
           Tick(1.2, (0.05, 0, 0)), PlanReady(1.2, "g", np.array(L_PATH), 8.0),
           Tick(1.25, (0.05, 0, 0), QUIET), Tick(12.0, (0.05, 0, 0), QUIET),      # no progress: "clear"
           PlanReady(12.1, "g", np.array(L_PATH), 8.0), Tick(12.2, (0.05, 0, 0), QUIET),
           Tick(23.0, (0.05, 0, 0), QUIET), Tick(23.1, (0.05, 0, 0.1), QUIET),      # "rotate"
           Tick(23.3, (4.0, 3.95, 0.0)), Tick(23.4, (4.0, 3.95, 0.0)),
           PlanReady(23.4, "g", np.array(L_PATH), 8.0),
           Tick(23.5, (4.0, 3.95, 0.0)), Tick(23.6, (4.0, 3.95, 0.0))]
    for ev in evs:
        seen.add(s.state)
        s, eff = step(s, ev, CFG)
        n = len(commands(eff))
        assert n == 1 if isinstance(ev, Tick) else n <= 1, (ev, eff)
    seen.add(s.state)
    assert seen == set(Phase)


# -- avoidance --------------------------------------------------------------------------------


def test_avoidance_enter_settle_replan_cycle_and_counts():
    cfg = NavigatorConfig(settle_scans=3, settle_turn_rate=0.15, avoid_enter_dw=0.3, avoid_enter_scans=1,
                          rejoin_distance=0.0, min_replan_interval_s=0.0)
    s = following(cfg)
    pose = (1.0, 0.0, 0.0)
    # active but agreeing with the follower: keep following
    s, eff = run(s, [Tick(2.0, pose, Avoid(0.3, 0.05, True))], cfg)
    assert s.state is Phase.FOLLOW_PATH and s.avoidance_episodes == 0
    # disagreeing: the avoider takes over, its v capped to cruise and w to max_turn_rate
    s, eff = run(s, [Tick(2.1, pose, Avoid(0.5, 1.7, True))], cfg)
    assert s.state is Phase.AVOID_OBSTACLES and s.avoidance_episodes == 1
    assert eff == [Command(0.3, 1.0)]
    s, eff = run(s, [Tick(2.2, pose, Avoid(0.1, -0.6, True))], cfg)
    assert eff == [Command(0.1, -0.6)] and s.settle_count == 0
    # two calm scans, then a turn resets the count
    s, eff = run(s, [Tick(2.3, pose, Avoid(0.2, 0.1, True)), Tick(2.4, pose, Avoid(0.2, -0.1, True))], cfg)
    assert s.settle_count == 2 and s.state is Phase.AVOID_OBSTACLES
    s, eff = run(s, [Tick(2.5, pose, Avoid(0.2, 0.5, True))], cfg)
    assert s.settle_count == 0
    s, eff = run(s, [Tick(2.6, pose, Avoid(0.2, 0.0, True)), Tick(2.7, pose, Avoid(0.2, 0.0, True))], cfg)
    assert s.state is Phase.AVOID_OBSTACLES and all(c.v == 0.2 for c in commands(eff))
    # third calm scan: back through PrepareMap to PlanPath with a request from here
    s, eff = run(s, [Tick(2.8, (1.1, 0.2, 0.3), Avoid(0.2, 0.0, True))], cfg)
    assert eff == [ZERO, RequestPlan("g1", (1.1, 0.2, 0.3), (4.0, 4.0), "avoided")]
    assert s.state is Phase.PLAN_PATH
    s, eff = run(s, [Tick(2.9, (1.1, 0.2, 0.3), QUIET)], cfg)
    assert eff == [ZERO]                                         # waiting for the plan: stand still
    s, _ = run(s, [PlanReady(2.95, "g1", np.array(L_PATH), 8.5, "requested")], cfg)
    assert s.state is Phase.FOLLOW_PATH and s.replans == 1 and s.avoidance_episodes == 1
    # a second episode, ended by the avoider going quiet
    s, eff = run(s, [Tick(3.0, pose, Avoid(0.0, 0.0, True))], cfg)   # much slower than the follower
    assert s.state is Phase.AVOID_OBSTACLES and s.avoidance_episodes == 2 and eff == [Command(0.0, 0.0)]
    s, eff = run(s, [Tick(3.1, pose, QUIET)], cfg)
    assert only(eff, RequestPlan).reason == "avoided" and s.state is Phase.PLAN_PATH


def test_cautious_avoider_slows_follower_along_the_same_arc():
    s = following()
    s_free, eff_free = step(s, Tick(2.0, (1.0, 0.1, 0.2), QUIET), CFG)
    s_slow, eff_slow = step(s, Tick(2.0, (1.0, 0.1, 0.2), Avoid(0.25, eff_free[0].w, True)), CFG)
    free, slow = eff_free[0], eff_slow[0]
    assert s_slow.state is Phase.FOLLOW_PATH and slow.v == pytest.approx(0.25)
    assert slow.w / slow.v == pytest.approx(free.w / free.v)


def test_goal_reached_during_avoidance():
    s = following(PAPER, wps=[(1.0, 0.0)])
    s, _ = run(s, [Tick(2.0, (0.7, 0.05, 0.0), Avoid(0.2, 0.9, True))], PAPER)
    assert s.state is Phase.AVOID_OBSTACLES
    s, eff = run(s, [Tick(2.1, (0.95, 0.02, 0.3), Avoid(0.2, 0.9, True))], PAPER)
    assert only(eff, Finished).outcome.kind is OutcomeKind.REACHED


def test_unprompted_plan_replaces_path_and_counts_replan():
    s = following()
    s, _ = run(s, [Tick(2.0, (2.1, 0.0, 0.0), QUIET)])
    assert s.wp_index == 1
    detour = np.array([[2.5, 1.0], [3.0, 3.0], [4.0, 4.0]])
    s, eff = run(s, [PlanReady(2.05, "g1", detour, 4.5, "blocked")])
    assert eff == [] and s.state is Phase.FOLLOW_PATH and s.replans == 1
    assert s.waypoints == ((2.5, 1.0), (3.0, 3.0), (4.0, 4.0)) and s.wp_index == 0
    s, _ = run(s, [Tick(2.1, (2.1, 0.0, 0.0), QUIET)])
    assert target(s) == (2.5, 1.0)
    # also accepted while avoiding (the avoider stays in charge until it settles)
    s, _ = run(s, [Tick(2.2, (2.1, 0.0, 0.0), Avoid(0.1, -0.9, True)),
                   Tick(2.22, (2.1, 0.0, 0.0), Avoid(0.1, -0.9, True)),
                   PlanReady(2.25, "g1", detour, 4.5, "blocked")])
    assert s.state is Phase.AVOID_OBSTACLES and s.replans == 2


def test_too_many_replans_is_unreachable():
    cfg = NavigatorConfig(max_replans=2)
    s = following(cfg)
    for i in range(2):
        s, eff = run(s, [PlanReady(2.0 + i, "g1", np.array(L_PATH), 8.0, "blocked")], cfg)
        assert eff == [] and s.replans == i + 1
    s, eff = run(s, [PlanReady(5.0, "g1", np.array(L_PATH), 8.0, "blocked")], cfg)
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.UNREACHABLE,
                                                "too many replans without progress (3 > 2)"))]
    assert s.state is Phase.STOP


def test_replans_while_getting_nearer_the_goal_are_no_loop():
    """An exploration replans at every wall it finds: as long as the path left keeps shrinking,
    the count starts again at each progress_distance gained; the total is still reported."""
    cfg = NavigatorConfig(max_replans=2)
    line = [(2.0, 0.0), (8.0, 0.0)]
    s = following(cfg, wps=line)
    x, t = 0.0, 2.0
    for i in range(6):
        s, eff = run(s, [PlanReady(t, "g1", np.array([(x + 0.5, 0.0), (8.0, 0.0)]), 8.0 - x, "blocked")], cfg)
        assert eff == [], i
        for _ in range(3):            # then drives 0.6 m along it
            x, t = x + 0.2, t + 0.5
            s, _ = run(s, [Tick(t, (x, 0.0, 0.0), QUIET)], cfg)
    assert s.replans == 6 and s.replans_stalled <= 1 and s.state is Phase.FOLLOW_PATH
    # standing still, the same replans end it
    for k in range(3):
        s, eff = run(s, [PlanReady(t + k * 0.1, "g1", np.array([(x + 0.5, 0.0), (8.0, 0.0)]), 8.0 - x, "blocked")], cfg)
    assert s.state is Phase.STOP and "without progress" in s.outcome.reason


# -- timeout ----------------------------------------------------------------------------------


def test_timeout_when_deadline_passes():
    s = following(cost=3.0, t=10.0)
    deadline = 10.0 + 3.0 * 8.0 / 0.3 + 20.0                     # polyline 8 m beats cost 3 m
    assert s.deadline == pytest.approx(deadline)
    s, eff = run(s, [Tick(deadline - 0.01, (1.0, 0.0, 0.0), QUIET)])
    assert s.state is Phase.FOLLOW_PATH and not [e for e in eff if isinstance(e, Finished)]
    s, eff = run(s, [Tick(deadline + 0.01, (1.0, 0.0, 0.0), QUIET)])
    assert eff[0] == ZERO and only(eff, Finished).outcome.kind is OutcomeKind.TIMEOUT
    assert s.state is Phase.STOP
    # expiry is checked on any event, not only on ticks
    s = following(cost=3.0, t=10.0)
    s, eff = run(s, [PlanReady(deadline + 1, "g1", np.array(L_PATH), 8.0)])
    assert eff == [ZERO, Finished("g1", s.outcome)] and s.outcome.kind is OutcomeKind.TIMEOUT


def test_deadline_extension_on_replan_is_monotone_and_capped():
    s = following(cost=8.0, t=0.0)
    budget = 3.0 * 8.0 / 0.3 + 20.0                               # 100 s
    assert (s.deadline, s.deadline_cap) == pytest.approx((budget, 2 * budget))
    # a short replan early never pulls the deadline in
    s, _ = run(s, [PlanReady(10.0, "g1", np.array([[4.0, 4.0]]), 0.5, "cheaper")])
    assert s.deadline == pytest.approx(budget)
    # a detour late pushes it out: 80 + 100 = 180; later ones of the same length up to the cap
    s, _ = run(s, [PlanReady(80.0, "g1", np.array(L_PATH), 8.0, "blocked")])
    assert s.deadline == pytest.approx(180.0)
    s, _ = run(s, [PlanReady(150.0, "g1", np.array(L_PATH), 8.0, "blocked")])
    assert s.deadline == pytest.approx(2 * budget)                # capped
    s, eff = run(s, [Tick(2 * budget + 0.1, (0, 0, 0), QUIET)])
    assert only(eff, Finished).outcome.kind is OutcomeKind.TIMEOUT


def test_a_way_longer_than_the_first_plan_moves_the_cap():
    """The first plan went through what looked open (8 m); the way found is 20 m: the cap moves as
    if the first plan had been 20 m long (2 x 220 s from t0), and no further for ways no longer."""
    s = following(cost=8.0, t=0.0)
    s, _ = run(s, [PlanReady(50.0, "g1", np.array(L_PATH), 20.0, "blocked")])
    long_budget = 3.0 * 20.0 / 0.3 + 20.0                          # 220 s
    assert s.deadline_cap == pytest.approx(2 * long_budget)
    assert s.deadline == pytest.approx(50.0 + long_budget)
    s, _ = run(s, [PlanReady(200.0, "g1", np.array(L_PATH), 20.0, "blocked")])
    assert s.deadline == pytest.approx(200.0 + long_budget)
    s, _ = run(s, [PlanReady(250.0, "g1", np.array(L_PATH), 20.0, "blocked")])
    assert s.deadline == pytest.approx(2 * long_budget)            # capped again


def test_time_waiting_for_the_map_does_not_count():
    s, _ = run(initial_state(), [GoalReceived(0.0, "g", 4, 4), Tick(50.0, (0, 0, 0)), MapReady(60.0),
                                 Tick(61.0, (0, 0, 0)), PlanReady(61.5, "g", np.array(L_PATH), 8.0)])
    assert s.started == 0.0 and s.deadline == pytest.approx(61.5 + 100.0)
    assert summary(s).elapsed == pytest.approx(61.5)


# -- cancel, estop, fault, preemption ---------------------------------------------------------


@pytest.mark.parametrize("gid", [None, "", "g1"])
def test_cancel(gid):
    s = following()
    s, eff = run(s, [CancelReceived(2.0, gid)])
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.CANCELLED, "cancelled"))]
    assert s.state is Phase.STOP
    s2, eff = step(s, CancelReceived(2.1, None), CFG)                     # nothing left to cancel
    assert s2 is s and eff == ()


def test_cancel_of_another_goal_is_ignored():
    s = following()
    s2, eff = step(s, CancelReceived(2.0, "other"), CFG)
    assert s2 is s and eff == ()


def test_cancel_queued_goal_before_map():
    s, eff = run(initial_state(), [GoalReceived(0.0, "g", 1, 1), CancelReceived(0.1, "g")])
    assert eff == [ZERO, Finished("g", Outcome(OutcomeKind.CANCELLED, "cancelled"))]
    assert s.state is Phase.STOP and not s.map_ready


def test_estop_engage_hold_and_release_replans_without_counting():
    s = following(cost=8.0, t=0.0)
    assert s.deadline == pytest.approx(100.0)
    s, eff = run(s, [EstopReceived(10.0, True)])
    assert eff == [ZERO] and s.estopped and s.state is Phase.FOLLOW_PATH
    s, eff = run(s, [Tick(10.1, (1.0, 0.0, 0.0), QUIET), Tick(10.2, (1.0, 0.0, 0.0), Avoid(0.1, 1, True))])
    assert eff == [ZERO, ZERO] and s.avoidance_episodes == 0
    s2, eff = step(s, PlanReady(10.3, "g1", np.array(L_PATH), 8.0, "blocked"), CFG)
    assert s2 is s and eff == ()                                  # void while held
    # held past the deadline: no timeout, the pause is added on release
    s, eff = run(s, [Tick(150.0, (1.0, 0.0, 0.0), QUIET), EstopReceived(150.0, False)])
    assert eff == [ZERO] and s.state is Phase.PREPARE_MAP and not s.estopped
    assert s.deadline == pytest.approx(240.0) and s.deadline_cap == pytest.approx(340.0)
    s, eff = run(s, [Tick(150.1, (1.0, 0.0, 0.0), QUIET)])
    assert eff == [ZERO, RequestPlan("g1", (1.0, 0.0, 0.0), (4.0, 4.0), "resume")]
    s, _ = run(s, [PlanReady(150.2, "g1", np.array(L_PATH[1:]), 7.0)])
    assert s.state is Phase.FOLLOW_PATH and s.replans == 0


def test_estop_while_idle_and_goal_during_estop():
    s, eff = run(initial_state(), [MapReady(0), EstopReceived(1.0, True), EstopReceived(1.1, True)])
    assert eff == [ZERO, ZERO] and s.state is Phase.STOP
    s, eff = run(s, [GoalReceived(2.0, "g", 3, 3), Tick(2.1, (0, 0, 0))])
    assert eff == [ZERO] and s.state is Phase.PREPARE_MAP          # no plan asked while held
    s, eff = run(s, [EstopReceived(3.0, False), Tick(3.1, (0, 0, 0))])
    assert only(eff, RequestPlan).reason == "goal"


def test_fault_after_grace_ends_goal():
    cfg = NavigatorConfig(fault_grace_s=5.0)
    s = following(cfg)
    s, eff = run(s, [Fault(10.0, "stale laser")], cfg)
    assert eff == [ZERO] and s.fault == "stale laser" and s.state is Phase.FOLLOW_PATH
    s, eff = run(s, [Tick(12.0, (1, 0, 0), QUIET), Fault(14.0, "stale laser, lost base")], cfg)
    assert eff == [ZERO, ZERO] and s.fault_since == 10.0
    assert summary(s, cfg).reason == "stale laser, lost base"
    # no scans any more: a repeated Fault is what lets the grace expire
    s, eff = run(s, [Fault(15.5, "stale laser, lost base")], cfg)
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.FAULT, "stale laser, lost base"))]
    assert s.state is Phase.STOP and s.fault is not None
    s, eff = run(s, [Tick(16.0, (1, 0, 0), QUIET), FaultCleared(17.0), Tick(17.1, (1, 0, 0))], cfg)
    assert eff == [ZERO, ZERO] and s.fault is None and s.state is Phase.STOP


def test_fault_recovered_within_grace_replans_and_continues():
    cfg = NavigatorConfig(fault_grace_s=5.0)
    s = following(cfg)
    s, eff = run(s, [Fault(10.0, "lost base"), Tick(11.0, (1, 0, 0), QUIET), FaultCleared(14.0)], cfg)
    assert eff == [ZERO, ZERO] and s.state is Phase.PREPARE_MAP and s.fault is None
    s, eff = run(s, [Tick(14.1, (1, 0, 0), QUIET)], cfg)
    assert only(eff, RequestPlan).reason == "resume"
    s, eff = run(s, [PlanReady(14.2, "g1", np.array(L_PATH), 8.0), Tick(14.3, (1, 0, 0), QUIET)], cfg)
    assert s.state is Phase.FOLLOW_PATH and only(eff, Command).v > 0
    s2, eff = step(s, FaultCleared(15.0), cfg)                    # nothing to clear
    assert s2 is s and eff == ()


def test_fault_grace_counts_from_goal_when_fault_came_first():
    cfg = NavigatorConfig(fault_grace_s=5.0)
    s, _ = run(initial_state(), [MapReady(0), Fault(0.0, "stale laser"), GoalReceived(100.0, "g", 1, 1)], cfg)
    s, eff = run(s, [Tick(104.0, (0, 0, 0))], cfg)
    assert eff == [ZERO] and is_active(s)
    s, eff = run(s, [Tick(105.5, (0, 0, 0))], cfg)
    assert only(eff, Finished).outcome == Outcome(OutcomeKind.FAULT, "stale laser")


def test_estop_and_fault_both_must_clear():
    s = following()
    s, _ = run(s, [EstopReceived(2.0, True), Fault(2.1, "lost base"), EstopReceived(2.2, False)])
    assert s.state is Phase.FOLLOW_PATH and s.fault == "lost base"
    s, eff = run(s, [Tick(2.3, (1, 0, 0), QUIET)])
    assert eff == [ZERO]
    s, eff = run(s, [FaultCleared(2.4), Tick(2.5, (1, 0, 0), QUIET)])
    assert only(eff, RequestPlan).reason == "resume"


def test_new_goal_preempts_and_old_plans_are_ignored():
    s = following()
    s, eff = run(s, [GoalReceived(3.0, "g2", -1.0, 2.0)])
    assert eff == [ZERO, Finished("g1", Outcome(OutcomeKind.PREEMPTED, "preempted by goal g2"))]
    assert s.state is Phase.PREPARE_MAP and s.goal.goal_id == "g2" and s.waypoints == ()
    assert s.replans == 0 and s.avoidance_episodes == 0 and s.deadline is None
    s, eff = run(s, [Tick(3.1, (1, 0, 0), QUIET)])
    assert only(eff, RequestPlan).goal == (-1.0, 2.0)
    s2, eff = step(s, PlanReady(3.2, "g1", np.array(L_PATH), 8.0), CFG)
    assert s2 is s and eff == ()
    # the same goal sent again changes nothing
    s3, eff = step(s, GoalReceived(3.3, "g2", -1.0, 2.0), CFG)
    assert s3 is s and eff == ()
    # the same id with another target re-aims the goal: planned afresh, and no "preempted" under the
    # very id that goes on (a `navctl goal --id g2 --wait` would take it for its own goal's end)
    s4, eff = step(s, GoalReceived(3.3, "g2", -1.0, 2.5), CFG)
    assert not [e for e in eff if isinstance(e, Finished)] and s4.goal.y == 2.5 and s4.state is Phase.PREPARE_MAP
    s4, eff = run(s4, [Tick(3.4, (1, 0, 0), QUIET)])
    assert only(eff, RequestPlan).goal == (-1.0, 2.5)


def test_a_plan_for_a_re_aimed_goals_old_target_is_dropped():
    # the re-aim comes within the scan its first plan comes back in (the same stamp): the plan for
    # the old target must not be driven (it was, to the old target, 6 m the wrong way)
    s = following()
    s, _ = run(s, [GoalReceived(3.0, "g2", 8.0, 5.0), Tick(3.1, (1, 0, 0), QUIET)])
    s, _ = run(s, [GoalReceived(3.2, "g2", 2.0, 9.0)])
    old = [(4.0, 2.0), (8.0, 5.0)]
    s2, eff = step(s, PlanReady(3.2, "g2", np.array(old), 8.0, goal=(8.0, 5.0)), CFG)
    assert s2 is s and eff == () and s.state is Phase.PREPARE_MAP
    s2, eff = step(s, PlanFailed(3.2, "g2", "no_path", "walled in", goal=(8.0, 5.0)), CFG)
    assert s2 is s and eff == ()
    s, eff = run(s, [Tick(3.3, (1, 0, 0), QUIET)])
    assert only(eff, RequestPlan).goal == (2.0, 9.0)
    s, _ = run(s, [PlanReady(3.4, "g2", np.array([(1.5, 5.0), (2.0, 9.0)]), 8.0, goal=(2.0, 9.0))])
    assert s.state is Phase.FOLLOW_PATH and s.waypoints[-1] == (2.0, 9.0)


def test_new_goal_after_outcome_resets():
    s = following()
    s, _ = run(s, [CancelReceived(2.0, None), GoalReceived(3.0, "g3", 1, 1)])
    assert s.state is Phase.PREPARE_MAP and s.outcome is None and s.started == 3.0


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize("pose", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0), "abc", None, (0, 0, True)])
def test_bad_pose_tick_raises_with_a_zero_command(pose):
    s = following()
    with pytest.raises(InvalidEvent) as exc:
        step(s, Tick(2.0, pose, QUIET), CFG)
    assert isinstance(exc.value, ValueError) and exc.value.effects == (ZERO,)
    assert "pose" in str(exc.value)


@pytest.mark.parametrize("avoid", [Avoid(math.nan, 0, True), Avoid(0.1, math.inf, True),
                                   Avoid(-0.1, 0, True), Avoid(0.1, 0, "yes"), object()])
def test_bad_avoid_raises(avoid):
    with pytest.raises(InvalidEvent, match="avoid"):
        step(following(), Tick(2.0, (0, 0, 0), avoid), CFG)


@pytest.mark.parametrize("ev, match", [
    (GoalReceived(1.0, "g", 1, 1, None, -0.1), "tolerance"),
    (GoalReceived(1.0, "g", 1, 1, None, 0.0), "tolerance"),
    (GoalReceived(1.0, "g", math.nan, 1), "x"),
    (GoalReceived(1.0, "g", 1, 1, math.inf), "theta"),
    (GoalReceived(1.0, "", 1, 1), "goal_id"),
    (GoalReceived(math.nan, "g", 1, 1), "stamp"),
    (PlanReady(1.0, "g1", np.zeros((3, 3)), 1.0), "shape"),
    (PlanReady(1.0, "g1", np.zeros((0, 2)), 1.0), "shape"),
    (PlanReady(1.0, "g1", np.array([[0.0, math.nan]]), 1.0), "finite"),
    (PlanReady(1.0, "g1", np.zeros((1, 2)), math.nan), "cost"),
    (PlanReady(1.0, "g1", np.zeros((1, 2)), -1.0), "cost"),
    (PlanFailed(1.0, "g1", "", "x"), "kind"),
    (EstopReceived(1.0, "on"), "engaged"),
    (Fault(1.0, ""), "reason"),
    (CancelReceived(1.0, 7), "goal_id"),
    ("a string", "unknown event"),
    (MapReady(None), "stamp"),
])
def test_bad_events_raise_value_error_and_change_nothing(ev, match):
    s = following()
    before = replace(s)
    with pytest.raises(InvalidEvent, match=match) as exc:
        step(s, ev, CFG)
    assert isinstance(exc.value, ValueError) and exc.value.effects == ()
    assert s == before


def test_bad_config_and_arguments():
    with pytest.raises(NavigatorError, match="cruise_speed"):
        NavigatorConfig(cruise_speed=0.0)
    with pytest.raises(NavigatorError, match="rotate_in_place_angle"):
        NavigatorConfig(rotate_in_place_angle=4.0)
    with pytest.raises(NavigatorError, match="settle_scans"):
        NavigatorConfig(settle_scans=0)
    with pytest.raises(NavigatorError, match="min_speed"):
        NavigatorConfig(min_speed=1.0)
    with pytest.raises(ValueError, match="cfg"):
        step(initial_state(), MapReady(0.0), {"cruise_speed": 0.3})


def test_stale_tick_commands_zero_and_changes_nothing():
    s = following()
    s, _ = run(s, [Tick(5.0, (1.0, 0.0, 0.0), QUIET)])
    s2, eff = step(s, Tick(4.0, (1.5, 0.0, 0.0), QUIET), CFG)       # a second older than the newest
    assert s2 is s and eff == (ZERO,)
    s3, eff = step(s, Tick(4.8, (1.1, 0.0, 0.0), QUIET), CFG)       # slightly out of order: used
    assert s3.last_pose == (1.1, 0.0, 0.0) and s3.last_stamp == 5.0 and eff[0].v > 0


def test_real_avoider_result_is_accepted():
    fuzzy = pytest.importorskip("navd.fuzzy")
    res = fuzzy.AvoidResult(v=0.1, w=0.9, active=True, nearest=0.3, rules=())
    s, eff = step(following(PAPER), Tick(2.0, (1.0, 0.0, 0.0), res), PAPER)
    assert s.state is Phase.AVOID_OBSTACLES and eff == (Command(0.1, 0.9),)


# -- the follower -----------------------------------------------------------------------------


def test_follow_straight_turning_and_rotate_in_place():
    wps = np.array([[5.0, 0.0]])
    v, w, i = follow((0.0, 0.0, 0.0), wps, 0, CFG)
    assert (v, w, i) == (pytest.approx(CFG.cruise_speed), pytest.approx(0.0), 0)
    v, w, _ = follow((0.0, 0.0, math.pi), wps, 0, CFG)              # target behind: turn on the spot
    assert v == 0.0 and abs(w) == CFG.max_turn_rate
    v, w, _ = follow((0.0, 0.0, -1.2), wps, 0, CFG)                 # 69 deg to the left: CCW
    assert v == 0.0 and w == CFG.max_turn_rate
    # below the rotate-in-place angle: an arc k = 2 sin(alpha)/d, slower the sharper
    cfg = NavigatorConfig(lookahead=0.3)
    v1, w1, _ = follow((0.0, 0.0, -0.2), wps, 0, cfg)
    v2, w2, _ = follow((0.0, 0.0, -0.9), wps, 0, cfg)
    assert w1 / v1 == pytest.approx(2 * math.sin(0.2) / cfg.lookahead)
    assert w2 / v2 == pytest.approx(2 * math.sin(0.9) / cfg.lookahead)
    assert v2 < v1 == pytest.approx(cfg.cruise_speed) and w2 == pytest.approx(cfg.max_turn_rate)


def test_follow_advances_on_tolerance_and_on_passing_never_back():
    wps = np.array(L_PATH)
    assert follow((1.9, 0.1, 0.0), wps, 0, CFG)[2] == 1             # within tolerance
    assert follow((1.0, 0.0, 0.0), wps, 0, CFG)[2] == 0
    assert follow((1.0, 0.0, 0.0), wps, 2, CFG)[2] == 2             # never back
    # cut the corner: 0.3 m from (4, 0), nearer the next leg and beyond the waypoint along it
    assert follow((3.8, 0.25, 1.0), wps, 1, CFG)[2] == 2
    # far off to the side of the corner: no short cut
    assert follow((3.0, 1.5, 0.0), wps, 1, CFG)[2] == 1
    # several at once when the robot is on them, but not a far one by a short cut
    assert follow((2.05, 0.0, 0.0), np.array([[2.0, 0.0], [2.1, 0.0], [3.0, 0.0]]), 0, CFG)[2] == 2
    assert follow((4.0, 2.1, 1.57), wps, 0, CFG)[2] == 0
    assert follow((4.0, 4.0, 0.0), wps, 3, CFG)[:2] == (0.0, 0.0)   # exactly on the goal


def test_follow_slows_near_the_goal():
    wps = np.array([[5.0, 0.0]])
    speeds = [follow((x, 0.0, 0.0), wps, 0, CFG)[0] for x in (3.0, 4.5, 4.8, 4.97)]
    assert speeds[0] == pytest.approx(CFG.cruise_speed)
    assert speeds[0] > speeds[1] > speeds[2] >= speeds[3] >= CFG.min_speed


def test_follow_bad_arguments():
    with pytest.raises(ValueError, match="waypoints"):
        follow((0, 0, 0), np.zeros((2, 3)), 0, CFG)
    with pytest.raises(ValueError, match="wp_index"):
        follow((0, 0, 0), np.zeros((2, 2)), 2, CFG)
    with pytest.raises(ValueError, match="pose"):
        follow((0, math.nan, 0), np.zeros((2, 2)), 0, CFG)


coord = st.floats(-20, 20, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(pose=st.tuples(coord, coord, st.floats(-10, 10)),
       wps=st.lists(st.tuples(coord, coord), min_size=1, max_size=8),
       idx=st.integers(0, 7))
def test_follow_respects_limits(pose, wps, idx):
    idx = min(idx, len(wps) - 1)
    v, w, i = follow(pose, np.array(wps), idx, CFG)
    assert 0.0 <= v <= CFG.cruise_speed + 1e-12 and abs(w) <= CFG.max_turn_rate + 1e-12
    assert idx <= i <= len(wps) - 1


# -- closed loop ------------------------------------------------------------------------------


def unicycle(pose, c, dt):
    x, y, th = pose
    if abs(c.w) < 1e-9:
        x, y = x + c.v * dt * math.cos(th), y + c.v * dt * math.sin(th)
    else:
        r = c.v / c.w
        x += r * (math.sin(th + c.w * dt) - math.sin(th))
        y -= r * (math.cos(th + c.w * dt) - math.cos(th))
    return (x, y, math.remainder(th + c.w * dt, 2 * math.pi))


@pytest.mark.parametrize("start, theta", [((0.0, 0.0, 0.0), None), ((0.0, 0.0, math.pi), -math.pi / 2),
                                          ((0.2, -0.3, 0.7), 0.0)])
def test_closed_loop_l_shaped_path(start, theta):
    dt = 0.1
    wps = np.array(L_PATH)
    s, _ = run(initial_state(), [MapReady(0.0), GoalReceived(0.0, "g", 4.0, 4.0, theta)])
    pose, t, trail, indices, cmds = start, 0.0, [start], [], []
    fin = None
    for _ in range(600):
        t += dt
        s, eff = step(s, Tick(t, pose, QUIET), CFG)
        assert len(commands(eff)) == 1
        for e in eff:
            if isinstance(e, RequestPlan):
                s, more = step(s, PlanReady(t, "g", wps, path_length(wps, e.start)), CFG)
                assert more == ()
            if isinstance(e, Finished):
                fin = e
        if fin:
            break
        c = commands(eff)[0]
        cmds.append(c)
        if s.state is Phase.FOLLOW_PATH:
            indices.append(s.wp_index)
        pose = unicycle(pose, c, dt)
        trail.append(pose)
    assert fin is not None and fin.outcome.kind is OutcomeKind.REACHED
    # driving at cruise plus turning on the spot at the start and (for theta) at the end
    turning = abs(math.remainder(start[2] - math.atan2(-start[1], 2.0 - start[0]), 2 * math.pi))
    turning += 0.0 if theta is None else abs(math.remainder(theta - math.pi / 2, 2 * math.pi))
    ideal = (path_length(wps, start) / CFG.cruise_speed + turning / CFG.max_turn_rate) / dt
    assert len(cmds) < 1.15 * ideal + 30
    assert all(0.0 <= c.v <= CFG.cruise_speed and abs(c.w) <= CFG.max_turn_rate for c in cmds)
    # waypoints visited in order, one at a time, each passed close by
    assert indices == sorted(indices) and set(indices) == set(range(len(wps)))
    assert all(b - a <= 1 for a, b in zip(indices, indices[1:]))
    xy = np.array(trail)[:, :2]
    for wx, wy in wps:
        assert np.min(np.hypot(xy[:, 0] - wx, xy[:, 1] - wy)) < CFG.waypoint_tolerance
    assert math.hypot(pose[0] - 4.0, pose[1] - 4.0) <= CFG.goal_tolerance
    if theta is not None:
        assert abs(math.remainder(pose[2] - theta, 2 * math.pi)) <= CFG.heading_tolerance
    # stays near the legs (a corner cut of the look-ahead's order at most)
    legs = [(start[:2], L_PATH[0])] + list(zip(L_PATH, L_PATH[1:]))
    def off(p):
        best = math.inf
        for (ax, ay), (bx, by) in legs:
            dx, dy = bx - ax, by - ay
            u = max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)))
            best = min(best, math.hypot(p[0] - ax - u * dx, p[1] - ay - u * dy))
        return best
    assert max(off(p) for p in xy) < 0.3


# -- invariants over random event sequences ---------------------------------------------------


def events_strategy():
    gids = st.sampled_from(["a", "b", "c"])
    pose = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-4, 4))
    avoid = st.one_of(st.none(), st.builds(Avoid, st.floats(0, 0.6), st.floats(-2, 2), st.booleans()))
    wps = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=4)
    ev = st.one_of(
        st.builds(lambda p, a: ("tick", p, a), pose, avoid),
        st.builds(lambda p, a: ("tick", p, a), pose, avoid),
        st.builds(lambda p, a: ("tick", p, a), pose, avoid),
        st.just(("map",)),
        st.builds(lambda g, x, y, th: ("goal", g, x, y, th), gids, st.floats(-3, 3), st.floats(-3, 3),
                  st.one_of(st.none(), st.floats(-3, 3))),
        st.builds(lambda g: ("cancel", g), st.one_of(st.none(), gids)),
        st.builds(lambda e: ("estop", e), st.booleans()),
        st.builds(lambda g, w, c: ("plan", g, w, c), gids, wps, st.floats(0, 20)),
        st.builds(lambda g: ("fail", g), gids),
        st.just(("fault",)), st.just(("clear",)),
    )
    return st.lists(st.tuples(ev, st.floats(0.0, 3.0)), min_size=1, max_size=60)


def make_event(spec, t):
    kind = spec[0]
    if kind == "tick":
        return Tick(t, spec[1], spec[2])
    if kind == "map":
        return MapReady(t)
    if kind == "goal":
        return GoalReceived(t, spec[1], spec[2], spec[3], spec[4])
    if kind == "cancel":
        return CancelReceived(t, spec[1])
    if kind == "estop":
        return EstopReceived(t, spec[1])
    if kind == "plan":
        return PlanReady(t, spec[1], np.array(spec[2]), spec[3], "requested")
    if kind == "fail":
        return PlanFailed(t, spec[1], "no_path", "enclosed")
    return Fault(t, "stale laser") if kind == "fault" else FaultCleared(t)


@settings(max_examples=150, deadline=None)
@given(seq=events_strategy())
def test_invariants_over_random_event_sequences(seq):
    cfg = NavigatorConfig(timeout_margin_s=2.0, fault_grace_s=2.0, plan_timeout_s=1.0, max_replans=3)
    s, t = initial_state(), 0.0
    open_goal = None
    for spec, dt in seq:
        t += dt
        ev = make_event(spec, t)
        before = s
        s, eff = step(s, ev, cfg)
        cmds = commands(eff)
        assert (len(cmds) == 1) if isinstance(ev, Tick) else (len(cmds) <= 1)
        for c in cmds:
            assert 0.0 <= c.v <= cfg.cruise_speed and abs(c.w) <= cfg.max_turn_rate
        if cmds and eff.index(cmds[0]) != 0:
            pytest.fail(f"command not first: {eff}")
        if s.estopped or s.fault is not None \
                or s.state not in (Phase.FOLLOW_PATH, Phase.AVOID_OBSTACLES, Phase.RECOVERY):
            assert all(c == ZERO for c in cmds)
        if not isinstance(ev, Tick):
            assert all(c == ZERO for c in cmds)       # only a scan's Tick moves the robot
        for e in eff:
            if isinstance(e, Finished):
                # exactly one Finished per goal, for the goal that was active
                assert open_goal is not None and e.goal_id == open_goal
                open_goal = None
            if isinstance(e, RequestPlan):
                assert s.state is Phase.PLAN_PATH and not (s.estopped or s.fault)
        if is_active(s):
            open_goal = s.goal.goal_id
        else:
            assert open_goal is None
        assert s.replans <= cfg.max_replans + 1
        info = summary(s, cfg)
        assert info.state == s.state.value
        if before.state is Phase.STOP and s.state is Phase.STOP:
            assert s.outcome == before.outcome


# -- reporting --------------------------------------------------------------------------------


def test_summary_and_eta_fit_the_state_message():
    s = following(t=1.0)
    s, _ = run(s, [Tick(4.0, (1.0, 0.0, 0.0), QUIET)])
    info = summary(s, CFG)
    assert info.state == "follow_path" and info.goal_id == "g1" and info.outcome is None
    assert info.distance_remaining == pytest.approx(7.0)
    assert info.eta == pytest.approx(7.0 / 0.3) == eta(s, CFG)
    assert info.elapsed == pytest.approx(3.5)
    assert info.target == (2.0, 0.0) and (info.x, info.y) == (1.0, 0.0)
    messages = pytest.importorskip("navd.messages")
    names = {f for f in messages.State.__struct_fields__} - {"stamp", "frame_id"}   # frame_id: the constant map frame
    assert {f.name for f in dataclasses.fields(info)} == names      # the one contract, field for field
    messages.State(stamp=4.0, **dataclasses.asdict(info))
    assert eta(initial_state(), CFG) is None
    done, _ = run(s, [CancelReceived(6.0, None), Tick(9.0, (1, 0, 0))])
    info = summary(done, CFG)
    assert info.outcome == "cancelled" and info.reason == "cancelled"
    assert info.elapsed == pytest.approx(5.5) and info.eta is None


# -- progress, recovery and anti-thrash (issue 7) ---------------------------------------------


def _tick_until_change(s, cfg, t0, pose, dt=0.1, limit=400, avoid=QUIET):
    """Tick at a fixed pose until the state changes; returns (state, effects, t)."""
    t = t0
    for _ in range(limit):
        t += dt
        before = s.state
        s, eff = step(s, Tick(t, pose, avoid), cfg)
        if s.state is not before:
            return s, eff, t
    raise AssertionError(f"state stayed {s.state} until t={t}")


def test_no_progress_escalates_through_recoveries_then_stuck():
    cfg = NavigatorConfig(progress_time_s=5.0, timeout_margin_s=500.0,
                          recoveries=("clear", "rotate", "backoff", "wait"))
    s = following(cfg)
    pose = (0.3, 0.0, 0.0)
    # driving along the path for a while builds the trail the backoff uses
    t = 1.0
    for i in range(8):
        t += 0.1
        s, _ = step(s, Tick(t, (0.04 * i, 0.0, 0.0), QUIET), cfg)
    # stalled: after progress_time_s the first recovery, "clear", asks for a plan that drops objects
    s, eff, t = _tick_until_change(s, cfg, t, pose)
    assert t - 1.1 >= 5.0 and s.state is Phase.PLAN_PATH
    assert only(eff, RequestPlan).reason == "clear" and s.recovery_level == 1
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "clear")], cfg)
    assert s.state is Phase.FOLLOW_PATH
    # still no progress: "rotate" turns on the spot (v = 0) until a full turn is done
    s, eff, t = _tick_until_change(s, cfg, t, pose)
    assert s.state is Phase.RECOVERY and s.recovery == "rotate"
    c = only(eff, Command)
    assert c.v == 0.0 and abs(c.w) == cfg.max_turn_rate
    assert summary(s, cfg).state == "recovery" and "rotate" in summary(s, cfg).reason
    th = 0.0
    for _ in range(100):
        t += 0.1
        th += 0.1
        s, eff = step(s, Tick(t, (pose[0], pose[1], math.remainder(th, 2 * math.pi)), QUIET), cfg)
        if s.state is not Phase.RECOVERY:
            break
    assert th >= cfg.recovery_rotate - 0.11 and only(eff, RequestPlan).reason == "recovery"
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "recovery")], cfg)
    # "backoff": reverses toward the driven trail behind the robot
    s, eff, t = _tick_until_change(s, cfg, t, pose)
    assert s.state is Phase.RECOVERY and s.recovery == "backoff"
    assert only(eff, Command).v < 0
    s, eff = step(s, Tick(t + 0.1, (0.0, 0.0, 0.0), QUIET), cfg)     # 0.3 m back: done
    assert only(eff, RequestPlan).reason == "recovery"
    s, _ = run(s, [PlanReady(t + 0.2, "g1", np.array(L_PATH), 8.0, "recovery")], cfg)
    t += 0.2
    # "wait": stands still, then replans
    s, eff, t = _tick_until_change(s, cfg, t, (0.0, 0.0, 0.0))
    assert s.recovery == "wait" and only(eff, Command) == ZERO
    s, eff, t = _tick_until_change(s, cfg, t, (0.0, 0.0, 0.0))
    assert t - 1.0 > cfg.recovery_wait_s and only(eff, RequestPlan).reason == "recovery"
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "recovery")], cfg)
    # recoveries used up: the goal ends "stuck", with why
    s, eff, t = _tick_until_change(s, cfg, t, (0.0, 0.0, 0.0))
    fin = only(eff, Finished)
    assert fin.outcome.kind is OutcomeKind.STUCK and "no progress" in fin.outcome.reason
    assert "clear, rotate, backoff, wait" in fin.outcome.reason and s.state is Phase.STOP


def test_progress_resets_the_recovery_ladder():
    cfg = NavigatorConfig(progress_time_s=2.0, recoveries=("clear", "rotate", "backoff", "wait"))
    s = following(cfg)
    s, eff, t = _tick_until_change(s, cfg, 1.0, (0.0, 0.0, 0.0))
    assert only(eff, RequestPlan).reason == "clear"
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "clear")], cfg)
    for i in range(1, 12):                      # 0.55 m of real progress
        s, _ = step(s, Tick(t + 0.1 * i, (0.05 * i, 0.0, 0.0), QUIET), cfg)
    assert s.recovery_level == 0
    s, eff, t = _tick_until_change(s, cfg, t + 1.2, (0.55, 0.0, 0.0))
    assert only(eff, RequestPlan).reason == "clear"      # the ladder starts again at the bottom


def _rock(t: float, lo: float = 0.2, hi: float = 1.0, speed: float = 0.2) -> float:
    """x of a robot rocking to and fro between lo and hi at `speed` (a triangle wave), from lo at t = 1."""
    span = hi - lo
    u = ((t - 1.0) * speed) % (2 * span)
    return lo + (u if u <= span else 2 * span - u)


def test_a_robot_rocking_to_and_fro_is_caught_and_ends_stuck():
    # Beside a wall end the robot drives 0.8 m forward and back again and again: every swing is more
    # than progress_distance of displacement, so that check alone never fires; it gets no nearer.
    cfg = NavigatorConfig(progress_time_s=10.0, goal_progress_time_s=12.0, timeout_margin_s=500.0,
                          recoveries=("clear", "wait"))
    s = following(cfg, pose=(0.2, 0.0, 0.0))
    t, reqs, kinds, first = 1.0, [], [], None
    while s.state is not Phase.STOP and t < 120.0:
        t += 0.1
        s, eff = step(s, Tick(t, (_rock(t), 0.0, 0.0), QUIET), cfg)
        for r in (e for e in eff if isinstance(e, RequestPlan)):
            reqs.append(r.reason)
            first = t if first is None else first
            s, _ = step(s, PlanReady(t, "g1", np.array(L_PATH), 8.0, r.reason), cfg)
        if s.state is Phase.RECOVERY and (not kinds or kinds[-1] != s.recovery):
            kinds.append(s.recovery)
            # the state says which check set the recovery off
            assert summary(s, cfg).reason.startswith("recovery wait (2 of 2): no progress toward the goal")
    # the first swing forward counts (0.5 m nearer at x = 0.72, t = 3.6); nothing after it does
    assert 3.6 + 12.0 <= first <= 3.6 + 12.0 + 0.25
    # each time the check fires it climbs a rung, though every swing resets the displacement check's
    assert reqs == ["clear", "recovery"] and kinds == ["wait"]
    fin = only(eff, Finished)
    assert fin.outcome.kind is OutcomeKind.STUCK and t < 70.0
    assert "no progress toward the goal" in fin.outcome.reason and "(clear, wait)" in fin.outcome.reason


def test_backing_off_and_driving_up_to_the_same_gap_again_climbs_the_ladder_to_stuck():
    # A gap the body does not pass: the robot stalls at it, is moved 0.6 m back during each
    # recovery, plans again and drives up to it again, each cycle shorter than goal_progress_time_s
    # (which a recovery's plan restarts). Every cycle moved it more than progress_distance, and
    # that displacement reset the ladder to its first rung: it never ended "stuck", only at the
    # deadline (helper: a 0.55 m door, the paper robot, 170 s).
    cfg = NavigatorConfig(progress_time_s=10.0, goal_progress_time_s=20.0, timeout_margin_s=500.0,
                          recoveries=("clear", "wait"))
    s = following(cfg, pose=(0.4, 0.0, 0.0))
    t, x, level, rungs, eff = 1.0, 0.4, 0, [], ()
    while s.state is not Phase.STOP and t < 300.0:
        t += 0.1
        if s.recovery_level > level:             # a recovery: backed off the gap
            level, x = s.recovery_level, 0.4
        elif s.state is Phase.FOLLOW_PATH:
            x = min(1.0, x + 0.05)               # up to it again, then stalled there
        s, eff = step(s, Tick(t, (x, 0.0, 0.0), QUIET), cfg)
        for r in (e for e in eff if isinstance(e, RequestPlan)):
            s, _ = step(s, PlanReady(t, "g1", np.array(L_PATH), 8.0, r.reason), cfg)
        level = min(level, s.recovery_level)
        if not rungs or rungs[-1] != s.recovery_level:
            rungs.append(s.recovery_level)
    fin = only(eff, Finished)
    assert fin.outcome.kind is OutcomeKind.STUCK and t < 80.0, (t, rungs)
    assert rungs == [0, 1, 2] and "(clear, wait)" in fin.outcome.reason


def test_replans_from_behind_do_not_count_the_way_back_as_progress():
    # The planner re-routes the rocking robot whenever it is at the back end of a swing; each path
    # starts there, behind the point progress is measured from. Still caught in time.
    cfg = NavigatorConfig(progress_time_s=10.0, goal_progress_time_s=12.0, timeout_margin_s=500.0)
    s = following(cfg, pose=(0.2, 0.0, 0.0))
    t, plans = 1.0, 0
    while s.state is Phase.FOLLOW_PATH and t < 60.0:
        t += 0.1
        x = _rock(t, speed=0.3)
        if x < 0.25:
            s, _ = step(s, PlanReady(t, "g1", np.array([(x, 0.0)] + L_PATH), 8.0, "blocked"), cfg)
            plans += 1
        s, eff = step(s, Tick(t, (x, 0.0, 0.0), QUIET), cfg)
    assert plans >= 2 and t <= 2.8 + 12.0 + 0.25      # 0.5 m nearer at x = 0.72, t = 2.73
    assert s.state is Phase.RECOVERY and s.recovery == "backoff"


def test_a_robot_getting_nearer_slowly_or_on_a_detour_is_not_stuck():
    cfg = NavigatorConfig(progress_time_s=8.0, goal_progress_time_s=10.0, timeout_margin_s=500.0)
    s = following(cfg)
    t = 1.0
    for i in range(1, 200):                  # 0.1 m/s along the first leg: 0.5 m every 5 s
        t += 0.1
        s, eff = step(s, Tick(t, (0.01 * i, 0.0, 0.0), QUIET), cfg)
        assert s.state is Phase.FOLLOW_PATH and s.recovery_level == 0
    # a box: the planner's detour is 5 m longer; driving it is progress, measured on it
    detour = [(2.0, 0.0), (2.0, 2.5), (4.0, 2.5), (4.0, 4.0)]
    s, _ = step(s, PlanReady(t, "g1", np.array(detour), 8.0, "blocked"), cfg)
    y = 0.0
    for _ in range(300):
        t += 0.1
        y = min(2.5, y + 0.02)
        s, eff = step(s, Tick(t, (2.0, y, math.pi / 2), QUIET), cfg)
        assert s.state is Phase.FOLLOW_PATH and s.recovery_level == 0, (t, s.state)
        if y >= 2.5:
            break


def test_new_paths_round_a_wall_are_measured_along_the_way_not_across_it():
    # The goal is just beyond a wall beside the robot; the way round leaves eastward and comes back
    # past the robot on the wall's far side. The planner re-sends it every second as the robot
    # drives it: each new path is measured along the way from where the robot was, so driving it
    # is progress (measured to the path's nearest point, the way back past the robot would count
    # metres of debit at every new path, and the check would fire after goal_progress_time_s).
    cfg = NavigatorConfig(progress_time_s=10.0, goal_progress_time_s=10.0, timeout_margin_s=500.0)
    corners = [(0.0, 0.0), (3.0, 0.0), (3.0, -2.0), (0.0, -2.0), (0.0, -0.6)]
    way_round = corners[1:]

    def along(d):                            # the point d metres along the way round
        for (ax, ay), (bx, by) in zip(corners[:-1], corners[1:]):
            leg = math.hypot(bx - ax, by - ay)
            if d <= leg:
                return ax + (bx - ax) * d / leg, ay + (by - ay) * d / leg
            d -= leg
        return corners[-1]

    s = following(cfg, wps=way_round)
    t = 1.0
    for i in range(1, 260):                  # 0.3 m/s for 26 s: 7.8 m of the 9.4
        t += 0.1
        x, y = along(0.03 * i)
        if i % 10 == 0:                      # planned from here: the corners still ahead
            ahead = [c for k, c in enumerate(corners[1:], 1)
                     if sum(math.dist(a, b) for a, b in zip(corners[:k], corners[1:k + 1])) > 0.03 * i]
            s, _ = step(s, PlanReady(t, "g1", np.array(ahead), 9.4 - 0.03 * i, "blocked"), cfg)
        s, eff = step(s, Tick(t, (x, y, 0.0), QUIET), cfg)
        assert s.state is Phase.FOLLOW_PATH and s.goal_stalls == 0, (t, s.goal_ref)


def test_goal_progress_check_can_be_turned_off():
    cfg = NavigatorConfig(progress_time_s=10.0, goal_progress_time_s=0.0, timeout_margin_s=500.0)
    s = following(cfg, pose=(0.2, 0.0, 0.0))
    t = 1.0
    for _ in range(400):                     # 40 s of rocking: displacement is all that is checked
        t += 0.1
        s, eff = step(s, Tick(t, (_rock(t), 0.0, 0.0), QUIET), cfg)
        assert s.state is Phase.FOLLOW_PATH
    with pytest.raises(NavigatorError, match="goal_progress_time_s"):
        NavigatorConfig(goal_progress_time_s=-1.0)


def test_planner_replans_do_not_hide_a_stall():
    cfg = NavigatorConfig(progress_time_s=3.0, recoveries=("clear", "rotate", "backoff", "wait"))
    s = following(cfg)
    t = 1.0
    for i in range(40):                          # the planner keeps re-routing, the robot never moves
        t += 0.1
        if i % 5 == 0:
            s, _ = step(s, PlanReady(t, "g1", np.array(L_PATH), 8.0, "blocked"), cfg)
        s, eff = step(s, Tick(t, (0.0, 0.0, 0.0), QUIET), cfg)
        if s.state is Phase.PLAN_PATH:
            break
    assert only(eff, RequestPlan).reason == "clear" and t <= 1.0 + 3.0 + 0.25


def test_avoidance_needs_consecutive_disagreement():
    cfg = NavigatorConfig(avoid_enter_scans=2)
    s = following(cfg)
    pose = (1.0, 0.0, 0.0)
    s, eff = run(s, [Tick(2.0, pose, Avoid(0.1, 0.9, True))], cfg)
    assert s.state is Phase.FOLLOW_PATH and only(eff, Command).v <= 0.1 + 1e-9   # cautious meanwhile
    s, _ = run(s, [Tick(2.1, pose, QUIET), Tick(2.2, pose, Avoid(0.1, 0.9, True))], cfg)
    assert s.state is Phase.FOLLOW_PATH and s.avoidance_episodes == 0     # the streak was broken
    s, _ = run(s, [Tick(2.3, pose, Avoid(0.1, 0.9, True))], cfg)
    assert s.state is Phase.AVOID_OBSTACLES and s.avoidance_episodes == 1


def test_leaving_avoidance_near_the_path_rejoins_it_without_a_replan():
    cfg = NavigatorConfig(avoid_enter_scans=1, rejoin_distance=0.4, min_replan_interval_s=2.0)
    s = following(cfg)
    s, _ = run(s, [Tick(2.0, (1.0, 0.1, 0.0), Avoid(0.1, 0.9, True))], cfg)
    assert s.state is Phase.AVOID_OBSTACLES
    s, eff = run(s, [Tick(2.1, (1.0, 0.2, 0.0), QUIET)], cfg)      # 0.2 m off the path
    assert s.state is Phase.FOLLOW_PATH and not [e for e in eff if isinstance(e, RequestPlan)]
    assert only(eff, Command).v > 0 and s.replans == 0
    # far off: a new path, but not more often than min_replan_interval_s
    s, _ = run(s, [Tick(2.2, (1.0, 0.8, 0.0), Avoid(0.1, 0.9, True))], cfg)
    s, eff = run(s, [Tick(2.3, (1.0, 0.8, 0.0), QUIET)], cfg)
    assert only(eff, RequestPlan).reason == "avoided"
    s, _ = run(s, [PlanReady(2.35, "g1", np.array(L_PATH), 8.0, "avoided"),
                   Tick(2.4, (1.0, 0.8, 0.0), Avoid(0.1, 0.9, True))], cfg)
    s, eff = run(s, [Tick(2.5, (1.0, 0.8, 0.0), QUIET)], cfg)
    assert s.state is Phase.FOLLOW_PATH and not [e for e in eff if isinstance(e, RequestPlan)]


def test_recovery_config_is_checked():
    with pytest.raises(NavigatorError):
        NavigatorConfig(recoveries=("clear", "dance"))
    with pytest.raises(NavigatorError):
        NavigatorConfig(recoveries=("wait", "wait"))
    with pytest.raises(NavigatorError):
        NavigatorConfig(progress_time_s=0.0)
    assert NavigatorConfig(recoveries=()).recoveries == ()


@dataclass(frozen=True)
class Drive:
    """A trajectory controller's answer (navd.nodes.avoider_node with [controller] kind = "dwa")."""
    v: float
    w: float
    active: bool
    nearest: float = math.inf
    controller: str = "dwa"
    v_limit: float = math.inf
    ok: bool = True


def test_trajectory_controller_command_is_driven_and_never_enters_avoidance():
    s = following()
    pose = (1.0, 0.0, 0.0)
    s, eff = run(s, [Tick(2.0, pose, Drive(0.12, -0.4, True))])
    assert eff == [Command(0.12, -0.4)] and s.state is Phase.FOLLOW_PATH
    s, eff = run(s, [Tick(2.1, pose, Drive(0.9, 5.0, True))])          # capped to cruise / max turn
    # the state stays follow_path; two scans departing from the follower count one episode (a figure)
    assert eff == [Command(CFG.cruise_speed, CFG.max_turn_rate)] and s.state is Phase.FOLLOW_PATH
    assert s.avoidance_episodes == 1 and s.swerving
    # no path at the controller yet (inactive): pure pursuit drives, as with a quiet avoider
    s_q, eff_q = step(s, Tick(2.2, pose, QUIET), CFG)
    s_d, eff_d = step(s, Tick(2.2, pose, Drive(0.0, 0.0, False)), CFG)
    assert eff_d == eff_q and eff_d[0].v > 0
    # reaching the goal is still the navigator's decision
    s, eff = run(s, [Tick(3.0, (4.0, 3.95, math.pi / 2), Drive(0.1, 0.0, True))])
    assert only(eff, Finished).outcome.kind is OutcomeKind.REACHED


def test_trajectory_controller_episode_ends_after_settle_scans_of_agreement():
    s = following()
    pose = (1.0, 0.0, 0.0)
    swerve = [Tick(2.0 + 0.1 * k, pose, Drive(0.1, -0.9, True)) for k in range(4)]
    s, _ = run(s, swerve)
    assert s.avoidance_episodes == 1 and s.swerving          # one episode however long it lasts
    # agreeing with the follower: its own command, fed back
    _, eff = step(s, Tick(2.5, pose, QUIET), CFG)
    v_f, w_f = eff[0].v, eff[0].w
    agree = [Tick(2.5 + 0.1 * k, pose, Drive(v_f, w_f, True)) for k in range(CFG.settle_scans)]
    s, _ = run(s, agree)
    assert not s.swerving and s.avoidance_episodes == 1
    s, _ = run(s, [Tick(3.0 + 0.1 * k, pose, Drive(0.1, 0.9, True)) for k in range(CFG.avoid_enter_scans)])
    assert s.avoidance_episodes == 2 and s.state is Phase.FOLLOW_PATH
    # a controller that finds no admissible progress is swerving too, whatever it commands
    s2 = following()
    s2, _ = run(s2, [Tick(2.0 + 0.1 * k, pose, Drive(0.0, 0.0, True, ok=False)) for k in range(2)])
    assert s2.avoidance_episodes == 1


def test_backoff_turns_its_rear_onto_the_trail_before_reversing():
    # Reversing is blind (the laser looks ahead): only the trail the body has just swept is known
    # to be free. A rear 40 degrees off it would back on an arc out of that corridor (office seed 23,
    # run 68: into a box 4 cm beside the robot), so the robot turns on the spot first.
    cfg = NavigatorConfig(progress_time_s=3.0, timeout_margin_s=500.0, recoveries=("backoff", "wait"))
    s = following(cfg)
    t = 1.0
    for i in range(10):                      # the trail: eastward along y = 0
        t += 0.1
        s, _ = step(s, Tick(t, (0.05 * i, 0.0, 0.0), QUIET), cfg)
    pose = (0.45, 0.0, math.radians(40.0))   # then turned 40 degrees left on the spot
    s, eff, t = _tick_until_change(s, cfg, t, pose)
    assert s.state is Phase.RECOVERY and s.recovery == "backoff"
    c = only(eff, Command)
    assert c.v == 0.0 and c.w < 0           # rear toward the trail (west): turn right, stay put
    s, eff = step(s, Tick(t + 0.1, (0.45, 0.0, math.radians(5.0)), QUIET), cfg)
    c = only(eff, Command)
    assert c.v == -cfg.recovery_backoff_speed   # nearly aligned: back along it, still steering


@dataclass(frozen=True)
class Stopped:
    """A trajectory controller that found no way forward (navd.dwa's answer not ok)."""
    v: float = 0.0
    w: float = 0.0
    active: bool = True
    nearest: float = 0.27
    controller: str = "dwa"
    v_limit: float = math.inf
    ok: bool = False
    reason: str = "contact"


def _driven(cfg, n=12, step_m=0.05):
    """Following L_PATH after driving n * step_m east along y = 0 (the trail a backoff uses)."""
    s = following(cfg)
    t = 1.0
    for i in range(n):
        t += 0.1
        s, _ = step(s, Tick(t, (step_m * i, 0.0, 0.0), QUIET), cfg)
    return s, t, (step_m * (n - 1), 0.0, 0.0)


def test_a_stall_in_contact_backs_off_at_once_without_climbing_the_ladder():
    # Office seed 101, run 18: "contact" held the robot still for 8 s, until the displacement check
    # (10 s) fired, and the run timed out 0.27 m from the goal.
    cfg = NavigatorConfig(timeout_margin_s=500.0)
    s, t, pose = _driven(cfg)
    t0 = t
    s, eff, t = _tick_until_change(s, cfg, t, pose, avoid=Stopped())
    assert s.state is Phase.RECOVERY and s.recovery == "backoff" and s.escape
    assert cfg.stall_time_s <= t - t0 < cfg.stall_time_s + 0.15
    assert s.recovery_level == 0                           # not a rung of the ladder
    assert only(eff, Command).v < 0                        # already reversing along the trail
    why = summary(s, cfg).reason
    assert "escape" in why and "standing still" in why and "no way forward (contact)" in why
    # backed 0.3 m along the trail: a plan from there, one that does not restart the progress checks
    x = pose[0]
    while s.state is Phase.RECOVERY:
        t += 0.1
        x -= 0.01
        s, eff = step(s, Tick(t, (x, 0.0, 0.0), Stopped(reason="blocked")), cfg)
    req = only(eff, RequestPlan)
    assert req.reason == "escape" and pose[0] - x >= cfg.recovery_backoff - 0.06
    ref = s.progress_ref
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "escape")], cfg)
    assert s.state is Phase.FOLLOW_PATH and s.progress_ref == ref


def test_moving_or_turning_is_no_stall_and_swaying_is():
    cfg = NavigatorConfig(timeout_margin_s=500.0, progress_time_s=50.0, goal_progress_time_s=0.0)
    s, t, pose = _driven(cfg)
    th = 0.0
    for _ in range(60):                    # blocked but turning on the spot toward the way on
        t += 0.1
        th += 0.05
        s, _ = step(s, Tick(t, (pose[0], pose[1], th), Stopped(w=0.5, reason="blocked")), cfg)
        assert s.state is Phase.FOLLOW_PATH
    x = pose[0]
    for _ in range(60):                    # not ok, but creeping on at 0.1 m/s
        t += 0.1
        x += 0.01
        s, _ = step(s, Tick(t, (x, pose[1], th), Stopped()), cfg)
        assert s.state is Phase.FOLLOW_PATH
    # ok answers alternating with blocked ones, the robot swaying on the spot, are a stall (fast
    # robot, office seed 41, run 78: the blocked turn away and the score's turn back, for 6 s)
    t0 = t
    for k in range(40):
        t += 0.1
        a = Stopped(w=0.26, reason="blocked") if k % 3 else Drive(0.02, -0.34, True)
        s, eff = step(s, Tick(t, (x, pose[1], th + 0.1 * (k % 2)), a), cfg)
        if s.state is not Phase.FOLLOW_PATH:
            break
    assert s.state is Phase.RECOVERY and s.escape and t - t0 >= cfg.stall_time_s
    # turned off: only the progress checks
    off = NavigatorConfig(timeout_margin_s=500.0, stall_time_s=0.0, progress_time_s=5.0)
    s, t, pose = _driven(off)
    t0 = t
    s, eff, t = _tick_until_change(s, off, t, pose, avoid=Stopped())
    assert t - t0 >= off.progress_time_s - 1.0 and s.recovery_level == 1 and not s.escape
    with pytest.raises(NavigatorError, match="stall_time_s"):
        NavigatorConfig(stall_time_s=-1.0)


def test_a_stall_with_nothing_driven_is_left_to_the_progress_checks():
    cfg = NavigatorConfig(timeout_margin_s=500.0, progress_time_s=5.0)
    s = following(cfg)                     # no trail yet: nothing known free behind
    s, eff, t = _tick_until_change(s, cfg, 1.0, (0.0, 0.0, 0.0), avoid=Stopped())
    assert t - 1.0 >= cfg.progress_time_s and s.recovery_level == 1 and not s.escape


def test_a_second_backoff_backs_along_the_trail_not_the_way_out_and_back():
    # After a backoff the robot drives forward over the same ground again; the trail must end where
    # it backed to, or the next backoff counts the way out and back as metres backed and ends at
    # once (office seed 101, run 18: a backoff of 0 m, then "contact" again).
    cfg = NavigatorConfig(timeout_margin_s=500.0)
    s, t, pose = _driven(cfg, n=16)
    s, eff, t = _tick_until_change(s, cfg, t, pose, avoid=Stopped())
    x = pose[0]
    while s.state is Phase.RECOVERY:
        t += 0.1
        x -= 0.01
        s, eff = step(s, Tick(t, (x, 0.0, 0.0), Stopped()), cfg)
    s, _ = run(s, [PlanReady(t, "g1", np.array(L_PATH), 8.0, "escape")], cfg)
    while x < pose[0]:                      # forward again to the same place
        t += 0.1
        x = min(pose[0], x + 0.03)
        s, _ = step(s, Tick(t, (x, 0.0, 0.0), Drive(0.3, 0.0, True)), cfg)
    s, eff, t = _tick_until_change(s, cfg, t, pose, avoid=Stopped())
    assert s.state is Phase.RECOVERY and s.escape
    backed = 0.0
    x = pose[0]
    while s.state is Phase.RECOVERY:
        t += 0.1
        x -= 0.01
        backed += 0.01
        s, eff = step(s, Tick(t, (x, 0.0, 0.0), Stopped()), cfg)
    assert backed >= cfg.recovery_backoff - 0.06
