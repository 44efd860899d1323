"""Robots that meet: what a daemon does with what the other robots of its fleet tell it.

Theory of operation
-------------------
Every daemon publishes its :class:`~navd.messages.FleetStatus` on ``navd/<robot>/fleet`` (pose,
radius, speed, navigator state, the next ``horizon_m`` of its path thinned to ``path_step_m``, and
whether it is giving way) and listens to everyone's (``navd/*/fleet``). This module turns those
into three things, all pure functions of the statuses and the robot's own pose:

1. **What the mapper must not learn.** A peer under way (driving a goal, even turning on the
   spot) is not an obstacle of the map: hits within ``mask_margin`` of its disc are left out of
   the mapper's scan (else every robot would paint the others' trails into its map, and objects
   seen at full count never age). A peer standing still (slower than ``parked_speed``) with no
   goal or while it gives way is mapped as the laser sees it, so the planner plans round a parked
   or waiting robot -- unless it stands in a narrow place (a doorway), which it would close in
   the others' maps (their goals would end ``no_path``). Once it has moved more than its radius
   from where it stood, the mapper forgets the objects within ``radius + mask_margin`` of that
   spot (:meth:`FleetView.left_spots`).
2. **What the controller must keep clear of.** Each live peer's disc as points on its outline (at
   its position and ``lead_s`` ahead along its heading), in the robot frame: the trajectory
   controller's extra obstacle points, so a peer beside or behind (where the laser does not look)
   is not swept into.
3. **Who goes first in a narrow passage** (:func:`must_yield`). Two robots *conflict* when a point
   of one's path ahead comes within ``r1 + r2 + margin`` of the other's position or path ahead. A
   conflict matters only where the passage is narrow: where the two overlap, the shortest chord
   between walls of the prior map through a point of either path is below ``narrow_width``.
   Then exactly one goes: a peer already giving way to this robot lets it go; else the one nearer
   the narrow place along its path goes first (it is in or at the passage: backing out would
   block, and a robot following another through a door must not stop the one ahead);
   within ``tie_m`` of each other, the one with the lower name (the right of way). The other stops
   (v = w = 0) once the conflict is within ``yield_distance`` (plus its radius) ahead along its
   path, i.e. before the doorway, keeps giving way to that peer while the conflict lasts (no
   flip-flop as paths are re-planned), and drives on when it clears -- or after ``max_wait_s`` of
   giving way to the same peer, leaving it to the controller. A peer that gives way to this robot
   never makes it wait, so two robots never wait for each other.

In the open, robots do not wait: each sees the other in its laser and as the controller's points,
and the controllers pass each other. Time is the status stamps (the sensor clock) except for
staleness, which the node judges on its receive clock (``stale_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FleetConfig", "Peer", "Advice", "PassageWidth", "FleetView", "must_yield", "hit_mask",
           "footprint_points", "thin_path", "conflict"]


@dataclass(frozen=True)
class FleetConfig:
    enabled: bool = False
    stale_s: float = 2.0            # receive-clock seconds a peer's status stays valid
    publish_period_s: float = 0.2   # sensor-clock seconds between this robot's statuses
    horizon_m: float = 3.0          # metres of the path ahead shared
    path_step_m: float = 0.2        # spacing of the shared path's points
    margin: float = 0.15            # m beyond the two radii that still counts as a conflict
    narrow_width: float = 1.6       # m of free width across the path: below it one robot at a time
    yield_distance: float = 1.2     # m: give way when the conflict is this close ahead (plus the radius)
    mask_margin: float = 0.15       # m round a moving peer's disc whose laser hits are not mapped
    parked_speed: float = 0.05      # m/s: a peer slower than this is mapped like any obstacle
    lead_s: float = 1.0             # s: the controller also keeps clear of a peer up to this far ahead
    outline_points: int = 16        # points on each peer's outline for the controller
    max_wait_s: float = 30.0        # s of giving way to one peer before leaving it to the controller
    max_total_wait_s: float = 120.0  # s of giving way in all for one goal (to any peers): then no more
    #                                  (made-up peer names, one after another, each max_wait_s)
    tie_m: float = 0.5              # m: nearer the conflict by less than this is a tie (the name decides)
    max_peer_radius: float = 1.0    # m: a status claiming a bigger body is refused (what a peer masks
    #                                 from the map, and clears when it leaves a spot, is its disc)

    def __post_init__(self) -> None:
        for k in ("stale_s", "publish_period_s", "horizon_m", "path_step_m", "narrow_width", "max_wait_s",
                  "max_total_wait_s", "max_peer_radius"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"fleet.{k} must be a positive number, got {v!r}")
        for k in ("margin", "yield_distance", "mask_margin", "parked_speed", "lead_s", "tie_m"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"fleet.{k} must be a number >= 0, got {v!r}")
        if not (isinstance(self.outline_points, int) and 3 <= self.outline_points <= 256):
            raise ValueError(f"fleet.outline_points must be an integer in [3, 256], got {self.outline_points!r}")


@dataclass(frozen=True, eq=False)
class Peer:
    name: str
    x: float
    y: float
    theta: float
    v: float = 0.0
    radius: float = 0.275
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # (K, 2) ahead, map frame
    active: bool = False            # following a goal
    waiting: bool = False
    waiting_for: str | None = None
    stamp: float = 0.0              # the status's own stamp
    seen: float = 0.0               # receive clock

    def points(self) -> np.ndarray:
        """Its position and its path ahead: where it is and will be."""
        here = np.array([[self.x, self.y]])
        return np.vstack([here, self.path]) if len(self.path) else here



@dataclass(frozen=True)
class Advice:
    wait: bool = False
    waiting_for: str | None = None
    reason: str = ""


def thin_path(points: np.ndarray, start: tuple[float, float], horizon: float, step: float) -> np.ndarray:
    """The path from the point nearest ``start`` onward, ``horizon`` metres of it, resampled every
    ``step`` metres (the last point kept): what a robot shares of its path."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return pts
    i = int(np.argmin(np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1])))
    pts = pts[i:]
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = s <= horizon
    pts, s = pts[keep], s[keep]
    if len(pts) < 2:
        return pts
    at = np.arange(0.0, s[-1], step)
    out = np.stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])], axis=1)
    return np.vstack([out, pts[-1:]])


_DIRS = np.radians(np.arange(0.0, 180.0, 5.0))


class PassageWidth:
    """How narrow the free space is at a point, from a wall grid (bool ``[iy, ix]``, row 0 the
    bottom, ``origin`` its bottom-left corner): the shortest chord through the point between
    walls, over lines every 5 degrees, each way cast up to ``reach`` metres (off the grid is
    free, and a chord longer than that is inf). A point in a 1 m doorway has 1 m; one beside a
    single wall has inf. Computed per cell and kept (a path crosses the same cells again and again)."""

    def __init__(self, walls: np.ndarray, resolution: float, origin: tuple[float, float], reach: float = 2.0):
        self.walls = np.asarray(walls, dtype=bool)
        self.res = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.reach = float(reach)
        n = max(2, int(math.ceil(self.reach / (0.5 * self.res))))
        self._steps = np.linspace(0.0, self.reach, n + 1)[1:]
        self._dx, self._dy = np.cos(_DIRS), np.sin(_DIRS)
        self._grid = np.full(self.walls.shape, np.nan, dtype=np.float32)
        self._off: dict[tuple[int, int], float] = {}

    def _runs(self, x: float, y: float, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Free distance from (x, y) along each unit (dx, dy), up to ``reach`` (inf beyond)."""
        h, w = self.walls.shape
        xs = x + self._steps[None, :] * dx[:, None]
        ys = y + self._steps[None, :] * dy[:, None]
        ix = np.floor((xs - self.origin[0]) / self.res).astype(np.int64)
        iy = np.floor((ys - self.origin[1]) / self.res).astype(np.int64)
        on = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        hit = np.zeros(xs.shape, dtype=bool)
        hit[on] = self.walls[iy[on], ix[on]]
        first = np.argmax(hit, axis=1)
        return np.where(hit.any(axis=1), self._steps[first], np.inf)

    def _cell(self, cx: int, cy: int) -> float:
        x = self.origin[0] + (cx + 0.5) * self.res
        y = self.origin[1] + (cy + 0.5) * self.res
        return float((self._runs(x, y, self._dx, self._dy) + self._runs(x, y, -self._dx, -self._dy)).min())

    def __call__(self, x: float, y: float) -> float:
        return float(self.along(np.array([[x, y]]))[0])

    def along(self, path: np.ndarray) -> np.ndarray:
        """The width at each point of ``path`` (each cell computed once, and kept: on the grid in
        an array, off it in a bounded dict)."""
        p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        ix = np.floor((p[:, 0] - self.origin[0]) / self.res)
        iy = np.floor((p[:, 1] - self.origin[1]) / self.res)
        h, w = self.walls.shape
        on = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        out = np.empty(len(p))
        jx, jy = ix[on].astype(np.int64), iy[on].astype(np.int64)
        got = self._grid[jy, jx]
        todo = np.isnan(got)
        if todo.any():
            for cx, cy in np.unique(np.stack([jx[todo], jy[todo]], axis=1), axis=0):
                self._grid[cy, cx] = self._cell(int(cx), int(cy))
            got = self._grid[jy, jx]
        out[on] = got
        for k in np.flatnonzero(~on):
            if not (math.isfinite(ix[k]) and math.isfinite(iy[k])):
                out[k] = math.inf            # nowhere near a wall of this map
                continue
            key = (int(ix[k]), int(iy[k]))
            v = self._off.get(key)
            if v is None:
                if len(self._off) > 100_000:
                    self._off.clear()
                v = self._off[key] = self._cell(*key)
            out[k] = v
        return out


def _arclength(pts: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def clip_arc(pts: np.ndarray, length: float) -> np.ndarray:
    """The start of polyline ``pts`` up to ``length`` metres along it (cut between points)."""
    if len(pts) < 2:
        return pts
    s = _arclength(pts)
    k = int(np.searchsorted(s, length, side="right"))
    if k >= len(pts):
        return pts
    f = (length - s[k - 1]) / max(s[k] - s[k - 1], 1e-12)
    return np.vstack([pts[:k], pts[k - 1] + f * (pts[k] - pts[k - 1])])


def conflict(mine: np.ndarray, theirs: np.ndarray, reach: float) -> int | None:
    """Index of the first point of ``mine`` within ``reach`` of any point of ``theirs`` (None)."""
    if len(mine) == 0 or len(theirs) == 0:
        return None
    d = np.hypot(mine[:, None, 0] - theirs[None, :, 0], mine[:, None, 1] - theirs[None, :, 1]).min(axis=1)
    k = np.flatnonzero(d < reach)
    return int(k[0]) if len(k) else None


def _narrow(a: np.ndarray, b: np.ndarray, reach: float, width: PassageWidth, narrow_width: float) -> float | None:
    """Arc length along path ``a`` to the first narrow place of its stretch within ``reach`` of
    ``b`` (None: that stretch is open, or there is none)."""
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1]).min(axis=1)
    k = np.flatnonzero(d < reach)
    if len(k) == 0:
        return None
    lo, hi = max(int(k[0]) - 1, 0), min(int(k[-1]) + 2, len(a))
    s_all = _arclength(a)
    seg = a[lo:hi]
    if len(seg) < 2:
        return None
    # resampled at half a cell: a doorway in a thin wall is narrow over a few centimetres only
    s = s_all[lo:hi] - s_all[lo]
    at = np.arange(0.0, s[-1] + 1e-9, 0.5 * width.res)
    dense = np.stack([np.interp(at, s, seg[:, 0]), np.interp(at, s, seg[:, 1])], axis=1)
    n = np.flatnonzero(width.along(dense) < narrow_width)
    return float(s_all[lo] + at[n[0]]) if len(n) else None


def must_yield(me: Peer, peers: list[Peer], cfg: FleetConfig, width: PassageWidth | None,
               waited: dict[str, float] | None = None, waiting_for: str | None = None) -> Advice:
    """Should ``me`` give way now, and to whom (see the module's rule 3). ``me.path`` is its path
    ahead from where it is; ``waited`` holds the seconds it has given way to each peer so far;
    ``waiting_for`` the peer it gives way to now (kept while the conflict lasts: no flip-flop)."""
    if not me.active or len(me.path) == 0:
        return Advice()
    if waited is not None and sum(waited.values()) >= cfg.max_total_wait_s:
        return Advice()                  # given way long enough for this goal: the controller's now
    # a path is read up to twice the shared horizon: a status whose path runs on for kilometres
    # (255 points between a doorway and 5 km off, say) would cost minutes of resampling
    keep = 2.0 * cfg.horizon_m
    mine = clip_arc(me.points(), keep)
    s_mine = _arclength(mine)
    for p in sorted(peers, key=lambda q: q.name):
        if p.name == me.name or not p.active or len(p.path) == 0:
            continue                     # a parked robot is an obstacle of the map, not a rival
        if waited is not None and waited.get(p.name, 0.0) >= cfg.max_wait_s:
            continue
        theirs = clip_arc(p.points(), keep)
        reach = me.radius + p.radius + cfg.margin
        if math.hypot(p.x - me.x, p.y - me.y) > s_mine[-1] + _arclength(theirs)[-1] + reach:
            continue                     # too far apart for any two points to meet
        i = conflict(mine, theirs, reach)
        if i is None:
            continue
        j = conflict(theirs, mine, reach)
        j = 0 if j is None else j
        if p.waiting and p.waiting_for == me.name:
            continue                     # it gives way to me
        if waiting_for != p.name:
            if width is None:
                continue
            # the first narrow place where the two overlap, along each one's path
            n_me = _narrow(mine, theirs, reach, width, cfg.narrow_width)
            n_them = _narrow(theirs, mine, reach, width, cfg.narrow_width)
            if n_me is None and n_them is None:
                continue                 # open space: the controllers pass each other
            d_me = n_me if n_me is not None else float(s_mine[i])
            d_them = n_them if n_them is not None else float(_arclength(theirs)[j])
            if d_me + cfg.tie_m < d_them:
                continue                 # I get there first: I go
            if d_them + cfg.tie_m >= d_me and me.name < p.name:
                continue                 # as near as each other: the right of way is mine
            why = f"the narrow passage is {d_me:.2f} m ahead of me, {d_them:.2f} m ahead of it"
        else:
            why = "still in conflict"
        if s_mine[i] <= cfg.yield_distance + me.radius:
            return Advice(True, p.name, f"giving way to {p.name} ({why}; conflict at "
                                        f"({mine[i, 0]:.2f}, {mine[i, 1]:.2f}), {s_mine[i]:.2f} m ahead)")
    return Advice()


def hit_mask(laser: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray, range_max: float,
             discs: np.ndarray) -> np.ndarray:
    """True for the readings whose hit point lies within a disc (x, y, r) of ``discs``."""
    r = np.asarray(ranges, dtype=np.float64)
    out = np.zeros(r.shape, dtype=bool)
    d = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    if len(d) == 0 or len(r) == 0:
        return out
    hit = np.isfinite(r) & (r < range_max)
    a = laser[2] + np.asarray(angles, dtype=np.float64)
    hx = laser[0] + np.where(hit, r, 0.0) * np.cos(a)
    hy = laser[1] + np.where(hit, r, 0.0) * np.sin(a)
    near = (np.hypot(hx[:, None] - d[None, :, 0], hy[:, None] - d[None, :, 1]) <= d[None, :, 2]).any(axis=1)
    return hit & near


def footprint_points(pose: tuple[float, float, float], peers: list[Peer], cfg: FleetConfig,
                     reach: float = math.inf) -> np.ndarray:
    """(M, 2) robot-frame points on each peer's outline, where it is and ``lead_s`` ahead of it;
    only peers whose centre is within ``reach`` (plus their radius) of the robot."""
    n = cfg.outline_points
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rows = []
    for p in peers:
        if math.hypot(p.x - pose[0], p.y - pose[1]) > reach + p.radius:
            continue
        centres = [(p.x, p.y)]
        if cfg.lead_s > 0 and abs(p.v) > 1e-3:
            for f in (0.5, 1.0):
                d = p.v * cfg.lead_s * f
                centres.append((p.x + d * math.cos(p.theta), p.y + d * math.sin(p.theta)))
        for cx, cy in centres:
            rows.append(np.array([cx, cy]) + p.radius * ring)
    if not rows:
        return np.zeros((0, 2))
    pts = np.vstack(rows)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = pts[:, 0] - pose[0], pts[:, 1] - pose[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)


class FleetView:
    """The daemon's picture of its fleet, fed by the fleet node, read by the mapper and avoider
    nodes (synchronously, on the same loop). No I/O and no clock: times come in as arguments."""

    def __init__(self, me: str, radius: float, cfg: FleetConfig, width: PassageWidth | None = None):
        self.me, self.radius, self.cfg, self.width = me, float(radius), cfg, width
        self.peers: dict[str, Peer] = {}
        self.parked: dict[str, tuple[float, float, float]] = {}   # where a standing peer stood (x, y, r)
        self._left: list[tuple[float, float, float]] = []
        self._parked_new: list[tuple[float, float, float]] = []
        self.advice = Advice()
        self.waited: dict[str, float] = {}
        self._wait_since: float | None = None
        self.yields = 0                 # giving-way episodes so far
        self.started: list[str] = []    # why each episode began (the node logs and empties it)
        self.path = np.zeros((0, 2))    # own path ahead, as last shared
        self.active = False

    # -- input ------------------------------------------------------------------------------
    MAX_PEERS = 256                     # a flood of made-up robot names cannot grow the view without bound

    def update_peer(self, p: Peer) -> None:
        if p.name == self.me:
            return
        old = self.peers.get(p.name)
        if old is not None and p.stamp < old.stamp:
            return                       # an older status than the one held
        if old is None and len(self.peers) >= self.MAX_PEERS:
            del self.peers[min(self.peers, key=lambda n: self.peers[n].seen)]   # the one heard of longest ago
        self.peers[p.name] = p
        cfg = self.cfg
        if self.mapped(p):
            if p.name not in self.parked:
                self.parked[p.name] = (p.x, p.y, p.radius)
                self._parked_new.append((p.x, p.y, p.radius + cfg.mask_margin))
        else:
            spot = self.parked.get(p.name)
            if spot is not None and math.hypot(p.x - spot[0], p.y - spot[1]) > spot[2]:
                del self.parked[p.name]
                self._left.append((spot[0], spot[1], spot[2] + cfg.mask_margin))

    def expire(self, now_seen: float) -> None:
        """Forget peers not heard of for ``stale_s`` on the receive clock."""
        for name in [n for n, p in self.peers.items() if now_seen - p.seen > self.cfg.stale_s]:
            del self.peers[name]

    def remove(self, name: str) -> None:
        self.peers.pop(name, None)

    # -- output -----------------------------------------------------------------------------
    def live(self) -> list[Peer]:
        return list(self.peers.values())

    def mapped(self, p: Peer) -> bool:
        """Whether the laser's hits on peer ``p`` go into the map: only when it stands still
        (slower than ``parked_speed``) with no goal or giving way, and not in a narrow place."""
        if abs(p.v) >= self.cfg.parked_speed or (p.active and not p.waiting):
            return False
        return self.width is None or self.width(p.x, p.y) >= self.cfg.narrow_width

    def mask_discs(self) -> np.ndarray:
        """(K, 3) discs of the peers not mapped, grown by ``mask_margin``: hits there are left out."""
        rows = [(p.x, p.y, p.radius + self.cfg.mask_margin) for p in self.peers.values() if not self.mapped(p)]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def parked_spots(self) -> list[tuple[float, float, float]]:
        """Spots (x, y, radius, the same numbers :meth:`left_spots` gives when the peer leaves)
        peers have parked on since the last call: what is mapped there now is not theirs."""
        out, self._parked_new = self._parked_new, []
        return out

    def left_spots(self) -> list[tuple[float, float, float]]:
        """Spots (x, y, radius) peers stood on and have left since the last call: forget the
        objects there."""
        out, self._left = self._left, []
        return out

    def obstacles(self, pose: tuple[float, float, float], reach: float) -> np.ndarray:
        return footprint_points(pose, self.live(), self.cfg, reach)

    def decide(self, pose: tuple[float, float, float], path_ahead: np.ndarray, active: bool, stamp: float) -> Advice:
        """Give way now or not; keeps the per-peer waiting time for ``max_wait_s``."""
        prev = self.advice.waiting_for
        if prev is not None and self._wait_since is not None:
            self.waited[prev] = self.waited.get(prev, 0.0) + max(0.0, stamp - self._wait_since)
        me = Peer(self.me, pose[0], pose[1], pose[2], radius=self.radius, path=path_ahead, active=active)
        a = must_yield(me, self.live(), self.cfg, self.width, self.waited, prev)
        if a.wait:
            if prev != a.waiting_for:
                self.yields += 1
                self.started.append(a.reason)
            self._wait_since = stamp
        else:
            self._wait_since = None
            if not active:
                self.waited.clear()
        self.advice = a
        return a
