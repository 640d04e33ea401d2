"""Ground truth of the simulated crawler: in-process, as a CSV file a test can read while it grows, and
as rerun entities (in the vehicle service's recording of a lockstep run, or a recording of its own).

The rerun entities, and the sample type they are made of, are recording/truth.py's: the vehicle service's
recorder writes the same ones.
"""

from __future__ import annotations

import logging
import math
from dataclasses import astuple
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from recording.truth import TruthColumns, TruthSample
from vtrack.kinematics import virtual_robot

log = logging.getLogger(__name__)

TRUTH_COLUMNS = ("t", "wall", "x", "y", "theta", "vx", "vy", "omega", "v_l", "v_r", "x_o", "y_o", "tread",
                 "ground")


OMEGA_MIN = 1e-3
"""rad/s: below this yaw rate the true virtual robot is unobservable (paper Eq. 6) and reported as NaN."""


def true_virtual_robot(vx: float, vy: float, omega: float, v_l: float,
                       v_r: float) -> tuple[float, float, float]:
    """(x_o', y_o', T') of the true motion (paper Eq. 6), NaNs while |omega| < OMEGA_MIN."""
    if not abs(omega) >= OMEGA_MIN:
        return math.nan, math.nan, math.nan
    robot = virtual_robot(vx, vy, omega, v_r, v_l, omega_min=OMEGA_MIN)
    return robot.x, robot.y, robot.tread


class TruthSink(Protocol):
    """Where `vtrack-sim` writes its truth samples (at TRUTH_EVERY cycles)."""

    def write(self, sample: TruthSample, wall: float) -> None: ...

    def close(self) -> None: ...


class TruthRecording:
    """A rerun recording of the truth alone (`vtrack-sim --rerun`), on the timelines `sim_time` (s since
    the start) and `wall_time` (Unix time); samples go out in columns every `batch` samples."""

    def __init__(self, path: str | Path, *, batch: int = 50) -> None:
        import rerun as rr

        self.path = Path(path)
        self._batch = batch
        self._samples: list[tuple[TruthSample, float]] = []
        self._columns = TruthColumns()
        self.failed: str | None = None  # why recording stopped, once it has
        self._rec = rr.RecordingStream("vtrack-sim")
        self._rec.save(self.path)  # raises on an unwritable path, before the run starts
        self._rec.send_recording_name(self.path.stem)

    def write(self, sample: TruthSample, wall: float) -> None:
        """Add a sample; a batch goes out in columns. A failing sink stops the recording, not the run."""
        if self.failed is not None:
            return
        self._samples.append((sample, wall))
        if len(self._samples) >= self._batch:
            try:
                self._send()
            except (RuntimeError, OSError, ValueError) as exc:
                self.failed = str(exc)
                log.warning("truth recording %s stopped (the simulation goes on): %s", self.path, exc)

    def _send(self) -> None:
        import rerun as rr

        samples = [s for s, _ in self._samples]
        t = np.array([s.t for s in samples])
        wall = np.array([w for _, w in self._samples])
        for entity, rows, column in self._columns(samples):
            self._rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=t[rows]),
                                                    rr.TimeColumn("wall_time", timestamp=wall[rows])],
                                   columns=column)
        self._samples = []

    def close(self) -> None:
        """Write what is left and finish the file (a sink that cannot take it within 3 s is abandoned:
        the simulator's exit must not wait on a full disk)."""
        if self.failed is not None:
            return
        try:
            if self._samples:
                self._send()
            self._rec.flush(timeout_sec=3.0)
        except (RuntimeError, OSError, ValueError) as exc:
            log.warning("truth recording %s is incomplete: %s", self.path, exc)
            return
        self._rec.disconnect()


class TruthWriter:
    """Appends one CSV row per sample; line-buffered so every row is on disk when it is written
    (readable while running and after SIGKILL)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: TextIO = self.path.open("w", encoding="utf-8", buffering=1, newline="")
        self._file.write(",".join(TRUTH_COLUMNS) + "\n")

    def write(self, sample: TruthSample, wall: float) -> None:
        values = astuple(sample)
        numbers = ",".join(f"{v:.6f}" if math.isfinite(v) else "nan" for v in values[1:-1])
        self._file.write(f"{sample.t:.4f},{wall:.6f},{numbers},{sample.ground}\n")

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

