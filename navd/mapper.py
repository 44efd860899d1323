"""The object mapper of Al-Jumaily & Leung: laser hits counted per cell, threshold, ageing.

Theory of operation
-------------------
Every cell keeps a count of laser hits. Each scan applies, to every cell, in this order::

    c <- max(0, c - ageing)              unless the cell is protected as static, or (ageing in
                                         view only) this scan does not see it empty (see below)
    c <- max(0, c - clear_along_ray)     only if a return ray crossed the cell and no endpoint of
                                         this scan fell in it (off by default: the paper only
                                         counts hits)
    c <- min(max_count, c + min(h, max_hits_per_scan))
                                         h = endpoints of this scan inside the cell
    object  <=>  c >= threshold

So "passes the threshold" means *reaches* it, and an object vanishes the first scan its count is
*below* it. With the defaults (threshold 10, ageing 0.1, one hit per cell per scan), a cell hit
every scan from nothing has c = 1 + 0.9 (k - 1) after k scans and becomes an object on scan
1 + ceil((threshold - 1) / (1 - ageing)) = 11 (threshold 7, ageing 0.14: scan 8). A cell no longer
hit, at count c, vanishes after floor((c - threshold) / ageing) + 1 scans; from the cap
``max_count`` (default 2 x threshold) that is 101 scans on the robot and 51 in simulation, a
bounded time in which a vanished object ages away. Ageing counts scans, not seconds, as in the
paper; the stamp is only recorded.

Counts are held as integers in units of 1e-4 (``SCALE``), so the arithmetic above is exact and
the crossing scans are exactly the ones computed above, not one off through float rounding.
Configured values are rounded to that unit.

*One hit per cell per scan* by default: at close range several beams of a 0.5 deg scan end in the
same 2 cm cell, and counting each would make near objects appear after fewer scans than far ones.
``max_hits_per_scan=None`` counts every endpoint.

*Walls* (cells of the given map) are never counted: hits on them are tallied as ``wall_hits`` and
dropped, so walls never become objects and never age.

*Static objects* (the paper's proposed cure for continuous backtracking): with
``static_threshold`` set, a cell whose count reaches it is flagged static and no longer ages. The
flag is dropped only when the cell stops being an object, which then needs ray clearing (or
:meth:`ObjectMapper.clear` / :meth:`ObjectMapper.set_walls`) -- or, with ageing in view and
``static_release_scans`` = N > 0 (on in the shipped configs), when N scans have seen the cell empty
and none hit it in between (a scan that does not see it counts neither way): then it is an object
like any other again and ages as such. A person who stood still long enough to become static, and
walked on, is otherwise a wall for good; a box, or a thin leg the beams hit now and then, keeps its
flag because a hit starts the count again.

*Ageing in view* (``age_in_view_only``; off in the core, the paper as published, on in the shipped
configs and the scenario runner): a cell ages only in a scan that sees it empty -- its centre lies
in the field of view, closer than what the nearest beam by bearing hit (less two cells), or within
range of a beam that hit nothing. Behind what the laser hit, outside its field of view or beyond its
range a count stays as it is. So a box the robot has turned its back on stays mapped instead of
ageing away and re-opening, a few seconds later, the way it closed (a robot that drives back to
look again, and turns away again, is the paper's continuous backtracking); a walker's trace ages
away as before once the robot looks at where the walker was. Cells hit this scan age as before.

*No-returns*: readings that are non-finite, <= 0, <= ``min_range`` or >= ``range_max`` create no
hit and clear nothing. Returns whose endpoint is off the grid are counted in ``off_map_hits`` and
otherwise ignored: the robot leaving the map is an event for the caller, not an error.

*Persistence* (navd/persist.py): :meth:`ObjectMapper.export_counts` gives the counts and static
flags, sparse; :meth:`ObjectMapper.import_counts` takes them back on a grid of the same shape and
re-judges objects by the current config; :meth:`ObjectMapper.age` applies n scans of ageing at once
(the time a restarted daemon was away, if wanted). Objects and the ageing list are derived, never
stored.

*Cost*: ageing walks only the list of live cells (count > 0 and not static), never the whole grid,
and each scan touches its endpoint cells (plus the ray cells when clearing). Everything runs in
one compiled kernel per scan.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numba import njit

from navd.grid import disc_window
from navd import validate as V
from navd.errors import NavdValueError

__all__ = ["MapperConfig", "MapUpdate", "ObjectMapper", "MapperError", "SCALE", "sparse", "warm_up"]

SCALE = 10_000  # count units per hit: counts are exact multiples of 1e-4
_MAX_Q = 2**31 - 1

_EMPTY_CELLS = np.zeros((0, 2), dtype=np.int32)
_MAX_RELEASE = 250      # static_release_scans is counted per cell in a uint8
_NO_VIEW = np.zeros(0, dtype=np.float64)


class MapperError(NavdValueError):
    """Bad configuration or input to the object mapper."""


_finite = functools.partial(V.finite, error=MapperError)


@dataclass(frozen=True)
class MapperConfig:
    """Mapper parameters. Defaults are the paper's real-robot values; see :meth:`simulation`."""

    threshold: float = 10.0
    ageing: float = 0.1
    static_threshold: float | None = None  # None (or 0): every object ages (the paper as published)
    max_count: float | None = None  # None: 2 x threshold
    max_hits_per_scan: int | None = 1  # None: every endpoint in a cell counts
    min_range: float = 0.0  # readings at or below it are no-returns (e.g. the robot's own body)
    max_range: float = 20.0  # m: readings at or beyond it are no-returns for the map, whatever the
    #                          scan's own range_max (a reading through a window 60 m off, or a forged
    #                          scan of 999 m readings, neither maps nor grows the map 100-fold)
    clear_along_ray: float = 0.0  # count removed from cells a return ray crosses; 0 = off
    age_in_view_only: bool = False  # True: only cells this scan sees empty age (see "Ageing in view")
    static_release_scans: int = 0  # with ageing in view: a static object seen empty this many scans
    #                               with no hit between loses the flag and ages again (0 = never)

    def __post_init__(self) -> None:
        thr = _finite("threshold", self.threshold)
        if thr <= 0:
            raise MapperError(f"threshold must be > 0, got {self.threshold!r}")
        age = _finite("ageing", self.ageing)
        if age < 0 or age * SCALE > _MAX_Q or (age > 0 and round(age * SCALE) == 0):
            raise MapperError(f"ageing must be 0 or in [{1 / SCALE}, {_MAX_Q // SCALE}], "
                              f"got {self.ageing!r}")
        cap = self.cap
        if cap < thr:
            raise MapperError(f"max_count ({cap}) must be >= threshold ({thr})")
        if cap * SCALE > _MAX_Q:
            raise MapperError(f"max_count must be <= {_MAX_Q // SCALE}, got {cap}")
        if self.static_threshold is not None and self.static_threshold == 0:
            object.__setattr__(self, "static_threshold", None)   # 0 = off (TOML has no None)
        if self.static_threshold is not None:
            st = _finite("static_threshold", self.static_threshold)
            if not thr <= st <= cap:
                raise MapperError(
                    f"static_threshold must lie between threshold ({thr}) and max_count ({cap}),"
                    f" got {self.static_threshold!r}"
                )
        mh = self.max_hits_per_scan
        if mh is not None and (isinstance(mh, bool) or not isinstance(mh, int) or mh < 1):
            raise MapperError(f"max_hits_per_scan must be None or an int >= 1, got {mh!r}")
        if _finite("min_range", self.min_range) < 0:
            raise MapperError(f"min_range must be >= 0 m, got {self.min_range!r}")
        if not self.min_range < _finite("max_range", self.max_range) <= 1000.0:
            raise MapperError(f"max_range must be in (min_range, 1000] m, got {self.max_range!r}")
        if _finite("clear_along_ray", self.clear_along_ray) < 0:
            raise MapperError(f"clear_along_ray must be >= 0, got {self.clear_along_ray!r}")
        if not isinstance(self.age_in_view_only, bool):
            raise MapperError(f"age_in_view_only must be true or false, got {self.age_in_view_only!r}")
        rel = self.static_release_scans
        if isinstance(rel, bool) or not isinstance(rel, int) or not 0 <= rel <= _MAX_RELEASE:
            raise MapperError(f"static_release_scans must be an integer in [0, {_MAX_RELEASE}] "
                              f"(0 = a static object is never released), got {rel!r}")

    @property
    def cap(self) -> float:
        """The effective count cap."""
        if self.max_count is None:
            return 2.0 * _finite("threshold", self.threshold)
        return _finite("max_count", self.max_count)

    @classmethod
    def simulation(cls, **overrides: object) -> MapperConfig:
        """The paper's simulation settings: threshold 7, ageing 0.14."""
        kw: dict[str, object] = {"threshold": 7.0, "ageing": 0.14}
        kw.update(overrides)
        return cls(**kw)  # type: ignore[arg-type]

    def scans_to_appear(self) -> int | None:
        """Scans of continuous sighting (one hit per scan) from nothing until the cell is an object."""
        thr, age = _q(self.threshold), _q(self.ageing)
        if SCALE >= thr:
            return 1
        if age >= SCALE:
            return None
        return 1 + -(-(thr - SCALE) // (SCALE - age))

    def scans_to_vanish(self, count: float | None = None) -> int | None:
        """Unseen scans until an object at `count` (default: the cap) vanishes; None if never."""
        c = _q(self.cap if count is None else count)
        thr, age = _q(self.threshold), _q(self.ageing)
        if c < thr:
            return 0
        if age == 0:
            return None
        return (c - thr) // age + 1


def _q(v: float) -> int:
    return int(round(float(v) * SCALE))


@dataclass(frozen=True)
class MapUpdate:
    """What one scan changed. Cells are (N, 2) int32 ``[iy, ix]`` rows."""

    added: np.ndarray  # cells that became objects
    removed: np.ndarray  # cells that stopped being objects
    off_map_hits: int  # returns whose endpoint fell off the grid
    hits: int  # returns whose endpoint fell on the grid (wall cells included)
    wall_hits: int = 0  # of `hits`, those on wall cells (not counted)
    no_returns: int = 0  # readings that were no-returns
    off_map: bool = False  # off_map_hits > 0 or the laser itself is off the grid

    @property
    def changed(self) -> bool:
        return len(self.added) > 0 or len(self.removed) > 0


# ----------------------------------------------------------------------------------------------
# Kernel


@njit(cache=True)
def _floor_cell(v: float) -> int:
    return int(math.floor(v))


@njit(cache=True)
def _seen_empty(c: int, w: int, ox: float, oy: float, res: float, px: float, py: float, th: float,
                view_a: np.ndarray, view_r: np.ndarray, range_max: float, min_range: float) -> bool:
    """Does this scan see cell c empty: its centre lies in the field of view, in front of what the
    nearest beam (by bearing) hit, or within range of a beam that hit nothing? ``view_a`` are the
    bearings sorted ascending, ``view_r`` their ranges. Behind a hit, beyond range, outside the
    field of view or on a beam that says nothing (NaN, 0, the body) the cell is not seen."""
    n = view_a.shape[0]
    if n == 0:
        return False
    dx = ox + ((c % w) + 0.5) * res - px
    dy = oy + ((c // w) + 0.5) * res - py
    d = math.sqrt(dx * dx + dy * dy)
    tol = 2.0 * res                    # the cell's own size and a beam's offset from its centre
    half0 = 0.5 * (view_a[1] - view_a[0]) if n > 1 else 1e-3
    half1 = 0.5 * (view_a[n - 1] - view_a[n - 2]) if n > 1 else 1e-3
    lo = view_a[0] - half0
    b = math.atan2(dy, dx) - th
    b = lo + (b - lo) % (2.0 * math.pi)
    if b > view_a[n - 1] + half1:
        return False
    k = np.searchsorted(view_a, b)
    if k >= n:
        k = n - 1
    elif k > 0 and b - view_a[k - 1] < view_a[k] - b:
        k -= 1
    r = view_r[k]
    if r >= range_max:                 # nothing hit along this beam (inf included)
        return bool(d < range_max - tol)
    if not (r > 0.0 and r > min_range):  # NaN, 0 or the body: the beam says nothing
        return False
    return bool(d < r - tol)


@njit(cache=True)
def _scan(
    px: float, py: float, th: float,
    ranges: np.ndarray, angles: np.ndarray, range_max: float, min_range: float,
    ox: float, oy: float, res: float, h: int, w: int,
    walls: np.ndarray, q: np.ndarray, objects: np.ndarray, static: np.ndarray,
    is_live: np.ndarray, live: np.ndarray, state: np.ndarray,
    hitn: np.ndarray, clr_stamp: np.ndarray,
    age_q: int, thr_q: int, cap_q: int, static_q: int, hit_q: int, max_hits: int, clear_q: int,
    release: int, empty_run: np.ndarray,
    in_view: bool, view_a: np.ndarray, view_r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, int, int, int]:
    """One scan. Arrays are flat views of the [iy, ix] grids; state = [n_live, n_objects, scan_no].
    With ageing in view and ``release`` > 0, static cells stay on the live list: each scan that sees
    one empty (and does not hit it) adds to its ``empty_run``, a hit resets it, and at ``release``
    the flag is dropped and the cell ages from then on.

    Returns (added, removed, hits, wall_hits, off_map_hits, no_returns).
    """
    n = ranges.shape[0]
    n_live = state[0]
    n_obj = state[1]
    state[2] += 1
    scan_no = state[2]
    touched = np.empty(n, dtype=np.int64)
    ex = np.empty(n, dtype=np.float64)  # endpoints of valid returns, in cell units
    ey = np.empty(n, dtype=np.float64)
    nt = 0
    nv = 0
    hits = 0
    wall_hits = 0
    off_map = 0
    no_ret = 0
    inv = 1.0 / res
    for i in range(n):
        r = ranges[i]
        if not (r > 0.0 and r > min_range and r < range_max):  # also false for NaN
            no_ret += 1
            continue
        a = th + angles[i]
        fx = (px + r * math.cos(a) - ox) * inv
        fy = (py + r * math.sin(a) - oy) * inv
        ex[nv] = fx
        ey[nv] = fy
        nv += 1
        if not (0.0 <= fx < w and 0.0 <= fy < h):  # in float first: no int overflow far away
            off_map += 1
            continue
        ix = min(int(fx), w - 1)
        iy = min(int(fy), h - 1)
        hits += 1
        c = iy * w + ix
        if walls[c]:
            wall_hits += 1
            continue
        if hitn[c] == 0:
            touched[nt] = c
            nt += 1
        hitn[c] += 1

    removed = np.empty(n_obj + 1, dtype=np.int64)
    nr = 0
    keep_static = in_view and release > 0

    # Ageing over the live list only. Cells hit this scan are judged after their hit is added.
    i = 0
    while i < n_live:
        c = live[i]
        if static[c]:
            if not keep_static:
                is_live[c] = False
                live[i] = live[n_live - 1]
                n_live -= 1
                continue
            if hitn[c] > 0 or not _seen_empty(c, w, ox, oy, res, px, py, th, view_a, view_r,
                                               range_max, min_range):
                i += 1
                continue
            run = empty_run[c] + 1
            if run < release:
                empty_run[c] = run
                i += 1
                continue
            static[c] = False          # seen empty `release` times, never hit between: it went
            empty_run[c] = 0
        v = q[c]
        if not in_view or hitn[c] > 0 or _seen_empty(c, w, ox, oy, res, px, py, th, view_a, view_r,
                                                    range_max, min_range):
            v -= age_q
            if v < 0:
                v = 0
            q[c] = v
        if hitn[c] == 0 and objects[c] and v < thr_q:
            objects[c] = False
            removed[nr] = c
            nr += 1
            n_obj -= 1
        if v == 0 and hitn[c] == 0:
            is_live[c] = False
            live[i] = live[n_live - 1]
            n_live -= 1
            continue
        i += 1

    # Free-space evidence along each return ray (endpoint cell excluded), once per cell per scan.
    sx = (px - ox) * inv
    sy = (py - oy) * inv
    if clear_q > 0 and abs(sx) < 1e9 and abs(sy) < 1e9:
        for k in range(nv):
            cx = _floor_cell(sx)
            cy = _floor_cell(sy)
            tx = _floor_cell(ex[k])
            ty = _floor_cell(ey[k])
            dx = ex[k] - sx
            dy = ey[k] - sy
            stx = 1 if dx > 0 else -1
            sty = 1 if dy > 0 else -1
            big = 1e300
            tdx = abs(1.0 / dx) if dx != 0.0 else big
            tdy = abs(1.0 / dy) if dy != 0.0 else big
            if dx > 0:
                tmx = (cx + 1 - sx) / dx
            elif dx < 0:
                tmx = (cx - sx) / dx
            else:
                tmx = big
            if dy > 0:
                tmy = (cy + 1 - sy) / dy
            elif dy < 0:
                tmy = (cy - sy) / dy
            else:
                tmy = big
            steps = abs(tx - cx) + abs(ty - cy)
            for _s in range(steps):
                if cx == tx and cy == ty:
                    break
                if 0 <= cx < w and 0 <= cy < h:
                    c = cy * w + cx
                    if not walls[c] and hitn[c] == 0 and clr_stamp[c] != scan_no:
                        clr_stamp[c] = scan_no
                        v = q[c]
                        if v > 0:
                            v -= clear_q
                            if v < 0:
                                v = 0
                            q[c] = v
                            if objects[c] and v < thr_q:
                                objects[c] = False
                                static[c] = False
                                removed[nr] = c
                                nr += 1
                                n_obj -= 1
                            if v > 0 and not is_live[c] and (keep_static or not static[c]):
                                is_live[c] = True
                                live[n_live] = c
                                n_live += 1
                if tmx < tmy:
                    tmx += tdx
                    cx += stx
                else:
                    tmy += tdy
                    cy += sty

    added = np.empty(nt, dtype=np.int64)
    na = 0
    for k in range(nt):
        c = touched[k]
        m = hitn[c]
        hitn[c] = 0
        empty_run[c] = 0
        if max_hits > 0 and m > max_hits:
            m = max_hits
        v = q[c] + m * hit_q
        if v > cap_q:
            v = cap_q
        q[c] = v
        now = v >= thr_q
        if now and not objects[c]:
            objects[c] = True
            added[na] = c
            na += 1
            n_obj += 1
        elif objects[c] and not now:
            objects[c] = False
            static[c] = False
            removed[nr] = c
            nr += 1
            n_obj -= 1
        if static_q >= 0 and now and v >= static_q:
            static[c] = True
        if (keep_static or not static[c]) and not is_live[c]:
            is_live[c] = True
            live[n_live] = c
            n_live += 1

    state[0] = n_live
    state[1] = n_obj
    a_out = np.empty((na, 2), dtype=np.int32)
    for k in range(na):
        a_out[k, 0] = added[k] // w
        a_out[k, 1] = added[k] % w
    r_out = np.empty((nr, 2), dtype=np.int32)
    for k in range(nr):
        r_out[k, 0] = removed[k] // w
        r_out[k, 1] = removed[k] % w
    return a_out, r_out, hits, wall_hits, off_map, no_ret


# ----------------------------------------------------------------------------------------------
# Mapper


class ObjectMapper:
    """Per-cell hit counts -> objects, for one grid (shape, resolution, origin)."""

    def __init__(
        self,
        shape: tuple[int, int],
        resolution: float,
        origin: tuple[float, float],
        walls: np.ndarray | None,
        cfg: MapperConfig = MapperConfig(),
    ) -> None:
        try:
            h, w = (int(shape[0]), int(shape[1]))
            if len(shape) != 2:
                raise TypeError
        except (TypeError, ValueError, IndexError):
            raise MapperError(f"shape must be (height, width) in cells, got {shape!r}") from None
        if h <= 0 or w <= 0:
            raise MapperError(f"shape must be positive, got {shape!r}")
        res = _finite("resolution", resolution)
        if res <= 0:
            raise MapperError(f"resolution must be > 0 m, got {resolution!r}")
        try:
            ox, oy = origin
        except (TypeError, ValueError):
            raise MapperError(f"origin must be (x, y) in metres, got {origin!r}") from None
        if not isinstance(cfg, MapperConfig):
            raise MapperError(f"cfg must be a MapperConfig, got {type(cfg).__name__}")
        self.shape: tuple[int, int] = (h, w)
        self.resolution = res
        self.origin: tuple[float, float] = (_finite("origin x", ox), _finite("origin y", oy))
        self.cfg = cfg
        self._age_q = _q(cfg.ageing)
        self._thr_q = _q(cfg.threshold)
        self._cap_q = _q(cfg.cap)
        self._static_q = -1 if cfg.static_threshold is None else _q(cfg.static_threshold)
        self._max_hits = 0 if cfg.max_hits_per_scan is None else int(cfg.max_hits_per_scan)
        self._clear_q = _q(cfg.clear_along_ray)
        self._walls = np.zeros(self.shape, dtype=np.bool_)
        self._q = np.zeros(self.shape, dtype=np.int32)
        self._objects = np.zeros(self.shape, dtype=np.bool_)
        self._static = np.zeros(self.shape, dtype=np.bool_)
        self._is_live = np.zeros(self.shape, dtype=np.bool_)
        self._hitn = np.zeros(self.shape, dtype=np.int32)
        self._empty_run = np.zeros(self.shape, dtype=np.uint8)
        self._live = np.zeros(h * w, dtype=np.int64)
        self._state = np.zeros(3, dtype=np.int64)
        self._clr = np.zeros(h * w if self._clear_q > 0 else 1, dtype=np.int64)
        self.objects = V.readonly(self._objects)
        self.walls = V.readonly(self._walls)
        self.stamp: float | None = None
        if walls is not None:
            self._set_walls_mask(walls)

    # -- views ---------------------------------------------------------------------------------

    @property
    def counts(self) -> np.ndarray:
        """Current hit counts, float32 [iy, ix] (a fresh array; walls read 0)."""
        return (self._q.astype(np.float32) / np.float32(SCALE)).astype(np.float32)

    @property
    def n_live(self) -> int:
        """Cells on the ageing list: count > 0 and not static (static ones too when they can be
        released), plus any cleared to 0 by a ray this scan (they leave at the next ageing pass)."""
        return int(self._state[0])

    @property
    def n_objects(self) -> int:
        return int(self._state[1])

    @property
    def scans(self) -> int:
        return int(self._state[2])

    def static_mask(self) -> np.ndarray:
        """Objects that reached ``static_threshold`` (all False when the option is off)."""
        return self._static & self._objects

    def newly_static(self, said: np.ndarray) -> np.ndarray:
        """(K, 2) [iy, ix] of the static objects not set in `said` (a bool grid of this shape,
        updated in place to the static mask): one pass, no whole-grid temporaries. None are
        reported, and `said` is left alone, when the option is off."""
        if self.cfg.static_threshold is None:
            return np.zeros((0, 2), np.int64)
        if said.shape != self.shape or said.dtype != np.bool_ or not said.flags.c_contiguous:
            raise MapperError(f"said must be a C-contiguous bool grid of shape {self.shape}")
        return cast(np.ndarray, _newly_static(self._static.reshape(-1), self._objects.reshape(-1), said.reshape(-1),
                                              self.shape[1]))

    # -- updates -------------------------------------------------------------------------------

    def update(
        self,
        pose: tuple[float, float, float],
        ranges: np.ndarray,
        angles: np.ndarray,
        range_max: float,
        stamp: float,
    ) -> MapUpdate:
        """Fold one scan in. `pose` is the laser's (x, y, theta) in the map frame; `angles` are
        laser-frame bearings (CCW, 0 ahead) of `ranges`."""
        try:
            px, py, th = pose
        except (TypeError, ValueError):
            raise MapperError(f"pose must be (x, y, theta), got {pose!r}") from None
        px, py, th = _finite("pose x", px), _finite("pose y", py), _finite("pose theta", th)
        rmax = _finite("range_max", range_max)
        if rmax <= 0:
            raise MapperError(f"range_max must be > 0 m, got {range_max!r}")
        rmax = self.range_max(rmax)
        self.stamp = _finite("stamp", stamp)
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        a = np.ascontiguousarray(angles, dtype=np.float64)
        if r.ndim != 1 or a.ndim != 1 or r.shape != a.shape:
            raise MapperError(
                f"ranges and angles must be 1-D of equal length, got shapes {r.shape} and {a.shape}"
            )
        if not np.isfinite(a).all():
            raise MapperError("angles must all be finite")
        h, w = self.shape
        res = self.resolution
        ox, oy = self.origin
        added, removed, hits, wall_hits, off_map, no_ret = _scan(
            px, py, th, r, a, rmax, float(self.cfg.min_range),
            ox, oy, res, h, w,
            self._walls.reshape(-1), self._q.reshape(-1), self._objects.reshape(-1),
            self._static.reshape(-1), self._is_live.reshape(-1), self._live, self._state,
            self._hitn.reshape(-1), self._clr,
            self._age_q, self._thr_q, self._cap_q, self._static_q, SCALE, self._max_hits,
            self._clear_q, int(self.cfg.static_release_scans), self._empty_run.reshape(-1),
            bool(self.cfg.age_in_view_only), *self._view(a, r),
        )
        pose_off = not (0.0 <= (px - ox) / res < w and 0.0 <= (py - oy) / res < h)
        return MapUpdate(
            added=added,
            removed=removed,
            off_map_hits=int(off_map),
            hits=int(hits),
            wall_hits=int(wall_hits),
            no_returns=int(no_ret),
            off_map=bool(off_map > 0 or pose_off),
        )

    def _view(self, a: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scan's bearings sorted ascending, with their ranges, for ageing in view (empty
        arrays when that option is off: the kernel does not look at them)."""
        if not self.cfg.age_in_view_only:
            return _NO_VIEW, _NO_VIEW
        if len(a) > 1 and not bool(np.all(a[1:] > a[:-1])):
            order = np.argsort(a, kind="stable")
            return np.ascontiguousarray(a[order]), np.ascontiguousarray(r[order])
        return a, r

    def clear(self) -> MapUpdate:
        """Forget every count and object (walls stay); reports the objects removed."""
        removed = np.argwhere(self._objects).astype(np.int32)
        self._q[:] = 0
        self._objects[:] = False
        self._static[:] = False
        self._is_live[:] = False
        self._state[0] = 0
        self._state[1] = 0
        return MapUpdate(added=_EMPTY_CELLS, removed=removed, off_map_hits=0, hits=0)

    def range_max(self, scan_range_max: float) -> float:
        """The range from which a reading is a no-return for the map: the scan's, capped at
        ``max_range``."""
        return min(float(scan_range_max), self.cfg.max_range)

    def objects_near(self, x: float, y: float, radius: float) -> np.ndarray:
        """(K, 2) world centres (x, y) of the object cells within radius m of (x, y): what was there
        (kept by :meth:`clear_near`'s ``keep``; centres, so the map may grow in between)."""
        found = disc_window(self.shape, self.resolution, self.origin, x, y, radius)
        if found is None:
            return np.zeros((0, 2))
        win, disc = found
        cells = np.argwhere(disc & self._objects[win]) + np.array([win[0].start, win[1].start])
        return np.column_stack([self.origin[0] + (cells[:, 1] + 0.5) * self.resolution,
                                self.origin[1] + (cells[:, 0] + 0.5) * self.resolution])

    def clear_near(self, x: float, y: float, radius: float, keep: np.ndarray | None = None) -> MapUpdate:
        """Forget the counts and objects whose cell centres lie within radius m of (x, y) (the
        navigator's "clear" recovery); walls stay, and so do the cells whose centres are in ``keep``
        ((K, 2) world points, as :meth:`objects_near` gives). Cells stay on the ageing list with
        count 0 and leave it at the next ageing pass, as after a ray clears them."""
        if not all(math.isfinite(v) for v in (x, y, radius)) or radius < 0:
            raise MapperError(f"clear_near needs a finite point and radius >= 0, got ({x!r}, {y!r}), {radius!r}")
        found = disc_window(self.shape, self.resolution, self.origin, x, y, radius)
        if found is None:
            return MapUpdate(added=_EMPTY_CELLS, removed=_EMPTY_CELLS, off_map_hits=0, hits=0)
        win, disc = found
        y0, x0 = win[0].start, win[1].start
        if keep is not None and len(keep):
            k = np.asarray(keep, dtype=np.float64).reshape(-1, 2)
            kx = np.floor((k[:, 0] - self.origin[0]) / self.resolution).astype(np.int64) - x0
            ky = np.floor((k[:, 1] - self.origin[1]) / self.resolution).astype(np.int64) - y0
            inside = (ky >= 0) & (ky < disc.shape[0]) & (kx >= 0) & (kx < disc.shape[1])
            disc = disc.copy()
            disc[ky[inside], kx[inside]] = False
        gone = disc & self._objects[win]
        removed = (np.argwhere(gone) + np.array([y0, x0])).astype(np.int32)
        self._q[win][disc] = 0
        self._objects[win][gone] = False
        self._static[win][disc] = False
        self._state[1] -= len(removed)
        return MapUpdate(added=_EMPTY_CELLS, removed=removed, off_map_hits=0, hits=0)

    def set_walls(self, walls: np.ndarray | None) -> MapUpdate:
        """Replace the given map (same shape). Counts on new wall cells are dropped; objects
        there are reported removed."""
        before = self._objects.copy()
        if walls is None:
            self._walls[:] = False
        else:
            self._set_walls_mask(walls)
        removed = np.argwhere(before & ~self._objects).astype(np.int32)
        return MapUpdate(added=_EMPTY_CELLS, removed=removed, off_map_hits=0, hits=0)

    def grow(self, bottom: int, left: int, top: int, right: int, walls: np.ndarray | None = None) -> None:
        """Grow the grid by whole cells on each side (the map's "grow when the robot leaves it"):
        counts, objects and static flags keep their world positions; new cells start empty.
        `walls`, if given, is the new grid's wall mask (else the old walls, padded)."""
        pads = (bottom, left, top, right)
        if any(not isinstance(v, (int, np.integer)) or v < 0 for v in pads):
            raise MapperError(f"growth must be whole cells >= 0, got {pads!r}")
        if not any(pads):
            return
        widths = ((int(bottom), int(top)), (int(left), int(right)))
        q: np.ndarray = np.pad(self._q, widths)
        objects: np.ndarray = np.pad(self._objects, widths)
        static: np.ndarray = np.pad(self._static, widths)
        new_walls = np.pad(self._walls, widths) if walls is None else walls
        h, w = q.shape
        self.shape = (h, w)
        self.origin = (self.origin[0] - left * self.resolution, self.origin[1] - bottom * self.resolution)
        self._q, self._objects, self._static = q, objects, static
        self._walls = np.zeros(self.shape, dtype=np.bool_)
        self._is_live = np.zeros(self.shape, dtype=np.bool_)
        self._hitn = np.zeros(self.shape, dtype=np.int32)
        self._empty_run = np.zeros(self.shape, dtype=np.uint8)
        self._live = np.zeros(h * w, dtype=np.int64)
        self._clr = np.zeros(h * w if self._clear_q > 0 else 1, dtype=np.int64)
        self.objects = V.readonly(self._objects)
        self.walls = V.readonly(self._walls)
        self._set_walls_mask(new_walls)

    # -- persistence ---------------------------------------------------------------------------

    def copy_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the raw counts (int32, 1e-4 units) and static flags [iy, ix]: a plain memory
        copy, cheap enough between two scans even for millions of cells; :func:`sparse` them elsewhere."""
        return self._q.copy(), self._static.copy()

    def export_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The learned state, sparse: (flat indices of cells with a count, their counts in 1e-4
        units, flat indices of static cells), all int32. Objects and the ageing list follow
        from these and the config, so they are not exported."""
        return sparse(self._q, self._static)

    def import_counts(self, idx: np.ndarray, counts: np.ndarray, static_idx: np.ndarray) -> MapUpdate:
        """Replace every count by an exported state (same grid shape). Counts are clamped to this
        config's cap, wall cells stay empty, objects are re-judged by this config's threshold, and
        static flags are kept only where the option is on and the cell is still an object."""
        n = self.shape[0] * self.shape[1]
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        counts = np.asarray(counts, dtype=np.int64).reshape(-1)
        static_idx = np.asarray(static_idx, dtype=np.int64).reshape(-1)
        if idx.shape != counts.shape:
            raise MapperError(f"{len(idx)} cell indices but {len(counts)} counts")
        for name, a in (("cell index", idx), ("static cell index", static_idx)):
            if len(a) and not (0 <= int(a.min()) and int(a.max()) < n):
                raise MapperError(f"{name} outside the {self.shape[0]}x{self.shape[1]} grid")
        if len(counts) and int(counts.min()) < 0:
            raise MapperError("counts must be >= 0")
        before = self._objects.copy()
        q = self._q.reshape(-1)
        q[:] = 0
        q[idx] = np.minimum(counts, self._cap_q).astype(np.int32)
        walls = self._walls.reshape(-1)
        q[walls] = 0
        objects = self._objects.reshape(-1)
        objects[:] = q >= self._thr_q
        static = self._static.reshape(-1)
        static[:] = False
        if self._static_q >= 0:
            static[static_idx] = True
            static &= objects
        self._rebuild_live()
        return MapUpdate(added=np.argwhere(self._objects & ~before).astype(np.int32),
                         removed=np.argwhere(before & ~self._objects).astype(np.int32),
                         off_map_hits=0, hits=0)

    def age(self, scans: int) -> MapUpdate:
        """Apply `scans` scans' worth of ageing and no hits at once (static cells keep their count),
        e.g. for the time the daemon was away."""
        if isinstance(scans, bool) or not isinstance(scans, (int, np.integer)) or scans < 0:
            raise MapperError(f"scans must be an int >= 0, got {scans!r}")
        if scans == 0 or self._age_q == 0:
            return MapUpdate(added=_EMPTY_CELLS, removed=_EMPTY_CELLS, off_map_hits=0, hits=0)
        before = self._objects.copy()
        drop = min(int(scans) * self._age_q, _MAX_Q)       # no int overflow for a long time away
        ageing = ~self._static
        self._q[ageing] = np.maximum(self._q[ageing].astype(np.int64) - drop, 0).astype(np.int32)
        self._objects &= self._q >= self._thr_q
        self._rebuild_live()
        return MapUpdate(added=_EMPTY_CELLS, removed=np.argwhere(before & ~self._objects).astype(np.int32),
                         off_map_hits=0, hits=0)

    def _rebuild_live(self) -> None:
        self._empty_run[:] = 0
        if self.cfg.age_in_view_only and self.cfg.static_release_scans > 0:
            self._is_live[:] = self._q > 0          # static cells stay listed: they may be released
        else:
            self._is_live[:] = (self._q > 0) & ~self._static
        live = np.flatnonzero(self._is_live)
        self._live[: len(live)] = live
        self._state[0] = len(live)
        self._state[1] = int(self._objects.sum())

    def _set_walls_mask(self, walls: np.ndarray) -> None:
        m = np.asarray(walls)
        if m.dtype != np.bool_:
            raise MapperError(f"walls must be a bool array [iy, ix] (e.g. Grid.occupied()), got dtype {m.dtype}")
        if m.shape != self.shape:
            raise MapperError(f"walls has shape {m.shape}, expected {self.shape}")
        np.copyto(self._walls, m)
        self._q[m] = 0
        self._objects[m] = False
        self._static[m] = False
        self._rebuild_live()


@njit(cache=True, nogil=True)
def _sparse(q: np.ndarray, static: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nq = 0
    ns = 0
    for i in range(q.shape[0]):
        if q[i] != 0:
            nq += 1
        if static[i]:
            ns += 1
    idx = np.empty(nq, dtype=np.int32)
    val = np.empty(nq, dtype=np.int32)
    st = np.empty(ns, dtype=np.int32)
    nq = 0
    ns = 0
    for i in range(q.shape[0]):
        if q[i] != 0:
            idx[nq] = i
            val[nq] = q[i]
            nq += 1
        if static[i]:
            st[ns] = i
            ns += 1
    return idx, val, st


def sparse(q: np.ndarray, static: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat indices of non-zero counts, those counts, flat indices of static cells), int32.
    Compiled without the GIL, so a writer thread running it never holds up the event loop."""
    qf = np.ascontiguousarray(q, dtype=np.int32).reshape(-1)
    sf = np.ascontiguousarray(static, dtype=np.bool_).reshape(-1)
    if qf.shape != sf.shape:
        raise MapperError(f"counts ({qf.shape}) and static flags ({sf.shape}) differ in size")
    idx, counts, flags = _sparse(qf, sf)
    return idx, counts, flags


@njit(cache=True, nogil=True)
def _newly_static(static, objects, said, width):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    n = 0
    for k in range(static.shape[0]):
        if static[k] and objects[k] and not said[k]:
            n += 1
    out = np.empty((n, 2), np.int64)
    j = 0
    for k in range(static.shape[0]):
        now = static[k] and objects[k]
        if now and not said[k]:
            out[j, 0] = k // width
            out[j, 1] = k % width
            j += 1
        said[k] = now
    return out


def warm_up() -> None:
    """Compile (or load from cache) the scan kernel on a tiny grid."""
    walls = np.zeros((8, 8), dtype=np.bool_)
    walls[0, :] = True
    ang = np.linspace(-1.5, 1.5, 7)
    for clear in (0.0, 0.5):
        m = ObjectMapper((8, 8), 1.0, (0.0, 0.0), walls,
                         MapperConfig(threshold=2.0, ageing=0.5, static_threshold=3.0,
                                      clear_along_ray=clear))
        for k in range(4):
            m.update((4.0, 4.0, 0.1 * k), np.full(7, 3.0), ang, 10.0, float(k))
        m.export_counts()
        m.newly_static(np.zeros((8, 8), np.bool_))
