"""Generators of desired trajectories: line, circle, figure-eight, S-curve, timed path through waypoints.

Each builds the geometry densely in arc length (position, heading, curvature kappa), chooses a speed
profile along it (cruise speed capped by the limits, ramps from and to v_min under an acceleration
limit, since the paper needs V > 0 throughout), and resamples it uniformly in time. Headings are
continuous (not wrapped) and omega = kappa * v, so the samples satisfy paper Eqs. 8-10.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vtrack.errors import TrajectoryError
from vtrack.geometry import Pose2D
from vtrack.trajectory import Trajectory, TrajectoryLimits

ORIGIN = Pose2D(0.0, 0.0, 0.0)
DEFAULT_V_MIN = 0.02
"""Speed at the first and last sample (m/s): small, but > 0 as the paper's V_od > 0 requires."""
DEFAULT_ACCEL = 0.5
"""Acceleration of the start and end ramps and of slowing for corners (m/s^2), a quarter of the belts'."""
_GRID_STEP = 0.002  # arc-length step of the dense geometry (m): interpolation error ~ kappa ds^2 / 8


def line(length: float, speed: float, dt: float = 0.01, *, start: Pose2D = ORIGIN,
         v_min: float = DEFAULT_V_MIN, accel: float = DEFAULT_ACCEL,
         limits: TrajectoryLimits | None = None) -> Trajectory:
    """A straight run of `length` m at `speed` m/s, ramping from and to v_min."""
    _positive(length=length)
    s = _grid(length)
    zeros = np.zeros_like(s)
    return _timed(s, s, zeros, zeros, zeros, speed, dt=dt, start=start, v_min=v_min, accel=accel,
                  limits=limits)


def circle(radius: float, speed: float, laps: float = 1.0, ccw: bool = True, dt: float = 0.01, *,
           start: Pose2D = ORIGIN, v_min: float = DEFAULT_V_MIN, accel: float = DEFAULT_ACCEL,
           limits: TrajectoryLimits | None = None) -> Trajectory:
    """`laps` turns of a circle of `radius` m starting tangent to the start heading, left if ccw."""
    _positive(radius=radius, laps=laps)
    sign = 1.0 if ccw else -1.0
    s = _grid(2.0 * math.pi * radius * laps)
    phase = s / radius
    return _timed(s, radius * np.sin(phase), sign * radius * (1.0 - np.cos(phase)), sign * phase,
                  np.full_like(s, sign / radius), speed, dt=dt, start=start, v_min=v_min, accel=accel,
                  limits=limits)


def figure_eight(size: float, speed: float, dt: float = 0.01, *, start: Pose2D = ORIGIN,
                 v_min: float = DEFAULT_V_MIN, accel: float = DEFAULT_ACCEL,
                 limits: TrajectoryLimits | None = None) -> Trajectory:
    """One lap of a lemniscate of Bernoulli `size` m tip to tip, from its crossing point.

    Its lobes lie at 45 deg to the start heading (the lemniscate crosses itself at right angles).

    It turns one way through the first lobe and the other way through the second, so the virtual
    centre jumps between the two sides of the body: the case the paper's sphere projection is for.
    Curvature grows smoothly from 0 at the crossing to 6 / size at the tips (kappa = 3 r / a^2).
    The curve x = a cos u / D, y = a sin u cos u / D (D = 1 + sin^2 u) crosses the origin at
    u = pi/2 heading -135 deg; it is turned so it leaves along the start heading.
    """
    _positive(size=size)
    a = 0.5 * size
    u = np.linspace(0.5 * math.pi, 2.5 * math.pi, 20_000 + int(size / _GRID_STEP))
    sin2 = np.sin(u) ** 2
    d = 1.0 + sin2
    x, y = a * np.cos(u) / d, a * np.sin(u) * np.cos(u) / d
    dx, dy = -a * np.sin(u) * (3.0 - sin2) / d**2, a * (1.0 - 3.0 * sin2) / d**2
    s = np.concatenate(([0.0], np.cumsum(0.5 * np.diff(u) * (a / np.sqrt(d[1:]) + a / np.sqrt(d[:-1])))))
    heading = np.unwrap(np.arctan2(dy, dx))
    turn = -heading[0]
    c, si = math.cos(turn), math.sin(turn)
    return _timed(s, c * x - si * y, si * x + c * y, heading + turn, np.gradient(heading, s), speed,
                  dt=dt, start=start, v_min=v_min, accel=accel, limits=limits)


def s_curve(length: float, amplitude: float, speed: float, dt: float = 0.01, *, start: Pose2D = ORIGIN,
            v_min: float = DEFAULT_V_MIN, accel: float = DEFAULT_ACCEL,
            limits: TrajectoryLimits | None = None) -> Trajectory:
    """A lane change `amplitude` m to the left (right if negative) over `length` m: a left, then a right bend.

    y = A (X/L - sin(2 pi X / L) / (2 pi)) starts and ends straight (zero heading and curvature).
    """
    _positive(length=length)
    if not math.isfinite(amplitude):
        raise TrajectoryError(f"s_curve amplitude must be finite, got {amplitude!r}")
    X = np.linspace(0.0, length, 2 + int(length / _GRID_STEP))
    phase = 2.0 * math.pi * X / length
    y = amplitude * (X / length - np.sin(phase) / (2.0 * math.pi))
    dy = amplitude / length * (1.0 - np.cos(phase))
    ddy = amplitude / length * (2.0 * math.pi / length) * np.sin(phase)
    speed_x = np.hypot(1.0, dy)
    s = np.concatenate(([0.0], np.cumsum(0.5 * (speed_x[1:] + speed_x[:-1]) * np.diff(X))))
    return _timed(s, X, y, np.arctan(dy), ddy / speed_x**3, speed, dt=dt, start=start, v_min=v_min,
                  accel=accel, limits=limits)


def through_waypoints(points: Sequence[Sequence[float]], speed: float, limits: TrajectoryLimits,
                      dt: float = 0.01, *, start: Pose2D = ORIGIN, v_min: float = DEFAULT_V_MIN,
                      accel: float = DEFAULT_ACCEL, min_radius: float = 0.0) -> Trajectory:
    """A smooth timed path through `points` (expressed in the frame `start`), beginning at the first.

    Corners are rounded by circular arcs tangent to both legs. The arc radius is the one at which
    `speed` keeps within the lateral-acceleration and yaw-rate limits, shrunk where the legs are too
    short (each corner may use half of a shared leg); the speed then drops in that corner to what its
    radius allows, with acceleration-limited ramps. No arc is tighter than `min_radius` (set it above
    the bound on x_o' so the altered heading of paper Eq. 11 exists: |x_o'| < radius).
    """
    pts = _waypoints(points)
    _positive(speed=speed)
    if not math.isfinite(min_radius) or min_radius < 0.0:
        raise TrajectoryError(f"min_radius must be finite and >= 0, got {min_radius!r}")
    legs = np.diff(pts, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    wanted = max(min_radius, speed**2 / limits.max_lateral_accel, speed / limits.max_yaw_rate)
    n_legs = len(legs)
    turns = [0.0] * (n_legs + 1)
    tangents = [0.0] * (n_legs + 1)  # distance from waypoint k to where its arc meets the legs
    radii = [0.0] * (n_legs + 1)
    for k in range(1, n_legs):
        turn = math.remainder(headings[k] - headings[k - 1], 2.0 * math.pi)
        if abs(turn) < 1e-9:
            continue
        if abs(turn) > math.pi - 1e-3:
            raise TrajectoryError(f"waypoint {k} turns back by {math.degrees(abs(turn)):.1f} deg: "
                                  f"a trajectory with V > 0 cannot reverse there")
        half_tan = math.tan(0.5 * abs(turn))
        room = min(lengths[k - 1] * (1.0 if k == 1 else 0.5), lengths[k] * (1.0 if k == n_legs - 1 else 0.5))
        radius = min(wanted, room / half_tan)
        smallest = max(min_radius, 1e-3)
        if radius < smallest:
            raise TrajectoryError(
                f"waypoint {k}: the legs around it are too short to round its "
                f"{math.degrees(abs(turn)):.0f} deg turn with a radius of at least {smallest:.3g} m"
            )
        turns[k], tangents[k], radii[k] = turn, radius * half_tan, radius
    pieces = []
    heading_offset = float(headings[0])
    for k in range(n_legs):
        direction = legs[k] / lengths[k]
        a = pts[k] + direction * tangents[k]
        b = pts[k + 1] - direction * tangents[k + 1]
        pieces.append(_segment(a, b, heading_offset))
        if turns[k + 1]:
            pieces.append(_arc(b, heading_offset, turns[k + 1], radii[k + 1]))
            heading_offset += turns[k + 1]
    s, x, y, theta, kappa = _join(pieces)
    with np.errstate(divide="ignore"):
        curvature = np.abs(kappa)
        cap = np.minimum(np.sqrt(limits.max_lateral_accel / curvature), limits.max_yaw_rate / curvature)
    return _timed(s, x, y, theta, kappa, np.minimum(speed, cap), dt=dt, start=start, v_min=v_min,
                  accel=accel, limits=limits)


def _waypoints(points: Sequence[Sequence[float]]) -> np.ndarray:
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise TrajectoryError("waypoints must be a list of [x, y] pairs of numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise TrajectoryError(f"waypoints must be a list of [x, y] pairs, got an array of shape {pts.shape}")
    if len(pts) < 2:
        raise TrajectoryError(f"a path needs at least 2 waypoints, got {len(pts)}")
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if bad.size:
        raise TrajectoryError(f"waypoint {int(bad[0])} = {pts[bad[0]].tolist()} is not finite")
    lengths = np.hypot(*np.diff(pts, axis=0).T)
    short = np.flatnonzero(lengths < 1e-6)
    if short.size:
        raise TrajectoryError(f"waypoint {int(short[0]) + 1} repeats the previous one")
    return pts


def _segment(a: np.ndarray, b: np.ndarray, heading: float) -> tuple[np.ndarray, ...]:
    length = float(np.hypot(*(b - a)))
    s = _grid(length) if length > _GRID_STEP else np.array([0.0, length])
    f = s / length if length > 0.0 else np.zeros_like(s)
    return s, a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), np.full_like(s, heading), np.zeros_like(s)


def _arc(a: np.ndarray, heading: float, turn: float, radius: float) -> tuple[np.ndarray, ...]:
    sign = math.copysign(1.0, turn)
    s = _grid(radius * abs(turn))
    theta = heading + sign * s / radius
    cx, cy = a[0] - sign * radius * math.sin(heading), a[1] + sign * radius * math.cos(heading)
    x = cx + sign * radius * np.sin(theta)
    y = cy - sign * radius * np.cos(theta)
    return s, x, y, theta, np.full_like(s, sign / radius)


def _join(pieces: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """Concatenate pieces end to end, dropping each piece's first point (the previous one's last)."""
    columns: list[list[np.ndarray]] = [[p] for p in pieces[0]]
    offset = float(pieces[0][0][-1])
    for s, *rest in pieces[1:]:
        columns[0].append(offset + s[1:])
        for column, values in zip(columns[1:], rest, strict=True):
            column.append(values[1:])
        offset += float(s[-1])
    return tuple(np.concatenate(column) for column in columns)


def _grid(length: float) -> np.ndarray:
    return np.linspace(0.0, length, 2 + int(length / _GRID_STEP))


def _positive(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value) or value <= 0.0:
            raise TrajectoryError(f"path parameter {name} must be finite and > 0, got {value!r}")


def _timed(s: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, kappa: np.ndarray,
           speed: float | np.ndarray, *, dt: float, start: Pose2D, v_min: float, accel: float,
           limits: TrajectoryLimits | None) -> Trajectory:
    """Time the dense path (arc length s) with a speed profile and resample it every dt seconds.

    The profile is the largest speed under the cap with |dv/dt| <= accel, from v_min at the start
    to v_min at the end: v^2 <= cap_k^2 + 2 accel |s - s_k| for every grid point k, computed with
    running minima in both directions.
    """
    _positive(dt=dt, v_min=v_min, accel=accel)
    cap = np.broadcast_to(np.asarray(speed, dtype=float), s.shape).copy()
    if not np.all(np.isfinite(cap)) or cap.min() <= 0.0:
        raise TrajectoryError(f"path speed must be finite and > 0, got {speed!r}")
    if v_min > cap.min():
        raise TrajectoryError(f"v_min = {v_min} m/s must not exceed the path speed {cap.min():.4g} m/s")
    cap[0] = cap[-1] = v_min
    total = s[-1]
    forward = 2.0 * accel * s + np.minimum.accumulate(cap**2 - 2.0 * accel * s)
    back = 2.0 * accel * (total - s)
    backward = back + np.minimum.accumulate((cap**2 - back)[::-1])[::-1]
    v = np.sqrt(np.minimum(forward, backward))
    t_grid = np.concatenate(([0.0], np.cumsum(2.0 * np.diff(s) / (v[1:] + v[:-1]))))
    t = np.arange(0.0, t_grid[-1], dt)
    if t_grid[-1] - t[-1] > 1e-6 * dt:
        t = np.append(t, t_grid[-1])
    else:
        t[-1] = t_grid[-1]
    s_t = np.interp(t, t_grid, s)
    v_t = np.interp(s_t, s, v)
    trajectory = Trajectory.from_samples(
        t, np.interp(s_t, s, x), np.interp(s_t, s, y), np.interp(s_t, s, theta), v_t,
        np.interp(s_t, s, kappa) * v_t, limits=limits,
    )
    return trajectory if start == ORIGIN else trajectory.transformed(start)
