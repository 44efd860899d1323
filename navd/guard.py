"""The collision guard: the last line under every velocity command (beyond the paper).

Theory of operation
-------------------
The fuzzy avoider of the paper aggregates its rules over the whole scan, so free readings beside
the robot weigh as much as a wall dead ahead: a flat wall square in front at distance R still
gives half speed (see navd.fuzzy). Path following cuts corners a little. Neither may end in a
collision, so every command's forward speed is capped by what the scan allows:

- the *free run* d is how far the robot's disc (radius R + margin) can move straight ahead before
  it touches any reading: for a reading at (x, y) in the robot frame with |y| < R + margin and
  x > 0, contact comes after x - sqrt((R + margin)^2 - y^2);
- the speed that can still stop in d, with the base's braking deceleration a and a reaction
  latency tau (one scan plus the command's way to the motors): v*tau + v^2/(2a) <= d, so
  v_limit = -a*tau + sqrt((a*tau)^2 + 2*a*d).

Turning is never limited: the robot is a disc, and turning on the spot cannot hit anything.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class GuardConfig:
    enabled: bool = True
    margin: float = 0.05        # m added to the robot radius for the swept corridor
    brake_decel: float = 0.3    # m/s^2 the base is sure to brake with (Pioneer 2DX default)
    latency: float = 0.15       # s from a scan to the motors obeying its command

    def __post_init__(self) -> None:
        for name in ("margin", "latency"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"guard.{name} must be a number >= 0, got {v!r}")
        if not (isinstance(self.brake_decel, (int, float)) and math.isfinite(self.brake_decel)
                and self.brake_decel > 0):
            raise ValueError(f"guard.brake_decel must be a positive number, got {self.brake_decel!r}")


@njit(cache=True, nogil=True)
def _free_run(r: np.ndarray, a: np.ndarray, hw: float) -> float:
    best = np.inf
    hw2 = hw * hw
    for i in range(r.shape[0]):
        ri = r[i]
        if not (ri > 0.0) or not np.isfinite(ri):
            continue
        x = ri * math.cos(a[i])
        if x <= 0.0:
            continue
        y = ri * math.sin(a[i])
        if abs(y) >= hw:
            continue
        d = x - math.sqrt(hw2 - y * y)
        if d < best:
            best = d
    return max(0.0, best)


def free_run(ranges: np.ndarray, angles: np.ndarray, half_width: float) -> float:
    """Distance the disc of radius half_width can move straight ahead before touching a reading."""
    r = np.ascontiguousarray(ranges, dtype=np.float64)
    a = np.ascontiguousarray(angles, dtype=np.float64)
    if r.shape != a.shape:
        raise ValueError(f"ranges and angles differ in length: {r.shape} vs {a.shape}")
    return float(_free_run(r, a, float(half_width)))


def speed_limit(run: float, cfg: GuardConfig) -> float:
    if not cfg.enabled or math.isinf(run):
        return math.inf
    a, tau = cfg.brake_decel, cfg.latency
    return float(-a * tau + math.sqrt((a * tau) ** 2 + 2.0 * a * max(run, 0.0)))


def limit(ranges: np.ndarray, angles: np.ndarray, robot_radius: float, cfg: GuardConfig) -> float:
    """The forward speed this scan allows (inf when nothing is ahead or the guard is off)."""
    if not cfg.enabled:
        return math.inf
    return speed_limit(free_run(ranges, angles, robot_radius + cfg.margin), cfg)


def in_way(ranges: np.ndarray, angles: np.ndarray, robot_radius: float, cfg: GuardConfig,
           speed: float) -> np.ndarray:
    """Bool per reading: it lies in the straight corridor of the disc (radius + margin) closer
    than the distance needed to stop from `speed`, i.e. it is what would make this guard brake.
    Those readings are never filtered away from the avoider (navd.scanfilter): the avoider must
    steer away from exactly what the guard stops for, or the robot stands still facing it."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    hw = robot_radius + cfg.margin
    stop = speed * cfg.latency + speed * speed / (2.0 * cfg.brake_decel) + cfg.margin
    with np.errstate(invalid="ignore"):
        x = r * np.cos(a)
        y = r * np.sin(a)
        inside = np.isfinite(r) & (r > 0) & (x > 0) & (np.abs(y) < hw)
        reach = x - np.sqrt(np.maximum(hw * hw - y * y, 0.0))
    return inside & (reach < stop)


def warm_up() -> None:
    free_run(np.ones(3), np.zeros(3), 0.3)
