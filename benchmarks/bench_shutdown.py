"""SIGTERM shutdowns of the daemon with both drivers on the simulator's pty devices.

    .venv/bin/python benchmarks/bench_shutdown.py [--runs 100] [--hang-s 2.0]

Each run starts `navd run` as a child process whose P2OS and LMS200 drivers talk to a simulated
Pioneer and a simulated LMS200 on pseudo-terminals owned by this script, waits until both
handshakes are done and the daemon is READY, sends SIGTERM and measures the time to the exit.
A run is a hang when the exit takes longer than ``--hang-s`` (the process is killed after
``--kill-s``). From the devices' side it also checks the base's last commands (VEL 0, RVEL 0,
ENABLE 0, CLOSE, in that order) and that the laser was left in request-only mode at 9600 Bd.

Prints the median and maximum exit time, the hang count and the failed checks. Figures are
indicative (shared CPU); nothing here is asserted by the test suite.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.sim.serial_rig import DeviceDaemon  # noqa: E402


async def one(hang_s: float, kill_s: float):
    with tempfile.TemporaryDirectory(prefix="navd-bench-shutdown-") as tmp:
        dd = DeviceDaemon(Path(tmp), map_file=ROOT / "configs" / "maps" / "open_room.yaml",
                          hang_s=hang_s, kill_s=kill_s)
        try:
            await dd.start()
            await dd.ready()
            await asyncio.sleep(0.3)   # let odometry, scans and commands flow
            return await dd.sigterm()
        finally:
            await dd.close()


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--hang-s", type=float, default=2.0, help="an exit slower than this is a hang")
    ap.add_argument("--kill-s", type=float, default=10.0, help="kill the daemon after this long")
    args = ap.parse_args()
    if not 1 <= args.runs <= 1000:
        ap.error("--runs must be within 1..1000")
    from navd.app import warm_up
    print(f"numba kernels compiled or loaded in {warm_up():.1f} s (the daemons then load them)",
          flush=True)
    times, hangs, bad_rc, bad_base, bad_laser = [], 0, 0, 0, 0
    t0 = time.monotonic()
    for i in range(args.runs):
        r = await one(args.hang_s, args.kill_s)
        times.append(r.exit_s)
        hangs += r.hung
        bad_rc += r.rc != 0
        bad_base += not r.base_ok
        bad_laser += not r.laser_ok
        flag = "" if r.ok else "  <-- " + ", ".join(
            w for w, bad in (("hang", r.hung), (f"rc {r.rc}", r.rc != 0),
                             (f"base tail {r.base_tail}", not r.base_ok),
                             (f"laser mode 0x{r.laser_mode:02X} at {r.laser_baud}", not r.laser_ok)) if bad)
        print(f"run {i + 1:3d}: exit {r.exit_s * 1000:7.1f} ms{flag}", flush=True)
        if not r.ok and (r.hung or r.rc != 0):
            print("    daemon log tail:\n    " + r.log_tail.replace("\n", "\n    "), flush=True)
    print()
    print(f"runs {args.runs} ({time.monotonic() - t0:.0f} s wall)")
    print(f"exit after SIGTERM: median {statistics.median(times) * 1000:.0f} ms, "
          f"max {max(times) * 1000:.0f} ms")
    print(f"hangs (> {args.hang_s:g} s): {hangs}")
    print(f"non-zero exits: {bad_rc}; base not VEL0/RVEL0/ENABLE0/CLOSE: {bad_base}; "
          f"laser not in request mode at 9600: {bad_laser}")
    return 0 if hangs == 0 and bad_rc == 0 and bad_base == 0 and bad_laser == 0 else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
