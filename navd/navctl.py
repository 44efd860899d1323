"""`navctl`: the operator's command line against a running daemon, anywhere on the zenoh network."""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
import uuid

import numpy as np
import zenoh

from navd import messages as m
from navd import topics as T
from navd.bus import Bus

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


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
    return await Bus.open(args.robot, mode="client", connect=[args.connect], extra=extra)


async def _goal(args) -> int:
    gid = args.id or f"op-{uuid.uuid4().hex[:8]}"
    goal = m.Goal(id=gid, x=args.x, y=args.y, theta=args.theta, tolerance=args.tolerance)
    try:
        goal.validate()
    except ValueError as exc:
        print(f"navctl: {exc}", file=sys.stderr)
        return 2
    bus = await _open(args)
    try:
        states = bus.subscribe(T.STATE, latest_only=False)
        errors = bus.subscribe(T.ERRORS)
        await asyncio.sleep(0.3)
        bus.publish(T.GOAL, goal)
        deadline = time.monotonic() + (args.timeout if args.wait else 10.0)
        accepted = False
        while time.monotonic() < deadline:
            for e in errors.drain():
                if e.goal_id == gid:
                    print(f"goal {gid} refused: {e.detail}", file=sys.stderr)
                    return 1
            for st in states.drain():
                if st.goal_id != gid:
                    continue
                if st.outcome is not None:
                    print(f"goal {gid}: {st.outcome}" + (f" ({st.reason})" if st.reason else ""))
                    return 0 if st.outcome == "reached" else 1
                if not accepted and st.state in ("follow_path", "avoid_obstacles"):
                    accepted = True
                    print(f"goal {gid} accepted: {_fmt_state(st)}")
                    if not args.wait:
                        return 0
                elif args.wait and args.verbose:
                    print(_fmt_state(st))
            await asyncio.sleep(0.05)
        print(f"navctl: no answer for goal {gid} within the time limit" if not accepted
              else f"goal {gid}: still under way", file=sys.stderr)
        return 1 if not accepted else 0
    finally:
        await bus.close()


async def _publish(args, topic, msg) -> int:
    bus = await _open(args)
    try:
        await asyncio.sleep(0.3)        # let the subscription routes settle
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
        print(f"navctl: no {topic.name} from robot {args.robot} at {args.connect}", file=sys.stderr)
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
        print(f"navctl: no {T.STATE.name} from robot {args.robot} at {args.connect}", file=sys.stderr)
        return 1
    if args.json:
        import msgspec
        out = msgspec.to_builtins(st)
        if stats is not None:
            out["stats"] = {"rejected": stats.rejected, "clock_rebases": stats.clock_rebases}
        print(msgspec.json.encode(out).decode())
    else:
        print(_fmt_state(st))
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
            print(_fmt_state(st), flush=True)
            n += 1
    finally:
        await bus.close()
    return 0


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
                st = await bus.query(T.STATE, timeout=args.timeout, robot=r)
                fs = statuses.get(r)
                rows.append(_fleet_row(r, sorted(alive.get(r, ())), st, fs))
            if args.json:
                import msgspec
                print(msgspec.json.encode(rows).decode())
            else:
                if not once:
                    print(f"\x1b[2J\x1b[H{time.strftime('%H:%M:%S')}  {len(rows)} robot(s) at {args.connect}")
                print(f"{'robot':<10} {'state':<16} {'goal':<14} {'x':>7} {'y':>7} {'th_deg':>6}  {'remaining':>9}  note")
                for row in rows:
                    print(f"{row['robot']:<10} {row['state'] or '-':<16} {row['goal'] or '-':<14} "
                          f"{_num(row['x'])} {_num(row['y'])} {_num(row['theta_deg'], 6, 0)}  "
                          f"{_num(row['distance_remaining'], 9)}  {row['note']}", flush=True)
                if not rows:
                    print("(no robot alive)", flush=True)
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


PALETTE = np.array([[255, 255, 255], [0, 0, 0], [200, 210, 235], [210, 40, 40], [250, 200, 200], [240, 150, 40]],
                   dtype=np.uint8)


async def _map(args) -> int:
    snap = await _ask(args, T.MAP)
    if snap is None:
        return 1
    layers = np.frombuffer(snap.layers, dtype=np.uint8).reshape(snap.height, snap.width)
    if args.out.endswith((".yaml", ".yml")):
        from navd.grid import FREE, OCCUPIED, Grid, save_map_yaml
        data = np.where((layers == 1) | (layers == 3) | (layers == 5), OCCUPIED, FREE).astype(np.int8)
        save_map_yaml(Grid(data, snap.resolution, (snap.origin_x, snap.origin_y)), args.out)
    else:
        from PIL import Image
        Image.fromarray(np.ascontiguousarray(PALETTE[np.clip(layers, 0, 5)][::-1])).save(args.out)
    print(f"map {snap.width}x{snap.height} at {snap.resolution} m, {snap.objects} object cells -> {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navctl", description="operate a navd robot over zenoh")
    p.add_argument("--robot", default="r1")
    p.add_argument("--connect", default=DEFAULT_CONNECT, help=f"zenoh endpoint of the daemon ({DEFAULT_CONNECT})")
    p.add_argument("--connect-timeout", type=float, default=3.0, help="seconds to wait for the daemon")
    p.add_argument("--tls-ca", help="CA certificate, for a tls/ endpoint")
    p.add_argument("--tls-cert", help="client certificate, when the daemon requires mTLS")
    p.add_argument("--tls-key", help="the client certificate's key")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("goal", help="send a goal (metres, map frame)")
    g.add_argument("x", type=float)
    g.add_argument("y", type=float)
    g.add_argument("--theta", type=float, help="final heading (rad)")
    g.add_argument("--tolerance", type=float, help="metres")
    g.add_argument("--id", help="goal id (default: a fresh one)")
    g.add_argument("--wait", action="store_true", help="wait for the outcome")
    g.add_argument("--timeout", type=float, default=600.0, help="with --wait: give up after this many seconds")
    g.add_argument("-v", "--verbose", action="store_true")
    c = sub.add_parser("cancel", help="cancel the active goal (or --id)")
    c.add_argument("--id")
    e = sub.add_parser("estop", help="engage the emergency stop (or --release)")
    e.add_argument("--release", action="store_true")
    s = sub.add_parser("status", help="one line of state (or --json)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--timeout", type=float, default=2.0)
    w = sub.add_parser("watch", help="print state messages as they come")
    w.add_argument("--count", type=int, default=0, help="stop after this many (0 = no limit)")
    w.add_argument("--duration", type=float, default=3600.0, help="stop after this many seconds")
    mp = sub.add_parser("map", help="save the learned map snapshot (.png or .yaml)")
    mp.add_argument("--out", default="map.png")
    mp.add_argument("--timeout", type=float, default=3.0)
    fl = sub.add_parser("fleet", help="the robots alive on the network: state, goal, position (live)")
    fl.add_argument("--once", action="store_true", help="print the table once and exit")
    fl.add_argument("--json", action="store_true", help="one JSON list of robots, once")
    fl.add_argument("--period", type=float, default=1.0, help="seconds between refreshes")
    fl.add_argument("--duration", type=float, default=3600.0, help="stop after this many seconds")
    fl.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for each robot's state")
    for sp in sub.choices.values():      # --robot after the command too (navctl goal 1 2 --robot r2)
        sp.add_argument("--robot", default=argparse.SUPPRESS, help="the robot's name (default r1)")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        return _dispatch(args)
    except zenoh.ZError as exc:
        print(f"navctl: cannot reach robot {args.robot} at {args.connect} ({str(exc).split(' at ')[0]}); "
              "is the daemon running and listening there?", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _dispatch(args) -> int:
    if args.cmd == "goal":
        return asyncio.run(_goal(args))
    if args.cmd == "cancel":
        return asyncio.run(_publish(args, T.CANCEL, m.Cancel(id=args.id)))
    if args.cmd == "estop":
        return asyncio.run(_publish(args, T.ESTOP, m.Estop(engage=not args.release)))
    if args.cmd == "status":
        return asyncio.run(_status(args))
    if args.cmd == "watch":
        return asyncio.run(_watch(args))
    if args.cmd == "fleet":
        return asyncio.run(_fleet(args))
    return asyncio.run(_map(args))


if __name__ == "__main__":
    sys.exit(main())
