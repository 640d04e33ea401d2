"""Generators of desired trajectories: line, circle, figure-eight, S-curve, timed path through waypoints,
and a path given by its curvature profile (slaloms, figure-eights with unequal lobes).

Each builds the geometry densely in arc length (position, heading, curvature kappa), chooses a speed
profile along it (cruise speed capped by the limits, ramps from and to v_min under an acceleration
limit, since the paper needs V > 0 throughout), and resamples it uniformly in time. Headings are
continuous (not wrapped) and omega = kappa * v, so the samples satisfy paper Eqs. 8-10.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np

from vtrack.errors import TrajectoryError, require_positive
from vtrack.geometry import Pose2D
from vtrack.trajectory import Trajectory, TrajectoryLimits

ORIGIN = Pose2D(0.0, 0.0, 0.0)
DEFAULT_V_MIN = 0.02
"""Speed at the first and last sample (m/s): small, but > 0 as the paper's V_od > 0 requires."""
DEFAULT_ACCEL = 0.5
"""Acceleration of the start and end ramps and of slowing for corners (m/s^2), a quarter of the belts'."""
DEFAULT_TRANSITION = 0.1
"""Clothoid length (m) between a waypoint path's legs and arcs: 0.25 s at 0.4 m/s."""
_LIMIT_MARGIN = 0.995  # corner speeds stay this fraction inside the limits, clear of rounding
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
    s = _integral(a / np.sqrt(d), u)  # |dr/du| = a / sqrt(D)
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
    s = _integral(speed_x, X)
    return _timed(s, X, y, np.arctan(dy), ddy / speed_x**3, speed, dt=dt, start=start, v_min=v_min,
                  accel=accel, limits=limits)


def through_waypoints(points: Sequence[Sequence[float]], speed: float, limits: TrajectoryLimits,
                      dt: float = 0.01, *, start: Pose2D = ORIGIN, v_min: float = DEFAULT_V_MIN,
                      accel: float = DEFAULT_ACCEL, min_radius: float = 0.0,
                      transition: float = DEFAULT_TRANSITION) -> Trajectory:
    """A smooth timed path through `points` (expressed in the frame `start`), beginning at the first.

    Corners are rounded by circular arcs entered and left through clothoids (curvature linear in
    arc length over at least `transition` m, so yaw rate and belt speeds change smoothly). The arc
    radius is the one at which `speed` keeps within the lateral-acceleration and yaw-rate limits,
    shrunk where the legs are too short (each corner may use half of a shared leg); the speed then
    drops to what that corner's curvature allows, reached before its first clothoid and held to the
    end of its last (acceleration-limited ramps on the legs). With limits.max_yaw_accel the clothoids
    are lengthened so that d(omega)/dt = v^2 d(kappa)/ds stays within it at that speed (belts that
    can follow the corner). No arc is tighter than
    `min_radius` (set it above the bound on x_o' so the altered heading of paper Eq. 11 exists:
    |x_o'| < radius). The legs between corners lie exactly on the lines between the waypoints.
    """
    pts = _waypoints(points)
    _positive(speed=speed, transition=transition)
    if not math.isfinite(min_radius) or min_radius < 0.0:
        raise TrajectoryError(f"min_radius must be finite and >= 0, got {min_radius!r}")
    legs = np.diff(pts, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    wanted = max(min_radius, speed**2 / limits.max_lateral_accel, speed / limits.max_yaw_rate)
    n_legs = len(legs)
    tangents = [0.0] * (n_legs + 1)  # distance from waypoint k to where its corner meets the legs
    # (length, arc, ramp, curvature, speed) of the corner at k
    corners = [(0.0, 1.0, 1.0, 0.0, math.inf)] * (n_legs + 1)

    def corner_speed(radius: float) -> float:
        """The speed through a corner of this radius: `speed`, capped by the limits with a margin."""
        return min(speed, _LIMIT_MARGIN * math.sqrt(limits.max_lateral_accel * radius),
                   _LIMIT_MARGIN * limits.max_yaw_rate * radius)

    def ramp_length(radius: float, turn: float) -> float:
        """Clothoid length: `transition`, or the length keeping v^2 / (radius ramp) <= max_yaw_accel."""
        shortest = min(transition, radius * turn)
        if limits.max_yaw_accel is None:
            return shortest
        return max(shortest, corner_speed(radius) ** 2 / (radius * limits.max_yaw_accel))

    for k in range(1, n_legs):
        turn = math.remainder(headings[k] - headings[k - 1], 2.0 * math.pi)
        if abs(turn) >= 1e-9:
            # A corner may use half of a leg it shares with another corner, all of an end leg.
            room = min(lengths[k - 1] * (1.0 if k == 1 else 0.5),
                       lengths[k] * (1.0 if k == n_legs - 1 else 0.5))
            tangents[k], corner = _fit_corner(k, turn, room, wanted, max(min_radius, 1e-3), ramp_length)
            corners[k] = (*corner, corner_speed(1.0 / abs(corner[3])))
    pieces = []  # (length, arc, ramp, curvature, speed): the legs' straight parts and the corners
    for k in range(n_legs):
        pieces.append((max(0.0, lengths[k] - tangents[k] - tangents[k + 1]), 1.0, 1.0, 0.0, math.inf))
        pieces.append(corners[k + 1])
    length, arc, ramp, peak, piece_speed = (np.array(column) for column in zip(*pieces, strict=True))
    ends = np.cumsum(length)
    starts = ends - length
    # Grid points on every curvature kink (piece and clothoid ends) make the heading integral exact,
    # and each corner is then sampled exactly as `_corner` sampled it to find its tangent length.
    kinks = (ends, starts + np.minimum(ramp, length), starts + np.minimum(arc, length))
    s = _grid_through(np.concatenate(kinks))
    piece = np.minimum(np.searchsorted(ends, s), len(pieces) - 1)
    kappa = _corner_curvature(s - starts[piece], arc[piece], ramp[piece], peak[piece])
    theta = headings[0] + _integral(kappa, s)
    dx, dy = _displacements(theta, s)
    x, y = pts[0][0] + dx, pts[0][1] + dy
    # A grid point on a piece boundary takes the lower speed of both pieces: corners start at their speed.
    after = np.minimum(np.searchsorted(ends, s, side="right"), len(pieces) - 1)
    cap = np.minimum(piece_speed[piece], piece_speed[after])
    return _timed(s, x, y, theta, kappa, np.minimum(speed, cap), dt=dt, start=start,
                  v_min=v_min, accel=accel, limits=limits)


def from_curvature(pieces: Sequence[tuple[float, float]], speed: float, dt: float = 0.01, *,
                   start: Pose2D = ORIGIN, v_min: float = DEFAULT_V_MIN, accel: float = DEFAULT_ACCEL,
                   limits: TrajectoryLimits | None = None) -> Trajectory:
    """A path by its curvature profile: pieces (length m, curvature 1/m at the piece's end), the
    curvature linear in arc length over each piece from the previous piece's end value (0 at the start):
    a piece with the same end value as the last is an arc or a straight, another a clothoid. Lets a
    test ask for tight and gentle turns in fast alternation with bounded yaw acceleration."""
    if not pieces:
        raise TrajectoryError("a curvature path needs at least one piece")
    lengths = np.array([p[0] for p in pieces], dtype=float)
    ends = np.array([p[1] for p in pieces], dtype=float)
    if not (np.all(np.isfinite(lengths)) and np.all(lengths > 0.0) and np.all(np.isfinite(ends))):
        raise TrajectoryError(f"curvature path pieces need finite lengths > 0 and finite curvatures, "
                              f"got {list(pieces)!r}")
    knots_s = np.concatenate(([0.0], np.cumsum(lengths)))
    knots_k = np.concatenate(([0.0], ends))
    s = _grid_through(knots_s)
    kappa = np.interp(s, knots_s, knots_k)
    theta = _integral(kappa, s)
    x, y = _displacements(theta, s)
    return _timed(s, x, y, theta, kappa, speed, dt=dt, start=start, v_min=v_min, accel=accel,
                  limits=limits)


def _fit_corner(k: int, turn: float, room: float, wanted: float, smallest: float,
                ramp_length: Callable[[float, float], float]
                ) -> tuple[float, tuple[float, float, float, float]]:
    """Tangent length and (length, arc, ramp, curvature) of the corner at waypoint k: the `wanted`
    radius, shrunk until the corner with its clothoids (ramp_length(radius, turn) m) fits in `room` m
    of each leg."""
    if abs(turn) > math.pi - 1e-3:
        raise TrajectoryError(f"waypoint {k} turns back by {math.degrees(abs(turn)):.1f} deg: "
                              f"a trajectory with V > 0 cannot reverse there")
    radius = min(wanted, room / math.tan(0.5 * abs(turn)))
    for _ in range(50):
        tangent, length, arc, ramp = _corner(radius, abs(turn), ramp_length(radius, abs(turn)))
        if tangent <= room or radius < smallest:
            break
        radius *= room / tangent
    if radius < smallest or tangent > room * (1.0 + 1e-9):
        raise TrajectoryError(
            f"waypoint {k}: the legs around it are too short to round its "
            f"{math.degrees(abs(turn)):.0f} deg turn with a radius of at least {smallest:.3g} m"
        )
    return tangent, (length, arc, ramp, math.copysign(1.0 / radius, turn))


def _corner_curvature(sigma: np.ndarray, arc: np.ndarray | float, ramp: np.ndarray | float,
                      peak: np.ndarray | float) -> np.ndarray:
    """Curvature at sigma along a corner: an arc of length `arc` and curvature `peak` averaged over
    `ramp` m, i.e. clothoid (ramp), arc (arc - ramp), clothoid (ramp); the turn stays peak * arc."""
    overlap = np.maximum(np.minimum(sigma, arc) - np.maximum(sigma - ramp, 0.0), 0.0)
    return peak * overlap / ramp


def _corner(radius: float, turn: float, ramp: float) -> tuple[float, float, float, float]:
    """(tangent length, length, arc, ramp) of a corner turning by `turn` rad on `radius` with clothoids
    `ramp` m long (longer than the arc: the curvature peaks below 1 / radius, same rate, same turn).

    The corner is symmetric, so its chord lies along the bisector of the legs and it meets both at
    tangent = chord / (2 cos(turn / 2)) from the waypoint (radius tan(turn / 2) without clothoids).
    """
    arc = radius * turn
    sigma = _grid_through(np.array([ramp, arc, arc + ramp]))
    theta = _integral(_corner_curvature(sigma, arc, ramp, 1.0 / radius), sigma)
    dx, dy = _displacements(theta, sigma)
    chord = math.hypot(dx[-1], dy[-1])
    return chord / (2.0 * math.cos(0.5 * turn)), arc + ramp, arc, ramp


def _displacements(theta: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions along a path of heading theta(s) from its start, each step taken as a circular arc
    (chord ds sinc(dtheta / 2) along the mean heading): exact on arcs and straights."""
    step = np.diff(s) * np.sinc(np.diff(theta) / (2.0 * np.pi))  # numpy's sinc(x) = sin(pi x) / (pi x)
    mean = 0.5 * (theta[1:] + theta[:-1])
    return (np.concatenate(([0.0], np.cumsum(step * np.cos(mean)))),
            np.concatenate(([0.0], np.cumsum(step * np.sin(mean)))))


def _integral(rate: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(s))))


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


def _grid_through(points: np.ndarray) -> np.ndarray:
    """A grid from 0 to max(points) with spacing <= _GRID_STEP that contains every point."""
    knots = np.unique(np.concatenate(([0.0], points)))
    pieces = [np.linspace(a, b, 2 + int((b - a) / _GRID_STEP))[:-1] for a, b in itertools.pairwise(knots)]
    return np.concatenate((*pieces, knots[-1:]))


def _grid(length: float) -> np.ndarray:
    return np.linspace(0.0, length, 2 + int(length / _GRID_STEP))


def _positive(**values: float) -> None:
    require_positive("path parameter", values, TrajectoryError)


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
