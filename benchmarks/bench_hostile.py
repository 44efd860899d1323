"""Hostile-input figures (issue 8): daemon exits over the schema-valid attack suite, and the daemon's
RSS before and after a garbage flood.

    .venv/bin/python benchmarks/bench_hostile.py [--rounds 3] [--per-topic 120] [--garbage 10000]

A daemon runs as its own process on a free loopback port (multicast scouting off), a plain zenoh
client sends, as an attacker with a generic tool would:

1. `rounds` x the schema suite: for every topic, messages built from its schema with extreme values
   (NaN, ±inf, ±1e308, negative and huge sizes, 5000-character strings, far-future stamps); the
   daemon's exit count is printed (should be 0) with the rejection counts of its stats queryable;
2. a warm-up of 1 000 garbage payloads, then `garbage` more: VmRSS of the daemon from
   /proc/<pid>/status before and after (growth should stay within 20 MB);
3. `far` scans of 4 096 readings at 999 m (range_max 1000, every bound of the schema kept) with
   odometry inside the map: the map's size and the daemon's RSS before and after (the map should
   not grow: `[mapper] max_range`);
4. the fleet's give-way check (pure core, no daemon) against 256 forged active peers whose 256-point
   paths cross a doorway: the median time per check.

Figures depend on a shared CPU and are indicative.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from navd import bus as B  # noqa: E402
from navd import messages as m  # noqa: E402
from navd import topics as T  # noqa: E402
from navd.bus import Bus, zenoh_config  # noqa: E402
from tests.integration import hostile as H  # noqa: E402
from tests.integration.rig import DAEMON_NODES, start_daemon, wait_alive  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def quiet(bus: Bus, timeout: float = 30.0) -> dict:
    """Wait until the daemon's rejection count stops moving; returns the last stats."""
    end = time.monotonic() + timeout
    last = -1
    s = None
    while time.monotonic() < end:
        s = await bus.query(T.STATS, timeout=3.0)
        n = sum(sum(k.values()) for k in s.rejected.values()) if s else -1
        if n == last:
            break
        last = n
        await asyncio.sleep(0.5)
    return s.rejected if s else {}


async def main(args) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        daemon, ep = start_daemon(Path(tmp))
        logfile = Path(tmp) / "navd.log"
        bus = await Bus.open("r1", mode="peer", connect=[ep])
        plain = None
        try:
            await wait_alive(bus, DAEMON_NODES, proc=daemon)
            plain = zenoh.open(zenoh_config("client", [], [ep]))
            sent = 0
            t0 = time.perf_counter()
            rss = [rss_mb(daemon.p.pid)]
            for r in range(args.rounds):
                for i, (topic, data, enc) in enumerate(H.schema_suite(args.per_topic, seed=r)):
                    if not daemon.alive():
                        break
                    plain.put(topic.key("r1"), data, encoding=zenoh.Encoding(enc))
                    sent += 1
                    if i % 50 == 49:
                        await asyncio.sleep(0.02)
                await quiet(bus)
                rss.append(rss_mb(daemon.p.pid))
            rejected = await quiet(bus)
            exits = 0 if daemon.alive() else 1
            print(f"schema-valid suite: {sent} messages on {len(H.ATTACKED)} topics in "
                  f"{time.perf_counter() - t0:.1f} s; daemon exits: {exits}")
            print(f"  rejected (stats queryable): {sum(sum(k.values()) for k in rejected.values())} "
                  + ", ".join(f"{src}:{'/'.join(f'{k}={n}' for k, n in kinds.items())}"
                              for src, kinds in sorted(rejected.items())))
            print("  RSS at start and after each round: " + " -> ".join(f"{v:.1f}" for v in rss) + " MB")
            if exits:
                print(daemon.text()[-3000:])
                return 1

            rng = random.Random(1)
            topics = H.ATTACKED

            async def flood(n: int) -> None:
                for i in range(n):
                    plain.put(topics[i % len(topics)].key("r1"), H.garbage(rng))
                    if i % 100 == 99:
                        await asyncio.sleep(0.01)

            await flood(1000)
            await quiet(bus)
            before = rss_mb(daemon.p.pid)
            await flood(args.garbage)
            await quiet(bus)
            after = rss_mb(daemon.p.pid)
            print(f"garbage flood: RSS {before:.1f} MB -> {after:.1f} MB after {args.garbage} payloads "
                  f"(growth {after - before:+.1f} MB); daemon alive: {daemon.alive()}")

            snap0 = await bus.query(T.MAP, timeout=3.0)
            before = rss_mb(daemon.p.pid)
            n = 4096
            for k in range(args.far):
                t = 1000.0 + 0.1 * k
                plain.put(T.ODOM.key("r1"), B.encode(m.Odom(stamp=t, x=2.0, y=2.0, theta=0.0)),
                          encoding=zenoh.Encoding(B.MSGPACK))
                plain.put(T.SCAN.key("r1"), B.encode(m.Scan(stamp=t, angle_min=-math.pi, angle_increment=2 * math.pi / n,
                                                             range_max=1000.0, ranges=[999.0] * n)),
                          encoding=zenoh.Encoding(B.MSGPACK))
                await asyncio.sleep(0.1)
            await asyncio.sleep(1.0)
            snap1 = await bus.query(T.MAP, timeout=3.0)
            after = rss_mb(daemon.p.pid)
            print(f"far readings: {args.far} scans of {n} readings at 999 m: map {_size(snap0)} -> {_size(snap1)} cells, "
                  f"RSS {before:.1f} -> {after:.1f} MB; daemon alive: {daemon.alive()}")
        finally:
            if plain is not None:
                plain.close()
            await bus.close()
            daemon.stop()
            if args.keep_log:
                Path(args.keep_log).write_text(logfile.read_text(errors="replace"))
    fleet_forged()
    return 0


def _size(snap) -> str:
    return f"{snap.width}x{snap.height}" if snap is not None else "?"


def fleet_forged(peers: int = 256, calls: int = 7) -> None:
    import numpy as np

    from navd.fleet import Peer, PassageWidth, must_yield
    from tests.unit.test_fleet_core import CFG, RES, door_world, robot
    rng = np.random.default_rng(0)
    width = PassageWidth(door_world(), RES, (0.0, 0.0), reach=CFG.narrow_width)
    me = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    forged = [Peer(f"f{k:03d}", 6.5, 3.0, math.pi, 0.3, active=True,
                   path=np.stack([np.linspace(6.5, 3.0, 256), 3.0 + 0.3 * rng.standard_normal(256)], axis=1))
              for k in range(peers)]
    took = []
    for _ in range(calls):
        t = time.perf_counter()
        must_yield(me, forged, CFG, width)
        took.append(1000 * (time.perf_counter() - t))
    took.sort()
    print(f"fleet give-way check, {peers} forged active peers with 256-point paths through a doorway: "
          f"median {took[len(took) // 2]:.1f} ms per check (min {took[0]:.1f}, max {took[-1]:.1f})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--per-topic", type=int, default=120)
    ap.add_argument("--garbage", type=int, default=10_000)
    ap.add_argument("--far", type=int, default=20, help="scans of far readings (section 3)")
    ap.add_argument("--keep-log", help="copy the daemon's log here")
    sys.exit(asyncio.run(main(ap.parse_args())))
