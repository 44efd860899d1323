"""[bus.auth] / [bus.acl]: the access_control built from topics.writers, and check-config's errors."""
from __future__ import annotations

import io
import logging
import os

import pytest

from navd import acl
from navd import config as C
from navd import topics as T


def _puts(ac: dict) -> dict[str, set[str]]:
    """role subject id -> keys it may put (ingress)."""
    rules = {r["id"]: r for r in ac["rules"]}
    out: dict[str, set[str]] = {}
    for pol in ac["policies"]:
        keys = {k for rid in pol["rules"] for k in rules[rid]["key_exprs"]
                if "ingress" in rules[rid]["flows"] and "put" in rules[rid]["messages"]}
        for s in pol["subjects"]:
            out.setdefault(s, set()).update(keys)
    return out


def test_nobody_outside_puts_the_daemons_own_topics():
    ac = acl.access_control("r1", {"operators": ["op"], "estop": ["s"], "viewers": ["v"], "devices": ["sim"]},
                            {"operators": ["op-cert"]})
    assert ac["default_permission"] == "deny"
    puts = _puts(ac)
    own = set(acl.daemon_own("r1"))
    for name in ("cmd_vel", "avoidance", "path", "target", "plan_request", "map_update", "map_geometry", "map",
                 "state", "device", "errors", "goal_result", "planner_progress", "tick_done", "stats", "pose"):
        key = f"navd/r1/{name}"
        if name != "device":
            assert key in own, name
        assert all(key not in keys for s, keys in puts.items() if not s.startswith("devices")), (name, puts)
    assert puts["operators"] == puts["operators_cn"] == {"navd/r1/goal", "navd/r1/cancel", "navd/r1/estop"}
    assert puts["estop"] == {"navd/r1/estop"}
    assert puts["devices"] == {"navd/r1/scan", "navd/r1/odom", "navd/r1/device", "navd/r1/truth"}
    assert "viewers" not in puts or puts["viewers"] == set()
    # every topic without writers is daemon-own, and each writable one names a known role
    for t in T.ALL:
        assert (t.key("r1") in own) == (not t.writers)
        assert t.writers <= set(acl.ROLE.values())
    subjects = {s["id"]: s for s in ac["subjects"]}
    assert subjects["operators_cn"] == {"id": "operators_cn", "cert_common_names": ["op-cert"]}
    assert subjects["viewers"] == {"id": "viewers", "usernames": ["v"]}


def test_the_daemons_own_liveliness_names_are_denied_to_devices_and_list_every_node():
    # a devices login could hold navd/<robot>/alive/daemon: every monitor took it for the daemon
    import re
    ac = acl.access_control("r1", {"devices": ["sim"]}, {})
    rules = {r["id"]: r for r in ac["rules"]}
    deny = rules["alive-daemon-own"]
    assert deny["permission"] == "deny" and deny["messages"] == ["liveliness_token"]
    assert set(deny["key_exprs"]) == {T.alive_key("r1", n) for n in T.DAEMON_NODES}
    assert "alive-daemon-own" in next(p["rules"] for p in ac["policies"] if p["subjects"] == ["devices"])
    # every name a daemon node declares alive is in the list (a new node must be added to it)
    from tests.conftest import ROOT
    names = set()
    for f in (ROOT / "navd" / "nodes").glob("*.py"):
        names |= set(re.findall(r'^    name = "([a-z_0-9]+)"', f.read_text(), re.M))
    names |= set(re.findall(r'declare_alive\("([a-z_0-9]+)"\)', (ROOT / "navd" / "app.py").read_text()))
    assert names and names <= set(T.DAEMON_NODES), names - set(T.DAEMON_NODES)


def test_parse_users():
    users, problems = acl.parse_users("op:pw\n\nv:x:y\n")
    assert users == {"op": "pw", "v": "x:y"} and problems == []
    assert acl.parse_users("# comment\n")[1] == ["line 1: expected user:password"]
    assert acl.parse_users("a:1\na:2\n")[1] == ["line 2: user 'a' given twice"]


def _load(tmp_path, bus: dict, users: str | None = "op:pw\nv:pw\n"):
    if users is not None:
        (tmp_path / "users.txt").write_text(users)
    (tmp_path / "c.toml").write_text(C.to_toml({"bus": bus}))
    return C.load(tmp_path / "c.toml")


def test_config_builds_the_zenoh_auth_and_acl(tmp_path):
    cfg = _load(tmp_path, {"auth": {"users_file": "users.txt"},
                           "acl": {"enabled": True, "operators": ["op"], "viewers": ["v"]}})
    extra = cfg.zenoh_extra()
    assert extra["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(tmp_path / "users.txt")
    assert extra["access_control"]["enabled"] is True
    assert {s["id"] for s in extra["access_control"]["subjects"]} == {"operators", "viewers"}
    assert "access_control" not in _load(tmp_path, {"auth": {"users_file": "users.txt"}}).zenoh_extra()


@pytest.mark.parametrize("bus, users, key, why", [
    ({"auth": {"users_file": "missing.txt"}}, None, "bus.auth.users_file", "readable file"),
    ({"auth": {"users_file": "users.txt"}}, "# users\nop:pw\n", "bus.auth.users_file", "line 1"),
    ({"auth": {"users_file": "users.txt"}}, "\n", "bus.auth.users_file", "at least one"),
    ({"acl": {"enabled": True, "operators": ["op"]}}, "op:pw\n", "bus.auth.users_file", "users file"),
    ({"auth": {"users_file": "users.txt"}, "acl": {"enabled": True, "operators": ["eve"]}}, "op:pw\n",
     "bus.acl.operators", "'eve'"),
    ({"auth": {"users_file": "users.txt"}, "acl": {"enabled": True}}, "op:pw\n", "bus.acl", "at least one"),
    ({"auth": {"users_file": "users.txt"}, "acl": {"enabled": True, "viewers_cn": ["v"]}}, "op:pw\n",
     "bus.tls.enable_mtls", "common names"),
    ({"mode": "client", "connect": ["tcp/127.0.0.1:7447"], "auth": {"users_file": "users.txt"},
      "acl": {"enabled": True, "operators": ["op"]}}, "op:pw\n", "bus.mode", "meet at the daemon"),
    ({"auth": {"users_file": "users.txt"}, "acl": {"enabled": True, "operators": ["a:b"]}}, "op:pw\n",
     "bus.acl.operators", "without ':'"),
    ({"acl": {"enabled": True, "viewer": ["v"]}}, "op:pw\n", "bus.acl.viewer", "unknown"),
])
def test_config_errors_name_the_key(tmp_path, bus, users, key, why):
    with pytest.raises(C.ConfigError) as e:
        _load(tmp_path, bus, users)
    msg = str(e.value)
    assert f"'{key}'" in msg and why in msg and "\n" not in msg, msg


def test_journal_priorities(monkeypatch, tmp_path):
    from navd import cli
    buf = io.StringIO()
    h = logging.StreamHandler(buf)
    h.setFormatter(cli.JournalFormatter("%(name)s %(levelname)s %(message)s"))
    lg = logging.getLogger("navd.test.journal")
    lg.addHandler(h)
    lg.propagate = False
    lg.setLevel(logging.DEBUG)
    lg.error("e")
    lg.warning("w\nsecond line")
    lg.info("i")
    lg.debug("d")
    assert buf.getvalue().splitlines() == ["<3>navd.test.journal ERROR e", "<4>navd.test.journal WARNING w",
                                           "<4>second line", "<6>navd.test.journal INFO i",
                                           "<7>navd.test.journal DEBUG d"]
    # JOURNAL_STREAM names stderr's device and inode when stderr is the journal
    f = open(tmp_path / "stream", "w")
    st = os.fstat(f.fileno())
    monkeypatch.setattr(cli.sys, "stderr", f)
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    assert cli._stderr_is_journal()
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino + 1}")
    assert not cli._stderr_is_journal()
    monkeypatch.delenv("JOURNAL_STREAM")
    assert not cli._stderr_is_journal()
    f.close()


def test_scan_pulse_decides_the_watchdog():
    from navd.app import ScanPulse
    p = ScanPulse.__new__(ScanPulse)          # the decision alone (the subscriber is the bus's)
    p.stale_s, p.start, p.start_grace_s, p.last, p.count = 2.0, 100.0, 60.0, None, 0
    assert p.fresh(150.0) and not p.fresh(161.0)          # before the first scan: the start-up grace
    p._on_scan(None)
    p.last = 200.0
    assert p.fresh(201.9) and not p.fresh(202.1)          # scans stopped: no more pings
