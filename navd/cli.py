"""`navd` sub-commands: run (the daemon), plan (batch planning), demo (the newcomer's first command),
router (a fleet's zenoh router)."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
import time
from pathlib import Path

EXIT_USAGE = 2


def _setup_logging(level: str = "INFO") -> None:
    setup_logging(level)


def _stderr_is_journal() -> bool:
    """systemd sets JOURNAL_STREAM=DEV:INODE when stderr is a journal stream (sd-daemon(3))."""
    import os
    js = os.environ.get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(v) for v in js.split(":"))
        st = os.fstat(sys.stderr.fileno())
    except (ValueError, OSError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalFormatter(logging.Formatter):
    """Each line prefixed with its syslog priority (<3> error, <4> warning, <6> info, <7> debug), which
    journald reads off a stream, so `journalctl -p warning -u navd` filters; no timestamp (journald's)."""
    PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}

    def format(self, record: logging.LogRecord) -> str:
        pri = self.PRIORITY.get(record.levelno, 6 if record.levelno < logging.WARNING else 3)
        return "\n".join(f"<{pri}>{line}" for line in super().format(record).splitlines() or [""])


def setup_logging(level: str = "INFO", journal: bool | None = None) -> None:
    """Log to stderr; with journald priorities when stderr is the journal."""
    handler = logging.StreamHandler(sys.stderr)
    if _stderr_is_journal() if journal is None else journal:
        handler.setFormatter(JournalFormatter("%(name)s %(levelname)s %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO), handlers=[handler])


# -- run ---------------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    from navd import config as C
    try:
        cfg = C.load(args.config)
    except C.ConfigError as exc:
        print(f"navd: {exc}", file=sys.stderr)
        return EXIT_USAGE
    _setup_logging(cfg.log.level)
    from navd import app
    from navd.grid import MapError
    try:
        app.load_prior(cfg)          # fail fast, with the file's name, before opening the network
    except MapError as exc:
        print(f"navd: {exc}", file=sys.stderr)
        return EXIT_USAGE
    import zenoh
    try:
        status = asyncio.run(app.run(cfg))
    except zenoh.ZError as exc:
        # e.g. the listen address is taken by another daemon: say so in one line; systemd retries
        print(f"navd: cannot open the zenoh session on {', '.join(cfg.bus.listen) or '-'}: "
              f"{str(exc).split(' at /')[0]}", file=sys.stderr)
        return 1
    app.exit_now(status)   # the devices are stopped and the bus closed: skip the slow teardown
    return status


def cmd_check(args: argparse.Namespace) -> int:
    from navd import app
    from navd import config as C
    from navd.grid import MapError
    try:
        cfg = C.load(args.config)
        g = app.load_prior(cfg)
    except (C.ConfigError, MapError) as exc:
        print(f"navd: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{args.config}: ok (robot {cfg.robot_name}, map {g.width}x{g.height} at {g.resolution} m)")
    _print_access(cfg)
    return 0


def _print_access(cfg) -> None:
    """One line on who may connect and what they may do; a warning for placeholder passwords."""
    from navd import acl, files
    a = cfg.bus.acl
    if cfg.bus.auth.users_file:
        users, _ = acl.parse_users(files.read_text(cfg.path(cfg.bus.auth.users_file)))  # checked by the load
        weak = sorted(u for u, p in users.items() if p.upper().startswith("CHANGE-ME"))
        if weak:
            print(f"navd: warning: {cfg.bus.auth.users_file}: placeholder passwords for {', '.join(weak)} "
                  "(scripts/install.sh writes fresh ones)", file=sys.stderr)
    if a.enabled:
        roles = "; ".join(f"{r}: {', '.join(getattr(a, r) + getattr(a, r + '_cn')) or '-'}" for r in acl.ROLES)
        print(f"access control on ({roles}); auth {'usrpwd' if cfg.bus.auth.users_file else ''}"
              f"{' + mTLS' if cfg.bus.tls.enable_mtls else ''}")
    else:
        print("access control off: whoever reaches " + (", ".join(cfg.bus.listen) or "-") + " may command the robot")


# -- plan --------------------------------------------------------------------------------------


def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{what} must be X,Y (two numbers), got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{what} must be finite, got {text!r}")
    return a, b


MAX_QUERIES_BYTES = 64 << 20   # a batch of 'sx sy gx gy' lines: about two million queries


def _read_queries(path: str) -> list[tuple[float, float, float, float]]:
    from navd import files
    p = Path(path)
    try:
        lines = files.read_text(p, MAX_QUERIES_BYTES).splitlines()
    except files.FileReadError as exc:
        raise ValueError(f"{p}: cannot read queries ({exc})") from None
    out = []
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) != 4:
                raise ValueError
            sx, sy, gx, gy = (float(v) for v in parts)
            q = (sx, sy, gx, gy)
        except ValueError:
            raise ValueError(f"{p}:{n}: expected 'sx sy gx gy', got {line!r}") from None
        out.append(q)
    return out


def cmd_plan(args: argparse.Namespace) -> int:
    import numpy as np

    from navd import wavefront
    from navd.cspace import CSpace
    from navd.grid import MapError, load_any, movingai_cell
    try:
        grid = load_any(args.map, resolution=args.resolution)
        if args.queries:
            queries = _read_queries(args.queries)
        elif args.start and args.goal:
            queries = [(*_pair(args.start, "--start"), *_pair(args.goal, "--goal"))]
        else:
            raise ValueError("give --queries FILE, or both --start X,Y and --goal X,Y")
        if args.inflate is not None and not (math.isfinite(args.inflate) and args.inflate >= 0):
            raise ValueError(f"--inflate must be a number of metres >= 0, got {args.inflate}")
    except (MapError, ValueError) as exc:
        print(f"navd plan: {exc}", file=sys.stderr)
        return EXIT_USAGE
    cells_mode = str(args.map).lower().endswith(".map")
    blocked = grid.occupied() if cells_mode else (grid.occupied() | grid.unknown())
    if args.inflate:
        blocked = CSpace(blocked, grid.resolution, robot_radius=args.inflate, safety=0.0).blocked
    blocked = np.ascontiguousarray(blocked)

    def to_cell(x: float, y: float) -> tuple[int, int]:
        if cells_mode:
            if x != int(x) or y != int(y):
                raise ValueError(f"cell coordinates must be integers, got {x}, {y}")
            return movingai_cell(grid, int(x), int(y))
        return grid.world_to_cell(x, y)

    # Validate every query before planning any, so a bad one fails the run cleanly.
    cells = []
    for q in queries:
        try:
            s, g = to_cell(q[0], q[1]), to_cell(q[2], q[3])
        except ValueError as exc:
            print(f"navd plan: {exc}", file=sys.stderr)
            return EXIT_USAGE
        for name, c, xy in (("start", s, q[:2]), ("goal", g, q[2:])):
            if not grid.in_bounds(*c):
                print(f"navd plan: {name} ({xy[0]:g}, {xy[1]:g}) is off the map "
                      f"({grid.width}x{grid.height} cells" + ("" if cells_mode else
                      f", x in [{grid.origin[0]:g}, {grid.origin[0] + grid.size_m[0]:g}] m, "
                      f"y in [{grid.origin[1]:g}, {grid.origin[1] + grid.size_m[1]:g}] m") + ")", file=sys.stderr)
                return EXIT_USAGE
        cells.append((s, g))
    wavefront.warm_up()
    scale = 1.0 if cells_mode else grid.resolution
    for (s, g), q in zip(cells, queries):
        t0 = time.perf_counter()
        res = wavefront.plan(blocked, s, g, connectivity=args.connectivity)
        ms = 1e3 * (time.perf_counter() - t0)
        if isinstance(res, wavefront.PlanFailure):
            row = {"cost": None, "cells": 0, "ms": round(ms, 3), "reason": _failure_text(res, q, grid, cells_mode)}
        else:
            row = {"cost": float(res.cost) * scale, "cells": int(len(res.cells)), "ms": round(ms, 3), "reason": None}
        if args.json:
            print(json.dumps(row))
        else:
            where = f"({q[0]:g},{q[1]:g}) -> ({q[2]:g},{q[3]:g})"
            if row["cost"] is None:
                print(f"{where}: no plan: {row['reason']} [{row['ms']:.2f} ms]")
            else:
                unit = "cells" if cells_mode else "m"
                print(f"{where}: cost {row['cost']:.5f} {unit}, {row['cells']} cells [{row['ms']:.2f} ms]")
    return 0


def _failure_text(res, q, grid, cells_mode: bool) -> str:
    """A planning failure in the input's frame and units (the core speaks (row, col) cells)."""
    kind = res.kind.value
    unit = "" if cells_mode else " m"
    start, goal = f"start ({q[0]:g}, {q[1]:g}){unit}", f"goal ({q[2]:g}, {q[3]:g}){unit}"
    nf = ""
    if res.nearest_free is not None:
        iy, ix = res.nearest_free
        if cells_mode:
            nf = f"; nearest free cell ({ix}, {grid.height - 1 - iy})"
        else:
            x, y = grid.cell_to_world(iy, ix)
            nf = f"; nearest free point ({x:.3f}, {y:.3f}) m"
    text = {"start_blocked": f"{start} is inside an obstacle{nf}",
            "goal_blocked": f"{goal} is inside an obstacle{nf}",
            "no_path": f"{goal} is not reachable from {start}",
            "start_off_map": f"{start} is off the map",
            "goal_off_map": f"{goal} is off the map"}.get(kind, res.reason)
    return f"{kind}: {text}"


def join_negative_values(argv: list[str], options: tuple[str, ...]) -> list[str]:
    """`--start -1.5,1.5` as written: argparse takes "-1.5,1.5" for an option (it only knows plain
    negative numbers), so join such a value to its option as `--start=-1.5,1.5`."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in options and i + 1 < len(argv) and len(argv[i + 1]) > 1 and argv[i + 1][0] == "-" \
                and (argv[i + 1][1].isdigit() or argv[i + 1][1] == "."):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


# -- schema ------------------------------------------------------------------------------------


def cmd_schema(args: argparse.Namespace) -> int:
    """JSON Schema (msgspec-generated) of every topic's message, or of one topic's."""
    import msgspec

    from navd import topics as T
    if args.topic:
        topic = T.BY_NAME.get(args.topic)
        if topic is None:
            print(f"navd schema: no topic {args.topic!r} (one of {', '.join(sorted(T.BY_NAME))})", file=sys.stderr)
            return EXIT_USAGE
        print(json.dumps(msgspec.json.schema(topic.type), indent=2))
        return 0
    types = sorted({t.type for t in T.ALL}, key=lambda t: t.__name__)
    schemas, components = msgspec.json.schema_components(types, ref_template="#/$defs/{name}")
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema",
           "title": "navd messages (msgpack on the wire; the same fields in JSON)",
           "topics": {t.name: {"key": f"{T.PREFIX}/<robot>/{t.name}", "message": t.type.__name__,
                               "delivery": "reliable" if t.reliable else "latest", "json_accepted": t.json,
                               "doc": t.doc, "schema": {"$ref": f"#/$defs/{t.type.__name__}"}}
                      for t in T.ALL},
           "$defs": components}
    print(json.dumps(doc, indent=2))
    return 0


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("navd")
    except PackageNotFoundError:
        return "unknown (not installed)"


# -- demo --------------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    from services.sim import scenario
    return scenario.demo(out=args.out, speedup=args.speed_up, lockstep=args.lockstep)


# -- router ------------------------------------------------------------------------------------


def router_config(listen: list[str], config_file: str | None = None):
    """The router's zenoh config: ``config_file`` (zenoh JSON5: TLS, users, access control) if
    given, then router mode, the ``listen`` endpoints and no multicast scouting or gossip on top."""
    import zenoh
    from navd.bus import zenoh_config
    if not config_file:
        return zenoh_config("router", listen, [], False, extra={"scouting": {"gossip": {"enabled": False}}})
    conf = zenoh.Config.from_file(config_file)
    conf.insert_json5("mode", '"router"')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def cmd_router(args: argparse.Namespace) -> int:
    """A zenoh session in router mode: the meeting point of a fleet's daemons, the simulator and
    the operators (each one a client of it). ``--count FILE``: count every sample on navd/** that
    reaches the router; the running totals (JSON) go to FILE every second and at exit (the fleet
    benchmark)."""
    import collections
    import signal
    import threading
    import zenoh
    _setup_logging("WARNING")
    if not args.listen and not args.config:
        print("navd router: give at least one --listen endpoint (e.g. tcp/127.0.0.1:7447)", file=sys.stderr)
        return EXIT_USAGE
    try:
        conf = router_config(args.listen, args.config)
    except (zenoh.ZError, ValueError, OSError) as exc:
        print(f"navd router: bad zenoh config: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"navd router: cannot listen on {', '.join(args.listen) or '-'}: {str(exc).split(' at /')[0]}",
              file=sys.stderr)
        return 1
    counts: collections.Counter = collections.Counter()
    sizes: collections.Counter = collections.Counter()
    lock = threading.Lock()
    t0 = time.monotonic()
    sub = None
    if args.count:
        def on_sample(sample) -> None:          # zenoh thread: count only
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            n = len(sample.payload)
            with lock:
                counts[name] += 1
                sizes[name] += n
        sub = session.declare_subscriber("navd/**", on_sample)
    def write_counts() -> None:
        with lock:
            out = {"time": time.time(), "seconds": round(time.monotonic() - t0, 3), "messages": sum(counts.values()),
                   "bytes": sum(sizes.values()),
                   "by_topic": {k: {"messages": counts[k], "bytes": sizes[k]} for k in sorted(counts)}}
        tmp = Path(args.count + ".tmp")
        tmp.write_text(json.dumps(out))
        tmp.replace(args.count)          # a reader never sees half a file

    print(f"navd router: listening on {', '.join(args.listen) or '(from the config)'}", file=sys.stderr, flush=True)
    try:
        while not stop.wait(1.0):
            if args.count:
                write_counts()           # the running totals, once a second (the fleet benchmark reads them)
    finally:
        if sub is not None:
            sub.undeclare()
        session.close()
        if args.count:
            write_counts()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navd", description="navd: wavefront + fuzzy navigation daemon")
    p.add_argument("--version", action="version", version=f"navd {package_version()}")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run the daemon")
    r.add_argument("--config", required=True, help="TOML config file (see configs/navd.toml)")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("check-config", help="validate a config file and its map, then exit")
    c.add_argument("--config", required=True)
    c.set_defaults(func=cmd_check)

    pl = sub.add_parser("plan", help="batch planning on a map file")
    pl.add_argument("--map", required=True, help="Moving AI .map (cells) or map_server YAML (metres) or image")
    pl.add_argument("--queries", help="file of 'sx sy gx gy' lines")
    pl.add_argument("--start", help="X,Y")
    pl.add_argument("--goal", help="X,Y")
    pl.add_argument("--inflate", type=float, default=None, help="thicken obstacles by this many metres")
    pl.add_argument("--connectivity", type=int, choices=(8, 4), default=8)
    pl.add_argument("--resolution", type=float, default=None, help="metres per pixel for plain images")
    pl.add_argument("--json", action="store_true", help="one JSON object per query")
    pl.set_defaults(func=cmd_plan)

    sc = sub.add_parser("schema", help="print the JSON Schema of every message (or of one topic's)")
    sc.add_argument("topic", nargs="?", help="a topic name (scan, odom, cmd_vel, goal, goal_result, state, ...)")
    sc.set_defaults(func=cmd_schema)
    ro = sub.add_parser("router", help="a zenoh router: the meeting point of a fleet's daemons and operators")
    ro.add_argument("--listen", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ro.add_argument("--config", help="zenoh JSON5 config (TLS, usrpwd, access_control); --listen wins")
    ro.add_argument("--count", help="count the navd/** samples through the router; write totals (JSON) here at exit")
    ro.set_defaults(func=cmd_router)

    d = sub.add_parser("demo", help="simulator + daemon + a goal on the built-in world; writes a PNG")
    d.add_argument("--out", default="out/demo.png", help="where to write the picture")
    d.add_argument("--speed-up", type=float, default=5.0, help="simulated seconds per wall second")
    d.add_argument("--lockstep", action="store_true", help="run as fast as possible instead")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = join_negative_values(list(sys.argv[1:] if argv is None else argv), ("--start", "--goal"))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
