"""A daemon and a simulator as separate processes on a private loopback zenoh network."""
from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from navd import config as C
from navd.bus import Bus
from tests.conftest import ROOT, free_port

MAPS = ROOT / "configs" / "maps"


def write_config(tmp: Path, endpoint: str, **overrides) -> Path:
    base = {"robot_name": "r1",
            "bus": {"mode": "peer", "listen": [endpoint], "connect": [], "multicast_scouting": False},
            "map": {"file": str(MAPS / "open_room.yaml")},
            "mapper": {"threshold": 7.0, "ageing": 0.14},
            "monitor": {"scan_timeout_s": 1.0, "state_rate_hz": 5.0}}
    path = tmp / "navd.toml"
    path.write_text(C.to_toml(C.deep_merge(base, overrides)))
    return path


class Proc:
    def __init__(self, args: list[str], log: Path):
        self.log = log
        self._f = open(log, "w")
        self.p = subprocess.Popen([sys.executable, *args], stdout=self._f, stderr=subprocess.STDOUT,
                                  cwd=str(ROOT), env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def alive(self) -> bool:
        return self.p.poll() is None

    def kill(self) -> None:
        if self.alive():
            self.p.kill()
            self.p.wait(5)

    def stop(self, timeout: float = 10.0) -> int:
        if self.alive():
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._f.close()
        return self.p.returncode

    def text(self) -> str:
        self._f.flush()
        return self.log.read_text(errors="replace")


def start_daemon(tmp: Path, **overrides) -> tuple[Proc, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = write_config(tmp, endpoint, **overrides)
    return Proc(["-m", "navd.cli", "run", "--config", str(cfg)], tmp / "navd.log"), endpoint


def start_sim(tmp: Path, endpoint: str, *extra: str, name: str = "sim") -> Proc:
    return Proc(["-m", "services.sim.cli", "serve", "--world", str(MAPS / "open_room.yaml"),
                 "--connect", endpoint, *extra], tmp / f"{name}.log")


async def wait_alive(bus: Bus, nodes: set[str], timeout: float = 90.0, proc: Proc | None = None) -> None:
    alive: set[str] = set()
    bus.watch_alive(lambda node, up: (alive.add if up else alive.discard)(node))
    end = time.monotonic() + timeout
    while not nodes <= alive:
        if proc is not None and not proc.alive():
            raise AssertionError(f"process exited early:\n{proc.text()[-3000:]}")
        if time.monotonic() > end:
            raise AssertionError(f"not alive within {timeout} s: {nodes - alive}")
        await asyncio.sleep(0.1)


async def wait_state(sub, pred, timeout: float, what: str = "state"):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        try:
            st = await sub.next(timeout=max(0.05, end - time.monotonic()))
        except TimeoutError:
            break
        last = st
        if pred(st):
            return st
    raise AssertionError(f"no {what} within {timeout} s; last state: {last}")


DAEMON_NODES = {"navigator", "planner", "mapper", "avoider"}


@contextlib.asynccontextmanager
async def daemon_rig(tmp: Path, nodes: set[str] = frozenset(), **overrides):
    """A daemon process with its nodes (and `nodes`) alive, and a peer session connected to it.
    Yields (endpoint, bus, procs): procs[0] is the daemon; processes a test appends are stopped
    too, newest first, with the session closed before them."""
    daemon, ep = start_daemon(tmp, **overrides)
    bus = await Bus.open("r1", mode="peer", connect=[ep])
    procs = [daemon]
    try:
        await wait_alive(bus, DAEMON_NODES | set(nodes), proc=daemon)
        yield ep, bus, procs
    finally:
        await bus.close()
        for p in reversed(procs):
            p.stop()
