"""`navd-sim`: the simulated-driver service and the scenario runner."""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from navd.grid import MapError


def cmd_serve(args) -> int:
    from navd.bus import Bus
    from services.sim import scenario as S
    from services.sim.service import SimService, WorldSpec, build_world
    from services.sim.world import LaserSpec, OdomNoise
    from navd.cli import setup_logging
    setup_logging("INFO")            # journald priorities under systemd
    try:
        sc = S.load_scenario(args.file)
        if not isinstance(sc, S.Scenario):
            raise S.ScenarioError(f"{args.file} is a fleet scenario ([[robots]]): run it with navd-sim scenario")
        sc = S.apply_flags(sc, args)
        g = S.load_world(sc)
    except (S.ScenarioError, MapError) as exc:
        print(f"navd-sim serve: {exc}", file=sys.stderr)
        return 2

    from navd.bus import CredentialError, client_auth, merge_config, refusal
    try:
        extra = merge_config(_tls_extra(args), client_auth(args.user, args.password_file))
    except CredentialError as exc:
        print(f"navd-sim serve: {exc}", file=sys.stderr)
        return 2

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        world = build_world(WorldSpec(occupied=g.occupied(), resolution=g.resolution, origin=g.origin,
                                      start=tuple(sc.start), walkers=sc.walkers, people=tuple(sc.people),
                                      boxes=tuple(sc.boxes), seed=sc.seed, laser=LaserSpec(**sc.laser),
                                      odom_noise=OdomNoise(**sc.odom), walker_speed=sc.walker_speed,
                                      robot=S.robot_spec(sc)))
        bus = await Bus.open(args.robot, mode="client" if args.connect else "peer",
                             connect=args.connect or [], listen=args.listen or [], extra=extra)
        sim = SimService(bus, world, robot=args.robot, scan_period=sc.scan_period, lockstep=not args.realtime,
                         speedup=args.speed_up, range_max=S.world_laser_max(sc))
        logging.getLogger("navd.sim").info("simulating %s for robot %s (%s)", sc.name, args.robot,
                                           "real time x %g" % args.speed_up if args.realtime else "lockstep")
        try:
            await sim.run(stop=stop, time_limit=args.time_limit if args.time_limit else float("inf"))
        finally:
            await bus.close()
        return 0

    import zenoh
    try:
        return asyncio.run(main())
    except zenoh.ZError as exc:
        if args.connect:
            print(f"navd-sim serve: {refusal(args.connect[0], args.user, bool(args.tls_ca))}", file=sys.stderr)
        else:
            print(f"navd-sim serve: cannot listen at {', '.join(args.listen or [])} "
                  f"({str(exc).split(' at ')[0]})", file=sys.stderr)
        return 1


def _tls_extra(args) -> dict:
    if not args.tls_ca:
        return {}
    tls = {"root_ca_certificate": args.tls_ca}
    if args.tls_cert:
        tls.update(enable_mtls=True, connect_certificate=args.tls_cert, connect_private_key=args.tls_key)
    return {"transport": {"link": {"tls": tls}}}


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", help="scenario TOML (configs/scenarios/...); default: the demo world")
    p.add_argument("--world", help="true environment: map_server YAML or PNG")
    p.add_argument("--world-resolution", type=float, dest="world_resolution",
                   help="metres per pixel when --world is a plain PNG/PGM")
    p.add_argument("--map", help="the robot's prior map (YAML)")
    p.add_argument("--empty-map", action="store_true", help="the robot starts with an empty map")
    p.add_argument("--start", help="X,Y,THETA")
    p.add_argument("--goal", help="X,Y")
    p.add_argument("--walkers", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--speed", type=float, help="cruise speed (m/s)")
    p.add_argument("--time-limit", type=float, dest="time_limit", help="simulated seconds")
    p.add_argument("--devices", choices=("topics", "serial"), help="topic-level sim, or real drivers over ptys")
    p.add_argument("--realtime", action="store_true", help="pace with the wall clock instead of lockstep")
    p.add_argument("--speed-up", type=float, default=1.0, dest="speed_up", help="real time x this factor")


def build_parser() -> argparse.ArgumentParser:
    from navd.cli import package_version
    p = argparse.ArgumentParser(prog="navd-sim", description="navd's simulated-driver service")
    p.add_argument("--version", action="version", version=f"navd-sim {package_version()}")
    sub = p.add_subparsers(dest="cmd", required=True)
    sc = sub.add_parser("scenario", help="run one scenario end to end and print its outcome")
    _common(sc)
    sc.add_argument("--png", help="write a picture of the run here")
    sc.add_argument("--json", action="store_true", help="print one JSON object")
    sc.add_argument("--daemon-log", metavar="FILE", help="keep the daemon's log here (else it goes with the run's temp dir)")
    sc.add_argument("--record", metavar="FILE.mcap", help="record every topic and the Foxglove channels (simulated time)")
    sc.add_argument("--keep", metavar="DIR", help="keep the run's files here: the daemon's log and config, its state, "
                                                  "the picture (run.png), result.json and whatever else the run wrote")
    b = sub.add_parser("bench", help="the navigation benchmark: generated office worlds, the BARN "
                                                 "worlds, or runs in real floorplans")
    b.add_argument("suite", choices=("office", "barn", "floorplan"))
    b.add_argument("--jobs", type=int, default=1, help="runs in parallel (worker processes)")
    g = b.add_mutually_exclusive_group()
    g.add_argument("--runs", type=int, help="office, floorplan: number of generated runs (default 100); barn: the "
                                              "first N worlds")
    g.add_argument("--worlds", help="barn: train (default; indices not a multiple of 6), test (0, 6, ..., 294), "
                                    "all, or a list such as 1,2,10-20 or 1-295:6 (every sixth)")
    b.add_argument("--seed", type=int, default=0, help="office and floorplan runs are generated from this seed")
    b.add_argument("--out", help="folder for summary.json and failure pictures (default out/bench-SUITE)")
    b.add_argument("--robot", choices=("paper", "mid", "fast"), default="paper",
                   help="paper: the Pioneer at 0.3 m/s; mid: radius 0.22, 1 m/s, cruise 0.7 m/s, safety 0.05; "
                        "fast: radius 0.33, 2 m/s, cruise 1.5 m/s, safety 0.03")
    b.add_argument("--controller", choices=("dwa", "fuzzy"),
                   help="the local controller (default: the daemon's, dwa); fuzzy = the paper's avoider")
    b.add_argument("--time-limit", type=float, dest="time_limit", help="simulated seconds per run (override)")
    b.add_argument("--plans", help="floorplan: the plans a run's seed picks among, a comma list (default all; "
                                   "cave,autolab,hospital_section,uoa_robotics_lab,willow,turtlebot3 gives the "
                                   "runs of the six plans before fr079 and intel came)")
    b.add_argument("--noise", action="store_true", help="real sensors: laser range noise (1 cm) and dropout, drifting "
                                                        "odometry; the localiser on where there is a prior map")
    b.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    b.add_argument("--quiet", action="store_true", help="no progress line per run")
    sv = sub.add_parser("serve", help="simulate a robot on the bus (odom, scan; obeys cmd_vel)")
    _common(sv)
    sv.add_argument("--robot", default="r1")
    sv.add_argument("--connect", action="append", help="zenoh endpoint of the daemon (tcp/127.0.0.1:7447)")
    sv.add_argument("--listen", action="append", help="listen here instead of connecting (not with the "
                    "daemon's [bus.acl] on: the ACL holds only for traffic that crosses the daemon)")
    sv.add_argument("--user", help="user name, when the daemon requires a login ([bus.auth]; a devices role)")
    sv.add_argument("--password-file", help="file whose first line is that user's password")
    sv.add_argument("--tls-ca", help="CA certificate, for a tls/ endpoint")
    sv.add_argument("--tls-cert", help="client certificate, when the daemon requires mTLS")
    sv.add_argument("--tls-key", help="the client certificate's key")
    return p


def main(argv: list[str] | None = None) -> int:
    from navd.cli import join_negative_values
    argv = join_negative_values(list(sys.argv[1:] if argv is None else argv), ("--start", "--goal"))
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.cmd == "scenario":
        from services.sim.scenario import main_scenario
        return main_scenario(args)
    if args.cmd == "bench":
        from services.sim.bench import main_bench
        return main_bench(args)
    return cmd_serve(args)


if __name__ == "__main__":
    sys.exit(main())
