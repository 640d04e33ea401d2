"""Ground truth of the simulated crawler, in-process and as a CSV file a test can read while it grows."""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass
from pathlib import Path
from typing import TextIO

TRUTH_COLUMNS = ("t", "wall", "x", "y", "theta", "vx", "vy", "omega", "v_l", "v_r", "ground")


@dataclass(frozen=True, slots=True)
class TruthSample:
    """True state at simulation time t: world pose of the vehicle centre (theta wrapped to [-pi, pi)),
    body velocity of the centre, yaw rate, belt speeds and the ground name under the centre."""

    t: float
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    omega: float
    v_l: float
    v_r: float
    ground: str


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

