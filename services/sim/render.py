"""One picture of a simulated run, in the manner of the paper's figures.

Theory of operation
-------------------
The canvas covers the true world's grid, ``scale`` pixels per cell, with y up (row 0 of the
picture is the top of the map, so grid rows are flipped). Raster layers are sampled per pixel
centre: a pixel's world point is mapped into each layer's own grid (the navd map may have another
resolution or origin than the true world, given by ``grid_resolution`` / ``grid_origin``), and
the pixel takes the colour of the topmost layer that is set there. Because the pixel-to-cell map
is separable (columns depend on x only, rows on y only) this is two index vectors and one fancy
index per layer, with no per-pixel Python.

Painting order, bottom to top: free space, wall thickening, object thickening, true obstacles the
robot was not given, prior walls (and cspace walls), learned objects (aged, then recent), then
the vector layers: planned paths (older ones fainter), walker tracks, the driven trajectory, the
start and goal markers. A title bar sits above the map and a legend below it, listing only what
was drawn. Nothing here reads the clock or global state; the only side effect is the PNG file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from navd.errors import NavdValueError

__all__ = ["RenderError", "render_run", "COLOURS", "HEADER_PX", "MIN_WIDTH_PX"]

HEADER_PX = 24
MIN_WIDTH_PX = 600

COLOURS: dict[str, tuple[int, int, int]] = {
    "free": (255, 255, 255),
    "true_world": (150, 150, 150),  # real obstacles (all of them, under the prior walls)
    "wall": (0, 0, 0),  # prior map / cspace walls
    "wall_zone": (196, 210, 236),  # wall thickening
    "object": (205, 30, 30),  # learned objects (cspace layer 3, and recent)
    "object_zone": (248, 196, 196),  # object thickening
    "object_aged": (245, 150, 30),
    "path": (20, 80, 230),
    "trajectory": (0, 150, 60),
    "start": (0, 210, 0),
    "goal": (255, 200, 0),
}
WALKER_COLOURS = [(0, 170, 190), (160, 60, 200), (140, 100, 40), (230, 0, 140)]
ROBOT_COLOURS = [(0, 150, 60), (220, 60, 20), (30, 90, 220), (200, 0, 160), (0, 170, 170), (150, 110, 0),
                 (110, 40, 200), (90, 160, 0), (240, 120, 0), (80, 80, 80)]
_BG_HEADER = (235, 235, 235)
_TEXT = (0, 0, 0)


class RenderError(NavdValueError):
    """Bad input to the renderer (wrong shape, non-finite coordinates, ...)."""


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow built without FreeType
        return ImageFont.load_default()


def _mask(name: str, a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    m = np.asarray(a)
    if m.ndim != 2 or m.size == 0:
        raise RenderError(f"{name} must be a non-empty 2-D array [iy, ix], got shape {m.shape}")
    if m.dtype != np.bool_ and not np.issubdtype(m.dtype, np.integer):
        raise RenderError(f"{name} must be a bool or integer array, got dtype {m.dtype}")
    return m


def _points(name: str, a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise RenderError(f"{name} must be a (K, 2) array of world x, y, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise RenderError(f"{name} has non-finite coordinates")
    return p


def _xy(name: str, p: tuple[float, float] | None) -> tuple[float, float] | None:
    if p is None:
        return None
    try:
        x, y = (float(v) for v in p)
    except (TypeError, ValueError):
        raise RenderError(f"{name} must be a pair (x, y), got {p!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise RenderError(f"{name} must be finite, got {p!r}")
    return x, y


def _pair(name: str, p: tuple[float, float]) -> tuple[float, float]:
    q = _xy(name, p)
    assert q is not None
    return q


class _Canvas:
    """Pixel <-> world transform for the map region."""

    def __init__(self, shape: tuple[int, int], res: float, origin: tuple[float, float], scale: int) -> None:
        self.h, self.w = shape
        self.res, self.ox, self.oy, self.scale = res, origin[0], origin[1], scale
        self.wpx, self.hpx = self.w * scale, self.h * scale
        px = self.res / scale
        # world coordinates of pixel centres (x per column, y per row; row 0 is the top)
        self.xs = self.ox + (np.arange(self.wpx) + 0.5) * px
        self.ys = self.oy + (self.hpx - np.arange(self.hpx) - 0.5) * px

    def sample(self, grid: np.ndarray, res: float, origin: tuple[float, float]) -> np.ndarray:
        """Boolean picture: True where the pixel centre falls in a set cell of ``grid``."""
        gh, gw = grid.shape
        ix = np.floor((self.xs - origin[0]) / res).astype(np.int64)
        iy = np.floor((self.ys - origin[1]) / res).astype(np.int64)
        okx, oky = (ix >= 0) & (ix < gw), (iy >= 0) & (iy < gh)
        out = grid[np.clip(iy, 0, gh - 1)[:, None], np.clip(ix, 0, gw - 1)[None, :]]
        return out & oky[:, None] & okx[None, :]

    def to_px(self, pts: np.ndarray) -> list[tuple[float, float]]:
        u = (pts[:, 0] - self.ox) / self.res * self.scale
        v = HEADER_PX + self.hpx - (pts[:, 1] - self.oy) / self.res * self.scale
        return list(zip(u.tolist(), v.tolist()))


def _legend_layout(entries: list[tuple[str, tuple[int, int, int]]], width: int, font) -> tuple[list, int]:
    """Flow the legend entries into rows; returns ((x, y, label, colour), ...) and the strip height."""
    pad, sw, gap, row_h = 6, 12, 14, 18
    x, y, placed = pad, pad, []
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    for label, colour in entries:
        wlab = int(math.ceil(probe.textlength(label, font=font)))
        need = sw + 4 + wlab
        if x > pad and x + need > width - pad:
            x, y = pad, y + row_h
        placed.append((x, y, label, colour))
        x += need + gap
    return placed, (y + row_h + pad) if entries else 0


def render_run(
    path: str | Path,
    *,
    true_world: np.ndarray,
    resolution: float,
    origin: tuple[float, float],
    prior_walls: np.ndarray | None = None,
    layers: np.ndarray | None = None,
    objects_recent: np.ndarray | None = None,
    objects_aged: np.ndarray | None = None,
    paths: Sequence[np.ndarray] = (),
    trajectory: np.ndarray | None = None,
    walkers: Sequence[np.ndarray] = (),
    start: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
    title: str = "",
    scale: int | None = None,
    grid_resolution: float | None = None,
    grid_origin: tuple[float, float] | None = None,
    robots: Sequence[tuple[str, np.ndarray | None, tuple[float, float] | None, tuple[float, float] | None]] = (),
) -> Path:
    """Draw a run and write it as a PNG at ``path``; returns the path.

    ``true_world`` sets the canvas (its grid, ``resolution`` and ``origin``). ``prior_walls``,
    ``layers`` (navd.cspace codes 0 free, 1 wall, 2 wall thickening, 3 object, 4 object
    thickening), ``objects_recent`` and ``objects_aged`` are on navd's grid, which is the true
    world's unless ``grid_resolution`` / ``grid_origin`` say otherwise. ``paths`` are oldest first.
    The picture is ``W * scale`` wide and ``HEADER_PX + H * scale + legend`` tall; ``scale``
    defaults to the smallest integer giving at least ``MIN_WIDTH_PX``. ``robots`` (a fleet run):
    (name, trajectory, start, goal) per robot, each in its own colour, the start a disc and the
    goal a diamond in that colour with the name beside it.
    """
    world = _mask("true_world", true_world)
    if world is None:
        raise RenderError("true_world is required")
    try:
        res = float(resolution)
    except (TypeError, ValueError):
        raise RenderError(f"resolution must be a number, got {resolution!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise RenderError(f"resolution must be > 0, got {resolution!r}")
    org = _pair("origin", origin)
    gres = res if grid_resolution is None else float(grid_resolution)
    if not (math.isfinite(gres) and gres > 0):
        raise RenderError(f"grid_resolution must be > 0, got {grid_resolution!r}")
    gorg = org if grid_origin is None else _pair("grid_origin", grid_origin)
    h, w = world.shape
    if scale is None:
        scale = max(1, math.ceil(MIN_WIDTH_PX / w))
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise RenderError(f"scale must be a positive integer, got {scale!r}")
    scale = int(scale)
    prior = _mask("prior_walls", prior_walls)
    lay = _mask("layers", layers)
    recent = _mask("objects_recent", objects_recent)
    aged = _mask("objects_aged", objects_aged)
    navd_shapes = {n: a.shape for n, a in
                   (("prior_walls", prior), ("layers", lay), ("objects_recent", recent), ("objects_aged", aged))
                   if a is not None}
    if len(set(navd_shapes.values())) > 1:
        raise RenderError(f"navd grid layers must share one shape, got {navd_shapes}")
    if lay is not None and (lay.min() < 0 or lay.max() > 4):
        raise RenderError(f"layers codes must be 0..4, got range {lay.min()}..{lay.max()}")
    plist = [_points(f"paths[{i}]", p) for i, p in enumerate(paths)]
    traj = _points("trajectory", trajectory)
    wlist = [_points(f"walkers[{i}]", p) for i, p in enumerate(walkers)]
    st, gl = _xy("start", start), _xy("goal", goal)

    cv = _Canvas((h, w), res, org, scale)
    img = np.empty((cv.hpx, cv.wpx, 3), dtype=np.uint8)
    img[:] = COLOURS["free"]
    legend: list[tuple[str, tuple[int, int, int]]] = []

    def paint(mask: np.ndarray, key: str, label: str | None) -> None:
        if mask.any():
            img[mask] = COLOURS[key]
            if label and all(c != COLOURS[key] for _, c in legend):  # one entry per colour
                legend.append((label, COLOURS[key]))

    if lay is not None:
        paint(cv.sample(lay == 2, gres, gorg), "wall_zone", "wall thickening")
        paint(cv.sample(lay == 4, gres, gorg), "object_zone", "object thickening")
    paint(cv.sample(world != 0, res, org), "true_world", "true world")
    if prior is not None:
        paint(cv.sample(prior != 0, gres, gorg), "wall", "prior map walls")
    if lay is not None:
        paint(cv.sample(lay == 1, gres, gorg), "wall", "prior map walls")
        paint(cv.sample(lay == 3, gres, gorg), "object", "objects (recent)" if recent is not None else "objects")
    if aged is not None:
        paint(cv.sample(aged != 0, gres, gorg), "object_aged", "objects (ageing)")
    if recent is not None:
        paint(cv.sample(recent != 0, gres, gorg), "object", "objects (recent)")

    font = _font(12)
    # vector layers are drawn on an RGBA overlay so older paths can be faint
    lw = max(2, round(min(cv.wpx, cv.hpx) / 300))
    over = Image.new("RGBA", (cv.wpx, HEADER_PX + cv.hpx), (0, 0, 0, 0))
    dr = ImageDraw.Draw(over)
    drawn_paths = [p for p in plist if p is not None and len(p) > 0]
    for i, p in enumerate(drawn_paths):
        age = len(drawn_paths) - 1 - i  # 0 = newest
        alpha = 255 if age == 0 else max(50, 150 - 30 * (age - 1))
        pts = cv.to_px(p)
        if len(pts) == 1:
            pts = pts * 2
        dr.line(pts, fill=COLOURS["path"] + (alpha,), width=lw if age == 0 else max(1, lw - 1), joint="curve")
    if drawn_paths:
        legend.append(("planned paths (older fainter)", COLOURS["path"]))
    for i, p in enumerate(wlist):
        if p is None or len(p) == 0:
            continue
        col = WALKER_COLOURS[i % len(WALKER_COLOURS)]
        pts = cv.to_px(p)
        if len(pts) > 1:
            dr.line(pts, fill=col + (200,), width=max(1, lw - 1))
        ex, ey = pts[-1]
        rr = lw + 2
        dr.ellipse((ex - rr, ey - rr, ex + rr, ey + rr), fill=col + (255,))
        legend.append((f"walker {i + 1}", col))
    if traj is not None and len(traj) > 0:
        pts = cv.to_px(traj)
        if len(pts) == 1:
            pts = pts * 2
        dr.line(pts, fill=COLOURS["trajectory"] + (255,), width=lw, joint="curve")
        legend.append(("driven trajectory", COLOURS["trajectory"]))
    mr = max(5, 3 * lw)
    if st is not None:
        (sx, sy), = cv.to_px(np.array([st]))
        dr.ellipse((sx - mr, sy - mr, sx + mr, sy + mr), fill=COLOURS["start"] + (255,), outline=(0, 0, 0, 255))
        legend.append(("start", COLOURS["start"]))
    if gl is not None:
        (gx, gy), = cv.to_px(np.array([gl]))
        dr.polygon([(gx, gy - mr - 1), (gx + mr + 1, gy), (gx, gy + mr + 1), (gx - mr - 1, gy)],
                   fill=COLOURS["goal"] + (255,), outline=(0, 0, 0, 255))
        legend.append(("goal", COLOURS["goal"]))

    for i, (name, rtraj, rst, rgl) in enumerate(robots):
        col = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        rt = _points(f"robots[{i}] trajectory", rtraj)
        if rt is not None and len(rt) > 0:
            pts = cv.to_px(rt)
            if len(pts) == 1:
                pts = pts * 2
            dr.line(pts, fill=col + (255,), width=lw, joint="curve")
        rs, rg = _xy(f"robots[{i}] start", rst), _xy(f"robots[{i}] goal", rgl)
        if rs is not None:
            (sx, sy), = cv.to_px(np.array([rs]))
            dr.ellipse((sx - mr, sy - mr, sx + mr, sy + mr), fill=col + (255,), outline=(0, 0, 0, 255))
        if rg is not None:
            (gx, gy), = cv.to_px(np.array([rg]))
            dr.polygon([(gx, gy - mr - 1), (gx + mr + 1, gy), (gx, gy + mr + 1), (gx - mr - 1, gy)],
                       fill=col + (255,), outline=(0, 0, 0, 255))
            dr.text((gx + mr + 2, gy - 6), str(name), fill=(0, 0, 0, 255), font=font)
        legend.append((f"{name}", col))

    placed, legend_h = _legend_layout(legend, cv.wpx, font)
    full = Image.new("RGB", (cv.wpx, HEADER_PX + cv.hpx + legend_h), COLOURS["free"])
    full.paste(Image.fromarray(img, "RGB"), (0, HEADER_PX))
    hd = ImageDraw.Draw(full)
    hd.rectangle((0, 0, cv.wpx - 1, HEADER_PX - 1), fill=_BG_HEADER)
    hd.text((6, (HEADER_PX - 12) // 2), str(title), fill=_TEXT, font=font)
    if legend_h:
        top = HEADER_PX + cv.hpx
        hd.rectangle((0, top, cv.wpx - 1, top + legend_h - 1), fill=_BG_HEADER)
        for x, y, label, colour in placed:
            hd.rectangle((x, top + y + 2, x + 12, top + y + 14), fill=colour, outline=(0, 0, 0))
            hd.text((x + 16, top + y + 2), label, fill=_TEXT, font=font)
    # the overlay must not spill into the header
    full_rgba = full.convert("RGBA")
    map_overlay = Image.new("RGBA", full.size, (0, 0, 0, 0))
    map_overlay.paste(over.crop((0, HEADER_PX, cv.wpx, HEADER_PX + cv.hpx)), (0, HEADER_PX))
    full_rgba.alpha_composite(map_overlay)
    out = Path(path)
    full_rgba.convert("RGB").save(out, format="PNG")
    return out
