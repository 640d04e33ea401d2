"""`vtrack upload`: send a trajectory to a vehicle, validated first with the vehicle's own code.

The file is a CSV trajectory (header t,x,y,theta,v,omega), the vehicle service's JSON payload, or,
with --waypoints FILE --speed V, a CSV of waypoints (header x,y). Before anything is sent, the payload
goes through the vehicle service's own validation (bridge ControlLoop.prepare_upload, which calls
vtrack.payload.parse_trajectory_payload) with the service's default configuration or --bridge-config,
so an upload the vehicle would refuse is refused here, with the same sentence, and never sent. A file
that is no JSON object is refused at once; the rest of that check (about a second) runs once the
session is open, so that an unreachable vehicle is said first, without that wait.
--wait-for-vehicle S first waits (up to S seconds) until the vehicle answers and its telemetry says it
is ready, so that an upload can follow the start of the vehicle service in one script.
--wait then follows the vehicle's telemetry until the run ends and prints the RMS position error
computed from the telemetry's `error` fields over the run (the vehicle's own estimate of its error,
sampled at the telemetry rate; the bridge publishes no final figure of its own).
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from harness.errors import EXIT_ERROR, EXIT_NOT_FINISHED, EXIT_OK, EXIT_REFUSED, EXIT_UNREACHABLE, CliError
from station.csvio import read_text, read_trajectory_csv, read_waypoints_csv
from station.ground import (
    Ground,
    add_network_options,
    check_vehicle_id,
    decode_json,
    positive_float,
    vehicle_key,
)
from vtrack.errors import VtrackError

if TYPE_CHECKING:
    from vtrack.belts import BeltProgram
    from vtrack.trajectory import Trajectory

END_STATES = ("FINISHED", "STOPPED", "FAULT")
WAIT_MARGIN_S = 30.0  # --wait gives up after duration + max(this, duration) without an end state


def add_parser(subparsers: Any) -> None:
    """Register `vtrack upload`."""
    parser = subparsers.add_parser(
        "upload", help="upload a trajectory (CSV, JSON or waypoints) to a vehicle",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 accepted (and FINISHED with --wait), 1 bad input, 2 refused (locally or by "
        "the vehicle), 3 unreachable or timed out, 4 accepted but ended STOPPED, FAULT or replaced")
    parser.add_argument("file", nargs="?", metavar="FILE", help="trajectory file: .csv or .json")
    parser.add_argument("--waypoints", metavar="FILE", help="CSV of waypoints (header x,y) instead of FILE")
    parser.add_argument("--speed", type=positive_float, metavar="V",
                        help="cruise speed along the waypoints (m/s)")
    parser.add_argument("--frame", metavar="world|vehicle",
                        help="CSV and waypoints: coordinates in the world (default) or relative to the "
                        "vehicle's pose at acceptance")
    parser.add_argument("--bridge-config", metavar="FILE",
                        help="the vehicle service's TOML configuration, for its limits "
                        "(default: the service's defaults)")
    parser.add_argument("--wait", action="store_true",
                        help="follow the telemetry until FINISHED (or STOPPED/FAULT) and print the RMS error")
    parser.add_argument("--wait-for-vehicle", type=positive_float, metavar="S",
                        help="first wait up to S seconds for the vehicle to answer and say it is ready "
                        "(a vehicle service that is still starting), then upload")
    add_network_options(parser)
    parser.set_defaults(func=run)


def build_payload(args: argparse.Namespace) -> bytes:
    """The JSON payload the options describe (a JSON file is sent exactly as it is)."""
    if (args.file is None) == (args.waypoints is None):
        raise CliError("give either a trajectory FILE or --waypoints FILE --speed V", EXIT_ERROR)
    if args.waypoints is not None:
        if args.speed is None:
            raise CliError("--waypoints needs --speed V (m/s)", EXIT_ERROR)
        payload: dict[str, Any] = {"waypoints": read_waypoints_csv(args.waypoints), "speed": args.speed}
    else:
        if args.speed is not None:
            raise CliError("--speed goes with --waypoints; a trajectory file carries its own speeds")
        suffix = Path(args.file).suffix.lower()
        if suffix == ".json":
            if args.frame is not None:
                raise CliError("--frame is for CSV and waypoint files; a JSON payload says its own "
                               "\"frame\"", EXIT_ERROR)
            return read_text(args.file).encode()
        if suffix != ".csv":
            raise CliError(f"{args.file}: unknown file type {suffix or '(none)'!r}; use .csv or .json")
        payload = {"samples": read_trajectory_csv(args.file)}
    if args.frame is not None:
        from vtrack.payload import FRAMES  # numpy comes with it: not at `vtrack --help`

        if args.frame not in FRAMES:
            raise CliError(f"--frame must be one of {', '.join(FRAMES)}, got {args.frame!r}", EXIT_REFUSED)
        payload["frame"] = args.frame
    return json.dumps(payload, allow_nan=False).encode()


def check_syntax(payload: bytes) -> None:
    """Refuse (exit 2) a payload that is no JSON object, in a tenth of a second: before connecting.

    The same sentence as the vehicle service's (vtrack.payload.decode_payload); its size limit is in
    the service's configuration, which check_locally reads.
    """
    from vtrack.payload import decode_payload  # numpy comes with it: not at `vtrack --help`

    try:
        decode_payload(payload, None)
    except VtrackError as exc:
        raise CliError(f"refused locally (not sent): {exc}", EXIT_REFUSED) from None


def check_locally(payload: bytes, bridge_config: str | None) -> Trajectory | BeltProgram:
    """Validate with the vehicle service's own code (ControlLoop.prepare_upload), or refuse (exit 2).

    About a second (the estimator's and controllers' imports): run once connected, so that an operator
    without a reachable vehicle learns that at once.
    """
    from bridge.config import load_config  # heavy: the estimator and controllers come with these
    from bridge.loop import ControlLoop

    try:
        prepared = ControlLoop(load_config(bridge_config)).prepare_upload(payload)
    except VtrackError as exc:
        raise CliError(str(exc), EXIT_ERROR) from None
    if prepared.error is not None:
        raise CliError(f"refused locally (not sent): {prepared.error}", EXIT_REFUSED)
    run = prepared.trajectory or prepared.program
    assert run is not None
    return run


@dataclass(frozen=True, slots=True)
class Outcome:
    """How a followed run ended, with the tracking error over it (m; None without samples)."""

    state: str  # FINISHED, STOPPED, FAULT, or REPLACED (another trajectory or a reset took over)
    reason: str
    rms_m: float | None
    max_m: float | None
    samples: int


@dataclass(slots=True)
class RunFollower:
    """Follows one trajectory's run through telemetry and status messages (pure: no I/O)."""

    trajectory_id: str
    duration: float
    progress_s: float = 0.0
    errors: list[float] = field(default_factory=list)
    seen: bool = False
    newest_t: float = -math.inf  # vehicle time of the newest message of our run

    def feed(self, leaf: str, message: dict[str, Any]) -> Outcome | None:
        """Take one message (`leaf` is "telemetry" or "status"); the outcome once the run has ended.

        Telemetry and status arrive through two subscribers whose callbacks may run on different
        threads, so they can reach us out of order: a message older (vehicle time `t`) than the
        newest one of our run was sent before it and says nothing about the run's end.
        """
        state = str(message.get("state"))
        reason = str(message.get("reason") or "")
        t = message.get("t")
        if isinstance(t, int | float) and math.isfinite(t):
            if t < self.newest_t:
                return None
            if message.get("trajectory_id") == self.trajectory_id:
                self.newest_t = t
        if message.get("trajectory_id") != self.trajectory_id:
            if not self.seen:
                return None  # sent before the vehicle accepted ours
            other = message.get("trajectory_id")
            why = f"trajectory {other} took over" if other else f"{state}: {reason or 'reset'}"
            return self._outcome("REPLACED", why)
        self.seen = True
        if leaf == "telemetry" and state == "TRACKING":
            progress = message.get("progress")
            if isinstance(progress, int | float) and math.isfinite(progress):
                self.progress_s = min(max(progress, 0.0), 1.0) * self.duration
            error = message.get("error")
            if isinstance(error, dict):
                ex, ey = error.get("x"), error.get("y")
                if isinstance(ex, int | float) and isinstance(ey, int | float):
                    distance = math.hypot(ex, ey)
                    if math.isfinite(distance):
                        self.errors.append(distance)
        if state in END_STATES:
            if state == "FINISHED":
                self.progress_s = self.duration
            return self._outcome(state, reason)
        return None

    def _outcome(self, state: str, reason: str) -> Outcome:
        if not self.errors:
            return Outcome(state, reason, None, None, 0)
        rms = math.sqrt(math.fsum(e * e for e in self.errors) / len(self.errors))
        return Outcome(state, reason, rms, max(self.errors), len(self.errors))


def describe(outcome: Outcome, trajectory_id: str) -> str:
    """One line on how the run ended and its tracking error."""
    head = f"{outcome.state}: trajectory {trajectory_id}" + (f" ({outcome.reason})" if outcome.reason else "")
    if outcome.rms_m is None or outcome.max_m is None:
        return f"{head}; no tracking-error samples in the telemetry"
    return (f"{head}; RMS position error {100 * outcome.rms_m:.2f} cm, max {100 * outcome.max_m:.2f} cm "
            f"over {outcome.samples} telemetry samples (the vehicle's estimate)")


def follow(inbox: queue.SimpleQueue[tuple[str, bytes]], follower: RunFollower, timeout: float) -> Outcome:
    """Feed queued messages to the follower until the run ends; CliError (exit 3) when they stop."""
    limit = follower.duration + max(WAIT_MARGIN_S, follower.duration)
    deadline = time.monotonic() + limit
    with tqdm(total=round(follower.duration, 2), unit="s", file=sys.stderr, disable=None, leave=False,
              bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s") as bar:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise CliError(f"trajectory {follower.trajectory_id} ({follower.duration:.1f} s) has not "
                               f"ended within {limit:.0f} s; gave up waiting", EXIT_UNREACHABLE)
            try:
                key, payload = inbox.get(timeout=min(timeout, remaining))
            except queue.Empty:
                if remaining > timeout:
                    raise CliError(f"no telemetry for {timeout:g} s: lost the vehicle while following "
                                   f"trajectory {follower.trajectory_id}", EXIT_UNREACHABLE) from None
                continue
            outcome = follower.feed(key.rsplit("/", 1)[-1], decode_json(payload, key))
            bar.n = round(follower.progress_s, 2)
            bar.refresh()
            if outcome is not None:
                return outcome


def run(args: argparse.Namespace) -> int:
    """Upload, print the reply, and with --wait follow the run."""
    vehicle = check_vehicle_id(args.vehicle)
    payload = build_payload(args)
    check_syntax(payload)
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    with Ground.from_args(args, wait_s=args.wait_for_vehicle) as ground:
        trajectory = check_locally(payload, args.bridge_config)
        if args.wait_for_vehicle is not None:
            ground.wait_ready(vehicle)
        if args.wait:  # subscribe first: the run may end before a later subscription would be up
            ground.subscribe(vehicle_key(vehicle, "telemetry"), inbox)
            ground.subscribe(vehicle_key(vehicle, "status"), inbox)
        reply = ground.ask(vehicle, "trajectory", payload)
        if reply.get("accepted") is not True:
            raise CliError(f"refused by {vehicle}: {reply.get('error', 'no reason given')}", EXIT_REFUSED)
        trajectory_id = str(reply.get("id"))
        duration = reply.get("duration")
        if not isinstance(duration, int | float) or not math.isfinite(duration) or duration <= 0:
            duration = trajectory.duration
        print(f"accepted by {vehicle}: trajectory {trajectory_id}, {duration:.2f} s, "
              f"{len(trajectory)} samples", flush=True)
        if not args.wait:
            return EXIT_OK
        outcome = follow(inbox, RunFollower(trajectory_id, float(duration)), args.timeout)
    print(describe(outcome, trajectory_id))
    return EXIT_OK if outcome.state == "FINISHED" else EXIT_NOT_FINISHED
