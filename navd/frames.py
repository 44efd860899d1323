"""navd's coordinate frames (REP 103/105) and the planar transforms between them.

Theory of operation
-------------------
Four frames, as ROS names them:

- ``map``: fixed to the world; goals, plans, the grid and the state's pose are in it;
- ``odom``: where the wheel odometry integrates; continuous but drifting;
- ``base_link``: the robot's centre, x ahead, y to the left;
- ``laser``: the scanner, ``robot.laser_offset`` metres ahead of base_link on its x axis.

The tree is ``map -> odom -> base_link -> laser``. Odometry (the odom topic) is odom -> base_link.
With the localiser on, its correction is map -> odom (the tf topic, after every filter update) and
its corrected pose is map -> base_link (the pose topic); with it off, navd takes odometry as the
map pose, i.e. map -> odom is the identity (announced in the robot description). The static part
(base_link -> laser, the body's radius, the avoidance window) is answered by the daemon's
robot_description queryable, so a viewer on another machine needs no copy of the config.

Pure: planar poses are (x, y, theta) tuples; no clock, no bus.
"""
from __future__ import annotations

import math
from typing import Any

from navd import messages as m

MAP, ODOM, BASE, LASER = m.MAP_FRAME, m.ODOM_FRAME, m.BASE_FRAME, m.LASER_FRAME

Pose2 = tuple[float, float, float]


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def compose(a: Pose2, b: Pose2) -> Pose2:
    """a o b: the pose b (given in a's child frame) expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def inverse(a: Pose2) -> Pose2:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2]))


def transform(parent: str, child: str, pose: Pose2) -> m.Transform:
    return m.Transform(parent=parent, child=child, x=float(pose[0]), y=float(pose[1]), theta=float(pose[2]))


def map_to_odom(correction: Pose2, stamp: float) -> m.Transforms:
    """The localiser's correction (map <- odom) as the tf topic carries it."""
    return m.Transforms(stamp=stamp, transforms=[transform(MAP, ODOM, correction)])


def robot_description(radius: float, safety: float, laser_offset: float, avoid_window: float,
                      localiser: bool, stamp: float) -> m.RobotDescription:
    """The static frames and the body, as the daemon answers its robot_description queryable."""
    tfs = [transform(BASE, LASER, (laser_offset, 0.0, 0.0))]
    if not localiser:
        tfs.insert(0, transform(MAP, ODOM, (0.0, 0.0, 0.0)))
    return m.RobotDescription(stamp=stamp, transforms=tfs, radius=radius, safety=safety,
                              laser_offset=laser_offset, avoid_window=avoid_window, localiser=localiser)


def description_from_config(cfg: Any, stamp: float) -> m.RobotDescription:
    """robot_description() from a navd.config.Config (its one robot geometry)."""
    rb = cfg.geometry()
    return robot_description(rb.radius, rb.safety, rb.laser_offset, cfg.avoider.window_factor * rb.radius,
                             cfg.localiser.enabled, stamp)
