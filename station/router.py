"""`vtrack router`: the ground station's zenoh hub, a session in router mode held until SIGINT/SIGTERM.

Vehicles (vtrack-bridge with deploy/zenoh-vehicle.json5) and the ground station's commands connect to
it as clients; where zenohd is installed it can stand in with the same configuration file. Without
--zenoh-config it listens on tcp/127.0.0.1:7447 with multicast scouting off (one computer); the
deployment configuration is deploy/zenoh-router.json5 (mutual TLS, passwords, access control).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from types import FrameType
from typing import Any

import zenoh

from harness.errors import EXIT_OK, CliError
from station.ground import DEFAULT_ENDPOINT, endpoints, load_config_file, loopback_config, short_error


def add_parser(subparsers: Any) -> None:
    """Register `vtrack router`."""
    parser = subparsers.add_parser("router", help="run the ground station's zenoh router (the fleet's hub)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="zenoh JSON5 configuration in router mode (e.g. deploy/zenoh-router.json5)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"endpoint to listen on, replacing the configuration's (repeatable; "
                        f"default {DEFAULT_ENDPOINT})")
    parser.set_defaults(func=run)


def router_config(path: str | None, listen: list[str] | None) -> zenoh.Config:
    """The router's configuration: the file's (which must say mode "router") or the loopback default."""
    if path is None:
        config = loopback_config("router", "listen")
    else:
        config = load_config_file(path)
        mode = json.loads(config.get_json("mode") or "null")
        if mode != "router":
            raise CliError(f"zenoh configuration {path!r} has mode {mode!r}; vtrack router needs \"router\"")
    if listen:
        try:
            config.insert_json5("listen/endpoints", json.dumps(listen))
        except (zenoh.ZError, ValueError) as exc:
            raise CliError(f"bad --listen endpoint {listen!r}: {short_error(exc)}") from None
    return config


def run(args: argparse.Namespace) -> int:
    """Open the router session, say where it listens, and hold it until a signal."""
    config = router_config(args.zenoh_config, args.listen)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise CliError(f"cannot start the zenoh router: {short_error(exc)}") from None
        try:
            print(f"vtrack router {session.zid()} listening on {endpoints(config, 'listen')}; Ctrl-C to stop",
                  flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("vtrack router stopped", file=sys.stderr)
    return EXIT_OK
