"""`navd plan`: batch planning for people and benchmarks."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT, data_path

# every test runs the `navd` command in a subprocess (seconds each, more under load)
pytestmark = pytest.mark.slow


def navd(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "navd.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=str(ROOT))


def test_movingai_queries_match_optimal_lengths(tmp_path):
    scen = data_path("movingai-grids", "scen", "den520d.map.scen")
    rows = [ln.split("\t") for ln in scen.read_text().splitlines()[1:]][::150][:6]
    q = tmp_path / "q.txt"
    q.write_text("".join(f"{r[4]} {r[5]} {r[6]} {r[7]}\n" for r in rows))
    out = navd("plan", "--map", str(data_path("movingai-grids", "maps", "den520d.map")), "--queries", str(q),
               "--json")
    assert out.returncode == 0, out.stderr
    res = [json.loads(ln) for ln in out.stdout.splitlines()]
    assert len(res) == len(rows)
    for r, row in zip(res, rows):
        assert r["reason"] is None and r["cost"] == pytest.approx(float(row[8]), rel=1e-5)
        assert r["cells"] >= 1 and r["ms"] >= 0


def test_yaml_map_in_metres_inflate_and_manhattan():
    m = ROOT / "configs" / "maps" / "gap_world.yaml"
    a = json.loads(navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "1.5,8", "--json").stdout)
    b = json.loads(navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "1.5,8", "--json",
                        "--inflate", "0.425").stdout)
    c = json.loads(navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "1.5,8", "--json",
                        "--connectivity", "4").stdout)
    assert 6.0 < a["cost"] < 7.5               # through the 0.75 m gap
    assert b["cost"] > 2 * a["cost"]           # the gap is closed by 0.425 m of thickening
    assert c["cost"] >= a["cost"]              # Manhattan is never shorter
    text = navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "1.5,8").stdout
    assert "cost" in text and " m," in text


def test_failures_and_bad_input():
    m = ROOT / "configs" / "maps" / "gap_world.yaml"
    r = json.loads(navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "5,5.05", "--json").stdout)
    assert r["cost"] is None and r["reason"].startswith("goal_blocked")
    off = navd("plan", "--map", str(m), "--start", "1.5,2", "--goal", "50,5")
    assert off.returncode == 2 and "off the map" in off.stderr
    bad = navd("plan", "--map", str(ROOT / "nope.yaml"), "--start", "1,1", "--goal", "2,2")
    assert bad.returncode == 2 and "nope.yaml" in bad.stderr
    assert navd("plan", "--map", str(m), "--start", "1", "--goal", "2,2").returncode == 2
    assert navd("plan", "--map", str(m)).returncode == 2


def test_run_with_bad_config_exits_2(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[planner]\nconnectivity = 3\n")
    out = navd("run", "--config", str(f), timeout=60)
    assert out.returncode == 2 and "planner.connectivity" in out.stderr
    f.write_text('[map]\nfile = "missing.yaml"\n')
    out = navd("run", "--config", str(f), timeout=60)
    assert out.returncode == 2 and "missing.yaml" in out.stderr


def test_run_on_a_taken_address_fails_in_one_line(tmp_path):
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        f = tmp_path / "c.toml"
        f.write_text(f'[bus]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
                     f'[map]\nfile = "{ROOT / "configs" / "maps" / "open_room.yaml"}"\n')
        out = navd("run", "--config", str(f), timeout=90)
        assert out.returncode == 1 and "Address already in use" in out.stderr and "Traceback" not in out.stderr
    finally:
        s.close()
