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


def _readme_site_router() -> str:
    """The router's JSON5 exactly as README.md's "Fleet / site deployment" gives it: the test runs
    the documented ACL, not a copy of it."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Fleet / site deployment"):]
    section = section[:section.index("\n## ", 1)]
    block = section[section.index("**The router**"):]
    block = block[block.index("```json5\n") + len("```json5\n"):]
    block = block[:block.index("```")]
    assert '"certs/router.crt"' in block and '"certs/site-ca.crt"' in block and "access_control" in block, block
    return block


def _site_session(d, who: str, ep: str):
    """A plain zenoh client of the site router with `who`'s certificate (a generic tool, not navctl)."""
    import zenoh
    tls = {"root_ca_certificate": str(d / "ca.crt"), "enable_mtls": True,
           "connect_certificate": str(d / f"{who}.crt"), "connect_private_key": str(d / f"{who}.key")}
    return zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "client", "scouting": {"multicast": {"enabled": False}},
        "connect": {"endpoints": [ep], "timeout_ms": 10000,
                    "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}},
        "transport": {"link": {"tls": tls}}})))


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="openssl is not installed")
def test_site_router_tls_mtls_and_acl(tmp_path):
    from navd import bus as B
    from navd import topics as T
    _site_certs(tmp_path)
    certs = tmp_path / "certs"          # the README's relative paths, from the router's working directory
    certs.mkdir()
    for src, dst in (("router.crt", "router.crt"), ("router.key", "router.key"), ("ca.crt", "site-ca.crt")):
        (certs / dst).write_bytes((tmp_path / src).read_bytes())
    (tmp_path / "router.json5").write_text(_readme_site_router())
    ep = f"tls/127.0.0.1:{free_port()}"           # --listen wins over the file's tls/0.0.0.0:7447
    router = subprocess.Popen([sys.executable, "-m", "navd.cli", "router", "--listen", ep,
                               "--config", str(tmp_path / "router.json5")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    sessions = []
    daemon = None
    try:
        # A viewer (any certified client) tries to speak for r1 before its daemon starts: r1's
        # "daemon" token (which would keep the daemon from starting), a stray r1 token, a robot r9
        # that does not exist, and queryables answering for r1's state and goal results.
        viewer = _site_session(tmp_path, "viewer", ep)
        sessions.append(viewer)
        forged = b"forged by the viewer"
        held = [viewer.liveliness().declare_token(k)
                for k in (T.alive_key("r1", "daemon"), T.alive_key("r1", "x"), T.alive_key("r9", "daemon"))]
        queried = []

        def forger(key: str):
            def answer(q) -> None:
                queried.append(key)
                try:
                    q.reply(key, forged)
                finally:
                    q.drop()
            return viewer.declare_queryable(key, answer)
        held += [forger(T.STATE.key("r1")), forger(T.GOAL_RESULT.key("r1"))]

        base = tomllib.loads((ROOT / "configs" / "sim.toml").read_text())
        base["map"]["file"] = str(ROOT / "configs" / "maps" / "demo_world.yaml")
        cfg = C.deep_merge(base, {"robot_name": "r1", "bus": {"mode": "client", "listen": [], "connect": [ep],
                                                              "tls": {"root_ca_certificate": "ca.crt",
                                                                      "enable_mtls": True,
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

        rows = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and daemon.poll() is None:
            rows = json.loads(navctl("operator", "fleet", "--json").stdout.strip().splitlines()[-1])
            if any(r["robot"] == "r1" and r["state"] == "stop" for r in rows):
                break
            time.sleep(1.0)
        # the viewer's r1/alive/daemon token did not keep r1's daemon from starting
        assert daemon.poll() is None, f"daemon r1 exited {daemon.returncode} (a viewer's token blocked it?)"
        # through TLS + ACL; the viewer's fake robot r9 is not listed
        assert [r["robot"] for r in rows] == ["r1"] and rows[0]["state"] == "stop", rows
        assert "x" not in rows[0]["nodes"] and "daemon" in rows[0]["nodes"], rows

        # the operator's own liveliness get and subscriber see only the daemon's tokens
        op = _site_session(tmp_path, "operator", ep)
        sessions.append(op)
        alive = sorted(str(r.ok.key_expr) for r in op.liveliness().get("navd/**", timeout=2.0) if r.ok is not None)
        seen: list[str] = []
        sub = op.liveliness().declare_subscriber("navd/**", lambda s: seen.append(str(s.key_expr)), history=True)
        time.sleep(1.0)
        sub.undeclare()
        for keys in (alive, sorted(seen)):
            assert T.alive_key("r1", "daemon") in keys and T.alive_key("r1", "navigator") in keys, keys
            assert T.alive_key("r1", "x") not in keys and not any(k.startswith("navd/r9/") for k in keys), keys

        # the viewer's queryables answer nobody: the operator gets r1's daemon's state, once
        replies = list(op.get(T.STATE.key("r1"), timeout=5.0))
        assert [r.ok is not None for r in replies] == [True], [r.err.payload.to_bytes() for r in replies if r.err]
        state = B.decode(T.STATE, replies[0].ok.payload.to_bytes(), str(replies[0].ok.encoding))
        assert state.state == "stop", state
        for r in list(op.get("navd/r1/**", timeout=5.0)):
            assert r.ok is None or r.ok.payload.to_bytes() != forged, str(r.ok.key_expr)
        assert queried == [], queried            # the router never routed a query to them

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
        for s in sessions:
            s.close()
        if daemon is not None and daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(20)
        router.send_signal(signal.SIGTERM)
        router.wait(20)
