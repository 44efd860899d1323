"""Occupancy grids and map files.

Theory of operation
-------------------
A grid is an int8 array indexed ``[iy, ix]`` where ``iy = 0`` is the *bottom* row (the smallest
y), as in ROS map_server: the map origin is the world position of the bottom-left corner of cell
(0, 0), x grows to the right and y grows up. Cell values follow nav_msgs/OccupancyGrid: 0 free,
100 occupied, -1 unknown (map_server's "scale" mode may also give values in between).

Image files store their top row first, so every image reader flips rows on the way in and the
writer flips them back. Moving AI ``.map`` files also count rows from the top; their cells are
converted with :func:`movingai_cell`.

Readers:
- map_server YAML + image (``image``, ``resolution``, ``origin [x, y, yaw]``, ``negate``,
  ``occupied_thresh``, ``free_thresh``, ``mode`` trinary | scale | raw). The occupancy
  probability of a pixel is ``(255 - v) / 255`` (or ``v / 255`` when negated), as map_server does.
  Numbers may be written in scientific notation (``1e-09``, ``1e300``), as map_server reads them.
- plain PNG/PGM floorplans with a given resolution (Player/Stage: pixels <= 127 are occupied).
- Moving AI ``.map`` (type octile; '.', 'G', 'S' free, anything else blocked; CRLF tolerated).
- an empty map of a given size.
Every failure raises :class:`MapError` naming the file and what is wrong.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from navd.errors import NavdValueError
from navd.files import MAX_TEXT_BYTES, FileReadError, open_regular, read_text

FREE = 0
OCCUPIED = 100
UNKNOWN = -1
# Cell indices beyond this are no map's (2**40 cells a side); past it a world point is refused
# with a ValueError rather than left to overflow in floor/ceil or an int64 cast.
_MAX_INDEX = float(2 ** 40)

# PGM grey levels written by save_map_yaml (those of ROS map_saver).
_PGM_FREE, _PGM_OCCUPIED, _PGM_UNKNOWN = 254, 0, 205


class MapError(NavdValueError):
    """A map file or map argument that cannot be used; the message names the file and the fault."""


@dataclass
class Grid:
    data: np.ndarray  # int8 [iy, ix], iy = 0 bottom
    resolution: float  # metres per cell
    origin: tuple[float, float] = (0.0, 0.0)  # world xy of the bottom-left corner of cell (0, 0)
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.data, np.ndarray) or self.data.ndim != 2:
            raise MapError(f"{self.source or 'grid'}: data must be a 2-D array")
        if self.data.shape[0] < 1 or self.data.shape[1] < 1:
            raise MapError(f"{self.source or 'grid'}: the map has no cells")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"{self.source or 'grid'}: resolution must be a positive number, got {self.resolution!r}")
        self.data = np.ascontiguousarray(self.data, dtype=np.int8)
        self.origin = (float(self.origin[0]), float(self.origin[1]))

    # -- shape ---------------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.width * self.resolution, self.height * self.resolution)

    # -- classes of cell ---------------------------------------------------------------------
    def occupied(self) -> np.ndarray:
        return np.asarray(self.data == OCCUPIED)

    def unknown(self) -> np.ndarray:
        return np.asarray(self.data == UNKNOWN)

    def free(self) -> np.ndarray:
        return np.asarray(self.data == FREE)

    # -- transforms ----------------------------------------------------------------------------
    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """The cell containing (x, y); may lie outside the map (check with in_bounds).
        Raises ValueError for a point no cell can hold (NaN, inf, or so far that the cell index
        overflows), instead of an OverflowError from deep inside a node."""
        fx = (x - self.origin[0]) / self.resolution
        fy = (y - self.origin[1]) / self.resolution
        if not (abs(fx) < _MAX_INDEX and abs(fy) < _MAX_INDEX):
            raise ValueError(f"point ({x}, {y}) is not a finite position within reach of any cell")
        return (int(math.floor(fy)), int(math.floor(fx)))

    def world_to_cells(self, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ix = np.floor((np.asarray(xs, dtype=np.float64) - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((np.asarray(ys, dtype=np.float64) - self.origin[1]) / self.resolution).astype(np.int64)
        return iy, ix

    def cell_to_world(self, iy: int, ix: int) -> tuple[float, float]:
        """The centre of cell (iy, ix) in the map frame."""
        return (self.origin[0] + (ix + 0.5) * self.resolution, self.origin[1] + (iy + 0.5) * self.resolution)

    def cells_to_world(self, cells: np.ndarray) -> np.ndarray:
        """(N, 2) [iy, ix] cells -> (N, 2) [x, y] centres."""
        c = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        return np.column_stack(
            (self.origin[0] + (c[:, 1] + 0.5) * self.resolution, self.origin[1] + (c[:, 0] + 0.5) * self.resolution)
        )

    def in_bounds(self, iy: int, ix: int) -> bool:
        return 0 <= iy < self.height and 0 <= ix < self.width

    def contains(self, x: float, y: float) -> bool:
        try:
            return self.in_bounds(*self.world_to_cell(x, y))
        except ValueError:      # NaN / inf / absurdly far: on no map
            return False

    def copy(self) -> Grid:
        return Grid(self.data.copy(), self.resolution, self.origin, self.source)

    def padded(self, bottom: int, left: int, top: int, right: int, value: int = UNKNOWN) -> Grid:
        """This grid grown by whole cells on each side (new cells = value); the world stays put."""
        if min(bottom, left, top, right) < 0:
            raise MapError(f"{self.source or 'grid'}: padding must be >= 0, got {(bottom, left, top, right)}")
        data = np.pad(self.data, ((bottom, top), (left, right)), constant_values=value)
        origin = (self.origin[0] - left * self.resolution, self.origin[1] - bottom * self.resolution)
        return Grid(data, self.resolution, origin, self.source)

    def growth_to_include(self, xmin: float, ymin: float, xmax: float, ymax: float,
                          margin: float) -> tuple[int, int, int, int]:
        """Cells to add (bottom, left, top, right) so the box plus margin lies on the map.
        Raises ValueError when the box is not finite or the padding could not be counted in cells."""
        for name, v in (("xmin", xmin), ("ymin", ymin), ("xmax", xmax), ("ymax", ymax), ("margin", margin)):
            if not math.isfinite(v):
                raise ValueError(f"growth_to_include: {name} must be finite, got {v}")
        res = self.resolution
        x0, y0 = self.origin
        x1, y1 = x0 + self.width * res, y0 + self.height * res
        q = ((y0 - (ymin - margin)) / res, (x0 - (xmin - margin)) / res,
             ((ymax + margin) - y1) / res, ((xmax + margin) - x1) / res)
        if not all(abs(v) < _MAX_INDEX for v in q):
            raise ValueError(f"growth_to_include: the box ({xmin}, {ymin}, {xmax}, {ymax}) "
                             f"plus {margin} m is beyond any map")
        bottom, left, top, right = (max(0, int(math.ceil(v))) for v in q)
        return (bottom, left, top, right)


# -- readers ---------------------------------------------------------------------------------


def disc_window(shape: tuple[int, int], resolution: float, origin: tuple[float, float], x: float, y: float,
                radius: float) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The cells whose centres lie within `radius` m of (x, y): the bounding window of the grid
    (a pair of slices) and a bool mask of the disc over it; None when no cell qualifies or the
    input is not finite (radius < 0 included)."""
    cx = (x - origin[0]) / resolution - 0.5          # fractional index of (x, y) among cell centres
    cy = (y - origin[1]) / resolution - 0.5
    rc = radius / resolution
    if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(rc)) or rc < 0:
        return None
    h, w = shape
    y0, y1 = max(0, int(math.floor(cy - rc))), min(h, int(math.ceil(cy + rc)) + 1)
    x0, x1 = max(0, int(math.floor(cx - rc))), min(w, int(math.ceil(cx + rc)) + 1)
    if y0 >= y1 or x0 >= x1:
        return None
    iy, ix = np.mgrid[y0:y1, x0:x1]
    return (slice(y0, y1), slice(x0, x1)), (iy - cy) ** 2 + (ix - cx) ** 2 <= rc * rc


def empty(width_m: float, height_m: float, resolution: float, origin: tuple[float, float] = (0.0, 0.0),
          value: int = FREE) -> Grid:
    """A map with every cell `value` (FREE, or UNKNOWN for exploration)."""
    if not (width_m > 0 and height_m > 0 and resolution > 0):
        raise MapError(f"empty map: width, height and resolution must be positive, got {width_m}, {height_m}, {resolution}")
    w = max(1, int(round(width_m / resolution)))
    h = max(1, int(round(height_m / resolution)))
    return Grid(np.full((h, w), value, dtype=np.int8), float(resolution), origin, source="empty")


MAX_IMAGE_PIXELS = 100_000_000   # a map image beyond this is refused before it is decoded (map.max_cells' bound)
# A map file's size: 4 bytes a pixel of that cap (8-bit RGBA, 16-bit grey, an ASCII PGM's "255 ")
# and room for a header; a Moving AI map (a byte a cell) within it too.
MAX_MAP_FILE_BYTES = 4 * MAX_IMAGE_PIXELS + (1 << 20)


def _map_file_error(path: Path, what: str, exc: FileReadError) -> MapError:
    if exc.missing:
        return MapError(f"{path}: {what} not found")
    return MapError(f"{path}: cannot read {what} ({exc})")


def _read_image(path: Path) -> np.ndarray:
    """Greyscale image as uint8 with rows top-first, plus nothing else; errors name the file."""
    from PIL import Image, UnidentifiedImageError

    try:
        f = open_regular(path, MAX_MAP_FILE_BYTES)
    except FileReadError as exc:
        raise _map_file_error(path, "image file", exc) from None
    try:
        with f, Image.open(f) as im:
            if im.width * im.height > MAX_IMAGE_PIXELS:    # checked before a pixel is decoded
                raise MapError(f"{path}: image of {im.width}x{im.height} pixels, more than a map may have "
                               f"({MAX_IMAGE_PIXELS:.0e})")
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im, dtype=np.float64)
                top = 65535.0 if arr.max(initial=0) > 255 else 255.0
                return np.clip(np.round(arr * 255.0 / top), 0, 255).astype(np.uint8)
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                # map_server averages the colour channels and ignores alpha for occupancy.
                return np.asarray(im.convert("RGBA").convert("RGB").convert("L"), dtype=np.uint8)
            return np.asarray(im.convert("L"), dtype=np.uint8)
    except MapError:
        raise
    except UnidentifiedImageError as exc:
        raise MapError(f"{path}: not a readable image ({exc})") from None
    except Image.DecompressionBombError as exc:
        raise MapError(f"{path}: image too large ({exc})") from None
    except OSError as exc:
        raise MapError(f"{path}: cannot read image ({exc})") from None
    except (ValueError, SyntaxError, EOFError, IndexError) as exc:
        # Pillow's decoders say "bad header" this way too (a PGM with maxval 0, a P2 PGM with
        # fewer values than pixels)
        raise MapError(f"{path}: not a readable image ({exc or type(exc).__name__})") from None


def load_image(path: str | Path, resolution: float, origin: tuple[float, float] = (0.0, 0.0),
               threshold: int = 127) -> Grid:
    """A plain PNG/PGM floorplan: pixels <= threshold are occupied (Player/Stage rule), others free."""
    path = Path(path)
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise MapError(f"{path}: resolution must be a positive number of metres per pixel, got {resolution!r}")
    img = _read_image(path)
    data = np.where(img <= threshold, OCCUPIED, FREE).astype(np.int8)[::-1]
    return Grid(np.ascontiguousarray(data), float(resolution), origin, source=str(path))


def _parse_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        text = read_text(path, MAX_TEXT_BYTES)
    except FileReadError as exc:
        raise _map_file_error(path, "map YAML file", exc) from None
    class _Loader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML has no type stubs here
        """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last one
        silently: a map whose `resolution` is written twice would be read at the second)."""

        def construct_mapping(self, node, deep=False):  # type: ignore[no-untyped-def]  # PyYAML's signature
            seen: set[object] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if isinstance(key, (str, int, float, bool)) and key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {key!r} is given twice (line {key_node.start_mark.line + 1})")
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    try:
        doc = yaml.load(text, Loader=_Loader)  # noqa: S506  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise MapError(f"{path}: not valid YAML ({exc})") from None
    except RecursionError:
        raise MapError(f"{path}: not valid YAML (nested too deeply)") from None
    if not isinstance(doc, dict):
        raise MapError(f"{path}: expected a YAML mapping with image, resolution and origin")
    return doc


# PyYAML reads YAML 1.1, whose floats need a dot and a signed exponent: 1e-09, 1e300 and 1.0e300
# come out as strings. map_server (yaml-cpp) reads them as numbers, and so does this.
_SCIENTIFIC = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+")


def _number(v: Any) -> float | None:
    """A YAML value as a finite float (an int, a float, or a string in scientific notation); else None."""
    if isinstance(v, str) and _SCIENTIFIC.fullmatch(v.strip()):
        v = float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:      # an int beyond any float
        return None
    return f if math.isfinite(f) else None


def _num(path: Path, doc: dict[str, Any], key: str, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise MapError(f"{path}: missing key '{key}'")
        return default
    v = _number(doc[key])
    if v is None:
        raise MapError(f"{path}: key '{key}' must be a finite number, got {doc[key]!r}")
    return v


def load_map_yaml(path: str | Path) -> Grid:
    """A ROS map_server map: YAML metadata plus its image."""
    path = Path(path)
    doc = _parse_yaml(path)
    if "image" not in doc or not isinstance(doc["image"], str):
        raise MapError(f"{path}: missing key 'image' (the map picture's file name)")
    resolution = _num(path, doc, "resolution")
    if resolution <= 0:
        raise MapError(f"{path}: 'resolution' must be positive, got {resolution}")
    given = doc.get("origin")
    values = [_number(v) for v in given] if isinstance(given, (list, tuple)) else []
    origin = [v for v in values if v is not None]
    if len(values) != 3 or len(origin) != 3:
        raise MapError(f"{path}: 'origin' must be [x, y, yaw], finite numbers in metres and radians, got {given!r}")
    if abs(origin[2]) > 1e-9:
        raise MapError(f"{path}: rotated map origins (yaw = {origin[2]}) are not supported; rotate the image instead")
    negate = doc.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"{path}: 'negate' must be 0 or 1, got {negate!r}")
    occ_t = _num(path, doc, "occupied_thresh", 0.65)
    free_t = _num(path, doc, "free_thresh", 0.196)
    if not (0.0 <= free_t <= occ_t <= 1.0):
        raise MapError(f"{path}: need 0 <= free_thresh <= occupied_thresh <= 1, got {free_t} and {occ_t}")
    mode = doc.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"{path}: 'mode' must be trinary, scale or raw, got {mode!r}")
    image = Path(doc["image"])
    if not image.is_absolute():
        image = path.parent / image
    img = _read_image(image).astype(np.float64)
    if mode == "raw":
        data = np.clip(img, -1, 100)
        data[img == 255] = UNKNOWN
    else:
        p = img / 255.0 if negate else (255.0 - img) / 255.0
        data = np.full(img.shape, UNKNOWN, dtype=np.float64)
        data[p > occ_t] = OCCUPIED
        data[p < free_t] = FREE
        if mode == "scale":
            mid = (p >= free_t) & (p <= occ_t)
            data[mid] = np.round(99.0 * (p[mid] - free_t) / max(occ_t - free_t, 1e-12))
    data = np.ascontiguousarray(data.astype(np.int8)[::-1])
    return Grid(data, resolution, (origin[0], origin[1]), source=str(path))


def load_movingai(path: str | Path) -> Grid:
    """A Moving AI benchmark map; one cell per metre so costs come out in cells."""
    path = Path(path)
    try:
        lines = read_text(path, MAX_MAP_FILE_BYTES, encoding="ascii").splitlines()
    except FileReadError as exc:
        if exc.missing:
            raise MapError(f"{path}: map file not found") from None
        raise MapError(f"{path}: cannot read a Moving AI map ({exc})") from None
    lines = [ln.rstrip("\r") for ln in lines]
    hdr: dict[str, str] = {}
    i = 0
    while i < len(lines) and lines[i].strip() != "map":
        parts = lines[i].split()
        if len(parts) != 2:
            raise MapError(f"{path}: bad header line {i + 1}: {lines[i]!r}")
        hdr[parts[0]] = parts[1]
        i += 1
    if i == len(lines):
        raise MapError(f"{path}: bad header: no 'map' line")
    if hdr.get("type") != "octile":
        raise MapError(f"{path}: bad header: expected 'type octile', got {hdr.get('type')!r}")
    try:
        h, w = int(hdr["height"]), int(hdr["width"])
    except (KeyError, ValueError):
        raise MapError(f"{path}: bad header: need integer 'height' and 'width'") from None
    rows = [ln for ln in lines[i + 1:] if ln != ""]
    if len(rows) != h or any(len(r) != w for r in rows):
        bad = next((k for k, r in enumerate(rows) if len(r) != w), None)
        raise MapError(f"{path}: size mismatch: header says {w}x{h}, found {len(rows)} rows"
                       + (f" (row {bad} has {len(rows[bad])} characters)" if bad is not None else ""))
    chars = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(h, w)
    free = np.isin(chars, np.frombuffer(b".GS", dtype=np.uint8))
    data = np.where(free, FREE, OCCUPIED).astype(np.int8)[::-1]
    return Grid(np.ascontiguousarray(data), 1.0, (0.0, 0.0), source=str(path))


def movingai_cell(grid: Grid, x: int, y_top: int) -> tuple[int, int]:
    """Moving AI (x = column, y = row from the top) -> (iy, ix)."""
    return (grid.height - 1 - int(y_top), int(x))


def load_any(path: str | Path, resolution: float | None = None) -> Grid:
    """Dispatch on the file name: .yaml/.yml map_server, .map Moving AI, else an image (needs resolution)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_map_yaml(p)
    if suffix == ".map":
        return load_movingai(p)
    if suffix in (".png", ".pgm", ".bmp", ".gif"):
        if resolution is None:
            raise MapError(f"{p}: an image map needs a resolution (metres per pixel)")
        return load_image(p, resolution)
    raise MapError(f"{p}: unknown map type '{suffix}' (expected .yaml, .map, .png or .pgm)")


# -- writer ----------------------------------------------------------------------------------


def save_map_yaml(grid: Grid, path: str | Path) -> Path:
    """Write YAML + PGM (map_saver's trinary grey levels); returns the YAML path."""
    from PIL import Image

    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise MapError(f"{path}: map YAML path must end in .yaml")
    pgm = path.with_suffix(".pgm")
    img = np.full(grid.data.shape, _PGM_UNKNOWN, dtype=np.uint8)
    img[grid.data == FREE] = _PGM_FREE
    img[grid.data == OCCUPIED] = _PGM_OCCUPIED
    Image.fromarray(np.ascontiguousarray(img[::-1])).save(pgm)
    path.write_text(
        f"image: {pgm.name}\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{grid.origin[0]!r}, {grid.origin[1]!r}, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n",
        encoding="utf-8",
    )
    return path
