"""`vtrack-bridge` wired together: CAN I/O, the control loop on its scheduler, zenoh, rerun, sd_notify.

Threads: the main thread runs the loop on absolute deadlines and owns the ControlLoop; python-can's
Notifier, the CAN supervisor, zenoh's session and query worker, the recorder and the CAN log each have
their own, and reach the loop only through queues. A trajectory upload is parsed and validated in the
zenoh worker (it can be 10 MB) and only its acceptance runs in the loop thread, between two cycles.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from bridge.can_io import CanIO, CanLog
from bridge.config import BridgeConfig
from bridge.loop import ControlLoop, PreparedUpload
from bridge.realtime import RealtimeState, SlackCollector, apply, log_off_thread
from bridge.scheduler import Scheduler
from bridge.sdnotify import Notifier, watchdog_interval_s
from bridge.sensor_gaps import slower_than_firmware
from bridge.zenoh_api import ZenohApi, default_config
from firmware_protocol.codec import COMMAND_TIMEOUT_S

if TYPE_CHECKING:
    from bridge.recorder import Recorder

log = logging.getLogger(__name__)

BRAKE_ON_EXIT_S = 0.3  # brake commands sent after SIGTERM before exiting (the firmware then times out)
OVERRUN_REPORT_S = 10.0  # at most one warning per this long on where an overrunning cycle's time went

Request = tuple[str, PreparedUpload | bytes]


class Service:
    """The vehicle service; `run()` blocks until `request_stop()` (SIGTERM), then brakes and returns 0."""

    def __init__(
        self,
        config: BridgeConfig,
        *,
        zenoh_config: Callable[[], zenoh.Config] = default_config,
        log_dir: str | Path | None = None,
        can_log: str | Path | None = None,
    ) -> None:
        self.config = config
        self._t0 = time.monotonic()
        self.clock: Callable[[], float] = lambda: time.monotonic() - self._t0
        self.loop = ControlLoop(config)
        self._can_log = CanLog(can_log) if can_log else None
        self.can = CanIO(config.can, clock=self.clock, can_log=self._can_log)
        self.api = ZenohApi(config.vehicle_id, self._handle, config_factory=zenoh_config,
                            retry_s=config.zenoh.retry_s)
        self._log_dir = Path(log_dir) if log_dir else (Path(config.log.dir) if config.log.dir else None)
        self.recorder: Recorder | None = None
        self.notifier = Notifier()  # $NOTIFY_SOCKET, when systemd runs the service
        self._requests: queue.SimpleQueue[tuple[Request, concurrent.futures.Future[dict[str, Any]]]] = (
            queue.SimpleQueue())
        self._stop = threading.Event()
        self._collector = SlackCollector(config.realtime.gc_in_slack)
        self.realtime = RealtimeState()
        self._overruns_unreported = 0
        self._next_overrun_report = 0.0
        self._bus_episodes_seen = 0  # CanIO.errors the loop has been told of

    def request_stop(self) -> None:
        """Ask the loop to brake and exit (safe from a signal handler)."""
        self._stop.set()

    # -- zenoh worker side -----------------------------------------------------------------------

    def _handle(self, kind: str, payload: bytes) -> dict[str, Any]:
        """Runs in the zenoh worker thread: validate off the loop, then wait for the loop's verdict."""
        request: Request
        if kind == "trajectory":
            request = ("upload", self.loop.prepare_upload(payload))
        else:
            request = ("command", payload)
        future: concurrent.futures.Future[dict[str, Any]] = concurrent.futures.Future()
        self._requests.put((request, future))
        try:
            return future.result(timeout=self.config.zenoh.reply_timeout_s)
        except concurrent.futures.TimeoutError:
            future.cancel()
            return {"accepted": False,
                    "error": "the control loop did not answer in time; nothing was changed"}

    def _serve_requests(self, now: float) -> None:
        while True:
            try:
                (kind, body), future = self._requests.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue  # the caller gave up waiting: it was told nothing changed
            if kind == "upload":
                assert isinstance(body, PreparedUpload)
                future.set_result(self.loop.accept_upload(body, now))
            else:
                assert isinstance(body, bytes)
                future.set_result(self.loop.command(body, now))

    # -- the loop --------------------------------------------------------------------------------

    def start(self) -> None:
        """Open the bus (CanOpenError if impossible), the recording, and zenoh (in the background)."""
        late = slower_than_firmware(self.config.sensors, self.config.period_s)
        if late:
            log.warning("sensors.*_timeout_s + sensors.hiccup_s: a dead sensor brakes later than the "
                        "firmware's %.0f ms command timeout (%s)", 1e3 * COMMAND_TIMEOUT_S, ", ".join(late))
        self.can.start()
        log.info("CAN bus open: %s", self.can.channel_info)
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            # rerun (with pyarrow) costs ~65 MB resident: it is loaded only when recording.
            from bridge.recorder import Recorder, recording_path

            path = recording_path(self._log_dir, self.config.vehicle_id)
            self.recorder = Recorder(path, vehicle_id=self.config.vehicle_id,
                                     strategy=self.loop.strategy.name, batch_s=self.config.log.batch_s,
                                     vehicle=self.config.vehicle)
            log.info("recording to %s", path)
        zenoh_up = self.api.start(wait_s=2.0)
        self.notifier.ready(self._status_line(zenoh_up))

    def _status_line(self, zenoh_up: bool | None = None) -> str:
        up = self.api.connected if zenoh_up is None else zenoh_up
        text = f"{self.loop.state.name}: {self.loop.reason}"
        return text if up else f"{text} (zenoh unreachable: {self.api.last_error})"

    def run(self) -> int:
        """Cycle until stopped; then brake for BRAKE_ON_EXIT_S, flush and close. Returns the exit code.

        The real-time measures apply to this thread (the loop's) once the other threads run, so none
        of them inherits the loop's priority; log records leave this thread through a queue."""
        listener = log_off_thread()
        previous_interval = sys.getswitchinterval()
        self.realtime = apply(self.config.realtime)
        self._collector.start()  # start-up objects (modules, zenoh, rerun) leave the collector
        scheduler = Scheduler(self.config.period_s, clock=self.clock)  # deadline 0: now
        try:
            self._cycle_until_stopped(scheduler)
            self.notifier.stopping(f"stopping: braking ({self.loop.state.name})")
            log.info("stopping: braking the crawler")
            self.loop.stopping = True  # a crawler that goes silent now is no fault: it is being stopped
            self.loop.command(b'{"command": "stop"}', self.clock())
            brake_until = self.clock() + BRAKE_ON_EXIT_S
            while self.clock() < brake_until:
                self._cycle(scheduler, serve=False)
            self.api.publish_status(self._with_wall(self.loop.status()))
        finally:
            sys.setswitchinterval(previous_interval)
            self._collector.stop()
            self.close()
            if listener is not None:
                listener.stop()
        return 0

    def _cycle_until_stopped(self, scheduler: Scheduler) -> None:
        telemetry_every = max(1, round(self.config.rate_hz / self.config.zenoh.telemetry_hz))
        interval = watchdog_interval_s()
        watchdog_every = max(1, int(interval * self.config.rate_hz)) if interval else 0
        stats_every = max(1, round(self.config.rate_hz))  # the percentiles once a second
        seen_changes = self.loop.status_changes
        cycle = 0
        while not self._stop.is_set():
            self._cycle(scheduler, serve=True)
            cycle += 1
            if self.loop.status_changes != seen_changes:
                seen_changes = self.loop.status_changes
                self.api.publish_status(self._with_wall(self.loop.status()))
                self.notifier.status(self._status_line())
            if cycle % stats_every == 0:
                self.loop.timing = scheduler.stats()
            if cycle % telemetry_every == 0:
                telemetry = self.loop.telemetry(self.clock())
                telemetry["realtime"] = self.realtime.as_dict()
                telemetry["can"] = self.can.status()
                self.api.publish_telemetry(self._with_wall(telemetry))
            if watchdog_every and cycle % watchdog_every == 0:
                self.notifier.watchdog()

    def _with_wall(self, message: dict[str, Any]) -> dict[str, Any]:
        """Add "wall": the Unix time of the message's vehicle time `t` (to line runs up with other logs)."""
        message["wall"] = time.time() - (self.clock() - message["t"])
        return message

    def _cycle(self, scheduler: Scheduler, *, serve: bool) -> None:
        now = scheduler.wait()
        cpu = time.thread_time()
        loop = self.loop
        if serve:
            self._serve_requests(now)
        # An episode the supervisor reopened from between two cycles (a bus-off frame) still reaches the loop.
        episodes = self.can.errors
        missed, self._bus_episodes_seen = episodes != self._bus_episodes_seen, episodes
        loop.note_bus(self.can.healthy and not missed, self.can.last_error)
        loop.read(self.can.drain())
        loop.update(now)
        frames = loop.write(self.clock())
        compute = self.clock() - now  # read, estimation, prediction, control, the frames
        compute_cpu = time.thread_time() - cpu  # the same, on this thread's CPU clock (no waits for the GIL)
        stamp = time.time()
        for frame in frames:
            frame.timestamp = stamp
        self.can.send(frames)
        sent = self.clock()
        loop.period_ms = 1e3 * scheduler.latest_period_s
        events, paths = loop.drain_events()
        if self.recorder is not None:
            assert loop.last_cycle is not None
            self.recorder.record(loop.last_cycle)
            for event in events:
                self.recorder.event(event)
            for path in paths:
                self.recorder.desired_path(path)
        recorded = self.clock()
        gc_s = self._collector.collect()
        if scheduler.done(loop.latency_s, compute_s=compute, compute_cpu_s=compute_cpu, gc_s=gc_s):
            self._report_overrun(now, (scheduler.latest_lateness_s, compute, compute_cpu,
                                       sent - now - compute, recorded - sent, gc_s))

    def _report_overrun(self, now: float, parts: tuple[float, ...]) -> None:
        """Where an overrunning cycle's time went, logged at most once per OVERRUN_REPORT_S: a wall time
        well above the CPU time is a wait (for the GIL, or for a CPU)."""
        self._overruns_unreported += 1
        if now < self._next_overrun_report:
            return
        self._next_overrun_report = now + OVERRUN_REPORT_S
        late, compute, cpu, send, record, gc_s = (1e3 * v for v in parts)
        log.warning("cycle overran its period (%d overrun(s) since the last report): woke %.1f ms late, "
                    "read to write %.1f ms (%.1f ms CPU), CAN send %.1f ms, recording %.1f ms, collection "
                    "%.1f ms", self._overruns_unreported, late, compute, cpu, send, record, gc_s)
        self._overruns_unreported = 0

    @property
    def recording_failed(self) -> bool:
        """The rerun recording stopped on a write error (disk full) during the run."""
        return self.recorder is not None and self.recorder.failed is not None

    def close(self) -> None:
        """Close zenoh (the liveliness token goes), the recording, the CAN log and the bus."""
        self.api.close()
        if self.recorder is not None:
            self.recorder.close()
        self.can.stop()
        if self._can_log is not None:
            self._can_log.close()
        self.notifier.close()
