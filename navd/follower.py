"""The path follower: pure pursuit along the planner's waypoints (the navigator's FollowPath).

Theory of operation
-------------------
The robot drives toward a carrot ``lookahead`` metres ahead along the path. The walk to the
carrot starts from the robot's foot on the leg it is driving (the robot itself before the first
waypoint), so a lateral error is steered back out rather than cut. A waypoint counts as passed
when the robot is within ``waypoint_tolerance`` of it, or within ``lookahead`` of it, beyond it
along the next leg and nearer that leg than the one in; the index never goes back. The command
is pure pursuit's arc to the carrot (curvature 2 sin(alpha) / d): rotate in place beyond
``rotate_in_place_angle``, cruise speed tapered over ``approach_distance`` before the goal but
never below ``min_speed``, the speed cut so the turn rate stays within ``max_turn_rate``.

The follower never stops on its own before the last waypoint (deciding "reached" is the
navigator's job, :mod:`navd.navigator`) except exactly on it. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

Waypoints = tuple[tuple[float, float], ...]


class FollowerParams(Protocol):
    """What the follower reads of its configuration (navd.navigator.NavigatorConfig has it)."""

    @property
    def waypoint_tolerance(self) -> float: ...
    @property
    def lookahead(self) -> float: ...
    @property
    def rotate_in_place_angle(self) -> float: ...
    @property
    def cruise_speed(self) -> float: ...
    @property
    def approach_distance(self) -> float: ...
    @property
    def min_speed(self) -> float: ...
    @property
    def max_turn_rate(self) -> float: ...


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def seg_dist(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0.0 else clamp(((px - ax) * dx + (py - ay) * dy) / ll, 0.0, 1.0)
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


def path_length(waypoints: Sequence[Sequence[float]], start: Sequence[float] | None = None) -> float:
    """Length of the polyline (start ->) waypoints[0] -> ... -> waypoints[-1]."""
    total = 0.0
    prev = (float(start[0]), float(start[1])) if start is not None else None
    for wx, wy in waypoints:
        if prev is not None:
            total += math.hypot(wx - prev[0], wy - prev[1])
        prev = (wx, wy)
    return total


def passed(px: float, py: float, wps: Waypoints, i: int, cfg: FollowerParams) -> bool:
    ax, ay = wps[i]
    d_wp = math.hypot(px - ax, py - ay)
    if d_wp <= cfg.waypoint_tolerance:
        return True
    if d_wp > cfg.lookahead:
        return False
    bx, by = wps[i + 1]
    if (px - ax) * (bx - ax) + (py - ay) * (by - ay) <= 0.0:
        return False        # not yet beyond the waypoint along the next leg
    d_out = seg_dist(px, py, ax, ay, bx, by)
    d_in = seg_dist(px, py, *wps[i - 1], ax, ay) if i > 0 else d_wp
    return d_out < d_in


def tails(wps: Waypoints) -> tuple[float, ...]:
    """tails[j]: path length from wps[j] to the last waypoint."""
    out = [0.0] * len(wps)
    for j in range(len(wps) - 2, -1, -1):
        out[j] = out[j + 1] + math.hypot(wps[j + 1][0] - wps[j][0], wps[j + 1][1] - wps[j][1])
    return tuple(out)


def step(pose: tuple[float, float, float], wps: Waypoints, idx: int, cfg: FollowerParams,
            tails: tuple[float, ...]) -> tuple[float, float, int, float]:
    """One scan of the follower: (v, w, new index, distance remaining along the path) for the robot
    at ``pose`` on ``wps`` from index ``idx``; ``tails`` from :func:`tails`. Inputs already validated."""
    px, py, th = pose
    k = len(wps)
    idx = min(max(idx, 0), k - 1)
    while idx < k - 1 and passed(px, py, wps, idx, cfg):
        idx += 1

    tx, ty = wps[idx]
    remaining = math.hypot(tx - px, ty - py) + tails[idx]

    # The look-ahead walk starts from the robot's foot on the leg it drives (or the robot itself
    # for the first waypoint, which has no leg in), so a lateral error is steered back out.
    if idx > 0:
        ax, ay = wps[idx - 1]
        dx, dy = tx - ax, ty - ay
        ll = dx * dx + dy * dy
        t = 0.0 if ll == 0.0 else clamp(((px - ax) * dx + (py - ay) * dy) / ll, 0.0, 1.0)
        cx, cy = ax + t * dx, ay + t * dy
    else:
        cx, cy = px, py
    left = cfg.lookahead
    j = idx
    while True:
        nx, ny = wps[j]
        seg = math.hypot(nx - cx, ny - cy)
        if seg >= left:
            gx, gy = cx + (nx - cx) * left / seg, cy + (ny - cy) * left / seg
            break
        left -= seg
        cx, cy = nx, ny
        j += 1
        if j == k:
            gx, gy = nx, ny
            break

    d = math.hypot(gx - px, gy - py)
    if d < 1e-6:
        return 0.0, 0.0, idx, remaining
    alpha = wrap(math.atan2(gy - py, gx - px) - th)
    if abs(alpha) > cfg.rotate_in_place_angle:
        return 0.0, math.copysign(cfg.max_turn_rate, alpha), idx, remaining
    v = cfg.cruise_speed * min(1.0, remaining / cfg.approach_distance)
    v = max(v, cfg.min_speed)
    kappa = 2.0 * math.sin(alpha) / d
    if abs(kappa) * v > cfg.max_turn_rate:
        v = cfg.max_turn_rate / abs(kappa)
    w = clamp(v * kappa, -cfg.max_turn_rate, cfg.max_turn_rate)
    return v, w, idx, remaining
