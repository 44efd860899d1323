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

The clearance field is an exact Euclidean distance transform (Felzenszwalb & Huttenlocher's
separable lower-envelope algorithm, O(cells)) compiled with numba and run without the GIL, as is
its gradient: scipy's distance_transform_edt holds the GIL for its whole call (about 20 ms on a
500 x 500 grid, measured), which stalled the daemon's event loop, and so the scan -> cmd_vel path,
for as long as the planner's worker thread relaxed a path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

_FAR = 1e12     # squared distance standing for "no blocked cell on this line" (grids are < 1e5 cells a side)


@njit(cache=True, nogil=True)
def _envelope(f: np.ndarray, n: int, d: np.ndarray, v: np.ndarray, z: np.ndarray) -> None:
    """1-D squared distance transform of f[:n] into d[:n] (lower envelope of parabolas)."""
    k = 0
    v[0] = 0
    z[0] = -np.inf
    z[1] = np.inf
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        d[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@njit(cache=True, nogil=True)
def _edt(blocked: np.ndarray) -> np.ndarray:
    """Euclidean distance (cells) from each cell centre to the nearest blocked cell centre."""
    h, w = blocked.shape
    # along columns, for a binary input: two sweeps over rows (cache-friendly), squared at the end
    g = np.empty((h, w))
    for x in range(w):
        g[0, x] = 0.0 if blocked[0, x] else _FAR
    for y in range(1, h):
        for x in range(w):
            g[y, x] = 0.0 if blocked[y, x] else g[y - 1, x] + 1.0
    for y in range(h - 2, -1, -1):
        for x in range(w):
            if g[y + 1, x] + 1.0 < g[y, x]:
                g[y, x] = g[y + 1, x] + 1.0
    for y in range(h):
        for x in range(w):
            g[y, x] = g[y, x] * g[y, x] if g[y, x] < _FAR * 0.5 else _FAR
    # along rows: the lower envelope of parabolas
    f = np.empty(w)
    d = np.empty(w)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1)
    out = np.empty((h, w))
    for y in range(h):
        for x in range(w):
            f[x] = g[y, x]
        _envelope(f, w, d, v, z)
        for x in range(w):
            out[y, x] = math.sqrt(d[x])
    return out


@njit(cache=True, nogil=True)
def _gradient(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """np.gradient(a) of a 2-D array (central differences, one-sided at the edges)."""
    h, w = a.shape
    gy = np.zeros((h, w))
    gx = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            if h > 1:
                if y == 0:
                    gy[y, x] = a[1, x] - a[0, x]
                elif y == h - 1:
                    gy[y, x] = a[h - 1, x] - a[h - 2, x]
                else:
                    gy[y, x] = 0.5 * (a[y + 1, x] - a[y - 1, x])
            if w > 1:
                if x == 0:
                    gx[y, x] = a[y, 1] - a[y, 0]
                elif x == w - 1:
                    gx[y, x] = a[y, w - 1] - a[y, w - 2]
                else:
                    gx[y, x] = 0.5 * (a[y, x + 1] - a[y, x - 1])
    return gy, gx


def distance_field(blocked: np.ndarray) -> np.ndarray:
    """Distance (cells) from each cell centre to the nearest True cell of `blocked` (0 on them),
    as scipy.ndimage.distance_transform_edt(~blocked), without holding the GIL."""
    out: np.ndarray = _edt(np.ascontiguousarray(blocked, dtype=np.bool_))
    return out


def warm_up() -> None:
    b = np.zeros((4, 5), dtype=np.bool_)
    b[1, 2] = True
    _gradient(_edt(b))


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
            self.d = distance_field(b)
        else:
            self.d = np.full(b.shape, float(max(b.shape)), dtype=np.float64)
        self.gy, self.gx = _gradient(self.d)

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
