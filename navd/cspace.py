"""Configuration space: obstacles thickened by the robot radius plus a safety distance.

Theory of operation
-------------------
The robot is a disc of radius R; with a safety distance s it may put its centre on a cell only if
no obstacle cell lies within ``r = (R + s) / resolution`` cells of it. The exact rule used
everywhere in this module (and checked against brute force in the tests):

    cell c is thickened by obstacle cell o  <=>  (c.iy - o.iy)**2 + (c.ix - o.ix)**2 <= r2
    where r2 = floor(r**2 + 1e-9 * max(1, r**2))

i.e. the Euclidean distance between the two cell *centres* is at most r, with a relative
tolerance of 1e-9 so that a radius that is an exact cell distance up to float rounding
(0.1 / 0.02 = 5 cells) counts as inside. Squared distances between cell centres are integers,
so after that one rounding every comparison is exact integer arithmetic. Cells off the grid are
neither obstacles nor thickened (the planner decides what the outside means).

Two kinds of obstacle are kept apart because pictures and the mapper need to tell them apart:

* **walls**, the given (prior) map. Their thickening is computed once, at start-up or in
  :meth:`CSpace.set_walls`, by an exact squared Euclidean distance transform thresholded at r2
  (Felzenszwalb & Huttenlocher's lower envelope of parabolas: one column pass, one row pass,
  O(cells) whatever the wall density). It measured several times faster than
  scipy.ndimage.distance_transform_edt (benchmarks/bench_cspace.py) and stays in integers.
* **objects**, cells the mapper found. They change every scan, so they are kept incrementally:
  ``cover[c]`` counts how many object cells have c inside their disc. Adding an object cell adds
  1 over its disc, removing one subtracts 1 (a numba kernel walking the disc row by row, each
  row a contiguous span). ``cover[c] > 0`` is exactly "c is within r of some object cell", so the
  object layers never need a full recompute, and an update costs (changed cells) x (disc area)
  (about 0.1 ms for 50 cells at the paper's 17.25-cell radius).

The four exposed layers partition the blocked cells (with one overlap, see below):

``walls``        given map cells
``wall_zone``    cells within r of a wall, not walls themselves
``objects``      object cells that are not walls (object cells given on wall cells are kept
                 internally, harmlessly: their disc lies inside walls | wall_zone, and they
                 reappear if a later :meth:`set_walls` removes the wall)
``object_zone``  cells within r of an object that are neither objects, walls nor wall_zone
``blocked``      walls | wall_zone | objects | object_zone  (== wall dilation | cover > 0)

An object cell may lie inside ``wall_zone`` (a person standing near a wall); it is then in both
``objects`` and ``wall_zone``. :meth:`CSpace.layers` resolves that for pictures with the priority
wall > object > wall thickening > object thickening.

All exposed arrays are read-only views of arrays the updates modify in place, so a caller that
keeps a reference sees the current state (until :meth:`set_walls` changes the grid shape).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from navd import validate as V
from navd.errors import NavdValueError

__all__ = [
    "CSpace",
    "CSpaceError",
    "Change",
    "disc_offsets",
    "radius_squared_cells",
    "warm_up",
    "FREE_CODE",
    "WALL_CODE",
    "WALL_ZONE_CODE",
    "OBJECT_CODE",
    "OBJECT_ZONE_CODE",
]

FREE_CODE, WALL_CODE, WALL_ZONE_CODE, OBJECT_CODE, OBJECT_ZONE_CODE = 0, 1, 2, 3, 4

_EMPTY_CELLS = np.zeros((0, 2), dtype=np.int32)
_EMPTY_IN = np.zeros((0, 2), dtype=np.int64)  # kernel inputs are int64 (one specialisation)


class CSpaceError(NavdValueError):
    """Bad input to the configuration space (wrong shape, dtype, cell off the grid, ...)."""


@dataclass(frozen=True)
class Change:
    """Cells whose ``blocked`` flag flipped in one update, as (N, 2) int32 ``[iy, ix]`` rows."""

    newly_blocked: np.ndarray
    newly_freed: np.ndarray

    @property
    def empty(self) -> bool:
        return len(self.newly_blocked) == 0 and len(self.newly_freed) == 0


# ----------------------------------------------------------------------------------------------
# The disc


def radius_squared_cells(radius_cells: float) -> int:
    """The integer r2 of the module rule: squared centre distances <= r2 are inside the disc."""
    r = float(radius_cells)
    if not math.isfinite(r) or r < 0.0:
        raise CSpaceError(f"radius in cells must be finite and >= 0, got {radius_cells!r}")
    rr = r * r
    return int(math.floor(rr + 1e-9 * max(1.0, rr)))


def _half_widths(r2: int) -> np.ndarray:
    """Row half-widths of the disc: row dy spans dx in [-w, w] with w = isqrt(r2 - dy**2)."""
    rmax = math.isqrt(r2)
    return np.array([math.isqrt(r2 - dy * dy) for dy in range(-rmax, rmax + 1)], dtype=np.int64)


def disc_offsets(radius_cells: float) -> np.ndarray:
    """All integer offsets ``[dy, dx]`` (K, 2) int32 inside the exact disc, sorted by dy then dx."""
    r2 = radius_squared_cells(radius_cells)
    hw = _half_widths(r2)
    rmax = (len(hw) - 1) // 2
    rows = []
    for i, w in enumerate(hw):
        dx = np.arange(-w, w + 1, dtype=np.int32)
        rows.append(np.stack([np.full_like(dx, i - rmax), dx], axis=1))
    return np.concatenate(rows).astype(np.int32)


# ----------------------------------------------------------------------------------------------
# Kernels


@njit(cache=True, nogil=True)
def _dilate_walls(occ: np.ndarray, r2: int, rmax: int, out: np.ndarray) -> None:
    """out[c] = (squared Euclidean distance from c to the nearest True cell of occ) <= r2.

    Exact squared distance transform after Felzenszwalb & Huttenlocher: a column pass gives the
    vertical distance g to the nearest wall in the same column; the row pass takes, per cell,
    min over columns q of (x - q)**2 + g[q]**2 from the lower envelope of those parabolas.
    Columns with g**2 > r2 cannot bring any cell within r2, so they stay out of the envelope
    (fewer parabolas, and rows far from every wall are skipped outright).
    """
    h, w = occ.shape
    far = np.int32(rmax + 1)  # rmax = isqrt(r2); "no wall within reach" in the column pass
    g = np.empty((h, w), dtype=np.int32)
    # Both column sweeps run row by row (over all columns at once) to stay cache-friendly.
    d = np.full(w, far, dtype=np.int32)
    for y in range(h):
        for x in range(w):
            if occ[y, x]:
                d[x] = 0
            elif d[x] < far:
                d[x] += 1
            g[y, x] = d[x]
    d[:] = far
    for y in range(h - 1, -1, -1):
        for x in range(w):
            if occ[y, x]:
                d[x] = 0
            elif d[x] < far:
                d[x] += 1
            if d[x] < g[y, x]:
                g[y, x] = d[x]
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    f = np.empty(w, dtype=np.int64)
    for y in range(h):
        k = -1
        for q in range(w):
            gq = np.int64(g[y, q])
            if gq >= far:
                continue
            fq = gq * gq
            f[q] = fq
            if k < 0:
                k = 0
                v[0] = q
                z[0] = -1e300
                z[1] = 1e300
                continue
            while True:
                p = v[k]
                s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                if s <= z[k]:
                    k -= 1
                    if k < 0:
                        break
                else:
                    break
            k += 1
            v[k] = q
            z[k] = -1e300 if k == 0 else s
            z[k + 1] = 1e300
        if k < 0:
            for x in range(w):
                out[y, x] = False
            continue
        j = 0
        for x in range(w):
            while z[j + 1] < x:
                j += 1
            p = v[j]
            out[y, x] = (x - p) * (x - p) + f[p] <= r2


@njit(cache=True, nogil=True)
def _stamp_all(raw: np.ndarray, hw: np.ndarray, cover: np.ndarray) -> None:
    """cover[c] = number of raw object cells whose disc contains c (full recompute)."""
    h, w = raw.shape
    rmax = (hw.shape[0] - 1) // 2
    for y in range(h):
        cover[y, :] = 0
    for cy in range(h):
        for cx in range(w):
            if not raw[cy, cx]:
                continue
            for i in range(hw.shape[0]):
                yy = cy + i - rmax
                if yy < 0 or yy >= h:
                    continue
                x0 = max(0, cx - hw[i])
                x1 = min(w - 1, cx + hw[i])
                for xx in range(x0, x1 + 1):
                    cover[yy, xx] += 1


@njit(cache=True, nogil=True)
def _derive_all(
    walls: np.ndarray,
    wall_dil: np.ndarray,
    raw: np.ndarray,
    cover: np.ndarray,
    objects: np.ndarray,
    object_zone: np.ndarray,
    blocked: np.ndarray,
) -> None:
    h, w = walls.shape
    for y in range(h):
        for x in range(w):
            ob = raw[y, x] and not walls[y, x]
            cov = cover[y, x] > 0
            objects[y, x] = ob
            object_zone[y, x] = cov and not ob and not wall_dil[y, x]
            blocked[y, x] = wall_dil[y, x] or cov


@njit(cache=True, nogil=True)
def _update(
    removed: np.ndarray,
    added: np.ndarray,
    hw: np.ndarray,
    walls: np.ndarray,
    wall_dil: np.ndarray,
    raw: np.ndarray,
    cover: np.ndarray,
    objects: np.ndarray,
    object_zone: np.ndarray,
    blocked: np.ndarray,
    mark: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply removals then additions; return (newly_blocked, newly_freed) as (N, 2) int32.

    Candidates are the cells whose cover crossed zero or whose raw object flag changed; only those
    can change a derived layer. `mark` (all False on entry and exit) makes each candidate appear
    once, and comparing the old and new `blocked` at the end reports only net flips (a cell freed
    by a removal and re-covered by an addition in the same call is not reported).
    """
    h, w = raw.shape
    rmax = (hw.shape[0] - 1) // 2
    area = 0
    for i in range(hw.shape[0]):
        area += 2 * hw[i] + 1
    # Every candidate is pushed once (mark), so this bound is never exceeded.
    cap = min(h * w, (removed.shape[0] + added.shape[0]) * (area + 1))
    cand = np.empty(cap, dtype=np.int64)
    nc = 0
    for phase in range(2):
        cells = removed if phase == 0 else added
        delta = -1 if phase == 0 else 1
        for n in range(cells.shape[0]):
            cy = cells[n, 0]
            cx = cells[n, 1]
            if raw[cy, cx] == (phase == 1):
                continue  # already in the requested state: duplicates are no-ops
            raw[cy, cx] = phase == 1
            if not mark[cy, cx]:
                mark[cy, cx] = True
                cand[nc] = cy * w + cx
                nc += 1
            for i in range(hw.shape[0]):
                yy = cy + i - rmax
                if yy < 0 or yy >= h:
                    continue
                x0 = max(0, cx - hw[i])
                x1 = min(w - 1, cx + hw[i])
                for xx in range(x0, x1 + 1):
                    c = cover[yy, xx] + delta
                    cover[yy, xx] = c
                    crossed = (c == 0) if delta < 0 else (c == 1)
                    if crossed and not mark[yy, xx]:
                        mark[yy, xx] = True
                        cand[nc] = yy * w + xx
                        nc += 1
    nb_out = np.empty((nc, 2), dtype=np.int32)
    nf_out = np.empty((nc, 2), dtype=np.int32)
    nb = 0
    nf = 0
    for n in range(nc):
        y = cand[n] // w
        x = cand[n] - y * w
        mark[y, x] = False
        ob = raw[y, x] and not walls[y, x]
        cov = cover[y, x] > 0
        objects[y, x] = ob
        object_zone[y, x] = cov and not ob and not wall_dil[y, x]
        new_b = wall_dil[y, x] or cov
        if new_b != blocked[y, x]:
            blocked[y, x] = new_b
            if new_b:
                nb_out[nb, 0] = y
                nb_out[nb, 1] = x
                nb += 1
            else:
                nf_out[nf, 0] = y
                nf_out[nf, 1] = x
                nf += 1
    return nb_out[:nb].copy(), nf_out[:nf].copy()


# ----------------------------------------------------------------------------------------------
# The configuration space


def _check_mask(mask: np.ndarray, name: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    a = np.asarray(mask)
    if a.dtype != np.bool_:
        raise CSpaceError(f"{name} must be a bool array [iy, ix] (e.g. Grid.occupied()), got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise CSpaceError(f"{name} must be a non-empty 2-D array [iy, ix], got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise CSpaceError(f"{name} has shape {a.shape}, expected {shape}")
    return a


def _check_cells(cells: np.ndarray | None, name: str, shape: tuple[int, int]) -> np.ndarray:
    if cells is None:
        return _EMPTY_IN
    a = np.asarray(cells)
    if a.size == 0:
        return _EMPTY_IN
    if a.ndim != 2 or a.shape[1] != 2:
        raise CSpaceError(f"{name} must be an (N, 2) array of [iy, ix] rows, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise CSpaceError(f"{name} must hold integer cell indices, got dtype {a.dtype}")
    h, w = shape
    bad = (a[:, 0] < 0) | (a[:, 0] >= h) | (a[:, 1] < 0) | (a[:, 1] >= w)
    if bad.any():
        iy, ix = a[np.argmax(bad)]
        raise CSpaceError(f"{name} holds cell ({iy}, {ix}) outside the {h}x{w} grid")
    return np.ascontiguousarray(a, dtype=np.int64)


class CSpace:
    """Walls and mapped objects thickened by (robot_radius + safety) with an exact disc.

    ``object_trim`` (m, default 0) thickens mapped objects by that much less than walls. A laser
    hit marks the whole cell it falls in, and a surface on a cell's edge lights the cell in front
    of it about half the time, so a mapped object is up to a cell fatter than the thing itself;
    the planner's last-resort c-space (navd.planner, narrow passages) trims objects by one cell.
    Walls of the given map are where the map says and are never trimmed."""

    def __init__(
        self,
        walls: np.ndarray,
        resolution: float,
        *,
        robot_radius: float = 0.275,
        safety: float = 0.07,
        object_trim: float = 0.0,
    ) -> None:
        res = float(resolution)
        if not math.isfinite(res) or res <= 0.0:
            raise CSpaceError(f"resolution must be a positive number of metres, got {resolution!r}")
        rr, sf = float(robot_radius), float(safety)
        if not math.isfinite(rr) or rr < 0.0:
            raise CSpaceError(f"robot_radius must be finite and >= 0 m, got {robot_radius!r}")
        if not math.isfinite(sf) or sf < 0.0:
            raise CSpaceError(f"safety must be finite and >= 0 m, got {safety!r}")
        tr = float(object_trim)
        if not math.isfinite(tr) or tr < 0.0:
            raise CSpaceError(f"object_trim must be finite and >= 0 m, got {object_trim!r}")
        self.resolution = res
        self.robot_radius = rr
        self.safety = sf
        self.radius_cells: float = (rr + sf) / res
        self.radius_sq_cells: int = radius_squared_cells(self.radius_cells)
        # mapped objects may be thickened by less (object_trim): see the class doc
        self.object_trim = tr
        self.object_radius_cells: float = max(0.0, rr + sf - tr) / res
        self._hw = _half_widths(radius_squared_cells(self.object_radius_cells))
        self._shape: tuple[int, int] = (0, 0)
        self._allocate(_check_mask(walls, "walls").shape)
        self.set_walls(walls)

    # -- state ---------------------------------------------------------------------------------

    def _allocate(self, shape: tuple[int, int]) -> None:
        self._shape = shape
        self._walls = np.zeros(shape, dtype=np.bool_)
        self._wall_zone = np.zeros(shape, dtype=np.bool_)
        self._wall_dil = np.zeros(shape, dtype=np.bool_)
        self._raw = np.zeros(shape, dtype=np.bool_)
        self._cover = np.zeros(shape, dtype=np.int32)
        self._objects = np.zeros(shape, dtype=np.bool_)
        self._object_zone = np.zeros(shape, dtype=np.bool_)
        self._blocked = np.zeros(shape, dtype=np.bool_)
        self._mark = np.zeros(shape, dtype=np.bool_)
        self.walls = V.readonly(self._walls)
        self.wall_zone = V.readonly(self._wall_zone)
        self.objects = V.readonly(self._objects)
        self.object_zone = V.readonly(self._object_zone)
        self.blocked = V.readonly(self._blocked)

    @property
    def shape(self) -> tuple[int, int]:
        return self._shape

    @property
    def cover(self) -> np.ndarray:
        """Read-only per-cell count of object discs covering the cell."""
        return V.readonly(self._cover)

    # -- updates -------------------------------------------------------------------------------

    def set_walls(self, walls: np.ndarray) -> None:
        """Replace the given map and recompute everything derived from it.

        Same shape: mapped objects are kept (their cover counts do not depend on walls). A new
        shape reallocates every layer and drops the objects, whose cells no longer correspond;
        re-read the layer attributes afterwards.
        """
        w = _check_mask(walls, "walls")
        if w.shape != self._shape:
            self._allocate(w.shape)
        np.copyto(self._walls, w)
        _dilate_walls(self._walls, self.radius_sq_cells, math.isqrt(self.radius_sq_cells), self._wall_dil)
        np.logical_and(self._wall_dil, ~self._walls, out=self._wall_zone)
        _derive_all(
            self._walls, self._wall_dil, self._raw, self._cover,
            self._objects, self._object_zone, self._blocked,
        )

    def update_objects(self, added: np.ndarray | None, removed: np.ndarray | None) -> Change:
        """Add and remove object cells ((N, 2) int ``[iy, ix]``); removals are applied first.

        Adding a cell that is already an object, or removing one that is not, does nothing.
        Returns exactly the cells whose ``blocked`` flag flipped.
        """
        a = _check_cells(added, "added", self._shape)
        r = _check_cells(removed, "removed", self._shape)
        if len(a) == 0 and len(r) == 0:
            return Change(_EMPTY_CELLS, _EMPTY_CELLS)
        nb, nf = _update(
            r, a, self._hw, self._walls, self._wall_dil, self._raw, self._cover,
            self._objects, self._object_zone, self._blocked, self._mark,
        )
        return Change(nb, nf)

    def set_objects(self, objects: np.ndarray) -> Change:
        """Make the object set equal to a bool mask (through the incremental path)."""
        m = _check_mask(objects, "objects", self._shape)
        added = np.argwhere(m & ~self._raw)
        removed = np.argwhere(self._raw & ~m)
        return self.update_objects(added, removed)

    def clear_objects(self) -> Change:
        """Forget every mapped object."""
        return self.update_objects(None, np.argwhere(self._raw))

    def recompute_objects(self) -> None:
        """Rebuild the object layers from scratch (a consistency check; updates never need it)."""
        _stamp_all(self._raw, self._hw, self._cover)
        _derive_all(
            self._walls, self._wall_dil, self._raw, self._cover,
            self._objects, self._object_zone, self._blocked,
        )

    # -- views ---------------------------------------------------------------------------------

    def layers(self) -> np.ndarray:
        """uint8 codes for pictures: 0 free, 1 wall, 2 wall thickening, 3 object, 4 object thickening."""
        out = np.zeros(self._shape, dtype=np.uint8)
        out[self._object_zone] = OBJECT_ZONE_CODE
        out[self._wall_zone] = WALL_ZONE_CODE
        out[self._objects] = OBJECT_CODE
        out[self._walls] = WALL_CODE
        return out


def warm_up() -> None:
    """Compile (or load from cache) every kernel on a tiny grid."""
    walls = np.zeros((6, 7), dtype=np.bool_)
    walls[0, :] = True
    cs = CSpace(walls, resolution=1.0, robot_radius=1.5, safety=0.0)
    cs.update_objects(np.array([[3, 3], [4, 5]]), None)
    cs.update_objects(np.array([[2, 2]]), np.array([[3, 3]]))
    cs.recompute_objects()
    cs.clear_objects()
