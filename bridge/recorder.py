"""The run's rerun recording (docs/recording.md), written from a background thread.

The loop only appends to a queue (well under a microsecond's worth of work, never blocking); the thread
turns batches of cycle records into columns (`send_columns`), logs events and desired paths, and
flushes. How it looks in the viewer (layout, colours, the map's static scene): recording/view.py.
When the file sink fails (disk full, file too large, I/O error) recording stops with one warning and
everything after is dropped: control goes on.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from firmware_protocol.messages import BridgeState
from recording.layout import APPLICATION_ID, strips_column
from recording.records import CycleRecord, DesiredPath, Event, GroundRegion
from recording.truth import TruthColumns, TruthSample
from recording.view import (
    DESIRED_Z,
    TIMELINE,
    VEHICLE_Z,
    blueprint,
    log_map,
    log_static_scene,
    path_bounds,
)
from vtrack.geometry import path_segments, unwrap_from
from vtrack.vehicle import VehicleParams

log = logging.getLogger(__name__)

_LEVELS = {"INFO": rr.TextLogLevel.INFO, "WARN": rr.TextLogLevel.WARN, "ERROR": rr.TextLogLevel.ERROR}
_STOP = object()
FLUSH_TIMEOUT_S = 3.0  # a batch reaches a healthy file in milliseconds; longer means the sink is stuck


def recording_path(log_dir: str | Path, vehicle_id: str, when: datetime | None = None) -> Path:
    """`<log_dir>/<vehicle-id>-<UTC timestamp YYYYmmddTHHMMSSZ>.rrd`."""
    stamp = (when or datetime.now(UTC)).astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(log_dir) / f"{vehicle_id}-{stamp}.rrd"


@dataclass(frozen=True, slots=True)
class _Truth:
    sample: TruthSample


@dataclass(frozen=True, slots=True)
class _GroundMap:
    default: str
    regions: tuple[GroundRegion, ...]


class _Columns:
    """Cycle records to column batches, carrying across batches what must continue: the paths' last
    points and the unwrapped angles."""

    def __init__(self) -> None:
        self._last: dict[str, Any] = {}
        self.error_extent_cm: tuple[float, float] | None = None  # of error/{x,y,position}_cm so far

    def _continued(self, key: str, value: np.ndarray) -> Any:
        previous = self._last.get(key)
        self._last[key] = value[-1]
        return previous

    def __call__(self, records: list[CycleRecord]) -> list[tuple[str, np.ndarray, object]]:
        """(entity path, times, column batch) for every entity of a batch of records."""
        out: list[tuple[str, np.ndarray, object]] = []
        t = np.fromiter((r.t for r in records), float, len(records))

        def scalars(path: str, values: Sequence[float] | np.ndarray, times: np.ndarray = t,
                    scale: float = 1.0) -> None:
            out.append((path, times, rr.Scalars.columns(scalars=scale * np.asarray(values, dtype=float))))

        def angle(path: str, values: Sequence[float] | np.ndarray, times: np.ndarray = t) -> None:
            unwrapped = unwrap_from(np.asarray(values, dtype=float), self._last.get(path))
            self._last[path] = unwrapped[-1]
            scalars(path, unwrapped, times)

        def path(entity: str, xy: Sequence[tuple[float, float]]) -> None:
            xy = np.asarray(xy, dtype=float).reshape(-1, 2)
            out.append((entity, t, strips_column(path_segments(xy, self._continued(entity, xy)))))

        path("world/path/estimate", [(r.x, r.y) for r in records])
        path("world/path/virtual_centre", [r.virtual_centre for r in records])
        half = 0.5 * np.array([r.theta for r in records])
        out.append(("world/vehicle", t, rr.Transform3D.columns(
            translation=[(r.x, r.y, VEHICLE_Z) for r in records],
            quaternion=np.column_stack([0 * half, 0 * half, np.sin(half), np.cos(half)]))))
        o_prime = np.zeros((len(records), 2, 3))  # centre to O' in the body frame
        o_prime[:, 1, :2] = [r.predicted[:2] for r in records]
        out.append(("world/vehicle/o_prime", t, strips_column(o_prime)))
        scalars("pose/x", [r.x for r in records])
        scalars("pose/y", [r.y for r in records])
        angle("pose/theta", [r.theta for r in records])
        for name in ("v_ox", "v_oy", "omega"):
            scalars(f"velocity/{name}", [getattr(r, name) for r in records])
        scalars("belt/cmd/left", [r.cmd_left for r in records])
        scalars("belt/cmd/right", [r.cmd_right for r in records])
        scalars("belt/speed/left", [r.belt_left for r in records])
        scalars("belt/speed/right", [r.belt_right for r in records])
        for i, name in enumerate(("x_cm", "y_cm", "tread_cm")):
            scalars(f"virtual/predicted/{name}", [r.predicted[i] for r in records], scale=100.0)
        scalars("state", [float(r.state) for r in records])
        codes = [r.state for r in records]
        changes = [i for i, c in enumerate(codes) if c != (codes[i - 1] if i else self._last.get("state"))]
        self._last["state"] = codes[-1]
        if changes:
            out.append(("state/name", t[changes], rr.StateChange.columns(
                state=[_state_name(codes[i]) for i in changes])))
        scalars("loop/period_ms", [r.period_ms for r in records])
        scalars("loop/latency_ms", [r.latency_ms for r in records])

        def optional(field: str) -> tuple[np.ndarray, np.ndarray] | None:
            """(times, rows) of a tuple field at the cycles that have one, None when none has."""
            having = [r for r in records if getattr(r, field) is not None]
            if not having:
                return None
            times = np.fromiter((r.t for r in having), float, len(having))
            return times, np.asarray([getattr(r, field) for r in having], dtype=float)

        if (error := optional("error")) is not None:
            te, rows = error
            scalars("error/x_cm", rows[:, 0], te, 100.0)
            scalars("error/y_cm", rows[:, 1], te, 100.0)
            scalars("error/position_cm", np.hypot(rows[:, 0], rows[:, 1]), te, 100.0)
            scalars("error/heading_deg", rows[:, 2], te, 180.0 / math.pi)
            shown = 100.0 * np.column_stack([rows[:, :2], np.hypot(rows[:, 0], rows[:, 1])])
            low, high = float(np.nanmin(shown)), float(np.nanmax(shown))
            if self.error_extent_cm is not None:
                low, high = min(low, self.error_extent_cm[0]), max(high, self.error_extent_cm[1])
            self.error_extent_cm = (low, high)
        if (desired := optional("desired")) is not None:
            td, rows = desired
            scalars("desired/x", rows[:, 0], td)
            scalars("desired/y", rows[:, 1], td)
            angle("desired/theta", rows[:, 2], td)
        if (measured := optional("measured")) is not None:
            for i, name in enumerate(("x_cm", "y_cm", "tread_cm")):
                scalars(f"virtual/measured/{name}", measured[1][:, i], measured[0], 100.0)
        if (sphere := optional("sphere")) is not None:
            scalars("sphere/beta", sphere[1][:, 0], sphere[0])
            scalars("sphere/gamma", sphere[1][:, 1], sphere[0])
        if (spread := optional("predicted_std")) is not None:
            for i, name in enumerate(("x_cm", "y_cm", "tread_cm")):
                scalars(f"virtual/predicted_std/{name}", spread[1][:, i], spread[0], 100.0)
        return out


def _state_name(code: int) -> str:
    try:
        return BridgeState(code).name
    except ValueError:
        return f"state {code}"


class Recorder:
    """One rerun recording per run, in a file; `record`/`event`/`path` never block the caller."""

    def __init__(
        self,
        path: str | Path,
        *,
        vehicle_id: str,
        strategy: str,
        batch_s: float = 0.5,
        max_queue: int = 100_000,
        viewer_url: str | None = None,
        vehicle: VehicleParams | None = None,
    ) -> None:
        """`vehicle` gives the outline drawn on the map (default: vtrack's crawler). `viewer_url` (e.g.
        rerun+http://127.0.0.1:9876/proxy) also streams the run to a live viewer, which must be
        listening: rerun's flush then waits for it, and a viewer that never answers stops the recording
        as a full disk does."""
        self.path = Path(path)
        self._batch_s = batch_s
        self._max_queue = max_queue
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._trajectory_ids: list[str] = []
        self._vehicle_id = vehicle_id
        self._strategy = strategy
        self.dropped = 0
        self.failed: str | None = None
        self._columns = _Columns()
        self._truth_columns: TruthColumns | None = None
        self._ground_map: _GroundMap | None = None
        self._desired: list[np.ndarray] = []  # every accepted path: the map's extent
        self._vehicle = vehicle or VehicleParams()
        self._rec = rr.RecordingStream(APPLICATION_ID)
        try:
            if viewer_url is None:
                self._rec.save(self.path, default_blueprint=blueprint())
            else:
                self._rec.set_sinks(rr.FileSink(self.path), rr.GrpcSink(viewer_url),
                                    default_blueprint=blueprint())
        except (RuntimeError, OSError) as exc:
            self._fail(f"cannot write {self.path}: {exc}")
        else:
            self.send_header()
        self._thread = threading.Thread(target=self._run, name="vtrack-recorder", daemon=True)
        self._thread.start()

    @property
    def active(self) -> bool:
        """False once recording has stopped (closed, or the sink failed)."""
        return self.failed is None and self._thread.is_alive()

    def _put(self, item: object) -> None:
        if self.failed is not None:
            return
        if self._queue.qsize() >= self._max_queue:
            self.dropped += 1
            return
        self._queue.put(item)

    def record(self, record: CycleRecord) -> None:
        """Queue a cycle record."""
        self._put(record)

    def event(self, event: Event) -> None:
        """Queue an event (TextLog on `events`)."""
        self._put(event)

    def desired_path(self, path: DesiredPath) -> None:
        """Queue an accepted trajectory's path (LineStrips3D on `world/path/desired`)."""
        self._put(path)

    def ground_map(self, default: str, regions: Sequence[GroundRegion]) -> None:
        """The ground of a simulated run: drawn under the paths (`world/ground`) once a path is known."""
        self._put(_GroundMap(default, tuple(regions)))

    def truth(self, sample: TruthSample) -> None:
        """Queue the simulator's ground truth at a cycle (lockstep runs: vehicle time = simulation time)."""
        self._put(_Truth(sample))

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, finish the file and stop the thread."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
        if self.failed is None:
            try:
                self._rec.flush(timeout_sec=timeout_s)
            except RuntimeError as exc:
                self._fail(str(exc))
        if self.failed is None:
            self._rec.disconnect()  # (a failed sink can make this wait; the stream is just dropped then)

    def _fail(self, reason: str) -> None:
        if self.failed is None:
            self.failed = reason
            log.warning("rerun recording stopped (control goes on): %s", reason)

    def send_header(self) -> None:
        """The recording's name, properties and static scene (again after the stream's sinks changed)."""
        self._rec.send_recording_name(self.path.stem)
        self._send_properties()
        log_static_scene(self._rec, self._vehicle)

    def _send_properties(self) -> None:
        values: dict[str, object] = {"vehicle_id": self._vehicle_id, "strategy": self._strategy}
        if self._trajectory_ids:
            values["trajectory_ids"] = list(self._trajectory_ids)
        self._rec.send_property("vtrack", rr.AnyValues(**values))

    def _run(self) -> None:
        pending: list[CycleRecord] = []
        truths: list[TruthSample] = []
        next_flush = time.monotonic() + self._batch_s
        stop = False
        while not stop:
            # A batch is due at next_flush, and then goes right after the next cycle's record: its rerun
            # and numpy calls, which hold the GIL, fall in the loop's slack rather than across its next
            # wake-up. Without records (the loop stopped recording) it goes a batch interval later.
            now = time.monotonic()
            late = next_flush + self._batch_s
            try:
                item = self._queue.get(timeout=max(0.0, (next_flush if now < next_flush else late) - now))
            except queue.Empty:
                item = None
            if item is _STOP:
                stop = True
            elif isinstance(item, CycleRecord):
                pending.append(item)
            elif isinstance(item, _Truth):
                truths.append(item.sample)
            elif item is not None and self.failed is None:
                self._write(lambda item=item: self._log_item(item))
            now = time.monotonic()
            if stop or (isinstance(item, CycleRecord) and now >= next_flush) or now >= late:
                if (pending or truths) and self.failed is None:
                    batch, pending, truth, truths = pending, [], truths, []
                    self._write(lambda batch=batch, truth=truth: self._send_batch(batch, truth), flush=True)
                if stop and self.failed is None:
                    self._write(self._send_blueprint, flush=True)
                pending.clear()
                truths.clear()
                next_flush = time.monotonic() + self._batch_s

    def _write(self, action: Callable[[], None], *, flush: bool = False) -> None:
        try:
            action()
            if flush:
                self._rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except (RuntimeError, OSError, ValueError) as exc:
            self._fail(str(exc))

    def _send_batch(self, batch: list[CycleRecord], truth: list[TruthSample]) -> None:
        columns = self._columns(batch) if batch else []
        if truth:
            if self._truth_columns is None:
                self._truth_columns = TruthColumns()
            t = np.fromiter((s.t for s in truth), float, len(truth))
            for entity, rows, column in self._truth_columns(truth):
                columns.append((entity, t[rows], column))
        for entity, times, column in columns:
            self._rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=times)], columns=column)

    def _log_item(self, item: object) -> None:
        if isinstance(item, Event):
            self._rec.set_time(TIMELINE, duration=item.t)
            level = _LEVELS.get(item.level, rr.TextLogLevel.INFO)
            self._rec.log("events", rr.TextLog(item.text, level=level))
        elif isinstance(item, DesiredPath):
            self._rec.set_time(TIMELINE, duration=item.t)
            xy = np.asarray(item.xy, dtype=float).reshape(-1, 2)
            strip = np.column_stack([xy, np.full(len(xy), DESIRED_Z)])
            self._rec.log("world/path/desired", rr.LineStrips3D([strip]))
            self._trajectory_ids.append(item.trajectory_id)
            self._send_properties()
            self._desired.append(xy)
            self._draw_map()
            self._send_blueprint()
        elif isinstance(item, _GroundMap):
            self._ground_map = item
            self._draw_map()

    def _draw_map(self) -> None:
        """The ground and the legend under the paths so far."""
        if self._desired:
            ground = self._ground_map
            log_map(self._rec, path_bounds(self._desired), None if ground is None else ground.default,
                    () if ground is None else ground.regions)

    def _send_blueprint(self) -> None:
        """The default layout again, with the map's eye above the paths and the error plot's range
        fitted to the errors so far (rerun labels a range under one unit with "0" alone)."""
        bounds = path_bounds(self._desired) if self._desired else None
        self._rec.send_blueprint(blueprint(bounds, self._columns.error_extent_cm), make_active=False,
                                 make_default=True)
