"""Issue 10: a fleet on one zenoh router. The shipped 3- and 4-robot scenarios end to end in
lockstep (a router process, one daemon process per robot, the simulator hosting them all); the
router and `navctl fleet` with real daemons; fleet scenario files refused with a clear message."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib

import pytest

from navd import config as C
from services.sim import scenario as S
from services.sim.scenario import SCENARIOS
from tests.conftest import ROOT, free_port

pytestmark = pytest.mark.timeout(600)


def run_scenario(path, *flags) -> dict:
    out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", str(path), "--json", *flags],
                         capture_output=True, text=True, timeout=560)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", ["fleet_three_swap_rooms", "fleet_four_doorway"])
def test_fleet_scenario_every_robot_reached_without_collision(name, tmp_path):
    path = SCENARIOS / f"{name}.toml"
    fs = S.load_scenario(path)
    res = run_scenario(path, "--png", str(tmp_path / "run.png"))
    assert res["outcome"] == "reached", res
    assert sorted(res["robots"]) == sorted(n for n, _ in fs.robots)
    for n, r in res["robots"].items():
        assert r["outcome"] == "reached", (n, r)
        assert r["collisions"] == 0 and r["min_clearance_m"] > 0.0, (n, r)
        assert r["goal_error_m"] <= 0.2, (n, r)       # perfect odometry: reached in the world too
    assert res["sim_time_s"] <= fs.base.time_limit
    assert (tmp_path / "run.png").stat().st_size > 1000
    if name == "fleet_four_doorway":
        # one 1 m doorway, crossed both ways: someone had to give way
        assert sum(r["give_way_episodes"] for r in res["robots"].values()) >= 1, res


def test_fleet_scenario_files_are_checked(tmp_path):
    cases = [
        ('[[robots]]\nname = "a"\nstart = [1, 1, 0]\n', "needs a goal"),
        ('[[robots]]\nname = "a"\nstart = [1, 1, 0]\ngoal = [2, 2]\ncolour = 1\n', "colour"),
        ('[[robots]]\nname = "a/b"\nstart = [1, 1, 0]\ngoal = [2, 2]\n', "name"),
        ('[[robots]]\nname = "a"\nstart = [1, 1, 0]\ngoal = [2, 2]\n[[robots]]\nname = "a"\nstart = [3, 3, 0]\n'
         'goal = [2, 2]\n', "named twice"),
        ('robots = 3\n', "array of tables"),
        ('[[robots]]\nname = "a"\nstart = [1, 1, 0]\ngoal = [2, 2]\nspeed = 9.0\n', "v_max"),
    ]
    for text, word in cases:
        f = tmp_path / "bad.toml"
        f.write_text(text)
        with pytest.raises(S.ScenarioError, match=word):
            S.load_scenario(f)
        out = subprocess.run([sys.executable, "-m", "services.sim.cli", "scenario", str(f), "--json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and word in out.stderr and "Traceback" not in out.stderr, (text, out.stderr)
    fs = S.load_scenario(SCENARIOS / "fleet_four_doorway.toml")
    assert [n for n, _ in fs.robots] == ["r1", "r2", "r3", "r4"]
    assert fs.robots[1][1].goal == (1.5, 7.5) and fs.robots[1][1].speed == 0.3


def _daemon_config(tmp_path, name: str, router: str):
    base = tomllib.loads((ROOT / "configs" / "sim.toml").read_text())
    base["map"]["file"] = str(ROOT / "configs" / "maps" / "demo_world.yaml")
    cfg = C.deep_merge(base, {"robot_name": name, "bus": {"mode": "client", "listen": [], "connect": [router]},
                              "fleet": {"enabled": True}, "state": {"dir": ""}, "log": {"level": "WARNING"}})
    f = tmp_path / f"{name}.toml"
    f.write_text(C.to_toml(cfg))
    C.load(f)
    return f


def test_router_meets_daemons_and_navctl_fleet_lists_them(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    counts = tmp_path / "traffic.json"
    router = subprocess.Popen([sys.executable, "-m", "navd.cli", "router", "--listen", ep, "--count", str(counts)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    daemons = []
    try:
        for name in ("alpha", "beta"):
            daemons.append(subprocess.Popen([sys.executable, "-m", "navd.cli", "run", "--config",
                                             str(_daemon_config(tmp_path, name, ep))],
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path))
        rows = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            out = subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, "fleet", "--json"],
                                 capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stderr
            rows = json.loads(out.stdout.strip().splitlines()[-1])
            if [r["robot"] for r in rows] == ["alpha", "beta"] and all(r["state"] == "stop" for r in rows):
                break
            time.sleep(1.0)
        assert [r["robot"] for r in rows] == ["alpha", "beta"], rows
        for r in rows:
            assert r["state"] == "stop" and {"navigator", "fleet", "daemon"} <= set(r["nodes"]), r
        # every navctl command takes --robot, also after the command
        out = subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, "status", "--robot", "beta",
                              "--json"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and json.loads(out.stdout)["state"] == "stop", out.stderr
        # a daemon that goes is no longer listed (its liveliness tokens vanish)
        daemons[1].send_signal(signal.SIGTERM)
        daemons[1].wait(20)
        out = subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, "fleet", "--once"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "alpha" in out.stdout and "beta" not in out.stdout, out.stdout
    finally:
        for d in daemons:
            if d.poll() is None:
                d.send_signal(signal.SIGTERM)
                d.wait(20)
        router.send_signal(signal.SIGTERM)
        router.wait(20)
    stats = json.loads(counts.read_text())
    assert stats["messages"] > 0 and stats["bytes"] > 0 and "state" in stats["by_topic"], stats


def test_router_needs_an_endpoint_and_a_good_config(tmp_path):
    out = subprocess.run([sys.executable, "-m", "navd.cli", "router"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--listen" in out.stderr
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    out = subprocess.run([sys.executable, "-m", "navd.cli", "router", "--listen", f"tcp/127.0.0.1:{free_port()}",
                          "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "bad zenoh config" in out.stderr and "Traceback" not in out.stderr


# -- the site deployment of the README: TLS, mTLS and the access control at the router -----------


def _site_certs(d):
    def run(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)
    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "2",
        "-subj", "/CN=site-ca", "-keyout", "ca.key", "-out", "ca.crt")

    def cert(name: str, cn: str, ext: str) -> None:
        run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", f"/CN={cn}",
            "-keyout", f"{name}.key", "-out", f"{name}.csr")
        (d / f"{name}.ext").write_text(ext)
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
            "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.crt")
    cert("router", "localhost", "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    for who in ("r1", "operator", "viewer"):
        cert(who, who, "extendedKeyUsage=clientAuth\n")


SITE_ROUTER = """{ listen: { endpoints: ["%(ep)s"] },
  transport: { link: { tls: {
    listen_certificate: "%(d)s/router.crt", listen_private_key: "%(d)s/router.key",
    root_ca_certificate: "%(d)s/ca.crt", enable_mtls: true } } },
  access_control: { enabled: true, default_permission: "deny",
    rules: [
      { id: "declare", permission: "allow", flows: ["ingress", "egress"], key_exprs: ["navd/**"],
        messages: ["declare_subscriber", "declare_queryable", "query", "reply",
                   "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"] },
      { id: "deliver", permission: "allow", flows: ["egress"], messages: ["put", "delete"], key_exprs: ["navd/**"] },
      { id: "r1-own", permission: "allow", flows: ["ingress"], messages: ["put", "delete"], key_exprs: ["navd/r1/**"] },
      { id: "command", permission: "allow", flows: ["ingress"], messages: ["put"],
        key_exprs: ["navd/*/goal", "navd/*/cancel", "navd/*/estop"] } ],
    subjects: [ { id: "r1", cert_common_names: ["r1"] }, { id: "operator", cert_common_names: ["operator"] },
                { id: "anyone" } ],
    policies: [ { rules: ["declare", "deliver"], subjects: ["anyone"] }, { rules: ["r1-own"], subjects: ["r1"] },
                { rules: ["command"], subjects: ["operator"] } ] } }
"""


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="openssl is not installed")
def test_site_router_tls_mtls_and_acl(tmp_path):
    _site_certs(tmp_path)
    ep = f"tls/127.0.0.1:{free_port()}"
    (tmp_path / "router.json5").write_text(SITE_ROUTER % {"ep": ep, "d": tmp_path})
    router = subprocess.Popen([sys.executable, "-m", "navd.cli", "router", "--config", str(tmp_path / "router.json5")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    base = tomllib.loads((ROOT / "configs" / "sim.toml").read_text())
    base["map"]["file"] = str(ROOT / "configs" / "maps" / "demo_world.yaml")
    cfg = C.deep_merge(base, {"robot_name": "r1", "bus": {"mode": "client", "listen": [], "connect": [ep],
                                                          "tls": {"root_ca_certificate": "ca.crt", "enable_mtls": True,
                                                                  "connect_certificate": "r1.crt",
                                                                  "connect_private_key": "r1.key"}},
                              "fleet": {"enabled": True}, "state": {"dir": ""}, "log": {"level": "WARNING"}})
    (tmp_path / "r1.toml").write_text(C.to_toml(cfg))
    daemon = subprocess.Popen([sys.executable, "-m", "navd.cli", "run", "--config", str(tmp_path / "r1.toml")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)

    def navctl(who: str | None, *args, ok=True):
        tls = ["--tls-ca", str(tmp_path / "ca.crt")]
        if who:
            tls += ["--tls-cert", str(tmp_path / f"{who}.crt"), "--tls-key", str(tmp_path / f"{who}.key")]
        out = subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, *tls, *args],
                             capture_output=True, text=True, timeout=60)
        if ok:
            assert out.returncode == 0, out.stderr
        return out

    try:
        rows = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            rows = json.loads(navctl("operator", "fleet", "--json").stdout.strip().splitlines()[-1])
            if rows and rows[0]["state"] == "stop":
                break
            time.sleep(1.0)
        assert [r["robot"] for r in rows] == ["r1"] and rows[0]["state"] == "stop", rows   # through TLS + ACL
        # a viewer sees the fleet but its goal is dropped at the router; the operator's arrives
        assert [r["robot"] for r in json.loads(navctl("viewer", "fleet", "--json").stdout)] == ["r1"]
        navctl("viewer", "goal", "2.0", "2.0", "--id", "from-viewer", "--robot", "r1", ok=False)
        assert json.loads(navctl("operator", "status", "--robot", "r1", "--json").stdout)["goal_id"] is None
        navctl("operator", "goal", "2.0", "2.0", "--id", "from-operator", "--robot", "r1", ok=False)
        st = json.loads(navctl("operator", "status", "--robot", "r1", "--json").stdout)
        assert st["goal_id"] == "from-operator", st
        # without a site certificate there is no connection at all
        out = navctl(None, "fleet", "--json", ok=False)
        assert out.returncode != 0 and "Traceback" not in out.stderr
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(20)
        router.send_signal(signal.SIGTERM)
        router.wait(20)
