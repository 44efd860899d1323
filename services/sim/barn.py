"""The 300 BARN worlds (Perille et al., SSRR 2020) as simulator worlds, and the challenge's score.

Theory of operation
-------------------
Geometry follows ../shared/notes/barn.md: every occupied cell [r, c] of ``grid_files/grid_i.npy``
is a cylinder of radius 0.075 m at (-4.425 + 0.15 r, 5.175 + 0.15 c) (cells whose eight
neighbours are all occupied get none, as in the challenge's worlds; they are enclosed), plus the
back wall (y = 0.075) and the side walls (x = -4.425 and -0.075, y = 0.225 ... 5.025), all
cylinders. Cylinders are true discs for both collision and ray casting (the world's static
discs), never 0.15 m squares, which would close the 0.062 m diagonal gaps. Open space lies
beyond y = 9.6. The robot gets no prior map: an empty map covering the field plus a margin.

Start (-2.25, 3, pi/2), goal (-2.25, 13), success when the centre is within 1 m of the goal,
100 s limit, the clock starting at 0.1 m of motion. The optimal time is the challenge's own:
T_opt = L / 2 with L the polyline start -> path cells (converted by the scorer's x = 0.15 r -
4.575, y = 0.15 c + 5.075, which is off the cylinder frame, kept to reproduce the scores) ->
goal; a run scores 1[success] * T_opt / clip(T, k T_opt, 8 T_opt).

Pure: numpy only (the data are read by the caller's path).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from navd.errors import NavdValueError

CELL = 0.15
CYL_R = 0.075
START = (-2.25, 3.0, math.pi / 2)
GOAL = (-2.25, 13.0)
SUCCESS_RADIUS = 1.0
TIME_LIMIT = 100.0
CLOCK_START_M = 0.1
WORLDS = 300
# what the simulator and the daemon's empty map cover: the field and its corridor plus a margin
EXTENT = (-5.5, -0.5, 1.0, 14.5)    # x0, y0, x1, y1 (m)


class BarnError(NavdValueError):
    pass


@dataclass(frozen=True)
class BarnWorld:
    index: int
    cylinders: np.ndarray         # (n, 2) centres (m)
    path_cells: np.ndarray        # (n, 2) reference path (row, col)
    t_opt: float                  # s, the challenge's optimal time
    path_length: float            # m, the challenge's L

    def discs(self, radius: float = CYL_R - 1e-6) -> tuple[tuple[float, float, float], ...]:
        # neighbours on the 0.15 m pitch touch exactly; the world refuses bodies that overlap by a
        # rounding error, so they are a micrometre thinner
        return tuple((round(float(x), 4), round(float(y), 4), radius) for x, y in self.cylinders)


def cell_centre(r, c):
    return -4.425 + CELL * np.asarray(r, dtype=np.float64), 5.175 + CELL * np.asarray(c, dtype=np.float64)


def cylinders(grid: np.ndarray) -> np.ndarray:
    """Cylinder centres of one world: the field's cells (enclosed ones dropped) and the walls."""
    g = np.asarray(grid)
    if g.shape != (30, 30):
        raise BarnError(f"a BARN grid is 30 x 30, got {g.shape}")
    occ = g.astype(bool)
    pad = np.pad(occ, 1, constant_values=False)
    enclosed = np.ones_like(occ)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                enclosed &= pad[1 + dy:31 + dy, 1 + dx:31 + dx]
    rr, cc = np.nonzero(occ & ~enclosed)
    fx, fy = cell_centre(rr, cc)
    back_x = -4.425 + CELL * np.arange(30)
    side_y = 0.225 + CELL * np.arange(33)
    xs = np.concatenate([fx, back_x, np.full(33, -4.425), np.full(33, -0.075)])
    ys = np.concatenate([fy, np.full(30, 0.075), side_y, side_y])
    return np.stack([xs, ys], axis=1)


def optimal_time(path_cells: np.ndarray, start=START[:2], goal=GOAL, speed: float = 2.0) -> tuple[float, float]:
    """(L, T_opt) as the challenge's scorer computes them."""
    p = np.asarray(path_cells, dtype=np.float64)
    pts = np.vstack([np.asarray(start, float)[None], np.stack([0.15 * p[:, 0] - 4.575, 0.15 * p[:, 1] + 5.075], 1),
                     np.asarray(goal, float)[None]])
    length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
    return length, length / speed


def load(folder: str | Path, index: int) -> BarnWorld:
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < WORLDS:
        raise BarnError(f"a BARN world index is 0..{WORLDS - 1}, got {index!r}")
    folder = Path(folder)
    try:
        grid = np.load(folder / "grid_files" / f"grid_{index}.npy")
        path = np.load(folder / "path_files" / f"path_{index}.npy")
    except (OSError, ValueError) as exc:
        raise BarnError(f"cannot read BARN world {index} in {folder}: {exc}") from None
    length, t_opt = optimal_time(path)
    return BarnWorld(index=int(index), cylinders=cylinders(grid), path_cells=path, t_opt=t_opt, path_length=length)


def score(success: bool, t: float, t_opt: float, k: float = 2.0) -> float:
    if not success or not math.isfinite(t):
        return 0.0
    return float(t_opt / min(max(t, k * t_opt), 8.0 * t_opt))


def clock_start(trajectory, start=START[:2], scan_period: float = 0.1) -> float:
    """Sim time (s) at which the robot is first more than 0.1 m from the start; inf if never.

    ``trajectory[i]`` is the true position after i + 1 scan periods."""
    for i, (x, y) in enumerate(trajectory):
        if math.hypot(x - start[0], y - start[1]) > CLOCK_START_M:
            return (i + 1) * scan_period
    return math.inf


def parse_worlds(spec: str) -> list[int]:
    """'train' (indices not a multiple of 6), 'test' (0, 6, ..., 294), 'all', or a list / ranges
    such as '1,2,10-20' or '1-295:6' (every sixth). Ranges are inclusive."""
    s = spec.strip().lower()
    if s == "train":
        return [i for i in range(WORLDS) if i % 6]
    if s == "test":
        return list(range(0, WORLDS, 6))
    if s == "all":
        return list(range(WORLDS))
    out: list[int] = []
    try:
        for part in s.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                rng, _, step = part.partition(":")
                a, b = (int(v) for v in rng.split("-", 1))
                st = int(step) if step else 1
                if b < a or st < 1:
                    raise ValueError
                out.extend(range(a, b + 1, st))
            else:
                out.append(int(part))
    except ValueError:
        raise BarnError(f"--worlds must be train, test, all or a list like 1,2,10-20; got {spec!r}") from None
    bad = [i for i in out if not 0 <= i < WORLDS]
    if bad or not out:
        raise BarnError(f"--worlds {spec!r}: indices must be 0..{WORLDS - 1}")
    return out
