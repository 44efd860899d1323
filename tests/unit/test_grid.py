from __future__ import annotations

import numpy as np
import pytest

from navd.grid import (FREE, OCCUPIED, UNKNOWN, Grid, MapError, empty, load_any, load_image,
                       load_map_yaml, load_movingai, movingai_cell, save_map_yaml)
from tests.conftest import data_path


def test_transforms_follow_map_server_convention():
    g = Grid(np.zeros((4, 6), np.int8), 0.5, (-1.0, 2.0))
    assert g.cell_to_world(0, 0) == (-0.75, 2.25)          # bottom-left cell centre
    assert g.world_to_cell(-0.75, 2.25) == (0, 0)
    assert g.world_to_cell(1.9, 3.9) == (3, 5)              # top-right cell
    assert not g.in_bounds(*g.world_to_cell(-1.01, 2.1))
    iy, ix = g.world_to_cells(np.array([-0.75, 1.9]), np.array([2.25, 3.9]))
    assert iy.tolist() == [0, 3] and ix.tolist() == [0, 5]
    assert np.allclose(g.cells_to_world(np.array([[3, 5]])), [[1.75, 3.75]])


def test_bad_grid_arguments():
    with pytest.raises(MapError):
        Grid(np.zeros(5, np.int8), 0.1)
    with pytest.raises(MapError):
        Grid(np.zeros((2, 2), np.int8), 0.0)
    with pytest.raises(MapError):
        empty(0, 1, 0.1)


def test_empty_map_size():
    g = empty(10, 10, 0.1)
    assert g.shape == (100, 100) and g.free().all()
    g = empty(10, 10, 0.02, value=UNKNOWN)
    assert g.shape == (500, 500) and g.unknown().all()


def test_movingai_rows_flip_and_classes(tmp_path):
    p = tmp_path / "t.map"
    p.write_bytes(b"type octile\r\nheight 2\r\nwidth 3\r\nmap\r\n.@T\r\nGS.\r\n")
    g = load_movingai(p)
    assert g.shape == (2, 3)
    # top row of the file is iy = 1
    assert g.data[1].tolist() == [FREE, OCCUPIED, OCCUPIED]
    assert g.data[0].tolist() == [FREE, FREE, FREE]
    assert movingai_cell(g, 1, 0) == (1, 1)


@pytest.mark.parametrize("text, msg", [
    (b"type octile\nheight 2\nwidth 3\nmap\n...\n", "size mismatch"),
    (b"type tile\nheight 1\nwidth 1\nmap\n.\n", "bad header"),
    (b"type octile\nheight 1\nwidth 1\n.\n", "bad header"),
])
def test_movingai_errors_name_file(tmp_path, text, msg):
    p = tmp_path / "bad.map"
    p.write_bytes(text)
    with pytest.raises(MapError, match=msg) as e:
        load_movingai(p)
    assert "bad.map" in str(e.value)


def test_real_movingai_maps_load():
    d = data_path("movingai-grids", "maps")
    expected_blocked = {"maze512-4-0.map": 52881, "Berlin_0_1024.map": 253828}  # from SOURCE.md
    for f in sorted(d.glob("*.map")):
        g = load_movingai(f)
        assert g.data.size > 0
        if f.name in expected_blocked:
            assert int(g.occupied().sum()) == expected_blocked[f.name]
    g = load_movingai(d / "den520d.map")
    assert g.shape == (257, 256)
    assert int(g.occupied().sum()) == 7907 + 29707      # '@' and 'T' are both blocked


def test_real_map_server_maps_load():
    g = load_map_yaml(data_path("ros-map-server-maps", "turtlebot3", "map.yaml"))
    assert g.shape == (384, 384) and g.resolution == pytest.approx(0.05)
    assert g.origin == (-10.0, -10.0)
    assert g.occupied().any() and g.free().any() and g.unknown().any()
    g2 = load_map_yaml(data_path("ros-map-server-maps", "lse-arena", "lse_arena.yaml"))
    assert g2.occupied().any() and g2.free().any()


def test_real_stage_floorplans_load():
    d = data_path("stage-bitmaps")
    g = load_image(d / "cave.png", 16 / 500)
    assert g.shape == (500, 500) and g.occupied().any() and g.free().any()
    g = load_any(d / "autolab.png", resolution=20 / 809)           # 1-bit image
    assert g.occupied().any()
    g = load_image(data_path("ros-map-server-maps", "willow-garage", "willow-full.pgm"), 0.1)
    assert g.shape == (526, 584)


def test_image_bottom_row_is_iy0(tmp_path):
    from PIL import Image
    img = np.full((3, 4), 255, np.uint8)
    img[0, 0] = 0                      # top-left pixel dark
    Image.fromarray(img).save(tmp_path / "f.png")
    g = load_image(tmp_path / "f.png", 0.1)
    assert g.data[2, 0] == OCCUPIED and g.occupied().sum() == 1


def test_roundtrip_yaml_pgm(tmp_path):
    rng = np.random.default_rng(3)
    data = rng.choice(np.array([FREE, OCCUPIED, UNKNOWN], np.int8), size=(37, 53))
    g = Grid(data, 0.05, (1.5, -2.25))
    y = save_map_yaml(g, tmp_path / "m.yaml")
    back = load_map_yaml(y)
    assert np.array_equal(back.data, g.data)
    assert back.resolution == g.resolution and back.origin == g.origin


def test_roundtrip_real_map(tmp_path):
    g = load_map_yaml(data_path("ros-map-server-maps", "turtlebot3", "map.yaml"))
    back = load_map_yaml(save_map_yaml(g, tmp_path / "copy.yaml"))
    assert np.array_equal(back.data, g.data) and back.origin == g.origin


def test_yaml_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="missing.pgm.*not found"):
        load_map_yaml(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("image: x.pgm\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="resolution"):
        load_map_yaml(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text("image: x.pgm\nresolution: 0.1\norigin: [0, 0]\n")
    with pytest.raises(MapError, match="origin"):
        load_map_yaml(tmp_path / "c.yaml")
    (tmp_path / "d.pgm").write_bytes(b"P5\n10 10\n255\n\x00")        # truncated image
    (tmp_path / "d.yaml").write_text("image: d.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="d.pgm"):
        load_map_yaml(tmp_path / "d.yaml")
    with pytest.raises(MapError, match="unknown map type"):
        load_any(tmp_path / "x.txt")
    # a key given twice: PyYAML took the last silently (a map read at the second resolution)
    (tmp_path / "e.yaml").write_text("image: d.pgm\nresolution: 0.05\nresolution: 0.5\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="'resolution' is given twice .line 3."):
        load_map_yaml(tmp_path / "e.yaml")


@pytest.mark.parametrize("res, origin, want_res, want_origin", [
    ("1e-09", "[0, 0, 0]", 1e-9, (0.0, 0.0)),
    ("5e-2", "[1e300, -2.5E+1, 0]", 0.05, (1e300, -25.0)),
    ("1.0e-1", "[1.5e1, 2., 0e0]", 0.1, (15.0, 2.0)),
    ("0.05", "[-1.0e+3, .5e1, 0.0]", 0.05, (-1000.0, 5.0)),
])
def test_yaml_numbers_in_scientific_notation(tmp_path, res, origin, want_res, want_origin):
    # YAML 1.1 (PyYAML) reads 1e-09 and 1e300 as strings; map_server reads them as numbers
    from PIL import Image
    Image.fromarray(np.full((2, 3), 254, np.uint8)).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(f"image: m.pgm\nresolution: {res}\norigin: {origin}\n"
                                     "occupied_thresh: 6.5e-1\nfree_thresh: 1.96e-1\n")
    g = load_map_yaml(tmp_path / "m.yaml")
    assert g.resolution == want_res and g.origin == want_origin and g.shape == (2, 3)


@pytest.mark.parametrize("line, key", [("resolution: 1e400", "resolution"), ("resolution: '1e-9x'", "resolution"),
                                       ("resolution: 1e", "resolution"), ("origin: [1e400, 0, 0]", "origin"),
                                       ("origin: [e5, 0, 0]", "origin")])
def test_yaml_numbers_that_are_not_finite_numbers_are_refused(tmp_path, line, key):
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                                     .replace(f"{key}: " + ("0.05" if key == "resolution" else "[0, 0, 0]"), line))
    with pytest.raises(MapError, match=f"m.yaml.*'?{key}'?"):
        load_map_yaml(tmp_path / "m.yaml")


def test_negate_and_trinary(tmp_path):
    from PIL import Image
    img = np.array([[0, 100, 255]], np.uint8)
    Image.fromarray(img).save(tmp_path / "n.pgm")
    (tmp_path / "n.yaml").write_text("image: n.pgm\nresolution: 1\norigin: [0, 0, 0]\nnegate: 1\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    g = load_map_yaml(tmp_path / "n.yaml")
    assert g.data[0].tolist() == [FREE, UNKNOWN, OCCUPIED]


def test_disc_window_selects_cell_centres_within_the_radius():
    from navd.grid import disc_window
    win, disc = disc_window((10, 10), 0.1, (0.0, 0.0), 0.55, 0.55, 0.1)   # centre of cell (5, 5)
    cells = {(iy + win[0].start, ix + win[1].start) for iy, ix in np.argwhere(disc)}
    assert cells == {(5, 5), (4, 5), (6, 5), (5, 4), (5, 6)}               # the 4-neighbours are 0.1 away
    win, disc = disc_window((10, 10), 0.1, (0.0, 0.0), 0.0, 0.0, 0.3)      # clipped at the corner
    assert win[0].start == 0 and win[1].start == 0 and disc[0, 0] and disc.shape[0] <= 4
    assert disc_window((10, 10), 0.1, (0.0, 0.0), 5.0, 5.0, 0.2) is None   # far off the grid
    assert disc_window((10, 10), 0.1, (0.0, 0.0), float("nan"), 0.0, 0.2) is None
    assert disc_window((10, 10), 0.1, (0.0, 0.0), 0.5, 0.5, -1.0) is None


@pytest.mark.filterwarnings("ignore::PIL.Image.DecompressionBombWarning")
@pytest.mark.parametrize("w,h", [(20000, 10000), (11000, 10000)])
def test_an_image_whose_header_claims_a_huge_map_is_refused_before_decoding(tmp_path, w, h):
    """A 1 kB PGM claiming 2e8 (or 1.1e8) pixels: a MapError naming the file, not a PIL traceback
    nor gigabytes of memory."""
    from navd.grid import MapError, load_image
    f = tmp_path / "bomb.pgm"
    f.write_bytes(f"P5\n{w} {h}\n255\n".encode() + bytes(1000))
    with pytest.raises(MapError, match="bomb.pgm.*(too large|more than a map)"):
        load_image(f, 0.05)
