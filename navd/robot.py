"""The robot's geometry and limits: one frozen value, built once from config and handed to every
consumer.

Theory of operation
-------------------
The paper treats the robot as a disc of radius R (0.275 m) thickened by a safety distance (0.07 m)
for planning; the laser sits ``laser_offset`` metres ahead of the centre on the robot's axis; the
base can do at most ``v_max``, ``w_max`` and accelerate at ``a_max``, ``alpha_max``. Every core
that needs any of these takes this one value (the c-space and planner: radius + safety; the
fuzzy avoider's window: 2R; the guard and the trajectory controller: the body and its limits; the
mapper and localiser: the laser's mounting), and so does the simulator's body, so the daemon and
the simulated robot can never disagree about the robot's size. ``navd.config`` builds it from
``[robot]`` (``Config.geometry()``); a scenario's ``[robot]`` table sets both sides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from navd import validate as V
from navd.errors import NavdValueError


class RobotGeometryError(NavdValueError):
    """A robot geometry no robot has (non-positive radius, a laser a metre off, ...)."""


@dataclass(frozen=True, kw_only=True)
class RobotGeometry:
    """Body, laser mounting and motion limits (SI units); defaults are the paper's Pioneer 2-DX."""

    radius: float = 0.275                    # m: the disc the robot is treated as (0.55 m diameter)
    safety: float = 0.07                     # m: planning keeps this much beyond the radius
    laser_offset: float = 0.0                # m the laser sits ahead of the centre, on the axis
    v_max: float = 0.75                      # m/s
    w_max: float = math.radians(100.0)       # rad/s
    a_max: float = 0.3                       # m/s^2, speeding up and braking
    alpha_max: float = math.radians(100.0)   # rad/s^2

    error: ClassVar[type[ValueError]] = RobotGeometryError

    def __post_init__(self) -> None:
        name = type(self).__name__
        for k in ("radius", "v_max", "w_max", "a_max", "alpha_max"):
            V.positive(f"{name}.{k}", getattr(self, k), self.error)
        V.non_negative(f"{name}.safety", self.safety, self.error)
        if abs(V.finite(f"{name}.laser_offset", self.laser_offset, self.error)) >= 1.0:
            raise self.error(f"{name}.laser_offset must be within (-1, 1) m, got {self.laser_offset!r}")

    @property
    def inflation(self) -> float:
        """What planning thickens obstacles by: radius + safety (m)."""
        return self.radius + self.safety


PIONEER = RobotGeometry()
