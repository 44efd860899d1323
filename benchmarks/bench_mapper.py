"""Print median timings of the object mapper (navd/mapper.py).

    .venv/bin/python benchmarks/bench_mapper.py

A 500^2 grid at 0.02 m (the paper's 10 m x 10 m map), a 361-reading 180 deg scan (LMS200 at
0.5 deg). The scans are ray-cast in a room with a few boxes while the laser drives a loop, with
range noise, so endpoints wander over cells and the live list holds thousands of ageing cells, as
on the robot. Timed after a warm-up of 300 scans (steady state), for the paper's settings, the
static option, with ray clearing on (which walks every cell along every ray), and with ageing in
view only (each ageing cell is tested against the scan's nearest beam).
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from navd import mapper

N, RES = 500, 0.02
ANGLES = np.deg2rad(np.linspace(-90.0, 90.0, 361))
RANGE_MAX = 8.0
BOXES = [(2.0, 2.0, 2.6, 2.4), (6.5, 6.0, 7.0, 7.5), (4.0, 7.8, 5.5, 8.2)]  # x0, y0, x1, y1


def cast(px: float, py: float, th: float, rng: np.random.Generator) -> np.ndarray:
    """Ranges to the 10 m room walls (0.3 m inside the map edge) and the boxes."""
    a = th + ANGLES
    c, s = np.cos(a), np.sin(a)
    best = np.full(len(a), np.inf)
    lo, hi = 0.3, N * RES - 0.3
    with np.errstate(divide="ignore", invalid="ignore"):
        for bound, comp, pos in ((lo, c, px), (hi, c, px), (lo, s, py), (hi, s, py)):
            t = (bound - pos) / comp
            best = np.where((t > 0) & (t < best), t, best)
        for x0, y0, x1, y1 in BOXES:
            tx0, tx1 = (x0 - px) / c, (x1 - px) / c
            ty0, ty1 = (y0 - py) / s, (y1 - py) / s
            tmin = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
            tmax = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
            hit = (tmax >= tmin) & (tmin > 0)
            best = np.where(hit & (tmin < best), tmin, best)
    best = best + rng.normal(0.0, 0.01, len(a))
    best[best >= RANGE_MAX] = RANGE_MAX  # the LMS200 reports its maximum for no return
    return best


def run(name: str, cfg: mapper.MapperConfig, walls: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    m = mapper.ObjectMapper((N, N), RES, (0.0, 0.0), walls, cfg)
    times = []
    for k in range(800):
        t = 0.02 * k
        px, py = 5.0 + 2.5 * math.cos(t), 5.0 + 2.5 * math.sin(t)
        th = t + math.pi / 2
        ranges = cast(px, py, th, rng)
        t0 = time.perf_counter()
        m.update((px, py, th), ranges, ANGLES, RANGE_MAX, 0.2 * k)
        dt = time.perf_counter() - t0
        if k >= 300:
            times.append(dt)
    med = statistics.median(times) * 1e3
    p95 = float(np.percentile(times, 95)) * 1e3
    print(f"  {name:38s} median {med:7.4f} ms  p95 {p95:7.4f} ms   live {m.n_live:6d}  objects {m.n_objects}")


def main() -> None:
    mapper.warm_up()
    walls = np.zeros((N, N), dtype=bool)
    b = round(0.3 / RES)
    walls[: b + 1, :] = walls[-b - 1 :, :] = walls[:, : b + 1] = walls[:, -b - 1 :] = True
    print(f"mapper update, 361-reading scan, {N}^2 grid at {RES} m")
    run("paper (thr 10, ageing 0.1), walls given", mapper.MapperConfig(), walls)
    run("paper, no prior walls", mapper.MapperConfig(), np.zeros_like(walls))
    run("simulation (thr 7, ageing 0.14)", mapper.MapperConfig.simulation(), walls)
    run("static option (static_threshold 15)", mapper.MapperConfig(static_threshold=15.0), walls)
    run("every endpoint counts", mapper.MapperConfig(max_hits_per_scan=None), walls)
    run("ray clearing 0.5 per scan", mapper.MapperConfig(clear_along_ray=0.5), walls)
    run("ageing in view only", mapper.MapperConfig(age_in_view_only=True), walls)
    run("static + ageing in view (the shipped configs)",
        mapper.MapperConfig(static_threshold=20.0, age_in_view_only=True), walls)


if __name__ == "__main__":
    main()
