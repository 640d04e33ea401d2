"""What a run's recording holds, read back with rerun's own reader (rerun.chunk.RrdReader) by the
entity paths of the recording schema (docs/recording.md), and the run's summary: duration, states,
faults, tracking errors (overall and per trajectory) and, for a simulated run that recorded the ground
truth, the true tracking error (`truth/*` against `desired/*`) and the state estimate's error (`pose/*`
against `truth/*`).

A file that ends early (the vehicle service killed mid-run, or a recording still being written) is read
up to its last complete message, and says so. Figures come out in SI units whatever the file's units.
"""

from __future__ import annotations

import math
import struct
import tempfile
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from firmware_protocol.messages import BridgeState
from harness.errors import EXIT_ERROR, CliError
from recording.layout import APPLICATION_ID, TIMELINE

PROPERTIES = "/__properties/vtrack"
LOG_TIME = "log_time"  # rerun's own wall-clock timeline, on what is logged one at a time
# Entities in display units, read back in SI: file entity -> (SI entity, scale to SI).
TO_SI = {"/error/position_cm": ("/error/position", 0.01), "/error/x_cm": ("/error/x", 0.01),
         "/error/y_cm": ("/error/y", 0.01), "/error/heading_deg": ("/error/theta", math.pi / 180.0),
         **{f"/virtual/{kind}/{name}_cm": (f"/virtual/{kind}/{name}", 0.01)
            for kind in ("predicted", "measured", "predicted_std") for name in ("x", "y", "tread")}}
_TRUE_ROBOT = ("/truth/virtual/x", "/truth/virtual/y", "/truth/virtual/tread", "/truth/velocity/omega")
_ROBOTS = {"controller": "/virtual/predicted", "eq6": "/virtual/measured"}  # in SI, after TO_SI
_RRD_MAGIC = b"RRF2"
_RRD_HEADER = 12  # magic, version, options
_MESSAGE_HEADER = struct.Struct("<QQ")  # kind, payload length
_END_OF_STREAM = 0


@dataclass(frozen=True, slots=True)
class Series:
    """One entity's samples on the vehicle-time timeline (s), with their values."""

    t: np.ndarray
    values: list[Any]


@dataclass(frozen=True, slots=True)
class Recording:
    """What the summary needs from a recording file."""

    series: dict[str, Series]  # entity path -> samples (temporal data only)
    properties: dict[str, Any]  # the recording's `vtrack` properties: vehicle_id, strategy, trajectory_ids
    t_first: float | None  # first and last vehicle time of any sample (s)
    t_last: float | None
    has_blueprint: bool
    static: dict[str, dict[str, Any]] = field(default_factory=dict)  # /world/... -> static components
    ends_early: bool = False  # the file stops before rerun's end-of-stream marker
    # wall clock minus vehicle time (s), the smallest over what was logged one at a time with both (`log_time`
    # beside `vehicle_time`: events, desired paths); None without any
    wall_offset_s: float | None = None


@dataclass(frozen=True, slots=True)
class ErrorFigures:
    """Tracking error of the vehicle centre over some cycles (m, rad)."""

    rms_m: float
    max_m: float
    heading_rms_rad: float | None
    samples: int


@dataclass(frozen=True, slots=True)
class RunSummary:
    """The printed summary of a run."""

    vehicle_id: str | None
    strategy: str | None
    start_s: float
    duration_s: float
    states: list[tuple[str, float, float]]  # (state, from, to) in vehicle time (s)
    time_in_state_s: dict[str, float]
    faults: list[tuple[float, str]]
    trajectories: list[tuple[str, float, ErrorFigures | None]]  # (id, start, its errors)
    error: ErrorFigures | None
    events: int
    ends_early: bool = False  # the file stops before rerun's end-of-stream marker
    true_error: ErrorFigures | None = None  # the ground truth against the desired trajectory
    estimate_error: ErrorFigures | None = None  # the state estimate against the ground truth
    # RMS errors (m) of the controller's virtual robot and of Eq. 6 against the true one, when recorded
    parameter_errors: dict[str, dict[str, float | int]] | None = None


def complete_length(path: Path) -> tuple[int, bool]:
    """(bytes up to the last complete message, whether the stream's end marker is among them) of an
    .rrd file, from rerun's framing: a 12-byte header, then messages of (kind u64, length u64, payload).
    A file that is not framed so counts as whole (rerun's reader then judges it)."""
    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(_RRD_MAGIC)) != _RRD_MAGIC:
            return size, True
        offset = _RRD_HEADER
        while offset + _MESSAGE_HEADER.size <= size:
            f.seek(offset)
            kind, length = _MESSAGE_HEADER.unpack(f.read(_MESSAGE_HEADER.size))
            end = offset + _MESSAGE_HEADER.size + length
            if end > size:
                return offset, False
            if kind == _END_OF_STREAM:
                return size, True  # (a footer follows the end marker)
            offset = end
    return offset, False


def read_recording(path: str | Path) -> Recording:
    """Read a recording back with rerun.chunk.RrdReader; a CliError when it cannot be read or is not a
    vtrack run. A file that ends early is read up to its last complete message (`ends_early`)."""
    path = Path(path)
    if not path.is_file():
        raise CliError(f"{path}: no such recording", EXIT_ERROR)
    try:
        length, ended = complete_length(path)
    except OSError as exc:
        raise CliError(f"{path}: cannot read: {exc}", EXIT_ERROR) from None
    if length < path.stat().st_size:  # a partly written last message: read the whole ones (a copy)
        with tempfile.TemporaryDirectory(prefix="vtrack-review-") as tmp:
            prefix = Path(tmp) / path.name
            with path.open("rb") as src:
                prefix.write_bytes(src.read(length))
            recording = _read(prefix, path, ended)
    else:
        recording = _read(path, path, ended)
    if recording.t_first is None:
        raise CliError(f"{path}: a vtrack recording without any sample on the {TIMELINE} timeline "
                       "(the run ended before its first cycle was written)", EXIT_ERROR)
    return recording if ended else replace(recording, ends_early=True)


def _read(path: Path, shown: Path, ended: bool) -> Recording:
    from rerun.chunk import RrdReader  # a heavy import, needed only here

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer": a file that ends early still reads
            reader = RrdReader(path)
            applications = sorted({r.application_id for r in reader.recordings()})
            has_blueprint = bool(reader.blueprints())
            chunks = reader.stream().to_chunks()
    except (RuntimeError, ValueError, OSError) as exc:
        early = "" if ended else " (the file ends early, before a whole recording was written)"
        raise CliError(f"{shown}: not a readable rerun recording{early}: {exc}", EXIT_ERROR) from None
    if not applications:
        raise CliError(f"{shown}: holds no recording (the file stops before its first message)", EXIT_ERROR)
    if applications != [APPLICATION_ID]:
        found = ", ".join(repr(a) for a in applications) or "none"
        raise CliError(f"{shown}: a recording of application {found}, not a vtrack run recording "
                       f"(application {APPLICATION_ID!r}, written by vtrack-bridge or vtrack demo); "
                       "open it with rerun itself", EXIT_ERROR)
    times: dict[str, list[np.ndarray]] = {}
    values: dict[str, list[Any]] = {}
    static: dict[str, dict[str, Any]] = {}
    properties: dict[str, Any] = {}
    bounds: list[float] = []
    offsets: list[float] = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = chunk.entity_path
        if entity == PROPERTIES:
            properties.update({n: _cell(batch.column(n).to_pylist()[-1]) for n in names
                               if not n.startswith("rerun.")})
            continue
        if batch.num_rows == 0:
            continue
        if TIMELINE not in names:
            if entity.startswith("/world/"):
                static.setdefault(entity, {}).update(
                    {n: batch.column(n).to_pylist()[-1] for n in names if not n.startswith("rerun.")})
            continue
        t_ns = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        t = t_ns / 1e9
        bounds += [float(t.min()), float(t.max())]
        if LOG_TIME in names:
            wall_ns = batch.column(LOG_TIME).cast(pa.int64()).to_numpy(zero_copy_only=False)
            offsets.append(float(np.min(wall_ns - t_ns)) / 1e9)
        scale = 1.0
        if entity in TO_SI:
            entity, scale = TO_SI[entity]
        if "Scalars:scalars" in names:
            rows: list[Any] = [_cell(v) for v in batch.column("Scalars:scalars").to_pylist()]
            if scale != 1.0:
                rows = [v * scale if isinstance(v, int | float) else v for v in rows]
        elif "TextLog:text" in names:
            texts = batch.column("TextLog:text").to_pylist()
            levels = (batch.column("TextLog:level").to_pylist() if "TextLog:level" in names
                      else [None] * len(texts))
            rows = [(_cell(lv), _cell(tx)) for lv, tx in zip(levels, texts, strict=True)]
        elif "LineStrips3D:strips" in names or "LineStrips2D:strips" in names:
            column = "LineStrips3D:strips" if "LineStrips3D:strips" in names else "LineStrips2D:strips"
            if entity != "/world/path/desired":
                continue  # the growing paths' segments: the same figures are in the scalars
            rows = batch.column(column).to_pylist()
        else:
            rows = [None] * len(t)
        times.setdefault(entity, []).append(t)
        values.setdefault(entity, []).extend(rows)
    series = {}
    for entity, parts in times.items():
        t = np.concatenate(parts)
        order = np.argsort(t, kind="stable")
        series[entity] = Series(t[order], [values[entity][i] for i in order])
    return Recording(series, properties, min(bounds, default=None), max(bounds, default=None), has_blueprint,
                     static=static, wall_offset_s=min(offsets, default=None))


def _cell(value: Any) -> Any:
    """A component cell is a batch (a list); a batch of one is its value."""
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def _state_name(code: Any) -> str:
    try:
        return BridgeState(round(code)).name
    except (ValueError, TypeError):
        return f"state {code!r}"


def _errors(position: np.ndarray, heading: np.ndarray | None) -> ErrorFigures | None:
    position = position[np.isfinite(position)]
    if position.size == 0:
        return None
    heading_rms = None
    if heading is not None:
        heading = heading[np.isfinite(heading)]
        heading_rms = float(np.sqrt(np.mean(heading**2))) if heading.size else None
    return ErrorFigures(float(np.sqrt(np.mean(position**2))), float(np.max(position)), heading_rms,
                        int(position.size))


def _numbers(series: Series | None) -> tuple[np.ndarray, np.ndarray]:
    if series is None:
        return np.empty(0), np.empty(0)
    v = np.array([x if isinstance(x, int | float) else math.nan for x in series.values], dtype=float)
    return series.t, v


def summarise(recording: Recording) -> RunSummary:
    """Duration, state segments, faults and tracking errors (overall and per trajectory) of a run."""
    s = recording.series
    t0 = recording.t_first if recording.t_first is not None else 0.0
    t1 = recording.t_last if recording.t_last is not None else t0
    states: list[tuple[str, float, float]] = []
    for t, code in zip(*_numbers(s.get("/state")), strict=True):
        name = _state_name(code)
        if states and states[-1][0] == name:
            continue
        if states:
            states[-1] = (states[-1][0], states[-1][1], float(t))
        states.append((name, float(t), t1))
    time_in: dict[str, float] = {}
    for name, start, end in states:
        time_in[name] = time_in.get(name, 0.0) + end - start

    events = s.get("/events")
    faults = [] if events is None else [
        (float(t), str(text)) for t, (level, text) in zip(events.t, events.values, strict=True)
        if level == "ERROR" and str(text).startswith("FAULT")]  # the schema's mark of a fault

    te, position = _numbers(s.get("/error/position"))
    if position.size == 0:  # fall back on the components
        te, ex = _numbers(s.get("/error/x"))
        _, ey = _numbers(s.get("/error/y"))
        position = np.hypot(ex, ey) if ex.size == ey.size else np.empty(0)
    th_t, heading = _numbers(s.get("/error/theta"))
    aligned = heading if th_t.size == te.size and np.array_equal(th_t, te) else None

    ids = recording.properties.get("trajectory_ids") or []
    ids = [ids] if isinstance(ids, str) else list(ids)
    desired = s.get("/world/path/desired")
    starts = [] if desired is None else [float(t) for t in desired.t]
    trajectories = []
    for k, start in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else math.inf
        mask = (te >= start) & (te < end)
        trajectories.append((str(ids[k]) if k < len(ids) else f"#{k + 1}", start,
                             _errors(position[mask], None if aligned is None else aligned[mask])))
    return RunSummary(
        vehicle_id=_text(recording.properties.get("vehicle_id")),
        strategy=_text(recording.properties.get("strategy")),
        start_s=t0, duration_s=t1 - t0, states=states, time_in_state_s=time_in, faults=faults,
        trajectories=trajectories, error=_errors(position, aligned),
        events=0 if events is None else len(events.t), ends_early=recording.ends_early,
        true_error=_pose_difference(s, "/truth", "/desired"),
        estimate_error=_pose_difference(s, "/pose", "/truth"),
        parameter_errors=_parameter_errors(s))


def _parameter_errors(series: dict[str, Series]) -> dict[str, dict[str, float | int]] | None:
    """RMS errors of the virtual robot the controller used (`virtual/predicted`) and of paper Eq. 6 on
    the estimate (`virtual/measured`) against the true one (`truth/virtual`), at the cycles turning at
    |true w| (`truth/velocity/omega`) >= 0.1 rad/s; None without the truth. The truth is clipped to the
    default crawler's parameter bounds, as the online sources clip theirs."""
    from vtrack.metrics import parameter_errors
    from vtrack.strategies import parameter_bounds
    from vtrack.vehicle import DEFAULT_VEHICLE

    parts = [_numbers(series.get(name)) for name in _TRUE_ROBOT]
    t = parts[0][0]
    if t.size == 0 or any(not np.array_equal(p[0], t) for p in parts[1:]):
        return None
    truth = np.column_stack([p[1] for p in parts])  # x_o', y_o', T', w
    out = {}
    for name, entity in _ROBOTS.items():
        robot = [_numbers(series.get(f"{entity}/{n}")) for n in ("x", "y", "tread")]
        if robot[0][0].size == 0 or any(not np.array_equal(r[0], robot[0][0]) for r in robot[1:]):
            continue
        it, ir = _common_times(t, robot[0][0])
        errors = parameter_errors(truth[it, :3], truth[it, 3], np.column_stack([r[1] for r in robot])[ir],
                                  **parameter_bounds(DEFAULT_VEHICLE))
        if errors["samples"]:
            out[name] = errors
    return out or None


def _pose(series: dict[str, Series], entity: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(times, rows of x, y, theta) of a pose logged as three scalar series at the same times."""
    parts = [_numbers(series.get(f"{entity}/{name}")) for name in ("x", "y", "theta")]
    t = parts[0][0]
    if t.size == 0 or any(not np.array_equal(p[0], t) for p in parts[1:]):
        return None
    return t, np.column_stack([p[1] for p in parts])


def _common_times(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a and b of the times both have, to the microsecond: the loop's cycle time
    (k * period) and the simulator's (steps / rate) can differ in the last bit, and rerun truncates
    to nanoseconds."""
    _, ia, ib = np.intersect1d(np.round(a * 1e6), np.round(b * 1e6), assume_unique=True, return_indices=True)
    return ia, ib


def _pose_difference(series: dict[str, Series], entity: str, reference: str) -> ErrorFigures | None:
    """Position and heading error of one pose series against another, at the times both have."""
    a, b = _pose(series, entity), _pose(series, reference)
    if a is None or b is None:
        return None
    ia, ib = _common_times(a[0], b[0])
    d = a[1][ia] - b[1][ib]
    heading = np.angle(np.exp(1j * d[:, 2]))  # wrapped to (-pi, pi]
    return _errors(np.hypot(d[:, 0], d[:, 1]), heading)


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


def _figures(e: ErrorFigures) -> str:
    heading = "" if e.heading_rms_rad is None else f", heading RMS {math.degrees(e.heading_rms_rad):.2f} deg"
    return f"RMS {100 * e.rms_m:.2f} cm, max {100 * e.max_m:.2f} cm{heading} over {e.samples} cycles"


def format_summary(path: str | Path, summary: RunSummary) -> list[str]:
    """The summary as aligned lines."""
    lines = [f"recording    {path}"]
    if summary.ends_early:
        lines.append("             ENDS EARLY: no end-of-stream marker (the vehicle service was killed, "
                     "or is still writing); below is what was written up to then")
    if summary.vehicle_id is None and summary.strategy is None:
        lines.append("vehicle      not named: the recording has no vtrack properties (vehicle_id, strategy)")
    else:
        lines.append(f"vehicle      {summary.vehicle_id or 'not named'}   "
                     f"strategy {summary.strategy or 'not named'}")
    lines.append(f"duration     {summary.duration_s:.2f} s of vehicle time "
                 f"({summary.start_s:.2f} to {summary.start_s + summary.duration_s:.2f} s)")
    if summary.states:
        changes = (f"{name} {start:.2f} s" for name, start, _ in summary.states)
        spent = (f"{name} {t:.2f} s" for name, t in summary.time_in_state_s.items())
        lines.append("states       " + " -> ".join(changes))
        lines.append("time in      " + ", ".join(spent))
    else:
        lines.append("states       none recorded")
    for trajectory_id, start, errors in summary.trajectories:
        detail = _figures(errors) if errors else "no tracking-error samples"
        lines.append(f"trajectory   {trajectory_id} from {start:.2f} s: {detail}")
    lines.append(f"error        {_figures(summary.error) if summary.error else 'no tracking-error samples'}")
    if summary.true_error is not None:
        lines.append(f"true error   {_figures(summary.true_error)} (ground truth against desired)")
    if summary.estimate_error is not None:
        lines.append(f"estimate     {_figures(summary.estimate_error)} (state estimate against ground truth)")
    for name, e in (summary.parameter_errors or {}).items():
        what = "the controller's virtual robot" if name == "controller" else "raw paper Eq. 6 on the estimate"
        label = "parameters" if name == "controller" else ""
        lines.append(f"{label:12s} x_o' {100 * e['x_rms_m']:.2f} cm, y_o' {100 * e['y_rms_m']:.2f} cm, "
                     f"T' {100 * e['tread_rms_m']:.2f} cm RMS ({what} against the truth, {e['samples']} "
                     f"cycles turning)")
    if summary.true_error is None and summary.estimate_error is None:
        lines.append("truth        none: only a simulated run in lockstep (vtrack demo) records the "
                     "ground truth")
    lines.append(f"faults       {len(summary.faults) or 'none'}")
    lines += [f"  {t:8.2f} s  {text}" for t, text in summary.faults]
    lines.append(f"events       {summary.events}")
    return lines


