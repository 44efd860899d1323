"""Print what persistence of the learned map costs, and the kill -9 recovery fraction.

    .venv/bin/python benchmarks/bench_persist.py [--rounds N] [--skip-kill]

1. Save and restore timings (medians) of navd/persist.py with the mapper's export/import, on grids
   of 200^2, 500^2 and 2000^2 cells with 2 % of the cells counted and a tenth of those static:
   "loop" is what the daemon does on its event loop (a raw copy of counts and flags), "writer" what
   its worker thread does (sparse form, encode, write a temp file, fsync, rename), "restore"
   decode + import at start.
2. N kill -9 rounds (tests/integration/persist_rig.py): a daemon and the simulator (real time x 2)
   learn boxes absent from the prior map while a goal is active; the daemon is killed with SIGKILL
   and started again with the same config; the fraction of the object cells of the map queried just
   before the kill that are objects in the restarted daemon's map is printed, with the result the
   goal got and whether the robot moved.

Figures are wall time on whatever machine runs this (indicative on a shared CPU).
"""
from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navd import mapper  # noqa: E402
from navd import persist as P  # noqa: E402
from navd.mapper import MapperConfig, ObjectMapper  # noqa: E402


def _filled(n: int, seed: int = 0) -> ObjectMapper:
    cfg = MapperConfig(threshold=7.0, ageing=0.14, static_threshold=12.0)
    om = ObjectMapper((n, n), 0.05, (0.0, 0.0), None, cfg)
    rng = np.random.default_rng(seed)
    k = max(1, n * n // 50)
    idx = rng.choice(n * n, size=k, replace=False).astype(np.int32)
    q = rng.integers(1, int(cfg.cap * mapper.SCALE), size=k).astype(np.int32)
    static = idx[: k // 10]
    q[: k // 10] = int(cfg.cap * mapper.SCALE)
    om.import_counts(idx, q, static)
    return om


def _median_ms(f, reps: int) -> float:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        out.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(out)


def bench_save_restore() -> None:
    print("save / restore of the learned map (median ms; 2 % of cells counted)")
    print(f"{'grid':>10} {'counted':>8} {'file KiB':>9} {'loop':>8} {'writer':>8} {'restore':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / P.FILE_NAME
        for n in (200, 500, 2000):
            om = _filled(n)
            reps = 20 if n < 2000 else 5

            def snapshot(q, st):
                c, v, s = mapper.sparse(q, st)
                return P.Snapshot(saved_at=time.time(), prior="0" * 64, resolution=om.resolution, prior_width=n,
                                  prior_height=n, width=n, height=n, cells=P.pack(c), counts=P.pack(v),
                                  static=P.pack(s), scans=om.scans)

            copied = om.copy_counts()
            snap = snapshot(*copied)
            loop_ms = _median_ms(om.copy_counts, reps)          # what the daemon does on its loop
            writer_ms = _median_ms(lambda: P.write_atomic(path, P.encode(snapshot(*copied))), reps)
            size = path.stat().st_size

            def restore():
                s = P.read(path)
                fresh = ObjectMapper((n, n), om.resolution, om.origin, None, om.cfg)
                fresh.import_counts(*s.arrays())

            restore_ms = _median_ms(restore, max(3, reps // 2))
            print(f"{n:>5}x{n:<4} {len(snap.cells) // 4:>8} {size / 1024:>9.1f} {loop_ms:>8.2f} {writer_ms:>8.2f}"
                  f" {restore_ms:>8.2f}")


async def _lag_during(work, seconds: float = 1.0) -> float:
    """Largest extra delay (ms) of a 1 ms asyncio ticker while `work()` runs in a thread, repeatedly."""
    worst = 0.0
    done = False

    async def ticker():
        nonlocal worst
        while not done:
            t0 = time.perf_counter()
            await asyncio.sleep(0.001)
            worst = max(worst, 1e3 * (time.perf_counter() - t0) - 1.0)

    task = asyncio.create_task(ticker())
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        if work is None:
            await asyncio.sleep(0.05)
        else:
            await asyncio.to_thread(work)
    done = True
    await task
    return worst


def bench_loop_lag() -> None:
    om = _filled(2000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / P.FILE_NAME

        def save():
            c, v, s = mapper.sparse(*om.copy_counts())
            snap = P.Snapshot(saved_at=time.time(), prior="0" * 64, resolution=0.05, prior_width=2000,
                              prior_height=2000, width=2000, height=2000, cells=P.pack(c), counts=P.pack(v),
                              static=P.pack(s))
            P.write_atomic(path, P.encode(snap))

        base = asyncio.run(_lag_during(None))
        busy = asyncio.run(_lag_during(save))
    print(f"event-loop lag of a 1 ms ticker (max over 1 s), 2000x2000 grid: idle {base:.2f} ms, "
          f"saving back to back in the writer thread {busy:.2f} ms (the loop's own copy not included)")


def bench_kill9(rounds: int) -> None:
    from tests.integration.persist_rig import kill9_round
    fr = []
    for i in range(rounds):
        with tempfile.TemporaryDirectory(prefix="navd-bench-persist-") as tmp:
            r = asyncio.run(kill9_round(Path(tmp)))
        st = r.state_after
        moving = sum(1 for c in r.commands_after if c.v != 0.0 or c.w != 0.0)
        fr.append(r.fraction)
        print(f"kill -9 round {i + 1}: {r.restored} of {r.learned} learned object cells back "
              f"({100 * r.fraction:.1f} %); goal {st.goal_id}: {st.outcome} ({st.reason}); "
              f"errors topic: {'aborted' if r.aborted_error else 'nothing'}; "
              f"robot moved {r.moved_m:.3f} m, {moving} non-zero of {len(r.commands_after)} commands")
        if r.save_ms:
            print("  restarted daemon's first save:", r.save_ms.split(" INFO ", 1)[-1])
    if fr:
        print(f"kill -9 recovery fraction: min {100 * min(fr):.1f} % over {len(fr)} round(s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1, help="kill -9 rounds (each ~20 s)")
    ap.add_argument("--skip-kill", action="store_true", help="timings only")
    args = ap.parse_args()
    mapper.warm_up()
    bench_save_restore()
    bench_loop_lag()
    if not args.skip_kill:
        bench_kill9(max(1, args.rounds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
