"""Grid path -> steps -> waypoints, and the arcs that round the corners between them.

Theory of operation
-------------------
A planner path is a chain of grid cells ``[iy, ix]``, start first (8-connected from the
wavefront descent, though any cells will do). Following the paper:

1. **Steps.** Consecutive cells whose moves head the same way form one step. A move's direction
   is its cell delta reduced by the gcd of its components, so (0, 2) and (0, 1) are the same
   heading; repeated cells are skipped. A step carries its world heading (atan2 of the delta,
   map frame: x right, y up), its length (the metres travelled along its cells) and its end (the
   world centre of its last cell, ``(ox + (ix + .5) res, oy + (iy + .5) res)``).
2. **Short steps are dropped, their distance kept.** Scanning from the start, a step shorter
   than ``min_length`` is absorbed into the step before it: that step keeps its heading, adds
   the short step's length to its own and moves its end to the short step's end. The ends stay
   on path cells (never off the path into a wall), the summed length stays the path length, and
   the goal is always the last end. A run of short steps (a staircase) thus ends up in the step
   before it (at the path's start: in the first of them). A first step still short after that
   has nothing before it; it is absorbed into the step after it, which keeps its heading and
   end and adds the length. After absorption, neighbouring steps that now share a heading are
   one step again. A single step is kept whatever its length.
3. **Waypoints** are the ends of the remaining steps: the last one is the goal cell's centre.
   Dropping steps cuts corners: the straight leg between two waypoints leaves the cell path by
   up to the displacement of the steps it absorbed (several cells after a long staircase), so
   a leg may clip the C-space; the avoider, or a line-of-sight check, has to cover that.
4. **Arcs.** At each corner the robot drives a circular arc tangent to both legs instead of
   stopping to turn. The tangent points sit ``t = max_fraction * min(|leg_in|, |leg_out|)`` from
   the corner, so with ``max_fraction <= 0.5`` the arcs of neighbouring corners never overlap;
   the radius is ``r = t / tan(|turn| / 2)``, so a sharper turn gets a tighter arc (a U-turn
   tends to an in-place turn). ``min_radius`` then raises r for a robot that cannot turn
   tighter, pushing the tangent points out to ``r * tan(|turn| / 2)`` (possibly past a leg's
   far end: the arc is still tangent to both legs' lines).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from navd.errors import NavdValueError

__all__ = [
    "Arc",
    "PathError",
    "Step",
    "cells_to_steps",
    "corner_arcs",
    "merge_short_steps",
    "path_length",
    "turn_arc",
    "waypoints",
]

# Turns smaller than this (rad) are straight: no arc.
_STRAIGHT = 1e-9


class PathError(NavdValueError):
    """A path, resolution, origin or geometry argument is malformed."""


@dataclass(frozen=True)
class Step:
    heading: float  # rad, CCW from the map x axis
    length: float  # m travelled along the path in this step (absorbed short steps included)
    end: tuple[float, float]  # world centre of the step's last cell (m)


@dataclass(frozen=True)
class Arc:
    start: tuple[float, float]  # tangent point on the incoming leg
    end: tuple[float, float]  # tangent point on the outgoing leg
    centre: tuple[float, float]
    radius: float
    turn: float  # signed heading change (rad), CCW positive, in (-pi, pi]


def _as_cells(cells: object) -> np.ndarray:
    arr = np.asarray(cells)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PathError(f"cells must be an (N, 2) array of [iy, ix] rows, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.number):
            raise PathError(f"cells must be integers, got dtype {arr.dtype}")
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise PathError("cells must hold integer cell indices")
    return arr.astype(np.int64)


def _frame(resolution: float, origin: object) -> tuple[float, float, float]:
    try:
        res = float(resolution)
    except (TypeError, ValueError):
        raise PathError(f"resolution must be a number, got {resolution!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise PathError(f"resolution must be finite and > 0, got {resolution!r}")
    try:
        ox, oy = (float(v) for v in origin)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise PathError(f"origin must be (x, y) in metres, got {origin!r}") from None
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise PathError(f"origin must be finite, got {origin!r}")
    return res, ox, oy


def cells_to_steps(cells: np.ndarray, resolution: float, origin: tuple[float, float]) -> list[Step]:
    """Group a cell path (start first) into steps of constant heading; [] for < 2 distinct cells."""
    res, ox, oy = _frame(resolution, origin)
    c = _as_cells(cells)
    if len(c) > 1:
        c = c[np.concatenate(([True], np.any(np.diff(c, axis=0) != 0, axis=1)))]
    if len(c) < 2:
        return []
    delta = np.diff(c, axis=0)  # (M, 2) [diy, dix]
    g = np.gcd(delta[:, 0], delta[:, 1])[:, None]
    unit = delta // g
    new = np.concatenate(([True], np.any(unit[1:] != unit[:-1], axis=1)))
    first = np.flatnonzero(new)  # first move of each step
    seg = np.hypot(delta[:, 0], delta[:, 1]) * res
    lengths = np.add.reduceat(seg, first)
    last_move = np.append(first[1:] - 1, len(delta) - 1)
    end_cells = c[last_move + 1]
    ends_x = ox + (end_cells[:, 1] + 0.5) * res
    ends_y = oy + (end_cells[:, 0] + 0.5) * res
    headings = np.arctan2(unit[first, 0], unit[first, 1])
    return [
        Step(heading=h, length=L, end=(x, y))
        for h, L, x, y in zip(headings.tolist(), lengths.tolist(), ends_x.tolist(), ends_y.tolist())
    ]


def merge_short_steps(steps: list[Step], min_length: float) -> list[Step]:
    """Drop steps shorter than ``min_length`` (m), keeping their distance (see module doc)."""
    min_len = _number(min_length, "min_length")
    if min_len < 0:
        raise PathError(f"min_length must be >= 0, got {min_length!r}")
    out: list[Step] = []
    for s in steps:
        if not isinstance(s, Step):
            raise PathError(f"steps must be Step objects, got {type(s).__name__}")
        if out and s.length < min_len:
            p = out[-1]
            out[-1] = Step(heading=p.heading, length=p.length + s.length, end=s.end)
        else:
            out.append(s)
    if len(out) > 1 and out[0].length < min_len:
        # The start is fixed, so a short first step just hands its distance on.
        first, nxt = out[0], out[1]
        out[:2] = [Step(heading=nxt.heading, length=first.length + nxt.length, end=nxt.end)]
    fused: list[Step] = []
    for s in out:
        if fused and fused[-1].heading == s.heading:
            p = fused[-1]
            fused[-1] = Step(heading=p.heading, length=p.length + s.length, end=s.end)
        else:
            fused.append(s)
    return fused


def waypoints(
    cells: np.ndarray, resolution: float, origin: tuple[float, float], min_step: float = 0.2
) -> np.ndarray:
    """(K, 2) world xy of the step ends after dropping steps shorter than ``min_step`` (m).

    The goal cell's centre is always the last row; a 1-cell path gives just that row and an
    empty path a (0, 2) array.
    """
    res, ox, oy = _frame(resolution, origin)
    c = _as_cells(cells)
    if len(c) == 0:
        return np.zeros((0, 2))
    steps = merge_short_steps(cells_to_steps(c, res, (ox, oy)), min_step)
    if not steps:
        iy, ix = c[-1]
        return np.array([[ox + (ix + 0.5) * res, oy + (iy + 0.5) * res]])
    return np.array([s.end for s in steps], dtype=float)


def _number(v: object, name: str) -> float:
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PathError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise PathError(f"{name} must be finite, got {v!r}")
    return f


def _point(p: object, name: str) -> np.ndarray:
    try:
        arr = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        raise PathError(f"{name} must be a point (x, y), got {p!r}") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise PathError(f"{name} must be a finite point (x, y), got {p!r}")
    return arr


def turn_arc(
    p_prev: tuple[float, float],
    p_corner: tuple[float, float],
    p_next: tuple[float, float],
    max_fraction: float = 0.5,
    min_radius: float = 0.0,
) -> Arc | None:
    """The arc rounding the corner p_corner between legs p_prev->p_corner->p_next; None if straight.

    Tangent distance from the corner ``t = max_fraction * shorter leg``, radius
    ``r = max(t / tan(|turn| / 2), min_radius)``; the centre lies on the inside of the turn.
    """
    a, b, c = _point(p_prev, "p_prev"), _point(p_corner, "p_corner"), _point(p_next, "p_next")
    max_fraction = _number(max_fraction, "max_fraction")
    min_radius = _number(min_radius, "min_radius")
    if not 0 < max_fraction <= 1:
        raise PathError(f"max_fraction must be in (0, 1], got {max_fraction!r}")
    if min_radius < 0:
        raise PathError(f"min_radius must be >= 0, got {min_radius!r}")
    d_in, d_out = b - a, c - b
    l_in, l_out = float(np.hypot(*d_in)), float(np.hypot(*d_out))
    if l_in == 0 or l_out == 0:
        raise PathError("turn_arc needs two legs of non-zero length")
    u_in, u_out = d_in / l_in, d_out / l_out
    cross = float(u_in[0] * u_out[1] - u_in[1] * u_out[0])
    dot = float(u_in @ u_out)
    turn = math.atan2(cross, dot)
    if turn == -math.pi:  # a reversal has no side; call it CCW like atan2(+0, -1)
        turn = math.pi
    if abs(turn) < _STRAIGHT:
        return None
    half_tan = math.tan(abs(turn) / 2)
    t = max_fraction * min(l_in, l_out)
    radius = max(t / half_tan, min_radius)
    t = radius * half_tan
    start = b - t * u_in
    end = b + t * u_out
    left = np.array([-u_in[1], u_in[0]])  # the inside of a CCW turn
    centre = start + math.copysign(radius, turn) * left
    return Arc(
        start=(float(start[0]), float(start[1])),
        end=(float(end[0]), float(end[1])),
        centre=(float(centre[0]), float(centre[1])),
        radius=float(radius),
        turn=float(turn),
    )


def corner_arcs(
    points: np.ndarray, max_fraction: float = 0.5, min_radius: float = 0.0
) -> list[Arc | None]:
    """turn_arc at every interior vertex of a polyline (e.g. robot position + waypoints)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise PathError(f"points must be a (K, 2) array, got shape {pts.shape}")
    return [
        turn_arc(pts[i - 1], pts[i], pts[i + 1], max_fraction, min_radius)
        for i in range(1, len(pts) - 1)
    ]


def path_length(points: np.ndarray) -> float:
    """Length (m) of the polyline through (K, 2) points; 0 for fewer than two."""
    pts = np.asarray(points, dtype=float)
    if pts.size == 0:
        return 0.0
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise PathError(f"points must be a (K, 2) array, got shape {pts.shape}")
    if len(pts) < 2:
        return 0.0
    d = np.diff(pts, axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())
