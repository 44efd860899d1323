"""The planning service's pure core: prior map + learned objects -> c-space -> wavefront -> waypoints.

Theory of operation
-------------------
PathPlanner owns one CSpace (walls of the prior map, thickened once; objects from the mapper,
thickened incrementally) and one IncrementalPlanner whose field is rooted at the current goal.
Map updates flow in as object cells added/removed; the c-space reports exactly which cells
flipped and the field is *repaired*, not recomputed, so the path check after every scan is cheap.

After each update, ``check(pose)`` decides whether the robot needs a new path:
- *blocked*: a cell of the remaining path is now blocked -> replan from the robot;
- *cheaper*: objects vanished and the repaired field offers a path below ``hysteresis`` times the
  cost of the remaining current path -> switch. Below that margin the current path is kept: this
  is the guard against flip-flop / continuous backtracking (Player's wavefront gets the same
  effect by weighting its previous path's cells by 0.5).

Starts and goals are metres in the map frame. Typed failures come from navd.wavefront (start or
goal off the map, inside obstacles with the nearest free cell, no path). One exception on
purpose: a *replan* (the robot is already under way: an avoidance manoeuvre or a walker pushed
it into some thickening) starts from inside it instead of failing, since the robot cannot be
anywhere else (it leaves the thickening where the way on is shortest, `exit_cell`); so does a
first plan whose start lies in some thickening with the robot's body clear of every wall (pushed
into a wall's safety margin, or left there by a recovery or a goal reached beside a wall: refusing
it would leave the robot where no goal can move it). A first plan (reason "goal") from where the
body itself overlaps a wall cell fails before the robot moves (the pose or the map is wrong: the
operator learns it, with the nearest free point).
Likewise a replan whose *goal* is covered only by learned objects (a walker standing on it) plans
to the nearest free cell instead of giving up; a first plan to such a goal fails with the nearest
free point, so the operator learns it before the robot moves.

Narrow passages (issue 7; the paper's Figs. 11-12 point: the safety distance decides which gaps are
open). Before a plan ends ``no_path`` it is tried again on a second c-space thickened by the robot
radius plus only ``narrow_safety`` (the true body and a hair): a gap that the full safety margin
closes but the body fits through is taken, slowly (the guard and the controller see the walls at
close range). While such a path is followed it is checked against that narrow c-space (else the
normal one would call it blocked at every update); every new plan tries the full margin first.
Its learned objects are thickened by ``narrow_trim_cells`` cells less (the daemon: 1): a laser hit
marks the whole cell it falls in, so a mapped box is up to a cell fatter than the box, and a gap the
body fits through by a few centimetres is closed by that alone (walls of the given map are exact and
keep the full thickening). Only when the narrow c-space has no path either does the plan fail. The
controller and the guard judge the true body against the scan, so a gap that proves too narrow
ends in a stop and a recovery, never in contact. A gap is tried NARROW_TRIES times for one goal
(``_narrow_try``: its first plan, and each after a recovery or a stall escape); then it is closed
for that goal (``_close_gap``) and another way is looked for: the narrow margin is measured between
cell centres, so a door exactly as wide as the body can look open to it, and was tried until the
goal's deadline.

A *squeeze* (``squeeze_ratio``; the daemon: 1.4, with ``squeeze_slack`` 2 m) takes the narrow
c-space's path even when the full margin has one, if the full one is longer than ratio x the narrow
one + slack, and the narrow one either keeps the full margin from the given map's walls or the given
map alone has a way about as short (within the same ratio + slack) with its full margin: then it is
learned objects that make the full margin's way long (a box beside a wall narrowing a corridor).
A learned object is up to a cell fatter than what the laser hit (a hit
marks its whole cell), so in a learned map a door the robot passes with its whole margin can look a
few centimetres too narrow, and without this the robot explores the whole building for a way round
it. The given map's walls are exact: their margin is the operator's (the paper's Fig. 12: with a
safety of 0.15 m the robot takes the long way round a 0.75 m gap), and a squeeze never cuts it
where the given walls alone close the way.
The objects it passes closer than the margin must have been reported ``squeeze_age`` (2 s) ago or
more: a person walking through a door is waited for or gone round, not brushed past; when a squeeze
is refused for that alone, it is looked at again once those objects are old enough. A squeeze is
taken at most twice at one place for one goal: taken anew there a third time, the robot has come
back from it (the controller, judging the true body against the scan, found no way through and the
recoveries moved it off), so the long way round it is. While a squeeze is followed, a way with the
full margin that something freed up replaces it only when that way is no longer the long way round.

A *hold for a walker* (``walker_hold``; the daemon: 8 s). A person crossing a doorway or pacing a
corridor is mapped like any object, and closes the way in the c-space; replanning at once sends the
robot the long way round (a walker at the goal's corridor: 35 m for 5). When the objects that block
the current path look like a walker (see ``_holding``: compact, where the given map is free, clear
of its walls, new or moving) and the way round is long, ``check`` keeps the path: the controller stops before the person
or follows them, and the path goes on when they have moved off. The hold ends with a replan when
the robot has gained less than 0.5 m along the path in walker_hold seconds, or as soon as the
objects stand still or grow into a wall; while it lasts, even a quiet map's empty updates reach the
core, so its time goes on.

Waypoints come from navd.steps (the paper: steps, short ones dropped, the last cell of each), or,
with relaxation on (the default of the daemon), from navd.relax: the path pushed away from the
thickened obstacles and simplified with a clearance check, so the legs between waypoints never
cut into the c-space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from navd import relax as R
from navd import steps
from navd.cspace import Change, CSpace
from navd.grid import Grid, disc_window
from navd.robot import PIONEER, RobotGeometry
from navd import wavefront
from navd.wavefront import FailureKind, IncrementalPlanner, nearest_free, nearest_reachable

SQRT2 = float(np.sqrt(2.0))


def exit_cell(field: np.ndarray, cs: CSpace, start: tuple[int, int], nearest: tuple[int, int]) -> tuple[int, int]:
    """Where a path from a start inside the thickening leaves it: the free cell that minimises the
    way out plus the way on (`field`, the goal's wavefront), within one thickening radius beyond
    the nearest free cell, by a straight way that crosses no wall or object cell and comes no
    nearer to one than the start is (it leaves the thickening or skirts it, never cuts through).

    The nearest free cell alone can lie on the wrong side: ahead of a robot whose way on is behind
    it (the path then leaves ahead, turns on itself and comes back past the robot), or in a pocket
    that does not lead to the goal at all (a false "no path").  Falls back to the nearest one."""
    h, w = field.shape
    sy, sx = start
    reach = math.hypot(nearest[0] - sy, nearest[1] - sx) + max(1.0, cs.radius_cells)
    r = int(math.ceil(reach))
    pad = r + int(math.ceil(cs.radius_cells)) + 1     # the hard cells that can be nearest to the window's
    py0, py1, px0, px1 = max(0, sy - pad), min(h, sy + pad + 1), max(0, sx - pad), min(w, sx + pad + 1)
    hard = np.asarray(cs.walls[py0:py1, px0:px1]) | np.asarray(cs.objects[py0:py1, px0:px1])
    clear = R.distance_field(hard) if hard.any() else np.full(hard.shape, np.inf)
    need = clear[sy - py0, sx - px0] - 0.5             # no deeper into the thickening than now
    y0, y1, x0, x1 = max(0, sy - r), min(h, sy + r + 1), max(0, sx - r), min(w, sx + r + 1)
    dy, dx = np.mgrid[y0 - sy:y1 - sy, x0 - sx:x1 - sx]
    dist = np.hypot(dy, dx)
    cost = np.where(dist <= reach, dist + field[y0:y1, x0:x1], np.inf)
    for k in np.argsort(cost, axis=None):
        if not np.isfinite(cost.flat[k]):
            break
        ey, ex = int(sy + dy.flat[k]), int(sx + dx.flat[k])
        n = int(math.ceil(dist.flat[k] * 2)) + 1
        ys = np.rint(np.linspace(sy, ey, n)).astype(np.int64)[1:] - py0   # the start's own cell may be
        xs = np.rint(np.linspace(sx, ex, n)).astype(np.int64)[1:] - px0   # hard (a reading on the robot)
        if not hard[ys, xs].any() and bool(np.all(clear[ys, xs] >= need)):
            return ey, ex
    return nearest


def near_mask(cells: np.ndarray, found: np.ndarray, r2: float) -> np.ndarray:
    """Bool per row of `found` ((M, 2) cells): within sqrt(r2) cells of some row of `cells` (N, 2);
    64 x M distances at a time (bounded memory)."""
    near = np.zeros(len(found), dtype=np.bool_)
    for k in range(0, len(cells), 64):
        d2 = ((cells[k:k + 64, None, :] - found[None, :, :]) ** 2).sum(axis=2)
        near |= (d2 <= r2).any(axis=0)
    return near


@dataclass(frozen=True)
class PlanOk:
    goal_id: str
    waypoints: np.ndarray      # (K, 2) metres, last = goal
    points: np.ndarray         # (N, 2) metres, the cell path
    cost: float                # metres
    reason: str
    narrow: bool = False       # found only on the c-space of the reduced safety margin
    goal_xy: tuple[float, float] | None = None    # the target it was planned for


@dataclass(frozen=True)
class PlanFailure:
    """A planning result (returned, not raised): why no path, and the nearest free point; the
    metric counterpart of the grid-level wavefront.PlanFailure, as PlanOk is of wavefront.Plan."""
    goal_id: str
    kind: str                  # a navd.wavefront.FailureKind value
    reason: str
    nearest_free: tuple[float, float] | None = None
    goal_xy: tuple[float, float] | None = None    # the target it was planned for


SQUEEZE_TRIES = 2        # a squeeze is taken at most this many times at one place for one goal
SQUEEZE_SPOT_M = 1.0     # squeezes whose tight cells centre within this are at one place
NARROW_TRIES = 7         # a narrow retry's gap is tried at most this many times for one goal (a gap of
                         # 2.5 cm a side between learned boxes took 7; one as wide as the body never passes)
NARROW_CLOSED_MAX = 8    # gaps closed so for one goal (then the plan fails)
NARROW_TRY_REASONS = ("goal", "requested", "recovery", "escape", "clear")   # plans that are a new try
WALKER_EXTENT_M = 1.5    # a hold is for objects no wider than this (a person or two, not a wall)
HOLD_PROGRESS_M = 0.5    # m of path gained that gives a hold its patience again
WALKER_NEW_S = 1.0       # s: objects all this new may be a walker before anything showed them move
WALKER_MOVED_S = 4.0     # s: a walker is where cells were reported gone this lately (it moved)
LONG_WAY = (1.4, 2.0)    # a hold's "long way round" (ratio, slack m) when the squeeze is off


class PathPlanner:
    def __init__(self, prior: Grid, *, geometry: RobotGeometry = PIONEER,
                 connectivity: int = 8, min_step: float = 0.2, hysteresis: float = 0.8,
                 unknown_is_free: bool = True, check_cheaper: bool = True,
                 relax: R.RelaxConfig = R.RelaxConfig(enabled=False), narrow_safety: float | None = None,
                 narrow_trim_cells: int = 0, squeeze_ratio: float | None = None, squeeze_slack: float = 2.0,
                 squeeze_age: float = 2.0, walker_hold: float = 0.0):
        self.relax = relax
        if not isinstance(geometry, RobotGeometry):
            raise TypeError(f"geometry must be a RobotGeometry, got {type(geometry).__name__}")
        self.geometry = geometry
        robot_radius, safety = geometry.radius, geometry.safety
        # None or >= safety: no narrow retry
        self.narrow_safety = narrow_safety if narrow_safety is not None and narrow_safety < safety else None
        if isinstance(narrow_trim_cells, bool) or not isinstance(narrow_trim_cells, int) or narrow_trim_cells < 0:
            raise ValueError(f"narrow_trim_cells must be an int >= 0, got {narrow_trim_cells!r}")
        self.narrow_trim_cells = narrow_trim_cells
        if squeeze_ratio is not None and not (math.isfinite(squeeze_ratio) and squeeze_ratio >= 1.0):
            raise ValueError(f"squeeze_ratio must be a number >= 1 or None, got {squeeze_ratio!r}")
        if not (math.isfinite(squeeze_slack) and squeeze_slack >= 0.0):
            raise ValueError(f"squeeze_slack must be a number of metres >= 0, got {squeeze_slack!r}")
        if not (math.isfinite(squeeze_age) and squeeze_age >= 0.0):
            raise ValueError(f"squeeze_age must be a number of seconds >= 0, got {squeeze_age!r}")
        self.squeeze_ratio, self.squeeze_slack, self.squeeze_age = squeeze_ratio, squeeze_slack, squeeze_age
        if not (math.isfinite(walker_hold) and walker_hold >= 0.0):
            raise ValueError(f"walker_hold must be a number of seconds >= 0, got {walker_hold!r}")
        self.walker_hold = walker_hold
        self._hold: list[float] | None = None     # holding for a walker: [until (s), fewest metres left]
        self._hold_spots: list[tuple[float, float]] = []   # this goal's holds that ran out of patience
        self.holds = 0               # holds begun (for the node's log and the tests)
        self._squeezed = False       # the current (narrow) path is a squeeze past learned objects
        self._squeeze_due: float | None = None   # a squeeze refused for young objects: look again then
        self._now = -math.inf        # the newest map update's stamp (s)
        self._squeeze_spots: list[list[float]] = []   # this goal's squeezes: [x, y, times taken]
        self._narrow_spots: list[list[float]] = []    # this goal's narrow retries' gaps: [x, y, tries, closed]
        self._narrow_closed: np.ndarray | None = None  # the cells of the gaps closed for this goal
        self._narrow: CSpace | None = None        # built on the first failure, then kept in step
        self._walls_inc: IncrementalPlanner | None = None   # the given map's own field (a squeeze's check)
        self._narrow_inc: IncrementalPlanner | None = None
        self._narrow_clearance: R.Clearance | None = None
        self.narrow_mode = False                   # the current path came from the narrow c-space
        self._clearance: R.Clearance | None = None   # rebuilt lazily after the c-space changes
        self.grid = prior
        self._unknown_is_free = unknown_is_free
        self._offsets = [(0, 0)]       # per geometry version: cells added below and left since version 0
        self._radius, self._safety = robot_radius, safety
        walls = prior.occupied() if unknown_is_free else (prior.occupied() | prior.unknown())
        self.cspace = CSpace(walls, prior.resolution, robot_radius=robot_radius, safety=safety)
        self._born = np.full(prior.shape, -math.inf)   # when each learned object cell was reported (s)
        self._gone = np.full(prior.shape, -math.inf)   # when each was last reported gone (s): what moves
        # where the given map says free (a map without a single wall, an empty one, says nothing):
        # only there may new objects be a walker; elsewhere they are most likely the world found
        self._known_free = prior.free() if prior.occupied().any() else np.zeros(prior.shape, dtype=np.bool_)
        self.connectivity = connectivity
        self.min_step = min_step
        self.hysteresis = hysteresis
        self.check_cheaper = check_cheaper
        self._inc: IncrementalPlanner | None = None
        self.goal_id: str | None = None
        self.goal_xy: tuple[float, float] | None = None
        self._cells: np.ndarray | None = None      # current path cells
        self._cum: np.ndarray | None = None        # cost (cells) from each path cell to the goal
        self._progress = 0
        self._freed_since_plan = False
        self.plans = 0

    # -- helpers -------------------------------------------------------------------------------
    def _wall_related(self, cell: tuple[int, int]) -> bool:
        cs = self._active
        return bool(cs.walls[cell] or cs.wall_zone[cell])

    def _body_in_wall(self, xy: tuple[float, float]) -> bool:
        """The robot's body (a disc of the bare radius at `xy` itself, not at its cell's centre)
        overlaps a wall cell's square: the true body in the wall, not only in its safety margin."""
        g = self.grid
        res = g.resolution
        fx, fy = (xy[0] - g.origin[0]) / res, (xy[1] - g.origin[1]) / res    # in cells
        rc = self._radius / res
        h, w = g.shape
        y0, y1 = max(0, math.floor(fy - rc)), min(h, math.floor(fy + rc) + 1)
        x0, x1 = max(0, math.floor(fx - rc)), min(w, math.floor(fx + rc) + 1)
        iy, ix = np.nonzero(self.cspace.walls[y0:y1, x0:x1])
        if not len(iy):
            return False
        dx = np.maximum(np.abs(fx - (ix + x0 + 0.5)) - 0.5, 0.0)     # to the square's nearest point
        dy = np.maximum(np.abs(fy - (iy + y0 + 0.5)) - 0.5, 0.0)
        return bool((dx * dx + dy * dy < rc * rc).any())

    def _xy(self, cell: tuple[int, int] | None) -> tuple[float, float] | None:
        return None if cell is None else self.grid.cell_to_world(*cell)

    # -- planning ------------------------------------------------------------------------------
    def plan(self, goal_id: str, start_xy: tuple[float, float], goal_xy: tuple[float, float],
             reason: str = "requested") -> PlanOk | PlanFailure:
        """Plan (or fail to) for goal `goal_id` at `goal_xy`; the result names that target, so a
        plan made for a goal's earlier target (a re-aim under the same id) is told apart."""
        res = self._plan_goal(goal_id, start_xy, goal_xy, reason)
        return replace(res, goal_xy=(float(goal_xy[0]), float(goal_xy[1])))

    def _plan_goal(self, goal_id: str, start_xy: tuple[float, float], goal_xy: tuple[float, float],
                   reason: str) -> PlanOk | PlanFailure:
        # the planner's own replans of a squeeze being followed keep it; any other plan (a recovery,
        # a stall escape, an avoidance's end) that takes it again is one more try of it
        again = self._squeezed and goal_id == self.goal_id and reason in ("blocked", "cheaper")
        if goal_id != self.goal_id:
            self._squeeze_spots = []
            self._narrow_spots = []
            if self._narrow_closed is not None:
                self._narrow_closed = None
                self._narrow_inc = None
                self._narrow_clearance = None
            self._hold_spots = []
        self._hold = None
        self.narrow_mode = False
        self._squeezed = False
        self._squeeze_due = None
        res = self._plan_on(False, goal_id, start_xy, goal_xy, reason)
        if isinstance(res, PlanOk) and self.narrow_safety is not None and self.squeeze_ratio is not None:
            squeezed = self._squeeze(res, start_xy, goal_xy, reason, again)
            if squeezed is not None:
                return squeezed
        if isinstance(res, PlanFailure) and res.kind == FailureKind.NO_PATH.value and self.narrow_safety is not None:
            self._ensure_narrow()
            kept = (self._cells, self._cum, self._progress, self._freed_since_plan, self.plans)
            for _ in range(NARROW_CLOSED_MAX + 1):
                self.narrow_mode = True
                res2 = self._plan_on(True, goal_id, start_xy, goal_xy, reason)
                if not isinstance(res2, PlanOk):
                    break
                if self._narrow_try(reason):
                    return PlanOk(res2.goal_id, res2.waypoints, res2.points, res2.cost, res2.reason, narrow=True)
                # that gap has been tried NARROW_TRIES times: closed for this goal, another way?
            self.narrow_mode = False
            self._cells, self._cum, self._progress, self._freed_since_plan, self.plans = kept
            closed = [sp for sp in self._narrow_spots if sp[3]]
            if closed:
                where = ", ".join(f"({sp[0]:.2f}, {sp[1]:.2f})" for sp in closed[:4])
                res = replace(res, reason=f"{res.reason}; the gaps narrower than the margin at {where} were tried "
                                          f"{NARROW_TRIES} times each: the body does not pass")
        if isinstance(res, PlanFailure):
            # No current path any more: check() must not replan a blocked path at every map update
            # (a failure per scan); the navigator recovers and asks again (navd.navigator).
            self._cells = None
            self._cum = None
            if res.kind == FailureKind.NO_PATH.value and self._walls_leave_a_way(start_xy, goal_xy):
                res = replace(res, reason=f"{res.reason}: the map's walls leave a way, objects the robot "
                                          "has seen close it")
        return res

    def _walls_leave_a_way(self, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> bool:
        """Would the given map's walls alone let the robot from `start_xy` to `goal_xy` at the full
        margin? Says whether a no-path is the map's or the learned objects' (a person in a doorway,
        boxes; in an exploration, everything)."""
        g = self.grid
        if not (self.cspace.objects.any() and g.contains(*start_xy) and g.contains(*goal_xy)):
            return False
        return math.isfinite(self._given_way(g.world_to_cell(*start_xy), g.world_to_cell(*goal_xy)))

    def _squeeze(self, full: PlanOk, start_xy: tuple[float, float], goal_xy: tuple[float, float],
                 reason: str, again: bool) -> PlanOk | None:
        """The narrow c-space's path instead of `full` (just planned and adopted) when it saves a long
        way round and passes closer than the margin to learned objects only; else None, with `full`
        still the current path. `again`: the path this replaces was a squeeze (the same one, kept)."""
        assert self.squeeze_ratio is not None
        self._ensure_narrow()
        g = self.grid
        start, goal = g.world_to_cell(*start_xy), g.world_to_cell(*goal_xy)
        assert self._narrow is not None
        blocked = self._narrow_blocked()
        if not (g.in_bounds(*start) and g.in_bounds(*goal)) or blocked[goal] or blocked[start]:
            return None
        if self._narrow_inc is None or self._narrow_inc.goal != goal:
            self._narrow_inc = IncrementalPlanner(blocked, goal, self.connectivity)
        short = float(self._narrow_inc.value(start)) * g.resolution
        if not (math.isfinite(short) and full.cost > self.squeeze_ratio * short + self.squeeze_slack):
            return None
        kept = (self._cells, self._cum, self._progress, self._freed_since_plan, self.plans)
        self.narrow_mode = True
        res = self._plan_on(True, full.goal_id, start_xy, goal_xy, reason)
        if isinstance(res, PlanOk):
            cells = self._cells
            assert cells is not None
            iy, ix = cells[1:, 0], cells[1:, 1]
            # Closer than the margin to the given map's walls only if the given map alone has a way
            # about as short with its full margin: then learned objects (a box beside a wall, jambs a
            # cell too fat) are what make the full margin's way long. A gap the given walls alone
            # close to the margin keeps the operator's margin (the paper's Fig. 12).
            by_walls = bool(self.cspace.wall_zone[iy, ix].any())
            if not self.cspace.walls[iy, ix].any() and (
                    not by_walls or self._given_way(start, goal) <= self.squeeze_ratio * res.cost + self.squeeze_slack):
                tight = cells[1:][self.cspace.blocked[iy, ix]]
                young = self._young_near(tight)
                if young is not None:
                    self._squeeze_due = young + self.squeeze_age     # a walker, most likely: look again then
                elif again or self._spot_tries(tight):
                    self._squeezed = True
                    return PlanOk(res.goal_id, res.waypoints, res.points, res.cost, res.reason, narrow=True)
        # the gap is narrowed by the given map's walls: their margin is the operator's, kept
        self.narrow_mode = False
        self._cells, self._cum, self._progress, self._freed_since_plan, self.plans = kept
        return None

    def _given_way(self, start: tuple[int, int], goal: tuple[int, int]) -> float:
        """Metres of the full-margin way from start to goal on the given map alone (no learned
        objects; inf if none). Its field is kept per goal: the walls change only when the map grows."""
        cs = self.cspace
        if cs.walls[goal] or cs.wall_zone[goal]:
            return math.inf
        if self._walls_inc is None or self._walls_inc.goal != goal:
            self._walls_inc = IncrementalPlanner(np.asarray(cs.walls) | np.asarray(cs.wall_zone), goal,
                                                 self.connectivity)
        if cs.walls[start] or cs.wall_zone[start]:
            near = nearest_free(self._walls_inc.blocked, start)
            if near is None:
                return math.inf
            start = near
        return float(self._walls_inc.value(start)) * self.grid.resolution

    def _spot_tries(self, tight: np.ndarray) -> bool:
        """Count a squeeze taken anew at the place of the cells `tight`; False when it has been taken
        there SQUEEZE_TRIES times for this goal already (the robot came back: the body did not pass)."""
        if not len(tight):
            return True
        c = self._centre(tight)
        for spot in self._squeeze_spots:
            if math.hypot(spot[0] - c[0], spot[1] - c[1]) < SQUEEZE_SPOT_M:
                if spot[2] >= SQUEEZE_TRIES:
                    return False
                spot[2] += 1
                return True
        self._squeeze_spots.append([float(c[0]), float(c[1]), 1])
        return True

    def _narrow_try(self, reason: str) -> bool:
        """The narrow c-space's path just planned (the full margin has none) is taken: counted as a
        try of its gap when the plan is a new attempt (the goal's first, one after a recovery or a
        stall escape; not the planner's own replans of the path being followed); False when that
        gap had been tried NARROW_TRIES times: it is closed for this goal, the caller plans again.
        A gap narrowed by objects reported in the last squeeze_age s (a person in a doorway) is not
        counted. Without this a gap the body does not pass (a door as wide as the robot: the margin
        is measured between cell centres, so a narrow c-space can leave it open) was tried again
        after every recovery until the goal's deadline."""
        cells = self._cells
        assert cells is not None
        iy, ix = cells[1:, 0], cells[1:, 1]
        tight = cells[1:][self.cspace.blocked[iy, ix]]
        if reason not in NARROW_TRY_REASONS or not len(tight) or self._young_near(tight) is not None:
            return True
        c = self._centre(tight)
        for spot in self._narrow_spots:
            if math.hypot(spot[0] - c[0], spot[1] - c[1]) < SQUEEZE_SPOT_M:
                if spot[3]:
                    continue          # closed: this path goes round it, through another gap near it
                if spot[2] >= NARROW_TRIES:
                    spot[3] = True
                    self._close_gap(spot)
                    return False
                spot[2] += 1
                return True
        if len(self._narrow_spots) < 4 * NARROW_CLOSED_MAX:
            self._narrow_spots.append([float(c[0]), float(c[1]), 1, False])
        return True

    def _close_gap(self, spot: list[float]) -> None:
        """Block, in this goal's narrow planning, the cells near `spot` that only the narrow margin
        leaves open (the gap itself; walls and objects stay as they are)."""
        assert self._narrow is not None
        g = self.grid
        cy, cx = g.world_to_cell(spot[0], spot[1])
        r = int(math.ceil(SQUEEZE_SPOT_M / g.resolution))
        y0, x0 = max(cy - r, 0), max(cx - r, 0)
        y1, x1 = min(cy + r + 1, g.shape[0]), min(cx + r + 1, g.shape[1])
        yy, xx = np.mgrid[y0:y1, x0:x1]
        near = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
        full = np.asarray(self.cspace.blocked[y0:y1, x0:x1])
        free = ~np.asarray(self._narrow.blocked[y0:y1, x0:x1])
        shut = near & full & free
        if shut.any():
            if self._narrow_closed is None:
                self._narrow_closed = np.zeros(g.shape, dtype=np.bool_)
            self._narrow_closed[y0:y1, x0:x1] |= shut
            self._narrow_inc = None
            self._narrow_clearance = None

    def _narrow_blocked(self) -> np.ndarray:
        """The narrow c-space's blocked cells, with the gaps closed for this goal (_close_gap)."""
        assert self._narrow is not None
        if self._narrow_closed is None:
            return self._narrow.blocked
        out: np.ndarray = np.logical_or(self._narrow.blocked, self._narrow_closed)
        return out

    def _young_near(self, tight: np.ndarray) -> float | None:
        """The newest report time among the object cells within the full thickening of the path
        cells `tight` (those the full margin blocks), if that is under squeeze_age ago; else None."""
        if not len(tight):
            return None
        young = self.cspace.objects & (self._born > self._now - self.squeeze_age)
        r = int(math.ceil((self._radius + self._safety) / self.grid.resolution))
        y0, x0 = np.maximum(tight.min(axis=0) - r, 0)
        y1, x1 = tight.max(axis=0) + r + 1
        found = np.argwhere(young[y0:y1, x0:x1]) + np.array([y0, x0])
        if not len(found):
            return None
        lim = (self._radius + self._safety) / self.grid.resolution
        near = near_mask(tight, found, lim * lim)
        return float(self._born[found[near, 0], found[near, 1]].max()) if near.any() else None

    def _ensure_narrow(self) -> None:
        if self._narrow is None:
            walls = self.cspace.walls
            assert self.narrow_safety is not None
            self._narrow = CSpace(walls, self.grid.resolution, robot_radius=self._radius, safety=self.narrow_safety,
                                  object_trim=self.narrow_trim_cells * self.grid.resolution)
            if self.cspace.objects.any():
                self._narrow.set_objects(self.cspace.objects)
            self._narrow_inc = None
            self._narrow_clearance = None

    @property
    def _active(self) -> CSpace:
        return self._narrow if self.narrow_mode and self._narrow is not None else self.cspace

    def _plan_on(self, narrow: bool, goal_id: str, start_xy: tuple[float, float], goal_xy: tuple[float, float],
                 reason: str) -> PlanOk | PlanFailure:
        g = self.grid
        # a point no cell can hold (NaN, inf, 1e308) is simply off the map
        start = g.world_to_cell(*start_xy) if g.contains(*start_xy) else (-1, -1)
        goal = g.world_to_cell(*goal_xy) if g.contains(*goal_xy) else (-1, -1)
        if not g.in_bounds(*start):
            return PlanFailure(goal_id, FailureKind.START_OFF_MAP.value,
                             f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) is off the map")
        if not g.in_bounds(*goal):
            return PlanFailure(goal_id, FailureKind.GOAL_OFF_MAP.value,
                             f"goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) is off the map")
        blocked = self._narrow_blocked() if narrow and self._narrow is not None else self._active.blocked
        first = reason in ("goal", "requested")
        if blocked[goal]:
            nf = nearest_free(blocked, goal)
            if first or self._wall_related(goal) or nf is None:
                what = "a wall or its thickening" if self._wall_related(goal) else "a mapped object or its thickening"
                # the suggestion is a point the robot can get to, not one beyond a wall
                nf = (nearest_reachable(blocked, start, goal, self.connectivity) or nf) if g.in_bounds(*start) else nf
                return PlanFailure(goal_id, FailureKind.GOAL_BLOCKED.value,
                                 f"goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) lies inside {what}", self._xy(nf))
            # Under way, a goal covered by learned objects is most likely a walker or a person
            # passing: plan to the nearest free cell; the last waypoint stays the goal itself, the
            # guard and the avoider handle the approach, and the deadline ends it if it never clears.
            goal = nf
        prefix: list[tuple[int, int]] = []
        exit_from: tuple[int, int] | None = None     # the nearest free cell, for a start in the thickening
        if blocked[start]:
            # A first plan refuses a start only where the body itself is in a wall; one merely in the
            # thickening leaves it (else a robot left beside a wall could never be sent anywhere).
            exit_from = nearest_free(blocked, start)
            if exit_from is None or (first and self._body_in_wall(start_xy)):
                where = ("puts the robot's body into a wall" if exit_from is not None
                         else "lies inside the thickening, and no cell of the map is free")
                return PlanFailure(goal_id, FailureKind.START_BLOCKED.value,
                                 f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) {where}", self._xy(exit_from))
        if narrow:
            if self._narrow_inc is None or self._narrow_inc.goal != goal:
                self._narrow_inc = IncrementalPlanner(blocked, goal, self.connectivity)
            inc = self._narrow_inc
        else:
            if self._inc is None or self._inc.goal != goal:
                self._inc = IncrementalPlanner(blocked, goal, self.connectivity)
            inc = self._inc
        if exit_from is not None:
            prefix = [start]
            start = exit_cell(inc.field, self._active, start, exit_from)
        result = inc.path(start)
        if isinstance(result, wavefront.PlanFailure):
            reason = result.reason
            if result.kind is FailureKind.NO_PATH:
                reason = (f"goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) is not reachable from "
                          f"({start_xy[0]:.2f}, {start_xy[1]:.2f}): no free corridor wide enough for the robot")
            return PlanFailure(goal_id, result.kind.value, reason, self._xy(result.nearest_free))
        cells = result.cells
        cost_cells = result.cost
        if prefix:
            d = float(np.hypot(*(np.asarray(prefix[0]) - np.asarray(start))))
            cells = np.vstack([np.asarray(prefix, dtype=cells.dtype), cells])
            cost_cells += d
        self._adopt(goal_id, goal_xy, cells)
        self.plans += 1
        return self._ok(reason, cost_cells)

    def _adopt(self, goal_id: str, goal_xy: tuple[float, float], cells: np.ndarray) -> None:
        self.goal_id, self.goal_xy = goal_id, goal_xy
        self._cells = cells
        d = np.diff(cells, axis=0)
        step = np.where(np.abs(d).sum(axis=1) == 2, SQRT2, np.hypot(d[:, 0], d[:, 1])) if len(d) else np.zeros(0)
        self._cum = np.concatenate([np.cumsum(step[::-1])[::-1], [0.0]])
        self._progress = 0
        self._freed_since_plan = False

    def _ok(self, reason: str, cost_cells: float) -> PlanOk:
        g = self.grid
        cells = self._cells
        assert cells is not None       # set by the plan just made
        if self.relax.enabled:
            if self.narrow_mode:
                blocked = self._narrow_blocked()
                if self._narrow_clearance is None:
                    self._narrow_clearance = R.Clearance(blocked)
                clearance = self._narrow_clearance
            else:
                blocked = self.cspace.blocked
                if self._clearance is None:
                    self._clearance = R.Clearance(self.cspace.blocked)
                clearance = self._clearance
            wps, points = R.waypoints(cells, blocked, g.resolution, g.origin, self.relax, clearance)
        else:
            points = g.cells_to_world(cells)
            wps = steps.waypoints(cells, g.resolution, g.origin, min_step=self.min_step)
        wps = np.asarray(wps, dtype=np.float64).reshape(-1, 2)
        if len(wps) == 0:
            wps = np.asarray([self.goal_xy], dtype=np.float64)
        else:
            wps[-1] = self.goal_xy      # drive to the goal itself, not its cell centre
        return PlanOk(self.goal_id or "", wps, points, cost_cells * g.resolution, reason)

    def clear_goal(self) -> None:
        self._hold = None
        self.narrow_mode = False
        self._squeezed = False
        self._squeeze_due = None
        self.goal_id = None
        self.goal_xy = None
        self._cells = None
        self._cum = None

    # -- growing the map ---------------------------------------------------------------------
    def growth_for(self, points: list[tuple[float, float]], margin: float,
                   max_cells: int) -> tuple[int, int, int, int] | None:
        """Padding that brings these points (plus margin) on the map, or None when they all lie on
        it already or the grown map would exceed max_cells."""
        if all(self.grid.contains(x, y) for x, y in points):
            return None               # nothing lies beyond the map: the margin alone is no reason
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        if not all(math.isfinite(v) for v in (*xs, *ys, margin)):
            return None               # NaN / inf: no growth brings it on the map (the plan says off map)
        try:
            pads = self.grid.growth_to_include(min(xs), min(ys), max(xs), max(ys), margin)
        except ValueError:
            return None               # farther than any map could reach
        if not any(pads):
            return None
        # Python ints: h * w cannot overflow, however far the point was
        h = self.grid.height + pads[0] + pads[2]
        w = self.grid.width + pads[1] + pads[3]
        return pads if h * w <= max_cells else None

    def distance_outside(self, x: float, y: float) -> float:
        """Metres from (x, y) to the map's rectangle (0 on the map; inf for a non-finite point)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return math.inf
        g = self.grid
        x0, y0 = g.origin
        w, h = g.size_m
        dx = max(x0 - x, 0.0, x - (x0 + w))
        dy = max(y0 - y, 0.0, y - (y0 + h))
        return math.hypot(dx, dy)

    def grow(self, bottom: int, left: int, top: int, right: int) -> None:
        """Grow the map by whole cells (the paper's "grow the map when the robot leaves it"). The
        new cells are unknown; learned objects keep their world positions; the field is rebuilt
        at the next plan, the current path is kept (shifted)."""
        objects = np.pad(self.cspace.objects, ((bottom, top), (left, right)))
        self._born = np.pad(self._born, ((bottom, top), (left, right)), constant_values=-math.inf)
        self._gone = np.pad(self._gone, ((bottom, top), (left, right)), constant_values=-math.inf)
        self._known_free = np.pad(self._known_free, ((bottom, top), (left, right)), constant_values=False)
        if self._narrow_closed is not None:
            self._narrow_closed = np.pad(self._narrow_closed, ((bottom, top), (left, right)), constant_values=False)
        self.grid = self.grid.padded(bottom, left, top, right)
        walls = self.grid.occupied() if self._unknown_is_free else (self.grid.occupied() | self.grid.unknown())
        self.cspace = CSpace(walls, self.grid.resolution, robot_radius=self._radius, safety=self._safety)
        if objects.any():
            self.cspace.set_objects(objects)
        self._inc = None
        self._walls_inc = None
        self._clearance = None
        self._narrow = None
        self._narrow_inc = None
        self._narrow_clearance = None
        if self.narrow_mode:
            self._ensure_narrow()
        if self._cells is not None:
            self._cells = self._cells + np.array([bottom, left], dtype=self._cells.dtype)
        dy, dx = self._offsets[-1]
        self._offsets.append((dy + bottom, dx + left))

    @property
    def offsets(self) -> list[tuple[int, int]]:
        """Per geometry version, the cells added below and left of the prior map since version 0."""
        return list(self._offsets)

    @property
    def version(self) -> int:
        """Geometry version: 0 for the prior map, +1 on every growth."""
        return len(self._offsets) - 1

    # -- map changes ---------------------------------------------------------------------------
    def apply_objects(self, added: np.ndarray, removed: np.ndarray, version: int | None = None,
                      stamp: float | None = None) -> Change | None:
        """Feed the mapper's object changes through c-space into the field; None when there were none.
        Cells of an older geometry `version` (a mapper that has not grown yet) are moved by the
        growth since, so removals are never lost. `stamp` (s): when the mapper reported them (a
        squeeze passes only objects some seconds old)."""
        if stamp is not None and math.isfinite(stamp):
            self._now = max(self._now, float(stamp))
        if not len(added) and not len(removed):
            return None
        if version is not None and version != self.version:
            if not 0 <= version < self.version:
                raise ValueError(f"cells of unknown map geometry {version} (current {self.version})")
            shift = np.subtract(self._offsets[-1], self._offsets[version])
            added = np.asarray(added, dtype=np.int64).reshape(-1, 2) + shift
            removed = np.asarray(removed, dtype=np.int64).reshape(-1, 2) + shift
        change = self.cspace.update_objects(np.asarray(added, dtype=np.int64).reshape(-1, 2),
                                            np.asarray(removed, dtype=np.int64).reshape(-1, 2))
        if len(added):
            a = np.asarray(added, dtype=np.int64).reshape(-1, 2)
            self._born[a[:, 0], a[:, 1]] = self._now     # update_objects has checked them
        if len(removed):
            r = np.asarray(removed, dtype=np.int64).reshape(-1, 2)
            self._gone[r[:, 0], r[:, 1]] = self._now
        if self._inc is not None and (len(change.newly_blocked) or len(change.newly_freed)):
            self._inc.update(change.newly_blocked, change.newly_freed)
        if len(change.newly_freed):
            self._freed_since_plan = True
        if len(change.newly_blocked) or len(change.newly_freed):
            self._clearance = None
        if self._narrow is not None:
            nc = self._narrow.update_objects(np.asarray(added, dtype=np.int64).reshape(-1, 2),
                                             np.asarray(removed, dtype=np.int64).reshape(-1, 2))
            freed = nc.newly_freed
            if self._narrow_closed is not None and len(freed):     # a closed gap stays closed
                freed = freed[~self._narrow_closed[freed[:, 0], freed[:, 1]]]
            if self._narrow_inc is not None and (len(nc.newly_blocked) or len(freed)):
                self._narrow_inc.update(nc.newly_blocked, freed)
            if len(nc.newly_blocked) or len(nc.newly_freed):
                self._narrow_clearance = None
            if self.narrow_mode:
                return nc
        return change

    def clear_objects_near(self, xy: tuple[float, float], radius: float) -> int:
        """Forget the learned objects within `radius` m of `xy` (the "clear" recovery: ghosts of a
        walker or of odometry drift may hold the robot in); returns how many cells were dropped.
        The mapper forgets the same cells; what is real is seen and mapped again."""
        cells = objects_near(self.cspace.objects, self.grid, xy, radius)
        if len(cells):
            self.apply_objects(np.zeros((0, 2), np.int64), cells)
        return len(cells)

    def _advance(self, pose_xy: tuple[float, float]) -> int:
        """Index of the path cell nearest the robot, searched a little ahead of the last one."""
        cells = self._cells
        assert cells is not None       # callers check for a current path
        here = np.asarray(self.grid.world_to_cell(*pose_xy), dtype=np.float64)
        lo = self._progress
        hi = min(len(cells), lo + 200)
        d = np.hypot(cells[lo:hi, 0] - here[0], cells[lo:hi, 1] - here[1])
        self._progress = lo + int(np.argmin(d))
        return self._progress

    def remaining_cost(self, pose_xy: tuple[float, float]) -> float:
        """Metres left along the current path from the robot's nearest path cell."""
        if self._cells is None:
            return float("nan")
        assert self._cum is not None
        return float(self._cum[self._advance(pose_xy)]) * self.grid.resolution

    def path_blocked(self, pose_xy: tuple[float, float]) -> bool:
        if self._cells is None:
            return False
        i = self._advance(pose_xy)
        rest = self._cells[i + 1:]
        return bool(len(rest) and self._active.blocked[rest[:, 0], rest[:, 1]].any())

    def check(self, pose_xy: tuple[float, float]) -> PlanOk | PlanFailure | None:
        """After map changes: a new path if the current one is blocked or clearly beaten, else None."""
        if self._cells is None or self.goal_xy is None:
            return None
        if self.path_blocked(pose_xy):
            if self._holding(pose_xy):
                return None
            return self.plan(self.goal_id or "", pose_xy, self.goal_xy, reason="blocked")
        self._hold = None              # the way cleared (a walker passed): the path goes on
        if self._squeeze_due is not None and self._now >= self._squeeze_due and not self.narrow_mode:
            # a squeeze was refused for objects just reported: if they are still there, it is taken now
            self._squeeze_due = None
            return self.plan(self.goal_id or "", pose_xy, self.goal_xy, reason="cheaper")
        if self._freed_since_plan and self.narrow_mode:
            # a narrow path is a last resort: once something freed up, switch if the full margin has a
            # path (a squeeze only if that path is no longer the long way round)
            self._freed_since_plan = False
            start = self.grid.world_to_cell(*pose_xy)
            if self._inc is not None and self.grid.in_bounds(*start):
                full = float(self._inc.value(start)) * self.grid.resolution
                if math.isfinite(full) and not (self._squeezed and self.squeeze_ratio is not None and full >
                                                 self.squeeze_ratio * self.remaining_cost(pose_xy) + self.squeeze_slack):
                    return self.plan(self.goal_id or "", pose_xy, self.goal_xy, reason="cheaper")
            return None
        if self.check_cheaper and self._freed_since_plan and self._inc is not None:
            self._freed_since_plan = False
            start = self.grid.world_to_cell(*pose_xy)
            if self.grid.in_bounds(*start):
                new = self._inc.value(start)
                old = self.remaining_cost(pose_xy) / self.grid.resolution
                if np.isfinite(new) and new < self.hysteresis * old:
                    return self.plan(self.goal_id or "", pose_xy, self.goal_xy, reason="cheaper")
        return None


    # -- holding for a walker ------------------------------------------------------------------
    @property
    def holding(self) -> bool:
        """The current path is blocked by what looks like a walker, and kept (see _holding)."""
        return self._hold is not None

    @property
    def needs_time(self) -> bool:
        """A decision waits for time to pass (a hold for a walker, a squeeze refused until the objects
        it passes are old enough): even a quiet map's empty updates must reach check()."""
        return self._hold is not None or self._squeeze_due is not None

    def _holding(self, pose_xy: tuple[float, float]) -> bool:
        """Keep a blocked path instead of replanning, while it is blocked only by a walker and the
        way round is long (longer than squeeze_ratio x the path left + squeeze_slack): True while
        held. A walker is what a person crossing or pacing a corridor leaves in the map: learned
        objects no wider than WALKER_EXTENT_M, on cells the given map says are free (a map with no
        wall at all says nothing: exploring, what appears is the world), clear of the given map's
        walls' thickening, and
        either all reported in the last WALKER_NEW_S, or with cells reported gone around them in the
        last WALKER_MOVED_S (it moves: a box that stands still has none). The controller, which
        judges the body against the scan, drives up to it and waits, or follows it; the hold lasts
        while the robot gains HOLD_PROGRESS_M along the path every walker_hold seconds, and ends as
        soon as the objects look like something else (they stood still, or grew into a wall). A
        hold that ran out of patience is not begun again at that place for this goal."""
        if self.walker_hold <= 0.0 or self._cells is None:
            return False
        cs = self._active
        i = self._advance(pose_xy)
        rest = self._cells[i + 1:]
        hit = rest[cs.blocked[rest[:, 0], rest[:, 1]]] if len(rest) else rest
        blob = self._walker_blob(hit, cs)
        left = self.remaining_cost(pose_xy)
        h = self._hold
        if h is not None:
            if blob is not None and self._now < h[0]:
                if left < h[1] - HOLD_PROGRESS_M:
                    h[0], h[1] = self._now + self.walker_hold, left
                return True
            if blob is not None:          # out of patience: the long way round it is
                self._hold_spots.append(blob)
            self._hold = None
            return False
        if blob is None or any(math.hypot(blob[0] - x, blob[1] - y) < SQUEEZE_SPOT_M for x, y in self._hold_spots):
            return False
        ratio, slack = (self.squeeze_ratio, self.squeeze_slack) if self.squeeze_ratio is not None else LONG_WAY
        inc = self._narrow_inc if self.narrow_mode else self._inc
        start = self.grid.world_to_cell(*pose_xy)
        way = float(inc.value(start)) * self.grid.resolution \
            if inc is not None and self.grid.in_bounds(*start) else math.inf
        if way <= ratio * left + slack:
            return False                  # the way round is not long: take it
        self._hold = [self._now + self.walker_hold, left]
        self.holds += 1
        return True

    def _walker_blob(self, hit: np.ndarray, cs: CSpace) -> tuple[float, float] | None:
        """Where the objects that block the path cells `hit` are (map frame), if they look like a
        walker (see _holding); else None."""
        if not len(hit):
            return None
        if bool((cs.walls[hit[:, 0], hit[:, 1]] | cs.wall_zone[hit[:, 0], hit[:, 1]]).any()):
            return None                   # a wall's thickening: nothing that walks away
        r = cs.object_radius_cells
        ri = int(math.ceil(r))
        if float((hit.max(axis=0) - hit.min(axis=0) + 1).max()) > WALKER_EXTENT_M / self.grid.resolution + 2 * r + 2:
            return None                   # blocked over more than one walker's thickening could span
        h, w = cs.shape
        y0, x0 = np.maximum(hit.min(axis=0) - ri, 0)
        y1, x1 = np.minimum(hit.max(axis=0) + ri + 1, (h, w))
        found = np.argwhere(cs.objects[y0:y1, x0:x1]) + np.array([y0, x0])
        if not len(found):
            return None
        cells = found[near_mask(hit, found, r * r + 1e-9)]
        if not len(cells):
            return None
        res = self.grid.resolution
        if float((cells.max(axis=0) - cells.min(axis=0) + 1).max()) * res > WALKER_EXTENT_M:
            return None
        if not bool(self._known_free[cells[:, 0], cells[:, 1]].all()):
            return None                   # in unknown space (exploring): the world being found
        if not bool((self._born[cells[:, 0], cells[:, 1]] > self._now - WALKER_NEW_S).all()):
            # not all just seen: a walker only if what is around them keeps changing (cells reported
            # gone within WALKER_EXTENT_M in the last WALKER_MOVED_S), a thing that stands still else
            m = int(math.ceil(WALKER_EXTENT_M / self.grid.resolution))
            (cy0, cx0), (cy1, cx1) = np.maximum(cells.min(axis=0) - m, 0), cells.max(axis=0) + m + 1
            if not bool((self._gone[cy0:cy1, cx0:cx1] > self._now - WALKER_MOVED_S).any()):
                return None
        return self._centre(cells)

    def _centre(self, cells: np.ndarray) -> tuple[float, float]:
        """The mean of (N, 2) cells' centres, in the map frame (m)."""
        my, mx = cells.mean(axis=0)
        g = self.grid
        return (float(g.origin[0] + (mx + 0.5) * g.resolution), float(g.origin[1] + (my + 0.5) * g.resolution))


def objects_near(objects: np.ndarray, grid: Grid, xy: tuple[float, float], radius: float) -> np.ndarray:
    """(N, 2) [iy, ix] of the True cells of `objects` whose centres lie within radius of xy."""
    found = disc_window(objects.shape, grid.resolution, grid.origin, xy[0], xy[1], radius)
    if found is None:
        return np.zeros((0, 2), np.int64)
    (sy, sx), disc = found
    return np.asarray(np.argwhere(disc & objects[sy, sx]) + np.array([sy.start, sx.start]), dtype=np.int64)
