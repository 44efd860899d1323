"""Persistence: mapper export/import/age, the snapshot format and its checks, the state keeper's restore."""
from __future__ import annotations

import logging
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd import mapper
from navd import navigator as nav
from navd import persist as P
from navd.grid import Grid
from navd.mapper import MapperConfig, MapperError, ObjectMapper
from navd.nodes.mapper_node import MapperNode
from navd.nodes.navigator_node import NavigatorNode
from navd.nodes.persist_node import StateKeeper
from navd.nodes.planner_node import PlannerNode
from navd.planner import PathPlanner
from navd.robot import RobotGeometry

CFG = MapperConfig(threshold=3.0, ageing=0.5, static_threshold=5.0)


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    mapper.warm_up()


def _learned(cfg: MapperConfig = CFG, scans: int = 12, seed: int = 0, shape=(30, 40)) -> ObjectMapper:
    rng = np.random.default_rng(seed)
    om = ObjectMapper(shape, 0.1, (0.0, 0.0), None, cfg)
    ang = np.linspace(-1.5, 1.5, 61)
    for k in range(scans):
        r = np.where(rng.random(61) < 0.7, 1.2 + 0.3 * np.sin(3 * ang), np.inf)
        om.update((2.0 + 0.02 * k, 1.5, 0.3), r, ang, 8.0, float(k))
    return om


def _same(a: ObjectMapper, b: ObjectMapper) -> None:
    assert np.array_equal(a.counts, b.counts)
    assert np.array_equal(a.objects, b.objects)
    assert np.array_equal(a.static_mask(), b.static_mask())
    assert a.n_objects == b.n_objects      # (n_live may differ: the kernel prunes static cells lazily)


def test_export_import_round_trip_and_identical_future():
    a = _learned()
    assert a.n_objects > 10 and a.static_mask().any()
    b = ObjectMapper(a.shape, a.resolution, a.origin, None, CFG)
    upd = b.import_counts(*a.export_counts())
    assert len(upd.added) == a.n_objects
    _same(a, b)
    ang = np.linspace(-1.5, 1.5, 61)
    for k in range(20):            # the restored mapper goes on exactly as the original would
        r = np.full(61, 2.5 if k % 2 else np.inf)
        ua = a.update((2.3, 1.5, 0.3), r, ang, 8.0, 100.0 + k)
        ub = b.update((2.3, 1.5, 0.3), r, ang, 8.0, 100.0 + k)
        for x, y in ((ua.added, ub.added), (ua.removed, ub.removed)):
            assert sorted(map(tuple, x.tolist())) == sorted(map(tuple, y.tolist()))
    _same(a, b)


def test_import_follows_this_config_and_walls():
    a = _learned()
    walls = np.zeros(a.shape, bool)
    some = np.argwhere(a.objects)[0]
    walls[tuple(some)] = True
    plain = MapperConfig(threshold=3.0, ageing=0.5)          # no static option: flags are dropped
    b = ObjectMapper(a.shape, a.resolution, a.origin, walls, plain)
    b.import_counts(*a.export_counts())
    assert not b.static_mask().any() and not b.objects[tuple(some)]
    assert b.counts.max() <= plain.cap
    assert b.n_objects == a.n_objects - 1
    with pytest.raises(MapperError, match="outside"):
        b.import_counts(np.array([a.shape[0] * a.shape[1]]), np.array([5]), np.array([], np.int32))
    with pytest.raises(MapperError):
        b.import_counts(np.array([1, 2]), np.array([5]), np.array([], np.int32))


@given(n=st.integers(0, 40))
@settings(max_examples=25, deadline=None)
def test_age_equals_scans_without_hits(n):
    a = _learned(MapperConfig(threshold=3.0, ageing=0.3, static_threshold=5.5))
    b = ObjectMapper(a.shape, a.resolution, a.origin, None, a.cfg)
    b.import_counts(*a.export_counts())
    ang = np.linspace(-1.5, 1.5, 61)
    removed = set()
    for k in range(n):
        removed |= {tuple(c) for c in a.update((2.0, 1.5, 0.0), np.full(61, np.inf), ang, 8.0, 50.0 + k).removed}
    upd = b.age(n)
    assert {tuple(c) for c in upd.removed} == removed
    _same(a, b)


def _snapshot(goal=True) -> P.Snapshot:
    om = _learned()
    c, q, s = om.export_counts()
    g = P.GoalRecord(goal_id="g7", x=3.0, y=2.0, theta=None, tolerance=0.2, state="follow_path", stamp=4.0) \
        if goal else None
    return P.Snapshot(saved_at=1000.0, prior="ab" * 32, prior_source="room.yaml", resolution=0.1, prior_width=36,
                      prior_height=28, grow=(2, 4, 0, 0), width=40, height=30, cells=P.pack(c), counts=P.pack(q),
                      static=P.pack(s), scans=om.scans, scan_period=0.1, goal=g)


def test_encode_decode_round_trip():
    snap = _snapshot()
    back = P.decode(P.encode(snap))
    assert back == snap
    for x, y in zip(back.arrays(), snap.arrays()):
        assert np.array_equal(x, y)


def test_every_truncation_and_bit_flip_is_a_clear_error():
    data = P.encode(_snapshot())
    for n in sorted({0, 1, 7, 8, 23, 24, 25, len(data) // 2, len(data) - 1}):
        with pytest.raises(P.PersistError, match="truncated"):
            P.decode(data[:n])
    rng = np.random.default_rng(1)
    for pos in rng.integers(P._HEADER.size, len(data), 40):
        bad = bytearray(data)
        bad[pos] ^= 0x10
        with pytest.raises(P.PersistError, match="corrupt"):
            P.decode(bytes(bad))
    with pytest.raises(P.PersistError, match="not a navd state file"):
        P.decode(b"PK\x03\x04" + data[4:])
    with pytest.raises(P.PersistError, match="format version 99"):
        P.decode(data[:8] + struct.pack("<I", 99) + data[12:])


@given(st.binary(max_size=200))
@settings(max_examples=200, deadline=None)
def test_garbage_is_always_a_persist_error(blob):
    with pytest.raises(P.PersistError):
        P.decode(blob)
    with pytest.raises(P.PersistError):       # with a valid header in front: the body's checks answer
        P.decode(P._HEADER.pack(P.MAGIC, P.FORMAT_VERSION, __import__("zlib").crc32(blob), len(blob)) + blob)


def test_schema_valid_but_inconsistent_is_refused():
    import msgspec
    snap = _snapshot()
    for change, what in ((dict(width=41), "geometry"), (dict(cells=b"\x01\x02\x03"), "whole number"),
                         (dict(counts=P.pack(np.array([1]))), "cells but"),
                         (dict(static=P.pack(np.array([40 * 30]))), "off the"),
                         (dict(resolution=float("nan")), "resolution"), (dict(grow=(-1, 0, 0, 0)), "geometry")):
        body = msgspec.msgpack.encode(msgspec.structs.replace(snap, **change))
        data = P._HEADER.pack(P.MAGIC, P.FORMAT_VERSION, __import__("zlib").crc32(body), len(body)) + body
        with pytest.raises(P.PersistError, match=what):
            P.decode(data)


def test_prior_mismatch_and_scans_away():
    snap = _snapshot()
    assert P.growth_from_prior(snap, "ab" * 32, (28, 36)) == (2, 4, 0, 0)
    with pytest.raises(P.PersistError, match="another prior map .room.yaml."):
        P.growth_from_prior(snap, "cd" * 32, (28, 36), "other.yaml")
    assert P.scans_away(snap, 1003.0) == 30 and P.scans_away(snap, 900.0) == 0


def test_write_atomic_replaces_and_leaves_no_temp(tmp_path):
    f = tmp_path / P.FILE_NAME
    P.write_atomic(f, b"one")
    P.write_atomic(f, b"two")
    assert f.read_bytes() == b"two" and [p.name for p in tmp_path.iterdir()] == [P.FILE_NAME]
    assert P.read(tmp_path / "absent") is None


# -- the state keeper: save, then restore into a fresh set of cores ------------------------------

def _prior() -> Grid:
    data = np.zeros((40, 50), np.int8)
    data[0, :] = data[-1, :] = 100
    return Grid(data, 0.1, (0.0, 0.0), "box.yaml")


def _daemon(prior: Grid, tmp_path, cfg: MapperConfig = CFG):
    core = PathPlanner(prior, geometry=RobotGeometry(radius=0.15, safety=0.05))
    om = ObjectMapper(prior.shape, prior.resolution, prior.origin, core.cspace.walls.copy(), cfg)
    mn, pn = MapperNode(None, om), PlannerNode(None, core)
    navn = NavigatorNode(None, nav.NavigatorConfig())
    return StateKeeper(tmp_path, 1.0, prior, mn, pn, navn), core, om, mn, navn


def test_keeper_restores_grown_map_objects_cspace_and_goal(tmp_path):
    prior = _prior()
    k1, core, om, mn, navn = _daemon(prior, tmp_path)
    for pads in ((0, 5, 0, 0), (3, 0, 0, 2)):          # two growths while running, as the planner does
        core.grow(*pads)
        g = core.grid
        mn._regrid(type("G", (), {"version": core.version, "grow": pads, "width": g.width, "height": g.height})())
    ang = np.linspace(-1.5, 1.5, 91)
    for k in range(10):
        om.update((2.0, 2.0, 0.0), np.full(91, 1.0), ang, 8.0, float(k))
        mn._track_period(0.1 * k)
    added = np.argwhere(om.objects)
    core.apply_objects(added, np.zeros((0, 2), np.int64), version=mn.version)
    navn.s, _ = nav.step(nav.step(navn.s, nav.MapReady(stamp=0.0), navn.cfg)[0],
                         nav.GoalReceived(stamp=1.0, goal_id="g1", x=3.0, y=2.5), navn.cfg)
    k1.save_now()
    assert k1.saves == 1 and k1.last_save_ms is not None

    k2, core2, om2, mn2, navn2 = _daemon(prior, tmp_path)
    goal = k2.restore(age_on_restore=False)
    assert goal is not None and goal.goal_id == "g1" and (goal.x, goal.y) == (3.0, 2.5)
    assert core2.grid.shape == core.grid.shape and core2.grid.origin == core.grid.origin
    assert om2.shape == om.shape and om2.origin == om.origin
    assert np.array_equal(om2.objects, om.objects) and k2.restored_cells == len(added) > 20
    assert np.array_equal(core2.cspace.objects, core.cspace.objects)
    assert np.array_equal(core2.cspace.blocked, core.cspace.blocked)
    assert mn2.version == core2.version and abs(mn2.scan_period - 0.1) < 1e-9
    # the restored goal is not saved again as active: the next run will not abort it twice
    k2.save_now()
    k3, *_ = _daemon(prior, tmp_path)
    assert k3.restore(age_on_restore=False) is None


def test_keeper_ages_for_the_time_away(tmp_path):
    prior = _prior()
    cfg = MapperConfig(threshold=3.0, ageing=0.5)
    k1, core, om, mn, _ = _daemon(prior, tmp_path, cfg)
    ang = np.linspace(-1.5, 1.5, 91)
    for k in range(15):                                       # to the cap of 6
        om.update((2.0, 2.0, 0.0), np.full(91, 1.0), ang, 8.0, 0.1 * k)
        mn._track_period(0.1 * k)
    k1.save_now()
    saved_at = P.read(k1.path).saved_at
    k2, core2, om2, *_ = _daemon(prior, tmp_path, cfg)
    k2.restore(age_on_restore=True, now=saved_at + 0.25)       # 2 scans: still objects (cap 6 -> 5)
    assert om2.n_objects == om.n_objects
    k3, core3, om3, *_ = _daemon(prior, tmp_path, cfg)
    k3.restore(age_on_restore=True, now=saved_at + 60.0)       # long gone
    assert om3.n_objects == 0 and not core3.cspace.objects.any()


@pytest.mark.parametrize("damage", ["truncate", "flip", "foreign", "other_map"])
def test_keeper_ignores_a_bad_file_with_one_line(tmp_path, caplog, damage):
    prior = _prior()
    k1, core, om, *_ = _daemon(prior, tmp_path)
    ang = np.linspace(-1.5, 1.5, 91)
    for k in range(6):
        om.update((2.0, 2.0, 0.0), np.full(91, 1.0), ang, 8.0, float(k))
    k1.save_now()
    data = k1.path.read_bytes()
    if damage == "truncate":
        k1.path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        k1.path.write_bytes(data[:-3] + bytes([data[-3] ^ 1]) + data[-2:])
    elif damage == "foreign":
        k1.path.write_bytes(b"some other program's file")
    else:
        prior = Grid(prior.data, 0.05, prior.origin, "fine.yaml")      # same cells, another resolution
    k2, core2, om2, *_ = _daemon(prior, tmp_path)
    with caplog.at_level(logging.INFO, logger="navd.state"):
        assert k2.restore(age_on_restore=False) is None
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "ignored" in errors[0].getMessage() and "empty learned map" in errors[0].getMessage()
    assert om2.n_objects == 0 and not core2.cspace.objects.any()
    assert (tmp_path / (P.FILE_NAME + ".rejected")).exists() and not k2.path.exists()


@pytest.mark.parametrize("text, key", [("[state]\nsave_period_s = 0\n", "state.save_period_s"),
                                       ("[state]\nsave_period_s = inf\n", "state.save_period_s"),
                                       ("[state]\ndir = 'bad.toml'\n", "state.dir"),
                                       ("[state]\nage_on_restore = 'yes'\n", "state.age_on_restore"),
                                       ("[state]\nfolder = 'x'\n", "state.folder")])
def test_state_config_is_checked(tmp_path, text, key):
    from navd import config as C
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(C.ConfigError, match=key.replace(".", r"\.")):
        C.load(f)
    ok = C.from_dict({"state": {"dir": "state", "save_period_s": 2.0}}, base_dir=str(tmp_path))
    assert ok.path(ok.state.dir) == tmp_path / "state" and not ok.state.age_on_restore


def test_the_estop_survives_a_restart_even_when_the_map_in_the_file_is_refused(tmp_path):
    prior = _prior()
    k1, _, _, _, navn = _daemon(prior, tmp_path)
    navn.s, _ = nav.step(navn.s, nav.EstopReceived(stamp=1.0, engaged=True), navn.cfg)
    k1.save_now()
    assert P.read(k1.path).estop is True
    k2, *_ = _daemon(prior, tmp_path)
    k2.restore(age_on_restore=False)
    assert k2.restored_estop is True
    other = Grid(np.zeros((40, 50), np.int8), 0.1, (0.0, 0.0), "other.yaml")   # another prior map
    k3, *_ = _daemon(other, tmp_path)
    k3.restore(age_on_restore=False)
    assert k3.restored_estop is True and k3.restored_cells == 0
    # released and saved: the next start is not engaged
    k4, _, _, _, navn4 = _daemon(prior, tmp_path / "b")
    k4.save_now()
    k5, *_ = _daemon(prior, tmp_path / "b")
    k5.restore(age_on_restore=False)
    assert k5.restored_estop is False


def test_a_goal_or_estop_change_asks_the_keeper_to_save_at_once():
    navn = NavigatorNode(None, nav.NavigatorConfig())
    pubs = type("P", (), {"put": lambda self, c: None, "matching": lambda self: True})
    navn._cmd = navn._state_pub = navn._targ = navn._plan_req = navn._result_pub = pubs()
    navn._apply(nav.MapReady(stamp=0.0))
    navn.persist_due.clear()
    navn._apply(nav.GoalReceived(stamp=1.0, goal_id="g", x=1.0, y=1.0))
    assert navn.persist_due.is_set()                  # a goal began
    navn.persist_due.clear()
    navn._apply(nav.EstopReceived(stamp=1.1, engaged=True))
    assert navn.persist_due.is_set()                  # the e-stop engaged
    navn.persist_due.clear()
    navn._apply(nav.CancelReceived(stamp=1.2, goal_id="g"))
    assert navn.persist_due.is_set()                  # the goal ended


def test_a_state_file_that_is_not_a_regular_file_is_a_clear_error_not_a_hang(tmp_path):
    import os
    fifo = tmp_path / P.FILE_NAME
    os.mkfifo(fifo)                           # a read of it would wait for a writer for ever
    with pytest.raises(P.PersistError, match="named pipe"):
        P.read(fifo)
    assert P.read(tmp_path / "absent") is None


def test_a_state_dir_removed_while_running_is_made_again_and_the_estop_still_kept(tmp_path):
    import shutil
    prior = _prior()
    k1, _, _, _, navn = _daemon(prior, tmp_path / "state")
    k1.save_now()
    shutil.rmtree(tmp_path / "state")                 # a clean-up while the daemon runs
    navn.s, _ = nav.step(navn.s, nav.EstopReceived(stamp=1.0, engaged=True), navn.cfg)
    k1.save_now()
    assert k1.saves == 2 and P.read(k1.path).estop is True


class _Errors:
    def __init__(self) -> None:
        self.said: list[tuple[str, str, str]] = []

    def report_error(self, source: str, kind: str, detail: str, goal_id: str | None = None) -> None:
        self.said.append((source, kind, detail))


def test_a_save_that_fails_is_said_on_errors_once_per_spell_and_again_for_an_estop(tmp_path):
    import shutil
    prior = _prior()
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the state dir should be")
    k, _, _, _, navn = _daemon(prior, blocker)
    k.bus = errs = _Errors()
    k.save_now()
    k.save_now()                                       # the same failure again: said once
    assert [(s, kind) for s, kind, _ in errs.said] == [("state", "save_failed")]
    assert "not-a-dir" in errs.said[0][2] and "e-stop" not in errs.said[0][2]
    navn.s, _ = nav.step(navn.s, nav.EstopReceived(stamp=1.0, engaged=True), navn.cfg)
    k.save_now()                                       # the e-stop would not survive: said again
    assert len(errs.said) == 2 and "e-stop (engaged)" in errs.said[1][2]
    blocker.unlink()                                   # the disk is back: saved, and a new spell is said anew
    k.save_now()
    assert k.saves == 1 and P.read(k.path).estop is True
    shutil.rmtree(k.dir)
    blocker.write_text("again")
    navn.s, _ = nav.step(navn.s, nav.EstopReceived(stamp=2.0, engaged=False), navn.cfg)
    k.save_now()
    assert len(errs.said) == 3
