"""Where one lockstep scenario run's wall time goes: daemon start-up (spawn -> every node alive),
the simulated drive, and shutdown; plus the CPU seconds of the simulator and the daemon.

    python benchmarks/bench_lockstep.py [--runs 3] [--seed 0]

Runs office world 0 of the benchmark (known map, boxes; the paper's robot) --runs times, one at
a time, and prints medians. The figures depend on the machine's load: say so when quoting them.
"""
from __future__ import annotations

import argparse
import asyncio
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.sim import bench  # noqa: E402
from services.sim.scenario import run_scenario  # noqa: E402


def cpu() -> float:
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        task = bench.tasks("office", runs=1, seed=args.seed, out=tmp)[0]
        sc, facts = bench.build(task)
        rows = []
        for _ in range(max(1, args.runs)):
            c0, t0 = cpu(), time.monotonic()
            res = asyncio.run(run_scenario(sc))
            total = time.monotonic() - t0
            rows.append({"startup": res.startup_s, "drive": res.wall_time_s - res.startup_s,
                         "shutdown": total - res.wall_time_s, "total": total, "cpu": cpu() - c0,
                         "sim": res.sim_time_s, "outcome": res.outcome})
    med = {k: statistics.median(r[k] for r in rows) for k in ("startup", "drive", "shutdown", "total", "cpu", "sim")}
    print(f"lockstep run, office world {task.world_seed} ({rows[0]['outcome']}, {med['sim']:.1f} s simulated), "
          f"median of {len(rows)}:")
    print(f"  daemon start-up {med['startup']:.2f} s | drive {med['drive']:.2f} s "
          f"({med['sim'] / max(med['drive'], 1e-9):.0f}x real time) | shutdown {med['shutdown']:.2f} s | "
          f"total {med['total']:.2f} s wall, {med['cpu']:.2f} s CPU (simulator + daemon)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
