"""Laser geometry: where the laser is, and a scan about the robot's centre.

Theory of operation
-------------------
The laser sits ``offset`` metres ahead of the robot's centre on its axis
(``RobotGeometry.laser_offset``; 0.16 m on the paper's Pioneer at 0.2 m/s). A scan is ranges at
angles counter-clockwise from straight ahead, in the laser's frame. :func:`laser_pose` is where
rays start in the map frame (the mapper casts from there); :func:`recentre` re-expresses a scan
as ranges and angles about the robot's centre, which is what the avoider's 2R window, the guard's
swept disc and the trajectory controller measure from (a no-return stays a no-return);
:func:`hits_outside` bounds the hits that land beyond the grid, so the planner can grow the map.
Pure: numpy only, no I/O.
"""

from __future__ import annotations

import math

import numpy as np


def laser_pose(pose: tuple[float, float, float], offset: float) -> tuple[float, float, float]:
    """The laser's pose in the map frame, for a laser `offset` m ahead of the robot's centre."""
    return (pose[0] + offset * math.cos(pose[2]), pose[1] + offset * math.sin(pose[2]), pose[2])


def hits_outside(pose: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray, range_max: float,
                 origin: tuple[float, float], resolution: float, shape: tuple[int, int],
                 walls: np.ndarray | None = None) -> tuple[float, float, float, float] | None:
    """Bounding box (xmin, ymin, xmax, ymax) of the laser hits that fall off the grid, or None.

    With `walls` (bool [iy, ix] of the grid), a hit less than a cell beyond the edge next to a wall
    cell of the edge is the wall's, not the world beyond: a return falls on either side of a wall's
    surface (range noise, odometry drift), so a room whose walls are the map's outermost cells would
    otherwise grow the map from the inside."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64) + pose[2]
    ok = np.isfinite(r) & (r > 0) & (r < range_max)
    if not ok.any():
        return None
    x = pose[0] + r[ok] * np.cos(a[ok])
    y = pose[1] + r[ok] * np.sin(a[ok])
    x0, y0 = origin
    x1, y1 = x0 + shape[1] * resolution, y0 + shape[0] * resolution
    out = (x < x0) | (x >= x1) | (y < y0) | (y >= y1)
    if out.any() and walls is not None:
        fx, fy = (x[out] - x0) / resolution, (y[out] - y0) / resolution
        near = (fx >= -1.0) & (fx < shape[1] + 1.0) & (fy >= -1.0) & (fy < shape[0] + 1.0)
        ix = np.clip(np.floor(np.where(near, fx, 0.0)), 0, shape[1] - 1).astype(np.int64)
        iy = np.clip(np.floor(np.where(near, fy, 0.0)), 0, shape[0] - 1).astype(np.int64)
        idx = np.flatnonzero(out)
        out[idx[near & np.asarray(walls, dtype=bool)[iy, ix]]] = False
    if not out.any():
        return None
    return (float(x[out].min()), float(y[out].min()), float(x[out].max()), float(y[out].max()))


def recentre(ranges: np.ndarray, angles: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranges and angles about the robot's centre for a laser `offset` m ahead of it."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if offset == 0.0:
        return r, a
    x = r * np.cos(a) + offset
    y = r * np.sin(a)
    return np.where(np.isfinite(r), np.hypot(x, y), r), np.where(np.isfinite(r), np.arctan2(y, x), a)


MAX_SCAN_STEP = math.radians(5.0)   # coarser than this between bearings, a 0.15 m post at 2 m can fall between


def coverage_problem(angle_min: float, angle_increment: float, n: int, min_fov: float) -> str | None:
    """Why a scan cannot be driven on, or None: it must look at least ``min_fov`` rad wide straight
    ahead (from -min_fov/2 to +min_fov/2) with bearings no further apart than MAX_SCAN_STEP. A laser
    that sends one reading, all readings at one bearing, or a sliver beside the way is blind where
    the robot goes, however plausible each reading; ``min_fov`` 0 checks only the spacing."""
    if n > 1 and not 0.0 < abs(angle_increment) <= MAX_SCAN_STEP:
        return (f"{n} readings {abs(angle_increment):.3g} rad apart (a laser's are between 0 and "
                f"{MAX_SCAN_STEP:.3g} rad)")
    if min_fov <= 0.0:
        return None
    a0, a1 = angle_min, angle_min + angle_increment * (n - 1)
    lo, hi = min(a0, a1), max(a0, a1)
    half = 0.5 * min_fov
    if n < 2 or lo > -half + 1e-9 or hi < half - 1e-9:
        return (f"the scan looks from {math.degrees(lo):.1f} to {math.degrees(hi):.1f} deg ({n} readings); the "
                f"robot needs at least -{math.degrees(half):g} to +{math.degrees(half):g} deg "
                f"([monitor] min_scan_fov_deg)")
    return None
