"""The CAN side of the service: the bus from python-can's configuration, receipt-stamped frames, reopening.

A python-can Notifier thread hands every received frame to a listener that stamps it with its receipt
time on the loop's clock (time.monotonic based) and queues it; the loop drains the queue once per cycle.
The receipt time is the interface's own receive timestamp (SocketCAN and udp_multicast take it from
the kernel, on the wall clock) moved to the loop clock, so a frame that arrived while this process was
not scheduled still carries the time it arrived; a bus without such timestamps (any value more than
MAX_STAMP_AGE_S old or in the future) gets the time the listener saw it. A bus error (an
exception from the bus, or a bus-off error frame) is reported, the bus is shut down and reopened with
exponential backoff by a supervisor thread; meanwhile `healthy` is False and the loop brakes.
One episode (from the first error until a frame is sent again) is counted and logged once, with its
cause in words where the errno says it (a USB-CAN adapter's interface down, unplugged, its transmit
queue full); the reopen attempts and the errors of a bus that is reopened but still failing are not
logged again, and the backoff keeps doubling across them.
`--can-log` records all traffic, both directions, through python-can's Logger (format by extension),
written from its own thread: each frame once, the ones we sent marked Tx (the echo of our own frames
that some buses, udp_multicast among them, deliver back is recognised and not logged again), all on the
wall clock: a received frame keeps the interface's stamp, a sent one is stamped when it went out (the loop
stamps it with its own clock, which the log's readers cannot place; python-can's .log writer would even
replace a stamp older than the file's first by that first one).
"""

from __future__ import annotations

import errno
import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can

from bridge.config import CanConfig
from firmware_protocol.bus_config import BusConfigError, check_bus_config

log = logging.getLogger(__name__)

CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit of a bus-off error frame
LOG_SUFFIXES = (".blf", ".asc", ".log")
MAX_STAMP_AGE_S = 1.0
TOML_SOURCE = "[can] or [can.options] of the service's configuration"
ECHOES_KEPT = 64  # sent frames remembered for recognising their echo (buses without echo: the oldest go)

Stamped = tuple[float, can.Message]

# What an errno of a failed send or receive means on a CAN interface (SocketCAN; USB-CAN adapters).
CAUSES = {
    errno.ENETDOWN: "CAN interface {channel} is down",
    errno.ENODEV: "CAN interface {channel} is gone (adapter unplugged?)",
    errno.ENXIO: "CAN interface {channel} is gone (adapter unplugged?)",
    errno.ENOBUFS: "CAN transmit queue of {channel} is full (does any node acknowledge?)",
}
SEND_TIMEOUT_S = 0.005  # a frame the interface does not take within this is not sent: the queue is full


class CanOpenError(RuntimeError):
    """The bus could not be opened (bad configuration, missing interface, no such channel)."""


def open_bus(config: CanConfig) -> can.BusABC:
    """can.Bus() with only what the TOML sets; python-can's config file and CAN_* variables do the rest."""
    kwargs = config.bus_kwargs()
    try:
        check_bus_config(kwargs, os.environ, can.util.load_file_config(), given_source=TOML_SOURCE,
                         settings_hint="[can] interface and channel in the service's --config file")
    except BusConfigError as exc:
        raise CanOpenError(f"cannot open the CAN bus: {exc}") from None
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        where = ", ".join(f"{k}={v!r}" for k, v in kwargs.items()) or "python-can's own configuration"
        raise CanOpenError(f"cannot open the CAN bus ({where}): {exc}") from None


def resolved_config(kwargs: dict[str, Any]) -> dict[str, Any]:
    """The bus configuration python-can makes of `kwargs` with its config file and CAN_* variables."""
    try:
        return dict(can.util.load_config(config=kwargs))
    except (can.CanError, ValueError, OSError):
        return kwargs


def describe(bus: can.BusABC, kwargs: dict[str, Any]) -> str:
    """The interface and channel a bus was opened on (python-can's configuration resolved), and the
    bus's own description where it has one."""
    resolved = resolved_config(kwargs)
    text = f"interface {resolved.get('interface')}, channel {resolved.get('channel')}"
    info = bus.channel_info
    return text if info in ("", "unknown") else f"{text} ({info})"


def failure_cause(exc: BaseException, channel: str) -> str:
    """A bus exception in words: what its errno means on `channel` (CAUSES), then python-can's text.
    python-can's socketcan reports a send that found no room within its timeout as "Transmit buffer
    full", without an errno: a full transmit queue too."""
    code = getattr(exc, "error_code", None)
    if code is None and isinstance(exc.__cause__, OSError):
        code = exc.__cause__.errno
    if code is None and "buffer full" in str(exc).lower():
        code = errno.ENOBUFS
    cause = CAUSES.get(code) if code is not None else None
    return f"{cause.format(channel=channel)} ({exc})" if cause else f"{type(exc).__name__}: {exc}"


class CanLog:
    """All CAN traffic into a .blf, .asc or candump .log file via python-can's Logger, off the loop thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in LOG_SUFFIXES:
            formats = ", ".join(LOG_SUFFIXES)
            raise CanOpenError(f"--can-log {str(path)!r}: unknown format {self.path.suffix!r}; use {formats}")
        try:
            self._logger = can.Logger(self.path)
        except (OSError, ValueError) as exc:
            raise CanOpenError(f"cannot write CAN log {str(path)!r}: {exc}") from None
        self._queue: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self.failed: str | None = None
        self._thread = threading.Thread(target=self._run, name="vtrack-can-log", daemon=True)
        self._thread.start()

    def put(self, msg: can.Message) -> None:
        """Queue a frame (received or sent) for the log."""
        if self.failed is None:
            self._queue.put(msg)

    def _run(self) -> None:
        while (msg := self._queue.get()) is not None:
            if self.failed is not None:
                continue
            try:
                self._logger.on_message_received(msg)
            except Exception as exc:  # any writer failure stops the log, never the loop
                self.failed = f"{type(exc).__name__}: {exc}"
                log.warning("CAN log %s stopped (control goes on): %s", self.path, self.failed)

    def close(self) -> None:
        """Write what is queued and close the file."""
        self._queue.put(None)
        self._thread.join(10.0)
        try:
            self._logger.stop()
        except (OSError, ValueError) as exc:
            log.warning("closing CAN log %s: %s", self.path, exc)


class _StampingListener(can.Listener):
    """Stamp each frame with the loop clock on receipt; report bus errors to the owner."""

    def __init__(self, owner: CanIO) -> None:
        self._owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        self._owner._received(msg)

    def on_error(self, exc: Exception) -> None:
        self._owner._bus_failed(failure_cause(exc, self._owner.channel))
        self._owner._stopping.wait(0.05)  # do not spin on a dead bus until the supervisor takes it down


class CanIO:
    """The service's bus: `drain()` the stamped frames, `send()` commands; reopened after bus errors."""

    def __init__(
        self,
        config: CanConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        bus_factory: Callable[[], can.BusABC] | None = None,
        can_log: CanLog | None = None,
    ) -> None:
        self._config = config
        self._clock = clock
        self._factory = bus_factory or (lambda: open_bus(config))
        self._can_log = can_log
        self._rx: queue.SimpleQueue[Stamped] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._sent: dict[tuple[int, bytes], int] = {}  # frames sent whose echo may still come back
        self._sent_lock = threading.Lock()
        self._failure = threading.Event()
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._episode_since: float | None = None  # loop-clock time the current bus fault began
        self._backoff = config.reopen_min_s
        self.channel = str(resolved_config(config.bus_kwargs()).get("channel") or "?")
        self.errors = 0  # bus fault episodes (exceptions, bus-off), each counted and logged once
        self.error_frames = 0
        self.reopens = 0
        self.tx_failed = 0
        self.last_error: str | None = None

    @property
    def healthy(self) -> bool:
        """True while the bus is open and no error awaits recovery."""
        return self._bus is not None and not self._failure.is_set()

    @property
    def channel_info(self) -> str:
        """The open bus's description (for logs and status)."""
        bus = self._bus
        return describe(bus, self._config.bus_kwargs()) if bus is not None else "closed"

    def start(self) -> None:
        """Open the bus (raising CanOpenError on failure) and start receiving and supervising."""
        self._attach(self._factory())
        self._supervisor = threading.Thread(target=self._supervise, name="vtrack-can-supervisor", daemon=True)
        self._supervisor.start()

    def _attach(self, bus: can.BusABC) -> None:
        with self._lock:
            self._bus = bus
            self._notifier = can.Notifier(bus, [_StampingListener(self)], timeout=0.1)

    def _detach(self) -> None:
        with self._lock:
            bus, notifier = self._bus, self._notifier
            self._bus = self._notifier = None
        if notifier is not None:
            notifier.stop(timeout=1.0)
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.debug("shutting down a failed bus: %s", exc)

    def _received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self._bus_failed("bus-off error frame")
            return
        now = self._clock()
        stamp = msg.timestamp - (time.time() - now)  # the bus's receive time on the loop clock
        self._rx.put((stamp if now - MAX_STAMP_AGE_S <= stamp <= now else now, msg))
        if self._can_log is not None and not self._is_echo(msg):
            msg.is_rx = True  # SocketCAN marks frames of other local sockets (vcan) as not received
            self._can_log.put(msg)

    def _remember_sent(self, msg: can.Message) -> None:
        key = (msg.arbitration_id, bytes(msg.data))
        with self._sent_lock:
            sent = self._sent
            sent[key] = sent.pop(key, 0) + 1  # newest last
            while len(sent) > ECHOES_KEPT:
                del sent[next(iter(sent))]

    def _is_echo(self, msg: can.Message) -> bool:
        """A received frame identical (ID and bytes, counter and CRC included) to one we sent."""
        key = (msg.arbitration_id, bytes(msg.data))
        with self._sent_lock:
            count = self._sent.pop(key, 0)
            if count > 1:
                self._sent[key] = count - 1
        return count > 0

    def _bus_failed(self, reason: str) -> None:
        if self._failure.is_set():
            return
        self.last_error = reason
        if self._episode_since is None:
            self._episode_since = self._clock()
            self.errors += 1
            log.error("CAN bus error (braking, reopening): %s", reason)
        else:  # the reopened bus still fails: the same episode
            log.debug("CAN bus still failing: %s", reason)
        self._failure.set()

    def _bus_working(self) -> None:
        """A frame went out: the fault episode, if any, is over."""
        since = self._episode_since
        if since is not None:
            self._episode_since = None
            self._backoff = self._config.reopen_min_s
            log.info("CAN bus working again after %.1f s (%d reopen(s) so far)", self._clock() - since,
                     self.reopens)

    def _supervise(self) -> None:
        while not self._stopping.is_set():
            if not self._failure.wait(0.2):
                continue
            if self._stopping.is_set():
                return
            self._detach()
            while not self._stopping.wait(self._backoff):
                self._backoff = min(2.0 * self._backoff, self._config.reopen_max_s)
                try:
                    bus = self._factory()
                except CanOpenError as exc:
                    log.debug("CAN bus still unavailable, next attempt in %.1f s: %s", self._backoff, exc)
                    continue
                self._attach(bus)
                self.reopens += 1
                log.debug("CAN bus reopened: %s", describe(bus, self._config.bus_kwargs()))
                self._failure.clear()
                break

    def drain(self) -> list[Stamped]:
        """Every frame received since the last call, oldest first, with its receipt time."""
        out: list[Stamped] = []
        rx = self._rx
        while True:
            try:
                out.append(rx.get_nowait())
            except queue.Empty:
                return out

    def send(self, messages: Iterable[can.Message]) -> int:
        """Send frames; returns how many went out (none while the bus is down)."""
        sent = 0
        with self._lock:
            bus = self._bus
        for msg in messages:
            if bus is None or self._failure.is_set():
                self.tx_failed += 1
                continue
            msg.is_rx = False
            if self._can_log is not None:
                self._remember_sent(msg)  # before sending: the echo may be back before send() returns
            try:
                bus.send(msg, timeout=SEND_TIMEOUT_S)
            except can.CanError as exc:
                self.tx_failed += 1
                self._bus_failed(f"send failed: {failure_cause(exc, self.channel)}")
                continue
            sent += 1
            if self._can_log is not None:
                msg.timestamp = time.time()  # the frame is gone: its stamp now serves the log alone
                self._can_log.put(msg)
        if sent and self._episode_since is not None:
            self._bus_working()
        return sent

    def stop(self) -> None:
        """Stop receiving and close the bus."""
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join(2.0)
        self._detach()

    def status(self) -> dict[str, Any]:
        """Counters for telemetry."""
        return {
            "healthy": self.healthy,
            "errors": self.errors,
            "error_frames": self.error_frames,
            "reopens": self.reopens,
            "tx_failed": self.tx_failed,
            "last_error": self.last_error,
        }
