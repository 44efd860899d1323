"""Pictures and map files of a map snapshot, for `navctl map` (pure: numpy and Pillow, no bus).

Theory of operation
-------------------
A MapSnapshot's layers hold one code per cell (rows from the bottom): 0 free, 1 wall, 2 wall
thickening, 3 object, 4 object thickening, 5 static object, 6 unknown. ``to_grid`` turns them into
an occupancy grid that map_server's trinary YAML/PGM keeps (walls and objects occupied, unknown
205, the rest free), so `navd plan`, `[map] file` or ROS read the saved map back as it was.
``render`` draws the picture a person reads: each cell scaled up to whole pixels (top of the
picture = top of the map), the planned path, the waypoint being driven to, the robot as a disc of
its radius with a heading tick, and a legend naming every colour. Everything here is a function
of its arguments.
"""
from __future__ import annotations

import math

import numpy as np

from navd.grid import FREE, OCCUPIED, UNKNOWN, Grid

LAYER_NAMES = ("free", "wall", "wall thickening", "object (learned)", "object thickening",
               "static object", "unknown")
PALETTE = np.array([[255, 255, 255], [0, 0, 0], [200, 210, 235], [210, 40, 40], [250, 200, 200],
                    [240, 150, 40], [150, 150, 150]], dtype=np.uint8)
PATH_RGB = (30, 120, 220)
ROBOT_RGB = (20, 160, 60)
TARGET_RGB = (160, 40, 200)


def layers_of(snap) -> np.ndarray:
    """The snapshot's layer codes as an (height, width) uint8 array, rows from the bottom."""
    return np.frombuffer(snap.layers, dtype=np.uint8).reshape(snap.height, snap.width)


def to_grid(snap) -> Grid:
    """An occupancy grid of the snapshot: walls and objects occupied, unknown unknown, else free."""
    layers = layers_of(snap)
    data = np.full(layers.shape, FREE, dtype=np.int8)
    data[np.isin(layers, (1, 3, 5))] = OCCUPIED
    data[layers == 6] = UNKNOWN
    return Grid(data, snap.resolution, (snap.origin_x, snap.origin_y))


def render(snap, pose: tuple[float, float, float] | None = None, path: list | None = None,
           target: tuple[float, float] | None = None, radius: float = 0.275, min_size: int = 600,
           title: str = ""):
    """A PIL image of the snapshot with the path, target, robot and a legend."""
    from PIL import Image, ImageDraw

    layers = layers_of(snap)
    h, w = layers.shape
    scale = max(1, int(math.ceil(min_size / max(h, w)))) if max(h, w) < min_size else 1
    rgb = PALETTE[np.clip(layers, 0, len(PALETTE) - 1)][::-1]
    if scale > 1:
        rgb = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
    map_img = Image.fromarray(np.ascontiguousarray(rgb))
    px_per_m = scale / snap.resolution

    def px(x: float, y: float) -> tuple[float, float]:
        return ((x - snap.origin_x) * px_per_m, (h - (y - snap.origin_y) / snap.resolution) * scale)

    draw = ImageDraw.Draw(map_img)
    if path:
        pts = [px(float(p[0]), float(p[1])) for p in path]
        if len(pts) > 1:
            draw.line(pts, fill=PATH_RGB, width=max(2, scale // 2))
    if target is not None:
        tx, ty = px(*target)
        half = max(3, scale)
        draw.rectangle([tx - half, ty - half, tx + half, ty + half], outline=TARGET_RGB, width=2)
    if pose is not None:
        cx, cy = px(pose[0], pose[1])
        r = max(3.0, radius * px_per_m)
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], outline=ROBOT_RGB, width=max(2, scale // 3))
        draw.line([cx, cy, cx + r * math.cos(pose[2]), cy - r * math.sin(pose[2])], fill=ROBOT_RGB,
                  width=max(2, scale // 3))

    # the legend: one row per colour, below the map
    rows = [(tuple(int(c) for c in PALETTE[i]), name) for i, name in enumerate(LAYER_NAMES)]
    rows += [(PATH_RGB, "planned path"), (TARGET_RGB, "waypoint driven to"), (ROBOT_RGB, "robot (radius, heading)")]
    line_h, cols = 16, 2
    legend_h = 8 + line_h * (-(-len(rows) // cols)) + (line_h if title else 0)
    width = max(map_img.width, 420)
    out = Image.new("RGB", (width, map_img.height + legend_h), (255, 255, 255))
    out.paste(map_img, (0, 0))
    d = ImageDraw.Draw(out)
    y0 = map_img.height + 4
    if title:
        d.text((6, y0), title, fill=(0, 0, 0))
        y0 += line_h
    col_w = width // cols
    for k, (rgb_c, name) in enumerate(rows):
        x = 6 + (k % cols) * col_w
        y = y0 + (k // cols) * line_h
        d.rectangle([x, y + 2, x + 11, y + 13], fill=rgb_c, outline=(0, 0, 0))
        d.text((x + 17, y + 2), name, fill=(0, 0, 0))
    return out
