"""The navigator: the paper's decision state machine as a pure transition function.

Theory of operation
-------------------
Initialise -> PrepareMap -> PlanPath -> FollowPath <-> AvoidObstacles -> Stop (Al-Jumaily & Leung
2005, Fig. 1). Everything the daemon learns arrives as an *event* (a goal, a plan, one Tick per
laser scan, estop, fault, ...) and ``step(state, event, cfg)`` returns the next immutable
``NavState`` plus the *effects* to carry out (velocity ``Command``, ``RequestPlan`` to the planner,
``Finished`` with a typed ``Outcome``). No clock, no I/O: time is the events' ``stamp``. The same
event sequence always gives the same effects, which is what lets the simulator run in lockstep.

States
  INITIALISE    nothing yet: no map, no goal.
  PREPARE_MAP   a goal is active and a plan must be asked for: either the map is not ready yet
                (a goal received before ``MapReady`` waits here), or the previous path is void
                (new goal, estop released, fault cleared). The request goes out on the next Tick,
                so it always carries the freshest pose.
  PLAN_PATH     a ``RequestPlan`` is outstanding; commands are zero (where the new path goes is
                not known, it may start behind the robot). The planner answers within a scan or
                two; with no answer after ``plan_timeout_s`` the request is repeated
                ``plan_retries`` times, then the goal ends with fault("planner did not answer").
  FOLLOW_PATH   the path follower (``follow``) drives; within the goal's tolerance the robot
                stops, or first turns in place to the goal's theta when one was given.
  AVOID_OBSTACLES  the fuzzy avoider drives. Entered when it is active and disagrees with the
                follower (turn differs by more than ``avoid_enter_dw`` or it wants to be slower
                by more than ``avoid_enter_dv``). When its turn has stayed below
                ``settle_turn_rate`` for ``settle_scans`` scans (or it is no longer active) the
                navigator does what the paper does: back through PrepareMap to PlanPath, asking
                for a new plan from the current pose (the mapper has meanwhile counted the
                objects just avoided, so the new path goes round them).
  STOP          idle; ``outcome`` holds how the last goal ended (``None`` if none ran yet).

Orthogonal to the state are two holds, ``estopped`` and ``fault``: while either holds, every Tick
commands zero, no plan is requested or accepted, and the goal's deadline is paused (the robot was
not allowed to move; the pause is added to the deadline on release). On release of the last hold
a driving goal goes back to PREPARE_MAP and replans from where the robot now is. A fault that
outlasts ``fault_grace_s`` (counted from the later of the fault and the goal) ends the goal with
fault(reason). Time-based expiry is checked on *every* event, so a node whose scans have stopped
should keep re-sending ``Fault`` (any event advances time).

Timeout (the paper's future work: "a timeout for unreachable goals")
  length = max(planner cost, polyline length from the last pose through the waypoints)
  budget(length) = timeout_factor * length / cruise_speed + timeout_margin_s
  On the first plan of a goal, at stamp t0: deadline = t0 + budget, cap = t0 + budget * (1 +
  max_deadline_extension). The clock starts at the first plan, not at the goal, so time spent
  waiting for the map does not eat the budget. Each later plan (a detour round a new object) may
  move the deadline to ``now + budget(new length)`` but never earlier than it was and never past
  the cap, so a destination surrounded by objects cannot keep the robot busy for ever. A plan
  with a larger budget than any before moves the cap as if the first plan had had it: the first
  plan of an exploration, or one past unknown boxes, goes through what looked open, and the way
  found can be several times longer (the Willow Garage floor: 8 m planned, 74 m the true way);
  a robot circling a surrounded goal on ways of about one length gets no more time; neither
  can a replan loop: more than ``max_replans`` replans while the robot gets no nearer the goal
  (``progress_distance`` along the path left, as the progress check below measures it) end the
  goal unreachable ("too many replans without progress"). An exploration of a large building
  replans at every wall it discovers, and that is progress, not a loop: the count starts again at
  each progress_distance gained. Replans that only resume after estop/fault are not counted.

Path following (``follow``)
  Pure pursuit: the target is the point ``lookahead`` metres along the path from the robot's
  projection on the leg it is driving; the arc tangent to the heading through the target has
  curvature k = 2 sin(alpha) / d (alpha the bearing of the target from the heading, d its
  distance). Beyond ``rotate_in_place_angle`` the robot turns on the spot. The forward speed is
  cruise, scaled down within ``approach_distance`` of the goal (never below ``min_speed``), and
  further down whenever v * |k| would exceed ``max_turn_rate`` (the arc is kept, the speed pays).
  The target waypoint advances when the robot is within ``waypoint_tolerance`` of it or has passed
  it (nearer the next leg than the current one, beyond the waypoint along the next leg, and within
  ``lookahead`` of it - the last condition keeps a far-off robot from short-cutting a corner).
  The planner's last waypoint is replaced by the goal itself when it lies within tolerance of it
  (a cell centre near the exact goal) and the goal is appended otherwise, so the follower always
  ends on the exact goal.

Bad input
  Every malformed event (non-finite stamp or pose, negative tolerance, waypoints of the wrong
  shape, an unknown event type, ...) raises ``InvalidEvent`` (a ``ValueError``); being pure,
  ``step`` has then changed nothing and the caller keeps its state. For a Tick the exception
  carries ``effects == (Command(0, 0),)``, which the caller publishes so that the one-command-per-
  scan rule holds even then. Well-formed events that do not apply (a plan for another goal id,
  a cancel for another goal, a plan stamped before its goal) are ignored: ``step`` returns the
  same state object and no effects. A Tick stamped more than ``stale_after_s`` before the newest
  event seen is an out-of-order scan: it gets a zero command and changes nothing. Safety events
  (estop, cancel, fault) are never dropped for age.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, Protocol, Union, runtime_checkable

import numpy as np
from navd import validate as V
from navd.follower import Waypoints, path_length
from navd.follower import clamp as _clamp
from navd.follower import seg_dist as _seg_dist
from navd.follower import step as _follow
from navd.follower import tails as _tails
from navd.follower import wrap as _wrap
from navd.errors import NavdValueError

__all__ = [
    "Phase", "OutcomeKind", "Outcome", "NavigatorConfig", "ActiveGoal", "NavState", "AvoidInput",
    "MapReady", "GoalReceived", "CancelReceived", "EstopReceived", "PlanReady", "PlanFailed", "Tick", "Fault",
    "FaultCleared", "Event", "Command", "RequestPlan", "Finished", "Effect", "NavigatorError",
    "InvalidEvent", "ZERO", "initial_state", "step", "follow", "eta", "summary", "target",
    "is_active", "path_length",
]


class NavigatorError(NavdValueError):
    """Bad configuration or arguments given to the navigator."""


class InvalidEvent(NavigatorError):
    """A malformed event; ``effects`` is what the caller must still publish (zero for a Tick)."""

    def __init__(self, message: str, effects: tuple["Effect", ...] = ()) -> None:
        super().__init__(message)
        self.effects = effects


class Phase(enum.Enum):
    INITIALISE = "initialise"
    PREPARE_MAP = "prepare_map"
    PLAN_PATH = "plan_path"
    FOLLOW_PATH = "follow_path"
    AVOID_OBSTACLES = "avoid_obstacles"
    RECOVERY = "recovery"
    STOP = "stop"


class OutcomeKind(enum.Enum):
    REACHED = "reached"
    UNREACHABLE = "unreachable"
    TIMEOUT = "timeout"
    CANCELLED = "cancelled"
    FAULT = "fault"
    STUCK = "stuck"           # no progress, recoveries used up
    ABORTED = "aborted"       # the goal was active when the daemon died; set by the node at restart
    PREEMPTED = "preempted"   # another goal replaced it
    REFUSED = "refused"       # its first plan failed because of the goal itself (in an obstacle, off the map)


@dataclass(frozen=True)
class Outcome:
    kind: OutcomeKind
    reason: str | None = None


def _positive(name: str, value: float) -> None:
    V.positive(f"NavigatorConfig.{name}", value, NavigatorError)


def _non_negative(name: str, value: float) -> None:
    V.non_negative(f"NavigatorConfig.{name}", value, NavigatorError)


RECOVERIES = ("clear", "rotate", "backoff", "wait")


@dataclass(frozen=True)
class NavigatorConfig:
    cruise_speed: float = 0.3            # m/s, the paper's simulation speed
    max_turn_rate: float = 1.0           # rad/s
    goal_tolerance: float = 0.15         # m, when the goal names none
    # A goal's own tolerance below this is raised to it: the base cannot hold a pose finer (at 1 mm
    # the robot circled the goal until the progress checker ended it "stuck", 0.17 m off)
    min_goal_tolerance: float = 0.02     # m
    waypoint_tolerance: float = 0.25     # m
    lookahead: float = 0.5               # m, pure-pursuit look-ahead along the path
    rotate_in_place_angle: float = math.radians(60.0)
    heading_tolerance: float = math.radians(6.0)   # for a goal theta
    align_gain: float = 1.5              # 1/s, turn rate per radian of heading error when aligning
    min_align_rate: float = 0.15         # rad/s, so alignment finishes instead of creeping
    approach_distance: float = 0.6       # m along the path: slow down inside this
    min_speed: float = 0.05              # m/s, floor of the approach slow-down
    avoid_enter_dw: float = 0.3          # rad/s
    avoid_enter_dv: float = 0.1          # m/s
    settle_turn_rate: float = 0.15       # rad/s
    settle_scans: int = 3
    timeout_factor: float = 3.0
    timeout_margin_s: float = 20.0
    max_deadline_extension: float = 1.0  # replans may stretch the deadline by this x the largest plan's budget
    max_replans: int = 100               # replans without progress toward the goal that end it (the deadline is the main guard)
    stale_after_s: float = 0.5
    fault_grace_s: float = 10.0
    plan_timeout_s: float = 5.0
    plan_retries: int = 1
    # Progress and recovery (Nav2's progress checker): a goal must move the robot progress_distance
    # within progress_time_s, and bring it progress_distance nearer the goal along the path within
    # goal_progress_time_s (a robot rocking to and fro moves but gets nowhere); if not, the
    # recoveries run in this order, then the goal ends "stuck".
    progress_distance: float = 0.5       # m of displacement that counts as progress
    progress_time_s: float = 10.0        # s allowed for it
    goal_progress_time_s: float = 20.0   # s allowed to get progress_distance nearer the goal (0: no check)
    recoveries: tuple[str, ...] = ("backoff", "rotate", "clear", "wait")
    recovery_clear_radius: float = 1.0   # m: "clear" replans with the learned objects this near dropped
    recovery_rotate: float = 2.0 * math.pi   # rad turned on the spot by "rotate" (re-scan all round)
    recovery_backoff: float = 0.3        # m driven backwards along the driven trajectory by "backoff"
    recovery_backoff_speed: float = 0.1  # m/s
    recovery_wait_s: float = 4.0         # s standing still by "wait" (a walker may pass)
    # A trajectory controller that finds no way forward (contact: a reading inside the body ahead;
    # blocked with the carrot dead ahead) holds the robot still, and nothing it does by itself ends
    # that. When the robot has stayed within 5 cm and 30 degrees of where it was for stall_time_s and
    # the controller's answer is not ok, it backs off along the driven trail and replans ("escape";
    # not a rung of the ladder, which the progress checks still climb). 0: the progress checks alone.
    stall_time_s: float = 2.0
    # Against follow/avoid thrash: avoidance starts only after this many disagreeing scans in a row,
    # and ends back on the current path when the robot is within rejoin_distance of it; only farther
    # off does it ask for a new path, and never more often than min_replan_interval_s.
    avoid_enter_scans: int = 2
    rejoin_distance: float = 0.4         # m
    min_replan_interval_s: float = 2.0   # s

    def __post_init__(self) -> None:
        for name in ("cruise_speed", "max_turn_rate", "goal_tolerance", "waypoint_tolerance",
                     "lookahead", "heading_tolerance", "align_gain", "approach_distance",
                     "min_goal_tolerance", "timeout_factor", "stale_after_s", "plan_timeout_s", "progress_distance",
                     "progress_time_s", "recovery_rotate", "recovery_backoff_speed"):
            _positive(name, getattr(self, name))
        for name in ("min_align_rate", "min_speed", "avoid_enter_dw", "avoid_enter_dv",
                     "settle_turn_rate", "timeout_margin_s", "max_deadline_extension",
                     "fault_grace_s", "recovery_clear_radius", "recovery_backoff", "recovery_wait_s",
                     "rejoin_distance", "min_replan_interval_s", "goal_progress_time_s", "stall_time_s"):
            _non_negative(name, getattr(self, name))
        if not 0 < self.rotate_in_place_angle <= math.pi:
            raise NavigatorError("NavigatorConfig.rotate_in_place_angle must be in (0, pi] rad, "
                                 f"got {self.rotate_in_place_angle!r}")
        if self.min_goal_tolerance > self.goal_tolerance:
            raise NavigatorError("NavigatorConfig.min_goal_tolerance must not exceed goal_tolerance")
        if self.min_speed > self.cruise_speed:
            raise NavigatorError("NavigatorConfig.min_speed must not exceed cruise_speed")
        if self.min_align_rate > self.max_turn_rate:
            raise NavigatorError("NavigatorConfig.min_align_rate must not exceed max_turn_rate")
        if isinstance(self.recoveries, str) or not all(r in RECOVERIES for r in self.recoveries) \
                or len(set(self.recoveries)) != len(tuple(self.recoveries)):
            raise NavigatorError(f"NavigatorConfig.recoveries must be a list of distinct names from "
                                 f"{', '.join(RECOVERIES)}, got {self.recoveries!r}")
        for name, least in (("settle_scans", 1), ("max_replans", 0), ("plan_retries", 0),
                            ("avoid_enter_scans", 1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise NavigatorError(f"NavigatorConfig.{name} must be an integer >= {least}, "
                                     f"got {value!r}")


# -- events -------------------------------------------------------------------------------------


@runtime_checkable
class AvoidInput(Protocol):
    """What the navigator reads of the local controller's answer for a scan (navd.messages.Avoidance,
    navd.local.LocalAnswer and navd.fuzzy.AvoidResult fit): ``v_limit`` is the collision guard's cap
    on forward speed (inf: none), ``controller`` anything but "fuzzy" when the answer is a trajectory
    controller's command to drive rather than an avoidance request, and ``ok`` False when that
    controller found no admissible progress. Read-only (frozen messages and results fit)."""
    @property
    def v(self) -> float: ...
    @property
    def w(self) -> float: ...
    @property
    def active(self) -> bool: ...
    @property
    def v_limit(self) -> float: ...
    @property
    def controller(self) -> str: ...
    @property
    def ok(self) -> bool: ...


@dataclass(frozen=True)
class MapReady:
    stamp: float


@dataclass(frozen=True)
class GoalReceived:
    stamp: float
    goal_id: str
    x: float
    y: float
    theta: float | None = None
    tolerance: float | None = None


@dataclass(frozen=True)
class CancelReceived:
    stamp: float
    goal_id: str | None = None


@dataclass(frozen=True)
class EstopReceived:
    stamp: float
    engaged: bool


@dataclass(frozen=True, eq=False)   # holds an array: no elementwise-ambiguous __eq__
class PlanReady:
    stamp: float
    goal_id: str
    waypoints: Any                    # (K, 2) world metres, last one the goal
    cost: float
    reason: str = "requested"
    goal: tuple[float, float] | None = None   # the target planned for; None: not said (taken as the goal's)


@dataclass(frozen=True)
class PlanFailed:
    stamp: float
    goal_id: str
    kind: str
    reason: str = ""
    goal: tuple[float, float] | None = None   # the target planned for; None: not said (taken as the goal's)


@dataclass(frozen=True)
class Tick:
    stamp: float
    pose: tuple[float, float, float]
    avoid: AvoidInput | None = None
    # wall seconds since the last plan request went out (real time only; None: message time alone).
    # The planner computes in wall time: a driver whose clock runs faster than the wall (a lockstep
    # simulator paired with a real-time daemon) must not time a plan of 0.3 s out as 5 s.
    plan_wait_wall: float | None = None


@dataclass(frozen=True)
class Fault:
    stamp: float
    reason: str


@dataclass(frozen=True)
class FaultCleared:
    stamp: float


Event = Union[MapReady, GoalReceived, CancelReceived, EstopReceived, PlanReady, PlanFailed, Tick, Fault, FaultCleared]


# -- effects ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    v: float
    w: float


@dataclass(frozen=True)
class RequestPlan:
    goal_id: str
    start: tuple[float, float, float]
    goal: tuple[float, float]
    reason: str


@dataclass(frozen=True)
class Finished:
    goal_id: str
    outcome: Outcome


Effect = Union[Command, RequestPlan, Finished]
ZERO = Command(0.0, 0.0)


# -- state --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActiveGoal:
    goal_id: str
    x: float
    y: float
    theta: float | None
    tolerance: float          # effective: the goal's own or cfg.goal_tolerance
    stamp: float


# Progress toward the goal (see _goal_progress): (metres the path left has shrunk since `since`,
# since, the path left at the last tick (None: a new path came since), that tick's x, y)
GoalRef = tuple[float, float, Union[float, None], float, float]


@dataclass(frozen=True)
class NavState:
    state: Phase = Phase.INITIALISE
    goal: ActiveGoal | None = None
    map_ready: bool = False
    waypoints: Waypoints = ()         # the path being followed, ending on the exact goal
    tails: tuple[float, ...] = ()     # path length from waypoints[j] to the end
    wp_index: int = 0                 # the waypoint being driven to
    path_cost: float | None = None
    started: float | None = None      # stamp of the goal
    deadline: float | None = None
    deadline_cap: float | None = None
    budget_max: float = 0.0           # the largest budget of this goal's plans (s)
    replans: int = 0
    replans_stalled: int = 0          # replans since the robot last got progress_distance nearer the goal
    avoidance_episodes: int = 0
    estopped: bool = False
    fault: str | None = None
    fault_since: float | None = None
    held_since: float | None = None   # start of the current estop/fault hold
    outcome: Outcome | None = None
    finished_at: float | None = None
    settle_count: int = 0
    aligning: bool = False            # at the goal, turning to its theta
    distance_remaining: float | None = None
    plan_reason: str | None = None    # PREPARE_MAP: reason to send; PLAN_PATH: reason sent
    plan_requested_at: float | None = None
    plan_attempts: int = 0
    last_stamp: float | None = None
    last_pose: tuple[float, float, float] | None = None
    progress_ref: tuple[float, float, float] | None = None   # (x, y, stamp) progress is measured from
    goal_ref: GoalRef | None = None   # progress toward the goal (see _goal_progress)
    goal_stalls: int = 0              # times that check fired since the last progress toward the goal
    recovery_level: int = 0           # recoveries used since the last progress
    ladder_best: float | None = None  # the nearest (m, straight) to the goal at a ladder reset (see _goal_progress)
    recovery: str | None = None       # RECOVERY: the one running
    recovery_why: str | None = None   # what set the ladder's latest rung off (or the escape)
    escape: bool = False              # RECOVERY: the running one is a stall escape, not a rung
    stall_ref: tuple[float, float, float, float] | None = None   # (x, y, theta, since) of a stall
    recovery_ref: tuple[float, float, float, float] | None = None  # its (x, y, theta, turned/started)
    recovery_since: float | None = None
    trail: tuple[tuple[float, float], ...] = ()   # recent driven positions, newest last (for backoff)
    enter_count: int = 0              # consecutive scans the avoider disagreed with the follower
    swerving: bool = False            # trajectory controller: in an avoidance episode (see _controller_episode)
    last_nav_replan: float | None = None
    path_start: tuple[float, float] | None = None   # where the robot was when the path arrived


Step = tuple[NavState, tuple[Effect, ...]]     # a transition: the new state and what to do


class _Idle:
    """No avoider answer (never active)."""
    v: float = 0.0
    w: float = 0.0
    active: bool = False
    v_limit: float = math.inf
    controller: str = "fuzzy"
    ok: bool = True


_IDLE = _Idle()
_NAVSTATE_FIELDS = frozenset(f.name for f in fields(NavState))


def _evolve(s: NavState, **changes: Any) -> NavState:
    """dataclasses.replace without re-running __init__: a tick makes several, and replace() on
    this many fields costs more than the rest of the tick."""
    assert changes.keys() <= _NAVSTATE_FIELDS, changes.keys() - _NAVSTATE_FIELDS
    new = object.__new__(NavState)
    new.__dict__.update(s.__dict__)
    new.__dict__.update(changes)
    return new


_ACTIVE = frozenset({Phase.PREPARE_MAP, Phase.PLAN_PATH, Phase.FOLLOW_PATH, Phase.AVOID_OBSTACLES,
                     Phase.RECOVERY})
_DRIVING = frozenset({Phase.PLAN_PATH, Phase.FOLLOW_PATH, Phase.AVOID_OBSTACLES, Phase.RECOVERY})
_TRAIL_STEP = 0.05      # m between trail points
_TRAIL_LEN = 60         # points kept (3 m of driven path)


def initial_state() -> NavState:
    return NavState()


def is_active(s: NavState) -> bool:
    """A goal is being pursued (waiting for map or plan, following or avoiding)."""
    return s.state in _ACTIVE and s.goal is not None


def _held(s: NavState) -> bool:
    return s.estopped or s.fault is not None


# -- validation ---------------------------------------------------------------------------------


def _num(what: str, value: Any, effects: tuple[Effect, ...] = ()) -> float:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InvalidEvent(f"{what} must be a number, got {value!r}", effects) from None
    if isinstance(value, bool) or not math.isfinite(f):
        raise InvalidEvent(f"{what} must be a finite number, got {value!r}", effects)
    return f


def _text(what: str, value: Any, allow_empty: bool = False) -> str:
    if not isinstance(value, str) or (not allow_empty and not value):
        raise InvalidEvent(f"{what} must be a {'' if allow_empty else 'non-empty '}string, got {value!r}")
    return value


def _pose(value: Any, effects: tuple[Effect, ...] = ()) -> tuple[float, float, float]:
    try:
        items = tuple(value)
    except TypeError:
        raise InvalidEvent(f"pose must be (x, y, theta), got {value!r}", effects) from None
    if len(items) != 3:
        raise InvalidEvent(f"pose must be (x, y, theta), got {len(items)} values", effects)
    x, y, th = (_num(f"pose.{n}", v, effects) for n, v in zip("x y theta".split(), items))
    return (x, y, th)


def _waypoints(value: Any) -> Waypoints:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidEvent("waypoints must be a (K, 2) array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise InvalidEvent(f"waypoints must have shape (K, 2) with K >= 1, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidEvent("waypoints must be finite")
    return tuple((float(x), float(y)) for x, y in arr.tolist())


def _check_avoid(avoid: Any, effects: tuple[Effect, ...]) -> None:
    if avoid is None:
        return
    for name in ("v", "w", "active", "v_limit", "controller", "ok"):
        if not hasattr(avoid, name):
            raise InvalidEvent(f"Tick.avoid has no attribute {name!r} (need v, w, active, v_limit, controller, ok: "
                               f"navd.navigator.AvoidInput)", effects)
    v = _num("avoid.v", avoid.v, effects)
    _num("avoid.w", avoid.w, effects)
    if v < 0:
        raise InvalidEvent(f"avoid.v must be >= 0, got {v}", effects)
    if not isinstance(avoid.active, (bool, np.bool_)):
        raise InvalidEvent(f"avoid.active must be a bool, got {avoid.active!r}", effects)


# -- path following: navd.follower ---------------------------------------------------------------


def follow(pose: Sequence[float], waypoints: Any, wp_index: int,
           cfg: NavigatorConfig) -> tuple[float, float, int]:
    """The path follower: (v, w, new wp_index) to drive ``pose`` along ``waypoints`` ((K, 2)).

    v in [0, cruise_speed], |w| <= max_turn_rate; the index never goes back. It never stops on
    its own before the last waypoint (deciding "reached" is the navigator's job) except exactly
    on it.
    """
    if not isinstance(cfg, NavigatorConfig):
        raise NavigatorError(f"cfg must be a NavigatorConfig, got {type(cfg).__name__}")
    p = _pose(pose)
    wps = _waypoints(waypoints)
    if isinstance(wp_index, bool) or not isinstance(wp_index, (int, np.integer)) \
            or not 0 <= wp_index < len(wps):
        raise NavigatorError(f"wp_index must be an integer in [0, {len(wps) - 1}], got {wp_index!r}")
    v, w, idx, _ = _follow(p, wps, int(wp_index), cfg, _tails(wps))
    return v, w, idx


# -- transitions --------------------------------------------------------------------------------


def _finish(s: NavState, now: float, kind: OutcomeKind,
            reason: str | None) -> tuple[NavState, tuple[Effect, ...]]:
    assert s.goal is not None
    outcome = Outcome(kind, reason)
    s2 = _evolve(s, state=Phase.STOP, outcome=outcome, finished_at=now, plan_reason=None,
                 plan_requested_at=None, plan_attempts=0, settle_count=0, aligning=False,
                 recovery=None, recovery_ref=None, recovery_since=None, enter_count=0, swerving=False,
                 distance_remaining=0.0 if kind is OutcomeKind.REACHED else s.distance_remaining)
    return s2, (ZERO, Finished(s.goal.goal_id, outcome))


def _expire(s: NavState, now: float, cfg: NavigatorConfig) -> tuple[NavState, tuple[Effect, ...]] | None:
    if not is_active(s):
        return None
    assert s.goal is not None
    if s.fault is not None and s.fault_since is not None \
            and now - max(s.fault_since, s.goal.stamp) > cfg.fault_grace_s:
        return _finish(s, now, OutcomeKind.FAULT, s.fault)
    if not _held(s) and s.deadline is not None and now > s.deadline:
        allowed = s.deadline - (s.started if s.started is not None else s.deadline)
        return _finish(s, now, OutcomeKind.TIMEOUT,
                       f"not reached by the deadline ({allowed:.1f} s after the goal)")
    return None


def _rehold(old: NavState, new: NavState, now: float) -> NavState:
    """Book-keeping when estop/fault holds start or end."""
    was, now_held = _held(old), _held(new)
    if not was and now_held:
        return _evolve(new, held_since=now)
    if was and not now_held:
        pause = now - old.held_since if old.held_since is not None else 0.0
        new = _evolve(new, held_since=None,
                      deadline=None if new.deadline is None else new.deadline + pause,
                      deadline_cap=None if new.deadline_cap is None else new.deadline_cap + pause)
        if is_active(new) and new.state in _DRIVING:
            new = _evolve(new, state=Phase.PREPARE_MAP, plan_reason="resume", plan_requested_at=None,
                          plan_attempts=0, settle_count=0, aligning=False, progress_ref=None,
                          goal_ref=None, recovery=None, recovery_ref=None, recovery_since=None, enter_count=0, swerving=False)
    return new


def _budget(length: float, cfg: NavigatorConfig) -> float:
    return cfg.timeout_factor * length / cfg.cruise_speed + cfg.timeout_margin_s


def _on_map_ready(s: NavState, ev: MapReady, now: float, cfg: NavigatorConfig) -> Step | None:
    state = Phase.STOP if s.state is Phase.INITIALISE else s.state
    return _evolve(s, map_ready=True, state=state, last_stamp=now), ()


def _on_goal(s: NavState, ev: GoalReceived, now: float, cfg: NavigatorConfig) -> Step | None:
    gid = _text("GoalReceived.goal_id", ev.goal_id)
    x, y = _num("GoalReceived.x", ev.x), _num("GoalReceived.y", ev.y)
    theta = None if ev.theta is None else _wrap(_num("GoalReceived.theta", ev.theta))
    if ev.tolerance is None:
        tol = cfg.goal_tolerance
    else:
        tol = _num("GoalReceived.tolerance", ev.tolerance)
        if tol <= 0:
            raise InvalidEvent(f"GoalReceived.tolerance must be > 0 m, got {tol}")
        tol = max(tol, cfg.min_goal_tolerance)   # finer than the base can hold (the node says so)
    goal = ActiveGoal(gid, x, y, theta, tol, now)
    effects: tuple[Effect, ...] = ()
    if is_active(s):
        g = s.goal
        assert g is not None
        if (g.goal_id, g.x, g.y, g.theta, g.tolerance) == (gid, x, y, theta, tol):
            return None     # the same goal sent again: keep going
        if g.goal_id != gid:
            s, effects = _finish(s, now, OutcomeKind.PREEMPTED, f"preempted by goal {gid}")
        # else: the active goal's own id with a new target re-aims it (planned afresh); its one result
        # comes when it ends, not a "preempted" under the very id that goes on
    s2 = _evolve(s, state=Phase.PREPARE_MAP, goal=goal, waypoints=(), tails=(), wp_index=0,
                 path_cost=None, started=now, deadline=None, deadline_cap=None, budget_max=0.0, replans=0,
                 replans_stalled=0,
                 avoidance_episodes=0, outcome=None, finished_at=None, settle_count=0, aligning=False,
                 distance_remaining=None, plan_reason="goal", plan_requested_at=None,
                 plan_attempts=0, last_stamp=now, progress_ref=None, goal_ref=None, goal_stalls=0,
                 recovery_level=0, ladder_best=None, recovery=None, recovery_why=None, escape=False, stall_ref=None,
                 recovery_ref=None, recovery_since=None, trail=(), enter_count=0, swerving=False, last_nav_replan=None)
    return s2, effects


def _on_cancel(s: NavState, ev: CancelReceived, now: float, cfg: NavigatorConfig) -> Step | None:
    if ev.goal_id is not None and not isinstance(ev.goal_id, str):
        raise InvalidEvent(f"CancelReceived.goal_id must be a string or None, got {ev.goal_id!r}")
    if not is_active(s):
        return None
    assert s.goal is not None
    if ev.goal_id not in (None, "") and ev.goal_id != s.goal.goal_id:
        return None
    return _finish(_evolve(s, last_stamp=now), now, OutcomeKind.CANCELLED, "cancelled")


def _on_estop(s: NavState, ev: EstopReceived, now: float, cfg: NavigatorConfig) -> Step | None:
    if not isinstance(ev.engaged, (bool, np.bool_)):
        raise InvalidEvent(f"EstopReceived.engaged must be a bool, got {ev.engaged!r}")
    engaged = bool(ev.engaged)
    s2 = _rehold(s, _evolve(s, estopped=engaged, last_stamp=now), now)
    return s2, ((ZERO,) if engaged else ())


def _on_fault(s: NavState, ev: Fault, now: float, cfg: NavigatorConfig) -> Step | None:
    reason = _text("Fault.reason", ev.reason)
    since = s.fault_since if s.fault is not None else now
    return _rehold(s, _evolve(s, fault=reason, fault_since=since, last_stamp=now), now), (ZERO,)


def _on_fault_cleared(s: NavState, ev: FaultCleared, now: float, cfg: NavigatorConfig) -> Step | None:
    if s.fault is None:
        return None
    return _rehold(s, _evolve(s, fault=None, fault_since=None, last_stamp=now), now), ()


def _on_plan_ready(s: NavState, ev: PlanReady, now: float, cfg: NavigatorConfig) -> Step | None:
    gid = _text("PlanReady.goal_id", ev.goal_id)
    wps = _waypoints(ev.waypoints)
    cost = _num("PlanReady.cost", ev.cost)
    if cost < 0:
        raise InvalidEvent(f"PlanReady.cost must be >= 0 m, got {cost}")
    _text("PlanReady.reason", ev.reason, allow_empty=True)
    g = s.goal
    if not is_active(s) or g is None or gid != g.goal_id or ev.stamp < g.stamp or _held(s) \
            or _for_another_target(g, ev.goal):
        return None     # another goal's, a previous incarnation's or target's, or void until the hold ends
    if s.state is Phase.PREPARE_MAP and not s.map_ready:
        return None
    lx, ly = wps[-1]
    if math.hypot(lx - g.x, ly - g.y) <= max(g.tolerance, cfg.waypoint_tolerance):
        wps = wps[:-1] + ((g.x, g.y),)
    else:
        wps = wps + ((g.x, g.y),)

    first = not s.waypoints
    counted = not first and s.plan_reason != "resume"
    replans = s.replans + (1 if counted else 0)
    stalled = s.replans_stalled + (1 if counted else 0)
    s = _evolve(s, last_stamp=now)
    if stalled > cfg.max_replans:
        s = _evolve(s, replans=replans, replans_stalled=stalled)
        return _finish(s, now, OutcomeKind.UNREACHABLE,
                       f"too many replans without progress ({stalled} > {cfg.max_replans})")
    length = max(cost, path_length(wps, s.last_pose))
    budget = _budget(length, cfg)
    if first or s.deadline is None or s.deadline_cap is None:
        deadline = now + budget
        cap = now + budget * (1.0 + cfg.max_deadline_extension)
        budget_max = budget
    else:
        # a way found longer than any before (the first plan's was through what looked open) moves
        # the cap as if the goal's first plan had been that long; a robot circling a surrounded
        # goal on ways of about one length does not
        budget_max = max(s.budget_max, budget)
        cap = s.deadline_cap + (budget_max - s.budget_max) * (1.0 + cfg.max_deadline_extension)
        deadline = min(cap, max(s.deadline, now + budget))
    state = Phase.AVOID_OBSTACLES if s.state is Phase.AVOID_OBSTACLES else Phase.FOLLOW_PATH
    # A plan the navigator asked for after a recovery (or the first one) restarts the progress
    # window; one the planner sends on its own (blocked, cheaper) does not, or a planner that keeps
    # re-routing a robot which never moves would hide it from the progress check.
    restart = first or s.plan_reason in ("clear", "recovery", "resume", "goal")
    s2 = _evolve(s, state=state, waypoints=wps, tails=_tails(wps), wp_index=0, path_cost=cost,
                 deadline=deadline, deadline_cap=cap, budget_max=budget_max, replans=replans,
                 replans_stalled=stalled, aligning=False,
                 settle_count=s.settle_count if state is Phase.AVOID_OBSTACLES else 0,
                 distance_remaining=path_length(wps, s.last_pose), plan_reason=None,
                 plan_requested_at=None, plan_attempts=0, recovery=None, recovery_ref=None,
                 recovery_since=None, enter_count=0, swerving=False,
                 progress_ref=None if restart else s.progress_ref,
                 goal_ref=None if first else _new_path_goal_ref(s.goal_ref, now if restart else None),
                 path_start=None if s.last_pose is None else (s.last_pose[0], s.last_pose[1]))
    return s2, ()


def _on_plan_failed(s: NavState, ev: PlanFailed, now: float, cfg: NavigatorConfig) -> Step | None:
    gid = _text("PlanFailed.goal_id", ev.goal_id)
    kind = _text("PlanFailed.kind", ev.kind)
    reason = _text("PlanFailed.reason", ev.reason, allow_empty=True)
    g = s.goal
    if not is_active(s) or g is None or gid != g.goal_id or ev.stamp < g.stamp or _for_another_target(g, ev.goal):
        return None
    # The goal's own fault, found before it ever had a path: it is refused, not pursued and failed.
    refused = not s.waypoints and kind in _REFUSING
    why = f"{kind}: {reason}" if reason else kind
    pose = s.last_pose
    if s.waypoints and kind == _NO_PATH and pose is not None and not _held(s):
        # Under way, the walls have not changed since the first plan found a way: what closed it is
        # learned objects (a walker in a doorway, someone standing at the goal). Not unreachable
        # yet: recover (back off, re-scan, forget what is near, wait for it to pass) and plan
        # again; only once the recoveries are spent does the goal end unreachable.
        if s.state is Phase.RECOVERY:
            return None          # one is running, and asks for a plan when it is done
        s = _evolve(s, last_stamp=now)
        if s.recovery_level < len(cfg.recoveries):
            s2, eff = _start_recovery(s, pose, now, cfg, why=why)
            # motion comes with the next scan's Tick (one command per scan); here the robot stops
            return s2, tuple(ZERO if isinstance(e, Command) else e for e in eff)
        tried = ", ".join(cfg.recoveries)
        return _finish(s, now, OutcomeKind.UNREACHABLE, f"{why} (after the recoveries: {tried})" if tried else why)
    return _finish(_evolve(s, last_stamp=now), now, OutcomeKind.REFUSED if refused else OutcomeKind.UNREACHABLE, why)


def _for_another_target(g: ActiveGoal, planned_for: tuple[float, float] | None) -> bool:
    """A plan made for this goal id's earlier target: the goal was re-aimed (same id, new x, y)
    within the scan that its plan for the old target came back in."""
    if planned_for is None:
        return False
    px, py = _num("Plan.goal[0]", planned_for[0]), _num("Plan.goal[1]", planned_for[1])
    return math.hypot(px - g.x, py - g.y) > 1e-6


_REFUSING = ("goal_blocked", "goal_off_map")
_NO_PATH = "no_path"


def _request(s: NavState, pose: tuple[float, float, float], now: float,
             reason: str, attempts: int) -> tuple[NavState, tuple[Effect, ...]]:
    assert s.goal is not None
    s2 = _evolve(s, state=Phase.PLAN_PATH, plan_reason=reason, plan_requested_at=now,
                 plan_attempts=attempts, settle_count=0, stall_ref=None)
    return s2, (ZERO, RequestPlan(s.goal.goal_id, pose, (s.goal.x, s.goal.y), reason))


def _at_goal(s: NavState, pose: tuple[float, float, float], now: float,
             cfg: NavigatorConfig) -> tuple[NavState, tuple[Effect, ...]] | None:
    """Reached, or turning to the goal's theta; None while not yet within tolerance."""
    g = s.goal
    assert g is not None
    if not s.aligning and math.hypot(pose[0] - g.x, pose[1] - g.y) > g.tolerance:
        return None
    if g.theta is None:
        return _finish(s, now, OutcomeKind.REACHED, None)
    err = _wrap(g.theta - pose[2])
    if abs(err) <= cfg.heading_tolerance:
        return _finish(s, now, OutcomeKind.REACHED, None)
    # Turning on the spot needs no avoidance for a disc robot, so the avoider is not consulted.
    rate = max(cfg.min_align_rate, min(cfg.max_turn_rate, cfg.align_gain * abs(err)))
    s2 = _evolve(s, state=Phase.FOLLOW_PATH, aligning=True, settle_count=0, distance_remaining=0.0,
                 wp_index=len(s.waypoints) - 1)
    return s2, (Command(0.0, math.copysign(rate, err)),)


def _avoid_command(avoid: AvoidInput, cfg: NavigatorConfig) -> Command:
    return Command(min(float(avoid.v), cfg.cruise_speed),
                   _clamp(float(avoid.w), -cfg.max_turn_rate, cfg.max_turn_rate))


# The fleet hook (navd.fleet, in the avoider node): an avoidance answer with this reason holds the
# robot (v = w = 0) while it gives way to another robot in a narrow passage. The navigator drives
# that command as any other; it only keeps the wait out of the progress check and the deadline.
GIVE_WAY = "give_way"


def _giving_way(avoid: AvoidInput | None) -> bool:
    return avoid is not None and getattr(avoid, "reason", "") == GIVE_WAY


def _on_tick(s: NavState, ev: Tick, now: float, cfg: NavigatorConfig,
             pose: tuple[float, float, float]) -> Step:
    # no avoider answer reads as an idle one (not active: its v and w are never looked at)
    avoid: AvoidInput = ev.avoid if ev.avoid is not None else _IDLE
    if _held(s) or s.state in (Phase.INITIALISE, Phase.STOP):
        return s, (ZERO,)
    assert s.goal is not None
    if s.state is Phase.PREPARE_MAP:
        if not s.map_ready:
            return s, (ZERO,)
        return _request(s, pose, now, s.plan_reason or "goal", 1)
    if s.state is Phase.PLAN_PATH:
        if s.plan_requested_at is not None and now - s.plan_requested_at > cfg.plan_timeout_s and \
                (ev.plan_wait_wall is None or ev.plan_wait_wall > cfg.plan_timeout_s):
            if s.plan_attempts <= cfg.plan_retries:
                return _request(s, pose, now, s.plan_reason or "goal", s.plan_attempts + 1)
            return _finish(s, now, OutcomeKind.FAULT,
                           f"planner did not answer within {cfg.plan_timeout_s:g} s "
                           f"({s.plan_attempts} requests)")
        return s, (ZERO,)

    if s.state is Phase.RECOVERY:
        return _recover(s, pose, now, cfg)
    done = _at_goal(s, pose, now, cfg)
    if done is not None:
        return done
    if _giving_way(avoid):
        # the fleet hook holds the robot for another one: waiting is not a lack of progress
        s = _evolve(s, progress_ref=(pose[0], pose[1], now), goal_ref=None)
    elif not s.aligning:
        s, stuck = _progress(s, pose, now, cfg)
        if stuck is not None:
            return stuck
    v_f, w_f, idx, remaining = _follow(pose, s.waypoints, s.wp_index, cfg, s.tails)
    s = _evolve(s, wp_index=idx, distance_remaining=remaining)
    if not s.aligning and not _giving_way(avoid):
        s, stuck = _goal_progress(s, pose, remaining, now, cfg)
        if stuck is not None:
            return stuck
    active = ev.avoid is not None and bool(avoid.active)
    if ev.avoid is not None and avoid.controller != "fuzzy":
        # A trajectory controller (navd.dwa) follows the path and avoids in one: its answer is the
        # command. Without one yet (it has not seen this path), the pure-pursuit follower drives.
        if s.state is Phase.AVOID_OBSTACLES:
            s = _evolve(s, state=Phase.FOLLOW_PATH, settle_count=0)
        if active:
            s = _controller_episode(s, avoid, v_f, w_f, cfg)
            s, escape = _stall_watch(s, avoid, pose, now, cfg)
            if escape is not None:
                return escape
            return s, (_avoid_command(avoid, cfg),)
        return s, (Command(v_f, w_f),)

    if s.state is Phase.FOLLOW_PATH:
        disagree = active and (abs(avoid.w - w_f) > cfg.avoid_enter_dw or avoid.v < v_f - cfg.avoid_enter_dv)
        if disagree and s.enter_count + 1 >= cfg.avoid_enter_scans:
            s = _evolve(s, state=Phase.AVOID_OBSTACLES, settle_count=0, enter_count=0,
                        avoidance_episodes=s.avoidance_episodes + 1)
            return s, (_avoid_command(avoid, cfg),)
        s = _evolve(s, enter_count=s.enter_count + 1 if disagree else 0)
        if active and avoid.v < v_f:
            # Close to something but steering agrees (or not for long yet): take the avoider's
            # caution, keep the arc.
            scale = max(float(avoid.v), 0.0) / v_f
            return s, (Command(v_f * scale, w_f * scale),)
        return s, (Command(v_f, w_f),)

    # AVOID_OBSTACLES
    if not active:
        return _leave_avoidance(s, pose, now, cfg, v_f, w_f)
    settle = s.settle_count + 1 if abs(avoid.w) < cfg.settle_turn_rate else 0
    if settle >= cfg.settle_scans:
        return _leave_avoidance(s, pose, now, cfg, v_f, w_f)
    return _evolve(s, settle_count=settle), (_avoid_command(avoid, cfg),)


def _controller_episode(s: NavState, avoid: AvoidInput, v_f: float, w_f: float, cfg: NavigatorConfig) -> NavState:
    """Count avoidance episodes under a trajectory controller as the fuzzy avoider's are counted:
    one starts when its command has departed from the path follower's (turn by more than
    ``avoid_enter_dw`` or slower by more than ``avoid_enter_dv``) for ``avoid_enter_scans`` scans,
    and ends after ``settle_scans`` scans of agreement. Only a figure: the controller drives either way."""
    disagree = abs(avoid.w - w_f) > cfg.avoid_enter_dw or avoid.v < v_f - cfg.avoid_enter_dv or not avoid.ok
    if not s.swerving:
        if disagree and s.enter_count + 1 >= cfg.avoid_enter_scans:
            return _evolve(s, swerving=True, enter_count=0, settle_count=0,
                           avoidance_episodes=s.avoidance_episodes + 1)
        return _evolve(s, enter_count=s.enter_count + 1 if disagree else 0)
    settle = 0 if disagree else s.settle_count + 1
    if settle >= cfg.settle_scans:
        return _evolve(s, swerving=False, settle_count=0)
    return _evolve(s, settle_count=settle)


def _path_distance(pose: tuple[float, float, float], wps: Waypoints, idx: int,
                   start: tuple[float, float] | None) -> float:
    """Distance from the robot to the rest of the path (the leg into waypoint idx and beyond; the
    first leg starts where the robot was when the path arrived)."""
    px, py = pose[0], pose[1]
    best = math.hypot(wps[idx][0] - px, wps[idx][1] - py)
    if idx == 0 and start is not None:
        best = min(best, _seg_dist(px, py, start[0], start[1], wps[0][0], wps[0][1]))
    for j in range(max(idx, 1), len(wps)):
        ax, ay = wps[j - 1]
        bx, by = wps[j]
        best = min(best, _seg_dist(px, py, ax, ay, bx, by))
    return best


_STALL_MOVE = 0.05                 # m: a robot that stays this near where it was is standing still (the stall watch)
_STALL_TURN = math.radians(30.0)   # rad: ... and within this of the heading it had


def _stall_watch(s: NavState, avoid: AvoidInput, pose: tuple[float, float, float], now: float,
                 cfg: NavigatorConfig) -> tuple[NavState, tuple[NavState, tuple[Effect, ...]] | None]:
    """The stall watch (``cfg.stall_time_s``): (state, None), or (state, the escape's first step)
    when the robot has stayed within _STALL_MOVE of where it was and _STALL_TURN of its heading
    for that long and the trajectory controller's answer is not ok. Answers that are ok do not
    end a stall: a blocked answer's turn away and the score's turn back can alternate with the
    robot creeping a few cm in seconds (fast robot, office seed 41, run 78: 6 s).

    Such an answer stops the robot (v = 0) and turns it toward the carrot (or the open heading
    nearest it) only when that is safe and off the heading, so a reading inside the body ahead ("contact": readings
    sample a surface the robot crept up to within a few mm, with noise) or a carrot dead ahead
    behind a wall keeps it still until a progress check fires (10 s). Reversing along the trail
    is the way out: it is where the body has just been, and the laser does not see behind. The
    escape is not a rung of the ladder: a goal that keeps stalling gets no nearer, and the check
    of progress toward the goal climbs the ladder as before."""
    if cfg.stall_time_s <= 0:
        return s, None
    ref = s.stall_ref
    if ref is None or math.hypot(pose[0] - ref[0], pose[1] - ref[1]) > _STALL_MOVE \
            or abs(_wrap(pose[2] - ref[2])) > _STALL_TURN:
        return _evolve(s, stall_ref=(pose[0], pose[1], pose[2], now)), None
    if avoid.ok or now - ref[3] < cfg.stall_time_s or _backoff_target(s, pose, cfg) is None:
        return s, None            # (nothing driven to back along: the progress checks decide)
    why = getattr(avoid, "reason", "") or "not ok"
    return s, _begin_recovery(s, "backoff", pose, now, cfg, stall_ref=None, escape=True, enter_count=0,
                              settle_count=0, recovery_why=f"standing still for {now - ref[3]:.1f} s, the "
                              f"local controller finding no way forward ({why})")


def _leave_avoidance(s: NavState, pose: tuple[float, float, float], now: float, cfg: NavigatorConfig,
                     v_f: float, w_f: float) -> tuple[NavState, tuple[Effect, ...]]:
    """Back on the current path when it is near; a new path only when the robot is far off it."""
    far = _path_distance(pose, s.waypoints, s.wp_index, s.path_start) > cfg.rejoin_distance
    recent = s.last_nav_replan is not None and now - s.last_nav_replan < cfg.min_replan_interval_s
    if far and not recent:
        s2, eff = _request(_evolve(s, last_nav_replan=now), pose, now, "avoided", 1)
        return s2, eff
    return _evolve(s, state=Phase.FOLLOW_PATH, settle_count=0, enter_count=0), (Command(v_f, w_f),)


# -- progress and recovery ----------------------------------------------------------------------


def _progress(s: NavState, pose: tuple[float, float, float], now: float,
              cfg: NavigatorConfig) -> tuple[NavState, tuple[NavState, tuple[Effect, ...]] | None]:
    """Track progress; (state, None) while it is made, (state, recovery transition) when not."""
    px, py = pose[0], pose[1]
    trail = s.trail
    if not trail or math.hypot(px - trail[-1][0], py - trail[-1][1]) >= _TRAIL_STEP:
        trail = (trail + ((px, py),))[-_TRAIL_LEN:]
    ref = s.progress_ref
    if ref is None:
        return _evolve(s, progress_ref=(px, py, now), trail=trail), None
    if math.hypot(px - ref[0], py - ref[1]) >= cfg.progress_distance:
        # (without the check toward the goal, displacement is what resets the replan count and the
        # recovery ladder; with it, only progress toward the goal does (_goal_progress): a robot
        # that backs off and drives up to the same gap again moves 0.5 m each time, and a ladder
        # reset by that never got past its first rung, nor the goal to "stuck")
        goal_check = cfg.goal_progress_time_s > 0
        return _evolve(s, progress_ref=(px, py, now), trail=trail,
                       recovery_level=s.recovery_level if goal_check else 0,
                       replans_stalled=s.replans_stalled if goal_check else 0), None
    s = _evolve(s, trail=trail)
    if now - ref[2] <= cfg.progress_time_s:
        return s, None
    return s, _start_recovery(s, pose, now, cfg)


def _goal_progress(s: NavState, pose: tuple[float, float, float], remaining: float, now: float,
                   cfg: NavigatorConfig) -> tuple[NavState, tuple[NavState, tuple[Effect, ...]] | None]:
    """Progress toward the goal: the path left must shrink by progress_distance within
    goal_progress_time_s. Displacement alone (``_progress``) is fooled by a robot that rocks to
    and fro by more than progress_distance beside an obstacle; this is not.

    What counts is the signed shrinking of the path left, tick to tick, summed: a swing back costs
    what the swing forward gained. When a new path comes, the step from the last counted pose is
    measured on the new path, so the jump in the path left (a detour found, a dead end seen) is
    neither gained nor lost, while the way driven meanwhile (in a recovery, say) still counts: a
    planner that re-routes a rocking robot does not hide it, and a robot driving a longer way than
    it hoped is not taken for stuck.

    Each time this check fires it climbs one rung higher on the recovery ladder than the time
    before (a swing resets the displacement check's rung, not this), until the goal ends
    ``stuck``; progress toward the goal starts it again at the bottom."""
    if cfg.goal_progress_time_s <= 0:
        return s, None
    ref = s.goal_ref
    here = (remaining, pose[0], pose[1])
    if ref is None:                                  # a new goal
        return _evolve(s, goal_ref=(0.0, now) + here), None
    credit, since, last, lx, ly = ref
    if last is None:                                 # a new path: where the last tick was, on it
        last = _follow((lx, ly, 0.0), s.waypoints, 0, cfg, s.tails)[3]
    credit += last - remaining
    if credit >= cfg.progress_distance:
        # the ladder starts again at the bottom only when the robot has come progress_distance
        # nearer the goal than at its last reset: a robot that circles a goal it cannot reach (or
        # drives up to one gap again and again) gains along each new path but no nearer than before
        level, best = s.recovery_level, s.ladder_best
        if s.goal is not None:
            d = math.hypot(pose[0] - s.goal.x, pose[1] - s.goal.y)
            if best is None or d <= best - cfg.progress_distance:
                level, best = 0, d
        return _evolve(s, goal_ref=(0.0, now) + here, goal_stalls=0, replans_stalled=0, recovery_level=level,
                       ladder_best=best), None
    if now - since <= cfg.goal_progress_time_s:
        return _evolve(s, goal_ref=(credit, since) + here), None
    s = _evolve(s, recovery_level=max(s.recovery_level, s.goal_stalls), goal_stalls=s.goal_stalls + 1,
                goal_ref=(credit, now) + here)       # the count goes on: a swing back is still owed
    return s, _start_recovery(s, pose, now, cfg, why=(
        f"no progress toward the goal: the path left shrank by {max(credit, 0.0):.2f} m in "
        f"{now - since:.0f} s ({cfg.progress_distance:g} m needed within {cfg.goal_progress_time_s:g} s)"))


def _new_path_goal_ref(ref: GoalRef | None, restart: float | None) -> GoalRef | None:
    """A new path measures the path left anew (see _goal_progress). A path the navigator asked
    for after a recovery restarts the time (at `restart`); one the planner sent on its own
    (blocked, cheaper) keeps it. The count is kept either way: a swing back is still owed."""
    if ref is None:
        return None
    credit, since, _, lx, ly = ref
    return (credit, since if restart is None else restart, None, lx, ly)


def _start_recovery(s: NavState, pose: tuple[float, float, float], now: float,
                    cfg: NavigatorConfig, why: str | None = None) -> tuple[NavState, tuple[Effect, ...]]:
    """The next recovery of the ladder (``cfg.recoveries``); STUCK once it is spent, with `why`
    (what set it off; lack of progress when None) in the reason."""
    level = s.recovery_level
    if why is None:
        why = f"no progress of {cfg.progress_distance:g} m in {cfg.progress_time_s:g} s"
    if level >= len(cfg.recoveries):
        tried = ", ".join(cfg.recoveries) or "none configured"
        return _finish(s, now, OutcomeKind.STUCK, f"{why}, after the recoveries ({tried})")
    kind = cfg.recoveries[level]
    s = _evolve(s, recovery_level=level + 1, progress_ref=None, enter_count=0, settle_count=0, recovery_why=why,
                escape=False, stall_ref=None)
    if kind == "clear":
        return _request(s, pose, now, "clear", 1)
    if kind == "backoff" and _backoff_target(s, pose, cfg) is None:
        return _request(s, pose, now, "recovery", 1)     # nothing driven to back along
    return _begin_recovery(s, kind, pose, now, cfg)


def _begin_recovery(s: NavState, kind: str, pose: tuple[float, float, float], now: float,
                    cfg: NavigatorConfig, **changes: Any) -> tuple[NavState, tuple[Effect, ...]]:
    """Enter RECOVERY running `kind` (and `changes`), and take its first step."""
    # rotate: (x, y, last theta, angle turned); backoff: (x, y, theta, trail index being backed to)
    start = float(len(s.trail) - 1) if kind == "backoff" else 0.0
    s = _evolve(s, state=Phase.RECOVERY, recovery=kind, recovery_since=now,
                recovery_ref=(pose[0], pose[1], pose[2], start), **changes)
    return _recover(s, pose, now, cfg)


def _backoff_target(s: NavState, pose: tuple[float, float, float],
                    cfg: NavigatorConfig) -> tuple[float, float] | None:
    """Whether there is a driven trail of recovery_backoff to back along: its far end, or None."""
    run = 0.0
    t = s.trail
    for j in range(len(t) - 1, 0, -1):
        run += math.hypot(t[j][0] - t[j - 1][0], t[j][1] - t[j - 1][1])
        if run >= cfg.recovery_backoff:
            return t[j - 1]
    return None


_BACK_STEP = 0.08    # m: a trail point this near is passed; the next one back is steered to
_BACK_ALIGN = math.radians(10.0)   # rad: reversing blind, the rear first turns to the trail this nearly:
                                   # an arc backed at a larger angle leaves the swept trail sideways


def _recover(s: NavState, pose: tuple[float, float, float], now: float,
             cfg: NavigatorConfig) -> tuple[NavState, tuple[Effect, ...]]:
    """One scan of the running recovery; when it is done, ask for a plan from where the robot is."""
    assert s.recovery_ref is not None and s.recovery_since is not None
    x0, y0, th_prev, acc = s.recovery_ref
    elapsed = now - s.recovery_since
    kind = s.recovery
    if kind == "rotate":
        acc += abs(_wrap(pose[2] - th_prev))
        limit = 2.0 * cfg.recovery_rotate / cfg.max_turn_rate + 2.0
        if acc >= cfg.recovery_rotate or elapsed > limit:
            return _request(s, pose, now, "recovery", 1)
        s = _evolve(s, recovery_ref=(x0, y0, pose[2], acc))
        t = target(s)
        side = 1.0
        if t is not None:
            side = 1.0 if _wrap(math.atan2(t[1] - pose[1], t[0] - pose[0]) - pose[2]) >= 0 else -1.0
        return s, (Command(0.0, side * cfg.max_turn_rate),)
    if kind == "backoff":
        # Reverse *along* the driven trail, point by point (the laser does not see behind; the
        # trail is where the body has just been), not straight to a point some way back, which may
        # cut a corner the robot drove round.
        trail = s.trail
        j = int(acc)
        while j > 0 and (math.hypot(trail[j][0] - pose[0], trail[j][1] - pose[1]) < _BACK_STEP
                         or math.hypot(trail[j - 1][0] - pose[0], trail[j - 1][1] - pose[1])
                         <= math.hypot(trail[j - 1][0] - trail[j][0], trail[j - 1][1] - trail[j][1])):
            j -= 1         # passed: nearer the point before it than this one is
        start = len(trail) - 1
        # along the trail from its end to trail[j + 1], then along the leg being backed (to trail[j]);
        # negative before trail[j + 1], which counts as passed up to _BACK_STEP early
        backed = sum(math.hypot(trail[i][0] - trail[i - 1][0], trail[i][1] - trail[i - 1][1]) for i in range(j + 2, start + 1))
        if j < start:
            ax, ay = trail[j + 1]
            leg = math.hypot(trail[j][0] - ax, trail[j][1] - ay)
            if leg > 0.0:
                backed += ((pose[0] - ax) * (trail[j][0] - ax) + (pose[1] - ay) * (trail[j][1] - ay)) / leg
        limit = 2.0 * cfg.recovery_backoff / cfg.recovery_backoff_speed + 2.0
        if j <= 0 or backed >= cfg.recovery_backoff or elapsed > limit:
            # the trail ends where the robot backed to: driven forward again, it must not read as
            # a zigzag (the next backoff would count the way out and back as metres backed)
            s = _evolve(s, trail=trail[:max(j, 0) + 1])
            return _request(s, pose, now, "escape" if s.escape else "recovery", 1)
        s = _evolve(s, recovery_ref=(x0, y0, th_prev, float(j)))
        goal = trail[j]
        rear = pose[2] + math.pi
        err = _wrap(math.atan2(goal[1] - pose[1], goal[0] - pose[0]) - rear)
        w = _clamp(cfg.align_gain * err, -cfg.max_turn_rate, cfg.max_turn_rate)
        v = 0.0 if abs(err) > _BACK_ALIGN else -cfg.recovery_backoff_speed
        return s, (Command(v, w),)
    # wait
    if elapsed >= cfg.recovery_wait_s:
        return _request(s, pose, now, "recovery", 1)
    return s, (ZERO,)


_HANDLERS: dict[type, Callable[[NavState, Any, float, NavigatorConfig], Step | None]] = {
    MapReady: _on_map_ready,
    GoalReceived: _on_goal,
    CancelReceived: _on_cancel,
    EstopReceived: _on_estop,
    PlanReady: _on_plan_ready,
    PlanFailed: _on_plan_failed,
    Fault: _on_fault,
    FaultCleared: _on_fault_cleared,
}


def step(s: NavState, ev: Event, cfg: NavigatorConfig) -> tuple[NavState, tuple[Effect, ...]]:
    """One transition. A Tick yields exactly one Command; other events at most one (zero) Command.

    Effects are ordered: the Command first (stop before anything else), then Finished, then
    RequestPlan. Raises InvalidEvent for malformed events (see the module docstring).
    """
    if not isinstance(cfg, NavigatorConfig):
        raise NavigatorError(f"cfg must be a NavigatorConfig, got {type(cfg).__name__}")
    if not isinstance(s, NavState):
        raise NavigatorError(f"s must be a NavState, got {type(s).__name__}")
    if type(ev) is Tick:
        s2, effects = _step_tick(s, ev, cfg)
        return s2, _guarded(effects, ev.avoid)
    handler = _HANDLERS.get(type(ev))
    if handler is None:
        raise InvalidEvent(f"unknown event type {type(ev).__name__}")
    stamp = _num(f"{type(ev).__name__}.stamp", getattr(ev, "stamp", None))
    now = stamp if s.last_stamp is None else max(stamp, s.last_stamp)
    expired = _expire(s, now, cfg)
    if expired is None:
        result = handler(s, ev, now, cfg)
        return (s, ()) if result is None else result
    s1, pre = expired
    s1 = _evolve(s1, last_stamp=now)
    result = handler(s1, ev, now, cfg)
    if result is None:
        return s1, pre
    s2, effects = result
    # At most one Command per event: the expiry has already stopped the robot.
    return s2, pre + tuple(e for e in effects if not isinstance(e, Command))


def _guarded(effects: tuple[Effect, ...], avoid: AvoidInput | None) -> tuple[Effect, ...]:
    """Cap forward speed by the collision guard's limit for this scan (navd.guard), if the avoid
    input carries one. Turning is left alone: a disc turning on the spot hits nothing."""
    v_limit = None if avoid is None else avoid.v_limit
    if v_limit is None or not (v_limit >= 0):
        return effects
    return tuple(Command(min(e.v, float(v_limit)), e.w) if isinstance(e, Command) and e.v > v_limit else e
                 for e in effects)


def _step_tick(s: NavState, ev: Tick, cfg: NavigatorConfig) -> tuple[NavState, tuple[Effect, ...]]:
    # Validate before anything, so a bad Tick changes nothing even when a deadline is due.
    stamp = _num("Tick.stamp", ev.stamp, (ZERO,))
    pose = _pose(ev.pose, (ZERO,))
    _check_avoid(ev.avoid, (ZERO,))
    if s.last_stamp is not None and stamp < s.last_stamp - cfg.stale_after_s:
        return s, (ZERO,)
    now = stamp if s.last_stamp is None else max(stamp, s.last_stamp)
    if _giving_way(ev.avoid) and s.last_stamp is not None and s.deadline is not None and is_active(s):
        # giving way to another robot (the fleet hook): the wait does not eat the goal's deadline
        dt = now - s.last_stamp
        s = _evolve(s, deadline=s.deadline + dt,
                    deadline_cap=None if s.deadline_cap is None else s.deadline_cap + dt)
    s = _evolve(s, last_stamp=now, last_pose=pose)
    expired = _expire(s, now, cfg)
    if expired is not None:
        return expired
    return _on_tick(s, ev, now, cfg, pose)


# -- reporting ----------------------------------------------------------------------------------


def target(s: NavState) -> tuple[float, float] | None:
    """The waypoint being driven to (for the avoider's ZE rule and for monitoring)."""
    if s.state not in (Phase.FOLLOW_PATH, Phase.AVOID_OBSTACLES, Phase.RECOVERY) or not s.waypoints:
        return None
    return s.waypoints[min(s.wp_index, len(s.waypoints) - 1)]


def eta(s: NavState, cfg: NavigatorConfig) -> float | None:
    """Estimated seconds still to go (distance remaining at cruise speed), None when not driving."""
    if not is_active(s) or s.state is Phase.PREPARE_MAP or s.distance_remaining is None:
        return None
    return s.distance_remaining / cfg.cruise_speed


@dataclass(frozen=True)
class Summary:
    """What the state topic says of the navigator (navd.messages.State, less its stamp)."""
    state: str
    goal_id: str | None
    outcome: str | None
    reason: str | None
    distance_remaining: float | None
    elapsed: float | None
    eta: float | None
    replans: int
    avoidance_episodes: int
    x: float | None
    y: float | None
    theta: float | None
    target: tuple[float, float] | None
    estop: bool
    fault: str | None


def summary(s: NavState, cfg: NavigatorConfig | None = None) -> Summary:
    """The state topic's view of `s`. Pass cfg for a correct eta."""
    cfg = cfg if cfg is not None else NavigatorConfig()
    end = s.finished_at if s.finished_at is not None else s.last_stamp
    elapsed = None if s.started is None or end is None else max(0.0, end - s.started)
    reason = s.outcome.reason if s.outcome is not None else s.fault
    if reason is None and s.recovery is not None:
        rung = "escape" if s.escape else f"{s.recovery_level} of {len(cfg.recoveries)}"
        reason = f"recovery {s.recovery} ({rung}): {s.recovery_why or 'no progress'}"
    pose = s.last_pose
    t = target(s)
    return Summary(
        state=s.state.value,
        goal_id=s.goal.goal_id if s.goal is not None else None,
        outcome=s.outcome.kind.value if s.outcome is not None else None,
        reason=reason,
        distance_remaining=s.distance_remaining,
        elapsed=elapsed,
        eta=eta(s, cfg),
        replans=s.replans,
        avoidance_episodes=s.avoidance_episodes,
        x=pose[0] if pose is not None else None,
        y=pose[1] if pose is not None else None,
        theta=pose[2] if pose is not None else None,
        target=None if t is None else (float(t[0]), float(t[1])),
        estop=s.estopped,
        fault=s.fault,
    )
