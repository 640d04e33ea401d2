"""`vtrack status` and `vtrack stop | estop | reset`: one request to one vehicle, its reply printed."""

from __future__ import annotations

import argparse
import json
from typing import Any

from harness.errors import EXIT_OK, EXIT_REFUSED, CliError
from station.ground import Ground, add_network_options, check_vehicle_id

COMMANDS = {
    "stop": "stop the vehicle: brake and hold (STOPPED until reset)",
    "estop": "emergency stop: brake and hold (STOPPED until reset)",
    "reset": "clear STOPPED or FAULT back to IDLE (refused while TRACKING)",
}


def add_parser(subparsers: Any) -> None:
    """Register `vtrack status`, `vtrack stop`, `vtrack estop` and `vtrack reset`."""
    parser = subparsers.add_parser(
        "status", help="a vehicle's state (its latest status message)",
        description="Ask a vehicle for its latest status: state, reason, trajectory.")
    parser.add_argument("--json", action="store_true", help="print the status as JSON")
    add_network_options(parser)
    parser.set_defaults(func=run_status)
    for name, text in COMMANDS.items():
        parser = subparsers.add_parser(
            name, help=text, description=f"{text[0].upper()}{text[1:]}.",
            epilog="exit codes: 0 accepted, 2 refused, 3 unreachable or timed out")
        add_network_options(parser)
        parser.set_defaults(func=run_command, command_name=name)


def format_status(vehicle: str, status: dict[str, Any]) -> str:
    """One line: vehicle, state, trajectory, reason, vehicle time, and the bus warnings if any."""
    parts = [f"{vehicle}: {status.get('state', 'UNKNOWN')}"]
    if status.get("trajectory_id"):
        parts.append(f"trajectory {status['trajectory_id']}")
    if status.get("reason"):
        parts.append(f"({status['reason']})")
    t = status.get("t")
    if isinstance(t, int | float):
        parts.append(f"at t={t:.2f} s")
    parts.extend(f"[warning: {text}]" for text in status.get("warnings") or ())
    return " ".join(parts)


def run_status(args: argparse.Namespace) -> int:
    """Print the vehicle's latest status."""
    vehicle = check_vehicle_id(args.vehicle)
    with Ground.from_args(args) as ground:
        status = ground.ask(vehicle, "status")
        if status.get("state") in (None, "UNKNOWN"):  # no state change yet: the telemetry says
            status = ground.states([vehicle]).get(vehicle, status)
    print(json.dumps(status) if args.json else format_status(vehicle, status))
    return EXIT_OK


def run_command(args: argparse.Namespace) -> int:
    """Send stop, estop or reset and print the reply."""
    vehicle = check_vehicle_id(args.vehicle)
    request = json.dumps({"command": args.command_name}).encode()
    with Ground.from_args(args) as ground:
        reply = ground.ask(vehicle, "command", request)
    if reply.get("accepted") is not True:
        raise CliError(f"{args.command_name} refused by {vehicle}: {reply.get('error', 'no reason given')}",
                       EXIT_REFUSED)
    print(f"{vehicle}: {args.command_name} accepted, state {reply.get('state', 'UNKNOWN')}")
    return EXIT_OK
