"""`tract serve`: the live dashboard (FastAPI on --port, viser on --viser-port, loopback by default)."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.loops import FRICTIONS, VARIANTS, Catalog, control_loop_factory, read_arch
from app.session import RunConfig, SessionConfig, Speed
from app.stack import ServeConfig, Stack
from app.teleop import TeleopAppConfig
from tract_core.errors import UsageError
from tract_core.world import parse_scene


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="interface of both servers (default: loopback)")
    parser.add_argument("--port", type=int, default=8000, help="FastAPI dashboard port")
    parser.add_argument("--viser-port", type=int, default=8080, help="viser 3-D view port")
    parser.add_argument("--variant", choices=VARIANTS, default="TF")
    parser.add_argument("--checkpoint", type=Path, help="policy checkpoint directory (default: shipped)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--friction", choices=FRICTIONS, default="nominal")
    parser.add_argument("--scene", default="fixed", help="default holder pose of runs: fixed or randomized")
    parser.add_argument("--speed", choices=[s.value for s in Speed], default=Speed.REALTIME.value)
    parser.add_argument("--recordings", type=Path, default=Path("recordings"), help="where runs write .rrd")
    parser.add_argument(
        "--results", type=Path, default=Path("results"), help="where `tract eval` wrote results"
    )
    parser.add_argument(
        "--datasets", type=Path, default=Path("data"), help="where teleop saves datasets (default: data/)"
    )
    parser.add_argument(
        "--review-unblinded", action="store_true", help="review page shows variants and telemetry at once"
    )
    parser.add_argument("--no-record", action="store_true", help="do not write .rrd recordings")
    parser.add_argument("--no-autostart", action="store_true", help="wait for a start request")


def run(args: argparse.Namespace) -> int:
    for flag, port in (("--port", args.port), ("--viser-port", args.viser_port)):
        if not 1 <= port <= 65535:
            raise UsageError(f"{flag} must be in 1..65535, got {port}")
    if args.port == args.viser_port:
        raise UsageError("--port and --viser-port must differ")
    scene = parse_scene(args.scene)
    named = {}
    if args.checkpoint is not None:
        if not (args.checkpoint / "config.json").is_file():
            raise UsageError(f"{args.checkpoint} is not a policy checkpoint (no config.json)")
        read_arch(args.checkpoint)  # a config.json that names no policy is refused here, in one line
        named[args.checkpoint.name] = args.checkpoint
    catalog = Catalog(named=named)
    config = ServeConfig(
        host=args.host,
        port=args.port,
        viser_port=args.viser_port,
        run=RunConfig(args.variant, next(iter(named), None), args.seed, args.friction, scene),
        autostart=not args.no_autostart,
        speed=Speed(args.speed),
        results=args.results,
        session=SessionConfig(recordings=args.recordings, record=not args.no_record),
        teleop=TeleopAppConfig(datasets=args.datasets),
        review_blinded=not args.review_unblinded,
    )
    stack = Stack(config, control_loop_factory(catalog), catalog)
    try:
        if config.autostart:
            stack.autostart()
        st = stack.session.status
        print(f"tract serve: dashboard {stack.url}  (viser http://{args.host}:{args.viser_port})")
        waiting = " (starts when the first page connects)" if config.autostart else ""
        print(f"tract serve: {st.state} {st.run.variant}{waiting}")
        stack.serve()
    finally:
        stack.close()
    return 0
