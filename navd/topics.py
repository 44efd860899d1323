"""THE table of navd's zenoh key expressions: key -> message type -> delivery. No key string elsewhere.

Theory of operation
-------------------
Every key is ``navd/<robot>/<name>``. A topic is either a *stream* (sensors, monitoring: a consumer
that falls behind keeps only the newest sample, publishers use CongestionControl.DROP) or
*reliable* (commands, goals, plan traffic: never dropped, publishers use CongestionControl.BLOCK,
consumers queue). ``json`` marks the topics a person may send from a generic tool. ``writers`` names the roles of
``[bus.acl]`` (besides the daemon itself) that may put a topic from outside the daemon's process;
empty means the daemon's own: with the ACL on, nobody else's put of it crosses the daemon
(navd/acl.py builds zenoh's access_control from this column).

A topic is typed by its message: ``SCAN: Topic[m.Scan]``, so ``bus.publish(T.SCAN, msg)`` and
``bus.subscribe(T.SCAN)`` are checked (mypy) against the message type, and the bus refuses a
message of another type at run time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from navd import messages as m

PREFIX = "navd"
ROBOT_NAME_MAX = 64


def robot_name_problem(name: object) -> str | None:
    """Why `name` cannot be a robot's name (one chunk of every key: letters, digits, '_', '-', '.'),
    or None. zenoh refuses '#', '?', '$' and '*' in keys, and '/' would split the chunk."""
    if not isinstance(name, str) or not name:
        return "a non-empty name"
    if len(name) > ROBOT_NAME_MAX:
        return f"at most {ROBOT_NAME_MAX} characters"
    bad = sorted({c for c in name if not (c.isascii() and (c.isalnum() or c in "_-."))})
    if bad or name in (".", ".."):
        return "letters, digits, '_', '-' and '.' only" + (f" (not {' '.join(map(repr, bad))})" if bad else "")
    return None


M = TypeVar("M", bound=m.Msg)


@dataclass(frozen=True)
class Topic(Generic[M]):
    name: str
    type: type[M]
    reliable: bool
    json: bool = False
    doc: str = ""
    writers: frozenset[str] = frozenset()     # roles that may put it from outside; empty = the daemon's own

    def key(self, robot: str) -> str:
        return f"{PREFIX}/{robot}/{self.name}"


# roles of [bus.acl] (the daemon's own process may put every topic)
DEVICES = frozenset({"device"})            # the simulator, remote drivers
OPERATORS = frozenset({"operator"})
ESTOPPERS = frozenset({"operator", "estop"})

SCAN = Topic("scan", m.Scan, reliable=False, writers=DEVICES, doc="laser scan (driver or simulator)")
ODOM = Topic("odom", m.Odom, reliable=False, writers=DEVICES, doc="base pose and velocities")
POSE = Topic("pose", m.Odom, reliable=False, doc="map-frame pose: odometry corrected by the localiser")
CMD_VEL = Topic("cmd_vel", m.CmdVel, reliable=True, doc="velocity command, one per scan")
GOAL = Topic("goal", m.Goal, reliable=True, json=True, writers=OPERATORS, doc="operator goal")
CANCEL = Topic("cancel", m.Cancel, reliable=True, json=True, writers=OPERATORS, doc="cancel a goal")
ESTOP = Topic("estop", m.Estop, reliable=True, json=True, writers=ESTOPPERS, doc="engage / release the emergency stop")
PLAN_REQUEST = Topic("plan_request", m.PlanRequest, reliable=True, doc="navigator -> planner")
PATH = Topic("path", m.Path, reliable=True, doc="planned path or typed planning failure")
MAP_UPDATE = Topic("map_update", m.MapUpdate, reliable=True, doc="mapper -> planner: object cells changed")
MAP_GEOMETRY = Topic("map_geometry", m.MapGeometry, reliable=True, doc="planner -> mapper: the grid grew")
MAP = Topic("map", m.MapSnapshot, reliable=False, doc="learned grid, on change, rate-limited; also a queryable")
AVOIDANCE = Topic("avoidance", m.Avoidance, reliable=True, doc="avoider output and the rules that fired, per scan")
TARGET = Topic("target", m.Target, reliable=True, doc="navigator -> avoider: current waypoint")
STATE = Topic("state", m.State, reliable=False, doc="navigator state, >= 2 Hz and on transitions; also a queryable")
DEVICE = Topic("device", m.DeviceStatus, reliable=True, writers=DEVICES, doc="driver / simulator health")
ERRORS = Topic("errors", m.Error, reliable=True, doc="rejected input and why")
GOAL_RESULT = Topic("goal_result", m.GoalResult, reliable=True,
                    doc="how each goal ended, exactly once per goal received; also a queryable (?id=GOAL)")
PLANNER_PROGRESS = Topic("planner_progress", m.PlannerProgress, reliable=True,
                         doc="planner -> navigator: inputs handled so far (the lockstep's barrier)")
TICK_DONE = Topic("tick_done", m.TickDone, reliable=True,
                  doc="navigator -> avoider, mapper: a scan's command is out (the lockstep's barrier)")
TRUTH = Topic("truth", m.GroundTruth, reliable=False, writers=DEVICES, doc="simulator ground truth")
STATS = Topic("stats", m.Stats, reliable=False, doc="queryable: rejected input per source and kind, clock re-bases")
TF = Topic("tf", m.Transforms, reliable=False, doc="localiser -> monitors: the map -> odom correction, per scan update")
ROBOT_DESCRIPTION = Topic("robot_description", m.RobotDescription, reliable=False,
                          doc="queryable: static frames (base_link -> laser), body radius, avoidance window")
FLEET = Topic("fleet", m.FleetStatus, reliable=False, doc="fleet node: pose, footprint, path ahead, giving way (navd.fleet)")

ALL: tuple[Topic[Any], ...] = (SCAN, ODOM, POSE, CMD_VEL, GOAL, CANCEL, ESTOP, PLAN_REQUEST, PATH, MAP_UPDATE, MAP_GEOMETRY, MAP,
                          AVOIDANCE, TARGET, STATE, DEVICE, ERRORS, PLANNER_PROGRESS, TICK_DONE, TRUTH, STATS,
                          TF, ROBOT_DESCRIPTION, GOAL_RESULT, FLEET)
BY_NAME = {t.name: t for t in ALL}


def alive_key(robot: str, node: str) -> str:
    """Liveliness token of one node (or process) of a robot."""
    return f"{PREFIX}/{robot}/alive/{node}"


# the liveliness names the daemon's own nodes declare (Bus.declare_alive): no other session may hold them
DAEMON_NODES = ("daemon", "navigator", "planner", "mapper", "avoider", "localiser", "fleet", "json_mirror",
                "state", "p2os", "lms200")


def alive_pattern(robot: str) -> str:
    return f"{PREFIX}/{robot}/alive/**"


# The low-rate topics the daemon also publishes as JSON (application/json) under
# navd/<robot>/json/<name>, for zenoh-cli and any other generic zenoh client; each is also a
# JSON queryable there (the newest value).
JSON_MIRRORED: tuple[Topic[Any], ...] = (STATE, GOAL_RESULT, ERRORS, DEVICE)


def json_key(robot: str, topic: Topic[Any]) -> str:
    """Key of a topic's JSON mirror."""
    return f"{PREFIX}/{robot}/json/{topic.name}"


def ready_key(robot: str) -> str:
    """Liveliness token the daemon declares once every node has started (with READY=1 to systemd)
    and drops when it stops: a driver or operator may wait for it before sending."""
    return f"{PREFIX}/{robot}/ready"
def fleet_pattern(topic: Topic[Any]) -> str:
    """One topic of every robot (``navd/*/<name>``): the fleet node's and navctl fleet's view."""
    return f"{PREFIX}/*/{topic.name}"


def alive_all() -> str:
    """Every liveliness token of every robot (navctl fleet)."""
    return f"{PREFIX}/*/alive/**"
