"""The simulator's ground truth in a run recording (docs/recording.md): the same entities whether
`vtrack-sim --rerun` writes them alone (sim/truth.py) or the vehicle service's recorder writes them
beside its estimate in a lockstep run (bridge/recorder.py), so both import them from here.

`world/path/truth` (LineStrips3D, one segment per sample: the true vehicle centre's path, beside the
estimate's `world/path/estimate`), Scalars `truth/{x,y,theta}` (theta unwrapped),
`truth/velocity/{vx,vy,omega}`, `truth/belt/{left,right}`, `truth/virtual/{x,y,tread}` (the true
instantaneous virtual robot, paper Eq. 6 on the true motion; NaN while unobservable), and a TextLog
`truth/ground` whenever the ground under the centre changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recording.layout import strips_column
from vtrack.geometry import path_segments, unwrap_from

TRUTH_SCALARS = {"truth/x": "x", "truth/y": "y", "truth/theta": "theta", "truth/velocity/vx": "vx",
                 "truth/velocity/vy": "vy", "truth/velocity/omega": "omega", "truth/belt/left": "v_l",
                 "truth/belt/right": "v_r", "truth/virtual/x": "x_o", "truth/virtual/y": "y_o",
                 "truth/virtual/tread": "tread"}
"""Scalar entity of each TruthSample field logged to rerun."""


@dataclass(frozen=True, slots=True)
class TruthSample:
    """True state at simulation time t: world pose of the vehicle centre (theta wrapped to [-pi, pi)),
    body velocity of the centre, yaw rate, belt speeds, the true instantaneous virtual robot (x_o',
    y_o', T' by paper Eq. 6; NaN while unobservable) and the ground name under the centre."""

    t: float
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    omega: float
    v_l: float
    v_r: float
    x_o: float
    y_o: float
    tread: float
    ground: str


class TruthColumns:
    """Truth samples to rerun column batches, batch after batch: the true path grows by one segment per
    sample from the batch before, theta is unwrapped across batches, and `truth/ground` has a row where
    the ground differs from the sample before."""

    def __init__(self) -> None:
        self._ground: str | None = None
        self._point: np.ndarray | None = None
        self._theta: float | None = None

    def __call__(self, samples: Sequence[TruthSample]) -> list[tuple[str, np.ndarray, Any]]:
        """(entity, indices into `samples`, column batch) for every truth entity; the caller builds the
        time columns from the indices."""
        import rerun as rr  # only where truth is recorded: the simulator does not need rerun otherwise

        n = len(samples)
        every = np.arange(n)
        xy = np.array([(s.x, s.y) for s in samples], dtype=float).reshape(-1, 2)
        out: list[tuple[str, np.ndarray, Any]] = [
            ("world/path/truth", every, strips_column(path_segments(xy, self._point)))]
        self._point = xy[-1]
        for entity, name in TRUTH_SCALARS.items():
            values = np.fromiter((getattr(s, name) for s in samples), float, n)
            if name == "theta":
                values = unwrap_from(values, self._theta)
                self._theta = float(values[-1])
            out.append((entity, every, rr.Scalars.columns(scalars=values)))
        grounds = [s.ground for s in samples]
        changes = [i for i, g in enumerate(grounds) if g != (grounds[i - 1] if i else self._ground)]
        if changes:
            text = [grounds[i] for i in changes]
            out.append(("truth/ground", np.array(changes), rr.TextLog.columns(text=text)))
        self._ground = grounds[-1]
        return out
