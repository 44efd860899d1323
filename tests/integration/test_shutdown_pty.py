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


def test_exit_guard_ends_a_wedged_process_and_disarm_spares_it():
    import subprocess
    import sys
    wedged = ("import time\nfrom navd.app import _ExitGuard\n"
              "g = _ExitGuard(0.3); g.arm()\n"
              "while True: time.sleep(0.05)  # a tree that never finishes its shutdown\n")
    p = subprocess.run([sys.executable, "-c", wedged], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "did not finish within 0.3 s" in p.stderr
    spared = ("import time\nfrom navd.app import _ExitGuard\n"
              "g = _ExitGuard(0.3); g.arm(); g.disarm(); time.sleep(0.6); print('alive')\n")
    p = subprocess.run([sys.executable, "-c", spared], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "alive"
