"""Object mapper: threshold crossing, ageing, protected walls, static option, change reports."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navd import mapper
from navd.mapper import SCALE, MapperConfig, MapperError, ObjectMapper

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data"

RES = 0.1
# The laser sits at the centre of cell (10, 5); a 1.0 m beam straight ahead ends at the centre of
# cell (10, 15).
POSE = (0.55, 1.05, 0.0)
TARGET = (10, 15)


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    mapper.warm_up()


def new(cfg: MapperConfig = MapperConfig(), walls: np.ndarray | None = None, shape=(20, 20)) -> ObjectMapper:
    return ObjectMapper(shape, RES, (0.0, 0.0), walls, cfg)


def reported(a: np.ndarray) -> set[tuple[int, int]]:
    """A MapUpdate cell list: (N, 2) int32, each cell once."""
    assert a.dtype == np.int32
    out = cells_set(a)
    assert len(out) == len(a)
    return out


def beam(m: ObjectMapper, hit: bool = True, k: int = 0, n: int = 1) -> mapper.MapUpdate:
    """n beams at bearing 0: 1.0 m (a hit on TARGET) or no return."""
    r = np.full(n, 1.0 if hit else np.inf)
    return m.update(POSE, r, np.zeros(n), 8.0, float(k))


def cells_set(a: np.ndarray) -> set[tuple[int, int]]:
    assert a.ndim == 2 and a.shape[1] == 2
    return {(int(y), int(x)) for y, x in a}


# -- threshold and ageing -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "cfg, appear",
    [(MapperConfig(), 11), (MapperConfig.simulation(), 8), (MapperConfig(threshold=1.0), 1)],
)
def test_threshold_crossing_happens_exactly_when_computed(cfg: MapperConfig, appear: int) -> None:
    assert cfg.scans_to_appear() == appear
    m = new(cfg)
    for k in range(1, appear + 3):
        u = beam(m, k=k)
        if k < appear:
            assert not m.objects[TARGET] and len(u.added) == 0, k
        elif k == appear:
            assert m.objects[TARGET] and reported(u.added) == {TARGET}, k
        else:
            assert m.objects[TARGET] and len(u.added) == 0
        assert u.hits == 1 and u.off_map_hits == 0
    # counts follow c_k = 1 + (1 - ageing)(k - 1)
    k = appear + 2
    assert m.counts[TARGET] == pytest.approx(min(cfg.cap, 1 + (1 - cfg.ageing) * (k - 1)), abs=1e-4)


def test_counts_are_capped_and_vanish_after_the_computed_number_of_scans() -> None:
    for cfg, vanish in ((MapperConfig(), 101), (MapperConfig.simulation(), 51)):
        m = new(cfg)
        for k in range(60):
            beam(m, k=k)
        assert m.counts[TARGET] == pytest.approx(cfg.cap)
        assert cfg.cap == 2 * cfg.threshold
        assert cfg.scans_to_vanish() == vanish
        for k in range(1, vanish + 5):
            u = beam(m, hit=False, k=k)
            if k < vanish:
                assert m.objects[TARGET] and len(u.removed) == 0, k
            elif k == vanish:
                assert not m.objects[TARGET] and reported(u.removed) == {TARGET}
            else:
                assert len(u.removed) == 0
            assert u.hits == 0 and u.no_returns == 1
        # it keeps ageing to zero and leaves the live list
        for _ in range(200):
            beam(m, hit=False)
        assert m.counts[TARGET] == 0 and m.n_live == 0 and m.n_objects == 0


def test_a_count_exactly_at_threshold_vanishes_after_one_scan() -> None:
    cfg = MapperConfig(threshold=2.0, ageing=0.5, max_count=2.0)
    m = new(cfg)
    beam(m)
    beam(m)  # 1 -> 0.5 + 1 = 1.5
    beam(m)  # 1.0 + 1 = 2.0 -> object
    assert m.objects[TARGET] and m.counts[TARGET] == 2.0
    assert cfg.scans_to_vanish(2.0) == 1
    u = beam(m, hit=False)
    assert reported(u.removed) == {TARGET}


def reference_counts(cfg: MapperConfig, pattern: list[int]) -> list[tuple[int, bool, bool]]:
    """The module docstring's rule, for one cell, in its integer units: (count, object, static)."""
    thr, age = round(cfg.threshold * SCALE), round(cfg.ageing * SCALE)
    cap = round(cfg.cap * SCALE)
    st_q = None if cfg.static_threshold is None else round(cfg.static_threshold * SCALE)
    mh = cfg.max_hits_per_scan
    c, static, out = 0, False, []
    for h in pattern:
        if not static:
            c = max(0, c - age)
        hits = h if mh is None else min(h, mh)
        c = min(cap, c + hits * SCALE)
        obj = c >= thr
        if not obj:
            static = False
        if st_q is not None and obj and c >= st_q:
            static = True
        out.append((c, obj, static))
    return out


@settings(max_examples=80, deadline=None)
@given(
    thr=st.floats(0.5, 12.0),
    age=st.floats(0.0, 1.5),
    extra=st.floats(0.0, 10.0),
    static_frac=st.one_of(st.none(), st.floats(0.0, 1.0)),
    max_hits=st.one_of(st.none(), st.integers(1, 3)),
    pattern=st.lists(st.integers(0, 3), min_size=1, max_size=120),
)
def test_single_cell_matches_the_documented_rule(thr, age, extra, static_frac, max_hits, pattern) -> None:
    age = 0.0 if age < 1e-3 else age
    cap = thr + extra
    static = None if static_frac is None else thr + static_frac * extra
    cfg = MapperConfig(threshold=thr, ageing=age, max_count=cap, static_threshold=static,
                       max_hits_per_scan=max_hits)
    m = new(cfg)
    was = False
    for k, (h, (c_ref, obj_ref, st_ref)) in enumerate(zip(pattern, reference_counts(cfg, pattern))):
        if h:
            u = m.update(POSE, np.full(h, 1.0), np.zeros(h), 8.0, float(k))
        else:
            u = beam(m, hit=False, k=k)
        assert int(m._q[TARGET]) == c_ref
        assert m.counts[TARGET] == pytest.approx(c_ref / SCALE, abs=1e-4)
        assert bool(m.objects[TARGET]) == obj_ref
        assert bool(m.static_mask()[TARGET]) == st_ref
        assert reported(u.added) == ({TARGET} if obj_ref and not was else set())
        assert reported(u.removed) == ({TARGET} if was and not obj_ref else set())
        was = obj_ref


def test_one_hit_per_cell_per_scan_by_default() -> None:
    m = new()
    u = beam(m, n=5)
    assert u.hits == 5 and m.counts[TARGET] == 1.0
    m = new(MapperConfig(max_hits_per_scan=None))
    beam(m, n=5)
    assert m.counts[TARGET] == 5.0
    m = new(MapperConfig(max_hits_per_scan=2))
    beam(m, n=5)
    assert m.counts[TARGET] == 2.0


def test_zero_ageing_never_forgets() -> None:
    m = new(MapperConfig(ageing=0.0))
    for _ in range(10):
        beam(m)
    assert m.objects[TARGET]
    assert MapperConfig(ageing=0.0).scans_to_vanish() is None
    for _ in range(300):
        beam(m, hit=False)
    assert m.objects[TARGET]


# -- walls and the static option ----------------------------------------------------------------


def test_walls_never_become_objects_and_never_age() -> None:
    walls = np.zeros((20, 20), dtype=bool)
    walls[TARGET] = True
    m = new(walls=walls)
    for k in range(50):
        u = beam(m, k=k, n=3)
        assert u.hits == 3 and u.wall_hits == 3 and len(u.added) == 0
    assert not m.objects.any() and m.counts[TARGET] == 0 and m.n_live == 0
    for _ in range(300):
        beam(m, hit=False)
    assert m.walls[TARGET] and np.array_equal(m.walls, walls)
    with pytest.raises(ValueError):
        m.objects[0, 0] = True  # read-only view


def test_set_walls_drops_objects_on_new_wall_cells() -> None:
    m = new()
    for _ in range(12):
        beam(m)
    assert m.objects[TARGET]
    walls = np.zeros((20, 20), dtype=bool)
    walls[TARGET] = True
    u = m.set_walls(walls)
    assert reported(u.removed) == {TARGET}
    assert not m.objects[TARGET] and m.counts[TARGET] == 0 and m.n_objects == 0 and m.n_live == 0


def test_static_option_stops_ageing_of_established_objects() -> None:
    cfg = MapperConfig(static_threshold=15.0)
    m = new(cfg)
    plain = new()
    for k in range(30):
        beam(m, k=k)
        beam(plain, k=k)
    assert m.static_mask()[TARGET] and not plain.static_mask().any()
    assert m.n_live == 0  # static cells leave the ageing list
    for k in range(500):
        u = beam(m, hit=False, k=k)
        assert len(u.removed) == 0
        beam(plain, hit=False, k=k)
    assert m.objects[TARGET] and m.counts[TARGET] == pytest.approx(20.0)
    assert not plain.objects[TARGET]
    # an object that never reached the static threshold still ages away
    m2 = new(cfg)
    for _ in range(13):  # count 1 + 12 * 0.9 = 11.8 < 15
        beam(m2)
    assert m2.objects[TARGET] and not m2.static_mask()[TARGET]
    for _ in range(30):
        beam(m2, hit=False)
    assert not m2.objects[TARGET]


def _static_in_view(release: int) -> ObjectMapper:
    m = new(MapperConfig(static_threshold=15.0, age_in_view_only=True, static_release_scans=release))
    for k in range(30):
        beam(m, k=k)
    assert m.static_mask()[TARGET] and m.counts[TARGET] == pytest.approx(20.0)
    return m


def test_a_static_object_seen_empty_release_scans_in_a_row_ages_again() -> None:
    # a person stood at TARGET long enough to become static, then walked on: the beam now goes
    # through the cell (1.4 m: seen empty) or hits nothing (inf: seen empty too)
    m = _static_in_view(release=5)
    for k in range(4):
        u = m.update(POSE, np.array([1.4 if k % 2 else np.inf]), np.zeros(1), 8.0, 40.0 + k)
        assert len(u.removed) == 0 and m.static_mask()[TARGET]
        assert m.counts[TARGET] == pytest.approx(20.0)            # a static count does not age
    # scans that do not see it (turned away, occluded) count neither way
    m.update((0.55, 1.05, math.pi), np.full(5, np.inf), np.linspace(-math.pi / 2, math.pi / 2, 5), 8.0, 50.0)
    m.update(POSE, np.array([0.5]), np.zeros(1), 8.0, 51.0)
    assert m.static_mask()[TARGET]
    m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 52.0)    # the 5th scan that sees it empty
    assert not m.static_mask()[TARGET] and m.objects[TARGET]
    assert m.counts[TARGET] == pytest.approx(19.9)                # released, it ages in that scan
    gone = None
    for k in range(200):
        if len(m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 60.0 + k).removed):
            gone = k + 1
            break
    assert gone == MapperConfig().scans_to_vanish(19.9)            # then as any other object
    assert m.n_objects == 0


def test_a_hit_starts_the_release_count_again_so_a_thin_leg_stays() -> None:
    # a chair leg: the beams miss it in 4 scans of 5 (it is seen empty then) and hit it in the 5th
    m = _static_in_view(release=5)
    for k in range(200):
        if k % 5 == 4:
            beam(m, k=k)
        else:
            m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, float(k))
    assert m.static_mask()[TARGET] and m.counts[TARGET] == pytest.approx(20.0)


@pytest.mark.parametrize("release, in_view", [(0, True), (5, False)])
def test_without_release_or_without_ageing_in_view_a_static_object_stays_for_good(release, in_view) -> None:
    m = new(MapperConfig(static_threshold=15.0, age_in_view_only=in_view, static_release_scans=release))
    for k in range(30):
        beam(m, k=k)
    assert m.n_live == 0          # static cells leave the ageing list: nothing can release them
    for k in range(300):
        u = m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 40.0 + k)
        assert len(u.removed) == 0
    assert m.static_mask()[TARGET] and m.counts[TARGET] == pytest.approx(20.0)


def test_release_survives_persistence_and_growth() -> None:
    m = _static_in_view(release=3)
    m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 40.0)    # one of three seen
    idx, q, st_idx = m.export_counts()
    m2 = new(m.cfg)
    m2.import_counts(idx, q, st_idx)
    assert m2.static_mask()[TARGET] and m2.n_live == 1            # listed, so it can be released
    m2.grow(2, 3, 0, 0)
    target = (TARGET[0] + 2, TARGET[1] + 3)
    assert m2.static_mask()[target]
    for k in range(3):                                             # the world did not move
        m2.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 50.0 + k)
    assert not m2.static_mask()[target] and m2.counts[target] == pytest.approx(19.9)


# -- ray clearing -------------------------------------------------------------------------------


def test_clear_along_ray_removes_objects_the_laser_sees_through() -> None:
    cfg = MapperConfig(clear_along_ray=2.0, static_threshold=15.0)
    walls = np.zeros((20, 20), dtype=bool)
    walls[10, 8] = True
    m = new(cfg, walls=walls)
    for k in range(30):
        beam(m, k=k)  # TARGET (10, 15) becomes a static object
    assert m.static_mask()[TARGET]
    # now the beam goes 1.5 m: it passes through TARGET and ends at (10, 20)... off the grid, so
    # use 1.2 m -> ends in (10, 17); (10, 15) and (10, 16) are crossed, the wall is skipped
    removed = set()
    for k in range(6):
        u = m.update(POSE, np.array([1.2]), np.zeros(1), 8.0, float(k))
        removed |= reported(u.removed)
    assert removed == {TARGET}
    assert not m.objects[TARGET] and not m.static_mask()[TARGET]
    assert m.counts[TARGET] == pytest.approx(20.0 - 6 * 2.0)  # static: cleared, not aged
    assert m.counts[10, 17] > 0  # the endpoint is counted, not cleared
    # no longer static, it now ages as well as being cleared: 8 - 4 * 2.1 < 0
    for k in range(4):
        m.update(POSE, np.array([1.2]), np.zeros(1), 8.0, float(k))
    assert m.counts[TARGET] == 0.0
    assert m.walls[10, 8] and m.counts[10, 8] == 0


def test_no_clearing_by_default() -> None:
    m = new()
    for k in range(12):
        beam(m, k=k)
    u = m.update(POSE, np.array([1.2]), np.zeros(1), 8.0, 0.0)
    assert len(u.removed) == 0 and m.objects[TARGET]


# -- ageing in view -----------------------------------------------------------------------------


def _established(cfg: MapperConfig) -> ObjectMapper:
    m = new(cfg)
    for k in range(12):            # count 1 + 11 * 0.9 = 10.9: an object, below the cap
        beam(m, k=k)
    assert m.objects[TARGET]
    return m


def test_age_in_view_only_ages_what_the_laser_sees_empty_and_nothing_else() -> None:
    cfg = MapperConfig(age_in_view_only=True)
    m = _established(cfg)
    c0 = float(m.counts[TARGET])
    unseen = [
        # turned away: TARGET is 1 m behind the laser, outside a +-90 deg field of view
        ((0.55, 1.05, math.pi), np.full(5, np.inf), np.linspace(-math.pi / 2, math.pi / 2, 5), 8.0),
        # occluded: the beam towards it hits something 0.5 m away, in front of it
        (POSE, np.array([0.5]), np.zeros(1), 8.0),
        # beyond range: nothing within 0.9 m, and TARGET lies at 1.0 m
        (POSE, np.array([np.inf]), np.zeros(1), 0.9),
        # a beam that says nothing (NaN, 0)
        (POSE, np.array([np.nan]), np.zeros(1), 8.0),
        (POSE, np.array([0.0]), np.zeros(1), 8.0),
    ]
    for k, (pose, r, a, rmax) in enumerate(unseen):
        u = m.update(pose, r, a, rmax, 100.0 + k)
        assert len(u.removed) == 0
        assert m.counts[TARGET] == pytest.approx(c0), f"case {k} aged a cell the scan could not see"
    # seen empty: a beam through it (1.4 m; more than two cells beyond) and a beam that hits
    # nothing within 8 m
    m.update(POSE, np.array([1.4]), np.zeros(1), 8.0, 200.0)
    assert m.counts[TARGET] == pytest.approx(c0 - 0.1)
    m.update(POSE, np.array([np.inf]), np.zeros(1), 8.0, 201.0)
    assert m.counts[TARGET] == pytest.approx(c0 - 0.2)
    # the paper's rule (the default) ages it in every one of those scans
    p = _established(MapperConfig())
    for k, (pose, r, a, rmax) in enumerate(unseen):
        p.update(pose, r, a, rmax, 100.0 + k)
    assert p.counts[TARGET] == pytest.approx(c0 - 0.1 * len(unseen))


def test_age_in_view_only_a_box_behind_the_robot_stays_until_it_is_looked_at() -> None:
    # the case it is for: a box mapped, the robot turns its back on it for 30 scans, then looks again
    ang = np.linspace(-math.pi / 2, math.pi / 2, 181)
    out = {}
    for in_view in (False, True):
        m = ObjectMapper((100, 100), 0.05, (0.0, 0.0), None,
                         MapperConfig(threshold=2.0, ageing=0.5, age_in_view_only=in_view))
        r = np.where(np.abs(ang) < 0.1, 2.0 / np.cos(ang), np.inf)   # a face at x = 3 m
        for k in range(6):
            m.update((1.0, 2.5, 0.0), r, ang, 8.0, float(k))
        n0 = m.n_objects
        for k in range(30):
            m.update((1.0, 2.5, math.pi), np.full(181, np.inf), ang, 8.0, 10.0 + k)
        n1 = m.n_objects
        for k in range(10):            # it has gone: the laser now sees through where it was
            m.update((1.0, 2.5, 0.0), np.full(181, np.inf), ang, 8.0, 50.0 + k)
        out[in_view] = (n0, n1, m.n_objects)
    assert out[False][0] > 0 and out[False][1] == 0          # the paper: aged away behind the robot
    assert out[True][0] == out[True][1] > 0 and out[True][2] == 0


def test_age_in_view_only_takes_bearings_in_any_order() -> None:
    ang = np.linspace(-math.pi / 2, math.pi / 2, 61)
    rng = np.random.default_rng(3)
    order = rng.permutation(61)
    runs = []
    for perm in (np.arange(61), order):
        m = ObjectMapper((40, 40), RES, (0.0, 0.0), None,
                         MapperConfig(threshold=2.0, ageing=0.5, age_in_view_only=True))
        for k in range(40):
            r = np.random.default_rng(k).uniform(0.3, 2.5, 61)
            r[::7] = np.inf
            th = 0.3 * k
            m.update((2.0, 2.0, th), r[perm], ang[perm], 3.0, float(k))
        runs.append(m.counts.copy())
    assert np.array_equal(runs[0], runs[1])


# -- change reports, off-map hits, no-returns ---------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    clear=st.sampled_from([0.0, 0.7]),
    static=st.sampled_from([None, 4.0]),
    max_hits=st.sampled_from([1, None]),
    in_view=st.booleans(),
    release=st.sampled_from([0, 3]),
)
def test_reported_changes_equal_the_diff_of_objects(seed, clear, static, max_hits, in_view, release) -> None:
    rng = np.random.default_rng(seed)
    walls = rng.random((24, 30)) < 0.05
    cfg = MapperConfig(threshold=2.0, ageing=0.3, max_count=5.0, static_threshold=static,
                       clear_along_ray=clear, max_hits_per_scan=max_hits, age_in_view_only=in_view,
                       static_release_scans=release)
    m = ObjectMapper((24, 30), RES, (-0.4, 0.3), walls, cfg)
    n = 61
    angles = np.linspace(-math.pi / 2, math.pi / 2, n)
    spots = [(rng.uniform(-0.5, 3.0), rng.uniform(0.0, 3.0)) for _ in range(3)]
    for k in range(60):
        x, y = spots[int(rng.integers(0, 3))]
        th = rng.uniform(-math.pi, math.pi)
        ranges = rng.uniform(0.05, 3.0, n)
        ranges[rng.random(n) < 0.1] = np.inf
        ranges[rng.random(n) < 0.05] = np.nan
        before = m.objects.copy()
        u = m.update((x, y, th), ranges, angles, 2.5, float(k))
        after = m.objects
        assert reported(u.added) == cells_set(np.argwhere(after & ~before))
        assert reported(u.removed) == cells_set(np.argwhere(before & ~after))
        assert not (after & walls).any()
        assert (m.counts[walls] == 0).all()
        assert m.n_objects == int(after.sum())
        valid = np.isfinite(ranges) & (ranges > 0) & (ranges < 2.5)
        assert u.hits + u.off_map_hits == int(valid.sum())
        assert u.no_returns == n - int(valid.sum())
        assert np.array_equal(m.objects, m.counts >= cfg.threshold - 1e-6)
        assert not (m.static_mask() & ~m.objects).any()
    # the live list holds exactly the ageing cells
    # (a cell cleared to zero, or turned static, this scan leaves it at the next ageing pass,
    # which skips static cells without ageing them)
    live = set(m._live[: m.n_live].tolist())
    assert len(live) == m.n_live
    ageing = set(np.flatnonzero((m._q > 0) & ~m._static).tolist())
    assert ageing <= live
    assert all(m._q.reshape(-1)[c] == 0 or m._static.reshape(-1)[c] for c in live - ageing)
    assert live == set(np.flatnonzero(m._is_live).tolist())


def test_off_map_hits_are_counted_not_raised() -> None:
    m = new()
    angles = np.array([0.0, math.pi / 2, -math.pi / 2, math.pi])
    u = m.update(POSE, np.array([5.0, 0.5, 5.0, 0.3]), angles, 8.0, 0.0)
    assert u.off_map_hits == 2 and u.hits == 2 and u.off_map
    # the laser itself off the map, all endpoints off it too
    u = m.update((-50.0, 30.0, 1.0), np.full(4, 2.0), angles, 8.0, 1.0)
    assert u.off_map_hits == 4 and u.hits == 0 and u.off_map and not u.changed
    # off the map but the beam reaches into it
    u = m.update((-0.45, 1.05, 0.0), np.array([1.0]), np.zeros(1), 8.0, 2.0)
    assert u.hits == 1 and u.off_map_hits == 0 and u.off_map
    assert m.counts[10, 5] == 1.0
    # far away with ray clearing on: no crash, no time lost walking the ray
    mc = new(MapperConfig(clear_along_ray=1.0))
    u = mc.update((1e12, -1e12, 0.3), np.full(4, 2.0), angles, 8.0, 0.0)
    assert u.off_map_hits == 4
    u = beam(m)
    assert not u.off_map


def test_no_return_readings_make_no_hits() -> None:
    m = new(MapperConfig(min_range=0.2))
    bad = np.array([np.inf, -np.inf, np.nan, 0.0, -1.0, 8.0, 9.0, 0.15, 0.2])
    u = m.update(POSE, bad, np.zeros(len(bad)), 8.0, 0.0)
    assert u.hits == 0 and u.off_map_hits == 0 and u.no_returns == len(bad)
    assert not m.counts.any() and m.n_live == 0
    u = m.update(POSE, np.array([7.99, 0.21]), np.array([0.0, 0.0]), 8.0, 1.0)
    assert u.hits + u.off_map_hits == 2


def test_endpoint_cells_follow_the_grid_convention() -> None:
    """Endpoint -> cell agrees with navd.grid's world_to_cell (iy = 0 is the bottom row)."""
    from navd.grid import Grid

    g = Grid(np.zeros((30, 40), dtype=np.int8), 0.05, (-1.0, -0.5))
    m = ObjectMapper(g.shape, g.resolution, g.origin, None, MapperConfig(threshold=1.0))
    rng = np.random.default_rng(3)
    for k in range(20):
        x, y, th = rng.uniform(-0.9, 0.9), rng.uniform(-0.4, 0.9), rng.uniform(-3, 3)
        a = rng.uniform(-1.5, 1.5)
        r = rng.uniform(0.1, 0.8)
        m.clear()
        u = m.update((x, y, th), np.array([r]), np.array([a]), 8.0, float(k))
        ex, ey = x + r * math.cos(th + a), y + r * math.sin(th + a)
        if g.contains(ex, ey):
            assert reported(u.added) == {g.world_to_cell(ex, ey)}
        else:
            assert u.off_map_hits == 1


def test_clear_reports_every_object() -> None:
    m = new()
    angles = np.linspace(-0.5, 0.5, 11)
    for k in range(12):
        m.update(POSE, np.full(11, 0.8), angles, 8.0, float(k))
    objs = cells_set(np.argwhere(m.objects).astype(np.int32))
    assert len(objs) > 3
    u = m.clear()
    assert reported(u.removed) == objs
    assert not m.objects.any() and not m.counts.any() and m.n_live == 0 and m.n_objects == 0


# -- real laser data ----------------------------------------------------------------------------


def _freiburg_scans():
    path = DATA / "carmen-radish-corrected" / "freiburg-101-corrected.log.gz"
    if not path.exists():
        pytest.skip("../shared/data not present")
    out = []
    with gzip.open(path, "rt") as f:
        for line in f:
            if line.startswith("FLASER"):
                t = line.split()
                n = int(t[1])
                r = np.array(t[2 : 2 + n], dtype=float)
                x, y, th = (float(v) for v in t[2 + n : 5 + n])
                out.append(((x, y, th), r, float(t[-1])))
    return out


def test_real_pioneer_scans_build_objects_off_the_robot_path() -> None:
    """Freiburg 101 (Pioneer 2-DX8+, SICK LMS): 292 real scans, no prior map, simulation config."""
    scans = _freiburg_scans()
    assert len(scans) == 292
    angles = np.deg2rad(-90.0 + 0.5 * np.arange(360))
    res, origin, shape = 0.1, (-42.0, -10.0), (350, 700)
    m = ObjectMapper(shape, res, origin, None, MapperConfig.simulation())
    off = 0
    for pose, r, stamp in scans:
        before = m.objects.copy()
        u = m.update(pose, r, angles, 81.0, stamp)
        assert reported(u.added) == cells_set(np.argwhere(m.objects & ~before))
        assert reported(u.removed) == cells_set(np.argwhere(before & ~m.objects))
        off += u.off_map_hits
    assert m.n_objects > 100
    # no object where the robot itself drove
    obj = np.argwhere(m.objects)
    cx = origin[0] + (obj[:, 1] + 0.5) * res
    cy = origin[1] + (obj[:, 0] + 0.5) * res
    path = np.array([p for p, _, _ in scans])
    d = np.hypot(cx[:, None] - path[None, :, 0], cy[:, None] - path[None, :, 1]).min(axis=1)
    assert d.min() > 0.3
    # a grid covering only part of the building: hits off it are counted, nothing raises
    # (the LMS in cm mode reads to 81 m, and this part of the building is seen from afar: the
    # default max_range of 20 m would leave it empty)
    small = ObjectMapper((150, 200), res, (-10.0, 0.0), None, MapperConfig.simulation(max_range=81.0))
    flagged = 0
    for pose, r, stamp in scans:
        u = small.update(pose, r, angles, 81.0, stamp)
        flagged += u.off_map
        assert u.hits + u.off_map_hits + u.no_returns == 360
    assert flagged > 100 and small.n_objects > 0


# -- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw",
    [
        {"threshold": 0.0},
        {"threshold": float("nan")},
        {"ageing": -0.1},
        {"ageing": 1e-6},
        {"max_count": 5.0},
        {"static_threshold": 5.0},
        {"static_threshold": 25.0},
        {"max_hits_per_scan": 0},
        {"max_hits_per_scan": 1.5},
        {"min_range": -1.0},
        {"clear_along_ray": -0.5},
        {"max_count": 1e9},
        {"age_in_view_only": 1},
        {"static_release_scans": -1},
        {"static_release_scans": 251},
        {"static_release_scans": 2.0},
        {"static_release_scans": True},
    ],
)
def test_bad_config_is_refused(kw) -> None:
    with pytest.raises(MapperError):
        MapperConfig(**kw)


def test_bad_input_gets_clear_errors() -> None:
    m = new()
    with pytest.raises(MapperError, match="equal length"):
        m.update(POSE, np.ones(3), np.zeros(4), 8.0, 0.0)
    with pytest.raises(MapperError, match="1-D"):
        m.update(POSE, np.ones((2, 2)), np.zeros((2, 2)), 8.0, 0.0)
    with pytest.raises(MapperError, match="angles"):
        m.update(POSE, np.ones(2), np.array([0.0, np.nan]), 8.0, 0.0)
    with pytest.raises(MapperError, match="pose"):
        m.update((1.0, 2.0), np.ones(2), np.zeros(2), 8.0, 0.0)
    with pytest.raises(MapperError, match="pose x"):
        m.update((np.nan, 2.0, 0.0), np.ones(2), np.zeros(2), 8.0, 0.0)
    with pytest.raises(MapperError, match="range_max"):
        m.update(POSE, np.ones(2), np.zeros(2), 0.0, 0.0)
    with pytest.raises(MapperError, match="walls"):
        new(walls=np.zeros((20, 20), dtype=np.int8))
    with pytest.raises(MapperError, match="shape"):
        new(walls=np.zeros((10, 20), dtype=bool))
    with pytest.raises(MapperError, match="resolution"):
        ObjectMapper((5, 5), 0.0, (0.0, 0.0), None)
    with pytest.raises(MapperError, match="shape"):
        ObjectMapper((5, 0), 0.1, (0.0, 0.0), None)
    assert issubclass(MapperError, ValueError)
    assert m.scans == 0 and not m.counts.any()


def test_clear_near_forgets_counts_and_objects_in_the_disc_only():
    m = new(MapperConfig(threshold=1.0))
    m.update((0.0, 0.0, 0.0), np.array([1.0, 1.5]), np.array([0.0, 0.0]), 8.0, 0.0)   # cells near x 1.0 and 1.5
    before = {tuple(c) for c in np.argwhere(m.objects)}
    assert len(before) == 2 and m.n_objects == 2
    upd = m.clear_near(1.0, 0.0, 0.2)
    gone = reported(upd.removed)
    assert len(gone) == 1 and gone < before and m.n_objects == 1
    assert not m.objects[next(iter(gone))] and m.counts[next(iter(gone))] == 0
    assert m.counts[next(iter(before - gone))] > 0                    # the one 0.5 m away stays
    assert len(m.clear_near(50.0, 50.0, 1.0).removed) == 0             # off the grid: nothing
    with pytest.raises(MapperError):
        m.clear_near(float("nan"), 0.0, 1.0)
    # the cleared cell is counted afresh by later hits
    m.update((0.0, 0.0, 0.0), np.array([1.0]), np.array([0.0]), 8.0, 1.0)
    assert m.objects[next(iter(gone))]


def test_newly_static_reports_each_static_object_once_and_again_after_it_went() -> None:
    m = new(MapperConfig(static_threshold=15.0))
    said = np.zeros(m.shape, dtype=np.bool_)
    assert len(m.newly_static(said)) == 0
    for k in range(30):
        beam(m, k=k)
    first = m.newly_static(said)
    assert {tuple(c) for c in first.tolist()} == set(map(tuple, np.argwhere(m.static_mask()).tolist()))
    assert TARGET in {tuple(c) for c in first.tolist()}
    assert np.array_equal(said, m.static_mask())
    assert len(m.newly_static(said)) == 0                  # said once
    m.clear()
    assert len(m.newly_static(said)) == 0 and not said.any()
    for k in range(30):
        beam(m, k=k)
    assert TARGET in {tuple(c) for c in m.newly_static(said).tolist()}   # back: said again
    with pytest.raises(MapperError):
        m.newly_static(np.zeros((3, 3), np.bool_))
    off, said_off = new(), np.zeros(m.shape, dtype=np.bool_)
    for k in range(30):
        beam(off, k=k)
    assert len(off.newly_static(said_off)) == 0
