"""`platformd console`: serve the live console page of a config's job (attach, or start one after confirmation)."""
from __future__ import annotations

import re
import secrets
import sys

from controller.commands.common import add_config_argument, config_from_args
from rig.errors import UserError

TOKEN_PATTERN = re.compile(r"^[A-Za-z0-9._~-]{8,200}$")


def add_arguments(parser) -> None:
    add_config_argument(parser)
    parser.add_argument("--listen", default="127.0.0.1", metavar="ADDR",
                        help="address to serve on (default 127.0.0.1; any other address needs the token to read too)")
    parser.add_argument("--port", type=_port, default=8600, metavar="N", help="TCP port (default 8600; 0 = any free port)")
    parser.add_argument("--token", metavar="T", help="the access token (default: a new random one, printed in the URL)")
    parser.add_argument("--plotjuggler", metavar="HOST:PORT",
                        help="also stream every row as one JSON object per UDP datagram to HOST:PORT (default off); "
                             "in PlotJuggler: Streaming > UDP Server, that port, message protocol JSON, timestamp field 't'")


def _port(text: str) -> int:
    import argparse

    if not text.isdigit() or not 0 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}")
    return int(text)


def _token(given: str | None) -> str:
    if given is None:
        return secrets.token_urlsafe(24)
    if not TOKEN_PATTERN.match(given):
        raise UserError(f"--token: use 8 to 200 characters from A-Z a-z 0-9 . _ ~ - (got {len(given)} characters)")
    return given


def run(args) -> int:
    from pathlib import Path

    from controller.console_feed import LiveFeed
    from controller.console_job import JobRunner
    from controller.console_server import ConsoleServer
    from controller.console_stream import PlotJugglerStream, parse_address
    from controller.telemetry import ConsoleLink
    from rig.kinematics import Geometry

    cfg = config_from_args(args)
    config_path = str(Path(args.config).resolve())
    token = _token(args.token)
    stream = PlotJugglerStream(parse_address(args.plotjuggler)) if args.plotjuggler else None
    link = ConsoleLink(config_path)
    try:
        link.bind()
    except OSError as exc:
        raise UserError(f"--config {args.config}: cannot bind the console socket {link.path} ({exc})") from None
    feed = LiveFeed(link, on_row=stream)
    runner = JobRunner(config_path)
    try:
        server = ConsoleServer((args.listen, args.port), token=token, feed=feed, runner=runner,
                               geometry=Geometry.from_config(cfg), config_path=config_path, log_dir=Path(cfg.logging.dir))
    except OSError as exc:
        link.close()
        raise UserError(f"--listen {args.listen} --port {args.port}: cannot serve there ({exc.strerror or exc})") from None
    print(f"console: {server.url}", flush=True)
    feed.start()
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        print("console: stopped (a job it started goes on; `platformd console` again attaches to it)", file=sys.stderr)
    finally:
        server.server_close()
        feed.close()
        runner.close()
        if stream is not None:
            stream.close()
    return 0
