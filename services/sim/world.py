"""The simulator's world: pure, deterministic 2-D physics for one or more robots.

Theory of operation
-------------------
The static world is a true occupancy grid (bool ``[iy, ix]``, iy = 0 the bottom row, cell (0, 0)
with its bottom-left corner at ``origin``). Every occupied cell is a solid axis-aligned square;
everything off the grid is free space (a robot may leave the map, which the planner's "grow the
map" work needs; walkers are kept on it by their own behaviour). Moving things are discs: robots,
random walkers and people standing still.

Robots are differential-drive discs. A command (v, w) is clamped to the speed limits, and the
actual velocities ramp toward it by at most ``a_max * dt`` and ``alpha_max * dt`` per step (the
P2OS firmware behaves alike). The pose then follows the exact arc of constant (v, w) over dt.
Motion is checked, not assumed: the arc is cut into pieces of at most ``_MAX_PIECE`` metres (so the
disc cannot skip past a corner between checks) and the first piece whose end overlaps a wall cell
or another disc is bisected down to ``_CONTACT_TOL``; the robot stops there with v = w = 0. Only the
position matters for overlap (a disc turning in place sweeps nothing), so a stopped robot can
always turn away. Contact is a state with hysteresis: it starts when a motion is blocked (that
transition is one collision event) and ends once the clearance has grown past ``_RELEASE``.
A robot that runs into another robot puts both in contact: one collision event for each (the
one standing still was hit all the same; ground truth does not ask whose fault it was). Bodies are
never allowed to overlap: placements that would overlap are refused with
:class:`PlacementError`, and every later move keeps it so.

Overlap and clearance are exact: the distance from a point to a square is
``hypot(max(|dx| - h, 0), max(|dy| - h, 0))``; to a disc it is the centre distance minus its
radius. A compiled kernel scans the cells in a box around the point; when it must find the
nearest wall anywhere (``clearance``) the box is doubled until the best distance found is within
it, which makes the answer exact.

The laser is a SICK LMS200: ``readings`` beams evenly over ``fov`` (index 0 at -fov/2, the right,
counter-clockwise), cast from a point ``laser_offset`` ahead of the centre. Each beam walks the
grid with Amanatides & Woo's DDA (from the point where the ray enters the grid's box) and returns
the exact distance at which it enters the first occupied cell; it is also intersected analytically
with every other disc; the nearest hit wins and no hit reads ``range_max``. Noise is Gaussian on
hits (clipped to [0, range_max]); a dropout reads ``range_max``, as the real sensor's "no echo".

Odometry integrates the *actual* motion increment (ds, dtheta) of each step, corrupted by a
systematic scale error and Gaussian noise whose variance grows linearly with the distance (or
angle) moved, so the drift after a path does not depend on the step size: the std after 1 m
straight is ``trans_std_per_m``. The odom frame coincides with the map frame at the start pose.

Walkers (the paper's two wandering robots) go straight at a constant speed with a small random
heading diffusion; when the disc swept ``lookahead`` metres ahead (plus a margin) is not clear of
walls, bodies or the map edge they pick a new clear heading at random. A move that would overlap
anything is cut short, so they never enter a wall or a robot. People never move.

Randomness comes from numpy Generators seeded from ``(seed, stream, index)``: walkers, placement,
and each robot's laser and odometry have their own streams, so a run is a pure function of the
seed and the sequence of calls.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit
from navd import validate as V
from navd.robot import RobotGeometry
from navd.errors import NavdValueError

__all__ = [
    "WorldError",
    "PlacementError",
    "RobotSpec",
    "LaserSpec",
    "OdomNoise",
    "Pose",
    "World",
    "arc_step",
    "warm_up",
]

_MAX_PIECE = 0.05  # m of travel between overlap checks (sliver missed by a 0.275 m disc < 1.2 mm)
_CONTACT_TOL = 1e-4  # m: a blocked robot stops within this of the contact point
_RELEASE = 1e-3  # m of clearance that ends a contact (> _CONTACT_TOL, hence hysteresis)
_STREAM_WALKERS, _STREAM_PLACE, _STREAM_LASER, _STREAM_ODOM = 1, 2, 3, 4


class WorldError(NavdValueError):
    """Bad input to the world (bad array, unknown robot, non-finite number, ...)."""


class PlacementError(WorldError):
    """A body would be placed overlapping a wall or another body."""


_finite = functools.partial(V.finite, error=WorldError)
_positive = functools.partial(V.positive, error=WorldError)
_non_negative = functools.partial(V.non_negative, error=WorldError)


@dataclass(frozen=True, kw_only=True)
class RobotSpec(RobotGeometry):
    """The simulated body: the robot's geometry (navd.robot.RobotGeometry: radius, laser mounting,
    motion limits; defaults are the Pioneer 2-DX's, ARIA p2dx parameters), refused as a WorldError.
    Any RobotGeometry will do for add_robot: the daemon's and the body's are the same value."""

    error: ClassVar[type[ValueError]] = WorldError


@dataclass(frozen=True)
class LaserSpec:
    """SICK LMS200: 180 deg, 181 (1 deg) or 361 (0.5 deg) readings, 8 m in mm mode."""

    readings: int = 361
    fov: float = math.pi
    range_max: float = 8.0
    noise_std: float = 0.0  # m, Gaussian on hits
    dropout: float = 0.0  # probability a reading is lost (reads range_max)

    def __post_init__(self) -> None:
        if isinstance(self.readings, bool) or not isinstance(self.readings, (int, np.integer)) or self.readings < 2:
            raise WorldError(f"LaserSpec.readings must be an integer >= 2, got {self.readings!r}")
        fov = _positive("LaserSpec.fov", self.fov)
        if fov > 2.0 * math.pi:
            raise WorldError(f"LaserSpec.fov must be <= 2*pi, got {self.fov!r}")
        _positive("LaserSpec.range_max", self.range_max)
        _non_negative("LaserSpec.noise_std", self.noise_std)
        p = _non_negative("LaserSpec.dropout", self.dropout)
        if p > 1.0:
            raise WorldError(f"LaserSpec.dropout must be a probability in [0, 1], got {self.dropout!r}")


@dataclass(frozen=True)
class OdomNoise:
    """Odometry error model; all zero is perfect odometry.

    Random parts have variance proportional to the motion: after travelling d metres straight the
    distance error has std ``trans_std_per_m * sqrt(d)`` and the heading error
    ``rot_std_per_m * sqrt(d)``; after turning a radians the heading error has std
    ``rot_std_per_rad * sqrt(a)``. Scale errors are systematic: odometry reports
    ``(1 + trans_scale)`` times the distance and ``(1 + rot_scale)`` times the angle.
    """

    trans_std_per_m: float = 0.0
    rot_std_per_rad: float = 0.0
    rot_std_per_m: float = 0.0
    trans_scale: float = 0.0
    rot_scale: float = 0.0

    def __post_init__(self) -> None:
        for k in ("trans_std_per_m", "rot_std_per_rad", "rot_std_per_m"):
            _non_negative(f"OdomNoise.{k}", getattr(self, k))
        for k in ("trans_scale", "rot_scale"):
            if _finite(f"OdomNoise.{k}", getattr(self, k)) <= -1.0:
                raise WorldError(f"OdomNoise.{k} must be > -1, got {getattr(self, k)!r}")


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    theta: float


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def arc_step(x: float, y: float, theta: float, ds: float, dtheta: float) -> tuple[float, float, float]:
    """Pose after moving ``ds`` along an arc that turns by ``dtheta`` (exact for constant v, w)."""
    if abs(dtheta) < 1e-9:
        # second-order term keeps the small-angle case continuous with the exact formula
        mid = theta + 0.5 * dtheta
        return x + ds * math.cos(mid), y + ds * math.sin(mid), _wrap(theta + dtheta)
    r = ds / dtheta
    t2 = theta + dtheta
    return x + r * (math.sin(t2) - math.sin(theta)), y - r * (math.cos(t2) - math.cos(theta)), _wrap(t2)


# --------------------------------------------------------------------------- compiled kernels


@njit(cache=True)
def _wall_distance(occ, res, ox, oy, px, py, maxd):  # pragma: no cover - compiled
    """Distance from (px, py) to the nearest occupied square meeting the box p +- maxd; inf if none.

    Any cell outside that box is farther than maxd, so a result <= maxd is the true nearest.
    """
    h, w = occ.shape
    ix0 = int(math.floor((px - maxd - ox) / res))
    ix1 = int(math.floor((px + maxd - ox) / res))
    iy0 = int(math.floor((py - maxd - oy) / res))
    iy1 = int(math.floor((py + maxd - oy) / res))
    if ix0 < 0:
        ix0 = 0
    if iy0 < 0:
        iy0 = 0
    if ix1 > w - 1:
        ix1 = w - 1
    if iy1 > h - 1:
        iy1 = h - 1
    half = 0.5 * res
    best = np.inf
    for iy in range(iy0, iy1 + 1):
        dy = abs(py - (oy + (iy + 0.5) * res)) - half
        if dy < 0.0:
            dy = 0.0
        dy2 = dy * dy
        if dy2 >= best:
            continue
        for ix in range(ix0, ix1 + 1):
            if occ[iy, ix]:
                dx = abs(px - (ox + (ix + 0.5) * res)) - half
                if dx < 0.0:
                    dx = 0.0
                d2 = dx * dx + dy2
                if d2 < best:
                    best = d2
    return math.sqrt(best)


@njit(cache=True)
def _body_clearance(occ, res, ox, oy, px, py, radius, discs, reach):  # pragma: no cover - compiled
    """Gap between a disc at (px, py) and the nearest wall or disc, searched within ``reach`` of
    its edge (a wall farther than that counts as inf). Negative means overlap."""
    best = _wall_distance(occ, res, ox, oy, px, py, radius + reach) - radius
    for k in range(discs.shape[0]):
        g = math.hypot(px - discs[k, 0], py - discs[k, 1]) - radius - discs[k, 2]
        if g < best:
            best = g
    return best


@njit(cache=True)
def _grid_ray(occ, res, ox, oy, px, py, dx, dy, rmax):  # pragma: no cover - compiled
    """Distance along the unit ray p + t d at which it enters the first occupied cell (inf if none
    within rmax). Amanatides & Woo: step to whichever cell boundary the ray crosses first."""
    h, w = occ.shape
    t0 = 0.0
    t1 = rmax
    xmin, xmax = ox, ox + w * res
    ymin, ymax = oy, oy + h * res
    if abs(dx) < 1e-15:
        if px < xmin or px > xmax:
            return np.inf
    else:
        a = (xmin - px) / dx
        b = (xmax - px) / dx
        if a > b:
            a, b = b, a
        if a > t0:
            t0 = a
        if b < t1:
            t1 = b
    if abs(dy) < 1e-15:
        if py < ymin or py > ymax:
            return np.inf
    else:
        a = (ymin - py) / dy
        b = (ymax - py) / dy
        if a > b:
            a, b = b, a
        if a > t0:
            t0 = a
        if b < t1:
            t1 = b
    if t0 > t1:
        return np.inf
    ix = int(math.floor((px + t0 * dx - ox) / res))
    iy = int(math.floor((py + t0 * dy - oy) / res))
    # the entry point lies on the box boundary; rounding may put it one cell outside
    if ix < 0:
        ix = 0
    elif ix > w - 1:
        ix = w - 1
    if iy < 0:
        iy = 0
    elif iy > h - 1:
        iy = h - 1
    if dx > 1e-15:
        sx = 1
        tmx = (ox + (ix + 1) * res - px) / dx
        tdx = res / dx
    elif dx < -1e-15:
        sx = -1
        tmx = (ox + ix * res - px) / dx
        tdx = -res / dx
    else:
        sx = 0
        tmx = np.inf
        tdx = np.inf
    if dy > 1e-15:
        sy = 1
        tmy = (oy + (iy + 1) * res - py) / dy
        tdy = res / dy
    elif dy < -1e-15:
        sy = -1
        tmy = (oy + iy * res - py) / dy
        tdy = -res / dy
    else:
        sy = 0
        tmy = np.inf
        tdy = np.inf
    t = t0
    while True:
        if occ[iy, ix]:
            return t
        if tmx < tmy:
            t = tmx
            ix += sx
            tmx += tdx
            if ix < 0 or ix >= w:
                return np.inf
        else:
            t = tmy
            iy += sy
            tmy += tdy
            if iy < 0 or iy >= h:
                return np.inf
        if t > t1:
            return np.inf


@njit(cache=True)
def _cast(occ, res, ox, oy, px, py, angles, rmax, discs):  # pragma: no cover - compiled
    n = angles.shape[0]
    out = np.empty(n)
    for i in range(n):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best = _grid_ray(occ, res, ox, oy, px, py, dx, dy, rmax)
        for k in range(discs.shape[0]):
            # |p + t d - c|^2 = r^2 with |d| = 1:  t^2 + 2 b t + c0 = 0
            qx = px - discs[k, 0]
            qy = py - discs[k, 1]
            r = discs[k, 2]
            c0 = qx * qx + qy * qy - r * r
            if c0 <= 0.0:
                best = 0.0  # the beam starts inside the disc
                continue
            b = qx * dx + qy * dy
            if b >= 0.0:
                continue  # moving away from the disc
            disc = b * b - c0
            if disc < 0.0:
                continue
            t = -b - math.sqrt(disc)
            if t < best:
                best = t
        out[i] = best if best <= rmax else rmax
    return out


_NO_DISCS = np.zeros((0, 3))


def warm_up() -> None:
    """Compile (or load from cache) the kernels, so the first step of a run is not slow."""
    occ = np.zeros((2, 2), dtype=np.uint8)
    occ[0, 0] = 1
    discs = np.array([[0.5, 0.5, 0.1]])
    _cast(occ, 1.0, 0.0, 0.0, 1.5, 1.5, np.array([0.0, 3.0]), 8.0, discs)
    _body_clearance(occ, 1.0, 0.0, 0.0, 1.5, 1.5, 0.2, discs, 1.0)


# --------------------------------------------------------------------------- bodies


class _Robot:
    __slots__ = (
        "name", "spec", "laser", "noise", "x", "y", "theta", "v", "w", "v_cmd", "w_cmd",
        "ox", "oy", "otheta", "ov", "ow", "collisions", "contact", "angles", "laser_rng", "odom_rng",
    )

    def __init__(self, name: str, pose: Pose, spec: RobotGeometry, laser: LaserSpec, noise: OdomNoise,
                 laser_rng: np.random.Generator, odom_rng: np.random.Generator) -> None:
        self.name, self.spec, self.laser, self.noise = name, spec, laser, noise
        self.x, self.y, self.theta = pose.x, pose.y, _wrap(pose.theta)
        self.v = self.w = self.v_cmd = self.w_cmd = 0.0
        self.ox, self.oy, self.otheta = self.x, self.y, self.theta
        self.ov = self.ow = 0.0
        self.collisions = 0
        self.contact = False
        self.angles = np.linspace(-laser.fov / 2.0, laser.fov / 2.0, int(laser.readings))
        self.angles.setflags(write=False)
        self.laser_rng, self.odom_rng = laser_rng, odom_rng


class _Disc:
    __slots__ = ("x", "y", "radius", "kind", "heading", "speed")

    def __init__(self, x: float, y: float, radius: float, kind: str, heading: float = 0.0,
                 speed: float = 0.0) -> None:
        self.x, self.y, self.radius, self.kind, self.heading, self.speed = x, y, radius, kind, heading, speed


class World:
    """A true occupancy grid with robots, walkers and people; advanced by :meth:`step`."""

    #: walker behaviour: heading diffusion (rad/sqrt(s)), margin kept from things (m), candidates tried
    walker_turn_noise = 0.4
    walker_margin = 0.1
    walker_candidates = 16

    def __init__(self, occupied: np.ndarray, resolution: float, origin: tuple[float, float],
                 seed: int = 0) -> None:
        occ = np.asarray(occupied)
        if occ.ndim != 2 or occ.shape[0] < 1 or occ.shape[1] < 1:
            raise WorldError(f"occupied must be a non-empty 2-D array [iy, ix], got shape {occ.shape}")
        if occ.dtype != np.bool_:
            if not np.issubdtype(occ.dtype, np.integer):
                raise WorldError(f"occupied must be a bool array, got dtype {occ.dtype}")
            if occ.size and occ.min() < 0:
                # an int8 Grid.data has -1 for unknown; the true world has no unknown cells
                raise WorldError("occupied has negative (unknown) cells; pass a bool array such as grid.occupied()")
            occ = occ != 0
        self._occ = np.ascontiguousarray(occ, dtype=np.uint8)
        self._occ.setflags(write=False)
        self.resolution = _positive("resolution", resolution)
        try:
            ox, oy = origin
        except (TypeError, ValueError):
            raise WorldError(f"origin must be a pair (x, y), got {origin!r}") from None
        self.origin = (_finite("origin x", ox), _finite("origin y", oy))
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise WorldError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.time = 0.0
        self._robots: dict[str, _Robot] = {}
        self._objects: list[_Disc] = []
        self._walker_rng = np.random.default_rng([self.seed, _STREAM_WALKERS])
        self._place_rng = np.random.default_rng([self.seed, _STREAM_PLACE])
        h, w = self._occ.shape
        self._extent = (self.origin[0], self.origin[1],
                        self.origin[0] + w * self.resolution, self.origin[1] + h * self.resolution)
        self._any_wall = bool(self._occ.any())

    # ------------------------------------------------------------------ geometry helpers

    @property
    def occupied(self) -> np.ndarray:
        """The true occupancy (read-only bool view)."""
        return self._occ.view(np.bool_)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in metres."""
        return self._extent

    def _discs(self, skip_robot: str | None = None, skip_object: int | None = None) -> np.ndarray:
        rows = [(r.x, r.y, r.spec.radius) for n, r in self._robots.items() if n != skip_robot]
        rows += [(o.x, o.y, o.radius) for i, o in enumerate(self._objects) if i != skip_object]
        return np.array(rows, dtype=np.float64).reshape(-1, 3) if rows else _NO_DISCS

    def _gap(self, x: float, y: float, radius: float, discs: np.ndarray, reach: float = 0.0) -> float:
        ox, oy = self.origin
        return float(_body_clearance(self._occ, self.resolution, ox, oy, x, y, radius, discs, reach))

    def _nearest_wall(self, x: float, y: float) -> float:
        if not self._any_wall:
            return math.inf
        ox, oy = self.origin
        x0, y0, x1, y1 = self._extent
        far = math.hypot(max(abs(x - x0), abs(x - x1)), max(abs(y - y0), abs(y - y1)))
        d = 1.0
        while True:
            best = float(_wall_distance(self._occ, self.resolution, ox, oy, x, y, d))
            if best <= d or d > far:
                return best
            d *= 2.0

    def _check_free(self, what: str, x: float, y: float, radius: float, discs: np.ndarray) -> None:
        gap = self._gap(x, y, radius, discs)
        if gap < 0.0:
            raise PlacementError(f"{what} at ({x:.3f}, {y:.3f}) radius {radius:.3f} overlaps "
                                 f"a wall or another body (by {-gap:.3f} m)")

    def _robot(self, name: str) -> _Robot:
        try:
            return self._robots[name]
        except (KeyError, TypeError):
            raise WorldError(f"no robot named {name!r} (have {sorted(self._robots)})") from None

    # ------------------------------------------------------------------ building

    def add_robot(self, name: str, pose: Pose, spec: RobotGeometry = RobotSpec(), laser: LaserSpec = LaserSpec(),
                  odom_noise: OdomNoise = OdomNoise()) -> None:
        if not isinstance(name, str) or not name:
            raise WorldError(f"robot name must be a non-empty string, got {name!r}")
        if name in self._robots:
            raise WorldError(f"robot {name!r} already exists")
        for obj, cls in ((pose, Pose), (spec, RobotGeometry), (laser, LaserSpec), (odom_noise, OdomNoise)):
            if not isinstance(obj, cls):
                raise WorldError(f"expected a {cls.__name__}, got {obj!r}")
        x, y, th = (_finite("pose.x", pose.x), _finite("pose.y", pose.y), _finite("pose.theta", pose.theta))
        self._check_free(f"robot {name!r}", x, y, spec.radius, self._discs())
        idx = len(self._robots)
        self._robots[name] = _Robot(
            name, Pose(x, y, th), spec, laser, odom_noise,
            np.random.default_rng([self.seed, _STREAM_LASER, idx]),
            np.random.default_rng([self.seed, _STREAM_ODOM, idx]),
        )

    def add_walker(self, pose: Pose, radius: float = 0.25, speed: float = 0.3) -> int:
        if not isinstance(pose, Pose):
            raise WorldError(f"expected a Pose, got {pose!r}")
        x, y, th = (_finite("pose.x", pose.x), _finite("pose.y", pose.y), _finite("pose.theta", pose.theta))
        r = _positive("walker radius", radius)
        s = _non_negative("walker speed", speed)
        self._check_free("walker", x, y, r, self._discs())
        self._objects.append(_Disc(x, y, r, "walker", _wrap(th), s))
        return len(self._objects) - 1

    def add_person(self, x: float, y: float, radius: float = 0.2) -> int:
        x, y = _finite("person x", x), _finite("person y", y)
        r = _positive("person radius", radius)
        self._check_free("person", x, y, r, self._discs())
        self._objects.append(_Disc(x, y, r, "person"))
        return len(self._objects) - 1

    def random_free_pose(self, radius: float = 0.25, margin: float = 0.1, min_robot_distance: float = 1.0,
                         max_tries: int = 10000, area: tuple[float, float, float, float] | None = None) -> Pose:
        """A seeded random pose on the grid where a disc of ``radius`` keeps ``margin`` from every wall,
        body and the map edge, and whose centre is at least ``min_robot_distance`` from each robot;
        within ``area`` (x0, y0, x1, y1) when given."""
        r = _positive("radius", radius)
        m = _non_negative("margin", margin)
        dmin = _non_negative("min_robot_distance", min_robot_distance)
        x0, y0, x1, y1 = self._extent
        if area is not None:
            ax0, ay0, ax1, ay1 = (_finite("area", v) for v in area)
            x0, y0, x1, y1 = max(x0, min(ax0, ax1)), max(y0, min(ay0, ay1)), min(x1, max(ax0, ax1)), min(y1, max(ay0, ay1))
        lo_x, hi_x, lo_y, hi_y = x0 + r + m, x1 - r - m, y0 + r + m, y1 - r - m
        if lo_x > hi_x or lo_y > hi_y:
            raise PlacementError(f"the {'area' if area is not None else 'map'} is too small for a disc of "
                                 f"radius {r} with margin {m}")
        discs = self._discs()
        robots = [(b.x, b.y) for b in self._robots.values()]
        for _ in range(int(max_tries)):
            x = float(self._place_rng.uniform(lo_x, hi_x))
            y = float(self._place_rng.uniform(lo_y, hi_y))
            th = float(self._place_rng.uniform(-math.pi, math.pi))
            if any(math.hypot(x - rx, y - ry) < dmin for rx, ry in robots):
                continue
            if self._gap(x, y, r, discs, m) >= m:
                return Pose(x, y, th)
        raise PlacementError(f"no free pose found in {max_tries} tries (radius {r}, margin {m})")

    # ------------------------------------------------------------------ commands and time

    def set_command(self, name: str, v: float, w: float) -> None:
        rb = self._robot(name)
        rb.v_cmd = _finite("v", v)
        rb.w_cmd = _finite("w", w)

    def step(self, dt: float) -> None:
        """Advance by dt: robots first (in the order added), then walkers, then the clock."""
        dt = _positive("dt", dt)
        for rb in self._robots.values():
            self._step_robot(rb, dt)
        for i, ob in enumerate(self._objects):
            if ob.kind == "walker":
                self._step_walker(i, ob, dt)
        self.time += dt

    def _step_robot(self, rb: _Robot, dt: float) -> None:
        sp = rb.spec
        vt = min(max(rb.v_cmd, -sp.v_max), sp.v_max)
        wt = min(max(rb.w_cmd, -sp.w_max), sp.w_max)
        dv, dw = sp.a_max * dt, sp.alpha_max * dt
        rb.v += min(max(vt - rb.v, -dv), dv)
        rb.w += min(max(wt - rb.w, -dw), dw)
        ds, dth = rb.v * dt, rb.w * dt
        x0, y0, th0 = rb.x, rb.y, rb.theta
        discs = self._discs(skip_robot=rb.name)
        radius = sp.radius

        def free(f: float) -> tuple[bool, tuple[float, float, float]]:
            p = arc_step(x0, y0, th0, ds * f, dth * f)
            return self._gap(p[0], p[1], radius, discs) >= 0.0, p

        blocked = False
        done, pose = 0.0, (x0, y0, th0)
        n = max(1, math.ceil(abs(ds) / _MAX_PIECE))
        if ds != 0.0:
            for k in range(1, n + 1):
                ok, p = free(k / n)
                if not ok:
                    blocked = True
                    lo, hi = done, k / n
                    while (hi - lo) * abs(ds) > _CONTACT_TOL:
                        mid = 0.5 * (lo + hi)
                        ok_mid, p_mid = free(mid)
                        if ok_mid:
                            lo, pose = mid, p_mid
                        else:
                            hi = mid
                    done = lo
                    break
                done, pose = k / n, p
        else:
            pose = arc_step(x0, y0, th0, 0.0, dth)
            done = 1.0
        rb.x, rb.y, rb.theta = pose
        if blocked:
            rb.v = rb.w = 0.0
            if not rb.contact:
                rb.collisions += 1
            rb.contact = True
            # a robot it ran into is in contact too: a robot-robot collision counts for both
            for other in self._robots.values():
                if other is not rb and math.hypot(other.x - rb.x, other.y - rb.y) \
                        - other.spec.radius - radius <= 2.0 * _CONTACT_TOL:
                    if not other.contact:
                        other.collisions += 1
                    other.contact = True
        elif rb.contact and self._robot_clearance(rb) > _RELEASE:
            rb.contact = False
        self._odometry(rb, ds * done, dth * done, dt)

    def _odometry(self, rb: _Robot, ds: float, dth: float, dt: float) -> None:
        nz = rb.noise
        e = rb.odom_rng.standard_normal(3)  # drawn every step so the stream does not depend on motion
        dist, turn = abs(ds), abs(dth)
        ds_m = ds * (1.0 + nz.trans_scale) + nz.trans_std_per_m * math.sqrt(dist) * e[0]
        dth_m = (dth * (1.0 + nz.rot_scale) + nz.rot_std_per_rad * math.sqrt(turn) * e[1]
                 + nz.rot_std_per_m * math.sqrt(dist) * e[2])
        rb.ox, rb.oy, rb.otheta = arc_step(rb.ox, rb.oy, rb.otheta, ds_m, dth_m)
        rb.ov, rb.ow = ds_m / dt, dth_m / dt

    # ------------------------------------------------------------------ walkers

    def _walker_ok(self, x: float, y: float, r: float, discs: np.ndarray, margin: float) -> bool:
        x0, y0, x1, y1 = self._extent
        if x - r - margin < x0 or x + r + margin > x1 or y - r - margin < y0 or y + r + margin > y1:
            return False
        return self._gap(x, y, r, discs, margin) >= margin

    def _free_run(self, ob: _Disc, heading: float, discs: np.ndarray, lookahead: float,
                  margin: float | None = None) -> float:
        """How far ahead (up to lookahead) the walker's disc stays ``walker_margin`` (or `margin`) clear."""
        c, s = math.cos(heading), math.sin(heading)
        mg = self.walker_margin if margin is None else margin
        n = max(1, math.ceil(lookahead / (0.5 * ob.radius)))
        for k in range(1, n + 1):
            d = lookahead * k / n
            if not self._walker_ok(ob.x + d * c, ob.y + d * s, ob.radius, discs, mg):
                return lookahead * (k - 1) / n
        return lookahead

    def _step_walker(self, i: int, ob: _Disc, dt: float) -> None:
        rng = self._walker_rng
        noise = rng.standard_normal()
        if ob.speed <= 0.0:
            return
        discs = self._discs(skip_object=i)
        look = max(0.5, 1.5 * ob.speed)
        heading = _wrap(ob.heading + self.walker_turn_noise * math.sqrt(dt) * noise)
        if self._free_run(ob, heading, discs, look) < look:
            # turn away: a random clear heading, else the one with the longest clear run
            k = self.walker_candidates
            cands = heading + rng.uniform(0.0, 2 * math.pi) + np.arange(k) * (2 * math.pi / k)
            runs = np.array([self._free_run(ob, float(h), discs, look) for h in cands])
            clear = np.flatnonzero(runs >= look)
            if not clear.size:
                # boxed in with its margin (placed in a pocket whose way out is tighter): look again without it
                runs = np.array([self._free_run(ob, float(h), discs, look, 0.0) for h in cands])
                clear = np.flatnonzero(runs >= look)
            pick = int(rng.choice(clear)) if clear.size else int(np.argmax(runs))
            heading = _wrap(float(cands[pick]))
            if not clear.size and runs[pick] <= 0.0:
                ob.heading = heading  # boxed in: turn only
                return
        ob.heading = heading
        # move, cut short at the first piece that would overlap something
        dist = ob.speed * dt
        c, s = math.cos(heading), math.sin(heading)
        n = max(1, math.ceil(dist / _MAX_PIECE))
        x, y = ob.x, ob.y
        for k in range(1, n + 1):
            nx, ny = ob.x + dist * k / n * c, ob.y + dist * k / n * s
            if not self._walker_ok(nx, ny, ob.radius, discs, 0.0):
                break
            x, y = nx, ny
        ob.x, ob.y = x, y

    # ------------------------------------------------------------------ queries

    def robots(self) -> list[str]:
        return list(self._robots)

    def true_pose(self, name: str) -> Pose:
        rb = self._robot(name)
        return Pose(rb.x, rb.y, rb.theta)

    def true_velocity(self, name: str) -> tuple[float, float]:
        rb = self._robot(name)
        return rb.v, rb.w

    def odom(self, name: str) -> tuple[Pose, float, float]:
        """Pose in the odom frame (which starts at the true start pose) and the measured v, w."""
        rb = self._robot(name)
        return Pose(rb.ox, rb.oy, rb.otheta), rb.ov, rb.ow

    def laser_angles(self, name: str) -> np.ndarray:
        """Beam angles relative to the heading, increasing (read-only)."""
        return self._robot(name).angles

    def laser_pose(self, name: str) -> Pose:
        rb = self._robot(name)
        off = rb.spec.laser_offset
        return Pose(rb.x + off * math.cos(rb.theta), rb.y + off * math.sin(rb.theta), rb.theta)

    def scan(self, name: str) -> np.ndarray:
        """Ranges in metres, index 0 at -fov/2 (the right), counter-clockwise; range_max = no return."""
        rb = self._robot(name)
        lz = rb.laser
        lp = self.laser_pose(name)
        ox, oy = self.origin
        r = _cast(self._occ, self.resolution, ox, oy, lp.x, lp.y, rb.angles + rb.theta,
                  float(lz.range_max), self._discs(skip_robot=name))
        n = r.shape[0]
        # draw both arrays every scan so the stream does not depend on what the beams hit
        noise = rb.laser_rng.standard_normal(n)
        lost = rb.laser_rng.random(n) < lz.dropout
        if lz.noise_std > 0.0:
            hit = r < lz.range_max
            r[hit] = np.clip(r[hit] + lz.noise_std * noise[hit], 0.0, lz.range_max)
        r[lost] = lz.range_max
        return r

    def objects(self) -> list[tuple[float, float, float, str]]:
        """(x, y, radius, kind) of every walker and person, by id."""
        return [(o.x, o.y, o.radius, o.kind) for o in self._objects]

    def collisions(self, name: str) -> int:
        """Number of collision events (transitions into contact) so far."""
        return self._robot(name).collisions

    def in_contact(self, name: str) -> bool:
        return self._robot(name).contact

    def _robot_clearance(self, rb: _Robot) -> float:
        wall = self._nearest_wall(rb.x, rb.y) - rb.spec.radius
        discs = self._discs(skip_robot=rb.name)
        if discs.shape[0]:
            d = np.hypot(discs[:, 0] - rb.x, discs[:, 1] - rb.y) - discs[:, 2] - rb.spec.radius
            wall = min(wall, float(d.min()))
        return wall

    def clearance(self, name: str) -> float:
        """Distance from the robot's disc edge to the nearest wall cell or body (inf if none)."""
        return self._robot_clearance(self._robot(name))
