"""`vtrack-bridge`: the vehicle service's command line (one-line errors, documented exit codes)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from collections.abc import Sequence
from types import FrameType

from bridge.can_io import CanOpenError
from bridge.config import ConfigError, default_text, load_config
from bridge.service import Service
from bridge.zenoh_api import ZenohConfigError
from bridge.zenoh_api import load_config as load_zenoh_config
from vtrack.errors import VtrackError

EXIT_OK = 0
EXIT_USAGE = 2  # bad option, configuration or file
EXIT_BUS = 3  # the CAN bus cannot be opened

EPILOG = """\
The CAN bus comes from python-can's own configuration (~/.canrc, /etc/can.conf or CAN_INTERFACE,
CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG) unless the configuration file's [can] section sets it.
zenoh API under vtrack/<vehicle-id>/: trajectory and command (queryables), telemetry and status
(published), alive (liveliness). See docs/bridge.md.
exit codes: 0 stopped by SIGTERM/SIGINT (crawler braked), 2 bad option or configuration,
3 CAN bus unavailable, 1 unexpected error.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtrack-bridge",
        description="The vtrack vehicle service: CAN in, Kalman fusion, sphere-AR prediction, "
        "Kanayama tracking, CAN out; zenoh API; rerun recording; systemd notify.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", metavar="FILE", help="TOML configuration laid over the defaults")
    parser.add_argument("--print-default-config", action="store_true",
                        help="print the documented default configuration and exit")
    parser.add_argument("--vehicle-id", metavar="ID", help="vehicle id (default: crawler1)")
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="zenoh JSON5 configuration (default: loopback only, multicast scouting off)")
    parser.add_argument("--log-dir", metavar="DIR", help="write a rerun recording of the run here")
    parser.add_argument("--can-log", metavar="FILE", help="record all CAN traffic (.blf, .asc or .log)")
    parser.add_argument("--rate", metavar="HZ", type=float, help="control rate (default: 100)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="log verbosity on stderr (default: INFO)")
    return parser


def _fail(message: str, code: int) -> int:
    print(f"vtrack-bridge: error: {message}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_default_config:
        sys.stdout.write(default_text())
        return EXIT_OK
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = load_config(args.config)
        overrides = {}
        if args.vehicle_id is not None:
            overrides["vehicle_id"] = args.vehicle_id
        if args.rate is not None:
            overrides["rate_hz"] = args.rate
        config = config.with_overrides(**overrides)
        load_zenoh_config(args.zenoh_config)  # refuse a bad file now; it is read again per attempt
        service = Service(config, zenoh_config=lambda: load_zenoh_config(args.zenoh_config),
                          log_dir=args.log_dir, can_log=args.can_log)
    except (ConfigError, ZenohConfigError, VtrackError, CanOpenError) as exc:  # CanOpenError: --can-log
        return _fail(str(exc), EXIT_USAGE)
    except OSError as exc:
        return _fail(f"{exc.filename or ''}: {exc.strerror}", EXIT_USAGE)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        logging.getLogger(__name__).info("signal %s: stopping", signal.Signals(signum).name)
        service.request_stop()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            service.start()
        except CanOpenError as exc:
            service.close()
            return _fail(str(exc), EXIT_BUS)
        except OSError as exc:
            service.close()
            return _fail(f"cannot create the log directory {args.log_dir!r}: {exc.strerror}", EXIT_USAGE)
        code = service.run()
        if service.recording_failed:
            # rerun 0.41 can deadlock in its exit handlers once its file sink has failed: everything is
            # closed and flushed already, so leave without them.
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
