"""The ground station's zenoh client: one session per command, the vehicles' key expressions, replies.

The vehicle service's API (docs/bridge.md) lives under `vtrack/<vehicle-id>/`: `trajectory` and
`command` (queryables, JSON in and out), `status` (published on change and answered on a get),
`telemetry` (JSON, ~20 Hz) and the liveliness token `alive`. Without --zenoh-config the client
connects to tcp/127.0.0.1:7447, where a vehicle service on the same computer listens by default.
Opening the session is bounded by --timeout (open_session): an endpoint that refuses fails at once,
one that accepts but never answers, or drops the connection's packets, when the timeout is up.
Samples reach us on zenoh's threads: the callbacks only queue the bytes, the command decodes them.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import re
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from harness.errors import EXIT_ERROR, EXIT_REFUSED, EXIT_UNREACHABLE, CliError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_VEHICLE = "crawler1"
DEFAULT_TIMEOUT_S = 2.0
RETRY_S = 0.25  # between connection attempts while waiting for a vehicle service that is starting
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_-]+")
_PARSER_REPORT = re.compile(r"-->\s*(?P<line>\d+):(?P<column>\d+).*?=\s*(?P<message>.*)", re.DOTALL)
_SERDE_MESSAGE = re.compile(r'msg: "(?P<message>[^"]*)"?(?:, location: Some\(Location '
                            r"\{ line: (?P<line>\d+), column: (?P<column>\d+))?")


def add_network_options(parser: argparse.ArgumentParser, *, vehicle: bool = True) -> None:
    """The options every networked subcommand shares."""
    if vehicle:
        parser.add_argument("--vehicle", default=DEFAULT_VEHICLE, metavar="ID",
                            help=f"vehicle id (default: {DEFAULT_VEHICLE})")
    parser.add_argument("--zenoh-config", metavar="FILE",
                        help="zenoh JSON5 client configuration (e.g. deploy/zenoh-ground.json5); "
                        f"default: a client of {DEFAULT_ENDPOINT}, multicast scouting off")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="zenoh endpoint to connect to, replacing the configuration's (repeatable)")
    parser.add_argument("--timeout", type=positive_float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help="how long to wait for the router or vehicle to answer, for a reply or for "
                        f"telemetry (default: {DEFAULT_TIMEOUT_S:g} s)")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def check_vehicle_id(vehicle_id: str) -> str:
    """A vehicle id is one zenoh key chunk: letters, digits, '-' and '_'."""
    if not _VEHICLE_ID.fullmatch(vehicle_id):
        raise CliError(f"bad vehicle id {vehicle_id!r}: use letters, digits, '-' and '_' only", EXIT_ERROR)
    return vehicle_id


def short_error(exc: BaseException) -> str:
    """zenoh's error text on one line, without the Rust source location it ends with.

    Its configuration errors come as a multi-line parser report (" --> 1:43 ... = expected ...") or
    as a serde message ('Message { msg: "...", location: Some(Location { line: 1, column: 9 }) }').
    """
    text = str(exc).split(" at /", 1)[0].strip()
    report = _PARSER_REPORT.search(text)
    if report:
        return f"line {report['line']}, column {report['column']}: {report['message'].strip()}"
    serde = _SERDE_MESSAGE.search(text)
    if serde:
        where = f"line {serde['line']}, column {serde['column']}: " if serde["line"] else ""
        return f"{where}{serde['message']}"
    return " ".join(text.split())


def load_config_file(path: str) -> zenoh.Config:
    """A zenoh JSON5 configuration file, or a CliError saying why it cannot be used."""
    if not Path(path).is_file():
        raise CliError(f"zenoh configuration {path!r} does not exist", EXIT_ERROR)
    try:
        return zenoh.Config.from_file(path)
    except (zenoh.ZError, ValueError, OSError) as exc:
        raise CliError(f"zenoh configuration {path!r} is invalid: {short_error(exc)}", EXIT_ERROR) from None


def loopback_config(mode: str, endpoints: str) -> zenoh.Config:
    """A zenoh configuration in `mode` whose `endpoints` ("connect" or "listen") are the loopback
    default, with multicast scouting off: nothing leaves the machine unless a file says so."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5(f"{endpoints}/endpoints", json.dumps([DEFAULT_ENDPOINT]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def client_config(path: str | None, connect: Sequence[str] | None) -> zenoh.Config:
    """The zenoh configuration of the file at `path` (or the loopback default), endpoints replaced."""
    config = loopback_config("client", "connect") if path is None else load_config_file(path)
    if connect:
        try:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        except (zenoh.ZError, ValueError) as exc:
            raise CliError(f"bad --connect endpoint {connect!r}: {short_error(exc)}", EXIT_ERROR) from None
    return config


def endpoints(config: zenoh.Config, kind: str = "connect") -> str:
    """The configuration's `connect` or `listen` endpoints, for messages."""
    try:
        found = json.loads(config.get_json(f"{kind}/endpoints"))
    except (zenoh.ZError, ValueError):
        return f"the configured {kind} endpoints"
    if isinstance(found, dict):  # per-mode endpoints
        found = [e for values in found.values() for e in values]
    return ", ".join(map(str, found)) or "no endpoint"


def unreachable(config: zenoh.Config, timeout: float, config_path: str | None = None) -> CliError:
    """The error for a session that could not be opened: where, how long, and what to check."""
    check = (f"and the endpoints and credentials in --zenoh-config {config_path}" if config_path
             else "or give its endpoint with --connect or a --zenoh-config file")
    return CliError(f"cannot reach the zenoh router or vehicle at {endpoints(config)} "
                    f"within {round(timeout, 1):g} s: "
                    f"check that vtrack-bridge (or, for a fleet, vtrack router) runs there, {check}",
                    EXIT_UNREACHABLE)


def open_session(config: zenoh.Config, timeout: float) -> zenoh.Session | None:
    """zenoh.open bounded by `timeout` (s): the session, or None when no router or vehicle answered.
    Sets the bound in `config`.

    A client makes a single connection attempt (zenoh's default for clients, connect/timeout_ms 0),
    which fails at once on a refused connection; `transport/unicast/open_timeout` bounds the rest: a
    peer that accepts but never answers, and an endpoint whose packets go nowhere (the TCP connect
    is part of opening the link; tests/test_cli_vehicle.py checks both on loopback).
    """
    config.insert_json5("transport/unicast/open_timeout", json.dumps(max(1, round(timeout * 1000))))
    try:
        return zenoh.open(config)
    except zenoh.ZError:
        return None


def not_ready_reason(telemetry: dict[str, Any]) -> str:
    """Why a telemetry sample says "not ready", from its estimator's fields."""
    estimator = telemetry.get("estimator")
    if not isinstance(estimator, dict):
        return "no state estimate yet"
    if estimator.get("stale"):
        silent = ", ".join(map(str, estimator["stale"]))
        return f"sensor(s) silent: {silent} (is the crawler, or vtrack-sim, on the same bus?)"
    if not estimator.get("converged"):
        return "the state estimator has not converged"
    return f"state {telemetry.get('state')}, {telemetry.get('reason') or 'no reason given'}"


def vehicle_key(vehicle_id: str, leaf: str) -> str:
    """`vtrack/<vehicle-id>/<leaf>`."""
    return f"vtrack/{vehicle_id}/{leaf}"


def decode_json(payload: bytes, where: str) -> dict[str, Any]:
    """A JSON object from a vehicle, or a CliError saying which message was unreadable."""
    try:
        data = json.loads(payload)
    except ValueError as exc:
        raise CliError(f"unreadable JSON from {where}: {exc}", EXIT_ERROR) from None
    if not isinstance(data, dict):
        raise CliError(f"unreadable message from {where}: a JSON object was expected", EXIT_ERROR)
    return data


class Ground:
    """A client session of the ground station, closed on exit from the `with` block."""

    def __init__(self, config: zenoh.Config, *, timeout: float = DEFAULT_TIMEOUT_S,
                 config_path: str | None = None, deadline: float | None = None) -> None:
        self.timeout = timeout
        self.deadline = deadline  # time.monotonic() until which to keep trying to connect (None: once)
        self._started = time.monotonic()
        self._config = config
        self._config_path = config_path
        self._session: zenoh.Session | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace, *, wait_s: float | None = None) -> Ground:
        """The session the common options (add_network_options) describe; wait_s: keep trying to connect
        for that long (a vehicle service that is still starting)."""
        deadline = None if wait_s is None else time.monotonic() + wait_s
        return cls(client_config(args.zenoh_config, args.connect), timeout=args.timeout,
                   config_path=args.zenoh_config, deadline=deadline)

    def __enter__(self) -> Ground:
        while True:
            remaining = math.inf if self.deadline is None else self.deadline - time.monotonic()
            self._session = open_session(self._config, max(0.001, min(self.timeout, remaining)))
            if self._session is not None:
                return self
            if self.deadline is None or time.monotonic() + RETRY_S >= self.deadline:
                raise unreachable(self._config, self.timeout if self.deadline is None else self.waited(),
                                  self._config_path)
            time.sleep(RETRY_S)

    def waited(self) -> float:
        """Seconds since this client was made (for messages)."""
        return time.monotonic() - self._started

    def wait_ready(self, vehicle_id: str) -> dict[str, Any]:
        """The first telemetry sample in which the vehicle says it is ready for an upload, waiting until
        the deadline; a CliError when it does not come (exit 3) or cannot come without a reset (exit 2)."""
        deadline = self.deadline if self.deadline is not None else time.monotonic() + self.timeout
        key = vehicle_key(vehicle_id, "telemetry")
        inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        subscriber = self.subscribe(key, inbox)
        latest: dict[str, Any] | None = None
        try:
            while (remaining := deadline - time.monotonic()) > 0:
                try:
                    latest = decode_json(inbox.get(timeout=remaining)[1], key)
                except queue.Empty:
                    break
                if latest.get("ready") is True:
                    return latest
                if latest.get("state") in ("STOPPED", "FAULT"):
                    raise CliError(f"vehicle {vehicle_id} is {latest['state']} "
                                   f"({latest.get('reason') or 'no reason given'}); it takes no upload until "
                                   "`vtrack reset`", EXIT_REFUSED)
        finally:
            subscriber.undeclare()
        waited = self.waited()
        if latest is None:
            raise CliError(f"no telemetry from vehicle {vehicle_id} within {waited:.1f} s (is vtrack-bridge "
                           f"running with --vehicle-id {vehicle_id}?)", EXIT_UNREACHABLE)
        raise CliError(f"vehicle {vehicle_id} is not ready after {waited:.1f} s: {not_ready_reason(latest)}",
                       EXIT_UNREACHABLE)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    @property
    def session(self) -> zenoh.Session:
        """The open session (inside the `with` block)."""
        if self._session is None:
            raise RuntimeError("Ground used outside its with block")
        return self._session

    def live_vehicles(self) -> list[str]:
        """Ids of the vehicles whose liveliness token `vtrack/<id>/alive` is up, sorted."""
        ids = set()
        for reply in self.session.liveliness().get("vtrack/*/alive", timeout=self.timeout):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                if len(parts) == 3:
                    ids.add(parts[1])
        return sorted(ids)

    def get_all(self, key_expr: str, payload: bytes | None = None) -> list[tuple[str, dict[str, Any]]]:
        """Every JSON reply to a get on `key_expr`, as (key, object), within the timeout."""
        replies = []
        for reply in self.session.get(key_expr, payload=payload, timeout=self.timeout):
            if reply.ok is not None:
                key = str(reply.ok.key_expr)
                replies.append((key, decode_json(reply.ok.payload.to_bytes(), key)))
            elif reply.err is not None:
                text = reply.err.payload.to_bytes().decode(errors="replace")
                replies.append((key_expr, {"accepted": False, "error": f"zenoh error reply: {text}"}))
        return replies

    def ask(self, vehicle_id: str, leaf: str, payload: bytes | None = None) -> dict[str, Any]:
        """The vehicle's JSON reply to a get on vtrack/<id>/<leaf>, or a CliError naming who is live."""
        key = vehicle_key(vehicle_id, leaf)
        replies = self.get_all(key, payload)
        if not replies:
            raise self.no_answer(vehicle_id, key)
        return replies[0][1]

    def no_answer(self, vehicle_id: str, key: str) -> CliError:
        """The error for a vehicle that did not answer: absent, or present but not answering us."""
        live = self.live_vehicles()
        if vehicle_id in live:
            return CliError(
                f"vehicle {vehicle_id} is live but nothing came from {key} within {self.timeout:g} s "
                "(does this client's identity have access? see docs/security.md)", EXIT_UNREACHABLE)
        listing = ", ".join(live) if live else "none"
        return CliError(f"no vehicle {vehicle_id!r} on the zenoh network (live vehicles: {listing})",
                        EXIT_UNREACHABLE)

    def states(self, vehicle_ids: list[str]) -> dict[str, dict[str, Any]]:
        """Each vehicle's latest status; from its telemetry where the status is not known yet.

        A vehicle service answers a get on `status` with its latest state change, which does not
        exist before the first one ({"state": "UNKNOWN"}); its telemetry (20 Hz) always has the state.
        """
        wanted = set(vehicle_ids)
        found = {key.split("/")[1]: status for key, status in self.get_all("vtrack/*/status")
                 if key.split("/")[1] in wanted and status.get("state") not in (None, "UNKNOWN")}
        missing = wanted - set(found)
        if missing:
            inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
            subscriber = self.subscribe("vtrack/*/telemetry", inbox)
            deadline = time.monotonic() + self.timeout
            try:
                while missing and (remaining := deadline - time.monotonic()) > 0:
                    try:
                        key, payload = inbox.get(timeout=remaining)
                    except queue.Empty:
                        break
                    vehicle = key.split("/")[1]
                    if vehicle in missing:
                        sample = decode_json(payload, key)
                        found[vehicle] = {k: sample.get(k) for k in ("t", "state", "reason", "trajectory_id")}
                        missing.discard(vehicle)
            finally:
                subscriber.undeclare()
        return found

    def subscribe(self, key_expr: str, inbox: queue.SimpleQueue[tuple[str, bytes]]) -> zenoh.Subscriber:
        """Queue (key, payload bytes) of every sample on `key_expr`; undeclared when the session closes."""

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

        return self.session.declare_subscriber(key_expr, on_sample)
