"""SIGTERM shutdowns of `navd run` with both drivers on the simulator's pty devices: the base's
last commands are VEL 0, RVEL 0, ENABLE 0, CLOSE in that order and the laser is left in
request-only mode at 9600 Bd, every time. Timing figures come from benchmarks/bench_shutdown.py;
here the only bound on time is a generous hang guard."""

from __future__ import annotations

import pytest

from drivers.lms200.telegrams import Mode
from services.sim.serial_rig import DeviceDaemon
from tests.conftest import ROOT

pytestmark = pytest.mark.timeout(300)

RUNS = 5


async def test_sigterm_stops_the_base_then_closes_and_parks_the_laser(tmp_path):
    for i in range(RUNS):
        work = tmp_path / f"run{i}"
        work.mkdir()
        dd = DeviceDaemon(work, map_file=ROOT / "configs" / "maps" / "open_room.yaml",
                          hang_s=10.0, kill_s=20.0)
        try:
            await dd.start()
            await dd.ready()
            r = await dd.sigterm()
        finally:
            await dd.close()
        assert not r.hung, f"run {i}: no exit within 10 s of SIGTERM\n{r.log_tail}"
        assert r.rc == 0, f"run {i}: exit status {r.rc}\n{r.log_tail}"
        assert r.base_ok, f"run {i}: the base's last commands were {r.base_tail}"
        assert (r.laser_mode, r.laser_baud) == (Mode.REQUEST_ONLY, 9600), f"run {i}"
        assert "shutting down" in r.log_tail
