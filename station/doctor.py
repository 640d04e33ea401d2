"""`vtrack doctor`: a passive check of the crawler's CAN traffic against the contract (vehicle computer).

It opens the bus as the vehicle service does (bridge/default.toml's [can], or --config, laid over
python-can's own configuration), listens for --duration seconds and sends nothing, so it is safe while
the service runs. Per DBC message it prints the frames seen and the rate against GenMsgCycleTime, CRC
failures, counter repeats and skips, out-of-range values and wrong lengths; then unknown IDs, a second
sender of a message, the crawler's state and fault bits, and every problem on one line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from harness.errors import EXIT_ERROR, EXIT_OK, EXIT_UNREACHABLE, CliError
from station.ground import positive_float

if TYPE_CHECKING:
    from firmware_protocol.buscheck import BusCheck

DEFAULT_DURATION_S = 5.0


def add_parser(subparsers: Any) -> None:
    """Register `vtrack doctor`."""
    parser = subparsers.add_parser(
        "doctor", help="check the crawler's CAN traffic against the contract (passive, on the vehicle)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 every crawler message within +-20 % of its rate and no errors, 1 problems "
        "(each printed on one line), 3 the bus cannot be opened")
    parser.add_argument("--duration", type=positive_float, default=DEFAULT_DURATION_S, metavar="S",
                        help=f"how long to listen (default: {DEFAULT_DURATION_S:g} s)")
    parser.add_argument("--json", metavar="PATH", help="also write the report as JSON ('-': stdout only)")
    parser.add_argument("--config", metavar="FILE",
                        help="the vehicle service's TOML configuration, for its [can] section "
                        "(default: the service's defaults)")
    parser.set_defaults(func=run)


def listen(bus: Any, duration_s: float, check: BusCheck) -> dict[str, Any]:
    """Feed `duration_s` seconds of the bus's traffic to `check`; its report."""
    import time

    end = time.monotonic() + duration_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.1))
        if msg is None or msg.is_error_frame:
            continue
        check.observe(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id,
                      remote=msg.is_remote_frame)
    return check.report(duration_s)


def format_report(report: dict[str, Any]) -> str:
    """The report as a table, then the crawler's status and the problems."""
    lines = [f"{'message':<16}{'frames':>8}{'rate Hz':>9}{'expected':>9}{'crc':>5}{'repeat':>7}{'skip':>6}"
             f"{'range':>6}{'length':>7}"]
    for name, m in report["messages"].items():
        lines.append(f"{name:<16}{m['count']:>8}{m['rate_hz']:>9.1f}{m['expected_hz']:>9.1f}{m['crc_errors']:>5}"
                     f"{m['counter_repeats']:>7}{m['counter_skips']:>6}{m['out_of_range']:>6}"
                     f"{m['bad_length']:>7}" + ("  second sender" if m["second_sender"] else ""))
    crawler = report["crawler"]
    if crawler is not None:
        faults = "|".join(crawler["faults"]) or "none"
        lines.append(f"crawler: {crawler['state']}, fault bits {faults}, "
                     f"battery {crawler['battery_voltage']:.2f} V, {crawler['rejected_commands']} commands "
                     f"rejected, protocol {crawler['protocol_version']}")
    lines.extend(f"problem: {p}" for p in report["problems"])
    lines.append("OK: the crawler speaks the contract" if not report["problems"]
                 else f"{len(report['problems'])} problem(s)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Open the bus, listen, print (and write) the report; the exit code."""
    from bridge.can_io import CanOpenError, open_bus
    from bridge.config import ConfigError, load_config
    from firmware_protocol.buscheck import BusCheck

    try:
        config = load_config(args.config)
    except ConfigError as exc:
        raise CliError(str(exc), EXIT_ERROR) from None
    # The check (its DBC) loads before the bus opens: frames queued meanwhile would count in a window they
    # were not sent in, and on a busy machine the receive queue overflows (a skip in every counter at once).
    check = BusCheck()
    try:
        bus = open_bus(config.can)
    except CanOpenError as exc:
        raise CliError(str(exc), EXIT_UNREACHABLE) from None
    try:
        report = listen(bus, args.duration, check)
    finally:
        bus.shutdown()
    text = json.dumps(report, indent=2)
    if args.json == "-":
        print(text)
    else:
        print(format_report(report))
        if args.json:
            try:
                Path(args.json).write_text(text + "\n", encoding="utf-8")
            except OSError as exc:
                raise CliError(f"cannot write {args.json!r}: {exc.strerror}", EXIT_ERROR) from None
    for problem in report["problems"]:
        print(f"vtrack doctor: {problem}", file=sys.stderr)
    return EXIT_OK if not report["problems"] else EXIT_ERROR
