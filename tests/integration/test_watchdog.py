"""The systemd watchdog is pinged only while scans flow: the real daemon, a notify socket standing in
for systemd, a client publishing scans."""
from __future__ import annotations

import asyncio
import socket

import pytest

from navd import app
from navd import config as C
from navd import messages as m
from navd import topics as T
from navd.bus import Bus
from tests.conftest import ROOT, free_port

pytestmark = pytest.mark.timeout(120)


async def test_watchdog_follows_the_scans(tmp_path, monkeypatch):
    sock_path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", str(sock_path))
    monkeypatch.setenv("WATCHDOG_USEC", "100000")          # a ping every 50 ms while healthy
    monkeypatch.setattr(app, "WATCHDOG_START_GRACE_S", 1.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "navd.toml").write_text(C.to_toml({
        "bus": {"listen": [ep]}, "map": {"file": str(ROOT / "configs" / "maps" / "open_room.yaml")},
        "monitor": {"scan_timeout_s": 0.5}}))              # stale after max(2 s, 2 x 0.5 s)
    stop = asyncio.Event()
    daemon = asyncio.create_task(app.run(C.load(tmp_path / "navd.toml"), stop))
    loop = asyncio.get_running_loop()
    seen: list[str] = []

    async def messages(for_s: float) -> list[str]:
        out = []
        end = loop.time() + for_s
        while loop.time() < end:
            try:
                out.append(sock.recv(256).decode())
            except BlockingIOError:
                await asyncio.sleep(0.01)
        seen.extend(out)
        return out

    client = None
    try:
        for _ in range(600):
            got = await messages(0.1)
            if "READY=1" in got:
                break
            assert not daemon.done(), daemon.result()
        assert "READY=1" in seen
        await messages(3.5)                                # the start-up grace passes without a scan
        assert "WATCHDOG=1" not in await messages(1.0), "pinged with no scan at all"
        client = await Bus.open("r1", mode="client", connect=[ep])
        scan = m.Scan(stamp=1.0, angle_min=-1.5708, angle_increment=0.0174533, range_max=8.0, ranges=[3.0] * 181)
        pings = []
        for i in range(30):
            client.publish(T.SCAN, msg_at(scan, 1.0 + 0.1 * i))
            pings += await messages(0.1)
        assert "WATCHDOG=1" in pings, "no ping while scans flow"
        await messages(3.0)                                # scans stop: stale after 2 s
        assert "WATCHDOG=1" not in await messages(1.0), "pinged after the scans stopped"
    finally:
        if client is not None:
            await client.close()
        stop.set()
        assert await asyncio.wait_for(daemon, 30) == 0
        sock.close()


def msg_at(scan: m.Scan, stamp: float) -> m.Scan:
    import msgspec
    return msgspec.structs.replace(scan, stamp=stamp)
