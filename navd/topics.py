"""THE table of navd's zenoh key expressions: key -> message type -> delivery. No key string elsewhere.

Theory of operation
-------------------
Every key is ``navd/<robot>/<name>``. A topic is either a *stream* (sensors, monitoring: a consumer
that falls behind keeps only the newest sample, publishers use CongestionControl.DROP) or
*reliable* (commands, goals, plan traffic: never dropped, publishers use CongestionControl.BLOCK,
consumers queue). ``json`` marks the topics a person may send from a generic tool.
"""

from __future__ import annotations

from dataclasses import dataclass

from navd import messages as m

PREFIX = "navd"


@dataclass(frozen=True)
class Topic:
    name: str
    type: type
    reliable: bool
    json: bool = False
    doc: str = ""

    def key(self, robot: str) -> str:
        return f"{PREFIX}/{robot}/{self.name}"


SCAN = Topic("scan", m.Scan, reliable=False, doc="laser scan (driver or simulator)")
ODOM = Topic("odom", m.Odom, reliable=False, doc="base pose and velocities")
POSE = Topic("pose", m.Odom, reliable=False, doc="map-frame pose: odometry corrected by the localiser")
CMD_VEL = Topic("cmd_vel", m.CmdVel, reliable=True, doc="velocity command, one per scan")
GOAL = Topic("goal", m.Goal, reliable=True, json=True, doc="operator goal")
CANCEL = Topic("cancel", m.Cancel, reliable=True, json=True, doc="cancel a goal")
ESTOP = Topic("estop", m.Estop, reliable=True, json=True, doc="engage / release the emergency stop")
PLAN_REQUEST = Topic("plan_request", m.PlanRequest, reliable=True, doc="navigator -> planner")
PATH = Topic("path", m.Path, reliable=True, doc="planned path or typed planning failure")
MAP_UPDATE = Topic("map_update", m.MapUpdate, reliable=True, doc="mapper -> planner: object cells changed")
MAP_GEOMETRY = Topic("map_geometry", m.MapGeometry, reliable=True, doc="planner -> mapper: the grid grew")
MAP = Topic("map", m.MapSnapshot, reliable=False, doc="learned grid, on change, rate-limited; also a queryable")
AVOIDANCE = Topic("avoidance", m.Avoidance, reliable=True, doc="avoider output and the rules that fired, per scan")
TARGET = Topic("target", m.Target, reliable=True, doc="navigator -> avoider: current waypoint")
STATE = Topic("state", m.State, reliable=False, doc="navigator state, >= 2 Hz and on transitions; also a queryable")
DEVICE = Topic("device", m.DeviceStatus, reliable=True, doc="driver / simulator health")
ERRORS = Topic("errors", m.Error, reliable=True, doc="rejected input and why")
PLANNER_PROGRESS = Topic("planner_progress", m.PlannerProgress, reliable=True,
                         doc="planner -> navigator: inputs handled so far (the lockstep's barrier)")
TICK_DONE = Topic("tick_done", m.TickDone, reliable=True,
                  doc="navigator -> avoider, mapper: a scan's command is out (the lockstep's barrier)")
TRUTH = Topic("truth", m.GroundTruth, reliable=False, doc="simulator ground truth")
STATS = Topic("stats", m.Stats, reliable=False, doc="queryable: rejected input per source and kind, clock re-bases")
FLEET = Topic("fleet", m.FleetStatus, reliable=False, doc="fleet node: pose, footprint, path ahead, giving way (navd.fleet)")

ALL: tuple[Topic, ...] = (SCAN, ODOM, POSE, CMD_VEL, GOAL, CANCEL, ESTOP, PLAN_REQUEST, PATH, MAP_UPDATE, MAP_GEOMETRY, MAP,
                          AVOIDANCE, TARGET, STATE, DEVICE, ERRORS, PLANNER_PROGRESS, TICK_DONE, TRUTH, STATS,
                          FLEET)
BY_NAME = {t.name: t for t in ALL}


def alive_key(robot: str, node: str) -> str:
    """Liveliness token of one node (or process) of a robot."""
    return f"{PREFIX}/{robot}/alive/{node}"


def alive_pattern(robot: str) -> str:
    return f"{PREFIX}/{robot}/alive/**"


def fleet_pattern(topic: Topic) -> str:
    """One topic of every robot (``navd/*/<name>``): the fleet node's and navctl fleet's view."""
    return f"{PREFIX}/*/{topic.name}"


def alive_all() -> str:
    """Every liveliness token of every robot (navctl fleet)."""
    return f"{PREFIX}/*/alive/**"
