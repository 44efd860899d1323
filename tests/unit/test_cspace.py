"""Configuration space: exact disc, layers, incremental updates equal to full recompute."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from navd import cspace
from navd.cspace import CSpace, CSpaceError, disc_offsets

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    cspace.warm_up()


# -- independent references ---------------------------------------------------------------------


def brute_in_disc(dy: int, dx: int, r: float) -> bool:
    return math.hypot(dy, dx) <= r * (1 + 1e-9) + 1e-12


def brute_offsets(r: float) -> set[tuple[int, int]]:
    m = int(math.ceil(r)) + 1
    return {(dy, dx) for dy in range(-m, m + 1) for dx in range(-m, m + 1) if brute_in_disc(dy, dx, r)}


def brute_dilate(mask: np.ndarray, r: float) -> np.ndarray:
    """Every cell within r (centre to centre) of a True cell, by checking all pairs."""
    h, w = mask.shape
    out = np.zeros_like(mask)
    src = np.argwhere(mask)
    if len(src) == 0:
        return out
    yy, xx = np.mgrid[0:h, 0:w]
    for sy, sx in src:
        out |= np.hypot(yy - sy, xx - sx) <= r * (1 + 1e-9) + 1e-12
    return out


def reference_layers(walls: np.ndarray, objs: np.ndarray, r: float, r_obj: float | None = None) -> dict[str, np.ndarray]:
    wd = brute_dilate(walls, r)
    od = brute_dilate(objs, r if r_obj is None else r_obj)
    objects = objs & ~walls
    return {
        "walls": walls,
        "wall_zone": wd & ~walls,
        "objects": objects,
        "object_zone": od & ~objects & ~wd,
        "blocked": wd | od,
    }


def cells_set(a: np.ndarray) -> set[tuple[int, int]]:
    assert a.ndim == 2 and a.shape[1] == 2
    return {(int(y), int(x)) for y, x in a}


def assert_layers(cs: CSpace, ref: dict[str, np.ndarray]) -> None:
    for name, want in ref.items():
        got = getattr(cs, name)
        assert np.array_equal(got, want), f"layer {name} differs at {np.argwhere(got != want)[:5]}"


# -- the disc -----------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=0.0, max_value=25.0, allow_nan=False))
def test_disc_offsets_equal_brute_force(r: float) -> None:
    off = disc_offsets(r)
    assert off.dtype == np.int32 and off.ndim == 2 and off.shape[1] == 2
    got = cells_set(off)
    assert len(got) == len(off)  # no duplicates
    assert got == brute_offsets(r)
    # sorted by dy then dx
    assert np.array_equal(off, off[np.lexsort((off[:, 1], off[:, 0]))])


def test_disc_small_radii_and_exact_boundary() -> None:
    assert len(disc_offsets(0.0)) == 1
    assert len(disc_offsets(0.99)) == 1
    assert len(disc_offsets(1.0)) == 5
    assert len(disc_offsets(math.sqrt(2))) == 9
    assert len(disc_offsets(2.0)) == 13
    # 0.1 / 0.02 is 5 cells up to rounding: distance exactly 5 is inside, (3, 4) too
    five = cells_set(disc_offsets(0.1 / 0.02))
    assert {(5, 0), (0, -5), (3, 4), (-4, 3)} <= five
    assert (4, 4) not in five  # a square of half-width 5 would include it
    assert (5, 1) not in five


def test_paper_radius_is_a_disc_not_a_square() -> None:
    r = (0.275 + 0.07) / 0.02  # 17.25 cells
    off = disc_offsets(r)
    assert cells_set(off) == brute_offsets(r)
    assert abs(len(off) - math.pi * r * r) < 2 * math.pi * r  # area ~ pi r^2, not (2r+1)^2
    walls = np.zeros((41, 41), dtype=bool)
    walls[20, 20] = True
    cs = CSpace(walls, 0.02)
    assert cs.radius_cells == pytest.approx(17.25)
    assert cs.blocked[20, 37] and not cs.blocked[20, 38]
    assert cs.blocked[20 + 12, 20 + 12]  # 12^2 + 12^2 = 288 <= 297.56
    assert not cs.blocked[20 + 13, 20 + 12]  # 313 > 297.56
    assert not cs.blocked[3, 3]  # the square's corner is free


def test_bad_radius() -> None:
    with pytest.raises(CSpaceError):
        disc_offsets(-1.0)
    with pytest.raises(ValueError):
        disc_offsets(float("nan"))


# -- walls --------------------------------------------------------------------------------------


@st.composite
def grids(draw, max_side: int = 24):
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    density = draw(st.sampled_from([0.0, 0.01, 0.05, 0.2, 0.6, 1.0]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    return rng.random((h, w)) < density


@settings(max_examples=100, deadline=None)
@given(grids(), st.floats(0.0, 7.0))
def test_wall_thickening_equals_brute_force(walls: np.ndarray, r: float) -> None:
    cs = CSpace(walls, resolution=0.05, robot_radius=r * 0.05, safety=0.0)
    assert cs.radius_cells == pytest.approx(r)
    assert_layers(cs, reference_layers(walls, np.zeros_like(walls), cs.radius_cells))
    assert not (cs.walls & cs.wall_zone).any()


def test_wall_thickening_on_a_real_map_matches_scipy_edt() -> None:
    path = DATA / "ros-map-server-maps" / "turtlebot3" / "map.yaml"
    if not path.exists():
        pytest.skip("../shared/data not present")
    from navd.grid import load_map_yaml

    g = load_map_yaml(path)
    walls = g.occupied()
    assert walls.sum() > 100
    cs = CSpace(walls, g.resolution)
    r = (0.275 + 0.07) / g.resolution
    edt = ndimage.distance_transform_edt(~walls)
    assert np.array_equal(cs.walls | cs.wall_zone, edt <= r * (1 + 1e-9))
    assert np.array_equal(cs.blocked, edt <= r * (1 + 1e-9))


# -- objects, incremental -----------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    grids(max_side=20),
    st.floats(0.0, 5.0),
    st.integers(0, 2**32 - 1),
    st.integers(1, 8),
)
def test_incremental_equals_full_recompute(walls, r, seed, steps) -> None:
    rng = np.random.default_rng(seed)
    h, w = walls.shape
    cs = CSpace(walls, resolution=1.0, robot_radius=r, safety=0.0)
    objs = np.zeros_like(walls)
    for _ in range(steps):
        n_add = int(rng.integers(0, 12))
        n_rm = int(rng.integers(0, 12))
        added = np.stack([rng.integers(0, h, n_add), rng.integers(0, w, n_add)], axis=1)
        cur = np.argwhere(objs)
        pick_rm = cur[rng.choice(len(cur), min(n_rm, len(cur)), replace=False)] if len(cur) else cur
        junk = np.stack([rng.integers(0, h, 2), rng.integers(0, w, 2)], axis=1)  # maybe not objects
        removed = np.concatenate([pick_rm, junk]).astype(np.int64)
        before = cs.blocked.copy()
        ch = cs.update_objects(added, removed)
        # reference semantics: removals first, then additions
        objs[removed[:, 0], removed[:, 1]] = False
        objs[added[:, 0], added[:, 1]] = True
        assert_layers(cs, reference_layers(walls, objs, cs.radius_cells))
        after = cs.blocked
        assert cells_set(ch.newly_blocked) == cells_set(np.argwhere(after & ~before))
        assert cells_set(ch.newly_freed) == cells_set(np.argwhere(before & ~after))
        assert len(ch.newly_blocked) == len(cells_set(ch.newly_blocked))  # each cell once
        assert ch.newly_blocked.dtype == np.int32 and ch.newly_freed.dtype == np.int32
    # the incremental state equals one rebuilt from scratch
    snap = {k: getattr(cs, k).copy() for k in ("objects", "object_zone", "blocked")}
    cover = cs.cover.copy()
    cs.recompute_objects()
    for k, v in snap.items():
        assert np.array_equal(getattr(cs, k), v)
    assert np.array_equal(cs.cover, cover)


def test_change_lists_exactly_the_flipped_cells() -> None:
    walls = np.zeros((30, 30), dtype=bool)
    walls[:, 0] = True
    cs = CSpace(walls, resolution=1.0, robot_radius=2.0, safety=0.0)
    ch = cs.update_objects(np.array([[15, 15]]), None)
    assert cells_set(ch.newly_blocked) == {(15 + dy, 15 + dx) for dy, dx in brute_offsets(2.0)}
    assert len(ch.newly_freed) == 0
    # a second object overlapping the first blocks only the cells not yet blocked
    ch = cs.update_objects(np.array([[15, 17]]), None)
    want = {(15 + dy, 17 + dx) for dy, dx in brute_offsets(2.0)} - {
        (15 + dy, 15 + dx) for dy, dx in brute_offsets(2.0)
    }
    assert cells_set(ch.newly_blocked) == want
    # removing the first frees only what the second does not cover
    ch = cs.update_objects(None, np.array([[15, 15]]))
    assert len(ch.newly_blocked) == 0
    assert cells_set(ch.newly_freed) == {(15 + dy, 15 + dx) for dy, dx in brute_offsets(2.0)} - {
        (15 + dy, 17 + dx) for dy, dx in brute_offsets(2.0)
    }
    # remove and re-add in one call: no net flip, nothing reported
    ch = cs.update_objects(np.array([[15, 17]]), np.array([[15, 17]]))
    assert ch.empty and cs.objects[15, 17]
    # duplicates and no-ops
    assert cs.update_objects(np.array([[15, 17], [15, 17]]), None).empty
    assert cs.update_objects(None, np.array([[3, 3]])).empty
    # an object next to the wall: cells already in the wall zone do not flip
    ch = cs.update_objects(np.array([[5, 1]]), None)
    got = cells_set(ch.newly_blocked)
    assert got and all(x > 2 for _, x in got)
    assert not (cs.object_zone & cs.wall_zone).any()


def test_layers_are_distinguishable() -> None:
    walls = np.zeros((40, 40), dtype=bool)
    walls[0:2, :] = True
    cs = CSpace(walls, resolution=0.1, robot_radius=0.2, safety=0.1)  # 3 cells
    cs.update_objects(np.array([[20, 20], [3, 10], [0, 30]]), None)  # free, in wall zone, on a wall
    lay = cs.layers()
    assert lay.dtype == np.uint8
    assert lay[0, 5] == cspace.WALL_CODE == 1
    assert lay[0, 30] == 1  # an object on a wall cell shows as wall
    assert lay[4, 5] == cspace.WALL_ZONE_CODE == 2
    assert lay[20, 20] == cspace.OBJECT_CODE == 3
    assert lay[3, 10] == 3  # an object inside the wall zone shows as object
    assert lay[20, 23] == cspace.OBJECT_ZONE_CODE == 4
    assert lay[20, 24] == cspace.FREE_CODE == 0
    assert cs.objects[3, 10] and cs.wall_zone[3, 10]
    assert not cs.objects[0, 30]
    assert set(np.unique(lay)) == {0, 1, 2, 3, 4}
    # the codes cover blocked exactly
    assert np.array_equal(lay > 0, cs.blocked)
    # the four layers are disjoint but for objects in the wall zone
    assert not (cs.walls & (cs.wall_zone | cs.objects | cs.object_zone)).any()
    assert not (cs.object_zone & (cs.wall_zone | cs.objects)).any()


def test_set_walls_keeps_objects_and_shape_change_drops_them() -> None:
    walls = np.zeros((20, 20), dtype=bool)
    cs = CSpace(walls, 1.0, robot_radius=1.0, safety=0.0)
    cs.update_objects(np.array([[10, 10], [5, 5]]), None)
    held = cs.blocked  # a view that follows in-place updates
    w2 = walls.copy()
    w2[5, 5] = True
    cs.set_walls(w2)
    assert not cs.objects[5, 5] and cs.walls[5, 5] and cs.objects[10, 10]
    assert held is not None and np.array_equal(held, cs.blocked)
    assert_layers(cs, reference_layers(w2, np.isin(np.arange(400).reshape(20, 20), [210, 105]), 1.0))
    cs.set_walls(walls)  # the wall goes away: the object under it reappears
    assert cs.objects[5, 5]
    cs.set_walls(np.zeros((10, 12), dtype=bool))
    assert cs.shape == (10, 12) and cs.blocked.shape == (10, 12) and not cs.blocked.any()


def test_set_objects_and_clear() -> None:
    walls = np.zeros((25, 25), dtype=bool)
    cs = CSpace(walls, 1.0, robot_radius=2.5, safety=0.0)
    m = np.zeros_like(walls)
    m[3, 4] = m[20, 20] = m[12, 0] = True
    ch = cs.set_objects(m)
    assert np.array_equal(cs.objects, m)
    assert cells_set(ch.newly_blocked) == cells_set(np.argwhere(cs.blocked))
    ch = cs.clear_objects()
    assert not cs.blocked.any()
    assert len(ch.newly_freed) == len(cells_set(ch.newly_freed)) > 0


def test_zero_radius_blocks_only_the_cells() -> None:
    walls = np.zeros((5, 5), dtype=bool)
    walls[0, 0] = True
    cs = CSpace(walls, 0.05, robot_radius=0.0, safety=0.0)
    cs.update_objects(np.array([[2, 2]]), None)
    assert cells_set(np.argwhere(cs.blocked)) == {(0, 0), (2, 2)}
    assert not cs.wall_zone.any() and not cs.object_zone.any()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), trim_cells=st.sampled_from([0.5, 1.0, 2.0, 9.0]))
def test_object_trim_thickens_objects_less_and_walls_as_before(seed: int, trim_cells: float) -> None:
    rng = np.random.default_rng(seed)
    walls = rng.random((30, 34)) < 0.02
    res, radius, safety = 0.05, 0.2, 0.05                  # 5 cells
    cs = CSpace(walls, res, robot_radius=radius, safety=safety, object_trim=trim_cells * res)
    r_obj = max(0.0, 5.0 - trim_cells)
    assert cs.object_radius_cells == pytest.approx(r_obj) and cs.radius_cells == pytest.approx(5.0)
    objs = np.zeros_like(walls)
    for _ in range(4):                                        # incremental, both ways
        add = np.argwhere(rng.random(walls.shape) < 0.02)
        rem = np.argwhere(objs & (rng.random(walls.shape) < 0.5))
        cs.update_objects(add, rem)
        objs[tuple(rem.T)] = False
        objs[tuple(add.T)] = True
        assert_layers(cs, reference_layers(walls, objs, 5.0, r_obj))
    plain = CSpace(walls, res, robot_radius=radius, safety=safety)
    assert np.array_equal(cs.wall_zone, plain.wall_zone)      # walls are never trimmed
    with pytest.raises(CSpaceError, match="object_trim"):
        CSpace(walls, res, object_trim=-0.01)
    with pytest.raises(CSpaceError, match="object_trim"):
        CSpace(walls, res, object_trim=float("nan"))


def test_layers_are_read_only_views() -> None:
    cs = CSpace(np.zeros((5, 5), dtype=bool), 0.05)
    for name in ("walls", "wall_zone", "objects", "object_zone", "blocked"):
        with pytest.raises(ValueError):
            getattr(cs, name)[0, 0] = True


def test_bad_input_gets_clear_errors() -> None:
    ok = np.zeros((6, 6), dtype=bool)
    with pytest.raises(CSpaceError, match="bool"):
        CSpace(np.zeros((6, 6), dtype=np.int8), 0.05)
    with pytest.raises(CSpaceError, match="2-D"):
        CSpace(np.zeros(6, dtype=bool), 0.05)
    with pytest.raises(CSpaceError, match="resolution"):
        CSpace(ok, 0.0)
    with pytest.raises(CSpaceError, match="robot_radius"):
        CSpace(ok, 0.05, robot_radius=-0.1)
    cs = CSpace(ok, 0.05)
    with pytest.raises(CSpaceError, match="outside"):
        cs.update_objects(np.array([[6, 0]]), None)
    with pytest.raises(CSpaceError, match="outside"):
        cs.update_objects(None, np.array([[0, -1]]))
    with pytest.raises(CSpaceError, match="integer"):
        cs.update_objects(np.array([[1.0, 2.0]]), None)
    with pytest.raises(CSpaceError, match=r"\(N, 2\)"):
        cs.update_objects(np.array([1, 2, 3]), None)
    with pytest.raises(CSpaceError, match="shape"):
        cs.set_objects(np.zeros((5, 5), dtype=bool))
    assert issubclass(CSpaceError, ValueError)
    # nothing changed by the failed calls
    assert not cs.blocked.any()
    assert cs.update_objects(np.zeros((0, 2), dtype=int), []).empty
