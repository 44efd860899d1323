"""scan -> cmd_vel latency over zenoh while the daemon replans on a 500^2 grid.

The daemon runs as a real process (`navd run`) on the 10 m office at 0.02 m (configs/maps/office_500.yaml,
relaxation on, as configs/scenarios/grid_500.toml). This script stands in for the drivers: a
simulated world publishes odometry and a scan at 10 Hz *real time*, applies each command as it
comes, and sends a new goal every 4 s, so the planner is replanning (15-74 ms per plan on this
grid) all the while. The latency of a scan is from just before its put to the arrival, in zenoh's
callback thread, of the cmd_vel stamped with it. Prints median, p99 and max latency, commands
missing, the plans the daemon made and its CPU use over the measured window.

    .venv/bin/python benchmarks/bench_latency.py [--duration 60] [--goal-every 4]

A/B against another revision: `git archive REV | tar -x -C DIR`, then `--daemon-src DIR` runs the
daemon from that source tree (put first on its PYTHONPATH). BENCH_DAEMON_LOG=FILE keeps the daemon's log.

`--floor` runs the same rig against an echo process instead of the daemon: a navd.bus session in
peer mode that answers each scan with a CmdVel stamped with it, from its asyncio loop, doing nothing
else. That is the floor of this figure on this machine (two processes, zenoh both ways, a loop
wake-up, 10 Hz cadence): what the daemon adds is its latency minus the floor's. `--floor callback`
answers in zenoh's receive thread instead (no loop wake-up). `--rounds N` alternates the daemon and
the floor N times and prints a line per round.

Figures are indicative: the machine's CPU is shared.
"""
from __future__ import annotations

import argparse
import asyncio
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from navd import config as C
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.grid import load_map_yaml
from services.sim.service import WorldSpec, build_world

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "configs" / "maps" / "office_500.yaml"
GOALS = [(8.5, 8.8), (1.5, 8.5), (8.5, 1.5), (1.0, 1.5), (5.0, 8.5), (5.0, 1.5), (7.5, 5.0), (2.5, 5.0)]
NODES = {"navigator", "planner", "mapper", "avoider"}
PLAN_WINDOW_S = 0.3


def _env(daemon_src: str | None) -> dict:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if daemon_src:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(Path(daemon_src).resolve()), env.get("PYTHONPATH")) if p)
    return env


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


async def echo(endpoint: str, robot: str = "r1", in_callback: bool = False) -> None:
    """The floor's stand-in for the daemon (`--echo`): each scan answered at once, nothing else;
    from the loop as the daemon does, or (`in_callback`) in zenoh's receive thread."""
    bus = await Bus.open(robot, mode="peer", listen=[endpoint], connect=[])
    try:
        bus.subscribe(T.ODOM, first=True)            # received and queued as the daemon's avoider does
        cmd = bus.publisher(T.CMD_VEL)
        for node in NODES:
            bus.declare_alive(node)
        if in_callback:
            dec = msgspec.msgpack.Decoder(m.Scan)
            bus.session.declare_subscriber(
                T.SCAN.key(robot), lambda s: cmd.put(m.CmdVel(stamp=dec.decode(s.payload.to_bytes()).stamp,
                                                              v=0.0, w=0.0)))
            await asyncio.Event().wait()             # until terminated
        async for scan in bus.subscribe(T.SCAN, first=True):
            cmd.put(m.CmdVel(stamp=scan.stamp, v=0.0, w=0.0))
    finally:
        await bus.close()


async def bench(duration: float, goal_every: float, warmup: float, daemon_src: str | None = None,
                side=None, result: dict | None = None, prepare=None, floor: str | None = None) -> int:
    """`side(endpoint)`, if given, is called once the daemon is up (e.g. to start a viewer) and
    returns a callable that ends it; `result` receives the latencies (ms) and the daemon's CPU %.
    `prepare(tmp) -> (daemon config overrides, the drivers' zenoh config extra)`: e.g. a users
    file and [bus.auth] + [bus.acl] (benchmarks/bench_auth.py)."""
    endpoint = loopback_endpoint()
    with tempfile.TemporaryDirectory(prefix="navd-bench-") as tmp:
        cfg = {"robot_name": "r1",
               "bus": {"mode": "peer", "listen": [endpoint], "connect": [], "multicast_scouting": False},
               "map": {"file": str(MAP)},
               "mapper": {"threshold": 7.0, "ageing": 0.14},
               "monitor": {"scan_timeout_s": 2.0},
               "log": {"level": "INFO"}}
        overrides, client_extra = prepare(Path(tmp)) if prepare else ({}, None)
        cfg = C.deep_merge(cfg, overrides)
        (Path(tmp) / "navd.toml").write_text(C.to_toml(cfg))
        log_path = Path(os.environ.get("BENCH_DAEMON_LOG") or Path(tmp) / "navd.log")
        with open(log_path, "w") as logf:
            argv = [sys.executable, str(Path(__file__).resolve()), "--echo", endpoint, "--floor", floor] if floor else \
                [sys.executable, "-m", "navd.cli", "run", "--config", str(Path(tmp) / "navd.toml")]
            proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, cwd=tmp,
                                    env=_env(None if floor else daemon_src))
            try:
                return await _drive(endpoint, proc, log_path, duration, goal_every, warmup,
                                    None if floor else daemon_src, side, result, client_extra, floor)
            finally:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)


async def _drive(endpoint: str, proc, log_path: Path, duration: float, goal_every: float, warmup: float,
                 daemon_src: str | None, side=None, result: dict | None = None,
                 client_extra: dict | None = None, floor: str | None = None) -> int:
    grid = load_map_yaml(MAP)
    world = build_world(WorldSpec(occupied=grid.occupied(), resolution=grid.resolution, origin=grid.origin,
                                  start=(1.0, 1.5, 0.0), seed=1))
    angles = world.laser_angles("r1")
    bus = await _open_retrying(endpoint, client_extra, proc) if client_extra is not None else \
        await Bus.open("r1", mode="peer", connect=[endpoint])
    if bus is None:
        print("the daemon did not come up:\n" + log_path.read_text()[-2000:], file=sys.stderr)
        return 1
    try:
        alive: set[str] = set()
        bus.watch_alive(lambda node, up: (alive.add if up else alive.discard)(node))
        end = time.monotonic() + 180
        while not NODES <= alive:
            if proc.poll() is not None or time.monotonic() > end:
                print("the daemon did not come up:\n" + log_path.read_text()[-2000:], file=sys.stderr)
                return 1
            await asyncio.sleep(0.1)
        end_side = await side(endpoint) if side is not None else None

        sent: dict[float, float] = {}          # scan stamp -> perf_counter just before its put
        got: dict[float, float] = {}           # scan stamp -> perf_counter at the command's arrival
        last_cmd = [0.0, 0.0]
        lock = threading.Lock()
        dec = msgspec.msgpack.Decoder(m.CmdVel)

        def on_cmd(sample) -> None:          # zenoh's thread: no event-loop delay in the figure
            now = time.perf_counter()
            c = dec.decode(sample.payload.to_bytes())
            with lock:
                got.setdefault(c.stamp, now)
                last_cmd[:] = [c.v, c.w]

        # indirect=False: on_cmd runs on zenoh's receive thread itself, as the command arrives, not
        # after a hand-over to a second Python thread (which would add its wake-up to every figure)
        sub = bus.session.declare_subscriber(T.CMD_VEL.key("r1"), zenoh.handlers.Callback(on_cmd, indirect=False))
        odom_pub, scan_pub = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
        paths = bus.subscribe(T.PATH)
        period = 0.1
        steps = int(round((warmup + duration) / period))
        measure_from = int(round(warmup / period))
        cpu0 = wall0 = None
        next_goal = warmup
        gi = 0
        goal_times: list[float] = []           # world time of each goal sent (the planner busy after it)
        t_next = time.perf_counter()
        for k in range(steps):
            if k == measure_from:
                cpu0, wall0 = cpu_seconds(proc.pid), time.perf_counter()
                paths.drain()
            t = world.time
            if k >= measure_from and t >= next_goal - 1e-9:
                gx, gy = GOALS[gi % len(GOALS)]
                gi += 1
                bus.publish(T.GOAL, m.Goal(id=f"g{gi}", x=gx, y=gy))
                goal_times.append(t)
                next_goal += goal_every
            pose, v, w = world.odom("r1")
            odom = m.Odom(stamp=t, x=pose.x, y=pose.y, theta=pose.theta, v=v, w=w)
            ranges = world.scan("r1")
            scan = m.Scan(stamp=t, angle_min=float(angles[0]), angle_increment=float(angles[1] - angles[0]),
                          range_max=8.0, ranges=ranges.tolist())
            odom_pub.put(odom)
            sent[t] = time.perf_counter()
            scan_pub.put(scan)
            t_next += period
            await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
            with lock:
                cv, cw = last_cmd
            world.set_command("r1", cv, cw)
            world.step(period / 2)
            world.step(period / 2)
            if proc.poll() is not None:
                print("the daemon exited:\n" + log_path.read_text()[-2000:], file=sys.stderr)
                return 1
        await asyncio.sleep(1.0)               # the last commands
        cpu = cpu_seconds(proc.pid) - cpu0
        wall = time.perf_counter() - wall0
        plans = paths.drain()
        sub.undeclare()
        if end_side is not None:
            await end_side()
    finally:
        await bus.close()

    stamps = sorted(sent)[measure_from:]
    lat = [1e3 * (got[s] - sent[s]) for s in stamps if s in got]
    missing = sum(1 for s in stamps if s not in got)
    if result is not None:
        result.update(latency_ms=lat, missing=missing, daemon_cpu_pct=100 * cpu / wall, scans=len(stamps))
    text = log_path.read_text(errors="replace")
    plan_ms = [float(x) for x in re.findall(r"plan \S+ for \S+: \S+ in ([0-9.]+) ms", text)]
    if floor:
        print(f"scan -> cmd_vel over zenoh, the FLOOR: an echo process (navd.bus, no daemon) answers each scan "
              f"{'in zenoh' + chr(39) + 's receive thread' if floor == 'callback' else 'from its loop'}, "
              f"scans at 10 Hz real time, {duration:g} s measured (indicative: shared CPU)")
    else:
        print(f"scan -> cmd_vel over zenoh, daemon on a 500x500 grid ({MAP.name}), scans at 10 Hz real time, "
              f"a new goal every {goal_every:g} s, {duration:g} s measured (indicative: shared CPU)")
    print(f"  scans {len(stamps)}  commands missing {missing}")
    if lat:
        print(f"  latency ms: median {statistics.median(lat):.2f}  p99 {pct(lat, 0.99):.2f}  max {max(lat):.2f}")
        if goal_times and not floor:
            # the scans of the PLAN_WINDOW_S after each goal (its plan running in the planner's thread)
            # against the rest: where the tail comes from
            near = [1e3 * (got[s] - sent[s]) for s in stamps if s in got
                    and any(0.0 <= s - g < PLAN_WINDOW_S for g in goal_times)]
            rest = [1e3 * (got[s] - sent[s]) for s in stamps if s in got
                    and not any(0.0 <= s - g < PLAN_WINDOW_S for g in goal_times)]
            if near and rest:
                print(f"    the {len(near)} scans within {PLAN_WINDOW_S:g} s of a new goal: median "
                      f"{statistics.median(near):.2f}  max {max(near):.2f};  the other {len(rest)}: median "
                      f"{statistics.median(rest):.2f}  p99 {pct(rest, 0.99):.2f}  max {max(rest):.2f}")
    if not floor:
        print(f"  plans published {len(plans)} (ok {sum(p.status == 'ok' for p in plans)}); "
              f"plan time in the daemon ms: median {statistics.median(plan_ms) if plan_ms else float('nan'):.1f}  "
              f"max {max(plan_ms) if plan_ms else float('nan'):.1f}")
    print(f"  {'echo' if floor else 'daemon'} CPU {100 * cpu / wall:.1f} % of one core"
          + (f"  (daemon from {daemon_src})" if daemon_src else ""))
    return 0


async def _open_retrying(endpoint: str, extra: dict, proc) -> Bus | None:
    """A client with credentials: its open fails at once until the daemon listens (after its warm-up)."""
    end = time.monotonic() + 180
    while time.monotonic() < end and proc.poll() is None:
        try:
            return await Bus.open("r1", mode="client", connect=[endpoint], extra=extra)
        except zenoh.ZError:
            await asyncio.sleep(0.2)
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds measured (default 60)")
    ap.add_argument("--goal-every", type=float, default=4.0, help="seconds between goals (default 4)")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds of scans before measuring (default 3)")
    ap.add_argument("--daemon-src", default=None, help="run the daemon from this source tree (A/B runs)")
    ap.add_argument("--floor", nargs="?", const="loop", choices=("loop", "callback"), default=None,
                    help="measure the floor instead: an echo process in the daemon's place, answering "
                         "from its loop (default) or in zenoh's callback")
    ap.add_argument("--rounds", type=int, default=0,
                    help="alternate the daemon and the floor this many times, a summary line per round")
    ap.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)   # the floor's echo process
    a = ap.parse_args()
    if a.echo:
        asyncio.run(echo(a.echo, in_callback=a.floor == "callback"))
        return 0
    if not (0 < a.duration <= 600 and a.goal_every > 0 and a.warmup >= 0 and 0 <= a.rounds <= 20):
        ap.error("need 0 < duration <= 600, goal-every > 0, warmup >= 0, 0 <= rounds <= 20")
    if a.daemon_src and not (Path(a.daemon_src) / "navd" / "app.py").is_file():
        ap.error(f"--daemon-src {a.daemon_src}: no navd/app.py there")
    if not a.rounds:
        return asyncio.run(bench(a.duration, a.goal_every, a.warmup, a.daemon_src, floor=a.floor))
    rows: list[tuple[str, dict]] = []
    for _ in range(a.rounds):
        for floor in (None, a.floor or "loop"):
            res: dict = {}
            if asyncio.run(bench(a.duration, a.goal_every, a.warmup, a.daemon_src, result=res, floor=floor)):
                return 1
            rows.append(("floor" if floor else "daemon", res))
    print(f"\n{a.rounds} alternating rounds of {a.duration:g} s (latency ms):")
    for name, res in rows:
        lat = res["latency_ms"]
        print(f"  {name:6s}  median {statistics.median(lat):.2f}  p99 {pct(lat, 0.99):.2f}  max {max(lat):.2f}"
              f"  missing {res['missing']}")
    for name in ("daemon", "floor"):
        meds = [statistics.median(r["latency_ms"]) for n, r in rows if n == name]
        p99s = [pct(r["latency_ms"], 0.99) for n, r in rows if n == name]
        print(f"  {name:6s}  over the rounds: median {min(meds):.2f}-{max(meds):.2f}  p99 {min(p99s):.2f}-{max(p99s):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
