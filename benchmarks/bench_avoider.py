"""Timings of the per-scan avoider and of path smoothing.

Prints medians of repeated runs (time.perf_counter):
  * one Avoider call on a 361-reading scan (LMS200, 0.5 deg) with obstacles within 2R,
  * the same with every reading out of range (no avoidance demand),
  * waypoints() on a 500-cell 8-connected path.

Run: .venv/bin/python benchmarks/bench_avoider.py
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navd.fuzzy import Avoider  # noqa: E402
from navd.steps import waypoints  # noqa: E402


def median_us(fn, repeat: int = 15, number: int = 500) -> float:
    for _ in range(number // 5):  # warm up caches and allocators
        fn()
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return statistics.median(runs) * 1e6


def main() -> None:
    av = Avoider()
    angles = np.radians(np.linspace(-90.0, 90.0, 361))
    rng = np.random.default_rng(1)

    clear = np.full(361, 4.0)
    # A corridor wall on the right at 0.35 m and a post ahead-left: 150-odd readings in range.
    busy = np.minimum(0.35 / np.maximum(np.sin(-angles), 1e-6), 4.0)
    busy[200:230] = 0.45
    busy += rng.normal(0.0, 0.005, busy.shape)
    n_in = int(np.sum(busy <= av.window))

    t_busy = median_us(lambda: av(busy, angles, (1.0, 0.3)))
    t_clear = median_us(lambda: av(clear, angles, (1.0, 0.3)))
    res = av(busy, angles, (1.0, 0.3))

    # 500 cells: runs of 8-connected moves with jogs, like a wavefront descent.
    moves = [(0, 1), (1, 1), (1, 0), (1, -1), (0, 1)]
    cells = [(0, 0)]
    while len(cells) < 500:
        dy, dx = moves[rng.integers(len(moves))]
        for _ in range(int(rng.integers(1, 12))):
            if len(cells) == 500:
                break
            cells.append((cells[-1][0] + dy, cells[-1][1] + dx))
    path = np.array(cells)
    t_wp = median_us(lambda: waypoints(path, 0.02, (0.0, 0.0), min_step=0.2), number=200)
    k = len(waypoints(path, 0.02, (0.0, 0.0), min_step=0.2))

    print(f"avoider, 361 readings, {n_in} within 2R ({len(res.rules)} rules fire): median {t_busy:7.1f} us")
    print(f"avoider, 361 readings, none within 2R:                 median {t_clear:7.1f} us")
    print(f"waypoints, 500-cell path -> {k} waypoints:                median {t_wp:7.1f} us")


if __name__ == "__main__":
    main()
