"""What authentication + access control cost on scan -> cmd_vel latency.

benchmarks/bench_latency.py's run (the daemon as a real process replanning on the 500^2 office,
scans at 10 Hz real time, a new goal every 4 s), twice: without [bus.auth]/[bus.acl], then with a
users file and the roles on (the drivers' stand-in logs in as a devices user and its goals come
through the same login, which holds both the devices and the operators role). In both runs the
stand-in is a zenoh client of the daemon (bench_latency.py alone uses a peer). Prints each run's
median / p99 / max latency; the ACL is checked by zenoh on every sample that crosses the daemon.

First, without the daemon's work in the way: a scan-sized put from a client, answered at once by a
session holding the same access_control (and usrpwd) as the daemon's, round trip, 1 400 samples.

    .venv/bin/python benchmarks/bench_auth.py [--duration 30] [--goal-every 4] [--rounds 1] [--raw-only]

Figures are indicative: the machine's CPU is shared; compare the two lines of one run.
"""
from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_latency  # noqa: E402

from navd.bus import client_auth  # noqa: E402


def with_auth(tmp: Path) -> tuple[dict, dict]:
    (tmp / "users.txt").write_text("bench:bench-secret\nviewer:viewer-secret\n")
    (tmp / "bench.pw").write_text("bench-secret\n")
    overrides = {"bus": {"auth": {"users_file": "users.txt"},
                         "acl": {"enabled": True, "operators": ["bench"], "devices": ["bench"],
                                 "viewers": ["viewer"]}}}
    return overrides, client_auth("bench", str(tmp / "bench.pw"))


def raw_round_trip(on: bool, n: int = 1500) -> tuple[float, float]:
    """Median and p99 (ms) of client put scan -> the hub's callback puts cmd_vel -> client callback."""
    import statistics
    import tempfile
    import threading
    import time

    import zenoh

    from navd import acl
    from navd.bus import loopback_endpoint, zenoh_config

    with tempfile.TemporaryDirectory(prefix="navd-bench-auth-") as tmp:
        users = Path(tmp) / "users.txt"
        users.write_text("bench:bench-secret\n")
        ep = loopback_endpoint()
        hub_extra = {"transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}},
                     "access_control": acl.access_control("r1", {"operators": ["bench"], "devices": ["bench"]}, {})}
        hub = zenoh.open(zenoh_config("peer", [ep], [], extra=hub_extra if on else None))
        cmd = hub.declare_publisher("navd/r1/cmd_vel")
        hub.declare_subscriber("navd/r1/scan", lambda smp: cmd.put(smp.payload.to_bytes()[:24]))
        cli_extra = {"transport": {"auth": {"usrpwd": {"user": "bench", "password": "bench-secret"}}}}
        client = zenoh.open(zenoh_config("client", [], [ep], extra=cli_extra if on else None))
        got = threading.Event()
        client.declare_subscriber("navd/r1/cmd_vel", lambda smp: got.set())
        scan = client.declare_publisher("navd/r1/scan")
        time.sleep(0.5)
        lat = []
        payload = b"\0" * 1500                      # a 361-reading scan's size in msgpack
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            scan.put(payload)
            got.wait(1.0)
            lat.append(1e3 * (time.perf_counter() - t0))
        client.close()
        hub.close()
    lat = sorted(lat[100:])
    return statistics.median(lat), lat[int(0.99 * (len(lat) - 1))]


def without_auth(tmp: Path) -> tuple[dict, dict]:
    return {}, {}        # the same client session as with auth, without a login


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds measured per run (default 30)")
    ap.add_argument("--goal-every", type=float, default=4.0, help="seconds between goals (default 4)")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds of scans before measuring (default 3)")
    ap.add_argument("--rounds", type=int, default=1, help="alternate off/on this many times (the shared CPU drifts)")
    ap.add_argument("--raw-only", action="store_true", help="only the round trip through a bare session")
    a = ap.parse_args()
    if not (0 < a.duration <= 600 and a.goal_every > 0 and a.warmup >= 0):
        ap.error("need 0 < duration <= 600, goal-every > 0, warmup >= 0")
    print("zenoh round trip client -> hub session -> client, 1.5 kB scan / 24 B command, 1400 samples:")
    for on in (False, True, False, True):
        med, p99 = raw_round_trip(on)
        print(f"  {('with usrpwd + ACL' if on else 'without'):17}  median {med:.3f} ms  p99 {p99:.3f} ms",
              flush=True)
    if a.raw_only:
        return 0
    runs = [(r, label, prepare) for r in range(max(1, a.rounds))
            for label, prepare in (("without auth + ACL", without_auth), ("with usrpwd + ACL", with_auth))]
    for r, label, prepare in runs:
        print(f"== round {r + 1}: {label}", flush=True)
        status = asyncio.run(bench_latency.bench(a.duration, a.goal_every, a.warmup, prepare=prepare))
        if status:
            return status
    return 0


if __name__ == "__main__":
    sys.exit(main())
