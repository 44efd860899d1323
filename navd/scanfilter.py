"""Which laser readings the avoider should weigh: the ones the plan has not already accounted for.

Theory of operation
-------------------
The planner keeps every path at least R + safety from the walls of the prior map (the thickened
c-space). A reading whose endpoint lands on such a wall is therefore *expected* while the robot
follows its path: passing a doorway or a corner puts walls inside the avoider's 2R window, and
reacting to them makes the robot weave and replan for nothing. Those readings are masked out,
unless the wall is closer than ``keep_within`` (by default R + safety / 2): then the robot has
left its corridor (odometry drift, an avoidance manoeuvre) and the wall is a threat again.
Learned objects are treated the same way once the mapper has reported them (``update_objects``):
the planner has thickened them into the c-space too, so its path clears them, and an avoider that
reacts to a box the path already goes round only fights the path (the follow/avoid thrash at boxes
beside doorways, and at every mapped wall of an empty-map exploration). Everything not yet mapped
(a box just seen, a walker, a person stepping in) always counts, and so does anything closer than
``keep_within``.

Endpoints are snapped to walls within one cell, as hits land on either side of a wall's edge.

The laser's own geometry (its pose, re-centring a scan on the robot, hits off the grid) lives in
:mod:`navd.laser`; ``laser_pose``, ``hits_outside`` and ``recentre`` are re-exported here.
"""
from __future__ import annotations

import math
from typing import cast

import numpy as np
from numba import njit
from scipy import ndimage

from navd.laser import hits_outside as hits_outside  # re-exported
from navd.laser import laser_pose as laser_pose
from navd.laser import recentre as recentre


@njit(cache=True, nogil=True)
def _expected(mask, cover, res, ox, oy, px, py, pth, r, a, keep, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    h, w = mask.shape
    for i in range(r.shape[0]):
        ri = r[i]
        out[i] = False
        if not np.isfinite(ri) or ri <= keep:
            continue
        t = pth + a[i]
        ix = int(math.floor((px + ri * math.cos(t) - ox) / res))
        iy = int(math.floor((py + ri * math.sin(t) - oy) / res))
        if 0 <= ix < w and 0 <= iy < h:
            out[i] = mask[iy, ix] or cover[iy, ix] > 0


@njit(cache=True, nogil=True)
def _points_near(walls, objects, ox, oy, res, px, py, pth, reach, min_bearing, y0, y1, x0, x1):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Robot-frame centres of the wall or object cells in rows y0:y1, columns x0:x1 within `reach`
    of (px, py) and at least `min_bearing` off heading `pth`, in row-major order."""
    c, s = math.cos(pth), math.sin(pth)
    out = np.empty(((y1 - y0) * (x1 - x0), 2))
    k = 0
    for iy in range(y0, y1):
        dy = oy + (iy + 0.5) * res - py
        for ix in range(x0, x1):
            if walls[iy, ix] or objects[iy, ix]:
                dx = ox + (ix + 0.5) * res - px
                lx, ly = c * dx + s * dy, -s * dx + c * dy
                d = math.hypot(lx, ly)
                if d <= reach and d > 0 and abs(math.atan2(ly, lx)) >= min_bearing:
                    out[k, 0] = lx
                    out[k, 1] = ly
                    k += 1
    return out[:k].copy()


def wall_snap(walls: np.ndarray) -> np.ndarray:
    """The cells a reading on a wall may land in: the walls grown by one cell (3 x 3). A return
    falls on either side of a wall's edge, so a hit there is the wall's: the mapper does not count
    it as an object (navd.app) and this filter does not let it disturb the avoider."""
    w = np.asarray(walls, dtype=bool)
    return ndimage.binary_dilation(w, structure=np.ones((3, 3), bool)) if w.any() else w.copy()


class KnownWalls:
    """Prior walls (fixed) and learned objects (``update_objects``), each snapped by one cell."""

    def __init__(self, walls: np.ndarray, resolution: float, origin: tuple[float, float], keep_within: float,
                 *, objects: bool = True, offsets: list[tuple[int, int]] | None = None):
        w = np.asarray(walls, dtype=bool)
        self.mask = np.ascontiguousarray(wall_snap(w))
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.keep_within = float(keep_within)
        # undilated, for points_near; its own writable copy (the planner's is a read-only view, a
        # type the kernel would compile anew for on the first scan that follows a path)
        self.walls = np.array(w, dtype=np.bool_, order="C")
        self.track_objects = bool(objects)
        self.objects: np.ndarray = np.zeros(self.mask.shape, dtype=np.bool_)
        self.cover = np.zeros(self.mask.shape, dtype=np.int16)   # objects within one cell
        # per geometry version: cells added below and left since version 0 (the planner's, when the
        # filter starts on a map that has grown already)
        self._offsets = list(offsets) if offsets else [(0, 0)]

    @property
    def version(self) -> int:
        return len(self._offsets) - 1

    def grow(self, bottom: int, left: int, top: int, right: int) -> None:
        """Follow the planner's map growth (new cells unknown: no walls, no objects)."""
        pads = ((bottom, top), (left, right))
        self.mask = np.ascontiguousarray(np.pad(self.mask, pads))
        self.walls = np.ascontiguousarray(np.pad(self.walls, pads))
        self.objects = np.pad(self.objects, pads)
        self.cover = np.ascontiguousarray(np.pad(self.cover, pads))
        self.origin = (self.origin[0] - left * self.resolution, self.origin[1] - bottom * self.resolution)
        dy, dx = self._offsets[-1]
        self._offsets.append((dy + bottom, dx + left))

    def points_near(self, pose: tuple[float, float, float], reach: float, min_bearing: float) -> np.ndarray:
        """(M, 2) robot-frame points of the walls and learned objects within `reach` m of the robot
        whose bearing is at least `min_bearing` rad off its heading: what the laser, which looks
        ahead, cannot show but a turning body can sweep. The points are the cells' centres: a learned
        cell holds a hit on a surface but may reach up to a cell into free space, so its near corner
        would put a wall the robot stands beside inside its body; the centre is within a cell's
        half-diagonal of the surface, about the controller's contact margin plus a few mm."""
        res = self.resolution
        h, w = self.walls.shape
        cx = (pose[0] - self.origin[0]) / res
        cy = (pose[1] - self.origin[1]) / res
        rc = reach / res
        if not (math.isfinite(cx) and math.isfinite(cy)):
            return np.zeros((0, 2))
        y0, y1 = max(0, int(cy - rc) - 1), min(h, int(cy + rc) + 2)
        x0, x1 = max(0, int(cx - rc) - 1), min(w, int(cx + rc) + 2)
        if y0 >= y1 or x0 >= x1:
            return np.zeros((0, 2))
        # one kernel call, not a dozen numpy ones: this runs on every scan, between a scan and its command
        return cast(np.ndarray, _points_near(self.walls, self.objects, self.origin[0], self.origin[1], float(res),
                                             float(pose[0]), float(pose[1]), float(pose[2]), float(reach),
                                             float(min_bearing), y0, y1, x0, x1))

    def update_objects(self, added: object, removed: object, version: int = 0) -> None:
        """Object cells ([iy, ix] of geometry ``version``) the mapper added / removed."""
        if not self.track_objects:
            return
        if not 0 <= version <= self.version:
            raise ValueError(f"cells of unknown map geometry {version} (current {self.version})")
        shift = np.subtract(self._offsets[-1], self._offsets[version])
        h, w = self.objects.shape
        for cells, on in ((removed, False), (added, True)):
            c = np.asarray(cells, dtype=np.int64).reshape(-1, 2) + shift
            rows: list[list[int]] = c.tolist()
            for iy, ix in rows:
                if not (0 <= iy < h and 0 <= ix < w) or self.objects[iy, ix] == on:
                    continue          # off the map, or no change (removing what was never added)
                self.objects[iy, ix] = on
                self.cover[max(iy - 1, 0):iy + 2, max(ix - 1, 0):ix + 2] += 1 if on else -1

    def expected(self, pose: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Bool per reading: True where the reading hits a known wall farther than keep_within."""
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        a = np.ascontiguousarray(angles, dtype=np.float64)
        if r.shape != a.shape:
            raise ValueError(f"ranges and angles differ in length: {r.shape} vs {a.shape}")
        out = np.empty(r.shape, dtype=np.bool_)
        _expected(self.mask, self.cover, self.resolution, self.origin[0], self.origin[1], float(pose[0]), float(pose[1]),
                  float(pose[2]), r, a, self.keep_within, out)
        return out


def warm_up() -> None:
    kw = KnownWalls(np.ones((2, 2), bool), 1.0, (0.0, 0.0), 0.1)
    kw.expected((0.5, 0.5, 0.0), np.ones(3), np.zeros(3))
    kw.points_near((0.5, 0.5, 0.0), 2.0, 0.5)
    BlindWatch().update(np.ones((2, 2), bool), 1.0, (0.0, 0.0), (0.5, 0.5, 0.0), np.ones(3), np.zeros(3), 8.0)


# -- a laser blind to the walls the map has (navd.nodes.avoider_node) ------------------------------

@njit(cache=True, nogil=True)
def _wall_distances(walls, res, ox, oy, px, py, pth, angles, reach, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Distance along each beam (laser pose px, py, pth; angles in its frame) to the first wall
    cell within `reach`, in half-cell steps; inf if none."""
    h, w = walls.shape
    step = 0.5 * res
    for i in range(angles.shape[0]):
        out[i] = np.inf
        c, s = math.cos(pth + angles[i]), math.sin(pth + angles[i])
        d = step
        while d < reach:
            ix = int(math.floor((px + d * c - ox) / res))
            iy = int(math.floor((py + d * s - oy) / res))
            if ix < 0 or iy < 0 or ix >= w or iy >= h:
                break
            if walls[iy, ix]:
                out[i] = d
                break
            d += step


class BlindWatch:
    """Is the laser blind where the given map has walls? Every `stride`-th beam is cast on the
    walls; a beam whose wall lies within `reach` × range_max (and beyond the body) but which reports
    no return (a reading at or beyond range_max, zero or not a number) is a miss. Over the last
    `window` scans, at least `min_expected` beams that should have hit and at least `blind_fraction`
    of them missed: the laser sees nothing where walls are (a dead or covered laser sends all
    no-returns, a pattern no single scan's bounds can tell from an empty hall). A person or a box
    in front of a wall gives a nearer return, not a miss, and an empty map never expects any."""

    def __init__(self, window: int = 10, min_expected: int = 20, blind_fraction: float = 0.9,
                 stride: int = 8, reach: float = 0.8, near: float = 0.3):
        self.window, self.min_expected, self.blind_fraction = window, min_expected, blind_fraction
        self.stride, self.reach, self.near = stride, reach, near
        self._counts: list[tuple[int, int]] = []

    def update(self, walls: np.ndarray, resolution: float, origin: tuple[float, float],
               laser: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray,
               range_max: float) -> str | None:
        """Why the laser looks blind over the last scans (this one included), or None."""
        a = np.ascontiguousarray(angles[::self.stride], dtype=np.float64)
        r = np.asarray(ranges, dtype=np.float64)[::self.stride]
        d = np.empty(a.shape[0], dtype=np.float64)
        _wall_distances(walls, float(resolution), float(origin[0]), float(origin[1]), float(laser[0]),
                        float(laser[1]), float(laser[2]), a, self.reach * range_max, d)
        expected = (d > self.near) & np.isfinite(d)
        missed = expected & ~(np.isfinite(r) & (r > 0) & (r < range_max))
        self._counts.append((int(expected.sum()), int(missed.sum())))
        del self._counts[:-self.window]
        n_exp = sum(c[0] for c in self._counts)
        n_miss = sum(c[1] for c in self._counts)
        if n_exp >= self.min_expected and n_miss >= self.blind_fraction * n_exp:
            return (f"no return on {n_miss} of the {n_exp} beams the map has a wall on within "
                    f"{self.reach * range_max:.1f} m (last {len(self._counts)} scans): the laser looks blind")
        return None
