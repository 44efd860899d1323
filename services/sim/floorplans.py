"""Runs in real floorplans, for the navigation benchmark (`navd-sim bench floorplan`).

Theory of operation
-------------------
The generated offices (services.sim.officegen) are rectangles drawn by one generator; a robot
tuned on them can still fail in a building nobody drew for it. This suite takes the real floor
plans in ../shared/data (Player/Stage's bitmaps, the ROS navigation maps; each folder's SOURCE.md
gives its provenance and scale): cluttered labs, a hospital wing, a cave, the Willow Garage
office floor. Each plan is resampled onto a 0.05 m grid (a cell is occupied when any pixel in it
is occupied, or unknown: a ROS map's unknown is the outside of the building), cropped to its free
space and 0.5 m, with a wall around it (Stage's floorplan boundary).

A run's seed picks the plan, a start and a goal: both well clear of the walls, connected in the
c-space of radius + margin (the daemon's safety), and 3-14 m apart along that c-space. Then
0-3 unknown boxes are dropped, most of them near the optimal path (where they force a detour or a
squeeze), each kept only if the way stays open at radius + margin and it keeps off start and goal.
The optimal length is the octile length of the wavefront path in the true c-space (radius only),
and beside it the one keeping the margin, as in the office suite.

Pure: numpy, scipy and the navd cores only; the randomness is one numpy Generator seeded from
the seed. The plans are read from ../shared/data; without it the suite cannot be built.

Two plans are not drawn but measured: the Freiburg 079 building and the Intel Research Lab, from
the real laser logs of ../shared/data/carmen-radish-corrected (SLAM-corrected poses,
SICK scans from Pioneers). Their map is built here from the scans alone (``carmen_pixels``): each
beam is traced on the 0.05 m grid; the cells it crosses count as seen free, the cell it ends in as
hit. A cell is a wall when it was hit at least twice and in at least a quarter of the looks that
reached it (a person walking by is hit a few times and seen through many more: not a wall);
unseen cells are outside, so walls too, except small unseen holes inside free space (between far
beams), which are floor. The maps keep what real data has: clutter, chairs, door gaps, glass
seen through. (Freiburg 101's log is left out: 292 scans 2.6 s apart see its rooms only as fans
through their doors.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit
from scipy import ndimage

from navd import wavefront
from navd.errors import NavdValueError
from navd.grid import FREE, OCCUPIED, Grid
from services.sim.officegen import octile_length, true_blocked
from services.sim.service import add_boxes

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data"
RESOLUTION = 0.05
MIN_M, MAX_M = 3.0, 14.0      # start-goal length along the c-space of radius + margin
CROP_MARGIN_M = 0.5


class FloorplanError(NavdValueError):
    pass


@dataclass(frozen=True)
class Plan:
    name: str
    file: str                     # relative to ../shared/data
    m_per_px: tuple[float, float] | None   # (x, y) for a plain image; None for a map_server YAML / PGM at 0.05
    note: str                              # or a CARMEN log (.log.gz: a map built from its scans)


# The metric scale of each Stage bitmap: the floorplan's size over the extent of its dark pixels
# (../shared/data/stage-bitmaps/SOURCE.md); the ROS maps carry theirs.
PLANS = (
    Plan("cave", "stage-bitmaps/cave.png", (0.032, 0.032), "Stage's cave, 16 x 16 m"),
    Plan("autolab", "stage-bitmaps/autolab.png", (0.0248, 0.0292), "Stage's autolab, 20 x 20 m"),
    Plan("hospital_section", "stage-bitmaps/hospital_section.png", (0.0370, 0.0406),
         "Stage's hospital section, 40 x 18 m"),
    Plan("uoa_robotics_lab", "stage-bitmaps/uoa_robotics_lab.png", (0.0124, 0.0129),
         "the University of Auckland robotics lab, 6.3 x 15.7 m"),
    Plan("willow", "ros-map-server-maps/willow-garage/willow-full-0.05.pgm", None,
         "the Willow Garage office floor, 58 x 47 m"),
    Plan("turtlebot3", "ros-map-server-maps/turtlebot3/map.yaml", None, "TurtleBot3's world, 19 x 19 m"),
    Plan("fr079", "carmen-radish-corrected/freiburg-079-corrected.log.gz", None,
         "Freiburg building 079, from 4 791 real scans, 45 x 17 m"),
    Plan("intel", "carmen-radish-corrected/intel-corrected.log.gz", None,
         "the Intel Research Lab, Seattle, from 910 real scans, 34 x 35 m"),
)
CARMEN_TRACE_M = 12.0         # beams are traced this far at most (farther, their angle spreads them thin)
CARMEN_MAX_RANGE = 80.0       # and a reading at the SICK's maximum (81.9 m) is no return
CARMEN_HOLE_M2 = 0.5          # unseen pockets smaller than this inside free space are floor


@dataclass(frozen=True)
class FloorRun:
    seed: int
    plan: str
    boxes: tuple[tuple[float, float, float, float], ...]
    start: tuple[float, float, float]
    goal: tuple[float, float]
    optimal_m: float
    optimal_safe_m: float


def data_present(data: Path = DATA, names: tuple[str, ...] | None = None) -> bool:
    """The files of the plans `names` (default all) are there."""
    return all((data / p.file).is_file() for p in PLANS if not names or p.name in names)


def read_carmen(path: Path) -> list[tuple[float, float, float, np.ndarray]]:
    """The FLASER lines of a CARMEN log (gzip): (x, y, theta, ranges) of each, the laser's pose."""
    import gzip
    out = []
    try:
        with gzip.open(path, "rt") as f:
            for k, line in enumerate(f, 1):
                if not line.startswith("FLASER"):
                    continue
                t = line.split()
                try:
                    n = int(t[1])
                    r = np.array(t[2:2 + n], dtype=np.float64)
                    x, y, th = (float(v) for v in t[2 + n:5 + n])
                except (IndexError, ValueError) as exc:
                    raise FloorplanError(f"{path}:{k}: not a FLASER line ({exc})") from None
                if len(r) != n or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
                    raise FloorplanError(f"{path}:{k}: a FLASER line of {len(r)} ranges for {n}, or a pose not finite")
                out.append((x, y, th, r))
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise FloorplanError(f"{path}: not a gzip CARMEN log ({exc})") from None
    if not out:
        raise FloorplanError(f"{path}: no FLASER line (not a CARMEN log)")
    return out


@njit(cache=True, nogil=True)
def _trace(x0, y0, ex, ey, free, hit, ends):  # numba kernel: typed at compile time
    """One beam from cell (x0, y0) to (ex, ey) (Bresenham): +1 free on the cells before the end,
    +1 hit on the end cell when the beam `ends` there (not cut short at the trace length)."""
    dx, dy = abs(ex - x0), -abs(ey - y0)
    sx = 1 if x0 < ex else -1
    sy = 1 if y0 < ey else -1
    err = dx + dy
    x, y = x0, y0
    h, w = free.shape
    while x != ex or y != ey:
        if 0 <= x < w and 0 <= y < h:
            free[y, x] += 1
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x += sx
        if e2 <= dx:
            err += dx
            y += sy
    if ends and 0 <= ex < w and 0 <= ey < h:
        hit[ey, ex] += 1


@njit(cache=True, nogil=True)
def _trace_scans(poses, ranges, angles, x0, y0, res, trace_m, max_range, free, hit):  # numba kernel: typed at compile time
    for k in range(poses.shape[0]):
        px, py, th = poses[k, 0], poses[k, 1], poses[k, 2]
        cx, cy = int(math.floor((px - x0) / res)), int(math.floor((py - y0) / res))
        for b in range(ranges.shape[1]):
            r = ranges[k, b]
            if not (r > 0.0) or r >= max_range:
                continue                       # no return: nothing known along it
            a = th + angles[b]
            d = min(r, trace_m)
            ex = int(math.floor((px + d * math.cos(a) - x0) / res))
            ey = int(math.floor((py + d * math.sin(a) - y0) / res))
            _trace(cx, cy, ex, ey, free, hit, r <= trace_m)


def carmen_pixels(path: Path, res: float = RESOLUTION) -> np.ndarray:
    """The walls-or-unseen cells of the building a CARMEN log's scans saw (see the module doc),
    on a grid of `res` m, row 0 at the bottom (y up)."""
    scans = read_carmen(path)
    n = len(scans[0][3])
    scans = [s for s in scans if len(s[3]) == n]
    poses = np.array([s[:3] for s in scans], dtype=np.float64)
    ranges = np.array([s[3] for s in scans], dtype=np.float64)
    # beam i at -90 deg + i * 180 / n (the CARMEN convention for a front SICK)
    angles = np.deg2rad(-90.0 + 180.0 * np.arange(n) / n)
    pad = CARMEN_TRACE_M + 1.0
    x0, y0 = poses[:, 0].min() - pad, poses[:, 1].min() - pad
    w = int(math.ceil((poses[:, 0].max() + pad - x0) / res))
    h = int(math.ceil((poses[:, 1].max() + pad - y0) / res))
    free, hit = np.zeros((h, w), np.int32), np.zeros((h, w), np.int32)
    _trace_scans(poses, ranges, angles, x0, y0, res, CARMEN_TRACE_M, CARMEN_MAX_RANGE, free, hit)
    wall = (hit >= 2) & (4 * hit >= hit + free)
    seen_free = (free > 0) & ~wall
    unseen = ~seen_free & ~wall
    lab, k = ndimage.label(unseen)
    if k:
        size = np.bincount(lab.ravel())
        small = size <= CARMEN_HOLE_M2 / (res * res)
        small[0] = False
        edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
        small[edge] = False                    # the outside is never a hole
        unseen &= ~small[lab]
    return np.ascontiguousarray(wall | unseen)


def _occupied_pixels(plan: Plan, data: Path) -> np.ndarray:
    """Occupied-or-unknown pixels, row 0 at the bottom (y up)."""
    from navd.grid import _read_image, load_map_yaml
    path = data / plan.file
    if not path.is_file():
        raise FloorplanError(f"{path}: not found (the floorplan suite needs ../shared/data; see its SOURCE.md files)")
    if plan.file.endswith(".log.gz"):
        return carmen_pixels(path)
    if path.suffix == ".yaml":
        g = load_map_yaml(path)
        return np.asarray(g.data != FREE)
    img = _read_image(path)
    if plan.m_per_px is None:
        # map_server's rule with negate 0: occupied p > 0.65, free p < 0.196, unknown between
        p = (255.0 - img.astype(np.float64)) / 255.0
        return np.ascontiguousarray((p >= 0.196)[::-1])
    return np.ascontiguousarray((img <= 127)[::-1])     # Stage: dark pixels are walls


@lru_cache(maxsize=8)
def load(name: str, data: str = str(DATA)) -> Grid:
    """The plan `name` as a 0.05 m grid (origin 0, 0), cropped to its free space + 0.5 m, walled around."""
    plan = next((p for p in PLANS if p.name == name), None)
    if plan is None:
        raise FloorplanError(f"unknown floorplan {name!r} (one of {', '.join(p.name for p in PLANS)})")
    occ_px = _occupied_pixels(plan, Path(data))
    mx, my = plan.m_per_px or (0.05, 0.05)
    h, w = occ_px.shape
    nx, ny = int(math.ceil(w * mx / RESOLUTION)) + 2, int(math.ceil(h * my / RESOLUTION)) + 2
    # each pixel's centre falls in one cell (+1: the wall around); a cell no pixel falls in is
    # off the picture, so occupied (every plan here has pixels no larger than a cell)
    out, seen = np.zeros((ny, nx), bool), np.zeros((ny, nx), bool)
    iy, ix = np.indices(occ_px.shape)
    cy = np.floor((iy + 0.5) * my / RESOLUTION).astype(np.int64) + 1
    cx = np.floor((ix + 0.5) * mx / RESOLUTION).astype(np.int64) + 1
    seen[cy, cx] = True
    out[cy[occ_px], cx[occ_px]] = True
    out |= ~seen
    # cropped to the free space and a margin: a ROS map is mostly the unknown outside
    fy, fx = np.nonzero(~out)
    pad = int(round(CROP_MARGIN_M / RESOLUTION))
    y0, y1 = max(int(fy.min()) - pad, 0), min(int(fy.max()) + pad + 1, ny)
    x0, x1 = max(int(fx.min()) - pad, 0), min(int(fx.max()) + pad + 1, nx)
    out = np.ascontiguousarray(out[y0:y1, x0:x1])
    out[0, :] = out[-1, :] = out[:, 0] = out[:, -1] = True
    data_ = np.where(out, OCCUPIED, FREE).astype(np.int8)
    return Grid(data_, RESOLUTION, (0.0, 0.0), source=f"floorplan:{name}")


def _centre(cell) -> tuple[float, float]:
    return (float((int(cell[1]) + 0.5) * RESOLUTION), float((int(cell[0]) + 0.5) * RESOLUTION))


def generate(seed: int, radius: float = 0.275, margin: float = 0.07, boxes: tuple[int, int] = (0, 3),
             plans: tuple[str, ...] | None = None, data: Path = DATA, max_tries: int = 40) -> FloorRun:
    """The run of this seed (deterministic): a plan, start, goal and boxes."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FloorplanError(f"seed must be a non-negative integer, got {seed!r}")
    names = plans or tuple(p.name for p in PLANS)
    rng = np.random.default_rng([int(seed), 0xF100])
    name = names[int(rng.integers(len(names)))]
    grid = load(name, str(data))
    prior = grid.data == OCCUPIED
    check_r = radius + margin
    safe = true_blocked(prior, check_r, RESOLUTION)
    clear = ndimage.distance_transform_edt(~prior) * RESOLUTION
    cand = np.argwhere(clear >= radius + 0.25)
    if len(cand) < 2:
        raise FloorplanError(f"{name}: no free spot clear of the walls for radius {radius}")
    for _ in range(max_tries):
        c = cand[int(rng.integers(len(cand)))]
        s = (int(c[0]), int(c[1]))
        field = wavefront.propagate(safe, s, connectivity=8) * RESOLUTION
        d = field[cand[:, 0], cand[:, 1]]
        ok = np.nonzero((d >= MIN_M) & (d <= MAX_M))[0]
        if len(ok) == 0:
            continue
        c = cand[int(ok[int(rng.integers(len(ok)))])]
        g = (int(c[0]), int(c[1]))
        (sx, sy), (gx, gy) = _centre(s), _centre(g)
        path = wavefront.plan(safe, s, g, connectivity=8)
        pts = np.asarray(path.cells) if not isinstance(path, wavefront.PlanFailure) else np.zeros((0, 2))
        placed: list[tuple[float, float, float, float]] = []
        want = int(rng.integers(boxes[0], boxes[1] + 1))
        for _b in range(want * 15):
            if len(placed) >= want:
                break
            bw, bh = float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.7))
            u = rng.random()
            if u < 0.6 and len(pts):         # beside the optimal path: a detour or a squeeze
                cx, cy = _centre(tuple(pts[int(rng.integers(len(pts)))]))
                cx, cy = cx + float(rng.normal(0, 0.5)), cy + float(rng.normal(0, 0.5))
            elif u < 0.8:                    # near the goal
                cx, cy = gx + float(rng.normal(0, 1.0)), gy + float(rng.normal(0, 1.0))
            else:                            # anywhere between
                cx = float(rng.uniform(min(sx, gx) - 2, max(sx, gx) + 2))
                cy = float(rng.uniform(min(sy, gy) - 2, max(sy, gy) + 2))
            box = (round(cx - bw / 2, 2), round(cy - bh / 2, 2), round(cx + bw / 2, 2), round(cy + bh / 2, 2))
            half = 0.5 * math.hypot(bw, bh)
            if min(math.hypot(cx - sx, cy - sy), math.hypot(cx - gx, cy - gy)) < half + radius + 0.4:
                continue
            ny, nx = prior.shape
            if not (0.1 < box[0] and box[2] < nx * RESOLUTION - 0.1 and 0.1 < box[1] and box[3] < ny * RESOLUTION - 0.1):
                continue
            occ = add_boxes(prior, RESOLUTION, (0.0, 0.0), [*placed, box])
            if math.isinf(octile_length(true_blocked(occ, check_r, RESOLUTION), (sx, sy), (gx, gy), RESOLUTION)):
                continue
            placed.append(box)
        truth = add_boxes(prior, RESOLUTION, (0.0, 0.0), placed) if placed else prior
        opt = octile_length(true_blocked(truth, radius, RESOLUTION), (sx, sy), (gx, gy), RESOLUTION)
        opt_safe = octile_length(true_blocked(truth, check_r, RESOLUTION), (sx, sy), (gx, gy), RESOLUTION)
        if not math.isfinite(opt_safe):      # pragma: no cover - every box kept the way open
            continue
        th = float(rng.uniform(-math.pi, math.pi))
        return FloorRun(seed=int(seed), plan=name, boxes=tuple(placed), start=(round(sx, 3), round(sy, 3), round(th, 3)),
                        goal=(round(gx, 3), round(gy, 3)), optimal_m=opt, optimal_safe_m=opt_safe)
    raise FloorplanError(f"{name}: no start and goal {MIN_M:g}-{MAX_M:g} m apart in {max_tries} tries (seed {seed})")
