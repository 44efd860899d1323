"""Office worlds generated from a seed, for the navigation benchmark.

Theory of operation
-------------------
A world is about 10 m x 10 m: one corridor across it (horizontal, or the whole plan transposed),
a row of rooms on each side split by partition walls, one door per room onto the corridor
(0.85-1.2 m wide) and sometimes a second door into the next room; some rooms get a shelf along
a wall. Everything is rectangles in metres drawn by services.sim.worlds.draw, so the plan is the
same at any resolution.

Unknown boxes (true obstacles absent from the prior map) are then dropped at random free spots:
in the corridor, in rooms, next to doors. Start and goal are drawn in two different rooms, with a
clearance. The world is kept only when the goal is reachable from the start in the c-space of the
robot thickened by ``radius + margin`` (the true c-space for margin 0; the benchmark asks for the
daemon's default safety too, so that it measures navigation, not the safety policy); a box that
breaks that is dropped and another one tried, and a start/goal pair that cannot connect is drawn
again. The optimal length reported is the octile length of the wavefront path in the true c-space
(obstacles, boxes included, thickened by the radius only), and beside it the same in the c-space of
radius + margin: a robot that keeps its safety margin cannot take a gap only the bare body passes.

Pure: numpy and the navd cores only; the randomness is one numpy Generator seeded from the seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from navd import wavefront
from navd.cspace import CSpace
from navd.grid import Grid
from services.sim.service import add_boxes
from services.sim.worlds import T, Rect, border, draw
from navd.errors import NavdValueError

SIZE = 10.0          # m
RESOLUTION = 0.05    # m / cell
DOOR = (0.85, 1.2)   # door widths (m)


class OfficeError(NavdValueError):
    pass


@dataclass(frozen=True)
class Office:
    seed: int
    walls: tuple[Rect, ...]        # the prior map's rectangles
    boxes: tuple[Rect, ...]        # true obstacles absent from the prior
    rooms: tuple[Rect, ...]        # room interiors (for start/goal)
    start: tuple[float, float, float]
    goal: tuple[float, float]
    optimal_m: float               # octile length in the true c-space (radius only)
    optimal_safe_m: float = math.nan   # the same in the c-space of radius + margin (the daemon's safety)
    size: float = SIZE
    resolution: float = RESOLUTION

    def prior(self) -> Grid:
        return draw(list(self.walls), self.size, self.size, self.resolution)

    def truth(self) -> np.ndarray:
        g = self.prior()
        return add_boxes(g.occupied(), g.resolution, g.origin, self.boxes)


def _transpose(r: Rect) -> Rect:
    return (r[1], r[0], r[3], r[2])


def _split(rng: np.random.Generator, lo: float, hi: float, min_w: float) -> list[float]:
    """Partition positions dividing [lo, hi] into rooms at least min_w wide."""
    n = int(rng.integers(2, max(3, int((hi - lo) // min_w) + 1)))
    n = max(1, min(n, int((hi - lo) // min_w)))
    cuts = [lo]
    left = hi - lo - n * min_w
    extra = np.sort(rng.uniform(0, left, n - 1)) if n > 1 else np.array([])
    for k in range(1, n):
        cuts.append(lo + k * min_w + float(extra[k - 1]))
    cuts.append(hi)
    return cuts


def _layout(rng: np.random.Generator) -> tuple[list[Rect], list[Rect]]:
    """Walls and room interiors of a plan with a horizontal corridor."""
    walls = border(SIZE, SIZE)
    rooms: list[Rect] = []
    cw = float(rng.uniform(1.4, 2.0))                    # corridor width
    cy = float(rng.uniform(2.7, SIZE - 2.7 - cw))        # corridor's lower edge
    for side in (0, 1):
        # side 0: rooms below the corridor (wall at y = cy - T .. cy); side 1: above
        y0, y1 = (T, cy - T) if side == 0 else (cy + cw + T, SIZE - T)
        wy0, wy1 = (cy - T, cy) if side == 0 else (cy + cw, cy + cw + T)
        cuts = _split(rng, T, SIZE - T, 2.3)
        gaps: list[tuple[float, float]] = []
        for k in range(len(cuts) - 1):
            a, b = cuts[k], cuts[k + 1]
            ia = a + (T if k > 0 else 0.0)
            rooms.append((ia, y0, b, y1))
            d = float(rng.uniform(*DOOR))
            x = float(rng.uniform(ia + 0.3, b - 0.3 - d))
            gaps.append((x, x + d))
            if k > 0:
                walls.append((a, y0, a + T, y1))         # partition
                if rng.random() < 0.35:                  # a door into the neighbouring room
                    d2 = float(rng.uniform(*DOOR))
                    yy = float(rng.uniform(y0 + 0.3, y1 - 0.3 - d2))
                    walls[-1] = (a, y0, a + T, yy)
                    walls.append((a, yy + d2, a + T, y1))
            if rng.random() < 0.5:                       # a shelf along the room's far wall
                sw, sd = float(rng.uniform(0.8, 1.5)), float(rng.uniform(0.3, 0.45))
                sx = float(rng.uniform(ia + 0.2, max(ia + 0.21, b - 0.2 - sw)))
                far = (y0, y0 + sd) if side == 0 else (y1 - sd, y1)
                walls.append((sx, far[0], min(sx + sw, b - 0.05), far[1]))
        x = 0.0
        for g0, g1 in gaps:
            walls.append((x, wy0, g0, wy1))
            x = g1
        walls.append((x, wy0, SIZE, wy1))
    return walls, rooms


def _clear_map(occ: np.ndarray) -> np.ndarray:
    """Metres from each cell centre to the nearest occupied cell (0 on them)."""
    return ndimage.distance_transform_edt(~occ) * RESOLUTION


def _cell(x: float, y: float) -> tuple[int, int]:
    return int(math.floor(y / RESOLUTION)), int(math.floor(x / RESOLUTION))


def true_blocked(occ: np.ndarray, radius: float, resolution: float = RESOLUTION) -> np.ndarray:
    return np.array(CSpace(occ, resolution, robot_radius=radius, safety=0.0).blocked)


def octile_length(blocked: np.ndarray, start: tuple[float, float], goal: tuple[float, float],
                  resolution: float, origin: tuple[float, float] = (0.0, 0.0)) -> float:
    """Length (m) of the 8-connected wavefront path on ``blocked``; inf when not connected."""
    def cell(p):
        return (int(math.floor((p[1] - origin[1]) / resolution)), int(math.floor((p[0] - origin[0]) / resolution)))
    res = wavefront.plan(blocked, cell(start), cell(goal), connectivity=8)
    if isinstance(res, wavefront.PlanFailure):
        return math.inf
    return float(res.cost) * resolution


def generate(seed: int, radius: float = 0.275, margin: float = 0.07, boxes: tuple[int, int] = (1, 4),
             max_tries: int = 50) -> Office:
    """The office world of this seed (deterministic)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise OfficeError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), 0x0FF1CE])
    for _ in range(max_tries):
        walls, rooms = _layout(rng)
        transpose = bool(rng.random() < 0.5)
        if transpose:
            walls = [_transpose(r) for r in walls]
            rooms = [_transpose(r) for r in rooms]
        prior = draw(walls, SIZE, SIZE, RESOLUTION).occupied()
        clear = _clear_map(prior)
        # start and goal: two different rooms, well clear of the walls
        ok = [i for i, r in enumerate(rooms) if (r[2] - r[0]) > 1.2 and (r[3] - r[1]) > 1.2]
        if len(ok) < 2:
            continue
        ia, ib = (int(v) for v in rng.choice(ok, 2, replace=False))
        pts = []
        for i in (ia, ib):
            x0, y0, x1, y1 = rooms[i]
            for _t in range(200):
                x, y = float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))
                if clear[_cell(x, y)] >= radius + 0.25:
                    pts.append((x, y))
                    break
        if len(pts) < 2:
            continue
        (sx, sy), (gx, gy) = pts
        check_r = radius + margin
        if math.isinf(octile_length(true_blocked(prior, check_r), (sx, sy), (gx, gy), RESOLUTION)):
            continue
        # unknown boxes, each kept only if the way stays open and it keeps off start and goal
        placed: list[Rect] = []
        want = int(rng.integers(boxes[0], boxes[1] + 1))
        for _b in range(want * 15):
            if len(placed) >= want:
                break
            w, h = float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.3, 0.8))
            if rng.random() < 0.4:            # near a door or the goal: where the trouble is
                fx, fy = (gx, gy) if rng.random() < 0.5 else (float(rng.uniform(0, SIZE)), float(rng.uniform(0, SIZE)))
                x, y = fx + float(rng.normal(0, 1.0)), fy + float(rng.normal(0, 1.0))
            else:
                x, y = float(rng.uniform(0.3, SIZE - 0.3 - w)), float(rng.uniform(0.3, SIZE - 0.3 - h))
            box = (round(x, 2), round(y, 2), round(x + w, 2), round(y + h, 2))
            if not (0.2 < box[0] and box[2] < SIZE - 0.2 and 0.2 < box[1] and box[3] < SIZE - 0.2):
                continue
            cx, cy = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
            half = 0.5 * math.hypot(w, h)
            if min(math.hypot(cx - sx, cy - sy), math.hypot(cx - gx, cy - gy)) < half + radius + 0.4:
                continue
            occ = add_boxes(prior, RESOLUTION, (0.0, 0.0), [*placed, box])
            if occ[prior].sum() < prior.sum():    # pragma: no cover - add_boxes only adds
                continue
            if math.isinf(octile_length(true_blocked(occ, check_r), (sx, sy), (gx, gy), RESOLUTION)):
                continue
            placed.append(box)
        truth = add_boxes(prior, RESOLUTION, (0.0, 0.0), placed)
        opt = octile_length(true_blocked(truth, radius), (sx, sy), (gx, gy), RESOLUTION)
        opt_safe = octile_length(true_blocked(truth, check_r), (sx, sy), (gx, gy), RESOLUTION)
        if not math.isfinite(opt):      # pragma: no cover - implied by the check above
            continue
        th = float(rng.uniform(-math.pi, math.pi))
        return Office(seed=int(seed), walls=tuple(tuple(float(v) for v in r) for r in walls), boxes=tuple(placed),
                      rooms=tuple(rooms), start=(round(sx, 3), round(sy, 3), round(th, 3)),
                      goal=(round(gx, 3), round(gy, 3)), optimal_m=opt, optimal_safe_m=opt_safe)
    raise OfficeError(f"no connected office for seed {seed} in {max_tries} tries")
