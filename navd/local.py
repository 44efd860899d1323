"""Local control for one scan, pure: readings + pose + the navigator's target and path -> (v, w).

Theory of operation
-------------------
This is the daemon's per-scan control step without the bus; the avoider node (navd.nodes.
avoider_node) feeds it from its subscriptions and publishes what it returns, and the benchmarks
(benchmarks/bench_scan_pipeline.py) call the same function, so the two cannot drift apart.

1. The readings are re-centred from the laser onto the robot's centre (``laser.recentre``: the
   laser sits ``laser_offset`` m ahead of the centre).
2. The local controller answers, one of two behind one seam (``[controller] kind``):

   * **dwa** (``navd.dwa``): it follows the stretch of the current goal's path ahead of the robot
     (``PathWindow.ahead``, in the robot frame) and avoids in one. It sees every reading and the
     mapped obstacle points beside and behind the robot (the laser only looks ahead); it only
     commands arcs along which the body can brake before any of them, so it is its own guard.
     Without a path for the current target it is inactive (the navigator's follower drives).
   * **fuzzy** (``navd.fuzzy``, the paper's avoider): the collision guard (``navd.guard``) caps
     forward speed on every reading; readings on walls and learned objects the planner already
     knows are dropped (``KnownWalls.expected``) unless the guard sees them in the robot's way,
     and the avoider turns the rest into an avoidance request toward the target waypoint.

The result is a ``LocalAnswer`` (the fields of the ``avoidance`` message but the stamp), which
fits ``navd.navigator.AvoidInput``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from navd import guard
from navd.dwa import TrajectoryController
from navd.fuzzy import Avoider, RuleFiring
from navd.laser import recentre
from navd.robot import PIONEER, RobotGeometry
from navd.scanfilter import KnownWalls

# mapped points the trajectory controller gets: those beside and behind (the scan covers ahead)
MAP_POINTS_BEARING = math.radians(85.0)
MAP_POINTS_MARGIN = 0.3      # m beyond the body + the controller's clearance of interest


def to_robot_frame(pose: tuple[float, float, float], x: float, y: float) -> tuple[float, float]:
    dx, dy = x - pose[0], y - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (c * dx + s * dy, -s * dx + c * dy)


class PathWindow:
    """The latest path of a goal, and the stretch of it ahead of the robot in the robot frame."""

    def __init__(self, points: np.ndarray, goal_id: str):
        self.goal_id = goal_id
        self.points = points
        seg = np.hypot(*np.diff(points, axis=0).T) if len(points) > 1 else np.zeros(0)
        self.tail = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])   # length from each point to the end
        self.index = 0
        self.source: object | None = None     # what it was made from (the node's Path message)

    @classmethod
    def from_points(cls, cells: list | np.ndarray, waypoints: list | np.ndarray, goal_id: str) -> "PathWindow | None":
        """From a path's cell points (or its waypoints when it has none), ending on the goal itself
        (the last waypoint); None when there is nothing finite to follow."""
        pts = np.asarray(cells if len(cells) else waypoints, dtype=np.float64).reshape(-1, 2)
        if len(waypoints):
            pts = np.vstack([pts, np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)[-1:]])
        if len(pts) == 0 or not np.isfinite(pts).all():
            return None
        return cls(pts, goal_id)

    def ahead(self, pose: tuple[float, float, float], reach: float) -> tuple[np.ndarray, float]:
        """(K, 2) path points from the robot's nearest one onward, `reach` m of them, in the robot
        frame; and the path length left from there (plus the robot's distance to it)."""
        # one kernel call (this runs on every scan, between a scan and its command)
        local, left, self.index = _ahead(self.points, self.tail, self.index, float(pose[0]), float(pose[1]),
                                         float(pose[2]), float(reach))
        return local, left


@njit(cache=True, nogil=True)
def _ahead(pts, tail, lo, x, y, th, reach):  # numba kernel: typed at compile time
    """PathWindow.ahead on the points: (local points, length left, the nearest point's index).

    The nearest point is searched among the 400 from `lo` on (the robot moves forward along the
    path), and over the whole path when that one is more than 1 m away; the stretch runs from it
    to the first point with less than (its length to the end - reach) left, one point at least."""
    n = pts.shape[0]
    best, bd = -1, math.inf
    for k in range(lo, min(n, lo + 400)):
        d = math.hypot(pts[k, 0] - x, pts[k, 1] - y)
        if d < bd:
            best, bd = k, d
    if best < 0:                          # a pose that is not finite: stay where we were
        best = lo
    elif bd > 1.0:                        # far from where we were: search the whole path
        for k in range(n):
            d = math.hypot(pts[k, 0] - x, pts[k, 1] - y)
            if d < bd or (d == bd and k < best):
                best, bd = k, d
    i = best
    end = i
    while end < n and tail[end] >= tail[i] - reach:   # the tail only decreases along the path
        end += 1
    stop = min(n, max(end, i + 1) + 1)
    c, s = math.cos(th), math.sin(th)
    local = np.empty((stop - i, 2))
    for k in range(i, stop):
        dx, dy = pts[k, 0] - x, pts[k, 1] - y
        local[k - i, 0] = c * dx + s * dy
        local[k - i, 1] = -s * dx + c * dy
    return local, tail[i] + math.hypot(pts[i, 0] - x, pts[i, 1] - y), i


def warm_up() -> None:
    """Compile (or load from numba's cache) the path window's kernel."""
    PathWindow(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), "w").ahead((0.1, 0.1, 0.0), 1.0)


@dataclass(frozen=True)
class LocalAnswer:
    """One scan's answer (navd.navigator.AvoidInput; the ``avoidance`` message without its stamp)."""
    v: float
    w: float
    active: bool
    nearest: float
    v_limit: float = math.inf          # the guard's cap on forward speed (inf: none, or dwa)
    controller: str = "fuzzy"
    ok: bool = True
    reason: str = ""
    rules: tuple[RuleFiring, ...] = field(default_factory=tuple)


class LocalControl:
    """The per-scan control step (see the module doc). Holds the controller(s) and the known-map
    filter; the caller keeps the filter in step with the map (``known_walls.update_objects``)."""

    def __init__(self, avoider: Avoider, geometry: RobotGeometry = PIONEER, *,
                 guard_cfg: guard.GuardConfig = guard.GuardConfig(), known_walls: KnownWalls | None = None,
                 controller: TrajectoryController | None = None):
        self.avoider = avoider
        self.geometry = geometry
        self.guard_cfg = guard_cfg
        self.known_walls = known_walls
        self.controller = controller
        self.reach = 0.0          # m of path ahead the trajectory controller is given
        if controller is not None:
            c = controller.cfg
            self.reach = c.v_max * c.horizon_s + c.lookahead + 2.0 * c.radius + 0.5

    @property
    def kind(self) -> str:
        return "fuzzy" if self.controller is None else "dwa"

    def step(self, ranges, laser_angles: np.ndarray, pose: tuple[float, float, float] | None,
             v_now: float = 0.0, w_now: float = 0.0, target: tuple[str | None, float, float] | None = None,
             path: PathWindow | None = None, extra_obstacles: np.ndarray | None = None) -> LocalAnswer:
        """`ranges` at `laser_angles` (laser frame); `pose` the robot centre's in the map frame (None:
        not known yet); `target` (goal_id, x, y) the waypoint being driven to; `path` the current
        path (the trajectory controller follows it when it belongs to the target's goal);
        `extra_obstacles` (M, 2) more points for the trajectory controller, in the robot frame (the
        fleet's other robots, navd.fleet)."""
        r, a = recentre(ranges, laser_angles, self.geometry.laser_offset)    # about the robot's centre
        if self.controller is not None:
            return self._trajectory(r, a, pose, v_now, w_now, target, path, extra_obstacles)
        radius = self.geometry.radius
        v_limit = guard.limit(r, a, radius, self.guard_cfg)     # every reading counts
        wp = to_robot_frame(pose, target[1], target[2]) if pose is not None and target is not None else (1.0, 0.0)
        if self.known_walls is not None and pose is not None:
            expected = self.known_walls.expected(pose, r, a)
            expected &= ~guard.in_way(r, a, radius, self.guard_cfg, self.avoider.cfg.v_max)
            r = np.where(expected, np.inf, r)
        res = self.avoider(r, a, wp)
        return LocalAnswer(v=float(res.v), w=float(res.w), active=bool(res.active), nearest=float(res.nearest),
                           v_limit=float(v_limit), rules=tuple(res.rules))

    def _trajectory(self, r: np.ndarray, a: np.ndarray, pose: tuple[float, float, float] | None, v_now: float,
                    w_now: float, target: tuple[str | None, float, float] | None,
                    path: PathWindow | None, extra: np.ndarray | None = None) -> LocalAnswer:
        ctl = self.controller
        assert ctl is not None
        if pose is None or target is None or path is None or path.goal_id != target[0]:
            # No path for the target (not yet, or a target or path that is not the daemon's): the
            # navigator's follower drives, and the collision guard's cap on every reading still
            # holds it (a controller off must never mean driving blind).
            finite = r[np.isfinite(r)]
            return LocalAnswer(v=0.0, w=0.0, active=False, nearest=float(finite.min()) if len(finite) else math.inf,
                               v_limit=float(guard.limit(r, a, self.geometry.radius, self.guard_cfg)),
                               controller="dwa", ok=False)
        local, left = path.ahead(pose, self.reach)
        obstacles = None
        if self.known_walls is not None:
            c = ctl.cfg
            obstacles = self.known_walls.points_near(pose, c.radius + max(c.safety, c.slow_clearance)
                                                     + MAP_POINTS_MARGIN, MAP_POINTS_BEARING)
        if extra is not None and len(extra):
            obstacles = extra if obstacles is None or not len(obstacles) else np.vstack([obstacles, extra])
        res = ctl(r, a, local, v_now, w_now, goal_dist=left, obstacles=obstacles)
        return LocalAnswer(v=max(0.0, float(res.v)), w=float(res.w), active=True, nearest=float(res.nearest),
                           controller="dwa", ok=bool(res.ok), reason=res.reason)
