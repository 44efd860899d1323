"""Relaxing the grid path away from obstacles (the paper's future work: "relax the grid path").

Theory of operation
-------------------
Steepest descent on a wavefront gives a *shortest* path, and shortest paths hug the thickened
obstacles: they graze every corner of the c-space at exactly R + safety. A robot that follows
such a path with any tracking error (pure pursuit cuts corners, avoidance leaves it off the line)
enters the thickening, and its laser sees walls at the edge of its safety window all the way.

Relaxation moves the path points, in continuous coordinates, up the gradient of the clearance
field D (Euclidean distance from each free cell to the nearest blocked c-space cell) until they
have `comfort` metres of extra clearance or reach the ridge between obstacles (a doorway's
middle), while a light Laplacian term keeps the line smooth. A move is accepted only if it keeps
the point's clearance at least min(its clearance before, comfort), so relaxation never brings the
path closer to anything. Start and goal stay fixed.

The relaxed polyline is then simplified into waypoints by Douglas–Peucker, splitting a chord when
it deviates more than `tolerance` from the polyline *or* passes closer to obstacles than the
polyline it replaces. So the legs the robot drives are as safe as the relaxed path.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class RelaxConfig:
    enabled: bool = True
    comfort: float = 0.15        # m of clearance beyond the thickening the path tries to keep
    iterations: int = 40
    step: float = 0.5            # cells moved up the gradient per iteration, at most
    smooth: float = 0.25         # weight of the Laplacian smoothing term
    tolerance: float = 0.05      # m: Douglas–Peucker deviation allowed for waypoints

    def __post_init__(self) -> None:
        for name in ("comfort", "step", "smooth", "tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"relax.{name} must be a number >= 0, got {v!r}")
        if not isinstance(self.iterations, int) or isinstance(self.iterations, bool) or self.iterations < 0:
            raise ValueError(f"relax.iterations must be an integer >= 0, got {self.iterations!r}")
        if self.smooth > 0.5:
            raise ValueError(f"relax.smooth must be <= 0.5 (larger weights oscillate), got {self.smooth}")


class Clearance:
    """Distance (cells) from each free cell centre to the nearest blocked cell centre, and its gradient."""

    def __init__(self, blocked: np.ndarray):
        b = np.asarray(blocked, dtype=bool)
        if b.any():
            self.d = ndimage.distance_transform_edt(~b).astype(np.float64)
        else:
            self.d = np.full(b.shape, float(max(b.shape)), dtype=np.float64)
        gy, gx = np.gradient(self.d)
        self.gy, self.gx = gy, gx

    def sample(self, rc: np.ndarray) -> np.ndarray:
        """Bilinear clearance at continuous (row, col) positions (cell-centre coordinates)."""
        out: np.ndarray = ndimage.map_coordinates(self.d, rc.T, order=1, mode="nearest")
        return out

    def grad(self, rc: np.ndarray) -> np.ndarray:
        gy = ndimage.map_coordinates(self.gy, rc.T, order=1, mode="nearest")
        gx = ndimage.map_coordinates(self.gx, rc.T, order=1, mode="nearest")
        return np.column_stack((gy, gx))


def relax(cells: np.ndarray, clearance: Clearance, resolution: float, cfg: RelaxConfig) -> np.ndarray:
    """Relaxed path in continuous cell coordinates (row, col), same length as `cells`."""
    p = np.asarray(cells, dtype=np.float64).reshape(-1, 2).copy()
    if len(p) < 3 or cfg.iterations == 0:
        return p
    comfort = cfg.comfort / resolution
    floor = np.minimum(clearance.sample(p), comfort + 0.0)   # never end closer than this
    floor = np.maximum(floor - 1e-9, 0.5)
    for _ in range(cfg.iterations):
        inner = p[1:-1]
        d = clearance.sample(inner)
        g = clearance.grad(inner)
        n = np.hypot(g[:, 0], g[:, 1])
        want = np.clip(comfort + 0.5 - d, 0.0, cfg.step)       # aim a little past comfort, then stop
        push = np.where(n[:, None] > 1e-9, g / np.maximum(n, 1e-9)[:, None], 0.0) * want[:, None]
        lap = 0.5 * (p[:-2] + p[2:]) - inner
        cand = inner + push + cfg.smooth * lap
        ok = clearance.sample(cand) >= floor[1:-1]
        if not ok.any():
            break
        p[1:-1] = np.where(ok[:, None], cand, inner)
    return p


def _chord_ok(a: np.ndarray, b: np.ndarray, need: float, clearance: Clearance) -> bool:
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / 0.5)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return bool((clearance.sample(a + t * (b - a)) >= need).all())


def simplify(p: np.ndarray, clearance: Clearance, resolution: float, cfg: RelaxConfig) -> list[int]:
    """Indices of the points kept by Douglas–Peucker with the clearance check (first and last kept)."""
    tol = cfg.tolerance / resolution
    d = clearance.sample(p)
    keep = {0, len(p) - 1}
    stack = [(0, len(p) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = p[i], p[j]
        ab = b - a
        L = float(np.hypot(*ab))
        seg = p[i + 1:j]
        if L < 1e-12:
            dev = np.hypot(seg[:, 0] - a[0], seg[:, 1] - a[1])
        else:
            dev = np.abs(ab[0] * (seg[:, 1] - a[1]) - ab[1] * (seg[:, 0] - a[0])) / L
        k = int(np.argmax(dev))
        need = float(d[i:j + 1].min()) - 0.25
        if dev[k] > tol or not _chord_ok(a, b, need, clearance):
            m = i + 1 + k
            keep.add(m)
            stack.append((i, m))
            stack.append((m, j))
    return sorted(keep)


def waypoints(cells: np.ndarray, blocked: np.ndarray, resolution: float, origin: tuple[float, float],
              cfg: RelaxConfig = RelaxConfig(), clearance: Clearance | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(waypoints (K, 2) world metres without the start, relaxed polyline (N, 2) world metres)."""
    cl = clearance if clearance is not None else Clearance(blocked)
    p = relax(cells, cl, resolution, cfg)
    idx = simplify(p, cl, resolution, cfg)
    world = np.column_stack((origin[0] + (p[:, 1] + 0.5) * resolution, origin[1] + (p[:, 0] + 0.5) * resolution))
    return world[idx[1:]] if len(idx) > 1 else world[-1:], world
