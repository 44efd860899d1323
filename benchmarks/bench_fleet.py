"""A fleet on one router: per-daemon CPU, bus traffic through the router, scan -> cmd_vel latency,
for 1, 3 and 10 robots.

Each size runs the first N robots of configs/scenarios/fleet_ten_20x20.toml (the 20 m x 20 m site
of four rooms and four doorways) as a fleet run: `navd router` (counting every navd/** sample
that reaches it), one `navd run` process per robot (a client of the router, [fleet] enabled), and
the simulator hosting every robot, in *real time* at 10 Hz (`--speed-up 1`, so the daemons work as
on robots: nobody waits for anybody), for `--duration` simulated seconds from the goals. Measured
over that window, after the daemons are up:

- per-daemon CPU: utime + stime from /proc over the window, as % of one core (median and max);
- router traffic: the router's own running counts (messages/s and bytes/s through it, and the
  biggest topics);
- scan -> cmd_vel: from just after the simulator's put of a scan to the arrival, in zenoh's
  callback thread of the simulator's session, of the cmd_vel stamped with it (median, p99, max
  over all robots), and commands missing.

    .venv/bin/python benchmarks/bench_fleet.py [--sizes 1,3,10] [--duration 40] [--json]

CPU is shared (2 cores, other jobs): 10 daemon processes on 2 cores is the point of the 10-robot
figure, and its latency tail is the machine's, not navd's alone. Figures are indicative.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navd import topics as T  # noqa: E402
from navd.bus import decode  # noqa: E402
from services.sim import fleet as F  # noqa: E402
from services.sim import scenario as S  # noqa: E402

SCENARIO = S.SCENARIOS / "fleet_ten_20x20.toml"


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


async def one(n: int, duration: float) -> dict:
    fs = S.load_scenario(SCENARIO)
    fs = replace(fs, robots=fs.robots[:n], base=replace(fs.base, time_limit=duration))
    fs = replace(fs, robots=tuple((name, replace(sc, time_limit=duration)) for name, sc in fs.robots))
    sent: dict[tuple[str, float], float] = {}
    lat: list[float] = []
    cmds = [0]
    lock = threading.Lock()
    window: dict = {}

    def on_start(bus, sim, procs, counts_file):
        def on_scan(robot: str, stamp: float) -> None:
            with lock:
                sent[(robot, round(stamp, 6))] = time.monotonic()

        def on_cmd(sample) -> None:          # zenoh thread
            now = time.monotonic()
            robot = str(sample.key_expr).split("/")[1]
            try:
                c = decode(T.CMD_VEL, sample.payload.to_bytes())
            except Exception:
                return
            with lock:
                t0 = sent.pop((robot, round(c.stamp, 6)), None)
                if t0 is not None:
                    lat.append(now - t0)
                    cmds[0] += 1

        sim.on_scan = on_scan
        window["sub"] = bus.session.declare_subscriber(T.fleet_pattern(T.CMD_VEL), on_cmd)
        window["counts"] = counts_file
        window["t0"] = time.time()
        window["c0"] = _read(counts_file)

    res = await F.run_fleet(fs, lockstep=False, speedup=1.0, count_traffic=True, on_start=on_start)
    c1 = res.router_stats or {}
    c0 = window.get("c0") or {"messages": 0, "bytes": 0, "time": window.get("t0", 0.0), "by_topic": {}}
    dt = max(1e-9, (c1.get("time", time.time()) - c0.get("time", window["t0"])))
    scans = res.drive_wall_s * 10 * n
    cpu = {k: v / res.drive_wall_s * 100 for k, v in res.daemon_cpu_s.items()}
    topics = {}
    for k, v in c1.get("by_topic", {}).items():
        b0 = c0.get("by_topic", {}).get(k, {"messages": 0, "bytes": 0})
        topics[k] = {"msg_s": (v["messages"] - b0["messages"]) / dt, "B_s": (v["bytes"] - b0["bytes"]) / dt}
    top = sorted(topics.items(), key=lambda kv: -kv[1]["B_s"])[:5]
    return {
        "robots": n, "window_s": round(res.drive_wall_s, 1), "outcomes": {k: r.outcome for k, r in res.robots.items()},
        "daemon_cpu_pct_median": round(statistics.median(cpu.values()), 1),
        "daemon_cpu_pct_max": round(max(cpu.values()), 1),
        "router_msg_s": round((c1.get("messages", 0) - c0["messages"]) / dt, 1),
        "router_kB_s": round((c1.get("bytes", 0) - c0["bytes"]) / dt / 1e3, 1),
        "router_top_topics_kB_s": {k: round(v["B_s"] / 1e3, 1) for k, v in top},
        "scan_to_cmd_ms_median": round(pct(lat, 0.5) * 1e3, 2),
        "scan_to_cmd_ms_p99": round(pct(lat, 0.99) * 1e3, 2),
        "scan_to_cmd_ms_max": round(max(lat) * 1e3, 2) if lat else None,
        "commands": cmds[0], "commands_missing": max(0, int(round(scans)) - cmds[0]),
        "collisions": sum(r.collisions for r in res.robots.values()),
    }


def _read(path) -> dict | None:
    if path is None:
        return None
    for _ in range(30):
        try:
            return json.loads(Path(path).read_text())
        except (OSError, ValueError):
            time.sleep(0.1)
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,3,10")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated (= wall) seconds per size")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = []
    for n in [int(x) for x in args.sizes.split(",")]:
        r = asyncio.run(one(n, args.duration))
        out.append(r)
        if not args.json:
            print(f"{n:>2} robots, {r['window_s']} s: daemon CPU median {r['daemon_cpu_pct_median']} % "
                  f"(max {r['daemon_cpu_pct_max']} %) of a core; router {r['router_msg_s']} msg/s, "
                  f"{r['router_kB_s']} kB/s (top: {r['router_top_topics_kB_s']}); scan->cmd_vel median "
                  f"{r['scan_to_cmd_ms_median']} ms, p99 {r['scan_to_cmd_ms_p99']} ms, max {r['scan_to_cmd_ms_max']} ms; "
                  f"{r['commands']} commands, {r['commands_missing']} missing; collisions {r['collisions']}",
                  flush=True)
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
