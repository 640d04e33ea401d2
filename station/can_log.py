"""A CAN log written by `vtrack-bridge --can-log` (python-can's .log, candump -L; .asc; .blf) read back in
the recording's vehicle time.

The service stamps the frames it sends with its loop clock (vehicle time) and keeps the interface's receive
stamps of the frames it receives (SocketCAN and udp_multicast: the kernel's wall clock); a lockstep run's
are all simulation time, which is its vehicle time. A stamp from WALL_CLOCK_MIN_S on is therefore taken as
the wall clock and moved to vehicle time by the recording's wall-clock offset (its `log_time` against
`vehicle_time`), a smaller one as vehicle time already.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can

from harness.errors import EXIT_ERROR, CliError

WALL_CLOCK_MIN_S = 1e9  # 2001-09-09 in Unix time; no vehicle service runs that long
ROUNDING_NS = 2_000
"""How far before the vehicle clock's start a wall stamp may land by rounding alone (a .log's microseconds,
the offset's float resolution of 0.2 us at 1.8e9 s): such a frame is placed at 0, an earlier one is left out
(a ROS time cannot be negative)."""


@dataclass(frozen=True, slots=True)
class CanLog:
    """The log's frames in time order as (vehicle time ns, frame), and what was wrong with it."""

    frames: list[tuple[int, can.Message]]
    warnings: list[str]


def read_can_log(path: Path, wall_offset_s: float | None) -> CanLog:
    """Every frame of a CAN log in vehicle time (python-can's reader for its extension); a CliError when it
    cannot be read at all. A log that ends in a malformed frame (the service killed mid-line) is read up to
    it, with a warning."""
    if not path.is_file():
        raise CliError(f"--can-log {path}: no such file")
    frames: list[tuple[int, can.Message]] = []
    warnings: list[str] = []
    wall = early = 0
    try:
        reader = can.LogReader(path)
    except (OSError, ValueError) as exc:
        raise CliError(f"--can-log {path}: cannot read: {exc}", EXIT_ERROR) from None
    try:
        for msg in reader:
            t = msg.timestamp
            if t >= WALL_CLOCK_MIN_S:
                if wall_offset_s is None:
                    wall += 1
                    continue
                t -= wall_offset_s
            t_ns = round(t * 1e9)
            if t_ns < -ROUNDING_NS:
                early += 1
                continue
            frames.append((max(t_ns, 0), msg))
    except Exception as exc:  # python-can's readers raise what the parsing meets; the frames before it count
        read = len(frames) + wall + early
        warnings.append(f"--can-log {path}: read up to frame {read + 1}, which is malformed "
                        f"({type(exc).__name__}: {exc})")
    finally:
        reader.stop()
    if wall:
        warnings.append(f"--can-log {path}: {wall} frames stamped by the wall clock left out: the recording "
                        "has no wall-clock time to place them in vehicle time")
    if early:
        warnings.append(f"--can-log {path}: {early} frames from before the vehicle clock started left out")
    frames.sort(key=lambda f: f[0])
    return CanLog(frames, warnings)
