"""The units and the one-command install: `scripts/install.sh --root DIR` into a temporary root, then
`systemd-analyze verify` and `systemd-analyze security --offline=true` (exposure <= 3.5) on what it
installed, where the machine has systemd-analyze."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.timeout(120)
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed on this machine: "
                                   "the units are not verified nor scored here")
MAX_EXPOSURE = 3.5


def exposure(unit: Path) -> float:
    out = subprocess.run([ANALYZE, "security", "--offline=true", str(unit)], capture_output=True, text=True,
                         timeout=60)
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout + out.stderr)
    assert found, out.stdout[-2000:] + out.stderr[-2000:]
    return float(found.group(1))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("root")
    venv = Path(sys.prefix)
    out = subprocess.run(["sh", str(ROOT / "scripts" / "install.sh"), "--root", str(root), "--venv", str(venv),
                          "--sim"], capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "navd.toml: ok" in out.stdout              # check-config ran on the installed config
    return root


def test_install_writes_everything(installed):
    etc = installed / "etc" / "navd"
    users = dict(line.split(":", 1) for line in (etc / "users.txt").read_text().split())
    assert set(users) == {"op", "safety", "viewer", "sim"}
    for u, pw in users.items():
        assert (etc / "passwords" / u).read_text().strip() == pw and len(pw) >= 32
        assert (etc / "passwords" / u).stat().st_mode & 0o007 == 0       # not world-readable
    assert (etc / "users.txt").stat().st_mode & 0o077 == 0o040
    assert (etc / "maps" / "demo_world.yaml").is_file()
    assert "navd:" in (installed / "etc" / "passwd").read_text()
    groups = (installed / "etc" / "group").read_text()
    assert "navd-operators:" in groups and re.search(r"^dialout:.*navd", groups, re.M)
    unit = (installed / "etc" / "systemd" / "system" / "navd.service").read_text()
    assert f"ExecStart={sys.prefix}/bin/navd run --config /etc/navd/navd.toml" in unit
    assert (installed / "etc" / "systemd" / "system" / "navd-sim.service").is_file()
    assert (installed / "opt" / "navd" / "navd" / "app.py").is_file()
    # a second run keeps the users file and the config
    before = (etc / "users.txt").read_text()
    out = subprocess.run(["sh", str(ROOT / "scripts" / "install.sh"), "--root", str(installed), "--venv",
                          sys.prefix], capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stdout + out.stderr
    assert (etc / "users.txt").read_text() == before
    assert "kept your" in out.stdout and (etc / "navd.toml.new").is_file()   # the --sim config stayed


def test_units_keep_numba_working():
    for name in ("navd.service", "navd-sim.service"):
        text = (ROOT / "systemd" / name).read_text()
        assert "MemoryDenyWriteExecute=false" in text and "numba" in text
        assert "SystemCallFilter=@system-service" in text and "CapabilityBoundingSet=\n" in text
    text = (ROOT / "systemd" / "navd.service").read_text()
    for d in ("StateDirectory=navd", "ConfigurationDirectory=navd", "DevicePolicy=closed", "DeviceAllow=/dev/ttyS0 rw",
              "RestrictAddressFamilies=AF_INET AF_INET6 AF_UNIX", "ProtectClock=true", "LockPersonality=true",
              "RestrictNamespaces=true", "UMask=0027", "Type=notify", "WatchdogSec="):
        assert d in text, d


@needs_analyze
def test_installed_units_verify_clean(installed):
    units = installed / "etc" / "systemd" / "system"
    out = subprocess.run([ANALYZE, "verify", str(units / "navd.service"), str(units / "navd-sim.service")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "" and out.stderr.strip() == "", out.stdout + out.stderr
    # the --sim install has no drivers: the drop-in allows no port (the robot config's allows its two)
    dropin = (units / "navd.service.d" / "serial-ports.conf").read_text()
    assert "[Service]" in dropin and "DeviceAllow" not in dropin


@needs_analyze
@pytest.mark.parametrize("name", ["navd.service", "navd-sim.service"])
def test_exposure(name, installed):
    for unit in (ROOT / "systemd" / name, installed / "etc" / "systemd" / "system" / name):
        score = exposure(unit)
        print(f"{unit.name}: exposure {score}")
        assert score <= MAX_EXPOSURE, f"{name}: exposure {score} > {MAX_EXPOSURE}"
