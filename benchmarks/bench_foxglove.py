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
    """`navctl foxglove` (and optionally `navctl record`) as processes, a WebSocket client subscribed
    to every channel; counts the messages and bytes the client gets."""

    def __init__(self, record: Path | None = None):
        self.record = record
        self.procs: list[subprocess.Popen] = []
        self.msgs = 0
        self.bytes = 0
        self.cpu0 = 0.0
        self.t0 = 0.0
        self._task = None
        self.cpu_pct = float("nan")

    async def start(self, endpoint: str):
        import websockets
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
        for _ in range(300):
            try:
                self.ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                                   max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            raise RuntimeError("navctl foxglove did not start")
        self._task = asyncio.create_task(self._read())
        await asyncio.sleep(3.0)           # channels advertised and subscribed
        self.cpu0, self.t0 = BL.cpu_seconds(self.view.pid), time.perf_counter()
        return self.stop

    async def _read(self):
        subscribed: set[int] = set()
        sid = 0
        async for msg in self.ws:
            if isinstance(msg, str):
                j = json.loads(msg)
                if j.get("op") == "advertise":
                    subs = []
                    for c in j["channels"]:
                        if c["id"] not in subscribed:
                            subscribed.add(c["id"])
                            sid += 1
                            subs.append({"id": sid, "channelId": c["id"]})
                    if subs:
                        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                self.msgs += 1
                self.bytes += len(msg)

    async def stop(self):
        self.cpu_pct = 100 * (BL.cpu_seconds(self.view.pid) - self.cpu0) / (time.perf_counter() - self.t0)
        self.wall = time.perf_counter() - self.t0
        self._task.cancel()
        await self.ws.close()
        for p in self.procs:
            p.send_signal(2)          # SIGINT: navctl record closes its file
        for p in self.procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


async def latency(duration: float, tmp: Path) -> None:
    base: dict = {}
    await BL.bench(duration, 4.0, 3.0, result=base)
    viewer = Viewer(record=tmp / "live.mcap")
    withv: dict = {}
    await BL.bench(duration, 4.0, 3.0, side=viewer.start, result=withv)
    print(f"\nscan -> cmd_vel, {duration:g} s each (bench_latency.py's rig):")
    if base.get("latency_ms"):
        print(f"  no viewer:                    {summary(base['latency_ms'])}; daemon CPU {base['daemon_cpu_pct']:.1f} %")
    if withv.get("latency_ms"):
        print(f"  navctl foxglove + a client + navctl record: {summary(withv['latency_ms'])}; "
              f"daemon CPU {withv['daemon_cpu_pct']:.1f} %")
    print(f"  navctl foxglove CPU {viewer.cpu_pct:.1f} % of one core; the client got {viewer.msgs} messages, "
          f"{viewer.bytes / 1e6 / viewer.wall * 60:.1f} MB per minute")
    rec = tmp / "live.mcap"
    if rec.exists():
        print(f"  navctl record (real time, 10 Hz scans): {rec.stat().st_size / 1e6 / viewer.wall * 60:.2f} MB per minute "
              f"({rec.stat().st_size / 1e6:.2f} MB in {viewer.wall:.0f} s)")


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
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="navd-bench-fox-") as tmp:
        tmp = Path(tmp)
        if not a.skip_latency:
            asyncio.run(latency(a.duration, tmp))
        rec = demo_recording(tmp)
        asyncio.run(replay_speed(rec, tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
