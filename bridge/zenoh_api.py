"""The vehicle's zenoh interface under `vtrack/<vehicle-id>/` (zenoh 1.x), kept off the control loop.

- `trajectory`, `command`: queryables. Their callbacks only queue the query (never block a zenoh
  thread); a worker thread hands each one to the service's handler (which passes it into the loop
  thread and waits for the reply) and replies JSON.
- `telemetry` (JSON, ~20 Hz) and `status` (JSON, on every state change; a get on `status` also answers
  the latest): the loop queues the data, a publishing thread encodes and puts it.
- liveliness token `vtrack/<vehicle-id>/alive` while the session is up.
The session is opened by a background thread, retried while it fails; nothing here can stall control.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
QUERY_KINDS = ("trajectory", "command")

Handler = Callable[[str, bytes], dict[str, Any]]


class ZenohConfigError(RuntimeError):
    """The --zenoh-config file cannot be read or parsed."""


def default_config() -> zenoh.Config:
    """Loopback only, multicast scouting off (the same as deploy/zenoh-bridge-local.json5)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([DEFAULT_LISTEN]))
    config.insert_json5("connect/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def load_config(path: str | Path | None) -> zenoh.Config:
    """A standard zenoh JSON5 configuration file, or the loopback default."""
    if path is None:
        return default_config()
    if not Path(path).is_file():
        raise ZenohConfigError(f"zenoh configuration {str(path)!r} does not exist")
    try:
        return zenoh.Config.from_file(str(path))
    except (zenoh.ZError, ValueError, OSError) as exc:
        raise ZenohConfigError(f"zenoh configuration {str(path)!r} is invalid: {exc}") from None


def to_json(data: dict[str, Any]) -> str:
    """Strict JSON (a NaN would be a bug upstream: refuse it loudly rather than send it)."""
    return json.dumps(data, allow_nan=False, separators=(",", ":"))


class ZenohApi:
    """The vehicle's zenoh endpoints; `start()` returns at once, the session comes up in the background."""

    def __init__(
        self,
        vehicle_id: str,
        handler: Handler,
        *,
        config_factory: Callable[[], zenoh.Config] = default_config,
        retry_s: float = 2.0,
    ) -> None:
        self.prefix = f"vtrack/{vehicle_id}"
        self._handler = handler
        self._config_factory = config_factory
        self._retry_s = retry_s
        self._queries: queue.SimpleQueue[tuple[str, zenoh.Query] | None] = queue.SimpleQueue()
        self._outbox: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue(maxsize=64)
        self._stopping = threading.Event()
        self._first_attempt = threading.Event()
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._latest_status: dict[str, Any] | None = None
        self.last_error: str | None = None
        self.dropped = 0
        self._threads = [
            threading.Thread(target=self._run_session, name="vtrack-zenoh", daemon=True),
            threading.Thread(target=self._run_queries, name="vtrack-zenoh-queries", daemon=True),
        ]

    @property
    def connected(self) -> bool:
        """True while the session is open."""
        return self._session is not None

    def start(self, wait_s: float = 5.0) -> bool:
        """Start the threads; wait up to `wait_s` for the first attempt to open the session."""
        for thread in self._threads:
            thread.start()
        self._first_attempt.wait(wait_s)
        return self.connected

    def publish_telemetry(self, data: dict[str, Any]) -> None:
        """Queue a telemetry sample (dropped when zenoh is down or behind)."""
        self._post("telemetry", data)

    def publish_status(self, data: dict[str, Any]) -> None:
        """Queue a status message (a state change); also kept as the answer to a get on `status`."""
        self._latest_status = data
        self._post("status", data)

    def _post(self, key: str, data: dict[str, Any]) -> None:
        if self._session is None:
            return
        try:
            self._outbox.put_nowait((key, data))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """Undeclare everything, close the session and stop the threads."""
        self._stopping.set()
        self._queries.put(None)
        for thread in self._threads:
            if thread.is_alive():
                thread.join(5.0)
        self._close_session()

    # -- session thread: open (retrying), then publish -------------------------------------------

    def _open(self) -> None:
        session = zenoh.open(self._config_factory())
        try:
            for kind in QUERY_KINDS:
                self._declared.append(
                    session.declare_queryable(f"{self.prefix}/{kind}", self._enqueue(kind))
                )
            self._declared.append(session.declare_queryable(f"{self.prefix}/status", self._enqueue("status")))
            self._publishers = {
                key: session.declare_publisher(f"{self.prefix}/{key}") for key in ("telemetry", "status")
            }
            self._declared.extend(self._publishers.values())
            self._declared.append(session.liveliness().declare_token(f"{self.prefix}/alive"))
        except zenoh.ZError:
            self._declared.clear()
            session.close()
            raise
        self._session = session
        log.info("zenoh session open: %s/{trajectory,command,telemetry,status,alive}", self.prefix)

    def _enqueue(self, kind: str) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._queries.put((kind, query))

        return callback

    def _run_session(self) -> None:
        while not self._stopping.is_set():
            try:
                self._open()
            except zenoh.ZError as exc:
                self.last_error = str(exc).split(" at ")[0]
                log.warning("zenoh unavailable (control goes on), retrying in %.1f s: %s",
                            self._retry_s, self.last_error)
                self._first_attempt.set()
                self._stopping.wait(self._retry_s)
                continue
            self.last_error = None
            self._first_attempt.set()
            break
        while not self._stopping.is_set():
            try:
                key, data = self._outbox.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._publishers[key].put(to_json(data))
            except (zenoh.ZError, ValueError) as exc:
                self.dropped += 1
                log.warning("zenoh publish on %s/%s failed: %s", self.prefix, key, exc)

    def _close_session(self) -> None:
        session, self._session = self._session, None
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare: %s", exc)
        self._declared.clear()
        if session is not None:
            session.close()

    # -- query worker ----------------------------------------------------------------------------

    def _run_queries(self) -> None:
        while (item := self._queries.get()) is not None:
            kind, query = item
            with query:
                if kind == "status":
                    reply = self._latest_status or {"state": "UNKNOWN"}
                else:
                    payload = query.payload.to_bytes() if query.payload is not None else b""
                    try:
                        reply = self._handler(kind, payload)
                    except Exception as exc:  # the worker must survive any handler bug
                        log.exception("zenoh %s handler failed", kind)
                        reply = {"accepted": False, "error": f"internal error: {type(exc).__name__}: {exc}"}
                try:
                    query.reply(f"{self.prefix}/{kind}", to_json(reply))
                except (zenoh.ZError, ValueError) as exc:
                    log.warning("zenoh reply on %s/%s failed: %s", self.prefix, kind, exc)
