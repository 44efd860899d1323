"""`navctl`: the operator's command line against a running daemon, anywhere on the zenoh network."""

from __future__ import annotations

import argparse
import asyncio
import math
import re
import signal
import sys
import time
import uuid

import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, CredentialError, DecodeError, client_auth, merge_config, refusal

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"



# Text from the network (goal ids, reasons, device names, robot names) may hold terminal escapes:
# every line navctl prints shows control and bidi characters (a newline too: no forged second line) as
# \xNN / \uNNNN instead of obeying them.
_UNPRINTABLE = re.compile("[\x00-\x08\x0a-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def _visible(text: str) -> str:
    return _UNPRINTABLE.sub(lambda c: f"\\x{ord(c.group()):02x}" if ord(c.group()) < 0x100
                            else f"\\u{ord(c.group()):04x}", text)


def _say(*parts: object, sep: str = " ", end: str = "\n", file=None, flush: bool = False) -> None:
    print(_visible(sep.join(str(p) for p in parts)), end=end, file=file, flush=flush)


def package_version() -> str:
    """navd's version, from the installed package's metadata (pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("navd")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _fmt_state(st: m.State) -> str:
    parts = [f"state={st.state}"]
    if st.goal_id:
        parts.append(f"goal={st.goal_id}")
    if st.outcome:
        parts.append(f"outcome={st.outcome}")
    if st.reason:
        parts.append(f"reason={st.reason!r}")
    if st.x is not None:
        parts.append(f"pose=({st.x:.2f},{st.y:.2f},{math.degrees(st.theta):.0f}deg)")
    if st.distance_remaining is not None:
        parts.append(f"remaining={st.distance_remaining:.2f}m")
    if st.eta is not None:
        parts.append(f"eta={st.eta:.1f}s")
    parts.append(f"replans={st.replans} avoidance={st.avoidance_episodes}")
    if st.estop:
        parts.append("ESTOP")
    if st.fault:
        parts.append(f"fault={st.fault!r}")
    return " ".join(parts)


async def _open(args) -> Bus:
    extra: dict = {"connect": {"timeout_ms": int(args.connect_timeout * 1000)}}
    if args.tls_ca:
        tls = {"root_ca_certificate": args.tls_ca}
        if args.tls_cert:
            tls.update(enable_mtls=True, connect_certificate=args.tls_cert, connect_private_key=args.tls_key)
        extra["transport"] = {"link": {"tls": tls}}
    extra = merge_config(extra, client_auth(args.user, args.password_file))
    return await Bus.open(args.robot, mode="client", connect=[args.connect], extra=extra)


async def _may_put(bus: Bus, topic: T.Topic, args) -> bool:
    """Whether the daemon takes `topic` from this session: with [bus.acl] on, it shows its
    subscriber only to the roles that may put it, so a viewer learns at once instead of waiting."""
    pub = bus.publisher(topic)
    for _ in range(20):
        if pub.matching():
            return True
        await asyncio.sleep(0.05)
    who = f"user {args.user!r}" if args.user else "an anonymous client"
    _say(f"navctl: robot {args.robot} takes no {topic.name} from {who} (access control: not a role that "
          f"may put {topic.name}, or the daemon is not running)", file=sys.stderr)
    return False
# Exit codes of `navctl goal` (and of the client's outcomes): 0 only for reached.
EXIT_REACHED, EXIT_FAILED, EXIT_USAGE, EXIT_CANCELLED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def exit_code(outcome: str) -> int:
    """0 reached; 3 cancelled or preempted; 1 every other end (refused, unreachable, timeout, ...)."""
    if outcome == m.GoalOutcome.REACHED:
        return EXIT_REACHED
    if outcome in (m.GoalOutcome.CANCELLED, m.GoalOutcome.PREEMPTED):
        return EXIT_CANCELLED
    return EXIT_FAILED


def _fmt_result(r: m.GoalResult) -> str:
    text = f"goal {r.goal_id}: {r.outcome.value}"
    if r.reason:
        text += f" ({r.reason})"
    if r.nearest_free is not None and "nearest free" not in r.reason:
        text += f"; nearest free point ({r.nearest_free[0]:.2f}, {r.nearest_free[1]:.2f})"
    return text


async def _goal(args) -> int:
    gid = args.id or f"op-{uuid.uuid4().hex[:8]}"
    goal = m.Goal(id=gid, x=args.x, y=args.y, theta=args.theta, tolerance=args.tolerance)
    try:
        goal.validate()
    except ValueError as exc:
        _say(f"navctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    loop = asyncio.get_running_loop()
    interrupted = asyncio.Event()
    try:
        loop.add_signal_handler(signal.SIGINT, interrupted.set)
    except (NotImplementedError, RuntimeError):   # not the main thread
        pass
    bus = await _open(args)
    try:
        results = bus.subscribe(T.GOAL_RESULT)
        states = bus.subscribe(T.STATE, latest_only=False)
        await asyncio.sleep(0.3)
        if not await _may_put(bus, T.GOAL, args):
            return 1
        bus.publish(T.GOAL, goal)
        deadline = time.monotonic() + (args.timeout if args.wait else 10.0)
        accepted = False
        while time.monotonic() < deadline:
            if interrupted.is_set():
                return await _interrupted(bus, args, gid, results)
            for r in results.drain():
                if r.goal_id == gid:
                    ok = r.outcome == m.GoalOutcome.REACHED
                    _say(_fmt_result(r), file=sys.stdout if ok else sys.stderr)
                    return exit_code(r.outcome)
            for st in states.drain():
                if st.goal_id != gid:
                    continue
                if not accepted and st.state in ("follow_path", "avoid_obstacles", "recovery"):
                    accepted = True
                    _say(f"goal {gid} accepted: {_fmt_state(st)}", flush=True)
                    if not args.wait:
                        return EXIT_REACHED
                elif args.wait and args.verbose:
                    _say(_fmt_state(st), flush=True)
            await asyncio.sleep(0.05)
        if not accepted:
            _say(f"navctl: no answer for goal {gid} within {10.0 if not args.wait else args.timeout:g} s "
                  f"(is robot {args.robot} running at {args.connect}?)", file=sys.stderr)
        else:
            _say(f"navctl: goal {gid}: no result within --timeout {args.timeout:g} s; it is still under way "
                  f"(navctl cancel --id {gid} stops it)", file=sys.stderr)
        return EXIT_FAILED
    finally:
        try:
            loop.remove_signal_handler(signal.SIGINT)
        except (NotImplementedError, RuntimeError):
            pass
        await bus.close()


async def _interrupted(bus: Bus, args, gid: str, results) -> int:
    """Ctrl-C while waiting: cancel the goal this command sent (unless --detach), then exit 130."""
    if args.detach:
        _say(f"navctl: interrupted; goal {gid} keeps going (--detach)", file=sys.stderr)
        return EXIT_INTERRUPTED
    bus.publish(T.CANCEL, m.Cancel(id=gid))
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        try:
            r = await results.next(timeout=max(0.05, end - time.monotonic()))
        except TimeoutError:
            break
        if r is not None and r.goal_id == gid:
            _say(f"navctl: interrupted; {_fmt_result(r)}", file=sys.stderr)
            return EXIT_INTERRUPTED
    _say(f"navctl: interrupted; cancel sent for goal {gid}, no answer within 3 s", file=sys.stderr)
    return EXIT_INTERRUPTED


async def _cancel(args) -> int:
    """Cancel, and say what the daemon cancelled: the goal's result (cancelled), or its
    cancel_unmatched error when no goal matched (exit 1)."""
    bus = await _open(args)
    try:
        results = bus.subscribe(T.GOAL_RESULT)
        errors = bus.subscribe(T.ERRORS)
        await asyncio.sleep(0.3)
        if not await _may_put(bus, T.CANCEL, args):
            return 1
        bus.publish(T.CANCEL, m.Cancel(id=args.id))
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            for r in results.drain():
                if args.id in (None, "", r.goal_id):
                    if r.outcome == m.GoalOutcome.CANCELLED:
                        _say(f"cancelled goal {r.goal_id}" + (f" at ({r.x:.2f}, {r.y:.2f})" if r.x is not None else ""))
                        return 0
                    _say(f"goal {r.goal_id} had already ended: {_fmt_result(r)}", file=sys.stderr)
                    return 1
            for e in errors.drain():
                if e.kind == "cancel_unmatched" and e.goal_id == (args.id or None):
                    _say(f"navctl: nothing cancelled: {e.detail}", file=sys.stderr)
                    return 1
            await asyncio.sleep(0.05)
        _say(f"navctl: no answer to the cancel from robot {args.robot} at {args.connect} within "
              f"{args.timeout:g} s", file=sys.stderr)
        return 1
    finally:
        await bus.close()


async def _estop(args) -> int:
    """Engage / release, and say what the daemon reports (its state's estop flag)."""
    engage = not args.release
    bus = await _open(args)
    try:
        states = bus.subscribe(T.STATE, latest_only=False)
        await asyncio.sleep(0.3)
        if not await _may_put(bus, T.ESTOP, args):
            return 1
        bus.publish(T.ESTOP, m.Estop(engage=engage))
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            try:
                st = await states.next(timeout=max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            if st is not None and st.estop == engage:
                if engage:
                    held = f"; goal {st.goal_id} held (it resumes on release)" if st.goal_id and st.outcome is None else ""
                    _say(f"estop ENGAGED on robot {args.robot}: commanding zero velocity{held}")
                else:
                    _say(f"estop released on robot {args.robot}: state {st.state}"
                          + (f", goal {st.goal_id} resumes" if st.goal_id and st.outcome is None else ""))
                return 0
        _say(f"navctl: estop {'engage' if engage else 'release'} sent, but robot {args.robot} at {args.connect} "
              f"did not confirm within {args.timeout:g} s", file=sys.stderr)
        return 1
    finally:
        await bus.close()


async def _publish(args, topic, msg) -> int:
    bus = await _open(args)
    try:
        await asyncio.sleep(0.3)        # let the subscription routes settle
        if not await _may_put(bus, topic, args):
            return 1
        bus.publish(topic, msg)
        await asyncio.sleep(0.1)
    finally:
        await bus.close()
    return 0


async def _ask(args, topic):
    """The daemon's current value of a queryable topic (state, map), or None with a message."""
    bus = await _open(args)
    try:
        await asyncio.sleep(0.2)
        value = await bus.query(topic, timeout=args.timeout)
    finally:
        await bus.close()
    if value is None:
        _say(f"navctl: no {topic.name} from robot {args.robot} at {args.connect}", file=sys.stderr)
    return value


async def _status(args) -> int:
    bus = await _open(args)
    try:
        await asyncio.sleep(0.2)
        st = await bus.query(T.STATE, timeout=args.timeout)
        # the rejection counts (per source and kind) ride along in --json; absent from an older daemon
        stats = await bus.query(T.STATS, timeout=args.timeout) if (st is not None and args.json) else None
    finally:
        await bus.close()
    if st is None:
        _say(f"navctl: no {T.STATE.name} from robot {args.robot} at {args.connect}", file=sys.stderr)
        return 1
    if args.json:
        import msgspec
        out = msgspec.to_builtins(st)
        if stats is not None:
            out["stats"] = {"rejected": stats.rejected, "clock_rebases": stats.clock_rebases}
        _say(msgspec.json.encode(out).decode())
    else:
        _say(_fmt_state(st))
    return 0


async def _watch(args) -> int:
    bus = await _open(args)
    try:
        sub = bus.subscribe(T.STATE, latest_only=False)
        end = time.monotonic() + args.duration
        n = 0
        while time.monotonic() < end and (args.count <= 0 or n < args.count):
            try:
                st = await sub.next(timeout=max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            _say(_fmt_state(st), flush=True)
            n += 1
    finally:
        await bus.close()
    return 0


def _writable(out: str) -> str | None:
    """Why `out` cannot be written (one line), or None."""
    import os
    from pathlib import Path
    p = Path(out)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        return f"cannot write {out}: the folder {folder} does not exist"
    if p.is_dir():
        return f"cannot write {out}: it is a folder"
    if not os.access(folder, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        return f"cannot write {out}: permission denied"
    if p.suffix.lower() not in (".png", ".yaml", ".yml"):
        return f"cannot write {out}: give a .png picture or a .yaml map (map_server YAML + PGM)"
    return None
async def _fleet(args) -> int:
    """Every robot alive on the network (its liveliness tokens), with state, goal and position:
    refreshed each --period seconds (live), or once with --once / --json."""
    bus = await _open(args)
    alive: dict[str, set[str]] = {}
    statuses: dict[str, m.FleetStatus] = {}
    prefix = f"{T.PREFIX}/"

    def on_token(sample) -> None:          # zenoh thread
        parts = str(sample.key_expr)[len(prefix):].split("/")
        if len(parts) < 3 or parts[1] != "alive":
            return
        robot, node = parts[0], "/".join(parts[2:])
        up = sample.kind == zenoh.SampleKind.PUT
        bus.loop.call_soon_threadsafe(lambda: (alive.setdefault(robot, set()).add(node) if up
                                               else alive.get(robot, set()).discard(node)))

    try:
        tokens = bus.session.liveliness().declare_subscriber(T.alive_all(), on_token, history=True)
        fleet = bus.subscribe(T.FLEET, robot="*", latest_only=False)
        end = time.monotonic() + args.duration
        once = args.once or args.json
        await asyncio.sleep(min(1.0, args.period))
        while True:
            for st in fleet.drain():
                statuses[st.robot] = st
            robots = sorted(r for r, nodes in alive.items() if nodes and r != "sim")
            rows = []
            for r in robots:
                try:
                    st = await bus.query(T.STATE, timeout=args.timeout, robot=r)
                except DecodeError:              # one robot's unreadable answer: the others still listed
                    st = None
                fs = statuses.get(r)
                rows.append(_fleet_row(r, sorted(alive.get(r, ())), st, fs))
            if args.json:
                import msgspec
                _say(msgspec.json.encode(rows).decode())
            else:
                if not once:
                    sys.stdout.write("\x1b[2J\x1b[H")          # clear the screen: navctl's own escape
                    _say(f"{time.strftime('%H:%M:%S')}  {len(rows)} robot(s) at {args.connect}")
                _say(f"{'robot':<10} {'state':<16} {'goal':<14} {'x':>7} {'y':>7} {'th_deg':>6}  {'remaining':>9}  note")
                for row in rows:
                    _say(f"{row['robot']:<10} {row['state'] or '-':<16} {row['goal'] or '-':<14} "
                          f"{_num(row['x'])} {_num(row['y'])} {_num(row['theta_deg'], 6, 0)}  "
                          f"{_num(row['distance_remaining'], 9)}  {row['note']}", flush=True)
                if not rows:
                    _say("(no robot alive)", flush=True)
            if once or time.monotonic() >= end:
                break
            await asyncio.sleep(args.period)
        tokens.undeclare()
    finally:
        await bus.close()
    return 0


def _num(v, width: int = 7, digits: int = 2) -> str:
    return f"{v:{width}.{digits}f}" if isinstance(v, (int, float)) and math.isfinite(v) else f"{'-':>{width}}"


def _fleet_row(robot: str, nodes: list[str], st: m.State | None, fs: m.FleetStatus | None) -> dict:
    note = []
    if st is not None and st.outcome:
        note.append(f"last: {st.outcome}")
    if fs is not None and fs.waiting:
        note.append(f"giving way to {fs.waiting_for}")
    if st is not None and st.estop:
        note.append("ESTOP")
    if st is not None and st.fault:
        note.append(f"fault: {st.fault}")
    if st is None:
        note.append("no state answer")
    x = st.x if st is not None and st.x is not None else (fs.x if fs is not None else None)
    y = st.y if st is not None and st.y is not None else (fs.y if fs is not None else None)
    th = st.theta if st is not None and st.theta is not None else (fs.theta if fs is not None else None)
    return {"robot": robot, "nodes": nodes, "state": st.state if st is not None else None,
            "goal": st.goal_id if st is not None else None,
            "goal_xy": list(fs.goal) if fs is not None and fs.goal is not None else None,
            "x": x, "y": y, "theta_deg": math.degrees(th) if th is not None else None,
            "distance_remaining": st.distance_remaining if st is not None else None,
            "outcome": st.outcome if st is not None else None,
            "waiting_for": fs.waiting_for if fs is not None and fs.waiting else None,
            "note": ", ".join(note)}


async def _map(args) -> int:
    from pathlib import Path
    from navd import mapimage
    out = args.out or "map.png"
    why = _writable(out)
    if why is not None:
        _say(f"navctl: {why}", file=sys.stderr)
        return 1
    bus = await _open(args)
    try:
        await asyncio.sleep(0.2)
        snap = await bus.query(T.MAP, timeout=args.timeout)
        st = await bus.query(T.STATE, timeout=args.timeout) if snap is not None else None
        path = await bus.query(T.PATH, timeout=args.timeout) if snap is not None else None
    finally:
        await bus.close()
    if snap is None:
        _say(f"navctl: no {T.MAP.name} from robot {args.robot} at {args.connect}", file=sys.stderr)
        return 1
    try:
        if out.lower().endswith((".yaml", ".yml")):
            from navd.grid import save_map_yaml
            written = f"{out} + {Path(out).with_suffix('.pgm').name}"
            save_map_yaml(mapimage.to_grid(snap), out)
        else:
            pose = (st.x, st.y, st.theta) if st is not None and st.x is not None else None
            points = None
            if path is not None and (st is None or st.goal_id is None or path.goal_id == st.goal_id):
                points = path.points or path.waypoints
            title = f"robot {args.robot}" + (f", goal {st.goal_id} ({st.state})" if st is not None and st.goal_id else "")
            mapimage.render(snap, pose=pose, path=points, target=st.target if st is not None else None,
                            title=title).save(out)
            written = out
    except (OSError, ValueError) as exc:
        _say(f"navctl: cannot write {out}: {getattr(exc, 'strerror', None) or exc}", file=sys.stderr)
        return 1
    where = "" if args.out else f" (no --out given: {Path(out).resolve()})"
    _say(f"map {snap.width}x{snap.height} at {snap.resolution} m, {snap.objects} object cells -> {written}{where}")
    return 0


def _number(what: str, ok, want: str):
    """An argparse type: a float for which ok(v) holds (nan and inf never do), else the reason."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number{what}: {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"{want}, got {text!r}")
        return v
    return parse


# nan or inf would wait for ever or not at all, aim nowhere, or turn to nothing
_seconds = _number(" of seconds", lambda v: 0 < v <= 1e6, "a number of seconds in (0, 1e6]")
_metres = _number(" of metres", lambda v: abs(v) <= m.WORLD_BOUND,
                  f"a number of metres in [-{m.WORLD_BOUND:g}, {m.WORLD_BOUND:g}]")
_finite = _number("", lambda v: True, "a finite number")
# a redraw at least 0.1 s apart: 0 (or nan) would redraw in a busy loop
_period = _number(" of seconds", lambda v: 0.1 <= v <= 1e6, "a number of seconds in [0.1, 1e6]")
_offset = _number(" of seconds", lambda v: 0 <= v <= 1e9, "a number of seconds in [0, 1e9]")
_pace = _number("", lambda v: 0 <= v <= 1e6, "a number in [0, 1e6] (0: as fast as they go)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navctl", description="operate a navd robot over zenoh")
    p.add_argument("--version", action="version", version=f"navctl {package_version()}")
    p.add_argument("--robot", default="r1")
    p.add_argument("--connect", default=DEFAULT_CONNECT, help=f"zenoh endpoint of the daemon ({DEFAULT_CONNECT})")
    p.add_argument("--connect-timeout", type=_seconds, default=3.0, help="seconds to wait for the daemon")
    p.add_argument("--tls-ca", help="CA certificate, for a tls/ endpoint")
    p.add_argument("--tls-cert", help="client certificate, when the daemon requires mTLS")
    p.add_argument("--tls-key", help="the client certificate's key")
    p.add_argument("--user", help="user name, when the daemon requires a login ([bus.auth])")
    p.add_argument("--password-file", help="file whose first line is that user's password")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("goal", help="send a goal (metres, map frame)")
    g.add_argument("x", type=_metres)
    g.add_argument("y", type=_metres)
    g.add_argument("--theta", type=_finite, help="final heading (rad)")
    g.add_argument("--tolerance", type=_finite, help="metres")
    g.add_argument("--id", help="goal id (default: a fresh one)")
    g.add_argument("--wait", action="store_true",
                   help="wait for the goal's result: exit 0 reached, 3 cancelled/preempted, 1 any other end, "
                        "130 on Ctrl-C (which cancels the goal unless --detach)")
    g.add_argument("--detach", action="store_true", help="with --wait: Ctrl-C leaves the goal running")
    g.add_argument("--timeout", type=_seconds, default=600.0, help="with --wait: give up after this many seconds (exit 1)")
    g.add_argument("-v", "--verbose", action="store_true")
    c = sub.add_parser("cancel", help="cancel the active goal (or --id); exit 1 when nothing matched")
    c.add_argument("--id")
    c.add_argument("--timeout", type=_seconds, default=3.0, help="seconds to wait for the daemon's answer")
    e = sub.add_parser("estop", help="engage the emergency stop (or --release)")
    e.add_argument("--release", action="store_true")
    e.add_argument("--timeout", type=_seconds, default=3.0, help="seconds to wait for the daemon's confirmation")
    s = sub.add_parser("status", help="one line of state (or --json)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--timeout", type=_seconds, default=2.0)
    w = sub.add_parser("watch", help="print state messages as they come")
    w.add_argument("--count", type=int, default=0, help="stop after this many (0 = no limit)")
    w.add_argument("--duration", type=_seconds, default=3600.0, help="stop after this many seconds")
    mp = sub.add_parser("map", help="save the learned map snapshot (.png or .yaml)")
    mp.add_argument("--out", help="a .png picture (legend, robot, path, objects) or a .yaml map_server map "
                                   "(unknown kept as 205); default ./map.png")
    mp.add_argument("--timeout", type=_seconds, default=3.0)
    _add_foxglove_parsers(sub)
    fl = sub.add_parser("fleet", help="the robots alive on the network: state, goal, position (live)")
    fl.add_argument("--once", action="store_true", help="print the table once and exit")
    fl.add_argument("--json", action="store_true", help="one JSON list of robots, once")
    fl.add_argument("--period", type=_period, default=1.0, help="seconds between refreshes (at least 0.1)")
    fl.add_argument("--duration", type=_seconds, default=3600.0, help="stop after this many seconds")
    fl.add_argument("--timeout", type=_seconds, default=1.0, help="seconds to wait for each robot's state")
    for sp in sub.choices.values():      # --robot after the command too (navctl goal 1 2 --robot r2)
        sp.add_argument("--robot", default=argparse.SUPPRESS, help="the robot's name (default r1)")
    return p


# -- Foxglove live view, MCAP recording and replay (navd/foxglove_bridge.py) -------------------------


def _add_foxglove_parsers(sub) -> None:
    fx = sub.add_parser("foxglove", help="a Foxglove WebSocket server showing the robot live")
    fx.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1)")
    fx.add_argument("--port", type=int, default=8765, help="port (8765; 0 = any free one)")
    g = fx.add_mutually_exclusive_group()
    # Off by default: any web page open in the operator's browser may open a WebSocket to 127.0.0.1,
    # so a server that took goals unasked would let it drive the robot.
    g.add_argument("--goals", action="store_true", help="take goals from Foxglove clients (off by default)")
    g.add_argument("--read-only", action="store_true", help="no goals from Foxglove (the default)")
    fx.add_argument("--duration", type=_seconds, default=0.0, help="stop after this many seconds (0 = on Ctrl-C)")
    rc = sub.add_parser("record", help="record the robot's topics and the Foxglove channels to an MCAP file")
    rc.add_argument("--out", required=True, help="the .mcap file to write")
    rc.add_argument("--duration", type=_seconds, default=0.0, help="seconds to record (0 = until Ctrl-C)")
    rc.add_argument("--force", action="store_true", help="overwrite an existing file")
    rp = sub.add_parser("replay", help="publish a recording's sensor topics (scan, odom) to the robot again")
    rp.add_argument("file", help="an MCAP file from navctl record or navd-sim scenario --record")
    rp.add_argument("--speed", type=_pace, default=1.0, help="x the recorded pace (0 = as fast as possible)")
    rp.add_argument("--with-goals", action="store_true", help="also the recorded goals")
    rp.add_argument("--start", type=_offset, default=0.0, help="skip the first S seconds")
    rp.add_argument("--end", type=_offset, default=float("inf"), help="stop at S seconds (default: the end)")


async def _until_stopped(duration: float) -> None:
    import signal
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    # SIGHUP too: a recorder in a terminal that closes (an ssh session that drops) ends its file
    # properly instead of dying with the last chunk unwritten
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        await asyncio.wait_for(stop.wait(), timeout=duration if duration > 0 else None)
    except TimeoutError:
        pass


async def _foxglove(args) -> int:
    from navd import foxglove_bridge as FB
    if not 0 <= args.port <= 65535:
        _say(f"navctl foxglove: --port {args.port} is not a port", file=sys.stderr)
        return 2
    bus = await _open(args)
    stop = asyncio.Event()
    try:
        server = asyncio.create_task(FB.serve(bus, args.robot, args.host, args.port,
                                              allow_goals=args.goals, stop=stop))
        waiter = asyncio.create_task(_until_stopped(args.duration))
        done, _ = await asyncio.wait({server, waiter}, return_when=asyncio.FIRST_COMPLETED)
        stop.set()
        await server
        return 0
    except (RuntimeError, OSError) as exc:          # the port is taken, the host is not ours
        _say(f"navctl foxglove: cannot serve on {args.host}:{args.port} ({exc})", file=sys.stderr)
        return 1
    finally:
        await bus.close()


async def _record(args) -> int:
    from pathlib import Path
    from navd import foxglove_bridge as FB
    why = FB.check_out_path(args.out)
    if why is None and Path(args.out).exists() and not args.force:
        why = f"{args.out} exists (--force overwrites it)"
    if why:
        _say(f"navctl record: {why}", file=sys.stderr)
        return 2
    bus = await _open(args)
    try:
        rec = FB.Recorder(bus.session, args.robot, args.out, overwrite=args.force)
        _say(f"navctl record: robot {args.robot} -> {args.out}" + (f" for {args.duration:g} s" if args.duration
                                                                     else " until Ctrl-C"), flush=True)
        await _until_stopped(args.duration)
        rec.close()
        n = sum(rec.tap.counts.values())
        _say(f"navctl record: {n} messages, {Path(args.out).stat().st_size / 1e6:.2f} MB -> {args.out}"
              + (f" ({rec.tap.dropped} dropped: the recorder fell behind)" if rec.tap.dropped else ""))
        return 0 if n else 1
    finally:
        await bus.close()


async def _replay(args) -> int:
    from pathlib import Path
    from navd import foxglove_bridge as FB
    if not Path(args.file).is_file():
        _say(f"navctl replay: no file {args.file}", file=sys.stderr)
        return 2
    names = FB.SENSOR_TOPICS + (("goal",) if args.with_goals else ())
    try:
        msgs, cut = FB.read_recording(args.file, names)
    except Exception as exc:        # not an MCAP file
        _say(f"navctl replay: {args.file}: not a readable MCAP recording ({type(exc).__name__}: {exc})",
              file=sys.stderr)
        return 1
    if cut is not None:             # a recorder that was killed: what it wrote whole is still there
        _say(f"navctl replay: {args.file}: the recording was {cut}; replaying the {len(msgs)} messages "
             f"before it", file=sys.stderr)
    if not msgs:
        _say(f"navctl replay: {args.file}: no recorded navd topics {', '.join(names)} (not a navd recording?)",
              file=sys.stderr)
        return 1
    bus = await _open(args)
    try:
        await asyncio.sleep(0.3)        # let the subscription routes settle
        fig = await FB.replay(bus, args.robot, args.file, args.speed, names, args.start, args.end, msgs=msgs)
        await asyncio.sleep(0.1)
    finally:
        await bus.close()
    _say(f"navctl replay: {fig['sent']} messages ({', '.join(names)}) of {fig['recorded_s']:.1f} s recorded "
          f"in {fig['wall_s']:.1f} s" + (f"; {fig['refused']} refused" if fig["refused"] else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    why = T.robot_name_problem(getattr(args, "robot", "r1"))
    if why is not None:
        _say(f"navctl: --robot {args.robot!r}: a robot's name is {why}", file=sys.stderr)
        return 2
    try:
        return _dispatch(args)
    except CredentialError as exc:
        _say(f"navctl: {exc}", file=sys.stderr)
        return 2
    except DecodeError as exc:       # a reply nobody could read (a foreign or forged queryable)
        _say(f"navctl: {exc.detail}", file=sys.stderr)
        return 1
    except zenoh.ZError:
        _say(f"navctl: cannot reach robot {args.robot}: "
              f"{refusal(args.connect, args.user, bool(args.tls_ca))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _dispatch(args) -> int:
    if args.cmd == "goal":
        return asyncio.run(_goal(args))
    if args.cmd == "cancel":
        return asyncio.run(_cancel(args))
    if args.cmd == "estop":
        return asyncio.run(_estop(args))
    if args.cmd == "status":
        return asyncio.run(_status(args))
    if args.cmd == "watch":
        return asyncio.run(_watch(args))
    if args.cmd in ("foxglove", "record", "replay"):
        return asyncio.run({"foxglove": _foxglove, "record": _record, "replay": _replay}[args.cmd](args))
    if args.cmd == "fleet":
        return asyncio.run(_fleet(args))
    return asyncio.run(_map(args))


if __name__ == "__main__":
    sys.exit(main())
