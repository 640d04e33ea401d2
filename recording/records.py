"""What one control cycle leaves behind (for the recorder, telemetry and lockstep results), and events.

Plain values only (floats, tuples, None): a record crosses to the recorder's thread as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class CycleRecord:
    """The state of one control cycle. Optional parts are None when they do not exist this cycle."""

    t: float  # vehicle time (s)
    state: int  # BridgeState code
    x: float  # estimated pose of the vehicle centre (m, m, rad)
    y: float
    theta: float
    v_ox: float  # estimated body velocity (m/s, m/s, rad/s)
    v_oy: float
    omega: float
    belt_left: float  # measured belt speeds (m/s)
    belt_right: float
    cmd_left: float  # commanded belt speeds (m/s)
    cmd_right: float
    mode: int  # MotorCommand Mode code
    saturated: bool
    predicted: tuple[float, float, float]  # virtual robot (x, y, tread) the controller used
    virtual_centre: tuple[float, float]  # its centre O' in the world frame (m)
    measured: tuple[float, float, float] | None  # Eq. 6 this cycle (None when unobservable)
    sphere: tuple[float, float] | None  # (beta, gamma) of the sphere-AR predictor
    desired: tuple[float, float, float] | None  # desired pose at this time (while tracking)
    error: tuple[float, float, float] | None  # vehicle-centre error in the vehicle frame (m, m, rad)
    period_ms: float
    latency_ms: float
    predicted_std: tuple[float, float, float] | None = None  # its std (m), from the sphere-AR predictor


@dataclass(frozen=True, slots=True)
class Event:
    """A state change, fault, upload, refusal or command, with the time it happened."""

    t: float
    level: str  # "INFO", "WARN" or "ERROR" (rerun TextLog levels)
    text: str  # a fault's text starts with "FAULT"
    kind: str  # "state", "fault", "upload", "refused", "command"
    state: str | None = None  # the state entered, for "state" and "fault" events


@dataclass(frozen=True, slots=True)
class DesiredPath:
    """An accepted trajectory's path in the world frame, logged once at its start time."""

    t: float
    trajectory_id: str
    xy: np.ndarray  # shape (n, 2)


@dataclass(frozen=True, slots=True)
class GroundRegion:
    """A region of the ground map (a simulated run's), drawn under the paths in the recording."""

    name: str
    ground: str  # the ground's name, e.g. "dry_sand"
    polygon: tuple[tuple[float, float], ...]  # world frame (m), vertices in order
