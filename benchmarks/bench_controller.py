"""Time per call of the trajectory-scoring local controller (navd/dwa.py), next to the fuzzy avoider.

Prints the median and p99 of single calls (time.perf_counter) for
  * 361 readings (LMS200, 0.5 deg) and 720 readings (0.25 deg) in a cluttered scene: a corridor
    wall on the right at 0.45 m, posts ahead, a wall 1.5 m ahead-left, so many points are in reach,
  * the same with 200 learned-map obstacle points,
  * the paper's robot (v 0.3 m/s, 11 x 21 samples) and a fast one (radius 0.33, v 2 m/s),
  * the fuzzy avoider on the 361-reading scene, for scale.
Figures depend on the machine's load: quote them as indicative.

Run: .venv/bin/python benchmarks/bench_controller.py [--calls N]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navd import dwa  # noqa: E402
from navd.dwa import TrajectoryConfig, TrajectoryController  # noqa: E402
from navd.fuzzy import Avoider  # noqa: E402


def scene(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    a = np.radians(np.linspace(-90.0, 90.0, n))
    r = np.full(n, np.inf)
    s = np.sin(a)
    right = s < -1e-6
    r[right] = 0.45 / -s[right]                               # corridor wall on the right
    c = np.cos(a)
    ahead = c > 1e-6
    r[ahead] = np.minimum(r[ahead], 1.5 / c[ahead])            # wall ahead
    for px, py, pr in ((0.7, 0.25, 0.08), (0.9, -0.05, 0.1), (0.5, 0.5, 0.075)):  # posts
        b = px * c + py * s
        disc = b * b - (px * px + py * py - pr * pr)
        t = b - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc >= 0) & (t > 0)
        r[hit] = np.minimum(r[hit], t[hit])
    r = r + rng.normal(0.0, 0.005, n)
    r[r > 8.0] = np.inf
    return r, a


def timed(fn, calls: int) -> tuple[float, float]:
    for _ in range(min(200, calls // 5)):
        fn()
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts) * 1e6), float(np.percentile(ts, 99) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=3000, help="timed calls per case")
    args = ap.parse_args()
    dwa.warm_up()
    rng = np.random.default_rng(1)
    path = np.stack((np.linspace(0.0, 4.0, 81), 0.3 * np.sin(np.linspace(0.0, 3.0, 81))), axis=1)
    obs = rng.uniform((-0.5, -1.0), (1.5, 1.0), (200, 2))
    obs = obs[np.hypot(obs[:, 0], obs[:, 1]) > 0.4]
    # the fast robot is the (radius 0.33, 2 m/s) with the 0.6 s horizon that suits it
    robots = {"paper robot": (TrajectoryConfig(), 0.25, 0.1),
              "fast robot": (TrajectoryConfig(radius=0.33, safety=0.03, v_max=2.0, w_max=3.0, a_max=2.0,
                                              alpha_max=6.0, horizon_s=0.6), 0.8, 0.3)}
    print(f"{'case':52s} {'median':>9s} {'p99':>9s}")
    for name, (cfg, v0, w0) in robots.items():
        ctl = TrajectoryController(cfg)
        for n in (361, 720):
            r, a = scene(n, rng)
            res = ctl(r, a, path, v0, w0)
            med, p99 = timed(lambda: ctl(r, a, path, v0, w0), args.calls)
            print(f"dwa, {name}, {n} readings ({res.n_admissible} admissible)".ljust(52)
                  + f" {med:7.1f}us {p99:7.1f}us")
            med, p99 = timed(lambda: ctl(r, a, path, v0, w0, obstacles=obs), args.calls)
            print(f"dwa, {name}, {n} readings + {len(obs)} map points".ljust(52) + f" {med:7.1f}us {p99:7.1f}us")
    av = Avoider()
    r, a = scene(361, rng)
    med, p99 = timed(lambda: av(r, a, (1.0, 0.3)), args.calls)
    print("fuzzy avoider, 361 readings (for scale)".ljust(52) + f" {med:7.1f}us {p99:7.1f}us")
    print("(single calls, time.perf_counter; shared CPU: indicative)")


if __name__ == "__main__":
    main()
