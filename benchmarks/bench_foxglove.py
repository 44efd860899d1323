"""What the Foxglove bridge costs, and what recordings weigh.

1. scan -> cmd_vel latency on the daemon without and with a viewer (bench_latency.py's rig: the
   daemon as a process on the 500^2 office, 10 Hz scans in real time, a goal every 4 s), the viewer
   being `navctl foxglove` as a process with a WebSocket client subscribed to every channel; and
   the CPU of that `navctl foxglove` process over the measured window.
2. Recording size per minute: `navd-sim scenario configs/scenarios/demo.toml --record` (lockstep,
   per simulated minute), and `navctl record` during the real-time run (per wall minute).
3. Replay speed: the demo recording's scan and odometry published with `--speed 0` (as fast as
   they go) and at `--speed 1`, into the bus of a running daemon.

    .venv/bin/python benchmarks/bench_foxglove.py [--duration 30] [--skip-latency]

Figures are indicative: the machine's CPU is shared.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

import bench_latency as BL  # noqa: E402  (its rig, not a copy)

from navd.bus import Bus, loopback_endpoint  # noqa: E402


def free_port() -> int:
    return int(loopback_endpoint().rsplit(":", 1)[1])


def summary(lat: list[float]) -> str:
    return f"median {statistics.median(lat):.2f}  p99 {BL.pct(lat, 0.99):.2f}  max {max(lat):.2f} ms"


class Viewer:
    """`navctl foxglove` (and optionally `navctl record`) as processes, and a WebSocket client in a
    process of its own (so that its work does not delay this process's timing of the commands)
    subscribed to every channel, counting the messages and bytes it gets."""

    def __init__(self, record: Path | None = None):
        self.record = record
        self.procs: list[subprocess.Popen] = []
        self.msgs = 0
        self.bytes = 0
        self.wall = float("nan")
        self.cpu_pct = float("nan")

    async def start(self, endpoint: str):
        port = free_port()
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.view = subprocess.Popen([sys.executable, "-m", "navd.navctl", "--connect", endpoint, "foxglove",
                                      "--port", str(port), "--duration", "600"], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(self.view)
        if self.record is not None:
            self.procs.append(subprocess.Popen([sys.executable, "-m", "navd.navctl", "--connect", endpoint, "record",
                                                "--out", str(self.record), "--force"], env=env,
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        self.client = subprocess.Popen([sys.executable, __file__, "--client", str(port)], env=env,
                                       stdout=subprocess.PIPE, text=True)
        line = await asyncio.to_thread(self.client.stdout.readline)
        if not line.startswith("connected"):
            raise RuntimeError("the WebSocket client did not connect to navctl foxglove")
        await asyncio.sleep(3.0)           # channels advertised and subscribed
        self.cpu0, self.t0 = BL.cpu_seconds(self.view.pid), time.perf_counter()
        return self.stop

    async def stop(self):
        self.cpu_pct = 100 * (BL.cpu_seconds(self.view.pid) - self.cpu0) / (time.perf_counter() - self.t0)
        self.wall = time.perf_counter() - self.t0
        self.client.send_signal(signal.SIGINT)
        out = await asyncio.to_thread(self.client.stdout.read)
        try:
            counts = json.loads(out.strip().splitlines()[-1])
            self.msgs, self.bytes = counts["msgs"], counts["bytes"]
        except (ValueError, IndexError, KeyError):
            pass
        for p in self.procs:
            p.send_signal(signal.SIGINT)          # navctl record closes its file
        for p in self.procs + [self.client]:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


async def client(port: int) -> None:
    """The viewer's stand-in: subscribe to every channel advertised, count what comes, print it."""
    import websockets
    for _ in range(300):
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.1)
    else:
        return
    print("connected", flush=True)
    counts = {"msgs": 0, "bytes": 0}
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGINT, stop.set)

    async def read():
        subscribed: set[int] = set()
        async for msg in ws:
            if isinstance(msg, str):
                j = json.loads(msg)
                if j.get("op") == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in j["channels"] if c["id"] not in subscribed]
                    subscribed.update(c["id"] for c in j["channels"])
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                counts["msgs"] += 1
                counts["bytes"] += len(msg)

    task = asyncio.create_task(read())
    await stop.wait()
    task.cancel()
    await ws.close()
    print(json.dumps(counts), flush=True)


async def latency(duration: float, tmp: Path) -> None:
    runs = []
    for label, viewer in (("no viewer", None), ("navctl foxglove + a client", Viewer()),
                          ("the same + navctl record", Viewer(record=tmp / "live.mcap"))):
        res: dict = {}
        await BL.bench(duration, 4.0, 3.0, side=viewer.start if viewer else None, result=res)
        runs.append((label, viewer, res))
    print(f"\nscan -> cmd_vel, {duration:g} s each (bench_latency.py's rig):")
    for label, viewer, res in runs:
        if not res.get("latency_ms"):
            print(f"  {label}: no figures (the daemon did not come up?)")
            continue
        line = (f"  {label:<28} {summary(res['latency_ms'])}; {res['missing']} of {res['scans']} commands missing; "
                f"daemon CPU {res['daemon_cpu_pct']:.1f} %")
        if viewer is not None:
            line += (f"; navctl foxglove CPU {viewer.cpu_pct:.1f} % of one core, the client got "
                     f"{viewer.msgs / viewer.wall:.0f} messages/s, {viewer.bytes / 1e6 / viewer.wall * 60:.1f} MB/min")
        print(line)
    rec = tmp / "live.mcap"
    if rec.exists():
        wall = runs[-1][1].wall
        print(f"  navctl record (real time, 10 Hz scans, a goal every 4 s): {rec.stat().st_size / 1e6 / wall * 60:.2f} MB "
              f"per minute ({rec.stat().st_size / 1e6:.2f} MB in {wall:.0f} s)")


def demo_recording(tmp: Path) -> Path:
    out = tmp / "demo.mcap"
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", str(ROOT / "configs/scenarios/demo.toml"),
                        "--json", "--record", str(out)], capture_output=True, text=True, cwd=str(ROOT))
    if r.returncode != 0:
        raise SystemExit(r.stderr[-2000:])
    res = json.loads(r.stdout.strip().splitlines()[-1])
    size = out.stat().st_size / 1e6
    print(f"\nrecording of the demo (lockstep): {res['outcome']}, {res['sim_time_s']:.1f} s simulated, "
          f"{size:.2f} MB = {size / res['sim_time_s'] * 60:.2f} MB per simulated minute "
          f"(wall {time.perf_counter() - t:.1f} s, daemon start-up included)")
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        s = make_reader(f).get_summary()
    per: dict[str, int] = {}
    for cid, c in s.channels.items():
        per[c.topic] = s.statistics.channel_message_counts.get(cid, 0)
    top = sorted(per.items(), key=lambda kv: -kv[1])[:6]
    print("  messages per channel (top): " + ", ".join(f"{k} {v}" for k, v in top))
    return out


async def replay_speed(rec: Path, tmp: Path) -> None:
    from navd import config as C
    from navd.foxglove_bridge import replay
    endpoint = loopback_endpoint()
    cfg = {"robot_name": "r1", "bus": {"mode": "peer", "listen": [endpoint], "connect": [], "multicast_scouting": False},
           "map": {"file": str(ROOT / "configs/maps/demo_world.yaml")}, "log": {"level": "WARNING"}}
    (tmp / "navd.toml").write_text(C.to_toml(cfg))
    proc = subprocess.Popen([sys.executable, "-m", "navd.cli", "run", "--config", str(tmp / "navd.toml")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=str(tmp))
    bus = await Bus.open("r1", mode="client", connect=[endpoint])
    try:
        alive: set[str] = set()
        bus.watch_alive(lambda n, up: (alive.add if up else alive.discard)(n))
        while not BL.NODES <= alive:
            await asyncio.sleep(0.1)
        print("\nreplay of the demo recording's scan + odom into a running daemon:")
        for speed in (0.0, 1.0):
            f = await replay(bus, "r1", rec, speed=speed, end_s=20.0 if speed else float("inf"))
            span = min(f["recorded_s"], 20.0) if speed else f["recorded_s"]
            print(f"  --speed {speed:g}: {f['sent']} messages of {span:.1f} s recorded in {f['wall_s']:.2f} s "
                  f"= {span / f['wall_s']:.1f} x real time, {f['sent'] / f['wall_s']:.0f} messages/s")
    finally:
        await bus.close()
        proc.terminate()
        proc.wait(10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds measured per latency run (default 30)")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--client", type=int, metavar="PORT", help=argparse.SUPPRESS)   # the viewer's stand-in
    a = ap.parse_args()
    if a.client:
        asyncio.run(client(a.client))
        return 0
    with tempfile.TemporaryDirectory(prefix="navd-bench-fox-") as tmp:
        tmp = Path(tmp)
        if not a.skip_latency:
            asyncio.run(latency(a.duration, tmp))
        rec = demo_recording(tmp)
        asyncio.run(replay_speed(rec, tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
