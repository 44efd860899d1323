"""Every message navd sends or receives: frozen, keyword-only msgspec Structs in SI units.

Theory of operation
-------------------
These Structs are the single schema of the wire. They are encoded as msgpack (compact, fast to
decode: a 361-reading scan decodes in microseconds). Goal, Cancel and Estop are also accepted as
JSON, so a person with a generic zenoh tool can send them; :mod:`navd.topics` says which topic
takes which.

Every field is bounded here, in its type, and the decoder enforces the bound (msgspec ``Meta``):
numbers that must be finite have finite limits (NaN fails every comparison, so it is refused too),
coordinates lie within ``WORLD_BOUND`` metres of the origin, arrays and strings have a maximum
length, and every closed set of names is a ``StrEnum`` (encoded as its string value, so the wire
is the same as a plain string; a value outside the set fails to decode, naming the field). A message that decodes is therefore safe to hand
to a core: nothing downstream has to guard against 1e308 or a million-element list. Constructing
a Struct in code does not check bounds (msgspec checks on decode); ``validate()`` does, for
callers such as navctl that build a message from user input. Cross-field rules live in
``_check()``, which the bus runs after decoding.

Stamps are seconds on the sender's clock (the simulator's clock in lockstep, the robot's
monotonic clock on hardware). The schema only keeps them finite: whether a stamp is plausible
(a restarted sender, a clock far ahead) is judged by :mod:`navd.clock` against the daemon's own
receive clock.

Non-finite values are allowed per field, by its type, never by name: ``Distance`` (and ``Range``)
is >= 0 with +inf allowed ("nothing near", "no path", "no return": ``Path.cost``,
``Avoidance.nearest`` and ``v_limit``, ``GroundTruth.clearance``); every other bounded number is
finite (its limits are finite, and NaN fails every comparison).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated

import msgspec
from msgspec import Meta

# -- bounds (one place) ---------------------------------------------------------------------------

WORLD_BOUND = 1e4          # m: |x|, |y| of anything in the map frame (a 20 km square)
STAMP_BOUND = 1e12         # s: finite; plausibility is the clock tracker's job
MAX_RANGES = 4096          # readings per scan (the LMS200 gives at most 721)
MAX_POINTS = 100_000       # waypoints / path points / cells per map update
MAX_CELL_INDEX = 1_000_000  # a grid side, in cells
MAX_ID = 128               # goal / device ids
MAX_REASON = 1024          # free-text reasons and details
MAX_LABEL = 64             # short labels (fuzzy terms, error kinds)
MAX_LAYERS = 100_000_000   # bytes of a map snapshot (one per cell)

Stamp = Annotated[float, Meta(ge=-STAMP_BOUND, le=STAMP_BOUND)]
Coord = Annotated[float, Meta(ge=-WORLD_BOUND, le=WORLD_BOUND)]
Angle = Annotated[float, Meta(ge=-1e6, le=1e6)]          # rad, unwrapped odometry may run up
ScanAngle = Annotated[float, Meta(ge=-2 * math.pi, le=2 * math.pi)]
Increment = Annotated[float, Meta(ge=-math.pi, le=math.pi)]
Speed = Annotated[float, Meta(ge=-100.0, le=100.0)]        # m/s or rad/s
Range = Annotated[float, Meta(ge=0.0)]                     # m; +inf = no return (NaN and < 0 refused)
RangeMax = Annotated[float, Meta(gt=0.0, le=1000.0)]
Distance = Annotated[float, Meta(ge=0.0)]                  # m, may be +inf ("nothing near", "no path")
Tolerance = Annotated[float, Meta(gt=0.0, le=1000.0)]
Resolution = Annotated[float, Meta(ge=1e-4, le=100.0)]
Cells = Annotated[int, Meta(ge=0, le=MAX_CELL_INDEX)]
Side = Annotated[int, Meta(ge=1, le=MAX_CELL_INDEX)]
Count = Annotated[int, Meta(ge=0, le=2**31 - 1)]
Fraction = Annotated[float, Meta(ge=0.0, le=1.0)]
Id = Annotated[str, Meta(max_length=MAX_ID)]
Reason = Annotated[str, Meta(max_length=MAX_REASON)]
Label = Annotated[str, Meta(max_length=MAX_LABEL)]
Point = tuple[Coord, Coord]
Cell = tuple[Cells, Cells]
FrameId = Annotated[str, Meta(max_length=MAX_LABEL)]

# Frames (REP 103/105): the map (fixed, the goal's and the plan's frame); odom (continuous, drifts:
# odometry); base_link (the robot's centre); laser (the scanner, `robot.laser_offset` ahead of
# base_link). The localiser publishes map -> odom; without it map and odom coincide.
MAP_FRAME, ODOM_FRAME, BASE_FRAME, LASER_FRAME = "map", "odom", "base_link", "laser"


# -- closed sets (StrEnum: each member is its string, on the wire and in comparisons) --------------


class PathStatus(StrEnum):
    """Path.status: ok, or the kind of planning failure (navd.wavefront.FailureKind's values)."""
    OK = "ok"
    START_OFF_MAP = "start_off_map"
    GOAL_OFF_MAP = "goal_off_map"
    START_BLOCKED = "start_blocked"
    GOAL_BLOCKED = "goal_blocked"
    NO_PATH = "no_path"


class PlanReason(StrEnum):
    """PlanRequest.reason: why the navigator asks for a plan (the planner branches on it)."""
    REQUESTED = "requested"   # no reason given (a generic sender)
    GOAL = "goal"             # a new goal: its first plan
    RESUME = "resume"         # plan again after a fault or an estop cleared
    AVOIDED = "avoided"       # avoidance ended away from the path
    CLEAR = "clear"           # recovery: forget the learned objects near the robot, then plan
    RECOVERY = "recovery"     # recovery: plan again from where the robot now is
    ESCAPE = "escape"         # a stall escape backed off: plan again from there (the progress checks' time runs on)
    BLOCKED = "blocked"       # the path is blocked (the planner's own replans use it too)
    CHEAPER = "cheaper"       # objects vanished: a clearly cheaper path may exist


class NavStateName(StrEnum):
    """State.state: the navigator's phase (navd.navigator.Phase's values)."""
    INITIALISE = "initialise"
    PREPARE_MAP = "prepare_map"
    PLAN_PATH = "plan_path"
    FOLLOW_PATH = "follow_path"
    AVOID_OBSTACLES = "avoid_obstacles"
    RECOVERY = "recovery"
    STOP = "stop"


class OutcomeName(StrEnum):
    """How a goal ended: State.outcome and GoalResult.outcome (navd.navigator.OutcomeKind's values)."""
    REACHED = "reached"           # within tolerance (and at theta, if given)
    REFUSED = "refused"           # never pursued: inside an obstacle, off or too far beyond the map, invalid
    UNREACHABLE = "unreachable"   # no path, or too many replans
    TIMEOUT = "timeout"           # not reached by the deadline derived from the path length
    STUCK = "stuck"               # no progress, the recoveries used up
    CANCELLED = "cancelled"       # a cancel for it (or for whatever was active)
    PREEMPTED = "preempted"       # another goal replaced it
    FAULT = "fault"               # a device or sensor fault outlasted the grace period
    ABORTED = "aborted"           # it was active when the daemon stopped (reported after the restart)


GoalOutcome = OutcomeName         # the name goal results use; one enum


class ControllerKind(StrEnum):
    """Avoidance.controller: whose answer it is."""
    FUZZY = "fuzzy"           # the paper's avoider: an avoidance request
    DWA = "dwa"               # the trajectory-scoring controller: the command to drive


class AvoidReason(StrEnum):
    """Avoidance.reason (the trajectory controller's verdict; empty for the fuzzy avoider)."""
    NONE = ""
    OK = "ok"
    BLOCKED = "blocked"
    STALLED = "stalled"
    CONTACT = "contact"
    GIVE_WAY = "give_way"     # the fleet's right of way: waiting for another robot (navd.fleet)
    BAD_SCAN = "bad_scan"     # the scan does not look where the robot goes (a laser fault): stopped


class ErrorKind(StrEnum):
    """The fixed kinds of Error.kind (and of the stats counts). The field stays an open label: a
    value a core refused is reported under its exception's class name (e.g. "ValueError")."""
    DECODE = "decode"         # not msgpack / JSON of the topic's type
    INVALID = "invalid"       # decoded, but out of bounds or refused by a node
    OVERFLOW = "overflow"     # a reliable inbox was full: the oldest samples went
    LOST = "lost"             # the localiser lost the robot's pose
    ODOMETRY_JUMP = "odometry_jump"   # the base's odometry jumped (not published)
    MISSING = "missing"       # a stream the daemon needs does not come (scans, but never odometry)
    ADJUSTED = "adjusted"     # taken, with a value changed to what the robot can do (a goal's tolerance)


class Msg(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    def validate(self) -> None:
        """Raise ValueError with a readable reason if a field holds a value no robot should act on.

        Checks the declared bounds (as the decoder does) and the cross-field rules."""
        try:
            msgspec.convert(msgspec.to_builtins(self), type(self))
        except msgspec.ValidationError as exc:
            raise ValueError(f"{type(self).__name__}: {exc}") from None
        self._check()

    def _check(self) -> None:
        """Cross-field rules a type cannot state; run by the bus after decoding."""
        return None


# -- sensors and commands ---------------------------------------------------------------------


class Scan(Msg, frozen=True, kw_only=True):
    """A laser scan in the laser frame; angle = angle_min + i * angle_increment (CCW, 0 ahead)."""
    stamp: Stamp
    angle_min: ScanAngle
    angle_increment: Increment
    range_max: RangeMax
    ranges: Annotated[list[Range], Meta(min_length=1, max_length=MAX_RANGES)]   # >= range_max: no return
    frame_id: FrameId = LASER_FRAME

    def _check(self) -> None:
        # the fan must stay within one turn so that every reading has a distinct bearing
        span = abs(self.angle_increment) * (len(self.ranges) - 1)
        if span > 2 * math.pi + 1e-6:
            raise ValueError(f"Scan spans {span:.3g} rad: more than one turn "
                             f"({len(self.ranges)} readings at {self.angle_increment:g} rad)")


class Odom(Msg, frozen=True, kw_only=True):
    """The pose of `child_frame_id` in `frame_id` and its velocities: odometry (odom -> base_link)
    on the odom topic, the localiser's corrected pose (map -> base_link) on the pose topic."""
    stamp: Stamp
    x: Coord
    y: Coord
    theta: Angle
    v: Speed = 0.0
    w: Speed = 0.0
    frame_id: FrameId = ODOM_FRAME
    child_frame_id: FrameId = BASE_FRAME


class CmdVel(Msg, frozen=True, kw_only=True):
    """Velocity command: v forward (m/s), w turn rate (rad/s, CCW positive). Stamped with its scan."""
    stamp: Stamp
    v: Speed
    w: Speed


# -- operator ------------------------------------------------------------------------------


class Goal(Msg, frozen=True, kw_only=True):
    """A destination in the map frame. theta (optional) is the final heading; tolerance in metres."""
    id: Id = ""
    x: Coord
    y: Coord
    theta: Angle | None = None
    tolerance: Tolerance | None = None


class Cancel(Msg, frozen=True, kw_only=True):
    """Cancel the goal with this id; no id (or empty) cancels whatever goal is active."""
    id: Id | None = None


class Estop(Msg, frozen=True, kw_only=True):
    """Emergency stop: engage=true stops the robot and holds it until engage=false."""
    engage: bool


# -- daemon outputs --------------------------------------------------------------------------


class PlanRequest(Msg, frozen=True, kw_only=True):
    """Navigator -> planner: plan from this pose to the goal."""
    stamp: Stamp
    goal_id: Id
    start_x: Coord
    start_y: Coord
    start_theta: Angle
    goal_x: Coord
    goal_y: Coord
    reason: PlanReason = PlanReason.REQUESTED


class Path(Msg, frozen=True, kw_only=True):
    """Planner output. status "ok" with waypoints, or a failure kind with a reason and no waypoints.

    failure kinds: start_off_map, goal_off_map, start_blocked, goal_blocked, no_path.
    nearest_free is the closest reachable free point when start or goal lies inside obstacles.
    """
    stamp: Stamp
    goal_id: Id
    status: PathStatus = PathStatus.OK
    reason: Reason = ""
    waypoints: Annotated[list[Point], Meta(max_length=MAX_POINTS)] = []    # map frame, last one is the goal
    points: Annotated[list[Point], Meta(max_length=MAX_POINTS)] = []       # the cell path (pictures, monitoring)
    cost: Distance = math.inf                                              # metres
    nearest_free: Point | None = None
    frame_id: FrameId = MAP_FRAME
    goal: Point | None = None        # the target it was planned for (a re-aimed goal's stale plan is dropped)


class MapUpdate(Msg, frozen=True, kw_only=True):
    """Mapper -> planner: object cells [iy, ix] that appeared or vanished on this scan, on the grid
    of geometry `version`; off_map_box bounds (xmin, ymin, xmax, ymax, metres) laser hits beyond it.
    `static`: object cells that became static (seen at full count; they no longer age) since the
    mapper last said so (about once a second of scan time), for the map's static layer."""
    stamp: Stamp
    version: Count = 0
    added: Annotated[list[Cell], Meta(max_length=MAX_POINTS)] = []
    removed: Annotated[list[Cell], Meta(max_length=MAX_POINTS)] = []
    static: Annotated[list[Cell], Meta(max_length=MAX_POINTS)] = []
    off_map_hits: Count = 0
    off_map_box: tuple[Coord, Coord, Coord, Coord] | None = None

    def _check(self) -> None:
        b = self.off_map_box
        if b is not None and not (b[0] <= b[2] and b[1] <= b[3]):
            raise ValueError(f"MapUpdate.off_map_box must be (xmin, ymin, xmax, ymax), got {b}")


class MapGeometry(Msg, frozen=True, kw_only=True):
    """Planner -> mapper (and monitors): the grid grew by `grow` = (bottom, left, top, right) cells."""
    stamp: Stamp
    version: Count
    resolution: Resolution
    origin_x: Coord
    origin_y: Coord
    width: Side
    height: Side
    grow: tuple[Cells, Cells, Cells, Cells] = (0, 0, 0, 0)


class PlannerProgress(Msg, frozen=True, kw_only=True):
    """Planner -> navigator: every map update stamped <= map_stamp and every plan request stamped
    <= request_stamp has been handled (planned, superseded or dropped as stale), and `paths` Path
    messages have gone out since the planner started. In lockstep the navigator holds a scan's
    command until this covers the scan, so plan arrival is decided by the lockstep, not by timing."""
    stamp: float
    map_stamp: float | None = None
    request_stamp: float | None = None
    paths: int = 0
    pending: int = 0              # inputs queued or running in the planning worker
    version: int = 0              # the planner's map geometry version


class TickDone(Msg, frozen=True, kw_only=True):
    """Navigator -> avoider and mapper (lockstep): the command for the scan stamped `stamp` goes out
    now; by then `targets` Target messages had been published and the map geometry was `version`.
    The nodes wait for it before the next scan, so they see exactly what that scan caused."""
    stamp: float
    targets: int = 0
    version: int = 0
    paths: int = 0                # Path messages the navigator had taken (the trajectory controller follows them)


class MapSnapshot(Msg, frozen=True, kw_only=True):
    """The learned grid. layers: one byte per cell, rows from the bottom (iy = 0) up:
    0 free, 1 wall, 2 wall thickening, 3 object, 4 object thickening, 5 static object, 6 unknown."""
    stamp: Stamp
    resolution: Resolution
    origin_x: Coord
    origin_y: Coord
    width: Side
    height: Side
    layers: Annotated[bytes, Meta(max_length=MAX_LAYERS)]
    objects: Count = 0
    version: Count = 0
    frame_id: FrameId = MAP_FRAME

    def _check(self) -> None:
        if len(self.layers) != self.width * self.height:
            raise ValueError(f"MapSnapshot.layers has {len(self.layers)} bytes for {self.width}x{self.height} cells")


class Rule(Msg, frozen=True, kw_only=True):
    distance: Label
    angle: Label
    speed: Label
    turn: Label
    strength: Fraction


class Avoidance(Msg, frozen=True, kw_only=True):
    """The avoider's answer and explanation for one scan."""
    stamp: Stamp
    v: Speed
    w: Speed
    active: bool
    nearest: Distance
    v_limit: Distance = math.inf     # the collision guard's cap on forward speed for this scan (m/s)
    rules: Annotated[list[Rule], Meta(max_length=64)] = []
    controller: ControllerKind = ControllerKind.FUZZY   # whose answer: "fuzzy" (avoid only) or "dwa" (drive along the path)
    ok: bool = True               # dwa: an admissible trajectory makes progress (False: blocked or stalled)
    reason: AvoidReason = AvoidReason.NONE   # dwa: ok, blocked, stalled or contact


class State(Msg, frozen=True, kw_only=True):
    """The navigator's state, at >= 2 Hz and on every transition. Numbers may be inf or absent."""
    stamp: Stamp
    state: NavStateName
    goal_id: Id | None = None
    outcome: OutcomeName | None = None
    reason: Reason | None = None
    distance_remaining: float | None = None
    elapsed: float | None = None
    eta: float | None = None
    replans: Count = 0
    avoidance_episodes: Count = 0
    x: float | None = None
    y: float | None = None
    theta: float | None = None
    target: tuple[float, float] | None = None   # the waypoint being driven to
    estop: bool = False
    fault: Reason | None = None
    frame_id: FrameId = MAP_FRAME                # of x, y, theta and target


class Target(Msg, frozen=True, kw_only=True):
    """Navigator -> avoider: the waypoint it is driving to (map frame), so the ZE rule can pick a side."""
    stamp: Stamp
    goal_id: Id | None
    x: Coord
    y: Coord
    frame_id: FrameId = MAP_FRAME


class DeviceStatus(Msg, frozen=True, kw_only=True):
    """Health of a device (driver or simulator): ok, or a fault with its reason."""
    stamp: Stamp
    device: Id
    ok: bool
    reason: Reason = ""


class Error(Msg, frozen=True, kw_only=True):
    """Bad input the daemon refused, so the sender can learn why (published on the errors topic)."""
    stamp: Stamp
    source: Id            # the topic or node that saw it
    kind: Label           # an ErrorKind, or the class name of the exception a core raised
    detail: Reason
    goal_id: Id | None = None


class Stats(Msg, frozen=True, kw_only=True):
    """The daemon's rejection counts (answer of the stats queryable): per source (a topic or a node)
    and kind, e.g. {"goal": {"invalid": 3}, "planner": {"OverflowError": 1}}."""
    stamp: Stamp
    rejected: dict[Id, dict[Label, Count]] = {}
    clock_rebases: dict[Id, Count] = {}      # per stamp source: restarts and jumps re-based


class GoalResult(Msg, frozen=True, kw_only=True):
    """How a goal ended: exactly one per goal the daemon received (like an action's result).

    reason says why in words (empty for reached); nearest_free (refused / unreachable inside an
    obstacle) is the closest free point the planner found; x, y is the robot's pose at the end."""
    stamp: Stamp
    goal_id: Id
    outcome: GoalOutcome
    reason: Reason = ""
    nearest_free: Point | None = None
    x: float | None = None
    y: float | None = None


class GroundTruth(Msg, frozen=True, kw_only=True):
    """Simulator only: true pose, objects and collision state (for tests and pictures)."""
    stamp: Stamp
    x: Coord
    y: Coord
    theta: Angle
    objects: Annotated[list[tuple[Coord, Coord, Distance]], Meta(max_length=MAX_POINTS)] = []   # x, y, radius
    collisions: Count = 0
    in_contact: bool = False
    clearance: Distance = math.inf
    frame_id: FrameId = MAP_FRAME


# -- frames -------------------------------------------------------------------------------------


class Transform(Msg, frozen=True, kw_only=True):
    """The pose of frame `child` in frame `parent` (planar: x, y in metres, theta in radians)."""
    parent: FrameId
    child: FrameId
    x: Coord = 0.0
    y: Coord = 0.0
    theta: Angle = 0.0


class Transforms(Msg, frozen=True, kw_only=True):
    """Transforms valid at `stamp` (the localiser's map -> odom on the tf topic)."""
    stamp: Stamp
    transforms: Annotated[list[Transform], Meta(max_length=64)] = []


class RobotDescription(Msg, frozen=True, kw_only=True):
    """What a viewer needs to draw the robot (the robot_description queryable): the static frames
    (base_link -> laser; map -> odom as identity when no localiser runs), the body and the window."""
    stamp: Stamp
    transforms: Annotated[list[Transform], Meta(max_length=64)] = []
    radius: Distance = 0.0
    safety: Distance = 0.0
    laser_offset: Annotated[float, Meta(ge=-1e3, le=1e3)] = 0.0
    avoid_window: Distance = 0.0      # the fuzzy avoider's window (window_factor x radius)
    localiser: bool = False           # true: map -> odom comes on the tf topic


class FleetStatus(Msg, frozen=True, kw_only=True):
    """What a robot tells the other robots of its fleet (navd.fleet): where it is, how big, where
    it is going next and whether it is giving way. Published by each daemon's fleet node."""
    stamp: Stamp
    robot: Id
    x: Coord
    y: Coord
    theta: Angle
    v: Speed = 0.0
    radius: Annotated[float, Meta(gt=0.0, le=5.0)] = 0.275
    state: NavStateName = NavStateName.STOP
    goal_id: Id | None = None
    goal: Point | None = None
    path: Annotated[list[Point], Meta(max_length=256)] = []   # the next metres of its path, thinned
    waiting: bool = False            # giving way to another robot now
    waiting_for: Id | None = None
    yields: Count = 0                # giving-way episodes since the daemon started
