"""The daemon's TOML configuration, read into one typed tree.

Theory of operation
-------------------
The tree is msgspec Structs for the daemon's own sections and, for the algorithm sections, the
pure cores' own frozen config dataclasses (FuzzyConfig, MapperConfig, NavigatorConfig), so a
default lives in exactly one place: next to the code it tunes. msgspec ignores unknown keys of
dataclasses, so every table is first checked against the fields of its type; an unknown key, a
wrong type or a value the core refuses gives a ConfigError naming the file, the dotted key and
what was expected. Relative file names in the config resolve against the config file's folder.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import typing
from pathlib import Path
from collections.abc import Iterator
from typing import Any

import msgspec

from drivers.lms200.config import LMS200Config
from drivers.p2os.config import P2OSConfig
from navd.dwa import TrajectoryConfig, TrajectoryConfigError
from navd.fleet import FleetConfig
from navd.fuzzy import FuzzyConfig
from navd.grid import Grid, MapError
from navd.guard import GuardConfig
from navd.relax import RelaxConfig
from navd.localiser import LocaliserConfig
from navd.messages import MAX_CELL_INDEX, WORLD_BOUND   # the schema's bounds: m, and cells a side
from navd.mapper import MapperConfig
from navd.navigator import NavigatorConfig
from navd.robot import RobotGeometry
from navd.topics import robot_name_problem
from navd.errors import NavdValueError
from navd.files import MAX_TEXT_BYTES, FileReadError, check_regular, read_text, size_text


class ConfigError(NavdValueError):
    pass


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class TlsSection(Section, frozen=True, kw_only=True):
    """zenoh TLS for tls/ endpoints (paths relative to the config file)."""
    root_ca_certificate: str = ""      # CA that signed the peers' certificates
    listen_certificate: str = ""       # this daemon's certificate and key, for tls/ listen endpoints
    listen_private_key: str = ""
    enable_mtls: bool = False          # require (and send) client certificates
    connect_certificate: str = ""      # certificate and key sent when connecting with mTLS
    connect_private_key: str = ""


class AuthSection(Section, frozen=True, kw_only=True):
    """zenoh usrpwd at the daemon's endpoint: a client without a valid user and password does not connect."""
    users_file: str = ""               # one user:password per line (relative to the config file); "" = off


class AclSection(Section, frozen=True, kw_only=True):
    """Roles at the daemon (navd/acl.py): user names (usrpwd) or, in *_cn, mTLS certificate common names."""
    enabled: bool = False
    operators: list[str] = []          # goal, cancel, estop; read everything
    estop: list[str] = []              # estop only; read everything
    viewers: list[str] = []            # read only (subscribe, query, liveliness)
    devices: list[str] = []            # put scan, odom, device, truth; read cmd_vel (the simulator, remote drivers)
    operators_cn: list[str] = []
    estop_cn: list[str] = []
    viewers_cn: list[str] = []
    devices_cn: list[str] = []


class BusSection(Section, frozen=True, kw_only=True):
    mode: str = "peer"                 # peer | client | router
    listen: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = []
    multicast_scouting: bool = False   # zenoh's default is on; navd turns it off unless asked
    tls: TlsSection = TlsSection()
    auth: AuthSection = AuthSection()
    acl: AclSection = AclSection()


class MapSection(Section, frozen=True, kw_only=True):
    file: str = ""                     # map_server YAML, .map, or an image with `resolution`; "" = empty map
    resolution: float = 0.05           # for image files and for the empty map (m / cell)
    width: float = 10.0                # empty map size (m)
    height: float = 10.0
    origin: tuple[float, float] = (0.0, 0.0)   # empty map / image origin (m)
    unknown_is_free: bool = True       # plan through unknown cells (exploration, as in the paper)
    grow: bool = True                  # grow the map when a goal or laser hits lie beyond it
    grow_margin: float = 2.0           # m of unknown space added beyond what made it grow
    max_cells: int = 4_000_000         # never grow past this many cells (e.g. 100 m x 100 m at 0.05 m)


class RobotSection(Section, frozen=True, kw_only=True):
    radius: float = 0.275              # the paper's disc of 0.55 m diameter
    safety: float = 0.07               # the paper's safety distance
    laser_offset: float = 0.0          # m the laser sits ahead of the robot's centre (on its axis)
    # The base's limits (the Pioneer 2-DX's, as the simulator's body): the one source the navigator's
    # speeds, the avoider's scale and the guard's braking are checked against or default from.
    v_max: float = 0.75                # m/s
    w_max: float = math.radians(100.0) # rad/s
    a_max: float = 0.3                 # m/s^2, speeding up and braking
    alpha_max: float = math.radians(100.0)  # rad/s^2

    def geometry(self) -> RobotGeometry:
        """The one RobotGeometry every consumer is given (navd.robot)."""
        return RobotGeometry(**{k: getattr(self, k) for k in self.__struct_fields__})


class PlannerSection(Section, frozen=True, kw_only=True):
    connectivity: int = 8              # 8 = Chamfer (octile), 4 = the paper's Manhattan comparison
    min_step: float = 0.2              # steps shorter than this merge into the previous one (m)
    hysteresis: float = 0.8            # a new path replaces the current one only below this fraction of its cost
    check_cheaper: bool = True         # look for clearly cheaper paths when objects vanish
    narrow_retry: bool = True          # before "no_path", retry with the safety margin cut to narrow_safety
    narrow_safety: float = 0.01        # m beyond the robot radius for that retry (the true body and a hair)
    narrow_trim_cells: int = 1         # that retry thickens learned objects by this many cells less (a hit marks its whole cell)
    squeeze_ratio: float = 1.4         # take that c-space's path past learned objects when the full margin's is longer
    squeeze_slack: float = 2.0         # than ratio x it + slack (m); ratio 0: never (navd.planner)
    squeeze_age: float = 2.0           # s: and the objects it passes closer than the margin are this old (no walker)
    walker_hold: float = 8.0           # s: a path a walker blocks is kept while the robot gains 0.5 m in this; 0: replan at once
    lockstep: bool = False             # the simulator waits for each command: make the run a function of the scans
    max_goal_outside: float = 10.0     # m: a goal farther than this beyond the known map is refused (within it the map grows)


class ScanFilterSection(Section, frozen=True, kw_only=True):
    ignore_known_walls: bool = True    # the avoider skips readings on prior-map walls the path already clears
    keep_within: float = 0.0           # ...unless closer than this (m); 0 = robot.radius + robot.safety / 2
    ignore_known_objects: bool = True  # ...and readings on learned objects the planner has mapped (and goes round)


_TC = TrajectoryConfig()  # the trajectory controller's defaults live next to its code


class ControllerSection(Section, frozen=True, kw_only=True):
    """The local controller and the trajectory-scoring one's tuning (navd/dwa.py); its radius and
    soft clearance margin are robot.radius and robot.safety."""
    kind: str = "dwa"                  # dwa = trajectory scoring (the default, from the benchmark); fuzzy = the paper's avoider ([avoider])
    v_max: float = _TC.v_max           # m/s
    w_max: float = _TC.w_max           # rad/s
    a_max: float = _TC.a_max           # m/s^2, accelerating and braking
    alpha_max: float = _TC.alpha_max   # rad/s^2
    v_min: float = _TC.v_min           # m/s, in [-v_max, 0]: < 0 lets it reverse that slowly
    dt: float = _TC.dt                 # s: the control period (one scan)
    horizon_s: float = _TC.horizon_s   # s each sampled (v, w) is held; >= dt
    n_v: int = _TC.n_v                 # speed samples across the dynamic window, 3..41
    n_w: int = _TC.n_w                 # turn-rate samples, 3..61
    lookahead: float = _TC.lookahead   # m: carrot this far beyond the horizon's reach along the path
    narrow_speed: float = _TC.narrow_speed      # fraction of v_max at zero clearance, (0, 1]
    slow_clearance: float = _TC.slow_clearance  # m: clearance from which full speed is allowed
    range_max: float = _TC.range_max   # m: readings at or beyond are no returns
    w_progress: float = _TC.w_progress  # score weights, each >= 0: progress toward the carrot,
    w_path: float = _TC.w_path          # end point's distance from the path,
    w_heading: float = _TC.w_heading    # end heading's error,
    w_clearance: float = _TC.w_clearance  # clearance (saturating at robot.safety),
    w_speed: float = _TC.w_speed        # speed
    contact_margin: float = _TC.contact_margin  # m kept from every point, [0, 0.1]

    def trajectory_config(self, geometry: RobotGeometry) -> TrajectoryConfig:
        kw = {k: getattr(self, k) for k in self.__struct_fields__ if k != "kind"}
        return TrajectoryConfig(radius=geometry.radius, safety=geometry.safety, **kw)


class MonitorSection(Section, frozen=True, kw_only=True):
    state_rate_hz: float = 2.0         # state topic rate (and on every transition)
    map_rate_hz: float = 1.0           # map snapshots at most this often, on change
    scan_timeout_s: float = 1.0        # wall-clock: no scan for this long = sensor fault, motors stopped
    min_scan_fov_deg: float = 90.0     # a scan must look at least this wide straight ahead, or it is a laser fault


class DriversSection(Section, frozen=True, kw_only=True):
    enabled: bool = False              # false: scan and odom come from the simulator
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)   # map-frame pose at power-on (m, m, rad)
    p2os: P2OSConfig | None = None     # the Pioneer base (see drivers/p2os/config.py)
    lms200: LMS200Config | None = None # the SICK laser (see drivers/lms200/config.py)


class StateSection(Section, frozen=True, kw_only=True):
    dir: str = ""                      # folder for the learned map (relative to the config file); "" = not kept
    save_period_s: float = 5.0         # wall-clock seconds between saves (and one on stop)
    age_on_restore: bool = False       # age the restored counts for the time the daemon was away


class LogSection(Section, frozen=True, kw_only=True):
    level: str = "INFO"


class Config(Section, frozen=True, kw_only=True):
    robot_name: str = "r1"
    bus: BusSection = BusSection()
    map: MapSection = MapSection()
    robot: RobotSection = RobotSection()
    planner: PlannerSection = PlannerSection()
    mapper: MapperConfig = MapperConfig()
    avoider: FuzzyConfig = FuzzyConfig()
    controller: ControllerSection = ControllerSection()
    scan_filter: ScanFilterSection = ScanFilterSection()
    guard: GuardConfig = GuardConfig()
    relax: RelaxConfig = RelaxConfig()
    localiser: LocaliserConfig = LocaliserConfig()
    navigator: NavigatorConfig = NavigatorConfig()
    monitor: MonitorSection = MonitorSection()
    state: StateSection = StateSection()
    log: LogSection = LogSection()
    drivers: DriversSection = DriversSection()
    fleet: FleetConfig = FleetConfig()   # robots that meet (navd.fleet): off for a robot alone
    base_dir: str = "."                # folder of the config file (set by load)

    def geometry(self) -> RobotGeometry:
        """The robot's geometry and limits from [robot]: build it once and hand it to every consumer."""
        return self.robot.geometry()

    def path(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else Path(self.base_dir) / p

    def zenoh_extra(self) -> dict[str, Any]:
        """The transport settings for zenoh beyond endpoints (TLS), with paths resolved."""
        t = self.bus.tls
        tls: dict[str, str | bool] = {k: str(self.path(v)) for k, v in (("root_ca_certificate", t.root_ca_certificate),
                                                 ("listen_certificate", t.listen_certificate),
                                                 ("listen_private_key", t.listen_private_key),
                                                 ("connect_certificate", t.connect_certificate),
                                                 ("connect_private_key", t.connect_private_key)) if v}
        if t.enable_mtls:
            tls["enable_mtls"] = True
        extra: dict[str, Any] = {"transport": {"link": {"tls": tls}}} if tls else {}
        if self.bus.auth.users_file:
            extra.setdefault("transport", {})["auth"] = {
                "usrpwd": {"dictionary_file": str(self.path(self.bus.auth.users_file))}}
        if self.bus.acl.enabled:
            from navd import acl
            a = self.bus.acl
            extra["access_control"] = acl.access_control(
                self.robot_name, {r: getattr(a, r) for r in acl.ROLES}, {r: getattr(a, f"{r}_cn") for r in acl.ROLES})
        return extra


def _fields_of(tp: Any) -> dict[str, Any] | None:
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return {f.name: hints.get(f.name) for f in dataclasses.fields(tp)}
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        hints = typing.get_type_hints(tp)
        return {n: hints.get(n) for n in tp.__struct_fields__}
    return None


def _check_keys(data: Any, tp: Any, where: str, file: str) -> None:
    fields = _fields_of(tp)
    if fields is None or not isinstance(data, dict):
        return
    for k, v in data.items():
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{file}: unknown key '{where}{k}' (known keys here: {known})")
        _check_keys(v, fields[k], f"{where}{k}.", file)


# Every number in the tree is finite and within GENERIC_BOUND unless RANGES names it: a value that
# passes check-config must also start and run (1e308 as a radius or a rate is refused here, not by
# an overflow at the first goal). (lo, hi, lo_open, hi_open); tuples are checked element by element.
GENERIC_BOUND = 1e6
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "robot.radius": (0.0, 5.0, True, False),
    "robot.safety": (0.0, 5.0, False, False),
    "robot.laser_offset": (-1.0, 1.0, True, True),
    "map.resolution": (1e-3, 10.0, False, False),
    "map.width": (0.0, 2 * WORLD_BOUND, True, False),
    "map.height": (0.0, 2 * WORLD_BOUND, True, False),
    "map.origin": (-WORLD_BOUND, WORLD_BOUND, False, False),
    "map.grow_margin": (0.0, 100.0, False, False),
    "map.max_cells": (1, 1e8, False, False),
    "planner.min_step": (0.0, 100.0, False, False),
    "planner.hysteresis": (0.0, 1.0, True, False),
    "scan_filter.keep_within": (0.0, 10.0, False, False),
    "monitor.state_rate_hz": (0.0, 100.0, True, False),
    "monitor.map_rate_hz": (0.0, 100.0, True, False),
    "monitor.scan_timeout_s": (0.1, 3600.0, False, False),
    "monitor.min_scan_fov_deg": (0.0, 360.0, False, False),
    "drivers.initial_pose": (-WORLD_BOUND, WORLD_BOUND, False, False),
}


def check_map(grid: Grid) -> None:
    """A map file's own resolution and origin within the bounds of [map] resolution and origin, and
    its extent within those of [map] width and height (a map that loads must run: the messages bound
    resolutions, origins and every map-frame coordinate; a 1e-9 m cell or a 1e300 m origin would not
    fit them, or not fit in memory). MapError names the file and the key."""
    src = grid.source or "map"
    lo, hi, _, _ = RANGES["map.resolution"]
    if not lo <= grid.resolution <= hi:
        raise MapError(f"{src}: key 'resolution': expected a number of metres in [{lo:g}, {hi:g}] "
                       f"(the bounds of [map] resolution), got {grid.resolution!r}")
    lo, hi, _, _ = RANGES["map.origin"]
    if not all(lo <= v <= hi for v in grid.origin):
        raise MapError(f"{src}: key 'origin': expected x and y in [{lo:g}, {hi:g}] m (the bounds of [map] "
                       f"origin), got [{grid.origin[0]!r}, {grid.origin[1]!r}]")
    w, h = grid.size_m
    top = RANGES["map.width"][1]
    if w > top or h > top or max(grid.width, grid.height) > MAX_CELL_INDEX:
        raise MapError(f"{src}: the map is {w:g} x {h:g} m ({grid.width}x{grid.height} cells at "
                       f"{grid.resolution:g} m); expected at most {top:g} m and {MAX_CELL_INDEX:g} cells a side "
                       f"(the bounds of [map] width and height)")


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})$")


def endpoint_problem(ep: Any) -> str | None:
    """Why a zenoh endpoint string would not open, or None (`tcp/HOST:PORT`, `tls/...`, `udp/...`,
    `quic/...`, `ws/...`, `unixsock-stream/PATH`; a `#...` or `?...` suffix of zenoh options is kept)."""
    if not isinstance(ep, str) or not ep:
        return "an endpoint string"
    base = re.split(r"[#?]", ep, maxsplit=1)[0]
    if base.startswith("unixsock-stream/"):
        return None if len(base) > len("unixsock-stream/") else "a socket path after unixsock-stream/"
    mt = _ENDPOINT.match(base)
    if mt is None:
        return "PROTO/HOST:PORT with PROTO one of tcp, udp, tls, quic, ws (or unixsock-stream/PATH)"
    if not 0 <= int(mt.group(3)) <= 65535:
        return "a port in 0..65535"
    return None


def _numbers(obj: Any, where: str) -> Iterator[tuple[str, float]]:
    """(dotted key, number) for every int/float leaf of a config tree (tuples: the key itself)."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, (int, float)):
        yield where, obj
        return
    if isinstance(obj, (tuple, list)):
        for v in obj:
            yield from _numbers(v, where)
        return
    if isinstance(obj, msgspec.Struct):
        names = obj.__struct_fields__
    elif dataclasses.is_dataclass(obj):
        names = tuple(f.name for f in dataclasses.fields(obj))
    else:
        return
    for n in names:
        yield from _numbers(getattr(obj, n), f"{where}.{n}" if where else n)


def _check_ranges(cfg: Config, file: str) -> None:
    for key, v in _numbers(cfg, ""):
        lo, hi, lo_open, hi_open = RANGES.get(key, (-GENERIC_BOUND, GENERIC_BOUND, False, False))
        ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)
        if not ok:
            want = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
            raise ConfigError(f"{file}: key '{key}': expected {want}, got {v!r}")


def _check_values(cfg: Config, file: str) -> None:
    def bad(key: str, expected: str, got: Any) -> ConfigError:
        return ConfigError(f"{file}: key '{key}': expected {expected}, got {got!r}")

    _check_ranges(cfg, file)
    if cfg.bus.mode not in ("peer", "client", "router"):
        raise bad("bus.mode", "peer, client or router", cfg.bus.mode)
    if not cfg.map.file:
        # an empty map is sized by these keys alone: it keeps to the map's own cap (map.max_cells,
        # 4e6 by default), so 10 m at 1 mm (1e8 cells, gigabytes for the planner) is asked for on purpose
        cells = (cfg.map.width / cfg.map.resolution) * (cfg.map.height / cfg.map.resolution)
        most = min(RANGES["map.max_cells"][1], cfg.map.max_cells)
        if cells > most:
            raise bad("map.width", f"an empty map of at most {most:g} cells (width x height / resolution^2; "
                      f"map.max_cells raises it)", f"{cfg.map.width} x {cfg.map.height} m at {cfg.map.resolution:g} m "
                      f"= {cells:.3g} cells")
    if cfg.bus.mode != "client" and not cfg.bus.listen:
        raise bad("bus.listen", f"at least one endpoint to listen on in {cfg.bus.mode} mode", cfg.bus.listen)
    if cfg.bus.mode == "client" and not cfg.bus.connect:
        raise bad("bus.connect", "at least one endpoint to connect to in client mode", cfg.bus.connect)
    for key in ("listen", "connect"):
        for ep in getattr(cfg.bus, key):
            why = endpoint_problem(ep)
            if why is not None:
                raise bad(f"bus.{key}", why, ep)
    for key, v in (("robot.radius", cfg.robot.radius), ("map.resolution", cfg.map.resolution),
                   ("map.width", cfg.map.width), ("map.height", cfg.map.height),
                   ("monitor.state_rate_hz", cfg.monitor.state_rate_hz),
                   ("monitor.map_rate_hz", cfg.monitor.map_rate_hz),
                   ("monitor.scan_timeout_s", cfg.monitor.scan_timeout_s)):
        if not (math.isfinite(v) and v > 0):
            raise bad(key, "a positive number", v)
    if not (math.isfinite(cfg.map.grow_margin) and cfg.map.grow_margin >= 0):
        raise bad("map.grow_margin", "a number of metres >= 0", cfg.map.grow_margin)
    if cfg.map.max_cells < 1:
        raise bad("map.max_cells", "a positive number of cells", cfg.map.max_cells)
    if not (math.isfinite(cfg.scan_filter.keep_within) and cfg.scan_filter.keep_within >= 0):
        raise bad("scan_filter.keep_within", "a number of metres >= 0", cfg.scan_filter.keep_within)
    if not (math.isfinite(cfg.robot.laser_offset) and abs(cfg.robot.laser_offset) < 1.0):
        raise bad("robot.laser_offset", "a number of metres in (-1, 1)", cfg.robot.laser_offset)
    if not (math.isfinite(cfg.robot.safety) and cfg.robot.safety >= 0):
        raise bad("robot.safety", "a number >= 0", cfg.robot.safety)
    if cfg.controller.kind not in ("fuzzy", "dwa"):
        raise bad("controller.kind", "fuzzy or dwa", cfg.controller.kind)
    try:
        cfg.controller.trajectory_config(cfg.geometry())
    except TrajectoryConfigError as exc:
        key = exc.field if exc.field in cfg.controller.__struct_fields__ else f"robot.{exc.field}"
        raise ConfigError(f"{file}: key '{key if key.startswith('robot.') else 'controller.' + key}': "
                          f"{str(exc).split(': ', 1)[1]}") from None
    t = cfg.bus.tls
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate",
                "connect_private_key"):
        v = getattr(t, key)
        if v:
            try:
                check_regular(cfg.path(v), MAX_TEXT_BYTES)   # zenoh reads it
            except FileReadError as exc:
                raise bad(f"bus.tls.{key}", f"an existing file of at most {size_text(MAX_TEXT_BYTES)}",
                          f"{v} ({exc})") from None
    if any(ep.startswith("tls/") for ep in cfg.bus.listen) and not (t.listen_certificate and t.listen_private_key):
        raise bad("bus.tls", "listen_certificate and listen_private_key for a tls/ listen endpoint", "none")
    if bool(t.listen_certificate) != bool(t.listen_private_key):
        raise bad("bus.tls", "both listen_certificate and listen_private_key, or neither", "one of them")
    _check_access(cfg, file, bad)
    if cfg.planner.connectivity not in (4, 8):
        raise bad("planner.connectivity", "4 or 8", cfg.planner.connectivity)
    if not (0 < cfg.planner.hysteresis <= 1):
        raise bad("planner.hysteresis", "a fraction in (0, 1]", cfg.planner.hysteresis)
    if not (math.isfinite(cfg.planner.narrow_safety) and 0 <= cfg.planner.narrow_safety <= cfg.robot.safety):
        raise bad("planner.narrow_safety", "a number of metres in [0, robot.safety]", cfg.planner.narrow_safety)
    sq = cfg.planner.squeeze_ratio
    if not (math.isfinite(sq) and (sq == 0 or 1 <= sq <= 100)):
        raise bad("planner.squeeze_ratio", "0 (no squeeze) or a ratio in [1, 100]", sq)
    if not (math.isfinite(cfg.planner.squeeze_slack) and 0 <= cfg.planner.squeeze_slack <= 1e4):
        raise bad("planner.squeeze_slack", "a number of metres in [0, 1e4]", cfg.planner.squeeze_slack)
    if not (math.isfinite(cfg.planner.squeeze_age) and 0 <= cfg.planner.squeeze_age <= 3600):
        raise bad("planner.squeeze_age", "a number of seconds in [0, 3600]", cfg.planner.squeeze_age)
    if not (math.isfinite(cfg.planner.walker_hold) and 0 <= cfg.planner.walker_hold <= 600):
        raise bad("planner.walker_hold", "a number of seconds in [0, 600]", cfg.planner.walker_hold)
    if not (0 <= cfg.planner.narrow_trim_cells <= 3):
        raise bad("planner.narrow_trim_cells", "an integer number of cells in [0, 3]", cfg.planner.narrow_trim_cells)
    if not (math.isfinite(cfg.planner.max_goal_outside) and 0 <= cfg.planner.max_goal_outside <= 1e4):
        raise bad("planner.max_goal_outside", "a number of metres in [0, 1e4]", cfg.planner.max_goal_outside)
    if not (cfg.planner.min_step >= 0):
        raise bad("planner.min_step", "a number of metres >= 0", cfg.planner.min_step)
    if cfg.drivers.enabled and cfg.drivers.p2os is None and cfg.drivers.lms200 is None:
        raise bad("drivers", "[drivers.p2os] and/or [drivers.lms200] when drivers.enabled = true", "neither")
    if not (math.isfinite(cfg.state.save_period_s) and 0.1 <= cfg.state.save_period_s <= 3600):
        raise bad("state.save_period_s", "seconds in [0.1, 3600]", cfg.state.save_period_s)
    if cfg.state.dir and cfg.path(cfg.state.dir).exists() and not cfg.path(cfg.state.dir).is_dir():
        raise bad("state.dir", "a folder (created if missing)", cfg.state.dir)
    if cfg.log.level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
        raise bad("log.level", "DEBUG, INFO, WARNING or ERROR", cfg.log.level)
    why = robot_name_problem(cfg.robot_name)
    if why is not None:
        raise bad("robot_name", why, cfg.robot_name)


def _check_access(cfg: Config, file: str, bad: Any) -> None:
    """[bus.auth] and [bus.acl]: the users file reads, every role's user is in it, the daemon is the
    meeting point (the ACL acts only on traffic that crosses the daemon's session)."""
    from navd import acl
    au, a = cfg.bus.auth, cfg.bus.acl
    users: dict[str, str] = {}
    if au.users_file:
        path = cfg.path(au.users_file)
        try:
            text = read_text(path)
        except FileReadError as exc:
            raise bad("bus.auth.users_file", "a readable file of user:password lines, "
                      f"at most {size_text(MAX_TEXT_BYTES)}", f"{au.users_file} ({exc})") from None
        users, problems = acl.parse_users(text)
        if problems:
            raise bad("bus.auth.users_file", "one user:password per line (no comments)",
                      f"{au.users_file}: {problems[0]}")
        if not users:
            raise bad("bus.auth.users_file", "at least one user:password line", au.users_file)
    for role in acl.ROLES:
        for key in (role, f"{role}_cn"):
            for name in getattr(a, key):
                if not isinstance(name, str) or not name or any(c in name for c in ":\n"):
                    raise bad(f"bus.acl.{key}", "non-empty names without ':'", name)
    if not a.enabled:
        return
    if cfg.bus.mode == "client":
        raise bad("bus.mode", "peer or router when bus.acl is enabled (clients must meet at the daemon, "
                  "where the ACL is)", cfg.bus.mode)
    named = [n for r in acl.ROLES for n in getattr(a, r)]
    cns = [n for r in acl.ROLES for n in getattr(a, f"{r}_cn")]
    if not named and not cns:
        raise bad("bus.acl", "at least one user in operators, estop, viewers, devices (or their *_cn)", "none")
    if named and not au.users_file:
        raise bad("bus.auth.users_file", "a users file when bus.acl names users (else anyone connects unnamed)",
                  "none")
    for role in acl.ROLES:
        for name in getattr(a, role):
            if name not in users:
                raise bad(f"bus.acl.{role}", f"users of {au.users_file}", name)
    if cns and not cfg.bus.tls.enable_mtls:
        raise bad("bus.tls.enable_mtls", "true when bus.acl names certificate common names (*_cn)", False)


def from_dict(data: dict[str, Any], file: str = "<config>", base_dir: str = ".") -> Config:
    if "base_dir" in data:
        raise ConfigError(f"{file}: unknown key 'base_dir'")
    if isinstance(data.get("avoider"), dict) and "robot_radius" in data["avoider"]:
        raise ConfigError(f"{file}: key 'avoider.robot_radius': the robot's size is set once, as robot.radius")
    if isinstance(data.get("localiser"), dict) and "laser_offset" in data["localiser"]:
        raise ConfigError(f"{file}: key 'localiser.laser_offset': the laser's mounting is set once, as robot.laser_offset")
    _check_keys(data, Config, "", file)
    try:
        cfg = msgspec.convert({**data, "base_dir": base_dir}, Config)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        key = msg.rsplit("at `$.", 1)[-1].rstrip("`") if "at `$." in msg else "?"
        raise ConfigError(f"{file}: key '{key}': {msg.split(' - at ')[0]}") from None
    except ValueError as exc:  # a core's own __post_init__ refused a value
        raise ConfigError(f"{file}: {exc}") from None
    cfg = _apply_limits(cfg, data, file)
    _check_values(cfg, file)
    return cfg


def _given(data: dict[str, Any], section: str, key: str) -> bool:
    sec = data.get(section)
    return isinstance(sec, dict) and key in sec


def _apply_limits(cfg: Config, data: dict[str, Any], file: str) -> Config:
    """[robot]'s limits bound what the cores may command; keys left out default from them
    (navigator, avoider, guard, and the trajectory controller of [controller]).

    The avoider's scale defaults to what the navigator may command (its speed sets are fractions of
    v_max, so a scale above the cruise speed would only be clipped), which keeps the paper's avoider
    unchanged on the default robot."""
    rb = cfg.robot
    for key in ("v_max", "w_max", "a_max", "alpha_max"):
        v = getattr(rb, key)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{file}: key 'robot.{key}': expected a positive number, got {v!r}")
    nav, av, gd = cfg.navigator, cfg.avoider, cfg.guard
    # every speed the navigator commands by itself (min_speed is also held to cruise_speed, and
    # min_align_rate to max_turn_rate, by the navigator's own checks)
    for key in ("cruise_speed", "min_speed", "recovery_backoff_speed"):
        if getattr(nav, key) > rb.v_max + 1e-12:
            raise ConfigError(f"{file}: key 'navigator.{key}': expected at most robot.v_max = {rb.v_max:g} m/s, "
                              f"got {getattr(nav, key)!r}")
    try:
        if nav.max_turn_rate > rb.w_max:
            if _given(data, "navigator", "max_turn_rate"):
                raise ConfigError(f"{file}: key 'navigator.max_turn_rate': expected at most robot.w_max = "
                                  f"{rb.w_max:g} rad/s, got {nav.max_turn_rate!r}")
            nav = dataclasses.replace(nav, max_turn_rate=rb.w_max,
                                      min_align_rate=min(nav.min_align_rate, rb.w_max))
        changes: dict[str, Any] = {}
        for key, cap in (("v_max", min(rb.v_max, nav.cruise_speed)), ("w_max", min(rb.w_max, nav.max_turn_rate))):
            if not _given(data, "avoider", key):
                changes[key] = cap
            elif getattr(av, key) > getattr(rb, key) + 1e-12:
                raise ConfigError(f"{file}: key 'avoider.{key}': expected at most robot.{key} = "
                                  f"{getattr(rb, key):g}, got {getattr(av, key)!r}")
        if changes:
            av = dataclasses.replace(av, **changes)
        if not _given(data, "guard", "brake_decel"):
            gd = dataclasses.replace(gd, brake_decel=rb.a_max)
        # the trajectory controller: the same caps as the avoider, the base's own accelerations
        ct, cchanges = cfg.controller, {}
        for key, cap in (("v_max", min(rb.v_max, nav.cruise_speed)), ("w_max", min(rb.w_max, nav.max_turn_rate)),
                         ("a_max", rb.a_max), ("alpha_max", rb.alpha_max)):
            if not _given(data, "controller", key):
                cchanges[key] = cap
            elif getattr(ct, key) > getattr(rb, key) + 1e-12:
                raise ConfigError(f"{file}: key 'controller.{key}': expected at most robot.{key} = "
                                  f"{getattr(rb, key):g}, got {getattr(ct, key)!r}")
        ct = msgspec.structs.replace(ct, **cchanges)
    except ValueError as exc:  # a core refused the derived value
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{file}: {exc}") from None
    return msgspec.structs.replace(cfg, navigator=nav, avoider=av, guard=gd, controller=ct)


def load(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    path = Path(path)
    try:
        text = read_text(path)
    except FileReadError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (arrays or tables nested too deeply)") from None
    if overrides:
        data = deep_merge(data, overrides)
    return from_dict(data, str(path), str(path.resolve().parent))


def deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain data (for writing a derived TOML, e.g. by the scenario runner)."""
    d: dict[str, Any] = msgspec.to_builtins(cfg)
    d.pop("base_dir", None)
    return d


def to_toml(data: dict[str, Any]) -> str:
    """Plain data -> TOML text (enough for navd's own configs: tables, scalars, lists, no None)."""
    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            if isinstance(v, float) and not math.isfinite(v):
                return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines: list[str] = []

    def table(d: dict[str, Any], prefix: str) -> None:
        subs = []
        for k, v in d.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                lines.append(f"{k} = {scalar(v)}")
        for k, v in subs:
            lines.append("")
            lines.append(f"[{prefix}{k}]")
            table(v, f"{prefix}{k}.")

    table(data, "")
    return "\n".join(lines) + "\n"
