"""Every message navd sends or receives: frozen, keyword-only msgspec Structs in SI units.

Theory of operation
-------------------
These Structs are the single schema of the wire. They are encoded as msgpack (compact, fast to
decode: a 361-reading scan decodes in microseconds). Goal, Cancel and Estop are also accepted as
JSON, so a person with a generic zenoh tool can send them; :mod:`navd.topics` says which topic
takes which. Validation beyond types (finite numbers, sane ranges) lives in ``validate()``
methods so that a malformed message is rejected with a sentence, not a traceback.

Stamps are seconds on the sender's clock (the simulator's clock in lockstep, the robot's
monotonic clock on hardware); all time-based logic of the daemon uses them.
"""

from __future__ import annotations

import math

import msgspec


class Msg(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    def validate(self) -> None:
        """Raise ValueError with a readable reason if a field holds a value no robot should act on."""
        for name in self.__struct_fields__:
            v = getattr(self, name)
            if isinstance(v, float) and not math.isfinite(v) and name not in _MAY_BE_INF:
                raise ValueError(f"{type(self).__name__}.{name} must be a finite number, got {v}")


_MAY_BE_INF = {"nearest", "eta", "min_clearance", "cost", "v_limit"}


# -- sensors and commands ---------------------------------------------------------------------


class Scan(Msg, frozen=True, kw_only=True):
    """A laser scan in the laser frame; angle = angle_min + i * angle_increment (CCW, 0 ahead)."""
    stamp: float
    angle_min: float
    angle_increment: float
    range_max: float
    ranges: list[float]          # metres; >= range_max means no return

    def validate(self) -> None:
        super().validate()
        if not self.ranges:
            raise ValueError("Scan.ranges is empty")
        if self.range_max <= 0:
            raise ValueError(f"Scan.range_max must be positive, got {self.range_max}")


class Odom(Msg, frozen=True, kw_only=True):
    """The base's pose estimate in the odometry/map frame and its velocities."""
    stamp: float
    x: float
    y: float
    theta: float
    v: float = 0.0
    w: float = 0.0


class CmdVel(Msg, frozen=True, kw_only=True):
    """Velocity command: v forward (m/s), w turn rate (rad/s, CCW positive). Stamped with its scan."""
    stamp: float
    v: float
    w: float


# -- operator ------------------------------------------------------------------------------


class Goal(Msg, frozen=True, kw_only=True):
    """A destination in the map frame. theta (optional) is the final heading; tolerance in metres."""
    id: str = ""
    x: float
    y: float
    theta: float | None = None
    tolerance: float | None = None

    def validate(self) -> None:
        super().validate()
        if self.theta is not None and not math.isfinite(self.theta):
            raise ValueError("Goal.theta must be a finite number or absent")
        if self.tolerance is not None and not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"Goal.tolerance must be a positive number of metres, got {self.tolerance}")


class Cancel(Msg, frozen=True, kw_only=True):
    """Cancel the goal with this id; no id (or empty) cancels whatever goal is active."""
    id: str | None = None


class Estop(Msg, frozen=True, kw_only=True):
    """Emergency stop: engage=true stops the robot and holds it until engage=false."""
    engage: bool


# -- daemon outputs --------------------------------------------------------------------------


class PlanRequest(Msg, frozen=True, kw_only=True):
    """Navigator -> planner: plan from this pose to the goal."""
    stamp: float
    goal_id: str
    start_x: float
    start_y: float
    start_theta: float
    goal_x: float
    goal_y: float
    reason: str = "requested"


class Path(Msg, frozen=True, kw_only=True):
    """Planner output. status "ok" with waypoints, or a failure kind with a reason and no waypoints.

    failure kinds: start_off_map, goal_off_map, start_blocked, goal_blocked, no_path.
    nearest_free is the closest reachable free point when start or goal lies inside obstacles.
    """
    stamp: float
    goal_id: str
    status: str = "ok"
    reason: str = ""
    waypoints: list[tuple[float, float]] = []     # map frame, last one is the goal
    points: list[tuple[float, float]] = []        # the full cell path (for pictures and monitoring)
    cost: float = math.inf                        # metres
    nearest_free: tuple[float, float] | None = None


class MapUpdate(Msg, frozen=True, kw_only=True):
    """Mapper -> planner: object cells [iy, ix] that appeared or vanished on this scan, on the grid
    of geometry `version`; off_map_box bounds (xmin, ymin, xmax, ymax, metres) laser hits beyond it."""
    stamp: float
    version: int = 0
    added: list[tuple[int, int]] = []
    removed: list[tuple[int, int]] = []
    off_map_hits: int = 0
    off_map_box: tuple[float, float, float, float] | None = None


class MapGeometry(Msg, frozen=True, kw_only=True):
    """Planner -> mapper (and monitors): the grid grew by `grow` = (bottom, left, top, right) cells."""
    stamp: float
    version: int
    resolution: float
    origin_x: float
    origin_y: float
    width: int
    height: int
    grow: tuple[int, int, int, int] = (0, 0, 0, 0)


class MapSnapshot(Msg, frozen=True, kw_only=True):
    """The learned grid. layers: one byte per cell, rows from the bottom (iy = 0) up:
    0 free, 1 wall, 2 wall thickening, 3 object, 4 object thickening, 5 static object."""
    stamp: float
    resolution: float
    origin_x: float
    origin_y: float
    width: int
    height: int
    layers: bytes
    objects: int = 0
    version: int = 0


class Rule(Msg, frozen=True, kw_only=True):
    distance: str
    angle: str
    speed: str
    turn: str
    strength: float


class Avoidance(Msg, frozen=True, kw_only=True):
    """The avoider's answer and explanation for one scan."""
    stamp: float
    v: float
    w: float
    active: bool
    nearest: float
    v_limit: float = math.inf     # the collision guard's cap on forward speed for this scan (m/s)
    rules: list[Rule] = []
    controller: str = "fuzzy"     # whose answer: "fuzzy" (avoid only) or "dwa" (drive: follow the path and avoid)
    ok: bool = True               # dwa: an admissible trajectory makes progress (False: blocked or stalled)
    reason: str = ""              # dwa: ok, blocked, stalled or contact


class State(Msg, frozen=True, kw_only=True):
    """The navigator's state, at >= 2 Hz and on every transition."""
    stamp: float
    state: str
    goal_id: str | None = None
    outcome: str | None = None          # reached | unreachable | timeout | cancelled | fault
    reason: str | None = None
    distance_remaining: float | None = None
    elapsed: float | None = None
    eta: float | None = None
    replans: int = 0
    avoidance_episodes: int = 0
    x: float | None = None
    y: float | None = None
    theta: float | None = None
    target: tuple[float, float] | None = None   # the waypoint being driven to
    estop: bool = False
    fault: str | None = None

    def validate(self) -> None:  # outputs may carry inf/None freely
        return None


class Target(Msg, frozen=True, kw_only=True):
    """Navigator -> avoider: the waypoint it is driving to (map frame), so the ZE rule can pick a side."""
    stamp: float
    goal_id: str | None
    x: float
    y: float


class DeviceStatus(Msg, frozen=True, kw_only=True):
    """Health of a device (driver or simulator): ok, or a fault with its reason."""
    stamp: float
    device: str
    ok: bool
    reason: str = ""


class Error(Msg, frozen=True, kw_only=True):
    """Bad input the daemon refused, so the sender can learn why (published on the errors topic)."""
    stamp: float
    source: str           # the topic or node that saw it
    kind: str             # decode | invalid | goal_rejected | ...
    detail: str
    goal_id: str | None = None


class GroundTruth(Msg, frozen=True, kw_only=True):
    """Simulator only: true pose, objects and collision state (for tests and pictures)."""
    stamp: float
    x: float
    y: float
    theta: float
    objects: list[tuple[float, float, float]] = []     # x, y, radius
    collisions: int = 0
    in_contact: bool = False
    clearance: float = math.inf
