"""`vtrack`: the ground station's command line (entry point `station.main:main`).

Each subcommand's module registers itself with `add_parser(subparsers)` and sets `func(args) -> int`.
Errors come out as one line on stderr with the exit code of harness.errors, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import zenoh

from harness import bench, demo
from harness.errors import EXIT_ERROR, CliError
from station import calibrate, commands, doctor, export, fleet, review, router, upload, watch
from vtrack.errors import VtrackError

SUBCOMMANDS = (upload, commands, watch, fleet, review, export, router, demo, bench, doctor, calibrate)

EPILOG = """\
exit codes: 0 done, 1 bad input (file, option, configuration), 2 refused (by the vehicle, or by the
same validation run locally) or bad usage, 3 router or vehicle unreachable or timed out, 4 upload --wait:
accepted but ended STOPPED, FAULT or replaced (calibrate: a run ended STOPPED or FAULT).
RUST_LOG=zenoh=debug shows zenoh's own log. See docs/ground-station.md, docs/security.md and
docs/bring-up.md.
"""


def build_parser() -> argparse.ArgumentParser:
    """The `vtrack` parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="vtrack", description="vtrack ground station: drive crawlers over zenoh, review their runs.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; its exit code."""
    args = build_parser().parse_args(argv)
    zenoh.try_init_log_from_env()  # silent unless RUST_LOG is set
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"vtrack {args.command}: error: {exc}", file=sys.stderr)
        return exc.code
    except VtrackError as exc:
        print(f"vtrack {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"vtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
