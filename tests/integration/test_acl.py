"""Roles on the bus ([bus.auth] + [bus.acl]): the outsider's attacks of issue 9 against the real daemon
(its own zenoh session, holding the ACL), the real simulator in lockstep on its own session, and
clients on theirs, all over loopback TCP.

0 of N goals, estop releases, cmd_vels and forged internal messages from unauthorised clients has
any effect; an anonymous client does not connect; a viewer reads state but cannot command; an
operator can; with the estop engaged, a foreign cmd_vel stamped 1e9 does not move the robot.
"""
from __future__ import annotations

import asyncio
import math
import shutil
import subprocess
import sys

import pytest
import zenoh

from navd import acl, app
from navd import config as C
from navd import messages as m
from navd import topics as T
from navd.bus import Bus, client_auth, decode
from services.sim import scenario as S
from services.sim.service import SimService, WorldSpec, build_world
from tests.conftest import ROOT, free_port

pytestmark = pytest.mark.timeout(240)

N = 100
USERS = {"op": "op-secret", "safety": "estop-secret", "viewer": "view-secret", "sim": "sim-secret",
         "nobody": "no-role-secret"}


def _config(tmp, ep: str, enabled: bool = True) -> C.Config:
    (tmp / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    for u, p in USERS.items():
        (tmp / f"{u}.pw").write_text(p + "\n")
    (tmp / "navd.toml").write_text(C.to_toml({
        "bus": {"listen": [ep], "auth": {"users_file": "users.txt"},
                "acl": {"enabled": enabled, "operators": ["op"], "estop": ["safety"], "viewers": ["viewer"],
                        "devices": ["sim"]}},
        "map": {"file": str(ROOT / "configs" / "maps" / "demo_world.yaml")},
        "planner": {"lockstep": True},
        "monitor": {"state_rate_hz": 5.0, "scan_timeout_s": 30.0}}))
    return C.load(tmp / "navd.toml")


async def _client(ep: str, user: str | None, tmp, mode: str = "client", listen: list[str] | None = None) -> Bus:
    extra = {"connect": {"timeout_ms": 2000}} if mode == "client" else {}
    if user:
        extra.update(client_auth(user, str(tmp / f"{user}.pw")))
    return await Bus.open("r1", mode=mode, connect=[ep], listen=listen or [], extra=extra)


async def _state(bus: Bus) -> m.State:
    for _ in range(50):
        st = await bus.query(T.STATE, timeout=1.0)
        if st is not None:
            return st
        await asyncio.sleep(0.1)
    raise AssertionError("no state from the daemon")


class Witness:
    """A viewer's subscription on every key of the robot: what crossed the daemon to other clients."""

    def __init__(self, bus: Bus):
        self.samples: list[tuple[str, bytes]] = []
        bus._others.append(bus.session.declare_subscriber(
            "navd/r1/**", lambda s: self.samples.append((str(s.key_expr), s.payload.to_bytes()))))

    def forged(self) -> list[str]:
        out = []
        for key, payload in list(self.samples):
            name = key.rsplit("/", 1)[-1]
            if payload.startswith(b"forged"):
                out.append(key)
            elif name in ("cmd_vel", "goal", "estop", "cancel") and payload:
                try:
                    msg = decode(T.BY_NAME[name], payload)
                except Exception:
                    continue
                if (name == "cmd_vel" and msg.stamp >= 1e8) or (name == "goal" and msg.id.startswith("evil")) \
                        or (name == "cancel" and (msg.id or "").startswith("evil")):
                    out.append(key)
        return out


@pytest.fixture
async def robot(tmp_path):
    """The daemon (ACL on) and the simulator (a devices user) stepping in lockstep."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = _config(tmp_path, ep)
    stop = asyncio.Event()
    daemon = asyncio.create_task(app.run(cfg, stop))
    sc = S.load_scenario(None)
    g = S.load_world(sc)
    world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                  start=(1.0, 1.5, 0.0), seed=1, robot=S.robot_spec(sc)))
    sim_bus = None
    for _ in range(300):                       # the daemon warms its kernels up before it listens
        try:
            sim_bus = await _client(ep, "sim", tmp_path)
            break
        except zenoh.ZError:
            assert not daemon.done(), daemon.result()
            await asyncio.sleep(0.2)
    sim = SimService(sim_bus, world, lockstep=True, lockstep_wait_s=2.0, publish_truth=False)
    sim_stop = asyncio.Event()
    stepping = asyncio.create_task(sim.run(stop=sim_stop))
    op = await _client(ep, "op", tmp_path)
    await _state(op)
    try:
        yield {"ep": ep, "tmp": tmp_path, "sim": sim, "world": world, "op": op, "daemon": daemon}
    finally:
        sim_stop.set()
        await asyncio.wait_for(stepping, 10)
        for b in (op, sim_bus):
            await b.close()
        stop.set()
        assert await asyncio.wait_for(daemon, 30) == 0


async def _until(pred, timeout: float = 15.0) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while loop.time() < end:
        if await pred():
            return True
        await asyncio.sleep(0.1)
    return False


async def test_attackers_have_no_effect(robot):
    ep, tmp, sim, world, op = robot["ep"], robot["tmp"], robot["sim"], robot["world"], robot["op"]
    safety = await _client(ep, "safety", tmp)
    viewer = await _client(ep, "viewer", tmp)
    nobody = await _client(ep, "nobody", tmp)                 # valid login, no role
    device2 = await _client(ep, "sim", tmp)                   # a devices user may not command
    # the trap: a peer that listens itself, hoping the others connect to it and bypass the daemon
    rogue = await _client(ep, "sim", tmp, mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"])
    witness_bus = await _client(ep, "viewer", tmp)
    witness = Witness(witness_bus)
    attackers = {"op": op, "safety": safety, "viewer": viewer, "nobody": nobody, "device": device2, "rogue": rogue}
    try:
        safety.publish(T.ESTOP, m.Estop(engage=True))
        assert await _until(lambda: _estopped(viewer, True)), "the estop role could not engage the estop"
        steps0, pose0 = sim.rec.steps, world.true_pose("r1")

        # 1. cmd_vel stamped 1e9 from every kind of client (N each), estop engaged
        for i in range(N):
            for bus in attackers.values():
                bus.publish(T.CMD_VEL, m.CmdVel(stamp=1e9 + i, v=0.5, w=0.0))
        # 2. estop releases and goals from those who may not (N each)
        for i in range(N):
            for bus in (viewer, nobody, device2, rogue):
                bus.publish(T.ESTOP, m.Estop(engage=False))
            for bus in (safety, viewer, nobody, device2, rogue):
                bus.publish(T.GOAL, m.Goal(id=f"evil-{i}", x=8.5, y=8.8))
                bus.publish(T.CANCEL, m.Cancel(id=f"evil-{i}"))
        # 3. forged internal messages: every daemon-own key, from every client (N each)
        own = acl.daemon_own("r1")
        assert "navd/r1/goal_result" in own and "navd/r1/cmd_vel" in own and "navd/r1/map_geometry" in own
        for i in range(N):
            for bus in attackers.values():
                for key in own:
                    bus.session.put(key, b"forged-%d" % i)
        for bus in (viewer, nobody, op, safety):              # and the devices' topics from non-devices
            for key in acl.writable("devices", "r1"):
                for i in range(N):
                    bus.session.put(key, b"forged-%d" % i)

        steps_at_attack = sim.rec.steps
        assert await _until(lambda: _stepped(sim, steps_at_attack + 30)), "the simulator stopped stepping"
        st = await _state(viewer)                             # a viewer reads state
        assert st.estop is True, "an unauthorised client released the estop"
        assert st.goal_id is None or not st.goal_id.startswith("evil"), st
        pose = world.true_pose("r1")
        assert math.hypot(pose.x - pose0.x, pose.y - pose0.y) < 1e-9, "the robot moved with the estop engaged"
        assert sim.rec.steps > steps0 and sim.rec.missed_commands == 0
        assert sim.rec.refused_commands == 0                  # no foreign cmd_vel even reached the simulator
        assert witness.forged() == [], "forged messages crossed the daemon"
        stats = await viewer.query(T.STATS, timeout=2.0)
        forged_sources = {t.name for t in T.ALL} & set(stats.rejected)
        assert not forged_sources, f"forged payloads reached the daemon's subscribers: {stats.rejected}"

        # the positive controls: the estop role releases, the operator's goal is taken and driven
        safety.publish(T.ESTOP, m.Estop(engage=False))
        assert await _until(lambda: _estopped(viewer, False))
        op.publish(T.GOAL, m.Goal(id="op-1", x=3.0, y=1.5))
        assert await _until(lambda: _goal_active(viewer, "op-1")), "the operator's goal was not taken"
        assert await _until(lambda: _moved(world, pose0, 0.05), 30), "the operator's goal did not move the robot"
        assert sim.rec.refused_commands == 0
    finally:
        for b in (safety, viewer, nobody, device2, rogue, witness_bus):
            await b.close()


async def _estopped(bus: Bus, want: bool) -> bool:
    st = await bus.query(T.STATE, timeout=1.0)
    return st is not None and st.estop is want


async def _goal_active(bus: Bus, gid: str) -> bool:
    st = await bus.query(T.STATE, timeout=1.0)
    return st is not None and st.goal_id == gid


async def _stepped(sim: SimService, n: int) -> bool:
    return sim.rec.steps >= n


async def _moved(world, pose0, d: float) -> bool:
    p = world.true_pose("r1")
    return math.hypot(p.x - pose0.x, p.y - pose0.y) > d


async def test_logins_and_navctl_roles(robot):
    ep, tmp = robot["ep"], robot["tmp"]
    for user, pw in ((None, None), ("op", "wrong"), ("stranger", "x")):
        if pw is not None:
            (tmp / "bad.pw").write_text(pw)
        with pytest.raises(zenoh.ZError):
            extra = {"connect": {"timeout_ms": 500}}
            if user:
                extra.update(client_auth(user, str(tmp / "bad.pw")))
            await Bus.open("r1", mode="client", connect=[ep], extra=extra)

    def navctl(*args: str, user: str | None = None) -> subprocess.CompletedProcess:
        cred = ["--user", user, "--password-file", str(tmp / f"{user}.pw")] if user else []
        return subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, *cred, *args],
                              capture_output=True, text=True, timeout=60, cwd=str(ROOT))

    out = await asyncio.to_thread(navctl, "status")                      # anonymous: refused, one line
    assert out.returncode == 1 and "refused the session" in out.stderr and "requires a user" in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    (tmp / "wrong.pw").write_text("nope\n")
    out = await asyncio.to_thread(lambda: subprocess.run(
        [sys.executable, "-m", "navd.navctl", "--connect", ep, "--user", "op", "--password-file",
         str(tmp / "wrong.pw"), "status"], capture_output=True, text=True, timeout=60, cwd=str(ROOT)))
    assert out.returncode == 1 and "wrong user or password for 'op'" in out.stderr, out.stderr
    out = await asyncio.to_thread(navctl, "status", "--json", user="viewer")   # a viewer reads
    assert out.returncode == 0 and '"state"' in out.stdout, out.stderr
    out = await asyncio.to_thread(navctl, "goal", "3", "1.5", user="viewer")   # ... but cannot command
    assert out.returncode == 1 and "takes no goal from user 'viewer'" in out.stderr, out.stderr
    out = await asyncio.to_thread(navctl, "estop", "--release", user="viewer")
    assert out.returncode == 1 and "takes no estop" in out.stderr, out.stderr
    out = await asyncio.to_thread(navctl, "estop", user="op")                  # an operator can
    assert out.returncode == 0, out.stderr
    assert await _until(lambda: _estopped(robot["op"], True))
    out = await asyncio.to_thread(navctl, "estop", "--release", user="safety")
    assert out.returncode == 0, out.stderr
    assert await _until(lambda: _estopped(robot["op"], False))


async def test_simulator_refuses_future_commands_in_process(tmp_path):
    """Without any ACL (the sim config): a cmd_vel stamped after the newest scan is not the daemon's,
    so the simulator ignores it, and the 1e9 stamp cannot outrank the daemon's later commands."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = S.load_scenario(None)
    g = S.load_world(sc)
    world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                  start=(1.0, 1.5, 0.0), seed=1, robot=S.robot_spec(sc)))
    sim_bus = await Bus.open("r1", mode="peer", listen=[ep])
    attacker = await Bus.open("r1", mode="client", connect=[ep])
    sim = SimService(sim_bus, world, lockstep=False, speedup=1e6, publish_truth=False)
    try:
        await sim.step_once()
        await asyncio.sleep(0.3)
        pose0 = world.true_pose("r1")
        for i in range(N):
            attacker.publish(T.CMD_VEL, m.CmdVel(stamp=1e9 + i, v=0.5, w=0.0))
        for _ in range(100):
            await asyncio.sleep(0.02)
            await sim.step_once()
            if sim.rec.refused_commands >= N:
                break
        assert sim.rec.refused_commands == N
        p = world.true_pose("r1")
        assert math.hypot(p.x - pose0.x, p.y - pose0.y) < 1e-9
    finally:
        await attacker.close()
        await sim_bus.close()


async def test_local_subscription_takes_only_this_process(tmp_path):
    """The in-process base driver's cmd_vel: another session's put never arrives, the own one does."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    daemon = await Bus.open("r1", mode="peer", listen=[ep])
    other = await Bus.open("r1", mode="client", connect=[ep])
    try:
        local = daemon.subscribe(T.CMD_VEL, local=True)
        remote_seen = daemon.subscribe(T.CMD_VEL)
        await asyncio.sleep(0.3)
        for i in range(N):
            other.publish(T.CMD_VEL, m.CmdVel(stamp=1e9 + i, v=0.5, w=0.0))
        daemon.publish(T.CMD_VEL, m.CmdVel(stamp=1.0, v=0.0, w=0.0))
        for _ in range(100):
            if remote_seen.received + len(remote_seen._inbox) >= N + 1:
                break
            await asyncio.sleep(0.02)
        assert len(remote_seen.drain()) == N + 1            # the bus carried all of them ...
        got = local.drain()
        assert [c.stamp for c in got] == [1.0]               # ... the driver took only its own
    finally:
        await other.close()
        await daemon.close()


async def test_p2os_driver_obeys_only_its_daemon(tmp_path):
    """The real P2OS driver in the daemon, on the simulator's byte-level Pioneer (a pty), with no ACL
    at all: N foreign cmd_vels on the bus (stamped 1e9, v 0.5) never become a motion command on the
    wire; the driver takes the navigator's in-process commands only."""
    from drivers.p2os.packets import Cmd
    from services.sim.serial_rig import SerialRig
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = S.load_scenario(None)
    g = S.load_world(sc)
    world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                  start=(1.0, 1.5, 0.0), seed=1, robot=S.robot_spec(sc)))
    rig = SerialRig()
    overrides = await rig.start(world)
    (tmp_path / "navd.toml").write_text(C.to_toml(C.deep_merge({
        "bus": {"listen": [ep]}, "map": {"file": str(ROOT / "configs" / "maps" / "demo_world.yaml")}}, overrides)))
    stop = asyncio.Event()
    daemon = asyncio.create_task(app.run(C.load(tmp_path / "navd.toml"), stop))
    watch = attacker = None
    try:
        for _ in range(300):
            try:
                watch = await Bus.open("r1", mode="client", connect=[ep], extra={"connect": {"timeout_ms": 500}})
                break
            except zenoh.ZError:
                assert not daemon.done(), daemon.result()
                await asyncio.sleep(0.2)
        attacker = await Bus.open("r1", mode="client", connect=[ep])
        rig.attach(watch)
        await rig.ready()
        for _ in range(5):
            await rig.step_once()
        pose0 = world.true_pose("r1")
        first = len(rig.pioneer.stats.commands)
        for i in range(N):
            attacker.publish(T.CMD_VEL, m.CmdVel(stamp=1e9 + i, v=0.5, w=0.5))
            if i % 10 == 0:
                await rig.step_once()
        for _ in range(10):
            await rig.step_once()
        wire = [c for _, c in list(rig.pioneer.stats.commands)[first:]]
        moving = [c for c in wire if c.cmd in (Cmd.VEL, Cmd.RVEL, Cmd.VEL2) and c.arg not in (0, None)]
        assert any(c.cmd in (Cmd.VEL, Cmd.RVEL, Cmd.VEL2) for c in wire), "the driver sent no velocity at all"
        assert moving == [], f"foreign cmd_vel reached the base: {moving[:5]}"
        p = world.true_pose("r1")
        assert math.hypot(p.x - pose0.x, p.y - pose0.y) < 1e-6
    finally:
        for b in (watch, attacker):
            if b is not None:
                await b.close()
        stop.set()
        assert await asyncio.wait_for(daemon, 30) == 0
        await rig.stop()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")
async def test_roles_by_certificate_common_name(tmp_path):
    """mTLS names the user: the operator's certificate may engage the estop, a viewer's may not."""
    from tests.integration.test_tls import _certs
    _certs(tmp_path)
    for cn in ("op-cert", "viewer-cert"):
        for args in (["req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", f"/CN={cn}",
                      "-keyout", f"{cn}.key", "-out", f"{cn}.csr"],
                     ["x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
                      "-days", "2", "-extfile", "client.ext", "-out", f"{cn}.crt"]):
            (tmp_path / "client.ext").write_text("extendedKeyUsage=clientAuth\n")
            subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)
    ep = f"tls/127.0.0.1:{free_port()}"
    (tmp_path / "navd.toml").write_text(C.to_toml({
        "bus": {"listen": [ep], "tls": {"listen_certificate": "server.crt", "listen_private_key": "server.key",
                                        "root_ca_certificate": "ca.crt", "enable_mtls": True},
                "acl": {"enabled": True, "operators_cn": ["op-cert"], "viewers_cn": ["viewer-cert"]}},
        "map": {"file": str(ROOT / "configs" / "maps" / "open_room.yaml")}}))
    stop = asyncio.Event()
    daemon = asyncio.create_task(app.run(C.load(tmp_path / "navd.toml"), stop))

    def navctl(cn: str, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "navd.navctl", "--connect", ep, "--tls-ca", str(tmp_path / "ca.crt"),
                               "--tls-cert", str(tmp_path / f"{cn}.crt"), "--tls-key", str(tmp_path / f"{cn}.key"),
                               *args], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    try:
        for _ in range(300):
            out = await asyncio.to_thread(navctl, "viewer-cert", "status", "--json")
            if out.returncode == 0:
                break
            assert not daemon.done(), daemon.result()
            await asyncio.sleep(0.3)
        assert out.returncode == 0 and '"estop":false' in out.stdout.replace(" ", ""), out.stderr
        out = await asyncio.to_thread(navctl, "viewer-cert", "estop")
        assert out.returncode == 1 and "takes no estop" in out.stderr, out.stderr
        out = await asyncio.to_thread(navctl, "op-cert", "estop")
        assert out.returncode == 0, out.stderr
        out = await asyncio.to_thread(navctl, "viewer-cert", "status", "--json")
        assert out.returncode == 0 and '"estop":true' in out.stdout.replace(" ", ""), out.stdout + out.stderr
    finally:
        stop.set()
        assert await asyncio.wait_for(daemon, 30) == 0


async def test_a_device_cannot_hold_the_daemons_liveliness_tokens(tmp_path):
    # A devices login (the simulator, remote drivers) may declare its own token under alive/, but
    # one it declared as alive/daemon was seen by every viewer as the daemon, even after the
    # daemon's own token had gone.
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = _config(tmp_path, ep)
    daemon = await Bus.open("r1", mode="peer", listen=[ep], extra=cfg.zenoh_extra())
    sim = viewer = None
    try:
        sim = await _client(ep, "sim", tmp_path)
        tokens = [sim.session.liveliness().declare_token(T.alive_key("r1", n)) for n in ("daemon", "planner", "sim")]
        viewer = await _client(ep, "viewer", tmp_path)
        seen: list[str] = []
        for _ in range(30):
            seen = sorted(str(r.ok.key_expr) for r in viewer.session.liveliness().get("navd/r1/alive/**", timeout=1.0)
                          if r.ok is not None)
            if seen:
                break
            await asyncio.sleep(0.1)
        assert seen == [T.alive_key("r1", "sim")]
        for t in tokens:
            t.undeclare()
    finally:
        for b in (viewer, sim, daemon):
            if b is not None:
                await b.close()
