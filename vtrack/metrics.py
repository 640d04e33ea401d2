"""Tracking metrics of one run and their spread over seeds: the figures the benchmark and the demo report.

Pure functions on arrays sampled at the control rate. The position error is that of the vehicle centre
against the desired trajectory *at the same time* (not the nearest point of the path), so falling behind
counts as error, as it does for a timed trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vtrack.errors import NonFiniteError, VtrackError

Floats = Sequence[float] | np.ndarray


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """The figures of one tracking run (SI units)."""

    rms_m: float  # RMS position error of the vehicle centre
    max_m: float  # maximum position error of the vehicle centre
    final_m: float  # position error at the last sample
    heading_rms_rad: float  # RMS of wrap(theta - theta_desired)
    effort_mps: float  # RMS commanded belt speed over both belts
    effort_rate_mps2: float  # RMS rate of change of the belt commands (chatter shows here)
    saturation_s: float  # time during which the belt commands were saturated
    duration_s: float  # time span the metrics cover


@dataclass(frozen=True, slots=True)
class SeedSummary:
    """Mean and spread (sample standard deviation; 0 for a single value) of one figure over seeds."""

    mean: float
    spread: float
    n: int


def _column(name: str, values: Floats, n: int | None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise VtrackError(f"metrics input {name} must be one-dimensional, got shape {array.shape}")
    if n is not None and array.shape[0] != n:
        raise VtrackError(f"metrics input {name} has {array.shape[0]} samples, expected {n}")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise NonFiniteError(f"metrics input {name} is not finite at sample {int(bad[0])}: {array[bad[0]]!r}")
    return array


def _wrap(angles: np.ndarray) -> np.ndarray:
    return (angles + math.pi) % (2.0 * math.pi) - math.pi


def _hold_intervals(t: np.ndarray) -> np.ndarray:
    """Duration each sample holds for (zero-order hold); the last sample holds for the median interval."""
    if t.size < 2:
        return np.zeros_like(t)
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        index = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise VtrackError(f"metrics input t must be strictly increasing, not at sample {index}")
    return np.append(steps, np.median(steps))


def position_errors(
    x: Floats,
    y: Floats,
    desired_x: Floats,
    desired_y: Floats,
) -> np.ndarray:
    """Euclidean distance of the vehicle centre from the desired point at each sample (m)."""
    ax = _column("x", x, None)
    n = ax.shape[0]
    ex = ax - _column("desired_x", desired_x, n)
    return np.hypot(ex, _column("y", y, n) - _column("desired_y", desired_y, n))


def path_errors(x: Floats, y: Floats, path_x: Floats, path_y: Floats, *, chunk: int = 256) -> np.ndarray:
    """Distance of each point (x, y) from the polyline (path_x, path_y): the cross-track error, blind to
    timing (a controller that follows the path but lags has a small path error and a large timed one)."""
    px = _column("x", x, None)
    py = _column("y", y, px.shape[0])
    ax = _column("path_x", path_x, None)
    ay = _column("path_y", path_y, ax.shape[0])
    if ax.shape[0] == 0:
        raise VtrackError("path_errors needs a path of at least one point")
    if ax.shape[0] == 1:
        return np.hypot(px - ax[0], py - ay[0])
    sx, sy = np.diff(ax), np.diff(ay)
    length2 = np.maximum(sx * sx + sy * sy, 1e-18)
    out = np.empty_like(px)
    for start in range(0, px.shape[0], chunk):
        qx = px[start:start + chunk, None] - ax[None, :-1]
        qy = py[start:start + chunk, None] - ay[None, :-1]
        f = np.clip((qx * sx + qy * sy) / length2, 0.0, 1.0)
        out[start:start + chunk] = np.sqrt(np.min((qx - f * sx) ** 2 + (qy - f * sy) ** 2, axis=1))
    return out


def desired_at(arrays: Mapping[str, np.ndarray], times: Floats) -> dict[str, np.ndarray]:
    """The desired x, y, theta at `times` (trajectory time), linearly interpolated and clamped at the ends.

    `arrays` holds the trajectory's columns "t", "x", "y", "theta" (as `Trajectory.arrays()` gives them);
    the heading is interpolated on the circle (unwrapped first) and returned wrapped.
    """
    t_ref = _column("trajectory t", arrays["t"], None)
    n = t_ref.shape[0]
    query = _column("times", times, None)
    theta = np.unwrap(_column("trajectory theta", arrays["theta"], n))
    return {
        "x": np.interp(query, t_ref, _column("trajectory x", arrays["x"], n)),
        "y": np.interp(query, t_ref, _column("trajectory y", arrays["y"], n)),
        "theta": _wrap(np.interp(query, t_ref, theta)),
    }


def run_metrics(
    t: Floats,
    x: Floats,
    y: Floats,
    theta: Floats,
    desired: Mapping[str, Floats],
    *,
    cmd_left: Floats,
    cmd_right: Floats,
    saturated: Sequence[bool] | np.ndarray,
) -> RunMetrics:
    """Metrics of one run from the actual path, the desired path at the same times and the belt commands.

    All inputs are per control cycle and of equal length; `desired` holds "x", "y", "theta" (see
    `desired_at`). Saturation time and the command rate weight each sample by its hold interval.
    """
    times = _column("t", t, None)
    n = times.shape[0]
    if n == 0:
        raise VtrackError("metrics need at least one sample, got none")
    hold = _hold_intervals(times)
    errors = position_errors(x, y, desired["x"], desired["y"])
    if errors.shape[0] != n:
        raise VtrackError(f"metrics input x has {errors.shape[0]} samples, expected {n}")
    heading = _wrap(_column("theta", theta, n) - _column("desired theta", desired["theta"], n))
    left = _column("cmd_left", cmd_left, n)
    right = _column("cmd_right", cmd_right, n)
    sat = np.asarray(saturated, dtype=bool)
    if sat.shape != (n,):
        raise VtrackError(f"metrics input saturated has shape {sat.shape}, expected ({n},)")
    if n >= 2:
        steps = np.diff(times)
        rates = np.concatenate((np.diff(left) / steps, np.diff(right) / steps))
        effort_rate = float(np.sqrt(np.mean(rates**2)))
    else:
        effort_rate = 0.0
    return RunMetrics(
        rms_m=float(np.sqrt(np.mean(errors**2))),
        max_m=float(np.max(errors)),
        final_m=float(errors[-1]),
        heading_rms_rad=float(np.sqrt(np.mean(heading**2))),
        effort_mps=float(np.sqrt(np.mean((left**2 + right**2) / 2.0))),
        effort_rate_mps2=effort_rate,
        saturation_s=float(np.sum(hold[sat])),
        duration_s=float(np.sum(hold)),
    )


def summarise(values: Floats) -> SeedSummary:
    """Mean and sample standard deviation of one figure over seeds (finite values, at least one)."""
    array = _column("values", values, None)
    if array.shape[0] == 0:
        raise VtrackError("cannot summarise an empty set of runs")
    spread = float(np.std(array, ddof=1)) if array.shape[0] > 1 else 0.0
    return SeedSummary(mean=float(np.mean(array)), spread=spread, n=int(array.shape[0]))


PARAMETER_OMEGA_MIN = 0.1
"""|true yaw rate| (rad/s) from which the true virtual robot counts as defined for parameter errors: below
it paper Eq. 6 divides by ~0 and the true centre runs off to the bounds."""


def clip_to_bounds(robots: np.ndarray, *, x_bound: float, y_bound: float,
                   tread_bounds: tuple[float, float]) -> np.ndarray:
    """(n, 3) virtual robots (x_o', y_o', T') clipped to the bounds every online source clips to
    (vtrack.strategies.parameter_bounds)."""
    low, high = tread_bounds
    return np.clip(np.asarray(robots, dtype=float).reshape(-1, 3), (-x_bound, -y_bound, low),
                   (x_bound, y_bound, high))


def parameter_errors(truth: np.ndarray, omega: Floats, robots: np.ndarray, *, x_bound: float, y_bound: float,
                     tread_bounds: tuple[float, float], omega_min: float = PARAMETER_OMEGA_MIN,
                     omega_weighted: bool = False) -> dict[str, float | int]:
    """RMS error (m) of a source's virtual robots against the true instantaneous ones, over the samples
    turning at |true w| >= omega_min; omega_weighted: each sample weighed by w^2 (what an error in x_o',
    y_o' or T' does to the motion, the velocity w p), so the fast turns count over the nearly straight.

    truth: (n, 3) true x_o', y_o', T' (paper Eq. 6 on the true motion), clipped here to the bounds every
    online source clips to; omega: the true yaw rate; robots: (n, 3) the source's at the same samples.
    Returns x_rms_m, y_rms_m, tread_rms_m (NaN without a turning sample) and the samples used.
    """
    true = np.asarray(truth, dtype=float).reshape(-1, 3)
    robot = np.asarray(robots, dtype=float).reshape(-1, 3)
    w = np.asarray(omega, dtype=float)
    if not (true.shape[0] == robot.shape[0] == w.shape[0]):
        raise VtrackError(f"parameter_errors: {true.shape[0]} true robots, {w.shape[0]} yaw rates and "
                          f"{robot.shape[0]} robots")
    used = (np.abs(w) >= omega_min) & np.isfinite(true).all(axis=1)
    if not used.any():
        return {"x_rms_m": math.nan, "y_rms_m": math.nan, "tread_rms_m": math.nan, "samples": 0}
    clipped = clip_to_bounds(true[used], x_bound=x_bound, y_bound=y_bound, tread_bounds=tread_bounds)
    squares = (robot[used] - clipped) ** 2
    mean = np.average(squares, axis=0, weights=w[used] ** 2) if omega_weighted else squares.mean(axis=0)
    rms = np.sqrt(mean)
    return {"x_rms_m": float(rms[0]), "y_rms_m": float(rms[1]), "tread_rms_m": float(rms[2]),
            "samples": int(used.sum())}
