"""navd messages -> Foxglove messages: what the live view (`navctl foxglove`) and the recordings
(`navctl record`, `navd-sim scenario --record`) show, in one place.

Theory of operation
-------------------
A :class:`Converter` is fed the robot's messages one by one (``feed(topic_name, msg)``) and answers
the Foxglove messages to log, as ``Out(channel, schema, data)``: ``schema`` is a Foxglove schema
name (``"Grid"``, ``"LaserScan"``, ...) with ``data`` a plain dict shaped as that schema's JSON
form (field names as Foxglove's docs give them), or ``"json:<Type>"`` with ``data`` the JSON bytes
of a navd message of that type. :func:`build` turns such a dict into the foxglove-sdk object that encodes it
(protobuf), so the conversion itself is plain data, readable and testable without a server.

What each channel holds (the README's Foxglove section lists them for users):

- ``/map`` (Grid, frame ``map``): the learned grid with a ``layer`` byte per cell (the snapshot's
  code, plus 7 for an object seen during this view that has aged away) and ``red/green/blue/alpha``
  so the 3D panel shows it readably: walls black, their thickening pale blue, objects red (recent),
  orange (aged away), brown (static), object thickening pink, unknown grey (when the snapshot
  carries code 6), free white;
- ``/scan`` (LaserScan, frame ``laser``; no-return readings as NaN);
- ``/tf`` (FrameTransforms): map -> odom (the localiser's correction, or the identity), odom ->
  base_link (odometry) and base_link -> laser (the laser offset), with every odometry message;
- ``/odom`` and ``/pose`` (PoseInFrame, frames ``odom`` and ``map``), ``/truth`` (simulator only);
- ``/path`` and ``/waypoints`` (PosesInFrame, ``map``): the cell path and the waypoints of the
  newest plan; empty poses when the plan failed;
- ``/objects`` (SceneUpdate): a cube per learned object cell (red recent, brown static);
- ``/avoidance`` (SceneUpdate, ``base_link``): the body, the avoider's window (red while avoiding)
  and the rules that fired as text; ``/markers``: the goal and the waypoint being driven to;
- JSON: ``/state``, ``/avoidance_rules``, ``/errors``, ``/device``, ``/goal_result`` (when the
  daemon has that topic), ``/robot_description``.

Pure: no zenoh, no asyncio, no clock (stamps come in the messages).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from navd import frames as F
from navd import messages as m
from navd.errors import NavdValueError

# Snapshot layer codes (navd.messages.MapSnapshot) and the two the viewer adds.
FREE, WALL, WALL_ZONE, OBJECT, OBJECT_ZONE, STATIC, UNKNOWN, AGED = range(8)
LAYER_NAMES = {FREE: "free", WALL: "wall", WALL_ZONE: "wall thickening", OBJECT: "object (recent)",
               OBJECT_ZONE: "object thickening", STATIC: "object (static)", UNKNOWN: "unknown",
               AGED: "object (aged away)"}
PALETTE = np.array([
    [255, 255, 255, 255],   # free
    [0, 0, 0, 255],         # wall
    [200, 210, 235, 255],   # wall thickening
    [210, 40, 40, 255],     # object, recent
    [250, 200, 200, 255],   # object thickening
    [140, 70, 20, 255],     # static object
    [128, 128, 128, 255],   # unknown
    [240, 150, 40, 255],    # object aged away
], dtype=np.uint8)

# Every channel the converter may log (the layout in configs/foxglove/ uses only these).
CHANNELS = ("/map", "/objects", "/scan", "/tf", "/odom", "/pose", "/truth", "/path", "/waypoints", "/avoidance",
            "/avoidance_rules", "/markers", "/goal", "/state", "/errors", "/device", "/goal_result",
            "/robot_description")

MAX_CUBES = 20_000          # object cells drawn as cubes at most (the grid shows them all anyway)


@dataclass(frozen=True)
class Out:
    channel: str            # Foxglove topic, e.g. "/scan"
    schema: str             # a foxglove.messages class name, or "json:<navd message type>"
    data: Any               # dict (schema) or bytes (json)


# -- small pieces ----------------------------------------------------------------------------


def timestamp(stamp: float) -> dict:
    """A stamp in seconds as Foxglove's {sec, nsec} (clamped at 0: its seconds are unsigned)."""
    if not math.isfinite(stamp) or stamp <= 0:
        return {"sec": 0, "nsec": 0}
    sec = int(stamp)
    nsec = min(999_999_999, int(round((stamp - sec) * 1e9)))
    return {"sec": sec, "nsec": nsec}


def stamp_ns(stamp: float) -> int:
    t = timestamp(stamp)
    return t["sec"] * 1_000_000_000 + t["nsec"]


def quaternion(theta: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}


def yaw(q: dict) -> float:
    """Heading of a quaternion (rotation about z), e.g. of a pose a user clicked in Foxglove."""
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def pose(x: float, y: float, theta: float = 0.0, z: float = 0.0) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)}, "orientation": quaternion(theta)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def frame_transform(stamp: float, t: m.Transform) -> dict:
    return {"timestamp": timestamp(stamp), "parent_frame_id": t.parent, "child_frame_id": t.child,
            "translation": {"x": t.x, "y": t.y, "z": 0.0}, "rotation": quaternion(t.theta)}


def json_bytes(msg: msgspec.Struct) -> bytes:
    """A navd message as JSON (inf and NaN become null, which JSON can hold)."""
    return msgspec.json.encode(msg)


# -- one message each -------------------------------------------------------------------------


def laser_scan(scan: m.Scan) -> dict:
    r = np.asarray(scan.ranges, dtype=np.float64)
    r = np.where(r >= scan.range_max, np.nan, r)
    n = len(scan.ranges)
    return {"timestamp": timestamp(scan.stamp), "frame_id": scan.frame_id, "pose": pose(0, 0),
            "start_angle": scan.angle_min, "end_angle": scan.angle_min + scan.angle_increment * (n - 1),
            "ranges": r.tolist(), "intensities": []}


def pose_in_frame(o: m.Odom | m.GroundTruth, frame_id: str | None = None) -> dict:
    return {"timestamp": timestamp(o.stamp), "frame_id": frame_id or o.frame_id, "pose": pose(o.x, o.y, o.theta)}


def poses_along(stamp: float, pts, frame_id: str) -> dict:
    """Points as poses, each heading to the next (the last keeps the previous heading)."""
    a = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    out = []
    th = 0.0
    for i in range(len(a)):
        if i + 1 < len(a):
            dx, dy = a[i + 1] - a[i]
            if dx or dy:
                th = math.atan2(dy, dx)
        out.append(pose(a[i, 0], a[i, 1], th))
    return {"timestamp": timestamp(stamp), "frame_id": frame_id, "poses": out}


def map_grid(snap: m.MapSnapshot, layers: np.ndarray) -> dict:
    """A snapshot's grid (codes per cell, rows from the bottom) as a Foxglove Grid: red, green,
    blue, alpha and layer, one byte each per cell."""
    codes = np.clip(layers, 0, len(PALETTE) - 1).astype(np.uint8)
    cells = np.empty(codes.shape + (5,), dtype=np.uint8)
    cells[..., :4] = PALETTE[codes]
    cells[..., 4] = codes
    fields = [{"name": n, "offset": i, "type": "Uint8"} for i, n in enumerate(("red", "green", "blue", "alpha", "layer"))]
    return {"timestamp": timestamp(snap.stamp), "frame_id": snap.frame_id,
            "pose": pose(snap.origin_x, snap.origin_y), "column_count": snap.width,
            "cell_size": {"x": snap.resolution, "y": snap.resolution},
            "row_stride": 5 * snap.width, "cell_stride": 5, "fields": fields, "data": cells.tobytes()}


def object_cubes(snap: m.MapSnapshot, layers: np.ndarray) -> dict:
    """SceneUpdate: one entity, a cube per learned object cell (capped at MAX_CUBES)."""
    iy, ix = np.nonzero((layers == OBJECT) | (layers == STATIC))
    cubes = []
    res = snap.resolution
    for y, x in list(zip(iy.tolist(), ix.tolist()))[:MAX_CUBES]:
        c = color(0.82, 0.16, 0.16, 0.9) if layers[y, x] == OBJECT else color(0.55, 0.27, 0.08, 0.9)
        cubes.append({"pose": pose(snap.origin_x + (x + 0.5) * res, snap.origin_y + (y + 0.5) * res, 0.0, 0.1),
                      "size": {"x": res, "y": res, "z": 0.2}, "color": c})
    ent = {"timestamp": timestamp(snap.stamp), "frame_id": snap.frame_id, "id": "learned_objects",
           "frame_locked": False, "cubes": cubes,
           "metadata": [{"key": "cells", "value": str(len(iy))}]}
    return {"deletions": [], "entities": [ent]}


def rule_text(r: m.Rule) -> str:
    return f"{r.distance}/{r.angle} -> v {r.speed}, w {r.turn} ({r.strength:.2f})"


def circle(radius: float, n: int = 48, z: float = 0.02) -> list[dict]:
    return [{"x": radius * math.cos(2 * math.pi * k / n), "y": radius * math.sin(2 * math.pi * k / n), "z": z}
            for k in range(n)]


def avoidance_scene(a: m.Avoidance, desc: m.RobotDescription) -> dict:
    """SceneUpdate in base_link: the body, the avoidance window (red while active) and the rules."""
    window = desc.avoid_window or 2 * (desc.radius or 0.275)
    active = color(0.9, 0.1, 0.1, 1.0) if a.active else color(0.5, 0.5, 0.5, 0.8)
    lines = [{"type": "LineLoop", "pose": pose(0, 0), "thickness": 0.02, "scale_invariant": False,
              "points": circle(window), "color": active}]
    cyl = [{"pose": pose(0, 0, 0, 0.1), "size": {"x": 2 * (desc.radius or 0.275), "y": 2 * (desc.radius or 0.275), "z": 0.2},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color(0.2, 0.4, 0.9, 0.35)}]
    top = sorted(a.rules, key=lambda r: -r.strength)[:4]
    head = f"{a.controller} v {a.v:.2f} w {a.w:.2f} nearest {a.nearest:.2f} m" if math.isfinite(a.nearest) \
        else f"{a.controller} v {a.v:.2f} w {a.w:.2f}"
    if a.reason:
        head += f" ({a.reason})"
    text = "\n".join([head, *(rule_text(r) for r in top)])
    texts = [{"pose": pose(0, 0, 0, 0.6), "billboard": True, "font_size": 14.0, "scale_invariant": True,
              "color": active, "text": text}]
    ent = {"timestamp": timestamp(a.stamp), "frame_id": F.BASE, "id": "avoider", "frame_locked": True,
           "lines": lines, "cylinders": cyl, "texts": texts,
           "metadata": [{"key": "active", "value": str(a.active).lower()}, {"key": "rules", "value": str(len(a.rules))}]}
    return {"deletions": [], "entities": [ent]}


def markers_scene(stamp: float, goal: m.Goal | None, target: m.Target | None) -> dict:
    ents = []
    if goal is not None:
        arrows = [{"pose": pose(goal.x, goal.y, goal.theta or 0.0, 0.05), "shaft_length": 0.3, "shaft_diameter": 0.05,
                   "head_length": 0.15, "head_diameter": 0.12, "color": color(0.1, 0.7, 0.2)}] if goal.theta is not None else []
        ents.append({"timestamp": timestamp(stamp), "frame_id": F.MAP, "id": "goal", "frame_locked": False,
                     "spheres": [{"pose": pose(goal.x, goal.y, 0, 0.05), "size": {"x": 0.25, "y": 0.25, "z": 0.25},
                                  "color": color(0.1, 0.7, 0.2, 0.8)}],
                     "arrows": arrows,
                     "texts": [{"pose": pose(goal.x, goal.y, 0, 0.4), "billboard": True, "font_size": 14.0,
                                "scale_invariant": True, "color": color(0.1, 0.5, 0.1), "text": f"goal {goal.id}"}]})
    if target is not None:
        ents.append({"timestamp": timestamp(stamp), "frame_id": target.frame_id, "id": "target", "frame_locked": False,
                     "spheres": [{"pose": pose(target.x, target.y, 0, 0.05), "size": {"x": 0.12, "y": 0.12, "z": 0.12},
                                  "color": color(0.95, 0.75, 0.1, 0.9)}]})
    return {"deletions": [], "entities": ents}


# -- the converter -----------------------------------------------------------------------------


def default_description() -> m.RobotDescription:
    """Until the daemon answers: the Pioneer's body, the laser at the centre, no localiser."""
    return F.robot_description(0.275, 0.07, 0.0, 0.55, False, 0.0)


class Converter:
    """Stateful conversion of one robot's stream: it remembers the newest map -> odom, the static
    frames, the goal and target (for the markers) and, per map geometry, which cells have been
    objects during this view (to show those that aged away)."""

    def __init__(self, description: m.RobotDescription | None = None, goal_result: bool = True):
        self.description = description or default_description()
        self.described = description is not None
        self.map_odom = next((t for t in self.description.transforms if t.parent == F.MAP and t.child == F.ODOM),
                             F.transform(F.MAP, F.ODOM, (0.0, 0.0, 0.0)))
        self.goal: m.Goal | None = None
        self.target: m.Target | None = None
        self._ever: np.ndarray | None = None
        self._geom: tuple | None = None
        self.goal_result = goal_result

    def set_description(self, d: m.RobotDescription) -> list[Out]:
        self.description, self.described = d, True
        for t in d.transforms:
            if t.parent == F.MAP and t.child == F.ODOM and not d.localiser:
                self.map_odom = t
        return [Out("/robot_description", "json:" + type(d).__name__, json_bytes(d)),
                Out("/tf", "FrameTransforms", {"transforms": [frame_transform(d.stamp, t) for t in d.transforms]})]

    def static_transforms(self, stamp: float) -> list[dict]:
        return [frame_transform(stamp, t) for t in self.description.transforms if not (t.parent == F.MAP and t.child == F.ODOM)]

    def odom_pose(self) -> F.Pose2:
        t = self.map_odom
        return (t.x, t.y, t.theta)

    def feed(self, name: str, msg: Any) -> list[Out]:
        fn = getattr(self, f"_on_{name}", None)
        return fn(msg) if fn is not None else []

    # one handler per navd topic name

    def _on_scan(self, s: m.Scan) -> list[Out]:
        return [Out("/scan", "LaserScan", laser_scan(s))]

    def _on_odom(self, o: m.Odom) -> list[Out]:
        tfs = [frame_transform(o.stamp, self.map_odom),
               frame_transform(o.stamp, m.Transform(parent=o.frame_id, child=o.child_frame_id, x=o.x, y=o.y, theta=o.theta)),
               *self.static_transforms(o.stamp)]
        return [Out("/tf", "FrameTransforms", {"transforms": tfs}), Out("/odom", "PoseInFrame", pose_in_frame(o))]

    def _on_pose(self, o: m.Odom) -> list[Out]:
        return [Out("/pose", "PoseInFrame", pose_in_frame(o))]

    def _on_tf(self, t: m.Transforms) -> list[Out]:
        for x in t.transforms:
            if x.parent == F.MAP and x.child == F.ODOM:
                self.map_odom = x
        return [Out("/tf", "FrameTransforms", {"transforms": [frame_transform(t.stamp, x) for x in t.transforms]})]

    def _on_truth(self, g: m.GroundTruth) -> list[Out]:
        return [Out("/truth", "PoseInFrame", pose_in_frame(g))]

    def _on_path(self, p: m.Path) -> list[Out]:
        pts = p.points if p.status == "ok" else []
        wps = p.waypoints if p.status == "ok" else []
        return [Out("/path", "PosesInFrame", poses_along(p.stamp, pts, p.frame_id)),
                Out("/waypoints", "PosesInFrame", poses_along(p.stamp, wps, p.frame_id))]

    def layers(self, snap: m.MapSnapshot) -> np.ndarray:
        """The snapshot's codes, with AGED where an object was seen during this view and is gone."""
        lay = np.frombuffer(snap.layers, dtype=np.uint8).reshape(snap.height, snap.width)
        geom = (snap.width, snap.height, snap.origin_x, snap.origin_y, snap.resolution)
        if geom != self._geom:
            ever = np.zeros((snap.height, snap.width), dtype=bool)
            if self._ever is not None and self._geom is not None and math.isclose(self._geom[4], snap.resolution):
                # the map grew: keep what was seen, at its place on the new grid
                dx = int(round((self._geom[2] - snap.origin_x) / snap.resolution))
                dy = int(round((self._geom[3] - snap.origin_y) / snap.resolution))
                h, w = self._ever.shape
                if 0 <= dx and 0 <= dy and dy + h <= snap.height and dx + w <= snap.width:
                    ever[dy:dy + h, dx:dx + w] = self._ever
            self._ever, self._geom = ever, geom
        obj = (lay == OBJECT) | (lay == STATIC)
        self._ever |= obj
        out = lay.copy()
        out[self._ever & ~obj & (lay != WALL)] = AGED
        return out

    def _on_map(self, snap: m.MapSnapshot) -> list[Out]:
        lay = self.layers(snap)
        return [Out("/map", "Grid", map_grid(snap, lay)), Out("/objects", "SceneUpdate", object_cubes(snap, lay))]

    def _on_avoidance(self, a: m.Avoidance) -> list[Out]:
        return [Out("/avoidance", "SceneUpdate", avoidance_scene(a, self.description)),
                Out("/avoidance_rules", "json:" + type(a).__name__, json_bytes(a))]

    def _on_goal(self, g: m.Goal) -> list[Out]:
        self.goal = g
        return [Out("/markers", "SceneUpdate", markers_scene(0.0, self.goal, self.target)),
                Out("/goal", "json:" + type(g).__name__, json_bytes(g))]

    def _on_target(self, t: m.Target) -> list[Out]:
        self.target = t
        return [Out("/markers", "SceneUpdate", markers_scene(t.stamp, self.goal, self.target))]

    def _on_state(self, s: m.State) -> list[Out]:
        return [Out("/state", "json:" + type(s).__name__, json_bytes(s))]

    def _on_errors(self, e: m.Error) -> list[Out]:
        return [Out("/errors", "json:" + type(e).__name__, json_bytes(e))]

    def _on_device(self, d: m.DeviceStatus) -> list[Out]:
        return [Out("/device", "json:" + type(d).__name__, json_bytes(d))]

    def _on_goal_result(self, r: Any) -> list[Out]:
        return [Out("/goal_result", "json:" + type(r).__name__, json_bytes(r))] if self.goal_result else []


# -- goals from Foxglove -------------------------------------------------------------------------


class GoalInputError(NavdValueError):
    pass


def goal_from_client(data: bytes, map_from_odom: F.Pose2, goal_id: str) -> m.Goal:
    """A goal a Foxglove user published, as JSON: either navd's own Goal ({"x", "y", ...}, e.g. from
    the Publish panel) or a pose as the 3D panel's "publish pose" tool sends it
    ({"header": {"frame_id"}, "pose": {"position", "orientation"}}, also foxglove.PoseInFrame's
    {"frame_id", "pose"}). Frames map (or none) and odom are accepted; the goal is in map."""
    try:
        obj = msgspec.json.decode(data)
    except msgspec.DecodeError as exc:
        raise GoalInputError(f"not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise GoalInputError("expected a JSON object")
    if "x" in obj and "y" in obj:
        obj = {"id": goal_id, **obj} if not obj.get("id") else obj
        try:
            g = msgspec.convert(obj, m.Goal)
            g.validate()
        except (msgspec.ValidationError, ValueError) as exc:
            raise GoalInputError(str(exc)) from None
        return g
    p = obj.get("pose")
    if isinstance(p, dict) and isinstance(p.get("pose"), dict):      # PoseWithCovariance-like
        p = p["pose"]
    if not isinstance(p, dict) or not isinstance(p.get("position"), dict):
        raise GoalInputError('expected {"x", "y"} or a pose {"pose": {"position": {"x", "y"}, "orientation"}}')
    header = obj.get("header") or {}
    q = p.get("orientation") or {"w": 1.0}
    if not isinstance(header, dict):
        raise GoalInputError('"header" must be an object {"frame_id": ...}')
    if not isinstance(q, dict):
        raise GoalInputError('pose.orientation must be a quaternion object {"x", "y", "z", "w"}')
    frame = obj.get("frame_id") or header.get("frame_id") or F.MAP
    if not isinstance(frame, str):
        raise GoalInputError("frame_id must be a string (map or odom)")
    pos = p["position"]
    try:
        x, y, th = float(pos["x"]), float(pos["y"]), yaw(q)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise GoalInputError("pose.position needs numbers x and y (and the orientation numbers)") from None
    if frame == F.ODOM:
        x, y, th = F.compose(map_from_odom, (x, y, th))
    elif frame != F.MAP:
        raise GoalInputError(f"goals are taken in frame map or odom, not {frame!r}")
    g = m.Goal(id=goal_id, x=x, y=y, theta=th if "orientation" in p else None)
    try:
        g.validate()
    except ValueError as exc:
        raise GoalInputError(str(exc)) from None
    return g


# -- dicts -> foxglove-sdk objects ----------------------------------------------------------------

_NESTED = {"timestamp": "Timestamp", "pose": "Pose", "position": "Vector3", "orientation": "Quaternion",
           "translation": "Vector3", "rotation": "Quaternion", "cell_size": "Vector2", "size": "Vector3",
           "color": "Color", "lifetime": "Duration"}
_LISTS = {"fields": "PackedElementField", "points": "Point3", "poses": "Pose", "transforms": "FrameTransform",
          "entities": "SceneEntity", "deletions": "SceneEntityDeletion", "cubes": "CubePrimitive",
          "lines": "LinePrimitive", "texts": "TextPrimitive", "cylinders": "CylinderPrimitive",
          "arrows": "ArrowPrimitive", "spheres": "SpherePrimitive", "colors": "Color", "metadata": "KeyValuePair"}
_ENUMS = {"PackedElementField": "PackedElementFieldNumericType", "LinePrimitive": "LinePrimitiveLineType",
          "SceneEntityDeletion": "SceneEntityDeletionType"}


def build(schema: str, data: dict) -> Any:
    """The foxglove.messages object for a dict produced above (foxglove-sdk imported here only)."""
    import foxglove.messages as M
    kw = {}
    for k, v in data.items():
        if k in _NESTED and isinstance(v, dict):
            kw[k] = build(_NESTED[k], v)
        elif k in _LISTS and isinstance(v, list):
            kw[k] = [build(_LISTS[k], x) for x in v]
        elif k == "type" and schema in _ENUMS:
            kw[k] = getattr(getattr(M, _ENUMS[schema]), v)
        else:
            kw[k] = v
    if schema in ("Timestamp", "Duration"):
        return getattr(M, schema)(sec=kw.get("sec", 0), nsec=kw.get("nsec", 0))
    return getattr(M, schema)(**kw)
