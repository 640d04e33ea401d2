"""`vtrack fleet`: every live vehicle (liveliness tokens vtrack/*/alive) with its state."""

from __future__ import annotations

import argparse
import json
from typing import Any

from harness.errors import EXIT_OK, EXIT_UNREACHABLE, CliError
from station.ground import Ground, add_network_options


def add_parser(subparsers: Any) -> None:
    """Register `vtrack fleet`."""
    parser = subparsers.add_parser(
        "fleet", help="list the live vehicles and their states",
        description="List every vehicle whose liveliness token vtrack/<id>/alive is up, with its latest "
        "status (a get on vtrack/*/status). Exit 3 when no vehicle is live.")
    parser.add_argument("--json", action="store_true", help="print {vehicle id: status} as JSON")
    add_network_options(parser, vehicle=False)
    parser.set_defaults(func=run)


def fleet_table(vehicles: list[str], statuses: dict[str, dict[str, Any]]) -> list[str]:
    """Aligned lines: vehicle, state, trajectory, reason ('-' for a vehicle that did not answer)."""
    rows = [("VEHICLE", "STATE", "TRAJECTORY", "REASON")]
    for vehicle in vehicles:
        status = statuses.get(vehicle, {})
        rows.append((vehicle, str(status.get("state", "-")), str(status.get("trajectory_id") or "-"),
                     str(status.get("reason") or "-")))
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    return [f"{a:{widths[0]}}  {b:{widths[1]}}  {c:{widths[2]}}  {d}".rstrip() for a, b, c, d in rows]


def run(args: argparse.Namespace) -> int:
    """Print the fleet."""
    with Ground.from_args(args) as ground:
        vehicles = ground.live_vehicles()
        statuses = ground.states(vehicles)
    if not vehicles:
        raise CliError("no live vehicle on the zenoh network", EXIT_UNREACHABLE)
    if args.json:
        print(json.dumps({vehicle: statuses.get(vehicle) for vehicle in vehicles}))
    else:
        print("\n".join(fleet_table(vehicles, statuses)))
    return EXIT_OK
