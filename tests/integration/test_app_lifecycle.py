"""The daemon's task tree: ordered start, clean shutdown with a stop command, crash -> non-zero exit."""
from __future__ import annotations

import asyncio
import signal
import subprocess
import sys

import pytest

from navd import app
from navd import config as C
from navd import topics as T
from navd.bus import Bus
from navd.nodes.mapper_node import MapperNode
from tests.conftest import ROOT, free_port
from tests.integration.rig import DAEMON_NODES, start_daemon, wait_alive

pytestmark = pytest.mark.timeout(120)


def _cfg(ep: str) -> C.Config:
    return C.from_dict({"bus": {"listen": [ep]}, "map": {"file": str(ROOT / "configs" / "maps" / "open_room.yaml")}})


async def test_a_crashing_node_ends_the_daemon_nonzero_after_a_stop_command(monkeypatch):
    ep = f"tcp/127.0.0.1:{free_port()}"
    crash = asyncio.Event()

    async def crashing_run(self, started):
        started.set()
        await crash.wait()
        raise RuntimeError("mapper exploded")

    monkeypatch.setattr(MapperNode, "run", crashing_run)
    daemon = asyncio.create_task(app.run(_cfg(ep)))
    watcher = await Bus.open("r1", mode="peer", connect=[ep])
    try:
        await wait_alive(watcher, {"navigator", "planner", "avoider"})
        cmds = watcher.subscribe(T.CMD_VEL)
        await asyncio.sleep(0.3)
        crash.set()
        status = await asyncio.wait_for(daemon, 30)
        assert status == 1
        stop = await cmds.next(timeout=5)
        assert stop.v == 0.0 and stop.w == 0.0
    finally:
        if not daemon.done():
            daemon.cancel()
        await watcher.close()


async def test_a_second_daemon_for_the_same_robot_does_not_start(monkeypatch, caplog):
    """Two daemons of one robot name on one network would both command the robot and answer every
    goal: the second refuses (exit 2) once the first's token has outlived a dying daemon's lease."""
    monkeypatch.setattr(app, "OTHER_DAEMON_LEASE_S", 1.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop = asyncio.Event()
    first = asyncio.create_task(app.run(_cfg(ep), stop))
    watcher = await Bus.open("r1", mode="peer", connect=[ep])
    try:
        await wait_alive(watcher, DAEMON_NODES)
        cfg2 = C.from_dict({"bus": {"listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": [ep]},
                            "map": {"file": str(ROOT / "configs" / "maps" / "open_room.yaml")}})
        status = await asyncio.wait_for(app.run(cfg2), 60)
        assert status == 2
        assert "another navd daemon is running for robot r1" in caplog.text
        assert not first.done()                                    # the first one goes on
        other = await Bus.open("r2", mode="peer", connect=[ep])
        try:
            assert await app._another_daemon(other, "r2") is None      # another robot's name: no conflict
        finally:
            await other.close()
    finally:
        stop.set()                   # a clean stop: a task merely cancelled leaves its session open
        try:
            await asyncio.wait_for(first, 30)
        finally:
            await watcher.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
async def test_sigterm_or_sighup_is_a_clean_exit_with_a_stop_command(tmp_path, sig):
    daemon, ep = start_daemon(tmp_path)
    bus = await Bus.open("r1", mode="peer", connect=[ep])
    try:
        await wait_alive(bus, DAEMON_NODES, proc=daemon)
        cmds = bus.subscribe(T.CMD_VEL)
        seen = []
        bus.watch_alive(lambda node, up: seen.append((node, up)))
        await asyncio.sleep(0.3)
        daemon.p.send_signal(sig)
        rc = await asyncio.to_thread(daemon.p.wait, 20)
        assert rc == 0, daemon.text()[-2000:]
        stop = await cmds.next(timeout=5)
        assert stop.v == 0.0 and stop.w == 0.0
        await asyncio.sleep(0.3)
        assert ("navigator", False) in seen
        assert "navd ready" in daemon.text() and "shutting down" in daemon.text()
    finally:
        daemon.stop()
        await bus.close()


def test_systemd_notify_ready(tmp_path):
    """Type=notify: READY=1 arrives on NOTIFY_SOCKET once every node has started."""
    import os
    import socket
    sock_path = tmp_path / "notify.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(sock_path))
    s.settimeout(90)
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = tmp_path / "c.toml"
    cfg.write_text(C.to_toml({"bus": {"listen": [ep]}, "map": {"file": str(ROOT / "configs" / "maps" / "open_room.yaml")}}))
    p = subprocess.Popen([sys.executable, "-m", "navd.cli", "run", "--config", str(cfg)],
                         env={**os.environ, "NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "2000000"},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        msgs = [s.recv(100).decode()]
        while "WATCHDOG=1" not in msgs:
            msgs.append(s.recv(100).decode())
        assert msgs[0] == "READY=1"
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == 0
        while "STOPPING=1" not in msgs:
            msgs.append(s.recv(100).decode())
    finally:
        if p.poll() is None:
            p.kill()
        s.close()
